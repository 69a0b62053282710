"""`bin/chutescope`: the command line. Each subcommand is a thin call into core/ or addon/."""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from ..core.errors import ChuteScopeError, InputError
from ..core.footage.take_paths import TakePaths


def _pairs(values: list[str] | None, option: str, convert=str) -> dict:
    """NAME=VALUE arguments -> {NAME: VALUE}."""
    out = {}
    for item in values or []:
        name, sep, value = item.partition("=")
        if not sep or not name or not value:
            raise InputError(f"{option} {item!r} is not NAME=VALUE", fix=f"write e.g. {option} cam1=...")
        if name in out:
            raise InputError(f"{option} gives camera {name!r} twice")
        try:
            out[name] = convert(value)
        except ValueError:
            raise InputError(f"{option} {item!r}: {value!r} is not a number") from None
    return out


# ---- take ------------------------------------------------------------------------------
def cmd_take_init(args) -> int:
    from ..core.footage.take import create_take

    take = create_take(args.dir, calibration=args.calibration, sources=_pairs(args.source, "--source"),
                       timestamps=_pairs(args.timestamps, "--timestamps"), fps=args.fps,
                       offsets_s=_pairs(args.offset, "--offset", float), name=args.name,
                       calibration_format=args.calibration_format, calibration_units=args.units,
                       overwrite=args.force)
    print(f"wrote {take.file}")
    return _print_take(take)


def _print_take(take) -> int:
    tb = take.time_base
    s = tb.summary()
    print(f"take {take.name}: {len(take.cameras)} cameras, {s['n_sets']} frame sets at {s['fps']:g} fps "
          f"({s['fps_source']}), {s['complete_sets']} complete")
    for cam, info in zip(take.rig, s["cameras"]):
        hfov, vfov = cam.fov_deg()
        src = take.sources[cam.name]
        print(f"  {cam.name}: {src.kind} {src.width}x{src.height}, {info['recorded_frames']} frames, "
              f"{info['dropped_frames']} dropped {info['dropped_slots'][:10]}, fov {hfov:.2f}x{vfov:.2f} deg, "
              f"sync residual max {1e6 * (info['max_residual_s'] or 0):.1f} us")
    for note in s["notes"]:
        print(f"  note: {note}")
    return 0


def cmd_take_info(args) -> int:
    from ..core.footage.take import load_take

    take = load_take(args.take)
    take.validate()
    if args.json:
        print(json.dumps(take.time_base.summary(), indent=2))
        return 0
    return _print_take(take)


# ---- rig -------------------------------------------------------------------------------
def cmd_rig_convert(args) -> int:
    from ..core.geometry.rig_io import load_rig, save_rig

    rig = load_rig(args.input, format=args.from_format, units=args.units)
    out = save_rig(rig, args.output, format=args.to_format)
    print(f"wrote {out} ({len(rig)} cameras)")
    return 0


def cmd_rig_info(args) -> int:
    from ..core.geometry.rig_io import load_rig

    rig = load_rig(args.calibration, format=args.format, units=args.units)
    for cam, rel in zip(rig, rig.relative_to_first()):
        h, v = cam.fov_deg()
        print(f"{cam.name}: {cam.width}x{cam.height} fx={cam.fx:.3f} fy={cam.fy:.3f} cx={cam.cx:.3f} "
              f"cy={cam.cy:.3f} hFOV={h:.2f} vFOV={v:.2f} d1={rel['distance_m']:.4f} m "
              f"theta1={rel['angle_deg']:.2f} deg")
    return 0


# ---- calibrate -------------------------------------------------------------------------
def cmd_calibrate(args) -> int:
    from ..core.calibration.calibration_job import run_calibration

    sources = _pairs(args.images, "--images")
    timestamps = _pairs(args.timestamps, "--timestamps")
    board = args.board
    if args.take:
        from ..core.footage.take import load_take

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


# ---- flat field ------------------------------------------------------------------------
def cmd_flatfield(args) -> int:
    from ..core.footage.flat_field import compute_flat_fields, flat_field_path
    from ..core.footage.take import load_take

    take = load_take(args.take)
    maps = compute_flat_fields(take, offset=args.model, cameras=args.camera or None)
    for name, gm in maps.items():
        r = gm.report
        line = (f"  {name}: {r['n_gray']}+{r['n_white']} cards, model {r['model']}, fixed pattern "
                f"{100 * r['injected_fixed_pattern']:.2f} % -> expected residual "
                f"{100 * r['expected_residual_fixed_pattern']:.3f} %")
        if "truth" in r:
            line += f" (measured against truth: {100 * r['truth']['residual_fixed_pattern']:.3f} %)"
        if r["expected_residual_fixed_pattern"] > r["target_residual"]:
            line += f"; {r['cards_for_target']} cards of each kind would reach {100 * r['target_residual']:.1f} %"
        print(line)
    print(f"wrote {flat_field_path(take, next(iter(maps))).parent}")
    return 0


# ---- synth -----------------------------------------------------------------------------
def cmd_synth_uplook(args) -> int:
    from ..core.synth.uplook import make_uplook_take

    path = make_uplook_take(args.dir, width=args.width, height=args.height, n_frames=args.frames, fps=args.fps,
                            seed=args.seed, drops_per_camera=args.drops, noise=not args.no_noise,
                            calibration_placements=args.calibration_placements, flat_cards=args.flat_cards,
                            suspension_lines=not args.no_lines)
    print(f"wrote {path}")
    return 0


