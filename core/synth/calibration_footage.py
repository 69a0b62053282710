"""Synthetic calibration footage: a dot board carried through the rig's field of view (paper 001,
Sec. IV.B: "a flat target board with regularly spaced dots is carried across the overlapping
field of view ... at a variety of locations and distances, covering as much of the focal plane
of each sensor as possible").

    make_calibration_footage(out_dir, rig_true, board, *, n_placements=100, seed=0, noise=True,
                             gain=None, bit_depth=12, distances_m=None) -> dict
    calibration_board(rig) -> Board          a 10x10 dot board with donut markers sized for the rig
    distance_range(rig, board) -> (near_m, far_m)

Each placement is one instant: every camera records one image of it (cam1/000000.png,
cam2/000000.png, ... share the index), also when the board is outside a camera's view.

Placements (deterministic, from the seed; a randomly shifted Halton sequence spreads them evenly):
- distance from the rig centre log-uniform in distance_range(): far enough that the board fits
  in the image (it fills ~85 % of the image height at the near end), near enough that the dot
  pitch stays >= 7 px at the far end (the paper's 3-60 m for the 3840x2400 cameras; at 480x300
  the same board rule gives ~17-60 m);
- the board centre aimed at a point of a reference camera's sensor (cycling through the
  cameras; biased toward the edges), then shifted (and, if it cannot fit, moved farther out)
  until the whole board, white border included, lies on the sensors it is fitted to: for three
  placements in five every camera's (the overlapping field of view: triplets), for the others
  the reference camera's alone, so that boards reach into the corners, which the other cameras
  (their images rotated by 120 deg on the ring) do not share; those see it in part or not at all;
- tilt of the board normal away from the line of sight from the rig centre: 10-50 deg about an
  in-plane axis of random direction (what constrains the focal length), capped where the far
  boards would compress the dot pitch below 5 px; roll about the line of sight +-30 deg.

Rendering: rays of the TRUE cameras, exact through the distortion (the camera's own
distort_normalized inverted to 1e-13, as Camera.unproject does), intersected with the board
plane. Pixels wholly on one side of every dot and board edge take their value directly; the
pixels an edge passes through get 3x3 subsamples, each shaded with an analytic edge coverage
(signed distance to the edge, converted to pixels with the local board-to-image Jacobian).
Noise-free dot centroids agree with the projected dot centres to ~0.02 px (mean).
Black dots on a white board, donut markers (the BOARD.toml [markers]: black dots with a white
hole of half the dot radius); a white border of 0.75 pitch beyond the outer dot centres;
behind it a sky with a soft horizon and a darker ground. Sensor: the 12-bit model of the
uplook take (synth.sensor.expose: DN = exposure * gain * radiance + shot and read noise, clipped),
with the per-pixel gain pattern of each camera when one is given.

Files (world = camera 1's frame):
    cam1/000000.png ...     one image per placement per camera (16-bit PNG holding bit_depth bits)
    board.toml              the board (BOARD.toml layout of core/calibration/boards/spec.py)
    cameras_true.toml       the cameras the images were rendered with (anipose)
    board_poses.csv         placement, rx ry rz (Rodrigues), tx ty tz of board -> world
                            (X_world = R X_board + t), distance_m (board centre to rig centre),
                            tilt_deg, roll_deg, reference_camera (the sensor fitted to, or "all")
    visible.csv             placement, camera, n_points_in_view (dot centres inside the image,
                            board facing the camera)
    truth.toml              what all of this is, parameters, coverage per camera
"""
from __future__ import annotations

import math
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..calibration.boards.spec import Board, Markers
from ..geometry.camera import Camera, Rig
from ..errors import InputError
from ..geometry.rotation import rodrigues_from_rotation, rot_z, rotation_from_rodrigues
from ..runtime.staged_output import check_new_folder, write_folder
from .truth_files import write_csv, write_toml
from .sensor import CONVERSION_DN_PER_E, EXPOSURE_DN, FULL_SCALE, READ_NOISE_DN, expose, seeded_rng, write_png

TRUTH_FORMAT = "chutescope-calibration-truth/1"
SUPERSAMPLE = 3
BORDER_PITCHES = 0.75       # white border beyond the outer dot centres, in pitches
HOLE_FRACTION = 0.5         # donut marker: hole radius / dot radius
NEAR_FILL = 0.85            # the board (border included) fills this fraction of the image height at the near end
FAR_PITCH_PX = 7.0          # dot pitch at the far end
MIN_PITCH_PX = 5.0          # smallest pitch along the tilt (caps the tilt of far boards)
PAPER_NEAR_M, PAPER_FAR_M = 3.0, 60.0
TILT_DEG = (10.0, 50.0)
ROLL_DEG = 30.0
EDGE_BIAS = 0.7             # image position exponent (< 1 pushes board centres toward the edges)
COVERAGE_GRID = 4

BOARD_WHITE, BOARD_BLACK = 0.90, 0.04
SKY, SKY_GRADIENT, GROUND = 0.62, 0.12, 0.30


