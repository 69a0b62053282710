"""Load and save rig calibrations in the formats other tools write.

    load_rig(path, format=None, units="m", image_size=None) -> Rig
    save_rig(rig, path, format=None) -> Path

Formats: "anipose" (Anipose / aniposelib / Pose2Sim calibration.toml), "opencv" (OpenCV
FileStorage .yaml/.yml/.xml), "colmap" (COLMAP text model folder), "caliscope" (Caliscope
camera_array.toml, read only). Every loaded rig is in metres and validated.
"""
from __future__ import annotations

import os
from pathlib import Path

from .camera import Rig
from ..errors import InputError
from .rig_formats import anipose, caliscope, colmap_text, opencv_storage
from .rig_formats.fields import read_toml

FORMATS = ("anipose", "opencv", "colmap", "caliscope")
WRITABLE = ("anipose", "opencv", "colmap")
UNITS = {"m": 1.0, "cm": 0.01, "mm": 0.001, "in": 0.0254}
OPENCV_SUFFIXES = (".yaml", ".yml", ".xml")


def _check_format(format, path) -> str | None:
    if format is None:
        return None
    f = str(format).lower()
    if f not in FORMATS:
        raise InputError(f"unknown calibration format {format!r}", path=path,
                         fix="use one of " + ", ".join(repr(x) for x in FORMATS) + ", or leave it out to infer it")
    return f


def _infer_format(path: Path) -> str:
    if path.is_dir():
        if (path / "cameras.txt").is_file() and (path / "images.txt").is_file():
            return "colmap"
        if (path / "cameras.bin").is_file():
            raise InputError("the folder holds a binary COLMAP model", path=path,
                             fix="convert it: colmap model_converter --input_path <folder> --output_path "
                                 "<folder> --output_type TXT")
        raise InputError("the folder is not a COLMAP text model (no cameras.txt + images.txt)", path=path,
                         fix="give a calibration file (.toml, .yaml, .yml, .xml) or a COLMAP text model folder")
    suffix = path.suffix.lower()
    if path.name.lower() in ("cameras.txt", "images.txt"):
        return "colmap"
    if suffix in OPENCV_SUFFIXES:
        return "opencv"
    if suffix == ".toml":
        data = read_toml(path)
        if caliscope.looks_like(data):
            return "caliscope"
        if anipose.looks_like(data) or anipose.camera_tables(data):
            return "anipose"
        tables = ", ".join(f"[{k}]" for k, v in data.items() if isinstance(v, dict)) or "none"
        raise InputError(f"no camera tables found in the TOML (tables: {tables})", path=path,
                         fix="give an Anipose/Pose2Sim calibration.toml ([cam_0] ... with matrix, distortions, "
                             "rotation, translation) or Caliscope's camera_array.toml")
    raise InputError(f"cannot tell the calibration format from the name {path.name!r}", path=path,
                     fix="pass format= one of " + ", ".join(repr(x) for x in FORMATS))


def _units_factor(units, path) -> float:
    if units not in UNITS:
        raise InputError(f"unknown translation unit {units!r}", path=path,
                         fix="use units= one of " + ", ".join(repr(u) for u in UNITS))
    return UNITS[units]


def _image_size(image_size, path):
    if image_size is None:
        return None
    try:
        w, h = image_size
        if int(w) != w or int(h) != h or w <= 0 or h <= 0:
            raise ValueError
        return int(w), int(h)
    except (TypeError, ValueError):
        raise InputError(f"image_size must be (width, height) in whole positive pixels, got {image_size!r}",
                         path=path, fix="pass image_size=(1920, 1080) for example") from None


def _check_readable(path: Path, fmt: str | None) -> None:
    if not path.exists():
        hint = f" (the folder {path.parent} does not exist either)" if not path.parent.exists() else ""
        raise InputError(f"file not found{hint}", path=path, fix="check the path to the calibration file")
    targets = [path]
    if path.is_dir():
        targets = [path / "cameras.txt", path / "images.txt"] if fmt in (None, "colmap") else []
        if fmt not in (None, "colmap"):
            raise InputError(f"a folder was given but format {fmt!r} is a single file", path=path,
                             fix="give the calibration file itself")
    for t in targets:
        if t.exists() and not os.access(t, os.R_OK):
            raise InputError("the file is not readable (permission denied)", path=t,
                             fix="fix the file's permissions or copy it somewhere readable")


def load_rig(path, format: str | None = None, units: str = "m", image_size=None) -> Rig:
    """Read a rig calibration; translations are converted from ``units`` to metres.

    ``image_size`` (width, height) is used for every camera when the file does not give
    one (OpenCV stereo files). The rig is validated before it is returned."""
    path = Path(path).expanduser()
    fmt = _check_format(format, path)
    factor = _units_factor(units, path)
    size = _image_size(image_size, path)
    _check_readable(path, fmt)
    if fmt is None:
        fmt = _infer_format(path)
    if fmt == "anipose":
        rig = anipose.load(path, units=units)
    elif fmt == "caliscope":
        rig = caliscope.load(path)
    elif fmt == "opencv":
        rig = opencv_storage.load(path, image_size=size)
    else:
        rig = colmap_text.load(path)
    if factor != 1.0:
        rig = Rig([c.copy(t=c.t * factor) for c in rig.cameras], source=rig.source)
    rig.validate()
    return rig


def _infer_save_format(path: Path) -> str:
    suffix = path.suffix.lower()
    if suffix == ".toml":
        return "anipose"
    if suffix in OPENCV_SUFFIXES:
        return "opencv"
    if path.is_dir() or suffix == "" or path.name.lower() in ("cameras.txt", "images.txt"):
        return "colmap"
    raise InputError(f"cannot tell the format to write from the name {path.name!r}", path=path,
                     fix="use .toml (anipose), .yaml/.yml/.xml (opencv), a folder (colmap), or pass format=")


def save_rig(rig: Rig, path, format: str | None = None) -> Path:
    """Write the rig (in metres) and return the path written (the folder for COLMAP)."""
    path = Path(path).expanduser()
    fmt = _check_format(format, path) or _infer_save_format(path)
    if fmt not in WRITABLE:
        raise InputError(f"format {fmt!r} is read only", path=path,
                         fix="write the rig as 'anipose' (which Caliscope can also export), 'opencv' or 'colmap'")
    rig.validate()
    if fmt == "opencv" and path.suffix.lower() not in OPENCV_SUFFIXES:
        raise InputError(f"an OpenCV FileStorage file must end in {', '.join(OPENCV_SUFFIXES)}", path=path,
                         fix="name the file e.g. rig.yaml or rig.xml")
    if fmt != "colmap":
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            raise InputError(f"cannot create the folder: {e.strerror or e}", path=path.parent,
                             fix="choose a folder you can write to") from e
    if fmt == "anipose":
        return anipose.save(rig, path)
    if fmt == "opencv":
        return opencv_storage.save(rig, path)
    return colmap_text.save(rig, path)
