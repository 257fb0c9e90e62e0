// The camera trigger thread against a DigitalIo of this test that records when each pulse
// came (the real lines, libgpiod on gpio-sim, are tested in the integration VM). Bounds are
// loose: the machine is shared, and the point is the schedule's logic, not its precision.
#include <gtest/gtest.h>

#include <algorithm>
#include <chrono>
#include <limits>
#include <mutex>
#include <thread>
#include <vector>

#include "core/monotonic_clock.hpp"
#include "pipeline/trigger_generator.hpp"

namespace trainmouse {
namespace {

class RecordingTriggerLine final : public DigitalIo {
 public:
  explicit RecordingTriggerLine(std::int64_t busy_ns = 0, bool fail = false)
      : busy_ns_(busy_ns), fail_(fail) {}
  bool hasTrigger() const override { return true; }
  bool hasIlluminator() const override { return false; }
  bool hasValid() const override { return false; }
  bool hasInput() const override { return false; }
  Expected<void> pulseTrigger(std::int64_t pulse_ns) override {
    {
      std::lock_guard lock(mutex_);
      starts_.push_back(monotonicNs());
      widths_.push_back(pulse_ns);
    }
    if (busy_ns_ > 0) std::this_thread::sleep_for(std::chrono::nanoseconds(busy_ns_));
    if (fail_) return fail("trigger line: simulated write error");
    return {};
  }
  Expected<void> setIlluminator(bool) override { return {}; }
  Expected<void> setValid(bool) override { return {}; }
  Expected<std::optional<bool>> readInput() override { return std::optional<bool>(); }
  void releaseSafe() noexcept override {}
  const DigitalIoStatus& status() const override { return status_; }

  std::vector<std::int64_t> starts() const {
    std::lock_guard lock(mutex_);
    return starts_;
  }
  std::vector<std::int64_t> widths() const {
    std::lock_guard lock(mutex_);
    return widths_;
  }

 private:
  std::int64_t busy_ns_;
  bool fail_;
  mutable std::mutex mutex_;
  std::vector<std::int64_t> starts_, widths_;
  DigitalIoStatus status_;
};

constexpr std::int64_t kMs = 1'000'000;

TEST(TriggerGenerator, PulsesOncePerPeriodWithTheConfiguredWidth) {
  RecordingTriggerLine line;
  pipeline::TriggerGenerator trigger(line, 5 * kMs, 100'000, {"tm-trigger-test", 0, -1});
  const std::int64_t t0 = monotonicNs();
  trigger.start();
  std::this_thread::sleep_for(std::chrono::milliseconds(300));
  trigger.stop();
  const std::int64_t elapsed = monotonicNs() - t0;
  const auto starts = line.starts();
  ASSERT_GE(starts.size(), 10u) << "pulses in 300 ms at a 5 ms period";
  // Never more than the clock allows: an absolute schedule does not catch up in bursts.
  EXPECT_LE(static_cast<std::int64_t>(starts.size()), elapsed / (5 * kMs) + 1);
  EXPECT_EQ(trigger.pulses(), starts.size());
  for (std::int64_t w : line.widths()) EXPECT_EQ(w, 100'000);
  // The first pulse one period after the start, not at once.
  EXPECT_GE(starts.front() - t0, 5 * kMs - kMs / 2);
  // Absolute deadlines: pulse i is due i periods after the first, whatever the wake-up latency
  // of the ones before (a relative sleep would add that latency to every period, 3 ms or more
  // over 50 periods). The least lateness of the last ten ignores the neighbours' spikes.
  if (trigger.overruns() == 0 && starts.size() >= 20) {
    std::int64_t least = std::numeric_limits<std::int64_t>::max();
    for (std::size_t i = starts.size() - 10; i < starts.size(); ++i)
      least = std::min(least, starts[i] - starts[0] - static_cast<std::int64_t>(i) * 5 * kMs);
    EXPECT_LT(least, 2 * kMs) << "the schedule drifts with the wake-up latency";
  }
}

TEST(TriggerGenerator, AStalledLineSkipsTheLostPulsesInsteadOfBursting) {
  // Each pulse keeps the thread 12 ms at a 5 ms period: every period is overrun.
  RecordingTriggerLine line(12 * kMs);
  pipeline::TriggerGenerator trigger(line, 5 * kMs, 100'000, {"tm-trigger-test", 0, -1});
  trigger.start();
  std::this_thread::sleep_for(std::chrono::milliseconds(250));
  trigger.stop();
  const auto starts = line.starts();
  ASSERT_GE(starts.size(), 5u);
  EXPECT_GE(trigger.overruns(), starts.size() - 1);
  // After an overrun the next pulse is a full period after the late one ended, never at once.
  for (std::size_t i = 1; i < starts.size(); ++i)
    EXPECT_GE(starts[i] - starts[i - 1], 12 * kMs + 5 * kMs - kMs) << "pulse " << i;
}

TEST(TriggerGenerator, AFailedPulseIsNotCounted) {
  RecordingTriggerLine line(0, true);
  pipeline::TriggerGenerator trigger(line, 5 * kMs, 100'000, {"tm-trigger-test", 0, -1});
  trigger.start();
  std::this_thread::sleep_for(std::chrono::milliseconds(60));
  trigger.stop();
  EXPECT_GE(line.starts().size(), 3u);
  EXPECT_EQ(trigger.pulses(), 0u);
}

}  // namespace
}  // namespace trainmouse
