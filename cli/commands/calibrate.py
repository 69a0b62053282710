"""`calibrate`: the rig from target-board footage."""
from __future__ import annotations

from pathlib import Path

from ...core.errors import InputError
from ..arguments import pairs


def cmd_calibrate(args) -> int:
    from ...core.calibration.calibration_job import run_calibration

    sources = pairs(args.images, "--images")
    timestamps = pairs(args.timestamps, "--timestamps")
    board = args.board
    if args.take:
        from ...core.footage.take import load_take

        take = load_take(args.take)
        if not take.calibration_board:
            raise InputError("the take has no [calibration_footage]", path=take.file,
                             fix="give --board and --images, or add a [calibration_footage] table")
        board = board or take.calibration_board
        sources = sources or {n: take.calibration_sources[n] for n in take.camera_names if n in take.calibration_sources}
        timestamps = timestamps or {n: str(p) for n, p in take.calibration_timestamps.items()}
    if not board or not sources:
        raise InputError("give --board and --images NAME=PATH (or --take with calibration footage)")
    result = run_calibration(args.outdir, board, sources, timestamps=timestamps,
                             model=args.model, fps=args.fps, every=args.every, workers=args.workers,
                             export=tuple(args.export or ()))
    rep = result.report
    print(f"rig calibration: RMS {rep['rms_px']:.3f} px over {rep['n_points'] - rep['n_outliers']} points "
          f"({rep['n_outliers']} outliers), {rep['n_placements']} board placements, model {rep['model']}")
    for cam in rep["cameras"]:
        s = cam["std"]
        print(f"  {cam['name']}: RMS {cam['rms_px']:.3f} px, fx {cam['fx']:.2f}±{s['fx']:.2f} fy {cam['fy']:.2f}"
              f"±{s['fy']:.2f} cx {cam['cx']:.2f}±{s['cx']:.2f} cy {cam['cy']:.2f}±{s['cy']:.2f}, "
              f"{cam['views_used']} views, coverage {cam['coverage']:.0%}, d1 {cam['distance_to_cam1_m']:.4f} m, "
              f"theta1 {cam['angle_to_cam1_deg']:.2f} deg")
    for w in rep["warnings"]:
        print(f"  warning: {w}")
    print(f"wrote {Path(args.outdir) / 'calibration.toml'} and report.json")
    return 0


def add_parser(sub) -> None:
    cal = sub.add_parser("calibrate", help="calibrate the rig from target-board footage",
                         description="Detect the board in every camera's footage, pair the frames, and fit all "
                                     "intrinsics, the camera poses relative to camera 1 (the first --images) and one "
                                     "pose per board placement jointly. Writes OUTDIR/calibration.toml (Anipose "
                                     "layout), report.json and detections.json.")
    cal.add_argument("outdir")
    cal.add_argument("--board", help="BOARD.toml describing the target (see README)")
    cal.add_argument("--images", action="append", metavar="NAME=PATH",
                     help="board footage of camera NAME: an image folder, glob or video; repeat per camera")
    cal.add_argument("--timestamps", action="append", metavar="NAME=CSV",
                     help="pair frames by these timestamps instead of by sorted order")
    cal.add_argument("--fps", type=float, help="frame rate for timestamp pairing (default: from the timestamps)")
    cal.add_argument("--take", help="use this take's [calibration_footage] (board, footage, timestamps)")
    from ...core.calibration.rig_calibration import DISTORTION_MODELS

    cal.add_argument("--model", default="k1k2p1p2k3", choices=list(DISTORTION_MODELS),
                     help="distortion coefficients to fit (default k1k2p1p2k3)")
    cal.add_argument("--every", type=int, default=1, help="use every N-th frame (default 1)")
    cal.add_argument("--workers", type=int, help="detection processes (default: all cores)")
    cal.add_argument("--export", action="append", choices=["opencv", "colmap"],
                     help="also write calibration.yaml (OpenCV) or colmap/ (COLMAP text)")
    cal.set_defaults(func=cmd_calibrate)
