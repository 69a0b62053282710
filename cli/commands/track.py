"""`track`: the vent, canopy and payload (ground cameras), or the canopy from the payload camera."""
from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from ...core.footage.take_paths import TakePaths
from ..arguments import pairs, point


TRACK_TARGETS = ("vent", "canopy,payload", "canopy-relative")


def track_target(text: str) -> str:
    """--target: vent, canopy,payload (either order) or canopy-relative."""
    parts = sorted(p.strip() for p in text.split(","))
    if parts == ["canopy", "payload"]:
        return "canopy,payload"
    if text in TRACK_TARGETS:
        return text
    raise argparse.ArgumentTypeError(f"{text!r}: choose vent, canopy,payload (ground cameras) or canopy-relative "
                                     "(the payload's upward camera)")


def _hints_file(args) -> str | None:
    from pathlib import Path

    return str(Path(args.hints).resolve()) if args.hints else None


def _cmd_track_system(args) -> int:
    from ...core.runtime.frame_runner import ConsoleProgress
    from ...core.jobs import run_job
    from ...core.footage.take import load_take

    config = {"middle": args.start, "max_reproj_px": args.max_reproj_px or 3.0,
              "smooth_window_s": args.smooth_window or 1.0, "outlier_filter": not args.no_outlier_filter,
              "body_contrast": args.body_contrast, "scoring": {"canopy_centre": args.canopy_centre},
              "hints": _hints_file(args)}
    with ConsoleProgress("score cameras", unit="frame") as progress:
        s = run_job("track-system", load_take(args.take), config, progress)
    for body, b in s["bodies"].items():
        sig = b["expected_sigma_m"]
        print(f"{body}: {b['frames_ok']} of {s['frame_sets']} frame sets triangulated, pooled reprojection "
              f"{b['pooled_reprojection_px']:.3f} px, expected sigma E/N/U {sig['east']:.3f}/{sig['north']:.3f}/"
              f"{sig['up']:.3f} m")
        for name, counts in b["camera_status"].items():
            print(f"  {name}: {', '.join(f'{k} {v}' for k, v in sorted(counts.items()))}")
    t = s.get("truth")
    if t:
        print("against the synthetic truth:")
        for name, c in t["cameras"].items():
            ce, pe = c["canopy_centre_error_px"], c["payload_centre_error_px"]
            print(f"  {name}: classified right {c['classified_right']} of {c['frames_both_visible']} frames with both "
                  f"visible (wrong {c['classified_wrong']}, not measured {c['not_measured']}); centre RMS canopy "
                  f"{ce.get('rms', float('nan')):.3f} px, payload {pe.get('rms', float('nan')):.3f} px")
        for body, b in t["bodies"].items():
            r, e = b["rms_m"], b["expected_sigma_m"]
            print(f"  {body}: RMS E/N/U {r['east']:.3f}/{r['north']:.3f}/{r['up']:.3f} m "
                  f"(geometry explains {e['east']:.3f}/{e['north']:.3f}/{e['up']:.3f} m) over {b['frames']} sets")
    for name in s.get("never_classified", []):
        print(f"  note: {name} never found two bodies it could classify as canopy and payload")
    for note in s.get("notes", []):
        print(f"  note: {note}")
    print(f"wrote {TakePaths.of(s['take']).tracks}: canopy.csv, payload.csv, their _2d.csv, "
          "system_summary.json")
    return 1 if s["status"] == "failed" else 0


def _cmd_track_relative(args) -> int:
    from ...core.runtime.frame_runner import ConsoleProgress
    from ...core.jobs import run_job
    from ...core.footage.take import load_take

    with ConsoleProgress("canopy-relative", unit="set") as progress:
        s = run_job("track-canopy-relative", load_take(args.take),
                    {"trailing_distance_m": args.trailing_distance, "panels": tuple(args.panels.split(",")),
                     "hints": _hints_file(args)}, progress)
    counts = ", ".join(f"{k} {v}" for k, v in sorted(s.get("counts", {}).items()))
    print(f"canopy-relative: {counts}; {s['seconds_per_frame'] * 1000:.0f} ms per frame; twist "
          f"{s.get('twist_convention', '')}")
    for note in s.get("notes", []):
        print(f"  note: {note}")
    t = s.get("truth")
    if t:
        nan = float("nan")
        tw, ce, de = t["twist_error_deg"], t["centre_error_px"], t["displacement_error_m"]
        print(f"against the synthetic truth: twist error RMS {tw.get('rms', nan):.4f} deg, max "
              f"{tw.get('max', nan):.4f} deg over {tw.get('n', 0)} frames; centre RMS {ce.get('rms', nan):.3f} px; "
              f"displacement RMS {1000 * de.get('rms', nan):.2f} mm; "
              f"flagged: glare {t['glare_flagged']} of {t['glare_frames']}, occluded {t['occluded_flagged']} of "
              f"{t['occluded_frames']}, clean {t['clean_flagged']} of {t['clean_frames']}")
    print(f"wrote {s['files']['track']} and {s['files']['summary']}")
    return 1 if s.get("status") == "failed" else 0


