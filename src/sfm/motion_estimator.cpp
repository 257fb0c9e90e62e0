#include "sfm/motion_estimator.hpp"

#include <fmt/format.h>

#include <Eigen/Cholesky>
#include <Eigen/Geometry>
#include <algorithm>
#include <array>
#include <cmath>
#include <limits>

namespace trainmouse::sfm {

namespace {

constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();
constexpr int kPatch = 3;  // refinement patch half size: 7x7
constexpr int kRefineIterations = 6;
constexpr double kMaxRefineMove = 3.0;  // px from the corner found: beyond, a wrong match
constexpr double kMinDepthOffGround =
    2.0;  // m: the nearest structure a ray above the ground reaches
constexpr double kMaxRotationChange = 0.1;  // rad from the prediction: beyond, diverged
constexpr double kMinFlowForEpipole = 0.5;  // px: shorter lines have no direction
// The correlator's travel as the ground transfer's scale, loosely (relative, 1 sigma): the
// ground's own matches refine it.
constexpr double kScalePriorSigma = 0.05;

Eigen::Matrix3d skew(const Eigen::Vector3d& v) {
  Eigen::Matrix3d m;
  m << 0.0, -v.z(), v.y(), v.z(), 0.0, -v.x(), -v.y(), v.x(), 0.0;
  return m;
}

Eigen::Matrix3d expRotation(const Eigen::Vector3d& w) {
  const double a = w.norm();
  if (a < 1e-300) return Eigen::Matrix3d::Identity();
  return Eigen::AngleAxisd(a, w / a).toRotationMatrix();
}

// Two unit vectors completing unit t to an orthonormal basis (a fixed construction, so the
// parameters mean the same on every run).
void tangentBasis(const Eigen::Vector3d& t, Eigen::Vector3d& b1, Eigen::Vector3d& b2) {
  const Eigen::Vector3d axis =
      std::abs(t.x()) < 0.9 ? Eigen::Vector3d::UnitX() : Eigen::Vector3d::UnitY();
  b1 = (axis - axis.dot(t) * t).normalized();
  b2 = t.cross(b1);
}

double pointSegmentDistance(const Eigen::Vector2d& p, const Eigen::Vector2d& a,
                            const Eigen::Vector2d& b) {
  const Eigen::Vector2d ab = b - a;
  const double len2 = ab.squaredNorm();
  const double s = len2 > 0.0 ? std::clamp((p - a).dot(ab) / len2, 0.0, 1.0) : 0.0;
  return (p - (a + s * ab)).norm();
}

// Distance in pixels of the compensated end point from the epipolar line through the start
// point and the epipole T, and its derivatives by the rotation increment w (R = exp(w) Rc) and
// the direction T. Rct = Rc^T. False when the line or the point is undefined.
bool epipolarResidual(const Eigen::Vector2d& start, const Eigen::Vector2d& end,
                      const Eigen::Matrix3d& Rct, const Eigen::Vector3d& T, double f, double& r,
                      Eigen::Matrix<double, 1, 3>* dw, Eigen::Matrix<double, 1, 3>* dT) {
  const Eigen::Vector3d xs(start.x(), start.y(), 1.0);
  const Eigen::Vector3d xe(end.x(), end.y(), 1.0);
  const Eigen::Vector3d m = Rct * xe;
  if (m.z() <= 1e-9) return false;
  const Eigen::Vector3d q = m / m.z();
  const Eigen::Vector3d l = xs.cross(T);
  const double L = std::hypot(l.x(), l.y());
  if (L <= 1e-12) return false;
  const double s = l.dot(q);
  r = f * s / L;
  if (dw) {
    const Eigen::Matrix<double, 1, 3> dq =
        (f / (L * m.z())) * (l.transpose() - s * Eigen::RowVector3d(0, 0, 1));
    *dw = dq * Rct * skew(xe);
  }
  if (dT) {
    const Eigen::RowVector3d dl =
        f * (q.transpose() / L - (s / (L * L * L)) * Eigen::RowVector3d(l.x(), l.y(), 0.0));
    *dT = dl * skew(xs);
  }
  return true;
}

// Along the epipolar line, where the epipolar residual is blind: the compensated end point's
// distance in pixels from where the keyframe's ground plane puts the start point after the
// travel scale * T (T unit), and its derivatives by w, T and the scale (the line's direction
// held fixed). Positive: a longer flow than the ground's (structure in front of it); negative:
// a point behind the ground, which no static point below the horizon is. False when the start
// ray does not meet the ground ahead.
bool groundResidual(const Eigen::Vector2d& start, const Eigen::Vector2d& end,
                    const Eigen::Matrix3d& Rct, const Eigen::Vector3d& T, double scale,
                    const MotionPrediction& p, double f, double& a, Eigen::Matrix<double, 1, 3>* dw,
                    Eigen::Matrix<double, 1, 3>* dT, double* ds) {
  const Eigen::Vector3d xs(start.x(), start.y(), 1.0);
  const double g = p.ground_up.dot(xs);
  if (g >= -1e-6) return false;
  const Eigen::Vector3d X = (p.height_m / -g) * xs;
  if (p.bed_half_width_m > 0.0) {
    const Eigen::Vector3d v = p.kf_to_vehicle * X + p.kf_centre;
    if (std::abs(v.y() - 0.5 * p.curvature * v.x() * v.x()) > p.bed_half_width_m) return false;
  }
  const Eigen::Vector3d Y = X - scale * T;
  if (Y.z() <= 1e-6) return false;
  const Eigen::Vector3d xe(end.x(), end.y(), 1.0);
  const Eigen::Vector3d m = Rct * xe;
  if (m.z() <= 1e-9) return false;
  const Eigen::Vector3d l = xs.cross(T);
  const double L = std::hypot(l.x(), l.y());
  if (L <= 1e-12) return false;
  const Eigen::Vector2d q = m.head<2>() / m.z(), qp = Y.head<2>() / Y.z();
  // Oriented along the ground's flow: a < 0 is a point seen through the ground.
  Eigen::RowVector2d u(l.y() / L, -l.x() / L);
  if (u.dot(qp - start) < 0.0) u = -u;
  a = f * u.dot(q - qp);
  if (dw) {
    Eigen::Matrix<double, 2, 3> Pq;
    Pq << 1.0, 0.0, -q.x(), 0.0, 1.0, -q.y();
    *dw = (f / m.z()) * u * Pq * Rct * skew(xe);
  }
  Eigen::Matrix<double, 2, 3> Py;
  Py << 1.0, 0.0, -qp.x(), 0.0, 1.0, -qp.y();
  const Eigen::RowVector3d uPy = (f / Y.z()) * u * Py;
  if (dT) *dT = scale * uPy;
  if (ds) *ds = uPy.dot(T);
  return true;
}

}  // namespace

Expected<MotionEstimator> MotionEstimator::create(const CameraModel& camera,
                                                  const SfmParams& params) {
  if (!(camera.fx() > 0.0))
    return fail(fmt::format("sfm: the track camera's fx must be positive, got {}", camera.fx()));
  MotionEstimator e;
  e.camera_ = camera;
  e.params_ = params;
  e.f_ = camera.fx();
  e.has_popcnt_ = __builtin_cpu_supports("popcnt") != 0;
  const auto n = static_cast<std::size_t>(params.max_features);
  e.compensated_.reserve(n);
  e.grid_count_.assign(static_cast<std::size_t>(kGridMax) * kGridMax, 0);
  e.grid_start_.assign(kGridMax * kGridMax + 1, 0);
  e.grid_items_.reserve(n);
  e.candidates_.reserve(n * static_cast<std::size_t>(params.knn));
  e.candidate_count_.reserve(n);
  e.owner_.assign(n, -1);
  e.first_.reserve(n);
  e.final_.reserve(n);
  return e;
}

const MotionEstimate& MotionEstimator::estimate(const FeatureSet& kf, const cv::Mat& kf_gray,
                                                const FeatureSet& cur, const cv::Mat& cur_gray,
                                                const MotionPrediction& prediction) {
  out_ = MotionEstimate{};
  out_.features = static_cast<int>(kf.size());
  first_.clear();
  final_.clear();
  candidate_count_.assign(kf.size(), 0);
  const double baseline = prediction.T.norm();
  if (!(baseline > 0.0) || !prediction.T.allFinite() || !prediction.R.allFinite()) {
    out_.status = "no direction of motion";
    return out_;
  }
  if (kf.size() < static_cast<std::size_t>(params_.min_matches) ||
      cur.size() < static_cast<std::size_t>(params_.min_matches)) {
    out_.status = "too few features";
    return out_;
  }
  collectCandidates(kf, cur, prediction);
  chooseFirstPass(kf, cur, prediction);
  // Sub-pixel end points; a match whose patch does not settle near its corner is dropped.
  std::size_t n = 0;
  for (Match m : first_) {
    Eigen::Vector2d px(cur.points[static_cast<std::size_t>(m.cur)].x,
                       cur.points[static_cast<std::size_t>(m.cur)].y);
    if (!refine(kf_gray, cur_gray, kf.points[static_cast<std::size_t>(m.kf)], px)) continue;
    m.end_px = px;
    m.end = pixelToNormalised(camera_, px);
    if (behindGround(m, prediction.R.transpose(), prediction.T / baseline, baseline, prediction,
                     params_.coarse_tolerance_px))
      continue;
    first_[n++] = m;
  }
  first_.resize(n);
  if (first_.size() < static_cast<std::size_t>(params_.min_matches)) {
    out_.kept = static_cast<int>(first_.size());
    out_.rejected = out_.candidates - out_.kept;
    out_.status = "too few matches";
    return out_;
  }
  Eigen::Matrix3d R = prediction.R;
  Eigen::Vector3d T = prediction.T / baseline;
  double scale = baseline;
  Normal normal;
  out_.iterations = solve(first_, prediction, true, R, T, scale, normal);
  // The final filter around the estimated epipolar geometry, then plain least squares; the
  // ground's transfer only for the matches that lie on the ground.
  const Eigen::Matrix3d Rt = R.transpose();
  for (Match m : first_) {
    double r = 0.0;
    if (!epipolarResidual(m.start, m.end, Rt, T, f_, r, nullptr, nullptr)) continue;
    if (std::abs(r) > params_.epipole_tolerance_px) continue;
    if (behindGround(m, Rt, T, scale, prediction, params_.ground_tolerance_px)) continue;
    double a = 0.0;
    m.ground = params_.ground_tolerance_px > 0.0 &&
               groundResidual(m.start, m.end, Rt, T, scale, prediction, f_, a, nullptr, nullptr,
                              nullptr) &&
               std::abs(a) <= params_.ground_tolerance_px;
    out_.ground += m.ground ? 1 : 0;
    final_.push_back(m);
  }
  out_.kept = static_cast<int>(final_.size());
  out_.rejected = out_.candidates - out_.kept;
  if (final_.size() < static_cast<std::size_t>(params_.min_matches)) {
    out_.status = "too few matches near the epipole";
    return out_;
  }
  out_.iterations += solve(final_, prediction, false, R, T, scale, normal);
  out_.R = R;
  out_.direction = T;
  out_.scale_m = scale;
  const Eigen::AngleAxisd change(R * prediction.R.transpose());
  if (!R.allFinite() || !T.allFinite() || std::abs(change.angle()) > kMaxRotationChange) {
    out_.status = "diverged";
    return out_;
  }
  finish(prediction, normal);
  return out_;
}

bool MotionEstimator::behindGround(const Match& m, const Eigen::Matrix3d& Rt,
                                   const Eigen::Vector3d& T, double scale,
                                   const MotionPrediction& p, double tolerance_px) const {
  if (!(params_.ground_tolerance_px > 0.0)) return false;
  double a = 0.0;
  return groundResidual(m.start, m.end, Rt, T, scale, p, f_, a, nullptr, nullptr, nullptr) &&
         a < -tolerance_px;
}

template <bool kPopcnt>
[[gnu::always_inline]] inline void MotionEstimator::collectCandidatesWith(
    const FeatureSet& kf, const FeatureSet& cur, const MotionPrediction& p) {
  const Eigen::Matrix3d Rt = p.R.transpose();
  compensated_.clear();
  constexpr double kInf = std::numeric_limits<double>::infinity();
  double x0 = kInf, y0 = kInf;  // bounding box of the compensated points, empty so far
  // cppcheck-suppress duplicateAssignExpression ; both maxima start at -inf on purpose
  double x1 = -kInf, y1 = -kInf;
  for (const auto& x : cur.normalised) {
    const Eigen::Vector3d v = Rt * Eigen::Vector3d(x.x(), x.y(), 1.0);
    if (v.z() <= 1e-9) {
      compensated_.emplace_back(kNaN, kNaN);
      continue;
    }
    const Eigen::Vector2d q = v.head<2>() / v.z();
    compensated_.push_back(q);
    x0 = std::min(x0, q.x());
    x1 = std::max(x1, q.x());
    y0 = std::min(y0, q.y());
    y1 = std::max(y1, q.y());
  }
  // The grid: cells of about 32 pixels, at most kGridMax per axis.
  const double span = std::max(x1 - x0, y1 - y0);
  grid_cell_ = std::max(32.0 / f_, span / kGridMax * (1.0 + 1e-9));
  grid_x0_ = x0;
  grid_y0_ = y0;
  grid_cols_ = std::clamp(static_cast<int>((x1 - x0) / grid_cell_) + 1, 1, kGridMax);
  grid_rows_ = std::clamp(static_cast<int>((y1 - y0) / grid_cell_) + 1, 1, kGridMax);
  const auto cells = static_cast<std::size_t>(grid_cols_) * static_cast<std::size_t>(grid_rows_);
  std::fill(grid_count_.begin(), grid_count_.begin() + static_cast<std::ptrdiff_t>(cells), 0);
  auto cellOf = [this](const Eigen::Vector2d& q) {
    const int cx = std::clamp(static_cast<int>((q.x() - grid_x0_) / grid_cell_), 0, grid_cols_ - 1);
    const int cy = std::clamp(static_cast<int>((q.y() - grid_y0_) / grid_cell_), 0, grid_rows_ - 1);
    const int cell = cy * grid_cols_ + cx;
    return static_cast<std::size_t>(cell);
  };
  for (const auto& q : compensated_)
    if (std::isfinite(q.x())) ++grid_count_[cellOf(q)];
  grid_start_[0] = 0;
  for (std::size_t c = 0; c < cells; ++c) grid_start_[c + 1] = grid_start_[c] + grid_count_[c];
  grid_items_.resize(static_cast<std::size_t>(grid_start_[cells]));
  std::fill(grid_count_.begin(), grid_count_.begin() + static_cast<std::ptrdiff_t>(cells), 0);
  for (std::size_t j = 0; j < compensated_.size(); ++j) {
    const auto& q = compensated_[j];
    if (!std::isfinite(q.x())) continue;
    const std::size_t c = cellOf(q);
    const int slot = grid_start_[c] + grid_count_[c]++;
    grid_items_[static_cast<std::size_t>(slot)] = static_cast<int>(j);
  }

  const int k = params_.knn;
  candidates_.assign(kf.size() * static_cast<std::size_t>(k), Candidate{});
  const double margin = params_.search_margin_px / f_;
  const double max_flow = params_.max_flow_px / f_;
  out_.candidates = 0;
  for (std::size_t i = 0; i < kf.size(); ++i) {
    const Eigen::Vector2d a = kf.normalised[i];
    const Eigen::Vector3d ray(a.x(), a.y(), 1.0);
    // Nearest depth searched: a fraction of the ground's on this ray, or a fixed near distance
    // for a ray that does not meet the ground (structure, sky).
    const double g = p.ground_up.dot(ray);
    double depth = kMinDepthOffGround;
    if (g < -1e-9) depth = std::max(1.0, p.height_m / -g / params_.max_depth_factor);
    Eigen::Vector3d X = depth * ray - p.T;
    if (X.z() < 0.5) X = ((p.T.z() + 0.5) / ray.z()) * ray - p.T;  // passed the camera
    Eigen::Vector2d b = X.head<2>() / X.z();
    if ((b - a).norm() > max_flow) b = a + (b - a).normalized() * max_flow;
    const double bx0 = std::min(a.x(), b.x()) - margin, bx1 = std::max(a.x(), b.x()) + margin;
    const double by0 = std::min(a.y(), b.y()) - margin, by1 = std::max(a.y(), b.y()) + margin;
    const int cx0 = std::max(0, static_cast<int>(std::floor((bx0 - grid_x0_) / grid_cell_)));
    const int cx1 =
        std::min(grid_cols_ - 1, static_cast<int>(std::floor((bx1 - grid_x0_) / grid_cell_)));
    const int cy0 = std::max(0, static_cast<int>(std::floor((by0 - grid_y0_) / grid_cell_)));
    const int cy1 =
        std::min(grid_rows_ - 1, static_cast<int>(std::floor((by1 - grid_y0_) / grid_cell_)));
    Candidate* best = &candidates_[i * static_cast<std::size_t>(k)];
    int count = 0;
    for (int cy = cy0; cy <= cy1; ++cy)
      for (int cx = cx0; cx <= cx1; ++cx) {
        const int cell = cy * grid_cols_ + cx;
        const auto c = static_cast<std::size_t>(cell);
        for (int it = grid_start_[c]; it < grid_start_[c + 1]; ++it) {
          const int j = grid_items_[static_cast<std::size_t>(it)];
          const auto& q = compensated_[static_cast<std::size_t>(j)];
          if (pointSegmentDistance(q, a, b) > margin) continue;
          const Descriptor& da = kf.descriptors[i];
          const Descriptor& db = cur.descriptors[static_cast<std::size_t>(j)];
          int d = 0;
          if constexpr (kPopcnt)
            d = __builtin_popcountll(da[0] ^ db[0]) + __builtin_popcountll(da[1] ^ db[1]) +
                __builtin_popcountll(da[2] ^ db[2]) + __builtin_popcountll(da[3] ^ db[3]);
          else
            d = hammingDistance(da, db);
          if (d > params_.descriptor_max_distance) continue;
          // Insert into the k best by (distance, index): a total order, whatever the cell order.
          auto worse = [](const Candidate& x, int dd, int jj) {
            return x.distance > dd || (x.distance == dd && x.cur > jj);
          };
          if (count == k && !worse(best[k - 1], d, j)) continue;
          int pos = count < k ? count++ : k - 1;
          while (pos > 0 && worse(best[pos - 1], d, j)) {
            best[pos] = best[pos - 1];
            --pos;
          }
          best[pos] = {j, d};
        }
      }
    candidate_count_[i] = count;
    if (count > 0) ++out_.candidates;
  }
}

void MotionEstimator::collectCandidates(const FeatureSet& kf, const FeatureSet& cur,
                                        const MotionPrediction& p) {
  if (has_popcnt_)
    collectCandidatesPopcnt(kf, cur, p);
  else
    collectCandidatesWith<false>(kf, cur, p);
}

// The build targets baseline x86-64; this one function may use POPCNT, checked at create().
__attribute__((target("popcnt"))) void MotionEstimator::collectCandidatesPopcnt(
    const FeatureSet& kf, const FeatureSet& cur, const MotionPrediction& p) {
  collectCandidatesWith<true>(kf, cur, p);
}

void MotionEstimator::chooseFirstPass(const FeatureSet& kf, const FeatureSet& cur,
                                      const MotionPrediction& p) {
  const int k = params_.knn;
  const double tol = params_.coarse_tolerance_px;
  // A claim's rank: descriptor distance, then distance from the epipolar line, then the
  // keyframe feature's order.
  auto better = [](const Match& x, const Match& y) {
    if (x.distance != y.distance) return x.distance < y.distance;
    if (x.line_px != y.line_px) return x.line_px < y.line_px;
    return x.kf < y.kf;
  };
  std::size_t n = 0;
  first_.clear();
  for (std::size_t i = 0; i < kf.size(); ++i) {
    const Eigen::Vector3d xs(kf.normalised[i].x(), kf.normalised[i].y(), 1.0);
    const Eigen::Vector3d l = xs.cross(p.T);
    const double L = std::hypot(l.x(), l.y());
    if (L <= 1e-12) continue;
    Match chosen;
    bool have = false;
    for (int c = 0; c < candidate_count_[i]; ++c) {
      const Candidate& cand =
          candidates_[i * static_cast<std::size_t>(k) + static_cast<std::size_t>(c)];
      const auto& q = compensated_[static_cast<std::size_t>(cand.cur)];
      const double d = f_ * std::abs(l.dot(Eigen::Vector3d(q.x(), q.y(), 1.0))) / L;
      if (d > tol) continue;
      Match m;
      m.kf = static_cast<int>(i);
      m.cur = cand.cur;
      m.distance = cand.distance;
      m.line_px = d;
      m.start = kf.normalised[i];
      m.end = cur.normalised[static_cast<std::size_t>(cand.cur)];
      if (!have || better(m, chosen)) {
        chosen = m;
        have = true;
      }
    }
    if (have) first_.push_back(chosen);
  }
  // One keyframe feature per current feature: the better claim wins.
  for (std::size_t idx = 0; idx < first_.size(); ++idx) {
    int& o = owner_[static_cast<std::size_t>(first_[idx].cur)];
    if (o < 0 || better(first_[idx], first_[static_cast<std::size_t>(o)]))
      o = static_cast<int>(idx);
  }
  for (std::size_t idx = 0; idx < first_.size(); ++idx) {
    if (owner_[static_cast<std::size_t>(first_[idx].cur)] == static_cast<int>(idx))
      first_[n++] = first_[idx];
  }
  for (std::size_t idx = 0; idx < first_.size(); ++idx)
    owner_[static_cast<std::size_t>(first_[idx].cur)] = -1;
  first_.resize(n);
  (void)cur;
}

bool MotionEstimator::refine(const cv::Mat& kf_gray, const cv::Mat& cur_gray, const Feature& start,
                             Eigen::Vector2d& end_px) const {
  constexpr int kSide = 2 * kPatch + 1;
  constexpr int kArea = kSide * kSide;
  float tv[kArea], gx[kArea], gy[kArea];
  double h00 = 0, h01 = 0, h11 = 0, mean_t = 0;
  int idx = 0;
  for (int dy = -kPatch; dy <= kPatch; ++dy) {
    const std::uint8_t* r0 = kf_gray.ptr<std::uint8_t>(start.y + dy - 1);
    const std::uint8_t* r1 = kf_gray.ptr<std::uint8_t>(start.y + dy);
    const std::uint8_t* r2 = kf_gray.ptr<std::uint8_t>(start.y + dy + 1);
    for (int dx = -kPatch; dx <= kPatch; ++dx, ++idx) {
      const int x = start.x + dx;
      tv[idx] = r1[x];
      gx[idx] = 0.5f * (static_cast<float>(r1[x + 1]) - static_cast<float>(r1[x - 1]));
      gy[idx] = 0.5f * (static_cast<float>(r2[x]) - static_cast<float>(r0[x]));
      h00 += gx[idx] * gx[idx];
      h01 += gx[idx] * gy[idx];
      h11 += gy[idx] * gy[idx];
      mean_t += tv[idx];
    }
  }
  mean_t /= kArea;
  const double det = h00 * h11 - h01 * h01;
  const double tr = h00 + h11;
  // Both eigenvalues well above zero: a corner, not an edge (the smaller > 5 % of the trace).
  const double lambda_min = 0.5 * tr - std::sqrt(std::max(0.0, 0.25 * tr * tr - det));
  if (!(lambda_min > 0.05 * tr) || tr < 1.0) return false;
  // What the iterations use, once: the same values (and roundings) as computed in them.
  double t0[kArea], gxd[kArea], gyd[kArea];
  for (int q = 0; q < kArea; ++q) {
    t0[q] = tv[q] - mean_t;
    gxd[q] = gx[q];
    gyd[q] = gy[q];
  }
  const Eigen::Vector2d p0 = end_px;
  Eigen::Vector2d p = p0;
  const double lo = kPatch + 1, hi_x = cur_gray.cols - kPatch - 2,
               hi_y = cur_gray.rows - kPatch - 2;
  for (int it = 0; it < kRefineIterations; ++it) {
    if (p.x() < lo || p.y() < lo || p.x() > hi_x || p.y() > hi_y) return false;
    const int ix = static_cast<int>(std::floor(p.x())), iy = static_cast<int>(std::floor(p.y()));
    const float ax = static_cast<float>(p.x() - ix), ay = static_cast<float>(p.y() - iy);
    const float w00 = (1 - ax) * (1 - ay), w01 = ax * (1 - ay), w10 = (1 - ax) * ay, w11 = ax * ay;
    // Interpolation apart from the sums, so that it runs on vector lanes (no reassociation:
    // each pixel's value is computed as before).
    std::array<float, kArea> iv{};
    std::size_t q_out = 0;
    for (int dy = 0; dy < kSide; ++dy) {
      const std::uint8_t* r0 = cur_gray.ptr<std::uint8_t>(iy + dy - kPatch) + ix - kPatch;
      const std::uint8_t* r1 = r0 + cur_gray.step[0];
      for (int dx = 0; dx < kSide; ++dx)
        iv[q_out++] = w00 * r0[dx] + w01 * r0[dx + 1] + w10 * r1[dx] + w11 * r1[dx + 1];
    }
    double mean_i = 0.0;
    for (const float value : iv) mean_i += value;
    mean_i /= kArea;
    double b0 = 0.0, b1 = 0.0;
    for (int q = 0; q < kArea; ++q) {
      const double e = (iv[static_cast<std::size_t>(q)] - mean_i) - t0[q];
      b0 += gxd[q] * e;
      b1 += gyd[q] * e;
    }
    const double d0 = (h11 * b0 - h01 * b1) / det;
    const double d1 = (h00 * b1 - h01 * b0) / det;
    p.x() -= d0;
    p.y() -= d1;
    if ((p - p0).norm() > kMaxRefineMove) return false;
    if (d0 * d0 + d1 * d1 < 1e-4) break;
  }
  if (p.x() < lo || p.y() < lo || p.x() > hi_x || p.y() > hi_y) return false;
  end_px = p;
  return true;
}

int MotionEstimator::solve(std::vector<Match>& set, const MotionPrediction& p, bool robust,
                           Eigen::Matrix3d& R, Eigen::Vector3d& T, double& scale,
                           Normal& normal) const {
  using Vector6 = Eigen::Matrix<double, 6, 1>;
  const double inv_var = 1.0 / (params_.point_sigma_px * params_.point_sigma_px);
  const double inv_var_dir =
      1.0 / (params_.direction_prior_sigma_rad * params_.direction_prior_sigma_rad);
  const double c = 0.5 * params_.coarse_tolerance_px;  // Cauchy scale
  const double baseline = p.T.norm();
  const double inv_var_scale = 1.0 / (kScalePriorSigma * kScalePriorSigma * baseline * baseline);
  const bool use_ground = params_.ground_tolerance_px > 0.0;
  const double c_ground = std::max(params_.ground_tolerance_px, c);
  Eigen::Vector3d p1, p2;
  tangentBasis(p.T / baseline, p1, p2);
  int it = 0;
  for (; it < params_.gn_iterations; ++it) {
    Eigen::Vector3d b1, b2;
    tangentBasis(T, b1, b2);
    Eigen::Matrix<double, 3, 2> B;
    B << b1, b2;
    const Eigen::Matrix3d Rt = R.transpose();
    normal.setZero();
    Vector6 g = Vector6::Zero();
    for (Match& m : set) {
      double r = 0.0;
      Eigen::Matrix<double, 1, 3> dw, dT;
      if (!epipolarResidual(m.start, m.end, Rt, T, f_, r, &dw, &dT)) {
        m.weight = 0.0;
        continue;
      }
      Eigen::Matrix<double, 1, 6> J;
      J << dw, dT * B, 0.0;
      m.residual_px = r;
      m.weight = robust ? 1.0 / (1.0 + (r / c) * (r / c)) : 1.0;
      const double w = m.weight * inv_var;
      normal.noalias() += w * J.transpose() * J;
      g.noalias() += w * J.transpose() * r;
      // Along the epipolar line, where the epipolar residual says nothing: the ground plane's
      // transfer (robust, so that structure in front of the ground falls out).
      if (!use_ground || (!robust && !m.ground)) continue;
      double a = 0.0, da_ds = 0.0;
      Eigen::Matrix<double, 1, 3> da_dw, da_dT;
      if (!groundResidual(m.start, m.end, Rt, T, scale, p, f_, a, &da_dw, &da_dT, &da_ds)) continue;
      Eigen::Matrix<double, 1, 6> Ja;
      Ja << da_dw, da_dT * B, da_ds;
      m.ground_px = a;
      const double wa = (robust ? 1.0 / (1.0 + (a / c_ground) * (a / c_ground)) : 1.0) * inv_var;
      normal.noalias() += wa * Ja.transpose() * Ja;
      g.noalias() += wa * Ja.transpose() * a;
    }
    // The correlator's direction of motion as a prior on T's two free components, turned
    // with the yaw estimated so far: the chord of the arc (see MotionPrediction::dT_dyaw).
    const Eigen::AngleAxisd turn_aa(R * p.R.transpose());
    const Eigen::Vector3d turn = turn_aa.angle() * turn_aa.axis();
    const Eigen::Vector3d t_yaw = p.T + p.dT_dyaw * p.yaw_axis.dot(turn);
    const Eigen::Vector3d u = t_yaw.normalized();
    const Eigen::Vector3d du =
        (Eigen::Matrix3d::Identity() - u * u.transpose()) * p.dT_dyaw / t_yaw.norm();
    Eigen::Matrix<double, 2, 3> P;
    P << p1.transpose(), p2.transpose();
    const Eigen::Vector2d rp = P * (T - u);
    Eigen::Matrix<double, 2, 6> Jp = Eigen::Matrix<double, 2, 6>::Zero();
    Jp.leftCols<3>() = -(P * du) * p.yaw_axis.transpose();
    Jp.middleCols<2>(3) = P * B;
    normal.noalias() += inv_var_dir * Jp.transpose() * Jp;
    g.noalias() += inv_var_dir * Jp.transpose() * rp;
    // And its travel, loosely, as the scale of the ground's transfer.
    normal(5, 5) += inv_var_scale;
    g(5) += inv_var_scale * (scale - baseline);
    const Eigen::LDLT<Normal> ldlt(normal);
    if (ldlt.info() != Eigen::Success || !ldlt.isPositive()) break;
    const Vector6 step = -ldlt.solve(g);
    if (!step.allFinite()) break;
    R = expRotation(step.head<3>()) * R;
    T = (T + B * step.segment<2>(3)).normalized();
    scale += step(5);
    if (step.head<5>().squaredNorm() + (step(5) / baseline) * (step(5) / baseline) < 1e-20) {
      ++it;
      break;
    }
  }
  return it;
}

double MotionEstimator::cost(const Eigen::Matrix3d& R, const Eigen::Vector3d& T, double scale,
                             const MotionPrediction& p, double* epipolar) const {
  const Eigen::Matrix3d Rt = R.transpose();
  const Eigen::Vector3d t = T.normalized();
  double e2 = 0.0, a2 = 0.0;
  for (const Match& m : final_) {
    double r = 0.0;
    if (epipolarResidual(m.start, m.end, Rt, t, f_, r, nullptr, nullptr)) e2 += r * r;
    double a = 0.0;
    if (m.ground &&
        groundResidual(m.start, m.end, Rt, t, scale, p, f_, a, nullptr, nullptr, nullptr))
      a2 += a * a;
  }
  if (epipolar) *epipolar = e2;
  return e2 + a2;
}

void MotionEstimator::finish(const MotionPrediction& p, const Normal& normal) {
  const Eigen::Matrix3d Rt = out_.R.transpose();
  double sum2 = 0.0;
  int used = 0;
  Eigen::Matrix2d AtA = Eigen::Matrix2d::Zero();
  Eigen::Vector2d Atb = Eigen::Vector2d::Zero();
  double flow = 0.0;
  for (Match& m : final_) {
    double r = 0.0;
    if (epipolarResidual(m.start, m.end, Rt, out_.direction, f_, r, nullptr, nullptr)) {
      m.residual_px = r;
      sum2 += r * r;
      ++used;
    }
    // Paper eq. "pseudo": the compensated flow line's normal n, A x_e = b with b = n . p_s.
    const Eigen::Vector3d l = Rt * Eigen::Vector3d(m.end.x(), m.end.y(), 1.0);
    const Eigen::Vector2d ps = f_ * m.start;
    const Eigen::Vector2d pe = f_ * l.head<2>() / l.z();
    const Eigen::Vector2d k = pe - ps;
    flow += k.norm();
    if (k.norm() < kMinFlowForEpipole) continue;
    const Eigen::Vector2d n = Eigen::Vector2d(-k.y(), k.x()) / k.norm();
    AtA.noalias() += n * n.transpose();
    Atb.noalias() += n * n.dot(ps);
  }
  out_.rms_px = used > 0 ? std::sqrt(sum2 / used) : 0.0;
  out_.mean_flow_px = final_.empty() ? 0.0 : flow / static_cast<double>(final_.size());
  const Eigen::LDLT<Eigen::Matrix2d> ldlt(AtA);
  if (ldlt.info() != Eigen::Success || !(AtA.determinant() > 1e-9)) {
    out_.status = "flow lines do not meet";
    return;
  }
  out_.epipole_px = ldlt.solve(Atb);
  // Paper's P: miss distances d_i = n_i . (p_si - x_e), scaled to metres at the travel.
  const double baseline = p.T.norm();
  Eigen::Matrix2d P = Eigen::Matrix2d::Zero();
  double miss2 = 0.0, max_miss = 0.0;
  int lines = 0;
  for (const Match& m : final_) {
    const Eigen::Vector3d l = Rt * Eigen::Vector3d(m.end.x(), m.end.y(), 1.0);
    const Eigen::Vector2d ps = f_ * m.start;
    const Eigen::Vector2d pe = f_ * l.head<2>() / l.z();
    const Eigen::Vector2d k = pe - ps;
    if (k.norm() < kMinFlowForEpipole) continue;
    const Eigen::Vector2d n = Eigen::Vector2d(-k.y(), k.x()) / k.norm();
    const double d = n.dot(ps - out_.epipole_px);
    const Eigen::Vector2d dp = (baseline / f_) * d * n;
    P.noalias() += dp * dp.transpose();
    miss2 += d * d;
    max_miss = std::max(max_miss, std::abs(d));
    ++lines;
  }
  if (lines < 3) {
    out_.status = "flow lines do not meet";
    return;
  }
  P /= lines;
  out_.max_miss_px = max_miss;
  out_.epipole_cov_px2 = (miss2 / (lines - 2)) * ldlt.solve(Eigen::Matrix2d::Identity());
  out_.motion_cov_m2.setZero();
  out_.motion_cov_m2.topLeftCorner<2, 2>() = P;
  out_.motion_cov_m2(2, 2) = p.sigma_z * p.sigma_z;
  // Rotation: the normal equations' inverse, widened when the residuals are larger than the
  // assumed end-point error (never narrowed below it).
  const double scale =
      std::max(1.0, out_.rms_px * out_.rms_px / (params_.point_sigma_px * params_.point_sigma_px));
  const Eigen::LDLT<Normal> n6(normal);
  if (n6.info() != Eigen::Success || !n6.isPositive()) {
    out_.status = "rotation not determined";
    return;
  }
  const Normal cov = n6.solve(Normal::Identity());
  out_.rotation_cov = scale * cov.topLeftCorner<3, 3>();
  if (!out_.rotation_cov.allFinite() || !out_.epipole_cov_px2.allFinite()) {
    out_.status = "covariance not finite";
    return;
  }
  out_.valid = true;
  out_.status = "ok";
}

}  // namespace trainmouse::sfm
