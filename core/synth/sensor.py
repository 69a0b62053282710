"""The synthetic takes' sensor (12-bit, IDT OS-10 class): exposure with shot and read noise,
seeded random streams, and image writing. Shared by the uplook take and its calibration footage."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import InputError

FULL_SCALE = 4095
EXPOSURE_DN = 3900.0        # DN for radiance 1.0 at gain 1
CONVERSION_DN_PER_E = 0.25  # shot noise: variance (DN^2) = CONVERSION * mean (DN)
READ_NOISE_DN = 2.0


def seeded_rng(seed: int, *key: int) -> np.random.Generator:
    """An independent random stream per (seed, key...): each part of a take draws its own."""
    return np.random.default_rng([int(seed), *[int(k) for k in key]])


def expose(radiance: np.ndarray, gain: np.ndarray, rng: np.random.Generator | None) -> np.ndarray:
    """DN = exposure * gain * radiance + shot and read noise (none without rng), clipped to 12 bits."""
    mean = EXPOSURE_DN * gain.astype(np.float64) * radiance
    if rng is not None:
        sigma = np.sqrt(np.maximum(mean, 0) * CONVERSION_DN_PER_E + READ_NOISE_DN ** 2)
        mean = mean + sigma * rng.standard_normal(mean.shape)
    return np.clip(np.rint(mean), 0, FULL_SCALE).astype(np.uint16)


def write_png(path: Path, img: np.ndarray) -> None:
    import cv2

    if not cv2.imwrite(str(path), img):
        raise InputError("cannot write the image", path=path, fix="check the disk space and permissions")
