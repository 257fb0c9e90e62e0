#!/usr/bin/env bash
# replay: short rendered cuts of three scenarios (the fixture `sequences`, render_sequences.sh,
# with the small camera) go through the odometer and the fusion with a
# small final distance error and mostly valid frames; the CAN frames it logs, decoded by canmatrix
# from config/trainmouse.dbc, say what the CSV says; CSV and CAN log are byte-identical run to
# run and for any --threads; position fixes make the chainage absolute and an outlier fix is
# rejected; a calibration mismatch, a missing sequence, a bad fixes file, a broken frame and a
# full disk are clear errors with the documented exit codes.
set -euo pipefail
bin=$1; src=$2; seqs=$3
tmp=$(mktemp -d); trap 'rm -rf "$tmp"' EXIT
cfg=$src/tests/integration/small-camera.yaml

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

# check_accuracy SEQ CSV: the final distance error inside the row's own bounds (s_lower_m ..
# s_upper_m) and under 1.5 % of the distance + 0.02 m, and at least 95 % of the rows valid.
# Distance = truth s_m minus the truth s_m of the first CSV row's t_ns. Uncalibrated on the
# simulator's ballasted bed with worn rails the scale is known to 1.4 % (docs/error-budget.md);
# it reads +0.8 % there (the running band off the head's centre). A bed left out reads -7 %.
check_accuracy() {
  awk -F, '
    FNR == 1 { next }
    FILENAME == ARGV[1] { truth[$1] = $2; next }
    {
      if (!($1 in truth)) { printf "FAIL: t_ns %s has no ground-truth row\n", $1; bad = 1; exit }
      if (rows == 0) s0 = truth[$1]
      rows++; valid += ($9 == 1)
      d = truth[$1] - s0; e = $2 - d; lo = $31 - d; hi = $32 - d
    }
    END {
      if (bad) exit 1
      if (rows == 0) { print "FAIL: no rows"; exit 1 }
      ae = e < 0 ? -e : e; ad = d < 0 ? -d : d
      limit = 0.015 * ad + 0.02
      printf "%d rows, %d valid (%.1f %%), distance %.3f m, final error %+.4f m (limit %.4f m, bounds %+.4f .. %+.4f m)\n",
             rows, valid, 100 * valid / rows, d, e, limit, lo, hi
      if (ae >= limit) { print "FAIL: final distance error too large"; exit 1 }
      if (!(lo <= 0 && hi >= 0)) { print "FAIL: the truth is outside the final bounds"; exit 1 }
      if (valid < 0.95 * rows) { print "FAIL: fewer than 95 % valid rows"; exit 1 }
    }' "$1/groundtruth.csv" "$2"
}

header='t_ns,s_m,v_mps,heading_rad,yaw_rate_rps,var_s,var_v,var_heading,valid,standstill,mouse_dx_px,mouse_dy_px,sigma_z,frame,status,keyframe,keyframe_switched,gain,match_ratio,pitch_rad,height_m,lateral_m,curvature_1pm,rail_rms_px,rail_points,mouse_s_m,mouse_v_mps,mouse_valid,a_mps2,cov_sv,s_lower_m,s_upper_m,v_lower_mps,v_upper_mps,chainage_absolute,direction,state,degraded_reasons,motion_start,scale_error,var_yaw_rate,sfm_status,sfm_keyframe,sfm_features,sfm_kept,sfm_rejected,sfm_yaw_rad,sfm_var_yaw,sfm_yaw_rate_rps,sfm_pitch_rate_rps,sfm_roll_rate_rps,sfm_rms_px,curvature_rate_1pm2,construction,bed_depth_m,raised_step,var_scale,head_width_m'
py=/usr/bin/python3
have_canmatrix=0
if "$py" -c 'import canmatrix.formats' >/dev/null 2>&1; then have_canmatrix=1; else
  echo "NOTE: $py has no canmatrix (python3-canmatrix): CAN logs are not decoded"; fi
