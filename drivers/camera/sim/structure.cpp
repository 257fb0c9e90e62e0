#include "camera/sim/structure.hpp"

#include <Eigen/Geometry>
#include <algorithm>
#include <cmath>
#include <cstdint>

#include "camera/sim/random.hpp"

namespace trainmouse::sim {

const char* structureKindName(StructureKind kind) {
  switch (kind) {
    case StructureKind::PoleFront:
      return "pole_front";
    case StructureKind::PoleSide:
      return "pole_side";
    case StructureKind::NoiseWall:
      return "noise_wall";
    case StructureKind::Slope:
      return "slope";
    case StructureKind::Facade:
      return "facade";
    case StructureKind::GableWall:
      return "gable_wall";
    case StructureKind::Calibration:
      return "calibration";
  }
  return "unknown";
}

bool StructurePatch::inside(double u, double v) const {
  for (std::size_t i = 0; i < 4; ++i) {
    const Eigen::Vector2d& a = outline[i];
    const Eigen::Vector2d& b = outline[(i + 1) % 4];
    if ((b.x() - a.x()) * (v - a.y()) - (b.y() - a.y()) * (u - a.x()) < 0.0) return false;
  }
  return true;
}

Eigen::Vector3d StructurePatch::corner(int i) const {
  const Eigen::Vector2d& c = outline[static_cast<std::size_t>(i)];
  return origin + c.x() * axis_u + c.y() * axis_v;
}

StructurePatch makePatch(StructureKind kind, std::uint64_t key,
                         const std::array<Eigen::Vector3d, 4>& corners) {
  StructurePatch p;
  p.kind = kind;
  p.key = key;
  p.origin = corners[0];
  p.axis_u = (corners[1] - corners[0]).normalized();
  p.normal = (corners[1] - corners[0]).cross(corners[3] - corners[0]).normalized();
  p.axis_v = p.normal.cross(p.axis_u);
  for (std::size_t i = 0; i < 4; ++i) {
    const Eigen::Vector3d r = corners[i] - p.origin;
    p.outline[i] = Eigen::Vector2d(r.dot(p.axis_u), r.dot(p.axis_v));
  }
  return p;
}

Eigen::Vector3d trackPoint(const Alignment& alignment, double s, double d, double z) {
  const Alignment::Point p = alignment.at(s);
  return {p.e - d * std::sin(p.heading), p.n + d * std::cos(p.heading), z};
}

namespace {
constexpr double kSection = 240.0;  // m: one kind of surroundings per section

std::uint64_t u64(double x) {
  return static_cast<std::uint64_t>(static_cast<std::int64_t>(x));
}
std::uint64_t u64(long long x) {
  return static_cast<std::uint64_t>(x);
}

// A key per patch from what it is and where, so that a longer scenario keeps the textures.
std::uint64_t patchKey(std::uint64_t structure_key, StructureKind kind, double side, double s) {
  return hashKey(structure_key, static_cast<std::uint64_t>(kind), side > 0.0 ? 1 : 2,
                 u64(std::llround(s * 1000.0)));
}

double cell(std::uint64_t key, double i, double j, std::uint64_t salt = 0) {
  return uniform01(hashKey(key, u64(i), u64(j), salt));
}

// Value noise of square cells of `size` m: a step at every cell edge (corners for FAST).
double blocks(std::uint64_t key, double u, double v, double size, std::uint64_t salt) {
  return cell(key, fastFloor(u / size), fastFloor(v / size), salt) - 0.5;
}

// Inside a disk of random radius in [r0, r1] at a random place of the cell of `size` m that
// holds (u, v), drawn with probability p; the disk stays inside its cell.
bool cellDisk(std::uint64_t key, double u, double v, double size, double r0, double r1, double p,
              std::uint64_t salt, double& shade) {
  const double i = fastFloor(u / size), j = fastFloor(v / size);
  const std::uint64_t h = hashKey(key, u64(i), u64(j), salt);
  if (uniform01(h) >= p) return false;
  const double r = r0 + (r1 - r0) * uniform01(mix64(h + 1));
  const double room = std::max(0.0, 0.5 * size - r);
  const double cu = (i + 0.5) * size + room * (2.0 * uniform01(mix64(h + 2)) - 1.0);
  const double cv = (j + 0.5) * size + room * (2.0 * uniform01(mix64(h + 3)) - 1.0);
  shade = uniform01(mix64(h + 4));
  return (u - cu) * (u - cu) + (v - cv) * (v - cv) < r * r;
}

double pole(std::uint64_t key, double u, double v) {
  if (v < 0.45) return 0.5 + 0.2 * blocks(key, u, v, 0.05, 1);  // concrete foundation
  // Number plate with dark characters.
  if (v > 1.6 && v < 1.9 && u > 0.04 && u < 0.26) {
    if (u > 0.06 && u < 0.24 && v > 1.64 && v < 1.86 &&
        cell(key, fastFloor(u / 0.03), fastFloor(v / 0.04), 2) < 0.45)
      return 0.08;
    return 0.86;
  }
  const double band = v - fastFloor(v / 1.2) * 1.2;
  if (band < 0.12) {  // bolted joint: a dark plate with bright bolt heads
    const double bu = u - fastFloor(u / 0.1) * 0.1;
    return (bu > 0.04 && bu < 0.07 && band > 0.04 && band < 0.08) ? 0.75 : 0.2;
  }
  return 0.45 + 0.12 * blocks(key, u, v, 0.02, 3) + 0.1 * blocks(key, u, v, 0.25, 4);
}

double noiseWall(std::uint64_t key, double u, double v) {
  const double pu = u - fastFloor(u / 4.0) * 4.0, pv = v - fastFloor(v / 0.5) * 0.5;
  if (pu < 0.03) return 0.15;  // panel joint
  if (pv < 0.02) return 0.22;  // stacked elements
  double r =
      0.45 + 0.2 * (cell(key, fastFloor(u / 4.0), 0.0, 5) - 0.5) + 0.08 * blocks(key, u, v, 0.1, 6);
  double shade = 0.0;
  if (cellDisk(key, u, v, 1.5, 0.15, 0.45, 0.25, 7, shade)) r = 0.1 + 0.6 * shade;  // graffiti
  const double su = fastFloor(u / 0.6), sv = fastFloor(v / 0.6);
  const std::uint64_t h = hashKey(key, u64(su), u64(sv), 8);
  if (uniform01(h) < 0.3) {  // a rectangular stain or patch inside its cell
    const double w = 0.1 + 0.35 * uniform01(mix64(h + 1)), t = 0.1 + 0.35 * uniform01(mix64(h + 2));
    const double lu = su * 0.6 + (0.6 - w) * uniform01(mix64(h + 3));
    const double lv = sv * 0.6 + (0.6 - t) * uniform01(mix64(h + 4));
    if (u > lu && u < lu + w && v > lv && v < lv + t)
      r += uniform01(mix64(h + 5)) < 0.5 ? -0.2 : 0.18;
  }
  return r;
}

double slope(std::uint64_t key, double u, double v) {
  double r = 0.3 + 0.12 * blocks(key, u, v, 0.05, 9) + 0.08 * blocks(key, u, v, 0.4, 10);
  double shade = 0.0;
  if (cellDisk(key, u, v, 1.2, 0.2, 0.5, 0.3, 11, shade)) r = 0.12 + 0.08 * shade;   // shrub
  if (cellDisk(key, u, v, 0.3, 0.04, 0.11, 0.5, 12, shade)) r = 0.55 + 0.3 * shade;  // stone
  return r;
}

double brick(std::uint64_t key, double u, double v) {
  const double row = fastFloor(v / 0.075);
  const double su = u + (static_cast<std::int64_t>(row) % 2 == 0 ? 0.0 : 0.125);
  const double col = fastFloor(su / 0.25);
  if (v - row * 0.075 < 0.01 || su - col * 0.25 < 0.01) return 0.62;  // mortar
  return 0.3 + 0.2 * cell(key, col, row, 13);
}

double building(std::uint64_t key, double u, double v, double window_pitch) {
  const double wu = u - fastFloor(u / window_pitch) * window_pitch;
  const double fv = v - fastFloor(v / 3.0) * 3.0;
  const double x0 = 0.5 * window_pitch - 0.6, x1 = 0.5 * window_pitch + 0.6;
  if (u > 0.8 && u < 1.9 && v < 2.2) return v > 2.12 || u < 0.86 || u > 1.84 ? 0.8 : 0.2;  // door
  if (wu > x0 && wu < x1 && fv > 0.9 && fv < 2.3) {
    if (wu < x0 + 0.06 || wu > x1 - 0.06 || fv < 0.96 || fv > 2.24) return 0.82;  // frame
    if (std::abs(wu - 0.5 * window_pitch) < 0.03 || std::abs(fv - 1.9) < 0.03) return 0.78;
    const double w = cell(key, fastFloor(u / window_pitch), fastFloor(v / 3.0), 14);
    if (w < 0.3) {  // blinds
      const double slat = fv - fastFloor(fv / 0.05) * 0.05;
      return slat < 0.012 ? 0.3 : 0.6;
    }
    return 0.08 + 0.1 * w;  // glass
  }
  return brick(key, u, v);
}
}  // namespace

float structureReflectance(const StructurePatch& p, double u, double v) {
  const double tu = u + p.tex_u0;
  double r = 0.5;
  switch (p.kind) {
    case StructureKind::PoleFront:
    case StructureKind::PoleSide:
      r = pole(p.key, tu, v);
      break;
    case StructureKind::NoiseWall:
      r = noiseWall(p.key, tu, v);
      break;
    case StructureKind::Slope:
      r = slope(p.key, tu, v);
      break;
    case StructureKind::Facade:
      r = building(p.key, tu, v, 3.0);
      break;
    case StructureKind::GableWall:
      r = building(p.key, tu, v, 4.0);
      break;
    case StructureKind::Calibration:
      r = p.ramp.x() + p.ramp.y() * u + p.ramp.z() * v;
      break;
  }
  return static_cast<float>(std::clamp(r, 0.02, 0.95));
}

std::vector<StructurePatch> buildStructure(const StructureLayout& layout,
                                           const Alignment& alignment, double s_min, double s_max,
                                           std::uint64_t seed, double below_m) {
  std::vector<StructurePatch> out;
  if (!layout.enabled) return out;
  const std::uint64_t key = streamKey(seed, Stream::Structure);
  const double offset[2] = {layout.left_offset_m, -layout.right_offset_m};  // signed, per side
  auto add = [&](StructureKind kind, double side, double s, double tex_u0, double lateral,
                 std::uint64_t k, const std::array<Eigen::Vector3d, 4>& c) {
    StructurePatch p = makePatch(kind, k ? k : patchKey(key, kind, side, s), c);
    if (below_m > 0.0 && p.axis_v.z() > 1e-6) {
      for (std::size_t i = 0; i < 4; ++i)
        if (std::abs(c[i].z()) < 1e-9) p.outline[i].y() -= below_m / p.axis_v.z();
    }
    p.tex_u0 = tex_u0;
    p.s_m = s;
    p.lateral_m = lateral;
    out.push_back(p);
  };
  auto tp = [&](double s, double d, double z) { return trackPoint(alignment, s, d, z); };
  // Catenary poles: the face toward the approaching train and the face toward the track.
  constexpr double kPoleWidth = 0.3, kPoleHeight = 7.0;
  const double first =
      layout.first_pole_s +
      std::ceil((s_min - layout.first_pole_s) / layout.pole_spacing_m) * layout.pole_spacing_m;
  // Integer counters (not an accumulated chainage): the same positions for integral spacings,
  // and no drift for others.
  for (std::int64_t pole = 0;; ++pole) {
    const double s = first + static_cast<double>(pole) * layout.pole_spacing_m;
    if (!(s + kPoleWidth < s_max)) break;
    for (const double d : offset) {
      const double out_d = d + std::copysign(kPoleWidth, d);
      add(StructureKind::PoleFront, d, s, 0.0, d, 0,
          {tp(s, d, 0.0), tp(s, out_d, 0.0), tp(s, out_d, kPoleHeight), tp(s, d, kPoleHeight)});
      add(StructureKind::PoleSide, d, s, 0.0, d, 0,
          {tp(s, d, 0.0), tp(s + kPoleWidth, d, 0.0), tp(s + kPoleWidth, d, kPoleHeight),
           tp(s, d, kPoleHeight)});
    }
  }
  // Sections: 0 noise wall right, slope left; 1 buildings; 2 open; 3 slope right, wall left.
  constexpr double kSegment = 10.0;  // chords along the curve
  const double first_section = fastFloor(s_min / kSection) * kSection;
  for (std::int64_t section = 0;; ++section) {
    const double a = first_section + static_cast<double>(section) * kSection;
    if (!(a < s_max)) break;
    const auto pattern = ((static_cast<std::int64_t>(fastFloor(a / kSection)) % 4) + 4) % 4;
    for (const double d : offset) {
      const bool left = d > 0.0;
      const double sign = left ? 1.0 : -1.0;
      const bool wall = (pattern == 0 && !left) || (pattern == 3 && left);
      const bool cut = (pattern == 0 && left) || (pattern == 3 && !left);
      if (wall || cut) {
        const double start = a + 10.0, end = std::min(a + kSection - 10.0, s_max);
        const std::uint64_t wall_key = patchKey(key, StructureKind::NoiseWall, d, start);
        for (std::int64_t segment = 0;; ++segment) {
          const double s = start + static_cast<double>(segment) * kSegment;
          if (!(s + kSegment <= end + 1e-9)) break;
          const double s1 = s + kSegment;
          if (wall) {
            const double w = d + 0.6 * sign;
            add(StructureKind::NoiseWall, d, s, s - start, w, wall_key,
                {tp(s, w, 0.0), tp(s1, w, 0.0), tp(s1, w, 3.0), tp(s, w, 3.0)});
          } else {
            // 1:1.5 from 1 m beyond the offset up to 5 m.
            const double d0 = d + 1.0 * sign, d1 = d0 + 7.5 * sign;
            add(StructureKind::Slope, d, s, s - start, d0, wall_key,
                {tp(s, d0, 0.0), tp(s1, d0, 0.0), tp(s1, d1, 5.0), tp(s, d1, 5.0)});
          }
        }
      }
      if (pattern == 1) {
        double s = a + 15.0;
        while (true) {
          const std::uint64_t h = hashKey(key, 77, u64(std::llround(s * 1000.0)), left ? 1 : 2);
          const double width = 18.0 + 12.0 * uniform01(h);
          const double setback = d + (5.0 + 8.0 * uniform01(mix64(h + 1))) * sign;
          const double height = 8.0 + 6.0 * uniform01(mix64(h + 2));
          const double s1 = s + width;
          if (s1 > std::min(a + kSection - 5.0, s_max)) break;
          add(StructureKind::Facade, d, s, 0.0, setback, 0,
              {tp(s, setback, 0.0), tp(s1, setback, 0.0), tp(s1, setback, height),
               tp(s, setback, height)});
          const double back = setback + 10.0 * sign;
          add(StructureKind::GableWall, d, s, 0.0, setback, 0,
              {tp(s, setback, 0.0), tp(s, back, 0.0), tp(s, back, height), tp(s, setback, height)});
          s = s1 + 8.0 + 12.0 * uniform01(mix64(h + 3));
        }
      }
    }
  }
  return out;
}

}  // namespace trainmouse::sim
