// The simulated tag camera is the ground truth of the tag detector, so it is checked against
// outside references: the apriltag project's own tag images (apriltag-imgs), the library's own
// apriltag_to_image(), and the library's detector on rendered frames, whose corners must land
// where the camera model projects the tag map's corners (an independent path: the test builds
// the tag rotation from the README convention itself).
#include <apriltag/apriltag.h>
#include <apriltag/tag36h11.h>
#include <apriltag/tagStandard41h12.h>
#include <fmt/format.h>
#include <gtest/gtest.h>
#include <unistd.h>

#include <chrono>
#include <cmath>
#include <cstdlib>
#include <filesystem>
#include <map>
#include <memory>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <string>

#include "camera/sim/simulator.hpp"
#include "camera/sim/tag_camera.hpp"
#include "camera/sim/tag_pattern.hpp"
#include "camera/sim/tag_scene.hpp"
#include "core/config.hpp"
#include "core/geometry.hpp"
#include "core/sequence.hpp"
#include "tags/tag_family.hpp"
#include "tags/tag_map.hpp"

namespace {

using namespace trainmouse;
namespace fs = std::filesystem;

fs::path sharedData() {
  if (const char* env = std::getenv("TRAINMOUSE_SHARED_DATA")) return env;
  return TRAINMOUSE_SOURCE_DIR "/../shared/data";
}

// --- patterns ---

struct OfficialImages {
  std::string family;
  std::string prefix;  // file name prefix in apriltag-imgs/<family>/
};

TEST(TagPattern, MatchesTheOfficialImagesCellForCell) {
  const fs::path root = sharedData() / "apriltag-imgs";
  if (!fs::exists(root))
    GTEST_SKIP() << root << " is absent (set TRAINMOUSE_SHARED_DATA to the shared data folder)";
  int compared = 0;
  for (const OfficialImages& f :
       {OfficialImages{"tag36h11", "tag36_11_"}, OfficialImages{"tag25h9", "tag25_09_"},
        OfficialImages{"tagStandard41h12", "tag41_12_"}}) {
    for (int id = 0; id < 10; ++id) {
      const fs::path png = root / f.family / fmt::format("{}{:05d}.png", f.prefix, id);
      ASSERT_TRUE(fs::exists(png)) << png;
      const cv::Mat im = cv::imread(png.string(), cv::IMREAD_UNCHANGED);
      ASSERT_FALSE(im.empty()) << png;
      auto pat = sim::tagPattern(f.family, id);
      ASSERT_TRUE(pat) << pat.error().message;
      ASSERT_EQ(im.rows, pat->total_width) << png;
      ASSERT_EQ(im.cols, pat->total_width) << png;
      for (int r = 0; r < im.rows; ++r)
        for (int c = 0; c < im.cols; ++c) {
          const cv::Vec4b px = im.channels() == 4 ? im.at<cv::Vec4b>(r, c) : cv::Vec4b{};
          ASSERT_EQ(im.channels(), 4) << png;
          ASSERT_EQ(px[3], 255) << png << " has a transparent cell";
          const bool white = px[0] > 127;
          EXPECT_EQ(pat->isWhite(r, c), white) << png << " row " << r << " col " << c;
        }
      ++compared;
    }
  }
  EXPECT_EQ(compared, 30);
}

TEST(TagPattern, MatchesTheLibrarysOwnRendering) {
  // The library draws its tags with apriltag_to_image(); ours must agree for every family.
  struct Fam {
    const char* name;
    apriltag_family_t* (*create)();
    void (*destroy)(apriltag_family_t*);
  };
  for (const Fam& f :
       {Fam{"tag36h11", tag36h11_create, tag36h11_destroy},
        Fam{"tagStandard41h12", tagStandard41h12_create, tagStandard41h12_destroy}}) {
    std::unique_ptr<apriltag_family_t, void (*)(apriltag_family_t*)> fam(f.create(), f.destroy);
    for (int id : {0, 1, 7, 100, static_cast<int>(fam->ncodes) - 1}) {
      std::unique_ptr<image_u8_t, void (*)(image_u8_t*)> im(apriltag_to_image(fam.get(), id),
                                                            image_u8_destroy);
      auto pat = sim::tagPattern(f.name, id);
      ASSERT_TRUE(pat) << pat.error().message;
      ASSERT_EQ(im->width, pat->total_width);
      for (int r = 0; r < im->height; ++r)
        for (int c = 0; c < im->width; ++c)
          ASSERT_EQ(pat->isWhite(r, c), im->buf[r * im->stride + c] != 0)
              << f.name << " " << id << " row " << r << " col " << c;
    }
  }
  for (const std::string& family : tags::knownTagFamilies())
    EXPECT_TRUE(sim::tagPattern(family, 0)) << family;
  EXPECT_FALSE(sim::tagPattern("tag36h11", 587));  // the family has 587 codes
  EXPECT_FALSE(sim::tagPattern("tag36h11", -1));
  EXPECT_FALSE(sim::tagPattern("tag99h1", 0));
}

// --- placement ---

TEST(TagScene, PlacesTagsBesideTheTrackAtExactChainages) {
  sim::Curve curve{100.0, 50.0, 100.0, 500.0};
  const sim::Alignment alignment({curve}, -10.0, 500.0);
  sim::TagPlacement p;
  p.first_s_m = 30.0;
  p.spacing_m = 50.0;
  auto map = sim::placeTags(p, alignment, 400.0);
  ASSERT_TRUE(map) << map.error().message;
  ASSERT_EQ(map->size(), 8U);  // 30, 80, ..., 380
  for (std::size_t i = 0; i < map->size(); ++i) {
    const TagMapEntry& t = (*map)[i];
    EXPECT_EQ(t.id, static_cast<std::int64_t>(i));
    EXPECT_DOUBLE_EQ(t.s_m, 30.0 + 50.0 * static_cast<double>(i));
    // Its foot on the centre line is s_m, 3 m to the left, 3 m above the rail plane.
    double s = 0.0, d = 0.0;
    alignment.toTrack(t.e_m, t.n_m, t.s_m + 1.0, s, d);
    EXPECT_NEAR(s, t.s_m, 1e-6);
    EXPECT_NEAR(d, 3.0, 1e-6);
    EXPECT_DOUBLE_EQ(t.u_m, 3.0);
    ASSERT_TRUE(t.track_heading_rad);
    EXPECT_NEAR(*t.track_heading_rad, alignment.at(t.s_m).heading, 1e-12);
    // The face (-z of the tag) looks back along the track and toward it (to the right).
    const Eigen::Vector3d face = -tags::tagToWorld(t).col(2);
    const double h = *t.track_heading_rad;
    const Eigen::Vector3d tangent(std::cos(h), std::sin(h), 0.0),
        left(-std::sin(h), std::cos(h), 0.0);
    EXPECT_NEAR(face.dot(tangent), -std::cos(0.15), 1e-12);
    EXPECT_NEAR(face.dot(left), -std::sin(0.15), 1e-12);
  }
  p.lateral_m = -3.0;
  auto right = sim::placeTags(p, alignment, 100.0);
  ASSERT_TRUE(right);
  EXPECT_NEAR(-tags::tagToWorld(right->front()).col(2).y(), std::sin(0.15), 1e-12);  // to the left
  p.family = "tag99h1";
  EXPECT_FALSE(sim::placeTags(p, alignment, 100.0));
  p.family = "tag16h5";  // 30 codes: not enough for 400 m at 10 m spacing
  p.spacing_m = 10.0;
  auto few = sim::placeTags(p, alignment, 400.0);
  ASSERT_FALSE(few);
  EXPECT_NE(few.error().message.find("ids are 0 .. 29"), std::string::npos) << few.error().message;
}

// --- rendering and detection ---

Config tagConfig() {
  auto cfg = loadConfig(TRAINMOUSE_SOURCE_DIR "/config/trainmouse.yaml");
  EXPECT_TRUE(cfg) << cfg.error().message;
  Config c = cfg ? *cfg : Config{};
  c.simulator.threads = 2;
  return c;
}

sim::Scenario cruise(double speed_mps, double seconds) {
  sim::Scenario s;
  s.name = "test-cruise";
  s.duration_s = seconds;
  s.initial_speed_mps = speed_mps;
  s.drop_probability = 0.0;
  return s;
}

// The README convention, written out here rather than taken from tag_scene.
Eigen::Matrix3d conventionTagToWorld(const TagMapEntry& t) {
  Eigen::Matrix3d T0;
  T0 << 0, 0, 1,  //
      -1, 0, 0,   //
      0, -1, 0;   // z_tag -> east, x_tag -> -north, y_tag -> -up
  return rotationZ(t.yaw_rad) * rotationY(t.pitch_rad) * rotationX(t.roll_rad) * T0;
}

struct Detection {
  int id = 0;
  std::array<Eigen::Vector2d, 4> p;
  double margin = 0.0;
};

std::map<int, Detection> detect(const cv::Mat& image) {
  std::unique_ptr<apriltag_family_t, void (*)(apriltag_family_t*)> fam(tag36h11_create(),
                                                                       tag36h11_destroy);
  std::unique_ptr<apriltag_detector_t, void (*)(apriltag_detector_t*)> td(
      apriltag_detector_create(), apriltag_detector_destroy);
  apriltag_detector_add_family(td.get(), fam.get());
  td->quad_decimate = 1.0f;
  td->quad_sigma = 0.0f;
  td->refine_edges = true;
  td->nthreads = 1;
  EXPECT_EQ(image.type(), CV_8UC1);
  image_u8_t view{image.cols, image.rows, static_cast<int32_t>(image.step[0]),
                  const_cast<std::uint8_t*>(image.ptr<std::uint8_t>(0))};
  zarray_t* raw = apriltag_detector_detect(td.get(), &view);
  std::map<int, Detection> out;
  for (int i = 0; i < zarray_size(raw); ++i) {
    apriltag_detection_t* det = nullptr;
    zarray_get(raw, i, &det);
    Detection d;
    d.id = det->id;
    d.margin = det->decision_margin;
    for (int k = 0; k < 4; ++k) d.p[static_cast<std::size_t>(k)] = {det->p[k][0], det->p[k][1]};
    out[d.id] = d;
  }
  apriltag_detections_destroy(raw);
  return out;
}

// Corners of tag `t` in apriltag's order: tag frame (-s/2, s/2), (s/2, s/2), (s/2, -s/2),
// (-s/2, -s/2), projected by the camera model from the camera's pose.
std::array<Eigen::Vector2d, 4> trueCorners(const TagMapEntry& t, const sim::CameraPose& pose,
                                           const CameraModel& cam) {
  const Eigen::Matrix3d R = conventionTagToWorld(t);
  const Eigen::Vector3d c(t.e_m, t.n_m, t.u_m);
  const double h = 0.5 * t.size_m;
  const std::array<Eigen::Vector2d, 4> tag{{{-h, h}, {h, h}, {h, -h}, {-h, -h}}};
  std::array<Eigen::Vector2d, 4> px;
  for (std::size_t k = 0; k < 4; ++k) {
    const Eigen::Vector3d w = c + R * Eigen::Vector3d(tag[k].x(), tag[k].y(), 0.0);
    px[k] = projectToPixel(cam, pose.R_wc.transpose() * (w - pose.C_w));
  }
  return px;
}

// apriltag's corner coordinates put the centre of pixel (0, 0) at (0.5, 0.5); the camera model
// (OpenCV's convention) puts it at (0, 0). Measured here: the mean offset is printed.
const Eigen::Vector2d kApriltagPixelOffset(0.5, 0.5);
// The detector's own corner scatter on these noisy 8-bit frames (refine_edges on) reaches
// 0.3 px; the renderer's edges are exact to 1/16 px (EdgesAreWhereTheCameraModelProjectsThem).
constexpr double kCornerTolerancePx = 0.35;

struct PassResult {
  int in_view = 0, detected = 0;
  double max_corner_error_px = 0.0;
  Eigen::Vector2d mean_offset = Eigen::Vector2d::Zero();  // detected - true, before correction
};

// Renders frame `frame`, detects, and compares each tag in view at range [r0, r1] m.
PassResult checkFrame(const sim::TagCameraSimulation& sim, std::int64_t frame, double r0, double r1,
                      double render_ms_limit = 0.0) {
  cv::Mat image;
  const auto start = std::chrono::steady_clock::now();
  sim.render(frame, image);
  const double ms =
      std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - start).count();
  if (render_ms_limit > 0.0) {
    std::printf("tag-camera frame %dx%d rendered in %.1f ms\n", image.cols, image.rows, ms);
    EXPECT_LT(ms, render_ms_limit);
  }
  const auto found = detect(image);
  const sim::CameraPose pose = sim.cameraPose(sim.captureTimeS(frame));
  PassResult r;
  for (std::size_t i : sim.tagsInView(frame)) {
    const TagMapEntry& t = sim.tagMap()[i];
    const double range = (Eigen::Vector3d(t.e_m, t.n_m, t.u_m) - pose.C_w).norm();
    if (range < r0 || range > r1) continue;
    ++r.in_view;
    const auto it = found.find(static_cast<int>(t.id));
    EXPECT_NE(it, found.end()) << "tag " << t.id << " at " << range << " m not detected";
    if (it == found.end()) continue;
    ++r.detected;
    const auto truth = trueCorners(t, pose, sim.camera());
    for (std::size_t k = 0; k < 4; ++k) {
      r.mean_offset += it->second.p[k] - truth[k];
      const double e = (it->second.p[k] - kApriltagPixelOffset - truth[k]).norm();
      r.max_corner_error_px = std::max(r.max_corner_error_px, e);
      EXPECT_LT(e, kCornerTolerancePx)
          << "tag " << t.id << " at " << range << " m, corner " << k << ": detected ("
          << it->second.p[k].transpose() << "), true (" << truth[k].transpose() << ")";
    }
  }
  if (r.detected > 0) r.mean_offset /= 4.0 * r.detected;
  // Nothing is detected that is not in the map.
  for (const auto& [id, d] : found) {
    bool known = false;
    for (const auto& t : sim.tagMap()) known = known || t.id == id;
    EXPECT_TRUE(known) << "spurious tag " << id;
  }
  return r;
}

