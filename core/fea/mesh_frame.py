"""The FEA canopy surface's own geometry: its axis, vent, diameter, gores and skirt height, the
canonical frame at its vent, and the transforms that place it (paper 001, Sec. VII)."""
from __future__ import annotations


import numpy as np

from ..errors import InputError
from .fea_compare import canopy_frame_coordinates, transform_points


def mesh_triangles(mesh):
    v = np.asarray(mesh.vertices, float)
    t = np.asarray(mesh.triangles, np.int64)
    cross = np.cross(v[t[:, 1]] - v[t[:, 0]], v[t[:, 2]] - v[t[:, 0]])
    area = 0.5 * np.linalg.norm(cross, axis=1)
    return v, t, v[t].mean(axis=1), area, cross


def mesh_diameter(mesh, axis=None, vent=None) -> float:
    """Twice the largest distance of a vertex from the canopy axis."""
    if axis is None or vent is None:
        axis, vent, _ = mesh_axis(mesh)
    _, r, _ = canopy_frame_coordinates(np.asarray(mesh.vertices, float), vent, axis)
    return 2 * float(r.max())


def mesh_axis(mesh):
    """(axis, vent, info) of the FEA canopy in its own coordinates (module docstring)."""
    v, t, c, area, _ = mesh_triangles(mesh)
    if area.sum() <= 0:
        raise InputError("the FEA surface has no area", path=getattr(mesh, "source", None))
    w = area / area.sum()
    centroid = w @ c
    q = c - centroid
    cov = (q * w[:, None]).T @ q
    evals, evecs = np.linalg.eigh(cov)
    distinct = [abs(evals[i] - np.mean(np.delete(evals, i))) for i in range(3)]
    i = int(np.argmax(distinct))
    axis = evecs[:, i]
    others = np.delete(evals, i)
    symmetry = float(abs(others[0] - others[1]) / max(others.max(), 1e-300))
    h = q @ axis
    r = np.linalg.norm(q - np.outer(h, axis), axis=1)
    order = np.argsort(h)
    cum = np.cumsum(w[order])
    low, high = order[cum <= 0.2], order[cum >= 0.8]
    r_low = float(np.average(r[low], weights=w[low])) if len(low) else 0.0
    r_high = float(np.average(r[high], weights=w[high])) if len(high) else 0.0
    if r_low < r_high:       # the crown is the narrow end
        axis, h = -axis, -h
    hv = (v - centroid) @ axis
    vent = centroid + axis * float(hv.max())
    info = {"centroid_m": centroid.tolist(), "eigenvalues_m2": evals.tolist(),
            "axisymmetry": 1.0 - symmetry, "end_radii_m": sorted([r_low, r_high])}
    return axis, vent, info


