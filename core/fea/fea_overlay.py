"""The FEA overlay's data: the comparison at any placement of the FEA surface, the files of a
`fea` run read back, and everything the Blender overlay shows, prepared off Blender's thread.

    compare_at_transform(take, mesh_path, frame, T_world, *, units="m", kind="triplet", mesh=None)
        -> dict(frame, transform, stats, distances, xyz, mesh, units, kind)
    read_alignment(take) -> {frame: 4x4 FEA -> world}         (TAKE/analysis/fea/alignment.json)
    read_alignment_file(take) -> the whole alignment.json
    read_comparison(take) -> {frame: {n_points, mean_signed_m, ... p95_m}}   (comparison.csv)
    frame_points(take, frame, kind="triplet") -> (n, 3) finite world points of one frame set
    is_series(path) -> bool; series_schedule(n_steps, frames) -> {frame: step index}
    prepare_overlay(take, mesh_path, *, units, align, kind, progress) -> dict (below)
    color_range_m(distances) -> the colour scale's half range (95th percentile of |d|)

compare_at_transform is the comparison of core/fea/fea_job.py for one frame set under a transform
the caller gives (the user's placement of the overlay in Blender, say) instead of the one the
alignment found: the same points (the frame's `kind` cloud, non-finite points left out, in
file order), the same SurfaceQuery signed distance (positive on the side the FEA normals point
to) and the same statistics (the comparison.csv columns). T_world maps FEA coordinates
(metres, as core/meshes/fea_mesh.py reads the file with `units`) to the take's world frame; any
affine map with a positive determinant is accepted (a mirror would turn the normals inward,
so it is refused).

Time series (a folder of step files or a .pvd; core/meshes/fea_mesh.py read_fea_series): step j is
compared with the j-th frame set that has a cloud (in order), the last step with every frame
set after it; the .pvd times are recorded but not used to place the steps in time (the
simulation and the take share no time origin). prepare_overlay runs core/fea/fea_job.run_fea once
per step on its frame sets and merges the per-step results into the usual comparison.csv,
alignment.json (with a "series" entry naming each step's file and frames) and histogram.png.

prepare_overlay(...) returns
    summary        run_fea's summary (merged for a series)
    steps          [{key, path, vertices (n,3), triangles (m,3), frames [compared frame sets]}]
    transforms     {frame: 4x4} of the frames compared
    step_of_frame  {frame: step index}
    frames         {frame: compare_at_transform result}   (xyz, distances, stats)
    range_m        the colour scale's half range over the window
"""
from __future__ import annotations

import csv
import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..reconstruction.cloud_store import KINDS, finished_frames, frame_file, read_frame_clouds
from ..errors import InputError
from .fea_compare import STAT_COLUMNS, SurfaceQuery, distance_stats
from .fea_job import csv_number, histogram_png, take_root   # one histogram, number format and take root
from ..footage.take_paths import TakePaths
from ..options import JobOptions

FEA_DIR = "fea"
COMPARISON_FILE = "comparison.csv"
ALIGNMENT_FILE = "alignment.json"
HISTOGRAM_FILE = "histogram.png"
RANGE_PERCENTILE = 95.0
MIN_RANGE_M = 1e-3


def fea_dir(take) -> Path:
    return TakePaths.of(take_root(take)).fea


def _fix_run(take) -> str:
    return f"press Overlay FEA (or run `bin/chutescope fea {take_root(take)} --mesh FILE`)"


# ---------------------------------------------------------------------------- files of a run

def read_alignment_file(take) -> dict:
    path = fea_dir(take) / ALIGNMENT_FILE
    if not path.is_file():
        raise InputError("no FEA alignment yet", path=path, fix=_fix_run(take))
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, ValueError) as exc:
        raise InputError(f"not a readable alignment.json ({exc})", path=path, fix=_fix_run(take)) from None
    if not isinstance(data, dict) or not isinstance(data.get("per_frame"), dict):
        raise InputError("alignment.json has no per_frame transforms", path=path, fix=_fix_run(take))
    return data


