#pragma once
// One camera's acquisition thread: it owns the driver, grabs frames into the channel's pool and
// publishes them to the loop, reconnects a lost camera, and publishes its state and counters
// as atomics for the loop and the service thread. A live camera never waits for the loop: with
// no free frame it grabs into a scratch frame and counts the drop. A deterministic replay
// (lossless) waits instead, since there the loop sets the pace.
#include <atomic>
#include <cstdint>
#include <memory>
#include <string>
#include <thread>

#include "core/camera_source.hpp"
#include "core/config.hpp"
#include "core/frame_channel.hpp"
#include "pipeline/realtime.hpp"

namespace trainmouse::pipeline {

enum class CameraLink : std::uint8_t {
  starting,   // not streamed yet
  streaming,  // start() succeeded and no loss since
  lost,       // start() failed or grab() said lost: reconnecting every reconnect_interval_ms
  ended,      // a replay delivered its last frame
};
const char* cameraLinkName(CameraLink link);

struct AcquisitionCounters {
  CameraCounters camera;     // the driver's
  std::uint64_t pool_drops;  // good frames the loop had no room for
};

class CameraAcquisition {
 public:
  // role: "cameras.track" / "cameras.tags", for messages.
  CameraAcquisition(std::string role, std::unique_ptr<CameraSource> source,
                    const CameraConfig& config, ThreadSettings thread, bool lossless);
  ~CameraAcquisition();  // stops and joins
  CameraAcquisition(const CameraAcquisition&) = delete;
  CameraAcquisition& operator=(const CameraAcquisition&) = delete;

  void start();
  void stop();  // also closes the channel, so that the loop wakes up and finishes

  FrameChannel& channel() { return channel_; }
  const std::string& role() const { return role_; }
  const std::string& sourceName() const { return source_->name(); }
  CameraLink link() const { return link_.load(std::memory_order_acquire); }
  // How many times the camera was lost since start(): a loss and reconnection between two of
  // the loop's reports still shows in the next one.
  std::uint64_t losses() const { return losses_.load(std::memory_order_acquire); }
  AcquisitionCounters counters() const;
  bool realtimeApplied() const { return realtime_ok_.load(std::memory_order_acquire); }
  bool lossless() const { return lossless_; }

 private:
  void run(const std::stop_token& stop);
  void publishCounters();
  bool sleepUnlessStopped(const std::stop_token& stop, std::int64_t ns) const;
  void markLost();

  std::string role_;
  std::unique_ptr<CameraSource> source_;
  CameraConfig config_;
  ThreadSettings thread_settings_;
  bool lossless_;
  FrameChannel channel_;
  std::atomic<CameraLink> link_{CameraLink::starting};
  std::atomic<std::uint64_t> losses_{0};
  std::atomic<bool> realtime_ok_{true};
  std::atomic<bool> stop_flag_{false};  // for the lossless wait
  std::atomic<std::uint64_t> frames_{0}, dropped_{0}, incomplete_{0}, timeouts_{0}, reconnects_{0};
  std::jthread thread_;  // last: joined before the members above go
};

}  // namespace trainmouse::pipeline
