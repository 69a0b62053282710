"""In-flight pose correction from feature triplets (paper 001, Sec. IV.C).

Only the orientations of cameras 2..N relative to camera 1 are varied (pitch, yaw and roll
each, about the camera's own axes and centre): the quantities most likely to move in flight.
The objective is the paper's: triangulate every triplet with the current cameras, reproject
it, and minimise the residuals against the measured image positions. Triangulation inside the
objective (variable projection: per point, the optimal position for the current poses) keeps
the problem at 3(N-1) parameters however many triplets take part, so Levenberg-Marquardt with
a Huber loss and a finite-difference Jacobian (_robust_gauss_newton) solves it in seconds for
100,000 triplets.
Camera centres stay where the calibration put them, so the scale and the world frame stay fixed.

One combination of the angles is weakly determined: rotating cameras 2..N about the axes normal
to their baselines mimics a change of the scene's inverse depth, so it moves every depth by
nearly the same fraction (on the synthetic take's rig, 0.5 m baselines at 45-51 m, 0.014 deg of
it is 1.6 % of depth). Only second-order terms across the field of view determine it, and
systematic feature errors far below the matching noise bias it: on rendered footage the free
fit from keypoints of every SIFT octave sits 0.05-0.08 deg from the true rig at 10-14 sigma
(coarse keypoints average over the canopy's depth edges; suspension lines cross others), from
finest-octave keypoints of frames whose thin lines are painted over it is unbiased within its
1-sigma (reconstruct_job chooses those triplets). So `hold_weak_ratio` holds it at the
calibration's value when its 1-sigma exceeds 5x the next combination's, unless that 1-sigma is
below `fit_weak_max_std_deg` (the job's default with those triplets: FIT_WEAK_MAX_STD_DEG), and
the report gives the value the free fit would have given and the depth-scale
uncertainty its 1-sigma implies; `hold_weak_ratio=None` fits it like the others.

Convention of the reported angles: R_corrected = Rx(pitch) Ry(yaw) Rz(roll) R_calibration.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from types import SimpleNamespace

from ..geometry.camera import Rig
from ..errors import InputError
from ..geometry.rotation import rodrigues_from_rotation, rotation_from_rodrigues
from ..geometry.triangulation import refine, triangulate_linear


HOLD_WEAK_RATIO = 5.0   # the weak combination is held when its 1-sigma is this many times the next one's
# ... unless its 1-sigma is below this (with fit_weak_max_std_deg): held, it keeps whatever part of
# the in-flight drift lies along it (a few tenths of a degree of drift per axis, paper 001, gives
# ~0.1 deg), fitted it is off by about its 1-sigma
FIT_WEAK_MAX_STD_DEG = 0.05


@dataclass
class PoseCorrection:
    rig: Rig                       # the corrected rig
    corrections: list[dict]        # per camera: name, pitch_deg, yaw_deg, roll_deg, angle_deg
    rms_before_px: float
    rms_after_px: float
    median_before_px: float
    median_after_px: float
    n_triplets: int
    n_used: int
    n_frames: int
    converged: bool
    message: str
    std_deg: list[dict] = field(default_factory=list)   # per camera: 1-sigma of pitch, yaw, roll
    weakest: dict = field(default_factory=dict)         # least determined combination of the angles
    notes: list[str] = field(default_factory=list)

    def report(self) -> dict:
        return {"corrections": self.corrections, "rms_before_px": self.rms_before_px,
                "rms_after_px": self.rms_after_px, "median_before_px": self.median_before_px,
                "median_after_px": self.median_after_px, "n_triplets_available": self.n_triplets,
                "n_triplets_used": self.n_used, "n_frames": self.n_frames, "converged": self.converged,
                "solver_message": self.message, "std_deg": self.std_deg, "weakest_combination": self.weakest,
                "convention": "R_corrected = Rx(pitch) Ry(yaw) Rz(roll) R_calibration",
                "notes": self.notes}


def pitch_yaw_roll_deg(R: np.ndarray) -> tuple[float, float, float]:
    """Angles of R = Rx(pitch) Ry(yaw) Rz(roll), degrees."""
    yaw = math.asin(max(-1.0, min(1.0, R[0, 2])))
    pitch = math.atan2(-R[1, 2], R[2, 2])
    roll = math.atan2(-R[0, 1], R[0, 0])
    return math.degrees(pitch), math.degrees(yaw), math.degrees(roll)


def _rig_with(rig: Rig, params: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    R = np.stack([c.R for c in rig]).copy()
    t = np.stack([c.t for c in rig]).copy()
    for k, cam in enumerate(list(rig)[1:], start=1):
        Rk = rotation_from_rodrigues(params[3 * (k - 1): 3 * k]) @ cam.R
        R[k] = Rk
        t[k] = -Rk @ cam.center
    return R, t


def _residuals(xn, seen, R, t, f):
    X = refine(triangulate_linear(xn, R, t), xn, R, t, f, iterations=2)
    Xc = np.einsum("vij,nj->nvi", R, X) + t[None]
    z = np.where(np.abs(Xc[..., 2]) > 1e-9, Xc[..., 2], 1e-9)
    r = np.stack([(Xc[..., 0] / z - np.where(seen, xn[..., 0], 0)) * f[None, :, 0],
                  (Xc[..., 1] / z - np.where(seen, xn[..., 1], 0)) * f[None, :, 1]], axis=-1)
    r[~seen] = 0.0
    return np.nan_to_num(r, nan=0.0, posinf=0.0, neginf=0.0)


def _robust_gauss_newton(fun, x0: np.ndarray, c: float, step: float = 1e-7, max_iter: int = 30,
                         tol: float = 1e-11) -> SimpleNamespace:
    """Levenberg-Marquardt on Huber-weighted residuals (iteratively reweighted), Jacobian by
    forward differences. A handful of parameters and many residuals: each iteration costs
    len(x)+1 evaluations. (scipy's trf creeps along the near-flat direction for hundreds of
    evaluations on this problem.) Returns x, the weighted residuals and Jacobian at x, cost."""
    def weighted(r):
        a = np.abs(r)
        w = np.where(a <= c, 1.0, np.sqrt(c / np.maximum(a, 1e-300)))
        cost = np.where(a <= c, 0.5 * r * r, c * a - 0.5 * c * c).sum()
        return w, cost

    x = np.asarray(x0, dtype=float).copy()
    r = fun(x)
    w, cost = weighted(r)
    mu, success, message = 1e-3, False, "iteration limit reached"
    J = np.zeros((r.size, x.size))
    for it in range(max_iter):
        for k in range(x.size):
            dx = np.zeros_like(x)
            dx[k] = step
            J[:, k] = (fun(x + dx) - r) / step
        Jw = J * w[:, None]
        A = Jw.T @ Jw
        g = Jw.T @ (w * r)
        improved = False
        for _ in range(10):
            delta = -np.linalg.solve(A + mu * np.diag(np.diag(A) + 1e-30), g)
            r_new = fun(x + delta)
            w_new, cost_new = weighted(r_new)
            if cost_new < cost:
                improved = True
                break
            mu *= 10
        if not improved:
            success, message = True, "no further decrease"
            break
        x, r, w, rel = x + delta, r_new, w_new, (cost - cost_new) / max(cost, 1e-300)
        cost = cost_new
        mu = max(mu / 10, 1e-9)
        if rel < tol or np.linalg.norm(delta) < 1e-12:
            success, message = True, "converged"
            break
    for k in range(x.size):
        dx = np.zeros_like(x)
        dx[k] = step
        J[:, k] = (fun(x + dx) - r) / step
    return SimpleNamespace(x=x, fun=w * r, jac=J * w[:, None], cost=cost, success=success, message=message,
                           nit=it + 1)


def _per_point_rms(r, seen):
    return np.sqrt((r ** 2).sum(axis=(1, 2)) / np.maximum(seen.sum(axis=1), 1))


def correct_poses(xn: np.ndarray, rig: Rig, *, frames: np.ndarray | None = None, max_triplets: int = 100_000,
                  seed: int = 0, f_scale_px: float = 0.5, trim_sigma: float = 4.0,
                  hold_weak_ratio: float | None = HOLD_WEAK_RATIO,
                  fit_weak_max_std_deg: float | None = None) -> PoseCorrection:
    """xn: (n, V, 2) undistorted normalized coordinates of n triplets (NaN = not seen), from
    any number of frames. Returns the corrected rig and the figures. The weak combination is
    held at the calibration when its 1-sigma exceeds `hold_weak_ratio` times the next one's and
    (if given) `fit_weak_max_std_deg`; otherwise fitted like the others."""
    xn = np.asarray(xn, dtype=float)
    if len(rig) < 3:
        raise InputError("pose correction needs three or more cameras (triplets)", fix="use the calibrated rig as is")
    seen = np.all(np.isfinite(xn), axis=2)
    usable = seen.sum(axis=1) >= 3
    xn, seen = xn[usable], seen[usable]
    n_available = len(xn)
    n_params = 3 * (len(rig) - 1)
    if n_available < 10 * n_params:
        raise InputError(f"only {n_available} triplets were found; pose correction needs at least {10 * n_params}",
                         fix="reconstruct more frames or frames where the canopy fills more of the views, "
                             "or widen the pose search (--pose-search-deg)")
    rng = np.random.default_rng(seed)
    if n_available > max_triplets:
        pick = np.sort(rng.choice(n_available, max_triplets, replace=False))
        xn, seen = xn[pick], seen[pick]
    f = np.array([[c.fx, c.fy] for c in rig])
    p0 = np.zeros(n_params)
    R0, t0 = _rig_with(rig, p0)
    r_before = _per_point_rms(_residuals(xn, seen, R0, t0, f), seen)
    notes = []

    def solve(basis: np.ndarray):
        """Trimmed robust solve of p = basis @ q from the calibration."""
        keep = np.ones(len(xn), bool)
        q = np.zeros(basis.shape[1])
        result = None
        for _ in range(3):
            def fun(qq, keep=keep):
                R, t = _rig_with(rig, basis @ qq)
                return _residuals(xn[keep], seen[keep], R, t, f).ravel()

            result = _robust_gauss_newton(fun, q, f_scale_px)
            q = result.x
            R, t = _rig_with(rig, basis @ q)
            rms = _per_point_rms(_residuals(xn, seen, R, t, f), seen)
            sigma = 1.4826 * np.median(rms[keep]) + 1e-12
            new_keep = rms <= trim_sigma * sigma
            if np.array_equal(new_keep, keep):
                break
            keep = new_keep
        return basis @ q, keep, result

    p, keep, result = solve(np.eye(n_params))
    std_deg, weakest = _uncertainty(result, rig, result.fun.size, n_params, np.eye(n_params))
    if weakest:
        d = np.array(list(weakest["direction"].values()))
        weakest["free_estimate_deg"] = float(np.degrees(d @ p))
        weakest["held_at_calibration"] = False
        ratio = weakest["std_deg"] / max(weakest["next_std_deg"], 1e-12)
        weakest["std_ratio_to_next"] = ratio
        precise = fit_weak_max_std_deg is not None and weakest["std_deg"] <= fit_weak_max_std_deg
        if hold_weak_ratio and ratio > hold_weak_ratio and precise:
            notes.append(f"the least determined combination of angles is fitted: its 1-sigma "
                         f"({weakest['std_deg']:.4f} deg, {ratio:.0f}x the next) is below {fit_weak_max_std_deg} deg")
        elif hold_weak_ratio and ratio > hold_weak_ratio:
            # the combination is a near-ambiguity of the data (see _uncertainty): keep the
            # calibration's value of it and correct only the well-determined rest
            basis = np.linalg.svd(np.eye(n_params) - np.outer(d, d))[0][:, : n_params - 1]
            p, keep, result = solve(basis)
            std_deg, w2 = _uncertainty(result, rig, result.fun.size, n_params, basis)
            weakest["held_at_calibration"] = True
            notes.append(f"the least determined combination of angles (1-sigma {weakest['std_deg']:.4f} deg, "
                         f"{ratio:.0f}x the next) is held at the calibration's value; the free fit would have "
                         f"moved it by {weakest['free_estimate_deg']:+.4f} deg")
    R, t = _rig_with(rig, p)
    r_after = _per_point_rms(_residuals(xn, seen, R, t, f), seen)
    if weakest:
        weakest["depth_scale_sd_percent"] = _depth_scale_sd_percent(xn[keep], seen[keep], rig, p, weakest, f)
        if weakest.get("held_at_calibration"):
            notes.append(f"while it is held, any in-flight drift along it scales every depth: its 1-sigma "
                         f"({weakest['std_deg']:.4f} deg) is {weakest['depth_scale_sd_percent']:.1f} % of depth")
        elif weakest["depth_scale_sd_percent"] > DEPTH_SCALE_WARN_PERCENT:
            notes.append(f"the depth scale is uncertain by {weakest['depth_scale_sd_percent']:.1f} % (1-sigma) through "
                         f"the least determined combination of angles ({weakest['std_deg']:.4f} deg): sample more "
                         "frame sets (--pose-frames) where the canopy fills more of the views")
    cams = [rig[0].copy()]
    corrections = [{"name": rig[0].name, "pitch_deg": 0.0, "yaw_deg": 0.0, "roll_deg": 0.0, "angle_deg": 0.0,
                    "reference": True}]
    for k, cam in enumerate(list(rig)[1:], start=1):
        cams.append(cam.copy(R=R[k], t=t[k]))
        dR = R[k] @ cam.R.T
        pyr = pitch_yaw_roll_deg(dR)
        corrections.append({"name": cam.name, "pitch_deg": pyr[0], "yaw_deg": pyr[1], "roll_deg": pyr[2],
                            "angle_deg": math.degrees(float(np.linalg.norm(rodrigues_from_rotation(dR))))})
    n_frames = 0 if frames is None else int(len(np.unique(np.asarray(frames)[usable])))
    if not result.success:
        notes.append(f"the solver stopped early: {result.message}")
    return PoseCorrection(
        rig=Rig(cams, source=rig.source), corrections=corrections,
        rms_before_px=float(np.sqrt(np.mean(r_before[keep] ** 2))), rms_after_px=float(np.sqrt(np.mean(r_after[keep] ** 2))),
        median_before_px=float(np.median(r_before)), median_after_px=float(np.median(r_after)),
        n_triplets=n_available, n_used=int(keep.sum()), n_frames=n_frames, converged=bool(result.success),
        message=str(result.message), std_deg=std_deg, weakest=weakest, notes=notes)


DEPTH_SCALE_WARN_PERCENT = 1.0


def _depth_scale_sd_percent(xn, seen, rig: Rig, p: np.ndarray, weakest: dict, f: np.ndarray) -> float:
    """Median change of the triplets' depths (camera 1) for a 1-sigma step of the least
    determined combination: the depth-scale uncertainty it leaves, in percent."""
    d = np.array(list(weakest["direction"].values()))
    step = math.radians(weakest["std_deg"]) * d
    depth = []
    for q in (p, p + step):
        R, t = _rig_with(rig, q)
        X = refine(triangulate_linear(xn, R, t), xn, R, t, f, iterations=2)
        depth.append((X @ R[0].T + t[0])[:, 2])
    change = np.abs(depth[1] / depth[0] - 1)
    return float(100 * np.nanmedian(change)) if np.isfinite(change).any() else float("nan")


def _uncertainty(result, rig: Rig, n_residuals: int, n_params: int, basis: np.ndarray) -> tuple[list[dict], dict]:
    """1-sigma of each angle from the Gauss-Newton covariance s^2 (J^T J)^-1 at the solution
    (J is _robust_gauss_newton's loss-weighted Jacobian), and the least determined combination of angles:
    with three cameras on a ring, rotating cameras 2..N about the axes normal to their baselines
    mimics a change of the scene's inverse depth (a projective ambiguity broken only by
    second-order terms across the field of view), so that combination is reported on its own."""
    J = result.jac
    s2 = 2.0 * float(result.cost) / max(1, n_residuals - J.shape[1])
    try:
        cov = basis @ (s2 * np.linalg.inv(J.T @ J)) @ basis.T
    except np.linalg.LinAlgError:
        return [], {}
    sd = np.degrees(np.sqrt(np.clip(np.diag(cov), 0, None)))
    std = [{"name": rig[0].name, "pitch_deg": 0.0, "yaw_deg": 0.0, "roll_deg": 0.0}]
    for k, cam in enumerate(list(rig)[1:]):
        std.append({"name": cam.name, "pitch_deg": float(sd[3 * k]), "yaw_deg": float(sd[3 * k + 1]),
                    "roll_deg": float(sd[3 * k + 2])})
    w, V = np.linalg.eigh(cov)
    direction = V[:, -1]
    weakest = {"std_deg": float(np.degrees(np.sqrt(max(w[-1], 0.0)))),
               "next_std_deg": float(np.degrees(np.sqrt(max(w[-2], 0.0)))) if len(w) > 1 else 0.0,
               "direction": {f"{cam.name}.{axis}": float(direction[3 * k + a])
                             for k, cam in enumerate(list(rig)[1:]) for a, axis in enumerate(("pitch", "yaw", "roll"))}}
    return std, weakest
