#!/usr/bin/env bash
# Static analysis of the product's code (src/ and drivers/), zero findings allowed:
#   clang-tidy-19 with the checked-in .clang-tidy (needs build/release/compile_commands.json),
#   cppcheck with the categories below; suppressions are inline, each with its reason.
#   scripts/lint.sh [--cppcheck-only] [BUILD_DIR]   default build/release (scripts/test.sh
#                                                   configures it)
# CI runs both (scripts/test.sh --with-lint); --cppcheck-only is the quick look (22 s against
# clang-tidy's ~20 CPU minutes).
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
echo "== clang-tidy-19 (.clang-tidy) over src/ drivers/"
# gcc-only warning options in the compile database are unknown to clang: not findings. clang's
# -Wconversion also means -Wsign-conversion, which gcc's (the compiler gate) does not.
run-clang-tidy-19 -quiet -p "$build" -j "$jobs" -extra-arg=-Wno-unknown-warning-option \
  -extra-arg=-Wno-sign-conversion \
  "$PWD/(src|drivers)/.*\.cpp$" > "$build/clang-tidy.log" 2>&1 || {
  grep -E "(warning|error):" "$build/clang-tidy.log" | sort -u | head -100
  echo "clang-tidy: findings above (full log: $build/clang-tidy.log)" >&2
  exit 1
}
echo "clang-tidy: no findings"