TEST(TagCamera, LibraryDetectsTheTagsWhereTheCameraModelProjectsThem) {
  const Config cfg = tagConfig();
  sim::TagCameraOptions o;
  o.placement.first_s_m = 18.0;
  o.placement.spacing_m = 9.0;
  auto sim = sim::TagCameraSimulation::create(cfg, cruise(0.0, 1.0), o);
  ASSERT_TRUE(sim) << sim.error().message;
  const PassResult r = checkFrame(**sim, 10, 0.0, 60.0, 5000.0);
  std::printf(
      "at rest: %d tags in view at <= 60 m, %d detected, max corner error %.3f px, mean "
      "offset of apriltag's corners (%.3f, %.3f) px\n",
      r.in_view, r.detected, r.max_corner_error_px, r.mean_offset.x(), r.mean_offset.y());
  EXPECT_GE(r.in_view, 4);
  EXPECT_NEAR(r.mean_offset.x(), 0.5, 0.1);
  EXPECT_NEAR(r.mean_offset.y(), 0.5, 0.1);
  EXPECT_EQ(r.detected, r.in_view);
}

TEST(TagCamera, EdgesAreWhereTheCameraModelProjectsThem) {
  // The renderer alone, without the detector: along image rows through a tag's middle the
  // white ring -> black border edge, read from the partial coverage of the pixel that it
  // crosses (no noise, no body motion, at rest), against the edge's projection.
  const Config cfg = tagConfig();
  sim::TagCameraOptions o;
  o.noise = false;
  o.suspension = false;
  o.placement.first_s_m = 18.0;
  auto sim = sim::TagCameraSimulation::create(cfg, cruise(0.0, 1.0), o);
  ASSERT_TRUE(sim) << sim.error().message;
  cv::Mat radiance;
  (*sim)->renderRadiance(0, radiance);
  const TagMapEntry& t = (*sim)->tagMap().front();
  const sim::CameraPose pose = (*sim)->cameraPose(0.0);
  const Eigen::Matrix3d R = conventionTagToWorld(t);
  const Eigen::Vector3d c(t.e_m, t.n_m, t.u_m);
  const Eigen::Matrix3d R_cw = pose.R_wc.transpose();
  const double cell = t.size_m / 8.0, white = 0.85, black = 0.05;
  double worst = 0.0;
  int rows = 0;
  for (double y = -2.5 * cell; y <= 2.5 * cell; y += 0.5 * cell) {
    // Edge point at tag x = -4 cells (left border edge), height y.
    const Eigen::Vector2d e = projectToPixel(
        (*sim)->camera(), R_cw * (c + R * Eigen::Vector3d(-4.0 * cell, y, 0.0) - pose.C_w));
    const int v = static_cast<int>(std::lround(e.y()));
    const int u = static_cast<int>(std::lround(e.x()));
    // The edge is nearly vertical; the row's crossing at the pixel centre's height.
    const Eigen::Vector2d e2 = projectToPixel(
        (*sim)->camera(),
        R_cw * (c + R * Eigen::Vector3d(-4.0 * cell, y + 0.2 * cell, 0.0) - pose.C_w));
    const double x_true = e.x() + (v - e.y()) * (e2.x() - e.x()) / (e2.y() - e.y());
    const float r = radiance.at<float>(v, u);
    const double x_rendered = u - 0.5 + (r - black) / (white - black);  // white on the left
    worst = std::max(worst, std::abs(x_rendered - x_true));
    ++rows;
  }
  std::printf("rendered edge vs projection over %d rows: worst %.4f px\n", rows, worst);
  EXPECT_EQ(rows, 11);
  // 8 x 8 samples: a near-vertical edge's crossing is quantised to 1/8 px in every sample row,
  // so the coverage is exact to 1/16 px.
  EXPECT_LT(worst, 0.5 / o.supersampling + 0.005);
}

