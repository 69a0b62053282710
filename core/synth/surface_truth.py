"""True velocities on the canopy of a synthetic uplook take (core/synth/uplook.py), to measure
the canopy-velocity methods (core/products/canopy_velocity.py) against.

truth/canopy/NNNNNN.ply is the canopy mesh of slot NNNNNN with the same triangles in every
slot, so a fabric point keeps its triangle and barycentric coordinates: its true motion from
slot k to slot k + d is the same barycentric point on both meshes. Velocities are difference
quotients over the d slots (the mean velocity over the interval, as a measured displacement
/ dt is), in the world frame of the truth (camera 1 of truth/cameras_true.toml), m/s.

    true_surface_velocity(root, k, points)  velocity of the fabric point nearest each point
    surface_point_seen(root, k, camera, uv) the fabric point a camera sees at each pixel
    true_vent_velocity(root, k)             the vent centre (truth/vent.csv)
    true_rigid_velocity(root, k, points)    the canopy's solid-body part (swing about the line
                                            confluence, optionally the twist), no breathing
"""
from __future__ import annotations

import csv
import tomllib
from pathlib import Path

import numpy as np

from ..geometry.camera import Camera
from ..errors import InputError
from ..geometry.rotation import rot_z, rotation_from_rodrigues
from .uplook import vehicle_to_world


def read_truth(root: Path) -> dict:
    """A synthetic uplook take's truth/truth.toml."""
    path = root / "truth" / "truth.toml"
    if not path.is_file():
        raise InputError("not a synthetic uplook take (no truth/truth.toml)", path=path,
                         fix="make one with `bin/chutescope synth uplook DIR`")
    return tomllib.loads(path.read_text())


def _slot_dt_s(truth: dict, dt_frames: int) -> float:
    if isinstance(dt_frames, bool) or not isinstance(dt_frames, (int, np.integer)) or dt_frames == 0:
        raise InputError(f"dt_frames = {dt_frames!r} must be a non-zero whole number of slots")
    return int(dt_frames) / float(truth["parameters"]["fps"])


def _check_slot(truth: dict, root: Path, k: int, dt_frames: int) -> None:
    n = int(truth["parameters"]["n_frames"])
    for slot in (k, k + dt_frames):
        if not 0 <= slot < n:
            raise InputError(f"slot {slot} is outside the take's {n} slots", path=root, frame=int(k))


def _mesh(root: Path, slot: int) -> tuple[np.ndarray, np.ndarray]:
    import open3d as o3d

    path = root / "truth" / "canopy" / f"{int(slot):06d}.ply"
    if not path.is_file():
        raise InputError("no true canopy mesh for this slot", path=path, frame=int(slot))
    mesh = o3d.io.read_triangle_mesh(str(path))
    return np.asarray(mesh.vertices, dtype=float), np.asarray(mesh.triangles, dtype=np.int64)


def _meshes(root: Path, k: int, dt_frames: int):
    vert_a, tri = _mesh(root, k)
    vert_b, tri_b = _mesh(root, k + dt_frames)
    if tri.shape != tri_b.shape or not np.array_equal(tri, tri_b):
        raise InputError(f"the canopy meshes of slots {k} and {k + dt_frames} do not share their triangles",
                         path=root / "truth" / "canopy", fix="the truth was not written by make_uplook_take")
    return vert_a, vert_b, tri


def _scene(vertices: np.ndarray, triangles: np.ndarray, centre: np.ndarray):
    """A RaycastingScene of the mesh about `centre`: open3d works in float32, whose step at
    50 m (4 microns) is no longer negligible once positions are differenced over 4 ms."""
    import open3d as o3d

    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor((vertices - centre).astype(np.float32)),
                        o3d.core.Tensor(triangles.astype(np.uint32)))
    return scene


