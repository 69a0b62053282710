"""OpenCV camera -> Blender camera and movie-clip tracking camera, as plain numbers (no bpy).

Blender's camera looks down its -z axis with y up; OpenCV's down +z with y down, so
matrix_world = [Rᵀ·diag(1,−1,−1) | −Rᵀt]. With a horizontal sensor fit Blender maps the
sensor width onto the W pixels, so lens = fx·sensor_width/W; the pixel aspect makes
fy = fx·aspect_x/aspect_y; shifts are in units of the frame width. OpenCV's pixel centres sit
at integers, Blender's frame spans [0, W] × [0, H] from the bottom-left corner, hence the
half pixel and the flipped y.

The tracking camera's Brown model (libmv) is OpenCV's radial–tangential model with p1 and p2
exchanged and measured in Blender's y-up image frame: brown_p1 = p2, brown_p2 = −p1;
k1 k2 k3 carry over and brown_k4 = 0. OpenCV's rational terms k4..k6 have no Brown
counterpart; they are approximated by a least-squares fit and the worst error is reported.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .camera import Camera

SENSOR_WIDTH_MM = 36.0
FLIP_YZ = np.diag([1.0, -1.0, -1.0])


@dataclass
class BlenderCameraParams:
    matrix_world: np.ndarray      # 4x4
    lens_mm: float
    sensor_width_mm: float
    shift_x: float
    shift_y: float
    resolution: tuple[int, int]
    pixel_aspect: tuple[float, float]
    # Movie-clip tracking camera (Brown model, Blender's image frame)
    focal_px: float
    principal_point_px: tuple[float, float]
    brown_k: tuple[float, float, float, float]
    brown_p: tuple[float, float]
    distortion_fit_max_px: float  # worst error of the Brown mirror over the image (0 if exact)


def pixel_aspect(cam: Camera) -> tuple[float, float]:
    """Blender's (pixel_aspect_x, pixel_aspect_y), both >= 1, with ratio fy/fx."""
    ratio = cam.fy / cam.fx
    return (ratio, 1.0) if ratio >= 1.0 else (1.0, 1.0 / ratio)


def matrix_world(cam: Camera) -> np.ndarray:
    M = np.eye(4)
    M[:3, :3] = cam.R.T @ FLIP_YZ
    M[:3, 3] = cam.center
    return M


