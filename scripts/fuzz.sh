#!/usr/bin/env bash
# Builds the libFuzzer targets (preset `fuzz`: clang-19, ASan + UBSan) and runs each for a
# bounded time on a copy of its committed seed corpus (tests/fuzz/corpus/NAME). A crash leaves
# its input in build/fuzz/artifacts/ and fails the run; keep it as a test case by copying it to
# tests/fuzz/corpus/NAME/ once fixed (the ordinary build runs every corpus file: fuzz_corpus.*).
#   scripts/fuzz.sh [SECONDS_PER_TARGET]      default 30
# A libFuzzer process uses one core: targets run side by side, as many at a time as there are
# cores (TRAINMOUSE_FUZZ_JOBS), each for its full time.
set -euo pipefail
cd "$(dirname "$0")/.."
seconds=${1:-30}
parallel=${TRAINMOUSE_FUZZ_JOBS:-$(nproc)}
targets=$(sed -n 's/^  \(fuzz_[a-z_]*\):.*/\1/p' tests/fuzz/CMakeLists.txt)
cmake --preset fuzz >/dev/null
# shellcheck disable=SC2086
cmake --build --preset fuzz -j "$(nproc)" --target $targets
mkdir -p build/fuzz/artifacts
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT

fuzz_one() {  # fuzz_one TARGET: exit status is the fuzzer's
  local t=$1
  mkdir -p "$work/$t"
  cp -r "tests/fuzz/corpus/$t/." "$work/$t/"
  build/fuzz/tests/fuzz/$t -max_total_time="$seconds" -timeout=10 -rss_limit_mb=2048 \
    -artifact_prefix=build/fuzz/artifacts/$t- -print_final_stats=1 "$work/$t" \
    >"build/fuzz/$t.log" 2>&1
}

declare -A pid_of=()
failed=()
report() {  # report TARGET RC
  local t=$1 rc=$2
  echo "== $t: ${seconds} s"
  if [ "$rc" != 0 ]; then
    tail -40 "build/fuzz/$t.log"
    echo "$t: failed; the input is in build/fuzz/artifacts/" >&2
    failed+=("$t")
    return
  fi
  grep -E "^stat::(number_of_executed_units|new_units_added)|^#[0-9]+.*DONE" "build/fuzz/$t.log" | tr '\n' ' '
  echo
}
running=()
for t in $targets; do
  fuzz_one "$t" &
  pid_of[$t]=$!
  running+=("$t")
  if [ "${#running[@]}" -ge "$parallel" ]; then
    first=${running[0]}
    rc=0; wait "${pid_of[$first]}" || rc=$?
    report "$first" "$rc"
    running=("${running[@]:1}")
  fi
done
for t in "${running[@]}"; do
  rc=0; wait "${pid_of[$t]}" || rc=$?
  report "$t" "$rc"
done
[ "${#failed[@]}" = 0 ] || { echo "fuzzing: failed: ${failed[*]}" >&2; exit 1; }
echo "fuzzing: no crash, no invariant broken"
