#pragma once
// Mip-mapped texture lookups of the simulator's track bed, vectorised with SSE2 (the x86-64
// baseline): internal to drivers/camera/sim (track_bed.cpp, track_bed_3d.cpp).
#include <emmintrin.h>
#include <xmmintrin.h>

#include <algorithm>
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <utility>

#include "camera/sim/random.hpp"
#include "camera/sim/track_bed.hpp"

namespace trainmouse::sim::detail {

// Fraction of [x - w/2, x + w/2] covered by [a, b].
inline double coverage(double x, double w, double a, double b) {
  if (w <= 1e-12) return (x >= a && x < b) ? 1.0 : 0.0;
  const double lo = std::max(x - 0.5 * w, a), hi = std::min(x + 0.5 * w, b);
  return std::max(0.0, hi - lo) / w;
}

// Bars of width `bar` centred at k * period: t + bar/2 = k * period + r, r in [0, period).
inline double barPhase(double t, double period, double bar, double& k) {
  k = fastFloor((t + 0.5 * bar) / period);
  return t + 0.5 * bar - k * period;
}

// Fraction of [x - w/2, x + w/2] covered by bars of width `bar` centred at k * period.
inline double periodicCoverage(double x, double w, double period, double bar) {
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

// coverage() for every x in [xmin, xmax] when it is the same for all of them (0 or 1), else -1.
inline double coverageConst(double xmin, double xmax, double w, double a, double b) {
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

// periodicCoverage() for every x in [xmin, xmax] when it is the same for all (0 or 1), else -1:
// the whole span lies in one bar or in one gap.
inline double periodicCoverageConst(double xmin, double xmax, double w, double period, double bar) {
  const double lo = w <= 1e-12 ? xmin : xmin - 0.5 * w;
  const double hi = w <= 1e-12 ? xmax : xmax + 0.5 * w;
  double k0 = 0.0, k1 = 0.0;
  const double r0 = barPhase(lo, period, bar, k0), r1 = barPhase(hi, period, bar, k1);
  if (k0 != k1) return -1.0;
  if (r0 >= bar && r1 >= bar) return 0.0;
  if (r0 < bar && r1 < bar) return 1.0;
  return -1.0;
}

// The look of a rail head's running surface (reflectance = value + grain (b - mean), b the
// ballast texture there): the running band, the head off it, and its rounded corners.
struct WearLook {
  double band, band_grain, band_half;  // band_half: half its width, m
  double off, off_grain;
  double corner, corner_grain;
};
// The band's centre lies this far toward the gauge side of the head's centre.
constexpr double kBandOffset = 0.006;
inline WearLook wearLook(RailWear w) {
  switch (w) {
    case RailWear::new_rail:  // bright all over: the flush renderer's rail
      return {0.86, 0.1, 0.036, 0.86, 0.1, 0.86, 0.1};
    case RailWear::worn:  // polished by the wheels, oxidised beside
      return {0.90, 0.06, 0.017, 0.50, 0.12, 0.42, 0.12};
    case RailWear::rusty:
      return {0.50, 0.10, 0.006, 0.32, 0.15, 0.30, 0.15};
  }
  return {0.86, 0.1, 0.036, 0.86, 0.1, 0.86, 0.1};
}

inline Levels selectLevels(const MipTexture& tex, double level) {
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

// Four trilinear lookups at level-l0 coordinates (x01, x23) and (y01, y23): level l0, and the
// blend toward level l0 + 1 when there are two. ix, iy: work space for the taps.
[[gnu::always_inline]] inline __m128 trilinear4(const Levels& p, __m128d x01, __m128d x23,
                                                __m128d y01, __m128d y23, int* ix, int* iy) {
  const __m128d half = _mm_set1_pd(0.5), quarter = _mm_set1_pd(0.25);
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
  return v;
}

// Sum of the trilinear lookups of `count` samples whose level-l0 coordinates are g0 = (mx p0[k]
// + bx, my p1[k] + by).
inline double sumAffine(const Levels& p, const double* p0, const double* p1, int count, double mx,
                        double my, double bx, double by) {
  const __m128d vmx = _mm_set1_pd(mx), vmy = _mm_set1_pd(my);
  const __m128d vbx = _mm_set1_pd(bx), vby = _mm_set1_pd(by);
  __m128d acc = _mm_setzero_pd();
  int k = 0;
  alignas(16) int ix[4], iy[4];
  for (; k + 3 < count; k += 4) {
    const __m128d x01 = _mm_add_pd(_mm_mul_pd(_mm_loadu_pd(p0 + k), vmx), vbx);
    const __m128d x23 = _mm_add_pd(_mm_mul_pd(_mm_loadu_pd(p0 + k + 2), vmx), vbx);
    const __m128d y01 = _mm_add_pd(_mm_mul_pd(_mm_loadu_pd(p1 + k), vmy), vby);
    const __m128d y23 = _mm_add_pd(_mm_mul_pd(_mm_loadu_pd(p1 + k + 2), vmy), vby);
    const __m128 v = trilinear4(p, x01, x23, y01, y23, ix, iy);
    acc = _mm_add_pd(acc, _mm_add_pd(_mm_cvtps_pd(v), _mm_cvtps_pd(_mm_movehl_ps(v, v))));
  }
  double sum = _mm_cvtsd_f64(_mm_add_sd(acc, _mm_unpackhi_pd(acc, acc)));
  for (; k < count; ++k) sum += sampleLevels(p, _mm_setr_pd(p0[k] * mx + bx, p1[k] * my + by));
  return sum;
}

// The trilinear lookups of `count` samples whose level-l0 coordinates are g0 = (mx p0[k] + bx,
// my p1[k] + by), into out[k] (sumAffine() without the sum).
inline void valuesAffine(const Levels& p, const double* p0, const double* p1, int count, double mx,
                         double my, double bx, double by, float* out) {
  const __m128d vmx = _mm_set1_pd(mx), vmy = _mm_set1_pd(my);
  const __m128d vbx = _mm_set1_pd(bx), vby = _mm_set1_pd(by);
  const __m128d lo = _mm_setzero_pd(), hi = _mm_set1_pd(1073741824.0);
  int k = 0;
  alignas(16) int ix[4], iy[4];
  for (; k + 3 < count; k += 4) {
    const __m128d x01 =
        _mm_min_pd(_mm_max_pd(_mm_add_pd(_mm_mul_pd(_mm_loadu_pd(p0 + k), vmx), vbx), lo), hi);
    const __m128d x23 =
        _mm_min_pd(_mm_max_pd(_mm_add_pd(_mm_mul_pd(_mm_loadu_pd(p0 + k + 2), vmx), vbx), lo), hi);
    const __m128d y01 =
        _mm_min_pd(_mm_max_pd(_mm_add_pd(_mm_mul_pd(_mm_loadu_pd(p1 + k), vmy), vby), lo), hi);
    const __m128d y23 =
        _mm_min_pd(_mm_max_pd(_mm_add_pd(_mm_mul_pd(_mm_loadu_pd(p1 + k + 2), vmy), vby), lo), hi);
    const __m128 v = trilinear4(p, x01, x23, y01, y23, ix, iy);
    _mm_storeu_ps(out + k, v);
  }
  for (; k < count; ++k) {
    const __m128d g = _mm_setr_pd(p0[k] * mx + bx, p1[k] * my + by);
    out[k] = sampleLevels(p, _mm_min_pd(_mm_max_pd(g, lo), hi));
  }
}

}  // namespace trainmouse::sim::detail

namespace trainmouse::sim {

[[gnu::always_inline]] inline void TrackBed::texel(double s, double d, ShadeCache& cache, double& u,
                                                   double& v) const {
  const double n = texture_.size(), inv_n = 1.0 / n;
  const double tx = s * texels_per_m_, ty = d * texels_per_m_;
  double fi = 0.0, fj = 0.0;
  if (std::abs(tx) < 0x1p60 && std::abs(ty) < 0x1p60) {  // else garbage, but no overflow
    fi = fastFloor(tx * inv_n);
    fj = fastFloor(ty * inv_n);
  }
  if (!(fi == cache.ti && fj == cache.tj)) tile(fi, fj, cache);
  u = tx - fi * n;
  v = ty - fj * n;
  if (cache.flip_u) u = n - u;
  if (cache.flip_v) v = n - v;
  if (cache.swap) std::swap(u, v);
  u += cache.off_u;
  v += cache.off_v;
}

}  // namespace trainmouse::sim
