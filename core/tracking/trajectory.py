"""Trajectory maths for tracked bodies: the distance-smoothed trajectory and tilt angles.

Distance smoothing (paper 001, Sec. V.A): depth is the weak axis of a narrow-baseline rig
(its error grows with the square of the distance), so the trajectory is written in
spherical coordinates about the rig origin and the distance r(t) is replaced by a
third-order polynomial fitted to it; the two angles, which the rig measures well, are kept.
The fit is robust (iteratively reweighted, Huber): the transients it is meant to remove are
what would otherwise pull a least-squares fit.
"""
from __future__ import annotations

import numpy as np

HUBER_K = 1.5


def _robust_polyfit(t: np.ndarray, y: np.ndarray, order: int, iterations: int = 10) -> np.ndarray:
    """Polynomial coefficients (numpy.polyval order) by Huber-weighted least squares."""
    w = np.ones_like(y)
    coef = np.polyfit(t, y, order)
    for _ in range(iterations):
        res = y - np.polyval(coef, t)
        s = 1.4826 * np.median(np.abs(res - np.median(res)))
        if not s > 0:
            break
        a = np.abs(res) / (HUBER_K * s)
        w = np.where(a <= 1, 1.0, 1.0 / np.maximum(a, 1e-12))
        new = np.polyfit(t, y, order, w=np.sqrt(w))
        if np.allclose(new, coef, rtol=1e-10, atol=1e-12):
            break
        coef = new
    return coef


def distance_smoothed(times_s: np.ndarray, xyz: np.ndarray, origin: np.ndarray, *, order: int = 3,
                      window_s: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Points with their distance from `origin` replaced by a polynomial of `order` in time
    (over the whole track, or, with window_s, a local fit centred on each frame). NaN rows
    stay NaN and take no part. Returns (xyz_smooth, r_fit)."""
    t = np.asarray(times_s, float)
    X = np.asarray(xyz, float)
    good = np.all(np.isfinite(X), axis=1)
    out = np.full_like(X, np.nan)
    r_fit = np.full(len(X), np.nan)
    if good.sum() <= order:
        return out, r_fit
    d = X[good] - origin
    r = np.linalg.norm(d, axis=1)
    tg = t[good]
    t0, ts = tg.mean(), max(float(np.ptp(tg)), 1e-9)   # scaled time keeps the fit well conditioned
    u = (tg - t0) / ts
    if window_s is None:
        fit = np.polyval(_robust_polyfit(u, r, order), u)
    else:
        fit = robust_local_fit(tg, r, window_s, order)
    out[good] = origin + d * (fit / r)[:, None]
    r_fit[good] = fit
    return out, r_fit


def robust_local_fit(times_s: np.ndarray, values: np.ndarray, window_s: float, order: int,
                     derivative: int = 0) -> np.ndarray:
    """Each value replaced by a Huber-weighted polynomial of `order` fitted to the samples
    within window_s / 2 of it (a robust Savitzky-Golay); kept as it is where the window holds
    too few samples. NaN values take no part and stay NaN. derivative = 1 gives the fitted
    polynomial's rate of change instead (a smoothing differentiator), NaN where the window
    holds too few samples."""
    t = np.asarray(times_s, float)
    y = np.asarray(values, float)
    out = np.full_like(y, np.nan)
    good = np.isfinite(y) & np.isfinite(t)
    tg, yg = t[good], y[good]
    fit = yg.copy() if derivative == 0 else np.full_like(yg, np.nan)
    half = 0.5 * window_s
    for i, ti in enumerate(tg):
        m = np.abs(tg - ti) <= half
        if m.sum() > order + 1:
            coef = _robust_polyfit((tg[m] - ti) / half, yg[m], order)
            fit[i] = np.polyval(np.polyder(coef, derivative), 0.0) / half ** derivative if derivative else \
                np.polyval(coef, 0.0)
    out[good] = fit
    return out


def tilt_deg(xyz: np.ndarray, pivot: np.ndarray, axis: np.ndarray, x_axis: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Angle (deg) between `axis` and the direction pivot -> point, and its azimuth (deg)
    about `axis`, from x_axis toward axis x x_axis. NaN where the point is."""
    d = np.asarray(xyz, float) - pivot
    n = np.linalg.norm(d, axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        cos = np.clip(d @ axis / n, -1, 1)
    y_axis = np.cross(axis, x_axis)
    return np.degrees(np.arccos(cos)), np.degrees(np.arctan2(d @ y_axis, d @ x_axis))

