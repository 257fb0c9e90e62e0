#pragma once
// Runs fn(first_row, row_step) on `threads` threads over interleaved rows (interleaving balances
// the work: far rows of the track camera are cheaper than near ones). Every pixel is computed
// alone, so the result does not depend on the thread count.
#include <algorithm>
#include <thread>
#include <vector>

namespace trainmouse::sim {

inline int renderThreads(int configured) {
  return configured > 0 ? configured
                        : static_cast<int>(std::max(1U, std::thread::hardware_concurrency()));
}

template <class Fn>
void forInterleavedRows(int rows, int threads, const Fn& fn) {
  const int t = std::min(threads, rows);
  if (t <= 1) {
    fn(0, 1);
    return;
  }
  std::vector<std::jthread> workers;
  workers.reserve(static_cast<std::size_t>(t));
  for (int i = 0; i < t; ++i) workers.emplace_back([&fn, i, t] { fn(i, t); });
}

}  // namespace trainmouse::sim
