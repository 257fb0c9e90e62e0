#include "sfm/features.hpp"

#include <fmt/format.h>

#include <algorithm>
#include <cmath>
#include <opencv2/core/hal/intrin.hpp>
#include <opencv2/imgproc.hpp>

namespace trainmouse::sfm {

namespace {

// Corners are tested on every second row and column: a quarter of the work, and the budget per
// cell is small against the corners a textured track bed has. Positions stay full-resolution
// pixels; the matcher refines the end points to sub-pixel anyway.
constexpr int kStride = 2;
static_assert(kStride == 2, "the vector pre-test keeps every second lane");

// The fixed sampling pattern of the binary test: pairs drawn once from an isotropic Gaussian
// (sigma = 31/5, ORB's patch of 31) by a fixed integer sequence, the same on every run and
// machine. A constant table, not randomness at run time.
std::array<std::array<std::int8_t, 4>, 256> makePattern() {
  std::uint64_t state = 0x7261696c6d6f7573ull;  // "railmous"
  auto next = [&state] {
    state += 0x9e3779b97f4a7c15ull;  // splitmix64
    std::uint64_t z = state;
    z = (z ^ (z >> 30)) * 0xbf58476d1ce4e5b9ull;
    z = (z ^ (z >> 27)) * 0x94d049bb133111ebull;
    return z ^ (z >> 31);
  };
  auto gaussian = [&next] {
    double sum = 0.0;  // Irwin-Hall: 12 uniforms, mean 6, variance 1
    for (int i = 0; i < 12; ++i) sum += static_cast<double>(next() >> 11) * 0x1.0p-53;
    return sum - 6.0;
  };
  auto coordinate = [&gaussian] {
    const double v = std::round(gaussian() * 31.0 / 5.0);
    return static_cast<std::int8_t>(std::clamp(v, -15.0, 15.0));
  };
  std::array<std::array<std::int8_t, 4>, 256> p{};
  for (auto& t : p) {
    do {
      t = {coordinate(), coordinate(), coordinate(), coordinate()};
    } while (t[0] == t[2] && t[1] == t[3]);
  }
  return p;
}

}  // namespace

void FeatureSet::reserve(std::size_t n) {
  points.reserve(n);
  descriptors.reserve(n);
  normalised.reserve(n);
}

void FeatureSet::clear() {
  points.clear();
  descriptors.clear();
  normalised.clear();
}

Expected<FeatureExtractor> FeatureExtractor::create(const CameraModel& camera,
                                                    const SfmParams& params) {
  if (camera.width < 4 * kBorder || camera.height < 4 * kBorder)
    return fail(fmt::format("sfm: the track camera ({}x{}) is too small for features", camera.width,
                            camera.height));
  if (params.max_features < params.grid_cols * params.grid_rows)
    return fail(
        fmt::format("sfm.max_features: must be at least one per grid cell ({} x {}), got {}",
                    params.grid_cols, params.grid_rows, params.max_features));
  FeatureExtractor e;
  e.camera_ = camera;
  e.params_ = params;
  e.cells_ = params.grid_cols * params.grid_rows;
  e.per_cell_ = params.max_features / e.cells_;
  const int stride = camera.width;  // the 8-bit image is continuous
  const int circle[16][2] = {{0, -3}, {1, -3},  {2, -2},  {3, -1}, {3, 0},  {3, 1},
                             {2, 2},  {1, 3},   {0, 3},   {-1, 3}, {-2, 2}, {-3, 1},
                             {-3, 0}, {-3, -1}, {-2, -2}, {-1, -3}};
  for (int i = 0; i < 16; ++i)
    e.ring_[static_cast<std::size_t>(i)] = circle[i][0] + circle[i][1] * stride;
  e.pattern_ = makePattern();
  // The integral image has width + 1 columns; the 5x5 box at (x, y) is
  // I(y + 3, x + 3) - I(y - 2, x + 3) - I(y + 3, x - 2) + I(y - 2, x - 2).
  const int istride = camera.width + 1;
  auto corners = [istride](int x, int y) {
    return std::array<int, 4>{(y + 3) * istride + x + 3, (y - 2) * istride + x + 3,
                              (y + 3) * istride + x - 2, (y - 2) * istride + x - 2};
  };
  for (std::size_t i = 0; i < e.pattern_.size(); ++i) {
    const auto& t = e.pattern_[i];
    e.box_offsets_[i] = {corners(t[0], t[1]), corners(t[2], t[3])};
  }
  e.integral_.create(camera.height + 1, camera.width + 1, CV_32S);
  e.score_ = cv::Mat::zeros(camera.height, camera.width, CV_32S);
  const std::size_t lattice = static_cast<std::size_t>(camera.width / kStride + 1) *
                              static_cast<std::size_t>(camera.height / kStride + 1);
  e.corners_.reserve(lattice);
  e.kept_.reserve(lattice);
  e.cell_sorted_.reserve(lattice);
  e.cell_count_.assign(static_cast<std::size_t>(e.cells_), 0);
  e.cell_start_.assign(static_cast<std::size_t>(e.cells_) + 1, 0);
  return e;
}

Eigen::Vector2d FeatureExtractor::normalise(double x, double y) const {
  return pixelToNormalised(camera_, Eigen::Vector2d(x, y));
}

void FeatureExtractor::extract(const cv::Mat& image, cv::Mat& gray, FeatureSet& out) {
  if (image.depth() == CV_16U) {
    const double full = std::ldexp(1.0, camera_.bit_depth) - 1.0;
    image.convertTo(gray, CV_8U, 255.0 / full);
  } else {
    image.copyTo(gray);
  }
  cv::integral(gray, integral_, CV_32S);
  detect(gray);
  out.clear();
  for (const Feature& f : kept_) {
    out.points.push_back(f);
    Descriptor d{};
    describe(f, d);
    out.descriptors.push_back(d);
    out.normalised.push_back(normalise(f.x, f.y));
  }
}

void FeatureExtractor::detect(const cv::Mat& gray) {
  // Clear the scores the last frame left, only where it left them.
  for (const Feature& f : corners_) score_.at<int>(f.y, f.x) = 0;
  corners_.clear();
  const int t = params_.fast_threshold;
  const int w = gray.cols, h = gray.rows;
  const int x_end = w - kBorder;
  for (int y = kBorder; y < h - kBorder; y += kStride) {
    const std::uint8_t* row = gray.ptr<std::uint8_t>(y);
    // A run of 9 on the circle holds one of pixels 0, 8 and one of 4, 12, all brighter or all
    // darker than the centre: tested for 16 pixels at once, the rest only where that holds.
    // (Integer compares: the same result with or without the vector unit.)
    for (int x0 = kBorder; x0 < x_end; x0 += 16) {
      std::uint32_t lanes = 0xFFFFu;
#if CV_SIMD128
      if (x0 + 16 <= x_end) {
        const std::uint8_t* q = row + x0;
        const cv::v_uint8x16 c = cv::v_load(q);
        const cv::v_uint8x16 tv = cv::v_setall_u8(static_cast<std::uint8_t>(t));
        const cv::v_uint8x16 hi = c + tv, lo = c - tv;  // saturating
        const cv::v_uint8x16 a0 = cv::v_load(q + ring_[0]), a8 = cv::v_load(q + ring_[8]);
        const cv::v_uint8x16 a4 = cv::v_load(q + ring_[4]), a12 = cv::v_load(q + ring_[12]);
        // Saturation makes "> 255" and "< 0" impossible, as in the scalar test.
        const cv::v_uint8x16 bright = ((a0 > hi) | (a8 > hi)) & ((a4 > hi) | (a12 > hi));
        const cv::v_uint8x16 dark = ((a0 < lo) | (a8 < lo)) & ((a4 < lo) | (a12 < lo));
        lanes = static_cast<std::uint32_t>(cv::v_signmask(bright | dark)) & 0x5555u;
        if (lanes != 0) {
          // The full segment test for the 16 at once: the longest run of brighter (darker)
          // pixels around the circle, counted over 24 steps (every run of 9 starts in the
          // first 16). Exactly the scalar test below, which then only sees corners.
          const cv::v_uint8x16 one = cv::v_setall_u8(1), nine = cv::v_setall_u8(9);
          cv::v_uint8x16 run_b = cv::v_setzero_u8(), run_d = cv::v_setzero_u8();
          cv::v_uint8x16 max_b = run_b, max_d = run_d;
          for (int i = 0; i < 24; ++i) {
            const cv::v_uint8x16 v = cv::v_load(q + ring_[static_cast<std::size_t>(i & 15)]);
            run_b = (run_b + one) & (v > hi);
            run_d = (run_d + one) & (v < lo);
            max_b = cv::v_max(max_b, run_b);
            max_d = cv::v_max(max_d, run_d);
          }
          const cv::v_uint8x16 corner = (max_b >= nine) | (max_d >= nine);
          lanes &= static_cast<std::uint32_t>(cv::v_signmask(corner));
        }
      }
#endif
      // Only the lattice columns (x - kBorder even).
      lanes &= 0x5555u;
      for (; lanes != 0; lanes &= lanes - 1) {
        const int x = x0 + __builtin_ctz(lanes);
        if (x >= x_end) break;
        const std::uint8_t* p = row + x;
        const int c = p[0];
        const int hi = c + t, lo = c - t;
        // A run of 9 on the circle holds pixel 0 or pixel 8, and two of 0, 4, 8, 12.
        const int p0 = p[ring_[0]], p8 = p[ring_[8]];
        if ((p0 <= hi && p0 >= lo) && (p8 <= hi && p8 >= lo)) continue;
        const int p4 = p[ring_[4]], p12 = p[ring_[12]];
        const int bright4 = (p0 > hi) + (p4 > hi) + (p8 > hi) + (p12 > hi);
        const int dark4 = (p0 < lo) + (p4 < lo) + (p8 < lo) + (p12 < lo);
        if (bright4 < 2 && dark4 < 2) continue;
        std::uint32_t bright = 0, dark = 0;
        int v[16];
        for (int i = 0; i < 16; ++i) {
          v[i] = p[ring_[static_cast<std::size_t>(i)]];
          bright |= static_cast<std::uint32_t>(v[i] > hi) << i;
          dark |= static_cast<std::uint32_t>(v[i] < lo) << i;
        }
        auto run9 = [](std::uint32_t m) {
          std::uint32_t r = m | (m << 16);
          std::uint32_t a = r;
          for (int k = 1; k < 9; ++k) a &= r >> k;
          return (a & 0xFFFFu) != 0;
        };
        const bool is_bright = run9(bright);
        const bool is_dark = !is_bright && run9(dark);
        if (!is_bright && !is_dark) continue;
        int score = 0;
        for (int i = 0; i < 16; ++i)
          score += is_bright ? std::max(0, v[i] - hi) : std::max(0, lo - v[i]);
        score = std::max(score, 1);
        corners_.push_back({x, y, score});
        score_.at<int>(y, x) = score;
      }
    }
  }
  // Non-maximum suppression on the tested lattice, ties broken by the total order.
  kept_.clear();
  for (const Feature& f : corners_) {
    bool best = true;
    for (int dy = -kStride; dy <= kStride && best; dy += kStride)
      for (int dx = -kStride; dx <= kStride; dx += kStride) {
        if (dx == 0 && dy == 0) continue;
        const int s = score_.at<int>(f.y + dy, f.x + dx);
        if (s > 0 && strongerThan(Feature{f.x + dx, f.y + dy, s}, f)) {
          best = false;
          break;
        }
      }
    if (best) kept_.push_back(f);
  }
  // Grid bucketing: the strongest per_cell_ of each cell (counting sort by cell, stable).
  std::fill(cell_count_.begin(), cell_count_.end(), 0);
  auto cellOf = [this, w, h](const Feature& f) {
    const int cx = f.x * params_.grid_cols / w;
    const int cy = f.y * params_.grid_rows / h;
    const int cell = cy * params_.grid_cols + cx;
    return static_cast<std::size_t>(cell);
  };
  for (const Feature& f : kept_) ++cell_count_[cellOf(f)];
  cell_start_[0] = 0;
  for (std::size_t c = 0; c < cell_count_.size(); ++c)
    cell_start_[c + 1] = cell_start_[c] + cell_count_[c];
  cell_sorted_.resize(kept_.size());
  std::fill(cell_count_.begin(), cell_count_.end(), 0);
  for (const Feature& f : kept_) {
    const std::size_t c = cellOf(f);
    const int slot = cell_start_[c] + cell_count_[c]++;
    cell_sorted_[static_cast<std::size_t>(slot)] = f;
  }
  kept_.clear();
  for (std::size_t c = 0; c < cell_count_.size(); ++c) {
    const auto first = cell_sorted_.begin() + cell_start_[c];
    const auto last = cell_sorted_.begin() + cell_start_[c + 1];
    const auto n = std::min<std::ptrdiff_t>(per_cell_, last - first);
    std::nth_element(first, first + n, last, strongerThan);
    kept_.insert(kept_.end(), first, first + n);
  }
  std::sort(kept_.begin(), kept_.end(), strongerThan);
}

void FeatureExtractor::describe(const Feature& f, Descriptor& d) const {
  // Box sums by the precomputed corner offsets of each test point in the integral image.
  const int* base = integral_.ptr<int>(f.y) + f.x;
  auto box = [base](const std::array<int, 4>& o) {
    return base[o[0]] - base[o[1]] - base[o[2]] + base[o[3]];
  };
  d = {};
  for (std::size_t i = 0; i < box_offsets_.size(); ++i) {
    const auto& t = box_offsets_[i];
    const bool bit = box(t[0]) < box(t[1]);
    d[i >> 6] |= static_cast<std::uint64_t>(bit) << (i & 63);
  }
}

}  // namespace trainmouse::sfm
