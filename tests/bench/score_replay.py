#!/usr/bin/python3
"""Score a replay / run CSV (FORMATS.md section 2) against a sequence's groundtruth.csv.

usage: score_replay.py RUN.csv SEQ [--json]
       score_replay.py --selftest

Rows of RUN.csv are matched to SEQ/groundtruth.csv by t_ns (exact integer match); unmatched
rows are counted and left out. Columns are found by name (t_ns, s_m, v_mps, heading_rad,
var_s, var_v, var_heading, valid; optional s_lower_m, s_upper_m, v_lower_mps, v_upper_mps,
chainage_absolute).

Reference of each row: s_m is relative to the run's start (compared with truth_s -
truth_s at the first matched row of the run) unless chainage_absolute == 1 on that row, when it
is compared with the absolute truth_s; the same for s_lower_m / s_upper_m. heading_rad is always
compared with truth_heading - truth_heading at the first matched row (wrapped to +-pi).
Distance travelled d at a row: the truth's path length from the first matched row (sum of
|delta s| over the truth rows in between; = |s - s_first| for motion in one direction).

Every statistic is over the matched rows with valid == 1 (rows_valid). A row whose estimate
(s_m, v_mps, heading_rad) is not finite is counted in nonfinite_estimates and left out of all
statistics; a variance <= 0 or not finite is counted in bad_var_* and the row is left out of the
statistics that divide by or take the root of that variance (never divided silently). A metric
with no rows to compute it from is null (JSON) / n/a.

JSON keys (stable; numbers in SI unless the name says otherwise):
  run, sequence               the paths given
  rows                        rows of RUN.csv
  rows_matched                rows whose t_ns is in groundtruth.csv
  rows_unmatched              rows - rows_matched
  rows_valid                  matched rows with valid == 1
  valid_fraction              rows_valid / rows
  rows_absolute               valid rows with chainage_absolute == 1
  nonfinite_estimates         valid rows with a non-finite s_m, v_mps or heading_rad
  bad_var_s, bad_var_v, bad_var_heading   valid rows with that variance <= 0 or not finite
  distance_travelled_m        d at the last valid row
  final_distance_error_m      e_s = s_m - truth at the last valid row (signed)
  final_distance_error_pct    100 * e_s / d at the last valid row (null when d == 0)
  max_abs_distance_error_m    max |e_s| over the valid rows
  worst_envelope_pct          max over valid rows of 100 * |e_s| / (d + 20 m)
  worst_envelope_t_ns         t_ns of that row
  speed_error_rms_kmh         rms of v_mps - truth v, km/h
  speed_error_max_kmh         max |v_mps - truth v|, km/h
  s_bounds_coverage           fraction of valid rows with s_lower_m <= truth <= s_upper_m
  s_bounds_rows               rows that fraction is over (finite bounds)
  v_bounds_coverage           the same for v_lower_mps .. v_upper_mps
  v_bounds_rows
  s_within_3sigma             fraction with |e_s| <= 3 sqrt(var_s) (rows with good var_s)
  nees_s_mean                 mean of e_s^2 / var_s (1 for an honest filter)
  v_within_3sigma             fraction with |e_v| <= 3 sqrt(var_v)
  nees_v_mean                 mean of e_v^2 / var_v
  heading_within_3sigma       fraction with |e_heading| <= 3 sqrt(var_heading)
  nees_heading_mean           mean of e_heading^2 / var_heading
  final_heading_error_deg     e_heading at the last valid row, degrees (signed)
  max_abs_heading_error_deg   max |e_heading|, degrees
"""
import argparse
import csv
import json
import math
import os
import sys
import tempfile

ENVELOPE_M = 20.0


def _f(x):
    try:
        return float(x)
    except (TypeError, ValueError):
        return float("nan")


def _fin(x):
    return x is not None and math.isfinite(x)


def _wrap(a):
    return (a + math.pi) % (2 * math.pi) - math.pi


