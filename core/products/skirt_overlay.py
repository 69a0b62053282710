"""The fitted skirt contour drawn over a camera's own image (paper Fig. 16): the check that
the contour sits on the skirt as the camera saw it, through the same camera model (lens
distortion included) the cloud was triangulated with."""
from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from ..geometry.camera import Camera
from ..reconstruction.features import to_8bit

SUBPIXEL_BITS = 4   # cv2.polylines' fixed-point shift: 1/16 px


def draw_contour(image: np.ndarray, full_scale: float, pixels: np.ndarray, *,
                 colour=(0, 200, 255)) -> np.ndarray:
    """8-bit BGR copy of the image with the closed polyline `pixels` (n, 2) drawn at sub-pixel
    positions; points outside the image are left out of the line, not clamped onto its edge."""
    grey = to_8bit(image, full_scale)
    out = cv2.cvtColor(grey, cv2.COLOR_GRAY2BGR)
    h, w = grey.shape
    finite = np.all(np.isfinite(pixels), axis=1)
    inside = finite & (pixels[:, 0] > -1) & (pixels[:, 0] < w) & (pixels[:, 1] > -1) & (pixels[:, 1] < h)
    fixed = np.round(pixels * (1 << SUBPIXEL_BITS)).astype(np.int32)
    # split the closed line where it leaves the image
    runs, current = [], []
    for i in list(range(len(pixels))) + [0]:
        if inside[i]:
            current.append(fixed[i])
        elif current:
            runs.append(np.array(current))
            current = []
    if current:
        runs.append(np.array(current))
    thickness = max(1, round(w / 640))
    cv2.polylines(out, [r.reshape(-1, 1, 2) for r in runs if len(r) > 1], False, colour, thickness,
                  cv2.LINE_AA, SUBPIXEL_BITS)
    return out


def write_overlay(path: str | Path, image: np.ndarray, full_scale: float, camera: Camera, contour_xyz: np.ndarray,
                  label: str) -> Path:
    """Draw the contour (world points) through `camera` onto its image and write a PNG."""
    out = draw_contour(image, full_scale, camera.project(contour_xyz))
    cv2.putText(out, label, (10, 24), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (255, 255, 255), 1, cv2.LINE_AA)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(path), out):
        raise OSError(f"could not write {path}")
    return path
