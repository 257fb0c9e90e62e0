#!/usr/bin/python3
"""Plots a `trainmouse replay` CSV against the sequence's ground truth.

Usage: scripts/plot_replay.py OUT.csv SEQ [--png plot.png]

Two panels: speed (km/h) estimated and true over time; distance error (m) over distance
travelled, with the +-0.05 % target lines. Without groundtruth.csv only the estimate is plotted.
The error is the one of the replay summary: e = s_m - (truth s_m - truth s_m of the first
processed frame), rows matched by t_ns. Needs numpy and matplotlib (Debian: python3-numpy,
python3-matplotlib, for /usr/bin/python3).
"""
import argparse
import os
import sys

TARGET_PERCENT = 0.05


def fail(message):
    print(f"plot_replay.py: {message}", file=sys.stderr)
    sys.exit(2)


def read_csv(path, required):
    """Columns of a CSV file by name, as float arrays (nan stays nan)."""
    import numpy as np

    if not os.path.isfile(path):
        fail(f"{path}: no such file")
    with open(path, encoding="utf-8") as f:
        header = f.readline().strip().split(",")
        rows = [line.rstrip("\r\n").split(",") for line in f if line.strip()]
    missing = [c for c in required if c not in header]
    if missing:
        fail(f"{path}: missing column(s) {', '.join(missing)}")
    columns = {}
    for c in required:
        i = header.index(c)
        try:
            columns[c] = np.array([float(r[i]) for r in rows], dtype=float)
        except (ValueError, IndexError) as e:
            fail(f"{path}: column {c}: {e}")
    return columns


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("csv", help="replay output (trainmouse replay --output)")
    parser.add_argument("seq", help="the sequence directory that was replayed")
    parser.add_argument("--png", default=None, help="output image (default: CSV name with .png)")
    args = parser.parse_args()

    if not os.path.isdir(args.seq):
        fail(f"{args.seq}: sequence directory does not exist")
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
        import numpy as np
    except ImportError as e:
        fail(f"needs numpy and matplotlib ({e}); on Debian: apt-get install python3-matplotlib")

    est = read_csv(args.csv, ["t_ns", "s_m", "v_mps", "valid"])
    with open(args.csv, encoding="utf-8") as f:
        has_bounds = {"s_lower_m", "s_upper_m", "v_lower_mps", "v_upper_mps"} <= set(
            f.readline().strip().split(","))
    if has_bounds:  # the fusion's confidence bounds (replays since the fusion landed)
        est.update(read_csv(args.csv, ["s_lower_m", "s_upper_m", "v_lower_mps", "v_upper_mps"]))
    if est["t_ns"].size == 0:
        fail(f"{args.csv}: no rows")
    # t_ns exceeds 2^53 only after 104 days: float is exact enough for matching and plotting.
    t0 = est["t_ns"][0]
    t_est = (est["t_ns"] - t0) * 1e-9

    gt_path = os.path.join(args.seq, "groundtruth.csv")
    truth = read_csv(gt_path, ["t_ns", "s_m", "v_mps"]) if os.path.isfile(gt_path) else None

    fig, (ax_v, ax_e) = plt.subplots(2, 1, figsize=(10, 8))
    title = os.path.basename(os.path.normpath(args.seq))
    # Invalid frames (e.g. the first, which has no speed yet) are left out of the speed line and
    # marked by a red tick each, so that they do not stretch the scale.
    invalid = est["valid"] == 0
    ax_v.plot(t_est, np.where(invalid, np.nan, est["v_mps"] * 3.6), label="estimate (valid)",
              lw=1.2)
    if has_bounds:
        ax_v.fill_between(t_est, np.where(invalid, np.nan, est["v_lower_mps"] * 3.6),
                          np.where(invalid, np.nan, est["v_upper_mps"] * 3.6), alpha=0.25,
                          lw=0, label="confidence bounds")
    for k, t in enumerate(t_est[invalid]):
        ax_v.axvline(t, color="tab:red", alpha=0.3, lw=0.8, label="not valid" if k == 0 else None)
    ax_v.set_xlabel("time since the first frame (s)")
    ax_v.set_ylabel("speed (km/h)")
    ax_v.grid(True, alpha=0.3)

    if truth is not None:
        index = {int(t): i for i, t in enumerate(truth["t_ns"])}
        pairs = [(i, index[int(t)]) for i, t in enumerate(est["t_ns"]) if int(t) in index]
        t_truth = (truth["t_ns"] - t0) * 1e-9
        ax_v.plot(t_truth, truth["v_mps"] * 3.6, "--", label="truth", lw=1.0, color="black")
        if pairs and pairs[0][0] == 0:
            ie = np.array([p[0] for p in pairs])
            it = np.array([p[1] for p in pairs])
            d = truth["s_m"][it] - truth["s_m"][it[0]]
            err = est["s_m"][ie] - d
            ax_e.plot(d, err, label="distance error", lw=1.2)
            if has_bounds:
                # The bounds around the estimate, seen from the truth: they must contain 0.
                ok = est["valid"][ie] != 0
                ax_e.fill_between(d, np.where(ok, est["s_lower_m"][ie] - d, np.nan),
                                  np.where(ok, est["s_upper_m"][ie] - d, np.nan), alpha=0.25,
                                  lw=0, label="confidence bounds - truth")
            span = np.linspace(min(0.0, d.min()), max(0.0, d.max()), 2)
            limit = np.abs(span) * TARGET_PERCENT / 100.0
            ax_e.plot(span, limit, ":", color="tab:green", label=f"+-{TARGET_PERCENT} %")
            ax_e.plot(span, -limit, ":", color="tab:green")
            ax_e.set_xlabel("distance travelled, truth (m)")
            ax_e.set_ylabel("distance error (m)")
            final = err[-1]
            pct = 100.0 * final / d[-1] if d[-1] != 0 else float("nan")
            title += f": final error {final:+.4f} m ({pct:+.4f} %) over {d[-1]:.2f} m"
        else:
            ax_e.text(0.5, 0.5, "no ground-truth row for the first frame", ha="center",
                      transform=ax_e.transAxes)
    else:
        ax_e.plot(est["s_m"], np.zeros_like(est["s_m"]), alpha=0)
        ax_e.text(0.5, 0.5, "no ground truth: distance error not available", ha="center",
                  transform=ax_e.transAxes)
        ax_e.set_xlabel("distance travelled, estimate (m)")
        title += " (no ground truth)"
    ax_e.grid(True, alpha=0.3)
    ax_v.legend(loc="best")
    if ax_e.get_legend_handles_labels()[0]:
        ax_e.legend(loc="best")
    fig.suptitle(title)
    fig.tight_layout()

    png = args.png or os.path.splitext(args.csv)[0] + ".png"
    try:
        fig.savefig(png, dpi=100)
    except OSError as e:
        fail(f"{png}: cannot be written: {e}")
    print(f"wrote {png}")


if __name__ == "__main__":
    main()
