#pragma once
// `trainmouse run`: the daemon as it runs on the locomotive (and on the bench with a replay
// source). Wires the configured camera drivers, CAN and GPIO to the pipeline, runs the 60 Hz
// loop on its own thread and does the service's housekeeping on the main thread: signals
// (SIGTERM/SIGINT stop within a second, SIGHUP re-reads the config), sd_notify (READY, STATUS,
// WATCHDOG while the loop's heartbeat moves, STOPPING), state changes in the log.
#include <cstddef>
#include <cstdint>
#include <filesystem>
#include <optional>
#include <string>

#include "core/config.hpp"

namespace trainmouse::app {

struct RunOptions {
  std::filesystem::path config_file;  // re-read on SIGHUP
  std::optional<double> rate;         // replay / sim pacing, overrides cameras.*.replay_rate
  std::filesystem::path replay;       // a sequence directory: overrides the cameras' drivers
  std::filesystem::path output;       // CSV rows (as `trainmouse replay` writes); empty: none
  std::filesystem::path can_log;      // candump -L of the CAN frames sent; empty: none
  std::uint64_t max_frames = 0;       // stop after this many track frames; 0: no limit
  double duration_s = 0.0;            // stop after this long; 0: no limit
  std::string log_level;              // the command line's --log-level, kept over a reload
  bool summary = true;                // print the run's statistics at the end
  // A recording of every camera frame, the config, the calibration and (as can.log, unless
  // can_log is given) the CAN frames sent: the bench replays it (src/recording).
  std::filesystem::path record;
  std::string record_storage;     // "": the tightest lossless packing; else mono8/mono16/...
  std::size_t record_slots = 32;  // frames in flight to the disk per camera
};

int runDaemon(Config config, const RunOptions& options);

}  // namespace trainmouse::app
