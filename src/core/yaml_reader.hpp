#pragma once
// Validating walk over a YAML document. Every key that is read is marked; finish() reports any
// key that nobody read, so a typo never falls back silently to a default. Every error names
// file, line and key path:  config/trainmouse.yaml:42: cameras.track.mount.height_m: must be > 0,
// got -2.6
// Errors are thrown as YamlError: loading happens at start-up only, and the loaders turn it
// into an Expected at their boundary.
#include <yaml-cpp/yaml.h>

#include <array>
#include <cstdint>
#include <initializer_list>
#include <limits>
#include <memory>
#include <optional>
#include <set>
#include <span>
#include <stdexcept>
#include <string>
#include <string_view>
#include <vector>

#include "core/geometry.hpp"

namespace trainmouse {

class YamlError : public std::runtime_error {
 public:
  using std::runtime_error::runtime_error;
};

// Allowed interval of a number; the message says it in the user's terms ("must be > 0").
struct Range {
  double min = -std::numeric_limits<double>::infinity();
  double max = std::numeric_limits<double>::infinity();
  bool min_open = false;
  bool max_open = false;

  static Range any() { return {}; }
  static Range positive() { return {0.0, std::numeric_limits<double>::infinity(), true, false}; }
  static Range nonNegative() {
    return {0.0, std::numeric_limits<double>::infinity(), false, false};
  }
  static Range closed(double lo, double hi) { return {lo, hi, false, false}; }
  static Range atLeast(double lo) {
    return {lo, std::numeric_limits<double>::infinity(), false, false};
  }
  static Range above(double lo) {
    return {lo, std::numeric_limits<double>::infinity(), true, false};
  }

  bool contains(double v) const;
  std::string describe() const;  // "must be > 0", "must be in [0, 1]"
};

class YamlMap {
 public:
  // Parses a whole file; throws YamlError naming the file on I/O or syntax errors.
  static YamlMap loadFile(const std::string& file);
  // A document already parsed (e.g. from a string in a test); `file` is used in messages.
  static YamlMap fromNode(const YAML::Node& node, std::string file, std::string path = "");

  const std::string& file() const { return *file_; }
  const std::string& path() const { return path_; }
  int line() const;  // 1-based line of this map

  bool has(std::string_view key) const;

  YamlMap map(std::string_view key);
  std::optional<YamlMap> optionalMap(std::string_view key);
  // An optional section: the map when present, else an empty map with the same path, so that
  // the reading code and its messages stay the same (every value then takes its default).
  YamlMap section(std::string_view key);

  double number(std::string_view key, const Range& range = Range::any());
  double number(std::string_view key, double fallback, const Range& range = Range::any());
  std::int64_t integer(std::string_view key, const Range& range = Range::any());
  std::int64_t integer(std::string_view key, std::int64_t fallback,
                       const Range& range = Range::any());
  bool boolean(std::string_view key);
  bool boolean(std::string_view key, bool fallback);
  std::string string(std::string_view key);
  std::string string(std::string_view key, std::string fallback);
  std::string choice(std::string_view key, std::span<const std::string_view> allowed);
  std::string choice(std::string_view key, std::span<const std::string_view> allowed,
                     std::string fallback);
  std::string choice(std::string_view key, std::initializer_list<std::string_view> allowed) {
    return choice(key, std::span<const std::string_view>(allowed.begin(), allowed.size()));
  }
  std::string choice(std::string_view key, std::initializer_list<std::string_view> allowed,
                     std::string fallback) {
    return choice(key, std::span<const std::string_view>(allowed.begin(), allowed.size()),
                  std::move(fallback));
  }
  // A list of exactly n numbers (n == 0: any length, at least one).
  std::vector<double> numbers(std::string_view key, std::size_t n,
                              const Range& range = Range::any());
  std::vector<std::string> strings(std::string_view key);

  // Raises an error about `key` (at its line when present, else at this map's line).
  [[noreturn]] void fail(std::string_view key, std::string_view message) const;
  // Raises an error about this map as a whole.
  [[noreturn]] void failHere(std::string_view message) const;

  // Every key present but never read is an error ("unknown key"). Call after reading a map.
  void finish() const;

  // Keys in document order (for maps whose keys are data, e.g. per-category log levels).
  std::vector<std::string> keys();

 private:
  YamlMap(const YAML::Node& node, std::shared_ptr<const std::string> file, std::string path);
  YAML::Node value(std::string_view key) const;  // marks the key as read; throws when missing
  std::string childPath(std::string_view key) const;
  int lineOf(std::string_view key) const;
  [[noreturn]] void failAt(int line, const std::string& path, std::string_view message) const;
  double toNumber(std::string_view key, const YAML::Node& n, const Range& range) const;

  YAML::Node node_;
  std::shared_ptr<const std::string> file_;
  std::string path_;
  std::shared_ptr<std::set<std::string, std::less<>>> read_;
};

// cameras.<name> style block shared by the config and sequence.yaml:
// width, height, bit_depth, K, distortion, mount{x_m,y_m,height_m,pitch_rad,roll_rad,yaw_rad}.
// Reads those keys from `m` (other keys of m are left for the caller) and checks them.
CameraModel readCameraModel(YamlMap& m);
Mount readMount(YamlMap m);
// Writes the same block (used by the sequence writer).
void emitCameraModel(YAML::Emitter& out, const CameraModel& cam);

}  // namespace trainmouse
