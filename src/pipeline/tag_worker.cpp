#include "pipeline/tag_worker.hpp"

#include <array>

#include "core/logging.hpp"

namespace trainmouse::pipeline {

TagWorker::TagWorker(FrameChannel& frames, TagFixEstimator& estimator, ThreadSettings thread,
                     std::size_t fix_ring)
    : frames_in_(frames), estimator_(estimator), thread_settings_(thread), fixes_(fix_ring) {}

TagWorker::~TagWorker() {
  stop();
}

void TagWorker::start() {
  thread_ = std::jthread([this](const std::stop_token& st) { run(st); });
}

void TagWorker::stop() {
  if (thread_.joinable()) {
    thread_.request_stop();
    thread_.join();
  }
}

void TagWorker::run(const std::stop_token& stop) {
  if (const std::string problem = applyToCurrentThread(thread_settings_); !problem.empty()) {
    realtime_ok_.store(false, std::memory_order_release);
    logger("pipeline")
        ->warn("tag thread: running without the configured real-time settings: {}", problem);
  }
  std::array<fusion::PositionFix, 16> found{};
  while (!stop.stop_requested()) {
    CameraFrame* frame = frames_in_.pop(50'000'000);
    if (!frame) {
      if (frames_in_.closed()) break;
      continue;
    }
    const std::size_t n = estimator_.estimate(*frame, found);
    for (std::size_t i = 0; i < n && i < found.size(); ++i) {
      if (fixes_.tryPush(found[i]))
        fixes_made_.fetch_add(1, std::memory_order_relaxed);
      else
        fix_drops_.fetch_add(1, std::memory_order_relaxed);
    }
    frames_.fetch_add(1, std::memory_order_relaxed);
    // Release: the fixes pushed above are visible to whoever sees this watermark.
    watermark_.store(frame->meta.capture_ns, std::memory_order_release);
    frames_in_.release(frame);
  }
  watermark_.store(kDone, std::memory_order_release);
}

}  // namespace trainmouse::pipeline
