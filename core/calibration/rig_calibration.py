"""Rig calibration from target-board detections (paper section IV.B).

One joint least-squares fit of every camera's intrinsics, the poses of cameras 2..N relative to
camera 1, and one 6-parameter pose per board placement, over all detected points in all
images where any subset of cameras saw the board (a board seen by one camera still informs its
intrinsics). Robust loss, then outliers removed and a plain least-squares refit, so that the
parameter standard deviations from the Jacobian are the textbook ones.

The world frame of the result is camera 1's.
"""
from __future__ import annotations

from collections import defaultdict, deque
from dataclasses import dataclass, field

import numpy as np

from ..geometry.camera import Camera, Rig
from ..errors import InputError
from ..geometry.rotation import rodrigues_from_rotation

# which of k1 k2 p1 p2 k3 k4 k5 k6 each distortion model fits
DISTORTION_MODELS = {
    "none": (),
    "k1": (0,),
    "k1k2": (0, 1),
    "k1k2p1p2": (0, 1, 2, 3),
    "k1k2p1p2k3": (0, 1, 2, 3, 4),
    "rational": (0, 1, 2, 3, 4, 5, 6, 7),
}
DIST_NAMES = ("k1", "k2", "p1", "p2", "k3", "k4", "k5", "k6")
MIN_VIEWS = 3
INIT_VIEWS = 25
MIN_TILT_DEG = 5.0
VELOCITY_PRIOR = 1e-6   # px² per (rad/s or m/s)²: negligible wherever the data see the motion


@dataclass
class Observation:
    """One board detection: camera `camera` saw placement `placement`."""

    camera: int
    placement: int
    ids: np.ndarray
    image_points: np.ndarray
    label: str = ""   # where it came from, for reports (file, frame)
    time_s: float | None = None   # exposure time, when known: free-running cameras see a moving board at
                                  # different instants (board motion model)


@dataclass
class CalibrationResult:
    rig: Rig
    report: dict
    residuals_px: np.ndarray          # (n_points, 2) at the solution, all points
    inlier: np.ndarray                # (n_points,) bool
    board_poses: dict[int, tuple[np.ndarray, np.ndarray]] = field(default_factory=dict)  # placement -> (R, t) board->world


def _rodrigues_batch(r: np.ndarray) -> np.ndarray:
    """(n, 3) Rodrigues vectors -> (n, 3, 3) matrices, smooth through zero rotation."""
    theta = np.linalg.norm(r, axis=1)[:, None, None]
    S = np.zeros((len(r), 3, 3))
    S[:, 0, 1], S[:, 0, 2], S[:, 1, 2] = -r[:, 2], r[:, 1], -r[:, 0]
    S[:, 1, 0], S[:, 2, 0], S[:, 2, 1] = r[:, 2], -r[:, 1], r[:, 0]
    tiny = theta < 1e-6
    safe = np.where(tiny, 1.0, theta)
    a = np.where(tiny, 1 - theta ** 2 / 6, np.sin(safe) / safe)
    b = np.where(tiny, 0.5 - theta ** 2 / 24, (1 - np.cos(safe)) / safe ** 2)
    return np.eye(3)[None] + a * S + b * (S @ S)


def _project(intr: np.ndarray, dist: np.ndarray, Xc: np.ndarray) -> np.ndarray:
    """Per-point intrinsics (n,4: fx fy cx cy) and distortion (n,8), camera points (n,3) -> pixels."""
    x = Xc[:, 0] / Xc[:, 2]
    y = Xc[:, 1] / Xc[:, 2]
    k1, k2, p1, p2, k3, k4, k5, k6 = dist.T
    r2 = x * x + y * y
    radial = (1 + r2 * (k1 + r2 * (k2 + r2 * k3))) / (1 + r2 * (k4 + r2 * (k5 + r2 * k6)))
    xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
    yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
    return np.stack([intr[:, 0] * xd + intr[:, 2], intr[:, 1] * yd + intr[:, 3]], axis=1)


