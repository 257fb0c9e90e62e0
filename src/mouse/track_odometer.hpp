#pragma once
// The Train Mouse as one estimator: per track-camera frame, the camera's pose over the rails,
// the top view, the keyframe correlation and the metric distance and speed. Everything it needs
// per frame is allocated on the first frames; the steady state does not allocate.
#include <cstdint>
#include <limits>
#include <opencv2/core.hpp>
#include <string_view>

#include "core/config.hpp"
#include "core/error.hpp"
#include "mouse/keyframe_correlator.hpp"
#include "mouse/rectifier.hpp"
#include "mouse/track_pose.hpp"

namespace trainmouse::mouse {

struct OdometryEstimate {
  std::int64_t frame = 0;
  std::int64_t t_ns = 0;
  double s_m = 0.0;    // signed distance travelled since the first frame, m
  double v_mps = 0.0;  // signed forward speed
  double lateral_mps = 0.0;
  double var_s = 0.0;  // m^2
  double var_v = 0.0;  // (m/s)^2
  bool valid = false;  // passed every check of this frame
  bool standstill = false;
  bool motion_start = false;  // first frame of motion after a standstill
  double dx_px = 0.0;         // raw correlator shift since the keyframe, top-view pixels
  double dy_px = 0.0;
  double sigma_z = 0.0;
  double edge_inset_m = 0.0;  // where the rail fit's edges lie outward of the gauge faces
  // The track under the view (TrackConstruction) and the depth of the bed the correlator tracks
  // below the rail plane, as used for the shifts against the current keyframe.
  TrackConstruction construction = TrackConstruction::ballasted;
  double bed_depth_m = 0.0;
  // The along-track shift measured in this frame against keyframe `shift_keyframe`, in metres
  // on the ground, and its variance: what the fusion uses (NaN when nothing was measured).
  // Shifts against one keyframe share its error; s_m and v_mps hide that structure.
  double shift_m = std::numeric_limits<double>::quiet_NaN();
  double var_shift = std::numeric_limits<double>::quiet_NaN();
  std::int64_t shift_keyframe = -1;
  TrackConstruction shift_construction = TrackConstruction::ballasted;  // of shift_keyframe
  std::string_view status;    // "ok" or why the frame is not valid
  std::int64_t keyframe = 0;  // frame number of the keyframe in use
  bool keyframe_switched = false;
  double gain = 1.0;         // keyframe = gain * frame + offset: 1 / (relative brightness)
  double match_ratio = 0.0;  // best / second-best normalised SSD (lower is more distinct)
  TrackPose pose;            // the camera over the rails
  // Stage times of this frame, ns (not part of any output file: they vary run to run).
  std::int64_t time_pose_ns = 0, time_rectify_ns = 0, time_match_ns = 0, time_total_ns = 0;
};

struct OdometryCounters {
  std::int64_t frames = 0;
  std::int64_t valid_frames = 0;
  std::int64_t keyframe_switches = 0;
  std::int64_t wide_searches = 0;
  std::int64_t ambiguous = 0;
  std::int64_t pose_failures = 0;
  std::int64_t gaps = 0;  // frame-number gaps seen (dropped frames)
  std::int64_t construction_changes = 0;
};

class TrackOdometer {
 public:
  // Uses config.track.model, config.rectified, config.mouse and config.track_gauge_m.
  static Expected<TrackOdometer> create(const Config& config);

  // frame: the camera's frame number (gaps are dropped frames); t_ns: capture time;
  // image: CV_8UC1 or CV_16UC1 of the track camera's size.
  OdometryEstimate process(std::int64_t frame, std::int64_t t_ns, const cv::Mat& image);

  const OdometryCounters& counters() const { return counters_; }
  const TopViewGeometry& geometry() const { return rectifier_.geometry(); }
  // The top view of the last frame. Only the parts the correlator reads are rectified, unless
  // keepFullTopView(true) (for tools and baselines that need the whole view; costs time).
  const cv::Mat& topView() const { return top_; }
  void keepFullTopView(bool full) { full_top_view_ = full; }
  const KeyframeCorrelator& correlator() const { return correlator_; }  // for debug views

 private:
  TrackOdometer(Rectifier rectifier, KeyframeCorrelator correlator, TrackPoseEstimator pose,
                const Config& config);
  Rectifier rectifier_;
  KeyframeCorrelator correlator_;
  TrackPoseEstimator pose_estimator_;
  MouseParams params_;
  TrackParams track_;
  cv::Mat top_;
  // The construction under the view: fixed, or (auto) from the rails with hysteresis; the one
  // of the keyframe's patch of bed is what its shifts are scaled with.
  TrackConstruction construction_ = TrackConstruction::ballasted;
  TrackConstruction keyframe_construction_ = TrackConstruction::ballasted;
  // The keyframe's patch: the ground range it covers (m ahead, nominal) and whether its rails
  // read neither raised nor flush (it straddles the edge of a level crossing, or the reading
  // is unsure): then its depth is either construction's.
  double keyframe_near_m_ = 0.0, keyframe_far_m_ = 0.0;
  bool keyframe_mixed_ = false;
  int construction_votes_ = 0;  // consecutive frames whose rails disagree with construction_
  bool construction_known_ = false;
  bool keyframe_pose_valid_ = false;  // the keyframe was taken with a valid rail pose
  double head_width_m_ = 0.0;         // running mean of the fitted head width, 0: none yet
  double gauge_fit_m_ = 1.435;        // the gauge the rail fit assumes between its edges
  double correctForHeadWidth(TrackPose& pose);  // returns the edges' inset used
  TrackConstruction updateConstruction(const TrackPose& pose);
  // Decides the construction of the patch a keyframe at `place` takes, from the rails beside
  // that patch (TrackPose::raisedStepBetween); sets keyframe_construction_, _mixed_ and range.
  void decideKeyframePatch(const TrackPose& pose, TemplatePlace place);
  Mount bedMount(const Mount& rails, TrackConstruction c) const;
  OdometryCounters counters_;
  // Motion state.
  bool started_ = false;
  std::int64_t last_frame_ = 0, last_t_ns_ = 0;
  double last_s_ = 0.0, last_v_ = 0.0, last_lat_v_ = 0.0;
  double last_s_measured_ = 0.0, anchor_s_ = 0.0;
  double keyframe_s_ = 0.0, keyframe_var_s_ = 0.0;
  Eigen::Vector2d last_shift_{0, 0};
  std::int64_t keyframe_frame_ = 0;
  bool standstill_ = false;
  double standstill_s_ = 0.0;
  int still_frames_ = 0;
  bool need_wide_search_ = true;
  bool full_top_view_ = false;
};

Refinement refinementFromConfig(const MouseParams& params);

}  // namespace trainmouse::mouse
