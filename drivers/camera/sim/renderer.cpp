#include "camera/sim/renderer.hpp"

#include <emmintrin.h>

#include <algorithm>
#include <array>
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
  // Structure patches in view at some instant, with bounds of their image in normalised
  // coordinates (the (x, y) of the rays, so exact for any lens distortion); per row, the ones
  // whose bounds meet the row's.
  struct Visible {
    int index;
    double x0, x1, y0, y1;
  };
  std::vector<Visible> visible;
  std::vector<std::vector<int>> row_visible;  // indices into visible
  // Samples on a train and on structure, per row (each row has one writer).
  mutable std::vector<std::int64_t> row_train, row_structure;
};

namespace {
struct Ray {
  double dx, dy, dz, t, ge, gn;
  bool ground;
};

// Bounds of the image (normalised coordinates) of a convex polygon given in camera coordinates,
// clipped to z >= z_near; false when none of it is in front of the camera.
bool imageBounds(const std::array<Eigen::Vector3d, 4>& polygon, double& x0, double& x1, double& y0,
                 double& y1) {
  constexpr double z_near = 1e-6;
  x0 = y0 = std::numeric_limits<double>::infinity();
  x1 = y1 = -std::numeric_limits<double>::infinity();
  bool any = false;
  auto add = [&](const Eigen::Vector3d& p) {
    const double x = p.x() / p.z(), y = p.y() / p.z();
    x0 = std::min(x0, x);
    x1 = std::max(x1, x);
    y0 = std::min(y0, y);
    y1 = std::max(y1, y);
    any = true;
  };
  for (std::size_t i = 0; i < 4; ++i) {
    const Eigen::Vector3d& a = polygon[i];
    const Eigen::Vector3d& b = polygon[(i + 1) % 4];
    if (a.z() >= z_near) add(a);
    if ((a.z() >= z_near) != (b.z() >= z_near))
      add(a + (b - a) * ((z_near - a.z()) / (b.z() - a.z())));
  }
  return any;
}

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
  std::vector<double> dxs(un), dys(un), dzs(un), depths(un);  // ray directions; bed depths
  std::vector<int> gidx(un);
  std::vector<float> shaded(un);
  // A passing train or structure behind the rail plane but maybe in front of the bed, per
  // ground sample: its distance along the ray, radiance and kind (1 train, 2 structure).
  std::vector<double> behind_t(un);
  std::vector<float> behind_v(un);
  std::vector<int> behind_kind(un);
  TrackBed::ShadeCache cache;
  TrackBed::Pixel bed_pixel;
  TrackBed::Batch batch;
  std::vector<BedRay> rays(un);
  const bool all_flush = bed.allFlush();
  const double max_depth = bed.maxDepth();
  // World points (e, n) of the rail plane -> track coordinates (s, d), for the samples of one
  // pixel: the first by toTrack() from the vehicle's chainage, the others from the first on the
  // circle of the track's curvature there (to second order: within a pixel's few centimetres,
  // and a curve's radius of hundreds of metres, it is exact to far below a micrometre).
  const auto toTrack = [&](const double* e, const double* nw, int count, double* s, double* d) {
    if (count <= 0) return;
    alignment.toTrack(e[0], nw[0],
                      scene.s_guess + (e[0] - Cm.x()) * cos_h + (nw[0] - Cm.y()) * sin_h, s[0],
                      d[0]);
    if (count == 1) return;
    double c = 1.0, sn = 0.0;
    const Alignment::Point p = alignment.at(s[0], c, sn);
    for (int k = 1; k < count; ++k) {
      const double de = e[k] - p.e, dn = nw[k] - p.n;
      const double along = c * de + sn * dn, lateral = -sn * de + c * dn;
      const double q = 1.0 / (1.0 - p.curvature * lateral);
      s[k] = s[0] + along * q;
      d[k] = lateral - 0.5 * p.curvature * along * along * q;
    }
  };
  std::vector<int> cand(scene.structure ? scene.structure->size() : 0);
  // True when the samples all see flush track (the planar path: shadeSum(), shade()).
  const auto flushSamples = [&](const double* s, int count) {
    if (all_flush || count <= 0) return true;
    double lo = s[0], hi = s[0];
    for (int k = 1; k < count; ++k) {
      lo = std::min(lo, s[k]);
      hi = std::max(hi, s[k]);
    }
    return bed.flushBetween(lo, hi);
  };
  // The 3-D bed for `count` samples at track points (s, d) of their rays' rail-plane crossings,
  // with directions (dx, dy, dz) in the world: radiance into shaded[], depth into depths[].
  const auto bedSamples = [&](const double* s, const double* d, int count, const Footprint& fp) {
    if (count <= 0) return;
    double c = 1.0, sn = 0.0, kappa = 0.0;
    if (!straight) kappa = alignment.at(s[0], c, sn).curvature;
    for (int k = 0; k < count; ++k) {
      const auto q = static_cast<std::size_t>(k);
      const double inv = -1.0 / dzs[q];
      const double a = (c * dxs[q] + sn * dys[q]) * inv, b = (-sn * dxs[q] + c * dys[q]) * inv;
      if (k == 0) bed.beginPixel(fp, Cm.z(), std::sqrt(a * a + b * b), bed_pixel);
      BedRay& r = rays[q];
      r.s0 = s[k];
      r.d0 = d[k];
      r.ds = a / (1.0 - kappa * d[k]);
      r.dd = b;
      r.dd2 = 0.5 * kappa * a * a;
    }
    bed.samples(rays.data(), count, bed_pixel, cache, batch, shaded.data(), depths.data());
  };
  for (int v = first_row; v < cam_.height; v += row_step) {
    float* out = radiance.ptr<float>(v);
    std::int64_t train_samples = 0, structure_samples = 0;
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
          _mm_storeu_pd(dxs.data() + q, dx);
          _mm_storeu_pd(dys.data() + q, dy);
          _mm_storeu_pd(dzs.data() + q, dz);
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
          dxs[static_cast<std::size_t>(q)] = r.dx;
          dys[static_cast<std::size_t>(q)] = r.dy;
          dzs[static_cast<std::size_t>(q)] = r.dz;
          ground += r.ground ? 1 : 0;
        }
      }
      // Structure patches whose image may hold a sample of this pixel: the samples lie in the
      // convex hull of the pixel's corners.
      int candidates = 0;
      if (!frame.row_visible.empty()) {
        const double px0 = std::min(std::min(c00.x(), c10.x()), std::min(c01.x(), c11.x()));
        const double px1 = std::max(std::max(c00.x(), c10.x()), std::max(c01.x(), c11.x()));
        const double py0 = std::min(std::min(c00.y(), c10.y()), std::min(c01.y(), c11.y()));
        const double py1 = std::max(std::max(c00.y(), c10.y()), std::max(c01.y(), c11.y()));
        for (const int i : frame.row_visible[static_cast<std::size_t>(v)]) {
          const Frame::Visible& b = frame.visible[static_cast<std::size_t>(i)];
          if (b.x1 < px0 || b.x0 > px1 || b.y1 < py0 || b.y0 > py1) continue;
          cand[static_cast<std::size_t>(candidates++)] = b.index;
        }
      }
      if (ground == nn && !frame.planes && candidates == 0) {
        // The common case: every sample sees the track bed.
        const double *ss = ges.data(), *dd = gns.data();
        if (!straight) {
          toTrack(ges.data(), gns.data(), nn, gs.data(), gd.data());
          ss = gs.data();
          dd = gd.data();
        }
        if (flushSamples(ss, nn)) {
          out[u] = static_cast<float>(bed.shadeSum(ss, dd, nn, fp, cache) * inv_nn);
        } else {
          bedSamples(ss, dd, nn, fp);
          double acc = 0.0;
          for (std::size_t q = 0; q < un; ++q) acc += shaded[q];
          out[u] = static_cast<float>(acc * inv_nn);
        }
        continue;
      }
      // Some samples see the sky, a train or structure: sample by sample. A ray that goes
      // below the rail plane may still meet structure there (it reaches down to the bed) before
      // the bed: such hits are kept aside until the bed's depth is known.
      int count = 0;
      for (int q = 0; q < nn; ++q) {
        const int k = (q + offset) % nn;
        double lx = 0.0, ly = 0.0, ex = 0.0, ey = 0.0;
        edges(q / n, lx, ly, ex, ey);
        const double a = frac[static_cast<std::size_t>(q % n)];
        const Ray ray = rayHit(frame, q + offset, lx + a * ex, ly + a * ey);
        const double dz = ray.dz;
        const CameraPose& pose = scene.poses[static_cast<std::size_t>(k)];
        const double t_plane = dz < 0.0 ? ray.t : std::numeric_limits<double>::infinity();
        double t_hit = t_plane;
        if (dz < 0.0 && max_depth > 0.0) t_hit = (pose.C_w.z() + max_depth) / -dz;
        double value = scene.sky;
        bool plane_hit = false, train_hit = false;
        const Eigen::Vector3d d(ray.dx, ray.dy, dz);
        if (frame.planes) {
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
            train_hit = true;
          }
        }
        bool structure_hit = false;
        for (int c = 0; c < candidates; ++c) {
          const StructurePatch& p =
              (*scene.structure)[static_cast<std::size_t>(cand[static_cast<std::size_t>(c)])];
          const double denom = p.normal.dot(d);
          if (denom == 0.0) continue;
          const double t = p.normal.dot(p.origin - pose.C_w) / denom;
          if (!(t > 0.0 && t < t_hit)) continue;
          const Eigen::Vector3d rel = pose.C_w + t * d - p.origin;
          const double pu = rel.dot(p.axis_u), pv = rel.dot(p.axis_v);
          if (!p.inside(pu, pv)) continue;
          t_hit = t;
          value = structureReflectance(p, pu, pv);
          plane_hit = true;
          structure_hit = true;
          train_hit = false;
        }
        if (std::isfinite(t_plane) && !(plane_hit && t_hit <= t_plane)) {
          const auto c = static_cast<std::size_t>(count);
          ges[c] = ray.ge;
          gns[c] = ray.gn;
          dxs[c] = ray.dx;
          dys[c] = ray.dy;
          dzs[c] = dz;
          gidx[c] = q;
          behind_kind[c] = structure_hit ? 2 : train_hit ? 1 : 0;
          behind_t[c] = t_hit;
          behind_v[c] = static_cast<float>(value);
          ++count;
          continue;
        }
        if (structure_hit) {
          ++structure_samples;
        } else if (train_hit) {
          ++train_samples;
        }
        values[static_cast<std::size_t>(q)] = value;
      }
      const double *ss = ges.data(), *dd = gns.data();
      if (!straight) {
        toTrack(ges.data(), gns.data(), count, gs.data(), gd.data());
        ss = gs.data();
        dd = gd.data();
      }
      if (flushSamples(ss, count)) {
        // The bed is the rail plane: what lies behind it is hidden.
        if (count == nn) {  // a train in the scene, but not in this pixel
          out[u] = static_cast<float>(bed.shadeSum(ss, dd, nn, fp, cache) * inv_nn);
          continue;
        }
        bed.shade(ss, dd, count, fp, shaded.data(), cache);
        for (int c = 0; c < count; ++c)
          values[static_cast<std::size_t>(gidx[static_cast<std::size_t>(c)])] =
              shaded[static_cast<std::size_t>(c)];
      } else {
        bedSamples(ss, dd, count, fp);
        for (int c = 0; c < count; ++c) {
          const auto i = static_cast<std::size_t>(c);
          const auto q = static_cast<std::size_t>(gidx[i]);
          const CameraPose& pose = scene.poses[(q + static_cast<std::size_t>(offset)) % un];
          if (behind_kind[i] != 0 && behind_t[i] < (pose.C_w.z() + depths[i]) / -dzs[i]) {
            values[q] = behind_v[i];
            ++(behind_kind[i] == 2 ? structure_samples : train_samples);
          } else {
            values[q] = shaded[i];
          }
        }
      }
      double acc = 0.0;
      for (std::size_t q = 0; q < un; ++q) acc += values[q];
      out[u] = static_cast<float>(acc * inv_nn);
    }
    frame.row_train[static_cast<std::size_t>(v)] = train_samples;
    frame.row_structure[static_cast<std::size_t>(v)] = structure_samples;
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
                           cv::Mat& radiance, RenderStats* stats) const {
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
  frame.row_train.assign(static_cast<std::size_t>(cam_.height), 0);
  frame.row_structure.assign(static_cast<std::size_t>(cam_.height), 0);
  if (scene.structure && !scene.structure->empty()) cullStructure(scene, frame);
  forInterleavedRows(cam_.height, threads_, [&](int first, int step) {
    renderRowsAny(frame, scene, bed, alignment, radiance, first, step);
  });
  if (stats) {
    *stats = RenderStats{};
    stats->samples = static_cast<std::int64_t>(nn) * cam_.width * cam_.height;
    for (int v = 0; v < cam_.height; ++v) {
      stats->train_samples += frame.row_train[static_cast<std::size_t>(v)];
      stats->structure_samples += frame.row_structure[static_cast<std::size_t>(v)];
    }
  }
}

