"""Local canopy velocity between consecutive frame sets (paper 001, Sec. V.C).

Two methods, as in the paper, and the vent velocity used to take out the solid-body motion:

    klt_velocity(img_a, img_b, points_xyz, camera, dt_s, ...)   image-based: the frame-k cloud
        points are projected into one camera and tracked into frame k+1 with pyramidal
        Lucas-Kanade (forward-backward checked); the pixel motion becomes metres through the
        camera model at each point's depth.
    cpd_velocity(xyz_a, xyz_b, dt_s, ...)   point-set based: coherent point drift (core/products/cpd.py)
        deforms cloud k onto cloud k+1 (or any later cloud: dt_s is the pair's time apart), in
        2D (the X-Y plane of `plane_R`) or in 3D.
    vent_velocity(track_times, track_xyz_smooth, t)   the vent centre's velocity from its
        smoothed track (local quadratic fit), to subtract with VelocityField.subtract.

Both methods give a VelocityField in the world frame of the take (camera 1, metres, m/s).
An "in-plane" field (KLT, CPD 2D) carries only the velocity components in its plane; its
`plane_normal` says which component is missing. Points are not selected here: prethreshold the
cloud (e.g. to the skirt, as the paper does) before calling.
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace

import cv2
import numpy as np

from ..geometry.camera import Camera
from .cpd import register_nonrigid
from ..errors import InputError
from ..reconstruction.features import to_8bit

# CPD's coherence weight for consecutive frame sets (see cpd_velocity); over frame sets N apart
# the motion is N times larger against the same noise, and lam / N measured best there
# (1280x800 synthetic take, 2D, N = 5, 10, 20: within the grid lam / 3 .. 3 lam)
CPD_LAM_CONSECUTIVE = 2e4

KLT_REJECTIONS = ("behind_camera", "outside_image", "not_tracked", "forward_backward", "left_image")


@dataclass
class VelocityField:
    """Velocities measured at points of frame k.

    positions: (n, 3) world, m (the frame-k points the velocities belong to)
    velocity:  (n, 3) world, m/s; NaN where not valid; for an in-plane field its component
               along plane_normal is zero by construction (not measured)
    valid:     (n,) bool
    method:    "klt", "cpd2d" or "cpd3d"
    plane_normal: (3,) world unit vector of the unmeasured direction, None for a 3D field
    stats:     counts, rejections by reason, solver diagnostics
    """

    positions: np.ndarray
    velocity: np.ndarray
    valid: np.ndarray
    method: str
    plane_normal: np.ndarray | None = None
    stats: dict = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.positions)

    def in_plane(self, v: np.ndarray) -> np.ndarray:
        """v (3,) or (n, 3) without its component along plane_normal (unchanged for 3D)."""
        v = np.asarray(v, dtype=float)
        if self.plane_normal is None:
            return v
        n = self.plane_normal
        return v - (v @ n)[..., None] * n

    def subtract(self, v_ref: np.ndarray) -> "VelocityField":
        """The field relative to a reference velocity (e.g. the vent's): v - v_ref, with only
        v_ref's in-plane part taken off an in-plane field. v_ref is (3,) or (n, 3) world m/s."""
        v_ref = np.asarray(v_ref, dtype=float)
        if v_ref.shape not in ((3,), self.velocity.shape):
            raise InputError(f"reference velocity has shape {v_ref.shape}, expected (3,) or {self.velocity.shape}",
                             fix="give one world-frame velocity, or one per point")
        if not np.all(np.isfinite(v_ref)):
            raise InputError("reference velocity is not finite (NaN: e.g. the vent track has no sample near "
                             "this time)", fix="choose a time inside the smoothed vent track")
        stats = dict(self.stats)
        if v_ref.shape == (3,):
            stats["subtracted_m_s"] = self.in_plane(v_ref).tolist()
        return replace(self, velocity=self.velocity - self.in_plane(v_ref), stats=stats)

    def summary(self) -> dict:
        """Median and 95th-percentile speed and the mean velocity vector of the valid points."""
        v = self.velocity[self.valid]
        speed = np.linalg.norm(v, axis=1)
        return {"method": self.method, "n": len(self), "n_valid": int(self.valid.sum()),
                "median_speed_m_s": float(np.median(speed)) if len(v) else float("nan"),
                "p95_speed_m_s": float(np.percentile(speed, 95)) if len(v) else float("nan"),
                "mean_velocity_m_s": v.mean(axis=0).tolist() if len(v) else [float("nan")] * 3}


# ---- checks -------------------------------------------------------------------------------------
def _check_dt(dt_s) -> float:
    dt = float(dt_s)
    if not np.isfinite(dt) or dt <= 0:
        raise InputError(f"time step dt_s = {dt_s!r} must be a positive number of seconds",
                         fix="give the time between the two frame sets, e.g. 1 / fps")
    return dt


def _check_points(xyz, label: str) -> np.ndarray:
    pts = np.asarray(xyz, dtype=float)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise InputError(f"{label} has shape {pts.shape}, expected (n, 3) world points",
                         fix="pass Cloud.xyz of the frame's cloud")
    if len(pts) == 0:
        raise InputError(f"{label} is empty", fix="use a frame whose cloud has points (after any thresholding)")
    if not np.all(np.isfinite(pts)):
        raise InputError(f"{label} holds {int((~np.isfinite(pts)).any(axis=1).sum())} non-finite points",
                         fix="drop NaN rows before computing velocities")
    return pts


def _check_plane(plane_R) -> np.ndarray:
    R = np.eye(3) if plane_R is None else np.asarray(plane_R, dtype=float)
    if R.shape != (3, 3) or not np.all(np.isfinite(R)) or np.abs(R @ R.T - np.eye(3)).max() > 1e-6:
        raise InputError(f"plane_R must be a 3x3 rotation (rows = plane x, y and normal), got {R.tolist()}",
                         fix="pass Rig.rig_frame()[0]")
    return R


# ---- image-based: KLT -------------------------------------------------------------------------
def _klt_8bit(img_a: np.ndarray, img_b: np.ndarray, full_scale: float | None,
              gamma: float) -> tuple[np.ndarray, np.ndarray]:
    """Both images to 8-bit grey through the SAME mapping (brightness constancy is what KLT
    assumes). Without full_scale, 8-bit input is taken as is and deeper or float data are
    scaled by the 99.9th percentile of both images (12-bit samples in 16-bit containers
    would otherwise use a sixteenth of the range; a few hot pixels must not set the scale)."""
    if full_scale is None:
        if img_a.dtype == np.uint8 and img_b.dtype == np.uint8:
            full_scale = 255.0
        else:
            full_scale = float(np.percentile(np.concatenate([img_a.ravel(), img_b.ravel()]), 99.9))
            if not full_scale > 0:
                raise InputError("the images are black (99.9th percentile <= 0)", fix="check the frames")
    return to_8bit(img_a, full_scale, gamma), to_8bit(img_b, full_scale, gamma)


def klt_velocity(img_a: np.ndarray, img_b: np.ndarray, points_xyz: np.ndarray, camera: Camera, dt_s: float,
                 *, win: int = 21, levels: int = 3, fb_max_px: float = 0.5, full_scale: float | None = None,
                 gamma: float = 0.5, max_iter: int = 50, eps_px: float = 1e-3) -> VelocityField:
    """Velocity of frame-k points from their image motion in one camera (paper Eq. 1).

    img_a, img_b: the camera's images of frame sets k and k+1 (as recorded: distorted, any
    depth or float); points_xyz: (n, 3) world points of frame k, best those the camera
    observes (Cloud.cameras bit set: elsewhere it tracks whatever hides the point); dt_s:
    time from a to b.

    Each point is projected into img_a, tracked into img_b by pyramidal Lucas-Kanade (window
    `win`, `levels` pyramid levels above the image) and tracked back; a point whose return
    misses its start by more than fb_max_px is rejected. The image motion fixes the velocity
    only up to a component along the line of sight; the solution given is the one in the
    plane z_cam = Z (normal to the camera's optical axis) through the point, Z its camera
    depth: both pixel positions are unprojected at depth Z and differenced. For an undistorted
    pinhole this is exactly the paper's v_px * Z / f * frame_rate per image axis; with lens
    distortion it also undoes the local image scale of the distortion (a few per cent at the
    image corners of the ASPIRE lenses). A true velocity along the optical axis, v_z, appears
    as an in-plane error -v_z * (x/z, y/z) (normalized image coordinates of the point).

    Rejections are counted by reason in stats["rejected"] (KLT_REJECTIONS)."""
    dt = _check_dt(dt_s)
    pts = _check_points(points_xyz, "points_xyz")
    img_a, img_b = np.asarray(img_a), np.asarray(img_b)
    if img_a.shape != img_b.shape or img_a.shape[:2] != (camera.height, camera.width):
        raise InputError(f"images are {img_a.shape} and {img_b.shape}; camera {camera.name} is "
                         f"{camera.width}x{camera.height}", camera=camera.name,
                         fix="give both frames of this camera at the calibrated size")
    if fb_max_px <= 0 or win < 3 or levels < 0:
        raise InputError(f"need fb_max_px > 0, win >= 3 and levels >= 0 (got {fb_max_px}, {win}, {levels})")
    a8, b8 = _klt_8bit(img_a, img_b, full_scale, gamma)

    n = len(pts)
    reason = np.full(n, "", dtype=object)
    depth = camera.world_to_camera(pts)[:, 2]
    uv_a = camera.project(pts)
    reason[~(depth > 0)] = "behind_camera"
    inside = np.all(np.isfinite(uv_a), axis=1) & (uv_a[:, 0] >= 0) & (uv_a[:, 0] <= camera.width - 1) \
        & (uv_a[:, 1] >= 0) & (uv_a[:, 1] <= camera.height - 1)
    reason[(reason == "") & ~inside] = "outside_image"
    trackable = np.nonzero(reason == "")[0]

    uv_b = np.full((n, 2), np.nan)
    fb_err = np.full(n, np.nan)
    if len(trackable):
        lk = dict(winSize=(win, win), maxLevel=levels,
                  criteria=(cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, max_iter, eps_px))
        p0 = uv_a[trackable].astype(np.float32).reshape(-1, 1, 2)
        p1, ok_fwd, _ = cv2.calcOpticalFlowPyrLK(a8, b8, p0, None, **lk)
        p0_back, ok_back, _ = cv2.calcOpticalFlowPyrLK(b8, a8, p1, None, **lk)
        p1, p0_back = p1.reshape(-1, 2).astype(float), p0_back.reshape(-1, 2).astype(float)
        fb = np.linalg.norm(p0_back - uv_a[trackable], axis=1)
        tracked = (ok_fwd.ravel() == 1) & (ok_back.ravel() == 1)
        in_b = (p1[:, 0] >= 0) & (p1[:, 0] <= camera.width - 1) & (p1[:, 1] >= 0) & (p1[:, 1] <= camera.height - 1)
        why = np.where(~tracked, "not_tracked", np.where(~(fb <= fb_max_px), "forward_backward",
                                                         np.where(~in_b, "left_image", "")))
        reason[trackable] = why
        uv_b[trackable], fb_err[trackable] = p1, fb

    valid = reason == ""
    velocity = np.full((n, 3), np.nan)
    # differencing two unprojections at the same depth cancels the (tiny) round-trip error
    # of the camera model at the starting pixel
    moved = camera.unproject(uv_b[valid], depth=depth[valid]) - camera.unproject(uv_a[valid], depth=depth[valid])
    velocity[valid] = moved / dt
    pixel_step = np.linalg.norm(uv_b[valid] - uv_a[valid], axis=1)
    stats = {"camera": camera.name, "dt_s": dt, "n_points": n, "n_valid": int(valid.sum()),
             "rejected": {r: int((reason == r).sum()) for r in KLT_REJECTIONS},
             "median_fb_error_px": float(np.median(fb_err[valid])) if valid.any() else float("nan"),
             "median_pixel_step_px": float(np.median(pixel_step)) if valid.any() else float("nan")}
    return VelocityField(positions=pts, velocity=velocity, valid=valid, method="klt",
                         plane_normal=camera.optical_axis, stats=stats)


# ---- point-set based: coherent point drift ----------------------------------------------------
def _subsample(n: int, max_points: int, rng: np.random.Generator) -> np.ndarray:
    if n <= max_points:
        return np.arange(n)
    return np.sort(rng.choice(n, size=max_points, replace=False))


def cpd_velocity(xyz_a: np.ndarray, xyz_b: np.ndarray, dt_s: float, *, plane_R: np.ndarray | None = None,
                 dims: int = 2, max_points: int = 2000, max_target_points: int = 8000, seed: int = 0,
                 beta: float = 4.0, lam: float = CPD_LAM_CONSECUTIVE, w: float = 0.4, n_eig: int | None = None,
                 max_iter: int = 150, tol: float = 1e-6) -> VelocityField:
    """Velocity of the points of cloud a (frame k) from a non-rigid CPD registration of
    cloud a onto cloud b (frame k+1, or k+N: the products' --cpd-span): displacement / dt_s.

    dims=2 registers the clouds' X-Y coordinates in the frame whose rows are plane_R
    (x, y, normal; the paper's in-plane velocity: pass Rig.rig_frame()[0]; None = the world
    axes, i.e. camera 1's image plane); dims=3 registers the 3D points.

    Cloud a is reduced to at most max_points by a seeded random draw (the field is given at
    that subset), cloud b to at most max_target_points: CPD costs O(M N) per iteration. The
    target is kept larger on purpose: consecutive clouds largely hold the same fabric points
    (features re-detected after a sub-pixel motion), and thinning both clouds independently
    would replace those correspondences by the point spacing (~0.3 m on the ASPIRE canopy,
    far more than a frame's motion) as the noise CPD has to average out.

    beta, lam, w, n_eig, max_iter, tol: as core.products.cpd.register_nonrigid (beta and lam in units of
    the normalized clouds: both centred on cloud a's centroid and divided by their common RMS
    radius; n_eig < M restricts the field to the kernel's n_eig smoothest modes). The defaults
    are a strong coherence prior: one frame's motion is ~1 % of the canopy's radius and below
    the per-point noise of a cloud, and CPD's customary beta=2, lam=2 let the field follow that
    noise (on the 1280x800 synthetic take's pairwise clouds, 2D: 7.1 m/s RMS error against
    2.9 m/s with these, for a true in-plane speed of 8 m/s). The outlier weight w is well above
    0 because points seen in only one of the two frames (coverage changes, stray
    triangulations) must not pull the field."""
    dt = _check_dt(dt_s)
    a = _check_points(xyz_a, "cloud a (frame k)")
    b = _check_points(xyz_b, "cloud b (the later frame)")
    if dims not in (2, 3):
        raise InputError(f"dims = {dims!r}: give 2 (in-plane X-Y) or 3")
    if min(max_points, max_target_points) < 3:
        raise InputError(f"max_points = {max_points}, max_target_points = {max_target_points} are too few for a "
                         "registration", fix="give at least a few hundred")
    R = _check_plane(plane_R)
    rng = np.random.default_rng(seed)
    a = a[_subsample(len(a), max_points, rng)]
    b = b[_subsample(len(b), max_target_points, rng)]
    a_plane, b_plane = (a @ R.T)[:, :dims], (b @ R.T)[:, :dims]
    # both clouds about ONE centre (cloud a's centroid), one scale: the coherence prior then
    # pulls toward no motion. register_nonrigid's own normalization centres each cloud on its
    # own centroid, and the prior then pulls toward the centroid difference, which a change
    # of coverage between frames moves by far more than the canopy moves in one frame.
    centre = a_plane.mean(axis=0)
    scale = float(np.sqrt(np.mean(np.sum((np.concatenate([a_plane, b_plane]) - centre) ** 2, axis=1))))
    res = register_nonrigid((b_plane - centre) / scale, (a_plane - centre) / scale, beta=beta, lam=lam, w=w,
                            n_eig=None if n_eig is None else min(n_eig, len(a)), max_iter=max_iter, tol=tol,
                            normalize=False)
    displacement = np.zeros((len(a), 3))
    displacement[:, :dims] = res.displacement * scale
    velocity = displacement @ R / dt          # plane coordinates back to world axes
    stats = {"dt_s": dt, "n_source": len(a), "n_target": len(b), "dims": dims,
             "sigma2_m2": float(res.sigma2) * scale ** 2, "iterations": int(res.iterations),
             "converged": bool(res.converged), "reason": res.reason, "seconds": float(res.seconds)}
    return VelocityField(positions=a, velocity=velocity, valid=np.ones(len(a), bool), method=f"cpd{dims}d",
                         plane_normal=R[2].copy() if dims == 2 else None, stats=stats)


# ---- the vent ---------------------------------------------------------------------------------
def vent_velocity(track_times: np.ndarray, track_xyz_smooth: np.ndarray, t, *,
                  half_window_s: float | None = None, degree: int = 2) -> np.ndarray:
    """Velocity (m/s, world) of the vent centre at time(s) t from its smoothed track.

    A polynomial of `degree` in time is fitted by least squares to the track samples within
    half_window_s of t (default: two median sample spacings, i.e. a 5-point Savitzky-Golay
    derivative on an even track) and differentiated at t. Rows with NaN (rejected frames)
    are skipped. Returns (3,) for a scalar t, (m, 3) for m times; NaN where the window holds
    fewer than degree + 1 samples or none on one side of t (no extrapolation).

    For the velocity of a frame pair k -> k+1 (a displacement / dt), evaluate at the pair's
    mid-time (t_k + t_k+1) / 2: that is where a difference quotient is second-order accurate."""
    times = np.asarray(track_times, dtype=float)
    xyz = np.asarray(track_xyz_smooth, dtype=float)
    if times.ndim != 1 or xyz.shape != (len(times), 3):
        raise InputError(f"vent track times {times.shape} and positions {xyz.shape} do not match",
                         fix="pass Track3D.time_s and Track3D.xyz_smooth of the same track")
    if degree not in (1, 2, 3):
        raise InputError(f"degree = {degree!r}: give 1, 2 or 3")
    keep = np.isfinite(times) & np.all(np.isfinite(xyz), axis=1)
    times, xyz = times[keep], xyz[keep]
    if len(times) < degree + 1:
        raise InputError(f"the vent track has {len(times)} usable samples, fewer than the {degree + 1} a "
                         f"degree-{degree} fit needs", fix="track the vent (and smooth it) over more frames")
    if half_window_s is None:
        half_window_s = 2.0 * float(np.median(np.diff(np.sort(times))))
    if not half_window_s > 0:
        raise InputError(f"half_window_s = {half_window_s!r} must be positive (repeated track times?)")
    tq = np.atleast_1d(np.asarray(t, dtype=float))
    u = (times[None, :] - tq[:, None]) / half_window_s          # (m, n) in window units
    inside = np.abs(u) <= 1.0 + 1e-9
    powers = u[..., None] ** np.arange(degree + 1)               # (m, n, degree+1)
    wp = powers * inside[..., None]
    normal = np.einsum("mni,mnj->mij", wp, powers)
    rhs = np.einsum("mni,nk->mik", wp, xyz)
    enough = (inside.sum(axis=1) >= degree + 1) & np.any(inside & (u <= 0), axis=1) \
        & np.any(inside & (u >= 0), axis=1)
    out = np.full((len(tq), 3), np.nan)
    if enough.any():
        coef = np.linalg.solve(normal[enough], rhs[enough])     # (k, degree+1, 3)
        out[enough] = coef[:, 1, :] / half_window_s
    return out[0] if np.ndim(t) == 0 else out
