#!/usr/bin/env bash
# Builds trainmouse (release preset) and runs every test: unit, integration and the checks of
# the simulator's output by independent tools. Installs what is missing first.
#   scripts/test.sh               release build, all tests
#   scripts/test.sh --with-asan   also the unit tests under Address + UndefinedBehavior sanitizers
#   scripts/test.sh --with-tsan   also the multi-threaded tests under ThreadSanitizer
#   scripts/test.sh --no-vm       without the integration VM stage (scripts/vm/run.sh: vcan,
#                                 gpio-sim, v4l2loopback in a qemu VM; on by default)
#   scripts/test.sh --with-lint   also cppcheck and clang-tidy over src/ and drivers/
#                                 (scripts/lint.sh), zero findings
#   scripts/test.sh --with-fuzz   also every libFuzzer target for a bounded time (scripts/fuzz.sh)
set -euo pipefail
cd "$(dirname "$0")/.."

asan=0
tsan=0
vm=1
lint=0
fuzz=0
for arg in "$@"; do
  case "$arg" in
    --with-asan) asan=1 ;;
    --with-tsan) tsan=1 ;;
    --no-vm) vm=0 ;;
    --with-lint) lint=1 ;;
    --with-fuzz) fuzz=1 ;;
    *) echo "usage: scripts/test.sh [--with-asan] [--with-tsan] [--with-lint] [--with-fuzz] [--no-vm]" >&2; exit 2 ;;
  esac
done

jobs=$(nproc)
stage() { echo "== $1 ($(date -u +%H:%M:%S), $SECONDS s into the run)"; }
scripts/install-deps.sh
stage "release build (warnings are errors)"
cmake --preset release >/dev/null
cmake --build --preset release -j "$jobs"
stage "release tests"
ctest --preset release -j "$jobs"

if [ "$lint" = 1 ]; then
  stage "static analysis (scripts/lint.sh: cppcheck, clang-tidy)"
  scripts/lint.sh build/release
fi

if [ "$fuzz" = 1 ]; then
  stage "fuzzing"
  scripts/fuzz.sh "${TRAINMOUSE_FUZZ_SECONDS:-30}"
fi

if [ "$vm" = 1 ]; then
  # The drivers against real kernel devices (SocketCAN on vcan, libgpiod on gpio-sim, V4L2 on
  # v4l2loopback) and the daemon end to end, in a qemu VM. Fails, never skips, without qemu.
  stage "integration VM (scripts/vm/run.sh; --no-vm leaves it out)"
  scripts/vm/run.sh build/release
fi

if [ "$asan" = 1 ]; then
  stage "unit tests under AddressSanitizer + UndefinedBehaviorSanitizer"
  cmake --preset asan >/dev/null
  cmake --build --preset asan -j "$jobs"
  export ASAN_OPTIONS=detect_leaks=1:abort_on_error=1
  export UBSAN_OPTIONS=print_stacktrace=1:halt_on_error=1
  ctest --preset asan -j "$jobs" -L unit -E '^NavigationLoop\.'
  # The live loop's tests keep the camera's pace; under the sanitizers a test beside them on the
  # other core makes the loop miss frames, so they run one at a time.
  ctest --preset asan -j 1 -L unit -R '^NavigationLoop\.'
  unset ASAN_OPTIONS UBSAN_OPTIONS
fi

if [ "$tsan" = 1 ]; then
  # The threads: the simulator's render threads, the replay's prefetch thread, the SPSC rings
  # and frame channel (Concurrency* stress tests), and the daemon's camera, tag and loop threads.
  stage "multi-threaded tests under ThreadSanitizer"
  cmake --preset tsan >/dev/null
  cmake --build --preset tsan -j "$jobs" --target test_simulator test_ring test_pipeline trainmouse
  export TSAN_OPTIONS="halt_on_error=1 second_deadlock_stack=1 suppressions=$PWD/tests/tsan.supp"
  ctest --preset tsan -j "$jobs" -R '^(Simulator|Concurrency|NavigationLoop.OutputsAreBitIdentical)'
  tsan_seq=$(mktemp -d)
  trap 'rm -rf "$tsan_seq"' EXIT
  build/release/src/app/trainmouse simulate --scenario cruise-80 --frames 12 --quiet \
    --out "$tsan_seq/seq" >/dev/null
  build/tsan/src/app/trainmouse replay "$tsan_seq/seq" --output "$tsan_seq/replay.csv" \
    --threads 2 --quiet >/dev/null
  echo "replay with a prefetch thread: no ThreadSanitizer report"
  build/tsan/src/app/trainmouse --log-level warn run --replay "$tsan_seq/seq" --rate 0 \
    --output "$tsan_seq/run.csv" --no-summary
  build/tsan/src/app/trainmouse --log-level warn run --replay "$tsan_seq/seq" --rate 1 \
    --no-summary
  cmp "$tsan_seq/replay.csv" "$tsan_seq/run.csv"
  echo "trainmouse run (camera thread, loop, record writer): no ThreadSanitizer report"
  # The tag camera's acquisition thread and the tag thread feeding fixes to the loop.
  tags_cfg=tests/integration/tags-camera.yaml
  build/release/src/app/trainmouse -c "$tags_cfg" simulate --scenario cruise-80 --frames 16 \
    --tags --quiet --out "$tsan_seq/tags" >/dev/null
  build/release/src/app/trainmouse -c "$tags_cfg" --log-level warn replay "$tsan_seq/tags" \
    --output "$tsan_seq/tags-replay.csv" --quiet >/dev/null
  build/tsan/src/app/trainmouse -c "$tags_cfg" --log-level warn run --replay "$tsan_seq/tags" \
    --rate 0 --output "$tsan_seq/tags-run.csv" --no-summary
  build/tsan/src/app/trainmouse -c "$tags_cfg" --log-level warn run --replay "$tsan_seq/tags" \
    --rate 1 --no-summary
  cmp "$tsan_seq/tags-replay.csv" "$tsan_seq/tags-run.csv"
  echo "trainmouse run with the tag camera and tag thread: no ThreadSanitizer report"
fi
stage "all stages passed"