def rotation_between(a, b) -> np.ndarray:
    """The smallest rotation taking unit vector a onto unit vector b."""
    a = np.asarray(a, float) / np.linalg.norm(a)
    b = np.asarray(b, float) / np.linalg.norm(b)
    v = np.cross(a, b)
    c = float(a @ b)
    s = float(np.linalg.norm(v))
    if s < 1e-12:
        if c > 0:
            return np.eye(3)
        p = np.array([1.0, 0.0, 0.0]) if abs(a[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
        p = p - a * (p @ a)
        p /= np.linalg.norm(p)
        return 2 * np.outer(p, p) - np.eye(3)
    k = v / s
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + s * K + (1 - c) * K @ K


def rotation_angle_deg(R) -> float:
    R = np.asarray(R, float)[:3, :3]
    return float(np.degrees(np.arccos(np.clip((np.trace(R) - 1) / 2, -1, 1))))


def homogeneous(R, t) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = t
    return T


def axis_transform(mesh, vent_w, axis_w, *, axis=None, vent=None) -> np.ndarray:
    """4x4 FEA -> world putting the FEA vent on `vent_w` and the FEA axis along `axis_w`."""
    vent_w = np.asarray(vent_w, float).reshape(-1)
    axis_w = np.asarray(axis_w, float).reshape(-1)
    if vent_w.shape != (3,) or axis_w.shape != (3,) or not np.all(np.isfinite(np.r_[vent_w, axis_w])) \
            or np.linalg.norm(axis_w) == 0:
        raise InputError("the measured vent and canopy axis must be finite 3-vectors",
                         fix="track the vent first (`bin/chutescope track TAKE --target vent`)")
    if axis is None or vent is None:
        a, p, _ = mesh_axis(mesh)
        axis = a if axis is None else axis
        vent = p if vent is None else vent
    R = rotation_between(axis, axis_w)
    return homogeneous(R, vent_w - R @ np.asarray(vent, float))


def sample_surface(mesh, T, spacing: float, max_points: int = 400_000, seed: int = 0):
    """(points, normals): area-uniform samples of the transformed surface, about one per
    spacing^2, with their face normals."""
    v, t, _, area, cross = mesh_triangles(mesh)
    v = transform_points(T, v)
    R = np.asarray(T, float)[:3, :3]
    n_face = (cross / np.maximum(np.linalg.norm(cross, axis=1, keepdims=True), 1e-300)) @ R.T
    n = int(np.clip(area.sum() / spacing ** 2, 20_000, max_points))
    rng = np.random.default_rng(seed)
    f = rng.choice(len(t), size=n, p=area / area.sum())
    u, w = rng.random(n), rng.random(n)
    flip = u + w > 1
    u[flip], w[flip] = 1 - u[flip], 1 - w[flip]
    tri = v[t[f]]
    p = tri[:, 0] + u[:, None] * (tri[:, 1] - tri[:, 0]) + w[:, None] * (tri[:, 2] - tri[:, 0])
    # the corner vertices too, so that small meshes are covered exactly
    return np.concatenate([p, v]), np.concatenate([n_face[f], _vertex_normals(v, t, cross @ R.T)])


def _vertex_normals(v, t, cross):
    n = np.zeros_like(v)
    for k in range(3):
        np.add.at(n, t[:, k], cross)
    return n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)


def canonical_frame(fea_axis, fea_vent) -> np.ndarray:
    """4x4 canonical -> FEA: origin at the FEA vent, z along the FEA axis (toward the crown),
    x the FEA file's x axis made normal to it (y when the axis is near x). The fitted
    corrections are expressed in it."""
    z = np.asarray(fea_axis, float).reshape(3)
    z = z / np.linalg.norm(z)
    x = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = x - z * (x @ z)
    x /= np.linalg.norm(x)
    return homogeneous(np.stack([x, np.cross(z, x), z], axis=1), np.asarray(fea_vent, float).reshape(3))


_GORE_CACHE: dict = {}


def gore_profile(mesh, fea_axis, fea_vent) -> dict:
    """gore_period, remembered for the last few surfaces (a sliding-window run asks per frame)."""
    v = np.asarray(mesh.vertices, float)
    key = (v.shape, hash(v[:: max(1, len(v) // 256)].tobytes()), hash(np.asarray(mesh.triangles)[:64].tobytes()),
           np.asarray(fea_axis, float).round(12).tobytes(), np.asarray(fea_vent, float).round(9).tobytes())
    if key not in _GORE_CACHE:
        if len(_GORE_CACHE) > 32:
            _GORE_CACHE.clear()
        _GORE_CACHE[key] = gore_period(mesh, fea_axis, fea_vent)
    return dict(_GORE_CACHE[key])


def gore_period(mesh, fea_axis, fea_vent, max_order: int = 400) -> dict:
    """The rotational symmetry of the FEA surface about its axis: the order N whose azimuthal
    harmonic of the radius deviation (from the median radius at the same axial position, over
    random area samples: a regular vertex grid would alias high orders) is strongest. Returns
    {"order": N or None, "amplitude_m", "period_deg"}; order None when no harmonic reaches 1 mm
    and 5x the median one (an axisymmetric surface: its twist about the axis is not observable)."""
    H = canonical_frame(fea_axis, fea_vent)
    n_vertices = len(np.asarray(mesh.vertices))
    v, _ = sample_surface(mesh, np.linalg.inv(H), spacing=1e9, max_points=20_000, seed=1)
    v = v[:len(v) - n_vertices]
    r = np.hypot(v[:, 0], v[:, 1])
    th = np.arctan2(v[:, 1], v[:, 0])
    edges = np.quantile(v[:, 2], np.linspace(0, 1, 21))
    band = np.clip(np.searchsorted(edges, v[:, 2]) - 1, 0, 19)
    dev = np.zeros_like(r)
    for k in range(20):
        m = band == k
        if m.any():
            dev[m] = r[m] - np.median(r[m])
    orders = np.arange(1, max_order + 1)
    amp = np.empty(len(orders))
    for i0 in range(0, len(orders), 50):       # blocks: bounded memory
        ph = np.outer(th, orders[i0:i0 + 50])
        amp[i0:i0 + 50] = 2 * np.hypot(dev @ np.cos(ph), dev @ np.sin(ph)) / len(r)
    best = int(np.argmax(amp))
    a = float(amp[best])
    ok = a > 1e-3 and a > 5 * float(np.median(amp))
    order = int(orders[best]) if ok else None
    return {"order": order, "amplitude_m": a, "period_deg": 360.0 / order if order else None}


def _boundary_vertices(triangles) -> np.ndarray:
    t = np.asarray(triangles, np.int64)
    e = np.sort(np.concatenate([t[:, [0, 1]], t[:, [1, 2]], t[:, [2, 0]]]), axis=1)
    uniq, count = np.unique(e, axis=0, return_counts=True)
    return np.unique(uniq[count == 1])


def fea_skirt_height(mesh, fea_axis, fea_vent) -> float:
    """Axial coordinate (canonical frame: 0 at the vent, negative toward the skirt) of the FEA
    skirt: the mean of the boundary vertices at the skirt end (within 1 % of the diameter of
    the lowest boundary vertex)."""
    H = canonical_frame(fea_axis, fea_vent)
    v = transform_points(np.linalg.inv(H), np.asarray(mesh.vertices, float))
    b = _boundary_vertices(mesh.triangles)
    if len(b) == 0:
        raise InputError("the FEA surface has no open edge: no skirt to anchor to",
                         path=getattr(mesh, "source", None), fix="use axial='vent' or 'fit'")
    z = v[b, 2]
    d = 2 * float(np.hypot(v[:, 0], v[:, 1]).max())
    return float(z[z <= z.min() + 0.01 * d].mean())
