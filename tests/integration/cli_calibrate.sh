#!/usr/bin/env bash
# calibrate: a rendered cut with two surveyed fixes writes the unit's scale calibration (format,
# fingerprint, fixes counted); a replay whose config names it starts from it and says so; a
# corrupt or foreign file is ignored with a warning naming the file and the field, and the run
# goes on from the error budget; one fix alone writes nothing and fails with a clear message; a
# run's CSV with the same fixes gives the same calibration, and one that cannot is refused.
set -euo pipefail
bin=$1; src=$2; seqs=$3
tmp=$(mktemp -d); trap 'rm -rf "$tmp"' EXIT
seq=$seqs/cruise-80
fail() { echo "FAIL: $*"; exit 1; }

# Fixes from the truth at frames 10 and 80, 1 cm.
awk -F, 'NR == 1 { print "t_ns,s_m,sigma_m"; next }
         NR == 12 || NR == 82 { print $1 "," $2 ",0.01" }' "$seq/groundtruth.csv" >"$tmp/fixes.csv"
head -2 "$tmp/fixes.csv" | tail -1 >/dev/null
"$bin" -c "$src/tests/integration/small-camera.yaml" calibrate "$seq" --fixes "$tmp/fixes.csv" \
  --out "$tmp/cal.yaml" -q >"$tmp/cal.log" 2>&1 || { cat "$tmp/cal.log"; fail "calibrate"; }
grep -q "scale calibration written to $tmp/cal.yaml" "$tmp/cal.log" || { cat "$tmp/cal.log"; fail "no message"; }
grep -q '^format: trainmouse-scale-calibration/1$' "$tmp/cal.yaml" || fail "format line"
grep -q '^fixes: 2$' "$tmp/cal.yaml" || { cat "$tmp/cal.yaml"; fail "fixes: 2"; }

# A config that names it.
sed "s|^fusion:|fusion:|" "$src/tests/integration/small-camera.yaml" >"$tmp/cfg.yaml"
if grep -q '^fusion:' "$tmp/cfg.yaml"; then
  sed -i "s|^fusion:|fusion:\n  calibration_file: $tmp/cal.yaml|" "$tmp/cfg.yaml"
else
  printf 'fusion:\n  calibration_file: %s\n' "$tmp/cal.yaml" >>"$tmp/cfg.yaml"
fi
"$bin" -c "$tmp/cfg.yaml" replay "$seq" -o "$tmp/a.csv" -q >"$tmp/a.log" 2>&1 || { cat "$tmp/a.log"; fail "replay"; }
grep -q "scale calibration from $tmp/cal.yaml" "$tmp/a.log" || { cat "$tmp/a.log"; fail "not read"; }

# Corrupt: a number that is not one.
sed 's/^distance_m: .*/distance_m: lots/' "$tmp/cal.yaml" >"$tmp/bad.yaml"
cp "$tmp/bad.yaml" "$tmp/cal.yaml"
"$bin" -c "$tmp/cfg.yaml" replay "$seq" -o "$tmp/b.csv" -q >"$tmp/b.log" 2>&1 || { cat "$tmp/b.log"; fail "replay with a corrupt file"; }
grep -q "scale calibration ignored.*$tmp/cal.yaml.*distance_m" "$tmp/b.log" || { cat "$tmp/b.log"; fail "corrupt not reported"; }

# Foreign: another camera (the default config's full-size camera) reads the same file.
"$bin" -c "$src/tests/integration/small-camera.yaml" calibrate "$seq" --fixes "$tmp/fixes.csv" \
  --out "$tmp/cal.yaml" -q >/dev/null 2>&1 || fail "calibrate again"
sed "s|^\(camera_fingerprint: \).*|\1\"0000000000000000\"|" "$tmp/cal.yaml" >"$tmp/f.yaml"
cp "$tmp/f.yaml" "$tmp/cal.yaml"
"$bin" -c "$tmp/cfg.yaml" replay "$seq" -o "$tmp/c.csv" -q >"$tmp/c.log" 2>&1 || { cat "$tmp/c.log"; fail "replay with a foreign file"; }
grep -q "scale calibration ignored.*camera_fingerprint" "$tmp/c.log" || { cat "$tmp/c.log"; fail "foreign not reported"; }
cmp -s "$tmp/b.csv" "$tmp/c.csv" || fail "an ignored file changed the output"

