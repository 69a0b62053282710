"""The weighted robust surface fit of an FEA surface to measured points (core/fea/fea_align.py's
"icp" step; its module doc has the model): Gauss-Newton on the chosen degrees of freedom with
Tukey weights, the twist searched over one gore angle, sigmas from the robust sandwich."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import InputError
from .fea_compare import SurfaceQuery, transform_points
from .mesh_frame import canonical_frame, homogeneous


DOFS = ("tilt_x", "tilt_y", "twist", "lateral_x", "lateral_y", "axial", "offset", "twist_rate", "axial_rate",
        "log_scale")


DOF_UNITS = {"tilt_x": "rad", "tilt_y": "rad", "twist": "rad", "lateral_x": "m", "lateral_y": "m",
             "axial": "m", "offset": "m", "twist_rate": "rad/frame", "axial_rate": "m/frame", "log_scale": "1"}


TWIST_MODES = ("auto", "hold", "fit")


TUKEY_C = 4.685           # Tukey biweight constant (95 % efficiency for Gaussian residuals)


MAD_TO_SIGMA = 1.4826


SIGMA_FLOOR_M = 1e-3      # added in quadrature to each point's normal sigma: the FEA surface's own tolerance


TANGENT_ABS_FRACTION = 0.005    # without covariances: a closest point more than this x diameter ...


TANGENT_REL = 1.0               # ... and this x |normal distance| off the normal is on the surface's edge


RAY_REACH_SIGMAS = 6.0          # a point's correspondence is searched this many sigma along its error axis


MIN_INLIER_FRACTION = 0.3       # of the points, with a non-zero Tukey weight at convergence


MIN_INLIERS_PER_DOF = 10


MAX_SIGMA_ANGLE_DEG = 1.0       # a fitted rotation with a larger sigma is not determined


MAX_SIGMA_LENGTH_FRACTION = 0.01    # a fitted translation / offset sigma above this x diameter: not determined


AUTO_SIGMA_ANGLE_DEG = 0.05     # hold="auto": tilt kept at the axis step unless fitted this well


AUTO_SIGMA_LENGTH_M = 0.01      # hold="auto": lateral shift kept at the axis step unless fitted this well


TWIST_GRID = 12                 # twist search starts over one gore angle


FIT_ITERATIONS = 60


GRID_ITERATIONS = 8


MIN_RATE_FRAMES = 3             # rates are fitted from this many pooled frame sets


START_SIGMA_FACTOR = 5.0        # the determination check at the start allows this x the limits


@dataclass
class FitFrame:
    """One frame set's measured points for the surface fit: world points, their (n, 3, 3)
    position covariances (world, m^2; None: equal weights and closest-point correspondences),
    the FEA -> world transform the fit starts from (the axis step), its frame set number (for
    the rates) and which of the meshes it is compared with."""

    points: np.ndarray
    covariances: np.ndarray | None
    T_init: np.ndarray
    frame: int | None = None
    mesh: int = 0


class _Prepared:
    """A frame's points, covariances and error axes in the canonical frame of its start."""

    def __init__(self, f: FitFrame, H, ref_frame):
        A = np.linalg.inv(np.asarray(f.T_init, float) @ H)       # world -> canonical
        self.A = A
        pts = np.asarray(f.points, float).reshape(-1, 3)
        self.q = transform_points(A, pts)
        ok = np.all(np.isfinite(self.q), axis=1)
        self.C = None
        if f.covariances is not None:
            C = np.asarray(f.covariances, float).reshape(-1, 3, 3)
            if len(C) != len(pts):
                raise InputError(f"{len(C)} covariances for {len(pts)} points", fix="give one 3x3 per point")
            R = A[:3, :3]
            ok &= np.all(np.isfinite(C.reshape(len(C), -1)), axis=1)
            C = np.where(ok[:, None, None], C, np.eye(3))
            self.C = np.einsum("ij,njk,lk->nil", R, C, R)
            w, v = np.linalg.eigh(self.C)
            self.ray = v[:, :, -1]                          # largest error axis
            self.reach = float(max(RAY_REACH_SIGMAS * np.sqrt(max(float(np.max(w[:, -1])), 0.0)), 1.0))
        self.ok = ok
        self.mesh = f.mesh
        self.frame = f.frame
        self.dt = 0.0 if (f.frame is None or ref_frame is None) else float(f.frame - ref_frame)