class _Problem:
    """Parameter layout and residuals of the joint fit."""

    def __init__(self, n_cams: int, placements: list[int], model: str, obs: list[Observation], object_points,
                 motion: bool = False):
        self.n_cams = n_cams
        # board block: pose (6), and with motion its angular and linear velocity (6 more) about
        # the placement's median exposure time, to first order over the cameras' time offsets
        self.nb = 12 if motion else 6
        self.free_dist = DISTORTION_MODELS[model]
        self.n_intr = 4 + len(self.free_dist)
        self.placements = placements
        self.place_index = {p: i for i, p in enumerate(placements)}
        self.o_intr = 0
        self.o_extr = self.n_intr * n_cams
        self.o_board = self.o_extr + 6 * (n_cams - 1)
        self.n_params = self.o_board + self.nb * len(placements)
        self.cam = np.concatenate([np.full(len(o.ids), o.camera) for o in obs])
        self.place = np.concatenate([np.full(len(o.ids), self.place_index[o.placement]) for o in obs])
        self.obj = np.concatenate([object_points[o.ids] for o in obs])
        self.uv = np.concatenate([o.image_points for o in obs]).astype(float)
        self.obs_of_point = np.concatenate([np.full(len(o.ids), k) for k, o in enumerate(obs)])
        self.n_obs = len(obs)
        self.obs_cam = np.array([o.camera for o in obs])
        self.obs_place = np.array([self.place_index[o.placement] for o in obs])
        self.fixed_dist = np.zeros((n_cams, 8))
        ref = {}
        if motion:
            by_place = defaultdict(list)
            for o in obs:
                if o.time_s is not None:
                    by_place[o.placement].append(o.time_s)
            ref = {p: float(np.median(ts)) for p, ts in by_place.items()}
        self.dt = np.concatenate([np.full(len(o.ids), 0.0 if o.time_s is None or o.placement not in ref
                                          else o.time_s - ref[o.placement]) for o in obs]) if obs else np.zeros(0)

    def pack(self, cams: list[Camera], board_poses: dict[int, tuple[np.ndarray, np.ndarray]]) -> np.ndarray:
        x = np.zeros(self.n_params)
        for c, cam in enumerate(cams):
            d = cam.dist8
            self.fixed_dist[c] = d
            x[c * self.n_intr:(c + 1) * self.n_intr] = [cam.fx, cam.fy, cam.cx, cam.cy] + [d[i] for i in self.free_dist]
            if c > 0:
                o = self.o_extr + 6 * (c - 1)
                x[o:o + 3] = rodrigues_from_rotation(cam.R)
                x[o + 3:o + 6] = cam.t
        for p, (R, t) in board_poses.items():
            o = self.o_board + self.nb * self.place_index[p]
            x[o:o + 3] = rodrigues_from_rotation(R)
            x[o + 3:o + 6] = t
        return x

    def unpack_cameras(self, x: np.ndarray, template: list[Camera], model_dist_size: int) -> list[Camera]:
        intr, dist = self._intrinsics(x)
        Rc, tc = self._extrinsics(x)
        out = []
        for c, cam in enumerate(template):
            K = np.array([[intr[c, 0], 0, intr[c, 2]], [0, intr[c, 1], intr[c, 3]], [0, 0, 1.0]])
            out.append(cam.copy(K=K, dist=dist[c, :model_dist_size].copy(), R=Rc[c], t=tc[c]))
        return out

    def board_velocities(self, x: np.ndarray) -> np.ndarray:
        """(P, 6) angular (rad/s) and linear (m/s) velocity of each placement's board; zeros
        without the motion model."""
        b = x[self.o_board:].reshape(-1, self.nb)
        return b[:, 6:12] if self.nb == 12 else np.zeros((len(b), 6))

    def board_poses(self, x: np.ndarray) -> dict[int, tuple[np.ndarray, np.ndarray]]:
        b = x[self.o_board:].reshape(-1, self.nb)
        Rb = _rodrigues_batch(b[:, :3])
        return {p: (Rb[i], b[i, 3:].copy()) for p, i in self.place_index.items()}

    def _intrinsics(self, x):
        blocks = x[:self.o_extr].reshape(self.n_cams, self.n_intr)
        dist = self.fixed_dist.copy()
        for j, i in enumerate(self.free_dist):
            dist[:, i] = blocks[:, 4 + j]
        return blocks[:, :4], dist

    def _extrinsics(self, x):
        e = x[self.o_extr:self.o_board].reshape(-1, 6)
        R = np.concatenate([np.eye(3)[None], _rodrigues_batch(e[:, :3])]) if len(e) else np.eye(3)[None]
        t = np.concatenate([np.zeros((1, 3)), e[:, 3:]])
        return R, t

    def residuals(self, x: np.ndarray, mask: np.ndarray | None = None) -> np.ndarray:
        intr, dist = self._intrinsics(x)
        Rc, tc = self._extrinsics(x)
        b = x[self.o_board:].reshape(-1, self.nb)
        Rb = _rodrigues_batch(b[:, :3])
        sel = slice(None) if mask is None else mask
        place, cam, obj = self.place[sel], self.cam[sel], self.obj[sel]
        Xb = np.einsum("nij,nj->ni", Rb[place], obj)
        Xw = Xb + b[place, 3:6]
        if self.nb == 12:
            bp = b[place]
            Xw = Xw + self.dt[sel][:, None] * (np.cross(bp[:, 6:9], Xb) + bp[:, 9:12])
        Xc = np.einsum("nij,nj->ni", Rc[cam], Xw) + tc[cam]
        return (_project(intr[cam], dist[cam], Xc) - self.uv[sel]).ravel()

    def jacobian_blocks(self, x: np.ndarray, mask: np.ndarray):
        """Per-row derivatives (forward differences): each residual depends only on its camera's
        intrinsics and pose and its board's pose, so one perturbation serves all cameras (or all
        boards) at once. Returns (J_intr (2n, n_intr), J_extr (2n, 6), J_board (2n, 6))."""
        r0 = self.residuals(x, mask)

        def column(offsets, h: float):
            xp = x.copy()
            xp[offsets] += h
            return (self.residuals(xp, mask) - r0) / h

        n = 2 * int(mask.sum())
        J_intr = np.zeros((n, self.n_intr))
        for j in range(self.n_intr):
            idx = np.arange(self.n_cams) * self.n_intr + j
            h = 1e-4 if j < 4 else 1e-7   # pixels for fx fy cx cy, unitless for distortion
            J_intr[:, j] = column(idx, h)
        J_extr = np.zeros((n, 6))
        if self.n_cams > 1:
            for j in range(6):
                J_extr[:, j] = column(self.o_extr + 6 * np.arange(self.n_cams - 1) + j, 1e-7)
        J_board = np.zeros((n, self.nb))
        for j in range(self.nb):
            J_board[:, j] = column(self.o_board + self.nb * np.arange(len(self.placements)) + j,
                                   1e-7 if j < 6 else 1e-4)
        return J_intr, J_extr, J_board

    def normal_equations(self, x: np.ndarray, mask: np.ndarray, weights: np.ndarray):
        """Gauss-Newton blocks: A (camera params, dense), B (camera x board), D (6x6 per board),
        gradients g_cam, g_board and the weighted cost, for rows `mask` with per-point weights."""
        r = self.residuals(x, mask)
        J_intr, J_extr, J_board = self.jacobian_blocks(x, mask)
        w = np.repeat(weights, 2)
        n_c = self.o_board
        A = np.zeros((n_c, n_c))
        nb = self.nb
        B = np.zeros((n_c, nb * len(self.placements)))
        D = np.zeros((len(self.placements), nb, nb))
        g_c = np.zeros(n_c)
        g_b = np.zeros((len(self.placements), nb))
        # rows of one observation are contiguous (points are stored observation by observation)
        counts = np.bincount(self.obs_of_point[mask], minlength=self.n_obs) * 2
        ends = np.cumsum(counts)
        for k in np.nonzero(counts)[0]:
            rows = slice(ends[k] - counts[k], ends[k])
            c, p = self.obs_cam[k], self.obs_place[k]
            wk, rk, Jb = w[rows], r[rows], J_board[rows]
            Jc = J_intr[rows] if c == 0 else np.hstack([J_intr[rows], J_extr[rows]])
            cols = self.camera_columns(c)
            Jc_w = Jc * wk[:, None]
            A[np.ix_(cols, cols)] += Jc_w.T @ Jc
            B[cols, nb * p:nb * p + nb] += Jc_w.T @ Jb
            D[p] += (Jb * wk[:, None]).T @ Jb
            g_c[cols] += Jc_w.T @ rk
            g_b[p] += Jb.T @ (wk * rk)
        if nb == 12:
            # a faint prior holds the velocity of a board seen at one instant only (its columns are zero)
            v = x[self.o_board:].reshape(-1, nb)[:, 6:]
            D[:, 6:, 6:] += VELOCITY_PRIOR * np.eye(6)[None]
            g_b[:, 6:] += VELOCITY_PRIOR * v
        return A, B, D, g_c, g_b, float(np.sum(w * r * r)) + self.prior_cost(x)

    def prior_cost(self, x: np.ndarray) -> float:
        if self.nb != 12:
            return 0.0
        v = x[self.o_board:].reshape(-1, self.nb)[:, 6:]
        return VELOCITY_PRIOR * float(np.sum(v * v))

    def camera_columns(self, c: int) -> np.ndarray:
        cols = list(range(c * self.n_intr, (c + 1) * self.n_intr))
        if c > 0:
            cols += list(range(self.o_extr + 6 * (c - 1), self.o_extr + 6 * c))
        return np.array(cols)

    def schur_solve(self, A, B, D, g_c, g_b, lam: float):
        """Solve (H + lam·diag(H)) δ = −g with the board poses eliminated block by block."""
        nb = self.nb
        A_d = A + lam * np.diag(np.diag(A))
        D_d = D + lam * np.einsum("nii->ni", D)[:, :, None] * np.eye(nb)[None]
        D_inv = np.linalg.inv(D_d + 1e-18 * np.eye(nb)[None])
        P = len(self.placements)
        Bb = B.reshape(B.shape[0], P, nb)
        BDinv = np.einsum("cpi,pij->cpj", Bb, D_inv)
        S = A_d - np.einsum("cpj,dpj->cd", BDinv, Bb)
        rhs = -g_c + np.einsum("cpj,pj->c", BDinv, g_b)
        d_c = np.linalg.solve(S, rhs)
        d_b = np.einsum("pij,pj->pi", D_inv, -g_b - np.einsum("cpi,c->pi", Bb, d_c))
        return np.concatenate([d_c, d_b.ravel()]), S


