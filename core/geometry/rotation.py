"""Rotation conversions that round-trip to machine precision at every angle.

cv2.Rodrigues is not used for matrix -> vector: it returns exactly zero for any rotation
under about 1e-5 rad (OpenCV's "s < 1e-5" shortcut) and loses ~1e-6 near pi, so a round trip
would not be lossless. These go through the unit quaternion instead (~1e-16).
"""
from __future__ import annotations

import math

import numpy as np


def quaternion_from_rotation(R: np.ndarray) -> np.ndarray:
    """(qw, qx, qy, qz) with qw >= 0 (Shepperd's method, stable for all angles)."""
    R = np.asarray(R, dtype=float).reshape(3, 3)
    if not np.all(np.isfinite(R)):
        return np.full(4, np.nan)
    tr = np.trace(R)
    if tr > 0:
        s = 2 * math.sqrt(tr + 1)
        q = [0.25 * s, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s]
    elif R[0, 0] > R[1, 1] and R[0, 0] > R[2, 2]:
        s = 2 * math.sqrt(1 + R[0, 0] - R[1, 1] - R[2, 2])
        q = [(R[2, 1] - R[1, 2]) / s, 0.25 * s, (R[0, 1] + R[1, 0]) / s, (R[0, 2] + R[2, 0]) / s]
    elif R[1, 1] > R[2, 2]:
        s = 2 * math.sqrt(1 + R[1, 1] - R[0, 0] - R[2, 2])
        q = [(R[0, 2] - R[2, 0]) / s, (R[0, 1] + R[1, 0]) / s, 0.25 * s, (R[1, 2] + R[2, 1]) / s]
    else:
        s = 2 * math.sqrt(1 + R[2, 2] - R[0, 0] - R[1, 1])
        q = [(R[1, 0] - R[0, 1]) / s, (R[0, 2] + R[2, 0]) / s, (R[1, 2] + R[2, 1]) / s, 0.25 * s]
    q = np.array(q)
    q /= np.linalg.norm(q)
    return -q if q[0] < 0 else q


def rotation_from_quaternion(qw, qx, qy, qz) -> np.ndarray:
    """Unit-normalised quaternion -> matrix; a zero or non-finite one gives a NaN matrix."""
    q = np.array([qw, qx, qy, qz], dtype=float)
    n = np.linalg.norm(q)
    if not np.isfinite(n) or n == 0:
        return np.full((3, 3), np.nan)
    w, x, y, z = q / n
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


def rotation_from_rodrigues(rvec) -> np.ndarray:
    """Rodrigues (axis * angle) vector -> 3x3 matrix, as cv2.Rodrigues. A non-finite vector
    gives a NaN matrix so that Camera.validate reports it."""
    r = np.asarray(rvec, dtype=float).reshape(3)
    if not np.all(np.isfinite(r)):
        return np.full((3, 3), np.nan)
    theta = float(np.linalg.norm(r))
    if theta == 0.0:
        return np.eye(3)
    v = r * (math.sin(theta / 2) / theta)
    return rotation_from_quaternion(math.cos(theta / 2), *v)


def rodrigues_from_rotation(R) -> np.ndarray:
    """3x3 rotation matrix -> Rodrigues vector (angle in [0, pi])."""
    q = quaternion_from_rotation(R)
    if not np.all(np.isfinite(q)):
        return np.full(3, np.nan)
    w, v = q[0], q[1:]
    n = float(np.linalg.norm(v))
    if n == 0.0:
        return np.zeros(3)
    return v * (2 * math.atan2(n, w) / n)


def rot_x(a: float) -> np.ndarray:
    """Rotation by angle a (radians) about the x axis."""
    c, s = math.cos(a), math.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def rot_y(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def rot_z(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
