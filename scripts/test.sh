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
# At its end (pass or fail) it prints a table of every stage's wall time, and the tests that
# took more than TRAINMOUSE_TEST_BUDGET_S (default 60) seconds; the table is also written to
# build/stage-times.txt. ccache is used when installed (install-deps installs it; its cache in
# ~/.cache/ccache speeds up the next run, and nothing needs it).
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

# shellcheck source=scripts/lib/stage_clock.sh
. scripts/lib/stage_clock.sh
trap 'stage_report $?' EXIT

jobs=$(nproc)
# ctest with its output kept for the slow-test list: ctest_logged NAME ctest-args...
ctest_logged() {
  local name=$1
  shift
  mkdir -p build/ctest-logs
  stage_ctest_log "build/ctest-logs/$name.log"
  ctest "$@" 2>&1 | tee "build/ctest-logs/$name.log"
}

stage "install-deps (scripts/install-deps.sh)"
scripts/install-deps.sh
if [ -z "${CMAKE_CXX_COMPILER_LAUNCHER:-}" ] && command -v ccache >/dev/null; then
  # A build directory configured before keeps its own launcher; CCACHE_BASEDIR makes hits
  # independent of where the clone is.
  export CMAKE_CXX_COMPILER_LAUNCHER=ccache
  export CCACHE_BASEDIR=$PWD
  ccache --zero-stats >/dev/null 2>&1 || true
fi

if [ "$vm" = 1 ]; then
  # Downloading and building the VM's kernel modules is mostly network and one core: beside the
  # release build. Cached (~/.cache/trainmouse-vm): then it takes a second.
  mkdir -p build
  stage_background "integration VM image (scripts/vm/prepare.sh)" build/vm-prepare.log -- \
    scripts/vm/prepare.sh
fi

stage "release build (warnings are errors)"
cmake --preset release >/dev/null
cmake --build --preset release -j "$jobs"

stage "release tests"
ctest_logged release --preset release -j "$jobs"

if [ "$lint" = 1 ]; then
  stage "static analysis (scripts/lint.sh: cppcheck, clang-tidy)"
  scripts/lint.sh build/release
fi

if [ "$fuzz" = 1 ]; then
  stage "fuzzing (scripts/fuzz.sh: build, every target ${TRAINMOUSE_FUZZ_SECONDS:-30} s)"
  scripts/fuzz.sh "${TRAINMOUSE_FUZZ_SECONDS:-30}"
fi

if [ "$vm" = 1 ]; then
  stage_wait "integration VM image (scripts/vm/prepare.sh)"
  # The drivers against real kernel devices (SocketCAN on vcan, libgpiod on gpio-sim, V4L2 on
  # v4l2loopback) and the daemon end to end, in a qemu VM. Fails, never skips, without qemu.
  stage "integration VM (scripts/vm/run.sh; --no-vm leaves it out)"
  scripts/vm/run.sh build/release
fi

if [ "$asan" = 1 ]; then
  stage "AddressSanitizer + UndefinedBehaviorSanitizer build"
  cmake --preset asan >/dev/null
  # What `ctest -L unit` runs: the unit tests and the fuzz corpora (target unit_tests).
  cmake --build --preset asan -j "$jobs" --target unit_tests
  stage "unit tests under AddressSanitizer + UndefinedBehaviorSanitizer"
  export ASAN_OPTIONS=detect_leaks=1:abort_on_error=1
  export UBSAN_OPTIONS=print_stacktrace=1:halt_on_error=1
  ctest_logged asan --preset asan -j "$jobs" -L unit -E '^NavigationLoop\.'
  # The live loop's tests keep the camera's pace; under the sanitizers a test beside them on the
  # other core makes the loop miss frames, so they run one at a time.
  ctest_logged asan-loop --preset asan -j 1 -L unit -R '^NavigationLoop\.'
  unset ASAN_OPTIONS UBSAN_OPTIONS
fi

if [ "$tsan" = 1 ]; then
  # The threads: the simulator's render threads, the replay's prefetch thread, the SPSC rings
  # and frame channel (Concurrency* stress tests), and the daemon's camera, tag and loop threads.
  stage "ThreadSanitizer build"
  cmake --preset tsan >/dev/null
  cmake --build --preset tsan -j "$jobs" --target test_simulator test_ring test_pipeline trainmouse
  stage "multi-threaded tests under ThreadSanitizer"
  export TSAN_OPTIONS="halt_on_error=1 second_deadlock_stack=1 suppressions=$PWD/tests/tsan.supp"
  ctest_logged tsan --preset tsan -j "$jobs" -R '^(Simulator|Concurrency|NavigationLoop.OutputsAreBitIdentical)'
  tsan_seq=$(mktemp -d)
  trap 'rc=$?; rm -rf "$tsan_seq"; stage_report $rc' EXIT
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
stage_end
if [ -n "${CMAKE_CXX_COMPILER_LAUNCHER:-}" ]; then
  ccache --show-stats 2>/dev/null | grep -E "Hits|Misses|Cache size" | sed 's/^/ccache: /' || true
fi
echo "== all stages passed"
