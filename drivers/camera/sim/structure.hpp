#pragma once
// Static structure beside the line: catenary poles, noise walls, cutting slopes and buildings.
// Each is a textured planar patch (a convex quadrilateral in its own plane) at a known place of
// the alignment, so that a view of it is exactly its plane's homography: the renderer meets each
// ray with the patch's plane and keeps the nearest hit inside the outline.
#include <Eigen/Core>
#include <array>
#include <cstdint>
#include <string>
#include <vector>

#include "camera/sim/scenario.hpp"

namespace trainmouse::sim {

enum class StructureKind : std::uint8_t {
  PoleFront,    // the face of a catenary pole toward the approaching train
  PoleSide,     // its face toward the track
  NoiseWall,    // concrete panels
  Slope,        // cutting slope: grass, stones
  Facade,       // brick and windows, parallel to the track
  GableWall,    // a building's end wall toward the approaching train
  Calibration,  // reflectance affine in (u, v), for geometry tests
};
const char* structureKindName(StructureKind kind);

struct StructurePatch {
  StructureKind kind = StructureKind::Calibration;
  std::uint64_t key = 0;  // seed of its texture
  // The plane: world point origin + u axis_u + v axis_v (orthonormal), normal = axis_u x axis_v.
  Eigen::Vector3d origin = Eigen::Vector3d::Zero();
  Eigen::Vector3d axis_u = Eigen::Vector3d::UnitX();
  Eigen::Vector3d axis_v = Eigen::Vector3d::UnitZ();
  Eigen::Vector3d normal = -Eigen::Vector3d::UnitY();
  std::array<Eigen::Vector2d, 4> outline{};  // convex, counter-clockwise in (u, v)
  double tex_u0 = 0.0;                       // texture coordinate at u = 0 (walls continue)
  double s_m = 0.0, lateral_m = 0.0;         // where corner 0 stands on the alignment
  Eigen::Vector3d ramp{0.5, 0.0, 0.0};       // Calibration: ramp.x + ramp.y u + ramp.z v

  bool inside(double u, double v) const;
  Eigen::Vector3d corner(int i) const;  // world point of outline[i]
};

// A patch through four world points (coplanar up to rounding: the fourth is projected onto
// the plane of the first three), corner 0 -> 1 along u. Corners in counter-clockwise order as
// seen from the side the normal points to.
StructurePatch makePatch(StructureKind kind, std::uint64_t key,
                         const std::array<Eigen::Vector3d, 4>& corners);

// World point at chainage s, lateral offset d (+ left), height z.
Eigen::Vector3d trackPoint(const Alignment& alignment, double s, double d, double z);

// The layout's patches over the alignment's chainage range [s_min, s_max]. Positions depend on
// the layout only; textures on the seed. Patches stand on the rail plane; `below_m` > 0 extends
// their feet that far below it in their own planes (down into a bed below the rail plane, which
// hides what is under its surface), without changing their texture above it.
std::vector<StructurePatch> buildStructure(const StructureLayout& layout,
                                           const Alignment& alignment, double s_min, double s_max,
                                           std::uint64_t seed, double below_m = 0.0);

// Reflectance of a patch at its coordinates (u, v), metres: point-sampled, the renderer's
// supersampling is the anti-aliasing (as for the trains' livery).
float structureReflectance(const StructurePatch& patch, double u, double v);

}  // namespace trainmouse::sim
