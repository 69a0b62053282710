"""Synthetic ground-camera take: gimbal cameras tracking a descending canopy-payload system
(paper 000, Secs. III-IV), with truth.

    make_ground_take(out_dir, *, n_cameras=3, width=640, height=480, fps=10.0, duration_s=60.0,
                     seed=0, second_parachute=False, lose_camera=None, gimbal_short_s=0.0,
                     noise=True) -> Path of take.toml

World frame: east-north-up (x east, y north, z up), metres, origin on the ground below the
system at t = 0 (the drop point). Frame k of every camera is exposed at t_k = k / fps.

The system: a canopy (oblate spheroid, 10 m span, 3.5 m high, its axis along the riser line)
and a payload (a 1.8 x 1.5 x 1.6 m box) 12 m apart centre to centre, joined by 4 risers
(payload top corners -> confluence 3 m above the payload) and 8 suspension lines (confluence
-> canopy rim). The pivot 4.2 m below the canopy centre descends at 6 m/s and drifts with the
wind (2.1 m/s east, 3.5 m/s north, the paper's Sec. IV values); the riser axis swings about it
as a pendulum of period 4.3 s: in a swing plane (amplitude 12 deg) with a small conical
component (3 deg, in quadrature). Both bodies are centrally symmetric and uniformly dark, so
the projection of each body's 3D centre is its silhouette centroid up to perspective (~0.01 px
for the payload, up to ~0.2 px for the oblate canopy seen obliquely from the nearest camera;
truth/silhouette_<camera>.csv gives the rendered centroid too): the honest truth for a centre
tracker.

Cameras cam1..cam4 stand 1-2 m above the ground, 0.7-2.5 km from the drop point at azimuths
200, 95, 320 and 30 deg. Each is on a gimbal that follows the bearing of the system's midpoint
through a second-order lag (natural frequency 3 rad/s, damping 0.75) plus a slow operator
aim error (three sinusoids per axis, ~20 px at 480 rows), so the system wanders in the frame
by tens of pixels; the gimbal file records that pointing with encoder noise (0.002 deg, 1
sigma, per axis and frame). Each camera's focal length is fixed, chosen so the system spans
about a third of the frame height at its range in mid-take. The footage is rendered through
core.footage.gimbal.camera_pointed(calibrated camera, true azimuth, true elevation); the calibration
holds each camera at azimuth = elevation = 0 (R = pointing_rotation(0, 0), t = -R C, no
distortion).

Rendering: sky (gradient in elevation and toward the sun) and textured, hazy ground analytic
per pixel; bodies ray cast analytically (ray-ellipsoid, ray-box) at 4x4 subsamples inside
each body's exact projected bounding box; lines drawn anti-aliased analytically, hidden
behind the bodies. 8-bit grayscale PNG with sensor noise.

Options: second_parachute adds a drogue (3.2 m span) 9 m above the main canopy, released at
20 % of the take; it then rises away from the system and is gone 3 s later. lose_camera =
"cam2:T0:T1" slews that camera's gimbal away (in azimuth, 0.5 s ramps outside [T0, T1]) so
the system is out of its frame for the whole of [T0, T1]. gimbal_short_s ends the gimbal
files that many seconds before the video. noise=False writes noise-free images and the true
pointing into the gimbal files.
"""
from __future__ import annotations

import math
import os
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..geometry.camera import Camera, Rig
from ..errors import InputError
from ..footage.gimbal import GimbalHistory, camera_pointed, pointing_rotation, write_gimbal_csv
from ..runtime.staged_output import check_new_folder, write_folder
from ..footage.take import FORMAT, TAKE_FILE
from .truth_files import write_csv as _write_csv, write_toml as _write_toml

TRUTH_FORMAT = "chutescope-truth/1"

# surveyed camera sites (ENU, m): 0.7-2.5 km from the drop point, lines of sight ~100 deg apart
CAMERA_SITES = (("cam1", (-239.4, -657.8, 1.5)),     # 700 m at azimuth 200 deg
                ("cam2", (1593.9, -139.4, 1.8)),     # 1600 m at 95 deg
                ("cam3", (-1607.0, 1915.1, 1.2)),    # 2500 m at 320 deg
                ("cam4", (550.0, 952.6, 2.0)))       # 1100 m at 30 deg (the system drifts toward it)

# the system
CANOPY_SEMI_AXES = (5.0, 5.0, 1.75)        # 10 m span, 3.5 m high; third axis along the risers
PAYLOAD_HALF_SIZE = (0.9, 0.75, 0.8)       # 1.8 x 1.5 x 1.6 m box; third axis along the risers
CANOPY_PAYLOAD_M = 12.0                    # canopy centre to payload centre
PIVOT_BELOW_CANOPY_M = 4.2                 # the swing pivot (system mass centre with the canopy's added mass)
CONFLUENCE_ABOVE_PAYLOAD_M = 3.0           # riser length above the payload's top
N_SUSPENSION_LINES = 8
RISER_DIAMETER_M, LINE_DIAMETER_M = 0.05, 0.025
WIND_EAST_M_S, WIND_NORTH_M_S = 2.1, 3.5
DESCENT_M_S = 6.0
SWING_PERIOD_S = 4.3
SWING_AMPLITUDE_DEG = 12.0
CONICAL_AMPLITUDE_DEG = 3.0
PAYLOAD_YAW_RATE_DEG_S = 3.0
END_ALTITUDE_M = 60.0                      # pivot height at the end of the take
MIN_START_ALTITUDE_M = 300.0
MAX_DURATION_S = 90.0                      # longer would start so high that the bodies overlap in cam1's view
SYSTEM_LENGTH_M = CANOPY_PAYLOAD_M + CANOPY_SEMI_AXES[2] + PAYLOAD_HALF_SIZE[2]   # canopy top to payload bottom

# the drogue (second_parachute)
DROGUE_SEMI_AXES = (1.6, 1.6, 1.0)
DROGUE_ABOVE_CANOPY_M = 9.0                # straight up: it trails in the relative wind, not along the swinging axis
DROGUE_RELEASE_FRACTION = 0.2
DROGUE_RISE_M_S = 10.0                     # relative to the system, once released
DROGUE_GONE_AFTER_S = 3.0

# gimbals
LAG_NATURAL_RAD_S = 3.0
LAG_DAMPING = 0.75
LAG_SUBSTEPS = 10                          # integration steps per frame
AIM_ERROR_PX = 20.0                        # operator aim error amplitude at 480 rows (scaled with height)
AIM_PERIODS_S = (6.0, 20.0)
ENCODER_SIGMA_DEG = 0.002
LOSE_SLEW_S = 0.5
LOSE_OFFSET_WIDTHS = 2.0                   # azimuth slew of a lost camera, in frame widths

# image
SUPERSAMPLE = 4
SKY_ZENITH, SKY_HORIZON, SKY_SUN = 0.66, 0.86, 0.04
SKY_FALLOFF = 0.2                          # elevation scale (rad) of the brightening toward the horizon
SUN_DIRECTION = np.array([0.55, -0.35, 0.76]) / np.linalg.norm([0.55, -0.35, 0.76])
GROUND_LEVEL, GROUND_TEXTURE, GROUND_HAZE_M = 0.42, 0.07, 2500.0
CANOPY_RADIANCE, PAYLOAD_RADIANCE, DROGUE_RADIANCE, LINE_RADIANCE = 0.24, 0.10, 0.28, 0.18
DN_PER_RADIANCE = 250.0
READ_NOISE_DN, SHOT_NOISE_DN = 1.2, 0.02   # variance = read^2 + shot * mean
DEPTH_TOLERANCE_M = 0.02


