#include "pipeline/navigation_loop.hpp"

#include <chrono>
#include <ctime>
#include <thread>

#include "core/monotonic_clock.hpp"

namespace trainmouse::pipeline {

namespace {

// The deterministic replay's waits (for the tag thread, for room in the record queue) are not
// real-time waits: the loop is the slowest part there by design.
void pause() {
  std::this_thread::sleep_for(std::chrono::microseconds(50));
}

}  // namespace

double meanBrightness(const cv::Mat& image, int bit_depth) {
  if (image.empty()) return 0.0;
  double sum = 0.0;
  std::uint64_t n = 0;
  for (int y = 0; y < image.rows; y += 16) {
    if (image.depth() == CV_8U) {
      const auto* p = image.ptr<std::uint8_t>(y);
      for (int x = 0; x < image.cols; x += 16, ++n) sum += p[x];
    } else {
      const auto* p = image.ptr<std::uint16_t>(y);
      for (int x = 0; x < image.cols; x += 16, ++n) sum += p[x];
    }
  }
  const double full = static_cast<double>((1u << bit_depth) - 1u);
  return n > 0 ? sum / static_cast<double>(n) / full : 0.0;
}

NavigationLoop::NavigationLoop(NavigationStep& step, CameraAcquisition& track,
                               const LoopOutputs& outputs, const LoopOptions& options)
    : step_(step),
      track_(track),
      out_(outputs),
      opt_(options),
      illuminator_(options.illuminator_on_below, options.illuminator_off_above) {}

LoopSnapshot NavigationLoop::snapshot() const {
  LoopSnapshot s;
  s.iterations = iterations_.load(std::memory_order_relaxed);
  s.frames = frames_.load(std::memory_order_relaxed);
  s.stall_reports = stalls_.load(std::memory_order_relaxed);
  s.deadline_misses = deadline_misses_.load(std::memory_order_relaxed);
  s.record_drops = out_.records ? out_.records->drops() : 0;
  s.valid = valid_.load(std::memory_order_relaxed);
  s.state = static_cast<HealthState>(state_.load(std::memory_order_relaxed));
  s.reasons = reasons_.load(std::memory_order_relaxed);
  s.s_m = s_m_.load(std::memory_order_relaxed);
  s.v_mps = v_mps_.load(std::memory_order_relaxed);
  s.illuminator_on = illum_on_.load(std::memory_order_relaxed);
  s.input = input_.load(std::memory_order_relaxed);
  s.illuminator_errors = illuminator_errors_.load(std::memory_order_relaxed);
  return s;
}

bool NavigationLoop::lossUnreported() const {
  return track_.losses() != losses_reported_ || track_.link() == CameraLink::lost;
}

LoopHealth NavigationLoop::health(bool stalled) {
  LoopHealth h;
  h.camera_stalled = stalled;
  // A loss already over (reconnected before this report) is still reported, once.
  const std::uint64_t losses = track_.losses();
  h.camera_lost = losses != losses_reported_ || track_.link() == CameraLink::lost;
  losses_reported_ = losses;
  h.no_realtime = opt_.realtime_degraded || realtime_degraded_.load(std::memory_order_relaxed);
  if (out_.tag_camera) {
    const CameraLink l = out_.tag_camera->link();
    h.tag_camera_trouble = l == CameraLink::lost;
  }
  if (out_.can) {
    h.can_tx_drops = static_cast<std::uint32_t>(out_.can->status().frames_dropped);
    h.can_tx_trouble_now = can_trouble_;
  }
  if (!opt_.deterministic) {
    h.deadline_missed_now = last_deadline_missed_;
    h.deadline_misses =
        static_cast<std::uint32_t>(deadline_misses_.load(std::memory_order_relaxed));
    h.latency_ns = last_latency_ns_;
  }
  return h;
}

void NavigationLoop::addFixesThrough(std::int64_t t_ns, const std::atomic<bool>& stop) {
  TagWorker* tags = out_.tags;
  if (!tags) return;
  if (opt_.deterministic)
    while (!tags->finishedThrough(t_ns) && !stop.load(std::memory_order_relaxed)) pause();
  // Fixes come in capture order; one captured after this frame waits for a later frame, as in
  // `trainmouse replay`.
  while (true) {
    if (!pending_fix_) pending_fix_ = tags->popFix();
    if (!pending_fix_ || pending_fix_->t_ns > t_ns) break;
    step_.addFix(*pending_fix_);
    pending_fix_.reset();
  }
}

void NavigationLoop::publish(const NavigationStep::Output& out, std::int64_t host_ns, bool frame,
                             const std::atomic<bool>& stop) {
  const std::int64_t now = monotonicNs();
  if (out_.can) {
    out_.can->send(out.frames, now);
    out_.can->service(now);
    const CanBusStatus& cs = out_.can->status();
    can_trouble_ = cs.pending > 0 || cs.frames_dropped != can_dropped_seen_;
    can_dropped_seen_ = cs.frames_dropped;
  }
  if (out_.io) {
    if (out_.io->hasValid() && (!valid_line_set_ || out.report.valid != valid_line_)) {
      if (out_.io->setValid(out.report.valid)) {
        valid_line_ = out.report.valid;
        valid_line_set_ = true;
      }
    }
    if (out_.io->hasInput()) {
      const auto in = out_.io->readInput();
      const bool known = in && in->has_value();
      input_.store(known ? (in->value_or(false) ? 1 : 0) : -1, std::memory_order_relaxed);
    }
  }
  if (out_.records) {
    if (opt_.deterministic) {
      while (!out_.records->tryPush(out) && !stop.load(std::memory_order_relaxed)) pause();
    } else {
      out_.records->tryPush(out);
    }
  }
  if (frame) {
    const std::int64_t sent = monotonicNs();
    last_latency_ns_ = sent - host_ns;
    latency_.add(last_latency_ns_);
    last_deadline_missed_ = last_latency_ns_ > opt_.deadline_ns;
    if (last_deadline_missed_) deadline_misses_.fetch_add(1, std::memory_order_relaxed);
  }
  valid_.store(out.report.valid, std::memory_order_relaxed);
  state_.store(static_cast<std::uint8_t>(out.report.state), std::memory_order_relaxed);
  reasons_.store(out.report.degraded_reasons, std::memory_order_relaxed);
  s_m_.store(out.report.s_m, std::memory_order_relaxed);
  v_mps_.store(out.report.v_mps, std::memory_order_relaxed);
}

void NavigationLoop::run(const std::atomic<bool>& stop, IterationObserver* observer) {
  FrameChannel& channel = track_.channel();
  bool stalled = false;
  std::uint64_t frames = 0;
  while (!stop.load(std::memory_order_relaxed)) {
    // The first wait after a frame allows a period plus the stall timeout; while stalled, the
    // not-valid report goes out once per period, as the onboard unit expects a cyclic message.
    const std::int64_t wait =
        stalled ? opt_.frame_period_ns : opt_.frame_period_ns + opt_.stall_timeout_ns;
    const std::int64_t wait_from = monotonicNs();
    CameraFrame* frame = channel.pop(wait);
    if (!frame) {
      if (channel.closed()) break;
      if (stop.load(std::memory_order_relaxed)) break;
      // Woken early with nothing to say (the loss it was woken for is reported already).
      if (!lossUnreported() && monotonicNs() - wait_from < wait) continue;
    }
    const std::uint64_t n = iterations_.fetch_add(1, std::memory_order_relaxed) + 1;
    if (!frame) {
      stalled = true;
      stalls_.fetch_add(1, std::memory_order_relaxed);
      publish(step_.stalled(health(true)), 0, false, stop);
      if (observer) observer->afterIteration(n);
      continue;
    }
    stalled = false;
    const FrameMeta meta = frame->meta;
    addFixesThrough(meta.capture_ns, stop);
    const std::int64_t t0 = monotonicNs();
    const NavigationStep::Output& out =
        step_.process(meta.sequence, meta.capture_ns, frame->image, health(false));
    process_time_.add(monotonicNs() - t0);
    if (out_.io && out_.io->hasIlluminator()) {
      const bool was = illuminator_.on();
      const bool on = illuminator_.update(meanBrightness(frame->image, opt_.bit_depth));
      if (on != was && !out_.io->setIlluminator(on))
        illuminator_errors_.fetch_add(1, std::memory_order_relaxed);
      illum_on_.store(on, std::memory_order_relaxed);
    }
    channel.release(frame);
    publish(out, meta.host_ns, true, stop);
    frames_.fetch_add(1, std::memory_order_relaxed);
    if (observer) observer->afterIteration(n);
    if (opt_.max_frames > 0 && ++frames >= opt_.max_frames) break;
  }
}

}  // namespace trainmouse::pipeline
