#include "recording/recording_tap.hpp"

namespace trainmouse::recording {

RecordingTap::RecordingTap(std::unique_ptr<CameraSource> inner,
                           std::shared_ptr<RecordingWriter> writer, RecordCamera camera)
    : inner_(std::move(inner)), writer_(std::move(writer)), camera_(camera) {}

GrabResult RecordingTap::grab(CameraFrame& into, std::int64_t timeout_ns) {
  const GrabResult g = inner_->grab(into, timeout_ns);
  if (g == GrabResult::frame)
    writer_->submit(camera_, into, &into == scratch_ ? FrameStatus::loop_dropped : FrameStatus::ok);
  return g;
}

}  // namespace trainmouse::recording