def load_truth(seq):
    path = os.path.join(seq, "groundtruth.csv")
    with open(path, newline="") as f:
        rd = csv.DictReader(f)
        need = ["t_ns", "s_m", "v_mps", "heading_rad"]
        miss = [c for c in need if c not in (rd.fieldnames or [])]
        if miss:
            raise SystemExit(f"score_replay: {path}: missing column(s) {', '.join(miss)}")
        rows = [(int(r["t_ns"]), _f(r["s_m"]), _f(r["v_mps"]), _f(r["heading_rad"])) for r in rd]
    rows.sort()
    return rows


def load_run(path):
    with open(path, newline="") as f:
        rd = csv.DictReader(f)
        need = ["t_ns", "s_m", "v_mps", "heading_rad", "var_s", "var_v", "var_heading", "valid"]
        miss = [c for c in need if c not in (rd.fieldnames or [])]
        if miss:
            raise SystemExit(f"score_replay: {path}: missing column(s) {', '.join(miss)}")
        return list(rd), rd.fieldnames


def score(run_path, seq):
    truth = load_truth(seq)
    tidx = {t: i for i, (t, _, _, _) in enumerate(truth)}
    # path length along the truth rows
    path = [0.0]
    for i in range(1, len(truth)):
        path.append(path[-1] + abs(truth[i][1] - truth[i - 1][1]))
    rows, cols = load_run(run_path)
    has = set(cols)
    out = dict(run=run_path, sequence=seq, rows=len(rows))
    matched = []
    for r in rows:
        try:
            t = int(r["t_ns"])
        except ValueError:
            continue
        if t in tidx:
            matched.append((t, r))
    out["rows_matched"] = len(matched)
    out["rows_unmatched"] = len(rows) - len(matched)
    nan = float("nan")
    if not matched:
        first = None
    else:
        first = tidx[matched[0][0]]
    s0 = truth[first][1] if first is not None else nan
    h0 = truth[first][3] if first is not None else nan
    p0 = path[first] if first is not None else nan

    valid = []
    for t, r in matched:
        if _f(r.get("valid")) == 1:
            valid.append((t, r))
    out["rows_valid"] = len(valid)
    out["valid_fraction"] = len(valid) / len(rows) if rows else nan

    n_abs = n_nonfin = 0
    bad = dict(s=0, v=0, heading=0)
    es_l, ev_l, eh_l, d_l, t_l = [], [], [], [], []
    s_cov = [0, 0]
    v_cov = [0, 0]
    s3 = [0, 0]
    v3 = [0, 0]
    h3 = [0, 0]
    nees_s, nees_v, nees_h = [], [], []
    for t, r in valid:
        i = tidx[t]
        ts, tv, th = truth[i][1], truth[i][2], truth[i][3]
        absolute = "chainage_absolute" in has and _f(r.get("chainage_absolute")) == 1
        n_abs += absolute
        ref_s = ts if absolute else ts - s0
        s, v, h = _f(r["s_m"]), _f(r["v_mps"]), _f(r["heading_rad"])
        if not (_fin(s) and _fin(v) and _fin(h)):
            n_nonfin += 1
            continue
        es = s - ref_s
        ev = v - tv
        eh = _wrap(h - (th - h0))
        d = path[i] - p0
        es_l.append(es); ev_l.append(ev); eh_l.append(eh); d_l.append(d); t_l.append(t)
        if "s_lower_m" in has and "s_upper_m" in has:
            lo, hi = _f(r["s_lower_m"]), _f(r["s_upper_m"])
            if _fin(lo) and _fin(hi):
                s_cov[1] += 1
                s_cov[0] += lo <= ref_s <= hi
        if "v_lower_mps" in has and "v_upper_mps" in has:
            lo, hi = _f(r["v_lower_mps"]), _f(r["v_upper_mps"])
            if _fin(lo) and _fin(hi):
                v_cov[1] += 1
                v_cov[0] += lo <= tv <= hi
        for key, e, cnt, nees in (("s", es, s3, nees_s), ("v", ev, v3, nees_v), ("heading", eh, h3, nees_h)):
            var = _f(r["var_" + key])
            if not (_fin(var) and var > 0):
                bad[key] += 1
                continue
            cnt[1] += 1
            cnt[0] += abs(e) <= 3 * math.sqrt(var)
            nees.append(e * e / var)

    def frac(c):
        return c[0] / c[1] if c[1] else nan

    def mean(x):
        return sum(x) / len(x) if x else nan

    out["rows_absolute"] = n_abs
    out["nonfinite_estimates"] = n_nonfin
    out["bad_var_s"], out["bad_var_v"], out["bad_var_heading"] = bad["s"], bad["v"], bad["heading"]
    if es_l:
        d_last = d_l[-1]
        out["distance_travelled_m"] = d_last
        out["final_distance_error_m"] = es_l[-1]
        out["final_distance_error_pct"] = 100 * es_l[-1] / d_last if d_last > 0 else nan
        out["max_abs_distance_error_m"] = max(abs(e) for e in es_l)
        env = [100 * abs(e) / (d + ENVELOPE_M) for e, d in zip(es_l, d_l)]
        k = max(range(len(env)), key=lambda j: env[j])
        out["worst_envelope_pct"] = env[k]
        out["worst_envelope_t_ns"] = t_l[k]
        out["speed_error_rms_kmh"] = 3.6 * math.sqrt(mean([e * e for e in ev_l]))
        out["speed_error_max_kmh"] = 3.6 * max(abs(e) for e in ev_l)
        out["final_heading_error_deg"] = math.degrees(eh_l[-1])
        out["max_abs_heading_error_deg"] = math.degrees(max(abs(e) for e in eh_l))
    else:
        for k in ("distance_travelled_m", "final_distance_error_m", "final_distance_error_pct",
                  "max_abs_distance_error_m", "worst_envelope_pct", "worst_envelope_t_ns",
                  "speed_error_rms_kmh", "speed_error_max_kmh", "final_heading_error_deg",
                  "max_abs_heading_error_deg"):
            out[k] = nan
    out["s_bounds_coverage"], out["s_bounds_rows"] = frac(s_cov), s_cov[1]
    out["v_bounds_coverage"], out["v_bounds_rows"] = frac(v_cov), v_cov[1]
    out["s_within_3sigma"], out["nees_s_mean"] = frac(s3), mean(nees_s)
    out["v_within_3sigma"], out["nees_v_mean"] = frac(v3), mean(nees_v)
    out["heading_within_3sigma"], out["nees_heading_mean"] = frac(h3), mean(nees_h)
    return out


