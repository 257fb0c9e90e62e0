#include "core/logging.hpp"

#include <fmt/format.h>
#include <spdlog/sinks/stdout_color_sinks.h>
#include <spdlog/sinks/systemd_sink.h>
#include <sys/stat.h>

#include <algorithm>
#include <charconv>
#include <cstdlib>
#include <cstring>
#include <map>
#include <mutex>
#include <optional>
#include <span>
#include <system_error>

#include "core/text.hpp"

namespace trainmouse {

namespace {

constexpr const char* kPattern = "[%H:%M:%S.%e] [%n] [%l] %v";

struct Settings {
  spdlog::level::level_enum default_level = spdlog::level::info;
  std::map<std::string, spdlog::level::level_enum, std::less<>> categories;

  spdlog::level::level_enum levelOf(std::string_view category) const {
    const auto it = categories.find(category);
    return it == categories.end() ? default_level : it->second;
  }
};

// Guards the settings and the creation of loggers (so that two threads asking for the same new
// category do not both try to register it).
std::mutex& mutex() {
  static std::mutex m;
  return m;
}

Settings& settings() {
  static Settings s;
  return s;
}

std::optional<spdlog::level::level_enum> parseLevel(std::string_view s) {
  if (s == "trace") return spdlog::level::trace;
  if (s == "debug") return spdlog::level::debug;
  if (s == "info") return spdlog::level::info;
  if (s == "warn") return spdlog::level::warn;
  if (s == "error") return spdlog::level::err;
  if (s == "off") return spdlog::level::off;
  return std::nullopt;
}

bool isCategory(std::string_view s) {
  const auto& c = LoggingConfig::kCategories;
  return std::find(c.begin(), c.end(), s) != c.end();
}

std::string_view trim(std::string_view s) {
  while (!s.empty() && (s.front() == ' ' || s.front() == '\t')) s.remove_prefix(1);
  while (!s.empty() && (s.back() == ' ' || s.back() == '\t')) s.remove_suffix(1);
  return s;
}

std::string unknownLevel(std::string_view where, std::string_view level) {
  return fmt::format("{}: unknown level '{}' (expected one of {})", where, level,
                     joinList(LoggingConfig::kLevels));
}

std::string unknownCategory(std::string_view where, std::string_view category) {
  return fmt::format("{}: unknown category '{}' (expected one of {})", where, category,
                     joinList(LoggingConfig::kCategories));
}

Expected<Settings> buildSettings(const LoggingConfig& config, std::string_view command_line) {
  Settings s;
  const auto level = parseLevel(config.level);
  if (!level) return fail(unknownLevel("logging.level", config.level));
  s.default_level = *level;
  for (const auto& [category, text] : config.categories) {
    if (!isCategory(category)) return fail(unknownCategory("logging.categories", category));
    const auto l = parseLevel(text);
    if (!l) return fail(unknownLevel(fmt::format("logging.categories.{}", category), text));
    s.categories[category] = *l;
  }

  // The command line on top, entry by entry (a later entry wins over an earlier one).
  if (trim(command_line).empty()) return s;
  std::string_view rest = command_line;
  while (true) {
    const auto comma = rest.find(',');
    const std::string_view entry = trim(rest.substr(0, comma));
    if (entry.empty()) return fail(fmt::format("--log-level: empty entry in '{}'", command_line));
    const auto eq = entry.find('=');
    if (eq == std::string_view::npos) {
      // A bare level is the default for every category without a level of its own.
      const auto l = parseLevel(entry);
      if (!l) return fail(unknownLevel("--log-level", entry));
      s.default_level = *l;
    } else {
      const std::string_view category = trim(entry.substr(0, eq));
      const std::string_view text = trim(entry.substr(eq + 1));
      if (!isCategory(category)) return fail(unknownCategory("--log-level", category));
      const auto l = parseLevel(text);
      if (!l) return fail(unknownLevel("--log-level", text));
      s.categories[std::string(category)] = *l;
    }
    if (comma == std::string_view::npos) break;
    rest = rest.substr(comma + 1);
  }
  return s;
}

// systemd sets JOURNAL_STREAM to "device:inode" of the stream it connected to stderr: when
// stderr is still that stream, log to the journal directly, with priorities and the category
// as SYSLOG_IDENTIFIER-independent field, instead of as plain text lines.
bool stderrIsTheJournal() {
  // NOLINTNEXTLINE(concurrency-mt-unsafe): read at start-up, before any thread exists
  const char* js = std::getenv("JOURNAL_STREAM");
  if (!js) return false;
  // "dev:ino", both decimal, nothing else (from_chars reports what sscanf would not).
  const char* const end = js + std::strlen(js);
  const char* const colon = std::find(js, end, ':');
  if (colon == end) return false;
  unsigned long long dev = 0, ino = 0;
  const auto [dev_end, dev_error] = std::from_chars(js, colon, dev);
  if (dev_error != std::errc{} || dev_end != colon) return false;
  const auto [ino_end, ino_error] = std::from_chars(colon + 1, end, ino);
  if (ino_error != std::errc{} || ino_end != end) return false;
  struct stat st {};
  if (fstat(2, &st) != 0) return false;
  return static_cast<unsigned long long>(st.st_dev) == dev &&
         static_cast<unsigned long long>(st.st_ino) == ino;
}

spdlog::sink_ptr sharedSink() {
  static const spdlog::sink_ptr sink = []() -> spdlog::sink_ptr {
    if (stderrIsTheJournal()) {
      auto journal = std::make_shared<spdlog::sinks::systemd_sink_mt>("trainmouse");
      journal->set_pattern("[%n] %v");
      return journal;
    }
    auto console = std::make_shared<spdlog::sinks::stderr_color_sink_mt>();
    console->set_pattern(kPattern);
    return console;
  }();
  return sink;
}

}  // namespace

std::shared_ptr<spdlog::logger> logger(std::string_view category) {
  const std::string name(category);
  if (auto existing = spdlog::get(name)) return existing;
  std::lock_guard lock(mutex());
  if (auto existing = spdlog::get(name)) return existing;
  // Built, levelled and formatted before it is registered, so that no other thread can see it
  // with the wrong level.
  auto log = std::make_shared<spdlog::logger>(name, sharedSink());
  log->set_level(settings().levelOf(name));
  try {
    spdlog::register_logger(log);
  } catch (const spdlog::spdlog_ex&) {
    // Registered meanwhile by code that does not go through this function.
    if (auto existing = spdlog::get(name)) return existing;
    throw;
  }
  return log;
}

Expected<void> configureLogging(const LoggingConfig& config, std::string_view command_line) {
  auto built = buildSettings(config, command_line);
  if (!built) return std::unexpected(built.error());
  std::lock_guard lock(mutex());
  settings() = std::move(*built);
  const Settings& s = settings();
  spdlog::apply_all(
      [&s](const std::shared_ptr<spdlog::logger>& log) { log->set_level(s.levelOf(log->name())); });
  return {};
}

}  // namespace trainmouse
