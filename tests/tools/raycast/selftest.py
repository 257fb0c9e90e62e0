#!/usr/bin/python3
"""Self-check of raycast_track.py. Exits non-zero on failure and prints what it checked.

1. format: a short --half render has every file of FORMATS.md section 1 with the right types;
   the project's validator (build/release/src/app/trainmouse validate) accepts it, if built.
2. determinism: the same arguments twice give byte-identical PNGs and CSVs.
3. projection: on a noise-free flush render with a uniform surface, the four edges of the two
   rail-head strips lie where an independent pinhole projection of FORMATS.md's camera model
   puts the gauge faces (nominal gauge, and with --gauge-offset-mm 10).
4. geometry, flush bed: /work/shared/tools/check-sequence-geometry finds an along-track offset
   ~0 (its own pass criterion).
5. geometry, beds below the rail plane: the checker's best offset on ballasted (flat ballast
   without sleepers, textured ballast without sleepers, default with sleepers) and slab beds,
   compared with what the depth D predicts. The checker assumes the texture on the rail plane,
   so it finds offset/step = L/(L+D) - 1; read as the scale factor of distance measured on the
   rail plane, ds_true/ds_plane - 1 = (L+D)/L - 1 = D/L. Also a finer fit of our own (the same
   warp, but searching the plane depth with sub-millimetre parabola refinement): the bed's
   apparent depth, which should be D for a flat bed.

usage: selftest.py [--keep DIR] [--quick]
"""
import argparse
import csv
import math
import os
import shutil
import subprocess
import sys
import tempfile

import numpy as np
import cv2
import yaml

HERE = os.path.dirname(os.path.abspath(__file__))
RAYCAST = os.path.join(HERE, "raycast_track.py")
CHECKER = "/work/shared/tools/check-sequence-geometry"
MAIN = os.path.abspath(os.path.join(HERE, "..", "..", ".."))
VALIDATOR = os.path.join(MAIN, "build", "release", "src", "app", "trainmouse")
PY = "/usr/bin/python3"

failures = []


def check(ok, what):
    print(("  PASS  " if ok else "  FAIL  ") + what, flush=True)
    if not ok:
        failures.append(what)


def render(out, *extra):
    cmd = [PY, RAYCAST, out, "--half", "--force", "-q"] + [str(x) for x in extra]
    r = subprocess.run(cmd, capture_output=True, text=True)
    if r.returncode != 0:
        print(r.stdout + r.stderr)
        raise SystemExit(f"selftest: render failed: {' '.join(cmd)}")
    return out


def run_checker(seq, pairs=8):
    r = subprocess.run([PY, CHECKER, seq, "--pairs", str(pairs)], capture_output=True, text=True)
    offs, steps = [], []
    for line in r.stdout.splitlines():
        if line.startswith("pair "):
            # pair a->b: step X mm, best offset +Y mm
            p = line.split()
            steps.append(float(p[3]))
            offs.append(float(p[7]))
    last = r.stdout.strip().splitlines()[-1] if r.stdout.strip() else r.stderr.strip()
    return r.returncode, np.array(offs), np.array(steps), last


