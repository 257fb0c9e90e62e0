// The SfM module (src/sfm) on exactly rendered image pairs: a textured keyframe image painted
// onto the ground plane and a wall ahead, seen again from a camera that moved and turned by a
// known amount (one homography per plane, nearest plane wins, cv::remap).
#include <fmt/format.h>
#include <gtest/gtest.h>

#include <Eigen/Geometry>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <opencv2/core.hpp>
#include <opencv2/imgproc.hpp>
#include <vector>

#include "core/config.hpp"
#include "core/geometry.hpp"
#include "sfm/features.hpp"
#include "sfm/motion_estimator.hpp"
#include "sfm/sfm_tracker.hpp"

using namespace trainmouse;
using namespace trainmouse::sfm;

namespace {

Config defaultConfig() {
  Config c;
  c.track.model = CameraModel{};  // 1280x1024, fx 1400, mount 2.6 m, pitch 0.35 rad
  return c;
}

// A grey texture with corners at all scales the detector sees (seeded: the same every run).
cv::Mat texture(int width, int height, std::uint64_t seed) {
  cv::RNG rng(seed);
  cv::Mat noise(height / 4, width / 4, CV_32F);
  rng.fill(noise, cv::RNG::UNIFORM, 0.0, 1.0);
  cv::Mat big;
  cv::resize(noise, big, cv::Size(width, height), 0, 0, cv::INTER_CUBIC);
  cv::Mat fine(height, width, CV_32F);
  rng.fill(fine, cv::RNG::UNIFORM, 0.0, 1.0);
  cv::GaussianBlur(fine, fine, cv::Size(0, 0), 1.2);
  cv::Mat out;
  cv::Mat mix = 0.6 * big + 0.4 * fine;
  mix.convertTo(out, CV_8U, 255.0, 0.0);
  cv::equalizeHist(out, out);
  return out;
}

// The vehicle moved `ds` forward along the chord and turned by body = Rz(yaw) Ry(pitch) Rx(roll);
// returns the camera motion in the keyframe camera (X_cur = R (X_kf - T)).
struct CameraMotion {
  Eigen::Matrix3d R;
  Eigen::Vector3d T;
};
CameraMotion cameraMotion(const Mount& mount, double ds, double yaw, double pitch, double roll) {
  const Eigen::Matrix3d C = cameraToVehicle(mount);
  const Eigen::Matrix3d B = rotationZ(yaw) * rotationY(pitch) * rotationX(roll);
  const Eigen::Vector3d c = cameraCentreInVehicle(mount);
  const Eigen::Vector3d chord(ds * std::cos(0.5 * yaw), ds * std::sin(0.5 * yaw), 0.0);
  return {C.transpose() * B.transpose() * C, C.transpose() * (chord + B * c - c)};
}

struct Plane {
  Eigen::Vector3d n;  // keyframe camera coordinates: n . X = d
  double d;
};

// The scene of the keyframe: the ground 2.6 m below and a wall `wall_m` ahead (vehicle frame).
std::vector<Plane> scene(const Mount& mount, double wall_m) {
  const Eigen::Matrix3d C = cameraToVehicle(mount);
  const Eigen::Vector3d c = cameraCentreInVehicle(mount);
  return {{C.transpose() * Eigen::Vector3d::UnitZ(), -c.z()},
          {C.transpose() * Eigen::Vector3d::UnitX(), wall_m - c.x()}};
}

// The current camera's image: every pixel's ray meets the nearest plane, which is looked up in
// the keyframe image. Also returns where a keyframe pixel goes (for the truth of matches).
cv::Mat render(const cv::Mat& kf, const CameraModel& cam, const std::vector<Plane>& planes,
               const CameraMotion& m) {
  cv::Mat map_x(kf.size(), CV_32F), map_y(kf.size(), CV_32F);
  const Eigen::Matrix3d Rt = m.R.transpose();
  for (int v = 0; v < kf.rows; ++v)
    for (int u = 0; u < kf.cols; ++u) {
      const Eigen::Vector3d ray((u - cam.cx()) / cam.fx(), (v - cam.cy()) / cam.fy(), 1.0);
      const Eigen::Vector3d dir = Rt * ray;
      double best = std::numeric_limits<double>::infinity();
      for (const Plane& p : planes) {
        const double den = p.n.dot(dir);
        if (std::abs(den) < 1e-12) continue;
        const double mu = (p.d - p.n.dot(m.T)) / den;
        if (mu > 0.0 && mu < best) best = mu;
      }
      float x = -1.0f, y = -1.0f;
      if (std::isfinite(best)) {
        const Eigen::Vector3d X = best * dir + m.T;
        if (X.z() > 0.0) {
          x = static_cast<float>(cam.fx() * X.x() / X.z() + cam.cx());
          y = static_cast<float>(cam.fy() * X.y() / X.z() + cam.cy());
        }
      }
      map_x.at<float>(v, u) = x;
      map_y.at<float>(v, u) = y;
    }
  cv::Mat out;
  cv::remap(kf, out, map_x, map_y, cv::INTER_CUBIC, cv::BORDER_CONSTANT, cv::Scalar(0));
  return out;
}

// Where the keyframe pixel (x, y) is seen in the current camera.
Eigen::Vector2d project(const CameraModel& cam, const std::vector<Plane>& planes,
                        const CameraMotion& m, double x, double y) {
  const Eigen::Vector3d ray((x - cam.cx()) / cam.fx(), (y - cam.cy()) / cam.fy(), 1.0);
  double best = std::numeric_limits<double>::infinity();
  for (const Plane& p : planes) {
    const double den = p.n.dot(ray);
    if (std::abs(den) < 1e-12) continue;
    const double lambda = p.d / den;
    if (lambda > 0.0 && lambda < best) best = lambda;
  }
  const Eigen::Vector3d Xc = m.R * (best * ray - m.T);
  return {cam.fx() * Xc.x() / Xc.z() + cam.cx(), cam.fy() * Xc.y() / Xc.z() + cam.cy()};
}

double rotationError(const Eigen::Matrix3d& a, const Eigen::Matrix3d& b) {
  return std::abs(Eigen::AngleAxisd(a * b.transpose()).angle());
}

struct Pair {
  cv::Mat kf_gray, cur_gray;
  FeatureSet kf, cur;
};

Pair extractPair(FeatureExtractor& fx, const cv::Mat& kf_image, const cv::Mat& cur_image,
                 int max_features) {
  Pair p;
  p.kf.reserve(static_cast<std::size_t>(max_features));
  p.cur.reserve(static_cast<std::size_t>(max_features));
  fx.extract(kf_image, p.kf_gray, p.kf);
  fx.extract(cur_image, p.cur_gray, p.cur);
  return p;
}

MotionPrediction predictionFor(const Mount& mount, const CameraMotion& m) {
  MotionPrediction p;
  p.R = m.R;
  p.T = m.T;
  const Eigen::Matrix3d C = cameraToVehicle(mount);
  p.ground_up = C.transpose() * Eigen::Vector3d::UnitZ();
  p.height_m = mount.height_m;
  p.sigma_z = 1e-3;
  return p;
}

}  // namespace

