#pragma once
// `trainmouse replay`: runs the navigation (the Train Mouse and the fusion, the daemon's own
// pipeline step) over a recorded or rendered sequence, frame by frame and strictly in order,
// writes one CSV row per processed frame (FORMATS.md section 2 plus diagnostic columns), the
// CAN frames it would send (candump -L), and summarises the run against the ground truth when
// there is one, with the honesty of its covariance (NEES) and of its bounds.
// The same sequence and config give byte-identical CSV and CAN logs, whatever the thread count.
#include <cstdint>
#include <filesystem>
#include <optional>
#include <string>
#include <vector>

#include "core/config.hpp"
#include "core/sequence.hpp"
#include "fusion/navigation_fusion.hpp"
#include "mouse/track_odometer.hpp"
#include "pipeline/navigation_step.hpp"

namespace trainmouse::app {

struct ReplayOptions {
  std::filesystem::path sequence;
  std::filesystem::path output;       // CSV file
  int threads = 1;                    // 1..64: OpenCV threads; > 1 also decodes PNGs ahead
  bool quiet = false;                 // no progress line
  std::filesystem::path can_log;      // candump -L file of the CAN frames; empty: none
  std::filesystem::path fixes;        // position fixes CSV (t_ns,s_m,sigma_m[,tag_id]); empty: none
  std::filesystem::path debug_video;  // MJPEG AVI of each frame's views (debug_video.hpp)
  std::filesystem::path timings;      // CSV frame,pose_ms,rectify_ms,match_ms,total_ms
  std::filesystem::path calibration_out;  // write the learned scale here (trainmouse calibrate)
};

// Writes what the step's fusion learned of the distance scale to `file` (atomically), when at
// least two fixes were used (the first gives the offset, not the scale). Returns a message
// for the log either way.
Expected<std::string> writeLearnedScale(const Config& config, const pipeline::NavigationStep& step,
                                        const std::filesystem::path& file, double distance_m);

// Position fixes from a file (e.g. surveyed references logged on a test run), validated: a
// header t_ns,s_m,sigma_m[,tag_id], strictly increasing t_ns, finite s_m, sigma_m > 0; every
// error names file:line and the column.
Expected<std::vector<fusion::PositionFix>> readFixes(const std::filesystem::path& path);

// Every field of the sequence's track camera (and the gauge) that differs from the config's,
// one message per field naming both files, the key and both values. Empty: they match.
// Integers compare exactly, reals with a relative tolerance of 1e-9.
std::vector<std::string> calibrationMismatches(const SequenceInfo& sequence,
                                               const std::string& sequence_file,
                                               const Config& config);

// The CSV header and one row (no trailing newline in either).
std::string replayCsvHeader();
std::string replayCsvRow(const pipeline::NavigationStep::Output& out);

// What the summary needs of one processed frame.
struct ReplayFrame {
  std::int64_t frame = 0;
  std::int64_t t_ns = 0;
  double s_m = 0.0;  // fused
  double v_mps = 0.0;
  bool valid = false;
  double var_s = 0.0, var_v = 0.0, cov_sv = 0.0;
  double s_lower_m = 0.0, s_upper_m = 0.0, v_lower_mps = 0.0, v_upper_mps = 0.0;
  bool chainage_absolute = false;
  double heading_rad = 0.0, var_heading = 0.0;
  double mouse_s_m = 0.0;  // the correlator alone
  bool mouse_valid = false;
  bool standstill = false;
  bool pose_valid = false;
  double pitch_rad = 0.0;  // camera pitch over the rails (estimate.pose.mount)
  double height_m = 0.0;
  std::int64_t time_total_ns = 0, time_pose_ns = 0, time_rectify_ns = 0, time_match_ns = 0;
};

ReplayFrame replayFrame(const pipeline::NavigationStep::Output& out);

struct ReplaySummary {
  std::string sequence;
  std::size_t frames_in_sequence = 0;
  std::size_t frames_processed = 0;
  bool complete = true;  // false: stopped at an error before the last frame
  std::size_t valid_frames = 0;
  double valid_percent = 0.0;
  std::size_t standstill_frames = 0;
  mouse::OdometryCounters counters;
  fusion::FusionCounters fusion_counters;

