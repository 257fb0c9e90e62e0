#pragma once
// The tag camera's thread: it runs the tag fix estimator (src/tags) on each tag frame and
// feeds the fixes back to the loop through a ring. It also publishes how far it has got (the
// capture time of the last tag frame it finished) so that a deterministic replay can wait for
// it: the loop then adds exactly the fixes captured up to each track frame, however fast this
// thread runs, and the outputs stay bit-identical.
#include <atomic>
#include <cstdint>
#include <limits>
#include <optional>
#include <span>
#include <thread>

#include "core/frame_channel.hpp"
#include "core/spsc_ring.hpp"
#include "fusion/navigation_fusion.hpp"
#include "pipeline/realtime.hpp"

namespace trainmouse::pipeline {

// What turns a tag-camera frame into position fixes (src/tags implements it).
class TagFixEstimator {
 public:
  virtual ~TagFixEstimator() = default;
  // Writes at most out.size() fixes, time-stamped with the frame's capture time; returns how
  // many. Called from the tag thread only.
  virtual std::size_t estimate(const CameraFrame& frame, std::span<fusion::PositionFix> out) = 0;
};

class TagWorker {
 public:
  static constexpr std::int64_t kDone = std::numeric_limits<std::int64_t>::max();

  TagWorker(FrameChannel& frames, TagFixEstimator& estimator, ThreadSettings thread,
            std::size_t fix_ring = 64);
  ~TagWorker();
  TagWorker(const TagWorker&) = delete;
  TagWorker& operator=(const TagWorker&) = delete;

  void start();
  void stop();

  // Loop side.
  std::optional<fusion::PositionFix> popFix() noexcept { return fixes_.tryPop(); }
  // Every tag frame captured at or before t_ns has been processed (or the stream ended).
  bool finishedThrough(std::int64_t t_ns) const noexcept {
    return watermark_.load(std::memory_order_acquire) >= t_ns;
  }
  std::uint64_t fixDrops() const noexcept { return fix_drops_.load(std::memory_order_relaxed); }
  std::uint64_t framesDone() const noexcept { return frames_.load(std::memory_order_relaxed); }
  std::uint64_t fixesMade() const noexcept { return fixes_made_.load(std::memory_order_relaxed); }
  bool realtimeApplied() const { return realtime_ok_.load(std::memory_order_acquire); }

 private:
  void run(const std::stop_token& stop);

  FrameChannel& frames_in_;
  TagFixEstimator& estimator_;
  ThreadSettings thread_settings_;
  SpscRing<fusion::PositionFix> fixes_;
  std::atomic<std::int64_t> watermark_{std::numeric_limits<std::int64_t>::min()};
  std::atomic<std::uint64_t> fix_drops_{0}, frames_{0}, fixes_made_{0};
  std::atomic<bool> realtime_ok_{true};
  std::jthread thread_;
};

}  // namespace trainmouse::pipeline
