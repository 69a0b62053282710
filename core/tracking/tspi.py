"""Time-space-position information (paper 000, Sec. III): a body's pixel position in every
gimbal camera, turned into a bearing by that frame's recorded azimuth/elevation, and the
bearings triangulated into an east-north-up position per frame set.

The cameras move: each frame set has its own pointed cameras (core.footage.gimbal), so the robust
multi-view triangulation of core.tracking.track_triangulation runs once per frame set with that set's
cameras. A camera without a frame or without a gimbal row for it gives no view, and says so.

The error a position should have is what the geometry explains: each view's pixel noise
(the tracker's) and its pointing noise (the encoder's, f·σ_angle in pixels) in quadrature,
through the projection Jacobians: C = (Σ Jᵀ Σ⁻¹ J)⁻¹ (core.reconstruction.cloud_accuracy.point_covariances
with one pooled sigma per frame set).
"""
from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from ..geometry.camera import Camera, PointedRig, Rig
from ..reconstruction.cloud_accuracy import point_covariances
from .track_triangulation import OK, TrackTriangulation, triangulate_track

NO_POINTING = "no gimbal angles"


def triangulate_bearings(cameras: Sequence[PointedRig], names: list[str], uv: np.ndarray, *,
                         max_reproj_px: float | np.ndarray = 3.0,
                         view_status: np.ndarray | None = None) -> TrackTriangulation:
    """cameras[k]: frame set k's PointedRig (take.pointed_cameras(k)); uv (n, V, 2)
    pixels as measured, NaN where no observation; view_status (n, V) reasons given upstream;
    max_reproj_px one gate or one per frame set."""
    uv = np.asarray(uv, float)
    n, V = uv.shape[:2]
    gate = np.broadcast_to(np.asarray(max_reproj_px, float), (n,))
    given = np.empty((n, V), object)
    given[:] = OK
    if view_status is not None:
        given[:] = view_status
    parts = []
    for k in range(n):
        cams, row_uv, row_status = [], uv[k:k + 1].copy(), given[k:k + 1].copy()
        fallback = next((c for c in cameras[k].values() if c is not None), None)
        for v, name in enumerate(names):
            cam = cameras[k].get(name)
            if cam is None:
                # a stand-in camera keeps the table's shape; the view carries no observation
                cam = (fallback or _nowhere(name)).copy(name=name)
                row_uv[0, v] = np.nan
                if row_status[0, v] == OK:
                    row_status[0, v] = NO_POINTING
            cams.append(cam)
        parts.append(triangulate_track(Rig(cams), row_uv, max_reproj_px=float(gate[k]), view_status=row_status))
    return TrackTriangulation(
        xyz=np.vstack([p.xyz for p in parts]) if parts else np.zeros((0, 3)),
        reproj_px=np.concatenate([p.reproj_px for p in parts]) if parts else np.zeros(0),
        reproj_per_view=np.vstack([p.reproj_per_view for p in parts]) if parts else np.zeros((0, V)),
        used=np.vstack([p.used for p in parts]) if parts else np.zeros((0, V), bool),
        status=[s for p in parts for s in p.status],
        view_status=np.vstack([p.view_status for p in parts]) if parts else np.zeros((0, V), object),
        camera_names=list(names))


def _nowhere(name: str) -> Camera:
    return Camera(name, 2, 2, K=np.eye(3))


def position_sigma_m(cameras: Sequence[PointedRig], names: list[str], tri: TrackTriangulation, *, sigma_px: float,
                     sigma_pointing_rad: float = 0.0) -> np.ndarray:
    """(n, 3) standard deviation (east, north, up) each triangulated position should have from
    its views' geometry, pixel noise sigma_px and pointing noise sigma_pointing_rad; NaN where
    no position."""
    out = np.full((len(tri.xyz), 3), np.nan)
    for k in np.flatnonzero(tri.ok):
        cams = [cameras[k][n] for n in names]
        seen = tri.used[k:k + 1]
        if any(c is None for c, s in zip(cams, seen[0]) if s):
            continue
        used_cams = [c for c, s in zip(cams, seen[0]) if s]
        f_mean = float(np.mean([c.fx for c in used_cams]))
        sigma = math.hypot(sigma_px, f_mean * sigma_pointing_rad)
        rig = Rig([c if c is not None else used_cams[0].copy(name=n) for c, n in zip(cams, names)])
        C = point_covariances(tri.xyz[k:k + 1], seen, rig, sigma)[0]
        out[k] = np.sqrt(np.clip(np.diag(C), 0, None))
    return out
