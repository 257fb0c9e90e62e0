#!/usr/bin/python3
"""raycast_track.py - an independent ray caster of track-camera sequences over a 3-D track bed.

Writes a sequence directory per /work/shared/FORMATS.md section 1 (sequence.yaml,
track/frames.csv, track/NNNNNN.png 16-bit holding 10-bit values, groundtruth.csv), rendered by
casting rays from the track camera against an explicit 3-D scene: two UIC 60 rails (union of
extruded boxes with rounded head corners), concrete sleepers in a ballast height field, a
concrete slab, or a flush surface. See README.md beside this file for the model, every
dimension and default, its simplifications and the measured speed.

Written without looking at the project's own simulator or estimator (that is its point).

Conventions (FORMATS.md / DESIGN.md): vehicle x forward, y left, z up, origin on the rail plane
(tops of the rail heads) on the track centre line; camera OpenCV (x right, y down, z forward);
camera -> vehicle R = Rz(yaw) Ry(pitch) Rx(roll) R0 with R0: z_cam->x, x_cam->-y, y_cam->-z.

Usage: raycast_track.py OUT [--half] [--track flush|ballasted|slab] [--profile cruise|...] ...
       (run with --help for all options; Debian's /usr/bin/python3 with numpy, cv2, yaml)
"""
import argparse
import csv
import math
import os
import shutil
import sys
import time

import numpy as np
import cv2
import yaml

# ----------------------------------------------------------------------------------------------
# Dimensions (metres). Sources in README.md.
# UIC 60 (60E1, EN 13674-1): height 172, head width 72, head depth 51 (running surface to the
# head/web transition, simplified), web 16.5, foot width 150, foot thickness 11.5 (edge).
RAIL_HEIGHT = 0.172
HEAD_W = 0.072
HEAD_D = 0.051
HEAD_R = 0.013          # rounded top corners (UIC 60 gauge-corner radius R13)
WEB_T = 0.0165
FOOT_W = 0.150
FOOT_T = 0.0115
PAD_T = 0.010           # rail pad under the foot
PAD_W = 0.150
PAD_L = 0.180           # pad / rail seat length along the track
# B70 concrete sleeper (DB): length 2.60, spacing 0.60 m (600 mm standard on main lines).
SLEEPER_L = 2.60
SLEEPER_W = 0.26        # along the track, at the top (vertical faces in this model)
SLEEPER_H = 0.214       # height at the rail seat; its bottom is hidden in the ballast
SLEEPER_SPACING = 0.60
SLAB_SUPPORT_SPACING = 0.65   # fastening spacing on slab track (Rheda 2000 / FF Boegl ~0.65 m)
NOMINAL_GAUGE = 1.435

# cameras: config/trainmouse.yaml (full) and tests/integration/small-camera.yaml (--half)
CAM_FULL = dict(width=1280, height=1024, bit_depth=10, K=[1400, 0, 640, 0, 1400, 512, 0, 0, 1],
                distortion=[0, 0, 0, 0, 0],
                mount=dict(x_m=0.0, y_m=0.0, height_m=2.6, pitch_rad=0.35, roll_rad=0.0, yaw_rad=0.0))
CAM_HALF = dict(width=640, height=512, bit_depth=10, K=[700, 0, 320, 0, 700, 256, 0, 0, 1],
                distortion=[0, 0, 0, 0, 0],
                mount=dict(x_m=0.0, y_m=0.0, height_m=2.6, pitch_rad=0.35, roll_rad=0.0, yaw_rad=0.0))

# groundtruth.csv column `construction` (numeric: the project's validator wants numbers)
CONSTRUCTION_CODE = {"flush": 0, "ballasted": 1, "slab": 2}

# material ids of a hit
M_SKY, M_BED, M_SLEEPER, M_SLEEPER_SIDE, M_DIRECT = 0, 1, 2, 3, 4


def log(args, msg):
    if not args.quiet:
        print(msg, file=sys.stderr, flush=True)


# ----------------------------------------------------------------------------------------------
# rotations
def rx(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]], float)


def ry(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]], float)


def rz(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]], float)


R0 = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


def cam_to_vehicle(pitch, roll, yaw):
    """camera -> vehicle rotation, FORMATS.md. Positive pitch turns the optical axis down."""
    return rz(yaw) @ ry(pitch) @ rx(roll) @ R0


# ----------------------------------------------------------------------------------------------
# periodic texture helpers
def periodic_noise(T, sigma_px, rng):
    """Unit-rms periodic Gaussian-filtered white noise, T x T float32 (filtered in the
    frequency domain, so the tile wraps seamlessly)."""
    w = rng.standard_normal((T, T)).astype(np.float32)
    F = cv2.dft(w, flags=cv2.DFT_COMPLEX_OUTPUT)
    f = np.fft.fftfreq(T).astype(np.float32)
    g1 = np.exp(-2.0 * (math.pi * sigma_px) ** 2 * f * f).astype(np.float32)
    F *= (g1[:, None] * g1[None, :])[:, :, None]
    n = cv2.idft(F, flags=cv2.DFT_REAL_OUTPUT | cv2.DFT_SCALE)
    n -= n.mean()
    return (n / max(float(n.std()), 1e-12)).astype(np.float32)


def periodic_grad(h, g):
    """Central differences of a periodic height map (metres) -> dh/dx, dh/dy (per metre)."""
    gx = (np.roll(h, -1, axis=1) - np.roll(h, 1, axis=1)) / (2 * g)
    gy = (np.roll(h, -1, axis=0) - np.roll(h, 1, axis=0)) / (2 * g)
    return gx.astype(np.float32), gy.astype(np.float32)


def smoothstep(x):
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3 - 2 * x)


