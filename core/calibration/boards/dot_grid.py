"""Planar grids of dots (the paper's section IV.B target; DICe's BLACK_ON_WHITE_W_DONUT_DOTS),
optionally with three donut-shaped marker dots that fix the origin and the axes.

Pipeline, per threshold scale (adaptive-threshold block sizes tried in turn until one gives a
detection):
1. Candidates: adaptive mean threshold of the "ink" image (dark dots on white; white dots on
   black when board.inverted; the frame stretched over its actual range first, so 12-bit data
   in 16-bit samples work; offset at least 4 noise sigmas), connected components, filtered by
   area, border contact (a dot cut by the image edge has a wrong centroid), fill ratio and
   moment roundness (a filled ellipse: area = 4 pi sqrt(det cov)).
2. Sub-pixel centre of each candidate: intensity-weighted centroid over a window that follows
   the thresholded blob, grown by a margin that covers the blur, with weights
   w = 1 - I / B(x) (black on white: the local fraction of ink, independent of a smooth
   illumination gradient) or w = I - B(x) (white on black), where B(x) is a plane fitted to a
   ring of background pixels around the window. The weighted centroid of a blurred disc is its
   centre for any symmetric blur, and a donut's too (the hole has w ~ 0).
3. Perspective bias: the centroid of a projected circle is not the projected centre (the image of
   a circle under a homography is an ellipse whose centre is offset towards the vanishing line).
   Once the grid is labelled, each dot's local board->image homography (fitted to its neighbours)
   gives that offset exactly (from the image conic of the circle, or of the donut's two circles)
   and it is subtracted (correct_perspective_bias=True, the default). The dot radius is
   board.dot_diameter_m / 2 where given, otherwise measured from the dots' integrated weights.
   The offset is of order r^2 / (scene depth) in pixels: 0.01-0.1 px for dots of 10-20 px radius
   on a tilted board; lens distortion's own, smaller, second-order effect is not corrected.
4. Donut markers: a dot whose ink weight at its centroid is below MARKER_CENTRE_RATIO of the
   median centre weight of its lattice neighbours (a light hole) is a marker. A relative
   measure: at small sizes and strong blur the hole fills in for every marker alike.
5. Lattice: grown from a seed dot and its nearest neighbours (whitened by the dot's own
   ellipse, so that foreshortening does not make a diagonal look shorter than an axis), one
   ring at a time: each new position is predicted by the homography of all dots labelled so far
   plus the mean residual of its labelled neighbours (which follows lens distortion), and taken
   when a candidate lies within GROW_TOL of the local step and has a size and an ink contrast
   like its neighbours' (background clutter has neither). Each labelled dot is then checked
   against the same prediction made without it (CHECK_TOL).
6. Labelling: with markers, the three markers' lattice positions must match the board's marker
   layout under exactly one of the 8 rotations/reflections of the grid: a match with a
   reflection is "mirrored"; no match or several are rejected. Without markers the lattice must
   be complete and have the board's extent; the orientation policy of detect.orient_labelling
   applies (square grids rejected, the half-turn fixed by convention and flagged).
7. Rejected as "partial" below min_fraction of the board's dots (default: all for unmarked
   grids, 80 % for marked ones).
"""
from __future__ import annotations

import itertools
import math

import numpy as np

from .detection import Detection, Rejection, apply_h, d4_matrices, gray_float, gray_u8, h_jacobian, homography, orient_labelling
from .spec import Board

MIN_FRACTION_MARKED = 0.8
MIN_FRACTION_UNMARKED = 1.0
MARKER_CENTRE_RATIO = 0.7      # centre weight / its neighbours' below this: a donut marker
MIN_AREA_PX = 5                # smallest blob considered (about a 2.5 px diameter dot)
THRESHOLD_OFFSET = 12          # adaptive threshold offset (at least; 4 noise sigmas), 8-bit stretched image
GROW_TOL = 0.3                 # accept a dot within this fraction of the local step of its prediction
CHECK_TOL = 0.25               # leave-one-out residual limit, fraction of the local step


