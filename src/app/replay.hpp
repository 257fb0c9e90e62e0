#pragma once
// `trainmouse replay`: runs the Train Mouse odometer over a recorded or rendered sequence, frame
// by frame and strictly in order, writes one CSV row per processed frame (FORMATS.md section 2
// plus diagnostic columns) and summarises the run against the ground truth when there is one.
// The same sequence and config give byte-identical CSV files, whatever the number of threads.
#include <cstdint>
#include <filesystem>
#include <optional>
#include <string>
#include <vector>

#include "core/config.hpp"
#include "core/sequence.hpp"
#include "mouse/track_odometer.hpp"

namespace trainmouse::app {

struct ReplayOptions {
  std::filesystem::path sequence;
  std::filesystem::path output;  // CSV file
  int threads = 1;               // 1..64: OpenCV threads; > 1 also decodes PNGs ahead
  bool quiet = false;            // no progress line
};

// Every field of the sequence's track camera (and the gauge) that differs from the config's,
// one message per field naming both files, the key and both values. Empty: they match.
// Integers compare exactly, reals with a relative tolerance of 1e-9.
std::vector<std::string> calibrationMismatches(const SequenceInfo& sequence,
                                               const std::string& sequence_file,
                                               const Config& config);

// The CSV header and one row (no trailing newline in either).
std::string replayCsvHeader();
std::string replayCsvRow(const mouse::OdometryEstimate& e);

// What the summary needs of one processed frame.
struct ReplayFrame {
  std::int64_t frame = 0;
  std::int64_t t_ns = 0;
  double s_m = 0.0;
  double v_mps = 0.0;
  bool valid = false;
  bool standstill = false;
  bool pose_valid = false;
  double pitch_rad = 0.0;  // camera pitch over the rails (estimate.pose.mount)
  double height_m = 0.0;
  std::int64_t time_total_ns = 0, time_pose_ns = 0, time_rectify_ns = 0, time_match_ns = 0;
};

ReplayFrame replayFrame(const mouse::OdometryEstimate& e);

struct ReplaySummary {
  std::string sequence;
  std::size_t frames_in_sequence = 0;
  std::size_t frames_processed = 0;
  bool complete = true;  // false: stopped at an error before the last frame
  std::size_t valid_frames = 0;
  double valid_percent = 0.0;
  std::size_t standstill_frames = 0;
  mouse::OdometryCounters counters;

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
                              const std::optional<GroundTruth>& truth, const Mount& config_mount);
std::string formatReplaySummary(const ReplaySummary& s);

// The whole subcommand; returns the process exit code: 0 ok, 1 the run failed (a frame could
// not be read, the CSV could not be written), 2 bad input (sequence, calibration, output path).
int runReplay(const Config& config, const ReplayOptions& options);

}  // namespace trainmouse::app
