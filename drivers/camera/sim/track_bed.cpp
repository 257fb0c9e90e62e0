#include "camera/sim/track_bed.hpp"

#include <emmintrin.h>
#include <fmt/format.h>
#include <xmmintrin.h>

#include <algorithm>
#include <cmath>
#include <cstddef>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include "camera/sim/random.hpp"

namespace trainmouse::sim {

namespace {
// The mip levels of one trilinear lookup. Coordinates on level l0 are g = x 2^-l0 + n0 - 0.5
// for x in level-0 texels, positive and below 2^31 (so that truncation is the floor), and
// level l0 + 1 is at 0.5 g - 0.25.
struct Levels {
  const float* q0 = nullptr;
  const float* q1 = nullptr;
  const std::uint32_t* mx = nullptr;  // Morton order of the blocks
  const std::uint32_t* my = nullptr;
  int mask0 = 0, mask1 = 0;
  double scale0 = 1.0, bias0 = 0.5;
  float blend = 0.0f;
  bool two = false;
};

Levels selectLevels(const MipTexture& tex, double level) {
  const double top = static_cast<double>(tex.levels() - 1);
  level = std::clamp(level, 0.0, top);
  const int l0 = static_cast<int>(level);
  Levels p;
  p.blend = static_cast<float>(level - l0);
  p.two = !(p.blend == 0.0f || l0 + 1 > static_cast<int>(top));
  const int l1 = p.two ? l0 + 1 : l0;
  p.q0 = tex.levelQuads(l0);
  p.q1 = tex.levelQuads(l1);
  p.mx = tex.mortonX();
  p.my = tex.mortonY();
  p.mask0 = (1 << (tex.log2Size() - l0)) - 1;
  p.mask1 = (1 << (tex.log2Size() - l1)) - 1;
  p.scale0 = 1.0 / static_cast<double>(1 << l0);
  p.bias0 = static_cast<double>(p.mask0 + 1) - 0.5;
  return p;
}

// Trilinear lookup at g0 = (gx, gy) on level l0 (see Levels). Per level: top = t(x0, y0) +
// ax (t(x1, y0) - t(x0, y0)), the same for the bottom row, then top + ay (bottom - top); then
// a + blend (b - a) between the levels.
[[gnu::always_inline]] inline float sampleLevels(const Levels& p, __m128d g0) {
  const __m128i i0 = _mm_cvttpd_epi32(g0);
  const __m128 a0 = _mm_cvtpd_ps(_mm_sub_pd(g0, _mm_cvtepi32_pd(i0)));  // ax, ay
  const __m128i m0 = _mm_and_si128(i0, _mm_set1_epi32(p.mask0));
  const int x0 = _mm_cvtsi128_si32(m0), y0 = _mm_cvtsi128_si32(_mm_shuffle_epi32(m0, 1));
  // Lanes 0, 1: column x0 (rows y0, y1); lanes 2, 3: column x1.
  const __m128 q0 = _mm_loadu_ps(p.q0 + 4 * static_cast<std::size_t>(p.mx[x0] | p.my[y0]));
  if (!p.two) {
    const __m128 ax = _mm_shuffle_ps(a0, a0, _MM_SHUFFLE(0, 0, 0, 0));
    const __m128 c = _mm_add_ps(q0, _mm_mul_ps(ax, _mm_sub_ps(_mm_movehl_ps(q0, q0), q0)));
    const __m128 ay = _mm_shuffle_ps(a0, a0, _MM_SHUFFLE(1, 1, 1, 1));
    const __m128 bottom = _mm_shuffle_ps(c, c, _MM_SHUFFLE(1, 1, 1, 1));
    return _mm_cvtss_f32(_mm_add_ss(c, _mm_mul_ss(ay, _mm_sub_ss(bottom, c))));
  }
  const __m128d g1 = _mm_sub_pd(_mm_mul_pd(g0, _mm_set1_pd(0.5)), _mm_set1_pd(0.25));
  const __m128i i1 = _mm_cvttpd_epi32(g1);
  const __m128 a1 = _mm_cvtpd_ps(_mm_sub_pd(g1, _mm_cvtepi32_pd(i1)));
  const __m128i m1 = _mm_and_si128(i1, _mm_set1_epi32(p.mask1));
  const int x1 = _mm_cvtsi128_si32(m1), y1 = _mm_cvtsi128_si32(_mm_shuffle_epi32(m1, 1));
  const __m128 q1 = _mm_loadu_ps(p.q1 + 4 * static_cast<std::size_t>(p.mx[x1] | p.my[y1]));
  const __m128 lo = _mm_movelh_ps(q0, q1);  // x0 columns of both levels
  const __m128 hi = _mm_movehl_ps(q1, q0);  // x1 columns
  const __m128 ax = _mm_shuffle_ps(a0, a1, _MM_SHUFFLE(0, 0, 0, 0));
  const __m128 c = _mm_add_ps(lo, _mm_mul_ps(ax, _mm_sub_ps(hi, lo)));  // top0 bot0 top1 bot1
  const __m128 ay = _mm_shuffle_ps(a0, a1, _MM_SHUFFLE(1, 1, 1, 1));
  const __m128 bottom = _mm_shuffle_ps(c, c, _MM_SHUFFLE(3, 3, 1, 1));
  const __m128 r = _mm_add_ps(c, _mm_mul_ps(ay, _mm_sub_ps(bottom, c)));  // a . b .
  const float a = _mm_cvtss_f32(r);
  const float b = _mm_cvtss_f32(_mm_movehl_ps(r, r));
  return a + p.blend * (b - a);
}

// g0 for level-0 texel coordinates (x, y), clamped so that garbage (a sample at 1e15 m) stays
// garbage and not an overflow.
[[gnu::always_inline]] inline __m128d levelCoordinates(const Levels& p, double x, double y) {
  const __m128d g =
      _mm_add_pd(_mm_mul_pd(_mm_setr_pd(x, y), _mm_set1_pd(p.scale0)), _mm_set1_pd(p.bias0));
  return _mm_min_pd(_mm_max_pd(g, _mm_setzero_pd()), _mm_set1_pd(1073741824.0));
}

// Integer and fractional parts of the coordinates of four samples on one level, x and y each
// as two pairs of doubles; the integer parts masked to the level.
[[gnu::always_inline]] inline void taps4(__m128d x01, __m128d x23, __m128d y01, __m128d y23,
                                         int mask, __m128& ax, __m128& ay, int* ix, int* iy) {
  const __m128i ix01 = _mm_cvttpd_epi32(x01), ix23 = _mm_cvttpd_epi32(x23);
  const __m128i iy01 = _mm_cvttpd_epi32(y01), iy23 = _mm_cvttpd_epi32(y23);
  ax = _mm_movelh_ps(_mm_cvtpd_ps(_mm_sub_pd(x01, _mm_cvtepi32_pd(ix01))),
                     _mm_cvtpd_ps(_mm_sub_pd(x23, _mm_cvtepi32_pd(ix23))));
  ay = _mm_movelh_ps(_mm_cvtpd_ps(_mm_sub_pd(y01, _mm_cvtepi32_pd(iy01))),
                     _mm_cvtpd_ps(_mm_sub_pd(y23, _mm_cvtepi32_pd(iy23))));
  const __m128i m = _mm_set1_epi32(mask);
  _mm_storeu_si128(reinterpret_cast<__m128i*>(ix),
                   _mm_and_si128(_mm_unpacklo_epi64(ix01, ix23), m));
  _mm_storeu_si128(reinterpret_cast<__m128i*>(iy),
                   _mm_and_si128(_mm_unpacklo_epi64(iy01, iy23), m));
}

// Bilinear lookups of four samples on one level: the same arithmetic as sampleLevels(), four
// samples to a vector.
[[gnu::always_inline]] inline __m128 bilinear4(const float* quads, const std::uint32_t* mx,
                                               const std::uint32_t* my, const int* ix,
                                               const int* iy, __m128 ax, __m128 ay) {
  __m128 t00 = _mm_loadu_ps(quads + 4 * static_cast<std::size_t>(mx[ix[0]] | my[iy[0]]));
  __m128 t01 = _mm_loadu_ps(quads + 4 * static_cast<std::size_t>(mx[ix[1]] | my[iy[1]]));
  __m128 t10 = _mm_loadu_ps(quads + 4 * static_cast<std::size_t>(mx[ix[2]] | my[iy[2]]));
  __m128 t11 = _mm_loadu_ps(quads + 4 * static_cast<std::size_t>(mx[ix[3]] | my[iy[3]]));
  // One block per sample -> texel (x0, y0), (x0, y1), (x1, y0), (x1, y1) of the four samples.
  _MM_TRANSPOSE4_PS(t00, t01, t10, t11);
  const __m128 top = _mm_add_ps(t00, _mm_mul_ps(ax, _mm_sub_ps(t10, t00)));
  const __m128 bottom = _mm_add_ps(t01, _mm_mul_ps(ax, _mm_sub_ps(t11, t01)));
  return _mm_add_ps(top, _mm_mul_ps(ay, _mm_sub_ps(bottom, top)));
}

// Sum of the trilinear lookups of `count` samples whose level-l0 coordinates are g0 = (mx p0[k]
// + bx, my p1[k] + by).
inline double sumAffine(const Levels& p, const double* p0, const double* p1, int count, double mx,
                        double my, double bx, double by) {
  const __m128d vmx = _mm_set1_pd(mx), vmy = _mm_set1_pd(my);
  const __m128d vbx = _mm_set1_pd(bx), vby = _mm_set1_pd(by);
  const __m128d half = _mm_set1_pd(0.5), quarter = _mm_set1_pd(0.25);
  __m128d acc = _mm_setzero_pd();
  int k = 0;
  alignas(16) int ix[4], iy[4];
  for (; k + 3 < count; k += 4) {
    const __m128d x01 = _mm_add_pd(_mm_mul_pd(_mm_loadu_pd(p0 + k), vmx), vbx);
    const __m128d x23 = _mm_add_pd(_mm_mul_pd(_mm_loadu_pd(p0 + k + 2), vmx), vbx);
    const __m128d y01 = _mm_add_pd(_mm_mul_pd(_mm_loadu_pd(p1 + k), vmy), vby);
    const __m128d y23 = _mm_add_pd(_mm_mul_pd(_mm_loadu_pd(p1 + k + 2), vmy), vby);
    __m128 ax, ay;
    taps4(x01, x23, y01, y23, p.mask0, ax, ay, ix, iy);
    __m128 v = bilinear4(p.q0, p.mx, p.my, ix, iy, ax, ay);
    if (p.two) {
      taps4(_mm_sub_pd(_mm_mul_pd(x01, half), quarter), _mm_sub_pd(_mm_mul_pd(x23, half), quarter),
            _mm_sub_pd(_mm_mul_pd(y01, half), quarter), _mm_sub_pd(_mm_mul_pd(y23, half), quarter),
            p.mask1, ax, ay, ix, iy);
      const __m128 v1 = bilinear4(p.q1, p.mx, p.my, ix, iy, ax, ay);
      v = _mm_add_ps(v, _mm_mul_ps(_mm_set1_ps(p.blend), _mm_sub_ps(v1, v)));
    }
    acc = _mm_add_pd(acc, _mm_add_pd(_mm_cvtps_pd(v), _mm_cvtps_pd(_mm_movehl_ps(v, v))));
  }
  double sum = _mm_cvtsd_f64(_mm_add_sd(acc, _mm_unpackhi_pd(acc, acc)));
  for (; k < count; ++k) sum += sampleLevels(p, _mm_setr_pd(p0[k] * mx + bx, p1[k] * my + by));
  return sum;
}
}  // namespace

MipTexture::MipTexture(const cv::Mat& grey01) : size_(grey01.cols) {
  CV_Assert(grey01.type() == CV_32FC1 && grey01.rows == grey01.cols && (size_ & (size_ - 1)) == 0);
  while ((1 << log2_size_) < size_) ++log2_size_;
  levels_.push_back(grey01.clone());
  while (levels_.back().cols > 1) {
    const cv::Mat& a = levels_.back();
    cv::Mat b(a.rows / 2, a.cols / 2, CV_32FC1);
    for (int y = 0; y < b.rows; ++y) {
      const float* a0 = a.ptr<float>(2 * y);
      const float* a1 = a.ptr<float>(2 * y + 1);
      float* o = b.ptr<float>(y);
      for (int x = 0; x < b.cols; ++x) {
        const std::ptrdiff_t i = std::ptrdiff_t{2} * x;
        o[x] = 0.25f * (a0[i] + a0[i + 1] + a1[i] + a1[i + 1]);
      }
    }
    levels_.push_back(b);
  }
  mean_ = levels_.back().at<float>(0, 0);
  std::size_t total = 0;
  for (const cv::Mat& m : levels_) {
    quad_offset_.push_back(total);
    total += 4 * m.total();
  }
  quads_.resize(total);
  morton_x_.resize(static_cast<std::size_t>(size_));
  morton_y_.resize(static_cast<std::size_t>(size_));
  for (int i = 0; i < size_; ++i) {
    std::uint32_t spread = 0;
    for (int b = 0; b < 16; ++b) spread |= ((static_cast<std::uint32_t>(i) >> b) & 1U) << (2 * b);
    morton_x_[static_cast<std::size_t>(i)] = spread;
    morton_y_[static_cast<std::size_t>(i)] = spread << 1;
  }
  for (std::size_t l = 0; l < levels_.size(); ++l) {
    const cv::Mat& m = levels_[l];
    const int n = m.cols, mask = n - 1;
    float* level = quads_.data() + quad_offset_[l];
    for (int y = 0; y < n; ++y) {
      const float* r0 = m.ptr<float>(y);
      const float* r1 = m.ptr<float>((y + 1) & mask);
      for (int x = 0; x < n; ++x) {
        const int x1 = (x + 1) & mask;
        float* q = level + 4 * static_cast<std::size_t>(morton_x_[static_cast<std::size_t>(x)] |
                                                        morton_y_[static_cast<std::size_t>(y)]);
        q[0] = r0[x];
        q[1] = r1[x];
        q[2] = r0[x1];
        q[3] = r1[x1];
      }
    }
  }
}

float MipTexture::sample(double x, double y, double level) const {
  const double n = size_;
  const Levels p = selectLevels(*this, level);
  return sampleLevels(p, levelCoordinates(p, x - fastFloor(x / n) * n, y - fastFloor(y / n) * n));
}

namespace {
// std::remainder(x, c) for a fixed c, exactly, mostly without the libm call: with the nearest
// multiple q c of c, x - q c is exact when q c is split into q c_hi + q c_lo (c_hi of 26 bits, q
// small), by Sterbenz' lemma; ties and anything doubtful go to std::remainder.
class CellRemainder {
 public:
  explicit CellRemainder(double c)
      : c_(c), inv_(1.0 / c), half_(0.5 * c), hi_(veltkampHigh(c)), lo_(c - hi_) {}
  double operator()(double x) const {
    const double qf = x * inv_;
    if (std::abs(qf) < 1024.0) {
      const double q = static_cast<double>(static_cast<int>(qf + (qf < 0.0 ? -0.5 : 0.5)));
      if (q == 0.0) {
        if (std::abs(x) < 0.999 * half_) return x;
      } else {
        const double r = (x - q * hi_) - q * lo_;
        if (std::abs(r) < 0.999 * half_) return r;
      }
    }
    return std::remainder(x, c_);
  }

