#include "camera/replay/recording_source.hpp"

#include <fmt/format.h>

#include <cmath>

#include "core/logging.hpp"
#include "core/monotonic_clock.hpp"

namespace trainmouse::replay {

using recording::FrameStatus;
using recording::RecordCamera;

Expected<std::unique_ptr<RecordingSource>> RecordingSource::open(const std::filesystem::path& dir,
                                                                 RecordCamera camera,
                                                                 const CameraConfig& config,
                                                                 double rate, std::string role) {
  auto reader = recording::RecordingReader::open(dir);
  if (!reader) return fail(fmt::format("{} (replay): {}", role, reader.error().message));
  auto log = logger("camera");
  for (const auto& p : reader->problems())
    log->warn("{} (replay): {}: byte {}: {}", role, reader->name(), p.offset, p.what);
  if (!reader->endNote().empty())
    log->warn("{} (replay): {}: {}", role, reader->name(), reader->endNote());
  const auto& frames = reader->frames(camera);
  if (frames.empty())
    return fail(fmt::format("{} (replay {}): no {} frames", role, dir.string(),
                            recording::cameraName(camera)));
  const auto& h = frames.front().header;
  if (h.width != config.model.width || h.height != config.model.height ||
      h.bit_depth != config.model.bit_depth)
    return fail(fmt::format(
        "{} (replay {}): the recording's frames are {}x{} at {} bits, the config says {}x{} at "
        "{} bits",
        role, dir.string(), h.width, h.height, h.bit_depth, config.model.width, config.model.height,
        config.model.bit_depth));
  if (!(rate >= 0.0) || !std::isfinite(rate))
    return fail(fmt::format("{} (replay): rate must be >= 0, got {}", role, rate));
  return std::unique_ptr<RecordingSource>(
      new RecordingSource(std::move(*reader), camera, config, rate, std::move(role)));
}

RecordingSource::RecordingSource(recording::RecordingReader reader, RecordCamera camera,
                                 const CameraConfig& config, double rate, std::string role)
    : reader_(std::move(reader)),
      camera_(camera),
      config_(config),
      rate_(rate),
      role_(std::move(role)),
      name_(fmt::format("replay {}", reader_.name())) {
  ahead_.create(config_.model.height, config_.model.width,
                config_.model.bit_depth <= 8 ? CV_8UC1 : CV_16UC1);
}

Expected<void> RecordingSource::start() {
  // A replay is never lost, so start() after stop() carries on where it was.
  if (!started_) {
    started_ = true;
    start_host_ns_ = monotonicNs();
    for (const auto& f : reader_.frames(camera_))
      if (f.header.status == FrameStatus::ok) {
        first_t_ns_ = f.header.capture_ns;
        break;
      }
  }
  return {};
}

GrabResult RecordingSource::grab(CameraFrame& into, std::int64_t timeout_ns) {
  const auto& frames = reader_.frames(camera_);
  while (next_ < frames.size() && frames[next_].header.status == FrameStatus::loop_dropped) {
    // The camera delivered it: not a camera drop (the live run counted it as a pool drop).
    last_sequence_ = frames[next_].header.sequence;
    ++loop_dropped_;
    ++next_;
  }
  if (next_ >= frames.size()) return GrabResult::end_of_stream;
  const recording::FrameRecord& f = frames[next_];
  if (!ahead_ok_) {
    if (auto r = reader_.readFrame(f, ahead_); !r) {
      last_error_ = r.error().message;
      logger("camera")->warn("{}: {}: skipped", role_, last_error_);
      ++counters_.incomplete;
      ++next_;
      return GrabResult::timeout;
    }
    ahead_ok_ = true;
  }
  if (rate_ > 0.0) {
    const auto due =
        start_host_ns_ + static_cast<std::int64_t>(std::llround(
                             static_cast<double>(f.header.capture_ns - first_t_ns_) / rate_));
    const std::int64_t now = monotonicNs();
    if (due - now > timeout_ns) {
      sleepUntilMonotonicNs(now + timeout_ns);
      ++counters_.timeouts;
      return GrabResult::timeout;
    }
    sleepUntilMonotonicNs(due);
  }
  ahead_.copyTo(into.image);
  ahead_ok_ = false;
  into.meta.sequence = f.header.sequence;
  into.meta.capture_ns = f.header.capture_ns;
  into.meta.host_ns = monotonicNs();
  into.meta.exposure_us = f.header.exposure_us;
  into.meta.gain_db = f.header.gain_db;
  into.meta.format = f.header.wire;
  into.meta.capture_clock_monotonic = false;
  if (last_sequence_ >= 0 && f.header.sequence > last_sequence_ + 1)
    counters_.dropped += static_cast<std::uint64_t>(f.header.sequence - last_sequence_ - 1);
  last_sequence_ = f.header.sequence;
  ++next_;
  ++counters_.frames;
  return GrabResult::frame;
}

}  // namespace trainmouse::replay