def _rng(seed: int, *key: int) -> np.random.Generator:
    return np.random.default_rng([int(seed), *[int(k) for k in key]])


# ---- motion ------------------------------------------------------------------------------------
@dataclass(frozen=True)
class SystemMotion:
    """Pivot drifting with the wind and descending; the riser axis a(t) (payload -> canopy)
    tilted from vertical by the horizontal vector h(t): a = (h, 1) / |(h, 1)|,
    h = tan(A) sin(w t + phase) p + tan(B) cos(w t + phase) q, p the swing plane's horizontal
    direction (azimuth plane_az), q = p turned 90 deg clockwise. The plumb angle is atan|h|."""

    start_altitude_m: float
    plane_azimuth_rad: float
    phase_rad: float
    payload_yaw0_rad: float

    @property
    def velocity(self) -> np.ndarray:
        return np.array([WIND_EAST_M_S, WIND_NORTH_M_S, -DESCENT_M_S])

    def pivot(self, t: np.ndarray) -> np.ndarray:
        t = np.asarray(t, float)[..., None]
        return np.array([0.0, 0.0, self.start_altitude_m]) + self.velocity * t

    def axis(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(a, da/dt), each (..., 3)."""
        t = np.asarray(t, float)
        w = 2 * math.pi / SWING_PERIOD_S
        ps, pc = math.sin(self.plane_azimuth_rad), math.cos(self.plane_azimuth_rad)
        p, q = np.array([ps, pc, 0.0]), np.array([pc, -ps, 0.0])
        ta, tb = math.tan(math.radians(SWING_AMPLITUDE_DEG)), math.tan(math.radians(CONICAL_AMPLITUDE_DEG))
        s, c = np.sin(w * t + self.phase_rad)[..., None], np.cos(w * t + self.phase_rad)[..., None]
        n = ta * s * p + tb * c * q + np.array([0.0, 0.0, 1.0])
        n_dot = w * (ta * c * p - tb * s * q)
        norm = np.linalg.norm(n, axis=-1, keepdims=True)
        a = n / norm
        a_dot = (n_dot - a * np.sum(a * n_dot, axis=-1, keepdims=True)) / norm
        return a, a_dot

    def bodies(self, t: np.ndarray) -> dict:
        """Canopy and payload centres and velocities, the axis, and the payload's yaw."""
        a, a_dot = self.axis(t)
        P = self.pivot(t)
        lc, lp = PIVOT_BELOW_CANOPY_M, CANOPY_PAYLOAD_M - PIVOT_BELOW_CANOPY_M
        return {"axis": a, "canopy": P + lc * a, "payload": P - lp * a,
                "canopy_v": self.velocity + lc * a_dot, "payload_v": self.velocity - lp * a_dot,
                "yaw": self.payload_yaw0_rad + math.radians(PAYLOAD_YAW_RATE_DEG_S) * np.asarray(t, float)}

    def midpoint(self, t: np.ndarray) -> np.ndarray:
        b = self.bodies(t)
        return 0.5 * (b["canopy"] + b["payload"])

    def as_dict(self) -> dict:
        return {"period_s": SWING_PERIOD_S, "frequency_hz": 1.0 / SWING_PERIOD_S,
                "amplitude_deg": SWING_AMPLITUDE_DEG, "conical_amplitude_deg": CONICAL_AMPLITUDE_DEG,
                "plane_azimuth_deg": math.degrees(self.plane_azimuth_rad), "phase_rad": self.phase_rad,
                "pivot_below_canopy_m": PIVOT_BELOW_CANOPY_M,
                "model": "axis a = (h, 1)/|(h, 1)| (payload -> canopy), h = tan(amplitude) sin(2 pi t/period + "
                         "phase) p + tan(conical_amplitude) cos(...) q, p = (sin, cos, 0) of plane_azimuth, "
                         "q = (cos, -sin, 0); canopy = pivot + pivot_below_canopy_m a, payload = pivot - "
                         "(canopy_payload_m - pivot_below_canopy_m) a; plumb angle = atan|h|"}


def _frame_axes(axis: np.ndarray, yaw: float) -> np.ndarray:
    """Body rotation (columns: body x, y, z in the world) with z along `axis` and x the
    horizontal direction at azimuth `yaw` made perpendicular to it."""
    ref = np.array([math.sin(yaw), math.cos(yaw), 0.0])
    x = ref - axis * (ref @ axis)
    x /= np.linalg.norm(x)
    return np.stack([x, np.cross(axis, x), axis], axis=1)


@dataclass
class _Body:
    name: str
    kind: str              # "ellipsoid" | "box"
    centre: np.ndarray
    rotation: np.ndarray   # columns = body axes in the world
    size: tuple            # semi-axes (ellipsoid) or half sizes (box)
    radiance: float


def _scene(motion: SystemMotion, t: float, release_s: float | None) -> tuple[list[_Body], list]:
    """Bodies and line segments (P0, P1, diameter) at time t."""
    b = motion.bodies(np.array(t))
    a, yaw = b["axis"], float(b["yaw"])
    Rb = _frame_axes(a, yaw)
    canopy, payload = b["canopy"], b["payload"]
    bodies = [_Body("canopy", "ellipsoid", canopy, Rb, CANOPY_SEMI_AXES, CANOPY_RADIANCE),
              _Body("payload", "box", payload, Rb, PAYLOAD_HALF_SIZE, PAYLOAD_RADIANCE)]
    hx, hy, hz = PAYLOAD_HALF_SIZE
    confluence = payload + (hz + CONFLUENCE_ABOVE_PAYLOAD_M) * a
    lines = [(payload + hz * a + sx * hx * Rb[:, 0] + sy * hy * Rb[:, 1], confluence, RISER_DIAMETER_M)
             for sx in (-1, 1) for sy in (-1, 1)]
    for k in range(N_SUSPENSION_LINES):
        phi = 2 * math.pi * (k + 0.5) / N_SUSPENSION_LINES
        rim = canopy + CANOPY_SEMI_AXES[0] * (math.cos(phi) * Rb[:, 0] + math.sin(phi) * Rb[:, 1])
        lines.append((confluence, rim, LINE_DIAMETER_M))
    drogue = _drogue(canopy, t, release_s)
    if drogue is not None:
        up = np.array([0.0, 0.0, 1.0])
        bodies.append(_Body("drogue", "ellipsoid", drogue["centre"], _frame_axes(up, yaw), DROGUE_SEMI_AXES,
                            DROGUE_RADIANCE))
        if drogue["attached"]:
            lines.append((canopy + CANOPY_SEMI_AXES[2] * a, drogue["centre"] - DROGUE_SEMI_AXES[2] * up,
                          LINE_DIAMETER_M))
    return bodies, lines


def _drogue(canopy: np.ndarray, t: float, release_s: float | None) -> dict | None:
    if release_s is None or t >= release_s + DROGUE_GONE_AFTER_S:
        return None
    centre = canopy + np.array([0.0, 0.0, DROGUE_ABOVE_CANOPY_M])
    if t >= release_s:
        centre = centre + np.array([0.0, 0.0, DROGUE_RISE_M_S * (t - release_s)])
    return {"centre": centre, "attached": t < release_s}


# ---- cameras -----------------------------------------------------------------------------------
def ground_cameras(n_cameras: int, width: int, height: int, motion: SystemMotion, duration_s: float,
                   seed: int) -> Rig:
    """The calibrated cameras (gimbal at azimuth = elevation = 0, a perfect mount, no
    distortion): focal length so that the system spans a third of the frame height at the
    mid-take range; principal point within ~2 px (at 640) of the image centre."""
    rng = _rng(seed, 1)
    R0 = pointing_rotation(0.0, 0.0)
    mid = motion.midpoint(np.array(duration_s / 2))
    cams = []
    for name, site in CAMERA_SITES[:n_cameras]:
        C = np.array(site)
        d = mid - C
        rng_m = float(np.linalg.norm(d))
        el = math.asin(d[2] / rng_m)
        f = (height / 3) * rng_m / (SYSTEM_LENGTH_M * math.cos(el))
        off = rng.uniform(-2.0, 2.0, 2) * width / 640
        K = np.array([[f, 0, (width - 1) / 2 + off[0]], [0, f, (height - 1) / 2 + off[1]], [0, 0, 1]])
        cams.append(Camera(name, width, height, K, np.zeros(5), R0, -R0 @ C))
    return Rig(cams)


def _bearing(cam: Camera, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    d = X - cam.center
    return np.unwrap(np.arctan2(d[:, 0], d[:, 1])), np.arctan2(d[:, 2], np.hypot(d[:, 0], d[:, 1]))


def _second_order_lag(u: np.ndarray, h: float) -> np.ndarray:
    """theta'' = wn^2 (u - theta) - 2 zeta wn theta', exact for u held over each step h,
    started in the steady state of the initial ramp (the operator was tracking already)."""
    from scipy.linalg import expm

    wn, z = LAG_NATURAL_RAD_S, LAG_DAMPING
    A = np.array([[0.0, 1.0], [-wn * wn, -2 * z * wn]])
    aug = np.zeros((3, 3))
    aug[:2, :2], aug[1, 2] = A, wn * wn
    E = expm(aug * h)
    Phi, Gam = E[:2, :2], E[:2, 2]
    rate = (u[1] - u[0]) / h if len(u) > 1 else 0.0
    x = np.array([u[0] - 2 * z / wn * rate, rate])
    out = np.empty(len(u))
    for i, ui in enumerate(u):
        out[i] = x[0]
        x = Phi @ x + Gam * ui
    return out


def _smoothstep(x: np.ndarray) -> np.ndarray:
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3 - 2 * x)


def gimbal_pointing(cam0: Camera, index: int, motion: SystemMotion, n_frames: int, fps: float, seed: int,
                    lose: tuple[float, float] | None = None) -> tuple[np.ndarray, np.ndarray]:
    """True (azimuth, elevation) per frame, radians, rounded to 1e-6 deg (as the file holds)."""
    m = LAG_SUBSTEPS
    h = 1.0 / (fps * m)
    t = np.arange((n_frames - 1) * m + 1) * h
    az_b, el_b = _bearing(cam0, motion.midpoint(t))
    rng = _rng(seed, 2, index)
    px = AIM_ERROR_PX * cam0.height / 480 / 3
    aim = []
    for _axis in range(2):
        periods = rng.uniform(*AIM_PERIODS_S, 3)
        phases = rng.uniform(0, 2 * math.pi, 3)
        aim.append(px * np.sin(2 * math.pi * t[:, None] / periods + phases).sum(axis=1))
    f = cam0.fx
    az = _second_order_lag(az_b + aim[0] / (f * np.cos(el_b)), h)
    el = _second_order_lag(el_b + aim[1] / f, h)
    if lose is not None:
        t0, t1 = lose
        bump = _smoothstep((t - (t0 - LOSE_SLEW_S)) / LOSE_SLEW_S) * _smoothstep(((t1 + LOSE_SLEW_S) - t) / LOSE_SLEW_S)
        az = az + bump * LOSE_OFFSET_WIDTHS * cam0.width / (f * np.cos(el))
    az, el = az[::m], el[::m]
    az = az - 2 * math.pi * math.floor(az[0] / (2 * math.pi))
    return np.radians(np.round(np.degrees(az), 6)), np.radians(np.round(np.degrees(el), 6))


# ---- projection truth ---------------------------------------------------------------------------
def _ellipsoid_matrix(body: _Body) -> np.ndarray:
    """M with |M (X - centre)| = 1 on the surface."""
    return np.diag(1.0 / np.asarray(body.size, float)) @ body.rotation.T


def _box_corners(body: _Body) -> np.ndarray:
    s = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], float)
    return body.centre + (s * np.asarray(body.size)) @ body.rotation.T


