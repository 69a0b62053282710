"""`reconstruct`: pose correction and point clouds of every frame set."""
from __future__ import annotations

import argparse

from ...core.errors import InputError
from ..arguments import pairs


def depth_range(text: str) -> tuple[float, float]:
    lo, sep, hi = text.partition(":")
    try:
        a, b = float(lo), float(hi) if hi not in ("", "inf") else float("inf")
    except ValueError:
        raise InputError(f"--depth-range {text!r} is not MIN:MAX in metres", fix="e.g. --depth-range 20:120") from None
    if not sep or not 0 < a < b:
        raise InputError(f"--depth-range {text!r} must be MIN:MAX with 0 < MIN < MAX", fix="e.g. --depth-range 20:120")
    return a, min(b, 1e6)


def cmd_reconstruct(args) -> int:
    from ...core.runtime.frame_runner import ConsoleProgress
    from ...core.jobs import run_job
    from ...core.reconstruction.reconstruct_job import ReconstructConfig
    from ...core.footage.take import load_take

    config = ReconstructConfig(frames=args.frames, workers=args.workers, scheduler=args.scheduler,
                               pose_correction=not args.no_pose_correction, redo_pose=args.redo_pose,
                               pose_frames=args.pose_frames, pose_search_deg=args.pose_search_deg,
                               fit_weak=args.fit_weak_combination, pose_finest_octave=args.pose_finest_octave,
                               pose_suppress_lines=args.pose_suppress_lines,
                               pose_coarse_to_fine=args.pose_coarse_to_fine,
                               max_triplets=args.max_triplets, flat_field=args.flat_field,
                               masks=pairs(args.mask, "--mask"), redo=args.redo)
    if args.depth_range:
        config.options.match.depth_range_m = depth_range(args.depth_range)
    config.options.clean.max_reproj_px = args.max_reproj_px
    if args.max_features is not None:
        config.options.sift.max_features = args.max_features
    with ConsoleProgress("reconstruct") as progress:
        result = run_job("reconstruct", load_take(args.take), config, progress)
    pose = result["pose_correction"]
    if pose.get("status") in ("computed", "reused"):
        finest = pose.get("triplets_from", "finest octave" if pose.get("finest_octave") else "") == "finest octave"
        kept = ["finest-octave keypoints"] * finest + ["thin lines painted over"] * bool(pose.get("suppress_lines"))
        print(f"pose correction ({pose['status']}): {pose['n_triplets_used']} triplets from {pose['n_frames']} frame "
              f"sets{' (' + ', '.join(kept) + ')' if kept else ''}, "
              f"RMS {pose['rms_before_px']:.3f} -> {pose['rms_after_px']:.3f} px")
        for c in pose["corrections"][1:]:
            print(f"  {c['name']}: pitch {c['pitch_deg']:+.4f} yaw {c['yaw_deg']:+.4f} roll {c['roll_deg']:+.4f} deg")
        weak = pose.get("weakest_combination") or {}
        if "depth_scale_sd_percent" in weak:
            print(f"  least determined combination: 1-sigma {weak['std_deg']:.4f} deg, depth scale "
                  f"±{weak['depth_scale_sd_percent']:.2f} % (1-sigma)"
                  f"{', held at the calibration' if weak.get('held_at_calibration') else ', fitted'}")
        for note in pose.get("notes", []):
            print(f"  note: {note}")
        if pose.get("computed_again_because") and pose["status"] == "computed":
            print(f"  computed again: {', '.join(pose['computed_again_because'])} changed since the stored one")
    else:
        print(f"pose correction {pose.get('status')}: {pose.get('reason', '')}".rstrip(": "))
        if pose.get("status") != "off":
            print("  the clouds use the calibration as given")
    print(f"frame sets: {result['frames_done']} reconstructed, {result['frames_skipped']} already finished, "
          f"{len(result['frames_failed'])} failed, in {result['seconds']:.1f} s -> {result['clouds_dir']}")
    for k, reason in result["frames_failed"][:20]:
        print(f"  frame {k}: {reason}")
    if len(result["frames_failed"]) > 20:
        print(f"  ... {len(result['frames_failed']) - 20} more (see the .failed.json files)")
    return 0 if not result["frames_failed"] or result["frames_done"] + result["frames_skipped"] else 1


