#!/usr/bin/python3
"""One PNG that shows a run at a glance (`trainmouse report` runs this).

Usage: scripts/report.py RUN.csv [--truth groundtruth.csv] [--fixes FIXES.csv]
                         [--timings TIMINGS.csv] [--title T] --out report.png

RUN.csv is the CSV of `trainmouse replay` or `trainmouse run -o` (FORMATS.md section 2 and the
replay's extra columns). Six panels, 1600 x 1200 pixels:
  1. speed (km/h) over time, estimate with its bounds and, with --truth, the true speed;
  2. distance error (m) over distance, e = s_m - (truth s_m - truth s_m at the first frame),
     with the reported two-sided bounds (s_lower_m, s_upper_m) around it; without --truth the
     bounds alone (their half widths);
  3. heading (deg) estimated and true;
  4. position fixes: --fixes (t_ns,s_m,sigma_m[,tag_id], e.g. the tag fixes) against the fused
     s_m, with the frames where the chainage is absolute shaded;
  5. status timeline: state (starting / running / degraded / failed), valid, standstill and each
     DegradedReasons bit that was ever set;
  6. stage times: histogram of --timings (frame,pose_ms,rectify_ms,match_ms,total_ms, as
     `trainmouse replay --timings` writes it).
Exit 0 written, 2 bad input, 77 when /usr/bin/python3 has no matplotlib (python3-matplotlib).
"""
import argparse
import math
import os
import sys

WIDTH_PX, HEIGHT_PX, DPI = 1600, 1200, 100
STATES = ["starting", "running", "degraded", "failed"]
STATE_COLOURS = ["#bbbbbb", "#4caf50", "#ff9800", "#e53935"]
# DegradedReason bits (src/output/navigation_report.hpp, TM_Status.DegradedReasons).
REASONS = ["correlator missing", "correlator rejected", "sfm missing", "sfm rejected",
           "tag fix rejected", "no absolute fix", "bounds too wide", "camera drops",
           "deadline miss", "CAN tx", "value out of range", "camera stalled", "no real-time",
           "tag camera"]


def fail(message):
    print(f"report.py: {message}", file=sys.stderr)
    sys.exit(2)