TEST(SfmFeatures, FixedBudgetSpreadOverTheGridInTotalOrder) {
  const Config c = defaultConfig();
  auto fx = FeatureExtractor::create(c.track.model, c.sfm);
  ASSERT_TRUE(fx.has_value()) << fx.error().message;
  const cv::Mat img = texture(1280, 1024, 7);
  cv::Mat gray;
  FeatureSet set;
  set.reserve(1000);
  fx->extract(img, gray, set);
  ASSERT_GT(set.size(), 900u);
  ASSERT_LE(set.size(), static_cast<std::size_t>(c.sfm.max_features));
  std::vector<int> per_cell(64, 0);
  for (std::size_t i = 0; i < set.size(); ++i) {
    const Feature& f = set.points[i];
    ++per_cell[static_cast<std::size_t>((f.y * 8 / 1024) * 8 + f.x * 8 / 1280)];
    if (i > 0) {
      EXPECT_TRUE(strongerThan(set.points[i - 1], f)) << i;
    }
  }
  for (int n : per_cell) EXPECT_EQ(n, c.sfm.max_features / 64);
  // A 16-bit frame of the same scene gives the same features.
  cv::Mat img16;
  img.convertTo(img16, CV_16U, 1023.0 / 255.0);
  cv::Mat gray16;
  FeatureSet set16;
  set16.reserve(1000);
  fx->extract(img16, gray16, set16);
  EXPECT_GT(set16.size(), 900u);
}

// Where the processor has AVX2 the corner test runs on 32 lattice points at a time and the box
// sums on wider lanes: the same features, scores, order and descriptors as the baseline path.
TEST(SfmFeatures, Avx2PathGivesTheSameFeaturesAsTheBaseline) {
  Config c = defaultConfig();
  c.sfm.max_features = 64 * 250;  // nearly every corner: a single one lost would show
  auto fast = FeatureExtractor::create(c.track.model, c.sfm);
  auto base = FeatureExtractor::create(c.track.model, c.sfm);
  ASSERT_TRUE(fast && base);
  if (!fast->usesAvx2()) GTEST_SKIP() << "this processor has no AVX2: only the baseline path runs";
  base->disableAvx2();
  for (const std::uint64_t seed : {7u, 11u}) {
    const cv::Mat img = texture(1280, 1024, seed);
    cv::Mat gray_a, gray_b;
    FeatureSet a, b;
    a.reserve(static_cast<std::size_t>(c.sfm.max_features));
    b.reserve(static_cast<std::size_t>(c.sfm.max_features));
    fast->extract(img, gray_a, a);
    base->extract(img, gray_b, b);
    ASSERT_GT(a.size(), 3000u);
    ASSERT_EQ(a.size(), b.size());
    for (std::size_t i = 0; i < a.size(); ++i) {
      ASSERT_EQ(a.points[i].x, b.points[i].x) << i;
      ASSERT_EQ(a.points[i].y, b.points[i].y) << i;
      ASSERT_EQ(a.points[i].score, b.points[i].score) << i;
      ASSERT_EQ(a.descriptors[i], b.descriptors[i]) << i;
    }
  }
}

// The descriptor distance without POPCNT (the baseline build) counts as the instruction does
// (the candidate search uses the instruction where the processor has it).
TEST(SfmFeatures, BitCountWithoutPopcntIsExact) {
  std::uint64_t x = 0x9e3779b97f4a7c15ull;
  for (int i = 0; i < 100000; ++i) {
    x ^= x << 13;
    x ^= x >> 7;
    x ^= x << 17;
    const std::uint64_t v = i % 3 == 0 ? x & (x >> 1) : (i % 3 == 1 ? ~x : x);
    ASSERT_EQ(popcount64(v), __builtin_popcountll(v)) << std::hex << v;
  }
  EXPECT_EQ(popcount64(0), 0);
  EXPECT_EQ(popcount64(~0ull), 64);
}