def read_alignment(take) -> dict[int, np.ndarray]:
    """{frame set: 4x4 FEA -> world} of every frame the last `fea` run compared."""
    data = read_alignment_file(take)
    path = fea_dir(take) / ALIGNMENT_FILE
    out = {}
    for key, entry in data["per_frame"].items():
        try:
            k = int(key)
            T = np.asarray(entry["transform"], float)
        except (KeyError, TypeError, ValueError):
            raise InputError(f"frame {key!r} has no readable transform", path=path, fix=_fix_run(take)) from None
        if T.shape != (4, 4) or not np.all(np.isfinite(T)):
            raise InputError(f"frame {k}: the transform is not a finite 4x4 matrix", path=path, fix=_fix_run(take))
        out[k] = T
    return dict(sorted(out.items()))


def read_comparison(take) -> dict[int, dict]:
    """{frame set: {column: value}} of comparison.csv (n_points an int, the rest floats, NaN
    for an empty cell)."""
    path = fea_dir(take) / COMPARISON_FILE
    if not path.is_file():
        raise InputError("no FEA comparison yet", path=path, fix=_fix_run(take))
    try:
        with open(path, newline="", encoding="utf-8") as f:
            rows = [r for r in csv.reader(f) if any(c.strip() for c in r)]
    except (OSError, UnicodeDecodeError, csv.Error) as exc:
        raise InputError(f"cannot be read: {exc}", path=path, fix=_fix_run(take)) from None
    if not rows:
        raise InputError("empty file (no header)", path=path, fix=_fix_run(take))
    header = [c.strip() for c in rows[0]]
    missing = [c for c in ("frame",) + STAT_COLUMNS if c not in header]
    if missing:
        raise InputError(f"the header lacks {', '.join(missing)}", path=path, fix=_fix_run(take))
    out = {}
    for line, row in enumerate(rows[1:], start=2):
        if len(row) != len(header):
            raise InputError(f"line {line} has {len(row)} cells, the header {len(header)}", path=path,
                             fix=_fix_run(take))
        cell = dict(zip(header, (c.strip() for c in row)))
        try:
            k = int(cell["frame"])
            stats = {c: (float(cell[c]) if cell[c] else math.nan) for c in STAT_COLUMNS}
            stats["n_points"] = int(stats["n_points"]) if math.isfinite(stats["n_points"]) else 0
        except ValueError:
            raise InputError(f"line {line}: not a number", path=path, fix=_fix_run(take)) from None
        out[k] = stats
    return dict(sorted(out.items()))


# ---------------------------------------------------------------------------- one comparison

def frame_points(take, frame: int, kind: str = "triplet") -> np.ndarray:
    """The finite world points of frame set `frame`'s `kind` cloud, in file order."""
    if kind not in KINDS:
        raise InputError(f"unknown cloud kind {kind!r}", fix=f"choose one of {', '.join(KINDS)}")
    clouds_dir = TakePaths.of(take_root(take)).clouds
    path = frame_file(clouds_dir, int(frame))
    if not path.is_file():
        raise InputError(f"frame set {int(frame)} has no point cloud", path=path, frame=int(frame),
                         fix="reconstruct that frame set, or choose a frame that has a cloud")
    xyz = np.asarray(read_frame_clouds(path).clouds[kind].xyz, float).reshape(-1, 3)
    return xyz[np.all(np.isfinite(xyz), axis=1)]


def _check_transform(T) -> np.ndarray:
    try:
        T = np.asarray(T, float)
    except (TypeError, ValueError):
        raise InputError("the FEA -> world transform is not a 4x4 matrix of numbers") from None
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        raise InputError(f"the FEA -> world transform must be a finite 4x4 matrix (got shape {T.shape})")
    if not np.allclose(T[3], [0, 0, 0, 1], atol=1e-9):
        raise InputError("the FEA -> world transform is not affine (its last row is not 0 0 0 1)")
    det = float(np.linalg.det(T[:3, :3]))
    if not det > 1e-12:
        raise InputError(f"the FEA -> world transform has determinant {det:.3g}: a mirrored or flattened "
                         "surface has no outward side", fix="undo the negative or zero scale of the overlay")
    return T


