"""Motion of the canopy–payload system from its two TSPI tracks (paper 000, Sec. IV).

- Image-plane swing angle per camera: the angle of the canopy→payload pixel vector from the
  image's down direction, positive toward image right. The gimbal cameras carry no roll, so
  image down is the vertical's projection at the principal point; off centre the projected
  vertical leans by about atan(x·tan(elevation)/f) (1.6° at 100 px, f = 2000 px, 30°), which
  changes the amplitude, not the frequency. Only what the camera sees: not the total swing.
- Δp(t) = P_canopy − P_payload; its length is the canopy–payload distance; the spatial pitch
  (plumb) angle θ_sp is the angle of Δp from the local vertical; the hodograph is Δp's
  horizontal (east, north) projection.
- Groundspeed by a smoothing differentiator (core.tracking.trajectory.robust_local_fit, derivative 1:
  a Huber-weighted local cubic) of each ENU component.
- Airspeed = groundspeed − wind. The wind is the paper's: the mean horizontal groundspeed of
  canopy and payload over the whole descent, or given (constant, or a profile by height).
- Spatial angle of attack α_sp: the angle between the system's longitudinal axis, pointing
  from canopy to payload (the direction it descends along when hanging plumb), and each
  body's airspeed vector.
"""
from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..tracking.trajectory import robust_local_fit

WIND_COLUMNS = ["z_m", "ve_mps", "vn_mps"]


def image_swing_deg(canopy_uv: np.ndarray, payload_uv: np.ndarray) -> np.ndarray:
    """(n,) swing angle in the image plane, degrees; NaN where either body is missing."""
    d = np.asarray(payload_uv, float) - np.asarray(canopy_uv, float)
    return np.degrees(np.arctan2(d[..., 0], d[..., 1]))


@dataclass
class SystemGeometry:
    delta: np.ndarray          # (n, 3) P_canopy − P_payload, ENU
    distance_m: np.ndarray
    plumb_deg: np.ndarray      # θ_sp, from the vertical
    plumb_azimuth_deg: np.ndarray   # direction the canopy leans toward, clockwise from north


def system_geometry(canopy_xyz: np.ndarray, payload_xyz: np.ndarray) -> SystemGeometry:
    d = np.asarray(canopy_xyz, float) - np.asarray(payload_xyz, float)
    horizontal = np.hypot(d[:, 0], d[:, 1])
    return SystemGeometry(delta=d, distance_m=np.linalg.norm(d, axis=1),
                          plumb_deg=np.degrees(np.arctan2(horizontal, d[:, 2])),
                          plumb_azimuth_deg=np.degrees(np.arctan2(d[:, 0], d[:, 1])))


def groundspeed(times_s: np.ndarray, xyz: np.ndarray, window_s: float, order: int = 3) -> np.ndarray:
    """(n, 3) ENU velocity by the smoothing differentiator; NaN where too few samples."""
    return np.column_stack([robust_local_fit(times_s, xyz[:, i], window_s, order, derivative=1) for i in range(3)])


def smoothed(times_s: np.ndarray, xyz: np.ndarray, window_s: float, order: int = 3) -> np.ndarray:
    return np.column_stack([robust_local_fit(times_s, xyz[:, i], window_s, order) for i in range(3)])


def mean_wind(v_canopy: np.ndarray, v_payload: np.ndarray) -> np.ndarray:
    """The paper's constant wind: the horizontal groundspeed averaged over canopy and payload and
    the whole descent (the swing averages out over whole periods)."""
    both = np.vstack([v_canopy, v_payload])
    both = both[np.all(np.isfinite(both), axis=1)]
    if not len(both):
        raise InputError("no groundspeed to average a wind from", fix="give the wind (--wind VE,VN or a profile CSV)")
    return np.array([both[:, 0].mean(), both[:, 1].mean(), 0.0])


def read_wind_profile(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """A wind profile CSV `z_m,ve_mps,vn_mps` (height in the take's up axis): (z, (m, 2))."""
    path = Path(path)
    if not path.is_file():
        raise InputError("wind profile file does not exist", path=path, fix="give a CSV with columns z_m,ve_mps,vn_mps")
    with path.open(newline="") as fh:
        rows = [r for r in csv.reader(fh) if r and not r[0].lstrip().startswith("#")]
    if not rows or [c.strip() for c in rows[0]][:3] != WIND_COLUMNS:
        raise InputError(f"first line must be the header '{','.join(WIND_COLUMNS)}'", path=path)
    values = []
    for line, row in enumerate(rows[1:], start=2):
        try:
            values.append([float(row[0]), float(row[1]), float(row[2])])
        except (ValueError, IndexError):
            raise InputError(f"line {line} is not three numbers: {','.join(row)!r}", path=path) from None
    if len(values) < 1:
        raise InputError("wind profile has no rows", path=path)
    v = np.array(values)
    if not np.all(np.isfinite(v)):
        bad = int(np.flatnonzero(~np.all(np.isfinite(v), axis=1))[0]) + 2
        raise InputError(f"line {bad} has a value that is not a finite number", path=path)
    order = np.argsort(v[:, 0])
    return v[order, 0], v[order, 1:]


def wind_at(z: np.ndarray, profile: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
    """(n, 3) wind at heights z from a profile (held constant beyond its ends)."""
    zs, vs = profile
    z = np.asarray(z, float)
    return np.column_stack([np.interp(z, zs, vs[:, 0]), np.interp(z, zs, vs[:, 1]), np.zeros(len(z))])


def angle_of_attack_deg(canopy_xyz: np.ndarray, payload_xyz: np.ndarray, airspeed: np.ndarray) -> np.ndarray:
    """α_sp: angle between the canopy→payload axis and an airspeed vector, degrees."""
    axis = np.asarray(payload_xyz, float) - np.asarray(canopy_xyz, float)
    a = np.asarray(airspeed, float)
    cos = np.einsum("ij,ij->i", axis, a) / (np.linalg.norm(axis, axis=1) * np.linalg.norm(a, axis=1))
    return np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))


def principal_swing(delta: np.ndarray) -> np.ndarray:
    """The hodograph's component along its principal direction (the swing plane): the 3D
    history whose dominant frequency is the swing's (θ_sp itself is rectified, at twice it)."""
    h = np.asarray(delta, float)[:, :2]
    good = np.all(np.isfinite(h), axis=1)
    out = np.full(len(h), np.nan)
    if good.sum() < 3:
        return out
    c = h[good] - h[good].mean(axis=0)
    _, _, vt = np.linalg.svd(c, full_matrices=False)
    out[good] = c @ vt[0]
    return out


def angle_rms_deg(a: np.ndarray, b: np.ndarray) -> float:
    d = np.asarray(a, float) - np.asarray(b, float)
    d = d[np.isfinite(d)]
    return float(math.sqrt(np.mean(d ** 2))) if len(d) else math.nan
