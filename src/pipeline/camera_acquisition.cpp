#include "pipeline/camera_acquisition.hpp"

#include <fmt/format.h>

#include <chrono>

#include "core/logging.hpp"

namespace trainmouse::pipeline {

namespace {

int cvDepthOf(const CameraConfig& c) {
  return c.model.bit_depth <= 8 ? CV_8U : CV_16U;
}

// Short enough that a stop request is seen promptly, long enough not to spin.
constexpr std::int64_t kGrabSliceNs = 50'000'000;

}  // namespace

const char* cameraLinkName(CameraLink link) {
  switch (link) {
    case CameraLink::starting:
      return "starting";
    case CameraLink::streaming:
      return "streaming";
    case CameraLink::lost:
      return "lost";
    case CameraLink::ended:
      return "ended";
  }
  return "unknown";
}

CameraAcquisition::CameraAcquisition(std::string role, std::unique_ptr<CameraSource> source,
                                     const CameraConfig& config, ThreadSettings thread,
                                     bool lossless)
    : role_(std::move(role)),
      source_(std::move(source)),
      config_(config),
      thread_settings_(thread),
      lossless_(lossless),
      channel_(config.model.width, config.model.height, cvDepthOf(config),
               static_cast<std::size_t>(config.ring_frames)) {}

CameraAcquisition::~CameraAcquisition() {
  stop();
}

void CameraAcquisition::start() {
  thread_ = std::jthread([this](const std::stop_token& st) { run(st); });
}

void CameraAcquisition::stop() {
  stop_flag_.store(true, std::memory_order_release);
  if (thread_.joinable()) {
    thread_.request_stop();
    thread_.join();
  }
  channel_.close();
}

AcquisitionCounters CameraAcquisition::counters() const {
  AcquisitionCounters c{};
  c.camera.frames = frames_.load(std::memory_order_relaxed);
  c.camera.dropped = dropped_.load(std::memory_order_relaxed);
  c.camera.incomplete = incomplete_.load(std::memory_order_relaxed);
  c.camera.timeouts = timeouts_.load(std::memory_order_relaxed);
  c.camera.reconnects = reconnects_.load(std::memory_order_relaxed);
  c.pool_drops = channel_.drops();
  return c;
}

void CameraAcquisition::publishCounters() {
  const CameraCounters& c = source_->counters();
  frames_.store(c.frames, std::memory_order_relaxed);
  dropped_.store(c.dropped, std::memory_order_relaxed);
  incomplete_.store(c.incomplete, std::memory_order_relaxed);
  timeouts_.store(c.timeouts, std::memory_order_relaxed);
}

bool CameraAcquisition::sleepUnlessStopped(const std::stop_token& stop, std::int64_t ns) const {
  const auto until = std::chrono::steady_clock::now() + std::chrono::nanoseconds(ns);
  while (!stop.stop_requested()) {
    const auto now = std::chrono::steady_clock::now();
    if (now >= until) return true;
    std::this_thread::sleep_for(
        std::min<std::chrono::steady_clock::duration>(until - now, std::chrono::milliseconds(20)));
  }
  return false;
}

void CameraAcquisition::markLost() {
  link_.store(CameraLink::lost, std::memory_order_release);
  losses_.fetch_add(1, std::memory_order_acq_rel);
  channel_.wake();
}

void CameraAcquisition::run(const std::stop_token& stop) {
  auto log = logger("camera");
  if (const std::string problem = applyToCurrentThread(thread_settings_); !problem.empty()) {
    realtime_ok_.store(false, std::memory_order_release);
    log->warn("{}: running without the configured real-time settings: {}", role_, problem);
  }
  const auto reconnect_ns = static_cast<std::int64_t>(config_.reconnect_interval_ms * 1e6);
  bool streaming = false;
  bool ever_streamed = false;
  std::string last_logged;
  CameraFrame* held = nullptr;  // a pool frame acquired but not yet filled
  while (!stop.stop_requested()) {
    if (!streaming) {
      if (auto r = source_->start(); !r) {
        if (link_.load(std::memory_order_relaxed) != CameraLink::lost) markLost();
        if (r.error().message != last_logged) {
          log->error("{} ({}): {}; retrying every {} ms", role_, source_->name(), r.error().message,
                     config_.reconnect_interval_ms);
          last_logged = r.error().message;
        }
        if (!sleepUnlessStopped(stop, reconnect_ns)) break;
        continue;
      }
      streaming = true;
      last_logged.clear();
      if (ever_streamed) {
        reconnects_.fetch_add(1, std::memory_order_relaxed);
        log->warn("{} ({}): reconnected", role_, source_->name());
      } else {
        log->info("{} ({}): streaming", role_, source_->name());
      }
      ever_streamed = true;
      link_.store(CameraLink::streaming, std::memory_order_release);
    }
    if (!held) held = lossless_ ? channel_.acquireWaiting(stop_flag_) : channel_.acquire();
    if (lossless_ && !held) break;  // stopped while waiting
    CameraFrame& target = held ? *held : channel_.scratch();
    const GrabResult g = source_->grab(target, kGrabSliceNs);
    publishCounters();
    switch (g) {
      case GrabResult::frame:
        if (held) {
          channel_.publish(held);
          held = nullptr;
        } else {
          channel_.countDrop();
        }
        break;
      case GrabResult::timeout:
        break;
      case GrabResult::end_of_stream:
        link_.store(CameraLink::ended, std::memory_order_release);
        log->info("{} ({}): end of stream", role_, source_->name());
        source_->stop();
        channel_.close();
        return;
      case GrabResult::lost:
        markLost();
        log->error("{} ({}): camera lost: {}; reconnecting every {} ms", role_, source_->name(),
                   source_->lastError(), config_.reconnect_interval_ms);
        source_->stop();
        streaming = false;
        if (!sleepUnlessStopped(stop, reconnect_ns)) break;
        break;
    }
  }
  source_->stop();
  channel_.close();
}

}  // namespace trainmouse::pipeline
