"""What the truth of a synthetic uplook take says about each camera's view of the vent:
where its centre projects, and how many suspension lines cross the hole in that view.

The lines run from the skirt to the line confluence, which every camera sees near the
vent; so some lines cross the hole in most views (the paper's main cause of rejected vent
coordinates). The scene is rebuilt from the take's recorded generator parameters (seed,
motion draw), without rendering, so that accuracy can be stated per occlusion level.
"""
from __future__ import annotations

import csv
import tomllib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..geometry.rig_io import load_rig
from . import dgb_canopy as dgb
from .uplook import Motion, Scene, vehicle_to_world
from ..footage.take_paths import TakePaths


@dataclass
class VentViews:
    slots: np.ndarray            # (n,) slot index
    xyz: np.ndarray              # (n, 3) true vent centre, world frame
    uv: dict                     # camera -> (n, 2) projection of the true vent centre (true camera)
    radius_px: dict              # camera -> (n,) radius of the projected vent rim
    lines_crossing: dict         # camera -> (n,) suspension lines whose image enters the hole


def _segment_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distance from point p (2,) to 2D segments a->b (m, 2)."""
    ab = b - a
    t = np.clip(np.einsum("mi,mi->m", p - a, ab) / np.maximum(np.einsum("mi,mi->m", ab, ab), 1e-12), 0, 1)
    return np.linalg.norm(a + t[:, None] * ab - p, axis=1)


def vent_views(take_root: str | Path) -> VentViews:
    root = Path(take_root)
    truth = tomllib.loads((root / "truth" / "truth.toml").read_text())
    seed = int(truth["seed"])
    draws = int(truth["motion"]["draws"])
    fps = float(truth["parameters"]["fps"])
    rig = load_rig(root / "truth" / "cameras_true.toml")
    dims, shape = dgb.DGBDimensions(), dgb.InflatedShape()
    motion = Motion.from_seed(seed, draws - 1)
    R_wv, t_wv = vehicle_to_world()
    confluence_v = np.array([0.0, 0.0, dgb.confluence_heights(dims, shape)[1]])
    with open(root / "truth" / "vent.csv", newline="") as f:
        vent_rows = list(csv.DictReader(f))
    slots = np.array([int(r["frame"]) for r in vent_rows])
    xyz = np.array([[float(r[a]) for a in "xyz"] for r in vent_rows]).reshape(-1, 3)
    uv = {c.name: np.zeros((len(slots), 2)) for c in rig}
    radius = {c.name: np.zeros(len(slots)) for c in rig}
    crossing = {c.name: np.zeros(len(slots), int) for c in rig}
    for j, k in enumerate(slots):
        sc = Scene(dims, shape, motion, k / fps, R_wv, t_wv, confluence_v)
        if np.linalg.norm(xyz[j] - sc.vent) > 1e-4:
            raise ValueError(f"{root}: rebuilt scene of slot {k} does not match truth/vent.csv")
        rim = sc.vertices[sc.mesh.ring("vent")]
        lines = dgb.suspension_lines(sc.mesh)
        lines_w = sc.to_world(lines.reshape(-1, 3)).reshape(-1, 2, 3)
        for cam in rig:
            c = cam.project(sc.vent[None])[0]
            r = float(np.linalg.norm(cam.project(rim) - c, axis=1).mean())
            a, b = cam.project(lines_w[:, 0]), cam.project(lines_w[:, 1])
            uv[cam.name][j], radius[cam.name][j] = c, r
            crossing[cam.name][j] = int((_segment_distance(c, a, b) < r + 1.0).sum())
    return VentViews(slots, xyz, uv, radius, crossing)


def _projection_jacobian(cam, X: np.ndarray, eps: float = 1e-4) -> np.ndarray:
    """(2, 3) derivative of the camera's pixel projection at X (numerical)."""
    J = np.empty((2, 3))
    for a in range(3):
        d = np.zeros(3)
        d[a] = eps
        J[:, a] = (cam.project((X + d)[None])[0] - cam.project((X - d)[None])[0]) / (2 * eps)
    return J