class _SurfaceRays:
    """Closest points and line crossings on one surface (canonical coordinates)."""

    def __init__(self, mesh, transform):
        import open3d as o3d

        self.q = SurfaceQuery(mesh, transform)
        self.face_normals = self.q.face_normals
        self._scene = o3d.t.geometry.RaycastingScene()
        self._scene.add_triangles(o3d.core.Tensor((self.q.vertices - self.q.center).astype(np.float32)),
                                  o3d.core.Tensor(self.q.triangles.astype(np.uint32)))
        self._o3d = o3d

    def closest(self, points):
        return self.q.closest(points)

    def along(self, points, directions, max_m):
        """(t, face): the nearest crossing of the surface by the line through each point along
        its direction, either way (t signed along the direction); face -1 without one within
        max_m."""
        o3d = self._o3d
        p = np.asarray(points, float) - self.q.center
        best_t = np.full(len(p), np.inf)
        best_f = np.full(len(p), -1, np.int64)
        for sign in (1.0, -1.0):
            ans = self._scene.cast_rays(o3d.core.Tensor(np.hstack([p, sign * directions]).astype(np.float32)))
            th = ans["t_hit"].numpy().astype(float)
            fid = ans["primitive_ids"].numpy().astype(np.int64)
            better = np.isfinite(th) & (th <= max_m) & (th < np.abs(best_t))
            best_t[better] = sign * th[better]
            best_f[better] = fid[better]
        return np.where(best_f >= 0, best_t, np.nan), best_f


def _frame_motion(R, t, rates, dt):
    """The correction of a frame dt frame sets from the reference: twist and axial drift."""
    if dt == 0.0 or (rates[0] == 0.0 and rates[1] == 0.0):
        return R, t
    from ..geometry.rotation import rot_z
    return rot_z(rates[0] * dt) @ R, t + np.array([0.0, 0.0, rates[1] * dt])


def _evaluate(preps, queries, state, diameter, floor_m):
    """Per point (all frames concatenated): residual r = signed distance - offset, signed
    distance d, normal sigma, the lever R c and normal m of its correspondence on the moved
    surface, the on-surface flag, frame index and dt (module docstring)."""
    R0, t0, b, rates, log_s = state
    k = float(np.exp(log_s))                  # the FEA surface scaled by k about its vent
    out = {k_: [] for k_ in ("r", "d", "sigma", "Rc", "m", "on", "frame", "dt")}
    for i, p in enumerate(preps):
        R, t = _frame_motion(R0, t0, rates, p.dt)
        qs = (p.q - t) @ R / k                # into the unmoved canonical surface's coordinates
        sq = queries[p.mesh]
        if p.C is None:
            c, face = sq.closest(qs)
            n = sq.face_normals[face]
            e = qs - c
            d = np.einsum("ij,ij->i", e, n)
            tan = np.linalg.norm(e - d[:, None] * n, axis=1)
            on = p.ok & (tan <= np.maximum(TANGENT_ABS_FRACTION * diameter, TANGENT_REL * np.abs(d)))
            var = np.ones(len(qs))
            m = n @ R.T
        else:
            ray = p.ray @ R
            th, face = sq.along(qs, ray, p.reach)
            on = p.ok & (face >= 0)
            face = np.where(on, face, 0)
            c = qs + np.nan_to_num(th)[:, None] * ray
            n = sq.face_normals[face]
            d = np.einsum("ij,ij->i", qs - c, n)
            m = n @ R.T
            var = np.einsum("ni,nij,nj->n", m, p.C, m) + floor_m ** 2
        d = k * d                             # metres of the world, not of the unscaled surface
        out["r"].append(d - b)
        out["d"].append(d)
        out["sigma"].append(np.sqrt(np.maximum(var, 1e-300)))
        out["Rc"].append(k * (c @ R.T))
        out["m"].append(m)
        out["on"].append(on)
        out["frame"].append(np.full(len(qs), i))
        out["dt"].append(np.full(len(qs), p.dt))
    return {k: np.concatenate(v) for k, v in out.items()}


def _jacobian(ev, free):
    lever = -np.cross(ev["Rc"], ev["m"])
    J = np.concatenate([lever, -ev["m"], -np.ones((len(ev["r"]), 1)),
                        (ev["dt"] * lever[:, 2])[:, None], (-ev["dt"] * ev["m"][:, 2])[:, None],
                        -np.einsum("ij,ij->i", ev["Rc"], ev["m"])[:, None]], axis=1)
    return J[:, free] / ev["sigma"][:, None]


def _scale(z, on) -> float:
    return max(MAD_TO_SIGMA * float(np.median(np.abs(z[on]))), 1e-12) if on.any() else float("nan")