// sfm.binning: each output pixel is the rounded mean of its factor x factor pixels, on the
// vector paths (16-bit, factor 2; AVX2 where the processor has it, 32 outputs at a time) and
// the scalar tail alike, for 16-bit and 8-bit frames.
TEST(SfmFeatures, BinnedImageIsTheRoundedMeanOfEachBlock) {
  cv::Mat image16(64, 2 * 77, CV_16UC1), image8(64, 2 * 77, CV_8UC1);
  std::uint64_t state = 12345;  // a fixed sequence: every value and rounding case, no seed drift
  for (int y = 0; y < image16.rows; ++y)
    for (int x = 0; x < image16.cols; ++x) {
      state = state * 6364136223846793005ull + 1442695040888963407ull;
      image16.at<std::uint16_t>(y, x) = static_cast<std::uint16_t>((state >> 33) % 1024);
      image8.at<std::uint8_t>(y, x) = static_cast<std::uint8_t>((state >> 40) & 0xff);
    }
  image16.at<std::uint16_t>(0, 0) = image16.at<std::uint16_t>(0, 1) = 1023;  // full scale
  image16.at<std::uint16_t>(1, 0) = image16.at<std::uint16_t>(1, 1) = 1023;
  image16.at<std::uint16_t>(5, 40) = 40000;  // beyond 10 bits: counts as 1023
  cv::Mat wide16;                            // 16 bits: the path without the 16-bit row sum
  image16.convertTo(wide16, CV_16U, 64.0);
  wide16.at<std::uint16_t>(7, 9) = 65535;
  struct Case {
    const cv::Mat* image;
    int factor, bits;
  };
  for (const Case& k :
       {Case{&image16, 2, 10}, Case{&wide16, 2, 16}, Case{&image16, 4, 10}, Case{&image8, 2, 8}}) {
    SCOPED_TRACE(fmt::format("depth {} factor {} bits {}", k.image->depth(), k.factor, k.bits));
    const int full = (1 << k.bits) - 1;
    cv::Mat gray(k.image->rows / k.factor, k.image->cols / k.factor, CV_8UC1);
    binToGray(*k.image, k.factor, k.bits, gray);
    cv::Mat baseline(gray.size(), CV_8UC1);  // without AVX2 where the processor has it
    binToGray(*k.image, k.factor, k.bits, baseline, false);
    ASSERT_EQ(cv::norm(gray, baseline, cv::NORM_INF), 0.0);
    int exact = 0, ties = 0;
    for (int y = 0; y < gray.rows; ++y)
      for (int x = 0; x < gray.cols; ++x) {
        double sum = 0.0;
        for (int dy = 0; dy < k.factor; ++dy)
          for (int dx = 0; dx < k.factor; ++dx)
            sum += std::min(full,
                            k.image->depth() == CV_16U
                                ? k.image->at<std::uint16_t>(k.factor * y + dy, k.factor * x + dx)
                                : k.image->at<std::uint8_t>(k.factor * y + dy, k.factor * x + dx));
        const double want = sum * 255.0 / (k.factor * k.factor * full);
        const int got = gray.at<std::uint8_t>(y, x);
        if (std::abs(want - std::floor(want) - 0.5) < 1e-4) {  // a tie: float may go either way
          ++ties;
          EXPECT_TRUE(got == static_cast<int>(std::floor(want)) ||
                      got == static_cast<int>(std::ceil(want)))
              << x << "," << y;
        } else {
          exact += got == static_cast<int>(std::lround(want)) ? 1 : 0;
          ASSERT_EQ(got, static_cast<int>(std::lround(want))) << x << "," << y << " mean " << want;
        }
      }
    EXPECT_GT(exact, gray.rows * gray.cols / 2);  // 8 bits, factor 2: a quarter are ties
  }
  cv::Mat gray(32, 77, CV_8UC1);
  binToGray(image16, 2, 10, gray);
  EXPECT_EQ(gray.at<std::uint8_t>(0, 0), 255);
}

// The binned camera sees every ray where the full camera sees it, at the binned pixel.
TEST(SfmFeatures, BinnedCameraProjectsTheSameRays) {
  CameraModel cam;
  cam.distortion = {-0.1, 0.02, 0.001, -0.002, 0.0};
  for (const int factor : {1, 2, 4}) {
    const CameraModel b = binnedCamera(cam, factor);
    EXPECT_EQ(b.width, cam.width / factor);
    EXPECT_EQ(b.height, cam.height / factor);
    for (const Eigen::Vector2d& xn :
         {Eigen::Vector2d(0.0, 0.0), Eigen::Vector2d(0.3, -0.2), Eigen::Vector2d(-0.4, 0.35)}) {
      const Eigen::Vector2d full = normalisedToPixel(cam, xn);
      const Eigen::Vector2d binned = normalisedToPixel(b, xn);
      EXPECT_NEAR(binned.x(), (full.x() + 0.5) / factor - 0.5, 1e-9) << factor;
      EXPECT_NEAR(binned.y(), (full.y() + 0.5) / factor - 0.5, 1e-9) << factor;
      EXPECT_LT((pixelToNormalised(b, binned) - xn).norm(), 1e-9);
      EXPECT_LT((unbinnedPixel(binned, factor) - full).norm(), 1e-9);
    }
  }
}