def cmd_synth_ground(args) -> int:
    from ..core.synth.ground_cameras import make_ground_take

    path = make_ground_take(args.dir, n_cameras=args.cameras, width=args.width, height=args.height, fps=args.fps,
                            duration_s=args.duration, seed=args.seed, second_parachute=args.second_parachute,
                            lose_camera=args.lose_camera, gimbal_short_s=args.gimbal_short, noise=not args.no_noise)
    print(f"wrote {path}")
    return 0


def cmd_synth_payload_camera(args) -> int:
    from ..core.synth.payload_camera import make_payload_camera_take

    path = make_payload_camera_take(args.dir, width=args.width, height=args.height, n_frames=args.frames, fps=args.fps,
                                    seed=args.seed, glare=not args.no_glare, occlusion=not args.no_occlusion,
                                    noise=not args.no_noise)
    print(f"wrote {path}")
    return 0


# ---- blend / demo ----------------------------------------------------------------------
def cmd_blend(args) -> int:
    from .blend_file import build_blend

    result = build_blend(args.take, args.output, footage=not args.no_footage)
    print(f"wrote {result['blend']}: {len(result['cameras'])} cameras, {result['n_sets']} frame sets")
    for note in result["notes"]:
        print(f"  note: {note}")
    return 0


def cmd_demo(args) -> int:
    """The main job on the built-in demo take: synthesize it, check the time base against its
    truth, run every step its kind calls for, and build the Blender scene with the results."""
    import time

    import numpy as np

    from .blend_file import build_blend
    from ..core.synth.uplook import make_uplook_take
    from ..core.footage.take import load_take

    t0 = time.monotonic()
    out = Path(args.dir)
    take_dir = out / "take"
    if not (take_dir / "take.toml").is_file():
        make_uplook_take(take_dir, width=args.width, height=args.height, n_frames=args.frames, seed=args.seed)
        print(f"synthesized the demo take in {take_dir}")
    take = load_take(take_dir)
    take.validate()
    _print_take(take)
    truth_dropped = take.root / "truth" / "dropped.csv"
    if truth_dropped.is_file():
        rows = np.genfromtxt(truth_dropped, delimiter=",", names=True, dtype=None, encoding=None)
        rows = np.atleast_1d(rows)
        found = {(t.name, int(s)) for t in take.time_base.timings for s in t.dropped_slots}
        true = {(str(r["camera"]), int(r["slot"])) for r in rows}
        print(f"resequencing: {len(found & true)}/{len(true)} dropped frames recovered, "
              f"{len(found - true)} false detections")
    failed = None
    if not args.no_run:
        try:
            _run_steps(take, until=None, start=None)
        except ChuteScopeError as exc:   # the scene is still built with what the steps before made
            failed = exc
            print(f"chutescope: error: {exc}", file=sys.stderr)
    result = build_blend(take_dir, out / "scene.blend", results=True)
    print(f"wrote {result['blend']}: {len(result['cameras'])} cameras with footage, {result['n_sets']} frame sets")
    for line in result["imported"]:
        print(f"  {line}")
    for note in result["notes"]:
        print(f"  note: {note}")
    if take.paths.report.is_file():
        print(f"report: {take.paths.report}")
    print(f"demo took {time.monotonic() - t0:.0f} s")
    return 1 if failed else 0


# ---- the pipeline ----------------------------------------------------------------------
def _step_line(name: str, s) -> str:
    """One line on what a pipeline step did."""
    if not isinstance(s, dict):
        return f"{name}: done"
    if name == "reconstruct":
        return (f"{name}: {s['frames_done']} frame sets reconstructed, {s['frames_skipped']} already finished, "
                f"{len(s['frames_failed'])} failed; pose correction {s['pose_correction'].get('status')}")
    if name in ("track-vent",):
        return f"{name}: {s['frames_ok']} of {s['frame_sets']} frame sets triangulated"
    if name == "track-system":
        return name + ": " + ", ".join(f"{b} {v['frames_ok']} of {s['frame_sets']}" for b, v in s["bodies"].items())
    if name == "track-canopy-relative":
        return f"{name}: " + ", ".join(f"{k} {v}" for k, v in sorted(s.get("counts", {}).items()))
    if name == "canopy-products":
        a = s["products"]["area"]
        return (f"{name}: area in {a['frames_ok']} of {len(s['frames'])} frame sets, median "
                f"{a['area_m2'].get('median', float('nan')):.2f} m^2")
    if name == "system-products":
        return f"{name}: {s['frames_ok']} of {s['frame_sets']} frame sets with canopy and payload"
    if name == "fea":
        return f"{name}: {len(s['frames'])} frame sets compared, RMS {s['window']['rms_m']:.4f} m"
    if name == "report":
        return f"{name}: {s['report']}"
    return f"{name}: done"


def _run_steps(take, *, until, start) -> dict:
    from ..core.runtime.frame_runner import ConsoleProgress
    from ..core.jobs import pipeline_steps, run_pipeline, take_kind

    print(f"{take_kind(take)} take: " + " -> ".join(pipeline_steps(take)))
    with ConsoleProgress("run", unit="step") as progress:
        return run_pipeline(take, until=until, start=start, progress=progress,
                            on_step=lambda name, s: print(_step_line(name, s), flush=True))


def cmd_run(args) -> int:
    from ..core.footage.take import load_take

    take = load_take(args.take)
    _run_steps(take, until=args.until, start=args.start)
    return 0


