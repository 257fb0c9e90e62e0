#pragma once
// Shared by the fuzz targets: a private scratch directory (the readers under test take paths)
// and a check that aborts, so that libFuzzer keeps the input that broke an invariant.
#include <unistd.h>

#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <string>
#include <string_view>
#include <vector>

namespace trainmouse::fuzz {

#define FUZZ_CHECK(cond)                                                                \
  do {                                                                                  \
    if (!(cond)) {                                                                      \
      std::fprintf(stderr, "%s:%d: invariant broken: %s\n", __FILE__, __LINE__, #cond); \
      std::abort();                                                                     \
    }                                                                                   \
  } while (false)

// One directory per process, on tmpfs when there is one, removed at exit.
inline const std::filesystem::path& scratchDir() {
  static const std::filesystem::path dir = [] {
    std::filesystem::path base = std::filesystem::exists("/dev/shm")
                                     ? std::filesystem::path("/dev/shm")
                                     : std::filesystem::temp_directory_path();
    std::string tmpl = (base / "trainmouse-fuzz-XXXXXX").string();
    if (mkdtemp(tmpl.data()) == nullptr) std::abort();
    std::atexit([] { std::filesystem::remove_all(scratchDir()); });
    return std::filesystem::path(tmpl);
  }();
  return dir;
}

inline void writeFile(const std::filesystem::path& path, std::string_view bytes) {
  std::ofstream out(path, std::ios::binary | std::ios::trunc);
  out.write(bytes.data(), static_cast<std::streamsize>(bytes.size()));
}

// Splits one input into the files of a directory: parts are separated by a line "--8<--".
inline std::vector<std::string_view> splitParts(std::string_view input, std::size_t max_parts) {
  std::vector<std::string_view> parts;
  constexpr std::string_view kCut = "\n--8<--\n";
  while (parts.size() + 1 < max_parts) {
    const auto at = input.find(kCut);
    if (at == std::string_view::npos) break;
    parts.push_back(input.substr(0, at));
    input.remove_prefix(at + kCut.size());
  }
  parts.push_back(input);
  return parts;
}

}  // namespace trainmouse::fuzz
