"""Synthetic take of the NASA ASPIRE uplook stereo system (paper 001, Secs. II-IV).

    make_uplook_take(out_dir, *, width=480, height=300, n_frames=40, fps=250.0, seed=0,
                     drops_per_camera=2, noise=True, calibration_placements=0,
                     flat_cards=4) -> Path of take.toml

Three cameras on the instrumentation ring (radius 0.296 m, 120 deg apart, baselines 0.513 m)
look up the vehicle axis at an inflated 80-gore disk-gap-band parachute (Table 1, D0 = 21.35 m,
projected diameter ~0.65 D0): bridle + riser + suspension lines put the skirt ~44 m up, the
disk edge ~48 m and the vent ~51 m. The footage is ray cast (open3d, 2x2 supersampling)
through the TRUE cameras, with rays from Camera.unproject, so it agrees exactly with the
camera model, distortion included. The canopy, riser and bridle legs are triangle meshes;
the 80 suspension lines and the gap radials (10 mm cylinders, far thinner than a pixel) are
drawn analytically: per pixel, the exact distance from its ray to the line's axis gives a
box-filtered coverage, hidden where fabric is in front.

The calibration written into the take is what the user believes: cameras 2 and 3 rotated by
a few tenths of a degree ("pose drift", Sec. IV.C). Each camera drops frames (resequencing,
Sec. IV.A), every image carries the camera's fixed gain pattern (flat-field correction,
Sec. IV.A) and 12-bit sensor noise, and flat-field cards (gray and white) are written for
each camera. Ground truth (true cameras, vent centre, projected area, canopy meshes, gain
maps, motion, recorded frames) goes to truth/, described by truth/truth.toml.

World frame of every file: camera 1 of the calibration (camera 1 at R = I, t = 0). The
vehicle frame used internally: origin at the ring centre, +z along the vehicle axis toward
the parachute, +x toward camera 1.

Timing: the exposure of slot k is at t_k = k / fps for every camera; the timestamps written
carry a per-camera, per-frame clock error of a few microseconds ("jitter"), as the paper's
synchronization to 13-25 us. The footage folder holds only the recorded frames.
"""
from __future__ import annotations

import math
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..geometry.camera import Camera, Rig
from ..errors import InputError
from ..geometry.rotation import rot_x, rot_y, rot_z, rotation_from_rodrigues
from ..runtime.staged_output import check_new_folder, write_folder
from ..footage.take import FORMAT, TAKE_FILE
from . import dgb_canopy as dgb
from .sensor import CONVERSION_DN_PER_E, EXPOSURE_DN, FULL_SCALE, READ_NOISE_DN  # noqa: F401  (the take's sensor)
from .sensor import expose as _expose, seeded_rng as _rng, write_png as _write_png
from .truth_files import write_csv as _write_csv, write_toml as _write_toml

TRUTH_FORMAT = "chutescope-truth/1"
CAMERA_NAMES = ("cam1", "cam2", "cam3")

# ASPIRE uplook rig (paper 001, Sec. III and Table 4)
RING_RADIUS = 0.296
HFOV_DEG = 47.8
VFOV_DEG = 31.5
CONVERGENCE_M = 45.0
SUPERSAMPLE = 2
CHUNK_RAYS = 1 << 22      # rays per block of _CameraView's precomputation (memory bound)

PRNU = 0.02                 # per-pixel gain non-uniformity (1 sigma)
COLUMN_GAIN = 0.01          # per-column gain structure (1 sigma)
VIGNETTING = 0.22           # gain loss in the image corners
GRAY_CARD, WHITE_CARD = 0.42, 0.82
N_CARDS = 4
JITTER_SIGMA_S = 2e-6
JITTER_MAX_S = 5e-6

SKY_LEVEL, SKY_GRADIENT = 0.84, 0.07
LINE_RADIANCE = 0.10
HARDWARE_RADIANCE = (0.06, 0.05)


# ---- rig --------------------------------------------------------------------------------------
def _look_rotation(z_axis: np.ndarray, x_hint: np.ndarray) -> np.ndarray:
    """Rotation (rows = camera x, y, z axes in the parent frame) with z along z_axis and x as
    close to x_hint as possible; y = z cross x (y down when x is right)."""
    z = z_axis / np.linalg.norm(z_axis)
    x = x_hint - z * (x_hint @ z)
    x /= np.linalg.norm(x)
    return np.stack([x, np.cross(z, x), z])


def vehicle_to_world() -> tuple[np.ndarray, np.ndarray]:
    """(R, t) with X_world = R X_vehicle + t (world = camera 1's frame)."""
    p1 = np.array([RING_RADIUS, 0.0, 0.0])
    R1 = _look_rotation(np.array([0, 0, CONVERGENCE_M]) - p1, np.array([0.0, 1.0, 0.0]))
    return R1, -R1 @ p1


def aspire_rig(width: int = 480, height: int = 300, seed: int = 0) -> Rig:
    """The true ASPIRE uplook rig at the given resolution, in camera 1's frame.

    Cameras on a ring of radius 0.296 m at 0, 120, 240 deg, each toed in to look at the
    vehicle axis 45 m up, image x tangential to the ring; hFOV 47.8 deg, vFOV 31.5 deg
    (fx = (W/2)/tan(hFOV/2), fy = (H/2)/tan(vFOV/2)); principal points a few pixels off
    centre and a small radial distortion, drawn from the seed."""
    rng = _rng(seed, 1)
    R_wv, t_wv = vehicle_to_world()
    fx = (width / 2) / math.tan(math.radians(HFOV_DEG) / 2)
    fy = (height / 2) / math.tan(math.radians(VFOV_DEG) / 2)
    px = width / 480.0
    cams = []
    for i, name in enumerate(CAMERA_NAMES):
        a = 2 * math.pi * i / 3
        p = RING_RADIUS * np.array([math.cos(a), math.sin(a), 0.0])
        R_cv = _look_rotation(np.array([0, 0, CONVERGENCE_M]) - p, np.array([-math.sin(a), math.cos(a), 0.0]))
        R = R_cv @ R_wv.T
        c = R_wv @ p + t_wv
        off = rng.uniform(1.5, 4.0, 2) * rng.choice([-1.0, 1.0], 2) * px
        K = np.array([[fx, 0, (width - 1) / 2 + off[0]], [0, fy, (height - 1) / 2 + off[1]], [0, 0, 1]])
        dist = np.array([-0.05 + rng.uniform(-0.006, 0.006), 0.012 + rng.uniform(-0.004, 0.004),
                         rng.uniform(-2e-4, 2e-4), rng.uniform(-2e-4, 2e-4), 0.0])
        cams.append(Camera(name, width, height, K, dist, R, -R @ c))
    cams[0] = cams[0].copy(R=np.eye(3), t=np.zeros(3))  # exactly, not to rounding
    return Rig(cams)