TEST(TagCamera, DetectedAt140KmhFrom20To40Metres) {
  Config cfg = tagConfig();
  sim::TagCameraOptions o;
  o.placement.first_s_m = 60.0;
  o.placement.spacing_m = 10.0;
  const double v = 140.0 / 3.6;
  for (double exposure_us : {200.0, 1000.0}) {
    cfg.tags.exposure_us = exposure_us;
    auto sim = sim::TagCameraSimulation::create(cfg, cruise(v, 2.0), o);
    ASSERT_TRUE(sim) << sim.error().message;
    // At 1 s the train is at 38.9 m: the poles at 60, 70, 80 m are 21 .. 41 m ahead.
    const PassResult r = checkFrame(**sim, 30, 20.0, 40.0);
    std::printf(
        "140 km/h, exposure %.0f us (%.1f mm of travel): %d tags at 20 .. 40 m, %d "
        "detected, max corner error %.3f px\n",
        exposure_us, v * exposure_us * 1e-3, r.in_view, r.detected, r.max_corner_error_px);
    EXPECT_GE(r.in_view, 2);
    EXPECT_EQ(r.detected, r.in_view);
  }
}

TEST(TagCamera, MotionBlurSpreadsTheEdges) {
  // The same instant with a long and a short exposure at 140 km/h: the long one is smeared
  // (more intermediate grey values) but only near the tags and poles. Counted above the horizon
  // (the tags stand higher than the camera), where the track bed is not in view.
  Config cfg = tagConfig();
  sim::TagCameraOptions o;
  o.noise = false;
  o.placement.first_s_m = 60.0;
  const auto greys = [&](double exposure_us) {
    cfg.tags.exposure_us = exposure_us;
    auto sim = sim::TagCameraSimulation::create(cfg, cruise(140.0 / 3.6, 2.0), o);
    EXPECT_TRUE(sim);
    cv::Mat radiance;
    (*sim)->renderRadiance(30, radiance);
    int mid = 0;  // between black and white, and not sky
    const CameraModel& cam = cfg.tags.model;
    const int horizon = static_cast<int>(cam.cy() - cam.fy() * std::tan(cam.mount.pitch_rad));
    for (int v = 0; v < horizon - 30; ++v)
      for (int u = 0; u < radiance.cols; ++u) {
        const float r = radiance.at<float>(v, u);
        mid += (r > 0.3f && r < 0.55f) ? 1 : 0;
      }
    return mid;
  };
  const int sharp = greys(1.0), blurred = greys(5000.0);
  std::printf("mid-grey pixels: %d at 1 us, %d at 5 ms\n", sharp, blurred);
  EXPECT_GT(blurred, sharp + sharp / 2);
}

