#include "pipeline/trigger_generator.hpp"

#include <ctime>

#include "core/logging.hpp"
#include "core/monotonic_clock.hpp"

namespace trainmouse::pipeline {

TriggerGenerator::TriggerGenerator(DigitalIo& io, std::int64_t period_ns, std::int64_t pulse_ns,
                                   ThreadSettings thread)
    : io_(io), period_ns_(period_ns), pulse_ns_(pulse_ns), thread_settings_(thread) {}

TriggerGenerator::~TriggerGenerator() {
  stop();
}

void TriggerGenerator::start() {
  thread_ = std::jthread([this](const std::stop_token& st) { run(st); });
}

void TriggerGenerator::stop() {
  if (thread_.joinable()) {
    thread_.request_stop();
    thread_.join();
  }
}

void TriggerGenerator::run(const std::stop_token& stop) {
  if (const std::string p = applyToCurrentThread(thread_settings_); !p.empty())
    logger("gpio")->warn("trigger thread: running without the configured real-time settings: {}",
                         p);
  std::int64_t next = monotonicNs() + period_ns_;
  while (!stop.stop_requested()) {
    timespec ts{next / 1'000'000'000, next % 1'000'000'000};
    while (clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, &ts, nullptr) == EINTR) {
    }
    if (io_.pulseTrigger(pulse_ns_)) pulses_.fetch_add(1, std::memory_order_relaxed);
    next += period_ns_;
    // Late by more than a period (the machine stalled): skip the lost pulses, do not burst.
    if (const std::int64_t now = monotonicNs(); now > next) {
      overruns_.fetch_add(1, std::memory_order_relaxed);
      next = now + period_ns_;
    }
  }
}

}  // namespace trainmouse::pipeline