TEST(SfmEstimator, RecoversKnownRotationsOnRenderedPairs) {
  Config c = defaultConfig();
  const CameraModel& cam = c.track.model;
  auto fx = FeatureExtractor::create(cam, c.sfm);
  auto est = MotionEstimator::create(cam, c.sfm);
  ASSERT_TRUE(fx && est);
  const cv::Mat kf_image = texture(1280, 1024, 11);
  const auto planes = scene(cam.mount, 40.0);
  struct Case {
    double ds, yaw, pitch, roll;
  };
  const Case cases[] = {{0.5, 0.0, 0.0, 0.0},
                        {0.5, 0.004, 0.0, 0.0},
                        {0.8, -0.003, 0.002, 0.0},
                        {0.4, 0.002, -0.0015, 0.001},
                        {1.0, 0.006, 0.001, -0.0005}};
  for (const Case& k : cases) {
    const CameraMotion truth = cameraMotion(cam.mount, k.ds, k.yaw, k.pitch, k.roll);
    const cv::Mat cur_image = render(kf_image, cam, planes, truth);
    Pair p = extractPair(*fx, kf_image, cur_image, c.sfm.max_features);
    // The prediction is off by 1.5 mrad in rotation and 5 mrad in direction, as the fusion's
    // and the correlator's would be.
    MotionPrediction pred = predictionFor(cam.mount, truth);
    pred.R = Eigen::AngleAxisd(0.0015, Eigen::Vector3d(0.3, 1.0, -0.2).normalized()) * truth.R;
    pred.T = Eigen::AngleAxisd(0.005, Eigen::Vector3d(0.0, 1.0, 0.0)) * truth.T;
    const MotionEstimate& e = est->estimate(p.kf, p.kf_gray, p.cur, p.cur_gray, pred);
    ASSERT_TRUE(e.valid) << e.status << " ds " << k.ds << " yaw " << k.yaw;
    EXPECT_GT(e.kept, 100);
    const double err = rotationError(e.R, truth.R);
    EXPECT_LT(err, 1.5e-4) << "ds " << k.ds << " yaw " << k.yaw << " kept " << e.kept << " rms "
                           << e.rms_px;
    // Better than the prediction it started from, and within its own 4 sigma.
    EXPECT_LT(err, rotationError(pred.R, truth.R) / 5.0);
    const Eigen::AngleAxisd d(e.R * truth.R.transpose());
    const Eigen::Vector3d w = d.angle() * d.axis();
    EXPECT_LT(w.dot(e.rotation_cov.inverse() * w), 4.0 * 4.0 * 3.0);
    EXPECT_LT(std::acos(std::min(1.0, e.direction.dot(truth.T.normalized()))), 0.005);
  }
}

// The ground plane's transfer is used on the track bed only (sfm.ground_half_width_m): beside
// it stand the feet of poles, walls and slopes, close enough to the plane to pass its tolerance.
// On curve-r800 those, more on one side, bent the yaw of the straight by 0.2 .. 2.6 mrad.
TEST(SfmEstimator, GroundTransferOnlyOnTheTrackBed) {
  Config c = defaultConfig();
  const CameraModel& cam = c.track.model;
  auto fx = FeatureExtractor::create(cam, c.sfm);
  auto est = MotionEstimator::create(cam, c.sfm);
  ASSERT_TRUE(fx && est);
  const cv::Mat kf_image = texture(1280, 1024, 13);
  const CameraMotion truth = cameraMotion(cam.mount, 1.0, 0.002, 0.0, 0.0);
  const cv::Mat cur_image = render(kf_image, cam, scene(cam.mount, 1e6), truth);
  Pair p = extractPair(*fx, kf_image, cur_image, c.sfm.max_features);
  MotionPrediction pred = predictionFor(cam.mount, truth);
  pred.kf_to_vehicle = cameraToVehicle(cam.mount);
  pred.kf_centre = cameraCentreInVehicle(cam.mount);
  pred.curvature = 0.002;  // 1/500 m
  // Where a keyframe feature's ray meets the ground, from the track's centre line.
  auto lateral = [&](const Match& m) {
    const Eigen::Vector3d xs(m.start.x(), m.start.y(), 1.0);
    const double g = pred.ground_up.dot(xs);
    if (g >= -1e-6) return std::numeric_limits<double>::infinity();
    const Eigen::Vector3d v = pred.kf_to_vehicle * ((pred.height_m / -g) * xs) + pred.kf_centre;
    return std::abs(v.y() - 0.5 * pred.curvature * v.x() * v.x());
  };
  int ground_beside = 0, ground_on_bed = 0, beside = 0;
  for (const double half_width : {0.0, 1.0}) {
    pred.bed_half_width_m = half_width;
    const MotionEstimate& e = est->estimate(p.kf, p.kf_gray, p.cur, p.cur_gray, pred);
    ASSERT_TRUE(e.valid) << e.status;
    EXPECT_LT(rotationError(e.R, truth.R), 1.5e-4) << "half width " << half_width;
    for (const Match& m : est->matches()) {
      const bool on_bed = lateral(m) <= 1.0;
      if (half_width == 0.0) {
        ground_beside += m.ground && !on_bed ? 1 : 0;
      } else {
        beside += on_bed ? 0 : 1;
        ground_on_bed += m.ground ? 1 : 0;
        EXPECT_FALSE(m.ground && !on_bed) << "a ground match " << lateral(m) << " m beside";
      }
    }
  }
  std::printf(
      "ground matches beside the bed without the limit: %d; with it: 0 of %d beside, %d on it\n",
      ground_beside, beside, ground_on_bed);
  // The case shows both sides: without the limit the ground beyond 1 m is used too.
  EXPECT_GT(ground_beside, 20);
  EXPECT_GT(beside, 20);
  EXPECT_GT(ground_on_bed, 20);
}