def _levenberg_marquardt(prob: _Problem, x: np.ndarray, mask: np.ndarray, *, huber_px: float | None,
                         max_iter: int = 100) -> tuple[np.ndarray, dict]:
    """Levenberg–Marquardt on the Schur-reduced normal equations; with huber_px, iteratively
    reweighted (Huber weights on each point's error) so that gross outliers do not pull the fit."""
    def weights_at(xv):
        if huber_px is None:
            return np.ones(int(mask.sum()))
        e = np.linalg.norm(prob.residuals(xv, mask).reshape(-1, 2), axis=1)
        return np.where(e <= huber_px, 1.0, huber_px / np.maximum(e, 1e-12))

    lam = 1e-3
    w = weights_at(x)
    A, B, D, g_c, g_b, cost = prob.normal_equations(x, mask, w)
    info = {"iterations": 0, "converged": False}
    for it in range(max_iter):
        info["iterations"] = it + 1
        step, _ = prob.schur_solve(A, B, D, g_c, g_b, lam)
        x_new = x + step
        r_new = prob.residuals(x_new, mask)
        cost_new = float(np.sum(np.repeat(w, 2) * r_new * r_new)) + prob.prior_cost(x_new)
        if np.isfinite(cost_new) and cost_new < cost:
            small = (cost - cost_new) < 1e-12 * cost or np.abs(step).max() < 1e-12 * (np.abs(x).max() + 1)
            x = x_new
            lam = max(lam / 3, 1e-12)
            w = weights_at(x)
            A, B, D, g_c, g_b, cost = prob.normal_equations(x, mask, w)
            if small:
                info["converged"] = True
                break
        else:
            lam *= 4
            if lam > 1e12:
                info["converged"] = True  # no step reduces the cost: at the minimum to machine precision
                break
    info["cost"] = cost
    info["normal_equations"] = (A, B, D)
    return x, info