check_can() {  # check_can CSV LOG
  [ "$have_canmatrix" = 1 ] || return 0
  "$py" "$src/tests/integration/check_can_log.py" --dbc "$src/config/trainmouse.dbc" --log "$2" \
    --csv "$1" 2>&1 | grep -v ' is not supported$' >"$tmp/can.txt" || true
  grep -q ' 0 mismatches' "$tmp/can.txt" || { echo "FAIL: CAN log vs CSV:"; cat "$tmp/can.txt"; exit 1; }
  tail -n 1 "$tmp/can.txt"
}

for scenario in cruise-80 accel-0-160 curve-r800; do
  seq=$seqs/$scenario
  [ -f "$seq/sequence.yaml" ] || { echo "FAIL: no rendered sequence $seq (fixture sequences)"; exit 1; }
  out=$tmp/$scenario
  run "$tmp/replay.log" -- "$bin" -c "$cfg" replay "$seq" --output "$out.csv" --can-log "$out.log"
  echo "== $scenario ($(($(wc -l <"$seq/track/frames.csv") - 1)) frames)"
  grep -E "valid frames|final distance error|speed error|NEES|bounds contain" "$tmp/replay.log"
  # Every valid frame's bounds hold the truth (the fusion's promise to the onboard unit).
  grep -q "bounds contain the truth: s 100.00 %, v 100.00 %" "$tmp/replay.log" ||
    { echo "FAIL: bounds do not contain the truth in every frame"; exit 1; }
  check_can "$out.csv" "$out.log"
  [ "$(head -n 1 "$out.csv")" = "$header" ] || { echo "FAIL: CSV header"; head -n 1 "$out.csv"; exit 1; }
  rows=$(($(wc -l <"$out.csv") - 1)); frames=$(($(wc -l <"$seq/track/frames.csv") - 1))
  [ "$rows" = "$frames" ] || { echo "FAIL: $rows CSV rows for $frames frames"; exit 1; }
  # Heading and yaw rate are estimated now (from the rails' curvature): numbers, not nan.
  awk -F, 'NR > 1 && ($4 == "nan" || $5 == "nan" || $8 == "nan") { exit 1 }' "$out.csv" ||
    { echo "FAIL: heading_rad / yaw_rate_rps / var_heading is nan"; exit 1; }
  # stderr is not a terminal here: no progress line.
  if grep -q $'\r' "$tmp/replay.log"; then echo "FAIL: progress line without a terminal"; exit 1; fi
  check_accuracy "$seq" "$out.csv"
done

# Determinism: the same run twice, and with a prefetch thread, give the same bytes.
seq=$seqs/cruise-80
out=$tmp/cruise-80
run "$tmp/replay.log" -- "$bin" -c "$cfg" replay "$seq" --output "$tmp/again.csv" --threads 1 -q \
  --can-log "$tmp/again.log"
run "$tmp/replay.log" -- "$bin" -c "$cfg" replay "$seq" --output "$tmp/threads2.csv" --threads 2 -q \
  --can-log "$tmp/threads2.log"
cmp "$out.csv" "$tmp/again.csv" || { echo "FAIL: two runs differ"; exit 1; }
cmp "$out.csv" "$tmp/threads2.csv" || { echo "FAIL: --threads 2 differs from --threads 1"; exit 1; }
cmp "$out.log" "$tmp/again.log" || { echo "FAIL: two CAN logs differ"; exit 1; }
cmp "$out.log" "$tmp/threads2.log" || { echo "FAIL: CAN log with --threads 2 differs"; exit 1; }

# Position fixes (surveyed references) from the truth at frames 20, 60, 100 of the accel-0-160
# cut (route chainage about 200 m there), each 3 ms after its frame: the chainage becomes
# absolute, near the truth and inside its bounds.
fseq=$seqs/accel-0-160
fixes() {  # fixes OUT ERROR_AT_60
  awk -F, -v err="$2" 'NR == 1 { print "t_ns,s_m,sigma_m,tag_id"; next }
    NR == 22 || NR == 62 || NR == 102 {
      e = (NR == 62) ? err : 0
      printf "%.0f,%.6f,0.05,%d\n", $1 + 3000000, $2 + $3 * 0.003 + e, NR }' \
    "$fseq/groundtruth.csv" >"$1"
}
fixes "$tmp/fixes.csv" 0
run "$tmp/fix.log" -- "$bin" -c "$cfg" replay "$fseq" --output "$tmp/fix.csv" --fixes "$tmp/fixes.csv" -q
grep -q "fixes accepted 2, rejected 0, late 0, dropped 0" "$tmp/fix.log" ||
  { echo "FAIL: fixes not used as expected"; cat "$tmp/fix.log"; exit 1; }