# ---- the board ------------------------------------------------------------------------------
def _focal(rig: Rig) -> float:
    return float(min(math.sqrt(c.fx * c.fy) for c in rig))


def calibration_board(rig: Rig, columns: int = 10, rows: int = 10) -> Board:
    """A dot board for the rig: columns x rows black dots (diameter half the pitch) with three
    donut markers (origin at grid (2, 2), x marker 5 columns along +x, y marker 4 rows along +y:
    unequal steps so the markers alone fix the board's orientation), pitch chosen so that the
    dots are FAR_PITCH_PX apart at the paper's far distance of 60 m (rounded to a millimetre)."""
    spacing = round(FAR_PITCH_PX * PAPER_FAR_M / _focal(rig), 3)
    return Board(type="dots", columns=columns, rows=rows, spacing_m=spacing, dot_diameter_m=spacing / 2,
                 markers=Markers(origin=(2, 2), x_steps=min(5, columns - 3), y_steps=min(4, rows - 3)))


def board_document(board: Board) -> dict:
    """The BOARD.toml content of a dot board."""
    doc = {"type": board.type, "columns": board.columns, "rows": board.rows, "spacing_m": board.spacing_m,
           "dot_diameter_m": _dot_diameter(board)}
    if board.markers is not None:
        doc["markers"] = {"origin": list(board.markers.origin), "x_steps": board.markers.x_steps,
                          "y_steps": board.markers.y_steps}
    return doc


def _dot_diameter(board: Board) -> float:
    return float(board.dot_diameter_m if board.dot_diameter_m is not None else board.spacing_m / 2)


def _grid_origin(board: Board) -> np.ndarray:
    return np.array(board.markers.origin if board.markers is not None else (0, 0), dtype=float)


def _outline(board: Board) -> tuple[float, float, float, float]:
    """(x0, x1, y0, y1) of the board's edge in the board frame, metres."""
    o, s, m = _grid_origin(board), board.spacing_m, BORDER_PITCHES
    return ((-o[0] - m) * s, (board.columns - 1 - o[0] + m) * s, (-o[1] - m) * s, (board.rows - 1 - o[1] + m) * s)


def _centre(board: Board) -> np.ndarray:
    x0, x1, y0, y1 = _outline(board)
    return np.array([(x0 + x1) / 2, (y0 + y1) / 2, 0.0])


def distance_range(rig: Rig, board: Board) -> tuple[float, float]:
    """(near, far) board distances in metres for the rig: near where the board (border included)
    fills NEAR_FILL of the image height, but not nearer than the paper's 3 m; far where the dot
    pitch is FAR_PITCH_PX, at most the paper's 60 m. A board too large for the far end or too
    small for the near end gets a range of at least a factor 2 (some boards then overflow the
    view or have smaller dots)."""
    f = _focal(rig)
    x0, x1, y0, y1 = _outline(board)
    extent = max(x1 - x0, y1 - y0)
    near = max(PAPER_NEAR_M, f * extent / (NEAR_FILL * min(min(c.width, c.height) for c in rig)))
    far = min(PAPER_FAR_M, f * board.spacing_m / FAR_PITCH_PX)
    if far < 2 * near:
        mid = math.sqrt(near * far)
        near, far = mid / math.sqrt(2), mid * math.sqrt(2)
    return float(near), float(far)


# ---- placements -----------------------------------------------------------------------------
@dataclass
class Placement:
    index: int
    reference: str          # the camera whose sensor the board was fitted into, or "all" (the overlap)
    R: np.ndarray           # board -> rig world rotation
    t: np.ndarray           # board origin in the rig world
    distance_m: float       # board centre to rig centre
    tilt_deg: float         # board normal to the line of sight from the rig centre
    roll_deg: float


def _axis_angle(axis: np.ndarray, angle: float) -> np.ndarray:
    return rotation_from_rodrigues(axis / np.linalg.norm(axis) * angle)


def halton(n: int, dims: int, rng: np.random.Generator) -> np.ndarray:
    """(n, dims) points of the Halton sequence (bases 2, 3, 5, ...), randomly shifted modulo 1
    (Cranley-Patterson rotation): evenly spread for any n, deterministic in the generator."""
    primes = [2, 3, 5, 7, 11, 13, 17, 19, 23, 29][:dims]
    out = np.zeros((n, dims))
    for k, b in enumerate(primes):
        i = np.arange(1, n + 1)
        f, x = 1.0, np.zeros(n)
        while np.any(i > 0):
            f /= b
            x += f * (i % b)
            i //= b
        out[:, k] = x
    return (out + rng.random(dims)) % 1.0


def _fit_shift(cam: Camera, uv: np.ndarray) -> tuple[np.ndarray, bool]:
    """Pixel shift that brings the projected outline uv inside cam's sensor, and whether it
    fits at all (when it does not, the shift centres it)."""
    shift, fits = np.zeros(2), True
    for k, size in ((0, cam.width), (1, cam.height)):
        a, b = uv[:, k].min(), uv[:, k].max()
        if b - a > size - 1:
            shift[k], fits = (size - 1) / 2 - (a + b) / 2, False
        elif a < 0:
            shift[k] = -a
        elif b > size - 1:
            shift[k] = size - 1 - b
    return shift, fits


