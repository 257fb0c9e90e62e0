#pragma once
// One honest position and speed from the optical units: the train-motion filter fed with the
// correlator's keyframe shifts, zero-velocity updates at rest, the track curvature, and tag
// fixes applied at their capture time although they arrive later (a fixed lag of loop frames,
// so that the result never depends on when the tag thread finished). Every update is gated;
// sources that keep failing mark the output degraded, and it is never valid without recent
// correlator measurements.
//
// The correlator's shifts are measured against a keyframe and share its error, so the filter
// keeps the position at the keyframe's capture as a state (a clone) and measures the shift as
// s - s_keyframe: integrating speeds instead would count the same error again every frame.
#include <Eigen/Core>
#include <array>
#include <cstdint>
#include <vector>

#include "core/config.hpp"
#include "core/error.hpp"
#include "fusion/train_motion_filter.hpp"

namespace trainmouse::fusion {

// What the correlator (src/mouse) measured in one track frame.
struct CorrelatorObservation {
  std::int64_t frame = 0;  // camera frame number
  std::int64_t t_ns = 0;   // capture time
  bool has_shift = false;
  double shift_m = 0.0;    // along-track shift since keyframe `shift_keyframe`
  double var_shift = 0.0;  // m^2
  std::int64_t shift_keyframe = -1;
  std::int64_t keyframe = -1;  // the keyframe in use after this frame
  // The track construction under the shift's keyframe (TrackConstruction: 0 flush, 1 ballasted,
  // 2 slab): its scale state is the one the shift measures.
  int construction = 0;
  bool standstill = false;     // the correlator sees the train at rest
  bool motion_start = false;   // first frame of motion after rest
  bool has_curvature = false;  // the track's curvature at the vehicle and its rate, from the rails
  double curvature_1pm = 0.0;
  double curvature_var = 0.0;
  double curvature_rate_1pm2 = 0.0;
  double curvature_rate_var = 0.0;
  double curvature_cov = 0.0;
  // The SfM module (src/sfm) on the same frame: the vehicle's yaw since its keyframe
  // `rotation_keyframe` (frame number), and the keyframe it uses after this frame.
  bool rotation_expected = false;  // the SfM runs and this frame should have given a rotation
  bool has_rotation = false;
  double yaw_since_keyframe_rad = 0.0;
  double var_yaw = 0.0;  // rad^2
  std::int64_t rotation_keyframe = -1;
  std::int64_t rotation_keyframe_next = -1;
};

// An absolute position from a surveyed tag, at the tag camera's capture time.
struct PositionFix {
  std::int64_t t_ns = 0;
  double s_m = 0.0;  // route chainage of the vehicle reference point
  double var_s = 0.0;
  std::int32_t tag_id = -1;
};

enum class Direction : std::uint8_t { unknown = 0, forward = 1, reverse = 2 };

struct FusedEstimate {
  std::int64_t t_ns = 0;
  double s_m = 0.0;  // relative to the start, or absolute chainage when chainage_absolute
  double v_mps = 0.0;
  double a_mps2 = 0.0;
  double heading_rad = 0.0;
  double yaw_rate_rps = 0.0;
  double var_s = 0.0, var_v = 0.0, cov_sv = 0.0, var_a = 0.0;
  double var_heading = 0.0, var_yaw_rate = 0.0;
  double scale_error = 0.0;  // the filter's estimate of the correlator's scale error (of the
  double var_scale = 0.0;    // construction in force) and its variance
  int construction = 0;
  double s_lower_m = 0.0, s_upper_m = 0.0;  // two-sided bounds at the configured confidence
  double v_lower_mps = 0.0, v_upper_mps = 0.0;
  bool valid = false;
  bool standstill = false;
  bool motion_start = false;
  bool chainage_absolute = false;
  Direction direction = Direction::unknown;
  // Why the estimate is degraded (any may hold) or not valid.
  bool correlator_missing = false;
  bool correlator_rejected = false;
  bool fix_rejected = false;
  bool bounds_too_wide = false;
  bool dead_reckoning_too_long = false;
  bool sfm_missing = false;         // expected SfM rotations missing for degraded_after_frames
  bool sfm_rejected = false;        // or rejected by the gate for as long
  std::int64_t last_fix_t_ns = -1;  // capture time of the last accepted fix, -1: none
};

struct FusionCounters {
  std::int64_t frames = 0;
  std::int64_t shifts_accepted = 0, shifts_rejected = 0, shifts_missing = 0;
  std::int64_t standstill_accepted = 0, standstill_rejected = 0;
  std::int64_t manoeuvres = 0;     // shifts accepted only after allowing a manoeuvre
  double shift_noise_scale = 1.0;  // the latest scale of the correlator's shift variance
  std::int64_t curvature_accepted = 0, curvature_rejected = 0;
  std::int64_t fixes_accepted = 0, fixes_rejected = 0;
  std::int64_t fixes_late = 0;        // arrived after their lag had passed: applied late
  std::int64_t fixes_dropped = 0;     // older than the history, or the queue was full
  std::int64_t keyframe_unknown = 0;  // shift against a keyframe the filter did not clone
  std::int64_t time_not_increasing = 0;
  std::int64_t sfm_accepted = 0, sfm_rejected = 0, sfm_missing = 0;
  std::int64_t sfm_keyframe_unknown = 0;  // rotation against a keyframe the filter did not clone