# ---- initialisation ---------------------------------------------------------------------
def _pose_inverse(R, t):
    return R.T, -R.T @ t


def _compose(Ra, ta, Rb, tb):
    """(a ∘ b): X -> Ra (Rb X + tb) + ta."""
    return Ra @ Rb, Ra @ tb + ta


def _mean_rotation(Rs: list[np.ndarray]) -> np.ndarray:
    """Chordal L2 mean, after dropping rotations far from the element-wise median."""
    Rs = np.array(Rs)
    med = np.median(Rs, axis=0)
    U, _, Vt = np.linalg.svd(med)
    ref = U @ Vt
    ang = np.degrees(np.arccos(np.clip((np.einsum("nij,ij->n", Rs, ref) - 1) / 2, -1, 1)))
    keep = ang <= max(2.0, 3 * np.median(ang))
    U, _, Vt = np.linalg.svd(Rs[keep].sum(axis=0))
    R = U @ Vt
    if np.linalg.det(R) < 0:
        U[:, -1] *= -1
        R = U @ Vt
    return R


def _init_camera(name: str, size, obs: list[Observation], object_points, model: str):
    """Intrinsics and per-view board poses of one camera by OpenCV's planar calibration."""
    import cv2

    flags = 0
    free = DISTORTION_MODELS[model]
    if model == "rational":
        flags |= cv2.CALIB_RATIONAL_MODEL
    if 2 not in free:
        flags |= cv2.CALIB_ZERO_TANGENT_DIST
    for i, f in ((0, cv2.CALIB_FIX_K1), (1, cv2.CALIB_FIX_K2), (4, cv2.CALIB_FIX_K3)):
        if i not in free:
            flags |= f
    objs = [object_points[o.ids].astype(np.float32) for o in obs]
    imgs = [o.image_points.astype(np.float32).reshape(-1, 1, 2) for o in obs]
    # OpenCV's calibration grows fast with the view count; a spread subset starts the joint fit
    subset = np.unique(np.linspace(0, len(obs) - 1, min(len(obs), INIT_VIEWS)).round().astype(int))
    try:
        rms, K, dist, _, _ = cv2.calibrateCamera([objs[i] for i in subset], [imgs[i] for i in subset],
                                                 tuple(size), None, None, flags=flags)
    except cv2.error as exc:
        raise InputError(f"OpenCV's initial calibration failed: {exc.err}", camera=name,
                         fix="check the detections (at least 3 views of the board at different tilts)") from exc
    poses = []
    for obj, img in zip(objs, imgs):
        ok, rvec, tvec = cv2.solvePnP(obj, img, K, dist, flags=cv2.SOLVEPNP_IPPE)
        if not ok:
            ok, rvec, tvec = cv2.solvePnP(obj, img, K, dist)
        poses.append((cv2.Rodrigues(rvec)[0], tvec.ravel()))
    return K, dist.ravel(), poses, float(rms)


