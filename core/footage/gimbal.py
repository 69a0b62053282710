"""Gimbal-mounted ground cameras: recorded azimuth/elevation histories and the camera they point.

World frame of a ground take: east-north-up (x east, y north, z up), metres.

Gimbal file (one per camera, named in take.toml as `[[camera]] gimbal = "..."`):

    frame,time_s,azimuth_deg,elevation_deg[,focal_px]

`frame` is the camera's recorded frame index (0-based, as its footage); azimuth is measured
clockwise from north toward east, elevation above the horizontal; `focal_px`, where given,
is the zoom: the focal length in pixels at that frame (fx and fy scale together, the
principal point stays).

The take's calibration holds each camera's intrinsics and its extrinsics with the gimbal at
azimuth 0, elevation 0: the surveyed centre C = -Rᵀt and the mount's rotation. At a frame the
camera is R = R_pointing(az, el) · B, with B = R_pointing(0, 0)ᵀ · R_cal and t = -R·C. B is
the gimbal base's rotation in the world (the identity for a levelled, north-aligned base): an
azimuth zero offset or a tilted base is a rotation on the world side of the gimbal axes, which
is modelled exactly. A camera mis-aimed on its head (a boresight error) is a rotation on the
camera side; one calibrated pose cannot tell the two apart, and the base is the usual one.
"""
from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..geometry.camera import Camera
from ..errors import InputError

GIMBAL_COLUMNS = ["frame", "time_s", "azimuth_deg", "elevation_deg"]
ZOOM_COLUMN = "focal_px"


def pointing_rotation(azimuth_rad: float, elevation_rad: float) -> np.ndarray:
    """World (ENU) → camera rotation of a camera looking along (azimuth, elevation) with its
    x axis horizontal to the right and y toward the ground (no roll)."""
    sa, ca = math.sin(azimuth_rad), math.cos(azimuth_rad)
    se, ce = math.sin(elevation_rad), math.cos(elevation_rad)
    x = (ca, -sa, 0.0)
    y = (se * sa, se * ca, -ce)
    z = (sa * ce, ca * ce, se)
    return np.array([x, y, z])


def pointing_angles(direction: np.ndarray) -> tuple[float, float]:
    """(azimuth, elevation) in radians of a world direction (inverse of pointing_rotation's z)."""
    d = np.asarray(direction, float)
    return math.atan2(d[0], d[1]), math.atan2(d[2], math.hypot(d[0], d[1]))


def mount_rotation(cam_at_zero: Camera) -> np.ndarray:
    """The gimbal base's rotation B (world → base): the calibrated rotation at az = el = 0 with
    that pointing removed."""
    return pointing_rotation(0.0, 0.0).T @ cam_at_zero.R


def camera_pointed(cam_at_zero: Camera, azimuth_rad: float, elevation_rad: float,
                   focal_px: float | None = None) -> Camera:
    """The camera at one frame: the calibrated one turned to (azimuth, elevation), zoomed to
    `focal_px` when given."""
    C = cam_at_zero.center
    R = pointing_rotation(azimuth_rad, elevation_rad) @ mount_rotation(cam_at_zero)
    K = cam_at_zero.K.copy()
    if focal_px is not None and math.isfinite(focal_px):
        scale = focal_px / cam_at_zero.fx
        K[0, 0] *= scale
        K[0, 1] *= scale
        K[1, 1] *= scale
    return cam_at_zero.copy(R=R, t=-R @ C, K=K)


@dataclass
class GimbalHistory:
    """One camera's recorded pointing, indexed by its recorded frame."""
    camera: str
    frame: np.ndarray          # (n,) recorded frame index, increasing
    time_s: np.ndarray
    azimuth_rad: np.ndarray
    elevation_rad: np.ndarray
    focal_px: np.ndarray | None = None
    path: Path | None = None

    def at(self, recorded_frame: int) -> tuple[float, float, float | None] | None:
        """(az, el, focal) at a recorded frame, or None where the file has no row for it."""
        i = int(np.searchsorted(self.frame, recorded_frame))
        if i >= len(self.frame) or self.frame[i] != recorded_frame:
            return None
        focal = None if self.focal_px is None else float(self.focal_px[i])
        return float(self.azimuth_rad[i]), float(self.elevation_rad[i]), focal

    def camera_at(self, cam_at_zero: Camera, recorded_frame: int) -> Camera | None:
        pointing = self.at(recorded_frame)
        return None if pointing is None else camera_pointed(cam_at_zero, *pointing)