 private:
  static double veltkampHigh(double c) {
    const double split = c * 134217729.0;  // 2^27 + 1, Veltkamp
    return split - (split - c);
  }

  double c_, inv_, half_, hi_, lo_;  // hi_ before lo_: lo_ is initialised from it
};
}  // namespace

cv::Mat makeProceduralBallast(std::uint64_t seed, int size, double m_per_px) {
  // Stones on a jittered grid, one cell per stone of about 45 mm; the texture wraps, so the grid
  // must divide the size.
  const int cells = std::max(4, static_cast<int>(std::lround(size * m_per_px / 0.045)));
  const double cell = static_cast<double>(size) / cells;
  const std::uint64_t key = streamKey(seed, Stream::Stones);
  struct Stone {
    double x, y, grey, gx, gy;
  };
  std::vector<Stone> stones(static_cast<std::size_t>(cells) * cells);
  for (int j = 0; j < cells; ++j) {
    for (int i = 0; i < cells; ++i) {
      const std::uint64_t h =
          hashKey(key, static_cast<std::uint64_t>(i), static_cast<std::uint64_t>(j));
      Stone& st = stones[static_cast<std::size_t>(j) * cells + i];
      st.x = (i + 0.15 + 0.7 * uniform01(mix64(h + 1))) * cell;
      st.y = (j + 0.15 + 0.7 * uniform01(mix64(h + 2))) * cell;
      st.grey = 0.28 + 0.42 * uniform01(mix64(h + 3));
      const double ang = 6.283185307179586 * uniform01(mix64(h + 4));
      const double tilt = 0.35 * uniform01(mix64(h + 5));
      st.gx = tilt * std::cos(ang) / cell;
      st.gy = tilt * std::sin(ang) / cell;
    }
  }
  cv::Mat out(size, size, CV_32FC1);
  const std::uint64_t grain = streamKey(seed, Stream::FineTexture);
  // The 5 x 5 stones around a cell, as the copies nearest to it (wrap-around): the same for all
  // texels of the cell.
  struct Candidate {
    double sx, sy;
    const Stone* stone;
  };
  Candidate cand[25];
  int cand_i = -1, cand_j = -1;
  const CellRemainder rem(cell);
  std::vector<int> cell_of(static_cast<std::size_t>(size));
  for (int x = 0; x < size; ++x)
    cell_of[static_cast<std::size_t>(x)] = static_cast<int>((x + 0.5) / cell);
  for (int y = 0; y < size; ++y) {
    float* row = out.ptr<float>(y);
    const int cj = cell_of[static_cast<std::size_t>(y)];
    for (int x = 0; x < size; ++x) {
      const int ci = cell_of[static_cast<std::size_t>(x)];
      if (ci != cand_i || cj != cand_j) {
        cand_i = ci;
        cand_j = cj;
        for (int dj = -2, c = 0; dj <= 2; ++dj) {
          for (int di = -2; di <= 2; ++di, ++c) {
            const int ii = ((ci + di) % cells + cells) % cells;
            const int jj = ((cj + dj) % cells + cells) % cells;
            const Stone& st = stones[static_cast<std::size_t>(jj) * cells + ii];
            cand[c] = {st.x + (ci + di - ii) * cell, st.y + (cj + dj - jj) * cell, &st};
          }
        }
      }
      // The nearest and second nearest centre, in the order of the 5 x 5 scan (ties: the first).
      double d1 = 1e30, d2 = 1e30;
      const Stone* best = nullptr;
      const double px = x + 0.5, py = y + 0.5;
      for (const Candidate& c : cand) {
        const double dx = px - c.sx, dy = py - c.sy;
        const double dd = dx * dx + dy * dy;
        d2 = std::min(d2, std::max(d1, dd));
        best = dd < d1 ? c.stone : best;
        d1 = std::min(d1, dd);
      }
      const double sx = px - best->x, sy = py - best->y;
      // Gap between stones: where the two nearest centres are almost equally far.
      const double edge = (std::sqrt(d2) - std::sqrt(d1)) / cell;
      const double gap = std::clamp(edge / 0.12, 0.0, 1.0);
      double v = best->grey * (1.0 + best->gx * rem(sx) + best->gy * rem(sy));
      v = 0.08 + (v - 0.08) * (0.35 + 0.65 * gap);
      v +=
          0.04 *
          (uniform01(hashKey(grain, static_cast<std::uint64_t>(x), static_cast<std::uint64_t>(y))) -
           0.5);
      row[x] = static_cast<float>(std::clamp(v, 0.0, 1.0));
    }
  }
  return out;
}

Expected<cv::Mat> loadTextureImage(const std::filesystem::path& file) {
  cv::Mat img = cv::imread(file.string(), cv::IMREAD_GRAYSCALE);
  if (img.empty()) return fail(fmt::format("{}: cannot be read as an image", file.string()));
  if (img.cols < 64 || img.rows < 64)
    return fail(fmt::format("{}: texture is {}x{}, need at least 64x64", file.string(), img.cols,
                            img.rows));
  int side = 1;
  while (side * 2 <= std::min(img.cols, img.rows)) side *= 2;
  // Keep the pixel scale: crop a square of the largest power of two that fits.
  cv::Mat square = img(cv::Rect((img.cols - side) / 2, (img.rows - side) / 2, side, side));
  cv::Mat out;
  square.convertTo(out, CV_32FC1, 1.0 / 255.0);
  return out;
}

TrackBed::TrackBed(const cv::Mat& texture01, std::uint64_t seed, TrackBedParams params)
    : texture_(texture01),
      tile_key_(streamKey(seed, Stream::TileTransform)),
      params_(std::move(params)),
      tile_m_(texture_.size() * params_.texture_m_per_px),
      rail_centre_(0.5 * params_.gauge_m + 0.5 * params_.rail_head_width_m),
      texels_per_m_(1.0 / params_.texture_m_per_px) {
  for (const auto& z : params_.light_zones) {
    Zone q{z.start_s, z.end_s, z.edge_m, z.light, 0.0, 0.0, 0.0, 0.0, 0.0};
    constexpr double inf = std::numeric_limits<double>::infinity();
    if (z.edge_m > 0.0) {
      // Half an edge of margin beyond where smoothStep() saturates.
      q.out_lo = z.start_s - z.edge_m;
      q.out_hi = z.end_s + z.edge_m;
      q.in_lo = z.start_s + z.edge_m;
      q.in_hi = z.end_s - z.edge_m;
    } else {  // no shortcut: always the formula
      q.out_lo = -inf;
      q.out_hi = inf;
      q.in_lo = inf;
      q.in_hi = -inf;
    }
    q.full = 1.0 + (z.light - 1.0) * 1.0;  // the formula where both edges are at 1
    zones_.push_back(q);
  }
}

namespace {
// Fraction of [x - w/2, x + w/2] covered by [a, b].
double coverage(double x, double w, double a, double b) {
  if (w <= 1e-12) return (x >= a && x < b) ? 1.0 : 0.0;
  const double lo = std::max(x - 0.5 * w, a), hi = std::min(x + 0.5 * w, b);
  return std::max(0.0, hi - lo) / w;
}

// coverage() for every x in [xmin, xmax] when it is the same for all of them (0 or 1), else -1.
double coverageConst(double xmin, double xmax, double w, double a, double b) {
  if (w <= 1e-12) {
    if (xmin >= a && xmax < b) return 1.0;
    if (xmax < a || xmin >= b) return 0.0;
    return -1.0;
  }
  const double lo = xmin - 0.5 * w, hi = xmax + 0.5 * w;
  if (hi <= a || lo >= b) return 0.0;
  if (lo >= a && hi <= b) return 1.0;
  return -1.0;
}

// Bars of width `bar` centred at k * period: t + bar/2 = k * period + r, r in [0, period).
inline double barPhase(double t, double period, double bar, double& k) {
  k = fastFloor((t + 0.5 * bar) / period);
  return t + 0.5 * bar - k * period;
}

// Fraction of [x - w/2, x + w/2] covered by bars of width `bar` centred at k * period.
double periodicCoverage(double x, double w, double period, double bar) {
  auto covered = [&](double t) {  // measure of bars in (-inf, t] minus a linear part: integral
    double k = 0.0;
    const double r = barPhase(t, period, bar, k);
    return k * bar + std::min(r, bar);
  };
  if (w <= 1e-12) {
    double k = 0.0;
    return barPhase(x, period, bar, k) < bar ? 1.0 : 0.0;
  }
  return (covered(x + 0.5 * w) - covered(x - 0.5 * w)) / w;
}

// periodicCoverage() for every x in [xmin, xmax] when it is the same for all (0 or 1), else -1:
// the whole span lies in one bar or in one gap.
double periodicCoverageConst(double xmin, double xmax, double w, double period, double bar) {
  const double lo = w <= 1e-12 ? xmin : xmin - 0.5 * w;
  const double hi = w <= 1e-12 ? xmax : xmax + 0.5 * w;
  double k0 = 0.0, k1 = 0.0;
  const double r0 = barPhase(lo, period, bar, k0), r1 = barPhase(hi, period, bar, k1);
  if (k0 != k1) return -1.0;
  if (r0 >= bar && r1 >= bar) return 0.0;
  if (r0 < bar && r1 < bar) return 1.0;
  return -1.0;
}

double smoothStep(double x) {
  x = std::clamp(x, 0.0, 1.0);
  return x * x * (3.0 - 2.0 * x);
}
}  // namespace

// What is the same for all samples of one pixel; a negative coverage: per sample.
struct TrackBed::Setup {
  Levels levels;
  double ws = 0.0, wd = 0.0;
  int low = -2;  // -2: per sample, -1: none, else the index of the low-texture range
  double sleeper = -1.0;
  double rail = -1.0;
  bool light_const = false;
  double light = 1.0;     // if light_const
  bool one_tile = false;  // all samples in tile (cache.ti, cache.tj)
};

[[gnu::always_inline]] inline double TrackBed::lightAt(double s) const {
  double light = 1.0;
  for (const Zone& z : zones_) {
    if (s <= z.out_lo || s >= z.out_hi) continue;  // the formula gives exactly 1
    if (s >= z.in_lo && s <= z.in_hi) {
      light *= z.full;
      continue;
    }
    const double in =
        smoothStep((s - z.start_s) / z.edge_m + 0.5) * smoothStep((z.end_s - s) / z.edge_m + 0.5);
    light *= 1.0 + (z.light - 1.0) * in;
  }
  return light;
}

float TrackBed::light(double s) const {
  return static_cast<float>(lightAt(s));
}

// The transform of texture tile (ti, tj): one of the eight symmetries of the square, and an
// offset, so that no two tiles are alike.
void TrackBed::tile(double ti, double tj, ShadeCache& cache) const {
  const double n = texture_.size();
  const std::uint64_t h =
      mix64(tile_key_ ^
            (static_cast<std::uint64_t>(static_cast<std::int64_t>(ti)) * 0x9e3779b97f4a7c15ULL) ^
            (static_cast<std::uint64_t>(static_cast<std::int64_t>(tj)) * 0xc2b2ae3d27d4eb4fULL));
  cache.ti = ti;
  cache.tj = tj;
  cache.flip_u = params_.vary_tiles && (h & 1) != 0;
  cache.flip_v = params_.vary_tiles && (h & 2) != 0;
  cache.swap = params_.vary_tiles && (h & 4) != 0;
  cache.off_u = params_.vary_tiles ? static_cast<double>((h >> 8) & 0xffff) / 65536.0 * n : 0.0;
  cache.off_v = params_.vary_tiles ? static_cast<double>((h >> 24) & 0xffff) / 65536.0 * n : 0.0;
}

// The ballast at one sample, the tile found per sample.
[[gnu::always_inline]] inline float TrackBed::ballast(double s, double d, const Setup& st,
                                                      ShadeCache& cache) const {
  const double n = texture_.size(), inv_n = 1.0 / n;
  const double tx = s * texels_per_m_, ty = d * texels_per_m_;
  double fi = 0.0, fj = 0.0;
  if (std::abs(tx) < 0x1p60 && std::abs(ty) < 0x1p60) {  // else garbage, but no overflow
    fi = fastFloor(tx * inv_n);
    fj = fastFloor(ty * inv_n);
  }
  if (!(fi == cache.ti && fj == cache.tj)) tile(fi, fj, cache);
  double u = tx - fi * n, v = ty - fj * n;
  if (cache.flip_u) u = n - u;
  if (cache.flip_v) v = n - v;
  if (cache.swap) std::swap(u, v);
  return sampleLevels(st.levels, levelCoordinates(st.levels, u + cache.off_u, v + cache.off_v));
}

[[gnu::always_inline]] inline double TrackBed::surface(double s, double d, const Setup& st,
                                                       ShadeCache& cache) const {
  const double mean = texture_.mean();
  double b = ballast(s, d, st, cache);
  if (st.low == -2) {
    for (const auto& lt : params_.low_texture) {
      if (s >= lt.start_s && s < lt.end_s) {
        b = mean + lt.contrast * (b - mean);
        break;
      }
    }
  } else if (st.low >= 0) {
    b = mean + params_.low_texture[static_cast<std::size_t>(st.low)].contrast * (b - mean);
  }
  double r = b;
  if (params_.sleepers) {
    double c = st.sleeper;
    if (c < 0.0) {
      const double across =
          coverage(d, st.wd, -0.5 * params_.sleeper_length_m, 0.5 * params_.sleeper_length_m);
      const double along =
          periodicCoverage(s, st.ws, params_.sleeper_spacing_m, params_.sleeper_width_m);
      c = across * along;
    }
    // Concrete: bright, with a little of the ballast's grain as surface texture.
    if (c != 0.0) r += c * ((0.62 + 0.08 * (b - mean)) - r);
  }
  if (params_.rails) {
    double c = st.rail;
    if (c < 0.0) {
      const double hw = 0.5 * params_.rail_head_width_m;
      c = coverage(d, st.wd, rail_centre_ - hw, rail_centre_ + hw) +
          coverage(d, st.wd, -rail_centre_ - hw, -rail_centre_ + hw);
    }
    if (c != 0.0) r += c * ((0.86 + 0.1 * (b - mean)) - r);
  }
  return r;
}

float TrackBed::reflectance(double s, double d, const Footprint& f) const {
  Setup st;
  ShadeCache cache;
  setup(&s, &d, 1, f, st, cache);
  st.low = -2;
  st.sleeper = -1.0;
  st.rail = -1.0;
  return static_cast<float>(surface(s, d, st, cache));
}

void TrackBed::setup(const double* s, const double* d, int count, const Footprint& f, Setup& st,
                     ShadeCache& cache) const {
  st.levels = selectLevels(texture_, f.level);
  st.ws = f.ws;
  st.wd = f.wd;
  // Bounds of the samples, two at a time.
  __m128d slo = _mm_set1_pd(s[0]), shi = slo, dlo = _mm_set1_pd(d[0]), dhi = dlo;
  int k = 0;
  for (; k + 1 < count; k += 2) {
    const __m128d vs = _mm_loadu_pd(s + k), vd = _mm_loadu_pd(d + k);
    slo = _mm_min_pd(slo, vs);
    shi = _mm_max_pd(shi, vs);
    dlo = _mm_min_pd(dlo, vd);
    dhi = _mm_max_pd(dhi, vd);
  }
  if (k < count) {
    const __m128d vs = _mm_set1_pd(s[k]), vd = _mm_set1_pd(d[k]);
    slo = _mm_min_pd(slo, vs);
    shi = _mm_max_pd(shi, vs);
    dlo = _mm_min_pd(dlo, vd);
    dhi = _mm_max_pd(dhi, vd);
  }
  const double smin = _mm_cvtsd_f64(_mm_min_sd(slo, _mm_unpackhi_pd(slo, slo)));
  const double smax = _mm_cvtsd_f64(_mm_max_sd(shi, _mm_unpackhi_pd(shi, shi)));
  const double dmin = _mm_cvtsd_f64(_mm_min_sd(dlo, _mm_unpackhi_pd(dlo, dlo)));
  const double dmax = _mm_cvtsd_f64(_mm_max_sd(dhi, _mm_unpackhi_pd(dhi, dhi)));
  // Low texture: the first range that holds a sample wins.
  st.low = -1;
  for (std::size_t i = 0; i < params_.low_texture.size(); ++i) {
    const auto& lt = params_.low_texture[i];
    if (smax < lt.start_s || smin >= lt.end_s) continue;
    st.low = (smin >= lt.start_s && smax < lt.end_s) ? static_cast<int>(i) : -2;
    break;
  }
  st.sleeper = 0.0;
  st.rail = 0.0;
  if (params_.sleepers) {
    const double across = coverageConst(dmin, dmax, f.wd, -0.5 * params_.sleeper_length_m,
                                        0.5 * params_.sleeper_length_m);
    const double along = across == 0.0
                             ? 0.0
                             : periodicCoverageConst(smin, smax, f.ws, params_.sleeper_spacing_m,
                                                     params_.sleeper_width_m);
    st.sleeper = (across == 0.0 || along == 0.0) ? 0.0
                 : (across < 0.0 || along < 0.0) ? -1.0
                                                 : across * along;
  }
  if (params_.rails) {
    const double hw = 0.5 * params_.rail_head_width_m;
    const double a = coverageConst(dmin, dmax, f.wd, rail_centre_ - hw, rail_centre_ + hw);
    const double b = coverageConst(dmin, dmax, f.wd, -rail_centre_ - hw, -rail_centre_ + hw);
    st.rail = (a < 0.0 || b < 0.0) ? -1.0 : a + b;
  }
  st.light_const = true;
  for (const Zone& z : zones_) {
    auto category = [&z](double x) {
      if (x <= z.out_lo) return 0;
      if (x >= z.out_hi) return 1;
      if (x >= z.in_lo && x <= z.in_hi) return 2;
      return 3;
    };
    const int c = category(smin);
    if (c == 3 || c != category(smax)) {
      st.light_const = false;
      break;
    }
  }
  if (st.light_const) st.light = lightAt(smin);
  const double inv_n = 1.0 / texture_.size();
  const double txmin = smin * texels_per_m_, txmax = smax * texels_per_m_;
  const double tymin = dmin * texels_per_m_, tymax = dmax * texels_per_m_;
  st.one_tile = false;
  if (std::abs(txmin) < 0x1p50 && std::abs(txmax) < 0x1p50 && std::abs(tymin) < 0x1p50 &&
      std::abs(tymax) < 0x1p50) {
    const double fi = fastFloor(txmin * inv_n), fj = fastFloor(tymin * inv_n);
    st.one_tile = fi == fastFloor(txmax * inv_n) && fj == fastFloor(tymax * inv_n);
    if (st.one_tile && !(fi == cache.ti && fj == cache.tj)) tile(fi, fj, cache);
  }
}

void TrackBed::shade(const double* s, const double* d, int count, const Footprint& f, float* out,
                     ShadeCache& cache) const {
  if (count <= 0) return;
  Setup st;
  setup(s, d, count, f, st, cache);
  if (st.light_const) {
    const auto l = static_cast<float>(st.light);
    for (int k = 0; k < count; ++k) out[k] = static_cast<float>(surface(s[k], d[k], st, cache)) * l;
  } else {
    for (int k = 0; k < count; ++k)
      out[k] =
          static_cast<float>(surface(s[k], d[k], st, cache)) * static_cast<float>(lightAt(s[k]));
  }
}

double TrackBed::shadeSum(const double* s, const double* d, int count, const Footprint& f,
                          ShadeCache& cache) const {
  if (count <= 0) return 0.0;
  Setup st;
  setup(s, d, count, f, st, cache);
  if (!(st.light_const && st.low != -2 && st.sleeper >= 0.0 && st.rail >= 0.0)) {
    double acc = 0.0;
    if (st.light_const) {
      const auto l = static_cast<float>(st.light);
      for (int k = 0; k < count; ++k) acc += static_cast<float>(surface(s[k], d[k], st, cache)) * l;
    } else {
      for (int k = 0; k < count; ++k)
        acc +=
            static_cast<float>(surface(s[k], d[k], st, cache)) * static_cast<float>(lightAt(s[k]));
    }
    return acc;
  }
  // Only the ballast varies between the samples: what surface() does to it (low texture, then
  // sleeper and rail coverage) is affine here, r = A + B b.
  const double mean = texture_.mean();
  double alpha = 1.0, beta = 0.0;  // low texture: x = alpha b + beta
  if (st.low >= 0) {
    alpha = params_.low_texture[static_cast<std::size_t>(st.low)].contrast;
    beta = mean - alpha * mean;
  }
  const double cs = st.sleeper, cr = st.rail;
  // r1 = x + cs ((0.62 + 0.08 (x - mean)) - x); r = r1 + cr ((0.86 + 0.1 (x - mean)) - r1).
  const double k1 = 1.0 - cs + 0.08 * cs, c1 = cs * (0.62 - 0.08 * mean);
  const double kx = k1 * (1.0 - cr) + 0.1 * cr, cx = c1 * (1.0 - cr) + cr * (0.86 - 0.1 * mean);
  const double A = kx * beta + cx, B = kx * alpha;
  const double l = static_cast<float>(st.light);
  if (!st.one_tile) {
    double acc = 0.0;
    for (int k = 0; k < count; ++k) acc += ballast(s[k], d[k], st, cache);
    return l * (count * A + B * acc);
  }
  // The common case: all samples in one tile, so that the texture coordinates of level l0 are an
  // affine function g0 = m p + b of p = (s, d) or (d, s):
  // u = flip ? n - (tx - fi n) : tx - fi n, the same for v; swap; offsets; then level l0.
  const Levels& lv = st.levels;
  const double n = texture_.size();
  const double su = cache.flip_u ? -1.0 : 1.0, sv = cache.flip_v ? -1.0 : 1.0;
  const double cu = cache.flip_u ? n + cache.ti * n : -cache.ti * n;
  const double cv = cache.flip_v ? n + cache.tj * n : -cache.tj * n;
  const double* p0 = cache.swap ? d : s;
  const double* p1 = cache.swap ? s : d;
  const double mx = (cache.swap ? sv : su) * texels_per_m_ * lv.scale0;
  const double my = (cache.swap ? su : sv) * texels_per_m_ * lv.scale0;
  const double bx = ((cache.swap ? cv : cu) + cache.off_u) * lv.scale0 + lv.bias0;
  const double by = ((cache.swap ? cu : cv) + cache.off_v) * lv.scale0 + lv.bias0;
  return l * (count * A + B * sumAffine(lv, p0, p1, count, mx, my, bx, by));
}

}  // namespace trainmouse::sim
