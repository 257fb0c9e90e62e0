#include "mouse/keyframe_correlator.hpp"

#include <Eigen/Cholesky>
#include <Eigen/LU>
#include <algorithm>
#include <cmath>
#include <cstdlib>
#include <limits>
#include <numeric>
#include <opencv2/imgproc.hpp>

namespace trainmouse::mouse {

namespace {

// The zero-mean normalised correlation of cv::matchTemplate's TM_CCOEFF_NORMED, computed
// directly: the band holds a few dozen positions, for which OpenCV's DFT path plans (and
// allocates) anew on every call. Sums in double, so the score does not depend on a library's
// float rounding. Both images are single-channel float; `score` is reused between calls.
void normalisedCorrelation(const cv::Mat& search, const cv::Mat& tmpl, cv::Mat& score) {
  CV_Assert(search.type() == CV_32FC1 && tmpl.type() == CV_32FC1);
  const int rows = search.rows - tmpl.rows + 1, cols = search.cols - tmpl.cols + 1;
  score.create(std::max(rows, 0), std::max(cols, 0), CV_32FC1);
  if (rows <= 0 || cols <= 0) return;
  const double n = static_cast<double>(tmpl.rows) * tmpl.cols;
  double t_sum = 0.0, t_sum2 = 0.0;
  for (int r = 0; r < tmpl.rows; ++r) {
    const float* t = tmpl.ptr<float>(r);
    for (int c = 0; c < tmpl.cols; ++c) {
      t_sum += t[c];
      t_sum2 += static_cast<double>(t[c]) * t[c];
    }
  }
  const double t_mean = t_sum / n;
  const double t_var = t_sum2 - t_sum * t_mean;  // sum of (T - mean T)^2
  for (int y = 0; y < rows; ++y) {
    float* out = score.ptr<float>(y);
    for (int x = 0; x < cols; ++x) {
      double i_sum = 0.0, i_sum2 = 0.0, cross = 0.0;
      for (int r = 0; r < tmpl.rows; ++r) {
        const float* t = tmpl.ptr<float>(r);
        const float* im = search.ptr<float>(y + r) + x;
        for (int c = 0; c < tmpl.cols; ++c) {
          const double v = im[c];
          i_sum += v;
          i_sum2 += v * v;
          cross += v * (t[c] - t_mean);
        }
      }
      const double i_var = i_sum2 - i_sum * i_sum / n;
      const double denom = std::sqrt(std::max(0.0, i_var) * std::max(0.0, t_var));
      out[x] = denom > 0.0 ? static_cast<float>(cross / denom) : 0.0f;
    }
  }
}

// The refinement uses at most this many template pixels, the strongest gradients: enough for
// a precision far below the targets, and a fixed cost per frame.
constexpr std::size_t kMaxRefinePixels = 2048;
constexpr std::size_t kMinRefinePixels = 200;
// Two matches closer than this (half-resolution pixels) are the same correlation peak.
constexpr int kPeakExclusionHalfPx = 1;
// Rows kept free around a new template, for the search band.
constexpr int kPatchMargin = 4;

Eigen::Vector2d apply(const Eigen::Matrix3d& H, const Eigen::Vector2d& p) {
  const Eigen::Vector3d q = H * Eigen::Vector3d(p.x(), p.y(), 1.0);
  return q.head<2>() / q.z();
}

inline float bilinear(const cv::Mat& img, double c, double r) {
  const int c0 = static_cast<int>(std::floor(c)), r0 = static_cast<int>(std::floor(r));
  const float fc = static_cast<float>(c - c0), fr = static_cast<float>(r - r0);
  const float* a = img.ptr<float>(r0) + c0;
  const float* b = img.ptr<float>(r0 + 1) + c0;
  const float top = a[0] + fc * (a[1] - a[0]);
  const float bottom = b[0] + fc * (b[1] - b[0]);
  return top + fr * (bottom - top);
}

// Cubic B-spline interpolation (Unser): the view is first turned into spline coefficients by a
// recursive filter, then sampled with the B-spline's weights. Short kernels (bilinear,
// Catmull-Rom) shift the phase of fine texture between pixels and so pull a least-squares shift
// towards the half pixel by 0.015 px on ballast; the interpolating spline does not.
struct Sample {
  float value, gx, gy;
};

inline void bsplineWeights(float t, float w[4], float dw[4]) {
  const float t2 = t * t, t3 = t2 * t, u = 1.0f - t;
  w[0] = u * u * u / 6.0f;
  w[1] = (3.0f * t3 - 6.0f * t2 + 4.0f) / 6.0f;
  w[2] = (-3.0f * t3 + 3.0f * t2 + 3.0f * t + 1.0f) / 6.0f;
  w[3] = t3 / 6.0f;
  dw[0] = -0.5f * u * u;
  dw[1] = 1.5f * t2 - 2.0f * t;
  dw[2] = -1.5f * t2 + t + 0.5f;
  dw[3] = 0.5f * t2;
}

inline Sample bspline(const cv::Mat& coef, double c, double r) {
  const int c0 = static_cast<int>(std::floor(c)), r0 = static_cast<int>(std::floor(r));
  float wx[4], dwx[4], wy[4], dwy[4];
  bsplineWeights(static_cast<float>(c - c0), wx, dwx);
  bsplineWeights(static_cast<float>(r - r0), wy, dwy);
  Sample s{0.0f, 0.0f, 0.0f};
  for (int j = 0; j < 4; ++j) {
    const float* p = coef.ptr<float>(r0 - 1 + j) + (c0 - 1);
    const float h = wx[0] * p[0] + wx[1] * p[1] + wx[2] * p[2] + wx[3] * p[3];
    const float hd = dwx[0] * p[0] + dwx[1] * p[1] + dwx[2] * p[2] + dwx[3] * p[3];
    s.value += wy[j] * h;
    s.gx += wy[j] * hd;
    s.gy += dwy[j] * h;
  }
  return s;
}

// Cubic B-spline prefilter (one causal and one anti-causal recursion per axis, mirror
// boundaries). The columns are filtered a whole row at a time, so that memory is read in order.
constexpr float kSplinePole = -0.26794919f;  // sqrt(3) - 2
constexpr float kSplineGain = (1.0f - kSplinePole) * (1.0f - 1.0f / kSplinePole);
constexpr int kSplineHorizon = 16;  // |pole|^16 < 1e-9

void splineRows(cv::Mat& m) {
  const float z = kSplinePole;
  for (int r = 0; r < m.rows; ++r) {
    float* x = m.ptr<float>(r);
    const int n = m.cols;
    float sum = 0.0f, zk = 1.0f;
    for (int k = 0; k < std::min(n, kSplineHorizon); ++k, zk *= z) sum += zk * x[k];
    float prev = kSplineGain * sum;
    x[0] = prev;
    for (int k = 1; k < n; ++k) x[k] = prev = kSplineGain * x[k] + z * prev;
    x[n - 1] = prev = (z / (z * z - 1.0f)) * (prev + z * x[n - 2]);
    for (int k = n - 2; k >= 0; --k) x[k] = prev = z * (prev - x[k]);
  }
}

void splineColumns(cv::Mat& m, std::vector<float>& acc) {
  const float z = kSplinePole;
  const int n = m.rows, w = m.cols;
  acc.assign(static_cast<std::size_t>(w), 0.0f);
  float zk = 1.0f;
  for (int k = 0; k < std::min(n, kSplineHorizon); ++k, zk *= z) {
    const float* x = m.ptr<float>(k);
    for (int c = 0; c < w; ++c) acc[static_cast<std::size_t>(c)] += zk * x[c];
  }
  float* x0 = m.ptr<float>(0);
  for (int c = 0; c < w; ++c) x0[c] = kSplineGain * acc[static_cast<std::size_t>(c)];
  for (int r = 1; r < n; ++r) {
    const float* p = m.ptr<float>(r - 1);
    float* x = m.ptr<float>(r);
    for (int c = 0; c < w; ++c) x[c] = kSplineGain * x[c] + z * p[c];
  }
  {
    const float* p = m.ptr<float>(n - 2);
    float* x = m.ptr<float>(n - 1);
    for (int c = 0; c < w; ++c) x[c] = (z / (z * z - 1.0f)) * (x[c] + z * p[c]);
  }
  for (int r = n - 2; r >= 0; --r) {
    const float* p = m.ptr<float>(r + 1);
    float* x = m.ptr<float>(r);
    for (int c = 0; c < w; ++c) x[c] = z * (p[c] - x[c]);
  }
}

void splineCoefficients(const cv::Mat& src, cv::Mat& coef, std::vector<float>& work) {
  src.copyTo(coef);
  splineRows(coef);
  splineColumns(coef, work);
}

// Spread of the per-pixel normal-flow responses (paper eq. "sigma"), ground metres.
struct ResponseSpread {
  double sx = 0.0, sy = 0.0, sxx = 0.0, syy = 0.0;
  int n = 0;
  // The minimum-norm shift that explains residual e alone, along its Jacobian J.
  void add(double e, const Eigen::Vector2d& J) {
    const double jj = J.squaredNorm();
    if (!(jj > 0.0)) return;
    const Eigen::Vector2d d = -e * J / jj;
    sx += d.x();
    sy += d.y();
    sxx += d.x() * d.x();
    syy += d.y() * d.y();
    ++n;
  }
  Eigen::Vector2d mean() const { return Eigen::Vector2d(sx, sy) / n; }
  Eigen::Vector2d spread() const {
    const Eigen::Vector2d m = mean();
    return {std::sqrt(std::max(0.0, sxx / n - m.x() * m.x())),
            std::sqrt(std::max(0.0, syy / n - m.y() * m.y()))};
  }
};

// Derivative of a homography's image point with respect to its input, at p.
Eigen::Matrix2d jacobianAt(const Eigen::Matrix3d& H, const Eigen::Vector2d& p) {
  const Eigen::Vector3d q = H * Eigen::Vector3d(p.x(), p.y(), 1.0);
  Eigen::Matrix2d J;
  for (int i = 0; i < 2; ++i)
    for (int j = 0; j < 2; ++j) J(i, j) = (H(i, j) * q.z() - q(i) * H(2, j)) / (q.z() * q.z());
  return J;
}

}  // namespace

Expected<KeyframeCorrelator> KeyframeCorrelator::create(const TopViewGeometry& geometry,
                                                        const MouseParams& params,
                                                        Refinement refinement) {
  KeyframeCorrelator k;
  k.geometry_ = geometry;
  k.params_ = params;
  k.refinement_ = refinement;
  const int tw = static_cast<int>(std::lround(params.template_width_m / geometry.gsd_m));
  const int th = static_cast<int>(std::lround(params.template_length_m / geometry.gsd_m));
  if (tw < 16 || th < 16)
    return fail(
        "mouse: the template would be smaller than 16 x 16 top-view pixels; raise "
        "template_width_m / template_length_m or lower rectified.ground_sampling_m");
  if (tw > geometry.cols - 4 || th > geometry.rows - 4)
    return fail(
        "mouse: the template (template_width_m x template_length_m) does not fit in the "
        "rectified region with a border");
  k.template_rect_ = cv::Rect(0, 0, tw, th);
  k.template_.create(th, tw, CV_32FC1);
  k.search_coef_buffer_.create(geometry.rows, geometry.cols, CV_32FC1);
  k.search_half_buffer_.create(geometry.rows / 2, geometry.cols / 2, CV_32FC1);
  k.score_buffer_.create(geometry.rows / 2, geometry.cols / 2, CV_32FC1);
  k.spline_work_.reserve(static_cast<std::size_t>(geometry.cols));
  const auto pixels = static_cast<std::size_t>(tw) * static_cast<std::size_t>(th);
  k.magnitude_.reserve(pixels);
  k.tmpl_index_.reserve(pixels);
  for (auto* v : {&k.ground_x_, &k.ground_y_}) v->reserve(kMaxRefinePixels);
  for (auto* v : {&k.tmpl_value_, &k.tmpl_gx_, &k.tmpl_gy_}) v->reserve(kMaxRefinePixels);
  return k;
}

bool KeyframeCorrelator::setKeyframe(const cv::Mat& top, const Eigen::Matrix3d& top_to_ground,
                                     TemplatePlace place) {
  template_rect_ = templateArea(place);
  const int tw = template_rect_.width, th = template_rect_.height;
  top(template_rect_).copyTo(template_);
  cv::resize(template_(cv::Rect(0, 0, template_.cols & ~1, template_.rows & ~1)), template_half_,
             cv::Size(template_.cols / 2, template_.rows / 2), 0, 0, cv::INTER_AREA);
  keyframe_to_ground_ = top_to_ground;
  last_gain_ = 1.0;
  last_offset_ = 0.0;

  // Pixels with a gradient above eps_G (paper), the strongest first up to the budget.
  magnitude_.assign(static_cast<std::size_t>(tw) * static_cast<std::size_t>(th), 0.0f);
  tmpl_index_.clear();
  const float eps2 = static_cast<float>(params_.gradient_threshold * params_.gradient_threshold);
  for (int r = 1; r < th - 1; ++r) {
    const float* row = template_.ptr<float>(r);
    const float* up = template_.ptr<float>(r - 1);
    const float* down = template_.ptr<float>(r + 1);
    for (int c = 1; c < tw - 1; ++c) {
      const float gx = 0.5f * (row[c + 1] - row[c - 1]);
      const float gy = 0.5f * (down[c] - up[c]);
      const float m = gx * gx + gy * gy;
      if (m > eps2) {
        magnitude_[static_cast<std::size_t>(r) * static_cast<std::size_t>(tw) +
                   static_cast<std::size_t>(c)] = m;
        tmpl_index_.push_back(r * tw + c);
      }
    }
  }
  if (tmpl_index_.size() < kMinRefinePixels) {
    has_keyframe_ = false;
    return false;
  }
  if (tmpl_index_.size() > kMaxRefinePixels) {
    // A total order (magnitude, then index), so the choice never depends on the sort.
    auto stronger = [&](int a, int b) {
      const float ma = magnitude_[static_cast<std::size_t>(a)];
      const float mb = magnitude_[static_cast<std::size_t>(b)];
      return ma != mb ? ma > mb : a < b;
    };
    std::nth_element(tmpl_index_.begin(), tmpl_index_.begin() + kMaxRefinePixels, tmpl_index_.end(),
                     stronger);
    tmpl_index_.resize(kMaxRefinePixels);
    std::sort(tmpl_index_.begin(), tmpl_index_.end());
  }
  ground_x_.clear();
  ground_y_.clear();
  tmpl_value_.clear();
  tmpl_gx_.clear();
  tmpl_gy_.clear();
  double sum = 0.0, sum2 = 0.0;
  for (const int idx : tmpl_index_) {
    const int r = idx / tw, c = idx % tw;
    const float* row = template_.ptr<float>(r);
    const Eigen::Vector2d g = apply(top_to_ground, {static_cast<double>(c + template_rect_.x),
                                                    static_cast<double>(r + template_rect_.y)});
    ground_x_.push_back(g.x());
    ground_y_.push_back(g.y());
    tmpl_value_.push_back(row[c]);
    tmpl_gx_.push_back(0.5f * (row[c + 1] - row[c - 1]));
    tmpl_gy_.push_back(0.5f * (template_.ptr<float>(r + 1)[c] - template_.ptr<float>(r - 1)[c]));
    sum += row[c];
    sum2 += double(row[c]) * row[c];
  }
  const double n = static_cast<double>(tmpl_index_.size());
  template_mean_ = sum / n;
  template_std_ = std::sqrt(std::max(0.0, sum2 / n - template_mean_ * template_mean_));
  has_keyframe_ = true;
  return true;
}

cv::Rect KeyframeCorrelator::searchArea(const Eigen::Matrix3d& top_to_ground,
                                        const Eigen::Vector2d& predicted_shift_m, double along_px,
                                        double across_px) const {
  const cv::Rect& t = template_rect_;
  const Eigen::Vector2d centre(t.x + 0.5 * (t.width - 1), t.y + 0.5 * (t.height - 1));
  const Eigen::Vector2d predicted =
      apply(top_to_ground.inverse(), apply(keyframe_to_ground_, centre) - predicted_shift_m) -
      centre;
  const int band_c = static_cast<int>(std::ceil(across_px));
  const int band_r = static_cast<int>(std::ceil(along_px));
  const int x0 = t.x + static_cast<int>(std::lround(predicted.x())) - band_c;
  const int y0 = t.y + static_cast<int>(std::lround(predicted.y())) - band_r;
  const cv::Rect search(x0, y0, t.width + 2 * band_c, t.height + 2 * band_r);
  return search & cv::Rect(1, 1, geometry_.cols - 2, geometry_.rows - 2);
}

Eigen::Vector2d KeyframeCorrelator::templateCentreGround() const {
  const cv::Rect& t = template_rect_;
  return apply(keyframe_to_ground_, {t.x + 0.5 * (t.width - 1), t.y + 0.5 * (t.height - 1)});
}

cv::Rect KeyframeCorrelator::templateArea(TemplatePlace place) const {
  const int tw = template_rect_.width, th = template_rect_.height;
  const int margin_c = (geometry_.cols - tw) / 2;
  const int margin_r =
      std::min((geometry_.rows - th) / 2,
               std::max(kPatchMargin, static_cast<int>(std::ceil(params_.search_band_px)) + 3));
  int r0 = (geometry_.rows - th) / 2;
  if (place == TemplatePlace::Far) r0 = margin_r;
  if (place == TemplatePlace::Near) r0 = geometry_.rows - th - margin_r;
  return {margin_c, r0, tw, th};
}

bool KeyframeCorrelator::fits(const Eigen::Matrix3d& top_to_ground, const Eigen::Vector2d& shift_m,
                              double margin_px) const {
  if (!has_keyframe_) return false;
  const Eigen::Matrix3d to_top = top_to_ground.inverse();
  const cv::Rect& t = template_rect_;
  for (const auto& corner :
       {cv::Point2d(t.x, t.y), cv::Point2d(t.x + t.width - 1, t.y),
        cv::Point2d(t.x, t.y + t.height - 1), cv::Point2d(t.x + t.width - 1, t.y + t.height - 1)}) {
    const Eigen::Vector2d g = apply(keyframe_to_ground_, {corner.x, corner.y}) - shift_m;
    const Eigen::Vector2d q = apply(to_top, g);
    if (q.x() < margin_px || q.y() < margin_px || q.x() > geometry_.cols - 1 - margin_px ||
        q.y() > geometry_.rows - 1 - margin_px)
      return false;
  }
  return true;
}

ShiftMeasurement KeyframeCorrelator::measure(const cv::Mat& top,
                                             const Eigen::Matrix3d& top_to_ground,
                                             const Eigen::Vector2d& predicted_shift_m,
                                             double along_px, double across_px) {
  ShiftMeasurement m;
  if (!has_keyframe_) {
    m.reason = "no keyframe";
    return m;
  }
  const Eigen::Matrix3d to_top = top_to_ground.inverse();
  const cv::Rect& t = template_rect_;
  const Eigen::Vector2d centre(t.x + 0.5 * (t.width - 1), t.y + 0.5 * (t.height - 1));
  const Eigen::Vector2d centre_ground = apply(keyframe_to_ground_, centre);

  // --- Coarse: SSD of the normalised template (zero-mean, unit-variance: a brightness change
  // of the whole frame does not move the minimum) in a band around the prediction.
  const cv::Rect clipped = searchArea(top_to_ground, predicted_shift_m, along_px, across_px);
  if (clipped.width < t.width + 2 || clipped.height < t.height + 2) {
    m.reason = "template left the view";
    return m;
  }
  // The SSD runs at half resolution (2 x 2 averages; a quarter of the cost and the peak is
  // still found to a fraction of a pixel); the refinement works at full resolution.
  const cv::Rect even(clipped.x, clipped.y, clipped.width & ~1, clipped.height & ~1);
  search_half_ = search_half_buffer_(cv::Rect(0, 0, even.width / 2, even.height / 2));
  cv::resize(top(even), search_half_, search_half_.size(), 0, 0, cv::INTER_AREA);
  score_ = score_buffer_(cv::Rect(0, 0, search_half_.cols - template_half_.cols + 1,
                                  search_half_.rows - template_half_.rows + 1));
  normalisedCorrelation(search_half_, template_half_, score_);
  // Equal peaks (a periodic texture) go to the one nearest the band's centre, so that the
  // ambiguity check below sees the others; a total order, whatever the rounding.
  cv::Point best_at;
  double best_rho = -2.0;
  const double cx = 0.5 * (score_.cols - 1), cy = 0.5 * (score_.rows - 1);
  const auto offCentre = [&](int c, int r) { return std::hypot(c - cx, r - cy); };
  for (int r = 0; r < score_.rows; ++r) {
    const float* s = score_.ptr<float>(r);
    for (int c = 0; c < score_.cols; ++c) {
      const double tie = 1e-6 * std::max(1.0, std::abs(best_rho));
      if (s[c] > best_rho + tie ||
          (s[c] >= best_rho - tie && offCentre(c, r) < offCentre(best_at.x, best_at.y))) {
        best_rho = s[c];
        best_at = {c, r};
      }
    }
  }
  // The second minimum: the best other local extremum of the score, not the flank of the first.
  double second_rho = -2.0;
  for (int r = 0; r < score_.rows; ++r) {
    const float* s = score_.ptr<float>(r);
    for (int c = 0; c < score_.cols; ++c) {
      if (s[c] <= second_rho) continue;
      if (std::abs(c - best_at.x) <= kPeakExclusionHalfPx &&
          std::abs(r - best_at.y) <= kPeakExclusionHalfPx)
        continue;
      bool peak = true;
      for (int dr = -1; dr <= 1 && peak; ++dr)
        for (int dc = -1; dc <= 1 && peak; ++dc) {
          const int rr = r + dr, cc = c + dc;
          if ((dr || dc) && rr >= 0 && cc >= 0 && rr < score_.rows && cc < score_.cols &&
              score_.ptr<float>(rr)[cc] > s[c])
            peak = false;
        }
      if (peak) second_rho = s[c];
    }
  }
  // Normalised SSD = 2 (1 - rho) for zero-mean, unit-variance patches.
  m.best_score = 2.0 * (1.0 - best_rho);
  m.second_score = second_rho > -2.0 ? 2.0 * (1.0 - second_rho) : 4.0;
  // Two equal peaks are ambiguous even when both are perfect (both scores 0).
  m.ambiguous = m.best_score > params_.ambiguity_ratio * m.second_score ||
                second_rho >= best_rho - 1e-6 * std::max(1.0, std::abs(best_rho));
  if (!(best_rho > 0.3)) {
    m.reason = "no match";
    return m;
  }
  if (m.ambiguous) {
    m.reason = "ambiguous match";
    return m;
  }
  const bool at_edge_c = best_at.x == 0 || best_at.x == score_.cols - 1;
  const bool at_edge_r = best_at.y == 0 || best_at.y == score_.rows - 1;
  if (at_edge_c || at_edge_r) {
    m.reason = "match at the edge of the search band";
    return m;
  }
  // Half-resolution pixel k is the average of full-resolution pixels 2k and 2k + 1, for the
  // search area and the template alike, so offsets scale by exactly two. A parabola through
  // the score peak gives the start of the refinement; the paper's estimator starts from the
  // nearest whole pixel.
  auto vertex = [](double a, double b, double c) {
    const double d = a - 2.0 * b + c;
    return d < 0.0 ? std::clamp(0.5 * (a - c) / d, -0.5, 0.5) : 0.0;
  };
  const float* srow = score_.ptr<float>(best_at.y);
  const Eigen::Vector2d peak(
      best_at.x + vertex(srow[best_at.x - 1], srow[best_at.x], srow[best_at.x + 1]),
      best_at.y + vertex(score_.ptr<float>(best_at.y - 1)[best_at.x], srow[best_at.x],
                         score_.ptr<float>(best_at.y + 1)[best_at.x]));
  Eigen::Vector2d start(clipped.x + 2.0 * peak.x() - t.x, clipped.y + 2.0 * peak.y() - t.y);
  const Eigen::Vector2d offset(std::round(start.x()), std::round(start.y()));
  if (refinement_ == Refinement::GradientAverage) start = offset;
  Eigen::Vector2d D = centre_ground - apply(top_to_ground, centre + start);

  // Samples stay two pixels inside the searched area (cubic interpolation's support).
  const double c_lo = clipped.x + 1.0, c_hi = clipped.x + clipped.width - 3.0;
  const double r_lo = clipped.y + 1.0, r_hi = clipped.y + clipped.height - 3.0;
  const std::size_t n = tmpl_index_.size();

  // d(top-view pixel)/d(ground), at the template's centre in this frame.
  auto pixelPerGround = [&](const Eigen::Vector2d& D_now) {
    return jacobianAt(to_top, centre_ground - D_now);
  };

  // Brightness changes slowly: start from this keyframe's last estimate.
  double gain = last_gain_, offset_dn = last_offset_;
  int iterations = 0;
  ResponseSpread responses;
  Eigen::Matrix2d cov = Eigen::Matrix2d::Zero();
  int used = 0;

  if (refinement_ == Refinement::GradientAverage) {
    // The paper's estimator, once at the integer match: normal flow of each strong-gradient
    // pixel along its gradient, averaged; sigma_z from the spread of the responses.
    const Eigen::Matrix2d M = pixelPerGround(D);
    double si = 0.0, si2 = 0.0;
    int k = 0;
    for (std::size_t i = 0; i < n; ++i) {
      const Eigen::Vector2d q = apply(to_top, Eigen::Vector2d(ground_x_[i], ground_y_[i]) - D);
      if (q.x() < c_lo || q.x() > c_hi || q.y() < r_lo || q.y() > r_hi) continue;
      const double v = bilinear(top, q.x(), q.y());
      si += v;
      si2 += v * v;
      ++k;
    }
    if (k < static_cast<int>(kMinRefinePixels)) {
      m.reason = "template left the view";
      return m;
    }
    const double mean_i = si / k;
    const double std_i = std::sqrt(std::max(1e-12, si2 / k - mean_i * mean_i));
    gain = template_std_ / std_i;
    offset_dn = template_mean_ - gain * mean_i;
    for (std::size_t i = 0; i < n; ++i) {
      const Eigen::Vector2d q = apply(to_top, Eigen::Vector2d(ground_x_[i], ground_y_[i]) - D);
      if (q.x() < c_lo || q.x() > c_hi || q.y() < r_lo || q.y() > r_hi) continue;
      const double e = gain * bilinear(top, q.x(), q.y()) + offset_dn - tmpl_value_[i];
      // d e / d D with the template's gradient (paper: the gradient of the previous image).
      responses.add(e, -(Eigen::RowVector2d(tmpl_gx_[i], tmpl_gy_[i]) * M).transpose());
    }
    used = responses.n;
    D += responses.mean();
    const Eigen::Vector2d spread = responses.spread();
    cov << spread.x() * spread.x() / used, 0.0, 0.0, spread.y() * spread.y() / used;
    iterations = 1;
  } else {
    // Gauss-Newton on the ground shift, the frame's gain and offset (Lucas-Kanade, forward
    // additive), sampling this frame by its interpolating cubic spline.
    search_coef_ = search_coef_buffer_(cv::Rect(0, 0, clipped.width, clipped.height));
    splineCoefficients(top(clipped), search_coef_, spline_work_);
    const Eigen::Vector2d origin(clipped.x, clipped.y);
    Eigen::Matrix4d H = Eigen::Matrix4d::Zero();
    double sse = 0.0;
    for (int it = 0; it < params_.lk_iterations; ++it) {
      const Eigen::Matrix2d M = pixelPerGround(D);
      H.setZero();
      Eigen::Vector4d b = Eigen::Vector4d::Zero();
      sse = 0.0;
      used = 0;
      responses = ResponseSpread{};
      for (std::size_t i = 0; i < n; ++i) {
        const Eigen::Vector2d q = apply(to_top, Eigen::Vector2d(ground_x_[i], ground_y_[i]) - D);
        if (q.x() < c_lo || q.x() > c_hi || q.y() < r_lo || q.y() > r_hi) continue;
        const Sample smp = bspline(search_coef_, q.x() - origin.x(), q.y() - origin.y());
        const double v = smp.value;
        const double e = gain * v + offset_dn - tmpl_value_[i];
        const Eigen::Vector2d JD = -gain * (Eigen::RowVector2d(smp.gx, smp.gy) * M).transpose();
        const Eigen::Vector4d J(JD.x(), JD.y(), v, 1.0);
        H.noalias() += J * J.transpose();
        b.noalias() += J * e;
        sse += e * e;
        responses.add(e, JD);
        ++used;
      }
      if (used < static_cast<int>(kMinRefinePixels)) {
        m.reason = "template left the view";
        return m;
      }
      const Eigen::Vector4d step = H.ldlt().solve(-b);
      if (!step.allFinite()) {
        m.reason = "refinement singular";
        return m;
      }
      D += step.head<2>();
      gain += step[2];
      offset_dn += step[3];
      iterations = it + 1;
      if (step.head<2>().norm() < 2e-3 * geometry_.gsd_m) break;
    }
    last_gain_ = gain;
    last_offset_ = offset_dn;
    const double s2 = sse / std::max(1, used - 4);
    const Eigen::Matrix4d Hinv = H.inverse();
    cov = s2 * Hinv.topLeftCorner<2, 2>();
  }

  const Eigen::Vector2d moved = apply(to_top, centre_ground - D) - centre;
  if (!D.allFinite() || (moved - offset).cwiseAbs().maxCoeff() > 2.0) {
    m.reason = "refinement diverged";
    return m;
  }
  m.ok = true;
  m.shift_m = D;
  m.cov_m2 = cov;
  m.dx_px = moved.x();
  m.dy_px = moved.y();
  m.sigma_z = responses.spread().x();  // along-track: ground x
  m.gain = gain;
  m.offset = offset_dn;
  m.iterations = iterations;
  m.pixels = used;
  return m;
}

}  // namespace trainmouse::mouse
