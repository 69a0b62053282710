"""The README's figures, made from a take's results (nothing here reads the truth unless it says so).

    .venv/bin/python tools/readme_figures.py cameras [TAKE] [--set K]
        docs/demo_cameras.jpg: one synchronized frame set, each camera's footage with the true
        vent centre projected through the take's calibration (red cross; a synthetic take's truth)
    .venv/bin/python tools/readme_figures.py clouds TAKE [--set K] [--out docs/figures]
        clouds_through_cam1.jpg: camera 1's footage of frame set K with that set's triplet and
        pairwise points projected through the rig that made them, coloured by depth, and the
        tracked vent (white ring); clouds_side.png: the same points seen from the side (across
        camera 1's line of sight), coloured by the same depth. Run after `bin/chutescope run TAKE`.
"""
from __future__ import annotations

import argparse
import csv
from pathlib import Path

import cv2
import numpy as np

from chutescope.core.footage.take import load_take


def _gray8(take, cam_name: str, i: int | None) -> np.ndarray:
    """The camera's frame i as 8-bit grey, linear in brightness (black where it was dropped)."""
    from chutescope.core.reconstruction.features import to_8bit

    src = take.sources[cam_name]
    if i is None:
        return np.zeros((src.height, src.width), np.uint8)
    return to_8bit(src.read(i), src.full_scale, gamma=1.0)


def cameras_figure(take_dir: str, k: int, out: Path) -> Path:
    take = load_take(take_dir)
    vent = {int(r["frame"]): [float(r[a]) for a in "xyz"]
            for r in csv.DictReader(open(take.root / "truth" / "vent.csv"))}
    fs = take.time_base.frame_set(k)
    tiles = []
    for cam in take.rig:
        i = fs.frames[cam.name]
        img = cv2.cvtColor(_gray8(take, cam.name, i), cv2.COLOR_GRAY2BGR)
        u, v = cam.project(np.array([vent[k]]))[0] + 0.5
        cv2.drawMarker(img, (int(u), int(v)), (0, 0, 255), cv2.MARKER_CROSS, 10, 1)
        cv2.putText(img, f"{cam.name}  set {k}  frame {i}", (6, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 200, 255), 1)
        tiles.append(img)
    path = out / "demo_cameras.jpg"
    cv2.imwrite(str(path), np.hstack(tiles), [cv2.IMWRITE_JPEG_QUALITY, 88])
    return path


def _depth_colours(depth: np.ndarray, lo: float, hi: float) -> np.ndarray:
    """BGR colours of a perceptual map (turbo) over [lo, hi]."""
    t = np.clip((depth - lo) / max(hi - lo, 1e-9), 0, 1)
    lut = cv2.applyColorMap(np.arange(256, dtype=np.uint8)[:, None], cv2.COLORMAP_TURBO)[:, 0, :]
    return lut[(t * 255).astype(int)]


