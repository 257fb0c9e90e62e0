#pragma once
// `trainmouse calibrate RUN.csv --fixes F --out FILE`: the unit's distance scale from the CSV of
// a run or replay made without fixes and without a calibration (then its `s_m` is the distance
// the fusion read, `construction` on which track) and surveyed fixes from elsewhere, without the
// images. The same file as calibrating from a sequence (docs/calibration-file.md). The
// correlator's own `mouse_s_m` is not used: on the 3-D bed it reads 0.08 % more than the fusion
// integrates, and the file is applied to the fusion.
//
// The fixes are s_j = c + sum_c D_c(t_j) / (1 + k_c), where D_c(t) is the distance read on
// construction c up to t; c (the chainage offset) and the scale errors k_c are solved for by
// Gauss-Newton with the error budget (fusion::scalePriorFromConfig) as the prior on k.
#include <filesystem>
#include <string>
#include <vector>

#include "core/config.hpp"
#include "core/error.hpp"
#include "fusion/navigation_fusion.hpp"
#include "fusion/scale_calibration.hpp"

namespace trainmouse::app {

// One row of the run's CSV that the calibration reads.
struct ReadDistanceSample {
  std::int64_t t_ns = 0;
  double s_m = 0.0;      // the fused distance since the start, as read
  int construction = 1;  // TrackConstruction of the shift's keyframe
};

// Reads t_ns, s_m and construction from a replay/run CSV (FORMATS.md section 2 with the
// diagnostic columns): a header that names them and chainage_absolute and scale_error, strictly
// increasing t_ns, finite s_m, a construction name (flush, ballasted, slab), and in every row
// chainage_absolute 0 and scale_error 0. Errors name file:line and the column.
Expected<std::vector<ReadDistanceSample>> readRunDistances(const std::filesystem::path& csv);

// The calibration the fixes imply. Needs two or more fixes inside the run's time span.
Expected<fusion::ScaleCalibration> calibrateFromReadDistances(
    const Config& config, const std::vector<ReadDistanceSample>& run,
    const std::vector<fusion::PositionFix>& fixes);

// The subcommand: reads, solves, writes `out` atomically; a one-line summary on stdout.
int runCalibrateFromCsv(const Config& config, const std::filesystem::path& csv,
                        const std::filesystem::path& fixes, const std::filesystem::path& out);

}  // namespace trainmouse::app