def body_bbox(cam: Camera, body: _Body) -> np.ndarray | None:
    """Exact bounding box (u0, v0, u1, v1) of the body's silhouette, None if not all in front."""
    if body.kind == "box":
        uv = cam.project(_box_corners(body))
        if not np.all(np.isfinite(uv)):
            return None
        return np.array([*uv.min(0), *uv.max(0)])
    # silhouette conic p^T Q p = 0 of the ellipsoid; tangent lines from the dual conic Q^-1
    M = _ellipsoid_matrix(body)
    o = M @ (cam.center - body.centre)
    if o @ o <= 1.0 or cam.world_to_camera(body.centre)[2] <= np.linalg.norm(body.size):
        return None
    G = M @ cam.R.T @ _inverse3(cam.K)
    Q = G.T @ ((1 - o @ o) * np.eye(3) + np.outer(o, o)) @ G
    D = _inverse3(Q)
    out = []
    for i in (0, 1):
        disc = D[i, 2] ** 2 - D[i, i] * D[2, 2]
        r = math.sqrt(max(disc, 0.0))
        out.append(sorted(((D[i, 2] - r) / D[2, 2], (D[i, 2] + r) / D[2, 2])))
    return np.array([out[0][0], out[1][0], out[0][1], out[1][1]])


def _inverse3(A: np.ndarray) -> np.ndarray:
    """Inverse of a 3x3 matrix from its rows' cross products (no LAPACK call per body and frame)."""
    a0, a1, a2 = A
    adj = np.stack([np.cross(a1, a2), np.cross(a2, a0), np.cross(a0, a1)], axis=1)
    return adj / (a0 @ adj[:, 0])


def _inside(bbox: np.ndarray | None, cam: Camera) -> bool:
    return bbox is not None and bbox[0] >= -0.5 and bbox[1] >= -0.5 and \
        bbox[2] <= cam.width - 0.5 and bbox[3] <= cam.height - 0.5