void TrackRenderer::cullStructure(const FrameScene& scene, Frame& frame) const {
  const std::vector<StructurePatch>& patches = *scene.structure;
  for (std::size_t i = 0; i < patches.size(); ++i) {
    Frame::Visible b{static_cast<int>(i), std::numeric_limits<double>::infinity(),
                     -std::numeric_limits<double>::infinity(),
                     std::numeric_limits<double>::infinity(),
                     -std::numeric_limits<double>::infinity()};
    bool seen = false;
    for (const CameraPose& pose : scene.poses) {
      std::array<Eigen::Vector3d, 4> cam;
      for (int c = 0; c < 4; ++c)
        cam[static_cast<std::size_t>(c)] =
            pose.R_wc.transpose() * (patches[i].corner(c) - pose.C_w);
      double x0 = 0.0, x1 = 0.0, y0 = 0.0, y1 = 0.0;
      if (!imageBounds(cam, x0, x1, y0, y1)) continue;
      seen = true;
      b.x0 = std::min(b.x0, x0);
      b.x1 = std::max(b.x1, x1);
      b.y0 = std::min(b.y0, y0);
      b.y1 = std::max(b.y1, y1);
    }
    if (!seen) continue;
    // A margin for rounding: the bounds must hold every ray that can hit the patch.
    const double m =
        1e-9 * (1.0 + std::max({std::abs(b.x0), std::abs(b.x1), std::abs(b.y0), std::abs(b.y1)}));
    b.x0 -= m;
    b.x1 += m;
    b.y0 -= m;
    b.y1 += m;
    frame.visible.push_back(b);
  }
  if (frame.visible.empty()) return;
  frame.row_visible.resize(static_cast<std::size_t>(cam_.height));
  const auto w = static_cast<std::size_t>(cam_.width) + 1;
  for (int v = 0; v < cam_.height; ++v) {
    double y0 = std::numeric_limits<double>::infinity();
    double y1 = -std::numeric_limits<double>::infinity();
    for (std::size_t r = static_cast<std::size_t>(v); r <= static_cast<std::size_t>(v) + 1; ++r)
      for (std::size_t u = 0; u < w; ++u) {
        y0 = std::min(y0, corners_[r * w + u].y());
        y1 = std::max(y1, corners_[r * w + u].y());
      }
    for (std::size_t i = 0; i < frame.visible.size(); ++i)
      if (!(frame.visible[i].y1 < y0 || frame.visible[i].y0 > y1))
        frame.row_visible[static_cast<std::size_t>(v)].push_back(static_cast<int>(i));
  }
}

}  // namespace trainmouse::sim