def drift_rig(rig: Rig, seed: int = 0) -> tuple[Rig, dict]:
    """The calibration the user believes: cameras 2.. rotated about their own centres by
    pitch (about camera x), yaw (y), roll (z) of 0.1-0.4 deg each, signs from the seed.
    R_believed = R_drift @ R_true. Camera 1 (the world frame) is unchanged."""
    rng = _rng(seed, 2)
    cams, info = [rig.cameras[0].copy()], {rig.cameras[0].name: {"pitch_deg": 0.0, "yaw_deg": 0.0,
                                                                 "roll_deg": 0.0, "angle_deg": 0.0}}
    for cam in rig.cameras[1:]:
        pyr = rng.uniform(0.1, 0.4, 3) * rng.choice([-1.0, 1.0], 3)
        Rd = rot_x(math.radians(pyr[0])) @ rot_y(math.radians(pyr[1])) @ rot_z(math.radians(pyr[2]))
        R = Rd @ cam.R
        cams.append(cam.copy(R=R, t=-R @ cam.center))
        angle = math.degrees(math.acos(max(-1.0, min(1.0, (np.trace(Rd) - 1) / 2))))
        info[cam.name] = {"pitch_deg": float(pyr[0]), "yaw_deg": float(pyr[1]), "roll_deg": float(pyr[2]),
                          "angle_deg": angle,
                          "convention": "R_calibration = Rx(pitch) Ry(yaw) Rz(roll) R_true (camera axes)"}
    return Rig(cams), info


# ---- motion -----------------------------------------------------------------------------------
@dataclass
class Motion:
    """Canopy motion about the line confluence: coning swing, breathing, slow twist."""

    swing_amp_rad: tuple[float, float]
    swing_period_s: float
    swing_phase: float
    trim_rad: tuple[float, float]
    breathing_amp: float
    breathing_hz: float
    breathing_phase: float
    twist0_rad: float
    twist_rate_rad_s: float

    @classmethod
    def from_seed(cls, seed: int, attempt: int = 0) -> "Motion":
        rng = _rng(seed, 3, attempt)
        amp = math.radians(rng.uniform(2.0, 3.5))
        return cls(swing_amp_rad=(amp, amp * rng.uniform(0.6, 1.0)), swing_period_s=rng.uniform(1.0, 2.0),
                   swing_phase=rng.uniform(0, 2 * math.pi),
                   trim_rad=tuple(np.radians(rng.uniform(-0.8, 0.8, 2)).tolist()),
                   breathing_amp=0.03, breathing_hz=rng.uniform(2.0, 4.0),
                   breathing_phase=rng.uniform(0, 2 * math.pi), twist0_rad=rng.uniform(0, 2 * math.pi),
                   twist_rate_rad_s=math.radians(rng.uniform(5.0, 15.0)) * rng.choice([-1.0, 1.0]))

    def at(self, t: float) -> dict:
        w = 2 * math.pi * t / self.swing_period_s + self.swing_phase
        swing = (self.trim_rad[0] + self.swing_amp_rad[0] * math.sin(w),
                 self.trim_rad[1] + self.swing_amp_rad[1] * math.cos(w))
        scale = 1 + self.breathing_amp * math.sin(2 * math.pi * self.breathing_hz * t + self.breathing_phase)
        return {"swing": swing, "scale": scale, "twist": self.twist0_rad + self.twist_rate_rad_s * t}

    def as_dict(self) -> dict:
        return {"swing_amplitude_deg": [math.degrees(a) for a in self.swing_amp_rad],
                "swing_period_s": self.swing_period_s, "swing_phase_rad": self.swing_phase,
                "trim_deg": [math.degrees(a) for a in self.trim_rad],
                "breathing_amplitude": self.breathing_amp, "breathing_hz": self.breathing_hz,
                "breathing_phase_rad": self.breathing_phase, "twist0_deg": math.degrees(self.twist0_rad),
                "twist_rate_deg_s": math.degrees(self.twist_rate_rad_s),
                "model": "X_vehicle = confluence + Rvec(swing_x, swing_y, 0) Rz(twist) X_canopy; "
                         "swing_x = trim_x + A_x sin(2 pi t / T + phase), swing_y = trim_y + A_y cos(...); "
                         "vent and disk-edge radii scaled by 1 + a sin(2 pi f t + phase_b)"}


VENT_CLEARANCE_DEG = 1.1   # vent centre to riser / line confluence, as seen by a camera
VENT_CLEAR_FRACTION = 0.9  # of all (camera, slot) pairs


def vent_clearance_deg(rig: Rig, vents_w: np.ndarray, dims, shape) -> np.ndarray:
    """(n_cameras, n_slots) angle between each camera's line of sight to the vent centre and
    the nearest point of the riser (bridle confluence to line confluence, where the lines
    converge into a dark spot)."""
    R_wv, t_wv = vehicle_to_world()
    z_b, z_c = dgb.confluence_heights(dims, shape)
    riser = np.linspace([0, 0, z_b], [0, 0, z_c], 64) @ R_wv.T + t_wv
    out = []
    for cam in rig:
        to_vent = vents_w - cam.center
        to_vent /= np.linalg.norm(to_vent, axis=1, keepdims=True)
        to_riser = riser - cam.center
        to_riser /= np.linalg.norm(to_riser, axis=1, keepdims=True)
        cosang = np.clip(to_vent @ to_riser.T, -1, 1)
        out.append(np.degrees(np.arccos(cosang.max(axis=1))))
    return np.array(out)


