#!/usr/bin/python3
"""The bench rig end to end: `run --record`, replay of the recording, `convert`, `report`.

1. `run --replay SEQ --rate 0 --record REC`: REC holds frames.tmrec, frames.tmidx, can.log.
2. `run --replay REC --rate 0`: CSV and CAN log byte-identical to the recorded run's.
3. `convert REC SEQ2`, `replay SEQ2`: the same frames.csv and the same CAN log again;
   `convert SEQ REC2` and back: PNG pixels identical.
4. A run at --rate 1 (wall-clock paced) recorded and replayed at --rate 0: every CAN frame equal
   except the wall-clock fields (README "Recordings"): TM_Time.Latency, TM_Status.State,
   DegradedReasons bits 8 (deadline miss) and 11 (camera stalled), FrameDrops, DeadlineMisses,
   and the CRC of those two messages; stall reports (extra frames) are counted, not compared.
5. A recording cut short (power loss) still replays its complete frames; convert says where it
   ends and exits 1; bad inputs exit 2 naming the file.
6. `report` writes a 1600x1200 PNG (skipped, saying so, without matplotlib).
Usage: cli_recording.py TRAINMOUSE SOURCE_DIR SEQUENCES_DIR (the fixture `sequences`:
render_sequences.sh; its cruise-80, 90 frames, is read, never changed)
"""
import os
import struct
import subprocess
import sys
import tempfile

trainmouse, source, sequences = sys.argv[1], sys.argv[2], sys.argv[3]
config = os.path.join(source, "tests/integration/small-camera.yaml")
failures = []


def check(cond, what):
    print(("ok   " if cond else "FAIL ") + what)
    if not cond:
        failures.append(what)


def tm(*args, **kw):
    return subprocess.run([trainmouse, "-c", config, "--log-level", "warn", *args],
                          capture_output=True, text=True, **kw)


def read(p):
    with open(p, "rb") as f:
        return f.read()


def can_frames(path):
    """[(time, id, bytes)] of a candump -L log."""
    out = []
    for line in open(path):
        t, _, frame = line.split()
        ident, data = frame.split("#")
        out.append((t, int(ident, 16), bytes.fromhex(data)))
    return out


# Wall-clock fields: (id, byte, mask) cleared before comparing.
WALL = [(0x185, 0, 0xFF), (0x185, 1, 0x30), (0x185, 3, 0x09), (0x185, 6, 0xFF), (0x185, 7, 0xFF),
        (0x186, 0, 0xFF), (0x186, 6, 0xFF), (0x186, 7, 0xFF)]


def masked(ident, data):
    b = bytearray(data)
    for i, byte, mask in WALL:
        if i == ident and byte < len(b):
            b[byte] &= ~mask & 0xFF
    return bytes(b)


