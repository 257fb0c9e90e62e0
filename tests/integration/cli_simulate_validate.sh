#!/usr/bin/env bash
# simulate writes a sequence that validate accepts; the same seed gives the same bytes.
set -euo pipefail
bin=$1; src=$2
tmp=$(mktemp -d); trap 'rm -rf "$tmp"' EXIT
cfg=$src/tests/integration/small-camera.yaml

"$bin" --config "$cfg" simulate --scenario standstill-start --frames 6 --seed 5 --out "$tmp/a" -q
"$bin" --config "$cfg" simulate --scenario standstill-start --frames 6 --seed 5 --out "$tmp/b" -q
diff -r "$tmp/a" "$tmp/b" || { echo "FAIL: same seed, different output"; exit 1; }

out=$("$bin" validate "$tmp/a")
echo "$out"
grep -q "valid" <<<"$out" || { echo "FAIL: validate did not accept"; exit 1; }
grep -q "track frames: 6" <<<"$out" || { echo "FAIL: summary frame count"; exit 1; }

# --list names every scenario; an unknown one is refused with exit code 2.
"$bin" simulate --list | grep -q "tunnel-100" || { echo "FAIL: --list"; exit 1; }
set +e
"$bin" --config "$cfg" simulate --scenario no-such --out "$tmp/c" 2>"$tmp/err"; rc=$?
set -e
[ "$rc" = 2 ] || { echo "FAIL: unknown scenario gave exit $rc"; exit 1; }
grep -q "unknown scenario 'no-such'" "$tmp/err" || { cat "$tmp/err"; exit 1; }
echo "PASS"
