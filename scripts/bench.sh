#!/usr/bin/env bash
# Runs the benchmarks of tests/bench and prints their tables. Extra arguments go to each
# benchmark binary (e.g. --benchmark_filter=Render).
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/install-deps.sh
cmake --preset release >/dev/null
cmake --build --preset release -j "$(nproc)"
for b in build/release/tests/bench/bench_*; do
  [ -x "$b" ] || continue
  echo "== $(basename "$b")"
  "$b" --benchmark_counters_tabular=true "$@"
done
