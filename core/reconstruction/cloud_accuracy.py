"""Accuracy of a cloud against a known surface (synthetic takes) and the depth-noise bound
that the rig geometry and the measured matching noise imply.

Bound: each point's position covariance from its own views is sigma^2 (J^T J)^-1, J the
Jacobian of its projections (pixels) with respect to the point; sigma is the matching noise
measured from the triplet residuals themselves (sum of squared reprojection residuals over
2V - 3 degrees of freedom per point, pooled). The error that matters for a surface is the
component along the viewing direction (the canopy faces the rig), with standard deviation
s = sqrt(d^T C d); the median of |N(0, s)| is 0.674 s, so the bound on the median distance
to the surface is the median over points of 0.674 s.
"""
from __future__ import annotations

import numpy as np

from ..geometry.camera import Rig


def point_covariances(X: np.ndarray, seen: np.ndarray, rig: Rig, sigma_px: float) -> np.ndarray:
    """(n, 3, 3) covariance of each point from its views' projection Jacobians."""
    H = np.zeros((len(X), 3, 3))
    for v, cam in enumerate(rig):
        Xc = cam.world_to_camera(X)
        z = Xc[:, 2]
        x, y = Xc[:, 0] / z, Xc[:, 1] / z
        Jx = (cam.R[0][None] - x[:, None] * cam.R[2][None]) / z[:, None] * cam.fx
        Jy = (cam.R[1][None] - y[:, None] * cam.R[2][None]) / z[:, None] * cam.fy
        m = seen[:, v].astype(float)[:, None, None]
        H += m * (Jx[:, :, None] * Jx[:, None, :] + Jy[:, :, None] * Jy[:, None, :])
    return sigma_px ** 2 * np.linalg.inv(H)


def matching_noise_px(residual_sq_sum: np.ndarray, n_views: np.ndarray) -> float:
    """Pooled per-coordinate noise from points' summed squared residuals (V views, 3 dof)."""
    dof = 2 * n_views - 3
    ok = dof > 0
    return float(np.sqrt(residual_sq_sum[ok].sum() / dof[ok].sum()))


def depth_noise_bound(X: np.ndarray, seen: np.ndarray, rig: Rig, sigma_px: float) -> tuple[float, np.ndarray]:
    """(median-distance bound, per-point sigma along camera 1's viewing ray)."""
    C = point_covariances(X, seen, rig, sigma_px)
    d = X - rig[0].center
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    s = np.sqrt(np.einsum("ni,nij,nj->n", d, C, d))
    return float(0.674 * np.median(s)), s


def on_surface_mask(X: np.ndarray, rig: Rig, scene) -> np.ndarray:
    """Points whose camera-1 ray meets the surface (an open3d RaycastingScene): the points
    that are meant to lie on it (not on lines or hardware beside it)."""
    import open3d as o3d

    o = np.broadcast_to(rig[0].center, X.shape)
    d = X - o
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    rays = o3d.core.Tensor(np.hstack([o, d]).astype(np.float32))
    return np.isfinite(scene.cast_rays(rays)["t_hit"].numpy())


def surface_scene(mesh_path):
    import open3d as o3d

    mesh = o3d.io.read_triangle_mesh(str(mesh_path))
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(mesh))
    return scene


def distance_to_surface(X: np.ndarray, scene) -> np.ndarray:
    import open3d as o3d

    return scene.compute_distance(o3d.core.Tensor(np.asarray(X, np.float32))).numpy().astype(float)


def ray_depth_error(X: np.ndarray, rig: Rig, scene) -> np.ndarray:
    """Signed error along camera 1's viewing ray: distance to the point minus distance to the
    first surface hit (NaN where the ray misses the surface). This is the component the
    depth-noise bound describes, whatever the local slope of the surface."""
    import open3d as o3d

    o = np.broadcast_to(rig[0].center, X.shape)
    d = X - o
    r = np.linalg.norm(d, axis=1)
    d = d / r[:, None]
    hit = scene.cast_rays(o3d.core.Tensor(np.hstack([o, d]).astype(np.float32)))["t_hit"].numpy().astype(float)
    return np.where(np.isfinite(hit), r - hit, np.nan)