TEST(TagCamera, DeterministicAcrossRunsAndThreadCounts) {
  Config cfg = tagConfig();
  sim::TagCameraOptions o;
  o.placement.first_s_m = 25.0;
  o.placement.spacing_m = 10.0;
  cv::Mat a, b, c;
  cfg.simulator.threads = 1;
  auto one = sim::TagCameraSimulation::create(cfg, cruise(30.0, 1.0), o);
  ASSERT_TRUE(one);
  (*one)->render(5, a);
  (*one)->render(5, b);
  cfg.simulator.threads = 2;
  auto two = sim::TagCameraSimulation::create(cfg, cruise(30.0, 1.0), o);
  ASSERT_TRUE(two);
  (*two)->render(5, c);
  ASSERT_EQ(a.size(), c.size());
  EXPECT_EQ(cv::norm(a, b, cv::NORM_INF), 0.0);
  EXPECT_EQ(cv::norm(a, c, cv::NORM_INF), 0.0);
  // Another seed: other noise, the same scene.
  o.seed = 2;
  auto other = sim::TagCameraSimulation::create(cfg, cruise(30.0, 1.0), o);
  ASSERT_TRUE(other);
  cv::Mat d;
  (*other)->render(5, d);
  EXPECT_GT(cv::norm(a, d, cv::NORM_L1), 0.0);
}