def detect_dot_grid(board: Board, image: np.ndarray, *, min_fraction: float | None = None,
                    correct_perspective_bias: bool = True, block_sizes=None) -> Detection | Rejection:
    gray = gray_float(image)
    if gray.shape[0] < 16 or gray.shape[1] < 16:
        return Rejection("board not found: image too small")
    if min_fraction is None:
        min_fraction = MIN_FRACTION_MARKED if board.markers is not None else MIN_FRACTION_UNMARKED
    g8 = gray_u8(gray)
    ink8 = g8 if board.inverted else 255 - g8
    offset = max(THRESHOLD_OFFSET, 4.0 * _noise_sigma(g8))
    short = min(gray.shape)
    if block_sizes is None:
        block_sizes = [short // 15, short // 6, short // 40]
    best: Rejection | None = None
    best_score = -1
    tried = set()
    for b in block_sizes:
        b = max(11, int(b) | 1)
        if b in tried:
            continue
        tried.add(b)
        blobs = _candidates(gray, ink8, b, board.inverted, offset)
        result, score = _detect_from_blobs(board, gray, blobs, min_fraction, correct_perspective_bias)
        if isinstance(result, Detection):
            result.quality["threshold_block_px"] = b
            return result
        if result.reason.startswith(("mirrored", "ambiguous")):
            return result          # a complete reading of the pattern: another threshold will not change it
        if score > best_score:
            best, best_score = result, score
    return best if best is not None else Rejection("board not found")


# ----------------------------------------------------------------------------- candidates

class _Blobs:
    """Per-candidate arrays."""

    def __init__(self, n):
        self.xy = np.zeros((n, 2))          # sub-pixel centre (weighted centroid)
        self.cov = np.zeros((n, 2, 2))      # second moments of the filled blob (px^2)
        self.area = np.zeros(n)             # integrated normalised weight (px^2), hole excluded
        self.centre_w = np.ones(n)          # ink weight at the centre (a donut's hole: low)
        self.contrast = np.zeros(n)         # ink plateau: 1 - I/B (black on white) or I - B

    def take(self, keep):
        out = _Blobs(0)
        for k, v in self.__dict__.items():
            setattr(out, k, v[keep])
        return out

    def __len__(self):
        return len(self.xy)


def _noise_sigma(g8: np.ndarray) -> float:
    """Pixel noise of an 8-bit image from the differences of horizontal neighbours (robust)."""
    sub = g8[::4].astype(np.int16)
    d = (sub[:, 1:] - sub[:, :-1]).ravel()
    return float(1.4826 * np.median(np.abs(d - np.median(d))) / math.sqrt(2.0))


def _candidates(gray: np.ndarray, ink8: np.ndarray, block: int, inverted: bool,
                offset: float = THRESHOLD_OFFSET) -> _Blobs:
    import cv2
    from scipy.spatial import cKDTree

    Hh, Ww = gray.shape
    binary = cv2.adaptiveThreshold(ink8, 255, cv2.ADAPTIVE_THRESH_MEAN_C, cv2.THRESH_BINARY, block,
                                   -float(offset))
    n, labels, stats, cents = cv2.connectedComponentsWithStats(binary, connectivity=8)
    x0, y0, w, h, area = (stats[1:, i] for i in range(5))
    ok = ((area >= MIN_AREA_PX) & (area <= 0.05 * Hh * Ww) & (x0 > 0) & (y0 > 0)
          & (x0 + w < Ww) & (y0 + h < Hh) & (np.maximum(w, h) <= 6 * np.minimum(w, h))
          & (area >= 0.25 * w * h))
    # moments of every component at once: a dot is an ellipse (a donut: an elliptic ring, whose
    # area / (4 pi sqrt(det cov)) is (1 - rho^2) / (1 + rho^2) >= 0.45 for holes up to 0.6 R)
    yy, xx = np.nonzero(labels)
    lab = labels[yy, xx]
    cnt = np.bincount(lab, minlength=n).astype(np.float64)[1:]
    cnt[cnt == 0] = 1
    mx = np.bincount(lab, xx, n)[1:] / cnt
    my = np.bincount(lab, yy, n)[1:] / cnt
    sxx = np.bincount(lab, xx.astype(np.float64) ** 2, n)[1:] / cnt - mx ** 2 + 1 / 12
    syy = np.bincount(lab, yy.astype(np.float64) ** 2, n)[1:] / cnt - my ** 2 + 1 / 12
    sxy = np.bincount(lab, xx.astype(np.float64) * yy, n)[1:] / cnt - mx * my
    det = np.maximum(sxx * syy - sxy ** 2, 1e-12)
    tr = sxx + syy
    disc = np.sqrt(np.maximum(tr ** 2 / 4 - det, 0))
    ev_ratio = (tr / 2 + disc) / np.maximum(tr / 2 - disc, 1e-12)
    round_raw = area / (4 * math.pi * np.sqrt(det))
    ok &= (round_raw > 0.4) & (round_raw < 1.3) & (ev_ratio < 25)
    idx = np.nonzero(ok)[0]
    if len(idx) > 20000:       # clutter, not a dot target
        idx = idx[:0]
    blobs = _Blobs(len(idx))
    if len(idx) == 0:
        return blobs
    c0 = cents[1:][idx]
    r0 = 0.25 * (w[idx] + h[idx])
    if len(idx) > 1:
        dnn, inn = cKDTree(c0).query(c0, k=2)
        gap = dnn[:, 1] - r0 - r0[inn[:, 1]]
    else:
        gap = np.full(1, 1e9)
    good = np.zeros(len(idx), bool)
    for n_, k in enumerate(idx):
        r = r0[n_]
        g = max(gap[n_], 2.0)
        m1 = float(np.clip(0.25 * r + 2.0, 1.5, max(1.5, 0.4 * g)))
        m2 = float(np.clip(m1 + max(2.5, 0.3 * r), m1 + 1.5, max(m1 + 1.5, 0.75 * g)))
        pad = int(math.ceil(m2)) + 2
        xa, ya = max(x0[k] - pad, 0), max(y0[k] - pad, 0)
        xb, yb = min(x0[k] + w[k] + pad, Ww), min(y0[k] + h[k] + pad, Hh)
        lab = labels[ya:yb, xa:xb]
        own = lab == (k + 1)
        # fill holes: background components of the patch that do not touch its border
        nb, bl = cv2.connectedComponents((~own).view(np.uint8), connectivity=4)
        if nb > 2:
            border = np.unique(np.concatenate([bl[0], bl[-1], bl[:, 0], bl[:, -1]]))
            filled = own | ~np.isin(bl, border)
            fy_, fx_ = np.nonzero(filled)
            fa = float(len(fx_))
            fmx, fmy = fx_.mean(), fy_.mean()
            cxx = ((fx_ - fmx) ** 2).mean() + 1 / 12
            cyy = ((fy_ - fmy) ** 2).mean() + 1 / 12
            cxy = ((fx_ - fmx) * (fy_ - fmy)).mean()
        else:
            filled = own
            fa = float(area[k])
            cxx, cyy, cxy = sxx[k], syy[k], sxy[k]
        detc = cxx * cyy - cxy * cxy
        if not detc > 0:
            continue
        roundness = fa / (4 * math.pi * math.sqrt(detc))
        trc = cxx + cyy
        dsc = math.sqrt(max(trc * trc / 4 - detc, 0.0))
        if not (0.7 < roundness < 1.3) or (trc / 2 + dsc) > 25 * (trc / 2 - dsc):
            continue
        d_own = cv2.distanceTransform((~filled).view(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
        other = (lab != 0) & ~filled
        if other.any():
            d_other = cv2.distanceTransform((~other).view(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
            inner = (d_own <= m1) & (d_other > 1.0)
            ring = (d_own > m1) & (d_own <= m2) & (d_other > 2.0)
        else:
            inner = d_own <= m1
            ring = (d_own > m1) & (d_own <= m2)
        ry, rx = np.nonzero(ring)
        if len(rx) < 8:
            continue
        I = gray[ya:yb, xa:xb]
        # background: plane through the ring (least squares, one 3-sigma trim)
        mx_, my_ = rx.mean(), ry.mean()
        u_, v_ = rx - mx_, ry - my_
        vals = I[ry, rx].astype(np.float64)
        coef = _plane(u_, v_, vals)
        if coef is None:
            continue
        res = vals - (coef[0] + coef[1] * u_ + coef[2] * v_)
        sd = res.std() + 1e-9
        keep = np.abs(res) < 3 * sd
        if 6 <= keep.sum() < len(keep):
            c2 = _plane(u_[keep], v_[keep], vals[keep])
            coef = coef if c2 is None else c2
        iy, ix = np.nonzero(inner)
        bg = coef[0] + coef[1] * (ix - mx_) + coef[2] * (iy - my_)
        Ii = I[iy, ix].astype(np.float64)
        if inverted:
            wv = Ii - bg
        else:
            if not bg.min() > 0:
                continue
            wv = 1.0 - Ii / bg
        ownpix = own[iy, ix]
        wo = wv[ownpix]
        n_own = len(wo)
        if n_own < 3:
            continue
        q = int(0.9 * (n_own - 1))
        plateau = float(np.partition(wo, q)[q])
        if not plateau > 0:
            continue
        sw = wv.sum() / plateau
        if not sw > 0.3 * n_own:
            continue
        cx = (wv * ix).sum() / (sw * plateau)
        cy = (wv * iy).sum() / (sw * plateau)
        # the ink weight at the centre: a light hole there makes a donut marker
        rr = (ix - cx) ** 2 + (iy - cy) ** 2
        if r >= 5:
            core = rr <= (0.15 * r) ** 2
            centre_w = float(wv[core].mean()) if core.any() else float(wv[np.argmin(rr)])
        else:                     # bilinear at the centre
            wt = np.clip(1 - np.abs(ix - cx), 0, None) * np.clip(1 - np.abs(iy - cy), 0, None)
            if not wt.sum() > 0.5:
                continue
            centre_w = float((wt * wv).sum() / wt.sum())
        blobs.xy[n_] = (cx + xa, cy + ya)
        blobs.cov[n_] = ((cxx, cxy), (cxy, cyy))
        blobs.area[n_] = sw
        blobs.centre_w[n_] = centre_w
        blobs.contrast[n_] = plateau
        good[n_] = True
    return blobs.take(good)


def _plane(u, v, z):
    """Least-squares plane z = c0 + c1 u + c2 v (u, v centred)."""
    n = len(z)
    A = np.array([[n, u.sum(), v.sum()], [u.sum(), (u * u).sum(), (u * v).sum()],
                  [v.sum(), (u * v).sum(), (v * v).sum()]])
    bvec = np.array([z.sum(), (u * z).sum(), (v * z).sum()])
    try:
        return np.linalg.solve(A, bvec)
    except np.linalg.LinAlgError:
        return None


def _sharpness(gray: np.ndarray, blobs: "_Blobs", idx: np.ndarray) -> float:
    """Mean over dots of the peak ink gradient normalised by the dot's contrast (1/px, about
    1 / the 10-90 % edge width)."""
    vals = []
    H, W = gray.shape
    for j in idx:
        x, y = blobs.xy[j]
        r = int(math.ceil(math.sqrt(max(blobs.area[j], 1.0) / math.pi))) + 3
        xi, yi = int(round(x)), int(round(y))
        patch = gray[max(yi - r, 0):min(yi + r + 1, H), max(xi - r, 0):min(xi + r + 1, W)].astype(np.float64)
        if patch.shape[0] < 3 or patch.shape[1] < 3:
            continue
        gy, gx = np.gradient(patch)
        lo, hi = np.percentile(patch, [2, 98])
        if hi > lo:
            vals.append(float(np.hypot(gx, gy).max()) / (hi - lo))
    return float(np.mean(vals)) if vals else float("nan")


# ----------------------------------------------------------------------------- lattice

def _basis(blobs: _Blobs, tree, seed: int):
    """Two lattice steps at the seed (image vectors), shortest in the seed's whitened frame, with
    cross(u, v) > 0 in image coordinates (x right, y down)."""
    p = blobs.xy[seed]
    k = min(9, len(blobs))
    if k < 5:
        return None
    _, nb = tree.query(p, k=k)
    vec = blobs.xy[nb[1:]] - p
    ev, evec = np.linalg.eigh(blobs.cov[seed])
    Wm = evec @ np.diag(1 / np.sqrt(np.maximum(ev, 1e-9))) @ evec.T
    wv = vec @ Wm.T
    L = np.linalg.norm(wv, axis=1)
    order = np.argsort(L)
    u_i = order[0]
    u_w = wv[u_i] / L[u_i]
    v_i = None
    for j in order[1:]:
        if abs(np.dot(wv[j] / L[j], u_w)) < 0.5:
            v_i = j
            break
    if v_i is None or L[v_i] > 1.6 * L[u_i]:
        return None
    u, v = vec[u_i], vec[v_i]
    if u[0] * v[1] - u[1] * v[0] < 0:
        v = -v
    return u, v


def _grow(blobs: _Blobs, tree, seed: int) -> dict[tuple[int, int], int]:
    basis = _basis(blobs, tree, seed)
    if basis is None:
        return {}
    u, v = basis
    step0 = min(np.linalg.norm(u), np.linalg.norm(v))
    area, contrast = blobs.area, blobs.contrast
    lat: dict[tuple[int, int], int] = {(0, 0): seed}
    used = {seed}
    for a, b in itertools.product((-1, 0, 1), repeat=2):
        if (a, b) == (0, 0):
            continue
        pred = blobs.xy[seed] + a * u + b * v
        d, j = tree.query(pred)
        if (d < GROW_TOL * step0 and j not in used and 0.25 < area[j] / area[seed] < 4
                and 0.5 < contrast[j] / contrast[seed] < 2):
            lat[(a, b)] = int(j)
            used.add(int(j))
    if len(lat) < 5 or homography(np.array(list(lat.keys()), float), blobs.xy[list(lat.values())]) is None:
        return {}
    tried: dict[tuple[int, int], int] = {}
    while True:
        keys = list(lat.keys())
        idx = np.fromiter(lat.values(), int, len(lat))
        H = homography(np.array(keys, float), blobs.xy[idx])
        if H is None:
            break
        resid = dict(zip(keys, blobs.xy[idx] - apply_h(H, np.array(keys, float))))
        frontier: dict[tuple[int, int], int] = {}
        for (a, b) in keys:
            for da, db in _NB8:
                q = (a + da, b + db)
                if q not in lat:
                    frontier[q] = frontier.get(q, 0) + 1
        todo = [q for q, nn in frontier.items() if tried.get(q, -1) < nn]
        if not todo:
            break
        for q in todo:
            tried[q] = frontier[q]
        F = np.array(todo, float)
        corr = np.empty((len(todo), 2))
        ref_area = np.empty(len(todo))
        ref_contrast = np.empty(len(todo))
        for k, q in enumerate(todo):
            nb = [(q[0] + da, q[1] + db) for da, db in _NB8 if (q[0] + da, q[1] + db) in lat]
            corr[k] = np.mean([resid[n] for n in nb], axis=0)
            nbj = [lat[n] for n in nb]
            ref_area[k] = np.median(area[nbj])
            ref_contrast[k] = np.median(contrast[nbj])
        pred = apply_h(H, F) + corr
        step = np.minimum(np.linalg.norm(apply_h(H, F + [1, 0]) - apply_h(H, F), axis=1),
                          np.linalg.norm(apply_h(H, F + [0, 1]) - apply_h(H, F), axis=1))
        d, j = tree.query(pred)
        # a dot of the board: where predicted, of a size and an ink contrast like its neighbours'
        ok = ((d < GROW_TOL * step) & (area[j] > 0.25 * ref_area) & (area[j] < 4 * ref_area)
              & (contrast[j] > 0.5 * ref_contrast) & (contrast[j] < 2 * ref_contrast))
        claims = sorted((d[k] / step[k], todo[k], int(j[k])) for k in np.nonzero(ok)[0])
        added = 0
        for _, q, jj in claims:
            if q in lat or jj in used:
                continue
            lat[q] = jj
            used.add(jj)
            added += 1
        if not added:
            break
    return _prune(lat, blobs.xy)


_NB8 = [(a, b) for a in (-1, 0, 1) for b in (-1, 0, 1) if (a, b) != (0, 0)]
_OFFSETS = sorted(((a, b) for a in range(-3, 4) for b in range(-3, 4)),
                  key=lambda p: (max(abs(p[0]), abs(p[1])), p[0] ** 2 + p[1] ** 2))
_RING_END = {r: sum(1 for p in _OFFSETS if max(abs(p[0]), abs(p[1])) <= r) for r in range(4)}


def _neighbours(lat, q, k=12, exclude_self=False, radius=3):
    """Up to about k labelled lattice positions near q (Chebyshev radius <= radius, whole rings,
    nearest first), and their dot indices."""
    qa, qb = q
    keys, idx = [], []
    start = 1 if exclude_self else 0
    for r in range(radius + 1):
        for da, db in _OFFSETS[start:_RING_END[r]]:
            p = (qa + da, qb + db)
            j = lat.get(p)
            if j is not None:
                keys.append(p)
                idx.append(j)
        start = _RING_END[r]
        if len(keys) >= k:
            break
    return np.array(keys, float).reshape(-1, 2), idx


def _prune(lat, xy):
    """Leave-one-out check: drop dots that their neighbours do not predict (global homography
    plus the mean residual of the 8 neighbours, which follows lens distortion)."""
    for _ in range(3):
        if len(lat) < 5:
            break
        keys = list(lat.keys())
        K = np.array(keys, float)
        idx = np.fromiter(lat.values(), int, len(lat))
        H = homography(K, xy[idx])
        if H is None:
            break
        proj = apply_h(H, K)
        resid = dict(zip(keys, xy[idx] - proj))
        step = np.minimum(np.linalg.norm(apply_h(H, K + [1, 0]) - proj, axis=1),
                          np.linalg.norm(apply_h(H, K + [0, 1]) - proj, axis=1))
        bad = []
        for k, q in enumerate(keys):
            nb = [resid[(q[0] + da, q[1] + db)] for da, db in _NB8 if (q[0] + da, q[1] + db) in lat]
            if len(nb) < 2:
                if not nb and len(lat) > 9:       # an isolated point is no part of the grid
                    bad.append(q)
                continue
            err = np.linalg.norm(resid[q] - np.mean(nb, axis=0))
            if err > CHECK_TOL * step[k]:
                bad.append(q)
        if not bad:
            break
        for q in bad:
            del lat[q]
    return lat


def _best_lattice(blobs: _Blobs, n_board: int):
    from scipy.spatial import cKDTree

    if len(blobs) < 5:
        return {}
    tree = cKDTree(blobs.xy)
    centre = np.median(blobs.xy, axis=0)
    order = np.argsort(np.linalg.norm(blobs.xy - centre, axis=1))
    best: dict = {}
    for seed in order[:6]:
        lat = _grow(blobs, tree, int(seed))
        if len(lat) > len(best):
            best = lat
        if len(best) >= min(n_board, 0.9 * len(blobs)):
            break
    return best


# ----------------------------------------------------------------------------- labelling

def _detect_from_blobs(board: Board, gray, blobs: _Blobs, min_fraction: float, correct_bias: bool):
    n_board = board.columns * board.rows
    lat = _best_lattice(blobs, n_board)
    if len(lat) < 9:
        return Rejection("board not found", {"candidates": len(blobs)}), len(lat)
    keys = np.array(list(lat.keys()), int)
    idx = np.array(list(lat.values()), int)
    is_marker = _marker_flags(lat, blobs)
    marker_blob = np.zeros(len(blobs), bool)
    marker_blob[idx] = is_marker
    if board.markers is not None:
        res = _label_with_markers(board, keys, idx, is_marker)
    else:
        res = _label_without_markers(board, keys, idx, blobs, min_fraction)
    if isinstance(res, Rejection):
        return res, len(lat)
    grid, idx, info = res                      # grid: (N, 2) board (column, row)
    inside = (grid[:, 0] >= 0) & (grid[:, 0] < board.columns) & (grid[:, 1] >= 0) & (grid[:, 1] < board.rows)
    n_outside = int((~inside).sum())
    grid, idx = grid[inside], idx[inside]
    n_found = len(idx)
    if n_found < min_fraction * n_board - 1e-9:
        return (Rejection(f"partial: {n_found} of {n_board} dots", {"n_found": n_found, "n_expected": n_board}),
                n_found)
    ids = grid[:, 1] * board.columns + grid[:, 0]
    order = np.argsort(ids)
    ids, idx, grid = ids[order], idx[order], grid[order]
    pts = blobs.xy[idx].copy()
    obj = board.object_points()[:, :2]
    quality = {"method": "dot_grid", "n_expected": n_board, "n_found": n_found,
               "n_off_board": n_outside, **info}
    bias = _perspective_bias(board, ids, grid, pts, blobs, idx, marker_blob[idx])
    quality["perspective_bias_max_px"] = float(np.abs(bias).max()) if len(bias) else 0.0
    quality["perspective_bias_corrected"] = bool(correct_bias)
    if correct_bias:
        pts = pts - bias
    H = homography(obj[ids], pts)
    if H is not None:
        r = np.linalg.norm(apply_h(H, obj[ids]) - pts, axis=1)
        quality["homography_rms_px"] = float(np.sqrt(np.mean(r ** 2)))
    quality["mean_sharpness"] = _sharpness(gray, blobs, idx)
    quality["edge_width_px"] = float(1.0 / max(1e-9, quality["mean_sharpness"]))
    quality["mean_contrast"] = float(np.mean(blobs.contrast[idx]))
    quality["mean_dot_area_px"] = float(np.mean(blobs.area[idx]))
    return Detection(ids=ids.astype(int), image_points=pts.astype(np.float64), quality=quality), n_found


def _marker_flags(lat, blobs: _Blobs) -> np.ndarray:
    """Per labelled dot (in lat's order): is it a donut marker (centre weight well below its
    neighbours')."""
    flags = []
    for q, j in lat.items():
        _, nb = _neighbours(lat, q, k=8, exclude_self=True, radius=2)
        ref = float(np.median(blobs.centre_w[nb])) if nb else float(np.median(blobs.centre_w))
        flags.append(blobs.centre_w[j] < MARKER_CENTRE_RATIO * ref)
    return np.array(flags, bool)


def _label_with_markers(board: Board, keys, idx, is_marker):
    m = board.markers
    pos = m.grid_positions()
    want_o = np.array(pos["origin"])
    want_dx = np.array([m.x_steps, 0])
    want_dy = np.array([0, m.y_steps])
    mk = keys[is_marker]
    if len(mk) == 0:
        return Rejection(f"board not found: no donut marker among the {len(keys)} dots of the grid found",
                         {"n_markers": 0, "n_grid": int(len(keys))})
    if len(mk) < 3:
        return Rejection(f"partial: {len(mk)} of 3 donut markers found (the others are outside the "
                         "image, hidden or not resolved), so the dots cannot be labelled",
                         {"n_markers": int(len(mk))})
    if len(mk) > 8:
        return Rejection(f"markers: {len(mk)} dots look like donut markers, the board has 3",
                         {"n_markers": int(len(mk))})
    solutions = []
    for tri in itertools.combinations(range(len(mk)), 3):
        for o, x, y in itertools.permutations(tri):
            dx, dy = mk[x] - mk[o], mk[y] - mk[o]
            for M in d4_matrices():
                if np.array_equal(M @ dx, want_dx) and np.array_equal(M @ dy, want_dy):
                    solutions.append((M, want_o - M @ mk[o], int(round(np.linalg.det(M)))))
    proper = [s for s in solutions if s[2] > 0]
    if len(proper) == 1:
        M, t, _ = proper[0]
        grid = keys @ M.T + t
        return grid, idx, {"orientation": "fixed by the markers", "half_turn_ambiguous": False}
    if len(proper) > 1:
        return Rejection("ambiguous orientation: more than one way to read the markers")
    if solutions:
        return Rejection("mirrored: the marker triple has the opposite handedness to the board frame "
                         "(a mirror image, or the board seen from behind)")
    return Rejection("markers: the donut markers found do not match the board's marker layout "
                     f"(origin {tuple(pos['origin'])}, x_steps {m.x_steps}, y_steps {m.y_steps})")


def _label_without_markers(board: Board, keys, idx, blobs, min_fraction):
    C, R = board.columns, board.rows
    lo = keys.min(0)
    ext = keys.max(0) - lo + 1
    n = len(keys)
    if sorted(ext) != sorted((C, R)):
        if ext[0] * ext[1] > C * R or max(ext) > max(C, R):
            return Rejection(f"grid of {ext[0]}x{ext[1]} dots does not fit the board's {C}x{R}")
        return Rejection(f"partial: {n} of {C * R} dots", {"n_found": n, "n_expected": C * R})
    if n < min_fraction * C * R - 1e-9:
        return Rejection(f"partial: {n} of {C * R} dots", {"n_found": n, "n_expected": C * R})
    g = keys - lo
    if tuple(ext) != (C, R):
        g = g[:, ::-1]                          # transposed: the handedness fix below mirrors it back
    ids = g[:, 1] * C + g[:, 0]
    res = orient_labelling(board, ids, blobs.xy[idx])
    if isinstance(res, Rejection):
        return res
    ids, info = res
    grid = np.stack([ids % C, ids // C], 1)
    return grid, idx, info


# ----------------------------------------------------------------------------- perspective bias

def _conic_centre_and_area(H, c, r):
    """Centre and area of the image (under board->image homography H) of the circle of radius r
    about board point c."""
    Cm = np.array([[1.0, 0, -c[0]], [0, 1.0, -c[1]], [-c[0], -c[1], c[0] ** 2 + c[1] ** 2 - r * r]])
    Hi = np.linalg.inv(H)
    Q = Hi.T @ Cm @ Hi
    A, b, f = Q[:2, :2], Q[:2, 2], Q[2, 2]
    centre = -np.linalg.solve(A, b)
    k = centre @ A @ centre + 2 * b @ centre + f      # conic value at the centre
    area = math.pi * abs(k) / math.sqrt(abs(np.linalg.det(A)))
    return centre, area


def _perspective_bias(board: Board, ids, grid, pts, blobs: _Blobs, idx, marker):
    """Per dot: (centroid of the projected dot) - (projection of its centre), from local
    homographies (board metres -> pixels) fitted to each dot's labelled neighbours."""
    obj = board.object_points()[:, :2]
    n = len(ids)
    lat = {(int(g[0]), int(g[1])): k for k, g in enumerate(grid)}
    Hs = []
    for k in range(n):
        keys, nb = _neighbours(lat, (int(grid[k, 0]), int(grid[k, 1])), k=25)
        H = homography(obj[ids[nb]], pts[nb]) if len(nb) >= 6 else None
        Hs.append(H)
    # dot radius on the board
    if board.dot_diameter_m:
        R = 0.5 * board.dot_diameter_m
    else:
        est = []
        for k in range(n):
            if Hs[k] is None or marker[k]:
                continue
            J = h_jacobian(Hs[k], obj[ids[k]])
            est.append(math.sqrt(blobs.area[idx[k]] / (math.pi * abs(np.linalg.det(J)))))
        if not est:
            return np.zeros((n, 2))
        R = float(np.median(est))
    R = min(R, 0.49 * board.spacing_m)
    bias = np.zeros((n, 2))
    for k in range(n):
        H = Hs[k]
        if H is None:
            continue
        c = obj[ids[k]]
        try:
            e1, a1 = _conic_centre_and_area(H, c, R)
            p = apply_h(H, c)
            if marker[k]:
                J = h_jacobian(H, c)
                a_ring = blobs.area[idx[k]]
                r2sq = R * R - a_ring / (math.pi * abs(np.linalg.det(J)))
                r2 = math.sqrt(min(max(r2sq, 0.0), 0.8 * R * R))
                if r2 > 1e-6 * R:
                    e2, a2 = _conic_centre_and_area(H, c, r2)
                    e1 = (a1 * e1 - a2 * e2) / (a1 - a2)
            bias[k] = e1 - p
        except (np.linalg.LinAlgError, ZeroDivisionError, ValueError):
            continue
    bias[~np.isfinite(bias).all(1)] = 0
    return bias


# ----------------------------------------------------------------------------- refinement for OpenCV circle grids

def refine_centres(board: Board, gray: np.ndarray, ids: np.ndarray, pts: np.ndarray):
    """Replace approximate circle centres (e.g. from cv2.findCirclesGrid) of a labelled detection
    by this module's weighted centroids, corrected for the perspective bias. Returns (points,
    quality entries), or (None, {}) when fewer than all the circles can be matched."""
    from scipy.spatial import cKDTree

    pts = np.asarray(pts, np.float64)
    if len(pts) < 4:
        return None, {}
    d = cKDTree(pts).query(pts, k=2)[0][:, 1]
    step = float(np.median(d))
    g8 = gray_u8(gray)
    ink8 = g8 if board.inverted else 255 - g8
    blobs = _candidates(gray, ink8, max(11, int(2.5 * step) | 1), board.inverted,
                        max(THRESHOLD_OFFSET, 4.0 * _noise_sigma(g8)))
    if len(blobs) < len(pts):
        return None, {}
    dist, idx = cKDTree(blobs.xy).query(pts)
    if np.any(dist > 0.25 * step) or len(np.unique(idx)) != len(idx):
        return None, {}
    col, row = board.grid_index(ids)
    grid = np.stack([col, row], 1)
    new = blobs.xy[idx].copy()
    bias = _perspective_bias(board, ids, grid, new, blobs, idx, np.zeros(len(idx), bool))
    return new - bias, {"perspective_bias_max_px": float(np.abs(bias).max()),
                        "perspective_bias_corrected": True}
