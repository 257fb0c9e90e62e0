#!/usr/bin/env bash
# Static analysis of the product's code (src/ and drivers/), zero findings allowed:
#   clang-tidy-22 with the checked-in .clang-tidy (needs build/release/compile_commands.json),
#   cppcheck with the categories below; suppressions are inline, each with its reason.
#   scripts/lint.sh [--cppcheck-only] [BUILD_DIR]   default build/release (scripts/test.sh
#                                                   configures it)
# CI runs both (scripts/test.sh --with-lint); --cppcheck-only is the quick look (22 s against
# clang-tidy's ~3.5 CPU minutes when every file is checked).
set -euo pipefail
cd "$(dirname "$0")/.."
tidy=1
if [ "${1:-}" = "--cppcheck-only" ]; then tidy=0; shift; fi
build=${1:-build/release}
jobs=$(nproc)
[ -f "$build/compile_commands.json" ] || { echo "lint: $build/compile_commands.json missing (cmake --preset release)" >&2; exit 2; }

echo "== cppcheck (warning, style, performance, portability) over src/ drivers/"
# Suppressed for the whole tree, with the reason:
#  missingIncludeSystem: system headers (OpenCV, Eigen, ...) are not given to cppcheck on
#    purpose; it checks our code, not theirs, and parsing them costs minutes.
#  useStlAlgorithm: "consider std::accumulate/any_of" on plain loops; in the numerical code a
#    loop with its order written out is the clearer and the deterministic one.
#  shadowFunction: a factory's local named after the accessor it fills (`auto reader = ...` in
#    a class with reader()); the compiler's -Wshadow (an error) covers real shadowing.
cppcheck --std=c++20 --language=c++ -I src -I drivers \
  --enable=warning,style,performance,portability --inline-suppr \
  --suppress=missingIncludeSystem --suppress=useStlAlgorithm --suppress=shadowFunction \
  --error-exitcode=1 --quiet -j "$jobs" src drivers
echo "cppcheck: no findings"

[ "$tidy" = 1 ] || exit 0
echo "== clang-tidy-22 (.clang-tidy) over src/ drivers/"
# Each file with its compile command, in parallel; a file clean
# before and unchanged since (itself, every header it includes, flags, checks, clang-tidy) is
# not checked again: scripts/lint_tidy.py, cache in ~/.cache/trainmouse-lint
# (TRAINMOUSE_LINT_CACHE=0 checks every file).
cache_arg=()
[ "${TRAINMOUSE_LINT_CACHE:-1}" = 1 ] || cache_arg=(--no-cache)
/usr/bin/python3 scripts/lint_tidy.py "$build" --jobs "$jobs" "${cache_arg[@]}"
echo "clang-tidy: no findings"