def _not_determined(free, path, why):
    return InputError(f"the FEA alignment is not determined by the measured points ({why}: "
                      + ", ".join(DOFS[i] for i in free) + ")", path=path,
                      fix="hold more degrees of freedom (the twist of an axisymmetric canopy; the axial "
                          "position: axial='vent'), or pool more frames")


def _solve(preps, queries, state, free, diameter, floor_m, iterations, path, scale=None):
    """IRLS Gauss-Newton from `state` = (R, t, offset, rates, log size factor) over the `free` DOFS. scale: a
    fixed robust scale (None: re-estimated each iteration). Returns (state, scale, history,
    converged)."""
    from ..geometry.rotation import rotation_from_rodrigues

    R, t, b, rates, log_s = state
    rates = np.array(rates, float)
    history, converged, s = [], False, scale
    for it in range(iterations):
        ev = _evaluate(preps, queries, (R, t, b, rates, log_s), diameter, floor_m)
        on = ev["on"]
        if on.sum() < len(free) + 3:
            break
        z = ev["r"] / ev["sigma"]
        if scale is None:
            s = _scale(z, on)
        w, _, _ = _tukey(z / s)
        w = np.where(on, w, 0.0)
        Jt = _jacobian(ev, free)
        try:
            delta = -np.linalg.solve((Jt * w[:, None]).T @ Jt, (Jt * w[:, None]).T @ z)
        except np.linalg.LinAlgError:
            raise _not_determined(free, path, "singular normal equations") from None
        if not np.all(np.isfinite(delta)):
            raise _not_determined(free, path, "singular normal equations")
        full = np.zeros(len(DOFS))
        full[free] = delta
        R = rotation_from_rodrigues(full[:3]) @ R
        t = t + full[3:6]
        b = b + full[6]
        rates = rates + full[7:9]
        log_s = log_s + full[9]
        step = float(max(np.linalg.norm(full[:3]) * 0.5 * diameter, np.linalg.norm(full[3:6]), abs(full[6]),
                         abs(full[9]) * 0.5 * diameter))
        history.append({"iteration": it, "scale": float(s), "inliers": int((w > 0).sum()), "step_m": step})
        if step < 1e-5 * max(diameter, 1.0) and it > 0:
            converged = True
            break
    return (R, t, b, rates, log_s), s, history, converged


def _tukey(u, c=TUKEY_C):
    a = np.abs(u) / c
    inside = a < 1
    w = np.where(inside, (1 - a ** 2) ** 2, 0.0)
    return w, u * w, np.where(inside, (1 - a ** 2) * (1 - 5 * a ** 2), 0.0)


def _rho(ev, s) -> np.ndarray:
    """Tukey loss per point (1 beyond c); NaN for points without a correspondence."""
    a = np.minimum(np.abs(ev["r"] / ev["sigma"] / s) / TUKEY_C, 1.0)
    return np.where(ev["on"], 1 - (1 - a ** 2) ** 3, np.nan)


def _twist_search(preps, queries, state, free, twist_period, diameter, floor_m, path):
    """The best start of the twist over one period: TWIST_GRID starts, each fitted with the
    twist held (and tilt, lateral shift and rates held), compared by their mean Tukey loss at a
    common scale over the points that have a correspondence in every start (the surface's
    extent changes with the twist; a point lost by one start must not count for it)."""
    from ..geometry.rotation import rot_z

    R0, t0, b0, rates0, log_s0 = state
    keep = [i for i in free if DOFS[i] in ("axial", "offset")]
    trials = []
    for a in np.arange(TWIST_GRID) * (twist_period / TWIST_GRID):
        st = (rot_z(a) @ R0, t0.copy(), b0, np.array(rates0, float), log_s0)
        if keep:
            st, s, _, _ = _solve(preps, queries, st, keep, diameter, floor_m, GRID_ITERATIONS, path)
        else:
            s = None
        trials.append((a, st, _evaluate(preps, queries, st, diameter, floor_m), s))
    scales = [s if s is not None else _scale(ev["r"] / ev["sigma"], ev["on"]) for _, _, ev, s in trials]
    s_ref = float(np.median(scales))
    losses = np.array([_rho(ev, s_ref) for _, _, ev, _ in trials])
    common = np.all(np.isfinite(losses), axis=0)
    if not common.any():
        common = np.ones(losses.shape[1], bool)
    costs = np.nanmean(np.where(common[None], losses, np.nan), axis=1)
    best = int(np.nanargmin(costs))
    return trials[best][1], {"period_deg": float(np.degrees(twist_period)),
                             "start_deg": float(np.degrees(trials[best][0])),
                             "costs": [float(c) for c in costs], "n_common": int(common.sum())}