# ---- rendering ---------------------------------------------------------------------------------
class _View:
    """Per-camera constants: normalized pixel-centre coordinates, subsample offsets, the
    ground texture."""

    def __init__(self, cam0: Camera, seed: int, index: int):
        self.cam0 = cam0
        self.xn = ((np.arange(cam0.width) - cam0.cx) / cam0.fx).astype(np.float32)
        self.yn = ((np.arange(cam0.height) - cam0.cy) / cam0.fy).astype(np.float32)
        self.inv_norm = 1.0 / np.sqrt(self.xn[None, :] ** 2 + self.yn[:, None] ** 2 + np.float32(1.0))
        s = SUPERSAMPLE
        o = (np.arange(s) + 0.5) / s - 0.5
        self.sub_u, self.sub_v = (a.ravel() for a in np.meshgrid(o, o))
        g = _rng(seed, 3, index)
        wavelengths = g.uniform(15.0, 150.0, 6)
        angles = g.uniform(0, math.pi, 6)
        self.ground_k = np.stack([np.cos(angles), np.sin(angles)], 1) * (2 * math.pi / wavelengths)[:, None]
        self.ground_phase = g.uniform(0, 2 * math.pi, 6)

    def _world_component(self, cam: Camera, axis: np.ndarray) -> np.ndarray:
        """(H, W) float32 component along the world vector `axis` of the unit pixel-centre rays."""
        c = (cam.R @ axis).astype(np.float32)
        out = np.multiply(self.inv_norm, (c[1] * self.yn + c[2])[:, None])
        out += self.inv_norm * (c[0] * self.xn)[None, :]
        return out

    def background(self, cam: Camera) -> np.ndarray:
        """Sky above the horizon, textured ground fading into haze below, per pixel (float32)."""
        dz = self._world_component(cam, np.array([0.0, 0.0, 1.0]))
        img = self._world_component(cam, SUN_DIRECTION)
        img *= np.float32(SKY_SUN)
        sky = np.maximum(dz, np.float32(0.0))
        sky *= np.float32(-1.0 / SKY_FALLOFF)
        np.exp(sky, out=sky)
        sky *= np.float32(SKY_HORIZON - SKY_ZENITH)
        img += sky
        img += np.float32(SKY_ZENITH)
        if dz.min() < 0:
            below = dz < 0
            C = cam.center
            yy, xx = np.nonzero(below)
            d = np.stack([self.xn[xx], self.yn[yy], np.ones(len(xx))], 1).astype(np.float64) @ cam.R
            s = -C[2] / d[:, 2]
            xy = C[:2] + s[:, None] * d[:, :2]
            dist = s * np.linalg.norm(d, axis=1)
            # a pixel's footprint along the range at grazing incidence: average each wave over it
            footprint = dist * np.linalg.norm(d, axis=1) / (cam.fx * -d[:, 2])
            blur = np.exp(-0.5 * (footprint[:, None] * np.linalg.norm(self.ground_k, axis=1)) ** 2)
            tex = (blur * np.sin(xy @ self.ground_k.T + self.ground_phase)).mean(axis=1)
            fade = np.exp(-dist / GROUND_HAZE_M)
            img[below] = SKY_HORIZON + (GROUND_LEVEL + GROUND_TEXTURE * tex - SKY_HORIZON) * fade
        return img

    def rays(self, cam: Camera, u: np.ndarray, v: np.ndarray) -> np.ndarray:
        """(..., 3) world directions through pixel positions (u, v), scaled so that their
        camera-z component is 1 (the ray parameter is then the depth)."""
        r = np.stack([(u - cam.cx) / cam.fx, (v - cam.cy) / cam.fy, np.ones_like(u)], -1)
        return r @ cam.R


def _hit_depth(body: _Body, C: np.ndarray, d: np.ndarray) -> np.ndarray:
    """Depth of the first hit of rays C + t d on the body, inf where they miss."""
    if body.kind == "ellipsoid":
        M = _ellipsoid_matrix(body)
        o = M @ (C - body.centre)
        dd = d @ M.T
        a = np.einsum("...i,...i", dd, dd)
        b = dd @ o
        disc = b * b - a * (o @ o - 1.0)
        with np.errstate(invalid="ignore"):
            t = (-b - np.sqrt(disc)) / a
        return np.where((disc >= 0) & (t > 0), t, np.inf)
    o = body.rotation.T @ (C - body.centre)
    dd = d @ body.rotation
    hs = np.asarray(body.size, float)
    with np.errstate(divide="ignore", invalid="ignore"):
        t1, t2 = (-hs - o) / dd, (hs - o) / dd
    near = np.nanmax(np.minimum(t1, t2), axis=-1)
    far = np.nanmin(np.maximum(t1, t2), axis=-1)
    return np.where((far >= near) & (near > 0), near, np.inf)


@dataclass
class _Depth:
    """A body's depth (camera z, inf = miss) over a pixel rectangle: at the pixel centres,
    and per subsample for the pixels along the silhouette's edge (the others are inside or
    outside as a whole)."""
    rect: tuple             # x0, y0, x1, y1 (inclusive)
    centre: np.ndarray      # (h, w)
    edge_row: np.ndarray    # (h, w) row of `edge` for an edge pixel, -1 elsewhere
    edge: np.ndarray        # (n_edge, s*s)

    def coverage(self) -> np.ndarray:
        cov = np.isfinite(self.centre).astype(float)
        yy, xx = np.nonzero(self.edge_row >= 0)
        cov[yy, xx] = np.isfinite(self.edge[self.edge_row[yy, xx]]).mean(axis=1)
        return cov

    def at(self, yy: np.ndarray, xx: np.ndarray) -> np.ndarray:
        """(n, s*s) depths of the subsamples of rect-local pixels (yy, xx)."""
        out = np.repeat(self.centre[yy, xx][:, None], self.edge.shape[1], axis=1)
        rows = self.edge_row[yy, xx]
        out[rows >= 0] = self.edge[rows[rows >= 0]]
        return out


def _body_depth(view: _View, cam: Camera, body: _Body, rect: tuple) -> _Depth:
    """The body's depth over rect. Only the band along the silhouette's edge (centres within
    1 px of a hit/miss change for the smooth ellipsoid, 2 px for the box's corners) is ray
    cast per subsample."""
    import cv2

    x0, y0, x1, y1 = rect
    u, v = np.meshgrid(np.arange(x0, x1 + 1, dtype=float), np.arange(y0, y1 + 1, dtype=float))
    t_c = _hit_depth(body, cam.center, view.rays(cam, u, v))
    hit = np.isfinite(t_c).astype(np.uint8)
    if hit.sum() < 50:       # a body of a few pixels: every pixel is at its edge
        edge = np.ones_like(hit, dtype=bool)
    else:
        kernel = np.ones((3, 3) if body.kind == "ellipsoid" else (5, 5), np.uint8)
        edge = cv2.dilate(hit, kernel, borderType=cv2.BORDER_REPLICATE) != \
            cv2.erode(hit, kernel, borderType=cv2.BORDER_REPLICATE)
    yy, xx = np.nonzero(edge)
    rows = np.full(hit.shape, -1, dtype=np.int64)
    rows[yy, xx] = np.arange(len(yy))
    t_e = _hit_depth(body, cam.center, view.rays(cam, u[yy, xx][:, None] + view.sub_u,
                                                 v[yy, xx][:, None] + view.sub_v))
    return _Depth(rect, t_c, rows, t_e.reshape(len(yy), len(view.sub_u)))


def _pixel_rect(bbox: np.ndarray, cam: Camera, margin: float) -> tuple | None:
    x0, y0 = max(int(math.floor(bbox[0] - margin)), 0), max(int(math.floor(bbox[1] - margin)), 0)
    x1 = min(int(math.ceil(bbox[2] + margin)), cam.width - 1)
    y1 = min(int(math.ceil(bbox[3] + margin)), cam.height - 1)
    return None if x1 < x0 or y1 < y0 else (x0, y0, x1, y1)


def _overlap(a: tuple, b: tuple) -> tuple | None:
    r = (max(a[0], b[0]), max(a[1], b[1]), min(a[2], b[2]), min(a[3], b[3]))
    return None if r[2] < r[0] or r[3] < r[1] else r


def _sub(rect: tuple, inner: tuple) -> tuple:
    """Slices of `inner` within an array covering `rect`."""
    return slice(inner[1] - rect[1], inner[3] - rect[1] + 1), slice(inner[0] - rect[0], inner[2] - rect[0] + 1)


