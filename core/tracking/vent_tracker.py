"""Finding the vent hole in one image: a disk template, normalized correlation, and a
sub-pixel peak (paper 001, Sec. V.A).

The template is a bright disk of the vent's radius inside a darker ring (the canopy around
the hole), drawn with anti-aliased edges at any sub-pixel centre. Normalized correlation
(OpenCV's TM_CCOEFF_NORMED: invariant to the image's gain and offset) is computed in a
search window; the integer peak is refined by a 2D quadratic fit of the 3x3 neighbourhood.
A quadratic fit of a correlation peak is biased toward the integer pixel ("peak locking");
so the fit is repeated with the template drawn at the current sub-pixel estimate, where the
peak is centred and symmetric and the fit's bias vanishes.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

RING_FACTOR = 1.6       # outer radius of the dark ring, in vent radii
ACQUIRE_WIDTH = 800     # whole-image searches run on a copy about this wide


@dataclass
class Peak:
    uv: np.ndarray       # (2,) pixel position (OpenCV convention)
    score: float         # normalized correlation at the peak, -1..1
    radius: float        # template radius used, px
    at_edge: bool = False  # the peak lies on the search window's edge (the vent may be outside)


def disk_template(radius: float, offset=(0.0, 0.0), ring: float = RING_FACTOR) -> tuple[np.ndarray, np.ndarray]:
    """(S, S) float32 template and its (S, S) bool mask: 1 inside a disk of `radius` centred `offset` from the centre
    pixel, 0 in the ring around it out to ring * radius, anti-aliased (pixel coverage of the
    edge to first order), and NaN-free. S = 2h + 1 with h = ceil(ring * radius) + 1."""
    h = int(math.ceil(ring * radius)) + 1
    y, x = np.mgrid[-h:h + 1, -h:h + 1].astype(np.float64)
    d = np.hypot(x - offset[0], y - offset[1])
    inner = np.clip(radius - d + 0.5, 0.0, 1.0)
    # pixels beyond the ring take no part: give them the ring's value, so they add no
    # contrast, and mask them out of the correlation
    return inner.astype(np.float32), (np.hypot(x, y) <= ring * radius + 0.5)


def _correlate(image: np.ndarray, template: np.ndarray, mask: np.ndarray) -> np.ndarray:
    import cv2

    # TM_CCOEFF_NORMED with a mask: only the disk and its ring count
    res = cv2.matchTemplate(image, template, cv2.TM_CCOEFF_NORMED, mask=mask.astype(np.float32))
    return np.nan_to_num(res, nan=-1.0, posinf=-1.0, neginf=-1.0)


def _quadratic_peak(r: np.ndarray, iy: int, ix: int) -> tuple[float, float, float]:
    """Sub-pixel offset (dx, dy) of the maximum of the 2D quadratic through the 3x3
    neighbourhood of (iy, ix), and the fitted peak value."""
    n = r[iy - 1:iy + 2, ix - 1:ix + 2].astype(np.float64)
    gx = (n[1, 2] - n[1, 0]) / 2
    gy = (n[2, 1] - n[0, 1]) / 2
    hxx = n[1, 2] - 2 * n[1, 1] + n[1, 0]
    hyy = n[2, 1] - 2 * n[1, 1] + n[0, 1]
    hxy = (n[2, 2] - n[2, 0] - n[0, 2] + n[0, 0]) / 4
    det = hxx * hyy - hxy * hxy
    if not (hxx < 0 and det > 0):      # not a maximum: keep the integer peak
        return 0.0, 0.0, float(n[1, 1])
    dx = -(hyy * gx - hxy * gy) / det
    dy = -(hxx * gy - hxy * gx) / det
    if abs(dx) > 1 or abs(dy) > 1:
        return 0.0, 0.0, float(n[1, 1])
    value = n[1, 1] + 0.5 * (gx * dx + gy * dy)
    return float(dx), float(dy), float(value)


def _window(shape, centre, half: int, h: int):
    """Crop bounds (y0, y1, x0, x1) of the image part whose correlation covers template
    centres within `half` px of `centre`, or None when that is off the image."""
    H, W = shape
    cx, cy = int(round(centre[0])), int(round(centre[1]))
    x0, x1 = max(cx - half - h, 0), min(cx + half + h + 1, W)
    y0, y1 = max(cy - half - h, 0), min(cy + half + h + 1, H)
    if x1 - x0 < 2 * h + 3 or y1 - y0 < 2 * h + 3:
        return None
    return y0, y1, x0, x1


def locate(image: np.ndarray, centre, radius: float, half: int, refine_steps: int = 3) -> Peak | None:
    """The vent near `centre` (within `half` px): correlation peak, sub-pixel. None when the
    window is off the image."""
    img = np.ascontiguousarray(image, dtype=np.float32)
    tpl, mask = disk_template(radius)
    h = tpl.shape[0] // 2
    box = _window(img.shape, centre, half, h)
    if box is None:
        return None
    y0, y1, x0, x1 = box
    res = _correlate(img[y0:y1, x0:x1], tpl, mask)
    iy, ix = np.unravel_index(int(np.argmax(res)), res.shape)
    at_edge = not (0 < iy < res.shape[0] - 1 and 0 < ix < res.shape[1] - 1)
    score = float(res[iy, ix])
    if at_edge:
        return Peak(np.array([x0 + ix + h, y0 + iy + h], float), score, radius, at_edge=True)
    dx, dy, score = _quadratic_peak(res, iy, ix)
    est = np.array([x0 + ix + h + dx, y0 + iy + h + dy])
    # re-centre the template on the estimate, so that the quadratic fit sees a symmetric peak
    for _ in range(refine_steps):
        base = np.round(est)
        frac = est - base
        tpl, mask = disk_template(radius, offset=frac)
        bx0, by0 = int(base[0]) - h - 1, int(base[1]) - h - 1
        if bx0 < 0 or by0 < 0 or bx0 + 2 * h + 3 > img.shape[1] or by0 + 2 * h + 3 > img.shape[0]:
            break
        patch = img[by0:by0 + 2 * h + 3, bx0:bx0 + 2 * h + 3]
        r3 = _correlate(patch, tpl, mask)            # 3x3 around base
        if int(np.argmax(r3)) != 4:                  # the peak moved a pixel: follow it
            j = np.unravel_index(int(np.argmax(r3)), r3.shape)
            est = base + frac + np.array([j[1] - 1, j[0] - 1], float)
            continue
        dx, dy, score = _quadratic_peak(r3, 1, 1)
        new = base + frac + np.array([dx, dy])
        done = float(np.hypot(*(new - est))) < 0.002
        est = new
        if done:
            break
    return Peak(est, float(score), radius)


def _local_maxima(res: np.ndarray, k: int, separation: int) -> list[tuple[int, int]]:
    import cv2

    dil = cv2.dilate(res, np.ones((2 * separation + 1,) * 2, np.uint8))
    ys, xs = np.nonzero((res >= dil) & (res > 0))
    order = np.argsort(-res[ys, xs])[:k]
    return [(int(ys[i]), int(xs[i])) for i in order]


def acquire(image: np.ndarray, radii: list[float] | None = None, k: int = 5) -> list[Peak]:
    """Candidates for the vent anywhere in the image, best first.

    Whole-image correlation on a reduced copy for a geometric series of radii (from 3 px to
    a sixth of the image height, or around the given radii). Small templates correlate well
    with any bright speck of fabric texture, so a candidate must also be peaked in radius: a
    real hole matches its own radius clearly better than radii 25 % smaller or larger. The k
    best separated candidates (correlation plus that margin) are refined at full resolution."""
    import cv2

    img = np.ascontiguousarray(image, dtype=np.float32)
    H, W = img.shape
    scale = max(1.0, W / ACQUIRE_WIDTH)
    small = cv2.resize(img, (int(round(W / scale)), int(round(H / scale))), interpolation=cv2.INTER_AREA) \
        if scale > 1 else img
    if radii is None:
        lo, hi = 3.0, min(H, W) / 6
    else:
        lo, hi = 0.8 * min(radii), 1.25 * max(radii)
    ratio = 1.12
    series = lo / ratio ** 2 * ratio ** np.arange(int(math.log(hi / lo) / math.log(ratio)) + 5)
    maps, used = [], []
    for r in series:
        rs = r / scale
        tpl, mask = disk_template(max(rs, 1.0))
        h = tpl.shape[0] // 2
        full = np.full(small.shape, -1.0, np.float32)
        if tpl.shape[0] < min(small.shape) and rs >= 1.0:
            res = cv2.dilate(_correlate(small, tpl, mask), np.ones((3, 3), np.uint8))
            full[h:h + res.shape[0], h:h + res.shape[1]] = res
        maps.append(full)
        used.append(r)
    if len(maps) < 5:
        return []
    R = np.stack(maps)
    margin = np.full_like(R, -1.0)
    margin[2:-2] = R[2:-2] - np.maximum(R[:-4], R[4:])
    in_range = ((np.array(used) >= lo) & (np.array(used) <= hi))[:, None, None]
    Q = np.where(in_range & (margin >= 0.08), R + margin, -np.inf)
    best_r = np.argmax(Q, axis=0)
    q = np.take_along_axis(Q, best_r[None], 0)[0]
    out, quality = [], []
    sep = max(2, int(lo / scale))
    qd = np.where(np.isfinite(q), q, -1.0).astype(np.float32)
    for iy, ix in _local_maxima(qd, 8 * k, sep):
        r = used[int(best_r[iy, ix])]
        centre = ((ix + 0.5) * scale - 0.5, (iy + 0.5) * scale - 0.5)
        cands = [locate(img, centre, rr, half=int(math.ceil(2 * scale)) + 1) for rr in r * np.array([0.92, 1.0, 1.08])]
        cands = [c for c in cands if c is not None and not c.at_edge]
        if not cands:
            continue
        best = max(cands, key=lambda c: c.score)
        if any(np.hypot(*(best.uv - o.uv)) < max(best.radius, o.radius) for o in out):
            continue            # the same blob reached from a neighbouring maximum
        out.append(best)
        quality.append(float(qd[iy, ix]))
        if len(out) >= k:
            break
    # best first by the acquisition quality (correlation + radius margin), not by correlation alone
    return [out[i] for i in np.argsort(-np.array(quality))] if out else []


@dataclass
class EdgeFit:
    uv: np.ndarray        # (2,) centre of the circle fitted to the vent's edge
    radius: float         # px
    n_edges: int          # edge points kept
    n_angles: int         # edge points sought
    rms_px: float         # RMS distance of the kept edge points from the circle


def refine_edge(image: np.ndarray, centre, radius: float, max_iter: int = 4) -> EdgeFit | None:
    """The vent's centre from its edge: along rays from `centre` at angles spaced about a
    pixel apart on the rim, the sub-pixel position of the steepest bright-to-dark step near
    `radius`; a circle fitted to those points, refitted without the points that miss it by
    more than 3 robust sigmas (where a suspension line crosses the rim, or canopy texture
    meets it). Lines crossing the hole's inside shift a correlation peak but not the rim.
    None when too few edge points are found (the vent is not there or hidden)."""
    import cv2

    img = np.ascontiguousarray(image, dtype=np.float32)
    c = np.asarray(centre, float)
    n = max(48, int(round(2 * math.pi * radius)))
    theta = 2 * math.pi * np.arange(n) / n
    step = 0.25
    s = np.arange(0.5 * radius, 1.5 * radius + step, step)
    cos, sin = np.cos(theta)[:, None], np.sin(theta)[:, None]
    mx = (c[0] + s[None] * cos).astype(np.float32)
    my = (c[1] + s[None] * sin).astype(np.float32)
    prof = cv2.remap(img, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=np.nan)
    d = np.full_like(prof, np.nan)
    d[:, 1:-1] = (prof[:, 2:] - prof[:, :-2]) / (2 * step)
    band = (s >= 0.7 * radius) & (s <= 1.3 * radius)
    band[[0, -1]] = False
    dd = np.where(band[None], d, np.inf)
    dd = np.where(np.isfinite(dd), dd, np.inf)
    i = np.argmin(dd, axis=1)
    rows = np.arange(n)
    strength = -dd[rows, i]
    valid = np.isfinite(strength) & (strength > 0) & (i > 0) & (i < len(s) - 1)
    # sub-sample step position: parabola through the derivative's minimum and its neighbours
    im, ip = np.clip(i - 1, 0, len(s) - 1), np.clip(i + 1, 0, len(s) - 1)
    a, b, cc = d[rows, im], d[rows, i], d[rows, ip]
    den = a - 2 * b + cc
    with np.errstate(invalid="ignore", divide="ignore"):
        off = np.where(np.abs(den) > 0, 0.5 * (a - cc) / den, 0.0)
    valid &= np.isfinite(off) & (np.abs(off) <= 1)
    if valid.sum() < 12:
        return None
    valid &= strength >= 0.5 * np.median(strength[valid])
    r_edge = s[i] + off * step
    px = c[0] + r_edge * cos[:, 0]
    py = c[1] + r_edge * sin[:, 0]
    keep = valid.copy()
    fit = None
    for _ in range(max_iter):
        if keep.sum() < 12:
            return None
        x, y = px[keep], py[keep]
        A = np.stack([x, y, np.ones_like(x)], 1)
        sol, *_ = np.linalg.lstsq(A, x * x + y * y, rcond=None)
        cx, cy = sol[0] / 2, sol[1] / 2
        R = math.sqrt(max(sol[2] + cx * cx + cy * cy, 0.0))
        res = np.hypot(px - cx, py - cy) - R
        sigma = 1.4826 * np.median(np.abs(res[keep] - np.median(res[keep]))) + 0.02
        new = valid & (np.abs(res) <= 3 * sigma)
        fit = (cx, cy, R, float(np.sqrt(np.mean(res[new] ** 2))) if new.any() else math.nan)
        if np.array_equal(new, keep):
            break
        keep = new
    cx, cy, R, rms = fit
    if not (0.5 * radius < R < 1.5 * radius):
        return None
    return EdgeFit(np.array([cx, cy]), R, int(keep.sum()), n, rms)


def _closed(image: np.ndarray) -> np.ndarray:
    """Grey closing with a 3 px disk: fills thin dark lines (suspension lines crossing the
    bright hole, far thinner than the vent) and keeps the hole's edge where it is."""
    import cv2

    return cv2.morphologyEx(image, cv2.MORPH_CLOSE, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (3, 3)))