// A vehicle held by the rails moves along the chord of its arc: the direction prior turns with
// the yaw being estimated (MotionPrediction::dT_dyaw), so a prediction short of the turn does
// not hold the direction, and with it the yaw, back.
TEST(SfmEstimator, DirectionPriorFollowsTheEstimatedTurn) {
  Config c = defaultConfig();
  c.sfm.direction_prior_sigma_rad = 2e-4;  // tight: the prior decides the direction
  const CameraModel& cam = c.track.model;
  auto fx = FeatureExtractor::create(cam, c.sfm);
  auto est = MotionEstimator::create(cam, c.sfm);
  ASSERT_TRUE(fx && est);
  const cv::Mat kf_image = texture(1280, 1024, 17);
  const double ds = 1.5, yaw = 0.006;
  const CameraMotion truth = cameraMotion(cam.mount, ds, yaw, 0.0, 0.0);
  const cv::Mat cur_image = render(kf_image, cam, scene(cam.mount, 1e6), truth);
  Pair p = extractPair(*fx, kf_image, cur_image, c.sfm.max_features);
  // Predicted: 3/4 of the turn (the first pass's tolerance allows no less), so the chord
  // 0.75 mrad right of the true one.
  const double yaw_pred = 0.75 * yaw;
  const CameraMotion predicted = cameraMotion(cam.mount, ds, yaw_pred, 0.0, 0.0);
  MotionPrediction pred = predictionFor(cam.mount, predicted);
  const Eigen::Matrix3d C = cameraToVehicle(cam.mount);
  const double h = 1e-6;
  pred.dT_dyaw = (cameraMotion(cam.mount, ds, yaw_pred + h, 0.0, 0.0).T - predicted.T) / h;
  pred.yaw_axis = -(C.transpose() * Eigen::Vector3d::UnitZ());
  auto yawError = [&](const MotionEstimate& e) {
    const Eigen::Matrix3d B = C * e.R.transpose() * C.transpose();
    return std::atan2(B(1, 0), B(0, 0)) - yaw;
  };
  const MotionEstimate& chord = est->estimate(p.kf, p.kf_gray, p.cur, p.cur_gray, pred);
  ASSERT_TRUE(chord.valid) << chord.status;
  const double chord_err = yawError(chord);
  pred.dT_dyaw.setZero();
  pred.yaw_axis.setZero();
  const MotionEstimate& fixed = est->estimate(p.kf, p.kf_gray, p.cur, p.cur_gray, pred);
  ASSERT_TRUE(fixed.valid) << fixed.status;
  const double fixed_err = yawError(fixed);
  std::printf(
      "yaw error: prior along the chord %.1f urad, prior held at the prediction %.1f urad\n",
      chord_err * 1e6, fixed_err * 1e6);
  EXPECT_LT(std::abs(chord_err), 1e-4) << "fixed " << fixed_err;
  EXPECT_GT(std::abs(fixed_err), 3.0 * std::abs(chord_err)) << "chord " << chord_err;
}

TEST(SfmEstimator, EpipoleFilterKeepsTheTrueMatchAmongLookAlikes) {
  Config c = defaultConfig();
  c.sfm.search_margin_px = 80.0;  // wide: the look-alikes are inside the window
  c.sfm.knn = 5;
  const CameraModel& cam = c.track.model;
  auto fx = FeatureExtractor::create(cam, c.sfm);
  auto est = MotionEstimator::create(cam, c.sfm);
  ASSERT_TRUE(fx && est);
  // A texture repeated every 40 columns: every corner has look-alikes left and right.
  const cv::Mat tile = texture(40, 1024, 3);
  cv::Mat kf_image;
  cv::repeat(tile, 1, 32, kf_image);
  const auto planes = scene(cam.mount, 1e6);  // ground only
  const CameraMotion truth = cameraMotion(cam.mount, 0.4, 0.002, 0.0, 0.0);
  const cv::Mat cur_image = render(kf_image, cam, planes, truth);
  Pair p = extractPair(*fx, kf_image, cur_image, c.sfm.max_features);
  MotionPrediction pred = predictionFor(cam.mount, truth);
  pred.R = Eigen::AngleAxisd(0.001, Eigen::Vector3d::UnitY()) * truth.R;
  const MotionEstimate& e = est->estimate(p.kf, p.kf_gray, p.cur, p.cur_gray, pred);
  ASSERT_TRUE(e.valid) << e.status;
  ASSERT_GT(e.kept, 50);
  // The case is what it claims: many features had a look-alike among their candidates at
  // least as close in descriptor distance as the true match, a period away.
  int with_lookalike = 0, descriptor_alone_wrong = 0;
  for (const Match& m : est->matches()) {
    const Feature& s = p.kf.points[static_cast<std::size_t>(m.kf)];
    const Eigen::Vector2d t = project(cam, planes, truth, s.x, s.y);
    EXPECT_LT((m.end_px - t).norm(), 1.0) << "a look-alike was kept for feature " << m.kf;
    bool lookalike = false;
    for (int k = 0; k < est->candidateCount(m.kf); ++k) {
      const Feature& q = p.cur.points[static_cast<std::size_t>(est->candidate(m.kf, k))];
      if ((Eigen::Vector2d(q.x, q.y) - t).norm() > 20.0) lookalike = true;
    }
    with_lookalike += lookalike ? 1 : 0;
    const Feature& first = p.cur.points[static_cast<std::size_t>(est->candidate(m.kf, 0))];
    descriptor_alone_wrong += (Eigen::Vector2d(first.x, first.y) - t).norm() > 20.0 ? 1 : 0;
  }
  EXPECT_GT(with_lookalike, e.kept / 2);
  EXPECT_GT(descriptor_alone_wrong, e.kept / 10)
      << "the best descriptor alone would often be wrong";
  EXPECT_LT(rotationError(e.R, truth.R), 3e-4);
}

