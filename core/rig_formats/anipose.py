"""Anipose / aniposelib / Pose2Sim ``calibration.toml``.

One table per camera (aniposelib names them ``[cam_0]``, ``[cam_1]``, ...; Pose2Sim names
them after the camera), each with::

    name = "A"                      # Pose2Sim: a string; aniposelib: whatever the config gave
    size = [ 1920, 1080,]           # width, height; Pose2Sim writes floats (1920.0)
    matrix = [ [ fx, 0, cx,], [ 0, fy, cy,], [ 0, 0, 1,],]
    distortions = [ k1, k2, p1, p2, k3,]      # 4, 5 or 8 coefficients (OpenCV order)
    rotation = [ rx, ry, rz,]       # Rodrigues vector of R, x_cam = R X + t
    translation = [ tx, ty, tz,]
    fisheye = false                 # Pose2Sim / aniposelib FisheyeCamera; true is refused

plus an optional ``[metadata]`` table (``adjusted``, ``error``; ChuteScope adds ``units``).
The extrinsics are world-to-camera, the same as ours (aniposelib projects with
cv2.projectPoints(X, rvec, tvec, K, dist)), and pixel centres are at integer coordinates.

The TOML helpers here (read_toml, matrix3, vector, image_size, natural_key) are shared
with the Caliscope reader.
"""
from __future__ import annotations

import math
import re
import tomllib
from pathlib import Path

import numpy as np

from ..camera import Camera, Rig
from ..errors import InputError

METADATA = "metadata"
DIST_SIZES = (4, 5, 8)


# ---- shared TOML helpers -------------------------------------------------------------------
def read_toml(path: Path) -> dict:
    """Parse a TOML file; syntax errors become InputError naming the file and line."""
    try:
        with open(path, "rb") as f:
            return tomllib.load(f)
    except tomllib.TOMLDecodeError as e:
        # Python's message ends with "(at line L, column C)".
        raise InputError(f"not valid TOML: {e}", path=path,
                         fix="fix the syntax at that line, or re-export the calibration") from e
    except UnicodeDecodeError as e:
        raise InputError(f"not a text file (byte {e.start} is not UTF-8)", path=path,
                         fix="give the calibration .toml file itself") from e
    except OSError as e:
        raise InputError(f"cannot read the file: {e.strerror or e}", path=path,
                         fix="check that the file exists and is readable") from e


def natural_key(text: str):
    """Sort key that orders cam_2 before cam_10."""
    return [(0, int(part), "") if part.isdigit() else (1, 0, part)
            for part in re.split(r"(\d+)", str(text)) if part != ""]


def _numeric_array(value, key: str, path, camera) -> np.ndarray:
    def bad(reason: str):
        raise InputError(f"'{key}' {reason}", path=path, camera=camera,
                         fix=f"give '{key}' as a list of numbers")

    if not isinstance(value, (list, tuple)):
        bad(f"must be a list of numbers, got {type(value).__name__} {value!r}")

    def check(v):
        if isinstance(v, (list, tuple)):
            for item in v:
                check(item)
        elif isinstance(v, bool) or not isinstance(v, (int, float)):
            bad(f"holds a non-number {v!r}")

    check(value)
    try:
        return np.asarray(value, dtype=float)
    except ValueError:
        bad("has rows of different lengths")


def matrix3(value, key: str, path, camera) -> np.ndarray:
    """A 3x3 nested list."""
    a = _numeric_array(value, key, path, camera)
    if a.shape != (3, 3):
        raise InputError(f"'{key}' must be a 3x3 matrix (three rows of three numbers), got shape {a.shape}",
                         path=path, camera=camera, fix=f"give '{key}' as [[a, b, c], [d, e, f], [g, h, i]]")
    return a


def vector(value, key: str, sizes: tuple[int, ...], path, camera) -> np.ndarray:
    """A flat list (a column [[x], [y], [z]] is accepted too) with one of the given lengths."""
    a = _numeric_array(value, key, path, camera)
    if a.ndim > 2 or (a.ndim == 2 and 1 not in a.shape) or a.size not in sizes:
        want = " or ".join(str(s) for s in sizes)
        raise InputError(f"'{key}' must hold {want} numbers, got shape {a.shape}", path=path, camera=camera,
                         fix=f"give '{key}' as a list of {want} numbers")
    return a.ravel()


