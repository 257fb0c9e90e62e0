#!/usr/bin/python3
"""Tag fixes end to end, through the trainmouse executable.

1. `simulate --tags` renders a pass with tag frames and tagmap.csv; `replay` turns the tag frames
   into fixes: the chainage becomes absolute and right (within 3 sigma, inside its bounds).
2. `run --replay SEQ --rate 0` (camera threads, the tag thread, the loop) writes the same CSV
   and CAN log as `replay`, byte for byte.
3. `detect-tags --json` on a rendered tag frame finds the tags the map has at the positions in
   view, with poses; bad inputs are refused with messages naming what is wrong.
4. `run` with both cameras simulated live: the tag camera's fixes reach the loop.
5. A broken tag map is refused, naming file:line and the field.
Usage: cli_tags.py TRAINMOUSE SOURCE_DIR
"""
import csv
import json
import os
import shutil
import subprocess
import sys
import tempfile

trainmouse, source = sys.argv[1], sys.argv[2]
config = os.path.join(source, "tests/integration/tags-camera.yaml")
failures = []


def check(cond, what):
    print(("ok   " if cond else "FAIL ") + what)
    if not cond:
        failures.append(what)


def run(*args, **kw):
    return subprocess.run([trainmouse, "-c", config, "--log-level", "warn", *args],
                          capture_output=True, text=True, **kw)