def cmd_track(args) -> int:
    if args.target == "canopy,payload":
        return _cmd_track_system(args)
    if args.target == "canopy-relative":
        return _cmd_track_relative(args)
    from ...core.runtime.frame_runner import ConsoleProgress
    from ...core.jobs import run_job
    from ...core.footage.take import load_take
    from ...core.tracking.track_job import TrackConfig

    hints = {name: point(v, "--hint", 2) for name, v in pairs(args.hint, "--hint").items()}
    config = TrackConfig(start=args.start, vent_radius_px=args.vent_radius_px, vent_diameter_m=args.vent_diameter, range_m=args.range,
                         hints=hints, min_score=args.min_score, max_reproj_px=args.max_reproj_px or 1.0,
                         flat_field=args.flat_field, rig=args.rig, pose="off" if args.no_pose_correction else "auto",
                         smooth_window_s=args.smooth_window,
                         pivot=point(args.pivot, "--pivot", 3) if args.pivot else None,
                         confluence=not args.no_confluence)
    with ConsoleProgress(f"track {args.target}", unit="set") as progress:
        s = run_job("track-vent", load_take(args.take), config, progress)
    print(f"{args.target}: {s['frames_ok']} of {s['frame_sets']} frame sets triangulated "
          f"({100 * s['frames_rejected_fraction']:.1f} % rejected), start {s['start_frame']}, "
          f"median reprojection {s['median_reproj_px'] or float('nan'):.3f} px, {s['seconds']:.1f} s")
    print(f"rig: {s['rig']}")
    for name, counts in s["counts"]["cameras"].items():
        radius = s["template_radius_px"].get(name)
        print(f"  {name}: template radius {radius:.2f} px, median score {s['median_score'][name] or float('nan'):.3f}, "
              f"views {', '.join(f'{k} {v}' for k, v in sorted(counts.items()))}" if radius else f"  {name}: {counts}")
    for note in s["notes"]:
        print(f"  note: {note}")
    if s.get("tilt_pivot_source"):
        conf = (s.get("confluence") or {})
        sig = conf.get("sigma_m")
        print(f"  tilt pivot: {s['tilt_pivot_source']} {np.round(s['tilt_pivot'], 3).tolist()}"
              + (f" (sigma {np.round(sig, 3).tolist()} m)" if sig and s['tilt_pivot_source'].startswith("the suspension") else ""))
    print(f"wrote {s['files']['track']} and {s['files']['track_2d']}")
    truth = Path(args.take) / "truth" / "truth.toml" if Path(args.take).is_dir() else \
        Path(args.take).parent / "truth" / "truth.toml"
    if args.target == "vent" and truth.is_file() and "uplook" in truth.read_text():
        from ...core.synth.vent_truth import vent_track_accuracy

        a = vent_track_accuracy(truth.parent.parent)
        print("against the synthetic truth:")
        for name, e in a["views_2d"].items():
            print(f"  2D {name}: RMS {e['rms_px'] or float('nan'):.3f} px over {e['n']} views")
        for key, e in a["views_2d_by_lines_crossing"].items():
            if e["n"]:
                print(f"  2D with {key} lines crossing the hole: RMS {e['rms_px']:.3f} px ({e['n']} views)")
        b = a["bound"]
        for label, e in a["points_3d"].items():
            if e["n"]:
                print(f"  3D {label}: depth RMS {e['depth_rms_m']:.3f} m (mean {e['depth_mean_m']:+.3f}), "
                      f"lateral RMS {e['lateral_rms_m']:.4f} m")
        if b["depth_rms_m"] is not None:
            print(f"  rig geometry at {b['sigma_px_per_axis']:.3f} px per axis allows: depth {b['depth_rms_m']:.3f} m, "
                  f"lateral {b['lateral_rms_m']:.4f} m")
    return 1 if s["status"] == "failed" else 0


