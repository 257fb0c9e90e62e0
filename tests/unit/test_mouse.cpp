// The Train Mouse: rectifier geometry, rail pose, keyframe correlator and odometer.
#include <gtest/gtest.h>

#include <cmath>
#include <cstring>
#include <opencv2/imgproc.hpp>
#include <optional>

#include "camera/sim/random.hpp"
#include "camera/sim/simulator.hpp"
#include "core/config.hpp"
#include "mouse/keyframe_correlator.hpp"
#include "mouse/rectifier.hpp"
#include "mouse/track_odometer.hpp"
#include "mouse/track_pose.hpp"

namespace trainmouse::mouse {
namespace {

Config defaultConfig() {
  auto cfg = loadConfig(TRAINMOUSE_SOURCE_DIR "/config/trainmouse.yaml");
  EXPECT_TRUE(cfg) << cfg.error().message;
  return *cfg;
}

// The default camera at half resolution: four times faster to render, same geometry.
Config smallCameraConfig() {
  Config c = defaultConfig();
  c.track.model.width = 640;
  c.track.model.height = 512;
  c.track.model.K = {700, 0, 320, 0, 700, 256, 0, 0, 1};
  c.simulator.threads = 2;
  return c;
}

// A seeded, smooth random texture: the kind of ballast the correlator sees in its top view. It
// is blurred circularly (in the Fourier domain), so that it is periodic and a Fourier phase shift
// of it is an exact sub-pixel translation, without ringing from the image borders.
cv::Mat texture(int rows, int cols, std::uint64_t seed, double blur = 1.2) {
  cv::Mat t(rows, cols, CV_32FC1);
  for (int r = 0; r < rows; ++r)
    for (int c = 0; c < cols; ++c)
      t.at<float>(r, c) = static_cast<float>(
          150.0 * sim::gaussian(sim::hashKey(seed, static_cast<std::uint64_t>(r * cols + c))));
  cv::Mat spectrum;
  cv::dft(t, spectrum, cv::DFT_COMPLEX_OUTPUT);
  for (int r = 0; r < rows; ++r)
    for (int c = 0; c < cols; ++c) {
      const double fr = (r <= rows / 2 ? r : r - rows) / double(rows);
      const double fc = (c <= cols / 2 ? c : c - cols) / double(cols);
      // A Gaussian blur of `blur` pixels, with the gain that keeps the contrast at ~150 DN.
      const double h =
          3.0 * blur * std::exp(-2.0 * M_PI * M_PI * blur * blur * (fr * fr + fc * fc));
      spectrum.at<cv::Vec2f>(r, c) *= static_cast<float>(h);
    }
  cv::Mat out;
  cv::dft(spectrum, out, cv::DFT_INVERSE | cv::DFT_REAL_OUTPUT | cv::DFT_SCALE);
  return out + 400.0;
}

// `src` moved by (dx, dy) pixels (positive: to larger columns / rows), by Fourier phase, so the
// sub-pixel shift is exact for the band-limited texture.
cv::Mat shifted(const cv::Mat& src, double dx, double dy) {
  cv::Mat spectrum;
  cv::dft(src, spectrum, cv::DFT_COMPLEX_OUTPUT);
  for (int r = 0; r < src.rows; ++r)
    for (int c = 0; c < src.cols; ++c) {
      const double fr = (r <= src.rows / 2 ? r : r - src.rows) / double(src.rows);
      const double fc = (c <= src.cols / 2 ? c : c - src.cols) / double(src.cols);
      const double phase = -2.0 * M_PI * (fr * dy + fc * dx);
      auto& z = spectrum.at<cv::Vec2f>(r, c);
      const double re = z[0] * std::cos(phase) - z[1] * std::sin(phase);
      const double im = z[0] * std::sin(phase) + z[1] * std::cos(phase);
      z = cv::Vec2f(static_cast<float>(re), static_cast<float>(im));
    }
  cv::Mat out;
  cv::dft(spectrum, out, cv::DFT_INVERSE | cv::DFT_REAL_OUTPUT | cv::DFT_SCALE);
  return out;
}

TopViewGeometry squareGeometry(int rows, int cols) {
  TopViewGeometry g;
  g.rows = rows;
  g.cols = cols;
  g.gsd_m = 0.01;
  g.ahead_max_m = 3.5 + rows * g.gsd_m;
  g.half_width_m = 0.5 * cols * g.gsd_m;
  return g;
}

MouseParams smallTemplate() {
  MouseParams p;
  p.template_length_m = 1.2;
  p.template_width_m = 1.2;
  return p;
}

TEST(TopViewGeometry, PixelAndGroundRoundTrip) {
  const TopViewGeometry g = squareGeometry(600, 300);
  const Eigen::Vector2d xy = g.pixelToGround(12.25, 100.5);
  EXPECT_NEAR((g.groundToPixel(xy) - Eigen::Vector2d(12.25, 100.5)).norm(), 0.0, 1e-9);
  const Eigen::Vector3d h = g.pixelToGroundMatrix() * Eigen::Vector3d(12.25, 100.5, 1.0);
  EXPECT_NEAR((h.head<2>() - xy).norm(), 0.0, 1e-12);
  // Row 0 is the far edge, column 0 the left edge.
  EXPECT_GT(g.pixelToGround(0, 0).x(), g.pixelToGround(0, 10).x());
  EXPECT_GT(g.pixelToGround(0, 0).y(), g.pixelToGround(10, 0).y());
}

TEST(Rectifier, GroundDotLandsOnItsTopViewPixel) {
  const Config cfg = defaultConfig();
  auto rect = Rectifier::create(cfg.track.model, cfg.rectified);
  ASSERT_TRUE(rect) << rect.error().message;
  const CameraModel& cam = cfg.track.model;
  const TopViewGeometry& g = rect->geometry();
  EXPECT_EQ(g.cols, 300);
  EXPECT_EQ(g.rows, 600);
  // A bright dot on the ground, 6.2 m ahead and 0.4 m to the right.
  const Eigen::Vector3d P(6.2, -0.4, 0.0);
  const Eigen::Vector3d pc =
      cameraToVehicle(cam.mount).transpose() * (P - cameraCentreInVehicle(cam.mount));
  const Eigen::Vector2d px = projectToPixel(cam, pc);
  cv::Mat raw(cam.height, cam.width, CV_16UC1, cv::Scalar(0));
  cv::circle(raw, cv::Point(int(std::lround(px.x())), int(std::lround(px.y()))), 3,
             cv::Scalar(1000), cv::FILLED);
  cv::Mat top;
  rect->rectify(raw, top);
  ASSERT_EQ(top.type(), CV_32FC1);
  cv::Point at;
  cv::minMaxLoc(top, nullptr, nullptr, nullptr, &at);
  const Eigen::Vector2d expect = g.groundToPixel(P.head<2>());
  EXPECT_NEAR(at.x, expect.x(), 2.0);
  EXPECT_NEAR(at.y, expect.y(), 2.0);
}

TEST(Rectifier, RegionOutsideTheImageIsAnError) {
  Config cfg = defaultConfig();
  cfg.rectified.lateral_half_width_m = 4.0;  // too wide to be seen at 3.5 m
  auto rect = Rectifier::create(cfg.track.model, cfg.rectified);
  ASSERT_FALSE(rect);
  EXPECT_NE(rect.error().message.find("outside the track camera's image"), std::string::npos)
      << rect.error().message;
}

TEST(TopViewToGround, MapsThroughTheActualPose) {
  const Config cfg = defaultConfig();
  auto rect = Rectifier::create(cfg.track.model, cfg.rectified);
  ASSERT_TRUE(rect);
  const TopViewGeometry& g = rect->geometry();
  const Mount nominal = cfg.track.model.mount;
  EXPECT_TRUE(topViewToGround(g, nominal, nominal).isApprox(g.pixelToGroundMatrix(), 1e-12));
  Mount actual = nominal;
  actual.pitch_rad += 0.003;
  actual.height_m += 0.004;
  // A ground point seen by the actual camera lands on some top-view pixel of the nominal table;
  // the homography must bring that pixel back to the point.
  const Eigen::Vector3d P(7.0, 0.3, 0.0);
  const Eigen::Vector3d pc =
      cameraToVehicle(actual).transpose() * (P - cameraCentreInVehicle(actual));
  const Eigen::Vector3d ray_nominal = cameraToVehicle(nominal) * (pc / pc.z());
  const Eigen::Vector3d C = cameraCentreInVehicle(nominal);
  const Eigen::Vector3d G = C - C.z() / ray_nominal.z() * ray_nominal;  // nominal ground
  const Eigen::Vector2d top_px = g.groundToPixel(G.head<2>());
  const Eigen::Vector3d back =
      topViewToGround(g, nominal, actual) * Eigen::Vector3d(top_px.x(), top_px.y(), 1.0);
  EXPECT_NEAR(back.x() / back.z(), P.x(), 1e-9);
  EXPECT_NEAR(back.y() / back.z(), P.y(), 1e-9);
  // The pitch moved the nominal view by centimetres: the correction is not a no-op.
  EXPECT_GT((G.head<2>() - P.head<2>()).norm(), 0.05);
}

class CorrelatorShift : public ::testing::TestWithParam<Refinement> {};

TEST_P(CorrelatorShift, RecoversKnownSubPixelShifts) {
  const TopViewGeometry g = squareGeometry(256, 200);
  auto corr = KeyframeCorrelator::create(g, smallTemplate(), GetParam());
  ASSERT_TRUE(corr) << corr.error().message;
  const cv::Mat a = texture(g.rows, g.cols, 7);
  const Eigen::Matrix3d M = g.pixelToGroundMatrix();
  ASSERT_TRUE(corr->setKeyframe(a, M, TemplatePlace::Middle));
  // The paper's estimator is one linearised step from the integer match: a few tenths of a pixel.
  const double tol = GetParam() == Refinement::LucasKanade ? 0.01 : 0.3;
  for (const auto& [dx, dy] :
       {std::pair{0.0, 0.0}, {0.3, 0.0}, {0.0, 0.45}, {-1.7, 3.25}, {2.5, -4.8}}) {
    const cv::Mat b = shifted(a, dx, dy);
    const ShiftMeasurement m = corr->measure(b, M, Eigen::Vector2d::Zero(), 8.0);
    ASSERT_TRUE(m.ok) << m.reason;
    EXPECT_NEAR(m.dx_px, dx, tol) << dx << "," << dy;
    EXPECT_NEAR(m.dy_px, dy, tol) << dx << "," << dy;
    // Texture moving to larger rows is forward travel; to larger columns, travel to the left.
    EXPECT_NEAR(m.shift_m.x(), dy * g.gsd_m, tol * g.gsd_m);
    EXPECT_NEAR(m.shift_m.y(), dx * g.gsd_m, tol * g.gsd_m);
    EXPECT_GT(m.cov_m2(0, 0), 0.0);
    EXPECT_FALSE(m.ambiguous);
  }
}

TEST_P(CorrelatorShift, IgnoresAGlobalBrightnessChange) {
  const TopViewGeometry g = squareGeometry(256, 200);
  auto corr = KeyframeCorrelator::create(g, smallTemplate(), GetParam());
  ASSERT_TRUE(corr);
  const cv::Mat a = texture(g.rows, g.cols, 8);
  const Eigen::Matrix3d M = g.pixelToGroundMatrix();
  ASSERT_TRUE(corr->setKeyframe(a, M, TemplatePlace::Middle));
  const double tol = GetParam() == Refinement::LucasKanade ? 0.01 : 0.3;
  for (const double gain : {0.7, 1.3}) {
    cv::Mat b = shifted(a, 0.4, 1.6) * gain + 15.0;
    const ShiftMeasurement m = corr->measure(b, M, Eigen::Vector2d::Zero(), 6.0);
    ASSERT_TRUE(m.ok) << m.reason;
    EXPECT_NEAR(m.dx_px, 0.4, tol);
    EXPECT_NEAR(m.dy_px, 1.6, tol);
    // The paper's normalisation is by the patches' spread, which also sees the misalignment.
    EXPECT_NEAR(m.gain, 1.0 / gain, GetParam() == Refinement::LucasKanade ? 0.02 : 0.15);
  }
}

INSTANTIATE_TEST_SUITE_P(BothEstimators, CorrelatorShift,
                         ::testing::Values(Refinement::LucasKanade, Refinement::GradientAverage),
                         [](const ::testing::TestParamInfo<Refinement>& p) {
                           return p.param == Refinement::LucasKanade ? "LucasKanade"
                                                                     : "PaperGradientAverage";
                         });

TEST(KeyframeCorrelator, PeriodicTextureIsReportedAmbiguousNotPicked) {
  const TopViewGeometry g = squareGeometry(300, 200);
  auto corr = KeyframeCorrelator::create(g, smallTemplate(), Refinement::LucasKanade);
  ASSERT_TRUE(corr);
  // Sleepers without ballast: identical bars every 20 rows.
  cv::Mat a(g.rows, g.cols, CV_32FC1);
  for (int r = 0; r < g.rows; ++r) a.row(r).setTo(400.0 + 200.0 * std::cos(2.0 * M_PI * r / 20.0));
  const Eigen::Matrix3d M = g.pixelToGroundMatrix();
  ASSERT_TRUE(corr->setKeyframe(a, M, TemplatePlace::Middle));
  const ShiftMeasurement m = corr->measure(a, M, Eigen::Vector2d::Zero(), 40.0, 2.0);
  EXPECT_FALSE(m.ok);
  EXPECT_TRUE(m.ambiguous);
  EXPECT_EQ(m.reason, "ambiguous match");
}

TEST(KeyframeCorrelator, FlatTemplateIsRefused) {
  const TopViewGeometry g = squareGeometry(256, 200);
  auto corr = KeyframeCorrelator::create(g, smallTemplate(), Refinement::LucasKanade);
  ASSERT_TRUE(corr);
  const cv::Mat flat(g.rows, g.cols, CV_32FC1, cv::Scalar(300.0));
  EXPECT_FALSE(corr->setKeyframe(flat, g.pixelToGroundMatrix(), TemplatePlace::Middle));
  EXPECT_FALSE(corr->hasKeyframe());
}

TEST(KeyframeCorrelator, TemplateFitsUntilItWouldLeaveTheView) {
  const TopViewGeometry g = squareGeometry(256, 200);
  auto corr = KeyframeCorrelator::create(g, smallTemplate(), Refinement::LucasKanade);
  ASSERT_TRUE(corr);
  const Eigen::Matrix3d M = g.pixelToGroundMatrix();
  ASSERT_TRUE(corr->setKeyframe(texture(g.rows, g.cols, 9), M, TemplatePlace::Far));
  EXPECT_TRUE(corr->fits(M, {0.0, 0.0}, 2.0));
  EXPECT_TRUE(corr->fits(M, {1.0, 0.0}, 2.0));    // 100 px forward: still in view
  EXPECT_FALSE(corr->fits(M, {1.4, 0.0}, 2.0));   // out at the near edge
  EXPECT_FALSE(corr->fits(M, {-0.2, 0.0}, 2.0));  // backwards out at the far edge
}

TEST(KeyframeCorrelator, TooSmallTemplateIsAConfigError) {
  MouseParams p;
  p.template_length_m = 0.05;
  auto corr = KeyframeCorrelator::create(squareGeometry(256, 200), p, Refinement::LucasKanade);
  ASSERT_FALSE(corr);
  EXPECT_NE(corr.error().message.find("template"), std::string::npos);
}

// Renders frames of a scenario cut with the small camera.
struct RenderedCut {
  std::unique_ptr<sim::TrackSimulation> sim;
  std::vector<cv::Mat> frames;
  std::vector<std::int64_t> numbers;
};

// The bed a cut is rendered on. The scenario's own (ballasted, worn rails, gauge wandering 1.5 mm)
// unless said. The tests of the estimators' mechanics take flush track with new rails at the exact
// gauge, so that what they measure is the mechanics (following the body, the transition, the
// keyframes); the raised bed's own errors are measured against the error budget below.
struct Bed {
  std::optional<sim::Construction> construction;
  std::optional<sim::RailWear> rail_wear;
  std::optional<double> gauge_wander_mm;
};
const Bed kFlatExactTrack{sim::Construction::flush, sim::RailWear::new_rail, 0.0};

RenderedCut render(const Config& cfg, const std::string& scenario, double start_s, int frames,
                   std::optional<double> speed_kmh = std::nullopt, const Bed& bed = {}) {
  auto sc = sim::builtinScenario(scenario);
  EXPECT_TRUE(sc);
  sim::ScenarioOverrides o;
  o.start_s = start_s;
  o.frames = frames;
  o.speed_kmh = speed_kmh;
  o.construction = bed.construction;
  o.rail_wear = bed.rail_wear;
  o.gauge_wander_mm = bed.gauge_wander_mm;
  EXPECT_TRUE(sim::applyOverrides(*sc, o, cfg.track.rate_hz));
  auto s = sim::TrackSimulation::create(cfg, *sc, {});
  EXPECT_TRUE(s);
  RenderedCut cut;
  cut.sim = std::move(*s);
  for (std::int64_t f = cut.sim->firstFrame(); f < cut.sim->frameSlots(); ++f) {
    if (cut.sim->dropped(f)) continue;
    cv::Mat img;
    cut.sim->render(f, img);
    cut.frames.push_back(img);
    cut.numbers.push_back(f);
  }
  return cut;
}

TEST(TrackPoseEstimator, FollowsBodyPitchAndBounce) {
  const Config cfg = defaultConfig();
  const RenderedCut cut = render(cfg, "cruise-80", 1.0, 3, std::nullopt, kFlatExactTrack);
  auto rect = Rectifier::create(cfg.track.model, cfg.rectified);
  ASSERT_TRUE(rect);
  TrackPoseParams params;
  params.gauge_m = cfg.track_gauge_m;
  TrackPoseEstimator est(cfg.track.model, rect->geometry(), params);
  for (std::size_t i = 0; i < cut.frames.size(); ++i) {
    const TrackPose p = est.estimate(cut.frames[i]);
    ASSERT_TRUE(p.valid) << "frame " << i << " rms " << p.rms_px << " points " << p.edge_points;
    const GroundTruthRow gt = cut.sim->groundTruth(cut.numbers[i]);
    const double true_pitch = cfg.track.model.mount.pitch_rad + gt.extra[2];
    const double true_height = cfg.track.model.mount.height_m + gt.extra[1];
    EXPECT_NEAR(p.mount.pitch_rad, true_pitch, 2e-4) << "frame " << i;
    EXPECT_NEAR(p.mount.height_m, true_height, 2e-3) << "frame " << i;
    EXPECT_NEAR(p.head_width_m, 0.072, 0.01);
    // The body really moved: a fixed rectification would be off by more than the tolerance.
    if (i == 0) {
      EXPECT_GT(std::abs(gt.extra[2]) + std::abs(gt.extra[1]), 2e-4);
    }
  }
}

// In a transition curve the curvature grows along the rails the camera sees (25 m ahead): one
// curvature fitted to them reads it some 11 m ahead of the vehicle. The fit must give the
// curvature at the vehicle and its rate.
TEST(TrackPoseEstimator, ReadsTheCurvatureAtTheVehicleAndItsRateInATransition) {
  const Config cfg = smallCameraConfig();
  const RenderedCut cut = render(cfg, "curve-r800", 5.0, 8, std::nullopt,
                                 kFlatExactTrack);  // 139 m: entry clothoid 120-200 m
  auto rect = Rectifier::create(cfg.track.model, cfg.rectified);
  ASSERT_TRUE(rect);
  TrackPoseParams params;
  params.gauge_m = cfg.track_gauge_m;
  TrackPoseEstimator est(cfg.track.model, rect->geometry(), params);
  double sum_kappa = 0.0, sum_rate = 0.0, sum_z = 0.0;
  double true_rate = 0.0;
  const int n = static_cast<int>(cut.frames.size());
  for (int i = 0; i < n; ++i) {
    const TrackPose p = est.estimate(cut.frames[static_cast<std::size_t>(i)]);
    ASSERT_TRUE(p.valid) << "frame " << i;
    const GroundTruthRow gt = cut.sim->groundTruth(cut.numbers[static_cast<std::size_t>(i)]);
    const GroundTruthRow next = cut.sim->groundTruth(cut.numbers[static_cast<std::size_t>(i)] + 1);
    const double kappa = gt.yaw_rate_rps / gt.v_mps;
    true_rate = (next.yaw_rate_rps / next.v_mps - kappa) / (next.s_m - gt.s_m);
    sum_kappa += p.curvature_1pm - kappa;
    sum_rate += p.curvature_rate_1pm2;
    sum_z += std::abs(p.curvature_1pm - kappa) / std::sqrt(p.curvature_var);
  }
  ASSERT_NEAR(true_rate, 1.0 / (800.0 * 80.0), 1e-7);
  // The lead of one fitted curvature would be 1.7e-4 1/m here.
  EXPECT_LT(std::abs(sum_kappa / n), 3e-5) << "mean curvature error, 1/m";
  EXPECT_NEAR(sum_rate / n, true_rate, 0.25 * true_rate) << "mean curvature rate, 1/m^2";
  EXPECT_LT(sum_z / n, 3.0) << "mean |error| / sigma of the curvature";
}

TEST(TrackOdometer, ShortCruiseWithinDistanceBoundAndDeterministic) {
  const Config cfg = smallCameraConfig();
  const RenderedCut cut = render(cfg, "cruise-80", 2.0, 40, std::nullopt, kFlatExactTrack);
  auto a = TrackOdometer::create(cfg);
  auto b = TrackOdometer::create(cfg);
  ASSERT_TRUE(a && b);
  const double s0 = cut.sim->groundTruth(cut.numbers.front()).s_m;
  int valid = 0;
  for (std::size_t i = 0; i < cut.frames.size(); ++i) {
    const std::int64_t t = cut.sim->captureTimeNs(cut.numbers[i]);
    const OdometryEstimate ea = a->process(cut.numbers[i], t, cut.frames[i]);
    const OdometryEstimate eb = b->process(cut.numbers[i], t, cut.frames[i]);
    // Bit for bit, not approximately.
    EXPECT_EQ(std::memcmp(&ea.s_m, &eb.s_m, sizeof(double)), 0);
    EXPECT_EQ(std::memcmp(&ea.v_mps, &eb.v_mps, sizeof(double)), 0);
    if (i == 0) continue;
    EXPECT_EQ(ea.status, "ok") << "frame " << i;
    valid += ea.valid;
    const GroundTruthRow gt = cut.sim->groundTruth(cut.numbers[i]);
    const double travelled = gt.s_m - s0;
    EXPECT_NEAR(ea.s_m, travelled, 0.002 + 0.001 * travelled) << "frame " << i;
    EXPECT_NEAR(ea.v_mps, gt.v_mps, 0.3) << "frame " << i;
    EXPECT_FALSE(ea.standstill);
  }
  EXPECT_EQ(valid, static_cast<int>(cut.frames.size()) - 1);
  EXPECT_GE(a->counters().keyframe_switches, 3);  // 22 m/s over 0.65 s: several keyframes
}

TEST(TrackOdometer, ReversingReadsAsNegativeDistanceAndSpeed) {
  const Config cfg = smallCameraConfig();
  const RenderedCut cut = render(cfg, "cruise-80", 1.0, 24, -30.0, kFlatExactTrack);
  auto od = TrackOdometer::create(cfg);
  ASSERT_TRUE(od);
  const double s0 = cut.sim->groundTruth(cut.numbers.front()).s_m;
  OdometryEstimate e;
  for (std::size_t i = 0; i < cut.frames.size(); ++i) {
    e = od->process(cut.numbers[i], cut.sim->captureTimeNs(cut.numbers[i]), cut.frames[i]);
    if (i == 0) continue;
    EXPECT_TRUE(e.valid) << "frame " << i << ": " << e.status;
    EXPECT_LT(e.v_mps, 0.0);
  }
  const double travelled = cut.sim->groundTruth(cut.numbers.back()).s_m - s0;
  ASSERT_LT(travelled, -3.0);  // 30 km/h backwards for 0.4 s
  EXPECT_NEAR(e.s_m, travelled, 0.003);
  EXPECT_NEAR(e.v_mps, -30.0 / 3.6, 0.3);
  EXPECT_GE(od->counters().keyframe_switches, 1);
}

// On the scenario's own bed (ballasted, rail heads worn to a running band 6 mm toward the gauge
// side, gauge wandering 1.5 mm): the unit tells the rails are raised, scales to the bed, and the
// distance stays within the scale's error budget (docs/error-budget.md: 1.4 % at one sigma
// uncalibrated). Measured: +0.7 %, from the band read as the head. A bed left in the rail plane
// would read 7 % short.
TEST(TrackOdometer, OnABallastedBedWithWornRailsTheDistanceStaysInTheBudget) {
  const Config cfg = smallCameraConfig();
  const RenderedCut cut = render(cfg, "cruise-80", 2.0, 40);
  auto od = TrackOdometer::create(cfg);
  ASSERT_TRUE(od);
  const double s0 = cut.sim->groundTruth(cut.numbers.front()).s_m;
  OdometryEstimate e;
  int valid = 0, raised = 0;
  for (std::size_t i = 0; i < cut.frames.size(); ++i) {
    e = od->process(cut.numbers[i], cut.sim->captureTimeNs(cut.numbers[i]), cut.frames[i]);
    valid += e.valid;
    raised += e.pose.valid && e.pose.raised_step > 0.7;
  }
  EXPECT_GE(valid, 37);
  EXPECT_GE(raised, 38);
  EXPECT_EQ(e.construction, TrackConstruction::ballasted);
  EXPECT_NEAR(e.bed_depth_m, cfg.track_bed.depthOf(TrackConstruction::ballasted).depth_m, 1e-12);
  const double travelled = cut.sim->groundTruth(cut.numbers.back()).s_m - s0;
  ASSERT_GT(travelled, 14.0);
  EXPECT_LT(std::abs(e.s_m / travelled - 1.0), 0.015) << e.s_m << " m for " << travelled << " m";
}

TEST(TrackOdometer, StandstillHoldsTheDistance) {
  // Full resolution: the standstill band (1.5 mm) is set for the product's camera.
  const Config cfg = defaultConfig();
  const RenderedCut cut = render(cfg, "standstill-start", 0.5, 32);
  auto od = TrackOdometer::create(cfg);
  ASSERT_TRUE(od);
  double first_still_s = NAN;
  for (std::size_t i = 0; i < cut.frames.size(); ++i) {
    const OdometryEstimate e =
        od->process(cut.numbers[i], cut.sim->captureTimeNs(cut.numbers[i]), cut.frames[i]);
    if (i < 20) continue;
    EXPECT_TRUE(e.standstill) << "frame " << i;
    EXPECT_EQ(e.v_mps, 0.0);
    if (std::isnan(first_still_s)) first_still_s = e.s_m;
    EXPECT_EQ(e.s_m, first_still_s);
    EXPECT_LT(std::abs(e.s_m), 0.002);
  }
  EXPECT_EQ(od->counters().keyframe_switches, 0);  // only the first frame's keyframe
}

TEST(TrackOdometer, FrameOfAnotherCameraIsNotMeasured) {
  const Config cfg = smallCameraConfig();
  auto od = TrackOdometer::create(cfg);
  ASSERT_TRUE(od);
  const cv::Mat wrong_size(100, 100, CV_16UC1, cv::Scalar(0));
  const OdometryEstimate e = od->process(0, 1'000'000'000, wrong_size);
  EXPECT_FALSE(e.valid);
  EXPECT_NE(e.status.find("does not match"), std::string_view::npos);
  const cv::Mat eight_bit(512, 640, CV_8UC1, cv::Scalar(0));  // the camera is 10-bit
  EXPECT_FALSE(od->process(1, 1'016'666'667, eight_bit).valid);
}

}  // namespace
}  // namespace trainmouse::mouse
