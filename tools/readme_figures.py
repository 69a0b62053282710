"""Make docs/demo_cameras.jpg: one synchronized frame set of the demo take, each camera's
footage with the true vent centre projected through the take's calibration (red cross).
Run after `bin/chutescope demo`: .venv/bin/python tools/readme_figures.py [demo/take] [set]"""
import csv
import sys
from pathlib import Path

import cv2
import numpy as np

from chutescope.core.footage.take import load_take

take = load_take(sys.argv[1] if len(sys.argv) > 1 else "demo/take")
k = int(sys.argv[2]) if len(sys.argv) > 2 else 10
vent = {int(r["frame"]): [float(r[a]) for a in "xyz"] for r in csv.DictReader(open(take.root / "truth" / "vent.csv"))}
tiles = []
fs = take.time_base.frame_set(k)
for cam in take.rig:
    src = take.sources[cam.name]
    i = fs.frames[cam.name]
    img = np.zeros((src.height, src.width), np.uint8) if i is None else \
        (np.clip(src.read(i) / src.full_scale, 0, 1) * 255).astype(np.uint8)
    img = cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)
    u, v = cam.project(np.array([vent[k]]))[0] + 0.5
    cv2.drawMarker(img, (int(u), int(v)), (0, 0, 255), cv2.MARKER_CROSS, 10, 1)
    cv2.putText(img, f"{cam.name}  set {k}  frame {i}", (6, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 200, 255), 1)
    tiles.append(img)
Path("docs").mkdir(exist_ok=True)
cv2.imwrite("docs/demo_cameras.jpg", np.hstack(tiles), [cv2.IMWRITE_JPEG_QUALITY, 88])
print("wrote docs/demo_cameras.jpg")
