"""The calibration job: board footage of every camera -> detections -> joint fit -> files.

Frames of different cameras show the same board placement when they are paired: by sorted
order (frame i of every camera), or by their timestamps through the take's time base. A frame
that pairs with no other camera's still counts, as a single-camera view that informs its
camera's intrinsics.
"""
from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .boards.spec import Board, load_board
from .rig_calibration import CalibrationResult, Observation, calibrate_rig
from ..errors import InputError
from ..options import JobOptions
from ..runtime.frame_runner import process_pool
from ..footage.frames import open_source
from ..geometry.rotation import rodrigues_from_rotation
from ..footage.timebase import build_time_base, read_timestamps

SINGLE_VIEW_BASE = 1_000_000  # placement ids of frames that pair with no other camera


def _detect_chunk(board: Board, path: str, camera: str, indices: list[int]) -> list[tuple]:
    """Worker: detect the board in frames `indices` of one source (no shared state)."""
    from .boards.detect import Detection, detect_board

    src = open_source(path, camera=camera)
    out = []
    for i in indices:
        found = detect_board(board, src.read(i))
        if isinstance(found, Detection):
            out.append((i, found.ids.astype(int).tolist(), found.image_points.tolist(), None))
        else:
            out.append((i, None, None, found.reason))
    return out