grep -q "bounds contain the truth: s 100.00 %" "$tmp/fix.log" ||
  { echo "FAIL: absolute chainage outside its bounds"; cat "$tmp/fix.log"; exit 1; }
awk -F, 'NR == FNR { if (FNR > 1) truth[$1] = $2; next }
  FNR > 1 && $35 == 1 { n++; if ($2 - truth[$1] > 0.2 || truth[$1] - $2 > 0.2) bad = 1 }
  END { if (n < 10 || bad) exit 1 }' "$fseq/groundtruth.csv" "$tmp/fix.csv" ||
  { echo "FAIL: absolute chainage not within 0.2 m of the truth"; exit 1; }
echo "fixes: chainage absolute, within 0.2 m of the truth and inside its bounds"
# The same fixes with the middle one 50 m off: gated, counted, the output flags it.
fixes "$tmp/outlier.csv" 50
run "$tmp/fix.log" -- "$bin" -c "$cfg" replay "$fseq" --output "$tmp/outlier.csv.out" \
  --fixes "$tmp/outlier.csv" -q
grep -q "fixes accepted 1, rejected 1" "$tmp/fix.log" ||
  { echo "FAIL: the 50 m outlier fix was not rejected"; cat "$tmp/fix.log"; exit 1; }
awk -F, 'FNR > 1 && int($38 / 16) % 2 == 1 { found = 1 } END { exit !found }' \
  "$tmp/outlier.csv.out" || { echo "FAIL: no row flags the rejected fix"; exit 1; }
echo "fixes: a 50 m outlier is rejected and flagged (degraded_tag_fix_rejected)"
# Bad fixes files: exit 2 naming file:line and column.
printf 't_ns,s_m,sigma_m\n100,5,0.1\n90,6,0.1\n' >"$tmp/badfix.csv"
expect_fail 2 "badfix.csv:3: t_ns: must increase" -- "$bin" -c "$cfg" replay "$seq" \
  --output "$tmp/x.csv" --fixes "$tmp/badfix.csv"
printf 't_ns,s_m,sigma_m\n100,5,0\n' >"$tmp/badfix.csv"
expect_fail 2 "badfix.csv:2: sigma_m: expected a number > 0" -- "$bin" -c "$cfg" replay "$seq" \
  --output "$tmp/x.csv" --fixes "$tmp/badfix.csv"
printf 't,s\n' >"$tmp/badfix.csv"
expect_fail 2 "badfix.csv:1: header must be" -- "$bin" -c "$cfg" replay "$seq" \
  --output "$tmp/x.csv" --fixes "$tmp/badfix.csv"
expect_fail 2 "cannot create the CAN log" -- "$bin" -c "$cfg" replay "$seq" --output "$tmp/x.csv" \
  --can-log "$tmp/no-such-dir/can.log"

# A calibration that is not the recording's: exit 2, every mismatching field named.
cp -r "$seq" "$tmp/bad"
cp "$seq/sequence.yaml" "$tmp/sequence.yaml.orig"
sed -i -e '0,/K: \[700,/s//K: [710,/' -e '0,/height_m: 2.6$/s//height_m: 2.5/' "$tmp/bad/sequence.yaml"
grep -q "K: \[710," "$tmp/bad/sequence.yaml" || { echo "FAIL: test could not edit K"; exit 1; }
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
head -n 11 "$out.csv" | cmp - "$tmp/bad.csv" || { echo "FAIL: partial CSV differs"; exit 1; }
expect_fail 1 "track/$broken" -- "$bin" -c "$cfg" replay "$tmp/bad" --output "$tmp/bad.csv" \
  --threads 2

# A full disk is an error, not a short file.
if [ -w /dev/full ]; then
  expect_fail 1 "/dev/full: write failed" -- "$bin" -c "$cfg" replay "$seq" --output /dev/full -q
fi
echo "PASS"
