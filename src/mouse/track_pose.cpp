#include "mouse/track_pose.hpp"

#include <Eigen/Cholesky>
#include <algorithm>
#include <array>
#include <cmath>
#include <cstdio>
#include <cstdlib>

namespace trainmouse::mouse {

namespace {

constexpr int kParams = 6;  // pitch, roll, yaw, height, lateral offsets of the mount; curvature
// Two parallel rails fix the rail plane only up to one combination of roll and height (each
// image line gives a direction, not a depth), so roll stays at the calibrated mount: the body
// rolls little over its own rails.
constexpr int kRoll = 1;
using Params = Eigen::Matrix<double, kParams, 1>;

Mount applyParams(const Mount& base, const Params& p) {
  Mount m = base;
  m.pitch_rad += p[0];
  m.roll_rad += p[1];
  m.yaw_rad += p[2];
  m.height_m += p[3];
  m.y_m += p[4];
  return m;
}

// Lateral position of one rail's inner edge at x ahead, vehicle frame.
double railEdgeY(int side, double half_gauge, double kappa, double x) {
  return side * half_gauge + 0.5 * kappa * x * x;
}

template <class Pixel>
double horizontalGradient(const cv::Mat& img, int v, int u) {
  const Pixel* a = img.ptr<Pixel>(v - 1);
  const Pixel* b = img.ptr<Pixel>(v);
  const Pixel* c = img.ptr<Pixel>(v + 1);
  const double da = double(a[u + 1]) - double(a[u - 1]);
  const double db = double(b[u + 1]) - double(b[u - 1]);
  const double dc = double(c[u + 1]) - double(c[u - 1]);
  return 0.125 * (da + 2.0 * db + dc);
}

double gradientAt(const cv::Mat& img, int v, int u) {
  return img.depth() == CV_8U ? horizontalGradient<std::uint8_t>(img, v, u)
                              : horizontalGradient<std::uint16_t>(img, v, u);
}

}  // namespace

Eigen::Matrix3d topViewToGround(const TopViewGeometry& g, const Mount& nominal,
                                const Mount& actual) {
  // Ground (x, y, 1) -> homogeneous normalised camera coordinates: R^T [e1 e2 -C].
  auto groundToCamera = [](const Mount& m) {
    const Eigen::Matrix3d R = cameraToVehicle(m);
    const Eigen::Vector3d C = cameraCentreInVehicle(m);
    Eigen::Matrix3d A;
    A.col(0) = Eigen::Vector3d::UnitX();
    A.col(1) = Eigen::Vector3d::UnitY();
    A.col(2) = -C;
    return Eigen::Matrix3d(R.transpose() * A);
  };
  const Eigen::Matrix3d H_n = groundToCamera(nominal);
  const Eigen::Matrix3d H_a = groundToCamera(actual);
  Eigen::Matrix3d Q = H_a.inverse() * H_n * g.pixelToGroundMatrix();
  return Q / Q(2, 2);
}

TrackPoseEstimator::TrackPoseEstimator(const CameraModel& camera, const TopViewGeometry& region,
                                       const TrackPoseParams& params)
    : camera_(camera), region_(region), params_(params) {
  // Sample the image rows from the far edge of the rectified region down to the bottom: the
  // near rows see the rails widest apart and locate them best.
  const Eigen::Matrix3d R = cameraToVehicle(camera.mount);
  const Eigen::Vector3d C = cameraCentreInVehicle(camera.mount);
  const Eigen::Vector3d far(region.ahead_max_m, 0.0, 0.0);
  const double v_far = projectToPixel(camera, R.transpose() * (far - C)).y();
  const int first = std::max(2, static_cast<int>(std::ceil(v_far)));
  for (int v = first; v <= camera.height - 3; v += std::max(1, params.row_step)) rows_.push_back(v);
  const std::size_t n = 2 * rows_.size() + 8;
  samples_.reserve(n);
  residuals_.reserve(n);
  sorted_.reserve(n);
  r0_.reserve(n);
  r1_.reserve(n);
  inlier_.reserve(n);
  jacobian_.resize(static_cast<Eigen::Index>(n), 6);
  reset();
}

void TrackPoseEstimator::reset() {
  last_ = TrackPose{};
  last_.mount = camera_.mount;
  have_last_ = false;
}

bool TrackPoseEstimator::findEdges(const cv::Mat& raw, const TrackPose& prior, double window) {
  samples_.clear();
  const Eigen::Matrix3d R = cameraToVehicle(prior.mount);
  const Eigen::Vector3d C = cameraCentreInVehicle(prior.mount);
  const double half_gauge = 0.5 * params_.gauge_m;
  const double min_contrast = std::ldexp(3.0, camera_.bit_depth - 8);  // DN per pixel
  const int w = static_cast<int>(std::ceil(window));
  for (const int v : rows_) {
    for (const int side : {+1, -1}) {
      // The ground point of this rail edge that projects onto row v (Newton on x).
      double x = region_.ahead_max_m;
      bool found = false;
      Eigen::Vector2d px;
      for (int it = 0; it < 8; ++it) {
        auto project = [&](double xx) {
          const Eigen::Vector3d P(xx, railEdgeY(side, half_gauge, prior.curvature_1pm, xx), 0.0);
          const Eigen::Vector3d pc = R.transpose() * (P - C);
          return pc.z() > 1e-3 ? projectToPixel(camera_, pc) : Eigen::Vector2d(-1e9, -1e9);
        };
        px = project(x);
        const Eigen::Vector2d px2 = project(x + 1e-3);
        const double dvdx = (px2.y() - px.y()) / 1e-3;
        if (px.y() < -1e8 || !(std::abs(dvdx) > 1e-9)) break;
        const double step = (px.y() - v) / dvdx;
        x = std::clamp(x - step, 0.5, 200.0);
        if (std::abs(px.y() - v) < 0.05) {
          found = true;
          break;
        }
      }
      if (!found) continue;
      const int u0 = static_cast<int>(std::lround(px.x()));
      const int lo = std::max(2, u0 - w), hi = std::min(camera_.width - 3, u0 + w);
      if (hi - lo < 4) continue;
      // Left rail's inner edge: bright rail head to darker bed, so the gradient falls; right: rises.
      const double sign = side > 0 ? -1.0 : 1.0;
      int best = -1;
      double best_g = min_contrast;
      for (int u = lo; u <= hi; ++u) {
        const double g = sign * gradientAt(raw, v, u);
        if (g > best_g) {
          best_g = g;
          best = u;
        }
      }
      if (best <= lo || best >= hi) continue;  // none, or at the window edge: not this rail's
      // Centroid of the gradient over its contiguous positive run, at most 3 pixels each side.
      double sw = 0.0, su = 0.0;
      for (int u = best; u >= std::max(1, best - 3); --u) {
        const double g = sign * gradientAt(raw, v, u);
        if (g <= 0.0) break;
        sw += g;
        su += g * u;
      }
      for (int u = best + 1; u <= std::min(camera_.width - 2, best + 3); ++u) {
        const double g = sign * gradientAt(raw, v, u);
        if (g <= 0.0) break;
        sw += g;
        su += g * u;
      }
      EdgeSample s;
      s.u = su / sw;
      s.v = v;
      s.side = side;
      const Eigen::Vector2d xn = pixelToNormalised(camera_, {s.u, s.v});
      s.xn = xn.x();
      s.yn = xn.y();
      samples_.push_back(s);
    }
  }
  return static_cast<int>(samples_.size()) >= params_.min_points;
}

TrackPose TrackPoseEstimator::fit(const TrackPose& start) {
  const double half_gauge = 0.5 * params_.gauge_m;
  const double f = camera_.fx();
  const Mount base = camera_.mount;
  Params p;
  p << start.mount.pitch_rad - base.pitch_rad, start.mount.roll_rad - base.roll_rad,
      start.mount.yaw_rad - base.yaw_rad, start.mount.height_m - base.height_m,
      start.mount.y_m - base.y_m, start.curvature_1pm;
  std::vector<char>& inlier = inlier_;
  inlier.assign(samples_.size(), 1);

  // Lateral miss of each edge point's ray from its rail on the ground, in image pixels.
  auto residuals = [&](const Params& q, std::vector<double>& out) {
    const Mount m = applyParams(base, q);
    const Eigen::Matrix3d R = cameraToVehicle(m);
    const Eigen::Vector3d C = cameraCentreInVehicle(m);
    out.resize(samples_.size());
    for (std::size_t i = 0; i < samples_.size(); ++i) {
      const EdgeSample& s = samples_[i];
      const Eigen::Vector3d ray = R * Eigen::Vector3d(s.xn, s.yn, 1.0);
      if (!(ray.z() < -1e-6)) {
        out[i] = 1e3;  // above the horizon for this pose
        continue;
      }
      const double t = -C.z() / ray.z();
      const Eigen::Vector3d X = C + t * ray;
      out[i] = (X.y() - railEdgeY(s.side, half_gauge, q[5], X.x())) * f / t;
    }
  };

  static constexpr std::array<double, kParams> kStep{1e-6, 1e-6, 1e-6, 1e-5, 1e-5, 1e-7};
  std::vector<double>& r0 = r0_;
  std::vector<double>& r1 = r1_;
  if (jacobian_.rows() < static_cast<Eigen::Index>(samples_.size()))
    jacobian_.resize(static_cast<Eigen::Index>(2 * rows_.size() + 8), kParams);
  auto& J = jacobian_;
  const std::array<int, 3> rounds{3, 3, 2};
  double rms = 0.0;
  int used = 0;
  for (std::size_t round = 0; round < rounds.size(); ++round) {
    for (int it = 0; it < rounds[round]; ++it) {
      residuals(p, r0);
      if (getenv("TM_DEBUG")) { double ss=0; for (double x: r0) ss+=x*x; fprintf(stderr, "round %zu it %d rms %.4f p %s\n", round, it, std::sqrt(ss/r0.size()), ""); for (int k=0;k<6;++k) fprintf(stderr, " %.6g", p[k]); fprintf(stderr,"\n"); }
      for (int k = 0; k < kParams; ++k) {
        if (k == kRoll) {
          J.col(k).setZero();
          continue;
        }
        Params q = p;
        q[k] += kStep[static_cast<std::size_t>(k)];
        residuals(q, r1);
        for (std::size_t i = 0; i < samples_.size(); ++i)
          J(static_cast<Eigen::Index>(i), k) = (r1[i] - r0[i]) / kStep[static_cast<std::size_t>(k)];
      }
      Eigen::Matrix<double, kParams, kParams> A = Eigen::Matrix<double, kParams, kParams>::Zero();
      Params b = Params::Zero();
      for (std::size_t i = 0; i < samples_.size(); ++i) {
        if (!inlier[i]) continue;
        const auto row = J.row(static_cast<Eigen::Index>(i));
        A.noalias() += row.transpose() * row;
        b.noalias() += row.transpose() * r0[i];
      }
      A.diagonal() *= 1.0 + 1e-9;
      A(kRoll, kRoll) += 1.0;
      const Params step = A.ldlt().solve(-b);
      if (!step.allFinite()) break;
      p += step;
      if (step.head<3>().cwiseAbs().maxCoeff() < 1e-9 && std::abs(step[3]) < 1e-8) break;
    }
    // Keep the points that fit: a robust scale from the median, then a fixed multiple of it.
    residuals(p, r0);
    residuals_.clear();
    for (std::size_t i = 0; i < samples_.size(); ++i) residuals_.push_back(std::abs(r0[i]));
    std::vector<double>& sorted = sorted_;
    sorted.assign(residuals_.begin(), residuals_.end());
    std::nth_element(sorted.begin(), sorted.begin() + static_cast<long>(sorted.size() / 2),
                     sorted.end());
    const double sigma = 1.4826 * sorted[sorted.size() / 2];
    const double limit = std::max(3.0 * sigma, 0.25);
    used = 0;
    double ss = 0.0;
    for (std::size_t i = 0; i < samples_.size(); ++i) {
      inlier[i] = residuals_[i] <= limit ? 1 : 0;
      if (inlier[i]) {
        ++used;
        ss += r0[i] * r0[i];
      }
    }
    rms = used > 0 ? std::sqrt(ss / used) : 0.0;
  }
  TrackPose pose;
  pose.mount = applyParams(base, p);
  pose.curvature_1pm = p[5];
  pose.rms_px = rms;
  pose.edge_points = used;
  pose.valid = p.allFinite() && used >= params_.min_points && rms <= 1.0 &&
               std::abs(p[0]) < 0.1 && std::abs(p[1]) < 0.1 && std::abs(p[2]) < 0.1 &&
               std::abs(p[3]) < 0.5 && std::abs(p[4]) < 0.5 && std::abs(p[5]) < 0.02;
  return pose;
}

TrackPose TrackPoseEstimator::estimate(const cv::Mat& raw) {
  const double window = have_last_ ? params_.search_px : params_.wide_search_px;
  TrackPose pose;
  if (findEdges(raw, last_, window)) pose = fit(last_);
  if (!pose.valid) {
    TrackPose kept = last_;
    kept.valid = false;
    kept.edge_points = pose.edge_points;
    kept.rms_px = pose.rms_px;
    have_last_ = false;  // search wide on the next frame
    return kept;
  }
  last_ = pose;
  have_last_ = true;
  return pose;
}

}  // namespace trainmouse::mouse