def jsonable(d):
    return {k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in d.items()}


def fmt(x, spec):
    return "n/a" if x is None or (isinstance(x, float) and not math.isfinite(x)) else format(x, spec)


def report(o):
    pct = lambda x: fmt(100 * x if _fin(x) else x, ".1f") + " %"
    lines = [
        f"run {o['run']} against {o['sequence']}",
        f"rows {o['rows']}, matched to ground truth {o['rows_matched']} (unmatched {o['rows_unmatched']}), "
        f"valid {o['rows_valid']} ({pct(o['valid_fraction'])} of rows), absolute chainage {o['rows_absolute']}",
        f"distance travelled {fmt(o['distance_travelled_m'], '.3f')} m; final distance error "
        f"{fmt(o['final_distance_error_m'], '+.4f')} m = {fmt(o['final_distance_error_pct'], '+.3f')} %; "
        f"max |e| {fmt(o['max_abs_distance_error_m'], '.4f')} m",
        f"worst |e| / (d + 20 m) {fmt(o['worst_envelope_pct'], '.4f')} % (at t_ns {o['worst_envelope_t_ns']})",
        f"speed error rms {fmt(o['speed_error_rms_kmh'], '.3f')} km/h, max {fmt(o['speed_error_max_kmh'], '.3f')} km/h",
        f"truth inside CAN bounds: s {pct(o['s_bounds_coverage'])} of {o['s_bounds_rows']}, "
        f"v {pct(o['v_bounds_coverage'])} of {o['v_bounds_rows']}",
        f"|e_s| <= 3 sigma {pct(o['s_within_3sigma'])}, NEES s {fmt(o['nees_s_mean'], '.3f')}, "
        f"|e_v| <= 3 sigma {pct(o['v_within_3sigma'])}, NEES v {fmt(o['nees_v_mean'], '.3f')}",
        f"heading: within 3 sigma {pct(o['heading_within_3sigma'])}, NEES {fmt(o['nees_heading_mean'], '.3f')}, "
        f"final error {fmt(o['final_heading_error_deg'], '+.4f')} deg, max {fmt(o['max_abs_heading_error_deg'], '.4f')} deg",
        f"left out: non-finite estimates {o['nonfinite_estimates']}, var <= 0 / not finite: s {o['bad_var_s']}, "
        f"v {o['bad_var_v']}, heading {o['bad_var_heading']}",
    ]
    return "\n".join(lines)