def clouds_figures(take_dir: str, k: int, out: Path) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from chutescope.core.fea.fea_job import reconstruction_rig
    from chutescope.core.reconstruction.cloud_store import frame_file, read_frame_clouds
    from chutescope.core.tracking.track_job import read_vent_track

    take = load_take(take_dir)
    rig, _ = reconstruction_rig(take)
    fc = read_frame_clouds(frame_file(take.paths.clouds, k))
    kinds = {name: c.xyz[np.all(np.isfinite(c.xyz), axis=1)] for name, c in fc.clouds.items()}
    cam = rig[take.camera_names[0]]
    pts = np.vstack([kinds["pairwise"], kinds["triplet"]])
    pc = cam.world_to_camera(pts)                 # camera 1's frame: x across its view, z its depth
    depth = pc[:, 2]
    lo, hi = np.percentile(depth, [2, 98])
    fs = take.time_base.frame_set(k)
    img = cv2.cvtColor(_gray8(take, cam.name, fs.frames[cam.name]), cv2.COLOR_GRAY2BGR)
    img = (0.55 * img).astype(np.uint8)           # dim the footage so the points read
    uv = cam.project(pts) + 0.5
    colours = _depth_colours(depth, lo, hi)
    inside = np.all(np.isfinite(uv), axis=1) & (uv[:, 0] >= 0) & (uv[:, 1] >= 0) & \
        (uv[:, 0] < img.shape[1]) & (uv[:, 1] < img.shape[0])
    radius = max(1, round(img.shape[1] / 640))
    for (u, v), c in zip(uv[inside].astype(int), colours[inside]):
        cv2.circle(img, (int(u), int(v)), radius, tuple(int(x) for x in c), -1, cv2.LINE_AA)
    track, _ = read_vent_track(take.paths.analysis)
    vent = None
    at = np.flatnonzero(np.asarray(track.frame, int) == k) if track is not None else []
    if len(at):
        vent = track.xyz_smooth[at[0]]
        if np.all(np.isfinite(vent)):
            u, v = cam.project(vent[None])[0] + 0.5
            cv2.circle(img, (int(u), int(v)), 6 * radius, (255, 255, 255), radius, cv2.LINE_AA)
    label = f"{cam.name}, frame set {k}: {len(pts)} points, coloured by depth {lo:.1f}-{hi:.1f} m"
    cv2.putText(img, label, (8, 22 * radius), cv2.FONT_HERSHEY_SIMPLEX, 0.5 * radius, (255, 255, 255), radius)
    through = out / "clouds_through_cam1.jpg"
    scale = 960 / img.shape[1]
    cv2.imwrite(str(through), cv2.resize(img, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA),
                [cv2.IMWRITE_JPEG_QUALITY, 85])

    # the side: horizontal axis across camera 1's view, vertical along its line of sight; the
    # frame spans the central 96 % of the points with a margin, and says how many lie outside
    x_lo, x_hi = np.percentile(pc[:, 0], [2, 98])
    pad_x, pad_z = 0.3 * (x_hi - x_lo), 0.3 * (hi - lo)
    box = (x_lo - pad_x, x_hi + pad_x, lo - pad_z, hi + pad_z)
    shown = (pc[:, 0] >= box[0]) & (pc[:, 0] <= box[1]) & (pc[:, 2] >= box[2]) & (pc[:, 2] <= box[3])
    fig, ax = plt.subplots(figsize=(6.0, 4.5), dpi=120)
    sc = ax.scatter(pc[shown, 0], pc[shown, 2], c=depth[shown], cmap="turbo", vmin=lo, vmax=hi, s=3, linewidths=0)
    if vent is not None and np.all(np.isfinite(vent)):
        vc = cam.world_to_camera(vent[None])[0]
        ax.plot(vc[0], vc[2], "o", mfc="none", mec="k", ms=9, label="tracked vent")
        ax.legend(loc="lower right", fontsize=8)
    ax.set_xlabel(f"across {cam.name}'s view (m)")
    ax.set_ylabel(f"depth along {cam.name}'s axis (m)")
    ax.set_xlim(box[0], box[1])
    ax.set_ylim(box[2], box[3])                   # far from the camera is up the page, as the canopy is
    ax.set_aspect("equal")
    ax.set_title(f"frame set {k} from the side: {len(kinds['triplet'])} triplet + {len(kinds['pairwise'])} "
                 f"pairwise points ({int((~shown).sum())} outside this frame)", fontsize=9)
    fig.colorbar(sc, ax=ax, label="depth (m)", shrink=0.8)
    fig.tight_layout()
    side = out / "clouds_side.png"
    fig.savefig(side)
    plt.close(fig)
    return [through, side]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = ap.add_subparsers(dest="figure", required=True)
    c = sub.add_parser("cameras")
    c.add_argument("take", nargs="?", default="demo/take")
    c.add_argument("--set", type=int, default=10)
    c.add_argument("--out", default="docs")
    d = sub.add_parser("clouds")
    d.add_argument("take")
    d.add_argument("--set", type=int, default=20)
    d.add_argument("--out", default="docs/figures")
    a = ap.parse_args()
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    paths = [cameras_figure(a.take, a.set, out)] if a.figure == "cameras" else clouds_figures(a.take, a.set, out)
    for p in paths:
        print(f"wrote {p}")


if __name__ == "__main__":
    main()
