// The candump -L log parser on arbitrary lines: a line it accepts formats back to a line that
// parses to the same record (the writer and the reader agree on every frame they allow).
#include <cstddef>
#include <cstdint>
#include <string_view>

#include "fuzz_support.hpp"
#include "output/candump_log.hpp"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  std::string_view text(reinterpret_cast<const char*>(data), size);
  while (!text.empty()) {
    const auto end = text.find('\n');
    const auto line = text.substr(0, end);
    text = end == std::string_view::npos ? std::string_view{} : text.substr(end + 1);
    const auto record = trainmouse::parseCandumpLine(line, "fuzz.log:1");
    if (!record) {
      FUZZ_CHECK(record.error().message.starts_with("fuzz.log:1"));
      continue;
    }
    const auto again =
        trainmouse::formatCandumpLine(record->frame, record->t_ns, record->interface);
    FUZZ_CHECK(again.has_value());
    const auto reparsed = trainmouse::parseCandumpLine(*again, "fuzz.log:1");
    FUZZ_CHECK(reparsed.has_value());
    FUZZ_CHECK(reparsed->t_ns == record->t_ns && reparsed->interface == record->interface);
    FUZZ_CHECK(reparsed->frame == record->frame);
  }
  return 0;
}