def _tilts_deg(poses) -> np.ndarray:
    """Angle between each board's normal and the camera's optical axis."""
    return np.array([np.degrees(np.arccos(min(1.0, abs(R[2, 2])))) for R, _ in poses])


def _spanning_tree(n_cams: int, shared: dict[tuple[int, int], list[int]], names: list[str]) -> list[tuple[int, int]]:
    """Edges (parent, child) from camera 0, preferring pairs that share the most placements."""
    order, seen = [], {0}
    queue = deque([0])
    while queue:
        a = queue.popleft()
        partners = sorted(((len(v), b) for (x, b), v in shared.items() if x == a and b not in seen), reverse=True)
        for _, b in partners:
            if b not in seen:
                seen.add(b)
                order.append((a, b))
                queue.append(b)
    lost = [names[c] for c in range(n_cams) if c not in seen]
    if lost:
        raise InputError(f"camera(s) {', '.join(lost)} never saw the board at the same time as camera "
                         f"{names[0]!r} or a camera linked to it, so their pose cannot be found",
                         fix="record placements where the board is in view of these cameras and another at once")
    return order


# ---- the fit ----------------------------------------------------------------------------
def calibrate_rig(names: list[str], sizes: list[tuple[int, int]], observations: list[Observation],
                  object_points: np.ndarray, *, model: str = "k1k2p1p2k3", loss_scale_px: float = 1.0,
                  outlier_sigma: float = 4.0, board_motion: bool | None = None) -> CalibrationResult:
    """Jointly calibrate the rig from board observations. Raises InputError when the data cannot
    determine a parameter; softer problems go to report['warnings']."""
    if model not in DISTORTION_MODELS:
        raise InputError(f"unknown distortion model {model!r}", fix="use one of " + ", ".join(DISTORTION_MODELS))
    n_cams = len(names)
    warnings = []
    by_cam = defaultdict(list)
    for o in observations:
        if len(o.ids) >= 4:
            by_cam[o.camera].append(o)
    for c, name in enumerate(names):
        n = len(by_cam[c])
        if n == 0:
            raise InputError("the board was never found in this camera's images", camera=name,
                             fix="check the board description, the lighting, or drop the camera")
        if n < MIN_VIEWS:
            raise InputError(f"the board was found in only {n} image(s); at least {MIN_VIEWS} views at different "
                             "tilts are needed to constrain focal length and principal point", camera=name)

    dist_size = 8 if model == "rational" else 5
    cams, cam_board = [], []
    for c, name in enumerate(names):
        K, dist, poses, _ = _init_camera(name, sizes[c], by_cam[c], object_points, model)
        tilts = _tilts_deg(poses)
        if tilts.max() < MIN_TILT_DEG:
            raise InputError(f"all {len(poses)} views are nearly fronto-parallel (largest board tilt "
                             f"{tilts.max():.1f}°): focal length cannot be told from distance", camera=name,
                             fix="add views with the board tilted by 20–45° to the camera")
        cams.append(Camera(name, sizes[c][0], sizes[c][1], K, dist[:dist_size]))
        cam_board.append({o.placement: pose for o, pose in zip(by_cam[c], poses)})

    # relative poses from co-visible placements, chained from camera 1
    shared = {}
    for a in range(n_cams):
        for b in range(n_cams):
            if a != b:
                common = sorted(set(cam_board[a]) & set(cam_board[b]))
                if common:
                    shared[(a, b)] = common
    cam_R = {0: np.eye(3)}
    cam_t = {0: np.zeros(3)}
    for a, b in _spanning_tree(n_cams, shared, names):
        rel = [_compose(*cam_board[b][p], *_pose_inverse(*cam_board[a][p])) for p in shared[(a, b)]]  # a -> b
        R_ba = _mean_rotation([r for r, _ in rel])
        t_ba = np.median([t for _, t in rel], axis=0)
        cam_R[b], cam_t[b] = _compose(R_ba, t_ba, cam_R[a], cam_t[a])
    for c in range(n_cams):
        cams[c] = cams[c].copy(R=cam_R[c], t=cam_t[c])

    placements = sorted({o.placement for c in by_cam for o in by_cam[c]})
    boards = {}
    for p in placements:
        best = max((c for c in range(n_cams) if p in cam_board[c]),
                   key=lambda c: len(next(o.ids for o in by_cam[c] if o.placement == p)))
        Rw, tw = _pose_inverse(cams[best].R, cams[best].t)
        boards[p] = _compose(Rw, tw, *cam_board[best][p])

    obs = [o for c in range(n_cams) for o in by_cam[c]]
    if board_motion is None:   # with exposure times: when one placement's views were exposed apart
        board_motion = any(len({o.time_s for o in group}) > 1 for group in _by_placement(obs).values()
                           if all(o.time_s is not None for o in group))
    prob = _Problem(n_cams, placements, model, obs, object_points, motion=bool(board_motion))
    x0 = prob.pack(cams, boards)
    everything = np.ones(len(prob.cam), dtype=bool)

    x, _ = _levenberg_marquardt(prob, x0, everything, huber_px=loss_scale_px)
    err = np.linalg.norm(prob.residuals(x).reshape(-1, 2), axis=1)
    sigma = np.sqrt(np.median(err ** 2) / (2 * np.log(2)))  # per-axis sigma of a 2D Gaussian
    inlier = err <= max(outlier_sigma * sigma, 0.5)
    x, info = _levenberg_marquardt(prob, x, inlier, huber_px=None)
    if not info["converged"]:
        warnings.append(f"the final fit stopped after {info['iterations']} iterations before converging")
    result_cams = prob.unpack_cameras(x, cams, dist_size)
    residual_all = prob.residuals(x).reshape(-1, 2)
    err_all = np.linalg.norm(residual_all, axis=1)

    std = _parameter_std(prob, info, inlier)
    rig = Rig(result_cams)
    report = _report(rig, prob, obs, residual_all, err_all, inlier, std, model, warnings)
    for c, entry in enumerate(report["cameras"]):
        entry["intrinsic_rms_px"] = _intrinsic_rms(result_cams[c], by_cam[c], object_points, model,
                                                   loss_scale_px, outlier_sigma)
    report["board_motion"] = _motion_report(prob, x) if prob.nb == 12 else None
    return CalibrationResult(rig=rig, report=report, residuals_px=residual_all, inlier=inlier,
                             board_poses=prob.board_poses(x))


