#!/usr/bin/env bash
# Honesty of distance, speed and their bounds on the real track, over variations the estimator was
# not tuned on, rendered by the independent ray caster (tests/tools/raycast, written apart from
# the simulator) and by the project's own simulator. Prints one row per cell (score_replay.py).
#
#   tests/bench/bench_realtrack.sh [BIN] [OUT_DIR] [FRAMES]
#
# BIN: the trainmouse binary (default build/release/src/app/trainmouse); OUT_DIR: where the
# sequences and runs go (default build/bench-realtrack; sequences are reused when their
# parameters, and for the simulator's cells the binary, did not change); FRAMES: frames per cell
# (default 90). Cells run one after another; a 90-frame ballasted cell of the ray caster takes
# about 2.5 min on one core, a simulator cell about 15 s.
set -euo pipefail
here=$(cd "$(dirname "$0")/../.." && pwd)
bin=${1:-$here/build/release/src/app/trainmouse}
out=${2:-$here/build/bench-realtrack}
frames=${3:-90}
py=/usr/bin/python3
caster=$here/tests/tools/raycast/raycast_track.py
config=$here/tests/integration/small-camera.yaml
mkdir -p "$out"
shared=$here/../shared/data/ambientcg-via-convert_bim_to_pcd/textures

# name | generator | arguments. Speed changes stay within what a train does (about 1.8 m/s^2
# over the 1.5 s of 90 frames): the fusion's motion model is a train's, and a cell that asks for
# 1.7 g tests a vehicle the unit is not made for.
cells=(
  "rc-ballasted-0.20|raycast|--track ballasted --crib-depth 0.20 --profile cruise --speed-kmh 95 --seed 3"
  "rc-flush-paving|raycast|--track flush --profile cruise --speed-kmh 95 --seed 4"
  "rc-ballasted-0.17-photo-accel|raycast|--track ballasted --crib-depth 0.17 --profile accel --v0-kmh 60 --v1-kmh 70 --seed 5 @TEXTURE@"
  "rc-slab-0.17|raycast|--track slab --slab-depth 0.17 --profile cruise --speed-kmh 80 --seed 6"
  "rc-ballasted-wander-noblur|raycast|--track ballasted --crib-depth 0.22 --gauge-wander-mm 1.5 --gauge-offset-mm 3 --no-motion-blur --ss 1 --profile brake --v0-kmh 110 --v1-kmh 100 --seed 7"
  "sim-cruise-80|sim|--scenario cruise-80"
  "sim-tunnel-100-slab|sim|--scenario tunnel-100"
  "sim-curve-r800|sim|--scenario curve-r800 --start 8"
  "sim-level-crossing-40|sim|--scenario cruise-80 --start 0.5 --speed 40"
  "sim-new-rails|sim|--scenario cruise-80 --start 2 --rail-wear new"
  "sim-rusty-rails|sim|--scenario cruise-80 --start 2 --rail-wear rusty"
  "sim-cribs-0.24-relief-0.05|sim|--scenario cruise-80 --start 2 --crib-depth 0.24 --relief 0.05"
  "sim-wander-3mm-widening-10|sim|--scenario curve-r800 --start 8 --gauge-wander-mm 3 --gauge-widening-mm 10"
  "sim-photo-ballast|sim|--scenario cruise-80 --start 2 --texture @SHARED@/ballast.jpg"
  "sim-photo-shoulder|sim|--scenario cruise-80 --start 2 --texture @SHARED@/shoulder.jpg"
  "sim-flush-photo-road|sim|--scenario cruise-80 --start 2 --track flush --texture @SHARED@/road.jpg"
)

done_cells=()
printf '%-34s %8s %9s %9s %8s %7s %7s %7s %6s %6s %7s\n' cell dist_m final_% worst_% v_rms s_can v_can s_3sig nees_s nees_v hdg3sig
for cell in "${cells[@]}"; do
  IFS='|' read -r name gen args <<<"$cell"
  if [[ $args == *@TEXTURE@* || $args == *@SHARED@* ]]; then
    if [[ -f $shared/ballast.jpg ]]; then
      args=${args//@TEXTURE@/--texture $shared/ballast.jpg}
      args=${args//@SHARED@/$shared}
    else
      echo "$name: skipped, ../shared/data is absent (photo texture)"; continue
    fi
  fi
  seq=$out/$name
  stamp="$gen $args $frames"
  # The simulator is part of the binary: its cells are rendered again when the binary changes.
  [[ $gen == sim ]] && stamp="$stamp $(sha256sum "$bin" | cut -c1-16)"
  if [[ ! -f $seq/.stamp || $(cat "$seq/.stamp") != "$stamp" ]]; then
    rm -rf "$seq"
    if [[ $gen == raycast ]]; then
      # shellcheck disable=SC2086
      $py "$caster" -q --half --frames "$frames" $args "$seq" >"$out/$name.render.log" 2>&1
    else
      # shellcheck disable=SC2086
      "$bin" -c "$config" simulate $args --frames "$frames" --out "$seq" -q >"$out/$name.render.log" 2>&1
    fi
    echo "$stamp" >"$seq/.stamp"
  fi
  "$bin" -c "$config" replay "$seq" -o "$out/$name.csv" -q >"$out/$name.replay.log" 2>&1 || {
    echo "$name: replay failed, see $out/$name.replay.log"; continue; }
  $py "$here/tests/bench/score_replay.py" "$out/$name.csv" "$seq" --json >"$out/$name.json"
  done_cells+=("$name")
  $py - "$name" "$out/$name.json" <<'PY'
import json, sys
name, j = sys.argv[1], json.load(open(sys.argv[2]))
pct = lambda k: 100.0 * j[k] if j.get(k) is not None else float('nan')
num = lambda k: j[k] if j.get(k) is not None else float('nan')
print('%-34s %8.2f %9.4f %9.4f %8.3f %7.2f %7.2f %7.2f %6.2f %6.2f %7.1f' % (
    name, num('distance_travelled_m'), num('final_distance_error_pct'), num('worst_envelope_pct'),
    num('speed_error_rms_kmh'), pct('s_bounds_coverage'), pct('v_bounds_coverage'),
    pct('s_within_3sigma'), num('nees_s_mean'), num('nees_v_mean'), pct('heading_within_3sigma')))
PY
done

# The scale error is one draw per cell: its NEES within one cell says how this cell's rails fell,
# not whether the prior is right. Across the cells, the final error over its own sigma is.
$py - "$out" "${done_cells[@]}" <<'PY'
import csv, json, math, sys
out, cells = sys.argv[1], sys.argv[2:]
z2 = []
for name in cells:
    j = json.load(open(f"{out}/{name}.json"))
    rows = [r for r in csv.DictReader(open(f"{out}/{name}.csv")) if r["valid"] == "1"]
    if not rows or j.get("final_distance_error_m") is None:
        continue
    var = float(rows[-1]["var_s"])
    if var > 0:
        z2.append(j["final_distance_error_m"] ** 2 / var)
if z2:
    print("across %d cells: final distance error / its sigma: mean square %.2f (honest 1), "
          "largest %.2f sigma" % (len(z2), sum(z2) / len(z2), math.sqrt(max(z2))))
PY
