"""The track files under TAKE/analysis/tracks/: one 3D table per tracked body and the
per-camera 2D tracks beside it.

    <body>.csv     frame,time_s,x,y,z,x_smooth,y_smooth,z_smooth,reproj_px,n_views,status
    <body>_2d.csv  frame,time_s,camera,camera_frame,u,v,score,reproj_px,status

Metres in the take's world frame; pixels in the OpenCV convention of the original footage
(pixel centres at integers, distorted as recorded). A rejected row keeps its frame and says
why in `status`; its coordinates are left empty, never invented.
"""
from __future__ import annotations

import csv
import io
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..footage.take import write_atomic

TRACK_COLUMNS = ["frame", "time_s", "x", "y", "z", "x_smooth", "y_smooth", "z_smooth", "reproj_px",
                 "n_views", "status"]
TRACK_2D_COLUMNS = ["frame", "time_s", "camera", "camera_frame", "u", "v", "score", "reproj_px", "status"]


def _num(value: float, digits: int) -> str:
    return "" if value is None or not math.isfinite(value) else f"{value:.{digits}f}"


def _float(text: str) -> float:
    return float(text) if text.strip() else math.nan


@dataclass
class Track3D:
    frame: np.ndarray        # (n,) frame set index = Blender scene frame
    time_s: np.ndarray
    xyz: np.ndarray          # (n, 3) NaN where rejected
    xyz_smooth: np.ndarray   # (n, 3) NaN where rejected or not smoothed
    reproj_px: np.ndarray
    n_views: np.ndarray
    status: list[str]

    @property
    def ok(self) -> np.ndarray:
        return np.array([s == "ok" for s in self.status], bool)


@dataclass
class Track2D:
    """One camera's 2D track."""
    camera: str
    frame: np.ndarray        # frame set index
    time_s: np.ndarray
    camera_frame: np.ndarray  # the camera's recorded frame index, -1 where it has none
    uv: np.ndarray           # (n, 2) NaN where not found
    score: np.ndarray
    reproj_px: np.ndarray
    status: list[str]


def write_track_csv(path: str | Path, track: Track3D) -> Path:
    out = io.StringIO()
    w = csv.writer(out, lineterminator="\n")
    w.writerow(TRACK_COLUMNS)
    for i in range(len(track.frame)):
        w.writerow([int(track.frame[i]), f"{track.time_s[i]:.9f}",
                    *(_num(v, 6) for v in track.xyz[i]), *(_num(v, 6) for v in track.xyz_smooth[i]),
                    _num(track.reproj_px[i], 4), int(track.n_views[i]), track.status[i]])
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    write_atomic(path, out.getvalue())
    return path


def write_track_2d_csv(path: str | Path, tracks: list[Track2D]) -> Path:
    rows = []
    for tr in tracks:
        for i in range(len(tr.frame)):
            rows.append((int(tr.frame[i]), tr.camera, [
                int(tr.frame[i]), f"{tr.time_s[i]:.9f}", tr.camera,
                int(tr.camera_frame[i]) if tr.camera_frame[i] >= 0 else "",
                _num(tr.uv[i, 0], 4), _num(tr.uv[i, 1], 4), _num(tr.score[i], 4),
                _num(tr.reproj_px[i], 4), tr.status[i]]))
    order = {tr.camera: c for c, tr in enumerate(tracks)}
    rows.sort(key=lambda r: (r[0], order[r[1]]))
    out = io.StringIO()
    w = csv.writer(out, lineterminator="\n")
    w.writerow(TRACK_2D_COLUMNS)
    w.writerows(r[2] for r in rows)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    write_atomic(path, out.getvalue())
    return path


def _rows(path: Path, columns: list[str]) -> list[dict]:
    if not path.is_file():
        raise InputError("no such track file", path=path, fix="run `chutescope track TAKE --target vent` first")
    with open(path, newline="") as f:
        reader = csv.DictReader(f)
        missing = [c for c in columns if c not in (reader.fieldnames or [])]
        if missing:
            raise InputError(f"the track file lacks the columns {', '.join(missing)}", path=path,
                             fix=f"a track file has the header {','.join(columns)}")
        rows = list(reader)
    return rows


def read_track_csv(path: str | Path) -> Track3D:
    path = Path(path)
    rows = _rows(path, TRACK_COLUMNS)
    try:
        return Track3D(
            frame=np.array([int(r["frame"]) for r in rows], int),
            time_s=np.array([_float(r["time_s"]) for r in rows]),
            xyz=np.array([[_float(r[c]) for c in ("x", "y", "z")] for r in rows]).reshape(-1, 3),
            xyz_smooth=np.array([[_float(r[c]) for c in ("x_smooth", "y_smooth", "z_smooth")]
                                 for r in rows]).reshape(-1, 3),
            reproj_px=np.array([_float(r["reproj_px"]) for r in rows]),
            n_views=np.array([int(r["n_views"] or 0) for r in rows], int),
            status=[r["status"] for r in rows])
    except ValueError as e:
        raise InputError(f"a value in the track file is not a number ({e})", path=path,
                         fix="re-run the tracking to rewrite the file") from None


def read_track_2d_csv(path: str | Path) -> dict[str, Track2D]:
    """Per camera (in the file's order) its 2D track."""
    path = Path(path)
    rows = _rows(path, TRACK_2D_COLUMNS)
    by_cam: dict[str, list[dict]] = {}
    for r in rows:
        by_cam.setdefault(r["camera"], []).append(r)
    out = {}
    try:
        for name, rs in by_cam.items():
            out[name] = Track2D(
                camera=name,
                frame=np.array([int(r["frame"]) for r in rs], int),
                time_s=np.array([_float(r["time_s"]) for r in rs]),
                camera_frame=np.array([int(r["camera_frame"]) if r["camera_frame"] else -1 for r in rs], int),
                uv=np.array([[_float(r["u"]), _float(r["v"])] for r in rs]).reshape(-1, 2),
                score=np.array([_float(r["score"]) for r in rs]),
                reproj_px=np.array([_float(r["reproj_px"]) for r in rs]),
                status=[r["status"] for r in rs])
    except ValueError as e:
        raise InputError(f"a value in the 2D track file is not a number ({e})", path=path,
                         fix="re-run the tracking to rewrite the file") from None
    return out