# ---------------------------------------------------------------------------------------------
def selftest():
    """A hand-made run against a hand-made truth, with numbers worked out by hand."""
    tmp = tempfile.mkdtemp(prefix="score-replay-selftest-")
    seq = os.path.join(tmp, "seq")
    os.makedirs(seq)
    # truth: 6 frames, s = 100 + 10 k, v = 20, heading 0.1 + 0.01 k
    with open(os.path.join(seq, "groundtruth.csv"), "w") as f:
        f.write("t_ns,s_m,v_mps,lateral_m,heading_rad,yaw_rate_rps\n")
        for k in range(6):
            f.write(f"{1000 + k},{100 + 10 * k},20,0,{0.1 + 0.01 * k},0\n")
    run = os.path.join(tmp, "run.csv")
    hdr = ("t_ns,s_m,v_mps,heading_rad,yaw_rate_rps,var_s,var_v,var_heading,valid,standstill,"
           "mouse_dx_px,mouse_dy_px,sigma_z,s_lower_m,s_upper_m,v_lower_mps,v_upper_mps,chainage_absolute\n")
    rows = [
        # t     s      v     head    var_s var_v var_h valid  s_lo   s_hi   v_lo v_hi  abs
        (1000, 0.0, 20.0, 0.0, 0.01, 0.01, 1e-4, 1, -0.1, 0.1, 19, 21, 0),    # e_s 0, e_v 0
        (1001, 10.5, 21.0, 0.01, 0.25, 0.25, 1e-4, 1, 10.2, 10.8, 20.5, 22, 0),  # e_s +.5, ev +1: out of both bounds
        (1002, 19.0, 19.0, 0.02, 0.0, 1.0, 1e-4, 1, 18, 21, 18, 21, 0),       # var_s 0 -> bad; e_s -1
        (1003, 30.0, 20.0, 0.03, 1.0, 1.0, 1e-4, 0, 0, 0, 0, 0, 0),           # not valid
        (1004, 140.2, 20.0, 0.05, 0.01, 1.0, 1e-4, 1, 139, 141, 19, 21, 1),   # absolute: e_s +0.2, eh +0.01
        (9999, 0, 0, 0, 1, 1, 1, 1, 0, 0, 0, 0, 0),                            # no truth
    ]
    with open(run, "w") as f:
        f.write(hdr)
        for r in rows:
            t, s, v, h, vs, vv, vh, val, slo, shi, vlo, vhi, ab = r
            f.write(f"{t},{s},{v},{h},0,{vs},{vv},{vh},{val},0,0,0,0,{slo},{shi},{vlo},{vhi},{ab}\n")
    o = score(run, seq)
    e_s = [0.0, 0.5, -1.0, 0.2]
    d = [0, 10, 20, 40]
    exp = dict(rows=6, rows_matched=5, rows_unmatched=1, rows_valid=4, valid_fraction=4 / 6,
               rows_absolute=1, bad_var_s=1, bad_var_v=0, bad_var_heading=0, nonfinite_estimates=0,
               distance_travelled_m=40.0, final_distance_error_m=0.2, final_distance_error_pct=0.5,
               max_abs_distance_error_m=1.0,
               worst_envelope_pct=max(100 * abs(e) / (x + 20) for e, x in zip(e_s, d)),   # 1/40 -> 2.5 %
               worst_envelope_t_ns=1002,
               speed_error_rms_kmh=3.6 * math.sqrt((0 + 1 + 1 + 0) / 4), speed_error_max_kmh=3.6,
               s_bounds_coverage=3 / 4, s_bounds_rows=4, v_bounds_coverage=3 / 4, v_bounds_rows=4,
               # var_s good on rows 0, 1, 3: |e| <= 3 sigma: 0 <= .3 yes, .5 <= 1.5 yes, .2 <= .3 yes
               s_within_3sigma=1.0, nees_s_mean=(0 + 0.25 / 0.25 + 0.04 / 0.01) / 3,
               v_within_3sigma=1.0, nees_v_mean=(0 + 1 / 0.25 + 1 / 1 + 0) / 4,
               # heading errors: 0, 0, 0, 0.05 - (0.14 - 0.10) = 0.01; 3 sigma = 0.03
               heading_within_3sigma=1.0, nees_heading_mean=(0.01 ** 2 / 1e-4) / 4,
               final_heading_error_deg=math.degrees(0.01), max_abs_heading_error_deg=math.degrees(0.01))
    bad = []
    for k, v in exp.items():
        got = o.get(k)
        if not (isinstance(got, (int, float)) and abs(got - v) <= 1e-9 * max(1, abs(v))):
            bad.append(f"{k}: got {got}, expected {v}")
    print(report(o))
    print()
    for b in bad:
        print("FAIL " + b)
    # a run without the optional columns and with a NaN estimate
    run2 = os.path.join(tmp, "run2.csv")
    with open(run2, "w") as f:
        f.write("t_ns,s_m,v_mps,heading_rad,yaw_rate_rps,var_s,var_v,var_heading,valid,standstill,"
                "mouse_dx_px,mouse_dy_px,sigma_z\n")
        f.write("1000,0,20,0,0,0.01,0.01,0.0001,1,0,0,0,0\n")
        f.write("1001,nan,20,0,0,0.01,0.01,0.0001,1,0,0,0,0\n")
        f.write("1002,20,20,0,0,-1,nan,0.0001,1,0,0,0,0\n")
    o2 = score(run2, seq)
    ok2 = (o2["nonfinite_estimates"] == 1 and o2["bad_var_s"] == 1 and o2["bad_var_v"] == 1 and
           o2["s_bounds_rows"] == 0 and not math.isfinite(o2["s_bounds_coverage"]) and
           abs(o2["final_distance_error_m"]) < 1e-12 and o2["rows_valid"] == 3)
    if not ok2:
        bad.append(f"optional columns / NaN guards: {o2}")
        print("FAIL " + bad[-1])
    json.dumps(jsonable(o2), allow_nan=False)
    print(f"score_replay selftest: {len(exp) + 1 - len(bad)} of {len(exp) + 1} checks passed")
    return 0 if not bad else 1


def main():
    ap = argparse.ArgumentParser(description="score a replay CSV against a sequence's ground truth")
    ap.add_argument("run", nargs="?")
    ap.add_argument("seq", nargs="?")
    ap.add_argument("--json", action="store_true", help="one JSON object (keys in the docstring)")
    ap.add_argument("--selftest", action="store_true", help="check this script on hand-made numbers")
    a = ap.parse_args()
    if a.selftest:
        sys.exit(selftest())
    if not a.run or not a.seq:
        ap.error("RUN.csv and SEQ are required")
    o = score(a.run, a.seq)
    if a.json:
        print(json.dumps(jsonable(o), allow_nan=False))
    else:
        print(report(o))


if __name__ == "__main__":
    main()
