#include "camera/sim/tag_camera.hpp"

#include <fmt/format.h>

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <limits>

#include "camera/sim/random.hpp"
#include "camera/sim/row_workers.hpp"
#include "camera/sim/sensor.hpp"
#include "camera/sim/simulator.hpp"
#include "tags/tag_map.hpp"

namespace trainmouse::sim {

namespace {
constexpr std::int64_t kStartNs = 1'000'000'000;  // capture clock at frame 0 (as TrackSimulation)
constexpr float kWhite = 0.85f;                   // printed tag, matt
constexpr float kBlack = 0.05f;
constexpr float kPlateBack = 0.35f;
constexpr float kPole = 0.12f;
constexpr double kPoleBehind = 0.05;  // pole plane behind the tag plate, m
constexpr double kNear = 0.05;        // nearer than this to the camera plane: not drawn
constexpr double kViewAhead = 600.0;  // tags are placed this far beyond the train's reach

// Sky above the horizon, ground below it: smooth in the ray's elevation, so one ray per pixel
// is exact enough away from the tags.
inline float background(double dx, double dy, double dz) {
  const double e = dz / std::sqrt(dx * dx + dy * dy + dz * dz);
  if (e >= 0.0) return static_cast<float>(0.60 + 0.22 * (1.0 - std::exp(-e / 0.1)));
  return static_cast<float>(0.26 - 0.06 * (1.0 - std::exp(e / 0.05)));
}
}  // namespace

// A rectangle [x_min, x_max] x [y_min, y_max] in the plane z = 0 of its own frame.
struct TagCameraSimulation::Item {
  Eigen::Matrix3d R_wp = Eigen::Matrix3d::Identity();  // plane frame -> world
  Eigen::Vector3d origin = Eigen::Vector3d::Zero();
  double x_min = 0.0, x_max = 0.0, y_min = 0.0, y_max = 0.0;
  int pattern = -1;     // index into patterns_; -1: a pole
  double cell = 0.0;    // pattern cell edge, m
  double offset = 0.0;  // total_width / 2, cells
};

TagCameraSimulation::~TagCameraSimulation() = default;

TagCameraSimulation::TagCameraSimulation(const Config& config, Scenario scenario,
                                         const TagCameraOptions& options)
    : config_(config),
      options_(options),
      camera_(config.tags.model),
      motion_(std::move(scenario), config.simulator, options.seed, options.suspension) {
  const double rate = config_.tags.rate_hz;
  const Scenario& sc = motion_.scenario();
  first_frame_ = static_cast<std::int64_t>(std::ceil(sc.start_s * rate - 1e-9));
  frame_slots_ = static_cast<std::int64_t>(std::floor(sc.duration_s * rate)) + 1;
  const int w = camera_.width + 1, h = camera_.height + 1;
  corners_.resize(static_cast<std::size_t>(w) * static_cast<std::size_t>(h));
  // OpenCV convention: pixel (u, v) is centred on integer coordinates.
  for (int v = 0; v < h; ++v)
    for (int u = 0; u < w; ++u)
      corners_[static_cast<std::size_t>(v) * static_cast<std::size_t>(w) +
               static_cast<std::size_t>(u)] = pixelToNormalised(camera_, {u - 0.5, v - 0.5});
}

Expected<std::unique_ptr<TagCameraSimulation>> TagCameraSimulation::create(
    const Config& config, Scenario scenario, const TagCameraOptions& options) {
  if (options.supersampling < 4 || options.supersampling > 32)
    return fail("tag camera: supersampling must be 4 .. 32 samples per axis");
  if (!(config.tags.rate_hz > 0.0)) return fail("cameras.tags.rate_hz: must be > 0");
  if (auto ok = validateTagPlacement(options.placement, "tag placement"); !ok)
    return std::unexpected(ok.error());
  std::unique_ptr<TagCameraSimulation> sim(
      new TagCameraSimulation(config, std::move(scenario), options));
  sim->bed_ = options.bed;
  if (!sim->bed_) {
    TrackBedOptions bo;
    bo.seed = options.seed;
    auto bed = makeTrackBed(config, sim->motion_.scenario(), sim->motion_.alignment(), bo);
    if (!bed) return std::unexpected(bed.error());
    sim->bed_ = std::move(*bed);
  }
  // Poles up to the farthest chainage the train reaches, plus the camera's view beyond it.
  const Scenario& sc = sim->motion_.scenario();
  double s_max = 0.0;
  // Every 0.25 s: the sample times are exact in binary, as an integer count times the step.
  const auto samples = static_cast<std::int64_t>(std::floor((sc.duration_s + 1.0) / 0.25));
  for (std::int64_t i = 0; i <= samples; ++i)
    s_max = std::max(s_max, std::abs(motionAt(sc, 0.25 * static_cast<double>(i)).s_m));
  auto map = placeTags(options.placement, sim->motion_.alignment(), s_max + kViewAhead);
  if (!map) return std::unexpected(map.error());
  sim->map_ = std::move(*map);
  const TagPlacement& pl = options.placement;
  for (const TagMapEntry& t : sim->map_) {
    auto pat = tagPattern(t.family, t.id);
    if (!pat) return std::unexpected(pat.error());
    const Eigen::Matrix3d R = tags::tagToWorld(t);
    const Eigen::Vector3d centre(t.e_m, t.n_m, t.u_m);
    Item plate;
    plate.R_wp = R;
    plate.origin = centre;
    plate.cell = t.size_m / pat->width_at_border;
    plate.offset = 0.5 * pat->total_width;
    const double half = plate.offset * plate.cell + pl.plate_margin_m;
    plate.x_min = plate.y_min = -half;
    plate.x_max = plate.y_max = half;
    plate.pattern = static_cast<int>(sim->patterns_.size());
    sim->patterns_.push_back(std::move(*pat));
    sim->items_.push_back(plate);
    if (pl.poles) {
      Item pole;
      pole.R_wp = R;
      pole.origin = centre + R * Eigen::Vector3d(0.0, 0.0, kPoleBehind);
      pole.x_min = -0.5 * pl.pole_width_m;
      pole.x_max = 0.5 * pl.pole_width_m;
      // Tag y points down: the pole stands from the bed (y = u_m + its depth below the rail
      // plane) to its top.
      pole.y_min = t.u_m - pl.pole_height_m;
      pole.y_max = t.u_m + sim->bed_->bedDepthAt(t.s_m);
      sim->items_.push_back(pole);
    }
  }
  return sim;
}

std::int64_t TagCameraSimulation::captureTimeNs(std::int64_t frame) const {
  return kStartNs + static_cast<std::int64_t>(
                        std::llround(static_cast<double>(frame) * 1e9 / config_.tags.rate_hz));
}

double TagCameraSimulation::captureTimeS(std::int64_t frame) const {
  return static_cast<double>(captureTimeNs(frame) - kStartNs) * 1e-9;
}

std::vector<std::size_t> TagCameraSimulation::tagsInView(std::int64_t frame) const {
  const CameraPose pose = cameraPose(captureTimeS(frame));
  std::vector<std::size_t> in_view;
  for (std::size_t i = 0; i < map_.size(); ++i) {
    const TagMapEntry& t = map_[i];
    const Eigen::Matrix3d R = tags::tagToWorld(t);
    const Eigen::Vector3d c(t.e_m, t.n_m, t.u_m);
    const TagPattern& pat = patterns_[i];
    const double half =
        0.5 * pat.total_width * t.size_m / pat.width_at_border + options_.placement.plate_margin_m;
    bool inside = true;
    for (int k = 0; k < 4 && inside; ++k) {
      const Eigen::Vector3d corner =
          c + R * Eigen::Vector3d((k == 1 || k == 2) ? half : -half, k < 2 ? half : -half, 0.0);
      const Eigen::Vector3d pc = pose.R_wc.transpose() * (corner - pose.C_w);
      if (pc.z() < 1.0) {
        inside = false;
        break;
      }
      const Eigen::Vector2d px = projectToPixel(camera_, pc);
      inside = px.x() >= -0.5 && px.y() >= -0.5 && px.x() <= camera_.width - 0.5 &&
               px.y() <= camera_.height - 0.5;
    }
    if (inside) in_view.push_back(i);
  }
  return in_view;
}

void TagCameraSimulation::renderRadiance(std::int64_t frame, cv::Mat& radiance) const {
  radiance.create(camera_.height, camera_.width, CV_32FC1);
  const int n = options_.supersampling, nn = n * n;
  const auto unn = static_cast<std::size_t>(nn);
  const double t_mid = captureTimeS(frame);
  const double exposure = config_.tags.exposure_us * 1e-6;
  std::vector<CameraPose> poses(unn);
  for (int k = 0; k < nn; ++k)
    poses[static_cast<std::size_t>(k)] = cameraPose(t_mid + ((k + 0.5) / nn - 0.5) * exposure);
  const CameraPose mid = cameraPose(t_mid);

  // Items in view, each with its bounding box in undistorted normalised coordinates over the
  // whole exposure (the projection of a convex polygon is the hull of its projected vertices
  // once it is clipped to the near plane), and its camera -> plane transform per instant
  // (12 numbers: M row-major, then the camera centre in the plane frame).
  struct Active {
    const Item* item;
    double x0, x1, y0, y1;
    std::vector<double> xf;  // 12 per instant
  };
  std::vector<Active> active;
  for (const Item& it : items_) {
    constexpr double kInf = std::numeric_limits<double>::infinity();
    // The tag's image box over the exposure, empty until a corner is added.
    double x0 = kInf, y0 = kInf;
    // cppcheck-suppress duplicateAssignExpression ; both maxima start at -inf on purpose
    double x1 = -kInf, y1 = -kInf;
    bool any = false;
    for (const CameraPose& pose : poses) {
      std::array<Eigen::Vector3d, 4> v;
      for (int k = 0; k < 4; ++k) {
        const Eigen::Vector3d p =
            it.origin + it.R_wp * Eigen::Vector3d((k == 1 || k == 2) ? it.x_max : it.x_min,
                                                  k < 2 ? it.y_max : it.y_min, 0.0);
        v[static_cast<std::size_t>(k)] = pose.R_wc.transpose() * (p - pose.C_w);
      }
      // Clip the quadrilateral to z >= kNear (Sutherland-Hodgman, one plane).
      for (int k = 0; k < 4; ++k) {
        const Eigen::Vector3d& a = v[static_cast<std::size_t>(k)];
        const Eigen::Vector3d& b = v[static_cast<std::size_t>((k + 1) % 4)];
        const auto add = [&](const Eigen::Vector3d& p) {
          const double x = p.x() / p.z(), y = p.y() / p.z();
          x0 = std::min(x0, x);
          x1 = std::max(x1, x);
          y0 = std::min(y0, y);
          y1 = std::max(y1, y);
          any = true;
        };
        if (a.z() >= kNear) add(a);
        if ((a.z() >= kNear) != (b.z() >= kNear)) {
          const double f = (kNear - a.z()) / (b.z() - a.z());
          add(a + f * (b - a));
        }
      }
    }
    if (!any) continue;
    Active act{&it, x0, x1, y0, y1, {}};
    act.xf.resize(12 * unn);
    for (std::size_t k = 0; k < unn; ++k) {
      const Eigen::Matrix3d M = it.R_wp.transpose() * poses[k].R_wc;
      const Eigen::Vector3d c = it.R_wp.transpose() * (poses[k].C_w - it.origin);
      for (int i = 0; i < 9; ++i) act.xf[12 * k + static_cast<std::size_t>(i)] = M(i / 3, i % 3);
      for (int i = 0; i < 3; ++i) act.xf[12 * k + 9 + static_cast<std::size_t>(i)] = c(i);
    }
    active.push_back(std::move(act));
  }

  const int w = camera_.width + 1;
  const double margin_x = 0.5 / camera_.fx(), margin_y = 0.5 / camera_.fy();
  const double inv_n = 1.0 / n, inv_nn = 1.0 / nn;
  const bool pow2 = (unn & (unn - 1)) == 0;
  const Eigen::Matrix3d& Rm = mid.R_wc;
  const Eigen::Vector3d& Cm = mid.C_w;
  const VehicleState vs = motion_.stateAt(t_mid);
  const double cos_h = std::cos(vs.track.heading), sin_h = std::sin(vs.track.heading);
  const Alignment& alignment = motion_.alignment();
  const TrackBed& bed = *bed_;
  // One ray per pixel, from the mid-exposure pose through the pixel's centre: the track bed
  // below the horizon (with the whole pixel's footprint), the sky above it.
  const auto scenery = [&](const Eigen::Vector2d& c00, const Eigen::Vector2d& c10,
                           const Eigen::Vector2d& c01, const Eigen::Vector2d& c11,
                           TrackBed::ShadeCache& cache) {
    const Eigen::Vector2d mc = 0.25 * (c00 + c10 + c01 + c11);
    const Eigen::Vector3d d = Rm * Eigen::Vector3d(mc.x(), mc.y(), 1.0);
    const double lambda = -Cm.z() / d.z();
    if (!(d.z() < 0.0) || !(lambda < 1e7)) return background(d.x(), d.y(), d.z());
    const double ge = Cm.x() + lambda * d.x(), gn = Cm.y() + lambda * d.y();
    // The footprint on the rail plane, in the track's axes (as the track camera's renderer).
    const Eigen::Vector2d du = 0.5 * ((c10 - c00) + (c11 - c01));
    const Eigen::Vector2d dv = 0.5 * ((c01 - c00) + (c11 - c10));
    const Eigen::Vector3d ddu = Rm * Eigen::Vector3d(du.x(), du.y(), 0.0);
    const Eigen::Vector3d ddv = Rm * Eigen::Vector3d(dv.x(), dv.y(), 0.0);
    const Eigen::Vector3d gu = lambda * (ddu - d * (ddu.z() / d.z()));
    const Eigen::Vector3d gv = lambda * (ddv - d * (ddv.z() / d.z()));
    double s = ge, lat = gn, c = 1.0, sn = 0.0, kappa = 0.0;
    if (!alignment.straight()) {
      alignment.toTrack(ge, gn, vs.along.s_m + (ge - Cm.x()) * cos_h + (gn - Cm.y()) * sin_h, s,
                        lat);
      kappa = alignment.at(s, c, sn).curvature;
    }
    const double us = c * gu.x() + sn * gu.y(), ud = -sn * gu.x() + c * gu.y();
    const double vs2 = c * gv.x() + sn * gv.y(), vd = -sn * gv.x() + c * gv.y();
    const Footprint fp = bed.footprint(std::abs(us) + std::abs(vs2), std::abs(ud) + std::abs(vd));
    if (bed.flushBetween(s, s)) {
      float out = 0.0f;
      bed.shade(&s, &lat, 1, fp, &out, cache);
      return out;
    }
    const double inv = -1.0 / d.z();
    const double a = (c * d.x() + sn * d.y()) * inv, b = (-sn * d.x() + c * d.y()) * inv;
    BedRay ray;
    ray.s0 = s;
    ray.d0 = lat;
    ray.ds = a / (1.0 - kappa * lat);
    ray.dd = b;
    ray.dd2 = 0.5 * kappa * a * a;
    TrackBed::Pixel px;
    bed.beginPixel(fp, Cm.z(), std::sqrt(a * a + b * b), px);
    double depth = 0.0;
    return bed.sample(ray, px, cache, depth);
  };
  forInterleavedRows(
      camera_.height, renderThreads(config_.simulator.threads), [&](int first, int step) {
        TrackBed::ShadeCache cache;
        std::vector<const Active*> row_items, px_items;
        for (int v = first; v < camera_.height; v += step) {
          float* out = radiance.ptr<float>(v);
          // The row's extent in normalised y, to keep only the items it may meet.
          double ry0 = std::numeric_limits<double>::infinity(), ry1 = -ry0;
          for (int u = 0; u < w; ++u) {
            for (int dv = 0; dv < 2; ++dv) {
              const double y = corners_[static_cast<std::size_t>(v + dv) * w + u].y();
              ry0 = std::min(ry0, y);
              ry1 = std::max(ry1, y);
            }
          }
          row_items.clear();
          for (const Active& a : active)
            if (a.y1 + margin_y >= ry0 && a.y0 - margin_y <= ry1) row_items.push_back(&a);
          for (int u = 0; u < camera_.width; ++u) {
            const Eigen::Vector2d& c00 = corners_[static_cast<std::size_t>(v) * w + u];
            const Eigen::Vector2d& c10 = corners_[static_cast<std::size_t>(v) * w + u + 1];
            const Eigen::Vector2d& c01 = corners_[static_cast<std::size_t>(v + 1) * w + u];
            const Eigen::Vector2d& c11 = corners_[static_cast<std::size_t>(v + 1) * w + u + 1];
            px_items.clear();
            if (!row_items.empty()) {
              const double px0 = std::min({c00.x(), c10.x(), c01.x(), c11.x()}) - margin_x;
              const double px1 = std::max({c00.x(), c10.x(), c01.x(), c11.x()}) + margin_x;
              const double py0 = std::min({c00.y(), c10.y(), c01.y(), c11.y()}) - margin_y;
              const double py1 = std::max({c00.y(), c10.y(), c01.y(), c11.y()}) + margin_y;
              for (const Active* a : row_items)
                if (a->x1 >= px0 && a->x0 <= px1 && a->y1 >= py0 && a->y0 <= py1)
                  px_items.push_back(a);
            }
            if (px_items.empty()) {
              out[u] = scenery(c00, c10, c01, c11, cache);
              continue;
            }
            // The samples that meet no tag or pole see the pixel's scenery (sky above the
            // horizon, ground below it, as one ray sees it), found when first needed.
            float pixel_scenery = -1.0f;
            // Sample q of the pixel is at instant (q + offset) % nn, a per-pixel rotation of the
            // raster order (as the track camera's renderer does).
            const std::uint64_t hash =
                mix64((static_cast<std::uint64_t>(v) << 32) | static_cast<std::uint64_t>(u));
            const auto offset = static_cast<std::size_t>(pow2 ? (hash & (unn - 1)) : (hash % unn));
            double acc = 0.0;
            for (int j = 0; j < n; ++j) {
              const double b = (j + 0.5) * inv_n;
              const double lx = c00.x() + b * (c01.x() - c00.x());
              const double ly = c00.y() + b * (c01.y() - c00.y());
              const double ex = (c10.x() + b * (c11.x() - c10.x())) - lx;
              const double ey = (c10.y() + b * (c11.y() - c10.y())) - ly;
              for (int i = 0; i < n; ++i) {
                const double a = (i + 0.5) * inv_n;
                const double x = lx + a * ex, y = ly + a * ey;
                const std::size_t k = (static_cast<std::size_t>(j * n + i) + offset) % unn;
                double depth = std::numeric_limits<double>::infinity();
                float value = -1.0f;
                for (const Active* act : px_items) {
                  const double* f = act->xf.data() + 12 * k;
                  // Ray (x, y, 1) in the plane frame, from the camera centre f[9..11].
                  const double dz = f[6] * x + f[7] * y + f[8];
                  const double lambda = -f[11] / dz;  // the camera-frame depth of the hit
                  if (!(lambda > kNear && lambda < depth)) continue;
                  const double px = f[9] + lambda * (f[0] * x + f[1] * y + f[2]);
                  const double py = f[10] + lambda * (f[3] * x + f[4] * y + f[5]);
                  const Item& it = *act->item;
                  if (px < it.x_min || px > it.x_max || py < it.y_min || py > it.y_max) continue;
                  depth = lambda;
                  if (it.pattern < 0) {
                    value = kPole;
                  } else if (f[11] > 0.0) {
                    value = kPlateBack;  // seen from behind
                  } else {
                    const TagPattern& pat = patterns_[static_cast<std::size_t>(it.pattern)];
                    const double cx = px / it.cell + it.offset, cy = py / it.cell + it.offset;
                    const int col = static_cast<int>(fastFloor(cx)),
                              row = static_cast<int>(fastFloor(cy));
                    const bool in =
                        col >= 0 && row >= 0 && col < pat.total_width && row < pat.total_width;
                    value = (!in || pat.isWhite(row, col)) ? kWhite : kBlack;
                  }
                }
                if (value < 0.0f) {
                  const CameraPose& pose = poses[k];
                  const Eigen::Vector3d d = pose.R_wc * Eigen::Vector3d(x, y, 1.0);
                  if (d.z() >= 0.0) {
                    value = background(d.x(), d.y(), d.z());
                  } else {
                    if (pixel_scenery < 0.0f) pixel_scenery = scenery(c00, c10, c01, c11, cache);
                    value = pixel_scenery;
                  }
                }
                acc += value;
              }
            }
            out[u] = static_cast<float>(acc * inv_nn);
          }
        }
      });
}

void TagCameraSimulation::render(std::int64_t frame, cv::Mat& image) const {
  cv::Mat radiance;
  renderRadiance(frame, radiance);
  applySensor(
      config_.simulator, camera_, options_.noise,
      hashKey(streamKey(options_.seed, Stream::TagSensorNoise), static_cast<std::uint64_t>(frame)),
      radiance, image);
}

}  // namespace trainmouse::sim
