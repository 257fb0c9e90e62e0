#pragma once
// Built-in simulator scenarios: the motion of the train (speed profile along a track alignment
// with curves), body motion, dropped frames and the scene's disturbances.
#include <cstdint>
#include <optional>
#include <string>
#include <vector>

#include "core/error.hpp"

namespace trainmouse::sim {

struct SpeedPhase {
  double duration_s = 0.0;
  double accel_mps2 = 0.0;  // constant within the phase; a train braking to rest stays at rest
};

// A curve: entry clothoid, constant-radius arc, exit clothoid. radius_m > 0 bends to the left.
struct Curve {
  double start_s = 0.0;
  double clothoid_m = 0.0;
  double arc_m = 0.0;
  double radius_m = 0.0;
};

// A train on the neighbouring track, seen as the vertical plane of its side (straight track).
struct PassingTrain {
  double appear_time_s = 0.0;  // the plane exists from this time on
  double front_s = 0.0;        // chainage of its front at appear_time_s
  double speed_mps = 0.0;      // along +s; negative: oncoming
  double length_m = 200.0;
  double side_offset_m = 2.6;  // lateral position of its side plane (+ left)
  double bottom_m = 0.15;      // above the rail plane
  double top_m = 4.2;
};

// Illumination of the rail plane over a chainage range (tunnel: the train's own illuminators;
// shadow: a bridge or a building). Edges are soft over `edge_m`.
struct LightZone {
  double start_s = 0.0;
  double end_s = 0.0;
  double light = 1.0;  // relative to daylight
  double edge_m = 1.0;
};

// Ballast contrast reduced over a chainage range (slab track, fine sand, snow).
struct LowTexture {
  double start_s = 0.0;
  double end_s = 0.0;
  double contrast = 0.2;
};

// Static structure beside the line (drivers/camera/sim/structure.hpp): catenary poles on both
// sides, noise walls, cutting slopes and buildings in sections of 240 m. Offsets are the nearest
// face from the centre line; at 3 m or more the track bed the correlator sees stays free.
struct StructureLayout {
  bool enabled = false;
  double left_offset_m = 3.5;   // + left
  double right_offset_m = 3.5;  // to the right, positive
  double pole_spacing_m = 55.0;
  double first_pole_s = 20.0;
};

struct Scenario {
  std::string name;
  std::string description;
  double duration_s = 60.0;  // scenario time of the end of the sequence
  double start_s = 0.0;      // scenario time of its first frame (a cut from the middle)
  double initial_speed_mps = 0.0;
  std::vector<SpeedPhase> phases;  // then constant speed
  std::vector<Curve> curves;
  std::vector<PassingTrain> passing_trains;
  std::vector<LightZone> light_zones;
  std::vector<LowTexture> low_texture;
  StructureLayout structure;
  double drop_probability = 0.002;   // per frame, never the first
  double timestamp_jitter_ns = 0.0;  // rms of capture-time jitter
};

std::vector<std::string> scenarioNames();
Expected<Scenario> builtinScenario(const std::string& name);

struct ScenarioOverrides {
  std::optional<double> duration_s;    // length of the cut, from start_s
  std::optional<double> start_s;       // begin the cut this far into the scenario
  std::optional<std::int64_t> frames;  // at the camera rate: sets the duration
  std::optional<double> speed_kmh;     // constant speed instead of the profile
  std::optional<double> drop_probability;
  std::optional<bool> structure;  // switch the static structure on or off
};
// Checks and applies overrides (start in [0, duration), duration > 0, frames >= 1, speed in
// [-200, 200] km/h).
Expected<void> applyOverrides(Scenario& scenario, const ScenarioOverrides& o, double rate_hz);

// Along-track motion from the speed profile, exact (piecewise constant acceleration).
struct AlongTrack {
  double s_m = 0.0;
  double v_mps = 0.0;
  double a_mps2 = 0.0;
};
AlongTrack motionAt(const Scenario& scenario, double t_s);

// Track alignment in the local world frame (east-north, starting at the origin heading east):
// chainage -> position, heading, curvature. Precomputed table, evaluated by local expansion.
class Alignment {
 public:
  Alignment(const std::vector<Curve>& curves, double min_s, double max_s);

  struct Point {
    double e = 0.0, n = 0.0, heading = 0.0, curvature = 0.0;
  };
  Point at(double s) const;
  double curvatureAt(double s) const;  // exact, from the curve list
  bool straight() const { return curves_.empty(); }
  double minS() const { return min_s_; }
  double maxS() const { return min_s_ + step_ * static_cast<double>(table_.size() - 2); }
  // World point -> (chainage, signed lateral offset, + left), starting from a guess of s.
  void toTrack(double e, double n, double s_guess, double& s, double& d) const;

 private:
  std::vector<Curve> curves_;
  double min_s_ = 0.0;
  double step_ = 0.05;
  std::vector<Point> table_;
  std::vector<double> dkappa_;  // curvature slope per node
};

}  // namespace trainmouse::sim
