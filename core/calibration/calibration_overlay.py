"""Calibration footage with its detections drawn on it: detected points (green), the same
points reprojected through the fitted rig and board pose (red crosses), rejected frames named.
One PNG per frame, numbered like the footage, for viewers (Blender shows them behind the
cameras)."""
from __future__ import annotations

import csv
import json
from pathlib import Path

import cv2
import numpy as np

from ..footage.aligned_footage import display_frame
from .boards.spec import load_board
from ..footage.frames import open_source
from ..geometry.rig_io import load_rig
from ..geometry.rotation import rotation_from_rodrigues


def write_overlays(calib_dir: str | Path, sources: dict[str, str | Path], board_path: str | Path,
                   out_dir: str | Path | None = None) -> dict[str, Path]:
    """{camera: first overlay file}. Needs the calibrate command's outputs in calib_dir."""
    calib_dir = Path(calib_dir)
    out_root = Path(out_dir) if out_dir else calib_dir / "overlay"
    detections = json.loads((calib_dir / "detections.json").read_text())
    report = json.loads((calib_dir / "report.json").read_text())
    rig = load_rig(calib_dir / "calibration.toml")
    board_points = load_board(board_path).object_points()
    poses = {}
    with (calib_dir / "board_poses.csv").open() as fh:
        for row in csv.DictReader(fh):
            poses[int(row["placement"])] = (rotation_from_rodrigues([float(row[k]) for k in ("rx", "ry", "rz")]),
                                            np.array([float(row[k]) for k in ("tx", "ty", "tz")]))
    first = {}
    for name, path in sources.items():
        src = open_source(path, camera=name)
        cam = rig[name]
        folder = out_root / name
        folder.mkdir(parents=True, exist_ok=True)
        placement_of = report.get("placement_of_frame", {}).get(name, {})
        for i in range(len(src)):
            frame = src.read(i)
            img = display_frame(frame, src.full_scale) if frame.dtype != np.uint8 else frame
            img = cv2.cvtColor(img, cv2.COLOR_GRAY2BGR) if img.ndim == 2 else img.copy()
            det = detections.get(name, {}).get(str(i))
            if det and det["ids"] is not None:
                pts = np.array(det["points"])
                for u, v in pts:
                    cv2.circle(img, (int(round(u * 4)), int(round(v * 4))), 12, (0, 220, 0), 1, cv2.LINE_AA, shift=2)
                p = placement_of.get(str(i))
                if p is not None and int(p) in poses:
                    R, t = poses[int(p)]
                    uv = cam.project(board_points[det["ids"]] @ R.T + t)
                    err = np.linalg.norm(uv - pts, axis=1)
                    for (u, v) in uv:
                        cv2.drawMarker(img, (int(round(u)), int(round(v))), (0, 0, 255), cv2.MARKER_CROSS, 6, 1)
                    label = f"{name} frame {i}: {len(pts)} points, reprojection RMS {np.sqrt(np.mean(err ** 2)):.2f} px"
                else:
                    label = f"{name} frame {i}: {len(pts)} points"
            else:
                label = f"{name} frame {i}: {det['rejected'] if det else 'not searched'}"
            cv2.putText(img, label, (6, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 200, 255), 1, cv2.LINE_AA)
            cv2.imwrite(str(folder / f"{i:06d}.png"), img)
        first[name] = folder / f"{0:06d}.png"
    return first
