// The config loader on arbitrary YAML text: an error or a config, never a crash; a config it
// accepts parses again to the same outcome (no hidden state between calls).
#include <cstddef>
#include <cstdint>
#include <string>

#include "core/config.hpp"
#include "fuzz_support.hpp"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  const std::string text(reinterpret_cast<const char*>(data), size);
  const auto first = trainmouse::parseConfig(text, "fuzz.yaml");
  const auto second = trainmouse::parseConfig(text, "fuzz.yaml");
  FUZZ_CHECK(first.has_value() == second.has_value());
  if (!first) {
    FUZZ_CHECK(!first.error().message.empty());
    FUZZ_CHECK(first.error().message.find("fuzz.yaml") != std::string::npos);
    FUZZ_CHECK(first.error().message == second.error().message);
  }
  return 0;
}