def read_csv(path, required, optional=()):
    """Columns by name as float lists; `file:line: column` in every error."""
    if not os.path.isfile(path):
        fail(f"{path}: no such file")
    with open(path, encoding="utf-8") as f:
        lines = f.read().splitlines()
    if not lines:
        fail(f"{path}: empty file")
    header = lines[0].split(",")
    missing = [c for c in required if c not in header]
    if missing:
        fail(f"{path}:1: header: missing column(s) {', '.join(missing)}")
    cols = {c: [] for c in list(required) + [c for c in optional if c in header]}
    index = {c: header.index(c) for c in cols}
    for n, line in enumerate(lines[1:], start=2):
        if not line.strip():
            continue
        fields = line.split(",")
        if len(fields) != len(header):
            fail(f"{path}:{n}: row: expected {len(header)} fields, got {len(fields)}")
        for c, i in index.items():
            text = fields[i]
            try:
                cols[c].append(float(text) if text != "" else math.nan)
            except ValueError:
                fail(f"{path}:{n}: {c}: expected a number, got '{text}'")
    if not cols[required[0]]:
        fail(f"{path}: no rows")
    return cols


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("csv")
    ap.add_argument("--truth")
    ap.add_argument("--fixes")
    ap.add_argument("--timings")
    ap.add_argument("--title", default="")
    ap.add_argument("--out", required=True)
    args = ap.parse_args()
    try:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
        import numpy as np
    except ImportError as e:
        print(f"SKIP: /usr/bin/python3 cannot plot ({e}); apt-get install python3-matplotlib")
        return 77

    run = read_csv(args.csv, ["t_ns", "s_m", "v_mps", "heading_rad", "valid", "standstill"],
                   ["s_lower_m", "s_upper_m", "v_lower_mps", "v_upper_mps", "state",
                    "degraded_reasons", "chainage_absolute"])
    R = {k: np.array(v) for k, v in run.items()}
    t0 = R["t_ns"][0]
    t = (R["t_ns"] - t0) * 1e-9
    truth = None
    if args.truth:
        T = read_csv(args.truth, ["t_ns", "s_m", "v_mps", "heading_rad"])
        T = {k: np.array(v) for k, v in T.items()}
        pos = {int(v): i for i, v in enumerate(T["t_ns"])}
        rows = [pos.get(int(v), -1) for v in R["t_ns"]]
        if min(rows) < 0:
            first = int(R["t_ns"][rows.index(-1)])
            fail(f"{args.truth}: t_ns: no row for the run's frame at t_ns {first}")
        truth = {k: v[rows] for k, v in T.items()}

    fig, ax = plt.subplots(3, 2, figsize=(WIDTH_PX / DPI, HEIGHT_PX / DPI), dpi=DPI)
    fig.suptitle(args.title or os.path.basename(args.csv), fontsize=14)

    # 1. speed
    a = ax[0, 0]
    valid = R["valid"] > 0
    if "v_lower_mps" in R:
        a.fill_between(t, R["v_lower_mps"] * 3.6, R["v_upper_mps"] * 3.6, where=valid,
                       color="C0", alpha=0.2, label="reported bounds (valid frames)")
    a.plot(t, R["v_mps"] * 3.6, color="C0", lw=1.2, label="estimate")
    shown = [R["v_mps"][valid] * 3.6]
    if truth is not None:
        a.plot(t, truth["v_mps"] * 3.6, color="k", lw=1, ls="--", label="truth")
        shown.append(truth["v_mps"] * 3.6)
    finite = np.concatenate(shown)
    finite = finite[np.isfinite(finite)]
    if finite.size:
        a.set_ylim(finite.min() - 5, finite.max() + 5)
    a.set_xlabel("time since the first frame (s)")
    a.set_ylabel("speed (km/h)")
    a.set_title("Speed")
    a.legend(loc="best")
    a.grid(alpha=0.3)

    # 2. distance error with bounds
    a = ax[0, 1]
    if truth is not None:
        d = truth["s_m"] - truth["s_m"][0]
        e = R["s_m"] - d
        a.plot(d, e, color="C1", lw=1.2, label="error s_m - truth")
        if "s_lower_m" in R:
            a.fill_between(d, R["s_lower_m"] - d, R["s_upper_m"] - d, color="C1", alpha=0.2,
                           label="reported bounds")
        target = 0.0005 * np.abs(d)
        a.plot(d, target, color="k", lw=0.8, ls=":", label="+-0.05 % of distance")
        a.plot(d, -target, color="k", lw=0.8, ls=":")
        a.set_xlabel("distance travelled, truth (m)")
    else:
        if "s_lower_m" in R:
            a.fill_between(R["s_m"], R["s_lower_m"] - R["s_m"], R["s_upper_m"] - R["s_m"],
                           color="C1", alpha=0.3, label="reported bounds (no truth given)")
        a.set_xlabel("distance travelled, estimate (m)")
    a.axhline(0, color="k", lw=0.5)
    a.set_ylabel("distance error (m)")
    a.set_title("Distance error and its bounds")
    a.legend(loc="best")
    a.grid(alpha=0.3)

    # 3. heading
    a = ax[1, 0]
    a.plot(t, np.degrees(R["heading_rad"]), color="C2", lw=1.2, label="estimate")
    if truth is not None:
        a.plot(t, np.degrees(truth["heading_rad"] - truth["heading_rad"][0]), color="k", lw=1,
               ls="--", label="truth (from the first frame)")
    a.set_xlabel("time since the first frame (s)")
    a.set_ylabel("heading (deg)")
    a.set_title("Heading")
    a.legend(loc="best")
    a.grid(alpha=0.3)

    # 4. position fixes
    a = ax[1, 1]
    a.plot(t, R["s_m"], color="C0", lw=1.2, label="fused s_m")
    if "chainage_absolute" in R and np.any(R["chainage_absolute"] > 0):
        a.fill_between(t, 0, 1, where=R["chainage_absolute"] > 0, color="C4", alpha=0.15,
                       transform=a.get_xaxis_transform(), label="chainage absolute")
    if args.fixes:
        F = read_csv(args.fixes, ["t_ns", "s_m", "sigma_m"])
        ft = (np.array(F["t_ns"]) - t0) * 1e-9
        a.errorbar(ft, F["s_m"], yerr=2 * np.array(F["sigma_m"]), fmt="o", color="C3", ms=4,
                   capsize=3, label=f"fixes ({len(ft)}), +-2 sigma")
    else:
        a.text(0.5, 0.1, "no --fixes given", transform=a.transAxes, ha="center", color="0.4")
    a.set_xlabel("time since the first frame (s)")
    a.set_ylabel("chainage s (m)")
    a.set_title("Position fixes")
    a.legend(loc="best")
    a.grid(alpha=0.3)

    # 5. status timeline
    a = ax[2, 0]
    labels = []
    y = 0
    if "state" in R:
        for s, colour in enumerate(STATE_COLOURS):
            mask = R["state"] == s
            if np.any(mask):
                a.fill_between(t, y, y + 0.8, where=mask, color=colour, step="mid",
                               label=STATES[s])
        labels.append("state")
        y += 1
    for name, colour in (("valid", "C0"), ("standstill", "C5")):
        a.fill_between(t, y, y + 0.8, where=R[name] > 0, color=colour, step="mid")
        labels.append(name)
        y += 1
    if "degraded_reasons" in R:
        bits = R["degraded_reasons"].astype(np.int64)
        for b, name in enumerate(REASONS):
            mask = (bits >> b) & 1 > 0
            if np.any(mask):
                a.fill_between(t, y, y + 0.8, where=mask, color="C3", step="mid")
                labels.append(name)
                y += 1
    a.set_yticks([i + 0.4 for i in range(len(labels))])
    a.set_yticklabels(labels)
    a.set_ylim(-0.2, max(y, 1))
    a.set_xlabel("time since the first frame (s)")
    a.set_title("Status timeline (filled: set)")
    if "state" in R:
        a.legend(loc="upper right", fontsize=8, ncol=4)

    # 6. stage times
    a = ax[2, 1]
    if args.timings:
        S = read_csv(args.timings, ["frame", "total_ms"], ["pose_ms", "rectify_ms", "match_ms"])
        hi = max(max(v) for k, v in S.items() if k != "frame")
        bins = np.linspace(0, hi * 1.05 if hi > 0 else 1, 60)
        for k in ("pose_ms", "rectify_ms", "match_ms", "total_ms"):
            if k in S:
                v = np.array(S[k])
                a.hist(v, bins=bins, histtype="step", lw=1.3,
                       label=f"{k[:-3]}: median {np.median(v):.2f}, p99 "
                             f"{np.percentile(v, 99):.2f} ms")
        a.set_yscale("log")
        a.legend(loc="best", fontsize=8)
    else:
        a.text(0.5, 0.5, "no --timings given", transform=a.transAxes, ha="center", color="0.4")
    a.set_xlabel("stage time per frame (ms)")
    a.set_ylabel("frames")
    a.set_title("Stage times")
    a.grid(alpha=0.3)

    fig.tight_layout(rect=(0, 0, 1, 0.97))
    try:
        fig.savefig(args.out, dpi=DPI)
    except OSError as e:
        fail(f"{args.out}: {e}")
    print(f"{args.out}: {WIDTH_PX}x{HEIGHT_PX} PNG")
    return 0


if __name__ == "__main__":
    sys.exit(main())