TEST(SfmEstimator, CovarianceShrinksWithLongerFlowLines) {
  Config c = defaultConfig();
  const CameraModel& cam = c.track.model;
  auto fx = FeatureExtractor::create(cam, c.sfm);
  auto est = MotionEstimator::create(cam, c.sfm);
  ASSERT_TRUE(fx && est);
  const cv::Mat kf_image = texture(1280, 1024, 5);
  const auto planes = scene(cam.mount, 40.0);
  double last_flow = 0.0, last_epipole = std::numeric_limits<double>::infinity();
  double first_epipole = 0.0;
  for (const double ds : {0.25, 0.5, 1.0}) {
    const CameraMotion truth = cameraMotion(cam.mount, ds, 0.001, 0.0, 0.0);
    const cv::Mat cur_image = render(kf_image, cam, planes, truth);
    Pair p = extractPair(*fx, kf_image, cur_image, c.sfm.max_features);
    const MotionEstimate& e =
        est->estimate(p.kf, p.kf_gray, p.cur, p.cur_gray, predictionFor(cam.mount, truth));
    ASSERT_TRUE(e.valid) << e.status << " ds " << ds;
    EXPECT_GT(e.mean_flow_px, last_flow * 1.5);
    const double epipole = e.epipole_cov_px2.trace();
    // Shrinks, though slower than 1 / length^2: the end points' error grows a little with the
    // patch's deformation over a longer travel.
    EXPECT_LT(epipole, last_epipole * 0.9) << "ds " << ds;
    if (ds == 0.25) first_epipole = epipole;
    if (ds == 1.0) {
      EXPECT_LT(epipole, first_epipole / 2.5);
    }
    // The direction of motion (epipole over the focal length) is better known, while the
    // paper's P (metres at the travel) is the same error seen over a longer travel.
    EXPECT_GT(e.motion_cov_m2(0, 0), 0.0);
    EXPECT_EQ(e.motion_cov_m2(2, 2), 1e-6);
    last_flow = e.mean_flow_px;
    last_epipole = epipole;
  }
}

namespace {

// Two frames through the tracker, every output field as bytes.
std::vector<unsigned char> trackerRun(int threads) {
  cv::setNumThreads(threads);
  Config c = defaultConfig();
  const CameraModel& cam = c.track.model;
  auto tracker = SfmTracker::create(c);
  EXPECT_TRUE(tracker.has_value());
  const cv::Mat kf_image = texture(1280, 1024, 9);
  const auto planes = scene(cam.mount, 40.0);
  std::vector<unsigned char> bytes;
  auto append = [&bytes](const auto& v) {
    const auto* b = reinterpret_cast<const unsigned char*>(&v);
    bytes.insert(bytes.end(), b, b + sizeof v);
  };
  for (int frame = 0; frame < 4; ++frame) {
    const double ds = 0.45 * frame;
    const double yaw = 0.001 * frame;
    const CameraMotion m = cameraMotion(cam.mount, ds, yaw, 0.0005 * frame, 0.0);
    const cv::Mat img = frame == 0 ? kf_image : render(kf_image, cam, planes, m);
    SfmFrame in;
    in.frame = frame;
    in.t_ns = frame * 16'666'667;
    in.motion_valid = true;
    in.s_m = ds;
    in.yaw_rate_rps = 0.001 / 0.016666667;
    in.mount = cam.mount;
    in.sigma_z = 1e-3;
    const SfmResult& r = tracker->process(in, img);
    if (frame > 0) {
      EXPECT_TRUE(r.valid) << r.status;
    }
    append(r.valid);
    append(r.yaw_rad);
    append(r.pitch_rad);
    append(r.roll_rad);
    append(r.kept);
    append(r.rejected);
    append(r.candidates);
    append(r.rms_px);
    append(r.rotation_cov);
    append(r.direction);
    append(r.motion_cov_m2);
    append(r.epipole_px);
    append(r.next_keyframe);
    for (const Match& mt : tracker->estimator().matches()) {
      append(mt.kf);
      append(mt.cur);
      append(mt.end);
    }
  }
  return bytes;
}

void recoverTurnAndPitch(const Config& c) {
  const CameraModel& cam = c.track.model;
  auto tracker = SfmTracker::create(c);
  ASSERT_TRUE(tracker.has_value());
  EXPECT_EQ(tracker->imageModel().width, cam.width / c.sfm.binning);
  const cv::Mat kf_image = texture(1280, 1024, 21);
  const auto planes = scene(cam.mount, 40.0);
  SfmFrame in;
  in.mount = cam.mount;
  in.motion_valid = true;
  in.sigma_z = 1e-3;
  tracker->process(in, kf_image);
  // 0.6 m on, turned 3 mrad left and pitched 1 mrad; the fusion predicted 2 mrad of turn.
  const CameraMotion m = cameraMotion(cam.mount, 0.6, 0.003, 0.001, 0.0);
  in.frame = 1;
  in.t_ns = 16'666'667;
  in.s_m = 0.6;
  in.yaw_rate_rps = 0.002 / 0.016666667;
  const SfmResult& r = tracker->process(in, render(kf_image, cam, planes, m));
  ASSERT_TRUE(r.valid) << r.status;
  EXPECT_NEAR(r.yaw_rad, 0.003, 1e-4);
  EXPECT_NEAR(r.pitch_rad, 0.001, 1e-4);
  EXPECT_NEAR(r.roll_rad, 0.0, 1e-4);
  EXPECT_NEAR(r.yaw_rate_rps, 0.003 / 0.016666667, 6e-3);
  EXPECT_GT(r.var_yaw, 0.0);
  EXPECT_LT(std::abs(r.yaw_rad - 0.003), 4.0 * std::sqrt(r.var_yaw));
  EXPECT_EQ(r.keyframe, 0);
  EXPECT_GT(r.direction.x(), 0.99);  // forward, in vehicle axes
}

}  // namespace

// The 2 x 2 mean (sfm.binning 2, the default) and the single pixels (1) both give the turn.
TEST(SfmTracker, RecoversTheVehiclesTurnAndPitch) {
  for (const int binning : {2, 1}) {
    SCOPED_TRACE(fmt::format("binning {}", binning));
    Config c = defaultConfig();
    c.sfm.binning = binning;
    recoverTurnAndPitch(c);
  }
}