def plan_placements(rig: Rig, board: Board, n: int, seed: int = 0,
                    distances_m: tuple[float, float] | None = None) -> list[Placement]:
    """The board poses (see the module doc), deterministic in the seed.

    Three placements in five are fitted into the overlap of all cameras (the board whole in
    every view: triplets for the extrinsics), moved farther out where the board is too large
    for the overlap; the others are fitted into their reference camera's sensor alone, which
    brings dots into the corners that the other (rotated) cameras do not share."""
    near, far = distances_m or distance_range(rig, board)
    f = _focal(rig)
    origin = np.mean([c.center for c in rig], axis=0)
    x_hint = rig.cameras[0].R[0]
    centre_b = _centre(board)
    x0, x1, y0, y1 = _outline(board)
    edge = np.linspace(0, 1, 9)[:-1]
    outline_b = np.concatenate([
        np.stack([x0 + (x1 - x0) * edge, np.full_like(edge, y0)], 1),
        np.stack([np.full_like(edge, x1), y0 + (y1 - y0) * edge], 1),
        np.stack([x1 - (x1 - x0) * edge, np.full_like(edge, y1)], 1),
        np.stack([np.full_like(edge, x0), y1 - (y1 - y0) * edge], 1)])
    outline_b = np.concatenate([outline_b, np.zeros((len(outline_b), 1))], 1)
    q = halton(n, 6, seeded_rng(seed, 20))
    out = []
    for p in range(n):
        ref = rig.cameras[p % len(rig)]
        overlap = len(rig) > 1 and p % 5 < 3
        fit_cams = list(rig) if overlap else [ref]
        d = math.exp(math.log(near) + q[p, 2] * (math.log(far) - math.log(near)))
        azimuth = 2 * math.pi * q[p, 4]
        roll = math.radians(ROLL_DEG * (2 * q[p, 5] - 1))
        frac = 0.5 + 0.5 * np.sign(2 * q[p, :2] - 1) * np.abs(2 * q[p, :2] - 1) ** EDGE_BIAS
        direction = pixel_ray(ref, frac * [ref.width - 1, ref.height - 1])
        for _attempt in range(40):
            pitch = f * board.spacing_m / d
            cap = math.degrees(math.acos(min(1.0, MIN_PITCH_PX / pitch))) if pitch > MIN_PITCH_PX else 0.0
            hi = min(TILT_DEG[1], cap)
            lo = min(TILT_DEG[0], hi)
            tilt = math.radians(lo + q[p, 3] * (hi - lo))
            fits = True
            for _ in range(40):
                C = ref.center + d * direction
                z0 = (C - origin) / np.linalg.norm(C - origin)
                xa = x_hint - z0 * (x_hint @ z0)
                xa /= np.linalg.norm(xa)
                ya = np.cross(z0, xa)
                A = np.stack([xa, ya, z0], axis=1)
                R = _axis_angle(math.cos(azimuth) * xa + math.sin(azimuth) * ya, tilt) @ A @ rot_z(roll)
                t = C - R @ centre_b
                move, worst, fits = np.zeros(3), 0.0, True
                for cam in fit_cams:
                    o_uv = cam.project(outline_b @ R.T + t)
                    if not np.all(np.isfinite(o_uv)):
                        fits = False
                        break
                    shift, ok = _fit_shift(cam, o_uv)
                    fits &= ok
                    worst = max(worst, float(np.abs(shift).max()))
                    depth = float(cam.world_to_camera(C)[2])
                    move += (shift[0] / cam.fx * cam.R[0] + shift[1] / cam.fy * cam.R[1]) * depth
                if worst < 0.05 or not fits:
                    break
                new = C + (1.02 if len(fit_cams) == 1 else 0.8) * move
                direction = (new - ref.center) / np.linalg.norm(new - ref.center)
            if (fits and worst < 0.5) or d >= far:
                break
            d = min(far, d * 1.08)                  # too large for the sensor or the overlap: farther out
        Cw = R @ centre_b + t
        out.append(Placement(index=p, reference=ref.name if not overlap else "all", R=R, t=t,
                             distance_m=float(np.linalg.norm(Cw - origin)), tilt_deg=math.degrees(tilt),
                             roll_deg=math.degrees(roll)))
    return out


# ---- rendering ------------------------------------------------------------------------------
def pixel_ray(cam: Camera, uv: np.ndarray) -> np.ndarray:
    """Unit ray (world) through the distorted pixel uv (2,), as Camera.unproject."""
    return cam.unproject(np.asarray(uv, dtype=float)[None])[0]


