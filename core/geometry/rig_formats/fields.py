"""Reading calibration fields: TOML parsing and checked numbers, matrices and sizes."""
from __future__ import annotations

import tomllib
from pathlib import Path

import numpy as np

from ...errors import InputError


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


def require(table: dict, keys, path, camera) -> None:
    missing = [k for k in keys if k not in table]
    if missing:
        raise InputError(f"missing key{'s' if len(missing) > 1 else ''} {', '.join(repr(k) for k in missing)}",
                         path=path, camera=camera,
                         fix="re-export the calibration; each camera needs " + ", ".join(keys))
