#!/usr/bin/env bash
# replay: short rendered cuts of three scenarios go through the odometer with a small final
# distance error and mostly valid frames; the CSV is byte-identical run to run and for any
# --threads; a calibration mismatch, a missing sequence, a broken frame and a full disk are
# clear errors with the documented exit codes.
set -euo pipefail
bin=$1; src=$2
tmp=$(mktemp -d); trap 'rm -rf "$tmp"' EXIT
cfg=$src/config/trainmouse.yaml

run() {  # run LOG -- command...: keeps stdout+stderr in LOG, shows it on failure
  local log=$1; shift 2
  set +e; "$@" >"$log" 2>&1; local rc=$?; set -e
  if [ "$rc" != 0 ]; then echo "FAIL: $* -> exit $rc:"; cat "$log"; exit 1; fi
}

expect_fail() {  # expect_fail CODE PATTERN -- command...
  local code=$1 pattern=$2; shift 3
  set +e; "$@" >"$tmp/out" 2>"$tmp/err"; local rc=$?; set -e
  if [ "$rc" != "$code" ] || ! grep -qF -- "$pattern" "$tmp/err"; then
    echo "FAIL: $* -> exit $rc (want $code, stderr with '$pattern'), stderr:"; cat "$tmp/err"
    exit 1
  fi
}

# check_accuracy SEQ CSV: final |distance error| < 0.2 % of the distance + 0.02 m, and at least
# 95 % of the rows valid. Distance = truth s_m minus the truth s_m of the first CSV row's t_ns.
check_accuracy() {
  awk -F, '
    FNR == 1 { next }
    FILENAME == ARGV[1] { truth[$1] = $2; next }
    {
      if (!($1 in truth)) { printf "FAIL: t_ns %s has no ground-truth row\n", $1; bad = 1; exit }
      if (rows == 0) s0 = truth[$1]
      rows++; valid += ($9 == 1)
      d = truth[$1] - s0; e = $2 - d
    }
    END {
      if (bad) exit 1
      if (rows == 0) { print "FAIL: no rows"; exit 1 }
      ae = e < 0 ? -e : e; ad = d < 0 ? -d : d
      limit = 0.002 * ad + 0.02
      printf "%d rows, %d valid (%.1f %%), distance %.3f m, final error %+.4f m (limit %.4f m)\n",
             rows, valid, 100 * valid / rows, d, e, limit
      if (ae >= limit) { print "FAIL: final distance error too large"; exit 1 }
      if (valid < 0.95 * rows) { print "FAIL: fewer than 95 % valid rows"; exit 1 }
    }' "$1/groundtruth.csv" "$2"
}

header='t_ns,s_m,v_mps,heading_rad,yaw_rate_rps,var_s,var_v,var_heading,valid,standstill,mouse_dx_px,mouse_dy_px,sigma_z,frame,status,keyframe,keyframe_switched,gain,match_ratio,pitch_rad,height_m,lateral_m,curvature_1pm,rail_rms_px,rail_points'

for cut in cruise-80:0:2 accel-0-160:20:2 curve-r800:8:2; do
  IFS=: read -r scenario start duration <<<"$cut"
  seq=$tmp/$scenario
  run "$tmp/sim.log" -- "$bin" -c "$cfg" simulate --scenario "$scenario" --start "$start" \
    --duration "$duration" --out "$seq" -q
  run "$tmp/replay.log" -- "$bin" -c "$cfg" replay "$seq" --output "$seq.csv"
  echo "== $scenario ($start s + $duration s)"
  grep -E "valid frames|final distance error|speed error" "$tmp/replay.log"
  [ "$(head -n 1 "$seq.csv")" = "$header" ] || { echo "FAIL: CSV header"; head -n 1 "$seq.csv"; exit 1; }
  rows=$(($(wc -l <"$seq.csv") - 1)); frames=$(($(wc -l <"$seq/track/frames.csv") - 1))
  [ "$rows" = "$frames" ] || { echo "FAIL: $rows CSV rows for $frames frames"; exit 1; }
  # Not estimated yet: heading, yaw rate and their variance are literally "nan".
  awk -F, 'NR > 1 && ($4 != "nan" || $5 != "nan" || $8 != "nan") { exit 1 }' "$seq.csv" ||
    { echo "FAIL: heading_rad / yaw_rate_rps / var_heading not nan"; exit 1; }
  # stderr is not a terminal here: no progress line.
  if grep -q $'\r' "$tmp/replay.log"; then echo "FAIL: progress line without a terminal"; exit 1; fi
  check_accuracy "$seq" "$seq.csv"
done

# Determinism: the same run twice, and with a prefetch thread, give the same bytes.
seq=$tmp/cruise-80
run "$tmp/replay.log" -- "$bin" -c "$cfg" replay "$seq" --output "$tmp/again.csv" --threads 1 -q
run "$tmp/replay.log" -- "$bin" -c "$cfg" replay "$seq" --output "$tmp/threads2.csv" --threads 2 -q
cmp "$seq.csv" "$tmp/again.csv" || { echo "FAIL: two runs differ"; exit 1; }
cmp "$seq.csv" "$tmp/threads2.csv" || { echo "FAIL: --threads 2 differs from --threads 1"; exit 1; }

# A calibration that is not the recording's: exit 2, every mismatching field named.
cp -r "$seq" "$tmp/bad"
cp "$seq/sequence.yaml" "$tmp/sequence.yaml.orig"
sed -i -e '0,/K: \[1400,/s//K: [1410,/' -e '0,/height_m: 2.6$/s//height_m: 2.5/' "$tmp/bad/sequence.yaml"
grep -q "K: \[1410," "$tmp/bad/sequence.yaml" || { echo "FAIL: test could not edit K"; exit 1; }
expect_fail 2 "cameras.track.K" -- "$bin" -c "$cfg" replay "$tmp/bad" --output "$tmp/bad.csv"
grep -qF "$tmp/bad/sequence.yaml: cameras.track.mount.height_m = 2.5 does not match $cfg cameras.track.mount.height_m = 2.6" \
  "$tmp/err" || { echo "FAIL: height mismatch not reported"; cat "$tmp/err"; exit 1; }
expect_fail 2 "does not exist" -- "$bin" -c "$cfg" replay "$tmp/no-such-seq" --output "$tmp/x.csv"
expect_fail 2 "--threads" -- "$bin" -c "$cfg" replay "$seq" --output "$tmp/x.csv" --threads 0

# A frame that cannot be read: exit 1 naming the file; the rows before it stay a valid CSV.
cp "$tmp/sequence.yaml.orig" "$tmp/bad/sequence.yaml"
broken=$(awk -F, 'NR == 12 { print $3 }' "$tmp/bad/track/frames.csv")  # the 11th frame
printf 'not a png' >"$tmp/bad/track/$broken"
expect_fail 1 "track/$broken" -- "$bin" -c "$cfg" replay "$tmp/bad" --output "$tmp/bad.csv"
[ "$(wc -l <"$tmp/bad.csv")" = 11 ] || { echo "FAIL: want header + 10 rows"; cat "$tmp/bad.csv"; exit 1; }
head -n 11 "$seq.csv" | cmp - "$tmp/bad.csv" || { echo "FAIL: partial CSV differs"; exit 1; }
expect_fail 1 "track/$broken" -- "$bin" -c "$cfg" replay "$tmp/bad" --output "$tmp/bad.csv" \
  --threads 2

# A full disk is an error, not a short file.
if [ -w /dev/full ]; then
  expect_fail 1 "/dev/full: write failed" -- "$bin" -c "$cfg" replay "$seq" --output /dev/full -q
fi
echo "PASS"
