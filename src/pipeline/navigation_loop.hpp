#pragma once
// The daemon's processing loop, driven by the track camera: take the next frame from the ring,
// add the tag fixes captured up to it, run the navigation step, send its CAN frames, set the
// valid and illuminator lines, hand the output to the recorder thread, and account for time.
// A track frame that does not come within one period plus the stall timeout makes the loop send
// the last estimate marked not valid, once per period, until frames come again.
// Steady state: no allocation, no lock, no blocking call but the wait for the next frame.
#include <atomic>
#include <cstdint>

#include "core/can_frame.hpp"
#include "core/digital_io.hpp"
#include "pipeline/camera_acquisition.hpp"
#include "pipeline/illuminator_control.hpp"
#include "pipeline/latency_histogram.hpp"
#include "pipeline/navigation_step.hpp"
#include "pipeline/pooled_queue.hpp"
#include "pipeline/tag_worker.hpp"

namespace trainmouse::pipeline {

struct LoopOptions {
  std::int64_t frame_period_ns = 16'666'667;
  std::int64_t stall_timeout_ns = 100'000'000;
  std::int64_t deadline_ns = 16'666'667;
  // Lossless replay: wait for the tag thread at each frame, and leave the wall-clock fields
  // (latency, deadline misses) out of the report so that the outputs are reproducible.
  bool deterministic = false;
  bool realtime_degraded = false;  // some configured real-time setting could not be applied
  std::uint64_t max_frames = 0;    // stop after this many track frames; 0: no limit
  int bit_depth = 10;
  double illuminator_on_below = 0.15;
  double illuminator_off_above = 0.30;
};

using OutputQueue = PooledQueue<NavigationStep::Output>;

struct LoopOutputs {
  CanTransmitter* can = nullptr;
  DigitalIo* io = nullptr;
  OutputQueue* records = nullptr;  // for the CSV / CAN log writer thread
  CameraAcquisition* tag_camera = nullptr;
  TagWorker* tags = nullptr;
};

// Called at the end of each iteration, on the loop's thread (tests count allocations there).
class IterationObserver {
 public:
  virtual ~IterationObserver() = default;
  virtual void afterIteration(std::uint64_t iteration) = 0;
};

// What the service thread reads while the loop runs.
struct LoopSnapshot {
  std::uint64_t iterations = 0;  // heartbeat: advances on frames and on stalls
  std::uint64_t frames = 0;
  std::uint64_t stall_reports = 0;
  std::uint64_t deadline_misses = 0;
  std::uint64_t record_drops = 0;
  bool valid = false;
  HealthState state = HealthState::starting;
  std::uint16_t reasons = 0;
  double s_m = 0.0;
  double v_mps = 0.0;
  bool illuminator_on = false;
  std::uint64_t illuminator_errors = 0;  // switching the illuminator failed
  int input = -1;                        // -1 unused or unreadable, else 0 / 1
};

class NavigationLoop {
 public:
  NavigationLoop(NavigationStep& step, CameraAcquisition& track, const LoopOutputs& outputs,
                 const LoopOptions& options);

  // Returns when `stop` is set, the track stream ends, or max_frames were processed.
  void run(const std::atomic<bool>& stop, IterationObserver* observer = nullptr);

  LoopSnapshot snapshot() const;
  // Some thread could not get its configured real-time settings (they are applied inside the
  // threads, after the loop is made): reported as DegradedReasons bit 12 from now on.
  void setRealtimeDegraded() { realtime_degraded_.store(true, std::memory_order_relaxed); }
  // Read after run() returned.
  const LatencyHistogram& latency() const { return latency_; }
  const LatencyHistogram& processTime() const { return process_time_; }

 private:
  LoopHealth health(bool stalled);
  bool lossUnreported() const;
  void publish(const NavigationStep::Output& out, std::int64_t host_ns, bool frame,
               const std::atomic<bool>& stop);
  void addFixesThrough(std::int64_t t_ns, const std::atomic<bool>& stop);

  NavigationStep& step_;
  CameraAcquisition& track_;
  LoopOutputs out_;
  LoopOptions opt_;
  IlluminatorControl illuminator_;
  std::optional<fusion::PositionFix> pending_fix_;
  bool valid_line_ = false;
  bool valid_line_set_ = false;
  bool last_deadline_missed_ = false;
  std::int64_t last_latency_ns_ = 0;
  std::uint64_t can_dropped_seen_ = 0;
  std::uint64_t losses_reported_ = 0;  // track camera losses already in a report
  bool can_trouble_ = false;
  LatencyHistogram latency_;
  LatencyHistogram process_time_;

  std::atomic<std::uint64_t> iterations_{0}, frames_{0}, stalls_{0}, deadline_misses_{0};
  std::atomic<bool> valid_{false}, illum_on_{false};
  std::atomic<std::uint8_t> state_{0};
  std::atomic<std::uint16_t> reasons_{0};
  std::atomic<double> s_m_{0.0}, v_mps_{0.0};
  std::atomic<int> input_{-1};
  std::atomic<std::uint64_t> illuminator_errors_{0};
  std::atomic<bool> realtime_degraded_{false};
};

}  // namespace trainmouse::pipeline
