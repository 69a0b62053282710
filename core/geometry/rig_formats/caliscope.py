"""Caliscope ``camera_array.toml`` (read only).

Current Caliscope writes one table per camera under ``[cameras.<id>]``::

    [cameras.0]
    cam_id = 0                  # older versions: port = 0
    size = [1280, 720]          # width, height
    matrix = [[fx, 0, cx], [0, fy, cy], [0, 0, 1]]
    distortions = [k1, k2, p1, p2, k3]
    rotation = [[...], [...], [...]]   # 3x3 matrix (legacy) or a Rodrigues vector (newer)
    translation = [tx, ty, tz]
    ignore = false              # ignored cameras are left out, as Caliscope does
    fisheye = false             # newer versions; true is refused
    error, exposure, grid_count, rotation_count, verified_resolutions: not used

Older Caliscope kept the same keys in top-level ``[cam_<port>]`` tables of config.toml;
those are read too. Cameras are named ``cam_<id>`` and ordered by id.

Convention (checked, not assumed): the extrinsics are world-to-camera, x_cam = R·X + t,
the same as ours, and translations are in metres.
 * Caliscope's CameraData.projection_matrix is ``matrix @ [rotation | translation]``, i.e.
   P = K [R|t] applied to world points, and its bundle adjustment projects with
   cv2.projectPoints(rvec(rotation), translation) -- world-to-camera (the code comment
   "camera relative to world" notwithstanding).
 * On the shared 4-camera sample (shared/data/caliscope_4cam) the anchor camera 1 has
   R ~ I, t ~ 0; read as world-to-camera the camera centres -R^T t lie 0.5-1.7 m apart and
   all four optical axes R[2] pass within 0.09-0.16 m of one point 0.8-1.0 m in front of
   every camera.
 * Decisively: ChArUco corners detected in that sample's synchronized extrinsic videos,
   triangulated from camera pairs and reprojected, give a median error of 0.22 px when
   read as world-to-camera and ~218 px when read as camera-to-world; the triangulated
   corner spacing is 0.0543 m against the board's 5.4 cm squares (so metres).
"""
from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from ..camera import Camera, Rig
from ...errors import InputError
from ..rotation import rotation_from_rodrigues
from ...natural_sort import natural_key
from .fields import image_size, matrix3, read_toml, require, vector

DIST_SIZES = (4, 5, 8)
_LEGACY_TABLE = re.compile(r"^cam_(\d+)$")


def _camera_tables(data: dict) -> list[tuple[str, dict]]:
    """(id, table) for every camera, newest layout first, ordered by id."""
    cams = data.get("cameras")
    if isinstance(cams, dict) and cams and all(isinstance(v, dict) for v in cams.values()):
        return sorted(((str(k), v) for k, v in cams.items()), key=lambda kv: natural_key(kv[0]))
    tables = []
    for k, v in data.items():
        m = _LEGACY_TABLE.match(k)
        if m and isinstance(v, dict) and "matrix" in v:
            tables.append((str(v.get("port", v.get("cam_id", m.group(1)))), v))
    return sorted(tables, key=lambda kv: natural_key(kv[0]))


def looks_like(data: dict) -> bool:
    cams = data.get("cameras")
    if isinstance(cams, dict) and cams and all(isinstance(v, dict) for v in cams.values()):
        return True
    for k, v in data.items():
        if _LEGACY_TABLE.match(k) and isinstance(v, dict) and "matrix" in v:
            rot = v.get("rotation")
            if "port" in v or "cam_id" in v:
                return True
            if isinstance(rot, list) and len(rot) == 3 and all(isinstance(r, list) for r in rot) and "error" in v:
                return True
    return False


def _rotation(value, path, camera) -> np.ndarray:
    if isinstance(value, list) and value and all(isinstance(r, list) for r in value) and len(value) == 3 \
            and all(len(r) == 3 for r in value):
        return matrix3(value, "rotation", path, camera)
    return rotation_from_rodrigues(vector(value, "rotation", (3,), path, camera))


def load(path: Path) -> Rig:
    data = read_toml(path)
    tables = _camera_tables(data)
    if not tables:
        raise InputError("no Caliscope cameras found (expected [cameras.0], [cameras.1], ... tables)", path=path,
                         fix="give Caliscope's camera_array.toml from the project folder")
    cameras = []
    for cam_id, t in tables:
        name = f"cam_{cam_id}"
        if t.get("ignore", False) is True:
            continue
        if t.get("fisheye", False) is True:
            raise InputError("fisheye camera model is not supported (fisheye = true)", path=path, camera=name,
                             fix="calibrate this camera with Caliscope's standard (pinhole) model")
        missing_pose = [k for k in ("rotation", "translation") if k not in t]
        if missing_pose:
            raise InputError(f"camera has no extrinsics (missing {', '.join(missing_pose)})", path=path,
                             camera=name, fix="run Caliscope's extrinsic calibration, or set ignore = true "
                                              "for this camera")
        require(t, ("size", "matrix", "distortions"), path, name)
        width, height = image_size(t["size"], "size", path, name)
        cameras.append(Camera(name=name, width=width, height=height,
                              K=matrix3(t["matrix"], "matrix", path, name),
                              dist=vector(t["distortions"], "distortions", DIST_SIZES, path, name),
                              R=_rotation(t["rotation"], path, name),
                              t=vector(t["translation"], "translation", (3,), path, name)))
    if not cameras:
        raise InputError("every camera is marked ignore = true", path=path,
                         fix="set ignore = false for the cameras to use")
    return Rig(cameras, source=str(path))
