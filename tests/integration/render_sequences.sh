#!/usr/bin/env bash
# The CTest fixture `sequences`: renders, once per test run, the short sequences the command-line
# tests replay (with the small camera of small-camera.yaml), into OUT, shared by those tests
# (they copy before changing anything). Rendering is deterministic, so OUT is reused when the
# binary, this script and the config are those it was rendered with (OUT/stamp).
#   render_sequences.sh TRAINMOUSE SOURCE_DIR OUT
set -euo pipefail
bin=$1; src=$2; out=$3
cfg=$src/tests/integration/small-camera.yaml
# name:scenario:simulate-args
cuts=(
  "cruise-80:--scenario cruise-80 --frames 90"
  "accel-0-160:--scenario accel-0-160 --start 20 --duration 2"
  "curve-r800:--scenario curve-r800 --start 8 --duration 1.5"
)
stamp=$( (sha256sum "$bin" "$0" "$cfg" | cut -d' ' -f1; printf '%s\n' "${cuts[@]}") | sha256sum | cut -c1-16)
if [ -f "$out/stamp" ] && [ "$(cat "$out/stamp")" = "$stamp" ]; then
  echo "sequences: reused $out (stamp $stamp)"
  exit 0
fi
rm -rf "$out"
mkdir -p "$out"
for cut in "${cuts[@]}"; do
  name=${cut%%:*}
  # shellcheck disable=SC2086
  "$bin" -c "$cfg" --log-level warn simulate ${cut#*:} --quiet --out "$out/$name" >"$out/$name.log" 2>&1 ||
    { cat "$out/$name.log"; echo "FAIL: rendering $name"; exit 1; }
  echo "sequences: $name, $(($(wc -l <"$out/$name/track/frames.csv") - 1)) frames ($SECONDS s)"
done
echo "$stamp" >"$out/stamp"
