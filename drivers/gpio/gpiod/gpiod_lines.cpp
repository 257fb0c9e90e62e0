#include "gpio/gpiod/gpiod_lines.hpp"

#include <fmt/format.h>
#include <gpiod.h>

#include <algorithm>
#include <array>
#include <cerrno>
#include <cstring>
#include <ctime>
#include <filesystem>
#include <string_view>
#include <vector>

#include "core/logging.hpp"

namespace trainmouse {

namespace gpiod_handles {
void ChipCloser::operator()(gpiod_chip* chip) const noexcept {
  gpiod_chip_close(chip);
}
void LineReleaser::operator()(gpiod_line* line) const noexcept {
  gpiod_line_release(line);
}
}  // namespace gpiod_handles

namespace {

using gpiod_handles::RequestedLine;
using gpiod_handles::UniqueChip;

// The kernel keeps at most GPIO_MAX_NAME_SIZE - 1 characters of a consumer name.
constexpr std::size_t kMaxConsumerLength = 31;
// Longer than any exposure: a longer "pulse" is a caller's unit mistake (us for ns).
constexpr std::int64_t kMaxPulseNs = 1'000'000'000;
// Events read per round and rounds per readInput(): the kernel queues 16 events per line, so
// this drains it, and a line that bounces faster than we read cannot hold us in the loop.
constexpr unsigned kEventsPerRead = 16;
constexpr int kMaxEventReads = 4;

const char* errorText(int err) noexcept {
  const char* text = strerrordesc_np(err);
  return text != nullptr ? text : "unknown error";
}

// The GPIO chips under /dev, for the message when the configured one is not there.
std::string chipsPresent() {
  std::vector<std::string> names;
  std::error_code ec;
  for (std::filesystem::directory_iterator it("/dev", ec), end; !ec && it != end;
       it.increment(ec)) {
    std::string name = it->path().filename().string();
    if (name.starts_with("gpiochip")) names.push_back(std::move(name));
  }
  if (names.empty()) return "none";
  std::sort(names.begin(), names.end());
  return fmt::format("{}", fmt::join(names, ", "));
}

Expected<UniqueChip> openChip(const std::string& chip) {
  if (chip.empty())
    return fail("gpio.chip: empty; name the GPIO chip (gpiochip0, /dev/gpiochip0 or its label)");
  errno = 0;
  UniqueChip handle(gpiod_chip_open_lookup(chip.c_str()));
  if (handle) return handle;
  const int err = errno;
  switch (err) {
    case ENOENT:
      return fail(fmt::format(
          "gpio.chip: no GPIO chip '{}' (looked up as a number, a label, a name under /dev and a "
          "path under /dev); GPIO chips here: {}",
          chip, chipsPresent()));
    case EACCES:
    case EPERM:
      return fail(fmt::format(
          "gpio.chip: GPIO chip '{}': {}; the daemon's user needs read-write access to the "
          "chip (group gpio with the udev rule of systemd/README.md)",
          chip, errorText(err)));
    case ENOTTY:
    case ENODEV:
      return fail(fmt::format("gpio.chip: '{}' is not a GPIO chip character device ({})", chip,
                              errorText(err)));
    default:
      return fail(fmt::format("gpio.chip: cannot open GPIO chip '{}': {}", chip,
                              err != 0 ? errorText(err) : "not found"));
  }
}

// "line 5 ('POS_VALID') of gpiochip0", or without the name for an unnamed line.
std::string describeLine(gpiod_line* line, const std::string& chip_name) {
  const char* name = gpiod_line_name(line);
  if (name == nullptr || *name == '\0')
    return fmt::format("line {} of {}", gpiod_line_offset(line), chip_name);
  return fmt::format("line {} ('{}') of {}", gpiod_line_offset(line), name, chip_name);
}

struct LineRole {
  const char* key;
  const GpioLine* spec;
  bool output;
  bool active_low;
  gpiod_line* line = nullptr;  // resolved, not yet requested
};

Expected<gpiod_line*> findLine(gpiod_chip* chip, const std::string& chip_name,
                               const LineRole& role) {
  const unsigned num_lines = gpiod_chip_num_lines(chip);
  const GpioLine& spec = *role.spec;
  if (spec.name.empty()) {
    if (static_cast<unsigned>(spec.offset) >= num_lines)
      return fail(fmt::format("gpio.{}: offset {} is beyond {} ({} lines, offsets 0 .. {})",
                              role.key, spec.offset, chip_name, num_lines,
                              static_cast<int>(num_lines) - 1));
    errno = 0;
    gpiod_line* line = gpiod_chip_get_line(chip, static_cast<unsigned>(spec.offset));
    if (line == nullptr)
      return fail(fmt::format("gpio.{}: reading line {} of {} failed: {}", role.key, spec.offset,
                              chip_name, errorText(errno)));
    return line;
  }

  errno = 0;
  gpiod_line* line = gpiod_chip_find_line(chip, spec.name.c_str());
  if (line == nullptr) {
    const int err = errno;
    if (err == ENOENT)
      return fail(fmt::format("gpio.{}: no line named '{}' on {} ({} lines)", role.key, spec.name,
                              chip_name, num_lines));
    return fail(fmt::format("gpio.{}: reading the lines of {} to find '{}' failed: {}", role.key,
                            chip_name, spec.name, errorText(err)));
  }
  // Line names need not be unique; gpiod_chip_find_line takes the first. Wiring the daemon to
  // whichever comes first would be a silent guess.
  std::vector<unsigned> same_name{gpiod_line_offset(line)};
  for (unsigned offset = same_name.front() + 1; offset < num_lines; ++offset) {
    gpiod_line* other = gpiod_chip_get_line(chip, offset);
    const char* other_name = other != nullptr ? gpiod_line_name(other) : nullptr;
    if (other_name != nullptr && spec.name == other_name) same_name.push_back(offset);
  }
  if (same_name.size() > 1)
    return fail(fmt::format("gpio.{}: {} lines are named '{}' on {} (offsets {}); give the offset",
                            role.key, same_name.size(), spec.name, chip_name,
                            fmt::join(same_name, ", ")));
  return line;
}

Expected<RequestedLine> requestLine(const LineRole& role, const std::string& chip_name,
                                    const std::string& consumer) {
  const gpiod_line_request_config request{
      consumer.c_str(),
      role.output ? GPIOD_LINE_REQUEST_DIRECTION_OUTPUT : GPIOD_LINE_REQUEST_EVENT_BOTH_EDGES,
      role.active_low ? GPIOD_LINE_REQUEST_FLAG_ACTIVE_LOW : 0};
  // 0 is the logical inactive level: low, or high for an active-low line.
  if (gpiod_line_request(role.line, &request, 0) == 0) return RequestedLine(role.line);
  const int err = errno;
  if (err == EBUSY) {
    // Taken between the check in open() and now: name the taker as it is now.
    gpiod_line_update(role.line);
    const char* holder = gpiod_line_consumer(role.line);
    return fail(fmt::format("gpio.{}: {} is used by '{}'", role.key,
                            describeLine(role.line, chip_name), holder != nullptr ? holder : "?"));
  }
  return fail(fmt::format("gpio.{}: requesting {} as {} failed: {}", role.key,
                          describeLine(role.line, chip_name),
                          role.output ? "an output" : "an input with edge events", errorText(err)));
}

}  // namespace

Expected<std::unique_ptr<GpiodLines>> GpiodLines::open(const GpioConfig& config,
                                                       std::string consumer) {
  if (consumer.empty() || consumer.size() > kMaxConsumerLength)
    return fail(fmt::format("gpio: consumer name '{}' must have 1 .. {} characters", consumer,
                            kMaxConsumerLength));
  auto chip = openChip(config.chip);
  if (!chip) return std::unexpected(chip.error());

  std::unique_ptr<GpiodLines> io(new GpiodLines());
  io->chip_ = std::move(*chip);
  io->chip_name_ = gpiod_chip_name(io->chip_.get());
  const std::string& chip_name = io->chip_name_;

  std::array<LineRole, 4> roles{{{"valid_line", &config.valid, true, config.valid_active_low},
                                 {"illuminator_line", &config.illuminator, true, false},
                                 {"trigger_line", &config.trigger, true, false},
                                 {"input_line", &config.input, false, config.input_active_low}}};
  std::array<Line*, 4> targets{&io->valid_, &io->illuminator_, &io->trigger_, &io->input_};

  // Resolve every line before requesting any, so that a config error leaves no line driven.
  for (std::size_t i = 0; i < roles.size(); ++i) {
    LineRole& role = roles[i];
    if (!role.spec->used()) continue;
    auto line = findLine(io->chip_.get(), chip_name, role);
    if (!line) return std::unexpected(line.error());
    role.line = *line;
    for (std::size_t j = 0; j < i; ++j)
      if (roles[j].line != nullptr &&
          gpiod_line_offset(roles[j].line) == gpiod_line_offset(role.line))
        return fail(fmt::format("gpio.{}: {} is already gpio.{}", role.key,
                                describeLine(role.line, chip_name), roles[j].key));
    if (gpiod_line_is_used(role.line)) {
      const char* holder = gpiod_line_consumer(role.line);
      if (holder != nullptr && *holder != '\0')
        return fail(fmt::format("gpio.{}: {} is used by '{}'", role.key,
                                describeLine(role.line, chip_name), holder));
      return fail(fmt::format("gpio.{}: {} is used (by the kernel, or a consumer without a name)",
                              role.key, describeLine(role.line, chip_name)));
    }
  }
  for (std::size_t i = 0; i < roles.size(); ++i) {
    if (roles[i].line == nullptr) continue;
    auto requested = requestLine(roles[i], chip_name, consumer);
    if (!requested) return std::unexpected(requested.error());
    targets[i]->offset = static_cast<int>(gpiod_line_offset(roles[i].line));
    targets[i]->line = std::move(*requested);
    targets[i]->key = roles[i].key;
  }

  io->snapshot_.last_error.reserve(kErrorCapacity);
  logger("gpio")->info("{} ('{}'): trigger {}, illuminator {}, valid {}{}, input {}{} ({})",
                       chip_name, gpiod_chip_label(io->chip_.get()), io->trigger_.offset,
                       io->illuminator_.offset, io->valid_.offset,
                       config.valid_active_low ? " active-low" : "", io->input_.offset,
                       config.input_active_low ? " active-low" : "", config.input_meaning);
  return io;
}

GpiodLines::~GpiodLines() {
  releaseSafe();
}

void GpiodLines::recordError(const Line& line, const char* what, int err) noexcept {
  if (error_busy_.test_and_set(std::memory_order_acquire)) return;
  try {
    const auto written =
        fmt::format_to_n(error_text_, kErrorCapacity - 1, "gpio.{} (line {} of {}): {}: {}",
                         line.key, line.offset, chip_name_, what, errorText(err));
    error_length_ = std::min(written.size, kErrorCapacity - 1);
  } catch (...) {
    error_length_ = 0;
  }
  error_busy_.clear(std::memory_order_release);
}

int GpiodLines::set(const Line& line, int value, const char* what) noexcept {
  if (gpiod_line_set_value(line.line.get(), value) == 0) return 0;
  const int err = errno;
  write_errors_.fetch_add(1, std::memory_order_relaxed);
  recordError(line, what, err);
  return err;
}

Expected<void> GpiodLines::write(const Line& line, int value, const char* what) {
  const int err = set(line, value, what);
  if (err == 0) return {};
  return fail(fmt::format("gpio.{} (line {} of {}): {}: {}", line.key, line.offset, chip_name_,
                          what, errorText(err)));
}

Expected<void> GpiodLines::pulseTrigger(std::int64_t pulse_ns) {
  if (!hasTrigger()) return fail("gpio.trigger_line is unused: no trigger pulse");
  if (pulse_ns <= 0 || pulse_ns > kMaxPulseNs)
    return fail(fmt::format("gpio.trigger_line: a pulse of {} ns is outside 1 .. {} ns", pulse_ns,
                            kMaxPulseNs));
  if (auto high = write(trigger_, 1, "setting the trigger high"); !high) return high;
  timespec end{};
  clock_gettime(CLOCK_MONOTONIC, &end);
  const std::int64_t end_ns = end.tv_nsec + pulse_ns;
  end.tv_sec += static_cast<time_t>(end_ns / 1'000'000'000);
  end.tv_nsec = static_cast<long>(end_ns % 1'000'000'000);
  while (clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, &end, nullptr) == EINTR) {
  }
  // A trigger left high would hold the camera's exposure open: try once more before giving up.
  if (set(trigger_, 0, "setting the trigger low") != 0) {
    if (auto low = write(trigger_, 0, "setting the trigger low (second try)"); !low) return low;
  }
  trigger_pulses_.fetch_add(1, std::memory_order_relaxed);
  return {};
}

Expected<void> GpiodLines::setIlluminator(bool on) {
  if (!hasIlluminator()) return fail("gpio.illuminator_line is unused");
  return write(illuminator_, on ? 1 : 0,
               on ? "switching the illuminator on" : "switching the illuminator off");
}

Expected<void> GpiodLines::setValid(bool valid) {
  if (!hasValid()) return fail("gpio.valid_line is unused");
  return write(valid_, valid ? 1 : 0, valid ? "setting valid" : "clearing valid");
}

Expected<std::optional<bool>> GpiodLines::readInput() {
  if (!hasInput()) return std::optional<bool>{};
  gpiod_line* line = input_.line.get();
  for (int read = 0; read < kMaxEventReads; ++read) {
    const timespec no_wait{0, 0};
    const int ready = gpiod_line_event_wait(line, &no_wait);
    if (ready == 0) break;
    std::array<gpiod_line_event, kEventsPerRead> events;
    const int count =
        ready > 0 ? gpiod_line_event_read_multiple(line, events.data(), kEventsPerRead) : -1;
    if (count < 0) {
      const int err = errno;
      recordError(input_, "reading the edge events", err);
      return fail(fmt::format("gpio.input_line (line {} of {}): reading the edge events: {}",
                              input_.offset, chip_name_, errorText(err)));
    }
    input_edges_.fetch_add(static_cast<std::uint64_t>(count), std::memory_order_relaxed);
    if (static_cast<unsigned>(count) < kEventsPerRead) break;
  }
  const int value = gpiod_line_get_value(line);
  if (value < 0) {
    const int err = errno;
    recordError(input_, "reading the level", err);
    return fail(fmt::format("gpio.input_line (line {} of {}): reading the level: {}", input_.offset,
                            chip_name_, errorText(err)));
  }
  return std::optional<bool>{value == 1};
}

void GpiodLines::releaseSafe() noexcept {
  if (hasValid()) set(valid_, 0, "clearing valid for the safe state");
  if (hasIlluminator()) set(illuminator_, 0, "switching the illuminator off for the safe state");
  if (hasTrigger()) set(trigger_, 0, "setting the trigger low for the safe state");
}

const DigitalIoStatus& GpiodLines::status() const {
  snapshot_.trigger_pulses = trigger_pulses_.load(std::memory_order_relaxed);
  snapshot_.write_errors = write_errors_.load(std::memory_order_relaxed);
  snapshot_.input_edges = input_edges_.load(std::memory_order_relaxed);
  if (!error_busy_.test_and_set(std::memory_order_acquire)) {
    snapshot_.last_error.assign(error_text_, error_length_);
    error_busy_.clear(std::memory_order_release);
  }
  return snapshot_;
}

}  // namespace trainmouse