class _View:
    """Per-camera precomputation: the exact normalized coordinates of the pixel centres
    (through the distortion), the local inverse Jacobian of the distortion there (to start
    the subsamples' inversion from) and the supersampled background per pixel. Subsample rays
    are made only for the pixels an edge passes through (memory stays ~ that of a few frames
    at any resolution)."""

    def __init__(self, cam: Camera, up: np.ndarray, sky_dir: np.ndarray, s: int = SUPERSAMPLE):
        if s % 2 != 1:
            raise ValueError("the supersampling factor must be odd (its centre subsample is the pixel centre)")
        self.cam, self.s = cam, s
        self.up, self.sky_dir = up, sky_dir
        W, H = cam.width, cam.height
        uu, vv = np.meshgrid(np.arange(W, dtype=float), np.arange(H, dtype=float))
        self.xyd_px = cam.pixels_to_normalized(np.stack([uu, vv], -1))
        xy = cam.undistort_normalized(self.xyd_px)
        if not np.all(np.isfinite(xy)):
            raise InputError("the lens distortion does not invert over the whole image", camera=cam.name,
                             fix="render through a camera whose distortion model is invertible on its sensor")
        self.xy_px = xy                                 # (H, W, 2)
        h = 1e-7
        fx_ = (cam.distort_normalized(xy + [h, 0]) - cam.distort_normalized(xy - [h, 0])) / (2 * h)
        fy_ = (cam.distort_normalized(xy + [0, h]) - cam.distort_normalized(xy - [0, h])) / (2 * h)
        a, c, b, d = fx_[..., 0], fx_[..., 1], fy_[..., 0], fy_[..., 1]
        det = a * d - b * c
        self.jinv = (d / det, -b / det, -c / det, a / det)             # rows of the 2x2 inverse, each (H, W)
        a = (np.arange(s) + 0.5) / s - 0.5
        du, dv = np.meshgrid(a, a)
        self.offsets = np.stack([du.ravel(), dv.ravel()], -1)          # (s*s, 2) pixels
        bg = np.zeros((H, W))
        for r0 in range(0, H, 64):                                      # in bands of rows
            rows = np.arange(r0, min(r0 + 64, H))
            rr, cc = np.meshgrid(rows, np.arange(W), indexing="ij")
            bg[rows] = self.background(self.subsample_xy(rr.ravel(), cc.ravel(), exact=False)).mean(1).reshape(
                len(rows), W)
        self.bg = bg

    def subsample_xy(self, rr: np.ndarray, cc: np.ndarray, exact: bool = True) -> np.ndarray:
        """(m, s*s, 2) normalized coordinates of the subsamples of pixels (rr, cc): linearized
        from the pixel centre, then (exact=True) Newton-refined with the centre's Jacobian to
        1e-13 (Camera.undistort_normalized for any that do not converge)."""
        cam = self.cam
        dy = self.offsets[:, 1] / cam.fy
        step = np.stack([(self.offsets[:, 0] - cam.skew * dy) / cam.fx, dy], -1)      # pixel offset -> normalized
        target = self.xyd_px[rr, cc][:, None, :] + step[None]
        j00, j01, j10, j11 = (j[rr, cc][:, None] for j in self.jinv)

        def solve(r):
            return np.stack([j00 * r[..., 0] + j01 * r[..., 1], j10 * r[..., 0] + j11 * r[..., 1]], -1)

        xy = self.xy_px[rr, cc][:, None, :] + solve(target - self.xyd_px[rr, cc][:, None, :])
        if not exact or not np.any(cam.dist8):
            return xy
        for _ in range(8):
            f = cam.distort_normalized(xy) - target
            if np.abs(f).max(initial=0.0) < 1e-13:
                return xy
            xy = xy - solve(f)
        bad = ~(np.abs(cam.distort_normalized(xy) - target).max(axis=-1) < 1e-12)
        if np.any(bad):
            xy[bad] = cam.undistort_normalized(target[bad])
        return xy

    def background(self, xy: np.ndarray) -> np.ndarray:
        """Radiance of the scene behind the board along the rays of normalized coordinates xy:
        a sky with a gradient over a soft horizon and a darker, gently textured ground."""
        d = np.concatenate([xy, np.ones(xy.shape[:-1] + (1,))], -1) @ self.cam.R
        d /= np.linalg.norm(d, axis=-1, keepdims=True)
        elev = d @ self.up
        sky = SKY + SKY_GRADIENT * (d @ self.sky_dir)
        x_w = np.cross(self.up, self.sky_dir)
        ground = GROUND * (1 + 0.08 * np.sin(37.0 * (d @ x_w)) * np.cos(23.0 * elev))
        w = np.clip(0.5 + elev / 0.004, 0.0, 1.0)       # the horizon, softened over ~0.2 deg
        return w * sky + (1 - w) * ground


def _board_coords(xy: np.ndarray, R: np.ndarray, t: np.ndarray):
    """Board-frame (x, y) where the rays of normalized coordinates xy meet the board plane
    (board -> camera pose R, t), and whether they meet it in front of the camera."""
    n = R[:, 2]
    x, y = xy[..., 0], xy[..., 1]
    with np.errstate(divide="ignore", invalid="ignore"):
        depth = (n @ t) / (n[0] * x + n[1] * y + n[2])
    hit = np.isfinite(depth) & (depth > 0)
    depth = np.where(hit, depth, 0.0)
    r0, r1 = R[:, 0], R[:, 1]
    bx = depth * (r0[0] * x + r0[1] * y + r0[2]) - r0 @ t
    by = depth * (r1[0] * x + r1[1] * y + r1[2]) - r1 @ t
    return bx, by, hit