def compare_at_transform(take, mesh_path, frame: int, T_world, *, units: str = "m", kind: str = "triplet",
                         mesh=None, points=None) -> dict:
    """Signed distances of frame set `frame`'s measured points to the FEA surface of `mesh_path`
    (read with `units`; or the SurfaceMesh `mesh` already read) placed by the 4x4 FEA -> world
    `T_world`. `points` overrides the frame's cloud (the frame is then only a label)."""
    T = _check_transform(T_world)
    if mesh is None:
        from ..meshes.fea_mesh import read_fea_mesh
        mesh = read_fea_mesh(mesh_path, units=units)
    xyz = frame_points(take, frame, kind) if points is None else np.asarray(points, float).reshape(-1, 3)
    if len(xyz) == 0:
        raise InputError(f"frame set {int(frame)}'s {kind} cloud has no points to compare", frame=int(frame),
                         fix="choose a frame whose cloud has points")
    d, _ = SurfaceQuery(mesh, T).signed_distance(xyz)
    return {"frame": int(frame), "transform": T, "stats": distance_stats(d), "distances": d, "xyz": xyz,
            "mesh": None if mesh_path is None else str(mesh_path), "units": units, "kind": kind}


def color_range_m(distances) -> float:
    """Half range of the diverging colour scale: the 95th percentile of |d| over the window
    (at least 1 mm)."""
    parts = [np.asarray(d, float).ravel() for d in distances]
    d = np.concatenate(parts) if parts else np.zeros(0)
    d = np.abs(d[np.isfinite(d)])
    if len(d) == 0:
        return MIN_RANGE_M
    return max(float(np.percentile(d, RANGE_PERCENTILE)), MIN_RANGE_M)


# ---------------------------------------------------------------------------- time series

def is_series(path) -> bool:
    p = Path(path)
    return p.is_dir() or p.suffix.lower() == ".pvd"


def series_schedule(n_steps: int, frames) -> dict[int, int]:
    """{frame: step}: step j for the j-th frame (sorted), the last step for the frames after."""
    if n_steps < 1:
        raise InputError("the FEA series has no steps")
    return {int(k): min(j, n_steps - 1) for j, k in enumerate(sorted(int(f) for f in frames))}


