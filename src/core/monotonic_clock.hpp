#pragma once
// CLOCK_MONOTONIC in nanoseconds: the time base of capture times, deadlines and latencies.
#include <cstdint>
#include <ctime>

namespace trainmouse {

inline std::int64_t monotonicNs() {
  timespec ts{};
  clock_gettime(CLOCK_MONOTONIC, &ts);
  return std::int64_t{ts.tv_sec} * 1'000'000'000 + ts.tv_nsec;
}

}  // namespace trainmouse