# ---- reconstruction --------------------------------------------------------------------
def _depth_range(text: str) -> tuple[float, float]:
    lo, sep, hi = text.partition(":")
    try:
        a, b = float(lo), float(hi) if hi not in ("", "inf") else float("inf")
    except ValueError:
        raise InputError(f"--depth-range {text!r} is not MIN:MAX in metres", fix="e.g. --depth-range 20:120") from None
    if not sep or not 0 < a < b:
        raise InputError(f"--depth-range {text!r} must be MIN:MAX with 0 < MIN < MAX", fix="e.g. --depth-range 20:120")
    return a, min(b, 1e6)


def cmd_reconstruct(args) -> int:
    from ..core.runtime.frame_runner import ConsoleProgress
    from ..core.jobs import run_job
    from ..core.reconstruction.reconstruct_job import ReconstructConfig
    from ..core.footage.take import load_take

    config = ReconstructConfig(frames=args.frames, workers=args.workers, scheduler=args.scheduler,
                               pose_correction=not args.no_pose_correction, redo_pose=args.redo_pose,
                               pose_frames=args.pose_frames, pose_search_deg=args.pose_search_deg,
                               fit_weak=args.fit_weak_combination, pose_finest_octave=args.pose_finest_octave,
                               pose_suppress_lines=args.pose_suppress_lines,
                               pose_coarse_to_fine=args.pose_coarse_to_fine,
                               max_triplets=args.max_triplets, flat_field=args.flat_field,
                               masks=_pairs(args.mask, "--mask"), redo=args.redo)
    if args.depth_range:
        config.options.match.depth_range_m = _depth_range(args.depth_range)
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
    print(f"frame sets: {result['frames_done']} reconstructed, {result['frames_skipped']} already finished, "
          f"{len(result['frames_failed'])} failed, in {result['seconds']:.1f} s -> {result['clouds_dir']}")
    for k, reason in result["frames_failed"][:20]:
        print(f"  frame {k}: {reason}")
    if len(result["frames_failed"]) > 20:
        print(f"  ... {len(result['frames_failed']) - 20} more (see the .failed.json files)")
    return 0 if not result["frames_failed"] or result["frames_done"] + result["frames_skipped"] else 1


def cmd_export(args) -> int:
    from ..core.jobs import run_job
    from ..core.reconstruction.reconstruct_job import parse_frames
    from ..core.footage.take import load_take

    take = load_take(args.take)
    frames = parse_frames(args.frames, take.time_base.n_sets) if args.frames else None
    s = run_job("export", take, {"out_dir": args.clouds, "frames": frames})
    print(f"wrote {len(s['files'])} PLY files to {args.clouds}")
    return 0


def _point(text: str, option: str, n: int) -> list[float]:
    try:
        values = [float(v) for v in text.split(",")]
    except ValueError:
        values = []
    if len(values) != n:
        raise InputError(f"{option} {text!r} is not {n} numbers separated by commas", fix=f"e.g. {option} " +
                         ",".join(["1.5"] * n))
    return values


def _print_system_products(s: dict) -> None:
    print(f"system: {s['frames_ok']} of {s['frame_sets']} frame sets with canopy and payload; wind "
          f"{s['wind']['ve_mps']:+.2f} E {s['wind']['vn_mps']:+.2f} N m/s ({s['wind']['source']})")
    for name, f in s["swing_frequency"].items():
        if f["status"] == "ok":
            print(f"  swing {name}: {f['frequency_hz']:.4f} Hz ± {f['sigma_hz']:.5f} (period {f['period_s']:.3f} s)")
        else:
            print(f"  swing {name}: {f['status']}")
    t = s.get("truth")
    if t:
        errs = ", ".join(f"{n} {e:+.3f} %" for n, e in t["swing_frequency_error_percent"].items())
        print(f"against the synthetic truth: swing frequency {t['swing_frequency_hz']:.4f} Hz, errors {errs}; "
              f"plumb RMS {t['plumb_rms_deg']:.3f} deg, angle of attack RMS canopy {t['canopy_aoa_rms_deg']:.3f} deg, "
              f"payload {t['payload_aoa_rms_deg']:.3f} deg, groundspeed RMS canopy "
              f"{t['canopy_groundspeed_rms_m_s']:.3f} m/s, payload {t['payload_groundspeed_rms_m_s']:.3f} m/s")
    print(f"wrote {Path(s['files']['system']).parent}: system.csv, swing_image.csv, swing_frequency.csv, plots")


def cmd_products(args) -> int:
    from dataclasses import asdict

    from ..core.runtime.frame_runner import ConsoleProgress
    from ..core.jobs import run_job
    from ..core.products.products_job import ProductsConfig
    from ..core.reconstruction.reconstruct_job import parse_frames
    from ..core.footage.take import load_take

    take = load_take(args.take)
    window = None
    if args.profile_window:
        window = _point(args.profile_window.replace(":", ","), "--profile-window", 2)
    canopy = ProductsConfig(
        frames=parse_frames(args.frames, take.time_base.n_sets) if args.frames else None,
        pivot=_point(args.pivot, "--pivot", 3) if args.pivot else None,
        series=_pairs(args.series, "--series"), reference_profile=args.reference_profile,
        reference_units=args.reference_units,
        profile_window_s=window, profile_cloud=args.profile_cloud, velocity=not args.no_velocity,
        velocity_points=args.velocity_points, klt_camera=args.klt_camera, cpd_dims=args.cpd_dims,
        cpd_span=args.cpd_span,
        area_smooth_window_s=args.area_smooth_window, silhouette=not args.no_silhouette,
        silhouette_window_s=args.silhouette_window, report=not args.no_report)
    system = {"window_s": args.derivative_window, "wind": _point(args.wind, "--wind", 2) if args.wind else None,
              "wind_profile": args.wind_profile}
    with ConsoleProgress("products", unit="step") as progress:
        out = run_job("products", take, {"canopy": asdict(canopy), "system": system}, progress)
    if out["system"]:
        _print_system_products(out["system"])
    if out["canopy_relative"]:
        print(f"wrote {out['canopy_relative']['plots'][0]}")
    if out["canopy"] is None:
        if out["report"]:
            print(f"wrote {out['report']}")
        return 0
    _print_canopy_products(out["canopy"])
    return 0