def _by_placement(obs: list[Observation]) -> dict[int, list[Observation]]:
    groups = defaultdict(list)
    for o in obs:
        groups[o.placement].append(o)
    return groups


def _motion_report(prob: _Problem, x: np.ndarray) -> dict:
    """The board motion model's figures: the spread of exposure times it bridged and the
    velocities it found (placements seen at more than one instant)."""
    vel = prob.board_velocities(x)
    spread = np.zeros(len(prob.placements))
    for p, i in prob.place_index.items():
        d = prob.dt[prob.place == i]
        spread[i] = float(d.max() - d.min()) if len(d) else 0.0
    moving = spread > 0
    speed = np.linalg.norm(vel[:, 3:], axis=1)[moving]
    rate = np.degrees(np.linalg.norm(vel[:, :3], axis=1))[moving]
    return {"placements_with_time_spread": int(moving.sum()),
            "max_time_spread_s": float(spread.max()) if len(spread) else 0.0,
            "median_speed_m_s": float(np.median(speed)) if len(speed) else 0.0,
            "max_speed_m_s": float(speed.max()) if len(speed) else 0.0,
            "median_rate_deg_s": float(np.median(rate)) if len(rate) else 0.0}


def _intrinsic_rms(cam: Camera, obs: list[Observation], object_points, model: str, loss_scale_px: float,
                   outlier_sigma: float) -> float:
    """The camera's reprojection RMS with its intrinsics fitted to its own views alone, each
    view with its own board pose (no rig): the figure single-camera calibration tools report
    (e.g. Caliscope's per-camera `error`). Above it, the joint RMS holds what the rig
    constraint costs, e.g. the board moving between the exposures of free-running cameras."""
    import cv2

    single = [Observation(0, i, o.ids, o.image_points, o.label) for i, o in enumerate(obs)]
    prob = _Problem(1, list(range(len(single))), model, single, object_points)
    base = cam.copy(R=np.eye(3), t=np.zeros(3))
    poses = {}
    for i, o in enumerate(single):
        obj = object_points[o.ids].astype(np.float64)
        ok, rvec, tvec = cv2.solvePnP(obj, o.image_points.astype(np.float64), cam.K, cam.dist)
        poses[i] = (cv2.Rodrigues(rvec)[0], tvec.ravel())
    x = prob.pack([base], poses)
    everything = np.ones(len(prob.cam), dtype=bool)
    x, _ = _levenberg_marquardt(prob, x, everything, huber_px=loss_scale_px)
    err = np.linalg.norm(prob.residuals(x).reshape(-1, 2), axis=1)
    sigma = np.sqrt(np.median(err ** 2) / (2 * np.log(2)))
    inlier = err <= max(outlier_sigma * sigma, 0.5)
    x, _ = _levenberg_marquardt(prob, x, inlier, huber_px=None)
    err = np.linalg.norm(prob.residuals(x).reshape(-1, 2), axis=1)
    return float(np.sqrt(np.mean(err[inlier] ** 2)))