with tempfile.TemporaryDirectory() as tmp:
    seq = os.path.join(tmp, "seq")
    r = run("simulate", "--scenario", "cruise-80", "--frames", "60", "--tags", "--quiet",
            "--out", seq)
    check(r.returncode == 0, "simulate --tags: " + r.stderr.strip()[-200:])
    check(os.path.exists(os.path.join(seq, "tagmap.csv")), "tagmap.csv written")

    r = run("replay", seq, "-o", f"{tmp}/replay.csv", "--can-log", f"{tmp}/replay.log",
            "--quiet")
    check(r.returncode == 0, "replay: " + r.stderr.strip()[-200:])
    tag_line = [l for l in r.stdout.splitlines() if l.startswith("tag frames:")]
    check(len(tag_line) == 1, "replay summary has a tag line")
    if tag_line:
        print("     " + tag_line[0])
        fixes = int(tag_line[0].split("fixes ")[1].split(",")[0])
        check(fixes >= 20, f"at least 20 tag fixes ({fixes})")
    rows = list(csv.DictReader(open(f"{tmp}/replay.csv")))
    truth = list(csv.DictReader(open(os.path.join(seq, "groundtruth.csv"))))
    last, gt = rows[-1], truth[-1]
    err = float(last["s_m"]) - float(gt["s_m"])
    check(last["chainage_absolute"] == "1", "chainage absolute after the tag fixes")
    sigma = float(last["var_s"]) ** 0.5
    # Tags 40..90 m ahead at half the default resolution: fixes of 0.3..2 m each.
    check(sigma < 0.25, f"final chainage sigma {sigma:.4f} m below 0.25 m")
    check(abs(err) <= 3 * sigma, f"final chainage error {err:+.4f} m within 3 sigma")
    check(float(last["s_lower_m"]) <= float(gt["s_m"]) <= float(last["s_upper_m"]),
          "truth inside the reported bounds")

    # The debug video: one frame per track frame, the CSV unchanged, and the tag inset (bottom
    # right of the rectified panel) shows the detections, green for those that gave a fix.
    r = run("replay", seq, "-o", f"{tmp}/video.csv", "--debug-video", f"{tmp}/debug.avi",
            "--quiet")
    check(r.returncode == 0, "replay --debug-video: " + r.stderr.strip()[-200:])
    check(open(f"{tmp}/video.csv", "rb").read() == open(f"{tmp}/replay.csv", "rb").read(),
          "the debug video leaves the CSV as it was")
    import cv2
    import numpy as np

    def inset_frames(video):  # (frames, frames with the inset, of those with green outlines)
        cap = cv2.VideoCapture(video)
        frames, insets, green_frames, shape = 0, 0, 0, None
        x0, y0, w, h = 1280 - 256 - 6, 512 - 205 - 6, 256, 205  # the inset's box
        while True:
            ok, img = cap.read()
            if not ok:
                break
            frames += 1
            shape = shape or img.shape
            # Its white frame: the box's top edge, drawn only with the inset.
            edge = img[y0, x0 + 4:x0 + w - 4].astype(int)
            if np.count_nonzero(edge.min(axis=1) > 180) < 0.9 * len(edge):
                continue
            insets += 1
            # Inside it only the tag frame (grey) and the tag outlines (green: a fix).
            inner = img[y0 + 2:y0 + h - 2, x0 + 2:x0 + w - 2].astype(int)
            green = (inner[:, :, 1] > 150) & (inner[:, :, 0] < 130) & (inner[:, :, 2] < 130)
            green_frames += np.count_nonzero(green) > 30
        return frames, insets, green_frames, shape

    video_frames, insets, green_frames, shape = inset_frames(f"{tmp}/debug.avi")
    check(shape == (608, 1280, 3), f"debug video frame size {shape}")
    check(video_frames == 60, f"debug video has one frame per track frame ({video_frames})")
    check(insets >= 30 and green_frames == insets,
          f"tag inset in {insets} of 60 frames, with the outlines of fixes in {green_frames}")
    # The control: a sequence without tag frames has no inset.
    r = run("simulate", "--scenario", "cruise-80", "--frames", "12", "--quiet", "--out",
            f"{tmp}/notags")
    check(r.returncode == 0, "simulate without tags: " + r.stderr.strip()[-200:])
    r = run("replay", f"{tmp}/notags", "-o", f"{tmp}/notags.csv", "--debug-video",
            f"{tmp}/notags.avi", "--quiet")
    check(r.returncode == 0, "replay --debug-video without tags: " + r.stderr.strip()[-200:])
    _, control, _, _ = inset_frames(f"{tmp}/notags.avi")
    check(control == 0, f"no tag inset without tag frames ({control} of 12 frames)")

    r = run("run", "--replay", seq, "--rate", "0", "-o", f"{tmp}/run.csv", "--can-log",
            f"{tmp}/run.log", "--no-summary")
    check(r.returncode == 0, "run --replay --rate 0: " + r.stderr.strip()[-200:])
    check(open(f"{tmp}/run.csv", "rb").read() == open(f"{tmp}/replay.csv", "rb").read(),
          "run == replay: CSV byte for byte (with the tag thread)")
    check(open(f"{tmp}/run.log", "rb").read() == open(f"{tmp}/replay.log", "rb").read(),
          "run == replay: CAN log byte for byte")

    # detect-tags on the first tag frame: the ids of the map's tags, with poses.
    frame = os.path.join(seq, "tags", "000000.png")
    r = run("detect-tags", "--json", "--tag-size", "0.4", frame)
    check(r.returncode == 0, "detect-tags: " + r.stderr.strip()[-200:])
    out = json.loads(r.stdout) if r.returncode == 0 else []
    dets = out[0]["detections"] if out else []
    map_ids = {int(row["id"]) for row in csv.DictReader(open(os.path.join(seq, "tagmap.csv")))}
    check(len(dets) >= 2 and all(d["id"] in map_ids for d in dets),
          f"detect-tags finds map tags ({[d['id'] for d in dets]})")
    check(all("pose" in d and len(d["corners"]) == 4 for d in dets), "each with corners and pose")
    near = min(dets, key=lambda d: d["pose"]["t_m"][2]) if dets else None
    if near:
        print(f"     nearest tag {near['id']}: range {near['pose']['t_m'][2]:.2f} m")
    r = run("detect-tags", os.path.join(tmp, "nothing.png"))
    check(r.returncode == 1 and "nothing.png" in r.stderr, "unreadable image: exit 1, named")
    r = run("detect-tags", "--family", "tag99h9", frame)
    check(r.returncode == 2 and "family" in r.stderr, "unknown family: exit 2, named")

    # Both cameras simulated live (driver sim): the tag camera renders the same train and
    # brings its own tag map.
    live_cfg = os.path.join(tmp, "live.yaml")
    open(live_cfg, "w").write(open(config).read().replace("    driver: replay", "    driver: sim"))
    r = subprocess.run([trainmouse, "-c", live_cfg, "--log-level", "warn", "run", "--rate", "0",
                        "--frames", "30"], capture_output=True, text=True)
    check(r.returncode == 0, "run with simulated track and tag cameras: " + r.stderr[-200:])
    tag_line = [l for l in r.stdout.splitlines() if l.startswith("tag frames:")]
    check(len(tag_line) == 1 and int(tag_line[0].split("fixes ")[1].split(",")[0]) > 5,
          "the simulated tag camera gives fixes: " + (tag_line[0] if tag_line else r.stdout[-300:]))

    # A broken tag map in a copy of the sequence.
    bad = os.path.join(tmp, "bad")
    shutil.copytree(seq, bad)
    lines = open(os.path.join(bad, "tagmap.csv")).read().splitlines()
    lines.append(lines[1])  # the first tag again
    open(os.path.join(bad, "tagmap.csv"), "w").write("\n".join(lines) + "\n")
    r = run("replay", bad, "-o", f"{tmp}/bad.csv", "--quiet")
    check(r.returncode == 2 and f"tagmap.csv:{len(lines)}" in r.stderr and
          "duplicate" in r.stderr, "duplicate tag id refused with file:line: " +
          r.stderr.strip()[-160:])

if failures:
    print(f"{len(failures)} check(s) failed")
    sys.exit(1)
print("all checks passed")