def score_at(image: np.ndarray, uv, radius: float) -> float:
    """Normalized correlation of the template centred exactly at uv (sub-pixel)."""
    base = np.round(np.asarray(uv, float))
    tpl, mask = disk_template(radius, offset=np.asarray(uv, float) - base)
    h = tpl.shape[0] // 2
    x0, y0 = int(base[0]) - h, int(base[1]) - h
    if x0 < 0 or y0 < 0 or x0 + 2 * h + 1 > image.shape[1] or y0 + 2 * h + 1 > image.shape[0]:
        return float("nan")
    patch = np.ascontiguousarray(image[y0:y0 + 2 * h + 1, x0:x0 + 2 * h + 1], dtype=np.float32)
    return float(_correlate(patch, tpl, mask)[0, 0])


def measure(image: np.ndarray, centre, radius: float, half: int) -> Peak | None:
    """The vent near `centre`: correlation peak on the image with thin lines closed, its
    centre refined on the hole's edge (a circle fit), and the score of the image as recorded
    at that centre (lines crossing the hole lower it: the score says how clear the view is)."""
    img = np.asarray(image, dtype=np.float32)
    H, W = img.shape
    reach = int(half + RING_FACTOR * radius + 6)
    cx, cy = int(round(centre[0])), int(round(centre[1]))
    x0, y0 = max(cx - reach, 0), max(cy - reach, 0)
    x1, y1 = min(cx + reach + 1, W), min(cy + reach + 1, H)
    if x1 - x0 < 8 or y1 - y0 < 8:
        return None
    crop = np.ascontiguousarray(img[y0:y1, x0:x1])
    off = np.array([x0, y0], float)
    closed = _closed(crop)
    peak = locate(closed, np.asarray(centre, float) - off, radius, half)
    if peak is None:
        return None
    if peak.at_edge:
        return Peak(peak.uv + off, peak.score, radius, at_edge=True)
    uv = peak.uv
    edge = refine_edge(closed, uv, radius)
    if edge is not None and np.hypot(*(edge.uv - uv)) < 0.25 * radius:
        uv = edge.uv
    s = score_at(crop, uv, radius)
    return Peak(uv + off, s if np.isfinite(s) else peak.score, radius)


def acquire_near(image: np.ndarray, hint, radii: list[float] | None = None, k: int = 5) -> list[Peak]:
    """acquire() within a window around a hint (a click near the vent): an eighth of the
    image's larger side each way; only the candidates within their radius of the hint where
    there are any."""
    H, W = image.shape[:2]
    reach = max(H, W) // 8
    cx, cy = int(round(hint[0])), int(round(hint[1]))
    x0, y0 = max(cx - reach, 0), max(cy - reach, 0)
    x1, y1 = min(cx + reach + 1, W), min(cy + reach + 1, H)
    found = acquire(image[y0:y1, x0:x1], radii, k)
    for p in found:
        p.uv = p.uv + np.array([x0, y0], float)
    # the click wins over any candidate farther than the vent's own radius from it
    near = [p for p in found if np.hypot(*(p.uv - np.asarray(hint, float))) <= p.radius]
    return near or found
