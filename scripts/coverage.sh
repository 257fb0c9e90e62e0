#!/usr/bin/env bash
# Line and branch coverage of src/ and drivers/ by the whole test suite (unit + integration),
# measured with gcc --coverage (preset `coverage`) and printed by gcovr from Debian.
#   scripts/coverage.sh                    build, run ctest, print the tables and totals
#   scripts/coverage.sh -- CTEST_ARGS...   the same with a selection, e.g. `-- -L unit`
#   scripts/coverage.sh --report           only print (from the last run's counters)
# HTML detail: build/coverage/coverage.html
set -euo pipefail
cd "$(dirname "$0")/.."
jobs=$(nproc)
report_only=0
ctest_args=()
if [ "${1:-}" = "--report" ]; then report_only=1; shift; fi
if [ "${1:-}" = "--" ]; then shift; ctest_args=("$@"); fi
if [ "$report_only" = 0 ]; then
  scripts/install-deps.sh
  cmake --preset coverage >/dev/null
  cmake --build --preset coverage -j "$jobs"
  find build/coverage -name '*.gcda' -delete
  # Timing-sensitive tests see a slower binary; a failure here is reported, not fatal, since the
  # point is the counters (scripts/test.sh is the gate for passing).
  ctest --preset coverage -j "$jobs" --timeout 900 "${ctest_args[@]}" || echo "coverage: some tests failed (see above)"
fi
common=(-r . --object-directory build/coverage --exclude-unreachable-branches
        --exclude-throw-branches -j "$jobs")
for part in src drivers; do
  echo "== $part/: lines"
  gcovr "${common[@]}" --filter "$part/" --print-summary | tail -n +1
  echo "== $part/: branches"
  gcovr "${common[@]}" --filter "$part/" --branches | tail -3
done
gcovr "${common[@]}" --filter src/ --filter drivers/ --html-details build/coverage/coverage.html
echo "detail: build/coverage/coverage.html"
