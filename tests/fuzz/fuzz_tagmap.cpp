// The tag map reader (tagmap.csv, also the config's tag map file): an error naming the file, or
// entries that passed its own checks.
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <set>
#include <string>
#include <string_view>
#include <utility>

#include "core/sequence.hpp"
#include "fuzz_support.hpp"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  const auto path = trainmouse::fuzz::scratchDir() / "tagmap.csv";
  trainmouse::fuzz::writeFile(path, {reinterpret_cast<const char*>(data), size});
  const auto map = trainmouse::readTagMap(path);
  if (!map) {
    FUZZ_CHECK(map.error().message.find("tagmap.csv") != std::string::npos);
    return 0;
  }
  std::set<std::pair<std::string, int>> seen;
  for (const auto& e : *map) {
    FUZZ_CHECK(e.size_m > 0 && std::isfinite(e.size_m));
    FUZZ_CHECK(std::isfinite(e.e_m) && std::isfinite(e.n_m) && std::isfinite(e.u_m));
    FUZZ_CHECK(std::isfinite(e.s_m));
    FUZZ_CHECK(seen.emplace(e.family, e.id).second);
  }
  return 0;
}
