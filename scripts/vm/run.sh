#!/usr/bin/env bash
# Runs the integration tests (tests/vm/guest.sh) in a qemu VM with Debian's kernel, where vcan,
# gpio-sim and v4l2loopback exist (README "Integration VM").
#   scripts/vm/run.sh BUILD_DIR [STAGE...]
# STAGE: gpio v4l2 can e2e (default: all). BUILD_DIR is a release build with trainmouse,
# test_gpiod, test_v4l2_device, test_socketcan_vcan and v4l2_feed built.
#
# The host's /usr and /etc are shared read-only into the guest (its binaries and libraries), the
# source and build trees read-only at their host paths, and an output directory read-write:
#   BUILD_DIR/vm-run/{console.log,guest.log,results.txt,status,...}
# qemu exits 0 whatever the guest did; the result is the `status` file the guest writes. No
# status file (the VM did not boot, hung, or the job never ran) is a failure, never a skip.
#   TRAINMOUSE_VM_TIMEOUT  seconds for the whole VM run (default 300)
#   TRAINMOUSE_VM_CACHE    see scripts/vm/prepare.sh
set -euo pipefail
src="$(cd "$(dirname "$0")/../.." && pwd)"

die() { echo "vm-run: ERROR: $*" >&2; exit 1; }

[ $# -ge 1 ] || { echo "usage: scripts/vm/run.sh BUILD_DIR [gpio|v4l2|can|e2e ...]" >&2; exit 2; }
build="$(cd "$1" && pwd)" || die "no build directory '$1'"
shift
stages=("$@")
[ ${#stages[@]} -gt 0 ] || stages=(gpio v4l2 can e2e)
for s in "${stages[@]}"; do
  case "$s" in gpio | v4l2 | can | e2e) ;; *) die "unknown stage '$s' (gpio v4l2 can e2e)" ;; esac
done

qemu=$(command -v qemu-system-x86_64 || true)
[ -n "$qemu" ] || die "qemu-system-x86_64 not found: the integration VM cannot run (Debian package qemu-system-x86; scripts/install-deps.sh installs it). This is a failure, not a skip; scripts/test.sh --no-vm leaves the VM stage out."
command -v timeout >/dev/null || die "timeout (coreutils) not found"

for f in src/app/trainmouse tests/unit/test_gpiod tests/unit/test_v4l2_device \
  tests/vm/test_socketcan_vcan tests/tools/v4l2_feed; do
  [ -x "$build/$f" ] || die "$build/$f is not built"
done

vm=$("$src/scripts/vm/prepare.sh" | tail -n1)
[ -s "$vm/vmlinuz" ] || die "prepare.sh gave no kernel"

out="$build/vm-run"
rm -rf "$out"
mkdir -p "$out"

build_shared=""
case "$build/" in "$src"/*) ;; *) build_shared=1 ;; esac
{
  printf 'TM_SRC=%q\nTM_BUILD=%q\nTM_BUILD_SHARED=%q\n' "$src" "$build" "$build_shared"
  printf 'TM_JOB=%q\nTM_STAGES=%q\n' "$src/tests/vm/guest.sh" "${stages[*]}"
} >"$out/job.env"

want() { [[ " ${stages[*]} " == *" $1 "* ]]; }

# The end-to-end run needs a rendered sequence: rendered here, on the host (fast), read by
# v4l2_feed in the guest. Flush track, new rails at the exact gauge: the chain (V4L2, daemon,
# CAN) is checked to millimetres against the truth; what a raised bed and worn rails cost is the
# error budget's, measured by tests/bench/bench_realtrack.sh (+1.8 % here uncalibrated).
if want e2e; then
  echo "vm-run: rendering the end-to-end sequence (cruise-80 at 5 km/h, 40 frames at 2.5 Hz)"
  "$build/src/app/trainmouse" --config "$src/tests/vm/trainmouse-vm.yaml" --log-level warn \
    simulate --scenario cruise-80 --speed 5 --frames 40 --track flush --rail-wear new \
    --gauge-wander-mm 0 --out "$out/seq" >"$out/simulate.log" 2>&1 ||
    { cat "$out/simulate.log" >&2; die "trainmouse simulate failed"; }
fi

timeout_s=${TRAINMOUSE_VM_TIMEOUT:-300}
shares=(
  -virtfs "local,path=$out,mount_tag=out,security_model=none,id=out"
  -virtfs "local,path=/usr,mount_tag=usr,security_model=none,readonly=on,id=usr"
  -virtfs "local,path=/etc,mount_tag=etc,security_model=none,readonly=on,id=etc"
  -virtfs "local,path=$src,mount_tag=src,security_model=none,readonly=on,id=src"
)
[ -z "$build_shared" ] ||
  shares+=(-virtfs "local,path=$build,mount_tag=build,security_model=none,readonly=on,id=build")

echo "vm-run: booting $(cat "$vm/kernel-version") (qemu TCG, 2 CPUs, timeout ${timeout_s} s), stages: ${stages[*]}"
start=$(date +%s)
set +e
timeout --kill-after=10 "$timeout_s" "$qemu" -accel tcg -cpu max -smp 2 -m 1024 \
  -nographic -no-reboot -monitor none -serial "file:$out/console.log" \
  -kernel "$vm/vmlinuz" -initrd "$vm/initramfs.cpio.gz" \
  -append "console=ttyS0 panic=-1 quiet loglevel=4" \
  -nic none "${shares[@]}" </dev/null >"$out/qemu.log" 2>&1
qemu_rc=$?
set -e
echo "vm-run: VM finished after $(($(date +%s) - start)) s (qemu exit $qemu_rc)"

if [ ! -f "$out/status" ]; then
  echo "---- qemu" >&2
  cat "$out/qemu.log" >&2 || true
  echo "---- VM console (last 60 lines)" >&2
  tail -n 60 "$out/console.log" >&2 || true
  [ "$qemu_rc" = 124 ] && die "the VM did not finish within ${timeout_s} s (no status file)"
  [ -f "$out/init-error" ] && die "the VM's init failed: $(cat "$out/init-error")"
  die "the VM did not boot or the job never ran: no status file in $out"
fi

status=$(cat "$out/status")
echo "---- results in the VM"
cat "$out/results.txt" 2>/dev/null || echo "(no results.txt)"
rc=0
[ "$status" = 0 ] || { echo "vm-run: the guest job failed (status $status); log: $out/guest.log" >&2; rc=1; }

# Host side of the end-to-end run: the CAN frames candump received, decoded with the DBC,
# against the sequence's ground truth.
if want e2e; then
  if [ -s "$out/candump.log" ]; then
    if /usr/bin/python3 "$src/tests/vm/check_e2e_can.py" --dbc "$src/config/trainmouse.dbc" \
      --log "$out/candump.log" --run-csv "$out/run.csv" --feed-log "$out/feed.csv" \
      --sequence "$out/seq" --min-valid 35; then
      echo "PASS e2e-can-vs-groundtruth (host)" | tee -a "$out/results.txt"
    else
      echo "FAIL e2e-can-vs-groundtruth (host)" | tee -a "$out/results.txt"
      rc=1
    fi
  else
    echo "FAIL e2e-can-vs-groundtruth (host): no candump.log from the VM" | tee -a "$out/results.txt"
    rc=1
  fi
fi

if [ "$rc" = 0 ]; then
  echo "vm-run: all VM stages passed (logs in $out)"
else
  echo "vm-run: FAILED (logs in $out)" >&2
fi
exit "$rc"