def _barycentric_point(vertices: np.ndarray, corners: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """open3d's convention: p = (1 - u - v) v0 + u v1 + v v2."""
    v0, v1, v2 = (vertices[corners[:, i]] for i in range(3))
    return (1 - uv[:, :1] - uv[:, 1:]) * v0 + uv[:, :1] * v1 + uv[:, 1:] * v2


def _check_points(points_xyz) -> np.ndarray:
    pts = np.asarray(points_xyz, dtype=float)
    if pts.ndim != 2 or pts.shape[1] != 3 or not np.all(np.isfinite(pts)):
        raise InputError(f"points must be finite (n, 3) world points, got shape {pts.shape}")
    return pts


def true_surface_velocity(take_root: str | Path, frame_k: int, points_xyz: np.ndarray,
                          dt_frames: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """(velocity (n, 3) m/s, distance_to_surface (n,) m) of the fabric point nearest each point.

    frame_k is the truth slot (the frame set index of a take without dropped frames; in
    general round(FrameSet.time_s * fps)). The nearest point of the slot-k mesh and its
    barycentric coordinates come from open3d's compute_closest_points; the velocity is that
    barycentric point on the mesh of slot k + dt_frames minus it on slot k, over the slots'
    time difference. The distance says how far the point is from the surface: a velocity is
    meaningful only for points on the canopy (not on lines, hardware or stray)."""
    import open3d as o3d

    root = Path(take_root)
    truth = read_truth(root)
    dt = _slot_dt_s(truth, dt_frames)
    _check_slot(truth, root, frame_k, dt_frames)
    pts = _check_points(points_xyz)
    vert_a, vert_b, tri = _meshes(root, frame_k, dt_frames)
    centre = vert_a.mean(axis=0)
    hit = _scene(vert_a, tri, centre).compute_closest_points(o3d.core.Tensor((pts - centre).astype(np.float32)))
    corners = tri[hit["primitive_ids"].numpy().astype(np.int64)]
    uv = hit["primitive_uvs"].numpy().astype(float)
    on_a = _barycentric_point(vert_a, corners, uv)
    on_b = _barycentric_point(vert_b, corners, uv)
    return (on_b - on_a) / dt, np.linalg.norm(pts - on_a, axis=1)


def surface_point_seen(take_root: str | Path, frame_k: int, camera: Camera, uv: np.ndarray) -> np.ndarray:
    """(n, 3) the first canopy point (slot frame_k) on the camera's ray through each pixel uv
    (distorted, as recorded): the fabric an image tracker follows there. NaN where the ray
    misses the canopy. Lines and hardware are not in the mesh, so are not seen as occluders."""
    import open3d as o3d

    root = Path(take_root)
    truth = read_truth(root)
    _check_slot(truth, root, frame_k, 0)
    vert, tri = _mesh(root, frame_k)
    rays = camera.unproject(np.asarray(uv, dtype=float).reshape(-1, 2))
    centre = vert.mean(axis=0)
    origin = np.broadcast_to(camera.center - centre, rays.shape)
    cast = _scene(vert, tri, centre).cast_rays(o3d.core.Tensor(np.hstack([origin, rays]).astype(np.float32)))
    t_hit = cast["t_hit"].numpy().astype(float)
    return np.where(np.isfinite(t_hit)[:, None], camera.center + t_hit[:, None] * rays, np.nan)


def _rows(path: Path) -> list[dict]:
    if not path.is_file():
        raise InputError("missing truth file", path=path, fix="use a take made by make_uplook_take")
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def true_vent_velocity(take_root: str | Path, frame_k: int, dt_frames: int = 1) -> np.ndarray:
    """(3,) m/s: the true vent centre (truth/vent.csv) of slot k + dt_frames minus that of slot k,
    over their time difference (the same difference quotient as true_surface_velocity)."""
    root = Path(take_root)
    truth = read_truth(root)
    dt = _slot_dt_s(truth, dt_frames)
    _check_slot(truth, root, frame_k, dt_frames)
    vent = {int(r["frame"]): np.array([float(r[c]) for c in "xyz"]) for r in _rows(root / "truth" / "vent.csv")}
    return (vent[frame_k + dt_frames] - vent[frame_k]) / dt


def true_rigid_velocity(take_root: str | Path, frame_k: int, points_xyz: np.ndarray, dt_frames: int = 1,
                        *, twist: bool = True) -> np.ndarray:
    """(n, 3) m/s: the motion the points would have if the canopy moved as a solid body from
    slot k to k + dt_frames: the swing about the line confluence and (twist=True) the twist
    about the canopy axis, from truth/motion.csv; the breathing (scale) is what it leaves out.
    With twist=False only the swing: the part vent-velocity subtraction is meant to remove."""
    root = Path(take_root)
    truth = read_truth(root)
    dt = _slot_dt_s(truth, dt_frames)
    _check_slot(truth, root, frame_k, dt_frames)
    pts = _check_points(points_xyz)
    motion = {int(r["frame"]): r for r in _rows(root / "truth" / "motion.csv")}
    R_wv, _ = vehicle_to_world()
    confluence = np.asarray(truth["parachute"]["confluence_world"], dtype=float)

    def canopy_to_world(slot: int, twist_slot: int) -> np.ndarray:
        # uplook's Scene: R_wc = R_wv Rvec(swing_x, swing_y, 0) Rz(twist)
        swing = np.radians([float(motion[slot]["swing_x_deg"]), float(motion[slot]["swing_y_deg"]), 0.0])
        return R_wv @ rotation_from_rodrigues(swing) @ rot_z(np.radians(float(motion[twist_slot]["twist_deg"])))

    R_a = canopy_to_world(frame_k, frame_k)
    R_b = canopy_to_world(frame_k + dt_frames, frame_k + dt_frames if twist else frame_k)
    moved = (pts - confluence) @ (R_b @ R_a.T).T + confluence
    return (moved - pts) / dt