# ---------------------------------------------------------------------------------------------
# independent camera model (FORMATS.md), used by checks 3 and 5
def _rx(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def _ry(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def _rz(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def camera(seq):
    y = yaml.safe_load(open(os.path.join(seq, "sequence.yaml")))
    cam = y["cameras"]["track"]
    m = cam["mount"]
    R0 = np.array([[0.0, 0, 1], [-1, 0, 0], [0, -1, 0]])
    R = _rz(m["yaw_rad"]) @ _ry(m["pitch_rad"]) @ _rx(m["roll_rad"]) @ R0
    C = np.array([m["x_m"], m["y_m"], m["height_m"]])
    K = np.array(cam["K"], float).reshape(3, 3)
    return K, np.array(cam["distortion"], float), R, C, int(cam["width"]), int(cam["height"])


def project(K, R, C, P):
    pc = (np.atleast_2d(P) - C) @ R            # = R^T (P - C), row vectors
    uv = pc @ K.T
    return uv[:, :2] / uv[:, 2:3]


def apparent_depth(seq, pairs=8):
    """Depth below the rail plane of the plane whose motion best explains the image motion over
    the rectified area (3.5..9.5 m ahead, +-1.5 m): median over frame pairs."""
    K, dist, R, C, W, H = camera(seq)
    frames = list(csv.DictReader(open(os.path.join(seq, "track", "frames.csv"))))
    gt = {int(r["t_ns"]): float(r["s_m"]) for r in csv.DictReader(open(os.path.join(seq, "groundtruth.csv")))}
    uu, vv = np.meshgrid(np.arange(4, W - 4, 2, dtype=np.float64), np.arange(4, H - 4, 2, dtype=np.float64))
    pts = np.stack([uu.ravel(), vv.ravel()], 1)
    und = cv2.undistortPoints(pts.reshape(-1, 1, 2), K, dist).reshape(-1, 2)
    rays = np.concatenate([und, np.ones((len(und), 1))], 1) @ R.T
    lam0 = -C[2] / np.minimum(rays[:, 2], -1e-9)
    G0 = C + lam0[:, None] * rays
    sel = (rays[:, 2] < -1e-6) & (G0[:, 0] > 3.5) & (G0[:, 0] < 9.5) & (np.abs(G0[:, 1]) < 1.5)
    rays, pu, pv = rays[sel], pts[sel, 0].astype(int), pts[sel, 1].astype(int)
    rvec, _ = cv2.Rodrigues(R.T)
    tvec = -(R.T @ C)
    depths = np.arange(-0.10, 0.40001, 0.005)
    idx = list(range(len(frames) - 1))
    step = max(1, len(idx) // pairs)
    est = []
    for i in idx[::step][:pairs]:
        f0, f1 = frames[i], frames[i + 1]
        ds = gt[int(f1["t_ns"])] - gt[int(f0["t_ns"])]
        I0 = cv2.imread(os.path.join(seq, "track", f0["file"]), cv2.IMREAD_UNCHANGED).astype(np.float32)
        I1 = cv2.imread(os.path.join(seq, "track", f1["file"]), cv2.IMREAD_UNCHANGED).astype(np.float32)
        target = I1[pv, pu]
        res = []
        for D in depths:
            lam = (-D - C[2]) / rays[:, 2]
            P = C + lam[:, None] * rays
            P[:, 0] += ds
            proj, _ = cv2.projectPoints(P, rvec, tvec, K, dist)
            mx = proj[:, 0, 0].astype(np.float32).reshape(1, -1)
            my = proj[:, 0, 1].astype(np.float32).reshape(1, -1)
            n = mx.shape[1]
            Wd = 4096
            rows = (n + Wd - 1) // Wd
            pad = rows * Wd - n
            mxp = np.concatenate([mx.ravel(), np.full(pad, -10, np.float32)]).reshape(rows, Wd)
            myp = np.concatenate([my.ravel(), np.full(pad, -10, np.float32)]).reshape(rows, Wd)
            src = cv2.remap(I0, mxp, myp, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
                            borderValue=np.nan).ravel()[:n]
            ok = np.isfinite(src)
            res.append(float(np.mean((src[ok] - target[ok]) ** 2)) if ok.sum() > 100 else np.inf)
        res = np.array(res)
        k = int(np.argmin(res))
        if 0 < k < len(res) - 1:
            a, b, c = res[k - 1], res[k], res[k + 1]
            den = a - 2 * b + c
            frac = 0.5 * (a - c) / den if den > 0 else 0.0
        else:
            frac = 0.0
        est.append(depths[k] + frac * (depths[1] - depths[0]))
    return float(np.median(est)), np.array(est)


# ---------------------------------------------------------------------------------------------
def check_format(seq, n_frames):
    y = yaml.safe_load(open(os.path.join(seq, "sequence.yaml")))
    check(y.get("format") == "trainmouse-sequence/1" and y.get("track_gauge_m") == 1.435,
          "sequence.yaml: format trainmouse-sequence/1, track_gauge_m 1.435")
    cam = y["cameras"]["track"]
    check(cam["width"] == 640 and cam["height"] == 512 and cam["bit_depth"] == 10 and
          cam["K"] == [700, 0, 320, 0, 700, 256, 0, 0, 1] and cam["distortion"] == [0, 0, 0, 0, 0] and
          cam["mount"] == dict(x_m=0, y_m=0, height_m=2.6, pitch_rad=0.35, roll_rad=0, yaw_rad=0),
          "sequence.yaml: the half-size camera of small-camera.yaml")
    fr = list(csv.DictReader(open(os.path.join(seq, "track", "frames.csv"))))
    t = np.array([int(r["t_ns"]) for r in fr])
    check(len(fr) == n_frames and [int(r["frame"]) for r in fr] == list(range(n_frames)),
          f"frames.csv: {n_frames} rows, frames 0..{n_frames - 1} (no gaps)")
    dt = np.diff(t)
    check(bool(np.all(dt > 0)) and abs(dt.mean() - 1e9 / 60) < 1 and dt.max() - dt.min() <= 1,
          f"frames.csv: t_ns strictly increasing at 60 Hz ({dt.min()}..{dt.max()} ns)")
    ok = True
    for r in fr:
        im = cv2.imread(os.path.join(seq, "track", r["file"]), cv2.IMREAD_UNCHANGED)
        ok &= im is not None and im.dtype == np.uint16 and im.shape == (512, 640) and int(im.max()) <= 1023
    check(ok, "track/NNNNNN.png: 16-bit single channel 640x512, values <= 1023")
    g = list(csv.DictReader(open(os.path.join(seq, "groundtruth.csv"))))
    need = ["t_ns", "s_m", "v_mps", "lateral_m", "heading_rad", "yaw_rate_rps"]
    check(list(g[0].keys())[:6] == need and [int(r["t_ns"]) for r in g] == list(t),
          "groundtruth.csv: t_ns,s_m,v_mps,lateral_m,heading_rad,yaw_rate_rps first, one row per frame")
    s = np.array([float(r["s_m"]) for r in g])
    v = np.array([float(r["v_mps"]) for r in g])
    tt = (t - t[0]) * 1e-9
    check(np.allclose(s - s[0], v[0] * tt + 0.5 * (v[-1] - v[0]) / tt[-1] * tt ** 2, atol=1e-9),
          "groundtruth.csv: s_m integrates v_mps (constant acceleration profile)")
    if os.access(VALIDATOR, os.X_OK):
        r = subprocess.run([VALIDATOR, "validate", seq], capture_output=True, text=True, cwd=MAIN)
        print("    " + (r.stdout + r.stderr).strip().replace("\n", "\n    "))
        check(r.returncode == 0, f"project validator accepts it ({VALIDATOR} validate)")
    else:
        print(f"  SKIP  project validator: {VALIDATOR} not built")


def strip_edges(row, bg, hi, u_lo, u_hi):
    """edges of a bright strip on a uniform background in a row of pixel values: its area (width)
    and centroid from the pixels' coverage fractions, which is exact for a box-filtered step."""
    i0 = int(math.floor(u_lo)) - 4
    i1 = int(math.ceil(u_hi)) + 5
    i = np.arange(i0, i1)
    w = np.clip((row[i0:i1] - bg) / (hi - bg), 0, 1)
    width = float(w.sum())
    centre = float((i * w).sum() / width)
    return centre - width / 2, centre + width / 2


def check_projection(tmp):
    grey = os.path.join(tmp, "uniform.png")
    cv2.imwrite(grey, np.full((256, 256), 140, np.uint8))
    for off in (0.0, 10.0):
        seq = render(os.path.join(tmp, f"proj{int(off)}"), "--track", "flush", "--texture", grey,
                     "--frames", 1, "--ss", 8, "--no-motion-blur", "--bounce-m", 0, "--pitch-rad", 0,
                     "--full-well", 1e9, "--read-noise", 0, "--exposure-scale", 0.25,
                     "--head-refl", 0.9, "--running-band-m", 0, "--gauge-offset-mm", off)
        K, dist, R, C, W, H = camera(seq)
        im = cv2.imread(os.path.join(seq, "track", "000000.png"), cv2.IMREAD_UNCHANGED).astype(float)
        g = 1.435 + off * 1e-3
        worst = 0.0
        for x in (3.5, 5.0, 7.0, 9.5):
            ys = np.array([g / 2 + 0.072, g / 2, -g / 2, -g / 2 - 0.072])
            P = np.stack([np.full(4, x), ys, np.zeros(4)], 1)
            uv = project(K, R, C, P)
            v = uv[0, 1]
            # the row through v: sample the image at exactly row v by linear interpolation
            v0 = int(math.floor(v))
            fv = v - v0
            row = im[v0] * (1 - fv) + im[v0 + 1] * fv
            # x is constant along an image row only approximately (pitch, no roll: exactly, since
            # rows are lines of constant depth on the plane for a camera without roll)
            bg = float(np.median(row[:100]))
            hi = float(np.max(row[int(uv[0, 0]):int(uv[1, 0]) + 2]))
            e = []
            for lo_, hi_ in ((uv[0, 0], uv[1, 0]), (uv[2, 0], uv[3, 0])):
                e += list(strip_edges(row, bg, hi, lo_, hi_))
            worst = max(worst, float(np.max(np.abs(np.array(e) - uv[:, 0]))))
        check(worst < 0.08, f"projection: rail-head strip edges (gauge {g * 1000:.0f} mm) at the projected "
                           f"gauge faces, worst |error| {worst:.3f} px over 4 rows 3.5..9.5 m")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--keep", help="keep the rendered sequences in this directory")
    ap.add_argument("--quick", action="store_true", help="fewer frames")
    a = ap.parse_args()
    tmp = a.keep or tempfile.mkdtemp(prefix="raycast-selftest-")
    os.makedirs(tmp, exist_ok=True)
    nf = 6 if a.quick else 10
    still = ["--bounce-m", 0, "--pitch-rad", 0]       # the checker assumes the nominal mount
    L = 2.6

    print("1. format")
    seq = render(os.path.join(tmp, "fmt"), "--track", "ballasted", "--frames", 4, "--profile", "accel")
    check_format(seq, 4)
    seq = render(os.path.join(tmp, "crawl"), "--track", "flush", "--frames", 4, "--ss", 1, "--profile", "crawl")
    g = list(csv.DictReader(open(os.path.join(seq, "groundtruth.csv"))))
    v = np.array([float(r["v_mps"]) for r in g])
    check(v[0] == 0 and np.allclose(np.diff(v), 0.3 / 60, rtol=1e-6),
          f"crawl: from rest at 0.3 m/s^2 (v = {np.round(v, 4).tolist()} m/s)")

    print("2. determinism")
    s1 = render(os.path.join(tmp, "det1"), "--track", "ballasted", "--frames", 2, "--ss", 1, "--seed", 5,
                "--gauge-wander-mm", 1)
    s2 = render(os.path.join(tmp, "det2"), "--track", "ballasted", "--frames", 2, "--ss", 1, "--seed", 5,
                "--gauge-wander-mm", 1)
    same = all(open(os.path.join(s1, f), "rb").read() == open(os.path.join(s2, f), "rb").read()
               for f in ("track/000000.png", "track/000001.png", "groundtruth.csv", "track/frames.csv"))
    check(same, "same arguments -> byte-identical frames and CSVs")

    print("3. projection")
    check_projection(tmp)

    print("4. flush bed, check-sequence-geometry")
    seq = render(os.path.join(tmp, "flush"), "--track", "flush", "--frames", nf, *still)
    rc, offs, steps, last = run_checker(seq)
    print(f"    checker: {last}")
    check(rc == 0 and np.median(np.abs(offs)) <= 2.0, "flush: the checker's along-track offset ~0 (exit 0)")

    print("5. beds below the rail plane (checker offset, read as a scale; own apparent-depth fit)")
    # a strong texture for the slab (the default concrete is deliberately weak, a hard case)
    rng = np.random.default_rng(3)
    noise_png = os.path.join(tmp, "noise.png")
    nz = cv2.GaussianBlur(rng.standard_normal((1024, 1024)).astype(np.float32), (0, 0), 2.0)
    cv2.imwrite(noise_png, np.clip(128 + 60 * nz / nz.std(), 0, 255).astype(np.uint8))
    cases = [
        ("ballast-flat", ["--track", "ballasted", "--no-sleepers", "--relief", 0], 0.200, (0.197, 0.203)),
        ("ballast-stones", ["--track", "ballasted", "--no-sleepers"], 0.200, (0.180, 0.203)),
        ("ballasted", ["--track", "ballasted"], 0.200, (0.175, 0.203)),
        ("slab", ["--track", "slab", "--texture", noise_png], 0.170, (0.167, 0.173)),
        ("slab-default", ["--track", "slab"], 0.170, (0.160, 0.180)),
    ]
    for name, extra, D, band in cases:
        seq = render(os.path.join(tmp, name), *extra, "--frames", nf, *still)
        rc, offs, steps, last = run_checker(seq)
        ratio = float(np.mean(offs) / np.mean(steps))        # offset / step, signed
        scale_chk = 1.0 / (1.0 + ratio) - 1.0                  # ds_true / ds_plane - 1
        d_app, per = apparent_depth(seq)
        print(f"    {name}: checker '{last}'")
        print(f"      checker mean offset/step {100 * ratio:+.2f} % (expected L/(L+D)-1 = "
              f"{100 * (L / (L + D) - 1):+.2f} %), as a scale {100 * scale_chk:.2f} % "
              f"(expected (L+D)/L-1 = {100 * D / L:.2f} %)")
        print(f"      apparent depth {1000 * d_app:.1f} mm (pairs {np.round(per * 1000, 1).tolist()}), "
              f"scale {100 * d_app / L:.2f} %; D = {1000 * D:.0f} mm")
        exp_off = -np.mean(steps) * D / (L + D)
        if name in ("ballast-flat", "slab"):
            check(abs(np.mean(offs) - exp_off) <= 1.0,
                  f"{name}: checker offset {np.mean(offs):+.1f} mm vs -step*D/(L+D) = {exp_off:+.1f} mm (+-1 mm)")
        check(band[0] <= d_app <= band[1],
              f"{name}: apparent depth {1000 * d_app:.1f} mm within [{1000 * band[0]:.0f}, {1000 * band[1]:.0f}] mm")

    if not a.keep:
        shutil.rmtree(tmp, ignore_errors=True)
    print(f"\n{len(failures)} failure(s)" if failures else "\nall checks passed")
    sys.exit(1 if failures else 0)


if __name__ == "__main__":
    main()