def render(view: _View, cam: Camera, bodies: list[_Body], lines: list) -> tuple[np.ndarray, dict]:
    """Radiance image (H, W) and, per body, its rendered area in pixels, its area if nothing
    hid it (within the frame), the centroid of its rendered coverage and its exact silhouette
    bounding box."""
    img = view.background(cam)
    hits, info = {}, {}
    for body in bodies:
        bbox = body_bbox(cam, body)
        rect = None if bbox is None else _pixel_rect(bbox, cam, 2.0)
        info[body.name] = {"bbox": bbox, "area": 0.0, "own_area": 0.0, "centroid": None}
        if rect is not None:
            hits[body.name] = _body_depth(view, cam, body, rect)
    covered = {}
    for body in bodies:
        if body.name not in hits:
            continue
        depth = hits[body.name]
        rect = depth.rect
        cov = depth.coverage()
        info[body.name]["own_area"] = float(cov.sum())
        for other, d_o in hits.items():
            ov = None if other == body.name else _overlap(rect, d_o.rect)
            if ov is not None:      # bodies whose boxes overlap: the nearer one per subsample
                yy, xx = (g.ravel() for g in np.mgrid[ov[1]:ov[3] + 1, ov[0]:ov[2] + 1])
                t = depth.at(yy - rect[1], xx - rect[0])
                t_o = d_o.at(yy - d_o.rect[1], xx - d_o.rect[0])
                cov[yy - rect[1], xx - rect[0]] = np.minimum(
                    cov[yy - rect[1], xx - rect[0]], (np.isfinite(t) & ~(t_o < t)).mean(axis=1))
        covered[body.name] = cov
        area = float(cov.sum())
        info[body.name]["area"] = area
        if area > 0:
            info[body.name]["centroid"] = (float(cov.sum(axis=0) @ np.arange(rect[0], rect[2] + 1)) / area,
                                           float(cov.sum(axis=1) @ np.arange(rect[1], rect[3] + 1)) / area)
    # every body's coverage is blended over the same background (they may share pixels)
    sky = {name: img[hits[name].rect[1]:hits[name].rect[3] + 1, hits[name].rect[0]:hits[name].rect[2] + 1].copy()
           for name in covered}
    for body in bodies:
        if body.name in covered:
            x0, y0, x1, y1 = hits[body.name].rect
            img[y0:y1 + 1, x0:x1 + 1] += covered[body.name] * (body.radiance - sky[body.name])
    if lines:
        _draw_lines(img, cam, lines, hits)
    return img, info


def _draw_lines(img: np.ndarray, cam: Camera, lines: list, hits: dict) -> None:
    """Blend the lines (cylinders of their diameters) into img: per pixel the box-filtered
    analytic coverage of its width, hidden behind the bodies. Only a band of pixels along
    each line is visited."""
    H, W = img.shape
    ends = np.array([[P0, P1] for P0, P1, _ in lines])                      # (n, 2, 3)
    Xc = cam.world_to_camera(ends)
    if np.any(Xc[..., 2] <= 0):
        keep = np.all(Xc[..., 2] > 0, axis=1)
        lines, ends, Xc = [ln for ln, k in zip(lines, keep) if k], ends[keep], Xc[keep]
    uv = (Xc[..., :2] / Xc[..., 2:]) * [cam.fx, cam.fy] + [cam.cx, cam.cy]
    uv[..., 0] += cam.skew * Xc[..., 1] / Xc[..., 2]
    z = Xc[..., 2]
    diameter = np.array([d for _, _, d in lines])
    pixels, owner = [], []
    for i in range(len(lines)):
        e = uv[i, 1] - uv[i, 0]
        half = 0.5 * diameter[i] * cam.fx / z[i].min() + 1.0
        major = 1 if abs(e[1]) >= abs(e[0]) else 0      # step along rows (v) or columns (u)
        minor = 1 - major
        lo, hi = uv[i, :, major].min() - half, uv[i, :, major].max() + half
        steps = np.arange(max(math.floor(lo), 0), min(math.ceil(hi), (W, H)[major] - 1) + 1, dtype=float)
        if steps.size == 0:
            continue
        slope = e[minor] / e[major] if e[major] != 0 else 0.0
        centre = uv[i, 0, minor] + (np.clip(steps, lo + half, hi - half) - uv[i, 0, major]) * slope
        reach = int(math.ceil(half * math.hypot(1.0, slope) + 1.0))
        q = np.empty((steps.size, 2 * reach + 2, 2))
        q[..., major] = steps[:, None]
        q[..., minor] = np.floor(centre)[:, None] + np.arange(-reach, reach + 2)[None, :]
        q = q.reshape(-1, 2)
        q = q[(q[:, 0] >= 0) & (q[:, 0] <= W - 1) & (q[:, 1] >= 0) & (q[:, 1] <= H - 1)]
        pixels.append(q)
        owner.append(np.full(len(q), i))
    if not pixels:
        return
    q, i = np.concatenate(pixels), np.concatenate(owner)
    p0, e = uv[i, 0], uv[i, 1] - uv[i, 0]
    s = np.clip(np.einsum("ij,ij->i", q - p0, e) / np.maximum(np.einsum("ij,ij->i", e, e), 1e-12), 0.0, 1.0)
    dist = np.linalg.norm(q - p0 - s[:, None] * e, axis=1)
    depth = z[i, 0] + s * (z[i, 1] - z[i, 0])
    w = diameter[i] * cam.fx / depth
    cov = np.clip(np.minimum(dist + w / 2, 0.5) - np.maximum(dist - w / 2, -0.5), 0.0, 1.0)
    px, py = q[:, 0].astype(int), q[:, 1].astype(int)
    for d_b in hits.values():
        x0, y0, x1, y1 = d_b.rect
        inside = (px >= x0) & (px <= x1) & (py >= y0) & (py <= y1) & (cov > 0)
        if np.any(inside):
            t = d_b.at(py[inside] - y0, px[inside] - x0)
            cov[inside] *= 1.0 - (t < depth[inside, None] - DEPTH_TOLERANCE_M).mean(axis=-1)
    keep = cov > 0
    if not np.any(keep):
        return
    px, py, cov = px[keep], py[keep], cov[keep]
    x0, y0 = px.min(), py.min()
    w = px.max() - x0 + 1
    h = py.max() - y0 + 1
    # lines cross (risers meet at the confluence): their transmissions multiply
    log_t = np.bincount((py - y0) * w + (px - x0), weights=np.log1p(-np.minimum(cov, 1 - 1e-12)), minlength=h * w)
    t = np.exp(log_t).reshape(h, w)
    region = img[y0:y0 + h, x0:x0 + w]
    region[...] = t * region + (1 - t) * LINE_RADIANCE


def _unit_noise(rng: np.random.Generator, shape: tuple) -> np.ndarray:
    """Zero-mean, unit-variance noise, nearly Gaussian: the sum of four uniform bytes (Irwin-Hall,
    tails cut at 3.46 sigma), a few times cheaper than rng.standard_normal for a frame."""
    b = np.frombuffer(rng.bytes(4 * math.prod(shape)), np.uint8).reshape(4, *shape)
    z = b.sum(axis=0, dtype=np.uint16).astype(np.float32)
    z -= np.float32(510.0)
    z *= np.float32(1.0 / math.sqrt(4 * (256 ** 2 - 1) / 12))
    return z


def _expose(radiance: np.ndarray, rng: np.random.Generator | None) -> np.ndarray:
    """8-bit image: DN = round(DN_PER_RADIANCE * radiance + noise), noise nearly Gaussian
    with variance READ_NOISE_DN^2 + SHOT_NOISE_DN * mean."""
    mean = np.multiply(radiance, np.float32(DN_PER_RADIANCE), dtype=np.float32)
    if rng is not None:
        sigma = np.maximum(mean, np.float32(0.0))
        sigma *= np.float32(SHOT_NOISE_DN)
        sigma += np.float32(READ_NOISE_DN ** 2)
        np.sqrt(sigma, out=sigma)
        sigma *= _unit_noise(rng, mean.shape)
        mean += sigma
    np.rint(mean, out=mean)
    np.clip(mean, 0, 255, out=mean)
    return mean.astype(np.uint8)