TEST(TagCamera, GroundIsTheTrackCamerasBed) {
  // Below the horizon the tag camera sees the track bed (the one simulate() shares with the track
  // camera): flush and ballasted track differ there; the sky above the horizon does not.
  Config cfg = tagConfig();
  sim::TagCameraOptions o;
  o.noise = false;
  o.suspension = false;
  o.placement.first_s_m = 400.0;  // no tag in view: only sky and ground
  cv::Mat flush, ballasted;
  for (const auto c : {sim::Construction::flush, sim::Construction::ballasted}) {
    sim::Scenario sc = cruise(30.0, 1.0);
    sc.track.construction = c;
    auto sim = sim::TagCameraSimulation::create(cfg, sc, o);
    ASSERT_TRUE(sim) << sim.error().message;
    (*sim)->renderRadiance(0, c == sim::Construction::flush ? flush : ballasted);
  }
  const CameraModel& cam = cfg.tags.model;
  const int horizon = static_cast<int>(cam.cy() - cam.fy() * std::tan(cam.mount.pitch_rad));
  const cv::Rect sky(0, 0, cam.width, horizon - 5),
      ground(0, horizon + 5, cam.width, cam.height - horizon - 5);
  EXPECT_EQ(cv::norm(flush(sky), ballasted(sky), cv::NORM_INF), 0.0);
  EXPECT_GT(cv::norm(flush(ground), ballasted(ground), cv::NORM_L1) / ground.area(), 0.01);
  // The ground is textured (ballast, sleepers, rails), not a smooth gradient.
  cv::Mat dx;
  cv::Sobel(ballasted(ground), dx, CV_32F, 1, 0);
  EXPECT_GT(cv::mean(cv::abs(dx))[0], 0.005);
}

