#!/usr/bin/env bash
# The demo: renders a short cut of the default scenario with the simulator, validates it and
# prints its summary, then checks its geometry with the independent checker when it is there.
# Installs what is missing and builds first. Usage: scripts/demo.sh [SCENARIO] [SECONDS]
set -euo pipefail
cd "$(dirname "$0")/.."
scenario=${1:-cruise-80}
seconds=${2:-1}

scripts/install-deps.sh
cmake --preset release >/dev/null
cmake --build --preset release -j "$(nproc)" --target trainmouse

out=build/demo/$scenario
rm -rf "$out"
bin=build/release/src/app/trainmouse
echo "== rendering $seconds s of $scenario into $out"
"$bin" --config config/trainmouse.yaml simulate --scenario "$scenario" --duration "$seconds" --out "$out"
echo "== validating $out"
"$bin" validate "$out"
checker=../shared/tools/check-sequence-geometry
if [ -x "$checker" ] && [ -x /usr/bin/python3 ]; then
  echo "== independent geometry check ($checker; it assumes a rigid mount, the render has body bounce and pitch)"
  /usr/bin/python3 "$checker" "$out" --pairs 8 | tail -n 1
fi
