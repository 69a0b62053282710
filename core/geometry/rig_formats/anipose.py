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

"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ..camera import Camera, Rig
from ...errors import InputError
from ..rotation import rodrigues_from_rotation, rotation_from_rodrigues
from ...natural_sort import natural_key
from .fields import image_size, matrix3, read_toml, require, vector

METADATA = "metadata"
DIST_SIZES = (4, 5, 8)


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
