"""Multi-view triangulation of many points at once: linear (DLT in normalized coordinates),
then Gauss-Newton on the reprojection error, and the quality figures each point carries.

Observations are undistorted normalized coordinates, shape (n, V, 2), NaN where a view is
missing; residuals are weighted by each camera's focal length so that the refinement
minimises (to first order in the small lens distortion) the reprojection error in pixels.
The errors reported are exact: the refined point projected through the full camera model,
distortion included, against the measured pixel position.
"""
from __future__ import annotations

import numpy as np

from .camera import Camera


def _stack(cams: list[Camera]):
    R = np.stack([c.R for c in cams])               # (V, 3, 3)
    t = np.stack([c.t for c in cams])               # (V, 3)
    f = np.array([[c.fx, c.fy] for c in cams])     # (V, 2)
    return R, t, f


def triangulate_linear(xn: np.ndarray, R: np.ndarray, t: np.ndarray, w: np.ndarray | None = None) -> np.ndarray:
    """Inhomogeneous DLT: per point, least squares over its views of
    (x R3 - R1) X = t1 - x t3 and (y R3 - R2) X = t2 - y t3. xn (n, V, 2), NaN = missing."""
    seen = np.all(np.isfinite(xn), axis=2)                       # (n, V)
    x = np.where(seen, xn[..., 0], 0.0)
    y = np.where(seen, xn[..., 1], 0.0)
    wv = seen.astype(float) if w is None else np.where(seen, w, 0.0)
    A1 = x[..., None] * R[None, :, 2, :] - R[None, :, 0, :]      # (n, V, 3)
    A2 = y[..., None] * R[None, :, 2, :] - R[None, :, 1, :]
    b1 = t[None, :, 0] - x * t[None, :, 2]
    b2 = t[None, :, 1] - y * t[None, :, 2]
    AtA = np.einsum("nv,nvi,nvj->nij", wv, A1, A1) + np.einsum("nv,nvi,nvj->nij", wv, A2, A2)
    Atb = np.einsum("nv,nvi,nv->ni", wv, A1, b1) + np.einsum("nv,nvi,nv->ni", wv, A2, b2)
    good = np.linalg.det(AtA) > 1e-18
    AtA[~good] = np.eye(3)
    X = np.linalg.solve(AtA, Atb[..., None])[..., 0]
    X[~good] = np.nan
    return X


def refine(X: np.ndarray, xn: np.ndarray, R: np.ndarray, t: np.ndarray, f: np.ndarray,
           iterations: int = 3) -> np.ndarray:
    """Gauss-Newton on the focal-weighted normalized reprojection error, all points at once."""
    seen = np.all(np.isfinite(xn), axis=2)
    obs = np.where(seen[..., None], xn, 0.0)
    X = X.copy()
    for _ in range(iterations):
        Xc = np.einsum("vij,nj->nvi", R, X) + t[None]             # (n, V, 3)
        z = Xc[..., 2]
        zs = np.where(np.abs(z) > 1e-9, z, 1e-9)
        px, py = Xc[..., 0] / zs, Xc[..., 1] / zs
        rx = (px - obs[..., 0]) * f[None, :, 0]
        ry = (py - obs[..., 1]) * f[None, :, 1]
        Jx = (R[None, :, 0, :] - px[..., None] * R[None, :, 2, :]) / zs[..., None] * f[None, :, 0, None]
        Jy = (R[None, :, 1, :] - py[..., None] * R[None, :, 2, :]) / zs[..., None] * f[None, :, 1, None]
        m = seen.astype(float)
        H = np.einsum("nv,nvi,nvj->nij", m, Jx, Jx) + np.einsum("nv,nvi,nvj->nij", m, Jy, Jy)
        g = np.einsum("nv,nvi,nv->ni", m, Jx, rx) + np.einsum("nv,nvi,nv->ni", m, Jy, ry)
        ok = np.all(np.isfinite(H), axis=(1, 2)) & (np.linalg.det(np.nan_to_num(H)) > 1e-18)
        H[~ok] = np.eye(3)
        g[~ok] = 0.0
        X = X - np.linalg.solve(H, g[..., None])[..., 0]
    return X


def triangulate(xn: np.ndarray, cams: list[Camera], iterations: int = 3) -> np.ndarray:
    R, t, f = _stack(cams)
    if len(xn) == 0:
        return np.zeros((0, 3))
    return refine(triangulate_linear(xn, R, t), xn, R, t, f, iterations)


def reprojection_px(X: np.ndarray, uv: np.ndarray, cams: list[Camera]) -> np.ndarray:
    """(n, V) distance in pixels between each view's projection of X and its measurement
    uv (n, V, 2), distortion included; NaN where the view is missing."""
    err = np.full(uv.shape[:2], np.nan)
    for v, cam in enumerate(cams):
        seen = np.all(np.isfinite(uv[:, v]), axis=1)
        if seen.any():
            err[seen, v] = np.linalg.norm(cam.project(X[seen]) - uv[seen, v], axis=1)
    return err


def rms_px(err: np.ndarray, seen: np.ndarray) -> np.ndarray:
    """Per point, the RMS of its reprojection errors err (n, V) over the views `seen` (n, V); inf
    where one of those views has no error (the point does not project into it) or none is seen."""
    n = seen.sum(axis=1)
    ok = np.all(np.isfinite(err) | ~seen, axis=1) & (n > 0)
    out = np.full(len(err), np.inf)
    out[ok] = np.sqrt(np.sum(np.where(seen[ok], err[ok], 0.0) ** 2, axis=1) / n[ok])
    return out


def depth_in_views(X: np.ndarray, cams: list[Camera]) -> np.ndarray:
    """(n, V) depth (z) of each point in each camera."""
    return np.stack([cam.world_to_camera(X)[:, 2] for cam in cams], axis=1)


def max_ray_angle_deg(X: np.ndarray, seen: np.ndarray, cams: list[Camera]) -> np.ndarray:
    """Largest angle between any two of a point's viewing rays, degrees."""
    rays = np.stack([X - cam.center for cam in cams], axis=1)    # (n, V, 3)
    rays /= np.linalg.norm(rays, axis=2, keepdims=True)
    best = np.zeros(len(X))
    V = len(cams)
    for a in range(V):
        for b in range(a + 1, V):
            both = seen[:, a] & seen[:, b]
            cos = np.clip(np.einsum("ni,ni->n", rays[:, a], rays[:, b]), -1, 1)
            best = np.where(both, np.maximum(best, np.degrees(np.arccos(cos))), best)
    return best
