"""OpenEXR footage through OpenCV, and what floating-point frames become.

OpenCV's wheels carry the OpenEXR codec but keep it off unless the environment variable
OPENCV_IO_ENABLE_OPENEXR is true (opencv/opencv#21326). OpenCV 4.11 reads that switch once per
process, at the first EXR it encodes or decodes (importing cv2 does not read it), and keeps the
answer: a process that touched an EXR before the switch was on cannot read EXR at all.
So the package turns it on unless the user set it, first thing in its __init__.py (the same
as `enable()`, which importing this module also runs), and every entry loads that file before
anything else: the command line, Blender's add-on, scripts/blend_take.py, the spawned workers
of core.runtime (core/runtime/worker_bootstrap.py; they inherit the environment too), a Dask
worker unpickling a task. Where the codec is off anyway (the user set the switch to something
else than 1 or true, or other code in the process, e.g. another Blender add-on, read an EXR
through OpenCV before ChuteScope was loaded), reading a frame raises InputError naming the file
and the reason.

EXR holds scene-linear half or float samples, grey (one Y channel) or colour (RGB, alpha
dropped); OpenCV returns both widths as float32. Floating-point frames (EXR, float TIFF) are
read as float32 with 1.0 at full scale, the scale 16-bit footage has at 65535: samples above 1
are clipped to 1 (an integer camera's saturation), negative ones and NaN to 0. Every analysis
step then reads them as it reads 16-bit footage (FrameSource.full_scale is 1.0)."""
from __future__ import annotations

import os
from pathlib import Path

ENV = "OPENCV_IO_ENABLE_OPENEXR"
SUFFIX = ".exr"
ON_VALUES = ("1", "true", "True", "TRUE")      # what OpenCV takes for on; other values than its off ones raise


def enable() -> None:
    """Turn OpenCV's OpenEXR codec on for this process and its children, unless the user set
    the switch. Must run before anything in the process reads or writes an EXR through OpenCV."""
    os.environ.setdefault(ENV, "1")


def is_exr(path: str | Path) -> bool:
    return Path(path).suffix.lower() == SUFFIX


def codec_off_reason() -> str:
    """Why OpenCV's EXR codec is off in this process, in words for an error."""
    value = os.environ.get(ENV)
    if value is not None and value not in ON_VALUES:
        return f"{ENV} is {value!r}, which OpenCV does not take for on ({' or '.join(ON_VALUES[:2])})"
    return (f"something in this process read or wrote an EXR through OpenCV before {ENV} was set "
            f"(OpenCV reads the switch once, at its first EXR)")


def unit_float(frame):
    """A floating-point frame as float32 in 0..1: above 1 clipped to 1, negative and NaN to 0."""
    import numpy as np

    out = np.nan_to_num(np.asarray(frame, dtype=np.float32), nan=0.0, posinf=1.0, neginf=0.0)
    return np.clip(out, 0.0, 1.0, out=out)


def codec_is_off(error: Exception) -> bool:
    """Whether an OpenCV error is its EXR codec refusing to run (off, or the switch unreadable)."""
    return "OpenEXR codec is disabled" in str(error) or ENV in str(error)


enable()
