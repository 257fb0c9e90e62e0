// The simulator is the test bed of every estimator, so its geometry is tested against the
// camera model of src/core (an independent path: forward projection, where the renderer casts
// rays backwards through its own corner table), and its output for determinism and validity.
#include <gtest/gtest.h>

#include <cmath>
#include <filesystem>
#include <fstream>
#include <opencv2/imgproc.hpp>
#include <sstream>

#include "camera/sim/simulator.hpp"
#include "core/config.hpp"
#include "core/geometry.hpp"
#include "core/sequence.hpp"

namespace {

using namespace trainmouse;
namespace fs = std::filesystem;

constexpr double kPi = 3.141592653589793;

Config smallConfig(int width, int height, double f) {
  Config cfg;
  cfg.track.model.width = width;
  cfg.track.model.height = height;
  cfg.track.model.K = {f, 0.0, width / 2.0 - 0.5, 0.0, f, height / 2.0 - 0.5, 0.0, 0.0, 1.0};
  cfg.simulator.threads = 2;
  return cfg;
}

sim::Scenario standstill(double seconds = 1.0) {
  sim::Scenario s;
  s.name = "test-standstill";
  s.duration_s = seconds;
  s.drop_probability = 0.0;
  return s;
}

// A texture of Gaussian blobs, one per tile, centred on the texel corner (512, 512); elongated
// along the track so that each blob covers a few pixels of the image even far ahead (a centroid
// of a blob smaller than a pixel is biased toward the pixel centre, whatever the renderer).
constexpr double kBlobSigmaS = 24.0, kBlobSigmaD = 8.0;  // texels
constexpr double kBackground = 0.2, kBlobPeak = 0.6;

double blob(double ds_texels, double dd_texels) {
  return kBlobPeak * std::exp(-0.5 * (ds_texels * ds_texels / (kBlobSigmaS * kBlobSigmaS) +
                                      dd_texels * dd_texels / (kBlobSigmaD * kBlobSigmaD)));
}

cv::Mat blobTexture() {
  cv::Mat t(1024, 1024, CV_32FC1);  // column: along the track (s), row: across (d)
  for (int y = 0; y < t.rows; ++y)
    for (int x = 0; x < t.cols; ++x)
      t.at<float>(y, x) = static_cast<float>(kBackground + blob(x + 0.5 - 512.0, y + 0.5 - 512.0));
  return t;
}

sim::TrackSimulationOptions plainOptions(cv::Mat texture) {
  sim::TrackSimulationOptions o;
  o.texture_image = std::move(texture);
  o.vary_tiles = false;
  o.sleepers = false;
  o.rails = false;
  o.suspension = false;
  o.noise = false;
  return o;
}

Eigen::Vector2d projectGround(const CameraModel& cam, double s, double d) {
  const Eigen::Matrix3d R = cameraToVehicle(cam.mount);
  const Eigen::Vector3d p_cam =
      R.transpose() * (Eigen::Vector3d(s, d, 0.0) - cameraCentreInVehicle(cam.mount));
  return projectToPixel(cam, p_cam);
}

// Where the centroid of the blob's image must be, by forward projection of the ground (the
// renderer works backwards, from pixels to the ground): the mean of the projected points,
// weighted by the blob and by the image area of each ground element.
Eigen::Vector2d expectedCentroid(const CameraModel& cam, double s0, double d0, double texel) {
  Eigen::Vector2d sum(0.0, 0.0);
  double weight = 0.0;
  const double h = 1e-4;
  for (int i = -48; i <= 48; ++i) {
    for (int j = -48; j <= 48; ++j) {
      const double ds = i * kBlobSigmaS / 12.0, dd = j * kBlobSigmaD / 12.0;
      const double s = s0 + ds * texel, d = d0 + dd * texel;
      const Eigen::Vector2d p = projectGround(cam, s, d);
      const Eigen::Vector2d ps = (projectGround(cam, s + h, d) - p) / h;
      const Eigen::Vector2d pd = (projectGround(cam, s, d + h) - p) / h;
      const double w = blob(ds, dd) * std::abs(ps.x() * pd.y() - ps.y() * pd.x());
      sum += w * p;
      weight += w;
    }
  }
  return sum / weight;
}

Eigen::Vector2d blobCentroid(const cv::Mat& radiance, const Eigen::Vector2d& guess, int half_u,
                             int half_v) {
  double sw = 0.0, su = 0.0, sv = 0.0;
  const int u0 = static_cast<int>(std::lround(guess.x()));
  const int v0 = static_cast<int>(std::lround(guess.y()));
  for (int v = v0 - half_v; v <= v0 + half_v; ++v)
    for (int u = u0 - half_u; u <= u0 + half_u; ++u) {
      const double w = radiance.at<float>(v, u) - kBackground;
      sw += w;
      su += w * u;
      sv += w * v;
    }
  return {su / sw, sv / sw};
}

void checkBlobsProjectExactly(Config cfg) {
  const double texel = 0.002;  // one tile: 2.048 m
  cfg.simulator.texture_m_per_px = texel;
  auto sim = sim::TrackSimulation::create(cfg, standstill(), plainOptions(blobTexture()));
  ASSERT_TRUE(sim) << sim.error().message;
  cv::Mat radiance;
  (*sim)->renderRadiance(0, radiance);
  const CameraModel& cam = cfg.track.model;
  int checked = 0;
  for (int i = 2; i <= 6; ++i) {
    for (int j = -1; j <= 0; ++j) {
      const double s = 1.024 + 2.048 * i, d = 1.024 + 2.048 * j;
      const Eigen::Vector2d centre = projectGround(cam, s, d);
      const Eigen::Vector2d ps = projectGround(cam, s + 4.0 * kBlobSigmaS * texel, d) - centre;
      const Eigen::Vector2d pd = projectGround(cam, s, d + 4.0 * kBlobSigmaD * texel) - centre;
      const int half_u = static_cast<int>(std::ceil(std::abs(ps.x()) + std::abs(pd.x()))) + 2;
      const int half_v = static_cast<int>(std::ceil(std::abs(ps.y()) + std::abs(pd.y()))) + 2;
      if (centre.x() < half_u || centre.y() < half_v || centre.x() > cam.width - 1 - half_u ||
          centre.y() > cam.height - 1 - half_v)
        continue;
      const Eigen::Vector2d expected = expectedCentroid(cam, s, d, texel);
      const Eigen::Vector2d c = blobCentroid(radiance, centre, half_u, half_v);
      EXPECT_NEAR(c.x(), expected.x(), 0.05) << "blob at s=" << s << " d=" << d;
      EXPECT_NEAR(c.y(), expected.y(), 0.05) << "blob at s=" << s << " d=" << d;
      // The perspective bias of a centroid is small: the blob's centre projects close by.
      EXPECT_NEAR((expected - centre).norm(), 0.0, 0.5);
      ++checked;
    }
  }
  EXPECT_GE(checked, 6);
}

TEST(SimulatorGeometry, GroundPointProjectsWherePinholeModelSays) {
  checkBlobsProjectExactly(smallConfig(640, 512, 1400.0));
}

TEST(SimulatorGeometry, GroundPointProjectsExactlyWithLensDistortion) {
  Config cfg = smallConfig(640, 512, 1400.0);
  cfg.track.model.distortion = {-0.12, 0.05, 0.0004, -0.0003, 0.0};
  cfg.track.model.mount.roll_rad = 0.01;
  cfg.track.model.mount.yaw_rad = -0.02;
  cfg.track.model.mount.y_m = 0.3;
  checkBlobsProjectExactly(cfg);
}

// Period in pixels of a sinusoidal profile, from its zero crossings.
double profilePeriod(const std::vector<double>& p) {
  double mean = 0.0;
  for (double v : p) mean += v;
  mean /= static_cast<double>(p.size());
  std::vector<double> crossings;
  for (std::size_t i = 0; i + 1 < p.size(); ++i) {
    const double a = p[i] - mean, b = p[i + 1] - mean;
    if ((a < 0.0) != (b < 0.0)) crossings.push_back(static_cast<double>(i) + a / (a - b));
  }
  if (crossings.size() < 3) return 0.0;
  return 2.0 * (crossings.back() - crossings.front()) / static_cast<double>(crossings.size() - 1);
}

TEST(SimulatorGeometry, StraightDownCameraReproducesTextureScale) {
  // Stripes across the track with a period of 32 texels = 64 mm.
  cv::Mat stripes(1024, 1024, CV_32FC1);
  for (int y = 0; y < 1024; ++y)
    for (int x = 0; x < 1024; ++x)
      stripes.at<float>(y, x) =
          static_cast<float>(0.5 + 0.3 * std::sin(2.0 * kPi * (x + 0.5) / 32.0));
  for (const double height : {2.0, 3.0}) {
    Config cfg = smallConfig(256, 512, 1000.0);
    cfg.track.model.mount.pitch_rad = kPi / 2.0;
    cfg.track.model.mount.height_m = height;
    auto sim = sim::TrackSimulation::create(cfg, standstill(), plainOptions(stripes));
    ASSERT_TRUE(sim) << sim.error().message;
    cv::Mat radiance;
    (*sim)->renderRadiance(0, radiance);
    std::vector<double> profile(static_cast<std::size_t>(radiance.rows), 0.0);
    for (int v = 0; v < radiance.rows; ++v)
      for (int u = 0; u < radiance.cols; ++u)
        profile[static_cast<std::size_t>(v)] += radiance.at<float>(v, u);
    // Ground sampling distance L / f: 64 mm of stripe period -> 64 mm / (L / f) pixels.
    const double expected = 0.064 / (height / 1000.0);
    EXPECT_NEAR(profilePeriod(profile), expected, expected * 2e-4) << "height " << height;
  }
}

TEST(SimulatorGeometry, StraightDownCameraShowsTheTextureItself) {
  // GSD = texel size: the image is the texture, mirrored into camera axes (image up = forward,
  // image right = vehicle right), up to the small blur of area sampling.
  cv::Mat texture = sim::makeProceduralBallast(7, 1024, 0.002);
  Config cfg = smallConfig(256, 256, 1000.0);
  cfg.track.model.mount.pitch_rad = kPi / 2.0;
  cfg.track.model.mount.height_m = 2.0;
  auto sim = sim::TrackSimulation::create(cfg, standstill(), plainOptions(texture));
  ASSERT_TRUE(sim) << sim.error().message;
  cv::Mat radiance;
  (*sim)->renderRadiance(0, radiance);
  // Pixel (u, v) sees ground s = (cy - v) * 2 mm, d = (cx - u) * 2 mm: texel column
  // (127 - v) and row (127 - u), modulo 1024.
  auto ncc = [&](int du, int dv) {
    cv::Mat e(256, 256, CV_32FC1);
    for (int v = 0; v < 256; ++v)
      for (int u = 0; u < 256; ++u)
        e.at<float>(v, u) =
            texture.at<float>((127 - u - du + 2048) % 1024, (127 - v - dv + 2048) % 1024);
    cv::Mat a = radiance - cv::mean(radiance)[0], b = e - cv::mean(e)[0];
    return a.dot(b) / std::sqrt(a.dot(a) * b.dot(b));
  };
  const double best = ncc(0, 0);
  EXPECT_GT(best, 0.97);
  for (const auto& [du, dv] : {std::pair{1, 0}, {-1, 0}, {0, 1}, {0, -1}})
    EXPECT_LT(ncc(du, dv), best - 0.02) << "shifted by " << du << ", " << dv;
}

TEST(SimulatorTrackBed, ProceduralBallastIsSeamlessAndSeeded) {
  const cv::Mat t = sim::makeProceduralBallast(3, 512, 0.002);
  // Across the wrap-around edge the texture changes no more than between neighbouring columns.
  auto columnStep = [&](int a, int b) {
    double sum = 0.0;
    for (int y = 0; y < t.rows; ++y) sum += std::abs(t.at<float>(y, a) - t.at<float>(y, b));
    return sum / t.rows;
  };
  double inside = 0.0;
  for (int x = 0; x + 1 < t.cols; ++x) inside += columnStep(x, x + 1);
  inside /= t.cols - 1;
  EXPECT_LT(columnStep(t.cols - 1, 0), 2.0 * inside);
  EXPECT_GT(cv::norm(t, sim::makeProceduralBallast(4, 512, 0.002), cv::NORM_L1), 1000.0);
  EXPECT_EQ(cv::norm(t, sim::makeProceduralBallast(3, 512, 0.002), cv::NORM_L1), 0.0);
  // Stones of 30-60 mm: the autocorrelation falls to a half within about a stone radius.
  cv::Mat z = t - cv::mean(t)[0];
  auto corr = [&](int lag) {
    cv::Mat a = z(cv::Rect(0, 0, z.cols - lag, z.rows)),
            b = z(cv::Rect(lag, 0, z.cols - lag, z.rows));
    return a.dot(b) / std::sqrt(a.dot(a) * b.dot(b));
  };
  int half = 1;
  while (corr(half) > 0.5) ++half;
  EXPECT_GE(half * 0.002, 0.004);
  EXPECT_LE(half * 0.002, 0.03);
}

TEST(SimulatorTrackBed, TilesAreVariedWithoutExactRepetition) {
  const cv::Mat t = sim::makeProceduralBallast(3, 256, 0.002);
  sim::TrackBedParams p;
  p.sleepers = p.rails = false;
  const double tile = 256 * 0.002;
  const sim::TrackBed varied(t, 9, p);
  p.vary_tiles = false;
  const sim::TrackBed plain(t, 9, p);
  int same_varied = 0, same_plain = 0, n = 0;
  for (double s = 0.013; s < tile; s += 0.0171) {
    for (double d = 2.1; d < 2.1 + tile; d += 0.0233) {
      const sim::Footprint f = varied.footprint(0.0005, 0.0005);
      for (int k = 1; k <= 4; ++k) {
        same_varied += varied.reflectance(s, d, f) == varied.reflectance(s + k * tile, d, f);
        same_plain += plain.reflectance(s, d, f) == plain.reflectance(s + k * tile, d, f);
        ++n;
      }
    }
  }
  EXPECT_EQ(same_plain, n) << "without variation the texture repeats every tile";
  EXPECT_LT(same_varied, n / 50) << "with variation no tile repeats another";
}

sim::Scenario cutScenario(const std::string& name, std::int64_t frames) {
  auto s = sim::builtinScenario(name);
  EXPECT_TRUE(s) << s.error().message;
  EXPECT_TRUE(sim::applyOverrides(
      *s, {std::nullopt, std::nullopt, frames, std::nullopt, std::nullopt, std::nullopt}, 60.0));
  return *s;
}

std::string fileBytes(const fs::path& p) {
  std::ifstream in(p, std::ios::binary);
  std::stringstream ss;
  ss << in.rdbuf();
  return ss.str();
}

std::string sequenceBytes(const fs::path& dir) {
  std::vector<fs::path> files;
  for (const auto& e : fs::recursive_directory_iterator(dir))
    if (e.is_regular_file()) files.push_back(e.path());
  std::sort(files.begin(), files.end());
  std::string all;
  for (const auto& f : files) all += fs::relative(f, dir).string() + "\n" + fileBytes(f);
  return all;
}

class SimulatorOutput : public ::testing::Test {
 protected:
  void SetUp() override {
    root_ = fs::temp_directory_path() /
            ("trainmouse-test-" +
             std::string(::testing::UnitTest::GetInstance()->current_test_info()->name()));
    fs::remove_all(root_);
    fs::create_directories(root_);
  }
  void TearDown() override { fs::remove_all(root_); }
  fs::path root_;
};

TEST_F(SimulatorOutput, SameSeedGivesByteIdenticalSequencesWhateverTheThreadCount) {
  Config one = smallConfig(320, 256, 700.0);
  one.simulator.threads = 1;
  Config two = one;
  two.simulator.threads = 2;
  const auto scenario = cutScenario("cruise-80", 4);
  sim::TrackSimulationOptions opt;
  opt.seed = 42;
  ASSERT_TRUE(sim::simulate(one, scenario, opt, root_ / "a"));
  ASSERT_TRUE(sim::simulate(two, scenario, opt, root_ / "b"));
  opt.seed = 43;
  ASSERT_TRUE(sim::simulate(two, scenario, opt, root_ / "c"));
  const std::string a = sequenceBytes(root_ / "a");
  EXPECT_EQ(a, sequenceBytes(root_ / "b"));
  EXPECT_NE(a, sequenceBytes(root_ / "c"));
}

TEST_F(SimulatorOutput, ValidateAcceptsWhatSimulateWrites) {
  Config cfg = smallConfig(320, 256, 700.0);
  auto scenario = cutScenario("standstill-start", 12);
  scenario.drop_probability = 0.25;
  auto summary = sim::simulate(cfg, scenario, {}, root_ / "seq");
  ASSERT_TRUE(summary) << summary.error().message;
  EXPECT_GT(summary->frames_dropped, 0);
  auto v = validateSequence(root_ / "seq");
  ASSERT_TRUE(v) << v.error().message;
  EXPECT_EQ(static_cast<std::int64_t>(v->track_frames), summary->frames_written);
  EXPECT_EQ(static_cast<std::int64_t>(v->dropped_frames), summary->frames_dropped);
  EXPECT_TRUE(v->has_ground_truth);
  auto reader = SequenceReader::open(root_ / "seq");
  ASSERT_TRUE(reader);
  EXPECT_EQ(reader->info().track.bit_depth, 10);
  EXPECT_EQ(reader->groundTruth()->extra_columns, sim::groundTruthExtraColumns());
  auto frame = reader->readFrame(SequenceCamera::Track, 0);
  ASSERT_TRUE(frame);
  double lo = 0.0, hi = 0.0;
  cv::minMaxLoc(*frame, &lo, &hi);
  EXPECT_GT(hi - lo, 200.0) << "a textured, exposed image";
  EXPECT_LE(hi, 1023.0);
}

TEST_F(SimulatorOutput, ACutFromTheMiddleKeepsScenarioTimeAndFrameNumbers) {
  Config cfg = smallConfig(160, 128, 350.0);
  auto s = *sim::builtinScenario("brake-140-0");
  ASSERT_TRUE(
      sim::applyOverrides(s, {std::nullopt, 20.0, 5, std::nullopt, 0.0, std::nullopt}, 60.0));
  ASSERT_TRUE(sim::simulate(cfg, s, {}, root_ / "cut"));
  auto r = SequenceReader::open(root_ / "cut");
  ASSERT_TRUE(r) << r.error().message;
  const auto& frames = r->frames(SequenceCamera::Track);
  ASSERT_EQ(frames.size(), 5u);
  EXPECT_EQ(frames.front().frame, 1200);
  EXPECT_EQ(frames.back().frame, 1204);
  const auto& gt = r->groundTruth()->rows.front();
  EXPECT_EQ(gt.s_m, sim::motionAt(s, 20.0).s_m);
  EXPECT_NEAR(gt.v_mps, 140.0 / 3.6 - 17.0, 1e-9);
}

TEST_F(SimulatorOutput, EveryScenarioRenders) {
  Config cfg = smallConfig(160, 128, 350.0);
  for (const auto& name : sim::scenarioNames()) {
    auto s = cutScenario(name, 2);
    auto summary = sim::simulate(cfg, s, {}, root_ / name);
    ASSERT_TRUE(summary) << name << ": " << summary.error().message;
    EXPECT_GE(summary->frames_written, 1) << name;
  }
}

TEST(SimulatorScenario, UnknownScenarioAndBadOverridesAreRejected) {
  auto s = sim::builtinScenario("cruise-800");
  ASSERT_FALSE(s);
  EXPECT_NE(s.error().message.find("cruise-80"), std::string::npos) << "lists the known ones";
  auto c = *sim::builtinScenario("cruise-80");
  EXPECT_FALSE(sim::applyOverrides(
      c, {-1.0, std::nullopt, std::nullopt, std::nullopt, std::nullopt, std::nullopt}, 60.0));
  EXPECT_FALSE(sim::applyOverrides(
      c, {std::nullopt, std::nullopt, 0, std::nullopt, std::nullopt, std::nullopt}, 60.0));
  EXPECT_FALSE(sim::applyOverrides(
      c, {std::nullopt, std::nullopt, std::nullopt, 500.0, std::nullopt, std::nullopt}, 60.0));
  EXPECT_FALSE(sim::applyOverrides(
      c, {std::nullopt, std::nullopt, std::nullopt, std::nullopt, 1.0, std::nullopt}, 60.0));
  EXPECT_FALSE(sim::applyOverrides(
      c, {std::nullopt, 45.0, std::nullopt, std::nullopt, std::nullopt, std::nullopt}, 60.0))
      << "start beyond the end of cruise-80";
}

TEST(SimulatorMotion, SpeedProfilesAreIntegratedExactly) {
  auto st = *sim::builtinScenario("standstill-start");
  EXPECT_EQ(sim::motionAt(st, 4.9).v_mps, 0.0);
  EXPECT_EQ(sim::motionAt(st, 4.9).s_m, 0.0);
  EXPECT_NEAR(sim::motionAt(st, 15.0).v_mps, 5.0, 1e-12);
  EXPECT_NEAR(sim::motionAt(st, 15.0).s_m, 0.5 * 0.5 * 100.0, 1e-9);
  EXPECT_NEAR(sim::motionAt(st, 40.0).v_mps, 40.0 / 3.6, 1e-12);

  auto br = *sim::builtinScenario("brake-140-0");
  const double v0 = 140.0 / 3.6;
  EXPECT_NEAR(sim::motionAt(br, 2.0).s_m, 2.0 * v0, 1e-9);
  const auto rest = sim::motionAt(br, br.duration_s);
  EXPECT_EQ(rest.v_mps, 0.0);
  EXPECT_NEAR(rest.s_m, 3.0 * v0 + v0 * v0 / 2.0, 1e-6) << "stopping distance v^2 / 2a";
  EXPECT_EQ(sim::motionAt(br, br.duration_s - 1.0).v_mps, 0.0) << "stays at rest";
}

TEST(SimulatorMotion, CurveGeometryIsAClothoidArcClothoid) {
  const sim::Curve c{100.0, 80.0, 560.0, 800.0};
  sim::Alignment al({c}, -50.0, 1200.0);
  EXPECT_NEAR(al.at(50.0).heading, 0.0, 1e-15);
  EXPECT_NEAR(al.at(100.0 + 80.0).heading, 80.0 / (2.0 * 800.0), 1e-9);
  EXPECT_NEAR(al.at(100.0 + 80.0 + 560.0 + 80.0 + 10.0).heading, (560.0 + 80.0) / 800.0, 1e-9);
  // On the arc, points keep their distance to the centre of the circle.
  const auto p0 = al.at(300.0);
  const double ce = p0.e - 800.0 * std::sin(p0.heading), cn = p0.n + 800.0 * std::cos(p0.heading);
  for (double s = 200.0; s < 720.0; s += 37.0) {
    const auto p = al.at(s);
    EXPECT_NEAR(std::hypot(p.e - ce, p.n - cn), 800.0, 1e-4) << "s=" << s;
  }
  // Track coordinates invert the alignment.
  for (double s : {20.0, 150.0, 400.0, 760.0}) {
    const auto p = al.at(s);
    const double d = 1.7;
    double s2 = 0.0, d2 = 0.0;
    al.toTrack(p.e - d * std::sin(p.heading), p.n + d * std::cos(p.heading), s + 3.0, s2, d2);
    EXPECT_NEAR(s2, s, 1e-7);
    EXPECT_NEAR(d2, d, 1e-7);
  }
}

TEST(SimulatorMotion, GroundTruthSpeedIsTheDerivativeOfDistance) {
  Config cfg = smallConfig(160, 128, 350.0);
  auto s = *sim::builtinScenario("accel-0-160");
  auto sim = sim::TrackSimulation::create(cfg, s, {});
  ASSERT_TRUE(sim);
  for (std::int64_t k = 100; k < 2500; k += 400) {
    const auto a = (*sim)->groundTruth(k), b = (*sim)->groundTruth(k + 1);
    const double dt = static_cast<double>(b.t_ns - a.t_ns) * 1e-9;
    EXPECT_NEAR((b.s_m - a.s_m) / dt, 0.5 * (a.v_mps + b.v_mps), 1e-6);
  }
  const auto curve = sim::TrackSimulation::create(cfg, *sim::builtinScenario("curve-r800"), {});
  const auto g = (*curve)->groundTruth(60 * 15);  // on the arc
  EXPECT_NEAR(g.yaw_rate_rps, g.v_mps / 800.0, 1e-9);
}

TEST(SimulatorScene, PassingTrainOccludesTheSideButNotTheTrackBed) {
  Config cfg = smallConfig(320, 256, 350.0);
  auto with = *sim::builtinScenario("occlusion-80");
  auto without = with;
  without.passing_trains.clear();
  auto a = sim::TrackSimulation::create(cfg, with, {});
  auto b = sim::TrackSimulation::create(cfg, without, {});
  ASSERT_TRUE(a && b);
  // Oncoming train: front 160 m ahead at 6 s, closing at 180 km/h: beside us from about 9 s.
  const std::int64_t k = 60 * 9;
  cv::Mat ra, rb;
  (*a)->renderRadiance(k, ra);
  (*b)->renderRadiance(k, rb);
  cv::Mat diff = cv::abs(ra - rb);
  // Upper left quarter: the side of the train. Bottom centre: the track bed ahead.
  const double side = cv::mean(diff(cv::Rect(0, 0, 160, 128)))[0];
  const double bed = cv::mean(diff(cv::Rect(120, 200, 80, 56)))[0];
  EXPECT_GT(side, 0.05);
  EXPECT_EQ(bed, 0.0);
}

TEST(SimulatorScene, TunnelDarkensTheImage) {
  Config cfg = smallConfig(160, 128, 175.0);
  auto s = *sim::builtinScenario("tunnel-100");
  auto sim = sim::TrackSimulation::create(cfg, s, {});
  ASSERT_TRUE(sim);
  cv::Mat outside, inside;
  (*sim)->render(60 * 5, outside);  // s = 139 m
  (*sim)->render(60 * 18, inside);  // s = 500 m
  const double ratio = cv::mean(inside(cv::Rect(0, 64, 160, 64)))[0] /
                       cv::mean(outside(cv::Rect(0, 64, 160, 64)))[0];
  EXPECT_NEAR(ratio, 0.22, 0.05);
}

}  // namespace
