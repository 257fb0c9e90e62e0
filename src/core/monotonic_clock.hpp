#pragma once
// CLOCK_MONOTONIC in nanoseconds: the time base of capture times, deadlines and latencies.
#include <cerrno>
#include <cstdint>
#include <ctime>

namespace trainmouse {

// Sleeps until the CLOCK_MONOTONIC time t_ns (absolute, so lateness does not accumulate);
// signals do not cut it short.
inline void sleepUntilMonotonicNs(std::int64_t t_ns) {
  timespec ts{};
  ts.tv_sec = t_ns / 1'000'000'000;
  ts.tv_nsec = t_ns % 1'000'000'000;
  while (clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, &ts, nullptr) == EINTR) {
  }
}

inline std::int64_t monotonicNs() {
  timespec ts{};
  clock_gettime(CLOCK_MONOTONIC, &ts);
  return std::int64_t{ts.tv_sec} * 1'000'000'000 + ts.tv_nsec;
}

}  // namespace trainmouse