def image_size(value, key: str, path, camera) -> tuple[int, int]:
    """[width, height] in pixels; integral floats (Pose2Sim writes 1920.0) are accepted."""
    a = vector(value, key, (2,), path, camera)
    if not np.all(np.isfinite(a)) or np.any(a != np.round(a)):
        raise InputError(f"'{key}' must be whole numbers of pixels, got {a.tolist()}", path=path, camera=camera,
                         fix=f"give '{key}' = [width, height] in pixels")
    return int(a[0]), int(a[1])


# Rotations. cv2.Rodrigues is not used for matrix -> vector: it returns exactly zero for
# any rotation under about 1e-5 rad (OpenCV's "s < 1e-5" shortcut) and loses ~1e-6 near pi,
# so a round trip would not be lossless. These go through the unit quaternion instead and
# round-trip to ~1e-16 at every angle.
def quaternion_from_rotation(R: np.ndarray) -> np.ndarray:
    """(qw, qx, qy, qz) with qw >= 0 (Shepperd's method, stable for all angles)."""
    R = np.asarray(R, dtype=float).reshape(3, 3)
    if not np.all(np.isfinite(R)):
        return np.full(4, np.nan)
    tr = np.trace(R)
    if tr > 0:
        s = 2 * math.sqrt(tr + 1)
        q = [0.25 * s, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s]
    elif R[0, 0] > R[1, 1] and R[0, 0] > R[2, 2]:
        s = 2 * math.sqrt(1 + R[0, 0] - R[1, 1] - R[2, 2])
        q = [(R[2, 1] - R[1, 2]) / s, 0.25 * s, (R[0, 1] + R[1, 0]) / s, (R[0, 2] + R[2, 0]) / s]
    elif R[1, 1] > R[2, 2]:
        s = 2 * math.sqrt(1 + R[1, 1] - R[0, 0] - R[2, 2])
        q = [(R[0, 2] - R[2, 0]) / s, (R[0, 1] + R[1, 0]) / s, 0.25 * s, (R[1, 2] + R[2, 1]) / s]
    else:
        s = 2 * math.sqrt(1 + R[2, 2] - R[0, 0] - R[1, 1])
        q = [(R[1, 0] - R[0, 1]) / s, (R[0, 2] + R[2, 0]) / s, (R[1, 2] + R[2, 1]) / s, 0.25 * s]
    q = np.array(q)
    q /= np.linalg.norm(q)
    return -q if q[0] < 0 else q


def rotation_from_quaternion(qw, qx, qy, qz) -> np.ndarray:
    """Unit-normalised quaternion -> matrix; a zero or non-finite one gives a NaN matrix."""
    q = np.array([qw, qx, qy, qz], dtype=float)
    n = np.linalg.norm(q)
    if not np.isfinite(n) or n == 0:
        return np.full((3, 3), np.nan)
    w, x, y, z = q / n
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


def rotation_from_rodrigues(rvec) -> np.ndarray:
    """Rodrigues (axis * angle) vector -> 3x3 matrix, as cv2.Rodrigues. A non-finite vector
    gives a NaN matrix so that Camera.validate reports it."""
    r = np.asarray(rvec, dtype=float).reshape(3)
    if not np.all(np.isfinite(r)):
        return np.full((3, 3), np.nan)
    theta = float(np.linalg.norm(r))
    if theta == 0.0:
        return np.eye(3)
    v = r * (math.sin(theta / 2) / theta)
    return rotation_from_quaternion(math.cos(theta / 2), *v)


def rodrigues_from_rotation(R) -> np.ndarray:
    """3x3 rotation matrix -> Rodrigues vector (angle in [0, pi])."""
    q = quaternion_from_rotation(R)
    if not np.all(np.isfinite(q)):
        return np.full(3, np.nan)
    w, v = q[0], q[1:]
    n = float(np.linalg.norm(v))
    if n == 0.0:
        return np.zeros(3)
    return v * (2 * math.atan2(n, w) / n)


def require(table: dict, keys, path, camera) -> None:
    missing = [k for k in keys if k not in table]
    if missing:
        raise InputError(f"missing key{'s' if len(missing) > 1 else ''} {', '.join(repr(k) for k in missing)}",
                         path=path, camera=camera,
                         fix="re-export the calibration; each camera needs " + ", ".join(keys))