# One fix: nothing written.
head -2 "$tmp/fixes.csv" >"$tmp/one.csv"
set +e
"$bin" -c "$src/tests/integration/small-camera.yaml" calibrate "$seq" --fixes "$tmp/one.csv" \
  --out "$tmp/none.yaml" -q >"$tmp/one.log" 2>&1
rc=$?
set -e
[ "$rc" = 1 ] || { cat "$tmp/one.log"; fail "one fix: exit $rc, want 1"; }
grep -q "two or more fixes are needed" "$tmp/one.log" || { cat "$tmp/one.log"; fail "one fix message"; }
[ ! -e "$tmp/none.yaml" ] || fail "one fix wrote a file"
# From a run's CSV (no images): a replay without fixes, then the same fixes. It must agree with
# the sequence's calibration to a small part of its sigma (both read the fusion's distance).
"$bin" -c "$src/tests/integration/small-camera.yaml" calibrate "$seq" --fixes "$tmp/fixes.csv" \
  --out "$tmp/seq.yaml" -q >/dev/null 2>&1 || fail "calibrate the sequence"
"$bin" -c "$src/tests/integration/small-camera.yaml" replay "$seq" -o "$tmp/run.csv" -q \
  >/dev/null 2>&1 || fail "replay for the run CSV"
"$bin" -c "$src/tests/integration/small-camera.yaml" calibrate "$tmp/run.csv" \
  --fixes "$tmp/fixes.csv" --out "$tmp/run.yaml" >"$tmp/run.log" 2>&1 || { cat "$tmp/run.log"; fail "calibrate RUN.csv"; }
grep -q "from the run's CSV" "$tmp/run.log" || { cat "$tmp/run.log"; fail "RUN.csv message"; }
/usr/bin/python3 - "$tmp/seq.yaml" "$tmp/run.yaml" <<'PY' || fail "RUN.csv and SEQ calibrations disagree"
import sys, yaml
a, b = (yaml.safe_load(open(p)) for p in sys.argv[1:3])
ka, kb = a["scale_error"][1], b["scale_error"][1]
sa = a["covariance"][1][1] ** 0.5
print("ballasted scale: sequence %+.5f +- %.5f, run CSV %+.5f +- %.5f" % (ka, sa, kb, b["covariance"][1][1] ** 0.5))
sys.exit(0 if abs(ka - kb) < 0.5 * sa and b["fixes"] == 2 else 1)
PY
# A run CSV without fixes, and one whose fusion used fixes: clear refusals.
set +e
"$bin" -c "$src/tests/integration/small-camera.yaml" calibrate "$tmp/run.csv" --out "$tmp/x.yaml" \
  >"$tmp/nofix.log" 2>&1
rc=$?
set -e
[ "$rc" = 2 ] && grep -q "give the surveyed fixes with --fixes" "$tmp/nofix.log" || { cat "$tmp/nofix.log"; fail "RUN.csv without --fixes: exit $rc"; }
"$bin" -c "$src/tests/integration/small-camera.yaml" replay "$seq" --fixes "$tmp/fixes.csv" \
  -o "$tmp/fixed.csv" -q >/dev/null 2>&1 || fail "replay with fixes"
set +e
"$bin" -c "$src/tests/integration/small-camera.yaml" calibrate "$tmp/fixed.csv" --fixes "$tmp/fixes.csv" \
  --out "$tmp/x.yaml" >"$tmp/fixed.log" 2>&1
rc=$?
set -e
[ "$rc" = 2 ] && grep -q "the run used fixes or a scale calibration" "$tmp/fixed.log" || { cat "$tmp/fixed.log"; fail "RUN.csv of a fixed run: exit $rc"; }
[ ! -e "$tmp/x.yaml" ] || fail "a refused RUN.csv wrote a file"
echo "cli_calibrate: ok"