def make_stones(T, g, rng, stone_m):
    """Procedural ballast tile (periodic): Voronoi stones of about stone_m (one seed per cell of
    a jittered grid), each with its own height, tilt and albedo, rounded edges and dark gaps.
    Returns (reflectance, height01) float32 T x T."""
    G = max(4, int(round(T * g / stone_m)))
    cs = T / G
    jx = rng.random((G, G))
    jy = rng.random((G, G))
    top = rng.uniform(0.55, 1.0, (G, G))
    light = rng.random((G, G)) < 0.3
    alb = np.where(light, rng.normal(0.46, 0.07, (G, G)), rng.normal(0.30, 0.06, (G, G)))
    alb = np.clip(alb, 0.10, 0.80)
    tx = rng.normal(0.0, 0.35, (G, G))
    ty = rng.normal(0.0, 0.35, (G, G))
    # seeds, replicated around the tile so that the Voronoi diagram of the tile is periodic
    kj, ki = np.mgrid[0:G, 0:G]
    sx = ((ki + jx) * cs).ravel()
    sy = ((kj + jy) * cs).ravel()
    cid = (kj * G + ki).ravel()
    P = int(math.ceil(3 * cs))
    Tp = T + 2 * P
    ax, ay, aid = [], [], []
    for oy in (-T, 0, T):
        for ox in (-T, 0, T):
            x = sx + ox + P
            y = sy + oy + P
            m = (x >= 0) & (x < Tp) & (y >= 0) & (y < Tp)
            ax.append(x[m]); ay.append(y[m]); aid.append(cid[m])
    ax, ay, aid = np.concatenate(ax), np.concatenate(ay), np.concatenate(aid)
    ix = np.clip(np.floor(ax).astype(np.int64), 0, Tp - 1)
    iy = np.clip(np.floor(ay).astype(np.int64), 0, Tp - 1)
    src = np.ones((Tp, Tp), np.uint8)
    src[iy, ix] = 0
    _, lab = cv2.distanceTransformWithLabels(src, cv2.DIST_L2, 5, labelType=cv2.DIST_LABEL_PIXEL)
    nlab = int(lab.max()) + 1
    lab2id = np.zeros(nlab, np.int64)
    lab2x = np.zeros(nlab)
    lab2y = np.zeros(nlab)
    l_seed = lab[iy, ix]
    lab2id[l_seed] = aid
    lab2x[l_seed] = ax
    lab2y[l_seed] = ay
    idp = lab2id[lab]
    bound = np.zeros((Tp, Tp), bool)
    bound[:, :-1] |= idp[:, :-1] != idp[:, 1:]
    bound[:-1, :] |= idp[:-1, :] != idp[1:, :]
    e_px = cv2.distanceTransform((~bound).astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    sl = np.s_[P:P + T, P:P + T]
    idx = idp[sl]
    yy, xx = np.mgrid[P:P + T, P:P + T].astype(np.float64) + 0.5
    labc = lab[sl]
    dx1 = xx - lab2x[labc]
    dy1 = yy - lab2y[labc]
    e_m = (e_px[sl] + 0.5) * g                    # distance to the stone's edge, m
    prof = 1.0 - (1.0 - np.clip(e_m / 0.010, 0, 1)) ** 2
    tilt = (tx.ravel()[idx] * dx1 + ty.ravel()[idx] * dy1) / cs
    rough = periodic_noise(T, 1.5, rng)
    h = prof * (top.ravel()[idx] + 0.5 * tilt) + 0.04 * rough
    lo, hi = np.percentile(h, [0.2, 99.8])
    h01 = np.clip((h - lo) / (hi - lo), 0, 1).astype(np.float32)
    fine = periodic_noise(T, 1.0, rng)
    large = periodic_noise(T, 120.0, rng)
    ao = 0.40 + 0.60 * smoothstep(e_m / 0.006)
    refl = alb.ravel()[idx] * (1 + 0.12 * fine) * (1 + 0.06 * large) * ao
    return refl.astype(np.float32), h01


def make_concrete(T, rng, mean=0.52):
    """Fine concrete texture (periodic): multi-scale noise and aggregate speckle."""
    n = (0.5 * periodic_noise(T, 0.8, rng) + 0.35 * periodic_noise(T, 3.0, rng)
         + 0.35 * periodic_noise(T, 12.0, rng) + 0.25 * periodic_noise(T, 60.0, rng))
    speck = (rng.random((T, T)) < 0.01).astype(np.float32)
    speck = cv2.GaussianBlur(speck, (0, 0), 0.8) * 6
    refl = mean * (1 + 0.07 * n) * (1 - 0.25 * np.clip(speck, 0, 1))
    h = 0.0005 * (0.6 * periodic_noise(T, 1.0, rng) + 0.4 * periodic_noise(T, 4.0, rng))
    return refl.astype(np.float32), h.astype(np.float32)


def make_paving(T, g, rng):
    """Granite setts (about 0.19 x 0.10 m, running bond) with dark joints; flat surface,
    the setts' crowns only bump-map the shading."""
    along, across = 16, 32                     # setts per tile along x and y
    px_a = T / along
    px_c = T / across
    yy, xx = np.mgrid[0:T, 0:T].astype(np.float32) + 0.5
    row = np.floor(yy / px_c).astype(np.int32)
    xs = xx + (row % 2) * 0.5 * px_a
    col = np.floor(xs / px_a).astype(np.int32) % along
    fx = (xs % px_a) / px_a
    fy = (yy % px_c) / px_c
    ex = np.minimum(fx, 1 - fx) * px_a * g
    ey = np.minimum(fy, 1 - fy) * px_c * g
    e = np.minimum(ex, ey)
    joint = 0.004
    alb = np.clip(rng.normal(0.40, 0.07, (across, along)), 0.15, 0.7)
    a = alb[row % across, col]
    fine = periodic_noise(T, 1.0, rng)
    refl = np.where(e < joint, 0.12, a * (1 + 0.10 * fine)) * (1 + 0.05 * periodic_noise(T, 80, rng))
    h = 0.004 * smoothstep((e - joint) / 0.02) + 0.0003 * fine
    return refl.astype(np.float32), h.astype(np.float32)


def load_photo(path, relief_from_brightness=True):
    """Grey photo -> (reflectance linear, height01), cropped to a power-of-two square."""
    img = cv2.imread(path, cv2.IMREAD_GRAYSCALE)
    if img is None:
        raise SystemExit(f"raycast_track: cannot read texture {path}")
    m = min(img.shape)
    T = 1 << int(math.floor(math.log2(m)))
    img = img[:T, :T] if img.shape[0] >= T and img.shape[1] >= T else cv2.resize(img, (T, T))
    v = img.astype(np.float64) / 255.0
    lin = np.where(v <= 0.04045, v / 12.92, ((v + 0.055) / 1.055) ** 2.4)   # sRGB -> linear
    refl = lin * (0.30 / max(lin.mean(), 1e-6))
    b = cv2.GaussianBlur(v.astype(np.float32), (0, 0), 2.0, borderType=cv2.BORDER_REFLECT)
    lo, hi = np.percentile(b, [0.5, 99.5])
    h01 = np.clip((b - lo) / max(hi - lo, 1e-6), 0, 1)
    return refl.astype(np.float32), h01.astype(np.float32)


class RipTexture:
    """A T x T periodic tile of (reflectance, dh/dx, dh/dy), laid on the (s, n) plane of the track
    at g metres per texel, flipped/transposed per tile (one of 8 from the seed), anisotropically
    prefiltered (rip map: level (a, b) averages 2^a texels along the tile's x, 2^b along y) and
    sampled bilinearly. Level-0 height for ray marching."""

    def __init__(self, refl, height_m, g, rng, max_a=9, max_b=6, name="tex"):
        T = refl.shape[0]
        assert refl.shape == (T, T) and T & (T - 1) == 0
        self.T, self.g, self.name = T, g, name
        self.inv_g = 1.0 / g
        gx, gy = periodic_grad(height_m.astype(np.float64), g)
        self.height = np.ascontiguousarray(height_m.astype(np.float32))
        base = np.ascontiguousarray(np.stack([refl, gx, gy], axis=2).astype(np.float32))
        lg = int(math.log2(T))
        self.A = min(max_a, lg - 2)
        self.B = self.A          # square: transposed tiles swap the axes
        self.levels = {}
        rowimg = base
        for b in range(self.B + 1):
            if b > 0:
                rowimg = 0.5 * (rowimg[0::2] + rowimg[1::2])
            cur = rowimg
            for a in range(self.A + 1):
                if a > 0:
                    cur = 0.5 * (cur[:, 0::2] + cur[:, 1::2])
                self.levels[(a, b)] = np.ascontiguousarray(cur, dtype=np.float32)
        self.codes = rng.integers(0, 8, size=(64, 64)).astype(np.int8)
        self.ou = rng.uniform(0, T)
        self.ov = rng.uniform(0, T)
        self.mean_refl = float(refl.mean())

    def _tile(self, s, n):
        T = self.T
        u = s * self.inv_g + self.ou
        v = n * self.inv_g + self.ov
        ti = np.floor(u * (1.0 / T))
        tj = np.floor(v * (1.0 / T))
        lu = u - ti * T
        lv = v - tj * T
        code = self.codes[ti.astype(np.int64) & 63, tj.astype(np.int64) & 63]
        swap = (code & 4) != 0
        fx = (code & 1) != 0
        fy = (code & 2) != 0
        x = np.where(swap, lv, lu)
        y = np.where(swap, lu, lv)
        x = np.where(fx, T - x, x)
        y = np.where(fy, T - y, y)
        return x, y, swap, fx, fy

    @staticmethod
    def _remap(img, mx, my):
        m = mx.size
        if m == 0:
            return np.zeros((0,) + img.shape[2:], np.float32)
        W = 4096 if m > 4096 else m
        rows = (m + W - 1) // W
        pad = rows * W - m
        if pad:
            mx = np.concatenate([mx, np.zeros(pad, np.float32)])
            my = np.concatenate([my, np.zeros(pad, np.float32)])
        out = cv2.remap(img, mx.reshape(rows, W), my.reshape(rows, W), cv2.INTER_LINEAR,
                        borderMode=cv2.BORDER_WRAP)
        if img.ndim == 3:
            return out.reshape(rows * W, img.shape[2])[:m]
        return out.reshape(rows * W)[:m]

    def height_at(self, s, n):
        """Level-0 height (m, relative to the mean surface) at track coordinates."""
        x, y, _, _, _ = self._tile(s, n)
        return self._remap(self.height, (x - 0.5).astype(np.float32), (y - 0.5).astype(np.float32))

    def sample(self, s, n, la, lb):
        """Prefiltered (refl, dh/ds, dh/dn) at track coordinates; la, lb: log2 of the footprint in
        texels along s and n (la fractional, blended; lb rounded)."""
        m = s.size
        out = np.zeros((m, 3), np.float32)
        if m == 0:
            return out
        x, y, swap, fx, fy = self._tile(s, n)
        la = np.clip(la, 0.0, self.A)
        a0 = np.minimum(np.floor(la), self.A - 1).astype(np.int64)
        w = (la - a0).astype(np.float32)
        b0 = np.clip(np.rint(lb), 0, self.B).astype(np.int64)
        key = swap.astype(np.int64) * 4096 + a0 * 64 + b0
        order = np.argsort(key, kind="stable")
        ks = key[order]
        cuts = np.flatnonzero(np.diff(ks)) + 1
        starts = np.concatenate([[0], cuts])
        ends = np.concatenate([cuts, [m]])
        for st, en in zip(starts, ends):
            sel = order[st:en]
            k = int(ks[st])
            sw, a, b = k // 4096, (k // 64) % 64, k % 64
            xs, ys = x[sel], y[sel]
            if not sw:
                L0, L1 = self.levels[(a, b)], self.levels[(a + 1, b)]
                v0 = self._remap(L0, (xs / (1 << a) - 0.5).astype(np.float32),
                                 (ys / (1 << b) - 0.5).astype(np.float32))
                v1 = self._remap(L1, (xs / (1 << (a + 1)) - 0.5).astype(np.float32),
                                 (ys / (1 << b) - 0.5).astype(np.float32))
            else:
                L0, L1 = self.levels[(b, a)], self.levels[(b, a + 1)]
                v0 = self._remap(L0, (xs / (1 << b) - 0.5).astype(np.float32),
                                 (ys / (1 << a) - 0.5).astype(np.float32))
                v1 = self._remap(L1, (xs / (1 << b) - 0.5).astype(np.float32),
                                 (ys / (1 << (a + 1)) - 0.5).astype(np.float32))
            ww = w[sel][:, None]
            out[sel] = v0 * (1 - ww) + v1 * ww
        # tile gradient -> track (s, n) gradient
        sx = np.where(fx, -1.0, 1.0)
        sy = np.where(fy, -1.0, 1.0)
        gxt = out[:, 1] * sx
        gyt = out[:, 2] * sy
        gs = np.where(swap, gyt, gxt)
        gn = np.where(swap, gxt, gyt)
        out[:, 1] = gs
        out[:, 2] = gn
        return out


# ----------------------------------------------------------------------------------------------
class Track:
    """Centre line (straight or constant curvature, positive left), gauge along s, sleepers."""

    def __init__(self, args, rng, s_range):
        self.kappa = 0.0 if not args.curve_radius else 1.0 / args.curve_radius
        self.R = None if self.kappa == 0 else args.curve_radius
        # gauge: nominal + offset + smooth wander (Gaussian-filtered white noise, correlation
        # length Lc = e^-1 distance of its autocorrelation; kernel sigma Lc/2)
        self.sleeper_phase = rng.uniform(0, SLEEPER_SPACING)
        # 1-D value noise table for the rails' reflectance along s
        self.rail_noise = rng.standard_normal((4, 4096)).astype(np.float64)
        s0, s1 = s_range
        lo, hi = s0 - 100.0, s1 + 400.0
        self.g0 = NOMINAL_GAUGE + args.gauge_offset_mm * 1e-3
        rms = args.gauge_wander_mm * 1e-3
        Lc = max(args.gauge_corr_m, 0.05)
        step = Lc / 20.0
        ns = int(math.ceil((hi - lo) / step)) + 1
        self.gs = lo + step * np.arange(ns)
        if rms > 0:
            ksig = Lc / 2.0 / step
            pad = int(4 * ksig) + 1
            w = rng.standard_normal(ns + 2 * pad)
            kern = np.exp(-0.5 * (np.arange(-pad, pad + 1) / ksig) ** 2)
            kern /= math.sqrt((kern ** 2).sum())
            wan = np.convolve(w, kern, mode="valid")[:ns]
            self.gv = self.g0 + rms * wan
        else:
            self.gv = np.full(ns, self.g0)
        self.gstep = step
        self.gauge_const = not rms > 0

    def gauge(self, s):
        """gauge at chainage s (linear interpolation on the uniform grid, clamped)."""
        if self.gauge_const:
            return np.full(np.shape(s), self.g0)
        u = np.clip((np.asarray(s, float) - self.gs[0]) / self.gstep, 0, self.gs.size - 1.000001)
        i = u.astype(np.int64)
        f = u - i
        return self.gv[i] * (1 - f) + self.gv[i + 1] * f

    def pose(self, s):
        """centre line point (x, y) and heading at chainage s (world frame = track start frame)."""
        k = self.kappa
        if k == 0:
            return np.array([s, 0.0]), 0.0
        return np.array([math.sin(k * s) / k, (1 - math.cos(k * s)) / k]), k * s

    def sn(self, X, Y):
        """world (x, y) -> track (s, n)."""
        if self.kappa == 0:
            return X, Y
        R = self.R
        ox, oy = X, Y - R
        phi = np.arctan2(ox / R, -oy / R)
        rho = np.sqrt(ox * ox + oy * oy)
        return phi * R, R - math.copysign(1.0, R) * rho

    def sn_dn(self, X, Y, dx, dy):
        """(s, n, dn/dt) at world points for ray direction (dx, dy)."""
        if self.kappa == 0:
            return X, Y, dy
        R = self.R
        ox, oy = X, Y - R
        rho = np.sqrt(ox * ox + oy * oy)
        phi = np.arctan2(ox / R, -oy / R)
        dn = -math.copysign(1.0, R) * (ox * dx + oy * dy) / rho
        return phi * R, R - math.copysign(1.0, R) * rho, dn

    def t_at_s(self, Cx, Cy, dx, dy, s_face):
        """ray parameter where the ray crosses the track-normal (radial) plane at chainage s."""
        if self.kappa == 0:
            with np.errstate(divide="ignore", invalid="ignore"):
                return (s_face - Cx) / dx
        phi = s_face * self.kappa
        tx, ty = np.cos(phi), np.sin(phi)      # tangent
        ox, oy = Cx, Cy - self.R
        with np.errstate(divide="ignore", invalid="ignore"):
            return -(ox * tx + oy * ty) / (dx * tx + dy * ty)

    def noise1d(self, s, k, scale):
        u = s / scale
        i = np.floor(u)
        f = u - i
        i = i.astype(np.int64) & 4095
        tab = self.rail_noise[k]
        return tab[i] * (1 - f) + tab[(i + 1) & 4095] * f


# ----------------------------------------------------------------------------------------------
class Scene:
    def __init__(self, args, track, rng):
        self.a = args
        self.track = track
        self.kind = args.track
        g = args.texture_m_per_px
        t0 = time.time()
        if self.kind == "ballasted":
            self.D = args.crib_depth
            if args.texture:
                refl, h01 = load_photo(args.texture)
            else:
                refl, h01 = make_stones(2048, g, rng, args.stone_m)
            h = args.relief * (h01 - h01.mean())
            self.hmin, self.hmax = float(h.min()), float(h.max())
            self.bed = RipTexture(refl, h, g, rng, name="ballast")
            self.z_ref = -self.D
        elif self.kind == "slab":
            self.D = args.slab_depth
            if args.texture:
                refl, h01 = load_photo(args.texture)
                h = 0.001 * (h01 - h01.mean())
            else:
                refl, h = make_concrete(1024, rng, mean=0.45)
            self.bed = RipTexture(refl, h, g, rng, name="slab")
            self.z_ref = -self.D
        else:
            self.D = 0.0
            if args.texture:
                refl, h01 = load_photo(args.texture)
                h = 0.002 * (h01 - h01.mean())
            else:
                refl, h = make_paving(2048, g, rng)
            self.bed = RipTexture(refl, h, g, rng, name="flush")
            self.z_ref = 0.0
        if self.kind == "ballasted":
            cref, ch = make_concrete(1024, rng, mean=0.55)
            self.concrete = RipTexture(cref, ch, 0.001, rng, name="concrete")
        else:
            self.concrete = None
        # rail stack
        if self.kind == "ballasted":
            self.rail_h = RAIL_HEIGHT
            self.plinth_h = 0.0
            self.support_spacing = SLEEPER_SPACING
            self.support_phase = track.sleeper_phase
        elif self.kind == "slab":
            self.rail_h = min(RAIL_HEIGHT, self.D - PAD_T)
            self.plinth_h = max(0.0, self.D - PAD_T - self.rail_h)
            self.support_spacing = SLAB_SUPPORT_SPACING
            self.support_phase = track.sleeper_phase
        self.sleeper_top = -(RAIL_HEIGHT + PAD_T)
        self.has_sleepers = self.kind == "ballasted" and args.sleepers
        ae, aa = math.radians(args.light_el_deg), math.radians(args.light_az_deg)
        self.light = np.array([math.cos(ae) * math.cos(aa), math.cos(ae) * math.sin(aa), math.sin(ae)])
        self.amb = args.ambient
        log(args, f"scene: {self.kind}, textures built in {time.time() - t0:.1f} s")

    # -- shading
    def shade(self, ns, nn, nz):
        l = self.light
        dot = ns * l[0] + nn * l[1] + nz * l[2]
        return self.amb + (1 - self.amb) * np.maximum(dot, 0.0) / l[2]

    def rail_refl(self, s, kind):
        """kind 0 running band, 1 head top off the band / rounded corner, 2 rust (sides, web, foot)"""
        a = self.a
        tr = self.track
        if kind == 0:
            return a.running_band_refl * (1 + 0.05 * tr.noise1d(s, 0, 0.37))
        if kind == 1:
            return a.head_refl * (1 + 0.08 * tr.noise1d(s, 1, 0.23))
        return a.rust_refl * (1 + 0.15 * tr.noise1d(s, 2, 0.11) + 0.08 * tr.noise1d(s, 3, 0.013))

    # -- geometry helpers
    @staticmethod
    def _box2(n0, dn, z0, dz, nlo, nhi, zlo, zhi):
        """entry t of the 2-D ray (n0 + dn t, z0 + dz t), dz < 0, into [nlo,nhi] x [zlo,zhi];
        returns (t_in or inf, entered through an n-face)."""
        inv = 1.0 / dn
        t1 = (nlo - n0) * inv
        t2 = (nhi - n0) * inv
        tn0 = np.minimum(t1, t2)
        tn1 = np.maximum(t1, t2)
        tz0 = (zhi - z0) / dz
        tz1 = (zlo - z0) / dz
        tin = np.maximum(tn0, tz0)
        tout = np.minimum(tn1, tz1)
        ok = (tin <= tout) & (tin > 0)
        return np.where(ok, tin, np.inf), tn0 > tz0

    @staticmethod
    def _disk2(n0, dn, z0, dz, nc, zc, r):
        a = dn * dn + dz * dz
        pn = n0 - nc
        pz = z0 - zc
        b = dn * pn + dz * pz
        c = pn * pn + pz * pz - r * r
        disc = b * b - a * c
        ok = disc >= 0
        t = (-b - np.sqrt(np.maximum(disc, 0))) / a
        return np.where(ok & (t > 0), t, np.inf)

    def rails(self, C, d, hit):
        """Analytic rails (and pads / plinths) for all rays; updates hit in place."""
        tr = self.track
        Cx, Cy, Cz = C
        dx, dy, dz = d[:, 0], d[:, 1], d[:, 2]
        zb = -(self.rail_h + PAD_T + self.plinth_h)
        # linearise n(t) about the ray's point at z = -0.03 (exact on straight track)
        tl = (-0.03 - Cz) / dz
        sl, nl, dnl = tr.sn_dn(Cx + tl * dx, Cy + tl * dy, dx, dy)
        dnl = np.where(np.abs(dnl) < 1e-12, 1e-12, dnl)
        n0 = nl - dnl * tl
        ta = (0.0 - Cz) / dz
        tb = (zb - Cz) / dz
        na = n0 + dnl * ta
        nb = n0 + dnl * tb
        nmin = np.minimum(na, nb)
        nmax = np.maximum(na, nb)
        g = tr.gauge(sl)
        half = max(FOOT_W, PAD_W) / 2 + 0.002
        for side in (1.0, -1.0):
            nc = side * (g / 2 + HEAD_W / 2)      # rail centre line (per ray: gauge wander)
            cand = np.flatnonzero((nmax > nc - half) & (nmin < nc + half) & (ta < hit.t))
            if cand.size == 0:
                continue
            n0c, dnc, dzc, ncc = n0[cand], dnl[cand], dz[cand], nc[cand]
            best = np.full(cand.size, np.inf)
            kind = np.zeros(cand.size, np.int8)    # 0 band/1 head/2 rust/3 pad/4 plinth
            nrn = np.zeros(cand.size)
            nrz = np.ones(cand.size)

            def take(t, k, nn, nz):
                m = t < best
                best[m] = t[m]
                kind[m] = k[m] if isinstance(k, np.ndarray) else k
                nrn[m] = nn[m] if isinstance(nn, np.ndarray) else nn
                nrz[m] = nz[m] if isinstance(nz, np.ndarray) else nz

            hl, hr = ncc - HEAD_W / 2, ncc + HEAD_W / 2
            r = HEAD_R
            # head core (below the rounding) and head top strip
            t, nface = self._box2(n0c, dnc, Cz, dzc, hl, hr, -HEAD_D, -r)
            take(t, np.where(nface, 2, 1).astype(np.int8), np.where(nface, -np.sign(dnc), 0.0),
                 np.where(nface, 0.0, 1.0))
            t, nface = self._box2(n0c, dnc, Cz, dzc, hl + r, hr - r, -r, 0.0)
            tt = np.where(nface, np.inf, t)        # its n-faces lie inside the corner disks
            zt = Cz + dzc * tt
            nt = n0c + dnc * tt
            band = np.abs(nt - ncc) <= self.a.running_band_m / 2
            take(tt, np.where(band, 0, 1).astype(np.int8), 0.0, 1.0)
            for cn in (hl + r, hr - r):
                t = self._disk2(n0c, dnc, Cz, dzc, cn, -r, r)
                ph = n0c + dnc * np.where(np.isfinite(t), t, 0)
                phz = Cz + dzc * np.where(np.isfinite(t), t, 0)
                take(t, 1, (ph - cn) / r, (phz + r) / r)
            # web, foot
            rh = self.rail_h
            t, nface = self._box2(n0c, dnc, Cz, dzc, ncc - WEB_T / 2, ncc + WEB_T / 2, -rh + FOOT_T, -HEAD_D)
            take(t, 2, np.where(nface, -np.sign(dnc), 0.0), np.where(nface, 0.0, 1.0))
            t, nface = self._box2(n0c, dnc, Cz, dzc, ncc - FOOT_W / 2, ncc + FOOT_W / 2, -rh, -rh + FOOT_T)
            take(t, 2, np.where(nface, -np.sign(dnc), 0.0), np.where(nface, 0.0, 1.0))
            # pad (and plinth) only at the supports
            for zlo, zhi, k, wdt in ((-rh - PAD_T, -rh, 3, PAD_W),
                                     (zb, -rh - PAD_T, 4, 0.30)):
                if zhi - zlo <= 1e-6 or (self.kind == "ballasted" and not self.has_sleepers):
                    continue
                t, nface = self._box2(n0c, dnc, Cz, dzc, ncc - wdt / 2, ncc + wdt / 2, zlo, zhi)
                tf = np.where(np.isfinite(t), t, 0)
                ci = cand
                sh, _ = tr.sn(Cx + tf * dx[ci], Cy + tf * dy[ci])
                ds = np.abs((sh - self.support_phase + self.support_spacing / 2) % self.support_spacing
                            - self.support_spacing / 2)
                t = np.where(ds <= PAD_L / 2 if k == 3 else ds <= 0.15, t, np.inf)
                take(t, k, np.where(nface, -np.sign(dnc), 0.0), np.where(nface, 0.0, 1.0))
            upd = best < hit.t[cand]
            if not upd.any():
                continue
            ci = cand[upd]
            tb_ = best[upd]
            k = kind[upd]
            hx = Cx + tb_ * dx[ci]
            hy = Cy + tb_ * dy[ci]
            hs, _ = tr.sn(hx, hy)
            refl = np.where(k == 0, self.rail_refl(hs, 0),
                            np.where(k == 1, self.rail_refl(hs, 1),
                                     np.where(k == 3, self.a.pad_refl,
                                              np.where(k == 4, 0.45, self.rail_refl(hs, 2)))))
            rad = refl * self.shade(0.0, nrn[upd], nrz[upd])
            hit.t[ci] = tb_
            hit.mat[ci] = M_DIRECT
            hit.rad[ci] = rad

    def sleepers(self, C, d, hit):
        tr = self.track
        Cx, Cy, Cz = C
        dx, dy, dz = d[:, 0], d[:, 1], d[:, 2]
        zt = self.sleeper_top
        sp, w, ph = SLEEPER_SPACING, SLEEPER_W, tr.sleeper_phase
        t_top = (zt - Cz) / dz
        s_top, n_top = tr.sn(Cx + t_top * dx, Cy + t_top * dy)
        k = np.floor((s_top - ph) / sp + 0.5)
        ds = s_top - (ph + k * sp)
        on_top = (np.abs(ds) <= w / 2) & (np.abs(n_top) <= SLEEPER_L / 2) & (t_top < hit.t)
        m = np.flatnonzero(on_top)
        hit.t[m] = t_top[m]
        hit.mat[m] = M_SLEEPER
        hit.ts[m] = ds[m] + (k[m] % 997) * 1.37
        hit.tn[m] = n_top[m]
        hit.kid[m] = k[m]
        # near (camera-facing) face of the next sleeper ahead, for rays going forward
        kn = np.where(ds > -w / 2, k + 1, k)
        s_face = ph + kn * sp - w / 2
        tf = tr.t_at_s(Cx, Cy, dx, dy, s_face)
        zf = Cz + tf * dz
        _, n_f = tr.sn(Cx + tf * dx, Cy + tf * dy)
        side = (~on_top) & (tf > t_top) & (zf >= zt - SLEEPER_H) & (zf <= zt) & \
               (np.abs(n_f) <= SLEEPER_L / 2) & (tf < hit.t)
        m = np.flatnonzero(side)
        hit.t[m] = tf[m]
        hit.mat[m] = M_SLEEPER_SIDE
        hit.ts[m] = n_f[m] + (kn[m] % 997) * 1.37 + 50.0
        hit.tn[m] = zf[m] * 1.0
        hit.kid[m] = kn[m]

    def in_sleeper(self, s, n):
        if not self.has_sleepers:
            return np.zeros(np.shape(s), bool)
        sp, w, ph = SLEEPER_SPACING, SLEEPER_W, self.track.sleeper_phase
        return (np.abs((s - ph + sp / 2) % sp - sp / 2) < w / 2) & (np.abs(n) < SLEEPER_L / 2)

    def march(self, C, d, hit, sel):
        """Ray-march the ballast height field for rays sel (indices); updates hit."""
        a = self.a
        tr = self.track
        Cx, Cy, Cz = C
        z_hi = -self.D + self.hmax
        z_lo = -self.D + self.hmin
        dx, dy, dz = d[sel, 0], d[sel, 1], d[sel, 2]
        hlen = np.sqrt(dx * dx + dy * dy)
        t0 = (z_hi - Cz) / dz
        t1 = np.minimum((z_lo - Cz) / dz, hit.t[sel])
        dt = a.march_step_m / hlen
        ids = np.arange(sel.size)
        tprev = t0.copy()
        fprev = np.full(sel.size, 1e-9)
        res_t = np.full(sel.size, np.inf)
        lo_t = np.zeros(sel.size)
        hi_t = np.zeros(sel.size)
        lo_f = np.zeros(sel.size)
        hi_f = np.zeros(sel.size)
        act = ids[t0 < t1]
        tcur = t0.copy()
        zlo_m = z_lo - 1.0
        while act.size:
            tcur_a = np.minimum(tcur[act] + dt[act], t1[act])
            X = Cx + tcur_a * dx[act]
            Y = Cy + tcur_a * dy[act]
            Z = Cz + tcur_a * dz[act]
            s, n = tr.sn(X, Y)
            h = self.bed.height_at(s, n) - self.D
            h = np.where(self.in_sleeper(s, n), zlo_m, h)
            f = Z - h
            below = f <= 0
            if below.any():
                b = act[below]
                lo_t[b] = tprev[b]
                lo_f[b] = fprev[b]
                hi_t[b] = tcur_a[below]
                hi_f[b] = f[below]
                res_t[b] = 1.0
            tprev[act] = tcur_a
            fprev[act] = f
            tcur[act] = tcur_a
            keep = (~below) & (tcur_a < t1[act])
            act = act[keep]
        hitm = np.flatnonzero(np.isfinite(res_t))
        if hitm.size == 0:
            return
        # regula falsi (Illinois) refinement of the bracket
        tl, tu, fl, fu = lo_t[hitm], hi_t[hitm], lo_f[hitm], hi_f[hitm]
        dxh, dyh, dzh = dx[hitm], dy[hitm], dz[hitm]
        for _ in range(3):
            den = fl - fu
            tm = np.where(den > 1e-15, tl + (tu - tl) * fl / np.maximum(den, 1e-15), 0.5 * (tl + tu))
            X = Cx + tm * dxh
            Y = Cy + tm * dyh
            Z = Cz + tm * dzh
            s, n = tr.sn(X, Y)
            h = self.bed.height_at(s, n) - self.D
            h = np.where(self.in_sleeper(s, n), zlo_m, h)
            fm = Z - h
            up = fm > 0
            tl = np.where(up, tm, tl)
            fl = np.where(up, fm, fl * 0.5)
            tu = np.where(up, tu, tm)
            fu = np.where(up, fu * 0.5, fm)
        den = fl - fu
        th = np.where(den > 1e-15, tl + (tu - tl) * fl / np.maximum(den, 1e-15), 0.5 * (tl + tu))
        gi = sel[hitm]
        better = th < hit.t[gi]
        gi = gi[better]
        th = th[better]
        s, n = tr.sn(Cx + th * d[gi, 0], Cy + th * d[gi, 1])
        hit.t[gi] = th
        hit.mat[gi] = M_BED
        hit.ts[gi] = s
        hit.tn[gi] = n

    def cast(self, C, d, d_u, d_v, ss):
        """Radiance of rays from camera centre C (world) along directions d (m x 3, world);
        d_u, d_v: the change of d for one pixel in u, v (footprint, texture filtering)."""
        a = self.a
        tr = self.track
        m = d.shape[0]
        out = np.full(m, a.sky, np.float64)
        gidx = np.flatnonzero(d[:, 2] < -1e-6)
        if gidx.size == 0:
            return out
        dg = d[gidx]
        Cx, Cy, Cz = C
        dz = dg[:, 2]
        # footprint on the reference plane
        t_ref = (self.z_ref - Cz) / dz
        s_r, n_r = tr.sn(Cx + t_ref * dg[:, 0], Cy + t_ref * dg[:, 1])

        def plane_sn(dd):
            tt = (self.z_ref - Cz) / np.minimum(dd[:, 2], -1e-9)
            return tr.sn(Cx + tt * dd[:, 0], Cy + tt * dd[:, 1])

        su, nu = plane_sn(dg + d_u)
        sv, nv = plane_sn(dg + d_v)
        gtex = self.bed.g
        Fs = (np.abs(su - s_r) + np.abs(sv - s_r)) / ss
        Fn = (np.abs(nu - n_r) + np.abs(nv - n_r)) / ss
        la = np.log2(np.clip(Fs / gtex, 1.0, 1e6))
        lb = np.log2(np.clip(Fn / gtex, 1.0, 1e6))

        class Hit:
            pass
        hit = Hit()
        n = gidx.size
        hit.t = np.full(n, np.inf)
        hit.mat = np.zeros(n, np.int8)
        hit.rad = np.zeros(n)
        hit.ts = np.zeros(n)
        hit.tn = np.zeros(n)
        hit.kid = np.zeros(n)
        if self.kind != "flush":
            self.rails(C, dg, hit)
        if self.has_sleepers:
            self.sleepers(C, dg, hit)
        if self.kind == "ballasted":
            hlen = np.sqrt(dg[:, 0] ** 2 + dg[:, 1] ** 2)
            t_hi = (-self.D + self.hmax - Cz) / dz
            near = (t_hi * hlen < a.march_max_m) & (t_hi < hit.t)
            if self.hmax - self.hmin < 1e-6:
                near[:] = False                   # flat: its plane is exact
            self.march(C, dg, hit, np.flatnonzero(near))
            far = np.flatnonzero((~near) & (t_ref < hit.t) & ~self.in_sleeper(s_r, n_r))
            hit.t[far] = t_ref[far]
            hit.mat[far] = M_BED
            hit.ts[far] = s_r[far]
            hit.tn[far] = n_r[far]
        else:
            mm = np.flatnonzero(t_ref < hit.t)
            hit.t[mm] = t_ref[mm]
            hit.mat[mm] = M_BED
            hit.ts[mm] = s_r[mm]
            hit.tn[mm] = n_r[mm]
        rad = hit.rad
        bi = np.flatnonzero(hit.mat == M_BED)
        if bi.size:
            v = self.bed.sample(hit.ts[bi], hit.tn[bi], la[bi], lb[bi])
            gs, gn = v[:, 1].astype(np.float64), v[:, 2].astype(np.float64)
            inv = 1.0 / np.sqrt(1 + gs * gs + gn * gn)
            r = v[:, 0] * self.shade(-gs * inv, -gn * inv, inv)
            if self.kind == "flush":
                s, nn = hit.ts[bi], hit.tn[bi]
                g = tr.gauge(s)
                for side in (1.0, -1.0):
                    nc = side * (g / 2 + HEAD_W / 2)
                    on = np.abs(nn - nc) <= HEAD_W / 2
                    band = np.abs(nn - nc) <= a.running_band_m / 2
                    rr = np.where(band, self.rail_refl(s, 0), self.rail_refl(s, 1)) * self.shade(0, 0, 1)
                    r = np.where(on, rr, r)
            rad[bi] = r
        for mat in (M_SLEEPER, M_SLEEPER_SIDE):
            si = np.flatnonzero(hit.mat == mat)
            if si.size == 0:
                continue
            gc = self.concrete.g
            la_c = np.maximum(la[si] + math.log2(gtex / gc), 0)
            lb_c = np.maximum(lb[si] + math.log2(gtex / gc), 0)
            if mat == M_SLEEPER_SIDE:
                la_c = lb_c
            v = self.concrete.sample(hit.ts[si], hit.tn[si], la_c, lb_c)
            var = 1 + 0.06 * self.track.rail_noise[0][(hit.kid[si].astype(np.int64) * 7) & 4095]
            if mat == M_SLEEPER:
                rad[si] = v[:, 0] * var * self.shade(0.0, 0.0, 1.0)
            else:
                rad[si] = v[:, 0] * var * 0.9 * self.shade(-1.0, 0.0, 0.0)
        # haze toward the horizon
        rng_m = hit.t * np.sqrt((dg * dg).sum(1))
        fog = np.exp(-np.minimum(rng_m, 1e7) / a.haze_m)
        rad = rad * fog + a.sky * 0.8 * (1 - fog)
        out[gidx] = rad
        return out


# ----------------------------------------------------------------------------------------------
def motion(args, n_frames, fps):
    """(t_s, s, v, a) at the frames' mid-exposure times relative to the first frame."""
    kmh = 1 / 3.6
    T = (n_frames - 1) / fps if n_frames > 1 else 1.0 / fps
    p = args.profile
    if p == "cruise":
        v0 = v1 = args.speed_kmh * kmh
    elif p == "accel":
        v0 = (args.v0_kmh if args.v0_kmh is not None else 60.0) * kmh
        v1 = (args.v1_kmh if args.v1_kmh is not None else 95.0) * kmh
    elif p == "brake":
        v0 = (args.v0_kmh if args.v0_kmh is not None else 95.0) * kmh
        v1 = (args.v1_kmh if args.v1_kmh is not None else 60.0) * kmh
    else:
        v0, v1 = 0.0, args.crawl_kmh * kmh

    def at(t):
        t = np.asarray(t, float)
        if p == "crawl":
            acc = args.crawl_accel
            tr = max(0.0, args.rest_s)
            tt = np.maximum(t - tr, 0.0)
            ta = v1 / acc
            v = np.where(tt < ta, acc * tt, v1)
            s = np.where(tt < ta, 0.5 * acc * tt * tt, 0.5 * acc * ta * ta + v1 * (tt - ta))
            aa = np.where((t > tr) & (tt < ta), acc, 0.0)
            return s, v, aa
        acc = (v1 - v0) / T
        return v0 * t + 0.5 * acc * t * t, v0 + acc * t, np.full_like(t, acc)
    return at


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    ap.add_argument("out", help="sequence directory to write")
    ap.add_argument("--force", action="store_true", help="overwrite an existing sequence")
    ap.add_argument("-q", "--quiet", action="store_true")
    ap.add_argument("--seed", type=int, default=1, help="seeds the scene, the body motion and the sensor noise")
    g = ap.add_argument_group("camera")
    g.add_argument("--half", action="store_true", help="640x512 camera of tests/integration/small-camera.yaml")
    g.add_argument("--camera-yaml", help="take cameras.track (width, height, K, distortion, mount) from this yaml")
    g.add_argument("--fps", type=float, default=60.0, help="frame rate, Hz")
    g.add_argument("--frames", type=int, default=90, help="number of frames (no drops)")
    g.add_argument("--t0-ns", type=int, default=1_000_000_000, help="capture time of frame 0")
    g = ap.add_argument_group("motion")
    g.add_argument("--profile", choices=["cruise", "accel", "brake", "crawl"], default="cruise", help="motion profile")
    g.add_argument("--speed-kmh", type=float, default=95.0, help="cruise speed")
    g.add_argument("--v0-kmh", type=float, default=None, help="accel/brake start speed (accel 60, brake 95)")
    g.add_argument("--v1-kmh", type=float, default=None, help="accel/brake end speed (accel 95, brake 60)")
    g.add_argument("--crawl-kmh", type=float, default=5.0, help="crawl: final constant speed")
    g.add_argument("--crawl-accel", type=float, default=0.3, help="crawl: acceleration from rest, m/s^2")
    g.add_argument("--rest-s", type=float, default=0.0, help="crawl: time at rest before starting, s")
    g.add_argument("--s0-m", type=float, default=0.0, help="chainage of the first frame")
    g.add_argument("--curve-radius", type=float, default=0.0, help="constant curvature radius, m, positive left; 0 straight")
    g.add_argument("--bounce-m", type=float, default=0.003, help="heave amplitude (peak of the two-sine sum)")
    g.add_argument("--bounce-hz", type=float, nargs=2, default=[1.1, 1.9], help="frequencies of the two heave sines, Hz")
    g.add_argument("--pitch-rad", type=float, default=0.0035, help="body pitch amplitude (peak of the sum)")
    g.add_argument("--pitch-hz", type=float, nargs=2, default=[1.3, 2.1], help="frequencies of the two pitch sines, Hz")
    g = ap.add_argument_group("track bed")
    g.add_argument("--track", choices=["flush", "ballasted", "slab"], default="ballasted", help="track bed construction")
    g.add_argument("--crib-depth", type=float, default=0.200, help="mean ballast surface below the rail plane, m")
    g.add_argument("--sleepers", action=argparse.BooleanOptionalAction, default=True,
                   help="ballasted: concrete sleepers (--no-sleepers: ballast only, the rails float; for tests)")
    g.add_argument("--relief", type=float, default=0.03, help="ballast stone relief (max - min), m")
    g.add_argument("--stone-m", type=float, default=0.045, help="procedural stone size (Voronoi cell), m")
    g.add_argument("--slab-depth", type=float, default=0.17, help="slab surface below the rail plane, m")
    g.add_argument("--texture", help="photo for the bed (ballast, slab or flush), converted to grey; default procedural")
    g.add_argument("--texture-m-per-px", type=float, default=0.0015, help="bed texture scale, m per texture pixel")
    g.add_argument("--gauge-offset-mm", type=float, default=0.0, help="gauge - nominal 1435 mm, mm")
    g.add_argument("--gauge-wander-mm", type=float, default=0.0, help="rms of the gauge's wander")
    g.add_argument("--gauge-corr-m", type=float, default=10.0, help="correlation length of the wander")
    g.add_argument("--running-band-refl", type=float, default=0.65, help="reflectance of the polished running band")
    g.add_argument("--running-band-m", type=float, default=0.035, help="width of the polished band")
    g.add_argument("--head-refl", type=float, default=0.40, help="head top outside the band, corners")
    g.add_argument("--rust-refl", type=float, default=0.20, help="head sides, web, foot")
    g.add_argument("--pad-refl", type=float, default=0.06, help="rail pad reflectance")
    g = ap.add_argument_group("light")
    g.add_argument("--light-el-deg", type=float, default=45.0, help="light elevation, degrees")
    g.add_argument("--light-az-deg", type=float, default=150.0, help="0 = ahead, 90 = left")
    g.add_argument("--ambient", type=float, default=0.35, help="ambient (sky) fraction of the lighting")
    g.add_argument("--sky", type=float, default=0.9, help="sky radiance (reflectance units)")
    g.add_argument("--haze-m", type=float, default=2000.0, help="visibility of the haze toward the horizon, m")
    g = ap.add_argument_group("rendering")
    g.add_argument("--ss", type=int, default=2, help="N x N subsamples per pixel")
    g.add_argument("--motion-blur", action=argparse.BooleanOptionalAction, default=True)
    g.add_argument("--exposure-us", type=float, default=200.0, help="exposure time; the motion blur spans it, us")
    g.add_argument("--march-step-m", type=float, default=0.005, help="ray-march step along the ray's horizontal path")
    g.add_argument("--march-max-m", type=float, default=30.0, help="height-field marched up to this horizontal distance; beyond, its mean plane")
    g.add_argument("--chunk-rays", type=int, default=40000, help="rays cast per numpy batch (memory bound)")
    g.add_argument("--cv-threads", type=int, default=1, help="OpenCV threads (output does not depend on it)")
    g = ap.add_argument_group("sensor")
    g.add_argument("--exposure-scale", type=float, default=0.5, help="first frame's mean -> this fraction of full scale")
    g.add_argument("--full-well", type=float, default=10000.0, help="electrons at full scale")
    g.add_argument("--read-noise", type=float, default=8.0, help="electrons rms")
    g.add_argument("--vignetting", type=float, default=0.0, help="relative fall-off at the image corner (cos^4-shaped)")
    g.add_argument("--blur-px", type=float, default=0.0, help="Gaussian optical blur sigma, pixels")
    args = ap.parse_args()
    cv2.setNumThreads(max(1, args.cv_threads))
    if args.ss < 1 or args.frames < 1:
        ap.error("--ss and --frames must be >= 1")

    cam = dict(CAM_HALF if args.half else CAM_FULL)
    cam["mount"] = dict(cam["mount"])
    if args.camera_yaml:
        y = yaml.safe_load(open(args.camera_yaml))
        ct = y["cameras"]["track"]
        for k in ("width", "height", "bit_depth", "K", "distortion"):
            if k in ct:
                cam[k] = ct[k]
        if "mount" in ct:
            cam["mount"].update(ct["mount"])
    W, H, bits = int(cam["width"]), int(cam["height"]), int(cam["bit_depth"])
    K = np.array(cam["K"], float).reshape(3, 3)
    dist = np.array(cam.get("distortion", [0] * 5), float)
    mnt = cam["mount"]

    out = args.out
    if os.path.exists(os.path.join(out, "sequence.yaml")) or os.path.exists(os.path.join(out, "track")):
        if not args.force:
            raise SystemExit(f"raycast_track: {out} already holds a sequence (use --force)")
        for f in ("sequence.yaml", "groundtruth.csv", "raycast.yaml"):
            if os.path.exists(os.path.join(out, f)):
                os.remove(os.path.join(out, f))
        if os.path.isdir(os.path.join(out, "track")):
            shutil.rmtree(os.path.join(out, "track"))
    os.makedirs(os.path.join(out, "track"), exist_ok=True)

    fps = args.fps
    nF = args.frames
    t_ns = [args.t0_ns + int(round(k * 1e9 / fps)) for k in range(nF)]
    at = motion(args, nF, fps)
    trel = np.array([(t - t_ns[0]) * 1e-9 for t in t_ns])
    s_rel, v_arr, a_arr = at(trel)
    s_arr = args.s0_m + s_rel
    if np.max(np.abs(a_arr)) > 1.5:
        log(args, f"note: the {args.profile} profile accelerates at {float(np.max(np.abs(a_arr))):.2f} m/s^2 "
                  f"(more than a train can; lengthen --frames or narrow --v0-kmh..--v1-kmh)")

    root = np.random.SeedSequence(args.seed)
    ss_track, ss_scene, ss_body, ss_noise = root.spawn(4)
    track = Track(args, np.random.default_rng(ss_track), (float(s_arr.min()), float(s_arr.max())))
    scene = Scene(args, track, np.random.default_rng(ss_scene))
    rb = np.random.default_rng(ss_body)
    ph_b = rb.uniform(0, 2 * math.pi, 2)
    ph_p = rb.uniform(0, 2 * math.pi, 2)
    noise_seeds = ss_noise.spawn(nF)

    def body(t):
        hv = 0.5 * args.bounce_m * (math.sin(2 * math.pi * args.bounce_hz[0] * t + ph_b[0])
                                    + math.sin(2 * math.pi * args.bounce_hz[1] * t + ph_b[1]))
        pt = 0.5 * args.pitch_rad * (math.sin(2 * math.pi * args.pitch_hz[0] * t + ph_p[0])
                                     + math.sin(2 * math.pi * args.pitch_hz[1] * t + ph_p[1]))
        return hv, pt

    def cam_pose(t):
        """camera centre (world) and camera->world rotation at time t (s since frame 0)."""
        s, _, _ = at(np.array([t]))
        s = args.s0_m + float(s[0])
        p, psi = track.pose(s)
        hv, pt = body(t)
        Rv = rz(psi)
        Rc = Rv @ cam_to_vehicle(mnt["pitch_rad"] + pt, mnt.get("roll_rad", 0.0), mnt.get("yaw_rad", 0.0))
        c_v = np.array([mnt.get("x_m", 0.0), mnt.get("y_m", 0.0), mnt["height_m"] + hv])
        C = np.array([p[0], p[1], 0.0]) + Rv @ c_v
        return C, Rc

    # normalised ray directions (camera frame) per subsample offset, with distortion if any
    N = args.ss
    offs = [((j + 0.5) / N - 0.5, (i + 0.5) / N - 0.5) for i in range(N) for j in range(N)]
    uu, vv = np.meshgrid(np.arange(W, dtype=np.float64), np.arange(H, dtype=np.float64))
    has_dist = bool(np.any(dist != 0))

    def normalised(ox, oy, r0, r1):
        u = uu[r0:r1].ravel() + ox
        v = vv[r0:r1].ravel() + oy
        if has_dist:
            pts = np.stack([u, v], 1).reshape(-1, 1, 2)
            und = cv2.undistortPoints(pts, K, dist).reshape(-1, 2)
            x, y = und[:, 0], und[:, 1]
        else:
            x = (u - K[0, 2] - K[0, 1] * (v - K[1, 2]) / K[1, 1]) / K[0, 0]
            y = (v - K[1, 2]) / K[1, 1]
        return np.stack([x, y, np.ones_like(x)], 1)

    rows_per_chunk = max(1, args.chunk_rays // W)
    exp_s = args.exposure_us * 1e-6
    gain_scale = None
    if args.vignetting > 0:
        rr = np.sqrt(((uu - K[0, 2]) / K[0, 0]) ** 2 + ((vv - K[1, 2]) / K[1, 1]) ** 2)
        cosr = 1 / np.sqrt(1 + rr * rr)
        c4 = cosr ** 4
        vig = 1 - args.vignetting * (1 - c4) / (1 - c4.min())
    else:
        vig = None
    maxdn = (1 << bits) - 1

    gt_rows = []
    frames_rows = []
    t_start = time.time()
    cpu_frames = []
    for k in range(nF):
        tf0 = time.time()
        cf0 = time.process_time()
        tm = trel[k]
        perm = np.random.default_rng(noise_seeds[k]).permutation(N * N)
        rad = np.zeros(H * W)
        for pidx, (ox, oy) in enumerate(offs):
            tau = tm + ((perm[pidx] + 0.5) / (N * N) - 0.5) * exp_s if args.motion_blur else tm
            C, Rc = cam_pose(tau)
            d_u = Rc @ np.array([1.0 / K[0, 0], 0, 0])
            d_v = Rc @ np.array([0, 1.0 / K[1, 1], 0])
            for r0 in range(0, H, rows_per_chunk):
                r1 = min(H, r0 + rows_per_chunk)
                dc = normalised(ox, oy, r0, r1)
                dw = dc @ Rc.T
                rad[r0 * W:r1 * W] += scene.cast(C, dw, d_u, d_v, N)
        rad = (rad / (N * N)).reshape(H, W)
        if args.blur_px > 0:
            rad = cv2.GaussianBlur(rad, (0, 0), args.blur_px, borderType=cv2.BORDER_REFLECT)
        if vig is not None:
            rad = rad * vig
        if gain_scale is None:
            gain_scale = args.exposure_scale * args.full_well / max(rad.mean(), 1e-9)
        rng_n = np.random.default_rng(noise_seeds[k])
        rng_n.permutation(N * N)
        e = rad * gain_scale
        e = rng_n.poisson(np.clip(e, 0, None)).astype(np.float64)
        e = np.minimum(e, args.full_well)
        e += rng_n.normal(0.0, args.read_noise, e.shape)
        dn = np.clip(np.rint(e * maxdn / args.full_well), 0, maxdn).astype(np.uint16)
        fname = f"{k:06d}.png"
        if not cv2.imwrite(os.path.join(out, "track", fname), dn):
            raise SystemExit(f"raycast_track: cannot write {fname}")
        frames_rows.append((k, t_ns[k], fname))
        s = float(s_arr[k])
        _, psi = track.pose(s)
        hv, pt = body(tm)
        gauge_here = float(track.gauge(np.array([s]))[0])
        roi = s + np.linspace(3.5, 9.5, 25)
        gt_rows.append(dict(t_ns=t_ns[k], s_m=s, v_mps=float(v_arr[k]), lateral_m=0.0,
                            heading_rad=psi + 0.0, yaw_rate_rps=track.kappa * float(v_arr[k]) + 0.0,
                            a_mps2=float(a_arr[k]), gauge_m=gauge_here,
                            gauge_roi_m=float(track.gauge(roi).mean()),
                            crib_depth_m=scene.D, construction=CONSTRUCTION_CODE[args.track],
                            support_top_depth_m=(-scene.sleeper_top if args.track == "ballasted" else scene.D),
                            bounce_m=hv, body_pitch_rad=pt, mean_dn=float(dn.mean()),
                            saturated_frac=float((dn >= maxdn).mean())))
        log(args, f"frame {k + 1}/{nF}: s {s:.3f} m, v {v_arr[k] * 3.6:.2f} km/h, mean {dn.mean():.0f} DN, "
                  f"{time.time() - tf0:.2f} s wall, {time.process_time() - cf0:.2f} s cpu")
        cpu_frames.append(time.process_time() - cf0)

    seq = {"format": "trainmouse-sequence/1", "track_gauge_m": NOMINAL_GAUGE,
           "cameras": {"track": {"width": W, "height": H, "bit_depth": bits,
                                 "K": [float(x) for x in K.ravel()],
                                 "distortion": [float(x) for x in dist],
                                 "mount": {"x_m": float(mnt.get("x_m", 0.0)), "y_m": float(mnt.get("y_m", 0.0)),
                                           "height_m": float(mnt["height_m"]),
                                           "pitch_rad": float(mnt["pitch_rad"]),
                                           "roll_rad": float(mnt.get("roll_rad", 0.0)),
                                           "yaw_rad": float(mnt.get("yaw_rad", 0.0))}}}}
    with open(os.path.join(out, "sequence.yaml"), "w") as f:
        f.write("# rendered by tests/tools/raycast/raycast_track.py (independent ray caster)\n")
        yaml.safe_dump(seq, f, sort_keys=False, default_flow_style=None)
    with open(os.path.join(out, "track", "frames.csv"), "w", newline="") as f:
        w = csv.writer(f, lineterminator="\n")
        w.writerow(["frame", "t_ns", "file", "exposure_us", "gain_db"])
        for r in frames_rows:
            w.writerow([r[0], r[1], r[2], repr(float(args.exposure_us)), "0"])
    cols = list(gt_rows[0].keys())
    with open(os.path.join(out, "groundtruth.csv"), "w", newline="") as f:
        w = csv.writer(f, lineterminator="\n")
        w.writerow(cols)
        for r in gt_rows:
            w.writerow([repr(r[c]) if isinstance(r[c], float) else r[c] for c in cols])
    meta = {k: v for k, v in vars(args).items()}
    meta.update(dict(generator="tests/tools/raycast/raycast_track.py", gain_e_per_radiance=gain_scale,
                     sleeper_phase_m=track.sleeper_phase, bed_height_min_m=getattr(scene, "hmin", 0.0),
                     bed_height_max_m=getattr(scene, "hmax", 0.0), bed_mean_refl=scene.bed.mean_refl))
    meta = {k: (float(v) if isinstance(v, (np.floating, float)) else
                ([float(x) for x in v] if isinstance(v, list) else v)) for k, v in meta.items()}
    with open(os.path.join(out, "raycast.yaml"), "w") as f:
        yaml.safe_dump(meta, f, sort_keys=True)
    el = time.time() - t_start
    log(args, f"wrote {nF} frames to {out} in {el:.1f} s ({el / nF:.2f} s/frame wall, "
              f"median {float(np.median(cpu_frames)):.2f} s/frame cpu)")


if __name__ == "__main__":
    main()
