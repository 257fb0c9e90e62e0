#pragma once
// The bench rig's commands around recordings (src/recording):
//   trainmouse record DIR     the configured cameras to a recording, nothing else
//   trainmouse convert IN OUT recording -> sequence directory, or sequence -> recording
//   trainmouse report CSV     a run's plots as one PNG (scripts/report.py, Debian's matplotlib)
#include <cstdint>
#include <filesystem>
#include <string>

#include "core/config.hpp"

namespace trainmouse::app {

struct RecordOptions {
  std::filesystem::path config_file;
  std::filesystem::path out;
  std::string storage;      // "": tightest lossless packing; mono8 | mono16 | mono10p | mono12p
  std::size_t slots = 32;   // frames in flight to the disk per camera
  double duration_s = 0.0;  // 0: until SIGINT/SIGTERM or the end of a replay source
  std::uint64_t max_frames = 0;  // track frames; 0: no limit
};
int runRecord(const Config& config, const RecordOptions& o);

struct ConvertOptions {
  std::filesystem::path config_file;  // recorded into a recording made from a sequence
  std::filesystem::path in;
  std::filesystem::path out;
  std::string storage;             // sequence -> recording: as for record
  bool keep_loop_dropped = false;  // recording -> sequence: also the frames the live loop dropped
};
int runConvert(const Config& config, const ConvertOptions& o);

struct ReportOptions {
  std::filesystem::path csv;
  std::filesystem::path truth;    // groundtruth.csv; empty: none
  std::filesystem::path fixes;    // position fixes CSV; empty: none
  std::filesystem::path timings;  // stage times CSV (replay --timings); empty: none
  std::filesystem::path out;      // PNG
  std::string title;
};
int runReport(const ReportOptions& o);

}  // namespace trainmouse::app