def _print_canopy_products(s: dict) -> None:
    p = s["products"]
    a = p["area"]
    print(f"area: {a['frames_ok']} of {len(s['frames'])} frame sets, "
          f"median {a['area_m2'].get('median', float('nan')):.2f} m^2, hull bias removed "
          f"{a['hull_bias_removed_percent'].get('median', float('nan')):.2f} % (median), "
          f"sigma {a['sigma_m2'].get('median', float('nan')):.2f} m^2 (propagated), "
          f"{a['sigma_mc_m2'].get('median', float('nan')):.2f} m^2 (Monte Carlo)")
    print(f"tilt: {p['tilt']['frames_ok']} frame sets; skirt contours: {p['skirt']['frames_ok']}; "
          f"profile: {p['profile'].get('n_frames', 0)} frame sets")
    for method in ("klt", "cpd"):
        if f"velocity_{method}" in p:
            print(f"velocity {method}: {p[f'velocity_{method}']['frames_ok']} frame pairs")
    for note in s["notes"]:
        print(f"  note: {note}")
    truth = s.get("truth")
    if truth:
        print("against the synthetic truth:")
        for label, key in (("area per frame", "estimate"), ("area smoothed", "smoothed"),
                           ("area silhouette", "silhouette"), ("area hull", "hull")):
            e = truth.get("area", {}).get(key, {})
            if e.get("n"):
                print(f"  {label}: mean {e['mean_percent']:+.2f} %, sd {e['std_percent']:.2f} %, "
                      f"max |error| {e['max_abs_percent']:.2f} %, within 2 %: {100 * e['within_2_percent']:.0f} % "
                      f"of {e['n']} frame sets")
        t = truth.get("tilt", {})
        if t.get("n"):
            print(f"  tilt: RMS {t['rms_deg']:.3f} deg, max |error| {t['max_abs_deg']:.3f} deg "
                  f"(within 0.2 deg: {100 * t['within_0.2_deg']:.0f} %)")
        for method, v in truth.get("velocity", {}).items():
            if v.get("pairs"):
                line = (f"  velocity {method}: RMS error {v['rms_error_m_s']:.3f} m/s "
                        f"(true median speed {v['true_median_speed_m_s']:.3f} m/s, {v['points']} points)")
                if "rel_rms_error_m_s" in v:
                    line += (f"; vent subtracted: median speed {v['rel_median_speed_m_s']:.3f} m/s "
                             f"(true {v['rel_true_median_speed_m_s']:.3f}), RMS error {v['rel_rms_error_m_s']:.3f} m/s")
                print(line)
        sk = truth.get("skirt", {})
        if sk.get("n"):
            print(f"  skirt diameter: RMS error {sk['diameter_rms_error_m']:.3f} m (mean {sk['diameter_mean_error_m']:+.3f})")
    print(f"wrote {Path(s['products']['area']['file']).parent}" + (f" and {s['report']}" if s.get("report") else ""))


def _pool_arg(text: str):
    if text == "auto":
        return "auto"
    try:
        n = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: give auto or a whole number of frame sets") from None
    if n < 0:
        raise argparse.ArgumentTypeError(f"{text}: give auto or a whole number >= 0")
    return n


def cmd_fea(args) -> int:
    from ..core.jobs import run_job
    from ..core.reconstruction.reconstruct_job import parse_frames
    from ..core.footage.take import load_take

    take = load_take(args.take)
    frames = parse_frames(args.frames, take.time_base.n_sets) if args.frames else None
    s = run_job("fea", take, {"mesh": args.mesh, "units": args.units, "align": args.align, "frames": frames,
                              "pivot": _point(args.pivot, "--pivot", 3) if args.pivot else None, "pool": args.pool,
                              "axial": args.axial, "fit_scale": args.fit_scale, "align_kind": args.align_points})
    w = s["window"]
    print(f"FEA {Path(args.mesh).name} ({args.units}), align {args.align}: {len(s['frames'])} frame sets"
          + (f", {len(s['failed'])} failed" if s["failed"] else ""))
    print(f"  signed distance of the triplet points (positive outward): mean {w['mean_signed_m']:+.4f} m, "
          f"std {w['std_m']:.4f}, RMS {w['rms_m']:.4f}, p05 {w['p05_m']:+.4f}, p50 {w['p50_m']:+.4f}, "
          f"p95 {w['p95_m']:+.4f} m over {w['n_points']} points")
    fit = (s.get("window_fit") or {}).get("fitted", {})
    if "offset" in fit:
        o = fit["offset"]
        print(f"  fitted normal offset of the measured surface from the FEA surface (positive outward): "
              f"{o['value']:+.4f} m ± {o['sigma']:.4f} (the robust, weighted reading; per frame in fit.csv)")
    for key, value in s["extent_differences_median"].items():
        print(f"  {key.replace('_', ' ')}: {value:+.3f}")
    for k, why in s["failed"].items():
        print(f"  frame {k}: {why}")
    print(f"wrote {s['comparison_csv']} and alignment.json")
    return 0


