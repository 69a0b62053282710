"""Measured points against an FEA surface: signed distance and its statistics.

    signed_distance(points, mesh, transform=None) -> (d, face_index)
    distance_stats(d) -> dict(n_points, mean_signed_m, std_m, rms_m, p05_m, p50_m, p95_m)
    distance_histogram(d, bins=60, limit_m=None) -> (counts, edges)
    canopy_extent(xyz, vent, axis, n_sectors=72) -> dict(diameter_m, depth_m, projected_area_m2)
    transform_points(T, xyz) -> xyz'

Sign: the distance of a point p to the surface is |p - c| with c its closest surface point;
its sign is that of (p - c) . n with n the normal of the face c lies on (the mesh's own
triangle winding). A canopy is an open surface, so the usual inside/outside test by ray parity
is meaningless; with the normals of an FEA canopy pointing outward (away from the cameras of
an uplook take), a measured point outside the FEA surface is positive. The closest points are
found by open3d's RaycastingScene (float32), in a frame centred on the mesh so that the
rounding stays at the micrometre level for a canopy tens of metres from the cameras.
"""
from __future__ import annotations

import numpy as np

from ..errors import InputError

STAT_COLUMNS = ("n_points", "mean_signed_m", "std_m", "rms_m", "p05_m", "p50_m", "p95_m")


def transform_points(T, xyz) -> np.ndarray:
    T = np.asarray(T, float)
    return np.asarray(xyz, float) @ T[:3, :3].T + T[:3, 3]


def _mesh_arrays(mesh, transform=None):
    v = np.asarray(mesh.vertices, float)
    t = np.asarray(mesh.triangles, np.int64)
    if transform is not None:
        v = transform_points(transform, v)
    return v, t


class SurfaceQuery:
    """Closest-point queries on one (transformed) surface; build once, query many clouds."""

    def __init__(self, mesh, transform=None):
        import open3d as o3d

        v, t = _mesh_arrays(mesh, transform)
        if len(t) == 0:
            raise InputError("the FEA surface has no triangles", path=getattr(mesh, "source", None))
        self.vertices, self.triangles = v, t
        self.center = 0.5 * (v.min(0) + v.max(0))
        cross = np.cross(v[t[:, 1]] - v[t[:, 0]], v[t[:, 2]] - v[t[:, 0]])
        self.face_normals = cross / np.maximum(np.linalg.norm(cross, axis=1, keepdims=True), 1e-300)
        self._scene = o3d.t.geometry.RaycastingScene()
        self._scene.add_triangles(o3d.core.Tensor((v - self.center).astype(np.float32)),
                                  o3d.core.Tensor(t.astype(np.uint32)))
        self._o3d = o3d

    def closest(self, points):
        p = np.asarray(points, float).reshape(-1, 3)
        if len(p) == 0:
            return np.zeros((0, 3)), np.zeros(0, np.int64)
        ans = self._scene.compute_closest_points(
            self._o3d.core.Tensor((p - self.center).astype(np.float32)))
        c = ans["points"].numpy().astype(float) + self.center
        face = ans["primitive_ids"].numpy().astype(np.int64)
        return c, face

    def signed_distance(self, points):
        p = np.asarray(points, float).reshape(-1, 3)
        c, face = self.closest(p)
        diff = p - c
        dist = np.linalg.norm(diff, axis=1)
        side = np.einsum("ij,ij->i", diff, self.face_normals[face]) if len(p) else np.zeros(0)
        return np.where(side < 0, -dist, dist), face


def signed_distance(points, mesh, transform=None):
    """(d, face_index): signed distance (metres) of each point to the surface of `mesh` (a
    SurfaceMesh or anything with vertices/triangles), moved by the 4x4 `transform` if given;
    positive on the side its face normals point to (module docstring)."""
    return SurfaceQuery(mesh, transform).signed_distance(points)


def distance_stats(d) -> dict:
    d = np.asarray(d, float)
    d = d[np.isfinite(d)]
    if len(d) == 0:
        nan = float("nan")
        return {"n_points": 0, "mean_signed_m": nan, "std_m": nan, "rms_m": nan,
                "p05_m": nan, "p50_m": nan, "p95_m": nan}
    p05, p50, p95 = np.percentile(d, [5, 50, 95])
    return {"n_points": int(len(d)), "mean_signed_m": float(d.mean()), "std_m": float(d.std()),
            "rms_m": float(np.sqrt(np.mean(d ** 2))), "p05_m": float(p05), "p50_m": float(p50),
            "p95_m": float(p95)}


def distance_histogram(d, bins: int = 60, limit_m: float | None = None):
    """(counts, edges) of the signed distances, symmetric about 0 over +-limit_m (default: the
    larger of |p01| and |p99|, at least 1 mm)."""
    d = np.asarray(d, float)
    d = d[np.isfinite(d)]
    if limit_m is None:
        limit_m = max(float(np.max(np.abs(np.percentile(d, [1, 99])))) if len(d) else 0.0, 1e-3)
    return np.histogram(np.clip(d, -limit_m, limit_m), bins=bins, range=(-limit_m, limit_m))


def canopy_frame_coordinates(xyz, vent, axis):
    """(axial, radial, azimuth) of world points about the axis through `vent`; axial = 0 at
    the vent, negative toward the skirt."""
    a = np.asarray(axis, float)
    a = a / np.linalg.norm(a)
    x = np.array([1.0, 0.0, 0.0]) if abs(a[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = x - a * (x @ a)
    x /= np.linalg.norm(x)
    y = np.cross(a, x)
    q = np.asarray(xyz, float) - np.asarray(vent, float)
    u, w, h = q @ x, q @ y, q @ a
    return h, np.hypot(u, w), np.arctan2(w, u)


def canopy_extent(xyz, vent, axis, n_sectors: int = 72, q: float = 99.5) -> dict:
    """Diameter (twice the q-th percentile radius about the axis), depth (vent to the
    (100-q)-th percentile of the axial coordinate) and projected area normal to the axis
    (polar outline: the largest radius in each of n_sectors azimuth sectors; empty sectors
    take the median outline radius) of a set of world points (cloud or mesh vertices)."""
    h, r, th = canopy_frame_coordinates(xyz, vent, axis)
    if len(r) == 0:
        return {"diameter_m": float("nan"), "depth_m": float("nan"), "projected_area_m2": float("nan")}
    sector = np.clip(((th + np.pi) / (2 * np.pi) * n_sectors).astype(int), 0, n_sectors - 1)
    outline = np.full(n_sectors, np.nan)
    for s in range(n_sectors):
        rs = r[sector == s]
        if len(rs):
            outline[s] = np.percentile(rs, q)
    outline[np.isnan(outline)] = np.nanmedian(outline)
    area = 0.5 * float(np.sum(outline ** 2)) * 2 * np.pi / n_sectors
    return {"diameter_m": 2 * float(np.percentile(r, q)), "depth_m": float(-np.percentile(h, 100 - q)),
            "projected_area_m2": area}