TEST(TagCamera, SameTrainAsTheTrackCamera) {
  Config cfg = tagConfig();
  sim::TrackSimulationOptions to;
  to.texture_image = cv::Mat(64, 64, CV_32FC1, cv::Scalar(0.5));
  sim::Scenario sc = cruise(20.0, 3.0);
  sc.curves.push_back({10.0, 20.0, 30.0, 300.0});
  auto track = sim::TrackSimulation::create(cfg, sc, to);
  ASSERT_TRUE(track);
  sim::TagCameraOptions o;
  auto tags = sim::TagCameraSimulation::create(cfg, sc, o);
  ASSERT_TRUE(tags);
  // Capture times on the same clock: 30 Hz tag frame k is 60 Hz track frame 2k.
  EXPECT_EQ((*tags)->captureTimeNs(15), (*track)->captureTimeNs(30));
  for (double t : {0.0, 0.77, 2.5}) {
    const sim::CameraPose a = (*track)->cameraPose(t);
    const sim::CameraPose b = (*tags)->motion().cameraPose(cfg.track.model.mount, t);
    EXPECT_EQ((a.C_w - b.C_w).norm(), 0.0);
    EXPECT_EQ((a.R_wc - b.R_wc).norm(), 0.0);
    // The tag camera sits where its mount says on that train.
    const sim::VehicleState st = (*track)->stateAt(t);
    const sim::CameraPose tc = (*tags)->cameraPose(t);
    const Eigen::Vector3d in_vehicle = rotationZ(st.track.heading).transpose() *
                                       (tc.C_w - Eigen::Vector3d(st.track.e, st.track.n, 0.0));
    EXPECT_NEAR(in_vehicle.y(), cfg.tags.model.mount.y_m, 1e-9);
    EXPECT_NEAR(in_vehicle.z(), cfg.tags.model.mount.height_m + st.bounce_m, 1e-9);
  }
}

}  // namespace