def _draw_motion(seed: int, rig: Rig, dims, shape, n_frames: int, fps: float) -> tuple[Motion, int, float]:
    """The canopy motion for the seed, redrawn (deterministically) until the vent centre is
    clear of the riser and line confluence in >= 90 % of the camera-slots, so that every
    camera can track the vent through most of the take (suspension lines still cross it)."""
    R_wv, t_wv = vehicle_to_world()
    z_c = dgb.confluence_heights(dims, shape)[1]
    best = None
    for attempt in range(64):
        motion = Motion.from_seed(seed, attempt)
        vents = []
        for k in range(n_frames):
            st = motion.at(k / fps)
            R_vc = rotation_from_rodrigues([st["swing"][0], st["swing"][1], 0.0]) @ rot_z(st["twist"])
            vent_c = np.array([0.0, 0.0, dgb.meridian(dims, shape, st["scale"])["vent_z"]])
            vents.append(R_wv @ (np.array([0, 0, z_c]) + R_vc @ vent_c) + t_wv)
        clear = float((vent_clearance_deg(rig, np.array(vents), dims, shape) >= VENT_CLEARANCE_DEG).mean())
        if best is None or clear > best[2]:
            best = (motion, attempt + 1, clear)
        if clear >= VENT_CLEAR_FRACTION:
            break
    return best


# ---- scene ------------------------------------------------------------------------------------
class Scene:
    """The canopy at one instant, in the world frame."""

    def __init__(self, dims, shape, motion: Motion, t: float, R_wv, t_wv, confluence_v):
        st = motion.at(t)
        self.state = st
        self.mesh = dgb.canopy_mesh(dims, shape, st["scale"])
        R_vc = rotation_from_rodrigues([st["swing"][0], st["swing"][1], 0.0]) @ rot_z(st["twist"])
        self.R_wc = R_wv @ R_vc
        self.o_w = R_wv @ confluence_v + t_wv

        def to_world(X):
            return X @ self.R_wc.T + self.o_w

        self.to_world = to_world
        self.vertices = to_world(self.mesh.vertices)
        self.normals = self.mesh.vertex_normals() @ self.R_wc.T
        self.corner_normals = self.normals[self.mesh.triangles]      # (T, 3, 3)
        self.vent = to_world(np.array([0.0, 0.0, self.mesh.profile["vent_z"]]))
        self.axis = self.R_wc[:, 2].copy()
        lines = np.concatenate([dgb.suspension_lines(self.mesh), dgb.gap_radials(self.mesh)])
        self.lines = to_world(lines.reshape(-1, 3)).reshape(-1, 2, 3)


