"""The payload camera's canopy measurement (tracks/canopy_relative.csv) as a pose in the take's
world frame, for an animated empty: the canopy centre at (dx, dy, L) in the upward camera's
frame (L the trailing distance) and its twist as a rotation about the camera's axis.

    canopy_relative.csv  frame,time_s,u_px,v_px,dx_m,dy_m,twist_deg,status
"""
from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..geometry.camera import Camera
from ..errors import InputError

RELATIVE_COLUMNS = ["frame", "time_s", "u_px", "v_px", "dx_m", "dy_m", "twist_deg", "status"]


@dataclass
class CanopyRelative:
    frame: np.ndarray
    time_s: np.ndarray
    uv: np.ndarray          # (n, 2) NaN where not measured
    dxy_m: np.ndarray       # (n, 2)
    twist_deg: np.ndarray
    status: list[str]


def read_canopy_relative(path: str | Path) -> CanopyRelative:
    path = Path(path)
    if not path.is_file():
        raise InputError("no canopy-relative track", path=path,
                         fix="run `bin/chutescope track TAKE --target canopy-relative` first")
    with path.open(newline="") as fh:
        reader = csv.DictReader(fh)
        if reader.fieldnames is None or list(reader.fieldnames)[:len(RELATIVE_COLUMNS)] != RELATIVE_COLUMNS:
            raise InputError(f"header must be {','.join(RELATIVE_COLUMNS)}", path=path,
                             fix="re-run the canopy-relative tracking to rewrite the file")
        rows = list(reader)

    def num(v):
        return float(v) if v.strip() else math.nan
    try:
        return CanopyRelative(
            frame=np.array([int(r["frame"]) for r in rows], int), time_s=np.array([num(r["time_s"]) for r in rows]),
            uv=np.array([[num(r["u_px"]), num(r["v_px"])] for r in rows]).reshape(-1, 2),
            dxy_m=np.array([[num(r["dx_m"]), num(r["dy_m"])] for r in rows]).reshape(-1, 2),
            twist_deg=np.array([num(r["twist_deg"]) for r in rows]), status=[r["status"] for r in rows])
    except ValueError as e:
        raise InputError(f"a value is not a number ({e})", path=path) from None


def relative_pose_world(cam: Camera, rel: CanopyRelative, trailing_distance_m: float) -> tuple[np.ndarray, np.ndarray]:
    """(n, 3) canopy centre in the world and (n, 4) rotation quaternions (w, x, y, z) of a frame
    whose axes are the camera's turned by the twist about its z axis; NaN where not measured.
    Quaternion signs are kept continuous for interpolation."""
    from scipy.spatial.transform import Rotation

    n = len(rel.frame)
    Xc = np.column_stack([rel.dxy_m, np.full(n, trailing_distance_m)])
    xyz = (Xc - cam.t) @ cam.R          # x_world = Rᵀ (x_cam − t)
    ok = np.all(np.isfinite(xyz), axis=1) & np.isfinite(rel.twist_deg)
    q = np.full((n, 4), np.nan)
    if ok.any():
        twist = Rotation.from_euler("z", rel.twist_deg[ok][:, None], degrees=True).as_matrix()
        mats = cam.R.T[None] @ twist
        xyzw = Rotation.from_matrix(mats).as_quat()
        wxyz = np.column_stack([xyzw[:, 3], xyzw[:, :3]])
        for i in range(1, len(wxyz)):
            if wxyz[i] @ wxyz[i - 1] < 0:
                wxyz[i] = -wxyz[i]
        q[ok] = wxyz
    xyz[~ok] = np.nan
    return xyz, q
