"""Per-frame point clouds on disk: TAKE/analysis/clouds/frame_NNNNNN.npz, one file per frame
set, written atomically so that an interrupted run leaves only whole files (a run resumes by
skipping frames whose file exists). A frame that failed leaves frame_NNNNNN.failed.json with
its reason instead, and is retried by the next run.

Each file holds both kinds of the paper's clouds (Sec. IV.C): `pairwise` (coverage: every
cleaned two-view match of every camera pair) and `triplet` (accuracy: cycle-consistent tracks
of three or more views). Per kind, arrays named `<kind>_<attribute>`:

    xyz        (n, 3) float64  world frame of the take (camera 1 of the calibration), metres
    reproj_px  (n,)   float32  RMS reprojection error over the point's views, pixels
    n_views    (n,)   uint8    cameras the point is triangulated from
    cameras    (n,)   uint32   bit c set when camera c (take order) observes the point
    intensity  (n,)   float32  mean image brightness at the observations, 0..1 of full scale
    depth_m    (n,)   float32  distance along camera 1's optical axis (world z), metres
    angle_deg  (n,)   float32  largest triangulation angle between the point's rays, degrees

and `meta`: a JSON string with frame, time_s, camera frame indices, counts per stage and
rejections by reason.
"""
from __future__ import annotations

import json
import os
import re
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import InputError

KINDS = ("pairwise", "triplet")
ATTRIBUTES = {"xyz": np.float64, "reproj_px": np.float32, "n_views": np.uint8, "cameras": np.uint32,
              "intensity": np.float32, "depth_m": np.float32, "angle_deg": np.float32}
_FRAME_FILE = re.compile(r"^frame_(\d{6,})\.npz$")
_FAILED_FILE = re.compile(r"^frame_(\d{6,})\.failed\.json$")


@dataclass
class Cloud:
    """One kind of cloud of one frame set."""

    xyz: np.ndarray
    reproj_px: np.ndarray
    n_views: np.ndarray
    cameras: np.ndarray
    intensity: np.ndarray
    depth_m: np.ndarray
    angle_deg: np.ndarray

    def __post_init__(self):
        for name, dtype in ATTRIBUTES.items():
            setattr(self, name, np.asarray(getattr(self, name), dtype=dtype))
        self.xyz = self.xyz.reshape(-1, 3)
        n = len(self.xyz)
        for name in ATTRIBUTES:
            if name != "xyz" and getattr(self, name).shape != (n,):
                raise ValueError(f"cloud attribute {name} has shape {getattr(self, name).shape}, expected ({n},)")

    def __len__(self) -> int:
        return len(self.xyz)

    @classmethod
    def empty(cls) -> "Cloud":
        return cls(**{name: np.zeros((0, 3) if name == "xyz" else 0, dtype) for name, dtype in ATTRIBUTES.items()})

    def subset(self, keep: np.ndarray) -> "Cloud":
        return Cloud(**{name: getattr(self, name)[keep] for name in ATTRIBUTES})


@dataclass
class FrameClouds:
    frame: int
    clouds: dict[str, Cloud]
    meta: dict = field(default_factory=dict)


def frame_file(clouds_dir: str | Path, frame: int) -> Path:
    return Path(clouds_dir) / f"frame_{int(frame):06d}.npz"


def failed_file(clouds_dir: str | Path, frame: int) -> Path:
    return Path(clouds_dir) / f"frame_{int(frame):06d}.failed.json"


def _atomic_write(path: Path, write) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".partial", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def write_frame_clouds(clouds_dir: str | Path, result: FrameClouds) -> Path:
    """Write one frame's clouds (and clear an earlier failure record of the frame)."""
    arrays = {}
    for kind in KINDS:
        cloud = result.clouds.get(kind, Cloud.empty())
        for name in ATTRIBUTES:
            arrays[f"{kind}_{name}"] = getattr(cloud, name)
    meta = dict(result.meta, frame=int(result.frame))
    arrays["meta"] = np.array(json.dumps(meta))
    path = frame_file(clouds_dir, result.frame)
    _atomic_write(path, lambda f: np.savez(f, **arrays))
    failed_file(clouds_dir, result.frame).unlink(missing_ok=True)
    return path


def read_frame_clouds(path: str | Path) -> FrameClouds:
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as data:
            meta = json.loads(str(data["meta"]))
            clouds = {kind: Cloud(**{name: data[f"{kind}_{name}"] for name in ATTRIBUTES}) for kind in KINDS}
    except (OSError, KeyError, ValueError) as e:
        raise InputError(f"not a readable ChuteScope cloud file ({e})", path=path,
                         fix="delete it and run reconstruct again for this frame") from e
    return FrameClouds(frame=int(meta["frame"]), clouds=clouds, meta=meta)


def write_failure(clouds_dir: str | Path, frame: int, reason: str, **details) -> Path:
    path = failed_file(clouds_dir, frame)
    text = json.dumps(dict(details, frame=int(frame), reason=str(reason)), indent=1).encode()
    _atomic_write(path, lambda f: f.write(text))
    return path


def read_failure(path: str | Path) -> dict:
    return json.loads(Path(path).read_text())


def finished_frames(clouds_dir: str | Path) -> list[int]:
    d = Path(clouds_dir)
    if not d.is_dir():
        return []
    return sorted(int(m.group(1)) for p in d.iterdir() if (m := _FRAME_FILE.match(p.name)))


def failed_frames(clouds_dir: str | Path) -> list[int]:
    d = Path(clouds_dir)
    if not d.is_dir():
        return []
    return sorted(int(m.group(1)) for p in d.iterdir() if (m := _FAILED_FILE.match(p.name)))
