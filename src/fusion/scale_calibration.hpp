#pragma once
// The unit's distance-scale calibration, kept between runs (docs/calibration-file.md).
//
// The fusion's Kalman filter estimates the relative error k of the optical distance scale (the
// odometer reads (1 + k) * true distance), one value per track construction: 0 flush,
// 1 ballasted, 2 slab. The three errors are correlated (they share the camera's own
// calibration), hence a full 3x3 covariance. The daemon keeps the estimate per unit in its state
// directory (/var/lib/trainmouse under systemd) so that a unit calibrated on one run starts the
// next calibrated.
//
// File format, YAML, every field required, no other field allowed:
//
//   format: trainmouse-scale-calibration/1
//   software_version: "0.1.0"
//   written_unix_s: 1766376000
//   written_utc: "2025-12-22T04:00:00Z"
//   camera_fingerprint: "4f1b0c3a8e2d9f70"
//   constructions: [flush, ballasted, slab]
//   scale_error: [0.00012, -0.003, 0]
//   covariance: [[4e-06, 1e-06, 1e-06], [1e-06, 9e-06, 1e-06], [1e-06, 1e-06, 2.5e-05]]
//   distance_m: 1234.5
//   fixes: 7
//
// - format: exactly "trainmouse-scale-calibration/1"; anything else is a foreign file.
// - software_version: the software that learned it; 1 to 200 characters, no control characters.
// - written_unix_s: wall-clock time the file was written, s since 1970 UTC, in
//   [0, 253402300799] (up to 9999-12-31T23:59:59Z). The reader refuses a time more than a day
//   ahead of its clock.
// - written_utc: the same instant for people, "YYYY-MM-DDTHH:MM:SSZ"; the reader checks that it
//   is a valid date and time of that form but uses written_unix_s.
// - camera_fingerprint: cameraFingerprint() of the track camera it belongs to, 16 lowercase hex
//   digits; a file of another camera, or of a re-mounted one, is refused as foreign.
// - constructions: exactly [flush, ballasted, slab], the order of scale_error and covariance.
// - scale_error: three relative errors k, finite, |k| <= CalibrationLimits::max_abs_scale_error.
// - covariance: 3x3, row-major, a list of three rows of three numbers; finite, symmetric to a
//   relative 1e-12 (of its largest entry), positive semi-definite (smallest eigenvalue >= -1e-12
//   times its largest entry) and every sigma sqrt(C_ii) <= CalibrationLimits::max_sigma.
// - distance_m: distance run while learning it, m, finite, >= 0.
// - fixes: number of position fixes it was learned from, integer in [0, 2^31 - 1].
// Numbers are written as the shortest text that reads back to the same double
// (std::to_chars), so a file read back is bit-identical to what was written (-0 stays -0).
// The writer puts every field on one line and ends the file with a newline; a file that does not
// end with one is refused as truncated, so any prefix of a written file is refused.
// Duplicate keys are refused; the file may be at most 64 KiB.
#include <Eigen/Core>
#include <array>
#include <cstdint>
#include <filesystem>
#include <string>

#include "core/error.hpp"
#include "core/geometry.hpp"

namespace trainmouse::fusion {

inline constexpr int kConstructions = 3;  // flush, ballasted, slab

struct ScaleCalibration {
  std::array<double, kConstructions> scale_error{};  // relative: the optical distance reads
                                                     // (1 + k) * true
  Eigen::Matrix3d covariance = Eigen::Matrix3d::Zero();
  std::string software_version;     // of the software that learned it
  std::int64_t written_unix_s = 0;  // wall-clock time it was written
  std::string camera_fingerprint;   // the track camera it belongs to (cameraFingerprint)
  double distance_m = 0.0;          // distance run while learning it, m
  int fixes = 0;                    // fixes it was learned from
};

// A short stable text of the track camera's model (width, height, K, distortion and the six
// mount fields, each number printed with round-trip precision, -0 as 0) hashed with FNV-1a 64:
// 16 lowercase hex digits. Any change of those fields (another camera, a re-mounted or
// re-calibrated one) changes it; bit_depth does not enter (it does not change the geometry).
std::string cameraFingerprint(const CameraModel& camera);

struct CalibrationLimits {
  double max_abs_scale_error = 0.05;
  double max_sigma = 0.05;
};

// Reads and checks a file (format above). Every error names the file (with the line when there
// is one) and the field. `expected_fingerprint` empty: any camera's file is accepted; else the
// file's camera_fingerprint must equal it ("foreign" otherwise). `now_unix_s` > 0: the file's
// written_unix_s may be at most a day (86400 s) after it; <= 0: no clock, not checked.
Expected<ScaleCalibration> readScaleCalibration(const std::filesystem::path& file,
                                                const std::string& expected_fingerprint,
                                                const CalibrationLimits& limits,
                                                std::int64_t now_unix_s);

// Writes atomically: a temporary file in the same directory (O_EXCL, unique name
// ".NAME.tmp.PID.N"), write, fsync, rename over the target, fsync the directory; the target is
// either the old or the new file, never half. Creates nothing else (not the directory) and
// leaves no temporary file behind, also on failure. Refuses a calibration that the reader would
// refuse whatever the limits (non-finite numbers, a covariance not symmetric or not positive
// semi-definite, fixes < 0, a time out of range, a bad version or fingerprint text). Errors name
// the file and the OS error.
Expected<void> writeScaleCalibration(const std::filesystem::path& file,
                                     const ScaleCalibration& cal);

}  // namespace trainmouse::fusion