namespace {

TEST(TagCamera, SimulateWritesTagFramesAndTheTagMapOnlyWhenAsked) {
  Config cfg = tagConfig();
  // A small track camera: this test is about the tags/ output.
  cfg.track.model.width = 160;
  cfg.track.model.height = 128;
  cfg.track.model.K = {175.0, 0.0, 79.5, 0.0, 175.0, 63.5, 0.0, 0.0, 1.0};
  const fs::path root = fs::temp_directory_path() / fmt::format("tm_tagsim_{}", ::getpid());
  fs::remove_all(root);
  sim::TrackSimulationOptions opt;
  opt.texture_image = cv::Mat(64, 64, CV_32FC1, cv::Scalar(0.5));
  const sim::Scenario sc = cruise(20.0, 0.1);

  auto plain = sim::simulate(cfg, sc, opt, root / "plain");
  ASSERT_TRUE(plain) << plain.error().message;
  EXPECT_FALSE(fs::exists(root / "plain" / "tags"));
  EXPECT_FALSE(fs::exists(root / "plain" / "tagmap.csv"));

  opt.tags = sim::TagPlacement{};
  opt.tags->first_s_m = 25.0;
  auto summary = sim::simulate(cfg, sc, opt, root / "tags");
  ASSERT_TRUE(summary) << summary.error().message;
  EXPECT_EQ(summary->tag_frames_written, 4);  // 0.1 s at 30 Hz, both ends
  auto seq = SequenceReader::open(root / "tags");
  ASSERT_TRUE(seq) << seq.error().message;
  ASSERT_TRUE(seq->info().tags);
  EXPECT_EQ(seq->info().tags->K, cfg.tags.model.K);
  ASSERT_EQ(seq->frames(SequenceCamera::Tags).size(), 4U);
  ASSERT_TRUE(seq->tagMap());
  // The tag camera sees the track camera's bed (simulate() shares it): the same one here.
  auto track = sim::TrackSimulation::create(cfg, sc, opt);
  ASSERT_TRUE(track);
  sim::TagCameraOptions to;
  to.placement = *opt.tags;
  to.bed = (*track)->sharedBed();
  auto tags = sim::TagCameraSimulation::create(cfg, sc, to);
  ASSERT_TRUE(tags);
  ASSERT_EQ(seq->tagMap()->size(), (*tags)->tagMap().size());
  for (std::size_t i = 0; i < seq->tagMap()->size(); ++i) {
    const TagMapEntry& a = (*seq->tagMap())[i];
    const TagMapEntry& b = (*tags)->tagMap()[i];
    EXPECT_EQ(a.id, b.id);
    EXPECT_EQ(a.family, "tag36h11");
    EXPECT_DOUBLE_EQ(a.e_m, b.e_m);
    EXPECT_DOUBLE_EQ(a.n_m, b.n_m);
    EXPECT_DOUBLE_EQ(a.yaw_rad, b.yaw_rad);
    ASSERT_TRUE(a.track_heading_rad);
  }
  // The frame on disk is the in-memory render, and its capture time is on the track clock.
  const FrameEntry& f1 = seq->frames(SequenceCamera::Tags)[1];
  EXPECT_EQ(f1.t_ns, seq->frames(SequenceCamera::Track)[2].t_ns);
  auto disk = seq->readFrame(SequenceCamera::Tags, 1);
  ASSERT_TRUE(disk) << disk.error().message;
  cv::Mat mem;
  (*tags)->render(f1.frame, mem);
  EXPECT_EQ(cv::norm(*disk, mem, cv::NORM_INF), 0.0);
  fs::remove_all(root);
}

}  // namespace