def _dots_sd(board: Board, bx: np.ndarray, by: np.ndarray, marker: np.ndarray | None):
    """Signed distance (board metres, < 0 on black) to the nearest dot's edge and its unit
    gradient; marker dots are donuts (a white hole of HOLE_FRACTION of the radius)."""
    o, sp = _grid_origin(board), board.spacing_m
    gx, gy = bx / sp + o[0], by / sp + o[1]
    i = np.clip(np.rint(gx), 0, board.columns - 1)
    j = np.clip(np.rint(gy), 0, board.rows - 1)
    dx, dy = (gx - i) * sp, (gy - j) * sp
    dist = np.hypot(dx, dy)
    ux, uy = dx / np.maximum(dist, 1e-12), dy / np.maximum(dist, 1e-12)
    r = _dot_diameter(board) / 2
    sd = dist - r
    if marker is not None:
        inner = marker[j.astype(int), i.astype(int)] & (HOLE_FRACTION * r - dist > sd)
        sd = np.where(inner, HOLE_FRACTION * r - dist, sd)
        ux, uy = np.where(inner, -ux, ux), np.where(inner, -uy, uy)
    return sd, ux, uy


def _to_px(sd, gx, gy, J):
    """A board-metre signed distance with board gradient (gx, gy) in pixels, through
    J = (dbx/du, dbx/dv, dby/du, dby/dv)."""
    Jxu, Jxv, Jyu, Jyv = J
    return sd / np.maximum(np.hypot(gx * Jxu + gy * Jyu, gx * Jxv + gy * Jyv), 1e-15)


def render_view(view: _View, board: Board, R_bw: np.ndarray, t_bw: np.ndarray, shade: float) -> np.ndarray:
    """Radiance image (H, W) of the board at pose (R_bw, t_bw) (board -> world) seen by view.cam.

    Two passes: at the pixel centres, the signed distances (in pixels, through the local
    Jacobian) to the nearest dot edge and to the board edge tell the pixels that lie wholly on
    one side of every edge (their value is exact as it is); the others are supersampled s x s,
    each subsample with the linear edge coverage of its 1/s px footprint."""
    cam, s = view.cam, view.s
    W, H = cam.width, cam.height
    img = view.bg.copy()
    R = cam.R @ R_bw                         # board -> camera
    t = cam.R @ t_bw + cam.t
    front = float(R[:, 2] @ t) > 0           # the board's +z points away from the camera
    x0, x1, y0, y1 = _outline(board)
    g = np.linspace(0, 1, 33)
    ob = np.concatenate([np.stack([x0 + (x1 - x0) * g, np.full_like(g, y0)], 1),
                         np.stack([x0 + (x1 - x0) * g, np.full_like(g, y1)], 1),
                         np.stack([np.full_like(g, x0), y0 + (y1 - y0) * g], 1),
                         np.stack([np.full_like(g, x1), y0 + (y1 - y0) * g], 1)])
    Xc = np.concatenate([ob, np.zeros((len(ob), 1))], 1) @ R.T + t
    if np.any(Xc[:, 2] <= 1e-3):             # part of the board beside or behind the camera: every pixel
        bx0, by0, bx1, by1 = 0, 0, W - 1, H - 1
    else:
        uv = cam.normalized_to_pixels(cam.distort_normalized(Xc[:, :2] / Xc[:, 2:3]))
        bx0, by0 = np.floor(uv.min(0) - 2).astype(int)
        bx1, by1 = np.ceil(uv.max(0) + 2).astype(int)
        bx0, by0, bx1, by1 = max(bx0, 0), max(by0, 0), min(bx1, W - 1), min(by1, H - 1)
        if bx1 < bx0 or by1 < by0:
            return img
    marker = None
    if board.markers is not None:
        marker = np.zeros((board.rows, board.columns), bool)
        for (mi, mj) in board.markers.grid_positions().values():
            marker[mj, mi] = True

    # pass 1: pixel centres
    bx, by, hit = _board_coords(view.xy_px[by0:by1 + 1, bx0:bx1 + 1], R, t)
    if bx.shape[0] < 2 or bx.shape[1] < 2:
        return img
    Jxv, Jxu = np.gradient(bx)
    Jyv, Jyu = np.gradient(by)
    J = (Jxu, Jxv, Jyu, Jyv)
    ex_px = np.minimum(bx - x0, x1 - bx) / np.maximum(np.hypot(Jxu, Jxv), 1e-15)
    ey_px = np.minimum(by - y0, y1 - by) / np.maximum(np.hypot(Jyu, Jyv), 1e-15)
    if front:
        sd, ux, uy = _dots_sd(board, bx, by, marker)
        sd_px = _to_px(sd, ux, uy, J)
    else:
        sd_px = np.full_like(bx, np.inf)
    off = ~hit | (ex_px <= -1) | (ey_px <= -1)
    on = hit & (ex_px >= 1) & (ey_px >= 1) & (np.abs(sd_px) >= 1)
    white = shade * (BOARD_WHITE if front else 0.5 * BOARD_WHITE)
    crop = img[by0:by1 + 1, bx0:bx1 + 1]
    crop[on] = np.where(sd_px[on] > 0, white, shade * BOARD_BLACK)

    # pass 2: the pixels an edge passes through, supersampled
    rr, cc = np.nonzero(~on & ~off)
    if len(rr):
        sxy = view.subsample_xy(by0 + rr, bx0 + cc)
        sbx, sby, shit = _board_coords(sxy, R, t)
        Jp = tuple(j[rr, cc][:, None] for j in J)
        cov = (np.clip(0.5 + s * np.minimum(sbx - x0, x1 - sbx) / np.maximum(np.hypot(Jp[0], Jp[1]), 1e-15), 0, 1)
               * np.clip(0.5 + s * np.minimum(sby - y0, y1 - sby) / np.maximum(np.hypot(Jp[2], Jp[3]), 1e-15), 0, 1)
               * shit)
        if front:
            ssd, sux, suy = _dots_sd(board, sbx, sby, marker)
            dark = np.clip(0.5 - s * _to_px(ssd, sux, suy, Jp), 0.0, 1.0)
            albedo = shade * (BOARD_WHITE - (BOARD_WHITE - BOARD_BLACK) * dark)
        else:
            albedo = white
        rad = cov * albedo
        part = np.flatnonzero((cov < 1).any(axis=1))                 # pixels on the board's edge
        if len(part):
            rad[part] += (1 - cov[part]) * view.background(sxy[part])
        crop[rr, cc] = rad.mean(axis=1, dtype=np.float64)
    return img


