#pragma once
// Drives the cameras' hardware trigger: one pulse on the trigger line per frame period, on an
// absolute clock (CLOCK_MONOTONIC, TIMER_ABSTIME) so that the period does not drift with the
// time the pulses take. Its own thread, at the camera threads' priority.
#include <atomic>
#include <cstdint>
#include <thread>

#include "core/digital_io.hpp"
#include "pipeline/realtime.hpp"

namespace trainmouse::pipeline {

class TriggerGenerator {
 public:
  TriggerGenerator(DigitalIo& io, std::int64_t period_ns, std::int64_t pulse_ns,
                   ThreadSettings thread);
  ~TriggerGenerator();
  TriggerGenerator(const TriggerGenerator&) = delete;
  TriggerGenerator& operator=(const TriggerGenerator&) = delete;

  void start();
  void stop();
  std::uint64_t pulses() const { return pulses_.load(std::memory_order_relaxed); }
  std::uint64_t overruns() const { return overruns_.load(std::memory_order_relaxed); }

 private:
  void run(const std::stop_token& stop);

  DigitalIo& io_;
  std::int64_t period_ns_;
  std::int64_t pulse_ns_;
  ThreadSettings thread_settings_;
  std::atomic<std::uint64_t> pulses_{0}, overruns_{0};
  std::jthread thread_;
};

}  // namespace trainmouse::pipeline
