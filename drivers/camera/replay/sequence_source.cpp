#include "camera/replay/sequence_source.hpp"

#include <fmt/format.h>

#include <algorithm>
#include <cmath>

#include "core/monotonic_clock.hpp"

namespace trainmouse::replay {

Expected<std::unique_ptr<SequenceSource>> SequenceSource::open(const std::filesystem::path& dir,
                                                               SequenceCamera camera,
                                                               const CameraConfig& config,
                                                               double rate, std::string role) {
  auto reader = SequenceReader::open(dir);
  if (!reader) return fail(fmt::format("{} (replay): {}", role, reader.error().message));
  const bool tags = camera == SequenceCamera::Tags;
  const std::optional<CameraModel> model =
      tags ? reader->info().tags : std::optional<CameraModel>(reader->info().track);
  if (!model)
    return fail(fmt::format("{} (replay {}): the sequence has no tag camera", role, dir.string()));
  if (model->width != config.model.width || model->height != config.model.height ||
      model->bit_depth != config.model.bit_depth)
    return fail(fmt::format(
        "{} (replay {}): the sequence's frames are {}x{} at {} bits, the config says {}x{} at {} "
        "bits",
        role, dir.string(), model->width, model->height, model->bit_depth, config.model.width,
        config.model.height, config.model.bit_depth));
  if (reader->frames(camera).empty())
    return fail(fmt::format("{} (replay {}): no frames", role, dir.string()));
  if (!(rate >= 0.0) || !std::isfinite(rate))
    return fail(fmt::format("{} (replay): rate must be >= 0, got {}", role, rate));
  return std::unique_ptr<SequenceSource>(
      new SequenceSource(std::move(*reader), camera, config, rate, std::move(role)));
}

SequenceSource::SequenceSource(SequenceReader reader, SequenceCamera camera,
                               const CameraConfig& config, double rate, std::string role)
    : reader_(std::move(reader)),
      camera_(camera),
      config_(config),
      rate_(rate),
      role_(std::move(role)),
      name_(fmt::format("replay {}", reader_.directory().string())) {}

Expected<void> SequenceSource::start() {
  // A replay is never lost, so start() after stop() carries on where it was.
  if (!started_) {
    started_ = true;
    start_host_ns_ = monotonicNs();
    first_t_ns_ = reader_.frames(camera_).front().t_ns;
  }
  return {};
}

GrabResult SequenceSource::grab(CameraFrame& into, std::int64_t timeout_ns) {
  const auto& entries = reader_.frames(camera_);
  if (next_ >= entries.size()) return GrabResult::end_of_stream;
  const FrameEntry& e = entries[next_];
  if (!decoded_) {
    auto image = reader_.readFrame(camera_, next_);
    if (!image) {
      // A damaged PNG in a recording: skip it as a camera would a damaged frame.
      last_error_ = image.error().message;
      ++counters_.incomplete;
      ++next_;
      return GrabResult::timeout;
    }
    decoded_ = std::move(*image);
  }
  if (rate_ > 0.0) {
    const auto due =
        start_host_ns_ +
        static_cast<std::int64_t>(std::llround(static_cast<double>(e.t_ns - first_t_ns_) / rate_));
    const std::int64_t now = monotonicNs();
    if (due - now > timeout_ns) {
      sleepUntilMonotonicNs(now + timeout_ns);
      ++counters_.timeouts;
      return GrabResult::timeout;
    }
    sleepUntilMonotonicNs(due);
  }
  decoded_->copyTo(into.image);
  into.meta.sequence = e.frame;
  into.meta.capture_ns = e.t_ns;
  into.meta.host_ns = monotonicNs();
  into.meta.exposure_us = e.exposure_us.value_or(config_.exposure_us);
  into.meta.gain_db = e.gain_db.value_or(config_.gain_db);
  into.meta.format = unpackedFormatFor(config_.model.bit_depth).value_or(PixelFormat::mono16);
  into.meta.capture_clock_monotonic = false;
  decoded_.reset();
  if (next_ > 0 && e.frame > entries[next_ - 1].frame + 1)
    counters_.dropped += static_cast<std::uint64_t>(e.frame - entries[next_ - 1].frame - 1);
  ++next_;
  ++counters_.frames;
  return GrabResult::frame;
}

}  // namespace trainmouse::replay