# ---- arguments ---------------------------------------------------------------------------------
def _whole(label: str, v, lo: int, hi: int | None = None) -> int:
    if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < lo or (hi is not None and v > hi):
        span = f"{lo}..{hi}" if hi is not None else f">= {lo}"
        raise InputError(f"{label} must be a whole number {span}, got {v!r}", fix=f"give {label} {span}")
    return int(v)


def _number(label: str, v, *, positive: bool) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)) or not math.isfinite(v) \
            or (v <= 0 if positive else v < 0):
        raise InputError(f"{label} must be a {'positive' if positive else 'non-negative'} number, got {v!r}",
                         fix=f"give {label} {'> 0' if positive else '>= 0'}")
    return float(v)


def parse_lose_camera(spec, names: list[str], duration_s: float) -> tuple[str, float, float] | None:
    """'cam2:T0:T1' (seconds) -> (camera, T0, T1)."""
    if spec is None:
        return None
    fix = f"give CAMERA:T0:T1 in seconds with 0 <= T0 < T1 <= {duration_s:g}, e.g. '{names[1]}:20:30'"
    parts = str(spec).split(":") if isinstance(spec, str) else []
    if len(parts) != 3:
        raise InputError(f"lose_camera {spec!r} is not CAMERA:T0:T1", fix=fix)
    name = parts[0].strip()
    if name not in names:
        raise InputError(f"lose_camera names camera {name!r}; the take has {', '.join(names)}", fix=fix)
    try:
        t0, t1 = float(parts[1]), float(parts[2])
    except ValueError:
        raise InputError(f"lose_camera {spec!r}: T0 and T1 must be numbers of seconds", fix=fix) from None
    if not (math.isfinite(t0) and math.isfinite(t1) and 0 <= t0 < t1 <= duration_s):
        raise InputError(f"lose_camera {spec!r}: the interval is not inside the take (0..{duration_s:g} s)", fix=fix)
    return name, t0, t1


# ---- the take ----------------------------------------------------------------------------------
def make_ground_take(out_dir, *, n_cameras: int = 3, width: int = 640, height: int = 480, fps: float = 10.0,
                     duration_s: float = 60.0, seed: int = 0, second_parachute: bool = False,
                     lose_camera: str | None = None, gimbal_short_s: float = 0.0, noise: bool = True) -> Path:
    """Write a synthetic ground-camera take into out_dir (absent or empty) and return the path
    of its take.toml. The same arguments give the same bytes. See the module doc."""
    n_cameras = _whole("n_cameras", n_cameras, 3, len(CAMERA_SITES))
    width, height = _whole("width", width, 64), _whole("height", height, 48)
    seed = _whole("seed", seed, 0)
    fps = _number("fps", fps, positive=True)
    duration_s = _number("duration_s", duration_s, positive=True)
    if duration_s > MAX_DURATION_S:
        raise InputError(f"duration_s {duration_s:g} is longer than the {MAX_DURATION_S:g} s this descent allows",
                         fix=f"give duration_s <= {MAX_DURATION_S:g}")
    n_frames = int(round(duration_s * fps))
    if n_frames < 2:
        raise InputError(f"duration_s x fps gives {n_frames} frame(s)", fix="give at least two frames")
    gimbal_short_s = _number("gimbal_short_s", gimbal_short_s, positive=False)
    short_frames = int(round(gimbal_short_s * fps))
    if short_frames >= n_frames:
        raise InputError(f"gimbal_short_s {gimbal_short_s:g} leaves no gimbal rows in a {duration_s:g} s take",
                         fix=f"give gimbal_short_s < {duration_s:g}")
    names = [n for n, _ in CAMERA_SITES[:n_cameras]]
    lose = parse_lose_camera(lose_camera, names, duration_s)
    out = Path(out_dir).expanduser()
    check_new_folder(out, "a synthetic take")
    write_folder(out, lambda tmp: _write_take(
        tmp, n_cameras=n_cameras, width=width, height=height, fps=fps, n_frames=n_frames, seed=seed,
        second_parachute=bool(second_parachute), lose=lose, short_frames=short_frames, noise=bool(noise),
        duration_s=duration_s, gimbal_short_s=gimbal_short_s))
    return out / TAKE_FILE


def _write_take(root: Path, *, n_cameras, width, height, fps, n_frames, seed, second_parachute, lose,
                short_frames, noise, duration_s, gimbal_short_s) -> None:
    from ..geometry.rig_io import save_rig

    g = _rng(seed, 0)
    motion = SystemMotion(start_altitude_m=max(MIN_START_ALTITUDE_M, END_ALTITUDE_M + DESCENT_M_S * duration_s),
                          plane_azimuth_rad=float(g.uniform(0, math.pi)), phase_rad=float(g.uniform(0, 2 * math.pi)),
                          payload_yaw0_rad=float(g.uniform(0, 2 * math.pi)))
    rig = ground_cameras(n_cameras, width, height, motion, duration_s, seed)
    names = list(rig.names)
    times = np.arange(n_frames) / fps
    release_s = DROGUE_RELEASE_FRACTION * duration_s if second_parachute else None
    pointing = {}
    for i, cam in enumerate(rig):
        window = lose[1:] if lose is not None and lose[0] == cam.name else None
        pointing[cam.name] = gimbal_pointing(cam, i, motion, n_frames, fps, seed, window)

    for sub in ("footage", "truth"):
        (root / sub).mkdir(parents=True, exist_ok=True)
    for n in names:
        (root / "footage" / n).mkdir()
    views = [_View(cam, seed, i) for i, cam in enumerate(rig)]

    def shoot(i: int, k: int) -> dict:
        cam0 = rig.cameras[i]
        cam = camera_pointed(cam0, pointing[cam0.name][0][k], pointing[cam0.name][1][k])
        bodies, lines = _scene(motion, float(times[k]), release_s)
        radiance, info = render(views[i], cam, bodies, lines)
        img = _expose(radiance, _rng(seed, 4, i, k) if noise else None)
        _write_png(root / "footage" / cam0.name / f"frame_{k:06d}.png", img)
        row = {}
        for body in bodies:
            uv = cam.project(body.centre[None])[0]
            b = info[body.name]
            visible = _inside(b["bbox"], cam) and b["own_area"] > 0 and b["area"] >= 0.99 * b["own_area"]
            row[body.name] = (uv, b["area"], visible, b["centroid"])
        return row

    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    with ThreadPoolExecutor(max_workers=max(1, min(4, cores))) as pool:
        futures = {(i, k): pool.submit(shoot, i, k) for i in range(len(names)) for k in range(n_frames)}
        rows = {key: f.result() for key, f in futures.items()}

    _write_gimbal_files(root, names, pointing, times, short_frames, seed, noise)
    extra_files = _write_truth_tables(root, names, motion, times, rows, release_s)
    save_rig(rig, root / "calibration.toml", format="anipose")
    _write_toml(root / "truth" / "truth.toml", _truth_document(
        rig, motion, lose=lose, release_s=release_s, extra_files=extra_files, seed=seed, n_cameras=n_cameras,
        width=width, height=height, fps=fps, duration_s=duration_s, n_frames=n_frames, short_frames=short_frames,
        gimbal_short_s=gimbal_short_s, second_parachute=second_parachute, noise=noise))
    cams = [{"name": n, "source": f"footage/{n}", "gimbal": f"footage/{n}_gimbal.csv"} for n in names]
    _write_toml(root / TAKE_FILE, {
        "format": FORMAT,
        "take": {"name": "synthetic-ground", "fps": fps, "calibration": "calibration.toml",
                 "calibration_format": "anipose", "calibration_units": "m"},
        "camera": cams,
        "ground_truth": {"path": "truth/truth.toml"},
    })