# ---- format detection ----------------------------------------------------------------------
def camera_tables(data: dict) -> list[tuple[str, dict]]:
    """The top-level tables that describe a camera (they hold a camera 'matrix'), in natural order."""
    tables = [(k, v) for k, v in data.items()
              if k != METADATA and isinstance(v, dict) and "matrix" in v]
    return sorted(tables, key=lambda kv: natural_key(kv[0]))


def looks_like(data: dict) -> bool:
    tables = camera_tables(data)
    if not tables:
        return False
    for _, t in tables:
        # Caliscope's legacy config.toml also has [cam_N] tables, but with a port and
        # (usually) a 3x3 rotation; those belong to the Caliscope reader.
        if "port" in t or "cam_id" in t:
            return False
        rot = t.get("rotation")
        if isinstance(rot, list) and rot and isinstance(rot[0], list) and len(rot) == 3:
            return False
    return True


# ---- read / write --------------------------------------------------------------------------
def load(path: Path, units: str | None = None) -> Rig:
    """Read the file; translations stay in the file's units (rig_io scales them).

    ``units`` is the unit the caller says the file uses; when the file's [metadata] states
    another one the call is refused rather than silently scaled wrongly."""
    data = read_toml(path)
    meta = data.get(METADATA)
    if isinstance(meta, dict) and "units" in meta and units is not None and str(meta["units"]) != units:
        raise InputError(f"the file's [metadata] says units = {meta['units']!r} but units={units!r} was given",
                         path=path, fix=f"load it with units={str(meta['units'])!r}")
    tables = camera_tables(data)
    if not tables:
        found = ", ".join(f"[{k}]" for k, v in data.items() if isinstance(v, dict)) or "no tables"
        raise InputError(f"no camera tables found (found {found})", path=path,
                         fix="give an Anipose/Pose2Sim calibration.toml with [cam_0], [cam_1], ... tables "
                             "holding name, size, matrix, distortions, rotation, translation")
    cameras = []
    for key, t in tables:
        name = t.get("name", key)
        if isinstance(name, bool) or not isinstance(name, (str, int)):
            raise InputError(f"'name' must be a string, got {name!r}", path=path, camera=key,
                             fix='write name = "..." in quotes')
        name = str(name)
        if t.get("fisheye", False) is True:
            raise InputError("fisheye camera model is not supported (fisheye = true)", path=path, camera=name,
                             fix="calibrate this camera with the pinhole model (OpenCV standard/rational "
                                 "distortion) and export again")
        require(t, ("size", "matrix", "distortions", "rotation", "translation"), path, name)
        width, height = image_size(t["size"], "size", path, name)
        K = matrix3(t["matrix"], "matrix", path, name)
        dist = vector(t["distortions"], "distortions", DIST_SIZES, path, name)
        rvec = vector(t["rotation"], "rotation", (3,), path, name)
        tvec = vector(t["translation"], "translation", (3,), path, name)
        cameras.append(Camera(name=name, width=width, height=height, K=K, dist=dist,
                              R=rotation_from_rodrigues(rvec), t=tvec))
    return Rig(cameras, source=str(path))


def save(rig: Rig, path: Path) -> Path:
    """Write the rig (translations in metres) as aniposelib would, plus metadata units = "m"."""
    import tomli_w

    data: dict = {}
    for i, cam in enumerate(rig.cameras):
        dist = cam.dist if cam.dist.size else np.zeros(5)
        data[f"cam_{i}"] = {
            "name": cam.name,
            "size": [int(cam.width), int(cam.height)],
            "matrix": [[float(v) for v in row] for row in cam.K],
            "distortions": [float(v) for v in dist],
            "rotation": [float(v) for v in rodrigues_from_rotation(cam.R)],
            "translation": [float(v) for v in cam.t],
        }
    data[METADATA] = {"adjusted": False, "error": 0.0, "units": "m"}
    text = tomli_w.dumps(data)
    try:
        Path(path).write_text(text, encoding="utf-8")
    except OSError as e:
        raise InputError(f"cannot write the file: {e.strerror or e}", path=path,
                         fix="choose a folder you can write to") from e
    return Path(path)


__all__ = ["load", "save", "looks_like", "read_toml", "matrix3", "vector", "image_size",
           "natural_key", "rotation_from_rodrigues", "rodrigues_from_rotation", "quaternion_from_rotation",
           "rotation_from_quaternion", "require", "camera_tables"]