def read_gimbal_csv(path: str | Path, camera: str | None = None) -> GimbalHistory:
    """Read a gimbal file (see the module doc). Raises InputError naming the line that is wrong."""
    path = Path(path)
    if not path.is_file():
        raise InputError("gimbal file does not exist", path=path, camera=camera,
                         fix="check the camera's `gimbal` entry in take.toml")
    try:
        with path.open(newline="") as fh:
            numbered = [(n, r) for n, r in enumerate(csv.reader(fh), start=1)
                        if r and not r[0].lstrip().startswith("#")]
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"gimbal file cannot be read: {exc}", path=path, camera=camera) from exc
    rows = [r for _, r in numbered]
    header = [c.strip() for c in rows[0]] if rows else []
    if header[:4] != GIMBAL_COLUMNS:
        raise InputError(f"first line must be the header '{','.join(GIMBAL_COLUMNS)}[,{ZOOM_COLUMN}]'",
                         path=path, camera=camera,
                         fix="one row per recorded frame: frame index, time, azimuth and elevation in degrees")
    zoom = ZOOM_COLUMN in header
    zi = header.index(ZOOM_COLUMN) if zoom else None
    frames, values = [], []
    for line_no, row in numbered[1:]:
        try:
            frames.append(int(row[0]))
            vals = [float(row[1]), float(row[2]), float(row[3])]
            vals.append(float(row[zi]) if zoom and row[zi].strip() else math.nan)
        except (ValueError, IndexError):
            raise InputError(f"line {line_no} is not '{','.join(header)}': {','.join(row)!r}", path=path,
                             camera=camera, fix="give numbers in every column") from None
        if not all(math.isfinite(v) for v in vals[:3]):
            raise InputError(f"line {line_no} has a non-finite value", path=path, camera=camera,
                             fix="leave out frames without a recorded pointing instead")
        if zoom and not (math.isnan(vals[3]) or (math.isfinite(vals[3]) and vals[3] > 0)):
            raise InputError(f"line {line_no}: focal_px {vals[3]!r} must be a positive number of pixels",
                             path=path, camera=camera, fix="leave the cell empty where the zoom is not known")
        values.append(vals)
    if not frames:
        raise InputError("gimbal file lists no frames", path=path, camera=camera)
    f = np.array(frames)
    if np.any(np.diff(f) <= 0):
        bad = numbered[1 + int(np.argmax(np.diff(f) <= 0)) + 1][0]
        raise InputError(f"frame indices must increase (line {bad})", path=path, camera=camera,
                         fix="sort the rows by frame and remove repeated frames")
    v = np.array(values)
    return GimbalHistory(camera=camera or path.stem, frame=f, time_s=v[:, 0], azimuth_rad=np.radians(v[:, 1]),
                         elevation_rad=np.radians(v[:, 2]), focal_px=v[:, 3] if zoom else None, path=path)


def write_gimbal_csv(path: str | Path, history: GimbalHistory) -> Path:
    path = Path(path)
    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(GIMBAL_COLUMNS + ([ZOOM_COLUMN] if history.focal_px is not None else []))
        for i, k in enumerate(history.frame):
            row = [int(k), f"{history.time_s[i]:.6f}", f"{math.degrees(history.azimuth_rad[i]):.6f}",
                   f"{math.degrees(history.elevation_rad[i]):.6f}"]
            if history.focal_px is not None:
                row.append(f"{history.focal_px[i]:.3f}")
            w.writerow(row)
    return path
