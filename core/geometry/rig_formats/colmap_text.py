"""COLMAP text model: cameras.txt + images.txt (+ an empty points3D.txt when writing).

cameras.txt: ``CAMERA_ID MODEL WIDTH HEIGHT PARAMS[]``; read models SIMPLE_PINHOLE, PINHOLE,
SIMPLE_RADIAL, RADIAL, OPENCV, FULL_OPENCV; written as OPENCV when k3..k6 are all zero,
else FULL_OPENCV. images.txt: ``IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME`` followed by
one POINTS2D line (possibly empty). Lines starting with # are comments.

Conventions:
 * The pose (quaternion QW QX QY QZ, T) is world-to-camera, like ours: x_cam = R X + t.
 * COLMAP puts the centre of the first pixel at (0.5, 0.5), OpenCV at (0, 0), so
   cx_colmap = cx_opencv + 0.5 and cy_colmap = cy_opencv + 0.5 (converted both ways).
 * One image per camera: camera name = NAME's first folder when NAME has one
   ("cam1/frame_0001.png" -> "cam1"), else NAME without an image file extension
   ("cam1.png" -> "cam1"; a name such as "GoPro.A" is kept whole). Written NAME = camera name.
 * COLMAP models have no skew: a camera matrix with K[0,1] != 0 cannot be written.
"""
from __future__ import annotations

from pathlib import Path, PurePosixPath

import numpy as np

from ..camera import Camera, Rig
from ...errors import InputError
from ..rotation import quaternion_from_rotation, rotation_from_quaternion

PIXEL_CENTRE = 0.5  # COLMAP pixel (0,0) spans [0,1); its centre is 0.5
N_PARAMS = {"SIMPLE_PINHOLE": 3, "PINHOLE": 4, "SIMPLE_RADIAL": 4, "RADIAL": 5, "OPENCV": 8, "FULL_OPENCV": 12}
IMAGE_SUFFIXES = {".png", ".jpg", ".jpeg", ".tif", ".tiff", ".bmp", ".exr", ".webp", ".ppm", ".pgm", ".pnm",
                  ".gif", ".heic", ".dng", ".cr2", ".nef", ".arw", ".jp2"}


def model_folder(path: Path) -> Path:
    path = Path(path)
    return path.parent if path.is_file() or path.suffix.lower() == ".txt" else path


# ---- reading -------------------------------------------------------------------------------
def _lines(path: Path) -> list[str]:
    try:
        return path.read_text(encoding="utf-8").splitlines()
    except UnicodeDecodeError as e:
        raise InputError(f"not a text file (byte {e.start} is not UTF-8)", path=path,
                         fix="give COLMAP's text model (colmap model_converter --output_type TXT)") from e
    except OSError as e:
        raise InputError(f"cannot read the file: {e.strerror or e}", path=path,
                         fix="check that the file exists and is readable") from e


def _floats(tokens, path, lineno, camera=None, what="value") -> list[float]:
    try:
        return [float(t) for t in tokens]
    except ValueError:
        raise InputError(f"line {lineno}: {what} {' '.join(tokens)!r} is not a list of numbers", path=path,
                         camera=camera, fix="fix or re-export the COLMAP text model") from None


def _int(token, path, lineno, what) -> int:
    try:
        return int(token)
    except ValueError:
        raise InputError(f"line {lineno}: {what} {token!r} is not an integer", path=path,
                         fix="fix or re-export the COLMAP text model") from None