// The keyframe is switched at a frame that still has an estimate once fewer than
// keyframe_min_matches match: the next frame would likely have none, and the turn since the
// keyframe would be lost with it (curve-r800's open section: half its frames at 20 Hz).
TEST(SfmTracker, KeyframeSwitchesWhileTheFrameStillHasAnEstimate) {
  auto run = [](int keyframe_min_matches) {
    Config c = defaultConfig();
    c.sfm.keyframe_min_matches = keyframe_min_matches;
    const CameraModel& cam = c.track.model;
    auto tracker = SfmTracker::create(c);
    EXPECT_TRUE(tracker.has_value());
    const cv::Mat kf_image = texture(1280, 1024, 23);
    SfmFrame in;
    in.mount = cam.mount;
    in.motion_valid = true;
    in.sigma_z = 1e-3;
    tracker->process(in, kf_image);
    in.frame = 1;
    in.t_ns = 16'666'667;
    in.s_m = 0.5;
    return tracker->process(in, render(kf_image, cam, scene(cam.mount, 1e6),
                                       cameraMotion(cam.mount, 0.5, 0.0, 0.0, 0.0)));
  };
  const SfmResult few = run(100000);
  ASSERT_TRUE(few.valid) << few.status;
  EXPECT_TRUE(few.keyframe_switched);
  EXPECT_EQ(few.next_keyframe, 1);
  const SfmResult enough = run(60);
  ASSERT_TRUE(enough.valid) << enough.status;
  EXPECT_GT(enough.kept, 60);
  EXPECT_FALSE(enough.keyframe_switched);
  EXPECT_EQ(enough.next_keyframe, 0);
}

namespace {

// One keyframe pair through a fresh tracker: the vehicle ran ds along a curve and turned by
// `yaw` (predicted exactly) over the ground alone, and two stripes of the image stand still as
// the rails' image does on a curve of constant radius (the track looks the same from every
// point of it): corners on them match in place.
struct StillRailsRun {
  SfmResult result;
  int kept_in_place = 0;  // kept matches on the still stripes that did not move
};
StillRailsRun curveWithStillRails(double ground_tolerance_px, double ds, double yaw) {
  Config c = defaultConfig();
  c.sfm.ground_tolerance_px = ground_tolerance_px;
  const CameraModel& cam = c.track.model;
  auto tracker = SfmTracker::create(c);
  EXPECT_TRUE(tracker.has_value());
  const cv::Mat kf_image = texture(1280, 1024, 31);
  const auto planes = scene(cam.mount, 1e6);
  SfmFrame in;
  in.mount = cam.mount;
  in.motion_valid = true;
  in.sigma_z = 1e-3;
  tracker->process(in, kf_image);
  cv::Mat cur = render(kf_image, cam, planes, cameraMotion(cam.mount, ds, yaw, 0.0, 0.0));
  const std::vector<cv::Rect> rails = {{380, 400, 140, 624}, {760, 400, 140, 624}};
  for (const cv::Rect& rail : rails) kf_image(rail).copyTo(cur(rail));
  in.frame = 1;
  in.t_ns = 50'000'000;
  in.s_m = ds;
  in.yaw_rate_rps = yaw / 0.05;
  StillRailsRun run{tracker->process(in, cur), 0};
  for (const Match& m : tracker->estimator().matches()) {
    const Feature& f = tracker->matchedKeyframeFeatures().points[static_cast<std::size_t>(m.kf)];
    bool on_rail = false;
    for (const cv::Rect& rail : rails) on_rail = on_rail || rail.contains(cv::Point(f.x, f.y));
    if (on_rail && (m.end_px - Eigen::Vector2d(f.x, f.y)).norm() < 0.5) ++run.kept_in_place;
  }
  return run;
}

}  // namespace

// The curve's under-read yaw (issue 8): corners on the rails, whose image stands still on a
// curve, were matched in place (within the first pass's tolerance of the true epipolar lines)
// and voted for no turn. A static point below the horizon cannot move less than the ground
// behind it does, so the ground plane rejects them.
TEST(SfmTracker, StillRailsOnACurveDoNotPullTheYawToZero) {
  const double yaw = 0.0008;
  const StillRailsRun on = curveWithStillRails(1.0, 1.4, yaw);
  const SfmResult& r = on.result;
  ASSERT_TRUE(r.valid) << r.status;
  EXPECT_EQ(on.kept_in_place, 0);
  EXPECT_NEAR(r.yaw_rad, yaw, 5e-5);
  EXPECT_LT(std::abs(r.yaw_rad - yaw), 4.0 * std::sqrt(r.var_yaw));
  EXPECT_NEAR(r.pitch_rad, 0.0, 1e-4);
  // The case is what it claims: with the epipolar residual alone corners matched in place are
  // kept and the yaw is pulled down.
  const StillRailsRun off = curveWithStillRails(0.0, 1.4, yaw);
  ASSERT_TRUE(off.result.valid) << off.result.status;
  EXPECT_GT(off.kept_in_place, 10);
  EXPECT_LT(off.result.yaw_rad, yaw - 1e-4);
}

TEST(SfmTracker, IdenticalOutputOverRunsAndThreadCounts) {
  const int before = cv::getNumThreads();
  const auto a = trackerRun(1);
  const auto b = trackerRun(1);
  const auto c2 = trackerRun(2);
  cv::setNumThreads(before);
  ASSERT_FALSE(a.empty());
  EXPECT_EQ(a, b);
  EXPECT_EQ(a, c2);
}