  std::int64_t rejections() const {
    return shifts_rejected + standstill_rejected + curvature_rejected + fixes_rejected +
           sfm_rejected;
  }
};

// The scale errors of the three constructions (flush, ballasted, slab): their mean and
// covariance, as the filter starts from (the error budget, or a persisted calibration) and as it
// learns them from fixes.
struct ScaleState {
  std::array<double, kScaleStates> mean{};
  Eigen::Matrix3d covariance = Eigen::Matrix3d::Zero();
};
// The error budget of the distance scale from the configuration (docs/error-budget.md): the
// unit's own error (fusion.distance_scale_sigma), the line's gauge and the rail-edge bias, shared
// by all constructions, and each construction's bed depth.
ScaleState scalePriorFromConfig(const Config& config);

class NavigationFusion {
 public:
  // The history (tag_lag_frames + 2 steps) and the fix queue are allocated here, once.
  // Without a scale prior: distance_scale_sigma alone, shared by the constructions.
  static Expected<NavigationFusion> create(const FusionParams& params);
  static Expected<NavigationFusion> create(const FusionParams& params, const ScaleState& prior);
  // What the filter knows of the scale now (for a persisted calibration).
  ScaleState scaleState() const;

  // One loop iteration: the correlator's frame, then the fixes that fall due at this frame.
  FusedEstimate process(const CorrelatorObservation& obs);
  // Queues a fix for its due frame; false (counted) when the queue is full.
  bool addFix(const PositionFix& fix);

  const FusionCounters& counters() const { return counters_; }
  const FusionParams& params() const { return params_; }
  const TrainMotionFilter& filter() const { return filter_; }

 private:
  enum class FixUse : std::uint8_t { start_offset, update, rejected };
  struct AppliedFix {
    PositionFix fix;
    FixUse use = FixUse::rejected;
  };
  static constexpr int kFixesPerStep = 4;
  enum class ZuptUse : std::uint8_t { none, decide, apply, rejected };
  struct Step {
    std::int64_t index = 0;
    CorrelatorObservation obs;
    TrainMotionFilter before;  // the filter before this step
    std::int64_t clone_frame_before = -1;
    std::int64_t heading_clone_before = -1;
    std::array<AppliedFix, kFixesPerStep> fixes{};
    int fix_count = 0;
    ZuptUse zupt = ZuptUse::none;
    double shift_noise_scale = 1.0;  // the scale used the first time, kept for re-runs
  };
  struct PendingFix {
    PositionFix fix;
    std::int64_t arrival_step = 0;
  };

  NavigationFusion(const FusionParams& params, const ScaleState& prior);
  void initialise(const CorrelatorObservation& obs);
  // Runs one step on filter_; `first` decides fixes and counts, a re-run follows the decisions.
  void runStep(Step& step, bool first);
  void applyFix(AppliedFix& f, bool first);
  void applyDueFixes(std::int64_t current);
  void confirmStandstill(std::int64_t current);
  // Runs steps first+1 .. current again after step `first` was run on filter_.
  void rerunAfter(std::int64_t first, std::int64_t current);
  Step* stepAt(std::int64_t index);
  FusedEstimate makeEstimate(const CorrelatorObservation& obs);
  // The true position since the start (kS as read, less what the scale errors added to the
  // distance read on each construction) and its Jacobian by the state.
  double trueDistance() const;
  MeasurementMatrix<1> trueDistanceJacobian() const;

  FusionParams params_;
  ScaleState scale_prior_;
  MotionNoise noise_;
  double gate1_ = 0.0, gate2_ = 0.0;  // chi-square gates, 1 and 2 degrees of freedom
  double bound_z_ = 0.0;              // normal quantile of the two-sided confidence
  TrainMotionFilter filter_;
  std::int64_t clone_frame_ = -1;
  std::int64_t heading_clone_ = -1;  // the SfM keyframe whose heading kKeyframeHeading holds
  bool initialised_ = false;
  std::int64_t step_count_ = 0;
  std::vector<Step> history_;        // ring, fixed size
  std::vector<PendingFix> pending_;  // capacity fixed at create()
  // Health, from first-time decisions only.
  int shift_missing_run_ = 0, shift_rejected_run_ = 0, shift_accepted_run_ = 0;
  int sfm_missing_run_ = 0, sfm_rejected_run_ = 0;
  bool lost_ = true;  // no valid output until enough consecutive shifts were accepted
  bool recovering_ = false;
  // Covariance matching of the correlator's shifts: its own variance is a lower bound (pixel
  // residuals are taken as independent, and they are not), so the filter measures how much
  // larger the innovations are than it predicts, over the last kNoiseWindow accepted shifts,
  // and scales the shift variance by that (never below 1: never more trust than it claims).
  static constexpr int kNoiseWindow = 120;
  struct InnovationSample {
    double y2 = 0.0, hph = 0.0, r = 0.0;
  };
  std::array<InnovationSample, kNoiseWindow> noise_window_{};
  int noise_count_ = 0, noise_next_ = 0;
  double shiftNoiseScale() const;
  // the track was lost once: recovery needs the longer run
  std::int64_t shifts_accepted_total_ = 0;
  std::int64_t last_shift_t_ns_ = -1;
  bool offset_started_ = false;  // a fix started the chainage offset
  // The fixes that started the offset while it was tentative, newest last: a later fix that
  // disagrees with the newest but agrees with the one before shows which one was wrong.
  struct OffsetStart {
    bool set = false;
    double fix_s = 0.0, fix_var = 0.0;  // the fix
    double s = 0.0, var_s = 0.0;        // the filter's own s there
  };
  OffsetStart start_newest_, start_before_;
  bool absolute_ = false;  // a second fix agreed with it
  int fix_rejected_run_ = 0;
  std::int64_t last_fix_t_ns_ = -1;
  double s_at_last_fix_ = 0.0;
  Direction direction_ = Direction::unknown;
  FusionCounters counters_;
};

}  // namespace trainmouse::fusion
