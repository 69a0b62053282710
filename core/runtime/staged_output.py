"""Write a whole output folder or nothing: build it in a hidden sibling, then rename it."""
from __future__ import annotations

import os
import shutil
import tempfile
from pathlib import Path
from typing import Callable, TypeVar

from ..errors import InputError

T = TypeVar("T")


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def check_new_folder(out: Path, what: str) -> None:
    """Refuse an existing non-empty folder, or a path that is a file."""
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise InputError("the output folder exists and is not empty" if out.is_dir() else
                         "the output path exists and is not a folder", path=out,
                         fix=f"choose a new folder ({what} is never written over other files)")


def write_folder(out_dir: str | Path, write: Callable[[Path], T]) -> T:
    """Run write(staging_folder); on success the staging folder becomes out_dir (which must be
    absent or empty), on any failure it is removed and out_dir is left as it was."""
    out = Path(out_dir).expanduser()
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", suffix=".partial", dir=out.parent))
        os.chmod(tmp, 0o777 & ~_umask())   # mkdtemp makes it private; the result is an ordinary folder
    except OSError as e:
        raise InputError(f"cannot create the output folder: {e.strerror or e}", path=out,
                         fix="choose a folder you can write to") from e
    try:
        result = write(tmp)
        if out.exists():
            out.rmdir()
        os.rename(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return result