with tempfile.TemporaryDirectory() as tmp:
    seq, rec = f"{sequences}/cruise-80", f"{tmp}/rec"
    check(os.path.isfile(f"{seq}/track/frames.csv"), "the fixture's cruise-80 sequence is there")

    # 1.
    r = tm("run", "--replay", seq, "--rate", "0", "-o", f"{tmp}/live.csv", "--record", rec)
    check(r.returncode == 0, f"run --record exits 0 ({r.stderr.strip()[-300:]})")
    for name in ("frames.tmrec", "frames.tmidx", "can.log"):
        check(os.path.isfile(f"{rec}/{name}"), f"recording has {name}")

    # 2.
    r = tm("run", "--replay", rec, "--rate", "0", "-o", f"{tmp}/rep.csv", "--can-log",
           f"{tmp}/rep.log", "--no-summary")
    check(r.returncode == 0, f"run --replay REC exits 0 ({r.stderr.strip()[-300:]})")
    check(read(f"{tmp}/rep.log") == read(f"{rec}/can.log"),
          "replayed recording: CAN log byte-identical to the recorded run's")
    check(read(f"{tmp}/rep.csv") == read(f"{tmp}/live.csv"),
          "replayed recording: CSV byte-identical to the recorded run's")

    r = tm("replay", rec, "-o", f"{tmp}/refused.csv", "--quiet")
    check(r.returncode == 2 and "is a recording, not a sequence directory" in r.stderr
          and "trainmouse run --replay" in r.stderr,
          f"replay of a recording is refused with the way to do it ({r.stderr.strip()[-200:]})")

    # 3.
    r = tm("convert", rec, f"{tmp}/seq2")
    check(r.returncode == 0, f"convert REC SEQ2 exits 0 ({r.stderr.strip()})")
    check(read(f"{tmp}/seq2/track/frames.csv") == read(f"{seq}/track/frames.csv"),
          "converted sequence: frames.csv identical to the original's")
    r = tm("replay", f"{tmp}/seq2", "-o", f"{tmp}/rep2.csv", "--can-log", f"{tmp}/rep2.log",
           "--quiet")
    check(r.returncode == 0 and read(f"{tmp}/rep2.log") == read(f"{rec}/can.log"),
          "replay of the converted sequence: CAN log identical to the recorded run's")
    r = tm("convert", seq, f"{tmp}/rec2")
    r2 = tm("convert", f"{tmp}/rec2", f"{tmp}/seq3")
    check(r.returncode == 0 and r2.returncode == 0, "convert SEQ REC2 and back exit 0")
    try:
        import cv2
        import numpy as np
        same = all(np.array_equal(cv2.imread(f"{seq}/track/{n:06d}.png", cv2.IMREAD_UNCHANGED),
                                  cv2.imread(f"{tmp}/seq3/track/{n:06d}.png",
                                             cv2.IMREAD_UNCHANGED)) for n in range(90))
        check(same, "sequence -> recording -> sequence: every PNG's pixels identical")
    except ImportError:
        print("skip pixel comparison: no python3-opencv")
    check(read(f"{tmp}/seq3/groundtruth.csv") == read(f"{seq}/groundtruth.csv"),
          "groundtruth.csv carried through the recording")

    # 4. paced live run.
    r = tm("run", "--replay", seq, "--rate", "1", "--record", f"{tmp}/rec1", "--no-summary")
    check(r.returncode == 0, f"run --rate 1 --record exits 0 ({r.stderr.strip()[-300:]})")
    r = tm("run", "--replay", f"{tmp}/rec1", "--rate", "0", "--can-log", f"{tmp}/rep1.log",
           "--no-summary")
    check(r.returncode == 0, "replay of the paced recording exits 0")
    live = can_frames(f"{tmp}/rec1/can.log")
    bench = can_frames(f"{tmp}/rep1.log")
    first = {}
    extra = 0
    for t, i, d in live:
        if (t, i) in first:
            extra += 1  # a stall report re-sends the last estimate (wall-clock)
        else:
            first[(t, i)] = d
    bench_keys = {(t, i): d for t, i, d in bench}
    same_keys = set(first) == set(bench_keys)
    diffs = [k for k in bench_keys if k in first and
             masked(k[1], first[k]) != masked(k[1], bench_keys[k])]
    exact = sum(1 for k in bench_keys if first.get(k) == bench_keys[k])
    print(f"     paced run: {len(live)} frames live ({extra} stall re-sends), {len(bench)} in "
          f"replay, {exact} byte-identical, {len(diffs)} differ outside the wall-clock fields")
    check(same_keys, "paced run and its replay send the same (time, id) frames")
    check(not diffs, f"paced run: equal modulo the wall-clock fields (first differences: "
                     f"{diffs[:3]})")

    # 5. truncated: a power loss in the middle of a frame.
    size = os.path.getsize(f"{rec}/frames.tmrec")
    cut = f"{tmp}/cut"
    os.mkdir(cut)
    with open(f"{rec}/frames.tmrec", "rb") as src, open(f"{cut}/frames.tmrec", "wb") as dst:
        dst.write(src.read(size // 2 + 12345))
    r = tm("convert", cut, f"{tmp}/seq-cut")
    check(r.returncode == 1 and "cut at byte" in r.stderr,
          f"convert of a cut recording exits 1 and says where it ends ({r.stderr.strip()})")
    r = tm("validate", f"{tmp}/seq-cut")
    check(r.returncode == 0, "the complete frames before the cut form a valid sequence")
    r = tm("run", "--replay", cut, "--rate", "0", "--no-summary", "-o", f"{tmp}/cut.csv")
    rows = len(open(f"{tmp}/cut.csv").read().splitlines()) - 1 if os.path.exists(
        f"{tmp}/cut.csv") else 0
    check(r.returncode == 0 and 40 <= rows < 90,
          f"run --replay of the cut recording processes its complete frames ({rows})")
    r = tm("convert", f"{tmp}/nothing", f"{tmp}/x")
    check(r.returncode == 2 and f"{tmp}/nothing" in r.stderr, "convert of nothing: exit 2, named")
    open(f"{tmp}/junk.tmrec", "wb").write(b"\0" * 1000)
    r = tm("convert", f"{tmp}/junk.tmrec", f"{tmp}/y")
    check(r.returncode == 2 and "junk.tmrec: not a trainmouse recording" in r.stderr,
          f"convert of zeros: exit 2, named ({r.stderr.strip()})")

    # 6. report.
    png = f"{tmp}/report.png"
    r = subprocess.run([trainmouse, "report", f"{tmp}/live.csv", "--truth",
                        f"{seq}/groundtruth.csv", "--out", png], capture_output=True, text=True)
    if r.returncode == 77:
        print(f"skip report: {r.stdout.strip()}")
    else:
        check(r.returncode == 0, f"report exits 0 ({r.stderr.strip()})")
        head = read(png)[:24] if os.path.exists(png) else b""
        check(head[:8] == b"\x89PNG\r\n\x1a\n" and head[12:16] == b"IHDR" and
              struct.unpack(">II", head[16:24]) == (1600, 1200),
              "report is a PNG of 1600x1200")

print("FAILED: " + "; ".join(failures) if failures else "all passed")
sys.exit(1 if failures else 0)