def _write_gimbal_files(root: Path, names: list[str], pointing: dict, times: np.ndarray, short_frames: int,
                        seed: int, noise: bool) -> None:
    """footage/<camera>_gimbal.csv: the recorded pointing (encoder noise, shortened by
    short_frames); truth/<camera>_gimbal_true.csv: the pointing the footage was rendered with."""
    n_frames = len(times)
    keep = n_frames - short_frames
    sigma = math.radians(ENCODER_SIGMA_DEG) if noise else 0.0
    for i, n in enumerate(names):
        az, el = pointing[n]
        write_gimbal_csv(root / "truth" / f"{n}_gimbal_true.csv", GimbalHistory(n, np.arange(n_frames), times, az, el))
        enc = _rng(seed, 5, i)
        noisy_az, noisy_el = az + sigma * enc.standard_normal(n_frames), el + sigma * enc.standard_normal(n_frames)
        write_gimbal_csv(root / "footage" / f"{n}_gimbal.csv",
                         GimbalHistory(n, np.arange(keep), times[:keep], noisy_az[:keep], noisy_el[:keep]))


def _write_truth_tables(root: Path, names: list[str], motion: SystemMotion, times: np.ndarray, rows: dict,
                        release_s: float | None) -> dict:
    """system.csv, attitude.csv, pixels_<camera>.csv, silhouette_<camera>.csv and, with a
    second parachute, drogue.csv; returns the [files] entries beyond the fixed ones."""
    n_frames = len(times)
    b = motion.bodies(times)
    _write_csv(root / "truth" / "system.csv",
               "frame,time_s,canopy_x,canopy_y,canopy_z,payload_x,payload_y,payload_z,"
               "canopy_vx,canopy_vy,canopy_vz,payload_vx,payload_vy,payload_vz",
               ([str(k), f"{times[k]:.6f}", *(f"{v:.6f}" for v in b["canopy"][k]),
                 *(f"{v:.6f}" for v in b["payload"][k]), *(f"{v:.6f}" for v in b["canopy_v"][k]),
                 *(f"{v:.6f}" for v in b["payload_v"][k])] for k in range(n_frames)))
    a = b["axis"]
    _write_csv(root / "truth" / "attitude.csv", "frame,time_s,plumb_deg,tilt_azimuth_deg,axis_x,axis_y,axis_z",
               ([str(k), f"{times[k]:.6f}", f"{math.degrees(math.acos(min(1.0, a[k, 2]))):.6f}",
                 f"{math.degrees(math.atan2(a[k, 0], a[k, 1])):.6f}", *(f"{v:.9f}" for v in a[k])]
                for k in range(n_frames)))
    for i, n in enumerate(names):
        out_rows = []
        for k in range(n_frames):
            r = rows[(i, k)]
            (cu, ca, cvis, _), (pu, pa, pvis, _) = r["canopy"], r["payload"]
            out_rows.append([str(k), f"{times[k]:.6f}", f"{cu[0]:.4f}", f"{cu[1]:.4f}", f"{pu[0]:.4f}",
                             f"{pu[1]:.4f}", f"{ca:.3f}", f"{pa:.3f}", str(int(cvis)), str(int(pvis))])
        _write_csv(root / "truth" / f"silhouette_{n}.csv", "frame,time_s,canopy_u,canopy_v,payload_u,payload_v",
                   ([str(k), f"{times[k]:.6f}", *_centroid_cells(rows[(i, k)]["canopy"][3]),
                     *_centroid_cells(rows[(i, k)]["payload"][3])] for k in range(n_frames)))
        _write_csv(root / "truth" / f"pixels_{n}.csv",
                   "frame,time_s,canopy_u,canopy_v,payload_u,payload_v,canopy_area_px,payload_area_px,"
                   "canopy_visible,payload_visible", out_rows)
    extra_files = {}
    if release_s is not None:
        drogue_rows = []
        for k in range(n_frames):
            d = _drogue(b["canopy"][k], float(times[k]), release_s)
            cells = [str(k), f"{times[k]:.6f}", str(int(d is not None))]
            cells += [f"{v:.6f}" for v in d["centre"]] if d is not None else ["", "", ""]
            for i, n in enumerate(names):
                r = rows[(i, k)].get("drogue")
                cells += [f"{r[0][0]:.4f}", f"{r[0][1]:.4f}", f"{r[1]:.3f}", str(int(r[2]))] if r else \
                    ["", "", "0.000", "0"]
            drogue_rows.append(cells)
        _write_csv(root / "truth" / "drogue.csv",
                   "frame,time_s,present,x,y,z," + ",".join(f"{n}_u,{n}_v,{n}_area_px,{n}_visible" for n in names),
                   drogue_rows)
        extra_files["drogue"] = {
            "path": "drogue.csv",
            "about": "the second parachute (a drogue above the main canopy, released at [second_parachute]."
                     "release_s): present, centre (ENU, m; empty when gone) and per camera its pixel, rendered "
                     "area and visibility as in pixels_<camera>.csv"}

    return extra_files


