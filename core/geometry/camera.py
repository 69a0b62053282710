"""The OpenCV pinhole camera with distortion, and the rig of several such cameras.

Conventions (DESIGN.md): x_cam = R·X_world + t; camera axes x right, y down, z forward;
pixel centres at integer coordinates; distortion k1 k2 p1 p2 k3 [k4 k5 k6] (OpenCV's
rational model when k4..k6 are given).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..errors import InputError

DIST_NAMES = ("k1", "k2", "p1", "p2", "k3", "k4", "k5", "k6")


def _as_dist8(dist) -> np.ndarray:
    d = np.zeros(8)
    values = np.asarray(dist, dtype=float).ravel()
    if values.size not in (0, 4, 5, 8):
        raise ValueError(f"distortion must have 4, 5 or 8 coefficients, got {values.size}")
    d[: values.size] = values
    return d


@dataclass
class Camera:
    name: str
    width: int
    height: int
    K: np.ndarray
    dist: np.ndarray = field(default_factory=lambda: np.zeros(5))
    R: np.ndarray = field(default_factory=lambda: np.eye(3))
    t: np.ndarray = field(default_factory=lambda: np.zeros(3))

    def __post_init__(self):
        self.K = np.asarray(self.K, dtype=float).reshape(3, 3)
        self.dist = np.asarray(self.dist, dtype=float).ravel()
        self.R = np.asarray(self.R, dtype=float).reshape(3, 3)
        self.t = np.asarray(self.t, dtype=float).reshape(3)
        self.width = int(self.width)
        self.height = int(self.height)

    # ---- parameters -------------------------------------------------------------------
    @property
    def fx(self) -> float:
        return float(self.K[0, 0])

    @property
    def fy(self) -> float:
        return float(self.K[1, 1])

    @property
    def cx(self) -> float:
        return float(self.K[0, 2])

    @property
    def cy(self) -> float:
        return float(self.K[1, 2])

    @property
    def skew(self) -> float:
        return float(self.K[0, 1])

    @property
    def size(self) -> tuple[int, int]:
        return (self.width, self.height)

    @property
    def dist8(self) -> np.ndarray:
        return _as_dist8(self.dist)

    @property
    def is_rational(self) -> bool:
        return bool(np.any(self.dist8[5:] != 0.0))

    @property
    def center(self) -> np.ndarray:
        """Camera centre in world coordinates."""
        return -self.R.T @ self.t

    @property
    def optical_axis(self) -> np.ndarray:
        """Unit viewing direction (camera +z) in world coordinates."""
        return self.R[2].copy()

    def fov_deg(self) -> tuple[float, float]:
        """Horizontal and vertical field of view of the undistorted pinhole, in degrees."""
        h = np.degrees(np.arctan((self.width - 0.5 - self.cx) / self.fx) + np.arctan((self.cx + 0.5) / self.fx))
        v = np.degrees(np.arctan((self.height - 0.5 - self.cy) / self.fy) + np.arctan((self.cy + 0.5) / self.fy))
        return float(h), float(v)

    def copy(self, **changes) -> "Camera":
        values = dict(name=self.name, width=self.width, height=self.height, K=self.K.copy(),
                      dist=self.dist.copy(), R=self.R.copy(), t=self.t.copy())
        values.update(changes)
        return Camera(**values)

    def validate(self, source: str | None = None) -> None:
        """Raise InputError when a parameter is not a usable camera."""
        def bad(what: str, fix: str):
            raise InputError(what, path=source, camera=self.name, fix=fix)

        for label, value in (("camera matrix", self.K), ("distortion", self.dist),
                             ("rotation", self.R), ("translation", self.t)):
            if not np.all(np.isfinite(value)):
                bad(f"{label} contains NaN or infinity: {np.array2string(np.asarray(value).ravel(), precision=6)}",
                    "re-export the calibration; every parameter must be a finite number")
        if self.width <= 0 or self.height <= 0:
            bad(f"image size {self.width}x{self.height} is not positive", "give size = [width, height] in pixels")
        if self.fx <= 0 or self.fy <= 0:
            bad(f"focal lengths fx={self.fx}, fy={self.fy} must be positive", "check the camera matrix")
        if not np.allclose(self.K[2], [0, 0, 1], atol=1e-12) or self.K[1, 0] != 0:
            bad(f"camera matrix bottom row must be [0 0 1] and K[1,0] zero, got {self.K.tolist()}",
                "give the 3x3 OpenCV camera matrix")
        if self.dist.size not in (0, 4, 5, 8):
            bad(f"distortion has {self.dist.size} coefficients", "give k1 k2 p1 p2 [k3 [k4 k5 k6]]")
        err = np.abs(self.R @ self.R.T - np.eye(3)).max()
        if err > 1e-6 or np.linalg.det(self.R) < 0:
            bad(f"rotation is not a proper rotation (orthonormality error {err:.2e}, det {np.linalg.det(self.R):.6f})",
                "give a Rodrigues vector or an orthonormal 3x3 matrix")

    # ---- distortion -------------------------------------------------------------------
    def distort_normalized(self, xy: np.ndarray) -> np.ndarray:
        """Ideal normalized coordinates (x/z, y/z) -> distorted normalized coordinates."""
        k1, k2, p1, p2, k3, k4, k5, k6 = self.dist8
        x, y = xy[..., 0], xy[..., 1]
        r2 = x * x + y * y
        radial = (1 + r2 * (k1 + r2 * (k2 + r2 * k3))) / (1 + r2 * (k4 + r2 * (k5 + r2 * k6)))
        xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
        yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
        return np.stack([xd, yd], axis=-1)

    def undistort_normalized(self, xy_distorted: np.ndarray, tol: float = 1e-13,
                             max_iter: int = 50) -> np.ndarray:
        """Invert distort_normalized by Newton's method. Points where the model does not
        invert (beyond the fold of a strong distortion) come back as NaN, never as a guess."""
        target = np.asarray(xy_distorted, dtype=float)
        if not np.any(self.dist8):
            return target.copy()
        flat = target.reshape(-1, 2)
        xy = flat.copy()
        h = 1e-7
        active = np.ones(len(flat), dtype=bool)
        for _ in range(max_iter):
            p, t = xy[active], flat[active]
            f = self.distort_normalized(p) - t
            done = np.abs(f).max(axis=1) < tol
            if done.all():
                break
            fx_ = (self.distort_normalized(p + [h, 0]) - self.distort_normalized(p - [h, 0])) / (2 * h)
            fy_ = (self.distort_normalized(p + [0, h]) - self.distort_normalized(p - [0, h])) / (2 * h)
            a, c = fx_[:, 0], fx_[:, 1]
            b, d = fy_[:, 0], fy_[:, 1]
            det = a * d - b * c
            det = np.where(np.abs(det) < 1e-12, np.nan, det)
            step = np.stack([(d * f[:, 0] - b * f[:, 1]) / det, (-c * f[:, 0] + a * f[:, 1]) / det], axis=-1)
            step[done] = 0.0
            xy[active] = p - step
            still = np.nonzero(active)[0]
            active[still[done]] = False  # converged points stop iterating
        residual = np.abs(self.distort_normalized(xy) - flat).max(axis=-1)
        xy[~(residual < 1e-10)] = np.nan
        return xy.reshape(target.shape)

    # ---- projection -------------------------------------------------------------------
    def world_to_camera(self, X: np.ndarray) -> np.ndarray:
        return np.asarray(X, dtype=float) @ self.R.T + self.t

    def normalized_to_pixels(self, xy: np.ndarray) -> np.ndarray:
        u = self.fx * xy[..., 0] + self.skew * xy[..., 1] + self.cx
        v = self.fy * xy[..., 1] + self.cy
        return np.stack([u, v], axis=-1)

    def pixels_to_normalized(self, uv: np.ndarray) -> np.ndarray:
        uv = np.asarray(uv, dtype=float)
        y = (uv[..., 1] - self.cy) / self.fy
        x = (uv[..., 0] - self.cx - self.skew * y) / self.fx
        return np.stack([x, y], axis=-1)

    def project(self, X: np.ndarray, distort: bool = True) -> np.ndarray:
        """World points (N,3) -> pixel coordinates (N,2). Points behind the camera are NaN."""
        Xc = self.world_to_camera(X)
        z = Xc[..., 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            xy = Xc[..., :2] / z[..., None]
        xy[z <= 0] = np.nan
        if distort:
            xy = self.distort_normalized(xy)
        return self.normalized_to_pixels(xy)

    def undistort_points(self, uv: np.ndarray) -> np.ndarray:
        """Distorted pixels -> pixels of the same camera without distortion (same K)."""
        return self.normalized_to_pixels(self.undistort_normalized(self.pixels_to_normalized(uv)))

    def unproject(self, uv: np.ndarray, depth: np.ndarray | float | None = None):
        """Pixels -> unit rays in world coordinates (origin = camera centre).

        With depth (z in the camera frame) returns the world points instead."""
        xy = self.undistort_normalized(self.pixels_to_normalized(uv))
        rays_cam = np.concatenate([xy, np.ones(xy.shape[:-1] + (1,))], axis=-1)
        if depth is not None:
            return (rays_cam * np.asarray(depth, dtype=float)[..., None] - self.t) @ self.R
        rays_cam /= np.linalg.norm(rays_cam, axis=-1, keepdims=True)
        return rays_cam @ self.R

    def undistort_image(self, image: np.ndarray, interpolation: int | None = None) -> np.ndarray:
        """The image as the same pinhole (same K) without lens distortion would record it."""
        import cv2

        maps = self.undistort_maps()
        interp = cv2.INTER_LINEAR if interpolation is None else interpolation
        return cv2.remap(image, maps[0], maps[1], interp, borderMode=cv2.BORDER_CONSTANT)

    def undistort_maps(self) -> tuple[np.ndarray, np.ndarray]:
        """Per output pixel, the distorted source pixel (float32 maps for cv2.remap)."""
        u, v = np.meshgrid(np.arange(self.width, dtype=float), np.arange(self.height, dtype=float))
        src = self.normalized_to_pixels(self.distort_normalized(self.pixels_to_normalized(np.stack([u, v], -1))))
        return src[..., 0].astype(np.float32), src[..., 1].astype(np.float32)


@dataclass
class Rig:
    """Cameras in one world frame (the frame the calibration's extrinsics are given in)."""

    cameras: list[Camera]
    source: str | None = None

    def __post_init__(self):
        names = [c.name for c in self.cameras]
        dupes = sorted({n for n in names if names.count(n) > 1})
        if dupes:
            raise InputError(f"camera names must be unique, repeated: {', '.join(dupes)}", path=self.source,
                             fix="give every camera its own name")

    @property
    def names(self) -> list[str]:
        return [c.name for c in self.cameras]

    def __len__(self) -> int:
        return len(self.cameras)

    def __iter__(self):
        return iter(self.cameras)

    def ordered(self, names, source: str | None = None) -> "Rig":
        """The cameras called `names`, in that order (KeyError for a missing one); `source`
        names the file they came from (default: this rig's)."""
        return Rig([self[n] for n in names], source=self.source if source is None else source)

    def __getitem__(self, key: int | str) -> Camera:
        if isinstance(key, str):
            for cam in self.cameras:
                if cam.name == key:
                    return cam
            raise KeyError(key)
        return self.cameras[key]

    def validate(self) -> None:
        if not self.cameras:
            raise InputError("the calibration holds no cameras", path=self.source,
                             fix="check that the file is a rig calibration")
        for cam in self.cameras:
            cam.validate(self.source)

    def rig_frame(self) -> tuple[np.ndarray, np.ndarray]:
        """The paper's camera coordinate system: (R_rig, origin) with X_rig = R_rig·(X - origin).

        Origin at the centroid of the camera centres, z along the mean optical axis,
        x toward camera 1's centre projected onto the plane normal to z."""
        centres = np.array([c.center for c in self.cameras])
        origin = centres.mean(axis=0)
        z = np.mean([c.optical_axis for c in self.cameras], axis=0)
        z /= np.linalg.norm(z)
        to_first = centres[0] - origin
        x = to_first - z * (to_first @ z)
        if np.linalg.norm(x) < 1e-9:  # a single camera, or camera 1 on the axis: use its x axis
            x = self.cameras[0].R[0] - z * (self.cameras[0].R[0] @ z)
        x /= np.linalg.norm(x)
        y = np.cross(z, x)
        return np.stack([x, y, z]), origin

    def world_to_rig(self, X: np.ndarray) -> np.ndarray:
        R, origin = self.rig_frame()
        return (np.asarray(X, dtype=float) - origin) @ R.T

    def rig_to_world(self, X: np.ndarray) -> np.ndarray:
        R, origin = self.rig_frame()
        return np.asarray(X, dtype=float) @ R + origin

    def relative_to_first(self) -> list[dict]:
        """Distance d and baseline angle θ of each camera to camera 1 (the paper's Table 4).

        θ is the angle of the baseline line in camera 1's image plane, from camera 1's +x axis
        toward +y, folded into (−90°, 90°] (a line, not a direction): on the ASPIRE ring it
        gives the paper's +60° and −60° for cameras 2 and 3."""
        first = self.cameras[0]
        rows = []
        for cam in self.cameras:
            b = first.R @ (cam.center - first.center)
            angle = float(np.degrees(np.arctan2(b[1], b[0]))) if np.linalg.norm(b[:2]) > 0 else 0.0
            angle = (angle + 90.0) % 180.0 - 90.0
            if angle == -90.0:
                angle = 90.0
            rows.append({"name": cam.name, "distance_m": float(np.linalg.norm(b)), "angle_deg": angle})
        return rows


# The rig at one frame set where cameras move (ground cameras on gimbals): each camera's pose at
# that set, None where the camera has no frame or no pointing. A sequence of them, one per frame
# set, is a moving rig.
PointedRig = dict[str, "Camera | None"]