TRACK_TARGETS = ("vent", "canopy,payload", "canopy-relative")


def _track_target(text: str) -> str:
    """--target: vent, canopy,payload (either order) or canopy-relative."""
    parts = sorted(p.strip() for p in text.split(","))
    if parts == ["canopy", "payload"]:
        return "canopy,payload"
    if text in TRACK_TARGETS:
        return text
    raise argparse.ArgumentTypeError(f"{text!r}: choose vent, canopy,payload (ground cameras) or canopy-relative "
                                     "(the payload's upward camera)")


def _cmd_track_system(args) -> int:
    from ..core.runtime.frame_runner import ConsoleProgress
    from ..core.jobs import run_job
    from ..core.footage.take import load_take

    config = {"middle": args.start, "max_reproj_px": args.max_reproj_px or 3.0,
              "smooth_window_s": args.smooth_window or 1.0, "outlier_filter": not args.no_outlier_filter}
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
    print(f"wrote {TakePaths.of(s['take']).tracks}: canopy.csv, payload.csv, their _2d.csv, "
          "system_summary.json")
    return 1 if s["status"] == "failed" else 0


def _cmd_track_relative(args) -> int:
    from ..core.runtime.frame_runner import ConsoleProgress
    from ..core.jobs import run_job
    from ..core.footage.take import load_take

    with ConsoleProgress("canopy-relative", unit="set") as progress:
        s = run_job("track-canopy-relative", load_take(args.take), {"trailing_distance_m": args.trailing_distance},
                    progress)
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
    return 0


def cmd_track(args) -> int:
    if args.target == "canopy,payload":
        return _cmd_track_system(args)
    if args.target == "canopy-relative":
        return _cmd_track_relative(args)
    from ..core.runtime.frame_runner import ConsoleProgress
    from ..core.jobs import run_job
    from ..core.footage.take import load_take
    from ..core.tracking.track_job import TrackConfig

    hints = {name: _point(v, "--hint", 2) for name, v in _pairs(args.hint, "--hint").items()}
    config = TrackConfig(start=args.start, vent_radius_px=args.vent_radius_px, vent_diameter_m=args.vent_diameter, range_m=args.range,
                         hints=hints, min_score=args.min_score, max_reproj_px=args.max_reproj_px or 1.0,
                         flat_field=args.flat_field, rig=args.rig, pose="off" if args.no_pose_correction else "auto",
                         smooth_window_s=args.smooth_window,
                         pivot=_point(args.pivot, "--pivot", 3) if args.pivot else None)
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
    print(f"wrote {s['files']['track']} and {s['files']['track_2d']}")
    truth = Path(args.take) / "truth" / "truth.toml" if Path(args.take).is_dir() else \
        Path(args.take).parent / "truth" / "truth.toml"
    if args.target == "vent" and truth.is_file() and "uplook" in truth.read_text():
        from ..core.synth.vent_truth import vent_track_accuracy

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


def cmd_bench(args) -> int:
    names = ("reconstruct", "cpd", "velocity", "fea-read", "keys", "gui", "flat-field")
    if not args.bench_args or args.bench_args[0] not in names:
        raise InputError("name the benchmark: `bench reconstruct [OPTIONS]`, `bench cpd [OPTIONS]`, "
                         "`bench velocity TAKE [OPTIONS]`, `bench fea-read [OPTIONS]`, `bench keys`, "
                         "`bench gui [OPTIONS]` or `bench flat-field TAKE [OPTIONS]`")
    if args.bench_args[0] == "gui":
        from ..core.bench.gui_bench import main_bench as gui_bench

        return gui_bench(args.bench_args[1:])
    if args.bench_args[0] == "keys":
        return _bench_keys(args.bench_args[1:])
    if args.bench_args[0] == "flat-field":
        from ..core.bench.flat_field_matching import main_bench as flat_field_bench

        return flat_field_bench(args.bench_args[1:])
    if args.bench_args[0] == "cpd":
        from ..core.bench.cpd_bench import main_bench as cpd_bench

        return cpd_bench(args.bench_args[1:])
    if args.bench_args[0] == "fea-read":
        from ..core.bench.fea_read_bench import main_bench as fea_read_bench

        return fea_read_bench(args.bench_args[1:])
    if args.bench_args[0] == "velocity":
        from ..core.bench.velocity_accuracy import main as velocity_bench

        return velocity_bench(args.bench_args[1:])
    from ..core.bench.reconstruct_bench import main_bench

    return main_bench(args.bench_args[1:])


def _bench_keys(argv: list[str]) -> int:
    """Seconds to key an empty's track in Blender (location + 2 properties) per frame count."""
    try:
        from ..addon.bench_keys import bench_keying
    except ImportError as e:
        raise InputError(f"the bpy module is not available ({e})", fix="run tools/setup.sh (it installs bpy)") from None
    counts = [int(a) for a in argv] or [1000, 5000, 50000]
    print(f"{'frames':>8} {'seconds':>9} {'us/frame':>9}")
    for n in counts:
        r = bench_keying(n)
        print(f"{n:>8} {r['seconds']:>9.4f} {1e6 * r['seconds'] / n:>9.2f}")
    return 0


