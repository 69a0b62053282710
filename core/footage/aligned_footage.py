"""Footage laid out by synchronized frame set, for viewers that number frames consecutively.

Blender plays a clip frame after frame; a camera that dropped a frame would slide out of
step with the others from then on. So each camera gets a folder whose file number k is the
camera's frame of set k: a link to the original file (nothing is copied for image
sequences), a decoded frame for videos that need re-timing (and an 8-bit display frame for
data that fills only part of its sample type, e.g. 12-bit in 16-bit PNG), or a grey "missing" card where
the time base has no frame for the camera. A video whose frames map to sets by a constant
shift is used as it is.
"""
from __future__ import annotations

import os
import shutil
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .frames import ImageSequenceSource, VideoSource
from .take import Take


@dataclass
class AlignedFootage:
    camera: str
    path: Path          # video file, or the first file of the per-set sequence
    kind: str           # "video" (original, shifted) or "sequence"
    first_set_frame: int  # Blender frame_start of the clip, relative to set 0
    n_missing: int
    n_frames: int


def _missing_card(width: int, height: int, dtype, channels: int) -> np.ndarray:
    import cv2

    if np.issubdtype(dtype, np.floating):          # EXR: full scale 1.0
        fill, ink = 0.25, 0.5
    else:
        peak = 65535 if dtype == np.uint16 else 255
        fill, ink = peak // 4, peak // 2
    shape = (height, width) if channels == 1 else (height, width, channels)
    card = np.full(shape, fill, dtype=dtype)
    scale = max(width, height) / 640
    cv2.putText(card, "MISSING", (int(width * 0.25), int(height * 0.55)), cv2.FONT_HERSHEY_SIMPLEX,
                2 * scale, (ink,) * max(1, channels), max(1, int(3 * scale)))
    return card


def display_frame(frame: np.ndarray, full_scale: float) -> np.ndarray:
    """8-bit frame for display, full scale at 255."""
    return np.clip(frame.astype(np.float32) * np.float32(255.0 / full_scale) + 0.5, 0, 255).astype(np.uint8)


def _link(src: Path, dst: Path, target: Path | None = None) -> None:
    """Link dst to `target` (default src; may not exist yet), or hard-link/copy src."""
    try:
        os.symlink(os.path.abspath(target or src), dst)
    except OSError:  # file systems or platforms without symlinks
        try:
            os.link(src, dst)
        except OSError:
            shutil.copyfile(src, dst)


def _constant_shift(row: np.ndarray) -> int | None:
    """The shift s with row[k] = k + s for every set, or None if frames are missing or re-timed."""
    shifts = row - np.arange(len(row))
    if np.any(row < 0) or np.any(shifts != shifts[0]):
        return None
    return int(shifts[0])


def prepare_aligned_footage(take: Take, out_dir: str | Path | None = None) -> dict[str, AlignedFootage]:
    """Per camera, footage whose frame k (from the clip's start) belongs to frame set k."""
    import cv2

    tb = take.time_base
    out_root = Path(out_dir) if out_dir else take.paths.blender / "footage"
    result = {}
    for c, name in enumerate(tb.camera_names):
        src = take.sources[name]
        row = tb.frame_index[c]
        shift = _constant_shift(row)
        n_missing = int((row < 0).sum())
        if isinstance(src, VideoSource) and shift is not None:
            result[name] = AlignedFootage(name, src.path, "video", -shift, 0, tb.n_sets)
            continue
        folder = out_root / name
        staging = out_root / f".{name}.staging"
        if staging.exists():
            shutil.rmtree(staging)
        staging.mkdir(parents=True)
        # 12-bit data in 16-bit files would show nearly black: such footage gets 8-bit display frames
        rescale = src.bit_depth < 8 * np.dtype(src.dtype).itemsize
        linked = isinstance(src, ImageSequenceSource) and not rescale
        suffix = src.files[0].suffix.lower() if linked else ".png"
        card_dtype = src.dtype if linked else np.uint8
        card = staging / f"_missing{suffix}"
        for k, i in enumerate(row):
            dst = staging / f"{k:06d}{suffix}"
            if i < 0:
                if not card.exists():
                    cv2.imwrite(str(card), _missing_card(src.width, src.height, card_dtype, src.channels))
                _link(card, dst, target=folder / card.name)
            elif linked:
                _link(src.files[i], dst)
            else:
                frame = src.read(int(i))
                cv2.imwrite(str(dst), display_frame(frame, src.full_scale) if rescale else frame)
        if folder.exists():
            shutil.rmtree(folder)
        os.replace(staging, folder)
        result[name] = AlignedFootage(name, folder / f"{0:06d}{suffix}", "sequence", 0, n_missing, tb.n_sets)
    return result