def _truth_document(rig: Rig, motion: SystemMotion, *, lose, release_s, extra_files: dict, seed: int,
                    n_cameras: int, width: int, height: int, fps: float, duration_s: float, n_frames: int,
                    short_frames: int, gimbal_short_s: float, second_parachute: bool, noise: bool) -> dict:
    """truth/truth.toml: the configuration, the models and the files (format chutescope-truth/1)."""
    cameras = {}
    for cam in rig:
        mid = motion.midpoint(np.array(duration_s / 2))
        d = mid - cam.center
        cameras[cam.name] = {
            "position_enu_m": [float(v) for v in cam.center], "focal_px": cam.fx,
            "principal_point_px": [cam.cx, cam.cy],
            "horizontal_distance_from_drop_m": float(np.hypot(*cam.center[:2])),
            "azimuth_from_drop_deg": float(math.degrees(math.atan2(cam.center[0], cam.center[1])) % 360),
            "mid_take_range_m": float(np.linalg.norm(d)),
            "mid_take_elevation_deg": float(math.degrees(math.asin(d[2] / np.linalg.norm(d))))}
    options = {"second_parachute": {"enabled": second_parachute}, "lose_camera": {"enabled": lose is not None},
               "gimbal_short": {"seconds": gimbal_short_s, "missing_frames": short_frames,
                                "gimbal_rows": n_frames - short_frames, "video_frames": n_frames}}
    if second_parachute:
        options["second_parachute"].update({
            "release_s": release_s, "gone_s": release_s + DROGUE_GONE_AFTER_S,
            "semi_axes_m": list(DROGUE_SEMI_AXES), "above_canopy_m": DROGUE_ABOVE_CANOPY_M,
            "rise_m_s": DROGUE_RISE_M_S, "radiance": DROGUE_RADIANCE,
            "about": "oblate spheroid, axis vertical; centre = canopy centre + (0, 0, above_canopy_m), joined to "
                     "the canopy's apex by a bridle line, until release_s; then rising at rise_m_s relative to the "
                     "system (no bridle); not rendered from gone_s"})
    if lose is not None:
        options["lose_camera"].update({
            "camera": lose[0], "t0_s": lose[1], "t1_s": lose[2], "slew_s": LOSE_SLEW_S,
            "offset_frame_widths": LOSE_OFFSET_WIDTHS,
            "about": "the gimbal's azimuth is offset by offset_frame_widths frame widths (smoothstep ramps of slew_s "
                     "before t0_s and after t1_s): the system is out of the frame throughout [t0_s, t1_s]; the "
                     "gimbal file records the slew"})
    return {
        "format": TRUTH_FORMAT,
        "kind": "ground",
        "generator": "chutescope.core.synth.ground_cameras.make_ground_take",
        "seed": seed,
        "world_frame": "east-north-up (x east, y north, z up), metres; origin on the ground below the system at t=0",
        "parameters": {"n_cameras": n_cameras, "width": width, "height": height, "fps": fps,
                       "duration_s": duration_s, "n_frames": n_frames, "seed": seed,
                       "second_parachute": second_parachute, "lose_camera": "" if lose is None else
                       f"{lose[0]}:{lose[1]:g}:{lose[2]:g}", "gimbal_short_s": gimbal_short_s, "noise": noise},
        "time": {"exposure": "frame k of every camera is exposed at t_k = k / fps"},
        "wind": {"east_m_s": WIND_EAST_M_S, "north_m_s": WIND_NORTH_M_S, "up_m_s": 0.0,
                 "about": "constant; the swing pivot moves with it horizontally"},
        "descent": {"rate_m_s": DESCENT_M_S, "start_altitude_m": motion.start_altitude_m,
                    "pivot_velocity_m_s": [float(v) for v in motion.velocity],
                    "about": "pivot = (0, 0, start_altitude_m) + pivot_velocity_m_s * t"},
        "swing": motion.as_dict(),
        "system": {"canopy_semi_axes_m": list(CANOPY_SEMI_AXES), "canopy_span_m": 2 * CANOPY_SEMI_AXES[0],
                   "payload_size_m": [2 * v for v in PAYLOAD_HALF_SIZE], "canopy_payload_m": CANOPY_PAYLOAD_M,
                   "system_length_m": SYSTEM_LENGTH_M, "confluence_above_payload_m": CONFLUENCE_ABOVE_PAYLOAD_M,
                   "suspension_lines": N_SUSPENSION_LINES, "riser_diameter_m": RISER_DIAMETER_M,
                   "line_diameter_m": LINE_DIAMETER_M, "payload_yaw_rate_deg_s": PAYLOAD_YAW_RATE_DEG_S,
                   "payload_yaw0_deg": math.degrees(motion.payload_yaw0_rad),
                   "about": "canopy: oblate spheroid, third semi-axis along the axis; payload: box, third side along "
                            "the axis, first side at azimuth yaw0 + rate t made perpendicular to the axis; both "
                            "centrally symmetric, so the centre's projection is the silhouette centroid up to "
                            "perspective (see files.silhouette)"},
        "encoder_noise": {"sigma_deg": ENCODER_SIGMA_DEG if noise else 0.0,
                          "about": "independent Gaussian noise on the recorded azimuth and elevation of every frame "
                                   "(footage/<camera>_gimbal.csv); truth/<camera>_gimbal_true.csv is the pointing "
                                   "the footage was rendered with"},
        "gimbal": {"lag": "second order: theta'' = wn^2 (target - theta) - 2 zeta wn theta', from its steady state",
                   "natural_frequency_rad_s": LAG_NATURAL_RAD_S, "damping": LAG_DAMPING,
                   "target": "bearing (azimuth, elevation) of the midpoint of canopy and payload centres from the "
                             "camera, plus the operator's aim error",
                   "aim_error_px": AIM_ERROR_PX * height / 480, "aim_error_periods_s": list(AIM_PERIODS_S),
                   "aim_error_model": "three sinusoids per axis, each aim_error_px / 3 at the focal length, periods "
                                      "and phases from the seed",
                   "mount": "perfect: levelled and north-aligned (calibration R = pointing_rotation(0, 0))"},
        "cameras": cameras,
        "render": {"supersample": SUPERSAMPLE, "canopy_radiance": CANOPY_RADIANCE,
                   "payload_radiance": PAYLOAD_RADIANCE, "line_radiance": LINE_RADIANCE,
                   "sky_zenith": SKY_ZENITH, "sky_horizon": SKY_HORIZON, "ground_level": GROUND_LEVEL,
                   "dn_per_radiance": DN_PER_RADIANCE, "read_noise_dn": READ_NOISE_DN if noise else 0.0,
                   "shot_noise_dn": SHOT_NOISE_DN if noise else 0.0,
                   "image": "8-bit grayscale PNG, DN = round(dn_per_radiance * radiance + noise), noise of variance "
                            "read_noise_dn^2 + shot_noise_dn * mean, nearly Gaussian (sum of four uniform variates)"},
        **options,
        "files": {
            "system": {"path": "system.csv",
                       "columns": ["frame", "time_s", "canopy_x", "canopy_y", "canopy_z", "payload_x", "payload_y",
                                   "payload_z", "canopy_vx", "canopy_vy", "canopy_vz", "payload_vx", "payload_vy",
                                   "payload_vz"],
                       "about": "body centres (ENU, m) and their exact analytic velocities (m/s) per frame"},
            "attitude": {"path": "attitude.csv",
                         "columns": ["frame", "time_s", "plumb_deg", "tilt_azimuth_deg", "axis_x", "axis_y", "axis_z"],
                         "about": "the axis payload -> canopy (unit, ENU), its angle to the vertical (plumb angle "
                                  "theta_sp) and the azimuth it leans toward"},
            "pixels": {"path": "pixels_{camera}.csv",
                       "columns": ["frame", "time_s", "canopy_u", "canopy_v", "payload_u", "payload_v",
                                   "canopy_area_px", "payload_area_px", "canopy_visible", "payload_visible"],
                       "about": "projection of each body's centre through the true pointed camera (pixel centres at "
                                "integers); area = rendered coverage in pixels; visible = 1 when the whole "
                                "silhouette is inside the frame and nothing hides it"},
            "silhouette": {"path": "silhouette_{camera}.csv",
                           "columns": ["frame", "time_s", "canopy_u", "canopy_v", "payload_u", "payload_v"],
                           "about": "centroid of each body's rendered coverage (4x4 subsamples; empty where none): "
                                    "what an ideal silhouette-centroid tracker measures. It differs from the "
                                    "projected centre (pixels_{camera}.csv) by perspective: up to ~0.2 px for the "
                                    "oblate canopy seen obliquely from the nearest camera, ~0.01 px for the payload"},
            "gimbal_true": {"path": "{camera}_gimbal_true.csv", "format": "core.footage.gimbal",
                            "about": "the pointing the footage was rendered with (every frame)"},
            **extra_files,
        },
    }


def _centroid_cells(c) -> list[str]:
    return ["", ""] if c is None else [f"{c[0]:.4f}", f"{c[1]:.4f}"]


def _write_png(path: Path, img: np.ndarray) -> None:
    import cv2

    # Huffman-only deflate: noisy frames compress no better otherwise, and it is the fastest
    if not cv2.imwrite(str(path), img, [cv2.IMWRITE_PNG_STRATEGY, cv2.IMWRITE_PNG_STRATEGY_HUFFMAN_ONLY]):
        raise InputError("cannot write the image", path=path, fix="check the disk space and permissions")


