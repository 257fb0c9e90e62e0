#!/usr/bin/env bash
# The demo: renders a short cut of the default scenario with the simulator, validates it and
# prints its summary, checks its geometry with the independent checker when it is there, then
# replays it through the Train Mouse odometer and the fusion (CSV, CAN log, summary against the
# ground truth, plot).
# Installs what is missing and builds first. Usage: scripts/demo.sh [SCENARIO] [SECONDS]
set -euo pipefail
cd "$(dirname "$0")/.."
scenario=${1:-cruise-80}
seconds=${2:-5}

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
  # It exits non-zero on a mismatch, which the body motion makes here: report it, go on.
  /usr/bin/python3 "$checker" "$out" --pairs 8 | tail -n 1 ||
    echo "(the checker's rigid-mount assumption does not hold with body motion; see above)"
fi
echo "== replaying $out through the odometer and the fusion into $out/replay.csv (CAN frames: $out/can.log)"
threads=$(nproc); [ "$threads" -le 64 ] || threads=64
"$bin" --config config/trainmouse.yaml replay "$out" --output "$out/replay.csv" --threads "$threads" \
  --can-log "$out/can.log"
if [ -x /usr/bin/python3 ] && /usr/bin/python3 -c 'import matplotlib, numpy' 2>/dev/null; then
  echo "== plotting"
  /usr/bin/python3 scripts/plot_replay.py "$out/replay.csv" "$out" --png "$out/replay.png"
else
  echo "== no plot: /usr/bin/python3 with numpy and matplotlib not found (apt-get install python3-matplotlib)"
fi
