#pragma once
// CAN logs in the format of `candump -L` (can-utils), readable by canplayer, log2asc, cantools:
//   (1436509052.249713) can0 044#2A366C2BBA          classic, 3 hex digits for 11-bit ids
//   (1436509052.249713) can0 12345678#2A             extended, 8 hex digits
//   (1436509052.249713) can0 123##1112233            CAN FD: '##', a flags nibble, data
// Upper-case hex, no separators, microseconds. The time is given by the caller (replay uses the
// frame's capture time, so the log is deterministic).
#include <cstdint>
#include <filesystem>
#include <fstream>
#include <string>
#include <string_view>
#include <vector>

#include "core/can_frame.hpp"
#include "core/error.hpp"

namespace trainmouse {

struct CandumpRecord {
  std::int64_t t_ns = 0;  // whole microseconds (the format's resolution)
  std::string interface;
  CanFrame frame;
};

// One line without the newline. Fails for a negative time, an empty interface name or one with
// white space, an identifier too large for its kind, or a length the frame kind cannot have.
// FD frames carry no BRS/ESI information in CanFrame: their flags nibble is written as 0.
Expected<std::string> formatCandumpLine(const CanFrame& frame, std::int64_t t_ns,
                                        std::string_view interface);

// Parses one line (trailing '\r' allowed). `where` ("file:line") starts every error message.
// Remote (RTR), error and CAN XL frames are rejected: the product never sends them.
Expected<CandumpRecord> parseCandumpLine(std::string_view line, std::string_view where);

// Every record of a file, in order; blank lines are skipped. The first bad line is the error.
Expected<std::vector<CandumpRecord>> readCandumpLog(const std::filesystem::path& path);

// Appends lines to a file (created or truncated on open); every write checks the stream so a
// full disk is an error naming the file, not a silently short log.
class CandumpWriter {
 public:
  static Expected<CandumpWriter> open(const std::filesystem::path& path, std::string interface);
  Expected<void> write(const CanFrame& frame, std::int64_t t_ns);
  Expected<void> close();  // flushes; also done (unchecked) by the destructor

 private:
  CandumpWriter(std::filesystem::path path, std::string interface, std::ofstream out)
      : path_(std::move(path)), interface_(std::move(interface)), out_(std::move(out)) {}
  std::filesystem::path path_;
  std::string interface_;
  std::ofstream out_;
};

}  // namespace trainmouse
