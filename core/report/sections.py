"""The report's sections on the take, its time base, calibration, reconstruction and vent track."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from .context import REPORT_FILES_DIR, ReportContext, not_run
from .format import fmt, read_json, relative_to, short_text


# ---- sections ---------------------------------------------------------------------------------
def take_section(ctx: ReportContext) -> dict:
    if ctx.take is None:
        return {"status": "error", "error": ctx.take_error,
                "command": "bin/chutescope take init DIR --calibration FILE --source NAME=PATH ..."}
    take = ctx.take
    cams = []
    for c in take.cameras:
        row = {"name": c.name, "source": relative_to(c.source, take.root),
               "timestamps": relative_to(c.timestamps, take.root) if c.timestamps else "—",
               "bit_depth": c.bit_depth or "—"}
        try:
            src = take.sources[c.name]
            row.update(kind=src.kind, resolution=f"{src.width} × {src.height}", frames=len(src),
                       fps=fmt(src.fps, 3) if src.fps else "—")
        except Exception as e:
            row.update(kind="—", resolution="—", frames="—", fps="—", error=f"cannot open: {e}")
            ctx.note("take", f"{c.name}: the frame source cannot be opened: {e}")
        cams.append(row)
    facts = [("take folder", str(take.root.resolve())), ("take file", str(take.file)),
             ("calibration", str(take.calibration)), ("cameras", str(len(take.cameras))),
             ("frame rate of the time base", fmt(take.fps, 3, "fps") if take.fps else "from the footage"),
             ("ground truth", str(take.ground_truth) if take.ground_truth else "none (a real take)")]
    return {"facts": facts, "cameras": cams}


def timebase_section(ctx: ReportContext) -> dict:
    if ctx.take is None:
        return not_run(ctx.cmd("bin/chutescope take info TAKE"), "the take could not be loaded")
    s = ctx.take.time_base.summary()
    for n in s["notes"]:
        ctx.note("time base", n)
    cams = []
    for c in s["cameras"]:
        slots = c["dropped_slots"]
        cams.append({
            "name": c["name"], "recorded": c["recorded_frames"], "dropped": c["dropped_frames"],
            "dropped_slots": ", ".join(map(str, slots[:20])) + (f", … ({len(slots)})" if len(slots) > 20 else "")
            or "—",
            "timestamps": "yes" if c["timestamps"] else "no (index / fps)", "offset": fmt(c["offset_s"] * 1e3, 3),
            "sets_ok": c["sets_ok"], "missing": ", ".join(f"{k.replace('_', ' ')} {v}"
                                                        for k, v in c["sets_missing"].items() if v) or "—",
            "max_residual_us": fmt(None if c["max_residual_s"] is None else 1e6 * c["max_residual_s"], 1),
            "max_jitter_us": fmt(1e6 * c["max_jitter_s"], 1)})
    facts = [("frame rate", f"{fmt(s['fps'], 3)} fps ({s['fps_source']})"),
             ("first frame set at", fmt(1e3 * s["t0_s"], 4, "ms")), ("frame sets", str(s["n_sets"])),
             ("complete frame sets (every camera)", f"{s['complete_sets']} of {s['n_sets']}"),
             ("largest spread between cameras in a set", fmt(1e6 * s["max_spread_s"], 1, "µs")),
             ("duration", fmt(s["n_sets"] / s["fps"], 4, "s") if s["fps"] else "—")]
    return {"facts": facts, "cameras": cams}


def calibration_report(ctx: ReportContext) -> tuple[dict | None, Path | None]:
    cands = [Path(ctx.take.calibration).parent / "report.json", ctx.paths.calibration / "report.json"]
    names = set(ctx.take.camera_names)
    for p in cands:
        if p.is_file():
            try:
                rep = read_json(p)
            except (OSError, ValueError):
                continue
            if isinstance(rep, dict) and "rms_px" in rep and names & {c.get("name") for c in rep.get("cameras", [])}:
                return rep, p
    return None, None


def calibration_section(ctx: ReportContext) -> dict:
    if ctx.take is None:
        return not_run(ctx.cmd("bin/chutescope rig info CALIBRATION"), "the take could not be loaded")
    take = ctx.take
    rig = take.rig
    rel = rig.relative_to_first()
    rep, rep_path = calibration_report(ctx)
    per = {c["name"]: c for c in (rep or {}).get("cameras", [])}
    try:
        from ..footage.flat_field import flat_field_path

        flat = {n: flat_field_path(take, n).is_file() for n in take.camera_names}
    except Exception:
        flat = {}
    cams = []
    for cam, r in zip(rig, rel):
        h, v = cam.fov_deg()
        q = per.get(cam.name, {})
        std = q.get("std", {})
        d = cam.dist8
        cams.append({
            "name": cam.name, "size": f"{cam.width} × {cam.height}",
            "fx": fmt(cam.fx, 2) + (f" ± {fmt(std['fx'], 2)}" if "fx" in std else ""),
            "fy": fmt(cam.fy, 2) + (f" ± {fmt(std['fy'], 2)}" if "fy" in std else ""),
            "cx": fmt(cam.cx, 2) + (f" ± {fmt(std['cx'], 2)}" if "cx" in std else ""),
            "cy": fmt(cam.cy, 2) + (f" ± {fmt(std['cy'], 2)}" if "cy" in std else ""),
            "dist": ",  ".join(f"{x:+.5g}" for x in (d if cam.is_rational else d[:5])), "rational": cam.is_rational,
            "fov": f"{h:.2f} × {v:.2f}", "baseline": fmt(r["distance_m"], 4), "angle": fmt(r["angle_deg"], 3),
            "rms": fmt(q.get("rms_px"), 3) if q else "not known",
            "views": q.get("views_used", "—") if q else "—",
            "coverage": f"{100 * q['coverage']:.0f} %" if q.get("coverage") is not None else "—",
            "flat": "yes" if flat.get(cam.name) else "no"})
    facts = [("calibration file", str(take.calibration)),
             ("format / units", f"{take.calibration_format or 'from the file'} / {take.calibration_units}")]
    if rep:
        facts += [("calibration report", str(rep_path)),
                  ("reprojection RMS, all cameras", fmt(rep.get("rms_px"), 3, "px")),
                  ("points (outliers)", f"{rep.get('n_points', '—')} ({rep.get('n_outliers', '—')})"),
                  ("board placements", str(rep.get("n_placements", "—"))),
                  ("distortion model", str(rep.get("model", "—")))]
        for w in rep.get("warnings", []):
            ctx.note("calibration", w)
        quality = None
    else:
        how = ctx.cmd("bin/chutescope calibrate OUTDIR --take TAKE") if take.calibration_board else \
            "bin/chutescope calibrate OUTDIR --board BOARD.toml --images NAME=PATH ..."
        quality = {"why": "No calibration report (the report.json that bin/chutescope calibrate writes) lies "
                          "beside the calibration file", "command": how}
    if not any(flat.values()):
        ctx.note("calibration", "no flat-field gain maps: frames are analysed as recorded"
                 + (f" (run `{ctx.cmd('bin/chutescope flatfield TAKE')}` to make them)"
                    if any(c.flat_field for c in take.cameras) else ""))
    return {"facts": facts, "cameras": cams, "quality": quality, "has_report": bool(rep)}


def pose_correction_summary(ctx: ReportContext, run: dict | None) -> dict | None:
    from ..reconstruction.reconstruct_job import POSE_REPORT

    path = ctx.paths.pose / POSE_REPORT
    if path.is_file():
        rep = read_json(path)
        status = (run or {}).get("pose_correction", {}).get("status", "computed")
    else:
        rep = (run or {}).get("pose_correction")
        if not rep:
            return None
        status = rep.get("status", "—")
    if status in ("off", "skipped", "failed"):
        reason = (run or {}).get("pose_correction", {}).get("reason") or rep.get("reason", "")
        if path.is_file():
            reason = (reason + "; " if reason else "") + "a pose-correction report of an earlier run is in " \
                     "analysis/pose_correction/ but the last run did not use it"
        return {"status": status, "reason": reason}
    std = {s["name"]: s for s in rep.get("std_deg", [])}
    rows = []
    for c in rep.get("corrections", []):
        s = std.get(c["name"], {})
        rows.append({"name": c["name"] + (" (reference)" if c.get("reference") else ""),
                     **{k: fmt(c.get(f"{k}_deg"), 4) + (f" ± {fmt(s[k + '_deg'], 4)}" if s.get(k + "_deg") else "")
                        for k in ("pitch", "yaw", "roll")},
                     "angle": fmt(c.get("angle_deg"), 4)})
    for n in rep.get("notes", []):
        ctx.note("pose correction", n)
    facts = [("status", status),
             ("reprojection RMS before → after", f"{fmt(rep.get('rms_before_px'), 3)} → "
                                                 f"{fmt(rep.get('rms_after_px'), 3)} px"),
             ("median before → after", f"{fmt(rep.get('median_before_px'), 3)} → "
                                       f"{fmt(rep.get('median_after_px'), 3)} px"),
             ("triplets used / available", f"{rep.get('n_triplets_used', '—')} / "
                                           f"{rep.get('n_triplets_available', '—')}"),
             ("frame sets sampled", str(rep.get("n_frames", "—"))),
             ("converged", fmt(rep.get("converged")))]
    weak = rep.get("weakest_combination") or {}
    if weak.get("std_deg") is not None:
        held = " (held at the calibration)" if weak.get("held_at_calibration") else " (fitted)"
        scale = f", depth scale ± {fmt(weak['depth_scale_sd_percent'], 2)} %" if "depth_scale_sd_percent" in weak else ""
        facts.append(("least determined combination, 1σ", f"{fmt(weak['std_deg'], 4)} deg{scale}{held}"))
    facts.append(("convention", rep.get("convention", "—")))
    return {"status": status, "facts": facts, "rows": rows, "report": rep}


def reconstruction_section(ctx: ReportContext) -> dict:
    from ..products.plots.reconstruction import plot_reconstruction_stats, reconstruction_stats

    clouds = ctx.paths.clouds
    run_path = ctx.paths.reconstruct_run
    run = read_json(run_path) if run_path.is_file() else None
    stats = reconstruction_stats(clouds)
    if not stats and run is None:
        return not_run(ctx.cmd("bin/chutescope reconstruct TAKE"), "no point clouds in analysis/clouds/")
    ok = [r for r in stats if r["status"] == "ok"]
    failed = [r for r in stats if r["status"] != "ok"]
    n_sets = ctx.take.time_base.n_sets if ctx.take is not None and ctx._tb_ok else None
    facts = [("frame sets reconstructed", f"{len(ok)}" + (f" of {n_sets}" if n_sets else "")),
             ("frame sets failed", str(len(failed)))]
    for kind in ("pairwise", "triplet"):
        pts = np.array([r[f"{kind}_points"] for r in ok], float)
        rep = np.array([np.nan if r[f"{kind}_reproj_px"] is None else r[f"{kind}_reproj_px"] for r in ok], float)
        if len(pts):
            facts.append((f"{kind} points per frame set: median (min – max)",
                          f"{fmt(float(np.median(pts)), 0)} ({fmt(pts.min(), 0)} – {fmt(pts.max(), 0)})"))
            if np.isfinite(rep).any():
                facts.append((f"{kind} median reprojection error, median over frame sets",
                              fmt(float(np.nanmedian(rep)), 3, "px")))
    if run:
        facts += [("last run", f"{run.get('frames_done', '—')} done, {run.get('frames_skipped', '—')} skipped, "
                               f"{len(run.get('frames_failed', []))} failed in {fmt(run.get('seconds'), 1, 's')}"),
                  ("rig used", str(run.get("rig", "—"))), ("flat field", fmt(run.get("flat_field")))]
        opts = (run.get("config") or {}).get("options") or {}
        if opts:
            clean = opts.get("clean", {})
            match = opts.get("match", {})
            facts.append(("options", f"epipolar gate {match.get('gate_px', '—')} px, depth range "
                                     f"{match.get('depth_range_m', '—')} m, max reprojection "
                                     f"{clean.get('max_reproj_px', '—')} px"))
    plot = None
    if ok and ctx.make_plots:
        out = plot_reconstruction_stats(clouds, ctx.analysis / REPORT_FILES_DIR / "reconstruction.png", stats=stats)
        plot = ctx.img(out) if out else None
    elif (ctx.analysis / REPORT_FILES_DIR / "reconstruction.png").is_file():
        plot = ctx.img(ctx.analysis / REPORT_FILES_DIR / "reconstruction.png")
    cams = ctx.take.camera_names if ctx.take is not None else []
    rows = []
    for r in stats:
        if r["status"] == "ok":
            used = r.get("cameras_used") or []
            rows.append({"frame": r["frame"], "time": fmt(r.get("time_s"), 4),
                         "cameras": ", ".join(used) if len(used) != len(cams) else "all",
                         "features": " / ".join(str(r["n_features"].get(c, "—")) for c in cams)
                         if r.get("n_features") else "—",
                         "pairwise": r["pairwise_points"], "triplet": r["triplet_points"],
                         "rp_pair": fmt(r["pairwise_reproj_px"], 3), "rp_trip": fmt(r["triplet_reproj_px"], 3),
                         "status": "ok"})
        else:
            rows.append({"frame": r["frame"], "time": "—", "cameras": "—", "features": "—", "pairwise": "—",
                         "triplet": "—", "rp_pair": "—", "rp_trip": "—", "status": r["status"]})
    pose = pose_correction_summary(ctx, run)
    return {"status": "ok" if ok else "error", "facts": facts, "plot": plot, "rows": rows,
            "failed": [{"frame": r["frame"], "reason": r["status"]} for r in failed][:50],
            "n_failed": len(failed), "pose": pose,
            "error": None if ok else "no frame set was reconstructed",
            "command": ctx.cmd("bin/chutescope reconstruct TAKE"), "camera_names": " / ".join(cams)}


def vent_section(ctx: ReportContext) -> dict:
    tdir = ctx.paths.tracks
    path = tdir / "vent_summary.json"
    if not path.is_file():
        return not_run(ctx.cmd("bin/chutescope track TAKE"), "no vent track (analysis/tracks/vent_summary.json)")
    s = read_json(path)
    for n in s.get("notes", []):
        ctx.note("vent tracking", n)
    facts = [("status", str(s.get("status", "—"))),
             ("frame sets triangulated", f"{s.get('frames_ok', '—')} of {s.get('frame_sets', '—')} "
                                         f"({fmt(100 * (1 - s.get('frames_rejected_fraction', math.nan)), 1)} %)"),
             ("start frame set", str(s.get("start_frame", "—"))),
             ("median reprojection error", fmt(s.get("median_reproj_px"), 3, "px")),
             ("rig", str(s.get("rig", "—"))), ("flat field", fmt(s.get("flat_field"))),
             ("tilt pivot (world, m)", short_text(s.get("tilt_pivot")))]
    counts = (s.get("counts") or {}).get("cameras", {})
    cams = []
    names = list(dict.fromkeys((ctx.take.camera_names if ctx.take is not None else [])
                               + list(s.get("template_radius_px") or {}) + list(counts)))
    for name in names:
        cams.append({"name": name, "radius": fmt((s.get("template_radius_px") or {}).get(name), 2),
                     "score": fmt((s.get("median_score") or {}).get(name), 3),
                     "rejected": fmt(100 * (s.get("views_rejected_fraction") or {}).get(name, math.nan), 1),
                     "counts": ", ".join(f"{k} {v}" for k, v in sorted(counts.get(name, {}).items()))})
    frames = (s.get("counts") or {}).get("frames", {})
    if frames:
        facts.append(("frame sets by outcome", ", ".join(f"{k} {v}" for k, v in sorted(frames.items()))))
    plot = ctx.plots.written.get("vent_track") if ctx.plots is not None else None
    if plot is None and (ctx.paths.products / "plots" / "vent_track.png").is_file():
        plot = ctx.paths.products / "plots" / "vent_track.png"
    return {"facts": facts, "cameras": cams, "plot": ctx.img(plot) if plot else None}
