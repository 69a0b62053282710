"""Hand guidance where the automatic tracking fails (paper 000: "guide the tracking manually
through these difficult scenes": the sun in view, occlusions, a canopy leaving the frame).

A hint is a position a person marked on one camera's frame: in Blender a clip marker on a track
named after the target, from the command line a CSV (`--hints FILE`):

    frame,camera,target,u,v,locked

frame = frame set, camera = a camera of the take, target = what the marker is on (ground
cameras: canopy, payload; the upward camera: its two panel colours), u, v = pixel (OpenCV
convention), locked = 1 when the marker is the measurement itself, 0 when it only shows where
to look. A locked marker is taken as the measurement (status `manual`); an unlocked one
restricts the search to around it on a frame where the automatic measurement failed (status
`guided` when the search then succeeds there).
"""
from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path

from ..errors import InputError

COLUMNS = ["frame", "camera", "target", "u", "v", "locked"]
GUIDED = "guided"
MANUAL = "manual"


@dataclass(frozen=True)
class Hint:
    frame: int
    camera: str
    target: str
    u: float
    v: float
    locked: bool

    @property
    def uv(self) -> tuple[float, float]:
        return (self.u, self.v)


def read_hints_csv(path: str | Path, *, cameras, targets, n_frames: int) -> list[Hint]:
    """The hints of a CSV, checked: every row's camera one of `cameras`, target one of
    `targets`, frame within 0..n_frames-1, u and v numbers, locked 0 or 1. InputError naming
    the file and line otherwise."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as e:
        raise InputError(f"cannot read the hints file: {e.strerror or e}", path=path,
                         fix="give a CSV with the columns " + ",".join(COLUMNS)) from None
    rows = list(csv.reader(text.splitlines()))
    if not rows or [c.strip() for c in rows[0]] != COLUMNS:
        raise InputError(f"the hints file's header is {','.join(rows[0]) if rows else 'missing'}", path=path,
                         fix="its first line must be " + ",".join(COLUMNS))
    hints = []
    for line, row in enumerate(rows[1:], start=2):
        if not any(c.strip() for c in row):
            continue
        where = f"line {line}"
        if len(row) != len(COLUMNS):
            raise InputError(f"{where} has {len(row)} fields, not {len(COLUMNS)}", path=path,
                             fix="give " + ",".join(COLUMNS) + " on every line")
        f, cam, target, u, v, locked = (c.strip() for c in row)
        try:
            frame, uu, vv = int(f), float(u), float(v)
        except ValueError:
            raise InputError(f"{where}: frame {f!r}, u {u!r}, v {v!r} are not numbers", path=path,
                             fix="frame is a frame set index, u and v pixels") from None
        if not (0 <= frame < n_frames):
            raise InputError(f"{where}: frame set {frame} is outside the take's 0..{n_frames - 1}", path=path,
                             frame=frame, fix="give the frame set the marker was put on")
        if cam not in cameras:
            raise InputError(f"{where}: camera {cam!r} is not one of the take's ({', '.join(cameras)})", path=path,
                             camera=cam, fix="name the camera as in take.toml")
        if target not in targets:
            raise InputError(f"{where}: target {target!r} is not one of {', '.join(targets)}", path=path,
                             fix="name what the marker is on")
        if not (math.isfinite(uu) and math.isfinite(vv)):
            raise InputError(f"{where}: u, v must be finite pixels", path=path, camera=cam, frame=frame,
                             fix="give the marker's pixel position")
        if locked not in ("0", "1"):
            raise InputError(f"{where}: locked is {locked!r}, not 0 or 1", path=path,
                             fix="1: the marker is the measurement; 0: it shows where to look")
        hints.append(Hint(frame, cam, target, uu, vv, locked == "1"))
    return hints


def write_hints_csv(path: str | Path, hints: list[Hint]) -> Path:
    """The hints as the CSV read_hints_csv reads (Blender's clip markers go to the job so)."""
    path = Path(path)
    lines = [",".join(COLUMNS)] + [f"{h.frame},{h.camera},{h.target},{h.u:.4f},{h.v:.4f},{int(h.locked)}"
                                   for h in hints]
    path.write_text("\n".join(lines) + "\n")
    return path