def vent_track_accuracy(take_root: str | Path, tracks_dir: str | Path | None = None) -> dict:
    """The vent track of a synthetic take against its truth.

    2D: each used view's position against the true vent centre projected through the true
    camera, RMS per camera and per number of suspension lines crossing the hole. 3D: the raw
    and the distance-smoothed points against the true centre, split into depth (along the
    line of sight from the rig origin) and lateral (across it), beside what the rig geometry
    allows with the measured 2D error: sigma^2 (J^T J)^-1 of the views used, per frame."""
    from ..geometry.camera import Rig
    from ..tracking.track_files import read_track_2d_csv, read_track_csv

    root = Path(take_root)
    tdir = Path(tracks_dir) if tracks_dir else TakePaths.of(root).tracks
    track = read_track_csv(tdir / "vent.csv")
    views2d = read_track_2d_csv(tdir / "vent_2d.csv")
    vv = vent_views(root)
    truth = tomllib.loads((root / "truth" / "truth.toml").read_text())
    fps = float(truth["parameters"]["fps"])
    rig_true = load_rig(root / "truth" / "cameras_true.toml")
    slot_of = {int(s): j for j, s in enumerate(vv.slots)}
    rows = {int(k): vv.xyz[j] for j, k in enumerate(vv.slots)}   # slot -> true vent centre

    def slot(t):
        return int(round(t * fps))

    bins = [(0, 8), (9, 10), (11, 14), (15, 29), (30, 10 ** 6)]
    err2d, per_bin = {}, {f"{a}-{b}" if b < 10 ** 6 else f"{a}+": [] for a, b in bins}
    used_err = []
    for name, tr in views2d.items():
        e = []
        for i in range(len(tr.frame)):
            if tr.status[i] != "ok" or not np.all(np.isfinite(tr.uv[i])):
                continue
            j = slot_of[slot(tr.time_s[i])]
            d = tr.uv[i] - vv.uv[name][j]
            e.append(d)
            n_lines = vv.lines_crossing[name][j]
            for (a, b), key in zip(bins, per_bin):
                if a <= n_lines <= b:
                    per_bin[key].append(d)
        e = np.array(e).reshape(-1, 2)
        used_err.append(e)
        err2d[name] = {"n": len(e), "rms_px": float(np.sqrt((e ** 2).sum(1).mean())) if len(e) else None,
                       "mean_px": e.mean(0).tolist() if len(e) else None}
    all_e = np.concatenate(used_err) if used_err else np.zeros((0, 2))
    sigma_axis = float(np.sqrt((all_e ** 2).mean())) if len(all_e) else float("nan")   # per image axis
    by_lines = {k: {"n": len(v), "rms_px": float(np.sqrt((np.array(v) ** 2).sum(1).mean())) if v else None}
                for k, v in per_bin.items()}

    origin = Rig(list(rig_true)).rig_frame()[1]
    out3d = {}
    for label, xyz in (("raw", track.xyz), ("smooth", track.xyz_smooth)):
        dep, lat = [], []
        for i in range(len(track.frame)):
            if not np.all(np.isfinite(xyz[i])):
                continue
            X = rows[slot(track.time_s[i])]
            los = (X - origin) / np.linalg.norm(X - origin)
            d = xyz[i] - X
            dep.append(d @ los)
            lat.append(np.linalg.norm(d - (d @ los) * los))
        dep, lat = np.array(dep), np.array(lat)
        out3d[label] = {"n": len(dep), "depth_rms_m": float(np.sqrt(np.mean(dep ** 2))) if len(dep) else None,
                        "depth_mean_m": float(dep.mean()) if len(dep) else None,
                        "lateral_rms_m": float(np.sqrt(np.mean(lat ** 2))) if len(lat) else None}
    # the geometry's bound at the measured 2D error, for the views each frame used
    bd, bl = [], []
    for i in range(len(track.frame)):
        if not track.ok[i]:
            continue
        X = rows[slot(track.time_s[i])]
        used = [n for n, tr in views2d.items() if tr.status[i] == "ok"]
        if len(used) < 2:
            continue
        J = np.concatenate([_projection_jacobian(rig_true[n], X) for n in used])
        cov = sigma_axis ** 2 * np.linalg.inv(J.T @ J)
        los = (X - origin) / np.linalg.norm(X - origin)
        vd = float(los @ cov @ los)
        bd.append(vd)
        bl.append(float(np.trace(cov)) - vd)
    bound = {"depth_rms_m": float(np.sqrt(np.mean(bd))) if bd else None,
             "lateral_rms_m": float(np.sqrt(np.mean(bl))) if bl else None,
             "sigma_px_per_axis": sigma_axis}
    n_frames = len(track.frame)
    return {"frames": n_frames, "frames_ok": int(track.ok.sum()),
            "rejected_fraction": float(1 - track.ok.sum() / max(n_frames, 1)),
            "views_2d": err2d, "views_2d_by_lines_crossing": by_lines, "points_3d": out3d, "bound": bound}