class _CameraView:
    """Per-camera precomputation: supersampled rays (exact, from Camera.unproject) grouped by
    pixel, the sky behind them, the pixel-centre rays used for the analytic line coverage,
    and the pixels where the (static) riser and bridle can appear."""

    def __init__(self, cam: Camera, sky_dir: np.ndarray, hardware: tuple, s: int = SUPERSAMPLE):
        import cv2
        import open3d as o3d

        self.cam = cam
        self.s = s
        W, H = cam.width, cam.height
        u = (np.arange(W * s) + 0.5) / s - 0.5
        v = (np.arange(H * s) + 0.5) / s - 0.5
        c = cam.center
        rt = o3d.t.geometry.RaycastingScene()
        rt.add_triangles(o3d.core.Tensor(hardware[0]), o3d.core.Tensor(hardware[1]))
        self.rays = np.empty((H * W, s * s, 6), np.float32)
        self.sky_sub = np.empty((H * W, s * s), np.float32)
        self.pixel_dirs = np.empty((H * W, 3))
        hit = np.empty((H, W), np.uint8)
        # blocks of image rows: the Newton undistortion of a whole supersampled 4K image
        # needs ~12 GB of temporaries per camera; every value is computed per ray, so the
        # blocks give the same numbers (images up to CHUNK_RAYS rays are one block)
        rows = max(1, CHUNK_RAYS // (W * s * s))
        for r0 in range(0, H, rows):
            r1 = min(H, r0 + rows)
            uu, vv = np.meshgrid(u, v[r0 * s:r1 * s])
            d = cam.unproject(np.stack([uu, vv], -1))
            if not np.all(np.isfinite(d)):
                raise InputError("the synthetic lens distortion does not invert over the whole image",
                                 camera=cam.name, fix="this is a bug in the synthetic rig")
            # (rows*W, s*s, 3): the subsamples of each pixel together
            n = (r1 - r0) * W
            d = d.reshape(r1 - r0, s, W, s, 3).transpose(0, 2, 1, 3, 4).reshape(n, s * s, 3)
            block = slice(r0 * W, r1 * W)
            self.rays[block] = np.concatenate([np.broadcast_to(c, d.shape), d], -1).astype(np.float32)
            self.sky_sub[block] = (SKY_LEVEL + SKY_GRADIENT * (d @ sky_dir)).astype(np.float32)
            pd = d.mean(axis=1)
            self.pixel_dirs[block] = pd / np.linalg.norm(pd, axis=-1, keepdims=True)
            h = np.isfinite(rt.cast_rays(o3d.core.Tensor(self.rays[block].reshape(-1, 6)))["t_hit"].numpy())
            hit[r0:r1] = h.reshape(r1 - r0, W, s * s).any(axis=2)
        self.sky = self.sky_sub.mean(axis=1, dtype=np.float64)
        self.f = math.sqrt(cam.fx * cam.fy)
        self.hardware_mask = cv2.dilate(hit, np.ones((5, 5), np.uint8)).astype(bool)

    def pixels_to_cast(self, points: np.ndarray) -> np.ndarray:
        """Flat indices of the pixels whose rays may hit the scene: the box around the
        projected points (canopy vertices) and the hardware pixels."""
        W, H = self.cam.width, self.cam.height
        m = self.hardware_mask.copy()
        uv = self.cam.project(points)
        uv = uv[np.all(np.isfinite(uv), axis=1)]
        if len(uv):
            x0, y0 = np.floor(uv.min(0) - 2).astype(int)
            x1, y1 = np.ceil(uv.max(0) + 2).astype(int)
            m[max(y0, 0):max(min(y1, H - 1) + 1, 0), max(x0, 0):max(min(x1, W - 1) + 1, 0)] = True
        return np.flatnonzero(m)


def _line_transmission(view: _CameraView, segments: np.ndarray, diameter: float,
                       depth_sub: np.ndarray) -> np.ndarray:
    """Fraction of each pixel NOT covered by thin lines (cylinders of the given diameter),
    computed analytically per pixel (box-filtered width), hidden where fabric is in front.
    depth_sub: (H*W, s*s) ray distance of the surface behind each subsample (inf for sky)."""
    import cv2

    cam, f = view.cam, view.f
    W, H = cam.width, cam.height
    c = cam.center
    n_s = 48
    lin = np.linspace(0.0, 1.0, n_s)[None, :, None]
    pts = (segments[:, :1] + (segments[:, 1:] - segments[:, :1]) * lin).reshape(-1, 3)
    zc = cam.world_to_camera(pts)[:, 2].reshape(-1, n_s)
    uv_all = cam.project(pts).reshape(-1, n_s, 2)
    ok = (zc > 0.05) & np.all(np.isfinite(uv_all), axis=2)
    uvm = np.where(ok[..., None], uv_all, np.nan)
    with np.errstate(invalid="ignore"):
        zmin = np.nanmin(np.where(ok, zc, np.nan), axis=1)
        margin = 0.5 * diameter * f / zmin + 1.5
        lo = np.floor(np.nanmin(uvm, axis=1) - margin[:, None])
        hi = np.ceil(np.nanmax(uvm, axis=1) + margin[:, None])
    usable = (ok.sum(axis=1) >= 2) & np.all(np.isfinite(lo), axis=1) & np.all(np.isfinite(hi), axis=1)
    pix, seg = [], []
    for i in np.flatnonzero(usable):
        x0, y0 = max(int(lo[i, 0]), 0), max(int(lo[i, 1]), 0)
        x1, y1 = min(int(hi[i, 0]), W - 1), min(int(hi[i, 1]), H - 1)
        if x1 < x0 or y1 < y0:
            continue
        mask = np.zeros((y1 - y0 + 1, x1 - x0 + 1), np.uint8)
        poly = np.round((uv_all[i][ok[i]] - (x0, y0)) * 16).astype(np.int32)
        cv2.polylines(mask, [poly], False, 1, thickness=int(math.ceil(2 * margin[i])), lineType=cv2.LINE_8, shift=4)
        yy, xx = np.nonzero(mask)
        pix.append((yy + y0) * W + (xx + x0))
        seg.append(np.full(yy.size, i))
    if not pix:
        return np.ones(H * W)
    pix = np.concatenate(pix)
    seg = np.concatenate(seg)
    d = view.pixel_dirs[pix]
    P0 = segments[seg, 0]
    u = segments[seg, 1] - P0
    w0 = c - P0
    a = np.einsum("ij,ij->i", u, u)
    b = np.einsum("ij,ij->i", d, u)
    e = np.einsum("ij,ij->i", d, w0)
    dd = np.einsum("ij,ij->i", u, w0)
    sig = np.clip((dd - e * b) / np.maximum(a - b * b, 1e-18), 0.0, 1.0)
    tau = np.maximum(sig * b - e, 1e-6)
    delta = np.linalg.norm(w0 + tau[:, None] * d - sig[:, None] * u, axis=1)
    dpx = delta * f / tau
    wpx = diameter * f / tau
    cov = np.clip(np.minimum(dpx + wpx / 2, 0.5) - np.maximum(dpx - wpx / 2, -0.5), 0.0, 1.0)
    cov *= (depth_sub[pix] > tau[:, None] - 0.02).mean(axis=1)
    keep = cov > 0
    log_t = np.bincount(pix[keep], weights=np.log1p(-np.minimum(cov[keep], 1 - 1e-12)), minlength=H * W)
    return np.exp(log_t)


def _render(view: _CameraView, scene_rt, scene: Scene, ids: dict, tex: dgb.FabricTexture,
            light: np.ndarray, shape: dgb.InflatedShape, lines: bool = True) -> np.ndarray:
    """Radiance image (H, W) in [0, 1] of one camera (without the thin lines if not `lines`)."""
    import open3d as o3d

    cam, ss = view.cam, view.s * view.s
    W, H = cam.width, cam.height
    P = view.pixels_to_cast(scene.vertices)
    ans = scene_rt.cast_rays(o3d.core.Tensor(np.ascontiguousarray(view.rays[P]).reshape(-1, 6)))
    t_hit = ans["t_hit"].numpy()
    gid = ans["geometry_ids"].numpy()
    rad = view.sky_sub[P].reshape(-1)
    hit = gid == ids["canopy"]
    if np.any(hit):
        tri = ans["primitive_ids"].numpy()[hit].astype(np.int64)
        uv = ans["primitive_uvs"].numpy()[hit].astype(np.float64)
        w = np.stack([1 - uv[:, 0] - uv[:, 1], uv[:, 0], uv[:, 1]], 1)
        q = np.einsum("ij,ij->i", w, scene.mesh.corner_q[tri])
        sc = np.einsum("ij,ij->i", w, scene.mesh.corner_s[tri])
        cn = scene.corner_normals[tri]
        n = w[:, 0:1] * cn[:, 0] + w[:, 1:2] * cn[:, 1] + w[:, 2:3] * cn[:, 2]
        n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
        shade = 0.55 + 0.45 * np.abs(n @ light)
        rad[hit] = tex.albedo(q, sc) * shade
    hw = gid == ids["hardware"]
    if np.any(hw):
        n = ans["primitive_normals"].numpy()[hw].astype(np.float64)
        rad[hw] = HARDWARE_RADIANCE[0] + HARDWARE_RADIANCE[1] * np.abs(n @ light)
    img = view.sky.copy()
    img[P] = rad.reshape(-1, ss).mean(axis=1, dtype=np.float64)
    depth = np.full((H * W, ss), np.inf)
    depth[P] = np.where(np.isfinite(t_hit), t_hit, np.inf).reshape(-1, ss)
    if not lines:
        return img.reshape(H, W)
    T = _line_transmission(view, scene.lines, shape.line_diameter, depth)
    return (T * img + (1 - T) * LINE_RADIANCE).reshape(H, W)


# ---- sensor -----------------------------------------------------------------------------------
def gain_pattern(cam: Camera, seed: int, index: int) -> np.ndarray:
    """The camera's fixed per-pixel gain: vignetting x (1 + PRNU) x column structure."""
    rng = _rng(seed, 7, index)
    W, H = cam.width, cam.height
    u, v = np.meshgrid(np.arange(W, dtype=float), np.arange(H, dtype=float))
    rho2 = ((u - cam.cx) ** 2 + (v - cam.cy) ** 2) / ((W / 2) ** 2 + (H / 2) ** 2)
    vign = 1 - VIGNETTING * rho2 + 0.2 * VIGNETTING * rho2 ** 2
    prnu = 1 + PRNU * rng.standard_normal((H, W))
    cols = 1 + COLUMN_GAIN * rng.standard_normal(W)
    return (vign * prnu * cols[None, :]).astype(np.float32)


def _card_illumination(cam: Camera, rng: np.random.Generator) -> np.ndarray:
    """Smooth illumination of an out-of-focus card (gentle gradient and bowl, ~3 %)."""
    W, H = cam.width, cam.height
    x, y = np.meshgrid(np.linspace(-1, 1, W), np.linspace(-1, 1, H))
    a = rng.uniform(-0.02, 0.02, 3)
    return 1 + a[0] * x + a[1] * y + a[2] * (x * x + y * y)


# ---- time base --------------------------------------------------------------------------------
def choose_drops(n_frames: int, drops: int, n_cams: int, seed: int) -> list[list[int]]:
    """Dropped slots per camera: never the first or last slot, never two adjacent in one
    camera; disjoint between cameras when there are enough slots, otherwise at least a
    different set per camera when possible."""
    if drops == 0:
        return [[] for _ in range(n_cams)]
    inner = list(range(1, n_frames - 1))
    if (len(inner) + 1) // 2 < drops:
        raise InputError(f"{drops} dropped frames per camera do not fit in {n_frames} frames "
                         "(drops are never the first or last frame and never adjacent)",
                         fix=f"use n_frames >= {2 * drops + 1} or fewer drops")
    rng = _rng(seed, 5)

    def draw(exclude: set[int]) -> list[int] | None:
        pool = [k for k in inner if k not in exclude]
        for _ in range(200):
            if len(pool) < drops:
                return None
            pick = sorted(rng.choice(pool, size=drops, replace=False).tolist())
            if all(b - a > 1 for a, b in zip(pick, pick[1:])):
                return pick
        return None

    for strict in (True, False):
        for _ in range(50):
            out, used = [], set()
            for _c in range(n_cams):
                pick = draw(used if strict else set())
                if pick is None or (not strict and pick in out):
                    break
                out.append(pick)
                used.update(pick)
            if len(out) == n_cams:
                return [[int(k) for k in p] for p in out]
    out = []
    for _c in range(n_cams):  # too few slots for different sets: any valid set
        pick = None
        while pick is None:
            pick = draw(set())
        out.append([int(k) for k in pick])
    return out


# ---- area -------------------------------------------------------------------------------------
def _union_of_triangles(xy_tri: np.ndarray):
    """Exact union of 2D triangles (N, 3, 2): a coverage union when they do not overlap
    (then the areas add up), otherwise a full union."""
    import shapely

    polys = shapely.polygons(xy_tri)
    areas = shapely.area(polys)
    keep = areas > 1e-12
    polys, total = polys[keep], areas[keep].sum()
    if len(polys) == 0:
        return shapely.Polygon()
    cu = shapely.coverage_union_all(polys)
    if shapely.is_valid(cu) and abs(cu.area - total) <= 1e-9 * total:
        return cu
    return shapely.union_all(polys)


def projected_area(mesh: dgb.CanopyMesh, vertices: np.ndarray, axis_R: np.ndarray) -> tuple[float, float]:
    """(area inside the outer outline, area of the union) of the canopy mesh (vertices in
    the world frame) projected onto the plane normal to axis_R[2] (axis_R rows: plane x,
    plane y, normal). Exact for the mesh: when every disk triangle keeps its orientation in
    the projection (no fold) the disk's projection is the region between its projected
    boundary rings; otherwise, and always for the band, it is the union of the triangles."""
    import shapely

    xy = (vertices @ axis_R.T)[:, :2]
    tri = xy[mesh.triangles]
    e1, e2 = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    signed = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]
    disk = mesh.part == dgb.DISK
    disk_geom = None
    if np.all(signed[disk] > 0) or np.all(signed[disk] < 0):
        g = shapely.Polygon(xy[mesh.ring("disk_edge")], [xy[mesh.ring("vent")]])
        if g.is_valid:
            disk_geom = g
    if disk_geom is None:
        disk_geom = _union_of_triangles(tri[disk])
    union = shapely.union(disk_geom, _union_of_triangles(tri[~disk]))
    geoms = list(getattr(union, "geoms", [union]))
    filled = sum(shapely.Polygon(g.exterior).area for g in geoms if g.geom_type == "Polygon")
    return float(filled), float(union.area)