# ---- parser ----------------------------------------------------------------------------
def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="chutescope", description="Photogrammetric analysis of parachute tests.")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")

    take = sub.add_parser("take", help="create or inspect a take").add_subparsers(dest="take_cmd", required=True,
                                                                                 metavar="ACTION")
    init = take.add_parser("init", help="create DIR/take.toml from existing footage and calibration",
                           description="Create a take from existing files; footage is not copied. Everything "
                                       "is opened and checked before take.toml is written.")
    init.add_argument("dir", help="take folder (created if needed)")
    init.add_argument("--calibration", required=True, help="rig calibration (Anipose calibration.toml, OpenCV "
                                                          "YAML/XML, COLMAP text folder, Caliscope camera_array.toml)")
    init.add_argument("--calibration-format", choices=["anipose", "opencv", "colmap", "caliscope"],
                      help="format of --calibration (default: from the file)")
    init.add_argument("--units", default="m", choices=["m", "cm", "mm", "in"],
                      help="unit of the calibration's translations (default m)")
    init.add_argument("--source", action="append", metavar="NAME=PATH", required=True,
                      help="frame source of camera NAME: a video file, an image folder or a glob; repeat per camera")
    init.add_argument("--timestamps", action="append", metavar="NAME=CSV",
                      help="per-frame timestamps of camera NAME (CSV with header frame,time_s)")
    init.add_argument("--offset", action="append", metavar="NAME=SECONDS", help="constant time offset of NAME")
    init.add_argument("--fps", type=float, help="frame rate of the common time base")
    init.add_argument("--name", help="take name (default: the folder name)")
    init.add_argument("--force", action="store_true", help="replace an existing take.toml")
    init.set_defaults(func=cmd_take_init)
    info = take.add_parser("info", help="check a take and print its cameras and time base")
    info.add_argument("take", help="take folder or take.toml")
    info.add_argument("--json", action="store_true", help="print the time-base summary as JSON")
    info.set_defaults(func=cmd_take_info)

    rig = sub.add_parser("rig", help="read, convert and inspect rig calibrations").add_subparsers(
        dest="rig_cmd", required=True, metavar="ACTION")
    conv = rig.add_parser("convert", help="convert a calibration between formats")
    conv.add_argument("input")
    conv.add_argument("output", help="file (.toml Anipose, .yaml/.xml OpenCV) or folder (COLMAP text)")
    conv.add_argument("--from", dest="from_format", choices=["anipose", "opencv", "colmap", "caliscope"])
    conv.add_argument("--to", dest="to_format", choices=["anipose", "opencv", "colmap"])
    conv.add_argument("--units", default="m", choices=["m", "cm", "mm", "in"], help="unit of the input's translations")
    conv.set_defaults(func=cmd_rig_convert)
    rinfo = rig.add_parser("info", help="print intrinsics, fields of view and baselines (paper Table 4)")
    rinfo.add_argument("calibration")
    rinfo.add_argument("--format", choices=["anipose", "opencv", "colmap", "caliscope"])
    rinfo.add_argument("--units", default="m", choices=["m", "cm", "mm", "in"])
    rinfo.set_defaults(func=cmd_rig_info)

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
    from ..core.calibration.rig_calibration import DISTORTION_MODELS

    cal.add_argument("--model", default="k1k2p1p2k3", choices=list(DISTORTION_MODELS),
                     help="distortion coefficients to fit (default k1k2p1p2k3)")
    cal.add_argument("--every", type=int, default=1, help="use every N-th frame (default 1)")
    cal.add_argument("--workers", type=int, help="detection processes (default: all cores)")
    cal.add_argument("--export", action="append", choices=["opencv", "colmap"],
                     help="also write calibration.yaml (OpenCV) or colmap/ (COLMAP text)")
    cal.set_defaults(func=cmd_calibrate)

    ff = sub.add_parser("flatfield", help="estimate each camera's per-pixel gain map from its flat-field cards",
                        description="Estimate per-pixel gain from the gray and white card images named in "
                                    "take.toml and store it under TAKE/analysis/flat_field/.")
    ff.add_argument("take")
    ff.add_argument("--model", default="auto", choices=["auto", "uniform", "per_pixel"],
                    help="dark-offset model: one offset for the sensor, per pixel (white - gray), or chosen from "
                         "the cards' noise (default)")
    ff.add_argument("--camera", action="append", help="only this camera (repeatable)")
    ff.set_defaults(func=cmd_flatfield)

    synth = sub.add_parser("synth", help="synthetic takes with ground truth").add_subparsers(
        dest="synth_cmd", required=True, metavar="KIND")
    up = synth.add_parser("uplook", help="the ASPIRE three-camera uplook take of a disk-gap-band canopy")
    up.add_argument("dir", help="output folder (must not exist or be empty)")
    up.add_argument("--width", type=int, default=480, help="image width in pixels (aspect 3840:2400 kept by --height)")
    up.add_argument("--height", type=int, default=300)
    up.add_argument("--frames", type=int, default=40, help="number of frame slots")
    up.add_argument("--fps", type=float, default=250.0)
    up.add_argument("--seed", type=int, default=0)
    up.add_argument("--drops", type=int, default=2, help="dropped frames per camera")
    up.add_argument("--no-noise", action="store_true", help="no sensor noise")
    up.add_argument("--calibration-placements", type=int, default=0,
                    help="also render this many dot-board placements as calibration footage (default 0)")
    up.add_argument("--flat-cards", type=int, default=4, help="gray and white flat-field cards each (default 4)")
    up.add_argument("--no-lines", action="store_true",
                    help="leave out the suspension lines and gap radials (an unoccluded vent, for measuring trackers)")
    up.set_defaults(func=cmd_synth_uplook)
    gr = synth.add_parser("ground", help="gimbal ground cameras tracking a descending canopy and payload (paper 000)")
    gr.add_argument("dir", help="output folder (must not exist or be empty)")
    gr.add_argument("--cameras", type=int, default=3, help="3 or 4 ground cameras (default 3)")
    gr.add_argument("--width", type=int, default=640)
    gr.add_argument("--height", type=int, default=480)
    gr.add_argument("--fps", type=float, default=10.0)
    gr.add_argument("--duration", type=float, default=60.0, help="seconds of video (default 60)")
    gr.add_argument("--seed", type=int, default=0)
    gr.add_argument("--second-parachute", action="store_true", help="a second canopy in view early in the take")
    gr.add_argument("--lose-camera", metavar="NAME:T0:T1", help="that camera's gimbal loses the system from T0 to T1 s")
    gr.add_argument("--gimbal-short", type=float, default=0.0, metavar="S",
                    help="gimbal files end this many seconds before the video")
    gr.add_argument("--no-noise", action="store_true", help="no sensor or encoder noise")
    gr.set_defaults(func=cmd_synth_ground)
    pc = synth.add_parser("payload-camera", help="the payload's upward camera watching a red/green canopy (paper 000)")
    pc.add_argument("dir", help="output folder (must not exist or be empty)")
    pc.add_argument("--width", type=int, default=600)
    pc.add_argument("--height", type=int, default=400)
    pc.add_argument("--frames", type=int, default=72)
    pc.add_argument("--fps", type=float, default=30.0)
    pc.add_argument("--seed", type=int, default=0)
    pc.add_argument("--no-glare", action="store_true", help="no sun glare frames")
    pc.add_argument("--no-occlusion", action="store_true", help="no riser occlusion frames")
    pc.add_argument("--no-noise", action="store_true", help="no sensor noise")
    pc.set_defaults(func=cmd_synth_payload_camera)

    blend = sub.add_parser("blend", help="build a .blend of a take (cameras, footage, time base) with the bpy module")
    blend.add_argument("take", help="take folder or take.toml")
    blend.add_argument("-o", "--output", required=True, help="the .blend to write")
    blend.add_argument("--no-footage", action="store_true", help="cameras only, no background footage")
    blend.set_defaults(func=cmd_blend)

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

    exp = sub.add_parser("export", help="write reconstructed clouds as PLY files")
    exp.add_argument("take", help="take folder or take.toml")
    exp.add_argument("--clouds", required=True, metavar="DIR",
                     help="output folder: frame_NNNNNN_pairwise.ply and frame_NNNNNN_triplet.ply per frame set")
    exp.add_argument("--frames", help="only these frame sets (A:B[:STEP])")
    exp.set_defaults(func=cmd_export)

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
    trk.add_argument("--target", default="vent", type=_track_target, metavar="vent|canopy,payload|canopy-relative",
                     help="what to track (default vent)")
    trk.add_argument("--start", type=int, help="frame set to start from (vent default: the first where the vent is "
                                               "found; canopy,payload default: the middle frame set)")
    trk.add_argument("--trailing-distance", type=float, metavar="M",
                     help="canopy-relative: camera to canopy distance, metres (default: the take's [payload_camera])")
    trk.add_argument("--no-outlier-filter", action="store_true",
                     help="canopy,payload: keep the pixel histories' outliers")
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
    trk.add_argument("--pivot", metavar="X,Y,Z", help="tilt about this world point (default: the rig origin)")
    trk.set_defaults(func=cmd_track)

    prd = sub.add_parser("products", help="projected area, tilt, velocities, skirt contours, profile, swing, plumb "
                                          "angle, angle of attack, report",
                         description="The canopy data products from the take's clouds and vent track, and the "
                                     "canopy-payload system products from the canopy and payload tracks of ground "
                                     "cameras: one CSV per product under TAKE/analysis/products/, PNG plots, and "
                                     "TAKE/analysis/report.html.")
    prd.add_argument("take", help="take folder or take.toml")
    prd.add_argument("--frames", help="A:B[:STEP] frame sets (default: every frame set with a cloud)")
    prd.add_argument("--pivot", metavar="X,Y,Z", help="world point the canopy swings about, e.g. the line "
                                                      "confluence (default: the tracking's pivot)")
    prd.add_argument("--series", action="append", metavar="NAME=CSV",
                     help="a time series (CSV time_s,value, e.g. the load) to set against the area; repeatable")
    prd.add_argument("--reference-profile", metavar="FILE",
                     help="reference canopy profile: CSV r,z in metres, or an FEA canopy mesh (axis along its z)")
    prd.add_argument("--reference-units", default="m", choices=["m", "mm", "in"], help="units of a reference mesh")
    prd.add_argument("--area-smooth-window", type=float, default=0.04, metavar="SECONDS",
                     help="area_smooth_m2: robust local quadratic over this window (default 0.04; 0: none)")
    prd.add_argument("--silhouette-window", type=float, default=0.1, metavar="SECONDS",
                     help="area_silhouette_m2: the cloud's level over this window (default 0.1)")
    prd.add_argument("--no-silhouette", action="store_true",
                     help="skip area_silhouette_m2 (it reads every camera's image of every frame set)")
    prd.add_argument("--profile-window", metavar="T0:T1", help="seconds of the take the profile collects")
    prd.add_argument("--profile-cloud", default="triplet", choices=["triplet", "pairwise"])
    prd.add_argument("--velocity-points", default="skirt", choices=["skirt", "all"],
                     help="points given a velocity (default: the skirt, as the paper)")
    prd.add_argument("--klt-camera", help="camera whose images KLT tracks (default: the first)")
    prd.add_argument("--cpd-dims", type=int, default=2, choices=[2, 3], help="CPD in the plane (2) or in 3D")
    prd.add_argument("--cpd-span", type=int, default=1, metavar="N",
                     help="CPD registers frame set k onto k+N (default 1: consecutive clouds); the velocity is "
                          "the pair's mean. The clouds' noise is the same at any N, the motion grows with N")
    prd.add_argument("--no-velocity", action="store_true", help="skip the velocities (the slowest product)")
    prd.add_argument("--no-report", action="store_true", help="write the products without report.html")
    prd.add_argument("--wind", metavar="VE,VN", help="ground cameras: constant wind, m/s east and north (default: the "
                                                     "mean groundspeed of canopy and payload, as the paper)")
    prd.add_argument("--wind-profile", metavar="CSV", help="ground cameras: wind by height, columns z_m,ve_mps,vn_mps")
    prd.add_argument("--derivative-window", type=float, metavar="SECONDS",
                     help="ground cameras: the smoothing differentiator's window (default: half the swing period)")
    prd.set_defaults(func=cmd_products)

    fea = sub.add_parser("fea", help="align an FEA canopy mesh to the measured clouds and compare",
                         description="Reads an FEA canopy (meshio formats, LS-DYNA decks, CSV r,z profiles), aligns "
                                     "it to each frame set's triplet cloud (vent and canopy axis, then a weighted, "
                                     "robust fit along the lines of sight pooled over neighbouring frame sets, scale "
                                     "held) and writes TAKE/analysis/fea/comparison.csv, fit.csv, alignment.json and "
                                     "histogram.png. Not built yet: scaled alignment.")
    fea.add_argument("take", help="take folder or take.toml")
    fea.add_argument("--mesh", required=True, help="the FEA canopy file")
    fea.add_argument("--units", default="m", choices=["mm", "m", "in"], help="units of the mesh (default m)")
    fea.add_argument("--align", default="icp", choices=["none", "axis", "icp"],
                     help="none: the world frame as given; axis: vent and axis; icp: axis then ICP (default)")
    fea.add_argument("--frames", help="A:B[:STEP] frame sets (default: every frame set with a cloud)")
    fea.add_argument("--pivot", metavar="X,Y,Z", help="the canopy axis runs pivot -> vent (default: the tracking's pivot)")
    fea.add_argument("--fit-scale", action="store_true",
                     help="icp: also fit the FEA surface's size (a factor about its vent); held by default")
    fea.add_argument("--pool", type=_pool_arg, default="auto", metavar="auto|N",
                     help="icp: frame sets on each side that share one fit; auto (default): each frame set alone, "
                          "pooled with 5 on each side only where alone its axial position is not determined to 3 cm")
    fea.add_argument("--axial", default="fit", choices=["fit", "vent", "skirt"],
                     help="icp: the axial position fitted (default), or held at the vent or the skirt")
    fea.add_argument("--align-points", default=None, choices=["triplet", "pairwise", "both"],
                     help="icp: the points the alignment fits (default: the compared triplet points)")
    fea.set_defaults(func=cmd_fea)

    bench = sub.add_parser("bench", help="benchmarks that print tables (bench reconstruct --help; bench cpd --help; "
                                               "bench velocity --help; bench fea-read --help; bench keys; "
                                               "bench gui --help; bench flat-field --help)")
    bench.add_argument("bench_args", nargs=argparse.REMAINDER,
                       metavar="reconstruct|cpd|velocity|fea-read|keys|gui|flat-field [OPTIONS]")
    bench.set_defaults(func=cmd_bench)

    from .dist import add_parser as add_dist_parser  # dist: per-platform extension zips

    add_dist_parser(sub)

    demo = sub.add_parser("demo", help="main job on the built-in synthetic take: synthesize, check, run every step, build the scene with the results")
    demo.add_argument("dir", nargs="?", default="demo", help="output folder (default ./demo)")
    demo.add_argument("--width", type=int, default=480)
    demo.add_argument("--height", type=int, default=300)
    demo.add_argument("--frames", type=int, default=40)
    demo.add_argument("--seed", type=int, default=0)
    demo.add_argument("--no-run", action="store_true", help="only synthesize the take and build the scene")
    demo.set_defaults(func=cmd_demo)

    run = sub.add_parser("run", help="every step the take calls for, in order (resumable)",
                         description="Run every job the take's kind calls for, in order: uplook cameras: reconstruct "
                                     "(pose correction and clouds), track-vent, canopy-products, fea (when take.toml "
                                     "names a [fea] mesh), report; ground gimbal cameras: track-system, "
                                     "system-products, report; the payload's upward camera: track-canopy-relative, "
                                     "canopy-relative-products, report. Each step keeps what it finished: a run "
                                     "again resumes.")
    run.add_argument("take", help="take folder or take.toml")
    run.add_argument("--until", metavar="STEP", help="stop after this step")
    run.add_argument("--from", dest="start", metavar="STEP", help="start at this step")
    run.set_defaults(func=cmd_run)
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except ChuteScopeError as exc:
        print(f"chutescope: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("chutescope: interrupted", file=sys.stderr)
        return 130