def _read_cameras(path: Path) -> dict[int, tuple]:
    cams = {}
    for lineno, raw in enumerate(_lines(path), start=1):
        line = raw.strip()
        if not line or line.startswith("#"):
            continue
        tok = line.split()
        if len(tok) < 4:
            raise InputError(f"line {lineno}: expected CAMERA_ID MODEL WIDTH HEIGHT PARAMS[], got {line!r}",
                             path=path, fix="fix or re-export the COLMAP text model")
        cid = _int(tok[0], path, lineno, "CAMERA_ID")
        model = tok[1].upper()
        if model not in N_PARAMS:
            raise InputError(f"line {lineno}: camera {cid} uses COLMAP model {tok[1]}, which is not supported",
                             path=path, fix="use one of " + ", ".join(N_PARAMS) + " (fisheye models are not "
                                            "supported); re-run COLMAP with --ImageReader.camera_model OPENCV")
        width = _int(tok[2], path, lineno, "WIDTH")
        height = _int(tok[3], path, lineno, "HEIGHT")
        params = _floats(tok[4:], path, lineno, what="PARAMS")
        if len(params) != N_PARAMS[model]:
            raise InputError(f"line {lineno}: camera {cid} ({model}) has {len(params)} parameters, "
                             f"expected {N_PARAMS[model]}", path=path, fix="fix or re-export the COLMAP text model")
        if cid in cams:
            raise InputError(f"line {lineno}: CAMERA_ID {cid} appears twice", path=path,
                             fix="give every camera its own CAMERA_ID")
        cams[cid] = (model, width, height, params)
    return cams


def _intrinsics(model: str, params: list[float]) -> tuple[np.ndarray, np.ndarray]:
    p = params
    if model == "SIMPLE_PINHOLE":
        f, cx, cy = p; fx = fy = f; dist = np.zeros(5)
    elif model == "PINHOLE":
        fx, fy, cx, cy = p; dist = np.zeros(5)
    elif model == "SIMPLE_RADIAL":
        f, cx, cy, k = p; fx = fy = f; dist = np.array([k, 0, 0, 0, 0.0])
    elif model == "RADIAL":
        f, cx, cy, k1, k2 = p; fx = fy = f; dist = np.array([k1, k2, 0, 0, 0.0])
    elif model == "OPENCV":
        fx, fy, cx, cy = p[:4]; dist = np.array(p[4:8])
    else:  # FULL_OPENCV: k1 k2 p1 p2 k3 k4 k5 k6
        fx, fy, cx, cy = p[:4]; d = np.array(p[4:12])
        dist = d if np.any(d[5:] != 0) else d[:5]
    K = np.array([[fx, 0.0, cx - PIXEL_CENTRE], [0.0, fy, cy - PIXEL_CENTRE], [0.0, 0.0, 1.0]])
    return K, dist


def camera_name(image_name: str) -> str:
    parts = PurePosixPath(image_name.replace("\\", "/")).parts
    if len(parts) > 1:
        return parts[0]
    p = PurePosixPath(image_name)
    return p.stem if p.suffix.lower() in IMAGE_SUFFIXES else image_name


def load(path: Path) -> Rig:
    folder = model_folder(path)
    cam_file, img_file = folder / "cameras.txt", folder / "images.txt"
    for f in (cam_file, img_file):
        if not f.is_file():
            raise InputError(f"COLMAP text model lacks {f.name}", path=f,
                             fix="give a folder with cameras.txt and images.txt (convert a binary model with "
                                 "colmap model_converter --output_type TXT)")
    intr = _read_cameras(cam_file)
    lines = _lines(img_file)
    cameras: list[Camera] = []
    seen: dict[str, str] = {}
    i = 0
    while i < len(lines):
        line = lines[i].strip()
        lineno = i + 1
        i += 1
        if not line or line.startswith("#"):
            continue
        i += 1  # the POINTS2D line that follows every image line (may be empty)
        tok = line.split()
        if len(tok) < 10:
            raise InputError(f"line {lineno}: expected IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME, got {line!r}",
                             path=img_file, fix="fix or re-export the COLMAP text model")
        name_in_file = " ".join(tok[9:])
        name = camera_name(name_in_file)
        pose = _floats(tok[1:8], img_file, lineno, camera=name, what="pose")
        cid = _int(tok[8], img_file, lineno, "CAMERA_ID")
        if cid not in intr:
            raise InputError(f"line {lineno}: image {name_in_file!r} refers to CAMERA_ID {cid}, "
                             f"which cameras.txt does not define", path=img_file, camera=name,
                             fix="give cameras.txt and images.txt of the same model")
        if name in seen:
            raise InputError(f"images {seen[name]!r} and {name_in_file!r} both give camera {name!r}; a rig needs "
                             f"exactly one image per camera", path=img_file, camera=name,
                             fix="keep one image per camera in images.txt (e.g. one frame of a rig "
                                 "reconstruction), named <camera>/<frame> or <camera>.png")
        seen[name] = name_in_file
        model, width, height, params = intr[cid]
        K, dist = _intrinsics(model, params)
        cameras.append(Camera(name=name, width=width, height=height, K=K, dist=dist,
                              R=rotation_from_quaternion(*pose[:4]), t=np.array(pose[4:7])))
    if not cameras:
        raise InputError("images.txt lists no images, so no camera has a pose", path=img_file,
                         fix="give a COLMAP model with one registered image per camera")
    return Rig(cameras, source=str(folder))