# ---- writing ----------------------------------------------------------------------------------
def _write_ply(path: Path, vertices: np.ndarray, triangles: np.ndarray) -> None:
    import open3d as o3d

    m = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(vertices.astype(np.float64)),
                                  o3d.utility.Vector3iVector(triangles.astype(np.int32)))
    if not o3d.io.write_triangle_mesh(str(path), m, write_ascii=False, compressed=False,
                                      write_vertex_normals=False, write_vertex_colors=False,
                                      write_triangle_uvs=False, print_progress=False):
        raise InputError("cannot write the mesh", path=path, fix="check the disk space and permissions")


def _check_args(width, height, n_frames, fps, seed, drops_per_camera):
    def bad(what, fix):
        raise InputError(what, fix=fix)

    for label, v, lo in (("width", width, 32), ("height", height, 20), ("n_frames", n_frames, 1)):
        if isinstance(v, bool) or int(v) != v or v < lo:
            bad(f"{label} must be a whole number >= {lo}, got {v!r}", f"give {label} >= {lo}")
    if not (isinstance(fps, (int, float)) and math.isfinite(fps) and fps > 0):
        bad(f"fps must be a positive number, got {fps!r}", "give e.g. fps=250")
    if isinstance(seed, bool) or int(seed) != seed or seed < 0:
        bad(f"seed must be a whole number >= 0, got {seed!r}", "give e.g. seed=0")
    if isinstance(drops_per_camera, bool) or int(drops_per_camera) != drops_per_camera or drops_per_camera < 0:
        bad(f"drops_per_camera must be a whole number >= 0, got {drops_per_camera!r}", "give e.g. 2")


