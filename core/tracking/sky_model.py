"""A ground camera's frame as its difference from the sky: whatever differs from a smooth sky,
brighter or darker, in colour or in brightness, becomes dark on a level bright background.

Two-object scoring (core.tracking.two_object_scoring) finds and tracks bodies darker than the
sky. Real canopies are not always darker: white gores under a pale sky are brighter, red ones
may be as bright but of another colour. So the scoring is handed this image instead of the gray
frame:

1. the sky: per colour channel a quadratic surface in the image coordinates, fitted by least
   squares on a reduced copy, refitted without the pixels that miss it by more than
   OUTLIER_SIGMAS robust sigmas (the bodies, a few per cent of the frame), so a sky gradient is
   levelled and the bodies do not pull it;
2. the difference: per pixel the RMS over the channels of the frame minus the sky (grey levels of
   8 bits: a neutral body 40 levels darker than the sky differs by 40);
3. the image handed on: LEVEL minus that difference, clipped to 0..255. A dark body on a bright
   sky keeps its contrast; white and coloured gores are one body.
"""
from __future__ import annotations

import numpy as np

LEVEL = 255.0            # the sky's value in the image handed on
FIT_WIDTH = 96           # the sky is fitted on a copy about this wide
OUTLIER_SIGMAS = 3.0
FIT_ROUNDS = 4


def _design(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    return np.stack([np.ones_like(u), u, v, u * u, u * v, v * v], axis=-1)


def fit_sky(frame: np.ndarray) -> np.ndarray:
    """(6, C) quadratic coefficients per channel of the sky of a float frame (H, W, C), in
    coordinates scaled to -1..1 over the frame."""
    import cv2

    H, W, C = frame.shape
    scale = max(1, int(round(W / FIT_WIDTH)))
    small = cv2.resize(frame, (max(W // scale, 2), max(H // scale, 2)), interpolation=cv2.INTER_AREA)
    if small.ndim == 2:
        small = small[..., None]
    h, w = small.shape[:2]
    v, u = np.mgrid[0:h, 0:w].astype(np.float64)
    A = _design((u + 0.5) / w * 2 - 1, (v + 0.5) / h * 2 - 1).reshape(-1, 6)
    y = small.reshape(-1, C).astype(np.float64)
    keep = np.ones(len(y), bool)
    coef = np.zeros((6, C))
    for _ in range(FIT_ROUNDS):
        coef, *_ = np.linalg.lstsq(A[keep], y[keep], rcond=None)
        r = np.sqrt(np.mean((y - A @ coef) ** 2, axis=1))
        sigma = 1.4826 * np.median(r[keep]) + 0.5
        new = r <= OUTLIER_SIGMAS * sigma
        if new.sum() < 12 or np.array_equal(new, keep):
            break
        keep = new
    return coef


def sky_difference(frame: np.ndarray) -> np.ndarray:
    """(H, W) float32: per pixel the RMS over the channels of the 8-bit-scaled frame minus its
    fitted sky."""
    f = np.asarray(frame, np.float32)
    if f.ndim == 2:
        f = f[..., None]
    H, W, C = f.shape
    coef = fit_sky(f)
    u = (np.arange(W, dtype=np.float32) + 0.5) / W * 2 - 1
    v = (np.arange(H, dtype=np.float32) + 0.5) / H * 2 - 1
    basis = [np.ones((1, 1), np.float32), u[None, :], v[:, None], (u * u)[None, :], v[:, None] * u[None, :],
             (v * v)[:, None]]
    sq = np.zeros((H, W), np.float32)
    for c in range(C):
        sky = sum(np.float32(coef[i, c]) * b for i, b in enumerate(basis))
        sq += (f[..., c] - sky) ** 2
    return np.sqrt(sq / C)


def sky_contrast_gray(frame: np.ndarray) -> np.ndarray:
    """The 8-bit image two-object scoring works on: LEVEL less the difference from the sky."""
    return np.clip(LEVEL - sky_difference(frame) + 0.5, 0, 255).astype(np.uint8)