def _covariance(ev, free, s):
    on = ev["on"]
    z = ev["r"] / ev["sigma"]
    w, psi, dpsi = (np.where(on, a, 0.0) for a in _tukey(z / s))
    Jt = _jacobian(ev, free)
    n_in = int((w > 0).sum())
    p = len(free)
    cov = None
    try:
        Hi = np.linalg.inv((Jt * dpsi[:, None]).T @ Jt)
        cov = s ** 2 * Hi @ ((Jt * (psi ** 2)[:, None]).T @ Jt) @ Hi * n_in / max(n_in - p, 1)
        if not np.all(np.isfinite(cov)) or np.any(np.diag(cov) <= 0):
            cov = None
    except np.linalg.LinAlgError:
        cov = None
    if cov is None:           # the information matrix of the final weights
        try:
            cov = s ** 2 * np.linalg.inv((Jt * w[:, None]).T @ Jt)
        except np.linalg.LinAlgError:
            cov = np.full((p, p), np.inf)
    return cov, w


def _values(state) -> np.ndarray:
    from ..geometry.rotation import rodrigues_from_rotation

    R, t, b, rates, log_s = state
    return np.r_[np.asarray(rodrigues_from_rotation(R), float).reshape(3), t, b, rates, log_s]


def fit_surface(frames, meshes, *, fea_axis, fea_vent, diameter: float, hold="auto", axial_m: float | None = None,
                twist: str = "auto", twist_period: float | None = None, ref_frame=None,
                iterations: int = FIT_ITERATIONS, floor_m: float = SIGMA_FLOOR_M, fit_scale: bool = False,
                path=None) -> dict:
    """Weighted robust surface fit (module docstring) of one correction shared by `frames`
    (FitFrame, each from its own T_init) onto `meshes` (each frame's FitFrame.mesh indexes it).

    hold: "auto" (module docstring) or the names of the DOFS to keep at their start (0). axial_m:
    None to fit the axial shift, else the vent's shift along the axis to hold it at (an anchor:
    0 = the axis step's smoothed vent). twist: "auto" (fitted when twist_period is given, else
    held), "hold" or "fit". twist_period (radians, the gore angle of gore_period): the twist
    is first searched over one period when it is fitted. ref_frame: the frame
    set the rates are counted from (default: the middle of the frames'). Returns {"R", "t",
    "offset", "rates", "size_factor", "H", "cov", "info"}: the correction y = k R c + t of canonical
    surface points (k = size_factor, 1 unless fit_scale)
    c for the reference frame set (transform_for(fit, T_init, frame) for any frame), and the
    report: fitted DOFs with value and sigma, held DOFs, correlation, robust scale, inliers, and
    per frame set the weighted robust mean signed distance with its sigma. Raises InputError when
    the fit is not determined or too few points are inliers."""
    frames = list(frames)
    if not frames:
        raise InputError("no frame sets to fit the FEA surface to", fix="choose frames with a reconstructed cloud")
    H = canonical_frame(fea_axis, fea_vent)
    Hinv = np.linalg.inv(H)
    numbered = [f.frame for f in frames if f.frame is not None]
    if ref_frame is None and numbered:
        ref_frame = int(np.round(np.median(numbered)))
    distinct = len(set(numbered))
    if twist not in TWIST_MODES:
        raise InputError(f"unknown twist mode {twist!r}", fix="choose " + ", ".join(TWIST_MODES))
    if isinstance(hold, str):
        if hold != "auto":
            raise InputError(f"unknown hold {hold!r}", fix="give 'auto' or a list of " + ", ".join(DOFS))
        auto = True
        base = {"tilt_x", "tilt_y", "lateral_x", "lateral_y", "twist_rate"}
    else:
        auto = False
        base = set(hold)
        unknown = sorted(base - set(DOFS))
        if unknown:
            raise InputError(f"unknown degree(s) of freedom {unknown}", fix="hold some of " + ", ".join(DOFS))
    if twist == "hold" or (twist == "auto" and not twist_period):
        base.add("twist")
    elif twist == "fit":
        base.discard("twist")
    if axial_m is not None:
        base.add("axial")
    if not fit_scale:          # the FEA model's size is its own unless the user asks
        base.add("log_scale")
    if distinct < MIN_RATE_FRAMES:
        base |= {"twist_rate", "axial_rate"}
    if "twist" in base:
        base.add("twist_rate")
    if "axial" in base:
        base.add("axial_rate")
    queries = [_SurfaceRays(m, Hinv) for m in meshes]
    preps = [_Prepared(f, H, ref_frame) for f in frames]
    n_all = int(sum(len(p.q) for p in preps))
    start = (np.eye(3), np.array([0.0, 0.0, axial_m if axial_m is not None else 0.0]), 0.0, np.zeros(2), 0.0)
    free_of = lambda held: [i for i, name in enumerate(DOFS) if name not in held]
    free = free_of(base)
    if not free:
        raise InputError("every degree of freedom is held: nothing to fit", fix="hold fewer of " + ", ".join(DOFS))
    search = None
    if "twist" not in base and twist_period:
        start, search = _twist_search(preps, queries, start, free, twist_period, diameter, floor_m, path)
    auto_held = {}
    if auto:
        # which of tilt and lateral shift the points fix better than the axis step: fit all, read sigma
        trial = free_of(base - {"tilt_x", "tilt_y", "lateral_x", "lateral_y"})
        try:
            st, s, _, _ = _solve(preps, queries, start, trial, diameter, floor_m, iterations, path)
            cov, _ = _covariance(_evaluate(preps, queries, st, diameter, floor_m), trial, s)
            sig = np.sqrt(np.clip(np.diag(cov), 0, None)) if np.all(np.isfinite(cov)) else np.full(len(trial), np.inf)
        except InputError:
            sig = np.full(len(trial), np.inf)
        keep = set()
        for j, i in enumerate(trial):
            name = DOFS[i]
            if name in ("tilt_x", "tilt_y", "lateral_x", "lateral_y"):
                limit = np.radians(AUTO_SIGMA_ANGLE_DEG) if name.startswith("tilt") else AUTO_SIGMA_LENGTH_M
                if sig[j] <= limit:
                    keep.add(name)
                else:
                    auto_held[name] = float(sig[j])
        # tilt and lateral shift go together (a tilt about the vent moves the skirt sideways)
        if {"tilt_x", "tilt_y"} & set(auto_held):
            keep -= {"tilt_x", "tilt_y"}
        if {"lateral_x", "lateral_y"} & set(auto_held):
            keep -= {"lateral_x", "lateral_y"}
        free = free_of(base - keep)
    # an undetermined DOF makes Gauss-Newton wander off: read the sigmas at the start first
    # (with START_SIGMA_FACTOR x the limits: the start may still be far from the fit)
    ev0 = _evaluate(preps, queries, start, diameter, floor_m)
    cov0, _ = _covariance(ev0, free, _scale(ev0["r"] / ev0["sigma"], ev0["on"]))
    sig0 = np.sqrt(np.clip(np.diag(cov0), 0, None)) if np.all(np.isfinite(cov0)) else np.full(len(free), np.inf)
    _check_sigmas({DOFS[i]: {"sigma": float(sig0[j]), "unit": DOF_UNITS[DOFS[i]]} for j, i in enumerate(free)},
                  diameter, path, " at the start", factor=START_SIGMA_FACTOR)
    state, s, history, converged = _solve(preps, queries, start, free, diameter, floor_m, iterations, path)
    ev = _evaluate(preps, queries, state, diameter, floor_m)
    s = _scale(ev["r"] / ev["sigma"], ev["on"])
    cov, w = _covariance(ev, free, s)
    values = _values(state)
    sig = np.sqrt(np.clip(np.diag(cov), 0, None)) if np.all(np.isfinite(cov)) else np.full(len(free), np.inf)
    fitted = {DOFS[i]: {"value": float(values[i]), "sigma": float(sig[j]), "unit": DOF_UNITS[DOFS[i]]}
              for j, i in enumerate(free)}
    held = {DOFS[i]: {"value": float(values[i]), "unit": DOF_UNITS[DOFS[i]]}
            for i in range(len(DOFS)) if i not in free}
    for name, sg in auto_held.items():
        held[name]["auto_sigma"] = sg
    sd = np.sqrt(np.outer(sig, sig))
    corr = (cov / np.where(sd > 0, sd, 1.0)).tolist() if np.all(np.isfinite(cov)) else None
    on = ev["on"]
    per_frame = [_residual_summary(ev, w, s, ev["frame"] == i, pr.frame) for i, pr in enumerate(preps)]
    info = {"dofs_fitted": [DOFS[i] for i in free], "dofs_held": list(held), "fitted": fitted, "held": held,
            "hold": "auto" if auto else sorted(base), "correlation": corr, "scale": s, "converged": converged,
            "iterations": len(history), "ref_frame": ref_frame, "frames": numbered,
            "n_points": n_all, "n_on_surface": int(on.sum()), "n_inliers": int((w > 0).sum()),
            "inlier_fraction": int((w > 0).sum()) / max(n_all, 1), "weighted": any(pr.C is not None for pr in preps),
            "twist_search": search, "window": _residual_summary(ev, w, s, np.ones(len(w), bool), None),
            "per_frame": per_frame}
    _check_determined(info, diameter, len(free), path)
    R, t, b, rates, log_s = state
    return {"R": R, "t": t, "offset": b, "rates": rates, "size_factor": float(np.exp(log_s)), "H": H, "cov": cov,
            "info": info}