def make_uplook_take(out_dir, *, width: int = 480, height: int = 300, n_frames: int = 40,
                     fps: float = 250.0, seed: int = 0, drops_per_camera: int = 2,
                     noise: bool = True, calibration_placements: int = 0, flat_cards: int = N_CARDS,
                     suspension_lines: bool = True, fea_mesh: bool = False) -> Path:
    """Write a synthetic ASPIRE uplook take into out_dir (which must not exist or be empty)
    and return the path of its take.toml. The same arguments give the same bytes.

    calibration_placements > 0 adds calibration/: dot-board calibration footage rendered
    through the true cameras with the take's gain patterns (calibration_footage.py), named in
    take.toml's [calibration_footage]. flat_cards: gray and white flat-field cards per camera
    (each kind); the first N_CARDS are the same images whatever the number, and more cards
    average the flat-field estimate's noise down as 1/sqrt(n) (core/footage/flat_field.py).
    suspension_lines=False leaves out the thin lines (suspension lines and gap radials), which
    cross the vent hole in nearly every view: a take to measure trackers on an unoccluded vent.
    fea_mesh=True adds fea/dgb_canopy.stl, the canopy's design shape (scale 1, in its own frame:
    the breathing flight canopy differs from it by up to +-3 % in radius), named in take.toml's
    [fea] so that `run` compares the clouds with it: the FEA model a test engineer would bring."""
    _check_args(width, height, n_frames, fps, seed, drops_per_camera)
    for label, v, lo in (("calibration_placements", calibration_placements, 0), ("flat_cards", flat_cards, 1)):
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < lo:
            raise InputError(f"{label} must be a whole number >= {lo}, got {v!r}", fix=f"give {label} >= {lo}")
    width, height, n_frames, seed = int(width), int(height), int(n_frames), int(seed)
    drops_per_camera, fps = int(drops_per_camera), float(fps)
    out = Path(out_dir).expanduser()
    check_new_folder(out, "a synthetic take")
    drops = choose_drops(n_frames, drops_per_camera, len(CAMERA_NAMES), seed)
    write_folder(out, lambda tmp: _write_take(
        tmp, width=width, height=height, n_frames=n_frames, fps=fps, seed=seed, drops=drops,
        drops_per_camera=drops_per_camera, noise=bool(noise), calibration_placements=int(calibration_placements),
        flat_cards=int(flat_cards), suspension_lines=bool(suspension_lines), fea_mesh=bool(fea_mesh)))
    return out / TAKE_FILE