# ---- writing -------------------------------------------------------------------------------
def _num(x) -> str:
    return repr(float(x))


def save(rig: Rig, path: Path) -> Path:
    folder = model_folder(path)
    for cam in rig.cameras:
        if cam.skew != 0:
            raise InputError(f"camera matrix has skew K[0,1] = {cam.skew}, which COLMAP cannot store",
                             path=folder, camera=cam.name, fix="write this rig as anipose or opencv instead")
        if not cam.name or any(c.isspace() for c in cam.name) or "/" in cam.name or "\\" in cam.name \
                or camera_name(cam.name) != cam.name:
            raise InputError(f"camera name {cam.name!r} would not survive as a COLMAP image NAME", path=folder,
                             camera=cam.name, fix="rename the camera without spaces, slashes or an image "
                                                  "file extension")
    cam_lines = ["# Camera list with one line of data per camera:",
                 "#   CAMERA_ID, MODEL, WIDTH, HEIGHT, PARAMS[]",
                 "# Written by ChuteScope; principal points in COLMAP's convention (pixel centres at +0.5)",
                 f"# Number of cameras: {len(rig)}"]
    img_lines = ["# Image list with two lines of data per image:",
                 "#   IMAGE_ID, QW, QX, QY, QZ, TX, TY, TZ, CAMERA_ID, NAME",
                 "#   POINTS2D[] as (X, Y, POINT3D_ID)",
                 f"# Number of images: {len(rig)}, mean observations per image: 0"]
    for i, cam in enumerate(rig.cameras, start=1):
        d = cam.dist8
        model = "OPENCV" if not np.any(d[4:] != 0) else "FULL_OPENCV"
        params = [cam.fx, cam.fy, cam.cx + PIXEL_CENTRE, cam.cy + PIXEL_CENTRE]
        params += list(d[:4]) if model == "OPENCV" else list(d)
        cam_lines.append(" ".join([str(i), model, str(cam.width), str(cam.height)] + [_num(p) for p in params]))
        q = quaternion_from_rotation(cam.R)
        img_lines.append(" ".join([str(i)] + [_num(v) for v in q] + [_num(v) for v in cam.t] + [str(i), cam.name]))
        img_lines.append("")
    pts_lines = ["# 3D point list with one line of data per point:",
                 "#   POINT3D_ID, X, Y, Z, R, G, B, ERROR, TRACK[] as (IMAGE_ID, POINT2D_IDX)",
                 "# Number of points: 0, mean track length: 0"]
    try:
        folder.mkdir(parents=True, exist_ok=True)
        (folder / "cameras.txt").write_text("\n".join(cam_lines) + "\n", encoding="utf-8")
        (folder / "images.txt").write_text("\n".join(img_lines) + "\n", encoding="utf-8")
        (folder / "points3D.txt").write_text("\n".join(pts_lines) + "\n", encoding="utf-8")
    except OSError as e:
        raise InputError(f"cannot write the COLMAP model: {e.strerror or e}", path=folder,
                         fix="choose a folder you can write to") from e
    return folder