def add_parser(sub) -> None:
    trk = sub.add_parser("track", help="track the vent, the canopy and payload, or the canopy from the payload",
                         description="--target vent: disk-template tracking of the vent in every camera (normalized "
                                     "correlation, sub-pixel), forward and backward from a start frame set, robust "
                                     "multi-view triangulation, and the distance-smoothed trajectory; writes "
                                     "TAKE/analysis/tracks/vent.csv, vent_2d.csv, vent_tilt.csv, vent_summary.json and "
                                     "uses the pose-corrected rig of `reconstruct` when there is one. "
                                     "--target canopy,payload: two-object scoring in every gimbal camera and TSPI "
                                     "triangulation; writes tracks/canopy.csv, payload.csv, their _2d.csv and "
                                     "system_summary.json. --target canopy-relative: colour segmentation of the "
                                     "payload's upward camera; writes tracks/canopy_relative.csv.")
    trk.add_argument("take", help="take folder or take.toml")
    trk.add_argument("--target", default="vent", type=track_target, metavar="vent|canopy,payload|canopy-relative",
                     help="what to track (default vent)")
    trk.add_argument("--start", type=int, help="frame set to start from (vent default: the first where the vent is "
                                               "found; canopy,payload default: the middle frame set)")
    trk.add_argument("--trailing-distance", type=float, metavar="M",
                     help="canopy-relative: camera to canopy distance, metres (default: the take's [payload_camera])")
    trk.add_argument("--panels", default="red,green", metavar="FIRST,SECOND",
                     help="canopy-relative: the two panel colours (red, orange, yellow, green, cyan, blue, magenta, "
                          "or hues in degrees); the twist is the direction from SECOND to FIRST (default red,green)")
    trk.add_argument("--no-outlier-filter", action="store_true",
                     help="canopy,payload: keep the pixel histories' outliers")
    trk.add_argument("--hints", metavar="CSV",
                     help="canopy,payload and canopy-relative: hand markers (frame,camera,target,u,v,locked; "
                          "target canopy/payload or a panel colour): locked = the measurement (status manual), "
                          "else where to look on a frame the tracking failed (status guided)")
    trk.add_argument("--body-contrast", choices=("sky", "dark"), default="sky",
                     help="canopy,payload: sky (default): bodies are what differs from a fitted sky in colour or "
                          "brightness (white and coloured gores alike); dark: bodies darker than the sky (the paper's)")
    trk.add_argument("--canopy-centre", choices=("darkest-spot", "silhouette"), default="darkest-spot",
                     help="canopy,payload: the canopy's centre: darkest-spot (default, the paper's tracker) or "
                          "silhouette (the filled outline's centroid: for striped canopies, whose darkest spot "
                          "lies on the darker stripes)")
    trk.add_argument("--vent-radius-px", type=float, help="template radius in pixels (default: found by search)")
    trk.add_argument("--vent-diameter", type=float, help="vent diameter, metres (with --range: radius from the lenses)")
    trk.add_argument("--range", type=float, help="distance to the vent, metres (with --vent-diameter)")
    trk.add_argument("--hint", action="append", metavar="NAME=U,V",
                     help="the vent's pixel position in camera NAME at the start frame set; repeat per camera")
    trk.add_argument("--min-score", type=float, default=0.5, help="reject views correlating below this (default 0.5)")
    trk.add_argument("--max-reproj-px", type=float,
                     help="drop a view missing the triangulated point by more (default 1.0 for the vent, 3.0 for "
                          "canopy,payload)")
    trk.add_argument("--rig", help="calibration to triangulate with (default: pose-corrected rig, else the take's)")
    trk.add_argument("--no-pose-correction", action="store_true", help="use the take's calibration as it is")
    trk.add_argument("--flat-field", default="auto", choices=["auto", "on", "off"])
    trk.add_argument("--smooth-window", type=float, help="distance smoothing over windows of this many seconds "
                                                         "(default: one cubic over the whole track, as the paper)")
    trk.add_argument("--pivot", metavar="X,Y,Z", help="tilt about this world point (default: the suspension lines' "
                                                    "confluence, found in the footage; the rig origin without it)")
    trk.add_argument("--no-confluence", action="store_true",
                     help="vent: do not look for the lines' confluence; tilt about the rig origin unless --pivot")
    trk.set_defaults(func=cmd_track)
