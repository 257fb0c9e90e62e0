#include "output/candump_log.hpp"

#include <algorithm>
#include <cstdio>
#include <limits>
#include <optional>
#include <utility>

namespace trainmouse {

namespace {

constexpr std::int64_t kNsPerUs = 1'000;
constexpr std::int64_t kNsPerS = 1'000'000'000;
constexpr std::uint32_t kMaxStandardId = 0x7FF;
constexpr std::uint32_t kMaxExtendedId = 0x1FFFFFFF;
constexpr std::uint32_t kErrorFlag = 0x20000000;  // CAN_ERR_FLAG in an 8-digit id
constexpr std::size_t kMaxInterfaceName = 15;     // IFNAMSIZ - 1

bool validFdLength(std::uint8_t n) {
  return n <= 8 || n == 12 || n == 16 || n == 20 || n == 24 || n == 32 || n == 48 || n == 64;
}
// Printable ASCII only: a control character (a NUL above all, which the formatted line would cut
// at) would make the written name differ from the given one (found by tests/fuzz/fuzz_candump).
bool validInterface(std::string_view name) {
  return !name.empty() && name.size() <= kMaxInterfaceName &&
         std::all_of(name.begin(), name.end(),
                     [](char c) { return c > ' ' && c <= '~' && c != '(' && c != ')'; });
}
int hexDigit(char c) {
  if (c >= '0' && c <= '9') return c - '0';
  if (c >= 'A' && c <= 'F') return c - 'A' + 10;
  if (c >= 'a' && c <= 'f') return c - 'a' + 10;
  return -1;
}
bool allDigits(std::string_view s) {
  return !s.empty() && std::all_of(s.begin(), s.end(), [](char c) { return c >= '0' && c <= '9'; });
}
std::optional<std::uint64_t> parseDecimal(std::string_view s) {
  std::uint64_t v = 0;
  for (char c : s) {
    const auto d = static_cast<std::uint64_t>(c - '0');
    if (v > (std::numeric_limits<std::uint64_t>::max() - d) / 10) return std::nullopt;
    v = v * 10 + d;
  }
  return v;
}

}  // namespace

Expected<std::string> formatCandumpLine(const CanFrame& frame, std::int64_t t_ns,
                                        std::string_view interface) {
  if (t_ns < 0) return fail("candump log: negative time " + std::to_string(t_ns) + " ns");
  if (!validInterface(interface))
    return fail("candump log: bad interface name '" + std::string(interface) + "'");
  if (frame.id > (frame.extended ? kMaxExtendedId : kMaxStandardId))
    return fail("candump log: identifier " + std::to_string(frame.id) + " too large for a" +
                (frame.extended ? "n extended" : " standard") + " frame");
  if (frame.fd ? !validFdLength(frame.length) : frame.length > 8)
    return fail("candump log: length " + std::to_string(frame.length) + " not valid for a" +
                (frame.fd ? " CAN FD" : " classic CAN") + " frame");
  // As candump: "(%010lu.%06lu) %s %03X#" (or %08X# for extended identifiers).
  char head[64];
  const auto seconds = static_cast<long long>(t_ns / kNsPerS);
  const auto micros = static_cast<long long>((t_ns % kNsPerS) / kNsPerUs);
  char name[kMaxInterfaceName + 1] = {};  // validInterface() bounds the length
  interface.copy(name, interface.size());
  const auto id = static_cast<unsigned>(frame.id);
  if (frame.extended)
    std::snprintf(head, sizeof head, "(%010lld.%06lld) %s %08X#", seconds, micros, name, id);
  else
    std::snprintf(head, sizeof head, "(%010lld.%06lld) %s %03X#", seconds, micros, name, id);
  std::string line(head);
  if (frame.fd) line += "#0";
  static constexpr char kHex[] = "0123456789ABCDEF";
  for (std::size_t i = 0; i < frame.length; ++i) {
    line += kHex[frame.data[i] >> 4];
    line += kHex[frame.data[i] & 0x0F];
  }
  return line;
}

Expected<CandumpRecord> parseCandumpLine(std::string_view line, std::string_view where) {
  auto bad = [&](const std::string& what) { return fail(std::string(where) + ": " + what); };
  if (!line.empty() && line.back() == '\r') line.remove_suffix(1);

  // (SECONDS.MICROS)
  if (line.empty() || line.front() != '(')
    return bad("expected '(' starting the timestamp '(SECONDS.MICROSECONDS)'");
  const std::size_t close = line.find(')');
  if (close == std::string_view::npos) return bad("timestamp without ')'");
  const std::string_view stamp = line.substr(1, close - 1);
  const std::size_t dot = stamp.find('.');
  if (dot == std::string_view::npos || !allDigits(stamp.substr(0, dot)) ||
      stamp.size() - dot - 1 != 6 || !allDigits(stamp.substr(dot + 1)))
    return bad("timestamp '" + std::string(stamp) + "' is not SECONDS.MICROSECONDS (6 digits)");
  const auto seconds = parseDecimal(stamp.substr(0, dot));
  const auto micros = parseDecimal(stamp.substr(dot + 1));
  constexpr auto kMaxSeconds =
      static_cast<std::uint64_t>(std::numeric_limits<std::int64_t>::max() / kNsPerS) - 1;
  if (!seconds || *seconds > kMaxSeconds) return bad("timestamp seconds out of range");
  if (!micros) return bad("timestamp microseconds out of range");

  // ' IFACE '
  std::string_view rest = line.substr(close + 1);
  if (rest.size() < 2 || rest.front() != ' ')
    return bad("expected ' INTERFACE FRAME' after the timestamp");
  rest.remove_prefix(1);
  const std::size_t space = rest.find(' ');
  if (space == std::string_view::npos) return bad("expected ' FRAME' after the interface name");
  const std::string_view interface = rest.substr(0, space);
  if (!validInterface(interface)) return bad("bad interface name '" + std::string(interface) + "'");
  const std::string_view text = rest.substr(space + 1);
  if (text.find_first_of(" \t") != std::string_view::npos)
    return bad("unexpected text after the frame '" + std::string(text) + "'");

  // ID#DATA, ID##FDATA
  CandumpRecord record;
  record.t_ns =
      static_cast<std::int64_t>(*seconds) * kNsPerS + static_cast<std::int64_t>(*micros) * kNsPerUs;
  record.interface = std::string(interface);
  CanFrame& frame = record.frame;
  const std::size_t hash = text.find('#');
  if (hash != 3 && hash != 8)
    return bad("frame '" + std::string(text) + "' is not ID#DATA with a 3- or 8-digit hex ID");
  std::uint32_t id = 0;
  for (char c : text.substr(0, hash)) {
    const int d = hexDigit(c);
    if (d < 0) return bad("identifier '" + std::string(text.substr(0, hash)) + "' is not hex");
    id = id << 4 | static_cast<std::uint32_t>(d);
  }
  frame.extended = hash == 8;
  if (frame.extended && (id & kErrorFlag)) return bad("error frames are not supported");
  if (id > (frame.extended ? kMaxExtendedId : kMaxStandardId))
    return bad("identifier " + std::string(text.substr(0, hash)) + " too large");
  frame.id = id;
  std::string_view data = text.substr(hash + 1);
  if (!data.empty() && (data.front() == 'R' || data.front() == 'r'))
    return bad("remote (RTR) frames are not supported");
  if (data.starts_with("##")) return bad("CAN XL frames are not supported");
  if (!data.empty() && data.front() == '#') {
    frame.fd = true;
    if (data.size() < 2 || hexDigit(data[1]) < 0) return bad("CAN FD frame without a flags nibble");
    data.remove_prefix(2);  // BRS/ESI flags: CanFrame does not carry them
  }
  if (data.find('_') != std::string_view::npos)
    return bad("classic frames with a DLC above 8 ('_') are not supported");
  if (data.size() % 2 != 0)
    return bad("odd number of hex digits in the data '" + std::string(data) + "'");
  const std::size_t length = data.size() / 2;
  if (length > (frame.fd ? 64u : 8u) ||
      (frame.fd && !validFdLength(static_cast<std::uint8_t>(length))))
    return bad(std::to_string(length) + " data bytes not valid for a" +
               (frame.fd ? " CAN FD" : " classic CAN") + " frame");
  for (std::size_t i = 0; i < length; ++i) {
    const int hi = hexDigit(data[2 * i]);
    const int lo = hexDigit(data[2 * i + 1]);
    if (hi < 0 || lo < 0) return bad("data '" + std::string(data) + "' is not hex");
    frame.data[i] = static_cast<std::uint8_t>(hi << 4 | lo);
  }
  frame.length = static_cast<std::uint8_t>(length);
  return record;
}

Expected<std::vector<CandumpRecord>> readCandumpLog(const std::filesystem::path& path) {
  std::ifstream in(path);
  if (!in) return fail(path.string() + ": cannot open the CAN log");
  std::vector<CandumpRecord> records;
  std::string line;
  for (std::size_t number = 1; std::getline(in, line); ++number) {
    if (line.find_first_not_of(" \t\r") == std::string::npos) continue;
    auto record = parseCandumpLine(line, path.string() + ":" + std::to_string(number));
    if (!record) return std::unexpected(record.error());
    records.push_back(std::move(*record));
  }
  if (in.bad()) return fail(path.string() + ": read error");
  return records;
}

Expected<CandumpWriter> CandumpWriter::open(const std::filesystem::path& path,
                                            std::string interface) {
  if (!validInterface(interface))
    return fail(path.string() + ": bad CAN interface name '" + interface + "'");
  std::ofstream out(path, std::ios::binary | std::ios::trunc);
  if (!out) return fail(path.string() + ": cannot create the CAN log");
  return CandumpWriter(path, std::move(interface), std::move(out));
}

Expected<void> CandumpWriter::write(const CanFrame& frame, std::int64_t t_ns) {
  auto line = formatCandumpLine(frame, t_ns, interface_);
  if (!line) return fail(path_.string() + ": " + line.error().message);
  *line += '\n';
  out_.write(line->data(), static_cast<std::streamsize>(line->size()));
  if (!out_) return fail(path_.string() + ": write failed (disk full?)");
  return {};
}

Expected<void> CandumpWriter::close() {
  out_.close();
  if (out_.fail()) return fail(path_.string() + ": write failed on close (disk full?)");
  return {};
}

}  // namespace trainmouse
