#!/usr/bin/env bash
# Runs the benchmarks of tests/bench and prints their tables. Extra arguments go to each
# benchmark binary (e.g. --benchmark_filter=Render), except bench_mouse's own options, which go
# to bench_mouse only:
#   --only=sweep,scenarios,timing  --full  --seconds=N  --scenarios=NAME,...  --config=FILE
# (see tests/bench/bench_mouse.cpp; TRAINMOUSE_BENCH_ONLY=sweep works too).
set -euo pipefail
cd "$(dirname "$0")/.."
common=()
mouse=()
for a in "$@"; do
  case "$a" in
    --only=* | --full | --seconds=* | --scenarios=* | --config=*) mouse+=("$a") ;;
    *) common+=("$a") ;;
  esac
done
scripts/install-deps.sh
cmake --preset release >/dev/null
cmake --build --preset release -j "$(nproc)"
for b in build/release/tests/bench/bench_*; do
  [ -x "$b" ] || continue
  echo "== $(basename "$b")"
  if [ "$(basename "$b")" = bench_mouse ]; then
    "$b" --benchmark_counters_tabular=true "${common[@]}" "${mouse[@]}"
  else
    "$b" --benchmark_counters_tabular=true "${common[@]}"
  fi
done
