#include "camera/sim/renderer.hpp"

#include <emmintrin.h>

#include <algorithm>
#include <cmath>
#include <limits>
#include <thread>

#include "camera/sim/random.hpp"
#include "camera/sim/row_workers.hpp"

namespace trainmouse::sim {

TrackRenderer::TrackRenderer(const CameraModel& cam, int supersampling, int threads)
    : cam_(cam), n_(supersampling), threads_(threads) {
  threads_ = renderThreads(threads_);
  const int w = cam.width + 1, h = cam.height + 1;
  corners_.resize(static_cast<std::size_t>(w) * h);
  // OpenCV convention: pixel (u, v) is centred on integer coordinates, so its corners are at
  // half-integers.
  for (int v = 0; v < h; ++v)
    for (int u = 0; u < w; ++u)
      corners_[static_cast<std::size_t>(v) * w + u] = pixelToNormalised(cam, {u - 0.5, v - 0.5});
}

float trainLivery(std::uint64_t key, double u, double z) {
  // Coaches of 26.4 m with 0.8 m gaps, a window band, doors near the ends, a dark skirt.
  constexpr double coach = 26.4, gap = 0.8;
  const double cu = u - fastFloor(u / coach) * coach;
  const auto coach_index =
      static_cast<std::uint64_t>(static_cast<std::int64_t>(fastFloor(u / coach)));
  if (cu < gap) return 0.06f;
  double r = 0.72;
  if (z < 1.05)
    r = 0.22;
  else if (z > 3.7)
    r = 0.5;
  const bool door = (cu > 2.0 && cu < 3.3) || (cu > coach - 3.3 && cu < coach - 2.0);
  if (door && z > 0.6 && z < 3.2)
    r = 0.45;
  else if (z > 1.9 && z < 2.85 && cu > 4.0 && cu < coach - 4.0) {
    const double w = cu - 4.0 - fastFloor((cu - 4.0) / 1.9) * 1.9;
    if (w > 0.35) r = 0.12;  // glass
  }
  // Dirt and lettering at 5 cm: value noise so that the plane has texture to track.
  const auto iu = static_cast<std::uint64_t>(static_cast<std::int64_t>(fastFloor(cu / 0.05)));
  const auto iz = static_cast<std::uint64_t>(static_cast<std::int64_t>(fastFloor(z / 0.05)));
  r += 0.08 * (uniform01(hashKey(key, coach_index, iu, iz)) - 0.5);
  return static_cast<float>(r);
}

// The exposure instants' poses as structure of arrays, each twice over (index k and k + nn
// hold instant k), so that the instants of one pixel, rotated by its offset, are contiguous.
struct TrackRenderer::Frame {
  // Component c (R_wc row-major, then C_w) of instant k at pose[c * stride + k].
  std::vector<double> pose;
  std::size_t stride = 0;  // 2 nn
  bool planes = false;     // any vertical plane at any instant
};

namespace {
struct Ray {
  double dx, dy, dz, t, ge, gn;
  bool ground;
};

// Ray of normalised point (x, y) at instant k (0 <= k < 2 nn) and its rail-plane hit.
inline Ray rayHit(const TrackRenderer::Frame& f, int k, double x, double y) {
  const double* p = f.pose.data() + k;
  const std::size_t st = f.stride;
  Ray r{};
  r.dx = p[0] * x + p[st] * y + p[2 * st];
  r.dy = p[3 * st] * x + p[4 * st] * y + p[5 * st];
  r.dz = p[6 * st] * x + p[7 * st] * y + p[8 * st];
  r.t = -p[11 * st] / r.dz;
  r.ge = p[9 * st] + r.t * r.dx;
  r.gn = p[10 * st] + r.t * r.dy;
  r.ground = r.dz < 0.0 && std::abs(r.t) <= std::numeric_limits<double>::max();
  return r;
}
}  // namespace

template <int N>
void TrackRenderer::renderRows(const Frame& frame, const FrameScene& scene, const TrackBed& bed,
                               const Alignment& alignment, cv::Mat& radiance, int first_row,
                               int row_step) const {
  const int n = N > 0 ? N : n_, nn = n * n;
  const int w = cam_.width + 1;
  const double inv_n = 1.0 / n;
  const double inv_nn = 1.0 / nn;
  const double cos_h = std::cos(scene.heading), sin_h = std::sin(scene.heading);
  const Eigen::Matrix3d& Rm = scene.mid.R_wc;
  const Eigen::Vector3d& Cm = scene.mid.C_w;
  const bool straight = alignment.straight();
  // A constant stride when n is, so that one register addresses all components.
  const std::size_t ps = N > 0 ? 2 * static_cast<std::size_t>(N * N) : frame.stride;
  const double* poses = frame.pose.data();
  const auto un = static_cast<std::size_t>(nn);
  const bool pow2 = (un & (un - 1)) == 0;
  // Sample (i, j) of a pixel sits at fractions ((i + 0.5) / n, (j + 0.5) / n) of it.
  std::vector<double> frac(static_cast<std::size_t>(n) + 1);
  for (int i = 0; i < n; ++i) frac[static_cast<std::size_t>(i)] = (i + 0.5) * inv_n;
  // Per sample of one pixel, in raster order within the pixel.
  std::vector<double> ges(un), gns(un), gs(un), gd(un), values(un);
  std::vector<int> gidx(un);
  std::vector<float> shaded(un);
  TrackBed::ShadeCache cache;
  // World points (e, n) of the rail plane -> track coordinates (s, d), for the samples of one
  // pixel: the first from the vehicle's chainage, the others from one Newton step off the first,
  // which saves toTrack() most of its iterations (it converges to the same point either way).
  const auto toTrack = [&](const double* e, const double* nw, int count, double* s, double* d) {
    if (count <= 0) return;
    alignment.toTrack(e[0], nw[0],
                      scene.s_guess + (e[0] - Cm.x()) * cos_h + (nw[0] - Cm.y()) * sin_h, s[0],
                      d[0]);
    if (count == 1) return;
    const Alignment::Point p = alignment.at(s[0]);
    const double c = std::cos(p.heading), sn = std::sin(p.heading);
    for (int k = 1; k < count; ++k) {
      const double de = e[k] - p.e, dn = nw[k] - p.n;
      const double along = c * de + sn * dn, lateral = -sn * de + c * dn;
      alignment.toTrack(e[k], nw[k], s[0] + along / (1.0 - p.curvature * lateral), s[k], d[k]);
    }
  };
  for (int v = first_row; v < cam_.height; v += row_step) {
    float* out = radiance.ptr<float>(v);
    for (int u = 0; u < cam_.width; ++u) {
      const Eigen::Vector2d& c00 = corners_[static_cast<std::size_t>(v) * w + u];
      const Eigen::Vector2d& c10 = corners_[static_cast<std::size_t>(v) * w + u + 1];
      const Eigen::Vector2d& c01 = corners_[static_cast<std::size_t>(v + 1) * w + u];
      const Eigen::Vector2d& c11 = corners_[static_cast<std::size_t>(v + 1) * w + u + 1];
      // Footprint of one sample on the rail plane, from the mid-exposure pose at the pixel
      // centre: dG = lambda (dd - d dd_z / d_z), in the track's axes.
      Footprint fp{0.0, 0.0, 0.0};
      {
        const Eigen::Vector2d mc = 0.25 * (c00 + c10 + c01 + c11);
        const Eigen::Vector3d d = Rm * Eigen::Vector3d(mc.x(), mc.y(), 1.0);
        if (d.z() < 0.0) {
          const double lambda = -Cm.z() / d.z();
          const Eigen::Vector2d du = 0.5 * ((c10 - c00) + (c11 - c01));
          const Eigen::Vector2d dv = 0.5 * ((c01 - c00) + (c11 - c10));
          const Eigen::Vector3d ddu = Rm * Eigen::Vector3d(du.x(), du.y(), 0.0);
          const Eigen::Vector3d ddv = Rm * Eigen::Vector3d(dv.x(), dv.y(), 0.0);
          const Eigen::Vector3d gu = lambda * (ddu - d * (ddu.z() / d.z()));
          const Eigen::Vector3d gv = lambda * (ddv - d * (ddv.z() / d.z()));
          const double us = cos_h * gu.x() + sin_h * gu.y(), ud = -sin_h * gu.x() + cos_h * gu.y();
          const double vs = cos_h * gv.x() + sin_h * gv.y(), vd = -sin_h * gv.x() + cos_h * gv.y();
          fp = bed.footprint((std::abs(us) + std::abs(vs)) * inv_n,
                             (std::abs(ud) + std::abs(vd)) * inv_n);
        }
      }
      // Each sample has its own instant; rotating the raster order per pixel spreads the
      // instants over the pixel without a fixed pattern: sample q is at instant (q + offset) % nn.
      const std::uint64_t hash =
          mix64((static_cast<std::uint64_t>(v) << 32) | static_cast<std::uint64_t>(u));
      const int offset = static_cast<int>(pow2 ? (hash & (un - 1)) : (hash % un));
      // The sample's normalised point: left + a (right - left) between the pixel's left and right
      // edges at height b.
      const auto edges = [&](int j, double& lx, double& ly, double& ex, double& ey) {
        const double b = frac[static_cast<std::size_t>(j)];
        lx = c00.x() + b * (c01.x() - c00.x());
        ly = c00.y() + b * (c01.y() - c00.y());
        ex = (c10.x() + b * (c11.x() - c10.x())) - lx;
        ey = (c10.y() + b * (c11.y() - c10.y())) - ly;
      };
      // Rays and their rail-plane hits, all samples at once (two per SSE2 step; the same
      // arithmetic as rayHit(), so the same bits).
      int ground = 0;
      const __m128d zero = _mm_setzero_pd(), sign = _mm_set1_pd(-0.0);
      const __m128d big = _mm_set1_pd(std::numeric_limits<double>::max());
      for (int j = 0; j < n; ++j) {
        double lx = 0.0, ly = 0.0, ex = 0.0, ey = 0.0;
        edges(j, lx, ly, ex, ey);
        const __m128d vlx = _mm_set1_pd(lx), vly = _mm_set1_pd(ly);
        const __m128d vex = _mm_set1_pd(ex), vey = _mm_set1_pd(ey);
        int i = 0;
        for (; i + 1 < n; i += 2) {
          const int q = j * n + i;
          const double* p = poses + q + offset;
          const __m128d a = _mm_loadu_pd(frac.data() + i);
          const __m128d x = _mm_add_pd(vlx, _mm_mul_pd(a, vex));
          const __m128d y = _mm_add_pd(vly, _mm_mul_pd(a, vey));
          const __m128d dx = _mm_add_pd(
              _mm_add_pd(_mm_mul_pd(_mm_loadu_pd(p), x), _mm_mul_pd(_mm_loadu_pd(p + ps), y)),
              _mm_loadu_pd(p + 2 * ps));
          const __m128d dy = _mm_add_pd(_mm_add_pd(_mm_mul_pd(_mm_loadu_pd(p + 3 * ps), x),
                                                   _mm_mul_pd(_mm_loadu_pd(p + 4 * ps), y)),
                                        _mm_loadu_pd(p + 5 * ps));
          const __m128d dz = _mm_add_pd(_mm_add_pd(_mm_mul_pd(_mm_loadu_pd(p + 6 * ps), x),
                                                   _mm_mul_pd(_mm_loadu_pd(p + 7 * ps), y)),
                                        _mm_loadu_pd(p + 8 * ps));
          const __m128d t = _mm_div_pd(_mm_xor_pd(_mm_loadu_pd(p + 11 * ps), sign), dz);
          _mm_storeu_pd(ges.data() + q, _mm_add_pd(_mm_loadu_pd(p + 9 * ps), _mm_mul_pd(t, dx)));
          _mm_storeu_pd(gns.data() + q, _mm_add_pd(_mm_loadu_pd(p + 10 * ps), _mm_mul_pd(t, dy)));
          const __m128d hit =
              _mm_and_pd(_mm_cmplt_pd(dz, zero), _mm_cmple_pd(_mm_andnot_pd(sign, t), big));
          const int m = _mm_movemask_pd(hit);
          ground += (m & 1) + (m >> 1);
        }
        for (; i < n; ++i) {
          const int q = j * n + i;
          const double a = frac[static_cast<std::size_t>(i)];
          const Ray r = rayHit(frame, q + offset, lx + a * ex, ly + a * ey);
          ges[static_cast<std::size_t>(q)] = r.ge;
          gns[static_cast<std::size_t>(q)] = r.gn;
          ground += r.ground ? 1 : 0;
        }
      }
      if (ground == nn && !frame.planes) {
        // The common case: every sample sees the rail plane.
        const double *ss = ges.data(), *dd = gns.data();
        if (!straight) {
          toTrack(ges.data(), gns.data(), nn, gs.data(), gd.data());
          ss = gs.data();
          dd = gd.data();
        }
        out[u] = static_cast<float>(bed.shadeSum(ss, dd, nn, fp, cache) * inv_nn);
        continue;
      }
      // Some samples see the sky or a train: sample by sample.
      int count = 0;
      for (int q = 0; q < nn; ++q) {
        const int k = (q + offset) % nn;
        double lx = 0.0, ly = 0.0, ex = 0.0, ey = 0.0;
        edges(q / n, lx, ly, ex, ey);
        const double a = frac[static_cast<std::size_t>(q % n)];
        const Ray ray = rayHit(frame, q + offset, lx + a * ex, ly + a * ey);
        const double dz = ray.dz;
        double t_hit = dz < 0.0 ? ray.t : std::numeric_limits<double>::infinity();
        double value = scene.sky;
        bool plane_hit = false;
        if (frame.planes) {
          const CameraPose& pose = scene.poses[static_cast<std::size_t>(k)];
          const Eigen::Vector3d d(ray.dx, ray.dy, dz);
          for (const VerticalPlane& p : scene.planes[static_cast<std::size_t>(k)]) {
            // Plane through p.origin with horizontal normal perpendicular to p.dir.
            const double nx = -p.dir.y(), ny = p.dir.x();
            const double denom = nx * d.x() + ny * d.y();
            if (std::abs(denom) < 1e-12) continue;
            const double t =
                (nx * (p.origin.x() - pose.C_w.x()) + ny * (p.origin.y() - pose.C_w.y())) / denom;
            if (!(t > 0.0 && t < t_hit)) continue;
            const Eigen::Vector3d qp = pose.C_w + t * d;
            const double along = (qp - p.origin).dot(p.dir);
            if (along < p.u_min || along > p.u_max || qp.z() < p.z_min || qp.z() > p.z_max)
              continue;
            t_hit = t;
            value = trainLivery(p.livery_key, along - p.u_min, qp.z());
            plane_hit = true;
          }
        }
        if (!plane_hit && std::isfinite(t_hit)) {
          const auto c = static_cast<std::size_t>(count);
          ges[c] = ray.ge;
          gns[c] = ray.gn;
          gidx[c] = q;
          ++count;
        }
        values[static_cast<std::size_t>(q)] = value;
      }
      const double *ss = ges.data(), *dd = gns.data();
      if (!straight) {
        toTrack(ges.data(), gns.data(), count, gs.data(), gd.data());
        ss = gs.data();
        dd = gd.data();
      }
      if (count == nn) {  // a train in the scene, but not in this pixel
        out[u] = static_cast<float>(bed.shadeSum(ss, dd, nn, fp, cache) * inv_nn);
        continue;
      }
      bed.shade(ss, dd, count, fp, shaded.data(), cache);
      for (int c = 0; c < count; ++c)
        values[static_cast<std::size_t>(gidx[static_cast<std::size_t>(c)])] =
            shaded[static_cast<std::size_t>(c)];
      double acc = 0.0;
      for (std::size_t q = 0; q < un; ++q) acc += values[q];
      out[u] = static_cast<float>(acc * inv_nn);
    }
  }
}

void TrackRenderer::renderRowsAny(const Frame& frame, const FrameScene& scene, const TrackBed& bed,
                                  const Alignment& alignment, cv::Mat& radiance, int first_row,
                                  int row_step) const {
  // The usual 4 x 4 samples with the loops over them unrolled.
  if (n_ == 4)
    renderRows<4>(frame, scene, bed, alignment, radiance, first_row, row_step);
  else
    renderRows<0>(frame, scene, bed, alignment, radiance, first_row, row_step);
}

void TrackRenderer::render(const FrameScene& scene, const TrackBed& bed, const Alignment& alignment,
                           cv::Mat& radiance) const {
  radiance.create(cam_.height, cam_.width, CV_32FC1);
  const int nn = n_ * n_;
  Frame frame;
  frame.stride = 2 * static_cast<std::size_t>(nn);
  frame.pose.resize(12 * frame.stride);
  for (std::size_t m = 0; m < frame.stride; ++m) {
    const CameraPose& pose = scene.poses[m % static_cast<std::size_t>(nn)];
    for (int i = 0; i < 9; ++i)
      frame.pose[static_cast<std::size_t>(i) * frame.stride + m] = pose.R_wc(i / 3, i % 3);
    for (int i = 0; i < 3; ++i)
      frame.pose[static_cast<std::size_t>(9 + i) * frame.stride + m] = pose.C_w(i);
  }
  for (const auto& p : scene.planes) frame.planes = frame.planes || !p.empty();
  forInterleavedRows(cam_.height, threads_, [&](int first, int step) {
    renderRowsAny(frame, scene, bed, alignment, radiance, first, step);
  });
}

}  // namespace trainmouse::sim