TEST(SfmTracker, TooFewFeaturesGiveAFlaggedResultNotAWildValue) {
  Config c = defaultConfig();
  auto tracker = SfmTracker::create(c);
  ASSERT_TRUE(tracker.has_value());
  // A fog-grey frame with a handful of corners.
  cv::Mat flat(1024, 1280, CV_16U, cv::Scalar(400));
  for (int i = 0; i < 5; ++i)
    cv::rectangle(flat, cv::Rect(200 + 150 * i, 500, 20, 20), cv::Scalar(900), cv::FILLED);
  SfmFrame in;
  in.mount = c.track.model.mount;
  in.motion_valid = true;
  for (int frame = 0; frame < 5; ++frame) {
    in.frame = frame;
    in.t_ns = frame * 16'666'667;
    in.s_m = 0.5 * frame;
    const SfmResult& r = tracker->process(in, flat);
    EXPECT_FALSE(r.valid);
    EXPECT_LT(r.features, c.sfm.min_matches);
    if (frame > 0) {
      EXPECT_EQ(r.status, "too few features");
    }
    EXPECT_EQ(r.yaw_rad, 0.0);
    EXPECT_EQ(r.yaw_rate_rps, 0.0);
    EXPECT_EQ(r.var_yaw, 0.0);
    EXPECT_TRUE(r.rotation_cov.allFinite());
  }
  EXPECT_EQ(tracker->counters().valid, 0);
  // And an image of the wrong kind of noise (no texture at all, 8-bit) as well.
  cv::Mat black(1024, 1280, CV_8U, cv::Scalar(0));
  in.frame = 5;
  in.t_ns = 5 * 16'666'667;
  in.s_m = 2.5;
  EXPECT_FALSE(tracker->process(in, black).valid);
}

TEST(SfmConfig, BadValuesAreRejectedWithFileLineAndKey) {
  const std::string minimal = R"(cameras:
  track:
    width: 1280
    height: 1024
    bit_depth: 10
    K: [1400, 0, 640, 0, 1400, 512, 0, 0, 1]
    mount:
      height_m: 2.6
      pitch_rad: 0.35
)";
  auto errorOf = [&](const std::string& sfm) {
    auto r = parseConfig(minimal + "sfm:\n" + sfm, "test.yaml");
    return r ? std::string("accepted") : r.error().message;
  };
  EXPECT_EQ(errorOf("  knn: 0\n"), "test.yaml:11: sfm.knn: must be in [1, 20], got 0");
  EXPECT_EQ(errorOf("  epipole_tolerance_px: 0\n"),
            "test.yaml:11: sfm.epipole_tolerance_px: must be in [0.01, 50], got 0");
  EXPECT_EQ(
      errorOf("  epipole_tolerance_px: 2\n  coarse_tolerance_px: 1\n"),
      "test.yaml:12: sfm.coarse_tolerance_px: must be >= sfm.epipole_tolerance_px (2), got 1");
  EXPECT_EQ(errorOf("  max_features: 100\n  min_matches: 300\n"),
            "test.yaml:12: sfm.min_matches: must be <= sfm.max_features (100), got 300");
  EXPECT_EQ(errorOf("  max_features: 20\n"),
            "test.yaml:11: sfm.max_features: must be at least one per grid cell (8 x 8), got 20");
  EXPECT_EQ(errorOf("  keyframe_min_fraction: 1.5\n"),
            "test.yaml:11: sfm.keyframe_min_fraction: must be in [0, 1], got 1.5");
  EXPECT_EQ(errorOf("  fast_threshold: -3\n"),
            "test.yaml:11: sfm.fast_threshold: must be in [1, 200], got -3");
  EXPECT_EQ(errorOf("  min_baseline_m: nope\n"),
            "test.yaml:11: sfm.min_baseline_m: expected a number, got 'nope'");
  EXPECT_EQ(errorOf("  ground_half_width_m: 0.1\n"),
            "test.yaml:11: sfm.ground_half_width_m: must be in [0.3, 20], got 0.1");
  EXPECT_EQ(errorOf("  keyframe_min_matches: 20\n"),
            "test.yaml:11: sfm.keyframe_min_matches: must be >= sfm.min_matches (30), got 20");
  EXPECT_EQ(errorOf("  binning: 3\n"), "test.yaml:11: sfm.binning: must be 1, 2 or 4, got 3");
  EXPECT_EQ(errorOf("  binning: 0\n"), "test.yaml:11: sfm.binning: must be in [1, 4], got 0");
  EXPECT_EQ(errorOf("  binning: 4\n"), "accepted");
  EXPECT_EQ(errorOf("  gn_iterations: 3\n"), "accepted");
  {
    std::string odd = minimal;
    odd.replace(odd.find("width: 1280"), 11, "width: 1282");
    auto r = parseConfig(odd + "sfm:\n  binning: 4\n", "test.yaml");
    ASSERT_FALSE(r.has_value());
    EXPECT_EQ(r.error().message,
              "test.yaml:11: sfm.binning: must divide the track camera's size (1282x1024), got 4");
    std::string tiny = minimal;
    tiny.replace(tiny.find("width: 1280"), 11, "width: 256");
    tiny.replace(tiny.find("height: 1024"), 12, "height: 256");
    tiny.replace(tiny.find("[1400, 0, 640, 0, 1400, 512"), 27, "[280, 0, 128, 0, 280, 128");
    r = parseConfig(tiny + "sfm:\n  binning: 4\n", "test.yaml");
    ASSERT_FALSE(r.has_value());
    EXPECT_EQ(r.error().message,
              "test.yaml:11: sfm.binning: leaves a 64x64 image, smaller than the 72 px the "
              "features need");
  }
  // A budget smaller than the grid is refused by the module itself.
  Config c = defaultConfig();
  c.sfm.max_features = 10;
  auto t = SfmTracker::create(c);
  ASSERT_FALSE(t.has_value());
  EXPECT_NE(t.error().message.find("sfm.max_features"), std::string::npos);
}
