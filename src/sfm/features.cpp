#include "sfm/features.hpp"

#include <fmt/format.h>

#include <algorithm>
#include <cmath>
#include <opencv2/core/hal/intrin.hpp>
#include <opencv2/imgproc.hpp>
#if defined(__x86_64__)
#include <immintrin.h>
#endif

namespace trainmouse::sfm {

namespace {

// Corners are tested on every second row and column: a quarter of the work, and the budget per
// cell is small against the corners a textured track bed has. Positions stay full-resolution
// pixels; the matcher refines the end points to sub-pixel anyway.
constexpr int kStride = 2;
static_assert(kStride == 2, "the vector tests run on the even columns");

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
  for (int i = 0; i < 16; ++i) {
    e.ring_[static_cast<std::size_t>(i)] = circle[i][0] + circle[i][1] * stride;
    // Around an even column: an even offset in the even columns' plane, an odd one in the odd.
    const int dx = circle[i][0], plane = dx & 1;
    e.ring_plane_[static_cast<std::size_t>(i)] = plane;
    e.ring_half_[static_cast<std::size_t>(i)] =
        (dx - plane) / 2 + circle[i][1] * ((camera.width + 1) / 2);
  }
  e.even_cols_ = cv::Mat::zeros(camera.height, (camera.width + 1) / 2, CV_8UC1);
  e.odd_cols_ = cv::Mat::zeros(camera.height, (camera.width + 1) / 2, CV_8UC1);
  e.pattern_ = makePattern();
  // Each test point is one 5x5 box sum, an element of the box image.
  for (std::size_t i = 0; i < e.pattern_.size(); ++i) {
    const auto& t = e.pattern_[i];
    e.box_offsets_[i] = {t[1] * camera.width + t[0], t[3] * camera.width + t[2]};
  }
  e.boxes_ = cv::Mat::zeros(camera.height, camera.width, CV_16UC1);
  e.column_sums_.assign(static_cast<std::size_t>(camera.width), 0);
  e.score_ = cv::Mat::zeros(camera.height, camera.width, CV_32S);
#if defined(__x86_64__) && CV_SIMD128
  e.has_avx2_ = __builtin_cpu_supports("avx2") != 0;
#endif
  const std::size_t lattice = static_cast<std::size_t>(camera.width / kStride + 1) *
                              static_cast<std::size_t>(camera.height / kStride + 1);
  e.corners_.reserve(lattice);
  e.kept_.reserve(lattice);
  e.cell_sorted_.reserve(lattice);
  e.cell_count_.assign(static_cast<std::size_t>(e.cells_), 0);
  e.cell_start_.assign(static_cast<std::size_t>(e.cells_) + 1, 0);
  return e;
}

CameraModel binnedCamera(const CameraModel& camera, int factor) {
  CameraModel b = camera;
  if (factor <= 1) return b;
  const double f = factor;
  b.width = camera.width / factor;
  b.height = camera.height / factor;
  b.K[0] = camera.K[0] / f;
  b.K[1] = camera.K[1] / f;
  b.K[2] = (camera.K[2] + 0.5) / f - 0.5;
  b.K[4] = camera.K[4] / f;
  b.K[5] = (camera.K[5] + 0.5) / f - 0.5;
  b.bit_depth = 8;  // binToGray's output
  return b;
}

#if defined(__x86_64__)
namespace {

// binToGray's vector path for 2 x 2 blocks of at most 14 bits, 32 outputs at a time with AVX2:
// the same clipping, 16-bit row sum, pairwise multiply-add, float scaling and rounding (the
// processor's to-nearest-even) as the 128-bit path. Returns the outputs done.
__attribute__((target("avx2"))) std::ptrdiff_t binRowAvx2(const std::uint16_t* r0,
                                                          const std::uint16_t* r1,
                                                          std::uint8_t* out, std::ptrdiff_t w,
                                                          std::uint16_t full, float scale) {
  const __m256i top = _mm256_set1_epi16(static_cast<short>(full));
  const __m256i ones = _mm256_set1_epi16(1);
  const __m256 vs = _mm256_set1_ps(scale);
  const __m256i order = _mm256_setr_epi32(0, 4, 1, 5, 2, 6, 3, 7);
  std::ptrdiff_t x = 0;
  for (; x + 32 <= w; x += 32) {
    __m256i s[4];
    for (std::ptrdiff_t k = 0; k < 4; ++k) {  // outputs x + 8k .. x + 8k + 7
      const auto* a = reinterpret_cast<const __m256i*>(r0 + 2 * (x + 8 * k));
      const auto* b = reinterpret_cast<const __m256i*>(r1 + 2 * (x + 8 * k));
      const __m256i rows = _mm256_add_epi16(_mm256_min_epu16(_mm256_loadu_si256(a), top),
                                            _mm256_min_epu16(_mm256_loadu_si256(b), top));
      const __m256 sums = _mm256_cvtepi32_ps(_mm256_madd_epi16(rows, ones));
      s[k] = _mm256_cvtps_epi32(_mm256_mul_ps(sums, vs));
    }
    // The packs work within 128-bit halves: put the 4-byte groups back in order.
    const __m256i bytes =
        _mm256_packus_epi16(_mm256_packs_epi32(s[0], s[1]), _mm256_packs_epi32(s[2], s[3]));
    _mm256_storeu_si256(reinterpret_cast<__m256i*>(out + x),
                        _mm256_permutevar8x32_epi32(bytes, order));
  }
  return x;
}

}  // namespace
#endif

void binToGray(const cv::Mat& image, int factor, int bit_depth, cv::Mat& gray, bool allow_avx2) {
#if defined(__x86_64__)
  static const bool has_avx2 = __builtin_cpu_supports("avx2") != 0;
  const bool avx2 = allow_avx2 && has_avx2;
#else
  (void)allow_avx2;
#endif
  const int w = gray.cols, h = gray.rows;
  const int full = image.depth() == CV_16U ? (1 << bit_depth) - 1 : 255;
  // In float, one rounding (to nearest even, as cvRound): the vector and scalar paths agree.
  const float scale = 255.0f / (static_cast<float>(factor * factor) * static_cast<float>(full));
  // A value above the bit depth (a broken frame) counts as full scale, on every path alike.
  auto clip = [full](std::uint32_t v) {
    return std::min<std::uint32_t>(v, static_cast<std::uint32_t>(full));
  };
  auto toByte = [scale](std::uint32_t sum) {
    return static_cast<std::uint8_t>(std::clamp(cvRound(static_cast<float>(sum) * scale), 0, 255));
  };
  for (int y = 0; y < h; ++y) {
    std::uint8_t* out = gray.ptr<std::uint8_t>(y);
    std::ptrdiff_t x = 0;  // a pointer offset: 2 * x must not overflow int
    if (image.depth() == CV_16U && factor == 2) {
      const std::uint16_t* r0 = image.ptr<std::uint16_t>(2 * y);
      const std::uint16_t* r1 = image.ptr<std::uint16_t>(2 * y + 1);
#if CV_SIMD128
      const cv::v_float32x4 vs = cv::v_setall_f32(scale);
      if (bit_depth <= 14) {
#if defined(__x86_64__)
        if (avx2) x = binRowAvx2(r0, r1, out, w, static_cast<std::uint16_t>(full), scale);
#endif
        // Two rows' sum still fits a signed 16-bit lane, and the multiply-add of neighbouring
        // lanes by one gives the 2 x 2 sums in 32 bits: the same sums as below, fewer steps.
        const cv::v_int16x8 ones = cv::v_setall_s16(1);
        const cv::v_uint16x8 top = cv::v_setall_u16(static_cast<std::uint16_t>(full));
        auto sums = [&](std::ptrdiff_t x0) {  // outputs x0 .. x0 + 3
          const cv::v_int16x8 rows = cv::v_reinterpret_as_s16(
              cv::v_min(cv::v_load(r0 + 2 * x0), top) + cv::v_min(cv::v_load(r1 + 2 * x0), top));
          return cv::v_round(cv::v_cvt_f32(cv::v_dotprod(rows, ones)) * vs);
        };
        for (; x + 16 <= w; x += 16) {
          const cv::v_int16x8 lo = cv::v_pack(sums(x), sums(x + 4));
          const cv::v_int16x8 hi = cv::v_pack(sums(x + 8), sums(x + 12));
          cv::v_store(out + x, cv::v_pack_u(lo, hi));
        }
      }
      auto pairSums =
          [&](std::ptrdiff_t x0) {  // the 8 sums of outputs x0 .. x0 + 7, as 2 x 4 floats
            cv::v_uint16x8 e0, o0, e1, o1;
            cv::v_load_deinterleave(r0 + 2 * x0, e0, o0);
            cv::v_load_deinterleave(r1 + 2 * x0, e1, o1);
            const cv::v_uint16x8 top = cv::v_setall_u16(static_cast<std::uint16_t>(full));
            e0 = cv::v_min(e0, top);
            o0 = cv::v_min(o0, top);
            e1 = cv::v_min(e1, top);
            o1 = cv::v_min(o1, top);
            cv::v_uint32x4 a0, a1, b0, b1, c0, c1, d0, d1;
            cv::v_expand(e0, a0, a1);
            cv::v_expand(o0, b0, b1);
            cv::v_expand(e1, c0, c1);
            cv::v_expand(o1, d0, d1);
            const cv::v_int32x4 lo =
                cv::v_round(cv::v_cvt_f32(cv::v_reinterpret_as_s32(a0 + b0 + c0 + d0)) * vs);
            const cv::v_int32x4 hi =
                cv::v_round(cv::v_cvt_f32(cv::v_reinterpret_as_s32(a1 + b1 + c1 + d1)) * vs);
            return cv::v_pack_u(lo, hi);  // saturated to 0 .. 65535
          };
      for (; x + 16 <= w; x += 16) cv::v_store(out + x, cv::v_pack(pairSums(x), pairSums(x + 8)));
#endif
      for (; x < w; ++x)
        out[x] =
            toByte(clip(r0[2 * x]) + clip(r0[2 * x + 1]) + clip(r1[2 * x]) + clip(r1[2 * x + 1]));
      continue;
    }
    if (image.depth() == CV_8U && factor == 2) {
      const std::uint8_t* r0 = image.ptr<std::uint8_t>(2 * y);
      const std::uint8_t* r1 = image.ptr<std::uint8_t>(2 * y + 1);
#if CV_SIMD128
      const cv::v_float32x4 vs = cv::v_setall_f32(scale);
      const cv::v_int16x8 ones = cv::v_setall_s16(1);
      auto sums = [&](const cv::v_uint16x8& a, const cv::v_uint16x8& b) {  // 4 outputs
        return cv::v_round(cv::v_cvt_f32(cv::v_dotprod(cv::v_reinterpret_as_s16(a + b), ones)) *
                           vs);
      };
      for (; x + 16 <= w; x += 16) {
        cv::v_uint16x8 a0, a1, a2, a3, b0, b1, b2, b3;
        cv::v_expand(cv::v_load(r0 + 2 * x), a0, a1);
        cv::v_expand(cv::v_load(r0 + 2 * x + 16), a2, a3);
        cv::v_expand(cv::v_load(r1 + 2 * x), b0, b1);
        cv::v_expand(cv::v_load(r1 + 2 * x + 16), b2, b3);
        const cv::v_int16x8 lo = cv::v_pack(sums(a0, b0), sums(a1, b1));
        const cv::v_int16x8 hi = cv::v_pack(sums(a2, b2), sums(a3, b3));
        cv::v_store(out + x, cv::v_pack_u(lo, hi));
      }
#endif
      for (; x < w; ++x)
        out[x] = toByte(static_cast<std::uint32_t>(r0[2 * x]) + r0[2 * x + 1] + r1[2 * x] +
                        r1[2 * x + 1]);
      continue;
    }
    for (int xi = 0; xi < w; ++xi) {
      std::uint32_t sum = 0;
      for (int dy = 0; dy < factor; ++dy) {
        const int row = factor * y + dy;
        for (int dx = 0; dx < factor; ++dx)
          sum += clip(image.depth() == CV_16U ? image.at<std::uint16_t>(row, factor * xi + dx)
                                              : image.at<std::uint8_t>(row, factor * xi + dx));
      }
      out[xi] = toByte(sum);
    }
  }
}

Eigen::Vector2d FeatureExtractor::normalise(double x, double y) const {
  return pixelToNormalised(camera_, Eigen::Vector2d(x, y));
}

void FeatureExtractor::extract(const cv::Mat& image, cv::Mat& gray, FeatureSet& out) {
  if (image.depth() == CV_16U) {
    const double full = std::ldexp(1.0, camera_.bit_depth) - 1.0;
    image.convertTo(gray, CV_8U, 255.0 / full);
  } else if (image.data != gray.data) {
    image.copyTo(gray);
  }
  boxSums(gray);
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
  // The lattice columns are even: the vector tests run on the image split into its even and
  // odd columns, so that all 16 lanes of a vector are lattice points.
#if CV_SIMD128
  const int half = (w + 1) / 2;
  for (int y = kBorder - 3; y < h - kBorder + 3; ++y) {
    const std::uint8_t* src = gray.ptr<std::uint8_t>(y);
    std::uint8_t* even = even_cols_.ptr<std::uint8_t>(y);
    std::uint8_t* odd = odd_cols_.ptr<std::uint8_t>(y);
    std::ptrdiff_t i = 0;
    for (; 2 * i + 32 <= w; i += 16) {
      cv::v_uint8x16 a, b;
      cv::v_load_deinterleave(src + 2 * i, a, b);
      cv::v_store(even + i, a);
      cv::v_store(odd + i, b);
    }
    for (; i < half; ++i) {
      even[i] = src[2 * i];
      odd[i] = 2 * i + 1 < w ? src[2 * i + 1] : 0;
    }
  }
#endif
  const int lattice_end = (x_end - kBorder + 1) / 2;  // lattice columns: kBorder + 2 k < x_end
  for (int y = kBorder; y < h - kBorder; y += kStride) {
    const std::uint8_t* row = gray.ptr<std::uint8_t>(y);
    // 16 lattice points at a time by the vector unit, the row's tail by the scalar test below
    // (integer compares: the same result either way).
    for (int k0 = 0; k0 < lattice_end; k0 += 16) {
      const int x0 = kBorder + 2 * k0;
      std::uint32_t lanes = 0xFFFFu;
#if defined(__x86_64__) && CV_SIMD128
      if (has_avx2_ && k0 + 32 <= lattice_end) {
        latticeBlock32(y, x0);
        k0 += 16;
        continue;
      }
#endif
#if CV_SIMD128
      if (k0 + 16 <= lattice_end) {
        latticeBlock(y, x0);
        continue;
      }
#endif
      for (; lanes != 0; lanes &= lanes - 1) {
        const int x = x0 + 2 * __builtin_ctz(lanes);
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

#if CV_SIMD128
void FeatureExtractor::addLatticeCorners(int y, int x0, std::uint32_t lanes,
                                         std::uint32_t bright_lanes, const std::uint16_t* sb,
                                         const std::uint16_t* sd) {
  for (; lanes != 0; lanes &= lanes - 1) {
    const int lane = __builtin_ctz(lanes);
    const int x = x0 + 2 * lane;
    const int score = std::max<int>((bright_lanes >> lane) & 1u ? sb[lane] : sd[lane], 1);
    corners_.push_back({x, y, score});
    score_.at<int>(y, x) = score;
  }
}

void FeatureExtractor::latticeBlock(int y, int x0) {
  const int i0 = x0 / 2;
  const std::uint8_t* planes[2] = {even_cols_.ptr<std::uint8_t>(y) + i0,
                                   odd_cols_.ptr<std::uint8_t>(y) + i0};
  auto ring = [&](int r) {
    const auto k = static_cast<std::size_t>(r);
    return cv::v_load(planes[ring_plane_[k]] + ring_half_[k]);
  };
  const cv::v_uint8x16 c = cv::v_load(planes[0]);
  const cv::v_uint8x16 tv = cv::v_setall_u8(static_cast<std::uint8_t>(params_.fast_threshold));
  const cv::v_uint8x16 hi = c + tv, lo = c - tv;  // saturating
  // A run of 9 on the circle holds one of pixels 0, 8 and one of 4, 12, all brighter or all
  // darker than the centre. Saturation makes "> 255" and "< 0" impossible, as in the scalar
  // test.
  const cv::v_uint8x16 a0 = ring(0), a8 = ring(8), a4 = ring(4), a12 = ring(12);
  const cv::v_uint8x16 bright = ((a0 > hi) | (a8 > hi)) & ((a4 > hi) | (a12 > hi));
  const cv::v_uint8x16 dark = ((a0 < lo) | (a8 < lo)) & ((a4 < lo) | (a12 < lo));
  auto lanes = static_cast<std::uint32_t>(cv::v_signmask(bright | dark));
  if (lanes == 0) return;
  // The ring's comparisons once, for both tests below.
  cv::v_uint8x16 rb[16], rd[16];
  for (int i = 0; i < 16; ++i) {
    const cv::v_uint8x16 v = ring(i);
    rb[i] = v > hi;
    rd[i] = v < lo;
  }
  // A run of 9 holds 4 cyclically consecutive of the 8 even ring pixels.
  cv::v_uint8x16 pb[8], pd[8];
  for (std::size_t i = 0; i < 8; ++i) {
    pb[i] = rb[2 * i] & rb[(2 * i + 2) & 15];
    pd[i] = rd[2 * i] & rd[(2 * i + 2) & 15];
  }
  cv::v_uint8x16 any = cv::v_setzero_u8();
  for (std::size_t i = 0; i < 8; ++i)
    any = any | (pb[i] & pb[(i + 2) & 7]) | (pd[i] & pd[(i + 2) & 7]);
  lanes &= static_cast<std::uint32_t>(cv::v_signmask(any));
  if (lanes == 0) return;
  // The full segment test: the longest run of brighter (darker) pixels around the circle,
  // counted over 24 steps (every run of 9 starts in the first 16); the same as the scalar test.
  const cv::v_uint8x16 one = cv::v_setall_u8(1);
  cv::v_uint8x16 run_b = cv::v_setzero_u8(), run_d = cv::v_setzero_u8();
  cv::v_uint8x16 max_b = run_b, max_d = run_d;
  for (int i = 0; i < 24; ++i) {
    run_b = (run_b + one) & rb[i & 15];
    run_d = (run_d + one) & rd[i & 15];
    max_b = cv::v_max(max_b, run_b);
    max_d = cv::v_max(max_d, run_d);
  }
  const cv::v_uint8x16 nine = cv::v_setall_u8(9);
  const cv::v_uint8x16 is_bright = max_b >= nine;
  lanes &= static_cast<std::uint32_t>(cv::v_signmask(is_bright | (max_d >= nine)));
  if (lanes == 0) return;
  // The scores: the contrast beyond the threshold summed over the ring (saturating differences
  // are the scalar max(0, .); no corner of a kind exists where its bound saturated, so its sums
  // are exact).
  cv::v_uint16x8 sb0 = cv::v_setzero_u16(), sb1 = sb0, sd0 = sb0, sd1 = sb0;
  for (int i = 0; i < 16; ++i) {
    const cv::v_uint8x16 v = ring(i);
    cv::v_uint16x8 a, b;
    cv::v_expand(v - hi, a, b);
    sb0 = sb0 + a;
    sb1 = sb1 + b;
    cv::v_expand(lo - v, a, b);
    sd0 = sd0 + a;
    sd1 = sd1 + b;
  }
  std::array<std::uint16_t, 16> sb{}, sd{};
  cv::v_store(sb.data(), sb0);
  cv::v_store(sb.data() + 8, sb1);
  cv::v_store(sd.data(), sd0);
  cv::v_store(sd.data() + 8, sd1);
  addLatticeCorners(y, x0, lanes, static_cast<std::uint32_t>(cv::v_signmask(is_bright)), sb.data(),
                    sd.data());
}
#endif

#if defined(__x86_64__) && CV_SIMD128
namespace {

// Unsigned byte comparisons as all-ones lanes (AVX2 compares signed bytes only).
__attribute__((target("avx2"))) inline __m256i greaterU8(__m256i a, __m256i b) {
  return _mm256_xor_si256(_mm256_cmpeq_epi8(_mm256_subs_epu8(a, b), _mm256_setzero_si256()),
                          _mm256_set1_epi8(-1));
}
__attribute__((target("avx2"))) inline __m256i notLessU8(__m256i a, __m256i b) {
  return _mm256_cmpeq_epi8(_mm256_max_epu8(a, b), a);
}
__attribute__((target("avx2"))) inline std::uint32_t laneMask(__m256i m) {
  return static_cast<std::uint32_t>(_mm256_movemask_epi8(m));
}

}  // namespace

// latticeBlock on 32 lattice points, step for step the same integer operations on twice the
// lanes: the same corners and scores, in the same order.
__attribute__((target("avx2"))) void FeatureExtractor::latticeBlock32(int y, int x0) {
  const int i0 = x0 / 2;
  const std::uint8_t* planes[2] = {even_cols_.ptr<std::uint8_t>(y) + i0,
                                   odd_cols_.ptr<std::uint8_t>(y) + i0};
  __m256i v[16];
  for (std::size_t k = 0; k < 16; ++k)
    v[k] = _mm256_loadu_si256(
        reinterpret_cast<const __m256i*>(planes[ring_plane_[k]] + ring_half_[k]));
  const __m256i c = _mm256_loadu_si256(reinterpret_cast<const __m256i*>(planes[0]));
  const __m256i tv = _mm256_set1_epi8(static_cast<char>(params_.fast_threshold));
  const __m256i hi = _mm256_adds_epu8(c, tv), lo = _mm256_subs_epu8(c, tv);
  __m256i rb[16], rd[16];
  for (std::size_t i = 0; i < 16; ++i) {
    rb[i] = greaterU8(v[i], hi);
    rd[i] = greaterU8(lo, v[i]);
  }
  const __m256i bright =
      _mm256_and_si256(_mm256_or_si256(rb[0], rb[8]), _mm256_or_si256(rb[4], rb[12]));
  const __m256i dark =
      _mm256_and_si256(_mm256_or_si256(rd[0], rd[8]), _mm256_or_si256(rd[4], rd[12]));
  std::uint32_t lanes = laneMask(_mm256_or_si256(bright, dark));
  if (lanes == 0) return;
  __m256i pb[8], pd[8];
  for (std::size_t i = 0; i < 8; ++i) {
    pb[i] = _mm256_and_si256(rb[2 * i], rb[(2 * i + 2) & 15]);
    pd[i] = _mm256_and_si256(rd[2 * i], rd[(2 * i + 2) & 15]);
  }
  __m256i any = _mm256_setzero_si256();
  for (std::size_t i = 0; i < 8; ++i)
    any = _mm256_or_si256(any, _mm256_or_si256(_mm256_and_si256(pb[i], pb[(i + 2) & 7]),
                                               _mm256_and_si256(pd[i], pd[(i + 2) & 7])));
  lanes &= laneMask(any);
  if (lanes == 0) return;
  const __m256i one = _mm256_set1_epi8(1);
  __m256i run_b = _mm256_setzero_si256(), run_d = run_b, max_b = run_b, max_d = run_b;
  for (std::size_t i = 0; i < 24; ++i) {
    run_b = _mm256_and_si256(_mm256_adds_epu8(run_b, one), rb[i & 15]);
    run_d = _mm256_and_si256(_mm256_adds_epu8(run_d, one), rd[i & 15]);
    max_b = _mm256_max_epu8(max_b, run_b);
    max_d = _mm256_max_epu8(max_d, run_d);
  }
  const __m256i nine = _mm256_set1_epi8(9);
  const __m256i is_bright = notLessU8(max_b, nine);
  lanes &= laneMask(_mm256_or_si256(is_bright, notLessU8(max_d, nine)));
  if (lanes == 0) return;
  __m256i sb0 = _mm256_setzero_si256(), sb1 = sb0, sd0 = sb0, sd1 = sb0;
  for (std::size_t i = 0; i < 16; ++i) {
    const __m256i db = _mm256_subs_epu8(v[i], hi), dd = _mm256_subs_epu8(lo, v[i]);
    sb0 = _mm256_add_epi16(sb0, _mm256_cvtepu8_epi16(_mm256_castsi256_si128(db)));
    sb1 = _mm256_add_epi16(sb1, _mm256_cvtepu8_epi16(_mm256_extracti128_si256(db, 1)));
    sd0 = _mm256_add_epi16(sd0, _mm256_cvtepu8_epi16(_mm256_castsi256_si128(dd)));
    sd1 = _mm256_add_epi16(sd1, _mm256_cvtepu8_epi16(_mm256_extracti128_si256(dd, 1)));
  }
  alignas(32) std::array<std::uint16_t, 32> sb{}, sd{};
  _mm256_store_si256(reinterpret_cast<__m256i*>(sb.data()), sb0);
  _mm256_store_si256(reinterpret_cast<__m256i*>(sb.data() + 16), sb1);
  _mm256_store_si256(reinterpret_cast<__m256i*>(sd.data()), sd0);
  _mm256_store_si256(reinterpret_cast<__m256i*>(sd.data() + 16), sd1);
  addLatticeCorners(y, x0, lanes, laneMask(is_bright), sb.data(), sd.data());
}
#endif

namespace {

// The 5x5 sums around every pixel the descriptors reach (2 .. size - 3), exact in 16 bits
// (25 x 255 < 65536): per column a running sum of 5 rows (the new row in, the oldest out), then
// the sum of 5 columns. Plain loops the compiler puts on vector lanes, once for the baseline and
// once for AVX2: integer sums, the same either way.
[[gnu::always_inline]] inline void boxSumsOf(const cv::Mat& gray, std::uint16_t* col,
                                             cv::Mat& boxes) {
  const int w = gray.cols, h = gray.rows;
  auto row = [&gray](int y) { return gray.ptr<std::uint8_t>(y); };
  for (int y = 2; y < h - 2; ++y) {
    if (y == 2) {
      const std::uint8_t *r0 = row(0), *r1 = row(1), *r2 = row(2), *r3 = row(3), *r4 = row(4);
      for (int x = 0; x < w; ++x)
        col[x] = static_cast<std::uint16_t>(r0[x] + r1[x] + r2[x] + r3[x] + r4[x]);
    } else {
      const std::uint8_t* in = row(y + 2);
      const std::uint8_t* out = row(y - 3);
      for (int x = 0; x < w; ++x) col[x] = static_cast<std::uint16_t>(col[x] + in[x] - out[x]);
    }
    std::uint16_t* sums = boxes.ptr<std::uint16_t>(y);
    for (int x = 2; x < w - 2; ++x)
      sums[x] =
          static_cast<std::uint16_t>(col[x - 2] + col[x - 1] + col[x] + col[x + 1] + col[x + 2]);
  }
}

#if defined(__x86_64__)
__attribute__((target("avx2"))) void boxSumsAvx2(const cv::Mat& gray, std::uint16_t* col,
                                                 cv::Mat& boxes) {
  boxSumsOf(gray, col, boxes);
}
#endif

void boxSumsBaseline(const cv::Mat& gray, std::uint16_t* col, cv::Mat& boxes) {
  boxSumsOf(gray, col, boxes);
}

}  // namespace

void FeatureExtractor::boxSums(const cv::Mat& gray) {
  // By hand rather than cv::boxFilter, which builds a filter engine on the heap on every call.
#if defined(__x86_64__)
  if (has_avx2_) {
    boxSumsAvx2(gray, column_sums_.data(), boxes_);
    return;
  }
#endif
  boxSumsBaseline(gray, column_sums_.data(), boxes_);
}

void FeatureExtractor::describe(const Feature& f, Descriptor& d) const {
  // Box sums by the precomputed offsets of each test point in the box image; each 64-bit word
  // in a local, so that the compiler keeps it in a register.
  const std::uint16_t* base = boxes_.ptr<std::uint16_t>(f.y) + f.x;
  for (std::size_t w = 0; w < d.size(); ++w) {
    std::uint64_t word = 0;
#pragma GCC unroll 64
    for (std::size_t j = 0; j < 64; ++j) {
      const auto& t = box_offsets_[64 * w + j];
      word |= static_cast<std::uint64_t>(base[t[0]] < base[t[1]]) << j;
    }
    d[w] = word;
  }
}

}  // namespace trainmouse::sfm
