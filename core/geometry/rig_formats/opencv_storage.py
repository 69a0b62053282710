"""OpenCV FileStorage calibrations (YAML or XML), read and written with cv2.FileStorage.

Two layouts are read:

(a) stereo tools (OpenCV's stereo_calib sample and the many scripts modelled on it)::

        M1, D1, M2, D2      camera matrices and distortion of cameras 1 and 2
        R, T                camera 2 relative to camera 1 (x_2 = R x_1 + T); R may be 3x3 or
                            a Rodrigues vector
        imageSize | image_size (w, h)  or  image_width + image_height     (optional)
        camera_names        optional sequence of two names (default "cam1", "cam2")

    Camera 1 is the world frame (R = I, t = 0). Without an image size in the file the
    ``image_size`` argument is used.

(b) per camera (what ChuteScope writes)::

        camera_names: [ A, B, ... ]      order of the cameras
        A: { K: 3x3, D: 1xN (N = 4, 5, 8), R: 3x3 or 3x1 Rodrigues, T: 3x1, image_size: [w, h] }
        B: { ... }

R, T are world-to-camera (x_cam = R X + T). FileStorage writes doubles with 17 significant
digits ("%.17g"), so a write/read round trip is exact.
"""
from __future__ import annotations

import re
from pathlib import Path

import cv2
import numpy as np

from ..camera import Camera, Rig
from ...errors import InputError
from ..rotation import rotation_from_rodrigues

DIST_SIZES = (4, 5, 8)
_KEY = re.compile(r"^[A-Za-z_][A-Za-z0-9_-]*$")  # what FileStorage accepts as a node name (YAML and XML)


# ---- reading helpers -----------------------------------------------------------------------
def _cv_reason(e: BaseException) -> str:
    """The useful part of a cv2.error message ("...error: (-212:Parsing error) ... 'file(4): ...'")."""
    err = e.__cause__ if e.__cause__ is not None else e
    text = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
    m = re.search(r"error: \(-?\d+:([^)]*)\)\s*(.*)", text)
    return f"{m.group(1)}: {m.group(2)}" if m else text


def _open(path: Path) -> cv2.FileStorage:
    def corrupt(reason: str):
        return InputError(f"not a readable OpenCV FileStorage file ({reason})", path=path,
                          fix="re-export it with cv2.FileStorage (YAML starting with %YAML:1.0, or XML)")

    try:
        fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
        if fs.isOpened():
            return fs
        first_error = "OpenCV could not open it"
    except (cv2.error, SystemError) as e:  # cv2 wraps its error in SystemError from the constructor
        first_error = _cv_reason(e)
    # OpenCV insists on the "%YAML:1.0" header; plain YAML (e.g. hand-written) is read by
    # giving it one.
    if path.suffix.lower() in (".yaml", ".yml"):
        try:
            text = path.read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError) as e:
            raise corrupt(str(e)) from e
        if text.strip() and not text.lstrip().startswith("%YAML"):
            header = "%YAML:1.0\n" + ("" if text.lstrip().startswith("---") else "---\n")
            try:
                fs = cv2.FileStorage(header + text, cv2.FILE_STORAGE_READ | cv2.FILE_STORAGE_MEMORY)
                if fs.isOpened():
                    return fs
            except (cv2.error, SystemError) as e:
                first_error = _cv_reason(e)
    if path.stat().st_size == 0:
        first_error = "the file is empty"
    raise corrupt(first_error)


def _numbers(node) -> np.ndarray | None:
    """A numeric node (opencv-matrix, sequence, nested sequence or scalar) as an array."""
    if node is None or node.empty() or node.isNone():
        return None
    if node.isMap():
        try:
            m = node.mat()
        except cv2.error:
            return None
        return None if m is None else np.asarray(m, dtype=float)
    if node.isSeq():
        items = [node.at(i) for i in range(node.size())]
        if items and all(n.isSeq() for n in items):
            rows = [_numbers(n) for n in items]
            if any(r is None for r in rows) or len({r.size for r in rows}) != 1:
                return None
            return np.stack([r.ravel() for r in rows])
        if all(n.isReal() or n.isInt() for n in items):
            return np.array([n.real() for n in items], dtype=float)
        return None
    if node.isReal() or node.isInt():
        return np.array([node.real()])
    return None


def _get(parent, key: str):
    if parent is None or not parent.isMap():
        return None
    node = parent.getNode(key)
    return None if node.empty() or node.isNone() else node