def transform_for(fit: dict, T_init, frame=None) -> np.ndarray:
    """FEA -> world of a frame set from a fit_surface result and that frame's T_init."""
    dt = 0.0 if (frame is None or fit["info"]["ref_frame"] is None) else float(frame - fit["info"]["ref_frame"])
    R, t = _frame_motion(fit["R"], fit["t"], fit["rates"], dt)
    H = fit["H"]
    return np.asarray(T_init, float) @ H @ homogeneous(fit.get("size_factor", 1.0) * R, t) @ np.linalg.inv(H)


def _residual_summary(ev, w, s, k, frame) -> dict:
    d, r, sigma, on = ev["d"][k], ev["r"][k], ev["sigma"][k], ev["on"][k]
    wk = w[k]
    inl = wk > 0
    out = {"n_points": int(len(d)), "n_on_surface": int(on.sum()), "n_inliers": int(inl.sum())}
    if frame is not None:
        out = {"frame": int(frame), **out}
    if inl.any():
        ww = wk[inl] / sigma[inl] ** 2
        out.update({"weighted_mean_signed_m": float(np.sum(ww * d[inl]) / ww.sum()),
                    "weighted_mean_sigma_m": float(s * np.sqrt(np.sum(ww * wk[inl])) / ww.sum()),
                    "inlier_rms_m": float(np.sqrt(np.mean(r[inl] ** 2))),
                    "inlier_median_abs_m": float(np.median(np.abs(r[inl]))),
                    "normalised_rms": float(np.sqrt(np.mean((r[inl] / sigma[inl]) ** 2)))})
    return out