def detect_in_sources(board: Board, sources: dict[str, str], every: int = 1, workers: int | None = None,
                      progress=None) -> dict[str, dict[int, tuple]]:
    """{camera: {frame: (ids, points, reason)}} for every `every`-th frame of every source."""
    chunks = []
    for name, path in sources.items():
        n = len(open_source(path, camera=name))
        idx = list(range(0, n, every))
        size = max(1, len(idx) // (4 * (workers or os.cpu_count() or 1)))
        chunks += [(name, path, idx[i:i + size]) for i in range(0, len(idx), size)]
    result = {name: {} for name in sources}
    workers = workers or os.cpu_count() or 1
    total = sum(len(idx) for _, _, idx in chunks)

    def collect(name, rows):
        for i, ids, pts, reason in rows:
            result[name][i] = (ids, pts, reason)
        if progress:
            progress(sum(len(r) for r in result.values()), total, stage="board detection")

    if workers == 1:
        done = (_detect_chunk(board, p, n, idx) for n, p, idx in chunks)
        for (name, _, _), rows in zip(chunks, done):
            collect(name, rows)
        return result
    with process_pool(workers) as pool:
        futures = [(name, pool.submit(_detect_chunk, board, path, name, idx)) for name, path, idx in chunks]
        try:
            for name, fut in futures:
                collect(name, fut.result())
        except BaseException:   # cancelled (or a chunk failed): do not wait for the chunks not started
            for _, fut in futures:
                fut.cancel()
            raise
    return result


def pair_frames(names: list[str], counts: list[int], timestamps: dict[str, str] | None = None,
                fps: float | None = None) -> tuple[dict[tuple[str, int], int], dict]:
    """(camera, frame) -> placement id. By timestamps when given (frame sets of the time base),
    else by index. Unpaired frames get their own placement id."""
    placement = {}
    info = {"paired_by": "sorted order"}
    if timestamps:
        stamps = {n: read_timestamps(timestamps[n], n) for n in names if n in timestamps}
        missing = [n for n in names if n not in stamps]
        if missing:
            raise InputError(f"timestamps given for some cameras but not for {', '.join(missing)}",
                             fix="give --timestamps for every camera, or for none (pairing by sorted order)")
        tb = build_time_base(names, counts, fps=fps, timestamps=stamps, timestamp_files=timestamps)
        for c, name in enumerate(names):
            for k in np.nonzero(tb.frame_index[c] >= 0)[0]:
                placement[(name, int(tb.frame_index[c, k]))] = int(k)
        info = {"paired_by": "timestamps", "fps": tb.fps, "max_spread_s": tb.summary()["max_spread_s"]}
    else:
        for name, n in zip(names, counts):
            for i in range(n):
                placement[(name, i)] = i
    for c, (name, n) in enumerate(zip(names, counts)):
        for i in range(n):
            placement.setdefault((name, i), SINGLE_VIEW_BASE * (c + 1) + i)
    return placement, info


def run_calibration(out_dir: str | Path, board_path: str | Path, sources: dict[str, str], *,
                    timestamps: dict[str, str] | None = None, model: str = "k1k2p1p2k3", fps: float | None = None,
                    every: int = 1, workers: int | None = None, export: tuple[str, ...] = (),
                    progress=None) -> CalibrationResult:
    """Calibrate the rig from board footage and write OUTDIR/calibration.toml, report.json,
    detections.json and board_poses.csv (board -> world per placement; each file written whole
    or not at all)."""
    from ..geometry.rig_io import save_rig

    board = load_board(board_path)
    names = list(sources)
    opened = {n: open_source(p, camera=n) for n, p in sources.items()}
    counts = [len(opened[n]) for n in names]
    sizes = [opened[n].size for n in names]
    placement, pairing = pair_frames(names, counts, timestamps, fps)
    detections = detect_in_sources(board, {n: str(p) for n, p in sources.items()}, every, workers, progress)

    object_points = board.object_points()
    # exposure times of free-running cameras: the joint fit models the board's motion between them
    times = {n: read_timestamps(timestamps[n], n) for n in names} if timestamps else {}
    observations, rejected = [], {n: {} for n in names}
    for c, name in enumerate(names):
        for i, (ids, pts, reason) in sorted(detections[name].items()):
            if ids is None:
                rejected[name][reason] = rejected[name].get(reason, 0) + 1
                continue
            t = float(times[name][i]) if name in times and i < len(times[name]) else None
            observations.append(Observation(c, placement[(name, i)], np.array(ids), np.array(pts),
                                            label=f"{opened[name].describe(i)} frame {i}", time_s=t))
    result = calibrate_rig(names, sizes, observations, object_points, model=model)
    report = result.report
    report["board"] = {"file": str(board_path), "type": board.type, "columns": board.columns, "rows": board.rows,
                       "spacing_m": board.spacing_m}
    report["pairing"] = pairing
    report["placement_of_frame"] = {n: {str(i): placement[(n, i)] for i in detections[n]} for n in names}
    for cam in report["cameras"]:
        n = cam["name"]
        cam["frames_searched"] = len(detections[n])
        cam["frames_with_board"] = sum(1 for v in detections[n].values() if v[0] is not None)
        cam["rejections"] = rejected[n]

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    staged = []
    tmp = out / ".calibration.toml.partial.toml"
    save_rig(result.rig, tmp, format="anipose")
    staged.append((tmp, out / "calibration.toml"))
    for fmt in export:
        target = out / {"opencv": "calibration.yaml", "colmap": "colmap"}[fmt]
        tmp_e = out / f".{target.name}.partial{'.yaml' if fmt == 'opencv' else ''}"
        save_rig(result.rig, tmp_e, format=fmt)
        staged.append((tmp_e, target))
    poses = ["placement,rx,ry,rz,tx,ty,tz"] + [
        ",".join([str(p)] + [repr(float(v)) for v in np.r_[rodrigues_from_rotation(R), t]])
        for p, (R, t) in sorted(result.board_poses.items())]
    tmp_p = out / ".board_poses.csv.partial"
    tmp_p.write_text("\n".join(poses) + "\n")
    staged.append((tmp_p, out / "board_poses.csv"))
    for name, payload in (("report.json", report),
                          ("detections.json", {n: {str(i): {"ids": v[0], "points": v[1], "rejected": v[2]}
                                                   for i, v in sorted(d.items())} for n, d in detections.items()})):
        tmp_j = out / f".{name}.partial"
        tmp_j.write_text(json.dumps(payload, indent=1, default=float))
        staged.append((tmp_j, out / name))
    for src, dst in staged:
        if dst.is_dir():
            import shutil

            shutil.rmtree(dst)
        os.replace(src, dst)
    return result


@dataclass
class Config(JobOptions):
    """The job catalogue's options (core.jobs): the take's [calibration_footage], written to
    take.paths.calibration."""
    what = "calibration"
    model: str = "k1k2p1p2k3"
    every: int = 1
    workers: int | None = None
    export: tuple = ()


def run(take, config: Config | None = None, progress=None) -> CalibrationResult:
    config = config or Config()
    if not take.calibration_board:
        raise InputError("the take has no [calibration_footage]", path=take.file,
                         fix="add a [calibration_footage] table with the board and its footage")
    return run_calibration(take.paths.calibration, take.calibration_board,
                           {n: str(p) for n, p in take.calibration_sources.items()},
                           timestamps={n: str(p) for n, p in take.calibration_timestamps.items()} or None,
                           model=config.model, every=config.every, workers=config.workers,
                           export=tuple(config.export), progress=progress)
