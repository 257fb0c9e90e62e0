#!/usr/bin/env bash
# What the simulator writes agrees with FORMATS.md by an independent tool: the checker in
# ../shared/tools warps the ground of each frame into the previous one with the camera model of
# sequence.yaml and the ground-truth motion; its best along-track offset must be ~0.
# Rendered without body motion and on flush track: the checker assumes a rigid mount and ground
# in the rail plane (a raised bed lies 0.2 m below it and would read ~7 % off).
set -euo pipefail
bin=$1; src=$2
checker=$src/../shared/tools/check-sequence-geometry
if [ ! -x "$checker" ]; then echo "SKIP: $checker not found (../shared absent)"; exit 77; fi
if ! /usr/bin/python3 -c 'import numpy, cv2, yaml' 2>/dev/null; then
  echo "SKIP: /usr/bin/python3 lacks numpy/cv2/yaml (scripts/install-deps.sh installs them)"; exit 77
fi
tmp=$(mktemp -d); trap 'rm -rf "$tmp"' EXIT
cfg=$src/tests/integration/small-camera.yaml
for sc in cruise-80 accel-0-160 curve-r800; do
  "$bin" --config "$cfg" simulate --scenario "$sc" --start 12 --frames 10 --no-suspension --track flush \
    --drop-probability 0 --out "$tmp/$sc" -q
  /usr/bin/python3 "$checker" "$tmp/$sc" --pairs 6
done
# With a dropped frame the checker only uses consecutive pairs; a 40 m/s train still agrees.
"$bin" --config "$cfg" simulate --scenario cruise-80 --speed 144 --frames 10 --no-suspension --track flush \
  --drop-probability 0.1 --out "$tmp/fast" -q
/usr/bin/python3 "$checker" "$tmp/fast" --pairs 4
# A real photo as the ground texture (CC0 gravel from ../shared/data, 2 mm per texel).
texture=$src/../shared/data/ambientcg-via-convert_bim_to_pcd/textures/ballast.jpg
if [ -f "$texture" ]; then
  "$bin" --config "$cfg" simulate --scenario cruise-80 --texture "$texture" --frames 8 \
    --no-suspension --track flush --drop-probability 0 --out "$tmp/photo" -q
  "$bin" validate "$tmp/photo" >/dev/null
  /usr/bin/python3 "$checker" "$tmp/photo" --pairs 4
else
  echo "note: $texture absent, photo texture not checked"
fi
echo "PASS"