class _Reader:
    def __init__(self, path: Path, image_size):
        self.path = path
        self.image_size = image_size

    def numbers(self, parent, key: str, camera: str | None, where: str = "") -> np.ndarray:
        node = _get(parent, key)
        if node is None:
            raise InputError(f"missing node '{where}{key}'", path=self.path, camera=camera,
                             fix=f"add {where}{key} to the file (see core/geometry/rig_formats/opencv_storage.py)")
        a = _numbers(node)
        if a is None:
            raise InputError(f"node '{where}{key}' is not a numeric matrix or list", path=self.path, camera=camera,
                             fix=f"write {where}{key} with cv2.FileStorage.write(name, numpy_array)")
        return a

    def matrix3(self, parent, key, camera, where="") -> np.ndarray:
        a = self.numbers(parent, key, camera, where)
        if a.shape != (3, 3):
            raise InputError(f"node '{where}{key}' must be a 3x3 matrix, got shape {a.shape}", path=self.path,
                             camera=camera, fix="give the 3x3 camera matrix")
        return a

    def vector(self, parent, key, sizes, camera, where="") -> np.ndarray:
        a = self.numbers(parent, key, camera, where)
        if a.ndim > 2 or (a.ndim == 2 and 1 not in a.shape) or a.size not in sizes:
            want = " or ".join(str(s) for s in sizes)
            raise InputError(f"node '{where}{key}' must hold {want} numbers, got shape {a.shape}", path=self.path,
                             camera=camera, fix=f"give {where}{key} as a 1xN or Nx1 matrix with N = {want}")
        return a.ravel()

    def rotation(self, parent, key, camera, where="") -> np.ndarray:
        a = self.numbers(parent, key, camera, where)
        if a.shape == (3, 3):
            return a
        if a.size == 3 and a.ndim <= 2 and (a.ndim < 2 or 1 in a.shape):
            return rotation_from_rodrigues(a.ravel())
        raise InputError(f"node '{where}{key}' must be a 3x3 rotation matrix or a 3-element Rodrigues vector, "
                         f"got shape {a.shape}", path=self.path, camera=camera,
                         fix="give the world-to-camera rotation")

    def size(self, parent, camera, where="", keys=("image_size", "imageSize")) -> tuple[int, int]:
        a = None
        for key in keys:
            if _get(parent, key) is not None:
                a = self.vector(parent, key, (2,), camera, where)
                break
        if a is None and _get(parent, "image_width") is not None and _get(parent, "image_height") is not None:
            a = np.array([self.vector(parent, "image_width", (1,), camera, where)[0],
                          self.vector(parent, "image_height", (1,), camera, where)[0]])
        if a is None:
            if self.image_size is None:
                raise InputError("image size is missing (no image_size, imageSize or image_width/image_height "
                                 "node)", path=self.path, camera=camera,
                                 fix="pass image_size=(width, height) to load_rig, or add "
                                     "image_size: [width, height] to the file")
            return self.image_size
        if not np.all(np.isfinite(a)) or np.any(a != np.round(a)):
            raise InputError(f"image size must be whole pixels, got {a.tolist()}", path=self.path, camera=camera,
                             fix="give image_size: [width, height]")
        return int(a[0]), int(a[1])

    def names(self, root) -> list[str] | None:
        node = _get(root, "camera_names")
        if node is None:
            return None
        if not node.isSeq():
            items = [node] if node.isString() else []
        else:
            items = [node.at(i) for i in range(node.size())]
        if not items or not all(n.isString() for n in items):
            raise InputError("'camera_names' must be a sequence of strings", path=self.path,
                             fix='write camera_names: [ "A", "B" ]')
        return [n.string() for n in items]


# ---- read ----------------------------------------------------------------------------------
def load(path: Path, image_size: tuple[int, int] | None = None) -> Rig:
    fs = _open(path)
    try:
        root = fs.root()
        rd = _Reader(path, image_size)
        names = rd.names(root)
        keys = list(root.keys()) if root.isMap() else []
        per_camera = names is not None and all(_get(root, n) is not None and _get(root, n).isMap()
                                               for n in names)
        if per_camera or (names is not None and "M1" not in keys):
            cameras = [_camera_node(rd, root, n) for n in names]
        elif "M1" in keys:
            cameras = _stereo(rd, root, names)
        else:
            raise InputError(f"neither a stereo calibration (M1 D1 M2 D2 R T) nor a per-camera one "
                             f"(camera_names + one node per camera); top-level nodes: {', '.join(keys) or 'none'}",
                             path=path, fix="give a calibration written by cv2.stereoCalibrate tools or by ChuteScope")
    finally:
        fs.release()
    return Rig(cameras, source=str(path))