def _parameter_std(prob: _Problem, info: dict, inlier: np.ndarray) -> np.ndarray:
    """Standard deviations of the camera parameters (board poses marginalised by the Schur
    complement), scaled by the residual variance."""
    A, B, D = info["normal_equations"]
    dof = max(1, 2 * int(inlier.sum()) - prob.n_params)
    _, S = prob.schur_solve(A, B, D, np.zeros(A.shape[0]), np.zeros((len(D), prob.nb)), 0.0)
    try:
        cov = np.linalg.inv(S) * (info["cost"] / dof)
    except np.linalg.LinAlgError:
        cov = np.linalg.pinv(S) * (info["cost"] / dof)
    return np.sqrt(np.clip(np.diag(cov), 0, None))


def _coverage(cam: Camera, uv: np.ndarray, cells: int = 8) -> float:
    """Fraction of a cells x cells grid over the sensor that holds at least one detected point."""
    if len(uv) == 0:
        return 0.0
    i = np.clip((uv[:, 0] / cam.width * cells).astype(int), 0, cells - 1)
    j = np.clip((uv[:, 1] / cam.height * cells).astype(int), 0, cells - 1)
    return float(len(set(zip(i.tolist(), j.tolist()))) / cells ** 2)


def _weak_parameters(cam: Camera, std: dict) -> list[str]:
    """Warnings naming each parameter the data leave poorly determined."""
    out = []
    for key, value in (("fx", cam.fx), ("fy", cam.fy)):
        if std[key] > 0.01 * value:
            out.append(f"{cam.name}: {key} is poorly constrained (±{std[key] / value:.1%}); add views with the board "
                       "tilted 20–45°")
    for key, size in (("cx", cam.width), ("cy", cam.height)):
        if std[key] > 0.02 * size:
            out.append(f"{cam.name}: {key} is poorly constrained (±{std[key]:.1f} px); add tilted views near the "
                       "image corners")
    for j, name in enumerate(DIST_NAMES):
        if name in std and std[name] > max(0.05, abs(cam.dist8[j])):
            out.append(f"{cam.name}: distortion {name} is not determined by the data (±{std[name]:.3g}); cover more "
                       "of the sensor or choose a simpler --model")
    return out