def camera_from_matrix_world(M: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Inverse of matrix_world: OpenCV (R, t) of a Blender camera's world matrix (scale-free)."""
    M = np.asarray(M, dtype=float)
    rot = M[:3, :3] / np.linalg.norm(M[:3, :3], axis=0)
    R = (rot @ FLIP_YZ).T
    return R, -R @ M[:3, 3]


def brown_from_opencv(cam: Camera) -> tuple[tuple, tuple, float]:
    """Brown (k1..k4, p1 p2) for Blender's tracking camera, and its worst error in pixels."""
    k1, k2, p1, p2, k3, k4, k5, k6 = cam.dist8
    brown_k = [k1, k2, k3, 0.0]
    brown_p = (p2, -p1)
    if not cam.is_rational:
        return tuple(float(v) for v in brown_k), tuple(float(v) for v in brown_p), 0.0
    # Fit k1..k4 (radial polynomial) to the rational radial factor over the image's radii.
    u, v = np.meshgrid(np.linspace(-0.5, cam.width - 0.5, 41), np.linspace(-0.5, cam.height - 0.5, 27))
    xy = cam.pixels_to_normalized(np.stack([u.ravel(), v.ravel()], -1))
    r2 = (xy ** 2).sum(-1)
    rational = (1 + r2 * (k1 + r2 * (k2 + r2 * k3))) / (1 + r2 * (k4 + r2 * (k5 + r2 * k6)))
    A = np.stack([r2, r2 ** 2, r2 ** 3, r2 ** 4], -1)
    coeffs = np.linalg.lstsq(A, rational - 1, rcond=None)[0]
    approx = cam.copy(dist=[coeffs[0], coeffs[1], p1, p2, coeffs[2]])
    x, y = xy[:, 0], xy[:, 1]
    radial4 = 1 + A @ coeffs
    tx = 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
    ty = p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
    approx_px = approx.normalized_to_pixels(np.stack([x * radial4 + tx, y * radial4 + ty], -1))
    exact_px = cam.normalized_to_pixels(cam.distort_normalized(xy))
    err = float(np.linalg.norm(approx_px - exact_px, axis=-1).max())
    return tuple(float(c) for c in coeffs), tuple(float(v) for v in brown_p), err


def blender_camera_params(cam: Camera, sensor_width_mm: float = SENSOR_WIDTH_MM) -> BlenderCameraParams:
    W, H = cam.width, cam.height
    if abs(cam.skew) > 1e-9 * cam.fx:
        raise ValueError(f"camera {cam.name}: Blender cameras cannot represent skew ({cam.skew})")
    brown_k, brown_p, fit_err = brown_from_opencv(cam)
    return BlenderCameraParams(
        matrix_world=matrix_world(cam),
        lens_mm=cam.fx * sensor_width_mm / W,
        sensor_width_mm=sensor_width_mm,
        shift_x=-(cam.cx + 0.5 - W / 2) / W,
        shift_y=(cam.cy + 0.5 - H / 2) / (W * cam.fy / cam.fx),
        resolution=(W, H),
        pixel_aspect=pixel_aspect(cam),
        focal_px=cam.fx,
        principal_point_px=(cam.cx + 0.5, H - (cam.cy + 0.5)),
        brown_k=brown_k,
        brown_p=brown_p,
        distortion_fit_max_px=fit_err,
    )


def camera_view_to_pixels(xy_ndc: np.ndarray, width: int, height: int) -> np.ndarray:
    """bpy_extras world_to_camera_view (x, y in [0,1], y up) -> OpenCV pixel coordinates."""
    xy = np.asarray(xy_ndc, dtype=float)
    return np.stack([xy[..., 0] * width - 0.5, (1.0 - xy[..., 1]) * height - 0.5], axis=-1)


@dataclass
class CameraAnimation:
    """A gimbal camera's Blender animation: per scene frame its location, its rotation as a
    unit quaternion (w, x, y, z; signs kept continuous so interpolation takes the short way)
    and, where the gimbal file records zoom, the lens in mm. Frames without a pointing are
    left out (no key)."""
    frames: np.ndarray
    location: np.ndarray        # (n, 3)
    quaternion: np.ndarray      # (n, 4) w, x, y, z
    lens_mm: np.ndarray | None  # (n,) or None without zoom


def gimbal_animation(take, name: str, sensor_width_mm: float = SENSOR_WIDTH_MM) -> CameraAnimation | None:
    """The animation of camera `name` of a take whose camera has a gimbal file; None without one."""
    from scipy.spatial.transform import Rotation

    history = take.gimbals.get(name)
    if history is None:
        return None
    frames, loc, mats, lens = [], [], [], []
    for k in range(take.time_base.n_sets):
        cam = take.pointed_cameras(k)[name]
        if cam is None:
            continue
        M = matrix_world(cam)
        frames.append(k)
        loc.append(M[:3, 3])
        mats.append(M[:3, :3])
        lens.append(cam.fx * sensor_width_mm / cam.width)
    if not frames:
        return CameraAnimation(np.zeros(0), np.zeros((0, 3)), np.zeros((0, 4)), None)
    xyzw = Rotation.from_matrix(np.array(mats)).as_quat()
    q = np.column_stack([xyzw[:, 3], xyzw[:, :3]])
    for i in range(1, len(q)):
        if q[i] @ q[i - 1] < 0:
            q[i] = -q[i]
    return CameraAnimation(np.array(frames, float), np.array(loc), q,
                           np.array(lens) if history.focal_px is not None else None)
