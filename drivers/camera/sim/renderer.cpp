#include "camera/sim/renderer.hpp"

#include <algorithm>
#include <cmath>
#include <limits>
#include <thread>

#include "camera/sim/random.hpp"

namespace trainmouse::sim {

TrackRenderer::TrackRenderer(const CameraModel& cam, int supersampling, int threads)
    : cam_(cam), n_(supersampling), threads_(threads) {
  if (threads_ <= 0) threads_ = static_cast<int>(std::max(1U, std::thread::hardware_concurrency()));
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

void TrackRenderer::renderRows(const FrameScene& scene, const TrackBed& bed,
                               const Alignment& alignment, cv::Mat& radiance, int first_row,
                               int row_step) const {
  const int n = n_, nn = n_ * n_;
  const int w = cam_.width + 1;
  const double inv_n = 1.0 / n;
  const double inv_nn = 1.0 / nn;
  const double cos_h = std::cos(scene.heading), sin_h = std::sin(scene.heading);
  const Eigen::Matrix3d& Rm = scene.mid.R_wc;
  const Eigen::Vector3d& Cm = scene.mid.C_w;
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
      // instants over the pixel without a fixed pattern.
      const int offset = static_cast<int>(
          mix64((static_cast<std::uint64_t>(v) << 32) | static_cast<std::uint64_t>(u)) % nn);
      double acc = 0.0;
      for (int j = 0; j < n; ++j) {
        const double b = (j + 0.5) * inv_n;
        const Eigen::Vector2d left = c00 + b * (c01 - c00);
        const Eigen::Vector2d right = c10 + b * (c11 - c10);
        for (int i = 0; i < n; ++i) {
          const double a = (i + 0.5) * inv_n;
          const Eigen::Vector2d xn = left + a * (right - left);
          const int k = (j * n + i + offset) % nn;
          const CameraPose& pose = scene.poses[static_cast<std::size_t>(k)];
          const Eigen::Vector3d d = pose.R_wc * Eigen::Vector3d(xn.x(), xn.y(), 1.0);
          double t_hit =
              d.z() < 0.0 ? -pose.C_w.z() / d.z() : std::numeric_limits<double>::infinity();
          double value = scene.sky;
          bool plane_hit = false;
          for (const VerticalPlane& p : scene.planes[static_cast<std::size_t>(k)]) {
            // Plane through p.origin with horizontal normal perpendicular to p.dir.
            const double nx = -p.dir.y(), ny = p.dir.x();
            const double denom = nx * d.x() + ny * d.y();
            if (std::abs(denom) < 1e-12) continue;
            const double t =
                (nx * (p.origin.x() - pose.C_w.x()) + ny * (p.origin.y() - pose.C_w.y())) / denom;
            if (!(t > 0.0 && t < t_hit)) continue;
            const Eigen::Vector3d q = pose.C_w + t * d;
            const double along = (q - p.origin).dot(p.dir);
            if (along < p.u_min || along > p.u_max || q.z() < p.z_min || q.z() > p.z_max) continue;
            t_hit = t;
            value = trainLivery(p.livery_key, along - p.u_min, q.z());
            plane_hit = true;
          }
          if (!plane_hit && std::isfinite(t_hit)) {
            const double ge = pose.C_w.x() + t_hit * d.x();
            const double gn = pose.C_w.y() + t_hit * d.y();
            double s = 0.0, dd = 0.0;
            alignment.toTrack(ge, gn, scene.s_guess + (ge - Cm.x()) * cos_h + (gn - Cm.y()) * sin_h,
                              s, dd);
            value = bed.reflectance(s, dd, fp) * bed.light(s);
          }
          acc += value;
        }
      }
      out[u] = static_cast<float>(acc * inv_nn);
    }
  }
}

void TrackRenderer::render(const FrameScene& scene, const TrackBed& bed, const Alignment& alignment,
                           cv::Mat& radiance) const {
  radiance.create(cam_.height, cam_.width, CV_32FC1);
  const int t = std::min(threads_, cam_.height);
  if (t <= 1) {
    renderRows(scene, bed, alignment, radiance, 0, 1);
    return;
  }
  // Interleaved rows balance the work (far rows are cheaper than near ones); every pixel is
  // computed alone, so the image does not depend on the thread count.
  std::vector<std::jthread> workers;
  workers.reserve(static_cast<std::size_t>(t));
  for (int i = 0; i < t; ++i)
    workers.emplace_back([&, i] { renderRows(scene, bed, alignment, radiance, i, t); });
}

}  // namespace trainmouse::sim