def _merge_series(take, path: Path, steps, runs: dict, failed: dict, units, align, kind) -> dict:
    """One comparison.csv / alignment.json / histogram.png for the per-step runs."""
    from .fea_job import COLUMNS

    per_frame, series = {}, []
    for j, (key, step_path) in enumerate(steps):
        run = runs.get(j)
        series.append({"step": key, "file": str(step_path),
                       "frames": [] if run is None else [int(k) for k in run["per_frame"]]})
        if run is not None:
            per_frame.update({int(k): v for k, v in run["per_frame"].items()})
            failed.update({int(k): v for k, v in run.get("failed", {}).items()})
    if not per_frame:
        raise InputError(f"no frame could be compared ({'; '.join(f'{k}: {w}' for k, w in sorted(failed.items()))})",
                         path=path, fix="check the units and the meshes, and that the vent is tracked")
    per_frame = dict(sorted(per_frame.items()))
    out = fea_dir(take)
    out.mkdir(parents=True, exist_ok=True)
    with open(out / COMPARISON_FILE, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(COLUMNS)
        for k, v in per_frame.items():
            st = v["stats"]
            w.writerow([k, st["n_points"]] + [csv_number(st[c]) for c in STAT_COLUMNS[1:]])
    diffs = [{key: v["fea_extent"][key] - v["measured_extent"][key] for key in v["fea_extent"]}
             for v in per_frame.values() if "fea_extent" in v and "measured_extent" in v]
    first = next(iter(runs.values()))
    summary = {**first, "mesh": str(path), "units": units, "align": align, "kind": kind,
               "frames": list(per_frame), "failed": {str(k): v for k, v in sorted(failed.items())},
               "extent_differences_median": {f"fea_minus_measured_{key}": float(np.median([e[key] for e in diffs]))
                                             for key in (diffs[0] if diffs else {})},
               "series": series, "per_frame": {str(k): v for k, v in per_frame.items()}}
    summary.pop("comparison_csv", None)
    summary.pop("mesh_info", None)
    return summary


def _finish_series_files(take, summary: dict, pooled: np.ndarray, title: str) -> None:
    out = fea_dir(take)
    summary["window"] = distance_stats(pooled)
    (out / ALIGNMENT_FILE).write_text(json.dumps(summary, indent=1, default=str))
    histogram_png(out / HISTOGRAM_FILE, pooled, title)
    summary["comparison_csv"] = str(out / COMPARISON_FILE)


# ---------------------------------------------------------------------------- the overlay's data

def prepare_overlay(take, mesh_path, *, units: str = "m", align: str = "icp", kind: str = "triplet",
                    progress=None) -> dict:
    """Run the FEA comparison (core/fea/fea_job.run_fea; per step for a series) and gather what the
    Blender overlay shows (module docstring). Raises InputError on bad input."""
    from .fea_job import run_fea
    from ..meshes.fea_mesh import iter_fea_series, read_fea_mesh

    path = Path(mesh_path)
    if not path.exists():
        raise InputError("FEA mesh not found", path=path,
                         fix="choose the FEA canopy file (or a folder of step files, or a .pvd)")
    if kind not in KINDS:
        raise InputError(f"unknown cloud kind {kind!r}", fix=f"choose one of {', '.join(KINDS)}")
    if is_series(path):
        meshes = list(iter_fea_series(path, units=units))       # refuses mixed units across steps
        steps = [(key, m.source) for key, m in meshes]
        clouds_dir = TakePaths.of(take_root(take)).clouds
        done = finished_frames(clouds_dir) if clouds_dir.is_dir() else []
        if not done:
            raise InputError("the take has no point clouds", path=clouds_dir,
                             fix=f"run `bin/chutescope reconstruct {take_root(take)}` first")
        schedule = series_schedule(len(steps), done)
        runs, failed = {}, {}
        for j, (_key, step_path) in enumerate(steps):
            frames = [k for k, s in schedule.items() if s == j]
            if not frames:
                continue
            try:
                runs[j] = run_fea(take, step_path, units=units, align=align, frames=frames, kind=kind,
                                  progress=progress)
            except InputError as exc:
                if "vent track" in exc.what:   # the same for every step: stop
                    raise
                failed.update({k: exc.what for k in frames})
        summary = _merge_series(take, path, steps, runs, failed, units, align, kind)
    else:
        summary = run_fea(take, path, units=units, align=align, kind=kind, progress=progress)
        meshes = [(None, read_fea_mesh(path, units=units))]
        steps = [(None, path)]
        schedule = {int(k): 0 for k in summary["per_frame"]}

    transforms = {int(k): np.asarray(v["transform"], float) for k, v in summary["per_frame"].items()}
    step_of_frame = {k: schedule[k] for k in transforms}
    frames, pooled = {}, []
    cache: dict[tuple, SurfaceQuery] = {}
    for i, (k, T) in enumerate(sorted(transforms.items())):
        j = step_of_frame[k]
        mesh = meshes[j][1]
        key = (j, T.tobytes())
        if key not in cache:      # "none": one surface for every frame
            cache.clear()
            cache[key] = SurfaceQuery(mesh, T)
        xyz = frame_points(take, k, kind)
        d, _ = cache[key].signed_distance(xyz)
        frames[k] = {"frame": k, "transform": T, "stats": distance_stats(d), "distances": d, "xyz": xyz,
                     "mesh": str(steps[j][1]), "units": units, "kind": kind}
        pooled.append(d)
        if progress:
            progress(i + 1, len(transforms), stage="colouring the cloud")
    if is_series(path):
        _finish_series_files(take, summary, np.concatenate(pooled),
                             f"{path.name}: {len(frames)} frame(s), {len(steps)} steps, align {align}")
    out_steps = [{"key": key, "path": str(p), "vertices": np.asarray(m.vertices, float),
                  "triangles": np.asarray(m.triangles, np.int64),
                  "frames": sorted(k for k, s in step_of_frame.items() if s == j)}
                 for j, ((key, p), (_k, m)) in enumerate(zip(steps, meshes))]
    return {"summary": summary, "steps": out_steps, "transforms": transforms, "step_of_frame": step_of_frame,
            "frames": frames, "range_m": color_range_m(pooled), "units": units, "align": align, "kind": kind,
            "mesh": str(path), "series": is_series(path)}


@dataclass
class OverlayConfig(JobOptions):
    """The job catalogue's options for Blender's overlay (core.jobs "fea-overlay")."""
    what = "FEA overlay"
    mesh: str = ""
    units: str = "m"
    align: str = "icp"
    kind: str = "triplet"


def run_overlay(take, config: OverlayConfig, progress=None) -> dict:
    return prepare_overlay(take, config.mesh, units=config.units, align=config.align, kind=config.kind,
                           progress=progress)