def _camera_node(rd: _Reader, root, name: str) -> Camera:
    node = _get(root, name)
    if node is None or not node.isMap():
        raise InputError(f"camera_names lists {name!r} but there is no map node '{name}'", path=rd.path,
                         camera=name, fix=f"add a node {name}: {{ K, D, R, T, image_size }} or remove the name")
    where = f"{name}/"
    width, height = rd.size(node, name, where)
    return Camera(name=name, width=width, height=height,
                  K=rd.matrix3(node, "K", name, where),
                  dist=rd.vector(node, "D", DIST_SIZES, name, where),
                  R=rd.rotation(node, "R", name, where),
                  t=rd.vector(node, "T", (3,), name, where))


def _stereo(rd: _Reader, root, names) -> list[Camera]:
    names = names or ["cam1", "cam2"]
    if len(names) != 2:
        raise InputError(f"a stereo calibration has two cameras but camera_names lists {len(names)}",
                         path=rd.path, fix="give exactly two camera_names")
    missing = [k for k in ("M1", "D1", "M2", "D2", "R", "T") if _get(root, k) is None]
    if missing:
        hint = " (OpenCV's stereo_calib sample writes R and T to extrinsics.yml, M1..D2 to intrinsics.yml: " \
               "merge the two files)" if set(missing) <= {"R", "T"} else ""
        raise InputError(f"stereo calibration lacks node{'s' if len(missing) > 1 else ''} {', '.join(missing)}",
                         path=rd.path, fix="give M1 D1 M2 D2 R T in one file" + hint)
    width, height = rd.size(root, None)
    first = Camera(name=names[0], width=width, height=height, K=rd.matrix3(root, "M1", names[0]),
                   dist=rd.vector(root, "D1", DIST_SIZES, names[0]), R=np.eye(3), t=np.zeros(3))
    second = Camera(name=names[1], width=width, height=height, K=rd.matrix3(root, "M2", names[1]),
                    dist=rd.vector(root, "D2", DIST_SIZES, names[1]), R=rd.rotation(root, "R", names[1]),
                    t=rd.vector(root, "T", (3,), names[1]))
    return [first, second]


# ---- write ---------------------------------------------------------------------------------
def save(rig: Rig, path: Path) -> Path:
    """Write layout (b); YAML or XML by the file's extension. Translations in metres."""
    for cam in rig.cameras:
        if not _KEY.match(cam.name) or cam.name == "camera_names":
            raise InputError(f"camera name {cam.name!r} cannot be an OpenCV FileStorage node name", path=path,
                             camera=cam.name,
                             fix="rename the camera to letters, digits, '_' and '-', starting with a letter or '_'")
    try:
        fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
        if not fs.isOpened():
            raise InputError("OpenCV could not open the file for writing", path=path,
                             fix="choose a folder you can write to and a .yaml, .yml or .xml name")
    except (cv2.error, SystemError) as e:
        raise InputError(f"OpenCV could not open the file for writing ({_cv_reason(e)})", path=path,
                         fix="choose a folder you can write to and a .yaml, .yml or .xml name") from e
    try:
        fs.writeComment("ChuteScope rig: x_cam = R X + T (world to camera), T in metres, "
                        "pixel centres at integer coordinates")
        fs.startWriteStruct("camera_names", cv2.FILE_NODE_SEQ)
        for cam in rig.cameras:
            fs.write("", cam.name)
        fs.endWriteStruct()
        for cam in rig.cameras:
            dist = cam.dist if cam.dist.size else np.zeros(5)
            fs.startWriteStruct(cam.name, cv2.FILE_NODE_MAP)
            fs.write("K", np.asarray(cam.K, dtype=np.float64))
            fs.write("D", np.asarray(dist, dtype=np.float64).reshape(1, -1))
            fs.write("R", np.asarray(cam.R, dtype=np.float64))
            fs.write("T", np.asarray(cam.t, dtype=np.float64).reshape(3, 1))
            fs.startWriteStruct("image_size", cv2.FILE_NODE_SEQ | cv2.FILE_NODE_FLOW)
            fs.write("", int(cam.width))
            fs.write("", int(cam.height))
            fs.endWriteStruct()
            fs.endWriteStruct()
    finally:
        fs.release()
    return Path(path)