def add_parser(sub) -> None:
    rec = sub.add_parser("reconstruct", help="point clouds of every synchronized frame set (pairwise and triplet)",
                         description="Pose correction from feature triplets over the flight, then per frame set: SIFT "
                                     "features, epipolar-guided pairwise matches, cycle-consistent triplets, "
                                     "triangulation and cleaning. Results go to TAKE/analysis/clouds/, one file per "
                                     "frame set; a second run skips finished frames, failed ones are retried.")
    rec.add_argument("take", help="take folder or take.toml")
    rec.add_argument("--frames", help="frame sets A:B[:STEP] (B exclusive) or one index (default all)")
    rec.add_argument("--workers", type=int, help="worker processes (default: all cores; 1 = in this process)")
    rec.add_argument("--scheduler", help="Dask scheduler address (tcp://host:8786) to run the frames on a cluster")
    rec.add_argument("--depth-range", help="MIN:MAX distance along camera axes where matches may lie, metres "
                                           "(default 5:1000)")
    rec.add_argument("--max-reproj-px", type=float, default=0.5, help="cleaning limit on reprojection error (default 0.5)")
    rec.add_argument("--max-features", type=int, help="SIFT features per image (default: all found)")
    rec.add_argument("--mask", action="append", metavar="NAME=IMAGE",
                     help="region of interest of camera NAME (white = search for features); repeat per camera")
    rec.add_argument("--flat-field", default="auto", choices=["auto", "on", "off"],
                     help="divide frames by the gain maps of `flatfield` (default: when the take has them)")
    rec.add_argument("--no-pose-correction", action="store_true", help="use the calibration's poses as they are")
    rec.add_argument("--redo-pose", action="store_true", help="compute the pose correction again")
    rec.add_argument("--pose-frames", type=int, default=200,   # ReconstructConfig.pose_frames
                     help="complete frame sets, spread over the flight, sampled for pose correction (default 200)")
    rec.add_argument("--pose-search-deg", type=float, default=1.0,
                     help="pose drift the pose-correction matching allows, degrees (default 1)")
    rec.add_argument("--max-triplets", type=int, default=100_000, help="triplets sampled for pose correction")
    weak = rec.add_mutually_exclusive_group()
    weak.add_argument("--fit-weak-combination", dest="fit_weak_combination", action="store_const", const=True,
                      default=None,
                      help="fit the least determined combination of the pose angles (it moves every depth by the "
                           "same fraction) like the others; by default it is fitted when its 1-sigma is below "
                           "0.05 deg and the triplets come from the finest octave, and held at the calibration's "
                           "value otherwise")
    weak.add_argument("--hold-weak-combination", dest="fit_weak_combination", action="store_const", const=False,
                      help="hold the least determined combination at the calibration's value whenever it is 5x less "
                           "determined than the next (the rule before 2026-12-13)")
    rec.add_argument("--pose-finest-octave", action=argparse.BooleanOptionalAction, default=True,
                     help="pose correction uses only triplets whose keypoints all come from SIFT's finest octave "
                          "(size below 3.6 px): coarser keypoints average over depth edges and bias the weak "
                          "combination (default: on)")
    rec.add_argument("--pose-suppress-lines", action=argparse.BooleanOptionalAction, default=True,
                     help="pose correction finds its features after painting over thin dark lines (suspension "
                          "lines: they move against the fabric between cameras); off for footage without lines "
                          "in view, where it costs precision (default: on)")
    rec.add_argument("--pose-coarse-to-fine", action=argparse.BooleanOptionalAction, default=True,
                     help="pose correction matches only each camera's largest keypoints with the wide gate, "
                          "corrects the frame set from them and matches every keypoint in that rig with a narrow "
                          "gate: at 3840x2400 a third of the time, the same correction (default: on)")
    rec.add_argument("--redo", action="store_true", help="recompute frames that are already finished")
    rec.set_defaults(func=cmd_reconstruct)
