#!/usr/bin/env bash
# The fusion's honesty and accuracy per scenario, one table: rendered cuts of every built-in
# scenario (cached, rendering is the slow part) replayed through the daemon's navigation step
# (`trainmouse replay`, the same code as the loop), against the exact ground truth.
#   tests/bench/bench_fusion.sh [--bin BIN] [--config FILE] [--cache DIR] [--seconds N]
#                               [--scenarios a,b] [--render-only]
# Targets (issue: fusion + CAN): NEES of position and speed inside its 95 % chi-square interval
# for >= 90 % of frames; bounds containing the truth in >= 99.9 % of frames; the bounds well
# inside the ETCS envelope 5 m + 5 % of distance.
set -euo pipefail
root=$(cd "$(dirname "$0")/../.." && pwd)
bin=$root/build/release/src/app/trainmouse
cfg=$root/config/trainmouse.yaml
cache=$root/build/bench-cache
seconds=10
only=""
render_only=0
while [ $# -gt 0 ]; do
  case "$1" in
    --bin) bin=$2; shift 2 ;;
    --config) cfg=$2; shift 2 ;;
    --cache) cache=$2; shift 2 ;;
    --seconds) seconds=$2; shift 2 ;;
    --scenarios) only=$2; shift 2 ;;
    --render-only) render_only=1; shift ;;
    *) echo "usage: $0 [--bin BIN] [--config FILE] [--cache DIR] [--seconds N] [--scenarios a,b] [--render-only]" >&2; exit 2 ;;
  esac
done
[ -x "$bin" ] || { echo "bench_fusion: $bin not built (cmake --build --preset release)" >&2; exit 2; }

# scenario:start (s): each cut holds what the scenario is about (the stop, the portal, ...).
cuts="standstill-start:0 cruise-80:8 accel-0-160:0 brake-140-0:34 curve-r800:4 occlusion-80:4 tunnel-100:10"
mkdir -p "$cache"
out=$(mktemp -d); trap 'rm -rf "$out"' EXIT

rows=()
for cut in $cuts; do
  IFS=: read -r scenario start <<<"$cut"
  if [ -n "$only" ] && [[ ",$only," != *",$scenario,"* ]]; then continue; fi
  seq=$cache/$scenario-$start-$seconds
  if [ ! -d "$seq" ]; then
    # Rendered aside and renamed when complete: an interrupted or concurrent run never leaves
    # a half sequence in the cache.
    partial=$seq.partial-$$
    rm -rf "$partial"
    echo "bench_fusion: rendering $scenario from $start s for $seconds s into $seq" >&2
    "$bin" -c "$cfg" simulate --scenario "$scenario" --start "$start" --duration "$seconds" \
      --out "$partial" -q >/dev/null
    mv -T "$partial" "$seq" 2>/dev/null || rm -rf "$partial"
  fi
  [ "$render_only" = 1 ] && continue
  "$bin" -c "$cfg" replay "$seq" --output "$out/$scenario.csv" --can-log "$out/$scenario.log" -q \
    >"$out/$scenario.txt" 2>"$out/$scenario.err" || { cat "$out/$scenario.err" >&2; exit 1; }
  rows+=("$(awk -v name="$scenario" '
    /^valid frames:/ { valid = $4; gsub(/[()]/, "", valid) }
    /final distance error:/ { err = $4; pct = $6; gsub(/[()]/, "", pct) }
    /distance travelled:/ { dist = $3 }
    /speed error: rms/ { vrms = $4 }
    /NEES inside/ { ns = $7; nv = $10; nsv = $13; gsub(/[%,]/, "", ns); gsub(/[%,]/, "", nv); gsub(/[%,]/, "", nsv)
                    ms = $18; mv = $19; msv = $20; gsub(/,/, "", ms); gsub(/,/, "", mv) }
    /bounds contain the truth/ { cs = $6; cv = $9; ratio = $14; gsub(/[%,;]/, "", cs); gsub(/[%,;]/, "", cv) }
    /^fusion:/ { rej = $6; gsub(/,/, "", rej) }
    END { printf "| %-16s | %7.1f | %6s | %+8s | %+8s | %6s | %5s | %5s | %5s | %4s %4s %4s | %6s | %6s | %6s | %4s |",
                 name, dist, valid, err, pct, vrms, ns, nv, nsv, ms, mv, msv, cs, cv, ratio, rej }' "$out/$scenario.txt")")
done
[ "$render_only" = 1 ] && exit 0

echo "fusion per scenario ($seconds s cuts, config $cfg)"
echo "| scenario         | dist m  | valid% | err m    | err %    | v rms  | NEES s in% | v in% | sv in% | means s v sv   | s cov% | v cov% | bound/ETCS | rej |"
echo "|------------------|---------|--------|----------|----------|--------|-------|-------|-------|----------------|--------|--------|--------|-----|"
for r in "${rows[@]}"; do echo "$r"; done
echo "targets: NEES inside >= 90 % (s, v and joint); bounds contain the truth >= 99.9 %; bound/ETCS well below 1"
