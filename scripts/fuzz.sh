#!/usr/bin/env bash
# Builds the libFuzzer targets (preset `fuzz`: clang-19, ASan + UBSan) and runs each for a
# bounded time on a copy of its committed seed corpus (tests/fuzz/corpus/NAME). A crash leaves
# its input in build/fuzz/artifacts/ and fails the run; keep it as a test case by copying it to
# tests/fuzz/corpus/NAME/ once fixed (the ordinary build runs every corpus file: fuzz_corpus.*).
#   scripts/fuzz.sh [SECONDS_PER_TARGET]      default 30
set -euo pipefail
cd "$(dirname "$0")/.."
seconds=${1:-30}
targets=$(sed -n 's/^  \(fuzz_[a-z_]*\):.*/\1/p' tests/fuzz/CMakeLists.txt)
cmake --preset fuzz >/dev/null
# shellcheck disable=SC2086
cmake --build --preset fuzz -j "$(nproc)" --target $targets
mkdir -p build/fuzz/artifacts
for t in $targets; do
  work=$(mktemp -d)
  cp -r "tests/fuzz/corpus/$t/." "$work/"
  echo "== $t: ${seconds} s"
  if ! build/fuzz/tests/fuzz/$t -max_total_time="$seconds" -timeout=10 -rss_limit_mb=2048 \
      -artifact_prefix=build/fuzz/artifacts/$t- -print_final_stats=1 "$work" \
      > "build/fuzz/$t.log" 2>&1; then
    tail -40 "build/fuzz/$t.log"
    echo "$t: failed; the input is in build/fuzz/artifacts/" >&2
    rm -rf "$work"
    exit 1
  fi
  grep -E "^stat::(number_of_executed_units|new_units_added)|^#[0-9]+.*DONE" "build/fuzz/$t.log" | tr '\n' ' '
  echo
  rm -rf "$work"
done
echo "fuzzing: no crash, no invariant broken"
