"""Clouds as PLY files: one per frame and kind, binary little-endian, every per-point
attribute of cloud_store as a PLY property (x y z double; the rest as stored), so that
CloudCompare, MeshLab, open3d and Blender's PLY importer read them.

    frame_000123_pairwise.ply, frame_000123_triplet.ply   (frame = the take's frame-set index)
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..options import JobOptions
from .cloud_store import ATTRIBUTES, KINDS, Cloud, finished_frames, frame_file, read_frame_clouds

_PLY_TYPE = {np.dtype(np.float64): "double", np.dtype(np.float32): "float", np.dtype(np.uint8): "uchar",
             np.dtype(np.uint32): "uint"}


def ply_name(frame: int, kind: str) -> str:
    return f"frame_{int(frame):06d}_{kind}.ply"


def write_cloud_ply(path: str | Path, cloud: Cloud, comments: list[str] = ()) -> Path:
    fields = [("x", np.float64), ("y", np.float64), ("z", np.float64)]
    fields += [(name, dtype) for name, dtype in ATTRIBUTES.items() if name != "xyz"]
    rec = np.empty(len(cloud), dtype=[(n, np.dtype(t).newbyteorder("<")) for n, t in fields])
    rec["x"], rec["y"], rec["z"] = cloud.xyz[:, 0], cloud.xyz[:, 1], cloud.xyz[:, 2]
    for name, _ in fields[3:]:
        rec[name] = getattr(cloud, name)
    header = ["ply", "format binary_little_endian 1.0"] + [f"comment {c}" for c in comments]
    header += [f"element vertex {len(cloud)}"]
    header += [f"property {_PLY_TYPE[np.dtype(t)]} {n}" for n, t in fields] + ["end_header"]
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.partial")
    with open(tmp, "wb") as f:
        f.write(("\n".join(header) + "\n").encode("ascii"))
        f.write(rec.tobytes())
    tmp.replace(path)
    return path


def read_cloud_ply(path: str | Path) -> dict[str, np.ndarray]:
    """Read back a PLY written by write_cloud_ply (for tests and quick checks)."""
    data = Path(path).read_bytes()
    end = data.index(b"end_header\n") + len(b"end_header\n")
    lines = data[:end].decode("ascii").splitlines()
    n = next(int(line.split()[2]) for line in lines if line.startswith("element vertex"))
    inverse = {v: k for k, v in _PLY_TYPE.items()}
    fields = [(line.split()[2], inverse[line.split()[1]].newbyteorder("<")) for line in lines
              if line.startswith("property")]
    rec = np.frombuffer(data, dtype=fields, count=n, offset=end)
    return {name: rec[name].copy() for name, _ in fields}


def export_clouds(clouds_dir: str | Path, out_dir: str | Path, *, frames=None, kinds=KINDS,
                  world_frame: str = "", progress=None) -> list[Path]:
    """Every finished frame (or `frames`) of clouds_dir as PLY files in out_dir;
    progress(done, total) before each frame and after the last."""
    todo = finished_frames(clouds_dir) if frames is None else list(frames)
    written = []
    for i, k in enumerate(todo):
        if progress is not None:
            progress(i, len(todo))
        fc = read_frame_clouds(frame_file(clouds_dir, k))
        for kind in kinds:
            comments = [f"chutescope frame {k} kind {kind}", f"time_s {fc.meta.get('time_s', '')}"]
            if world_frame:
                comments.append(f"world frame: {world_frame}")
            written.append(write_cloud_ply(Path(out_dir) / ply_name(k, kind), fc.clouds[kind], comments))
    if progress is not None:
        progress(len(todo), len(todo))
    return written


@dataclass
class Config(JobOptions):
    """The job catalogue's options (core.jobs): out_dir None: take.paths.export / "ply"."""
    what = "export"
    out_dir: str | None = None
    frames: list | None = None


def run(take, config: Config | None = None, progress=None) -> dict:
    from ..errors import InputError

    config = config or Config()
    src = take.paths.clouds
    if not any(src.glob("frame_*.npz")):
        raise InputError("the take has no reconstructed clouds", path=src,
                         fix="run `bin/chutescope reconstruct TAKE` first")
    frames = None
    if config.frames is not None:
        wanted = {int(k) for k in config.frames}
        frames = [k for k in finished_frames(src) if k in wanted]
    out = Path(config.out_dir) if config.out_dir else take.paths.export / "ply"
    written = export_clouds(src, out, frames=frames, progress=progress,
                            world_frame=f"camera 1 ({take.camera_names[0]}) of {take.calibration.name}, metres")
    return {"files": [str(p) for p in written], "out_dir": str(out)}
