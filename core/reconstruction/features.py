"""SIFT features of one camera frame (paper 001, Sec. IV.C), in this project's pixel convention.

OpenCV's SIFT is used with `enable_precise_upscale`: without it, keypoints come out shifted by
+0.25 px in x and y (the doubled first octave is mapped back without its half-pixel phase),
which a multi-camera rig whose images are rotated against each other turns into a depth bias.
Descriptors are RootSIFT (L1-normalised square roots, unit L2 norm): Euclidean distance between
them is the Hellinger kernel, which separates matches better than raw SIFT at the same cost.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from ..errors import InputError
from .sift_options import SiftOptions  # noqa: F401  (re-exported: the options travel with the features)


@dataclass
class Features:
    """Keypoints of one camera frame: positions (pixels, centre of the first pixel at 0,0),
    RootSIFT descriptors, scale (pixels) and the image brightness at each keypoint (0..1)."""

    camera: str
    xy: np.ndarray           # (n, 2) float64
    descriptors: np.ndarray  # (n, 128) float32, unit norm
    size: np.ndarray         # (n,) float32
    intensity: np.ndarray    # (n,) float32

    def __len__(self) -> int:
        return len(self.xy)

    def subset(self, keep) -> "Features":
        return Features(self.camera, self.xy[keep], self.descriptors[keep], self.size[keep], self.intensity[keep])


def to_8bit(frame: np.ndarray, full_scale: float, gamma: float = 0.5) -> np.ndarray:
    """Native samples (any depth, grey or colour) -> 8-bit grey for SIFT: brightness relative
    to full scale raised to `gamma` (0.5 roughly equalises shot noise across brightness)."""
    img = np.asarray(frame, dtype=np.float32)
    if img.ndim == 3:
        img = img[..., :3] @ np.array([0.114, 0.587, 0.299], np.float32)[: img.shape[2]] if img.shape[2] >= 3 \
            else img[..., 0]
    unit = np.clip(img / float(full_scale), 0.0, 1.0)
    if gamma != 1.0:
        unit = unit ** gamma
    return (unit * 255.0 + 0.5).astype(np.uint8)


def brightness(frame: np.ndarray, full_scale: float) -> np.ndarray:
    img = np.asarray(frame, dtype=np.float32)
    if img.ndim == 3:
        img = img[..., :3].mean(axis=2)
    return img / float(full_scale)


THIN_LINE_PX = 3   # square of the black-hat that finds thin lines: narrower than this they are found


def suppress_thin_lines(img8: np.ndarray, contrast: float) -> np.ndarray:
    """8-bit grey image with its thin dark lines painted over from their surroundings (Telea
    inpainting): pixels where the grey black-hat of a THIN_LINE_PX square exceeds `contrast`
    (fraction of 255). Suspension lines in front of the canopy shift with parallax against the
    fabric between cameras, so a keypoint whose support they cross is not one surface point."""
    kernel = cv2.getStructuringElement(cv2.MORPH_RECT, (THIN_LINE_PX, THIN_LINE_PX))
    line = (cv2.morphologyEx(img8, cv2.MORPH_BLACKHAT, kernel) > contrast * 255.0).astype(np.uint8)
    return cv2.inpaint(img8, line, 2, cv2.INPAINT_TELEA) if line.any() else img8


def detect_sift(frame: np.ndarray, full_scale: float, camera: str, options: SiftOptions | None = None,
                mask: np.ndarray | None = None) -> Features:
    """SIFT keypoints and RootSIFT descriptors of one frame; `mask` (uint8/bool, image size)
    limits the search to a region of interest (e.g. the canopy, not sky and vehicle)."""
    opt = options or SiftOptions()
    img8 = to_8bit(frame, full_scale, opt.gamma)
    if opt.thin_line_contrast > 0:
        img8 = suppress_thin_lines(img8, opt.thin_line_contrast)
    if mask is not None:
        mask = np.asarray(mask)
        if mask.shape != img8.shape:
            raise InputError(f"region-of-interest mask is {mask.shape[1]}x{mask.shape[0]} but the frame is "
                             f"{img8.shape[1]}x{img8.shape[0]}", camera=camera, fix="give a mask of the frame's size")
        mask = (mask > 0).astype(np.uint8)
    sift = cv2.SIFT_create(opt.max_features, opt.octave_layers, opt.contrast_threshold, opt.edge_threshold,
                           opt.sigma, True)
    keypoints, desc = sift.detectAndCompute(img8, mask)
    if not keypoints:
        return Features(camera, np.zeros((0, 2)), np.zeros((0, 128), np.float32), np.zeros(0, np.float32),
                        np.zeros(0, np.float32))
    xy = np.array([kp.pt for kp in keypoints], dtype=np.float64)
    size = np.array([kp.size for kp in keypoints], dtype=np.float32)
    desc = desc.astype(np.float32)
    desc /= np.maximum(desc.sum(axis=1, keepdims=True), 1e-12)   # RootSIFT
    desc = np.sqrt(desc)
    lum = brightness(frame, full_scale)
    col = np.clip(np.rint(xy[:, 0]).astype(int), 0, lum.shape[1] - 1)
    row = np.clip(np.rint(xy[:, 1]).astype(int), 0, lum.shape[0] - 1)
    return Features(camera, xy, desc, size, lum[row, col].astype(np.float32))