def _report(rig, prob, obs, residual, err, inlier, std, model, warnings) -> dict:
    rel = rig.relative_to_first()
    cams = []
    free = prob.free_dist
    for c, cam in enumerate(rig):
        m = prob.cam == c
        s = std[c * prob.n_intr:(c + 1) * prob.n_intr]
        std_d = {"fx": s[0], "fy": s[1], "cx": s[2], "cy": s[3]}
        std_d.update({DIST_NAMES[i]: s[4 + j] for j, i in enumerate(free)})
        if c > 0:
            e = std[prob.o_extr + 6 * (c - 1):prob.o_extr + 6 * c]
            std_d.update({"rx_deg": np.degrees(e[0]), "ry_deg": np.degrees(e[1]), "rz_deg": np.degrees(e[2]),
                          "tx_m": e[3], "ty_m": e[4], "tz_m": e[5]})
        views = len({o.placement for o in obs if o.camera == c})
        coverage = _coverage(cam, prob.uv[m & inlier])
        if coverage < 0.5:
            warnings.append(f"{cam.name}: detections cover only {coverage:.0%} of the sensor (8x8 cells); distortion "
                            "is extrapolated elsewhere")
        warnings += _weak_parameters(cam, std_d)
        cams.append({
            "name": cam.name, "rms_px": float(np.sqrt(np.mean(err[m & inlier] ** 2))),
            "fx": cam.fx, "fy": cam.fy, "cx": cam.cx, "cy": cam.cy,
            "dist": {DIST_NAMES[i]: float(cam.dist8[i]) for i in range(len(cam.dist))},
            "views_used": views, "points_used": int((m & inlier).sum()), "outliers": int((m & ~inlier).sum()),
            "std": {k: float(v) for k, v in std_d.items()}, "coverage": coverage,
            "hfov_deg": cam.fov_deg()[0], "vfov_deg": cam.fov_deg()[1],
            "distance_to_cam1_m": rel[c]["distance_m"], "angle_to_cam1_deg": rel[c]["angle_deg"],
        })
    images = []
    ends = np.cumsum([len(o.ids) for o in obs])  # points are stored observation by observation
    for k, o in enumerate(obs):
        rows = slice(ends[k] - len(o.ids), ends[k])
        e, ok = err[rows], inlier[rows]
        images.append({"camera": rig[o.camera].name, "placement": int(o.placement), "label": o.label,
                       "n_points": len(o.ids), "outliers": int((~ok).sum()),
                       "rms_px": float(np.sqrt(np.mean(e[ok] ** 2))) if ok.any() else None})
    return {"rms_px": float(np.sqrt(np.mean(err[inlier] ** 2))), "mean_error_px": float(np.mean(err[inlier])),
            "n_points": int(len(err)), "n_outliers": int((~inlier).sum()), "model": model,
            "n_parameters": int(prob.n_params), "n_placements": len(prob.placements),
            "cameras": cams, "images": images, "warnings": warnings, "world_frame": f"camera {rig[0].name}"}