def _write_take(root: Path, *, width, height, n_frames, fps, seed, drops, drops_per_camera, noise,
                calibration_placements: int = 0, flat_cards: int = N_CARDS, suspension_lines: bool = True,
                fea_mesh: bool = False) -> None:
    import open3d as o3d

    from ..geometry.rig_io import save_rig

    dims, shape = dgb.DGBDimensions(), dgb.InflatedShape()
    true_rig = aspire_rig(width, height, seed)
    believed, drift = drift_rig(true_rig, seed)
    motion, motion_draws, clear_fraction = _draw_motion(seed, true_rig, dims, shape, n_frames, fps)
    tex = dgb.FabricTexture(dims, _rng(seed, 4))
    lrng = _rng(seed, 10)
    R_wv, t_wv = vehicle_to_world()
    az = lrng.uniform(0, 2 * math.pi)
    light_v = np.array([0.35 * math.cos(az), 0.35 * math.sin(az), 1.0])
    light = R_wv @ (light_v / np.linalg.norm(light_v))
    az = lrng.uniform(0, 2 * math.pi)
    sky_dir = R_wv @ np.array([math.cos(az), math.sin(az), 0.6]) / math.sqrt(1.36)
    z_b, z_c = dgb.confluence_heights(dims, shape)
    confluence_v = np.array([0.0, 0.0, z_c])
    hw_v, hw_t = dgb.hardware_meshes(dims, shape)
    hw_w = (hw_v @ R_wv.T + t_wv).astype(np.float32)
    R_rig, rig_origin = true_rig.rig_frame()

    names = list(true_rig.names)
    for sub in ("footage", "flat", "truth/canopy", "truth/gain"):
        (root / sub).mkdir(parents=True, exist_ok=True)
    for n in names:
        (root / "footage" / n).mkdir()
        (root / "flat" / n).mkdir()

    slot_t = np.arange(n_frames) / fps
    jitter = {n: np.clip(_rng(seed, 6, i).normal(0.0, JITTER_SIGMA_S, n_frames), -JITTER_MAX_S, JITTER_MAX_S)
              for i, n in enumerate(names)}
    dropped = {n: set(drops[i]) for i, n in enumerate(names)}
    recorded = {n: [k for k in range(n_frames) if k not in dropped[n]] for n in names}
    frame_of = {n: {k: i for i, k in enumerate(recorded[n])} for n in names}

    with ThreadPoolExecutor(max_workers=len(names)) as pool:
        views = list(pool.map(lambda cam: _CameraView(cam, sky_dir, (hw_w, hw_t.astype(np.uint32))), true_rig))
    gains = [gain_pattern(cam, seed, i) for i, cam in enumerate(true_rig)]

    # flat-field cards
    flat_entries = {}
    for i, (cam, g) in enumerate(zip(true_rig, gains)):
        np.save(root / "truth" / "gain" / f"{cam.name}.npy", g)
        entry = {}
        for kind, level, key in (("gray", GRAY_CARD, 0), ("white", WHITE_CARD, 1)):
            illum = _card_illumination(cam, _rng(seed, 9, i, key))
            files = []
            for j in range(flat_cards):
                r = _rng(seed, 9, i, key, j + 1)
                flicker = 1 + r.uniform(-0.003, 0.003)
                img = _expose(level * flicker * illum, g, r if noise else None)
                rel = f"flat/{cam.name}/{kind}_{j:03d}.png"
                _write_png(root / rel, img)
                files.append(rel)
            entry[kind] = files
        flat_entries[cam.name] = entry

    vent_rows, area_rows, motion_rows = [], [], []
    with ThreadPoolExecutor(max_workers=len(names)) as pool:
        for k in range(n_frames):
            t = float(slot_t[k])
            sc = Scene(dims, shape, motion, t, R_wv, t_wv, confluence_v)
            rt = o3d.t.geometry.RaycastingScene()
            ids = {"canopy": rt.add_triangles(o3d.core.Tensor(sc.vertices.astype(np.float32)),
                                              o3d.core.Tensor(sc.mesh.triangles.astype(np.uint32))),
                   "hardware": rt.add_triangles(o3d.core.Tensor(hw_w), o3d.core.Tensor(hw_t.astype(np.uint32)))}
            # commit the scene (the BVH is built on the first cast) before threads share it
            rt.cast_rays(o3d.core.Tensor(np.array([[0, 0, 0, 0, 0, 1]], np.float32)))

            def shoot(i, k=k, sc=sc, rt=rt, ids=ids):
                view = views[i]
                radiance = _render(view, rt, sc, ids, tex, light, shape, lines=suspension_lines)
                img = _expose(radiance, gains[i], _rng(seed, 8, i, k) if noise else None)
                _write_png(root / "footage" / view.cam.name / f"{frame_of[view.cam.name][k]:06d}.png", img)

            # the cameras of one slot render in parallel; each result depends only on (seed, camera, slot)
            jobs = [pool.submit(shoot, i) for i, n in enumerate(names) if k not in dropped[n]]
            _write_ply(root / "truth" / "canopy" / f"{k:06d}.ply", sc.vertices, sc.mesh.triangles)
            a_fill, a_union = projected_area(sc.mesh, sc.vertices, R_rig)
            vent_rows.append([str(k), f"{t:.9f}", *(f"{v:.6f}" for v in sc.vent)])
            area_rows.append([str(k), f"{t:.9f}", f"{a_fill:.6f}", f"{a_union:.6f}"])
            st = sc.state
            tilt = math.degrees(math.acos(max(-1.0, min(1.0, float(sc.axis @ R_rig[2])))))
            motion_rows.append([str(k), f"{t:.9f}", f"{st['scale']:.9f}", f"{math.degrees(st['twist']):.6f}",
                                f"{math.degrees(st['swing'][0]):.6f}", f"{math.degrees(st['swing'][1]):.6f}",
                                *(f"{v:.9f}" for v in sc.axis), f"{tilt:.6f}"])
            for job in jobs:
                job.result()

    # time base
    for n in names:
        _write_csv(root / "footage" / f"{n}_timestamps.csv", "frame,time_s",
                   ([str(i), f"{slot_t[k] + jitter[n][k]:.9f}"] for i, k in enumerate(recorded[n])))
    _write_csv(root / "truth" / "dropped.csv", "camera,slot,time_s",
               ([n, str(k), f"{slot_t[k]:.9f}"] for n in names for k in sorted(dropped[n])))
    _write_csv(root / "truth" / "recorded.csv", "camera,frame,slot,time_s,timestamp_s",
               ([n, str(i), str(k), f"{slot_t[k]:.9f}", f"{slot_t[k] + jitter[n][k]:.9f}"]
                for n in names for i, k in enumerate(recorded[n])))
    _write_csv(root / "truth" / "vent.csv", "frame,time_s,x,y,z", vent_rows)
    _write_csv(root / "truth" / "area.csv", "frame,time_s,area_m2,area_with_vent_m2", area_rows)
    _write_csv(root / "truth" / "motion.csv",
               "frame,time_s,breathing_scale,twist_deg,swing_x_deg,swing_y_deg,axis_x,axis_y,axis_z,tilt_deg",
               motion_rows)

    # calibrations
    save_rig(believed, root / "calibration.toml", format="anipose")
    save_rig(true_rig, root / "truth" / "cameras_true.toml", format="anipose")

    # dot-board calibration footage (optional; nothing above depends on it)
    if calibration_placements > 0:
        from .calibration_footage import calibration_board, make_calibration_footage

        make_calibration_footage(root / "calibration", true_rig, calibration_board(true_rig),
                                 n_placements=calibration_placements, seed=seed, noise=noise, gain=gains)

    sc0 = Scene(dims, shape, motion, 0.0, R_wv, t_wv, confluence_v)
    prof = sc0.mesh.profile
    ring_c = (R_wv @ np.zeros(3) + t_wv)
    # keys that are not there at the defaults keep the default take byte for byte as before
    extra_parameters, extra_files = {}, {}
    if flat_cards != N_CARDS:
        extra_parameters["flat_cards"] = flat_cards
    if not suspension_lines:
        extra_parameters["suspension_lines"] = False
    if calibration_placements > 0:
        extra_parameters["calibration_placements"] = calibration_placements
        extra_files["calibration_footage"] = {
            "path": "../calibration/truth.toml",
            "about": "dot-board calibration footage rendered through cameras_true with the gain patterns; its "
                     "truth.toml describes board_poses.csv (board -> world), visible.csv and the images"}
    _write_toml(root / "truth" / "truth.toml", {
        "format": TRUTH_FORMAT,
        "generator": "chutescope.core.synth.uplook.make_uplook_take",
        "seed": seed,
        "world_frame": "camera 1 (cam1) of the calibration: x right, y down, z forward; metres",
        "parameters": {"width": width, "height": height, "n_frames": n_frames, "fps": fps, "seed": seed,
                       "drops_per_camera": drops_per_camera, "noise": noise, "supersample": SUPERSAMPLE,
                       **extra_parameters},
        "files": {
            "cameras_true": {"path": "cameras_true.toml", "format": "anipose",
                             "about": "the cameras the footage was rendered with (the take's calibration.toml "
                                      "is these with cameras 2 and 3 rotated by [drift])"},
            "vent": {"path": "vent.csv", "columns": ["frame", "time_s", "x", "y", "z"],
                     "about": "vent centre (centroid of the vent-edge radial points) per slot, world frame, m; "
                              "frame = slot index, time_s = slot time k / fps"},
            "area": {"path": "area.csv", "columns": ["frame", "time_s", "area_m2", "area_with_vent_m2"],
                     "about": "exact projected area of the canopy mesh onto the plane normal to "
                              "[area].projection_axis: area_m2 inside the outer outline (holes filled), "
                              "area_with_vent_m2 the union as is (vent hole excluded)"},
            "dropped": {"path": "dropped.csv", "columns": ["camera", "slot", "time_s"],
                        "about": "slots each camera did not record"},
            "recorded": {"path": "recorded.csv", "columns": ["camera", "frame", "slot", "time_s", "timestamp_s"],
                         "about": "each recorded frame: file index, slot, exposure time, written timestamp"},
            "motion": {"path": "motion.csv",
                       "columns": ["frame", "time_s", "breathing_scale", "twist_deg", "swing_x_deg", "swing_y_deg",
                                   "axis_x", "axis_y", "axis_z", "tilt_deg"],
                       "about": "canopy state per slot; axis = canopy axis (confluence -> vent) in the world frame, "
                                "tilt_deg = its angle to [area].projection_axis"},
            "canopy": {"path": "canopy/{frame:06d}.ply",
                       "about": "canopy surface mesh (disk + band, vent and gap open) per slot, world frame, m"},
            "gain": {"path": "gain/{camera}.npy",
                     "about": "per-pixel gain (float32, H x W) applied to every image of the camera: "
                              "vignetting x (1 + PRNU) x column structure"},
            **extra_files,
        },
        "area": {"projection_axis": [float(v) for v in R_rig[2]], "plane_x": [float(v) for v in R_rig[0]],
                 "rig_origin": [float(v) for v in rig_origin],
                 "about": "z axis of Rig.rig_frame() of the TRUE cameras (mean optical axis), world frame"},
        "time": {"exposure": "slot k is exposed at t_k = k / fps by every camera",
                 "timestamp_jitter_sigma_s": JITTER_SIGMA_S, "timestamp_jitter_max_s": JITTER_MAX_S,
                 "dropped_slots": {n: sorted(dropped[n]) for n in names}},
        "drift": drift,
        "rig": {"ring_radius_m": RING_RADIUS, "hfov_deg": HFOV_DEG, "vfov_deg": VFOV_DEG,
                "convergence_m": CONVERGENCE_M, "camera_angles_deg": [0.0, 120.0, 240.0],
                "ring_centre": [float(v) for v in ring_c],
                "vehicle_axis": [float(v) for v in R_wv[:, 2]],
                "about": "cameras at 0/120/240 deg on the instrumentation ring, image x tangential, toed in to "
                         "the vehicle axis at convergence_m"},
        "parachute": {**dims.as_dict(), **{f"shape_{k}": v for k, v in shape.as_dict().items()},
                      "confluence_world": [float(v) for v in (R_wv @ confluence_v + t_wv)],
                      "bridle_confluence_height_m": z_b, "confluence_height_m": z_c,
                      "vent_distance_m": float(np.linalg.norm(sc0.vent - ring_c)),
                      "disk_edge_height_m": float(z_c + prof["disk_edge_z"]),
                      "skirt_height_m": float(z_c + prof["skirt_z"]),
                      "skirt_radius_m": prof["skirt_radius"]},
        "motion": {**motion.as_dict(), "draws": motion_draws, "vent_clear_fraction": clear_fraction,
                   "vent_clearance_deg": VENT_CLEARANCE_DEG,
                   "selection": "parameters redrawn from the seed until the vent centre is at least "
                                "vent_clearance_deg from the riser and line confluence in >= 90 % of the "
                                "camera-slots (vent_clear_fraction is the fraction reached)"},
        "texture": tex.as_dict(),
        "sensor": {"bit_depth": 12, "full_scale_dn": FULL_SCALE, "black_level_dn": 0,
                   "exposure_dn": EXPOSURE_DN, "shot_noise_dn_per_e": CONVERSION_DN_PER_E,
                   "read_noise_dn": READ_NOISE_DN, "prnu": PRNU, "column_gain": COLUMN_GAIN,
                   "vignetting": VIGNETTING, "gray_card": GRAY_CARD, "white_card": WHITE_CARD,
                   "model": "DN = round(exposure_dn * gain * radiance + noise), clipped to 0..4095, "
                            "stored in 16-bit PNG (not rescaled)",
                   "sky_level": SKY_LEVEL, "line_radiance": LINE_RADIANCE},
    })

    # the take
    cams = []
    for n in names:
        cams.append({"name": n, "source": f"footage/{n}", "timestamps": f"footage/{n}_timestamps.csv",
                     "offset_s": 0.0, "bit_depth": 12, "flat_field": flat_entries[n]})
    doc = {
        "format": FORMAT,
        "take": {"name": "synthetic-uplook", "fps": fps, "calibration": "calibration.toml",
                 "calibration_format": "anipose", "calibration_units": "m"},
        "camera": cams,
        "ground_truth": {"path": "truth/truth.toml"},
    }
    if calibration_placements > 0:
        doc["calibration_footage"] = {"path": "calibration", "board": "calibration/board.toml"}
    if fea_mesh:
        doc["fea"] = {"mesh": _write_design_canopy(root / "fea"), "units": "m"}
    _write_toml(root / TAKE_FILE, doc)


def _write_design_canopy(folder: Path) -> str:
    """The DGB canopy's design shape (scale 1, canopy frame) as an STL; its path in the take."""
    import meshio

    mesh = dgb.canopy_mesh(dgb.DGBDimensions(), dgb.InflatedShape())
    folder.mkdir(parents=True, exist_ok=True)
    meshio.write(folder / "dgb_canopy.stl", meshio.Mesh(np.asarray(mesh.vertices, float),
                                                        [("triangle", np.asarray(mesh.triangles, np.int64))]),
                 binary=True)
    return "fea/dgb_canopy.stl"