def _check_determined(info, diameter, p, path) -> None:
    _check_sigmas(info["fitted"], diameter, path)
    n_in, n_all = info["n_inliers"], info["n_points"]
    need = max(20, MIN_INLIERS_PER_DOF * p)
    if n_in < need or n_in < MIN_INLIER_FRACTION * n_all:
        raise InputError(
            f"the FEA surface fit kept only {n_in} of {n_all} measured points as inliers (need {need} and "
            f"{100 * MIN_INLIER_FRACTION:.0f} %): the mesh is far from the cloud or a different shape", path=path,
            fix="check --units and the mesh, pool more frames, or compare with --align axis")


def _check_sigmas(fitted: dict, diameter, path, when: str = "", factor: float = 1.0) -> None:
    bad = []
    for name, f in fitted.items():
        if name.endswith("_rate"):
            continue
        limit = factor * (np.radians(MAX_SIGMA_ANGLE_DEG) if f["unit"] == "rad"
                          else MAX_SIGMA_LENGTH_FRACTION * (diameter if f["unit"] == "m" else 1.0))
        if not (f["sigma"] <= limit):
            shown = {"rad": f"{np.degrees(f['sigma']):.3g} deg", "m": f"{f['sigma']:.3g} m"}.get(
                f["unit"], f"{100 * f['sigma']:.3g} %")
            bad.append(f"{name} (sigma {shown}{when})")
    if bad:
        raise InputError(
            "the FEA alignment is not determined by the measured points: " + ", ".join(bad) +
            f" exceed{'s' if len(bad) == 1 else ''} the limits ({factor * MAX_SIGMA_ANGLE_DEG:g} deg, "
            f"{100 * factor * MAX_SIGMA_LENGTH_FRACTION:g} % of the {diameter:.3g} m diameter, "
            f"{100 * factor * MAX_SIGMA_LENGTH_FRACTION:g} % of the size)", path=path,
            fix="hold those degrees of freedom (the axial position: axial='vent'), pool more frames, "
                "or use --align axis")
