"""Synthetic take of the payload's upward camera (paper 000, Sec. II; system (b) of issue 9).

    make_payload_camera_take(out_dir, *, width=600, height=400, n_frames=72, fps=30.0, seed=0,
                             glare=True, occlusion=True, noise=True) -> Path of take.toml

One wide-angle camera "up" on the payload looks up the canopy axis (110 deg horizontal field
of view, OpenCV radial distortion k1 < 0, k2 > 0: barrel). The camera frame is the world
frame (R = I, t = 0). The canopy is a light-coloured parafoil planform (7 m span along its
body y, 2.8 m chord along body x, rounded tips, darker rib seams) in the plane z = D (the
trailing distance, 7 m), parallel to the image plane, with a RED panel centred at body
x = +0.75 m and a GREEN one at x = -0.75 m (0.9 m x 0.45 m each, long side along body x). Its
centre moves laterally (dx, dy metres in camera x, y) and it twists through the full 360 deg:
twist = angle of the body +x axis (the red panel's direction) in the camera's x-y plane,
from camera +x toward camera +y, wrapped to (-180, 180].

The footage is rendered by analytic inverse mapping through the TRUE distorted camera: each
sample's ray (Camera.unproject at pixel centres, refined per sub-sample by Newton on
Camera.distort_normalized) meets the plane z = D, and the plane point is classified in the
canopy's body frame. Pixels whose 8-neighbourhood holds another material (edges of the
outline, panels and risers) are supersampled 4x4 on a jittered stratified grid (unbiased
coverage, no aliasing pattern locked to the pixel grid); the others take their centre
sample, with the thin rib seams blended in by their box-filtered coverage. Risers are 3D cylinders
from near the payload to just below the canopy, drawn by the exact distance of each ray to
their axis. Sun glare is a lens effect in the image: a saturated disc plus an exponential
bloom added to every pixel (neutral white, so it changes the colour differences only where
a channel clips). Linear 8-bit RGB PNG, a little Gaussian sensor noise.

Events (drawn from the seed, never overlapping): glare episodes with the sun on the canopy's
outline (its clipped zone washes part of the canopy, sometimes a panel), a sun far from the
canopy (in view, not on it), riser episodes across a panel, and a riser across the fabric
clear of the panels. The truth flags are measured on the rendered frame: glare = a canopy
pixel clipped in some channel; occluded = a riser in front of a panel.

Truth: truth/truth.toml (format "chutescope-truth/1", kind "payload_camera") and
truth/canopy_relative.csv (frame,time_s,u_px,v_px,dx_m,dy_m,twist_deg,glare,occluded), where
u, v is the canopy centre projected through the distorted camera.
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
from ..runtime.staged_output import check_new_folder, write_folder
from ..footage.take import FORMAT, TAKE_FILE
from .truth_files import write_toml as _write_toml

TRUTH_FORMAT = "chutescope-truth/1"
TRUTH_KIND = "payload_camera"
CAMERA_NAME = "up"

# camera: true angular horizontal field of view through the distortion
HFOV_DEG = 110.0
K1, K2 = -0.25, 0.05
TRAILING_DISTANCE_M = 7.0

# canopy (body frame: x forward along the chord, y along the span, in the plane z = D)
SPAN_M, CHORD_M = 7.0, 2.8
TIP_EXPONENT = 6            # chord(y) = C * sqrt(1 - |2y/S|^6): rounded tips
N_CELLS = 9
SEAM_M = 0.045
PANEL_OFFSET_M = 0.75       # panel centres at body x = +-0.75 m (red +, green -)
PANEL_LENGTH_M, PANEL_WIDTH_M = 0.9, 0.45

# linear RGB reflectance / radiance in [0, 1]
FABRIC = (0.90, 0.88, 0.80)
SEAM = (0.74, 0.72, 0.66)
RED = (0.82, 0.11, 0.10)
GREEN = (0.11, 0.64, 0.22)
RISER = (0.11, 0.10, 0.09)
SKY_ZENITH = (0.28, 0.48, 0.86)
SKY_LOW = (0.60, 0.73, 0.94)

RISER_DIAMETER_M = 0.06
RISER_NEAR_Z_M = 0.4        # riser's lower end (at the payload), above the camera
SUBSAMPLES = 4              # per axis, at edge pixels (jittered: unbiased)
JITTER_TILE = 64
NOISE_DN = (0.8, 0.006)     # sigma = a + b * value (DN), per channel

# materials of a sample
SKY, FABRIC_ID, SEAM_ID, RED_ID, GREEN_ID = 0, 1, 2, 3, 4
RISER_BIT = 8


def _rng(seed: int, *key: int) -> np.random.Generator:
    return np.random.default_rng([int(seed), *[int(k) for k in key]])


def wrap_deg(a):
    """Angle(s) in degrees wrapped to (-180, 180] (the truth's own, independent of the
    measurement's code)."""
    w = np.mod(np.asarray(a, float) + 180.0, 360.0) - 180.0
    w = np.where(w == -180.0, 180.0, w)
    return float(w) if np.ndim(w) == 0 else w


# ---- camera -----------------------------------------------------------------------------------
def payload_camera(width: int = 600, height: int = 400, seed: int = 0) -> Camera:
    """The upward camera: R = I, t = 0 (camera frame = world frame), square pixels, a
    principal point a few pixels off centre, barrel distortion (k1 < 0, k2 > 0) and fx set
    so that the true horizontal field of view (through the distortion) is HFOV_DEG."""
    rng = _rng(seed, 1)
    k1 = K1 + rng.uniform(-0.01, 0.01)
    k2 = K2 + rng.uniform(-0.005, 0.005)
    p = rng.uniform(-2e-4, 2e-4, 2)
    xu = math.tan(math.radians(HFOV_DEG) / 2)
    fx = (width / 2) / (xu * (1 + k1 * xu ** 2 + k2 * xu ** 4))
    off = rng.uniform(-3.0, 3.0, 2) * width / 600.0
    K = np.array([[fx, 0, (width - 1) / 2 + off[0]], [0, fx, (height - 1) / 2 + off[1]], [0, 0, 1.0]])
    return Camera(CAMERA_NAME, width, height, K, np.array([k1, k2, p[0], p[1], 0.0]), np.eye(3), np.zeros(3))


# ---- scene ------------------------------------------------------------------------------------
@dataclass(frozen=True)
class CanopyState:
    """Canopy centre in the camera's x, y (metres) and twist (degrees, see the module doc)."""
    dx_m: float
    dy_m: float
    twist_deg: float


@dataclass(frozen=True)
class Sun:
    """Sun glare in the image: disc centre (pixels), disc radius and bloom length (pixels)."""
    u: float
    v: float
    radius_px: float
    bloom_px: float


@dataclass(frozen=True)
class Riser:
    """A riser: cylinder of `diameter` from `a` to `b` (camera frame, metres)."""
    a: tuple
    b: tuple
    diameter: float = RISER_DIAMETER_M


def panel_centres(state: CanopyState, distance_m: float = TRAILING_DISTANCE_M) -> dict[str, np.ndarray]:
    """Centres of the red and green panels and of the canopy, camera frame (metres)."""
    c = np.array([state.dx_m, state.dy_m, distance_m])
    t = math.radians(state.twist_deg)
    ex = np.array([math.cos(t), math.sin(t), 0.0])
    return {"canopy": c, "red": c + PANEL_OFFSET_M * ex, "green": c - PANEL_OFFSET_M * ex}


def _to_body(xy_n: np.ndarray, state: CanopyState, D: float) -> tuple[np.ndarray, np.ndarray]:
    """Normalized undistorted coordinates (..., 2) -> canopy body coordinates on the plane."""
    px = D * xy_n[..., 0] - state.dx_m
    py = D * xy_n[..., 1] - state.dy_m
    t = math.radians(state.twist_deg)
    c, s = math.cos(t), math.sin(t)
    return c * px + s * py, -s * px + c * py


def _inside_canopy(qx, qy):
    half = 0.5 * CHORD_M * np.sqrt(np.clip(1 - np.abs(2 * qy / SPAN_M) ** TIP_EXPONENT, 0, None))
    return (np.abs(qy) <= SPAN_M / 2) & (np.abs(qx) <= half)


def _seam_distance(qy):
    """Distance (m) of body-frame points to the nearest rib seam line (cell boundaries, not the tips)."""
    cell = SPAN_M / N_CELLS
    d = np.abs(np.mod(qy + SPAN_M / 2 + cell / 2, cell) - cell / 2)
    return np.where(np.abs(qy) < SPAN_M / 2 - cell / 2, d, np.inf)


def _material(qx, qy, seams: bool = True):
    """Material id of body-frame plane points (sky outside the planform); without `seams`
    the seams count as fabric (they are then drawn by their analytic coverage)."""
    inside = _inside_canopy(qx, qy)
    in_w = np.abs(qy) <= PANEL_WIDTH_M / 2
    red = in_w & (np.abs(qx - PANEL_OFFSET_M) <= PANEL_LENGTH_M / 2)
    green = in_w & (np.abs(qx + PANEL_OFFSET_M) <= PANEL_LENGTH_M / 2)
    m = np.where(inside, FABRIC_ID, SKY).astype(np.int8)
    if seams:
        m[inside & (_seam_distance(qy) <= SEAM_M / 2)] = SEAM_ID
    m[red] = RED_ID
    m[green] = GREEN_ID
    return m


def _shade(qx, qy):
    """Diffuse light on the underside: brighter mid-span, a gentle chordwise gradient."""
    return 0.93 + 0.05 * np.cos(np.pi * qy / SPAN_M) - 0.03 * qx / CHORD_M


_COLOURS = np.array([(0, 0, 0), FABRIC, SEAM, RED, GREEN], float)


def canopy_outline(state: CanopyState, D: float = TRAILING_DISTANCE_M, n: int = 400) -> np.ndarray:
    """Points on the planform's outline, camera frame (n, 3)."""
    y = SPAN_M / 2 * np.sin(np.linspace(-np.pi / 2, np.pi / 2, n // 2))
    half = 0.5 * CHORD_M * np.sqrt(np.clip(1 - np.abs(2 * y / SPAN_M) ** TIP_EXPONENT, 0, None))
    q = np.concatenate([np.stack([half, y], 1), np.stack([-half, y[::-1]], 1)])
    t = math.radians(state.twist_deg)
    c, s = math.cos(t), math.sin(t)
    x = state.dx_m + c * q[:, 0] - s * q[:, 1]
    yy = state.dy_m + s * q[:, 0] + c * q[:, 1]
    return np.stack([x, yy, np.full(len(x), D)], 1)


def _riser_hits(xy_n: np.ndarray, riser: Riser) -> np.ndarray:
    """Whether each ray (normalized coordinates, from the camera centre) passes within the
    riser's radius of its axis segment, in front of the camera."""
    d = np.concatenate([xy_n, np.ones(xy_n.shape[:-1] + (1,))], -1)
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    a, b = np.asarray(riser.a, float), np.asarray(riser.b, float)
    u = b - a
    w0 = -a                                   # camera centre minus segment start
    uu = u @ u
    du = d @ u
    dw = d @ w0
    uw = u @ w0
    # closest points: ray c + tau d, segment a + sig u
    sig = np.clip((uw - dw * du) / np.maximum(uu - du * du, 1e-18), 0.0, 1.0)
    tau = sig * du - dw
    diff = w0 + tau[..., None] * d - sig[..., None] * u
    return (np.einsum("...i,...i->...", diff, diff) <= (riser.diameter / 2) ** 2) & (tau > 0)


class PayloadRenderer:
    """Renders frames of the upward camera. Per camera, once: the undistorted normalized
    coordinates of every pixel centre (Camera.unproject), the inverse Jacobian of the
    distortion there (to solve sub-samples by Newton on Camera.distort_normalized), the sky
    and a tile of stratified jitter."""

    def __init__(self, camera: Camera, seed: int = 0, distance_m: float = TRAILING_DISTANCE_M):
        self.cam = camera
        self.D = float(distance_m)
        W, H = camera.width, camera.height
        uu, vv = np.meshgrid(np.arange(W, dtype=float), np.arange(H, dtype=float))
        rays = camera.unproject(np.stack([uu, vv], -1))
        if not np.all(np.isfinite(rays)):
            raise InputError("the synthetic lens distortion does not invert over the whole image",
                             camera=camera.name, fix="this is a bug in the synthetic camera")
        self.xy = (rays[..., :2] / rays[..., 2:]).reshape(-1, 2)
        h = 1e-6
        dist = camera.distort_normalized
        jx = (dist(self.xy + [h, 0]) - dist(self.xy - [h, 0])) / (2 * h)
        jy = (dist(self.xy + [0, h]) - dist(self.xy - [0, h])) / (2 * h)
        # inverse of J[r, c] = d distorted_r / d xy_c, per pixel: rows (a, b), (c, d)
        det = jx[:, 0] * jy[:, 1] - jy[:, 0] * jx[:, 1]
        self.J_inv = np.stack([jy[:, 1], -jy[:, 0], -jx[:, 1], jx[:, 0]], -1) / det[:, None]
        # plane metres per pixel (isotropic approximation), for the seams' coverage
        self.m_per_px = self.D * np.sqrt(1.0 / (np.abs(det) * camera.fx * camera.fy))
        # sky: lighter away from the zenith and toward one side
        g = _rng(seed, 2).uniform(0, 2 * np.pi)
        off_axis = np.degrees(np.arctan(np.linalg.norm(self.xy, axis=1)))
        side = self.xy @ np.array([math.cos(g), math.sin(g)])
        f = np.clip(0.45 * off_axis / 60.0 + 0.25 * np.tanh(side) + 0.2, 0, 1)[:, None]
        self.sky = (1 - f) * np.array(SKY_ZENITH) + f * np.array(SKY_LOW)
        self.sky_dn = (255.0 * self.sky).astype(np.float32).reshape(H, W, 3)
        s = SUBSAMPLES
        jit = _rng(seed, 3).uniform(0, 1, (JITTER_TILE, JITTER_TILE, s * s, 2))
        grid = np.stack(np.meshgrid(np.arange(s), np.arange(s)), -1).reshape(s * s, 2)
        self.jitter = (grid + jit) / s - 0.5   # (tile, tile, s*s, 2) offsets (du, dv) in pixels

    # -- sub-sample rays ------------------------------------------------------------------------
    def subsample_xy(self, idx: np.ndarray) -> np.ndarray:
        """(len(idx), s*s, 2) undistorted normalized coordinates of the pixels' sub-samples."""
        cam, W = self.cam, self.cam.width
        u, v = idx % W, idx // W
        off = self.jitter[v % JITTER_TILE, u % JITTER_TILE]
        target = cam.pixels_to_normalized(np.stack([u[:, None] + off[..., 0], v[:, None] + off[..., 1]], -1))
        Ji = self.J_inv[idx][:, None, :]

        def solve(r):   # J_centre^-1 r, per sub-sample
            return np.stack([Ji[..., 0] * r[..., 0] + Ji[..., 1] * r[..., 1],
                             Ji[..., 2] * r[..., 0] + Ji[..., 3] * r[..., 1]], -1)

        x = self.xy[idx][:, None] - solve(cam.distort_normalized(self.xy[idx])[:, None] - target)
        for _ in range(8):   # chord Newton: the centre's Jacobian, gaining ~1/150 per step
            r = cam.distort_normalized(x) - target
            if np.abs(r).max() < 1e-12:     # 3e-10 px
                break
            x = x - solve(r)
            r = None
        if r is None:
            r = cam.distort_normalized(x) - target
        bad = ~(np.abs(r).max(-1) < 1e-10)
        if bad.any():   # never at these distortions; kept exact if it ever happens
            rays = cam.unproject(cam.normalized_to_pixels(target[bad]))
            x[bad] = rays[:, :2] / rays[:, 2:]
        return x

    # -- one frame ------------------------------------------------------------------------------
    def _evaluate(self, xy_n, state, risers, seam_px=None):
        """Materials, colours and riser hits of samples. With seam_px (metres per pixel at each
        sample, pixel centres only) the seams are blended in by their box-filtered coverage
        instead of being a material: a seam is thinner than the edge band they would need."""
        qx, qy = _to_body(xy_n, state, self.D)
        m = _material(qx, qy, seams=seam_px is None)
        shade = _shade(qx, qy)[..., None]
        rgb = _COLOURS[m] * shade
        if seam_px is not None:
            cov = np.clip(SEAM_M / 2 / seam_px + 0.5 - _seam_distance(qy) / seam_px, 0, 1)
            cov[m != FABRIC_ID] = 0
            rgb += cov[:, None] * (np.array(SEAM) - np.array(FABRIC)) * shade
        riser = np.zeros(m.shape, bool)
        for r in risers:
            riser |= _riser_hits(xy_n, r)
        return m, rgb, riser

    def render(self, state: CanopyState, sun: Sun | None = None, risers: tuple = (),
               noise_rng: np.random.Generator | None = None) -> tuple[np.ndarray, dict]:
        """The frame (H, W, 3) uint8 BGR and what it shows: {"glare": a canopy pixel clipped,
        "glare_px": clipped canopy pixels, "occluded_px": riser area in front of the panels
        (pixels)}."""
        import cv2

        cam, D = self.cam, self.D
        W, H = cam.width, cam.height
        # pixels the canopy can touch: its projected outline (a homeomorphism of the plane:
        # the interior maps inside), filled and grown by 2 px
        region = np.zeros((H, W), np.uint8)
        uv = cam.project(canopy_outline(state, D))
        if np.all(np.isfinite(uv)):
            poly = np.round(np.clip(uv, -1e6, 1e6) * 16).astype(np.int32)
            cv2.fillPoly(region, [poly], 1, lineType=cv2.LINE_8, shift=4)
            region = cv2.dilate(region, np.ones((3, 3), np.uint8), iterations=2)
        for r in risers:
            self._riser_region(region, r)
        dn = self.sky_dn.copy()          # the image in DN (float), sky where nothing else is
        x0, y0, w, h = cv2.boundingRect(region)
        canopy_cov = np.zeros((h, w))
        occl_cov = np.zeros((h, w))
        win = region[y0:y0 + h, x0:x0 + w].astype(bool)
        local = np.flatnonzero(win)
        if len(local):
            glob = (y0 + local // w) * W + x0 + local % w
            out = self.sky[(y0 + np.arange(h)[:, None]) * W + x0 + np.arange(w)].reshape(-1, 3)
            m, c, rz = self._evaluate(self.xy[glob], state, risers, self.m_per_px[glob])
            mat = np.zeros(h * w, np.int8)
            mat[local] = m + RISER_BIT * rz
            c[rz] = RISER
            out[local] = np.where((rz | (m > 0))[:, None], c, out[local])
            canopy_cov.flat[local] = m > 0
            occl_cov.flat[local] = rz & (m >= RED_ID)
            # edge pixels: an 8-neighbour of another material (both sides of every edge)
            img = mat.reshape(h, w)
            pad = np.pad(img, 1, mode="edge")
            edge = np.zeros((h, w), bool)
            for dy in (-1, 0, 1):
                for dx in (-1, 0, 1):
                    if dy or dx:
                        edge |= pad[1 + dy:h + 1 + dy, 1 + dx:w + 1 + dx] != img
            eloc = np.flatnonzero(edge & win)
            for chunk in np.array_split(eloc, max(1, len(eloc) // 4096)):
                if not len(chunk):
                    continue
                g = (y0 + chunk // w) * W + x0 + chunk % w
                m, c, rz = self._evaluate(self.subsample_xy(g), state, risers)
                c = np.where((m > 0)[..., None], c, self.sky[g][:, None])
                c[rz] = RISER
                out[chunk] = c.mean(axis=1)
                canopy_cov.flat[chunk] = (m > 0).mean(axis=1)
                occl_cov.flat[chunk] = (rz & (m >= RED_ID)).mean(axis=1)
            dn[y0:y0 + h, x0:x0 + w] = 255.0 * out.reshape(h, w, 3)
        if sun is not None:
            dn += (255.0 * glare_radiance(W, H, sun)).astype(np.float32)[..., None]
        clipped = (dn[y0:y0 + h, x0:x0 + w].max(axis=2) >= 255.0) & (canopy_cov > 0)
        if noise_rng is not None:
            dn += (np.float32(NOISE_DN[0]) + np.float32(NOISE_DN[1]) * dn) * \
                noise_rng.standard_normal(dn.shape, dtype=np.float32)
        np.rint(dn, out=dn)
        np.clip(dn, 0, 255, out=dn)
        img = cv2.cvtColor(dn.astype(np.uint8), cv2.COLOR_RGB2BGR)
        info = {"glare": bool(clipped.any()), "glare_px": int(clipped.sum()), "occluded_px": float(occl_cov.sum())}
        return img, info

    def _riser_region(self, region: np.ndarray, riser: Riser) -> None:
        """Mark the pixels the riser can cover: its projected axis, as wide as its pinhole
        image (an upper bound under barrel distortion) plus 2 px."""
        import cv2

        cam = self.cam
        a, b = np.asarray(riser.a, float), np.asarray(riser.b, float)
        lam = np.linspace(0, 1, 97)[:, None]
        pts = a + lam * (b - a)
        uv = cam.project(pts)
        half = 0.5 * riser.diameter * max(cam.fx, cam.fy) / pts[:, 2] + 2.0
        for i in range(len(pts) - 1):
            p0, p1 = uv[i], uv[i + 1]
            if not (np.all(np.isfinite(p0)) and np.all(np.isfinite(p1))):
                continue
            if max(abs(p0).max(), abs(p1).max()) > 1e5:
                continue
            th = int(math.ceil(2 * max(half[i], half[i + 1]))) + 1
            cv2.line(region, (int(round(p0[0] * 16)), int(round(p0[1] * 16))),
                     (int(round(p1[0] * 16)), int(round(p1[1] * 16))), 1, thickness=th, shift=4)


def glare_radiance(width: int, height: int, sun: Sun) -> np.ndarray:
    """Additive white glare (H, W): the disc (anti-aliased, far above full scale) and its
    bloom, exponential from the disc edge plus a faint wide halo."""
    u, v = np.meshgrid(np.arange(width, dtype=float), np.arange(height, dtype=float))
    d = np.hypot(u - sun.u, v - sun.v)
    disc = np.clip(sun.radius_px + 0.5 - d, 0, 1)
    bloom = 1.1 * np.exp(-np.maximum(d - sun.radius_px, 0) / sun.bloom_px) + 0.12 * np.exp(-d / (6 * sun.bloom_px))
    return 5.0 * disc + (1 - disc) * bloom


# ---- motion and events ------------------------------------------------------------------------
@dataclass
class Motion:
    """Lateral swing of the canopy centre and the twist sweep (full 360 deg plus a wobble)."""
    amp_m: tuple
    period_s: tuple
    phase: tuple
    twist0_deg: float
    direction: float
    wobble_deg: float
    wobble_cycles: float
    wobble_phase: float

    @classmethod
    def from_seed(cls, seed: int) -> "Motion":
        r = _rng(seed, 4)
        return cls(amp_m=tuple(r.uniform(0.4, 0.8, 2)), period_s=tuple(r.uniform(2.0, 4.0, 2)),
                   phase=tuple(r.uniform(0, 2 * np.pi, 2)), twist0_deg=float(r.uniform(-180, 180)),
                   direction=float(r.choice([-1.0, 1.0])), wobble_deg=float(r.uniform(4.0, 8.0)),
                   wobble_cycles=3.0, wobble_phase=float(r.uniform(0, 2 * np.pi)))

    def at(self, k: int, n: int, fps: float) -> CanopyState:
        t = k / fps
        dx = self.amp_m[0] * math.sin(2 * math.pi * t / self.period_s[0] + self.phase[0])
        dy = self.amp_m[1] * math.sin(2 * math.pi * t / self.period_s[1] + self.phase[1])
        tw = (self.twist0_deg + self.direction * 360.0 * k / n
              + self.wobble_deg * math.sin(2 * math.pi * self.wobble_cycles * k / n + self.wobble_phase))
        return CanopyState(dx, dy, wrap_deg(tw))

    def as_dict(self) -> dict:
        return {"amplitude_m": list(self.amp_m), "period_s": list(self.period_s), "phase_rad": list(self.phase),
                "twist0_deg": self.twist0_deg, "direction": self.direction, "wobble_deg": self.wobble_deg,
                "wobble_cycles": self.wobble_cycles, "wobble_phase_rad": self.wobble_phase,
                "model": "dx = A_x sin(2 pi t / T_x + phase_x), dy likewise; twist_k = twist0 + direction * 360 k / n "
                         "+ wobble sin(2 pi cycles k / n + wobble_phase), wrapped to (-180, 180]"}


GLARE_EPISODE, FAR_SUN, OCCLUSION, CLEAR_RISER = "glare", "far sun", "riser on a panel", "riser clear of panels"


def plan_events(n: int, seed: int, glare: bool, occlusion: bool) -> dict[int, tuple[str, int]]:
    """frame -> (event kind, episode number). Episodes of 3 frames (1 below 24 frames), at
    least one clean frame between two, placed in priority order while they fit."""
    kinds = []
    if glare:
        kinds += [GLARE_EPISODE, GLARE_EPISODE, FAR_SUN]
    if occlusion:
        kinds += [OCCLUSION, OCCLUSION, CLEAR_RISER]
    order = {GLARE_EPISODE: 0, OCCLUSION: 1, FAR_SUN: 2, CLEAR_RISER: 3}
    kinds.sort(key=lambda k: order[k])            # glare, glare, occl, occl, far, clear
    length = 3 if n >= 24 else 1
    rng = _rng(seed, 5)
    taken = np.zeros(n, bool)
    out = {}
    for e, kind in enumerate(kinds):
        for _ in range(200):
            s = int(rng.integers(1, max(2, n - length)))
            lo, hi = max(s - 1, 0), min(s + length + 1, n)
            if s + length <= n and not taken[lo:hi].any():
                taken[s:s + length] = True
                for k in range(s, s + length):
                    out[k] = (kind, e)
                break
    return out


def _panel_corners_n(state: CanopyState, D: float) -> list[np.ndarray]:
    """Outline samples of each panel in normalized coordinates."""
    t = math.radians(state.twist_deg)
    c, s = math.cos(t), math.sin(t)
    out = []
    for sign in (1, -1):
        lx = np.linspace(-PANEL_LENGTH_M / 2, PANEL_LENGTH_M / 2, 10)
        ly = np.linspace(-PANEL_WIDTH_M / 2, PANEL_WIDTH_M / 2, 6)
        q = np.concatenate([np.stack([lx, np.full(10, ly[0])], 1), np.stack([lx, np.full(10, ly[-1])], 1),
                            np.stack([np.full(6, lx[0]), ly], 1), np.stack([np.full(6, lx[-1]), ly], 1)])
        q[:, 0] += sign * PANEL_OFFSET_M
        x = state.dx_m + c * q[:, 0] - s * q[:, 1]
        y = state.dy_m + s * q[:, 0] + c * q[:, 1]
        out.append(np.stack([x, y], 1) / D)
    return out


def riser_through(p_n: np.ndarray, phi: float, D: float, beyond_n: float) -> Riser:
    """A riser whose image is the line through normalized point p_n at angle phi: its lower
    end near the payload (outside the field of view), its upper end just below the canopy,
    `beyond_n` (normalized units) past p_n."""
    e = np.array([math.cos(phi), math.sin(phi)])
    a_n = p_n + e * max(2.0 - float(p_n @ e), 1.0)
    b_n = p_n - e * beyond_n
    za, zb = RISER_NEAR_Z_M, D - 0.25
    return Riser(tuple(float(v) for v in (za * a_n[0], za * a_n[1], za)),
                 tuple(float(v) for v in (zb * b_n[0], zb * b_n[1], zb)))


def _riser_clearance_px(riser: Riser, state: CanopyState, cam: Camera, D: float) -> float:
    """Smallest pinhole-pixel gap between the riser's edge and the panels' outlines."""
    a, b = np.asarray(riser.a), np.asarray(riser.b)
    lam = np.linspace(0, 1, 400)[:, None]
    pts = a + lam * (b - a)
    pn = pts[:, :2] / pts[:, 2:]
    half = riser.diameter / 2 / pts[:, 2]
    gap = np.inf
    for poly in _panel_corners_n(state, D):
        d = np.linalg.norm(pn[:, None] - poly[None], axis=2) - half[:, None]
        gap = min(gap, float(d.min()) * cam.fx)
    return gap


def event_scene(kind: str, episode: int, k: int, state: CanopyState, cam: Camera, seed: int,
                D: float = TRAILING_DISTANCE_M) -> tuple[Sun | None, tuple]:
    """The sun and risers of frame k of an event episode (drawn from (seed, episode))."""
    r = _rng(seed, 6, episode)
    px = cam.width / 600.0          # sizes in pixels scale with the image
    if kind == GLARE_EPISODE:
        radius, bloom = px * r.uniform(10, 16), px * r.uniform(10, 14)
        outline = cam.project(canopy_outline(state, D))
        centre = cam.project(panel_centres(state, D)["canopy"][None])[0]
        if r.random() < 0.5:     # anywhere on the outline
            i = int(r.integers(len(outline)))
        else:                    # at the leading or trailing edge, beyond a panel's outer end
            ends = [panel_centres(state, D)[c] for c in ("red", "green")]
            p_end = cam.project(ends[int(r.integers(2))][None])[0]
            i = int(np.argmin(np.linalg.norm(outline - p_end, axis=1)))
        inward = px * (r.uniform(-12, 22) + 3.0 * (k % 3))
        e = centre - outline[i]
        e /= max(np.linalg.norm(e), 1e-9)
        p = outline[i] + inward * e
        return Sun(float(p[0]), float(p[1]), float(radius), float(bloom)), ()
    if kind == FAR_SUN:
        radius, bloom = px * r.uniform(10, 16), px * r.uniform(10, 14)
        reach = radius + 2.6 * bloom + 30 * px
        outline = cam.project(canopy_outline(state, D))
        for _ in range(200):
            p = r.uniform([0, 0], [cam.width, cam.height])
            if np.linalg.norm(outline - p, axis=1).min() > reach and not _inside_outline(p, outline):
                return Sun(float(p[0]), float(p[1]), float(radius), float(bloom)), ()
        return None, ()
    if kind == OCCLUSION:
        which = "red" if r.random() < 0.5 else "green"
        phi = r.uniform(0, 2 * np.pi)
        t = math.radians(state.twist_deg)
        perp = np.array([-math.sin(t), math.cos(t)])
        along = np.array([math.cos(t), math.sin(t)])
        off = r.uniform(-0.5, 0.5) * PANEL_WIDTH_M / 2 * perp + r.uniform(-0.4, 0.4) * PANEL_LENGTH_M / 2 * along
        p = panel_centres(state, D)[which][:2] + off
        return None, (riser_through(p / D, phi, D, 0.1),)
    if kind == CLEAR_RISER:
        for _ in range(200):
            y = r.choice([-1, 1]) * r.uniform(1.2, 2.4)
            x = r.uniform(-0.8, 0.8)
            t = math.radians(state.twist_deg)
            p = np.array([state.dx_m + math.cos(t) * x - math.sin(t) * y,
                          state.dy_m + math.sin(t) * x + math.cos(t) * y])
            riser = riser_through(p / D, r.uniform(0, 2 * np.pi), D, 0.05)
            if _riser_clearance_px(riser, state, cam, D) > 6.0 * px:
                return None, (riser,)
        return None, ()
    raise ValueError(kind)


def _inside_outline(p: np.ndarray, outline: np.ndarray) -> bool:
    import cv2

    return cv2.pointPolygonTest(outline.astype(np.float32).reshape(-1, 1, 2), (float(p[0]), float(p[1])), False) >= 0


# ---- the take ---------------------------------------------------------------------------------
def _check_args(width, height, n_frames, fps, seed):
    for label, v, lo in (("width", width, 64), ("height", height, 48), ("n_frames", n_frames, 1)):
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < lo:
            raise InputError(f"{label} must be a whole number >= {lo}, got {v!r}", fix=f"give {label} >= {lo}")
    if isinstance(fps, bool) or not (isinstance(fps, (int, float)) and math.isfinite(fps) and fps > 0):
        raise InputError(f"fps must be a positive number, got {fps!r}", fix="give e.g. fps=30")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise InputError(f"seed must be a whole number >= 0, got {seed!r}", fix="give e.g. seed=0")


def make_payload_camera_take(out_dir, *, width: int = 600, height: int = 400, n_frames: int = 72,
                             fps: float = 30.0, seed: int = 0, glare: bool = True, occlusion: bool = True,
                             noise: bool = True) -> Path:
    """Write a synthetic upward-camera take into out_dir (absent or empty) and return the path
    of its take.toml. The same arguments give the same bytes."""
    _check_args(width, height, n_frames, fps, seed)
    out = Path(out_dir).expanduser()
    check_new_folder(out, "a synthetic take")
    write_folder(out, lambda tmp: _write_take(tmp, width=int(width), height=int(height), n_frames=int(n_frames),
                                              fps=float(fps), seed=int(seed), glare=bool(glare),
                                              occlusion=bool(occlusion), noise=bool(noise)))
    return out / TAKE_FILE


def _write_take(root: Path, *, width, height, n_frames, fps, seed, glare, occlusion, noise) -> None:
    import cv2

    from ..geometry.rig_io import save_rig

    D = TRAILING_DISTANCE_M
    cam = payload_camera(width, height, seed)
    renderer = PayloadRenderer(cam, seed, D)
    motion = Motion.from_seed(seed)
    events = plan_events(n_frames, seed, glare, occlusion)
    (root / "footage" / CAMERA_NAME).mkdir(parents=True)
    (root / "truth").mkdir()
    def frame(k: int) -> dict:
        state = motion.at(k, n_frames, fps)
        sun, risers = None, ()
        if k in events:
            sun, risers = event_scene(*events[k], k, state, cam, seed, D)
        img, info = renderer.render(state, sun, risers, _rng(seed, 7, k) if noise else None)
        if not cv2.imwrite(str(root / "footage" / CAMERA_NAME / f"frame_{k:06d}.png"), img,
                           [cv2.IMWRITE_PNG_COMPRESSION, 1]):
            raise InputError("cannot write the image", path=root / "footage", fix="check the disk space")
        return {"state": state, **info}

    # frames render in parallel; each depends only on (seed, k)
    with ThreadPoolExecutor(max_workers=min(4, os.cpu_count() or 1)) as pool:
        results = list(pool.map(frame, range(n_frames)))
    rows, event_rows = [], []
    for k, res in enumerate(results):
        state = res["state"]
        uv = cam.project(panel_centres(state, D)["canopy"][None])[0]
        rows.append([str(k), f"{k / fps:.9f}", f"{uv[0]:.6f}", f"{uv[1]:.6f}", f"{state.dx_m:.9f}",
                     f"{state.dy_m:.9f}", f"{state.twist_deg:.9f}", str(int(res["glare"])),
                     str(int(res["occluded_px"] > 0))])
        if k in events:
            event_rows.append([str(k), events[k][0], str(events[k][1]), str(res["glare_px"]),
                               f"{res['occluded_px']:.3f}"])
    with open(root / "truth" / "canopy_relative.csv", "w", newline="") as fh:
        fh.write("frame,time_s,u_px,v_px,dx_m,dy_m,twist_deg,glare,occluded\n")
        fh.writelines(",".join(r) + "\n" for r in rows)
    with open(root / "truth" / "events.csv", "w", newline="") as fh:
        fh.write("frame,event,episode,glare_px,occluded_px\n")
        fh.writelines(",".join(r) + "\n" for r in event_rows)
    save_rig(Rig([cam]), root / "calibration.toml", format="anipose")
    _write_toml(root / "truth" / "truth.toml", {
        "format": TRUTH_FORMAT,
        "kind": TRUTH_KIND,
        "generator": "chutescope.core.synth.payload_camera.make_payload_camera_take",
        "seed": seed,
        "world_frame": "the upward camera's frame (x right, y down, z up the canopy axis); metres",
        "parameters": {"width": width, "height": height, "n_frames": n_frames, "fps": fps, "seed": seed,
                       "glare": glare, "occlusion": occlusion, "noise": noise, "subsamples": SUBSAMPLES},
        "camera": {"name": CAMERA_NAME, "hfov_deg": HFOV_DEG, "fov_pinhole_deg": list(cam.fov_deg()),
                   "about": "the calibration.toml camera is the one the footage was rendered with"},
        "trailing_distance_m": D,
        "twist": "angle of the canopy body +x axis (toward the red panel) in the camera x-y plane, from camera +x "
                 "toward camera +y, degrees in (-180, 180]",
        "files": {
            "canopy_relative": {
                "path": "canopy_relative.csv",
                "columns": ["frame", "time_s", "u_px", "v_px", "dx_m", "dy_m", "twist_deg", "glare", "occluded"],
                "about": "per recorded frame: canopy centre projected through the distorted camera (u, v, OpenCV "
                         "pixels), its position in the camera's x, y (m) on the plane z = trailing_distance_m, "
                         "twist; glare = 1 where a canopy pixel was clipped by the sun's glare, occluded = 1 where "
                         "a riser was in front of a panel"},
            "events": {"path": "events.csv", "columns": ["frame", "event", "episode", "glare_px", "occluded_px"],
                       "about": f"frames with an event ({GLARE_EPISODE!r}, {FAR_SUN!r}, {OCCLUSION!r}, "
                                f"{CLEAR_RISER!r}): clipped canopy pixels and riser area over the panels (px)"},
        },
        "canopy": {"span_m": SPAN_M, "chord_m": CHORD_M, "tip_exponent": TIP_EXPONENT, "cells": N_CELLS,
                   "seam_m": SEAM_M, "panel_offset_m": PANEL_OFFSET_M, "panel_length_m": PANEL_LENGTH_M,
                   "panel_width_m": PANEL_WIDTH_M,
                   "about": "parafoil planform in the plane z = trailing_distance_m, body x along the chord (red "
                            "panel at +x, green at -x, long sides along x), body y along the span"},
        "colours": {"fabric": list(FABRIC), "seam": list(SEAM), "red": list(RED), "green": list(GREEN),
                    "riser": list(RISER), "sky_zenith": list(SKY_ZENITH), "sky_low": list(SKY_LOW),
                    "about": "linear RGB, written as 8-bit without a gamma curve"},
        "risers": {"diameter_m": RISER_DIAMETER_M, "near_end_z_m": RISER_NEAR_Z_M},
        "motion": motion.as_dict(),
        "sensor": {"bit_depth": 8, "noise_dn": list(NOISE_DN), "model": "DN = round(255 * radiance + "
                   "(a + b * 255 * radiance) * N(0, 1)), clipped to 0..255"},
    })
    _write_toml(root / TAKE_FILE, {
        "format": FORMAT,
        "take": {"name": "synthetic-payload-camera", "fps": fps, "calibration": "calibration.toml",
                 "calibration_format": "anipose", "calibration_units": "m"},
        "camera": [{"name": CAMERA_NAME, "source": f"footage/{CAMERA_NAME}"}],
        "payload_camera": {"camera": CAMERA_NAME, "trailing_distance_m": D},
        "ground_truth": {"path": "truth/truth.toml"},
    })