  // Against the ground truth (rows matched to frames by t_ns). Distance d = truth s_m minus the
  // truth s_m of the first processed frame; error e = estimated s_m - d.
  bool has_truth = false;
  std::size_t truth_frames = 0;          // processed frames with a truth row
  double distance_m = 0.0;               // d at the last matched frame
  double final_error_m = 0.0;            // e at the last matched frame
  double final_error_percent = 0.0;      // 100 e / d there (NaN when d = 0)
  double max_error_ratio_percent = 0.0;  // max over frames of 100 |e| / (|d| + 20 m)
  double max_error_ratio_at_m = 0.0;     // d where that maximum is
  std::size_t speed_frames = 0;          // matched frames that are valid
  double speed_rms_error_kmh = 0.0;      // rms of (v_est - v_true) over those
  double speed_max_error_kmh = 0.0;      // max |v_est - v_true| over those
  double mouse_final_error_m = 0.0;      // the correlator alone, at the last matched frame
  // Honesty of the fused covariance, over valid matched frames: the normalised estimation
  // error squared of s (1 dof), v (1 dof) and (s, v) (2 dof), the fraction of frames inside
  // the two-sided 95 % chi-square interval, and the means (1, 1 and 2 when honest).
  std::size_t nees_frames = 0;
  double nees_s_inside = 0.0, nees_v_inside = 0.0, nees_sv_inside = 0.0;
  double nees_s_mean = 0.0, nees_v_mean = 0.0, nees_sv_mean = 0.0;
  // Fraction of valid matched frames whose bounds contain the truth.
  double s_bounds_cover = 0.0, v_bounds_cover = 0.0;
  // Largest bound half-width over the ETCS envelope 5 m + 5 % of the distance.
  double max_bound_envelope_ratio = 0.0;
  // Heading against the truth's heading change since the first frame, when it has one.
  double heading_rms_error_mrad = 0.0;
  // When the truth has body_pitch_rad and bounce_m: over frames with a valid rail pose.
  bool has_suspension_truth = false;
  std::size_t pose_frames = 0;
  double pitch_rms_error_mrad = 0.0;  // rms of pitch - (config mount pitch + body_pitch_rad)
  double height_rms_error_mm = 0.0;   // rms of height - (config mount height + bounce_m)
  // Frames at rest in the truth (v_mps == 0) and the sum of |estimated s change| between
  // consecutive processed frames that are both at rest.
  std::size_t truth_rest_frames = 0;
  double rest_distance_m = 0.0;

  // Frame times from the odometer's stage clocks, ms.
  double time_median_ms = 0.0, time_p99_ms = 0.0, time_max_ms = 0.0;
  double pose_median_ms = 0.0, rectify_median_ms = 0.0, match_median_ms = 0.0;
  double wall_seconds = 0.0;  // the replay's own wall time (set by the caller)
};

// config_mount: the calibrated mount the sequence was recorded with (checked equal to the
// config's before the replay).
ReplaySummary summarizeReplay(const std::string& sequence, std::size_t frames_in_sequence,
                              const std::vector<ReplayFrame>& frames,
                              const mouse::OdometryCounters& counters,
                              const fusion::FusionCounters& fusion_counters,
                              const std::optional<GroundTruth>& truth, const Mount& config_mount);
std::string formatReplaySummary(const ReplaySummary& s);

// The whole subcommand; returns the process exit code: 0 ok, 1 the run failed (a frame could
// not be read, the CSV could not be written), 2 bad input (sequence, calibration, output path).
int runReplay(const Config& config, const ReplayOptions& options);

}  // namespace trainmouse::app
