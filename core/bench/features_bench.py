"""`chutescope bench features`: what the reconstruction's feature extraction costs against plain
OpenCV SIFT on the same image, and each of its options' share.

    main_bench(argv: list[str]) -> int       (argparse inside; prints the table)
    measure(image16, full_scale, *, repeat) -> list[dict]

Per image size (default 1280x800 and 3840x2400) a one-frame synthetic uplook take is made
(core/synth/uplook.py), or reused from --workdir, and camera 1's frame is read as the
reconstruction reads it. Then, from plain SIFT to today's extraction, one option at a time:

    plain SIFT          cv2.SIFT_create() defaults on the frame mapped linearly to 8 bits
    + gamma 0.5         features.to_8bit's mapping (brightness ** 0.5 stretches the dark canopy)
    + contrast 0.02     SiftOptions.contrast_threshold (OpenCV's 0.04 finds too few on dark fabric)
    + precise upscale   enable_precise_upscale (without it keypoints shift by +0.25 px)
    = detect_sift       + RootSIFT and each keypoint's brightness: the extraction reconstruct runs

Each row: seconds per image (the median of --repeat runs, the 8-bit mapping included), its ratio to
plain SIFT, the keypoints found, and its share of the extraction's cost beyond plain SIFT (left
out where that is under a tenth of plain SIFT's time: then the shares are timing noise).
Measured 2026-12-25 (2 cores): 1280x800 1.00x plain SIFT (0.25 s), 3840x2400 1.38x (4.5 s;
the precise upscale 63 % of the extra, the lower contrast threshold 32 %).
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import cv2
import numpy as np

from .arguments import sizes

MIN_EXTRA = 0.1      # of plain SIFT's time: below it the steps' shares are timing noise


def _timed(fn, repeat: int):
    times, out = [], None
    for _ in range(max(1, repeat)):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times)), out


def measure(frame: np.ndarray, full_scale: float, *, repeat: int = 3) -> list[dict]:
    from ..reconstruction.features import detect_sift, to_8bit
    from ..reconstruction.sift_options import SiftOptions

    opt = SiftOptions()

    def sift(gamma, contrast, precise):
        img8 = to_8bit(frame, full_scale, gamma)
        s = cv2.SIFT_create(0, opt.octave_layers, contrast, opt.edge_threshold, opt.sigma, precise)
        return s.detectAndCompute(img8, None)[0]

    steps = [("plain SIFT", lambda: sift(1.0, 0.04, False)),
             ("+ gamma 0.5", lambda: sift(opt.gamma, 0.04, False)),
             ("+ contrast 0.02", lambda: sift(opt.gamma, opt.contrast_threshold, False)),
             ("+ precise upscale", lambda: sift(opt.gamma, opt.contrast_threshold, True)),
             ("= detect_sift", lambda: detect_sift(frame, full_scale, "cam1", opt))]
    rows = []
    for name, fn in steps:
        seconds, found = _timed(fn, repeat)
        rows.append({"step": name, "seconds": seconds, "keypoints": len(found)})
    base, total = rows[0]["seconds"], rows[-1]["seconds"]
    extra = total - base
    for i, r in enumerate(rows):
        r["ratio"] = r["seconds"] / base
        # shares only mean something when the extraction costs clearly more than plain SIFT
        r["share_of_extra"] = None if i == 0 or extra < MIN_EXTRA * base else \
            (r["seconds"] - rows[i - 1]["seconds"]) / extra
    seconds, _ = _timed(lambda: to_8bit(frame, full_scale, opt.gamma), repeat)
    rows.append({"step": "(the 8-bit mapping alone)", "seconds": seconds, "keypoints": None,
                 "ratio": seconds / base, "share_of_extra": None})
    return rows


def _frame(workdir: Path, width: int, height: int) -> tuple[np.ndarray, float]:
    from ..footage.take import load_take
    from ..synth.uplook import make_uplook_take

    root = workdir / f"uplook_{width}x{height}"
    if not (root / "take.toml").is_file():
        make_uplook_take(root, width=width, height=height, n_frames=1, drops_per_camera=0)
    take = load_take(root)
    src = take.sources[take.camera_names[0]]
    return np.asarray(src.read(0)), float(src.full_scale)


def main_bench(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="chutescope bench features", description=__doc__.split("\n\n")[0])
    ap.add_argument("--sizes", type=sizes, default="1280x800,3840x2400", help="image sizes (default 1280x800,3840x2400)")
    ap.add_argument("--workdir", help="keep (and reuse) the synthetic takes here (default: a temporary folder)")
    ap.add_argument("--repeat", type=int, default=3, help="runs per step; the median is shown (default 3)")
    ap.add_argument("--json", help="also write the figures to this file")
    a = ap.parse_args(argv)
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        workdir = Path(a.workdir) if a.workdir else Path(tmp)
        workdir.mkdir(parents=True, exist_ok=True)
        results = {}
        for w, h in a.sizes:
            frame, full_scale = _frame(workdir, w, h)
            rows = results[f"{w}x{h}"] = measure(frame, full_scale, repeat=a.repeat)
            print(f"\n{w}x{h}, camera 1 of a synthetic uplook frame ({frame.dtype}, full scale {full_scale:g})")
            print(f"{'step':26s} {'s/image':>8s} {'x plain':>8s} {'keypoints':>10s} {'share of extra':>15s}")
            for r in rows:
                share = "" if r["share_of_extra"] is None else f"{100 * r['share_of_extra']:.0f} %"
                kp = "" if r["keypoints"] is None else str(r["keypoints"])
                print(f"{r['step']:26s} {r['seconds']:8.3f} {r['ratio']:8.2f} {kp:>10s} {share:>15s}")
    if a.json:
        Path(a.json).write_text(json.dumps(results, indent=1))
    return 0