def _expose(radiance: np.ndarray, gain: np.ndarray, rng, bit_depth: int) -> np.ndarray:
    """The uplook take's sensor at 12 bits; other depths scale exposure, noise and full scale."""
    if bit_depth == 12:
        return expose(radiance, gain, rng)
    scale = (2 ** bit_depth - 1) / FULL_SCALE
    mean = EXPOSURE_DN * scale * gain.astype(np.float64) * radiance
    if rng is not None:
        sigma = np.sqrt(np.maximum(mean, 0) * CONVERSION_DN_PER_E * scale + (READ_NOISE_DN * scale) ** 2)
        mean = mean + sigma * rng.standard_normal(mean.shape)
    dtype = np.uint8 if bit_depth <= 8 else np.uint16
    return np.clip(np.rint(mean), 0, 2 ** bit_depth - 1).astype(dtype)


# ---- truth ----------------------------------------------------------------------------------
def in_view(cam: Camera, board: Board, R_bw: np.ndarray, t_bw: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(uv (n, 2), mask (n,)) of the dot centres through cam: inside the image (pixel centres
    0..W-1, 0..H-1), in front of the camera, the board facing it."""
    X = board.object_points() @ R_bw.T + t_bw
    uv = cam.project(X)
    n = R_bw[:, 2]
    facing = float(n @ (R_bw @ _centre(board) + t_bw - cam.center)) > 0
    ok = np.all(np.isfinite(uv), axis=1) & (uv[:, 0] >= 0) & (uv[:, 0] <= cam.width - 1) \
        & (uv[:, 1] >= 0) & (uv[:, 1] <= cam.height - 1) & facing
    return uv, ok


def sensor_coverage(cam: Camera, uv_list: list[np.ndarray], grid: int = COVERAGE_GRID) -> float:
    """Fraction of the grid x grid cells of the sensor that hold at least one dot centre."""
    cells = np.zeros((grid, grid), bool)
    for uv in uv_list:
        if len(uv):
            ci = np.clip((uv[:, 0] + 0.5) * grid / cam.width, 0, grid - 1).astype(int)
            cj = np.clip((uv[:, 1] + 0.5) * grid / cam.height, 0, grid - 1).astype(int)
            cells[cj, ci] = True
    return float(cells.mean())


def _to_first(rig: Rig) -> tuple[Rig, np.ndarray, np.ndarray]:
    """The rig re-expressed in camera 1's frame, and (R1, t1) of world -> camera 1."""
    R1, t1 = rig.cameras[0].R, rig.cameras[0].t
    if np.array_equal(R1, np.eye(3)) and not np.any(t1):
        return rig, R1, t1
    cams = [c.copy(R=c.R @ R1.T, t=c.t - c.R @ R1.T @ t1) for c in rig]
    cams[0] = cams[0].copy(R=np.eye(3), t=np.zeros(3))
    return Rig(cams, source=rig.source), R1, t1


# ---- the job --------------------------------------------------------------------------------
def _gains(rig: Rig, gain) -> list[np.ndarray]:
    if gain is None:
        return [np.ones((c.height, c.width), np.float32) for c in rig]
    if isinstance(gain, dict):
        missing = [c.name for c in rig if c.name not in gain]
        if missing:
            raise InputError(f"no gain pattern for camera(s) {', '.join(missing)}",
                             fix="give one gain array per camera (or none)")
        gain = [gain[c.name] for c in rig]
    gain = [np.asarray(g, dtype=np.float32) for g in gain]
    if len(gain) != len(rig):
        raise InputError(f"{len(gain)} gain patterns for {len(rig)} cameras", fix="give one gain array per camera")
    for c, g in zip(rig, gain):
        if g.shape != (c.height, c.width) or not np.all(np.isfinite(g)) or g.min() <= 0:
            raise InputError(f"the gain pattern is {g.shape[::-1]} with min {g.min() if g.size else 'n/a'}; it must "
                             f"be {c.width}x{c.height}, finite and positive", camera=c.name,
                             fix="give an H x W array of positive gains")
    return gain


def _check(rig: Rig, board: Board, n_placements, seed, bit_depth) -> None:
    if not isinstance(rig, Rig) or len(rig) == 0:
        raise InputError("rig_true must be a Rig with at least one camera", fix="pass e.g. uplook.aspire_rig()")
    rig.validate()
    if not isinstance(board, Board) or board.type != "dots":
        raise InputError(f"only dot boards are rendered, got {getattr(board, 'type', board)!r}",
                         fix="give a Board of type \"dots\" (e.g. calibration_board(rig))")
    for label, v, lo in (("n_placements", n_placements, 1), ("seed", seed, 0), ("bit_depth", bit_depth, 8)):
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < lo:
            raise InputError(f"{label} must be a whole number >= {lo}, got {v!r}", fix=f"give {label} >= {lo}")
    if bit_depth > 16:
        raise InputError(f"bit_depth must be 8..16, got {bit_depth}", fix="give e.g. bit_depth=12")
    if _dot_diameter(board) >= board.spacing_m:
        raise InputError("the dots overlap (dot_diameter_m >= spacing_m)", path=board.source,
                         fix="give dot_diameter_m < spacing_m")


def make_calibration_footage(out_dir, rig_true: Rig, board: Board, *, n_placements: int = 100, seed: int = 0,
                             noise: bool = True, gain=None, bit_depth: int = 12,
                             distances_m: tuple[float, float] | None = None) -> dict:
    """Render the calibration footage into out_dir (which must not exist or be empty; written
    into a temporary sibling and renamed, so it appears whole or not at all) and return a
    summary: path, cameras, board, placements (list of Placement, in the rig's world),
    visible {(placement, camera): n}, coverage {camera: fraction of 4x4 cells},
    views_per_placement (how many cameras see >= 1 dot), distance_range_m, render_s.
    gain: None (unity), or one H x W gain per camera (list in rig order or dict by name).
    The same arguments give the same bytes."""
    _check(rig_true, board, n_placements, seed, bit_depth)
    n_placements, seed, bit_depth = int(n_placements), int(seed), int(bit_depth)
    gains = _gains(rig_true, gain)
    near, far = distances_m or distance_range(rig_true, board)
    if not (0 < near < far):
        raise InputError(f"distances_m {distances_m!r} must be (near, far) with 0 < near < far",
                         fix="give e.g. distances_m=(3.0, 60.0)")
    out = Path(out_dir).expanduser()
    check_new_folder(out, "synthetic footage")
    start = time.perf_counter()
    summary = write_folder(out, lambda tmp: _write(tmp, rig_true, board, gains, n_placements=n_placements, seed=seed,
                                                   noise=bool(noise), bit_depth=bit_depth, distances=(near, far)))
    summary["path"] = out
    summary["render_s"] = time.perf_counter() - start
    return summary


def _write(root: Path, rig: Rig, board: Board, gains, *, n_placements, seed, noise, bit_depth, distances) -> dict:
    from ..geometry.rig_io import save_rig

    names = rig.names
    for n in names:
        (root / n).mkdir()
    lrng = seeded_rng(seed, 22)
    up = -rig.cameras[0].R[1]                       # the ring points at the horizon: camera 1's -y is up
    up = _axis_angle(rig.cameras[0].R[2], math.radians(lrng.uniform(-3, 3))) @ up
    az = lrng.uniform(0, 2 * math.pi)
    sky_dir = up * 0.8 + 0.6 * (math.cos(az) * rig.cameras[0].R[0] + math.sin(az) * rig.cameras[0].R[2])
    sky_dir /= np.linalg.norm(sky_dir)
    sun = up * 0.7 + 0.714 * (math.cos(az + 2.0) * rig.cameras[0].R[0] - math.sin(az + 2.0) * rig.cameras[0].R[2])
    sun /= np.linalg.norm(sun)
    with ThreadPoolExecutor(max_workers=len(names)) as pool:
        views = list(pool.map(lambda c: _View(c, up, sky_dir), rig))
        placements = plan_placements(rig, board, n_placements, seed, distances)
        visible, uv_in = {}, {n: [] for n in names}
        for pl in placements:
            shade = 0.80 + 0.15 * abs(float(pl.R[:, 2] @ sun))

            def shoot(i, pl=pl, shade=shade):
                rad = render_view(views[i], board, pl.R, pl.t, shade)
                img = _expose(rad, gains[i], seeded_rng(seed, 21, pl.index, i) if noise else None, bit_depth)
                write_png(root / names[i] / f"{pl.index:06d}.png", img)

            jobs = [pool.submit(shoot, i) for i in range(len(names))]
            for cam in rig:
                uv, ok = in_view(cam, board, pl.R, pl.t)
                visible[(pl.index, cam.name)] = int(ok.sum())
                uv_in[cam.name].append(uv[ok])
            for job in jobs:
                job.result()
    coverage = {c.name: sensor_coverage(c, uv_in[c.name]) for c in rig}
    views_per = [sum(visible[(pl.index, n)] > 0 for n in names) for pl in placements]
    full_views = [sum(visible[(pl.index, n)] == board.n_points for n in names) for pl in placements]

    # truth, in camera 1's frame
    rig1, R1, t1 = _to_first(rig)
    save_rig(rig1, root / "cameras_true.toml", format="anipose")
    write_toml(root / "board.toml", board_document(board))
    pose_rows = []
    for pl in placements:
        R = R1 @ pl.R
        t = R1 @ pl.t + t1
        rv = rodrigues_from_rotation(R)
        pose_rows.append([str(pl.index), *(f"{v:.12f}" for v in rv), *(f"{v:.9f}" for v in t),
                          f"{pl.distance_m:.6f}", f"{pl.tilt_deg:.6f}", f"{pl.roll_deg:.6f}", pl.reference])
    write_csv(root / "board_poses.csv",
                      "placement,rx,ry,rz,tx,ty,tz,distance_m,tilt_deg,roll_deg,reference_camera", pose_rows)
    write_csv(root / "visible.csv", "placement,camera,n_points_in_view",
                      ([str(pl.index), n, str(visible[(pl.index, n)])] for pl in placements for n in names))
    tilts = np.array([pl.tilt_deg for pl in placements])
    dists = np.array([pl.distance_m for pl in placements])
    hist = {str(k): int(sum(v == k for v in views_per)) for k in range(len(names) + 1)}
    full_hist = {str(k): int(sum(v == k for v in full_views)) for k in range(len(names) + 1)}
    write_toml(root / "truth.toml", {
        "format": TRUTH_FORMAT,
        "generator": "chutescope.core.synth.calibration_footage.make_calibration_footage",
        "seed": seed,
        "world_frame": "camera 1 (the first camera of cameras_true.toml): x right, y down, z forward; metres",
        "parameters": {"n_placements": n_placements, "noise": noise, "bit_depth": bit_depth,
                       "gain_pattern": not all(np.all(g == 1) for g in gains), "supersample": SUPERSAMPLE,
                       "distance_range_m": [float(distances[0]), float(distances[1])],
                       "tilt_range_deg": list(TILT_DEG), "roll_range_deg": [-ROLL_DEG, ROLL_DEG],
                       "far_pitch_px": FAR_PITCH_PX, "min_pitch_px": MIN_PITCH_PX},
        "files": {
            "images": {"path": "{camera}/{placement:06d}.png",
                       "about": "one image per placement per camera, same index = same instant; written also "
                                "when the board is outside the camera's view"},
            "board": {"path": "board.toml", "about": "the board (BOARD.toml layout)"},
            "cameras_true": {"path": "cameras_true.toml", "format": "anipose",
                             "about": "the cameras the images were rendered with, camera 1 frame"},
            "board_poses": {"path": "board_poses.csv",
                            "columns": ["placement", "rx", "ry", "rz", "tx", "ty", "tz", "distance_m", "tilt_deg",
                                        "roll_deg", "reference_camera"],
                            "about": "board -> world: X_world = R(rx, ry, rz) X_board + (tx, ty, tz), Rodrigues "
                                     "vector; X_board of point id = Board.object_points()[id]; distance_m = board "
                                     "centre to rig centre; tilt_deg = board normal to the line of sight from the "
                                     "rig centre; reference_camera = the sensor the board was fitted into"},
            "visible": {"path": "visible.csv", "columns": ["placement", "camera", "n_points_in_view"],
                        "about": "dot centres projecting inside the image (0..W-1, 0..H-1) with the board facing "
                                 "the camera"},
        },
        "board": {**board_document(board), "border_pitches": BORDER_PITCHES, "marker_hole_fraction": HOLE_FRACTION,
                  "white": BOARD_WHITE, "black": BOARD_BLACK,
                  "about": "black dots on a white board; markers are dots with a white hole (radius "
                           "marker_hole_fraction x dot radius); the white border reaches border_pitches beyond "
                           "the outer dot centres"},
        "statistics": {"coverage_4x4": coverage,
                       "cameras_seeing_placement": hist, "cameras_seeing_whole_board": full_hist,
                       "tilt_deg_min_max": [float(tilts.min()), float(tilts.max())],
                       "distance_m_min_max": [float(dists.min()), float(dists.max())]},
        "sensor": {"bit_depth": bit_depth, "full_scale_dn": 2 ** bit_depth - 1,
                   "model": "as the uplook take (synth.sensor.expose), scaled to bit_depth; gain pattern per camera "
                            "when given"},
    })
    return {"cameras": names, "board": board, "placements": placements, "visible": visible, "coverage": coverage,
            "views_per_placement": views_per, "full_views_per_placement": full_views,
            "distance_range_m": (float(distances[0]), float(distances[1]))}
