#pragma once
// A camera source that records what another delivers: every good frame goes to the
// RecordingWriter on its way to the loop, marked loop_dropped when the acquisition grabbed it
// into its scratch frame (the loop's pool was full, so the live run never processed it). The
// copy into a preallocated slot is the only cost on the camera's thread; a full recorder drops
// the recording's copy, never the camera's frame.
#include <memory>
#include <string>

#include "core/camera_source.hpp"
#include "recording/recording_writer.hpp"

namespace trainmouse::recording {

class RecordingTap final : public CameraSource {
 public:
  RecordingTap(std::unique_ptr<CameraSource> inner, std::shared_ptr<RecordingWriter> writer,
               RecordCamera camera);

  // The frame the acquisition grabs into when the loop has no room (FrameChannel::scratch()).
  // Only compared with, never dereferenced; set before the acquisition thread starts.
  void setDropTarget(const CameraFrame* scratch) { scratch_ = scratch; }

  const std::string& name() const override { return inner_->name(); }
  Expected<void> start() override { return inner_->start(); }
  void stop() noexcept override { inner_->stop(); }
  GrabResult grab(CameraFrame& into, std::int64_t timeout_ns) override;
  const CameraCounters& counters() const override { return inner_->counters(); }
  const std::string& lastError() const override { return inner_->lastError(); }

  const CameraSource& inner() const { return *inner_; }

 private:
  std::unique_ptr<CameraSource> inner_;
  std::shared_ptr<RecordingWriter> writer_;
  RecordCamera camera_;
  const CameraFrame* scratch_ = nullptr;
};

}  // namespace trainmouse::recording
