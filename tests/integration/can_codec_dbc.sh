#!/usr/bin/env bash
# can_codec_dbc TOOL SOURCE_DIR: config/trainmouse.dbc and the C++ CAN codec describe the same
# frames (checked by canmatrix, an independent DBC decoder), and the check bites: copies of the
# DBC with one factor changed, one signal removed, or one E2E data ID changed must fail it.
# Exit 77 (skipped) when /usr/bin/python3 (or $TRAINMOUSE_DBC_PYTHON) has no canmatrix
# (Debian: apt install python3-canmatrix).
set -euo pipefail
tool=$1; src=$2
py=${TRAINMOUSE_DBC_PYTHON:-/usr/bin/python3}  # Debian python3-canmatrix lives there
checker=$src/tests/integration/check_can_dbc.py
dbc=$src/config/trainmouse.dbc
tmp=$(mktemp -d); trap 'rm -rf "$tmp"' EXIT

if ! "$py" -c 'import canmatrix.formats' >/dev/null 2>&1; then
  echo "SKIP: $py cannot import canmatrix (install python3-canmatrix); DBC not checked"
  exit 77
fi

"$tool" layout >"$tmp/layout.json"
"$tool" samples "$tmp/samples.log" "$tmp/samples.json"

check() {  # check DBC OUT: runs the checker, keeps its output; canmatrix's format notes dropped
  set +e
  "$py" "$checker" --dbc "$1" --layout "$tmp/layout.json" --log "$tmp/samples.log" \
    --samples "$tmp/samples.json" 2>&1 | grep -v ' is not supported$' >"$2"
  local rc=${PIPESTATUS[0]}
  set -e
  return "$rc"
}

if ! check "$dbc" "$tmp/real.out"; then
  cat "$tmp/real.out"; echo "FAIL: $dbc does not match the C++ codec"; exit 1
fi
cat "$tmp/real.out"

# must_fail NAME PATTERN SED-EXPRESSION: a perturbed copy must fail the check with PATTERN.
must_fail() {
  local name=$1 pattern=$2 expr=$3 copy=$tmp/$1.dbc
  sed -e "$expr" "$dbc" >"$copy"
  if cmp -s "$dbc" "$copy"; then echo "FAIL: perturbation '$name' changed nothing"; exit 1; fi
  if check "$copy" "$tmp/$name.out"; then
    cat "$tmp/$name.out"; echo "FAIL: perturbation '$name' was not detected"; exit 1
  fi
  if ! grep -qF -- "$pattern" "$tmp/$name.out"; then
    cat "$tmp/$name.out"; echo "FAIL: perturbation '$name' failed without '$pattern'"; exit 1
  fi
  echo "ok: perturbation '$name' detected ($(grep -c '^MISMATCH' "$tmp/$name.out") mismatches)"
}
must_fail speed_factor "TM_Position.Speed: factor DBC 0.02, C++ 0.01" \
  's/^\( SG_ Speed : 48|16@1- \)(0\.01,0)/\1(0.02,0)/'
must_fail missing_signal "signal Standstill is in C++ but not in the DBC" \
  '/^ SG_ Standstill : /d'
must_fail data_id "E2EDataID DBC 21599, C++ 21506" \
  's/^BA_ "E2EDataID" BO_ 385 21506;/BA_ "E2EDataID" BO_ 385 21599;/'
echo "can_codec_dbc: OK"
