#include "mouse/track_pose.hpp"

#include <Eigen/Cholesky>
#include <algorithm>
#include <array>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <limits>

namespace trainmouse::mouse {

namespace {

// Fitted: pitch, yaw, height and lateral offset of the mount, track curvature at the vehicle and
// its rate along the track, rail head width. The rate is fitted because a transition curve seen
// over 25 m with one curvature reads as the curvature some 11 m ahead: a lead the yaw rate would
// carry through the whole clothoid.
// Two parallel rails fix the rail plane only up to one combination of roll and height (each
// image line gives a direction, not a depth), so roll stays at the calibrated mount: the body
// rolls little over its own rails.
constexpr int kParams = 7;
constexpr int kPolylinePoints = 48;
using Params = Eigen::Matrix<double, kParams, 1>;
using Normal = Eigen::Matrix<double, kParams, kParams>;

Mount applyParams(const Mount& base, const Params& p) {
  Mount m = base;
  m.pitch_rad += p[0];
  m.yaw_rad += p[1];
  m.height_m += p[2];
  m.y_m += p[3];
  return m;
}

Eigen::Matrix3d cross(const Eigen::Vector3d& w) {
  Eigen::Matrix3d m;
  m << 0, -w.z(), w.y(), w.z(), 0, -w.x(), -w.y(), w.x(), 0;
  return m;
}

// Lateral position of a rail head edge at x ahead, vehicle frame: curvature kappa + rate * x.
double railEdgeY(int side, bool outer, double half_gauge, double head_width, double kappa,
                 double rate, double x) {
  return side * (half_gauge + (outer ? head_width : 0.0)) + 0.5 * kappa * x * x +
         rate * x * x * x / 6.0;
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

// Bilinear brightness at a sub-pixel position (inside the image by at least one pixel).
template <class Pixel>
double bilinear(const cv::Mat& img, double u, double v) {
  const int u0 = static_cast<int>(u), v0 = static_cast<int>(v);
  const double fu = u - u0, fv = v - v0;
  const Pixel* a = img.ptr<Pixel>(v0);
  const Pixel* b = img.ptr<Pixel>(v0 + 1);
  return (1.0 - fv) * ((1.0 - fu) * a[u0] + fu * a[u0 + 1]) +
         fv * ((1.0 - fu) * b[u0] + fu * b[u0 + 1]);
}

double brightnessAt(const cv::Mat& img, double u, double v) {
  return img.depth() == CV_8U ? bilinear<std::uint8_t>(img, u, v)
                              : bilinear<std::uint16_t>(img, u, v);
}

constexpr double kFootBinM = 0.005;
// Dropping an edge that fits far worse than the best (fit()).
constexpr double kEdgeDropFactor = 4.0;
constexpr double kEdgeDropFloorPx = 1.0;
constexpr double kHeadWidthPrior = 1.0;  // px^2 / m^2: negligible beside one edge point's 1e4
constexpr int kFootFirstBin = 3;         // 15 mm: past the blur of the gauge face's own edge
constexpr int kFootSteelEndBin = 11;     // 55 mm
constexpr int kFootBedBin = 20;          // 100 mm
constexpr double kFootNearM = TrackPose::kRaisedNearM;  // rails resolved well enough
constexpr double kFootFarM = TrackPose::kRaisedFarM;
static_assert(TrackPose::kRaisedBands * TrackPose::kRaisedBandM >= kFootFarM - kFootNearM);

// The foot's steel (15 .. 55 mm inside the gauge face) against the bed beyond it (100 .. 200
// mm) of one rail's summed profile over n rows. Fixed bands, not the best split: the best of
// many splits finds a step in any texture.
double footStep(const std::array<double, TrackPoseEstimator::kFootBins>& prof, int n) {
  auto mean = [&](int a, int b) {
    double sum = 0.0;
    for (int k = a; k < b; ++k) sum += prof[static_cast<std::size_t>(k)];
    return sum / (b - a) / n;
  };
  return std::abs(mean(kFootFirstBin, kFootSteelEndBin) -
                  mean(kFootBedBin, TrackPoseEstimator::kFootBins));
}

}  // namespace

void TrackPoseEstimator::measureRailFoot(const cv::Mat& raw, TrackPose& pose) {
  const Eigen::Matrix3d R = cameraToVehicle(pose.mount);
  const Eigen::Vector3d C = cameraCentreInVehicle(pose.mount);
  const double half_gauge = 0.5 * params_.gauge_m;
  for (auto& band : foot_profile_)
    for (auto& p : band) p.fill(0.0);
  for (auto& r : foot_rows_) r = {0, 0};
  std::array<double, kFootBins> line{};
  for (const int v : rows_) {
    // The ground point of this row on the track centre line, then along the row's x.
    const Eigen::Vector2d xn = pixelToNormalised(camera_, {0.5 * camera_.width, double(v)});
    const Eigen::Vector3d ray = R * Eigen::Vector3d(xn.x(), xn.y(), 1.0);
    if (!(ray.z() < -1e-6)) continue;
    const double x = C.x() - C.z() / ray.z() * ray.x();
    if (x < kFootNearM || x >= kFootFarM) continue;
    const auto band = static_cast<std::size_t>(std::min(
        TrackPose::kRaisedBands - 1, static_cast<int>((x - kFootNearM) / TrackPose::kRaisedBandM)));
    for (int side = 0; side < 2; ++side) {
      const int sgn = side == 0 ? +1 : -1;
      bool inside = true;
      double sum = 0.0, sum2 = 0.0;
      int n = 0;
      for (int k = 0; k < kFootBins && inside; ++k) {
        const double o = k * kFootBinM;
        const Eigen::Vector3d P(x,
                                railEdgeY(sgn, false, half_gauge, 0.0, pose.curvature_1pm,
                                          pose.curvature_rate_1pm2, x) -
                                    sgn * o,
                                0.0);
        const Eigen::Vector3d pc = R.transpose() * (P - C);
        const Eigen::Vector2d px = projectToPixel(camera_, pc);
        if (!(px.x() >= 1.0 && px.x() < camera_.width - 2.0 && px.y() >= 1.0 &&
              px.y() < camera_.height - 2.0)) {
          inside = false;
          break;
        }
        line[static_cast<std::size_t>(k)] = brightnessAt(raw, px.x(), px.y());
        if (k >= kFootFirstBin) {
          sum += line[static_cast<std::size_t>(k)];
          sum2 += line[static_cast<std::size_t>(k)] * line[static_cast<std::size_t>(k)];
          ++n;
        }
      }
      if (!inside || n < 2) continue;
      const double mean = sum / n;
      const double sd = std::sqrt(std::max(0.0, sum2 / n - mean * mean));
      if (!(sd > 1e-6)) continue;
      auto& prof = foot_profile_[band][static_cast<std::size_t>(side)];
      for (int k = kFootFirstBin; k < kFootBins; ++k)
        prof[static_cast<std::size_t>(k)] += (line[static_cast<std::size_t>(k)] - mean) / sd;
      ++foot_rows_[band][static_cast<std::size_t>(side)];
    }
  }
  // Per band and over all of them; per rail, the weaker rail decides.
  std::array<FootProfile, 2> all{};
  std::array<int, 2> all_rows{0, 0};
  for (int b = 0; b < TrackPose::kRaisedBands; ++b) {
    const auto bi = static_cast<std::size_t>(b);
    double step = std::numeric_limits<double>::infinity();
    for (std::size_t side = 0; side < 2; ++side) {
      const int n = foot_rows_[bi][side];
      for (int k = 0; k < kFootBins; ++k)
        all[side][static_cast<std::size_t>(k)] +=
            foot_profile_[bi][side][static_cast<std::size_t>(k)];
      all_rows[side] += n;
      step = n == 0 ? 0.0 : std::min(step, footStep(foot_profile_[bi][side], n));
    }
    const int rows = std::min(foot_rows_[bi][0], foot_rows_[bi][1]);
    pose.raised_band_step[bi] = rows > 0 ? static_cast<float>(step) : 0.0f;
    pose.raised_band_rows[bi] = static_cast<std::uint8_t>(std::min(rows, 255));
  }
  double step = std::numeric_limits<double>::infinity();
  for (std::size_t side = 0; side < 2; ++side)
    step = all_rows[side] == 0 ? 0.0 : std::min(step, footStep(all[side], all_rows[side]));
  const double offset = 0.5 * (kFootSteelEndBin + kFootBedBin) * kFootBinM;
  pose.raised_step = std::isfinite(step) ? step : 0.0;
  pose.raised_offset_m = offset;
  pose.raised_rows = std::min(all_rows[0], all_rows[1]);
}

double TrackPose::raisedStepBetween(double near_m, double far_m, int& rows) const {
  double sum = 0.0;
  rows = 0;
  for (int b = 0; b < kRaisedBands; ++b) {
    const double lo = kRaisedNearM + b * kRaisedBandM, hi = lo + kRaisedBandM;
    if (hi <= near_m || lo >= far_m) continue;
    const int n = raised_band_rows[static_cast<std::size_t>(b)];
    sum += n * static_cast<double>(raised_band_step[static_cast<std::size_t>(b)]);
    rows += n;
  }
  return rows > 0 ? sum / rows : 0.0;
}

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
  const Eigen::Vector3d far(std::max(region.ahead_max_m, params.far_m), 0.0, 0.0);
  const double v_far = projectToPixel(camera, R.transpose() * (far - C)).y();
  const int first = std::max(2, static_cast<int>(std::ceil(v_far)));
  for (int v = first; v <= camera.height - 3; v += std::max(1, params.row_step)) rows_.push_back(v);
  const std::size_t n = 4 * rows_.size() + 8;
  polyline_.reserve(kPolylinePoints);
  samples_.reserve(n);
  residuals_.reserve(n);
  sorted_.reserve(n);
  r0_.reserve(n);
  r1_.reserve(n);
  inlier_.reserve(n);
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
  for (const int edge : {0, 1, 2, 3}) {
    const int side = edge < 2 ? +1 : -1;
    const bool outer = edge == 0 || edge == 3;
    // The edge's image as a polyline (near to far, rows falling), read off per sampled row.
    polyline_.clear();
    for (int k = 0; k < kPolylinePoints; ++k) {
      const double x = 1.0 * std::pow((params_.far_m + 10.0) / 1.0,
                                      static_cast<double>(k) / (kPolylinePoints - 1));
      const Eigen::Vector3d P(x,
                              railEdgeY(side, outer, half_gauge, prior.head_width_m,
                                        prior.curvature_1pm, prior.curvature_rate_1pm2, x),
                              0.0);
      const Eigen::Vector3d pc = R.transpose() * (P - C);
      if (pc.z() > 1e-3) polyline_.push_back(projectToPixel(camera_, pc));
    }
    std::size_t seg = 0;
    for (auto row = rows_.rbegin(); row != rows_.rend(); ++row) {  // bottom up: x grows
      const int v = *row;
      while (seg + 1 < polyline_.size() && polyline_[seg + 1].y() > v) ++seg;
      if (seg + 1 >= polyline_.size() || polyline_[seg].y() < v) continue;
      const Eigen::Vector2d& a = polyline_[seg];
      const Eigen::Vector2d& b = polyline_[seg + 1];
      const double f = (a.y() - v) / (a.y() - b.y());
      const Eigen::Vector2d px = a + f * (b - a);
      const int u0 = static_cast<int>(std::lround(px.x()));
      const int lo = std::max(2, u0 - w), hi = std::min(camera_.width - 3, u0 + w);
      if (hi - lo < 4) continue;
      // Left rail's inner edge: bright rail head to darker bed, so the gradient falls; its outer
      // edge and the right rail's inner edge rise.
      const double sign = (side > 0) != outer ? -1.0 : 1.0;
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
      s.outer = outer;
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
  p << start.mount.pitch_rad - base.pitch_rad, start.mount.yaw_rad - base.yaw_rad,
      start.mount.height_m - base.height_m, start.mount.y_m - base.y_m, start.curvature_1pm,
      start.head_width_m, start.curvature_rate_1pm2;
  inlier_.assign(samples_.size(), 1);
  r0_.resize(samples_.size());

  // Residual of each edge point: the lateral miss of its ray from its rail edge on the ground,
  // in image pixels; with the analytic Jacobian when A and b are given.
  auto evaluate = [&](const Params& q, Normal* A, Params* b) {
    const Mount m = applyParams(base, q);
    const Eigen::Matrix3d Rz = rotationZ(m.yaw_rad), Ry = rotationY(m.pitch_rad);
    const Eigen::Matrix3d rest = rotationX(m.roll_rad) * cameraAxesToVehicle();
    const Eigen::Matrix3d R = Rz * Ry * rest;
    const Eigen::Matrix3d dR_pitch = Rz * Ry * cross(Eigen::Vector3d::UnitY()) * rest;
    const Eigen::Matrix3d dR_yaw = cross(Eigen::Vector3d::UnitZ()) * R;
    const Eigen::Vector3d C = cameraCentreInVehicle(m);
    const double kappa = q[4], head = q[5], rate = q[6];
    for (std::size_t i = 0; i < samples_.size(); ++i) {
      const EdgeSample& s = samples_[i];
      const Eigen::Vector3d xt(s.xn, s.yn, 1.0);
      const Eigen::Vector3d ray = R * xt;
      if (!(ray.z() < -1e-6)) {
        r0_[i] = 1e3;  // above the horizon for this pose
        continue;
      }
      const double t = -C.z() / ray.z();
      const Eigen::Vector3d X = C + t * ray;
      const double miss = X.y() - railEdgeY(s.side, s.outer, half_gauge, head, kappa, rate, X.x());
      const double r = miss * f / t;
      r0_[i] = r;
      if (!A || !inlier_[i]) continue;
      // d(miss)/dX = (-(kappa x + rate x^2 / 2), 1, 0); t = -C_z / ray_z.
      const double slope = (kappa + 0.5 * rate * X.x()) * X.x();
      auto dr = [&](const Eigen::Vector3d& dX, double dt) {
        return (dX.y() - slope * dX.x()) * f / t - r * dt / t;
      };
      Params J;
      {
        const Eigen::Vector3d d = dR_pitch * xt;
        const double dt = C.z() * d.z() / (ray.z() * ray.z());
        J[0] = dr(t * d + dt * ray, dt);
      }
      {
        const Eigen::Vector3d d = dR_yaw * xt;
        const double dt = C.z() * d.z() / (ray.z() * ray.z());
        J[1] = dr(t * d + dt * ray, dt);
      }
      {
        const double dt = -1.0 / ray.z();
        J[2] = dr(Eigen::Vector3d::UnitZ() + dt * ray, dt);
      }
      J[3] = dr(Eigen::Vector3d::UnitY(), 0.0);
      J[4] = -0.5 * X.x() * X.x() * f / t;
      J[5] = s.outer ? -s.side * f / t : 0.0;
      J[6] = -X.x() * X.x() * X.x() / 6.0 * f / t;
      A->noalias() += J * J.transpose();
      b->noalias() += J * r;
    }
  };

  const std::array<int, 3> rounds{2, 2, 1};
  double rms = 0.0;
  int used = 0;
  Normal A_last = Normal::Identity();
  for (std::size_t round = 0; round < rounds.size(); ++round) {
    for (int it = 0; it < rounds[round]; ++it) {
      Normal A = Normal::Zero();
      Params b = Params::Zero();
      evaluate(p, &A, &b);
      // A weak pull of the head width to where it started: without an outer edge (dropped
      // below) the width is not seen, and the rest of the fit does not need it.
      A(5, 5) += kHeadWidthPrior;
      b[5] += kHeadWidthPrior * (p[5] - start.head_width_m);
      A.diagonal() *= 1.0 + 1e-9;
      A_last = A;
      const Params step = A.ldlt().solve(-b);
      if (!step.allFinite()) break;
      p += step;
      if (step.head<2>().cwiseAbs().maxCoeff() < 1e-9 && std::abs(step[2]) < 1e-8) break;
    }
    // Keep the points that fit: a robust scale from the median, then a fixed multiple of it.
    evaluate(p, nullptr, nullptr);
    residuals_.clear();
    for (std::size_t i = 0; i < samples_.size(); ++i) residuals_.push_back(std::abs(r0_[i]));
    sorted_.assign(residuals_.begin(), residuals_.end());
    std::nth_element(sorted_.begin(), sorted_.begin() + static_cast<long>(sorted_.size() / 2),
                     sorted_.end());
    const double sigma = 1.4826 * sorted_[sorted_.size() / 2];
    const double limit = std::max(3.0 * sigma, 0.25);
    used = 0;
    double ss = 0.0;
    for (std::size_t i = 0; i < samples_.size(); ++i) {
      inlier_[i] = residuals_[i] <= limit ? 1 : 0;
      if (inlier_[i]) {
        ++used;
        ss += r0_[i] * r0_[i];
      }
    }
    // An edge that fits far worse than the best one is not that edge: a rail head whose field
    // side barely differs from the ballast gives the detector stones, not the head. Drop the
    // edge, not the frame.
    std::array<double, 4> edge_median{};
    for (int edge = 0; edge < 4; ++edge) {
      sorted_.clear();
      for (std::size_t i = 0; i < samples_.size(); ++i)
        if (edgeOf(samples_[i]) == edge) sorted_.push_back(residuals_[i]);
      if (sorted_.size() < 4) {
        edge_median[static_cast<std::size_t>(edge)] = std::numeric_limits<double>::infinity();
        continue;
      }
      std::nth_element(sorted_.begin(), sorted_.begin() + static_cast<long>(sorted_.size() / 2),
                       sorted_.end());
      edge_median[static_cast<std::size_t>(edge)] = sorted_[sorted_.size() / 2];
    }
    const double best = *std::min_element(edge_median.begin(), edge_median.end());
    const double edge_limit = std::max(kEdgeDropFactor * best, kEdgeDropFloorPx);
    used = 0;
    ss = 0.0;
    for (std::size_t i = 0; i < samples_.size(); ++i) {
      if (edge_median[static_cast<std::size_t>(edgeOf(samples_[i]))] > edge_limit) inlier_[i] = 0;
      if (inlier_[i]) {
        ++used;
        ss += r0_[i] * r0_[i];
      }
    }
    rms = used > 0 ? std::sqrt(ss / used) : 0.0;
  }
  TrackPose pose;
  pose.mount = applyParams(base, p);
  pose.curvature_1pm = p[4];
  pose.curvature_rate_1pm2 = p[6];
  pose.head_width_m = p[5];
  pose.rms_px = rms;
  pose.edge_points = used;
  pose.valid = p.allFinite() && used >= params_.min_points && rms <= 1.0 && std::abs(p[0]) < 0.1 &&
               std::abs(p[1]) < 0.1 && std::abs(p[2]) < 0.5 && std::abs(p[3]) < 0.5 &&
               std::abs(p[4]) < 0.02 && p[5] > 0.02 && p[5] < 0.2 && std::abs(p[6]) < 1e-3;
  // Covariance of pitch and height from the fit, with the residual scale of the edge points.
  const Normal cov = A_last.ldlt().solve(Normal::Identity()) * (rms * rms);
  pose.pitch_var = cov(0, 0);
  pose.height_var = cov(2, 2);
  pose.pitch_height_cov = cov(0, 2);
  pose.curvature_var = cov(4, 4);
  pose.curvature_rate_var = cov(6, 6);
  pose.curvature_cov = cov(4, 6);
  return pose;
}

TrackPose TrackPoseEstimator::estimate(const cv::Mat& raw) {
  const double window = have_last_ ? params_.search_px : params_.wide_search_px;
  TrackPose pose;
  if (findEdges(raw, last_, window)) pose = fit(last_);
  // After a wide search, look again closely around what it found: fewer stray edges.
  if (!have_last_ && pose.valid && findEdges(raw, pose, params_.search_px)) pose = fit(pose);
  if (!pose.valid) {
    TrackPose kept = last_;
    kept.valid = false;
    kept.edge_points = pose.edge_points;
    kept.rms_px = pose.rms_px;
    have_last_ = false;  // search wide on the next frame
    return kept;
  }
  measureRailFoot(raw, pose);
  last_ = pose;
  have_last_ = true;
  return pose;
}

}  // namespace trainmouse::mouse
