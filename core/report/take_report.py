"""The take report: one HTML page, TAKE/analysis/report.html, that a test engineer can send
a colleague.

    write_report(take_dir, *, make_plots=True) -> Path
    report_context(take_dir, *, make_plots=True) -> dict   (what the template is given)

Sections: take summary (cameras, resolution, frame rate, frames), time base (drops and sync
residuals per camera, from TimeBase.summary() as `take info` prints them), calibration
(intrinsics per camera; reprojection RMS and warnings when the calibration job's report.json
lies beside the calibration), reconstruction (run log, points and reprojection error per
frame set, failures, pose correction), vent tracking (vent_summary.json), every data product
(products/: a short table of its key figures with units, its failures grouped by reason, and
its plot(s)), accuracy against truth and notes.

Accuracy against truth: per product a table from products_summary.json "truth" (area per
frame / smoothed / hull, and the tight boundary from truth/area.csv; tilt; velocity per method;
skirt diameter), the per-frame area error plot, and a pass/fail badge for each figure the
issue sets a target for (area within AREA_TARGET_PERCENT = 2 % in every frame after
inflation, tilt within TILT_TARGET_DEG = 0.2 deg), computed from the numbers by
target_verdict(); then the vent track against a synthetic take's truth, drop recovery and the
pose correction against the known drift.

Every input is optional: a section whose input is missing says "not run" and gives the
command that makes it; one that cannot be read says why. Nothing from a file reaches the page
unescaped (Jinja2 autoescape). Images are linked by relative path (products/plots/*.png,
report_files/*.png), so the page stays light and renders when opened from disk beside them.
"""
from __future__ import annotations

import csv
import datetime as _dt
import json
import math
import os
import re
import shlex
import tomllib
from dataclasses import dataclass
from pathlib import Path
from urllib.parse import quote

import numpy as np
from ..footage.take_paths import TakePaths

REPORT_FILE = "report.html"
REPORT_FILES_DIR = "report_files"       # the report's own images, under TAKE/analysis/
TEMPLATE = Path(__file__).with_name("report_template.html.j2")
NOT_RUN = "not run"


# ---- small helpers --------------------------------------------------------------------------
def fmt(value, digits: int = 3, unit: str = "") -> str:
    """A number for a table: fixed digits for ordinary sizes, exponent for tiny/huge ones;
    None/NaN as an em dash."""
    if value is None or isinstance(value, str):
        return "—" if value in (None, "") else value
    if isinstance(value, bool):
        return "yes" if value else "no"
    try:
        v = float(value)
    except (TypeError, ValueError):
        return str(value)
    if not math.isfinite(v):
        return "—"
    if isinstance(value, (int, np.integer)):
        text = f"{int(value):d}"
    elif v != 0 and (abs(v) < 10 ** -digits or abs(v) >= 1e7):
        text = f"{v:.{max(digits - 1, 1)}e}"
    else:
        text = f"{v:.{digits}f}"
    return f"{text} {unit}".rstrip()


def _read_json(path: Path):
    return json.loads(Path(path).read_text())


def _csv_rows(path: Path) -> list[dict]:
    with open(path, newline="", encoding="utf-8", errors="replace") as f:
        return list(csv.DictReader(f))


def _flatten(d, prefix: str = "", depth: int = 0) -> list[tuple[str, str]]:
    """Key/value rows of a (nested) dict for a table; lists shortened."""
    rows = []
    if not isinstance(d, dict):
        return [(prefix or "value", _short(d))]
    for k, v in d.items():
        key = f"{prefix}.{k}" if prefix else str(k)
        if isinstance(v, dict) and depth < 2:
            rows += _flatten(v, key, depth + 1)
        else:
            rows.append((key, _short(v)))
    return rows


def _short(v) -> str:
    if isinstance(v, float):
        return fmt(v, 4)
    if isinstance(v, (list, tuple)):
        items = [_short(x) for x in v[:8]]
        return "[" + ", ".join(items) + (f", … ({len(v)} items)" if len(v) > 8 else "") + "]"
    if isinstance(v, dict):
        return json.dumps(v, default=str)[:300]
    return fmt(v) if isinstance(v, (int, np.integer)) else str(v)


def _rel(path, root: Path) -> str:
    """A path relative to the take folder when inside it, else as given."""
    try:
        rel = os.path.relpath(Path(path), Path(root))
    except ValueError:          # another drive
        return str(path)
    return str(path) if rel.startswith("..") else Path(rel).as_posix()


def _section(title: str, anchor: str, build, *args) -> dict:
    """Run a section builder; an unexpected failure becomes the section's error text."""
    try:
        sec = build(*args)
    except Exception as e:  # the report must come out whatever a file holds
        sec = {"status": "error", "error": f"{type(e).__name__}: {e}"}
    sec.setdefault("status", "ok")
    sec.update(title=title, anchor=anchor)
    return sec


def _not_run(command: str, why: str) -> dict:
    return {"status": NOT_RUN, "why": why, "command": command}


class _Ctx:
    def __init__(self, take_dir: Path):
        self.input = take_dir
        self.root = take_dir.parent if take_dir.is_file() else take_dir
        self.take = None
        self.take_error = None
        self.paths = TakePaths.of(self.root)
        self.analysis = self.paths.analysis
        self.notes: list[dict] = []          # {source, text}
        self.arg = shlex.quote(str(take_dir))
        self.make_plots = True
        self.plots = None                    # product_plots.Plots of this run, when drawn
        self._tb_ok = False                  # the time base could be built

    def cmd(self, template: str) -> str:
        return template.replace("TAKE", self.arg)

    def note(self, source: str, text) -> None:
        self.notes.append({"source": source, "text": str(text)})

    def img(self, path: Path) -> str:
        rel = os.path.relpath(Path(path), self.analysis)
        return "/".join(quote(part) for part in Path(rel).as_posix().split("/"))

    @property
    def truth_dir(self) -> Path | None:
        if self.take is not None and self.take.ground_truth is not None:
            return Path(self.take.ground_truth).parent
        return None


# ---- sections ---------------------------------------------------------------------------------
def _take_section(ctx: _Ctx) -> dict:
    if ctx.take is None:
        return {"status": "error", "error": ctx.take_error,
                "command": "bin/chutescope take init DIR --calibration FILE --source NAME=PATH ..."}
    take = ctx.take
    cams = []
    for c in take.cameras:
        row = {"name": c.name, "source": _rel(c.source, take.root),
               "timestamps": _rel(c.timestamps, take.root) if c.timestamps else "—",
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


def _timebase_section(ctx: _Ctx) -> dict:
    if ctx.take is None:
        return _not_run(ctx.cmd("bin/chutescope take info TAKE"), "the take could not be loaded")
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


def _calibration_report(ctx: _Ctx) -> tuple[dict | None, Path | None]:
    cands = [Path(ctx.take.calibration).parent / "report.json", ctx.paths.calibration / "report.json"]
    names = set(ctx.take.camera_names)
    for p in cands:
        if p.is_file():
            try:
                rep = _read_json(p)
            except (OSError, ValueError):
                continue
            if isinstance(rep, dict) and "rms_px" in rep and names & {c.get("name") for c in rep.get("cameras", [])}:
                return rep, p
    return None, None


def _calibration_section(ctx: _Ctx) -> dict:
    if ctx.take is None:
        return _not_run(ctx.cmd("bin/chutescope rig info CALIBRATION"), "the take could not be loaded")
    take = ctx.take
    rig = take.rig
    rel = rig.relative_to_first()
    rep, rep_path = _calibration_report(ctx)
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


def _pose_correction(ctx: _Ctx, run: dict | None) -> dict | None:
    from ..reconstruction.reconstruct_job import POSE_REPORT

    path = ctx.paths.pose / POSE_REPORT
    if path.is_file():
        rep = _read_json(path)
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


def _reconstruction_section(ctx: _Ctx) -> dict:
    from ..products.plots.product_plots import plot_reconstruction_stats, reconstruction_stats

    clouds = ctx.paths.clouds
    run_path = ctx.paths.reconstruct_run
    run = _read_json(run_path) if run_path.is_file() else None
    stats = reconstruction_stats(clouds)
    if not stats and run is None:
        return _not_run(ctx.cmd("bin/chutescope reconstruct TAKE"), "no point clouds in analysis/clouds/")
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
    pose = _pose_correction(ctx, run)
    return {"status": "ok" if ok else "error", "facts": facts, "plot": plot, "rows": rows,
            "failed": [{"frame": r["frame"], "reason": r["status"]} for r in failed][:50],
            "n_failed": len(failed), "pose": pose,
            "error": None if ok else "no frame set was reconstructed",
            "command": ctx.cmd("bin/chutescope reconstruct TAKE"), "camera_names": " / ".join(cams)}


def _vent_section(ctx: _Ctx) -> dict:
    tdir = ctx.paths.tracks
    path = tdir / "vent_summary.json"
    if not path.is_file():
        return _not_run(ctx.cmd("bin/chutescope track TAKE"), "no vent track (analysis/tracks/vent_summary.json)")
    s = _read_json(path)
    for n in s.get("notes", []):
        ctx.note("vent tracking", n)
    facts = [("status", str(s.get("status", "—"))),
             ("frame sets triangulated", f"{s.get('frames_ok', '—')} of {s.get('frame_sets', '—')} "
                                         f"({fmt(100 * (1 - s.get('frames_rejected_fraction', math.nan)), 1)} %)"),
             ("start frame set", str(s.get("start_frame", "—"))),
             ("median reprojection error", fmt(s.get("median_reproj_px"), 3, "px")),
             ("rig", str(s.get("rig", "—"))), ("flat field", fmt(s.get("flat_field"))),
             ("tilt pivot (world, m)", _short(s.get("tilt_pivot")))]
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


# products: (key, title, files that make it, plots it shows)
PRODUCTS = [
    ("area", "Projected area", ["area.csv"], ["area", "area_tilt"]),
    ("tilt", "Canopy tilt", ["tilt.csv"], ["tilt"]),
    ("velocity", "Surface velocities (KLT, CPD)", ["velocity_klt.csv", "velocity_cpd.csv"], ["velocity"]),
    ("skirt", "Skirt", ["skirt.csv", "skirt"], ["skirt_contours", "skirt"]),
    ("profile", "Canopy profile", ["profile.csv"], ["profile"]),
    ("system", "Canopy–payload system (ground cameras)", ["system.csv", "swing_frequency.csv"],
     ["system_attitude", "system_swing", "system_spectrum", "system_hodograph", "system_velocity", "system_aoa"]),
    ("canopy_relative", "Canopy from the payload camera", ["plots/canopy_relative.png"], ["canopy_relative"]),
]
OTHER_SYSTEMS = {"system", "canopy_relative"}   # paper 000's systems, shown only where the take has them
_SUMMARY_KEYS = {"area": ["area"], "tilt": ["tilt"], "velocity": ["velocity_klt", "velocity_cpd", "velocity"],
                 "skirt": ["skirt"], "profile": ["profile"], "series": ["series"]}
# summary entries the key figures below already say (the rest of an entry is shown as it is)
_SUMMARY_SAID = {"file", "frames_ok", "failed", "area_m2", "hull_bias_removed_percent", "sigma_m2", "sigma_mc_m2",
                 "axis", "status", "frames", "n_frames", "n_samples", "cloud", "frame_of_reference", "reference",
                 "reason"}
PLOT_CAPTIONS = {
    "area": "Bias-corrected area per frame set with its ±1σ band, the area smoothed in time (red), the area "
            "from the cameras' silhouettes at the cloud's level (brown), the convex "
            "hull and tight boundary it is corrected from, and the truth (black) on a synthetic take; below, σ "
            "propagated analytically and by Monte Carlo.",
    "area_tilt": "Area and tilt over time, and area against tilt (colour: time).",
    "tilt": "Canopy tilt (vent about the pivot, against the projection axis) and its azimuth; the truth dashed on a "
            "synthetic take.",
    "velocity": "Surface speeds per frame pair (median and 95th percentile), the same with the vent's velocity "
                "subtracted, and the mean in-plane velocity, KLT against CPD.",
    "skirt_contours": "Skirt contours on the plane normal to the canopy axis, coloured by time.",
    "skirt": "Skirt diameter (and twice the mean radius), height and the RMS of the contour fit.",
    "profile": "Canopy profile: where the canopy lies along its axis at each radius, as a probability density "
               "per radius bin; the reference profile as circles when given.",
    "system_attitude": "Canopy–payload distance and spatial pitch (plumb) angle θsp from the TSPI tracks; the truth "
                       "dashed on a synthetic take.",
    "system_swing": "Swing angle observed in each camera's image plane (canopy→payload against image down).",
    "system_spectrum": "Amplitude spectra of the image-plane swing angles; dotted: the dominant frequencies found.",
    "system_hodograph": "Horizontal projection of Δp = P_canopy − P_payload.",
    "system_velocity": "East, north and up groundspeed of canopy and payload (smoothing differentiator).",
    "system_aoa": "Spatial angle of attack: canopy→payload axis against each body's airspeed.",
    "canopy_relative": "The canopy seen from the payload's upward camera: twist (0 with the red panel along the "
                       "camera's +x) and displacement of its centre; frames not measured marked by their reason.",
}


def _v(values) -> np.ndarray:
    v = np.asarray(values, float)
    return v[np.isfinite(v)]


def _median(v) -> float | None:
    v = _v(v)
    return float(np.median(v)) if len(v) else None


def _spread(values, digits: int, unit: str = "") -> str:
    """'median unit (min – max)' of the finite values; an em dash when there are none."""
    v = _v(values)
    if not len(v):
        return "—"
    text = fmt(float(np.median(v)), digits)
    if len(v) > 1 and v.min() != v.max():
        text += f" ({fmt(float(v.min()), digits)} – {fmt(float(v.max()), digits)})"
    return f"{text} {unit}".rstrip()


def _frames_text(frames, limit: int = 12) -> str:
    """Frame numbers as ranges: [3, 4, 5, 9] -> '3–5, 9'; long lists end in '… (N in all)'."""
    fs = sorted({int(f) for f in frames})
    runs = []
    for f in fs:
        if runs and f == runs[-1][1] + 1:
            runs[-1][1] = f
        else:
            runs.append([f, f])
    parts = [str(a) if a == b else f"{a}, {b}" if b == a + 1 else f"{a}–{b}" for a, b in runs]
    if len(parts) > limit:
        return ", ".join(parts[:limit]) + f", … ({len(fs)} in all)"
    return ", ".join(parts)


def _reason_key(reason: str) -> str:
    """The kind of a failure, without the frame numbers and details that differ frame to
    frame: 'too few canopy points (frame 30: 0 ...)' -> 'too few canopy points';
    'cam1 has no image in frame set 38: dropped' -> 'cam1 has no image'."""
    key = re.sub(r"\s*\([^)]*\)", "", str(reason))
    key = re.sub(r"\s*\b(?:in|of|at|for)?\s*frame(?: set)?s? \d+\b", "", key)
    key = key.split(":")[0].strip(" ;,.")
    return key or str(reason).strip() or "no reason given"


def _failures(by_frame: dict, method: str = "") -> list[dict]:
    """Failures (frame -> reason) grouped by kind: [{method, reason, n, frames, example}],
    most frequent first."""
    groups: dict[str, list] = {}
    for f, reason in by_frame.items():
        groups.setdefault(_reason_key(reason), []).append((int(f), str(reason)))
    out = []
    for key, items in groups.items():
        items.sort()
        examples = {r for _, r in items}
        out.append({"method": method, "reason": key, "n": len(items), "frames": _frames_text(f for f, _ in items),
                    "example": "" if examples == {key} else items[0][1][:160]})
    return sorted(out, key=lambda g: (-g["n"], g["reason"]))


def _failure_counts(failures: list[dict]) -> str:
    n = sum(g["n"] for g in failures)
    if not n:
        return "0"
    if len(failures) == 1:
        return f"{n} ({failures[0]['reason']})"
    return f"{n} (" + "; ".join(f"{g['reason']}: {g['n']}" for g in failures) + ")"


def _csv_failures(t, value_cols: list[str], status_col: str | None = "status", why: str = "no value") -> dict:
    """frame -> reason for the rows of t without a value in value_cols (or with a status other
    than ok)."""
    out = {}
    frames = t.num("frame")
    status = t.text(status_col) if status_col and t.has(status_col) else [""] * len(t)
    has = np.zeros(len(t), bool)
    for c in value_cols:
        has |= np.isfinite(t.num(c))
    for f, s, ok in zip(frames, status, has):
        if not np.isfinite(f):
            continue
        if s not in ("", "ok"):
            out[int(f)] = s
        elif not ok:
            out[int(f)] = why
    return out


def _info_failures(info: dict | None) -> dict | None:
    failed = (info or {}).get("failed")
    if isinstance(failed, dict):
        out = {}
        for k, v in failed.items():
            try:
                out[int(k)] = str(v)
            except (TypeError, ValueError):
                continue
        return out
    return None


def _summary_stat(info: dict, key: str, digits: int, unit: str = "") -> str | None:
    s = info.get(key)
    if not isinstance(s, dict) or not s.get("n") or s.get("median") is None:
        return None
    text = fmt(s["median"], digits)
    if s.get("min") is not None and s.get("max") is not None and s["min"] != s["max"]:
        text += f" ({fmt(s['min'], digits)} – {fmt(s['max'], digits)})"
    return f"{text} {unit}".rstrip()


def _figures(key: str, pdir: Path, summary_products: dict) -> dict:
    """The key figures of product `key`: {"rows": [(label, value or [value per column])],
    "columns": [column names] or None, "failures": [{method, reason, n, frames, example}]}."""
    from ..products.plots.product_plots import read_table

    rows, columns, failures, failures_label = [], None, [], "frame sets"
    info = summary_products.get(key) if isinstance(summary_products.get(key), dict) else {}
    if key == "area":
        t = read_table(pdir / "area.csv")
        a = t.num("area_m2")
        ok = np.isfinite(a)
        fails = _csv_failures(t, ["area_m2"])
        failures = _failures(fails)
        rows.append(("frame sets with an area", f"{int(ok.sum())} of {len(t)}"))
        rows.append(("area, median (min – max)", _spread(a, 2, "m²")))
        if t.any_finite("area_smooth_m2"):
            rows.append(("area smoothed in time, median (min – max)", _spread(t.num("area_smooth_m2"), 2, "m²")))
        if t.any_finite("area_silhouette_m2"):
            rows.append(("area from the silhouettes, median (min – max)",
                         _spread(t.num("area_silhouette_m2"), 2, "m²")))
        rows.append(("convex hull / tight boundary, median", f"{fmt(_median(t.num('area_hull_m2')), 2)} / "
                                                             f"{fmt(_median(t.num('area_tight_m2')), 2)} m²"))
        bias = _summary_stat(info, "hull_bias_removed_percent", 2, "%")
        if bias is None and t.any_finite("area_hull_m2"):
            with np.errstate(invalid="ignore", divide="ignore"):
                bias = _spread(100 * (t.num("area_hull_m2") - a) / a, 2, "%")
        rows.append(("hull bias removed, median (min – max)", bias or "—"))
        s, s_mc, a_med = _median(t.num("sigma_m2")), _median(t.num("sigma_mc_m2")), _median(a)
        rel = ""
        if a_med:
            rel = " (" + " / ".join(fmt(None if x is None else 100 * x / a_med, 2) for x in (s, s_mc)) + \
                  " % of the area)"
        rows.append(("σ analytic / Monte Carlo, median", f"{fmt(s, 3)} / {fmt(s_mc, 3)} m²{rel}"))
        rows.append(("canopy / boundary points per frame set, median",
                     f"{fmt(_median(t.num('n_points')), 0)} / {fmt(_median(t.num('n_boundary')), 0)}"))
        rows.append(("frame sets without an area", _failure_counts(failures)))
    elif key == "tilt":
        t = read_table(pdir / "tilt.csv")
        tilt = t.num("tilt_deg")
        failures = _failures(_csv_failures(t, ["tilt_deg"], None, "no smoothed vent position"))
        rows.append(("frame sets with a tilt", f"{int(np.isfinite(tilt).sum())} of {len(t)}"))
        rows.append(("tilt, median (min – max)", _spread(tilt, 2, "deg")))
        az = t.num("azimuth_deg")
        k = np.nonzero(np.isfinite(az))[0]
        if len(k):
            rows.append(("azimuth, first → last frame set", f"{fmt(az[k[0]], 1)} → {fmt(az[k[-1]], 1)} deg"))
        rows.append(("frame sets without a tilt", _failure_counts(failures)))
    elif key == "velocity":
        tables = {name: read_table(pdir / file) for name, file in (("KLT", "velocity_klt.csv"),
                                                                   ("CPD", "velocity_cpd.csv"))}
        tables = {k: v for k, v in tables.items() if v is not None}
        columns = list(tables)
        per = {name: [] for name in columns}
        for name, t in tables.items():
            minfo = summary_products.get(f"velocity_{name.lower()}")
            fails = _info_failures(minfo if isinstance(minfo, dict) else None)
            if fails is None:
                fails = _csv_failures(t, ["median_speed_m_s"], None, "no field")
            g = _failures(fails, name)
            failures += g
            n_ok = int(np.isfinite(t.num("median_speed_m_s")).sum())
            per[name] = [f"{n_ok} of {len(t)}", _spread(t.num("median_speed_m_s"), 2, "m/s"),
                         fmt(_median(t.num("p95_speed_m_s")), 2, "m/s"),
                         _spread(t.num("median_speed_rel_m_s"), 2, "m/s"),
                         fmt(_median(t.num("n_points")), 0), str(sum(x["n"] for x in g))]
        labels = ["frame pairs with a field", "median speed, median over pairs (min – max)",
                  "95th-percentile speed, median over pairs", "vent subtracted: median speed, median (min – max)",
                  "points tracked per pair, median", "frame pairs without a field"]
        rows = [(label, [per[n][i] for n in columns]) for i, label in enumerate(labels)]
        failures_label = "frame pairs (k → k+1, CPD k → k+span; by k)"
    elif key == "skirt":
        t = read_table(pdir / "skirt.csv")
        if t is not None:
            d = t.num("diameter_m")
            fails = _csv_failures(t, ["diameter_m", "mean_radius_m"])
            more = _info_failures(info)
            if more:
                fails.update({k: v for k, v in more.items() if k not in fails})
            failures = _failures(fails)
            cov = t.num("coverage")
            rows += [("frame sets with a skirt", f"{int(np.isfinite(d).sum())} of {len(t)}"),
                     ("diameter, median (min – max)", _spread(d, 3, "m")),
                     ("height, median (min – max)", _spread(t.num("height_m"), 3, "m")),
                     ("contour fit RMS, median (min – max)", _spread(t.num("rms_m"), 3, "m")),
                     ("points per contour, median", fmt(_median(t.num("n_points")), 0)),
                     ("coverage, median", fmt(None if _median(cov) is None else 100 * _median(cov), 0, "%"))]
        axis = info.get("axis")
        if isinstance(axis, (list, tuple)) and len(axis) == 3:
            rows.append(("canopy axis (world; the contours' plane normal)",
                         "[" + ", ".join(f"{round(float(x), 3) + 0.0:+.3f}" for x in axis) + "]"))
        files = sorted((pdir / "skirt").glob("frame_*.csv")) if (pdir / "skirt").is_dir() else []
        rows.append(("contour files (skirt/frame_*.csv)", str(len(files))))
        if t is not None:
            rows.append(("frame sets without a skirt", _failure_counts(failures)))
    elif key == "profile":
        t = read_table(pdir / "profile.csv")
        r, z = t.num("r_m"), t.num("z_m")
        rr, zz = _v(r), _v(z)
        rows.append(("bins", f"{len(np.unique(rr))} in r × {len(np.unique(zz))} in z"))
        if len(rr) and len(zz):
            rows.append(("extent", f"r {fmt(rr.min(), 2)} – {fmt(rr.max(), 2)} m, z {fmt(zz.min(), 2)} – "
                                   f"{fmt(zz.max(), 2)} m"))
        fr = info.get("frames")
        if info.get("n_frames") is not None:
            span = f" (window {fr[0]} – {fr[-1]})" if isinstance(fr, list) and len(fr) >= 2 else ""
            rows.append(("frame sets used", f"{info['n_frames']}{span}"))
        if info.get("n_samples") is not None:
            rows.append(("points", f"{fmt(info['n_samples'])}" + (f" ({info['cloud']} cloud)" if info.get("cloud")
                                                                   else "")))
        if info.get("frame_of_reference"):
            rows.append(("frame of reference", str(info["frame_of_reference"])))
        ref = read_table(pdir / "profile_reference.csv")
        cmp = info.get("reference") if isinstance(info.get("reference"), dict) else {}
        text = f"{len(ref)} points" if ref is not None else "none given"
        if cmp.get("rms_m") is not None:
            text += f"; distance RMS {fmt(cmp['rms_m'], 3)} m, mean {fmt(cmp.get('mean_m'), 3)} m" + \
                    (f", shape RMS {fmt(cmp['shape_rms_m'], 3)} m" if cmp.get("shape_rms_m") is not None else "") + \
                    (f" over {cmp['n_bins']} bins" if cmp.get("n_bins") else "")
        rows.append(("reference profile", text))
        if info.get("status") not in (None, "ok"):
            rows.append(("status", f"{info['status']}" + (f": {info['reason']}" if info.get("reason") else "")))
    elif key == "system":
        t = read_table(pdir / "system.csv")
        if t is not None:
            plumb = t.num("plumb_deg")
            rows.append(("frame sets with canopy and payload", f"{int(np.isfinite(plumb).sum())} of {len(t)}"))
            rows.append(("canopy–payload distance, median (min – max)", _spread(t.num("distance_m"), 2, "m")))
            rows.append(("plumb angle, median (min – max)", _spread(plumb, 2, "deg")))
            rows.append(("angle of attack canopy / payload, median",
                         f"{fmt(_median(t.num('canopy_aoa_deg')), 2)} / {fmt(_median(t.num('payload_aoa_deg')), 2)} deg"))
            failures = _failures(_csv_failures(t, ["plumb_deg"]))
        f = read_table(pdir / "swing_frequency.csv")
        if f is not None:
            with (pdir / "swing_frequency.csv").open(newline="") as fh:
                for r in csv.DictReader(fh):
                    text = (f"{fmt(float(r['frequency_hz']), 4)} Hz ± {fmt(float(r['sigma_hz']), 5)} "
                            f"(period {fmt(float(r['period_s']), 3)} s)") if r["frequency_hz"] else r["status"]
                    rows.append((f"swing frequency, {r['source']}", text))
        sys_summary = pdir / "system_summary.json"
        truth = _read_json(sys_summary).get("truth") if sys_summary.is_file() else None
        if isinstance(truth, dict):
            rows.append(("against truth: plumb RMS / AoA RMS canopy, payload",
                         f"{fmt(truth.get('plumb_rms_deg'), 3)} / {fmt(truth.get('canopy_aoa_rms_deg'), 3)}, "
                         f"{fmt(truth.get('payload_aoa_rms_deg'), 3)} deg"))
            for name, e in (truth.get("swing_frequency_error_percent") or {}).items():
                rows.append((f"against truth: swing frequency error, {name}", f"{fmt(e, 3)} %"))
    elif key == "canopy_relative":
        rel_summary = pdir.parent / "tracks" / "canopy_relative_summary.json"
        info = _read_json(rel_summary) if rel_summary.is_file() else {}
        counts = info.get("counts") or {}
        rows.append(("frame sets by status", ", ".join(f"{k} {v}" for k, v in sorted(counts.items())) or "—"))
        if info.get("trailing_distance_m") is not None:
            rows.append(("trailing distance", fmt(info["trailing_distance_m"], 3, "m")))
        truth = info.get("truth") if isinstance(info.get("truth"), dict) else None
        if truth:
            tw, ce = truth.get("twist_error_deg", {}), truth.get("centre_error_px", {})
            rows.append(("against truth: twist error RMS / max", f"{fmt(tw.get('rms'), 4)} / {fmt(tw.get('max'), 4)} deg"))
            rows.append(("against truth: centre error RMS", fmt(ce.get("rms"), 3, "px")))
            rows.append(("against truth: glare / occluded frames flagged",
                         f"{truth.get('glare_flagged')} of {truth.get('glare_frames')} / "
                         f"{truth.get('occluded_flagged')} of {truth.get('occluded_frames')}"))
    # whatever else the job put in the summary for this product, as it is
    for sk in _SUMMARY_KEYS.get(key, []):
        d = summary_products.get(sk)
        if isinstance(d, dict):
            rest = {k: v for k, v in d.items() if k not in _SUMMARY_SAID}
            rows += [(f"{k.replace('_', ' ')}", v) for k, v in _flatten(rest)] if rest else []
    return {"rows": rows, "columns": columns, "failures": failures, "failures_label": failures_label}


def _other_figures(name: str, v) -> list[tuple[str, str]]:
    """Rows for a summary entry of a product this report does not know (e.g. of a later job)."""
    if not isinstance(v, dict):
        return [(name, _short(v))]
    rows = []
    for k, x in v.items():
        if k == "file":
            rows.append((f"{name}: file", Path(str(x)).name))
        elif k == "frames_ok":
            rows.append((f"{name}: frame sets with a result", _short(x)))
        elif k == "failed" and isinstance(x, dict):
            fails = _info_failures(v) or {}
            rows.append((f"{name}: frame sets without a result", _failure_counts(_failures(fails))))
        else:
            rows += [(f"{name}: {a.replace('_', ' ')}", b) for a, b in _flatten({k: x})]
    return rows


def _caption(plot: str, pdir: Path) -> str:
    text = PLOT_CAPTIONS.get(plot, "")
    if plot == "velocity":
        from ..products.plots.product_plots import read_table, velocity_clip_text, velocity_limits

        try:
            clip = velocity_clip_text(velocity_limits({"KLT": read_table(pdir / "velocity_klt.csv"),
                                                       "CPD": read_table(pdir / "velocity_cpd.csv")}))
        except Exception as e:
            clip = f"(whether values are clipped is not known: {type(e).__name__}: {e})"
        text = f"{text} {clip}".strip()
    return text


def _products_section(ctx: _Ctx) -> dict:
    from ..products.plots.product_plots import PLOTS_DIR, read_table

    pdir = ctx.paths.products
    cmd = ctx.cmd("bin/chutescope products TAKE")
    if not pdir.is_dir():
        return _not_run(cmd, "no data products (analysis/products/)")
    summary, summary_error = {}, None
    if (pdir / "products_summary.json").is_file():
        try:
            summary = _read_json(pdir / "products_summary.json")
            if not isinstance(summary, dict):
                summary, summary_error = {}, "products_summary.json is not a JSON object"
        except (OSError, ValueError) as e:
            summary_error = f"products_summary.json cannot be read: {e}"
    if summary_error:
        ctx.note("products", summary_error)
    for n in summary.get("notes", []) or []:
        ctx.note("products", n)
    info = summary.get("products", {}) if isinstance(summary.get("products"), dict) else {}
    plots = ctx.plots
    written = dict(plots.written) if plots is not None else {}
    skipped = dict(plots.skipped) if plots is not None else {}
    # PNGs on disk that this run did not draw or skip: plots of other jobs (or of an earlier
    # run when the plots were not redrawn)
    for png in sorted((pdir / PLOTS_DIR).glob("*.png")) if (pdir / PLOTS_DIR).is_dir() else []:
        if png.stem not in written and png.stem not in skipped:
            written[png.stem] = png
    shown: set[str] = {"vent_track", "area_error"}      # shown in their own sections
    items = []
    for key, title, files, plot_names in PRODUCTS:
        present = [f for f in files if (pdir / f).exists()]
        entry = {"key": key, "title": title, "files": ", ".join(files)}
        if not present and key in OTHER_SYSTEMS:
            continue     # the products of another kind of take (ground or payload cameras): not missing here
        if not present:
            entry.update(status=NOT_RUN, command=cmd, why=f"no {' or '.join(files)} in analysis/products/")
            items.append(entry)
            continue
        figs = {"rows": [], "columns": None, "failures": []}
        try:
            figs = _figures(key, pdir, info)
        except Exception as e:
            entry["error"] = f"key figures could not be computed: {type(e).__name__}: {e}"
        entry.update(figures=figs["rows"], columns=figs["columns"], failures=figs["failures"],
                     failures_label=figs.get("failures_label"))
        entry["plots"] = [{"src": ctx.img(written[p]), "alt": f"{title}: {p}", "caption": _caption(p, pdir)}
                          for p in plot_names if p in written]
        entry["skipped"] = [f"{p}: {skipped[p]}" for p in plot_names if p in skipped and p not in written]
        shown.update(plot_names)
        entry["status"] = "ok"
        items.append(entry)
    # user series (Fig 15)
    series_dir = pdir / "series"
    series = sorted(series_dir.glob("*.csv")) if series_dir.is_dir() else []
    if series:
        from ..products.plots.product_plots import safe_name

        entry = {"key": "series", "title": "Area and user time series", "files": "series/*.csv", "status": "ok",
                 "figures": [], "plots": [], "skipped": []}
        for p in series:
            t = read_table(p)
            if t is not None:
                tt, v = t.num("time_s"), t.num("value")
                m = np.isfinite(tt) & np.isfinite(v)
                entry["figures"].append((p.stem, f"{int(m.sum())} samples, {fmt(tt[m].min() if m.any() else None, 3)}"
                                                 f" – {fmt(tt[m].max() if m.any() else None, 3)} s, max "
                                                 f"{fmt(np.abs(v[m]).max() if m.any() else None, 4)}"))
            key = f"series_{safe_name(p.stem)}"
            if key in written:
                entry["plots"].append({"src": ctx.img(written[key]), "alt": f"normalized area and {p.stem}"})
                shown.add(key)
            elif key in skipped:
                entry["skipped"].append(f"{p.stem}: {skipped[key]}")
        items.append(entry)
    # anything else: other products' CSVs (e.g. of later jobs), plots, summary entries
    known_summary = {k for ks in _SUMMARY_KEYS.values() for k in ks}
    other_plots = [n for n in sorted(written) if n not in shown and not n.startswith("series_")]
    other_info = {k: v for k, v in info.items() if k not in known_summary and v not in ({}, [], None, "")}
    if other_plots or other_info:
        entry = {"key": "other", "title": "Other products", "files": "", "status": "ok", "figures": [],
                 "plots": [{"src": ctx.img(written[n]), "alt": n.replace("_", " ")} for n in other_plots],
                 "skipped": [f"{n}: {why}" for n, why in sorted(skipped.items()) if n.startswith("other_")]}
        for k, v in other_info.items():
            entry["figures"] += _other_figures(k, v)
        items.append(entry)
    facts = []
    frames = summary.get("frames")
    if isinstance(frames, list) and frames:
        facts.append(("frame sets analysed", _short(frames) if len(frames) <= 8 else
                      f"{len(frames)} ({frames[0]} – {frames[-1]})"))
    if summary.get("take") is not None and Path(str(summary["take"])).resolve() != Path(ctx.root).resolve():
        facts.append(("take (products_summary.json)", str(summary["take"])))
    if isinstance(summary.get("pivot"), list) and len(summary["pivot"]) == 3:
        facts.append(("tilt pivot (world)", "[" + ", ".join(f"{float(x):.3f}" for x in summary["pivot"]) + "] m"))
    if summary.get("seconds") is not None:
        facts.append(("products job run time", fmt(summary["seconds"], 1, "s")))
    return {"items": items, "facts": facts, "command": cmd}


TILT_TARGET_DEG = 0.2         # the target: tilt within 0.2 deg of the truth


def _pct_stats(errors, within: float) -> dict:
    """Summary of per-frame errors in per cent, as core/synth/products_truth.py gives it."""
    e = _v(errors)
    if not len(e):
        return {"n": 0}
    return {"n": int(len(e)), "mean_percent": float(e.mean()), "std_percent": float(e.std()),
            "max_abs_percent": float(np.abs(e).max()),
            f"within_{within:g}_percent": float((np.abs(e) <= within).mean())}


def _num(x) -> float | None:
    try:
        v = float(x)
    except (TypeError, ValueError):
        return None
    return v if math.isfinite(v) else None


def target_verdict(n, max_abs, share_within, limit: float) -> str:
    """'pass' when every compared frame is within the limit, 'fail' when one is not, 'n/a'
    when nothing was compared. Judged on the largest |error| (the target holds in every
    frame), else on the share of frames within the limit."""
    if not n:
        return "n/a"
    m = _num(max_abs)
    if m is not None:
        return "pass" if m <= limit * (1 + 1e-9) else "fail"
    share = _num(share_within)
    if share is not None:
        return "pass" if share >= 1.0 - 1e-12 else "fail"
    return "n/a"


def _pct(x, digits: int = 2, sign: bool = False) -> str:
    v = _num(x)
    if v is None:
        return "—"
    return f"{v:+.{digits}f} %" if sign else f"{v:.{digits}f} %"


def _with_unit(x, unit: str, sign: bool = False, digits: int = 3) -> str:
    v = _num(x)
    if v is None:
        return "—"
    return (f"{v:+.{digits}f}" if sign else f"{v:.{digits}f}") + unit


def _share(x) -> str:
    v = _num(x)
    return "—" if v is None else f"{100 * v:.0f} %"


def _truth_area_table(truth: dict | None, errors: dict | None) -> tuple[dict | None, list, dict]:
    """The area accuracy table from products_summary.json truth.area (and, for what it lacks,
    the errors the report computes from area.csv and truth/area.csv); the verdicts; the
    entries of truth.area not shown."""
    from ..products.plots.product_plots import AREA_TARGET_PERCENT as lim

    truth = truth if isinstance(truth, dict) else {}
    series = [("estimate", "per frame (bias-corrected area)", True),
              ("smoothed", "smoothed in time", True),
              ("silhouette", "from the silhouettes, at the cloud's level", True),
              ("hull", "convex hull (before the bias correction)", False),
              ("tight", "tight boundary", False)]
    rows, verdicts, computed = [], [], False
    target = f"|error| ≤ {lim:g} % in every frame after inflation"
    for key, label, has_target in series:
        st = truth.get(key)
        if not (isinstance(st, dict) and "n" in st) and errors is not None and key in errors:
            st = _pct_stats(errors[key], lim)
            if st.get("n"):
                label += " *"
                computed = True
        if not isinstance(st, dict) or not st.get("n"):
            continue
        within = st.get(f"within_{lim:g}_percent")
        verdict = target_verdict(st.get("n"), st.get("max_abs_percent"), within, lim) if has_target else None
        rows.append({"label": label, "cells": [str(st.get("n")), _pct(st.get("mean_percent"), 2, True),
                                               _pct(st.get("std_percent")), _pct(st.get("max_abs_percent")),
                                               _share(within)],
                     "target": target if has_target else "— (for comparison)", "verdict": verdict})
        if verdict:
            detail = f"max |error| {_pct(st.get('max_abs_percent'))} (limit {lim:g} %), " \
                     f"{_share(within)} of {st.get('n')} frame sets within"
            verdicts.append({"label": f"area, {label.rstrip(' *')}", "verdict": verdict, "detail": detail})
    rest = {k: v for k, v in truth.items() if k not in {"estimate", "smoothed", "silhouette", "hull", "worst_frames",
                                                        "per_frame_error_percent"}}
    if not rows:
        return None, verdicts, rest
    notes = []
    per = truth.get("per_frame_error_percent")
    if isinstance(per, dict) and per:
        worst = sorted(((int(k), _num(v)) for k, v in per.items() if _num(v) is not None), key=lambda kv: -abs(kv[1]))
        bad = [kv for kv in worst if abs(kv[1]) > lim]
        shown = (bad or worst)[:6]
        if shown:
            notes.append(("Frame sets outside the target (per-frame area): " if bad else "Largest per-frame errors: ")
                         + ", ".join(f"{k} ({v:+.2f} %)" for k, v in shown)
                         + (f", … ({len(bad)} in all)" if len(bad) > len(shown) else "") + ".")
    notes.append("Error: measured minus true projected area, in per cent of the true area (truth/area.csv, the exact "
                 "projection of the canopy mesh). Every frame set compared counts towards the target: the synthetic "
                 "canopy is inflated from the first frame.")
    if computed:
        notes.append("* computed by the report from area.csv and truth/area.csv (products_summary.json has none).")
    table = {"title": "Projected area", "columns": ["", "frame sets", "mean error", "SD", "max |error|",
                                                    f"within ±{lim:g} %"],
             "has_target": True, "rows": rows, "notes": notes}
    return table, verdicts, rest


def _truth_tilt_table(t: dict) -> tuple[dict | None, list, dict]:
    lim = TILT_TARGET_DEG
    if not isinstance(t, dict):
        return None, [], {}
    rest = {k: v for k, v in t.items() if k not in {"n", "rms_deg", "mean_deg", "max_abs_deg", f"within_{lim:g}_deg"}}
    if t.get("error"):
        return {"title": "Canopy tilt", "error": str(t["error"])}, [], {}
    if not t.get("n") and t.get("rms_deg") is None:
        return None, [], rest
    within = t.get(f"within_{lim:g}_deg")
    verdict = target_verdict(t.get("n", 1 if t.get("rms_deg") is not None else 0), t.get("max_abs_deg"), within, lim)
    d = lambda x, sign=False: _with_unit(x, "°", sign)  # noqa: E731
    row = {"label": "tilt", "cells": [str(t.get("n", "—")), d(t.get("rms_deg")), d(t.get("mean_deg"), True),
                                      d(t.get("max_abs_deg")), _share(within)],
           "target": f"|error| ≤ {lim:g}° in every frame", "verdict": verdict}
    verdicts = [{"label": "tilt", "verdict": verdict,
                 "detail": f"max |error| {d(t.get('max_abs_deg'))} (limit {lim:g}°), RMS {d(t.get('rms_deg'))}"}]
    table = {"title": "Canopy tilt", "columns": ["", "frame sets", "RMS error", "mean error", "max |error|",
                                                 f"within ±{lim:g}°"], "has_target": True, "rows": [row],
             "notes": ["Error: measured minus true tilt of the canopy axis against the projection axis "
                       "(truth/motion.csv)."]}
    return table, verdicts, rest


_VEL_SAID = {"pairs", "points", "rms_error_m_s", "median_error_m_s", "true_median_speed_m_s", "rel_rms_error_m_s",
             "rel_median_speed_m_s", "rel_true_median_speed_m_s"}


def _truth_velocity_table(v: dict) -> tuple[dict | None, dict]:
    if not isinstance(v, dict):
        return None, {}
    if v.get("error"):
        return {"title": "Surface velocities", "error": str(v["error"])}, {}
    rows, rest = [], {}
    ms = lambda x: fmt(_num(x), 3, "m/s")  # noqa: E731
    for method, e in v.items():
        if not isinstance(e, dict):
            rest[method] = e
            continue
        extra = {k: x for k, x in e.items() if k not in _VEL_SAID}
        if extra:
            rest[method] = extra
        if not e.get("pairs"):
            rows.append({"label": method.upper(), "cells": ["0"] + ["—"] * 6, "warn": []})
            continue
        rms, true = _num(e.get("rms_error_m_s")), _num(e.get("true_median_speed_m_s"))
        ratio = 100 * rms / true if rms is not None and true else None
        rows.append({"label": method.upper(),
                     "cells": [f"{e.get('pairs')} ({fmt(e.get('points'))})", ms(true), ms(rms),
                               ms(e.get("median_error_m_s")), "—" if ratio is None else f"{ratio:.0f} %",
                               f"{fmt(_num(e.get('rel_median_speed_m_s')), 3)} / "
                               f"{fmt(_num(e.get('rel_true_median_speed_m_s')), 3)} m/s",
                               ms(e.get("rel_rms_error_m_s"))],
                     "warn": [4] if ratio is not None and ratio > 100 else []})
    if not rows:
        return None, rest
    notes = ["Error: |measured − true| in-plane velocity of each tracked point against the fabric point nearest it "
             "(core/synth/surface_truth.py); vent subtracted: both relative to the (measured / true) vent. "
             "The issue sets no target for the velocities."]
    if any(r.get("warn") for r in rows):
        notes.append("Highlighted: an RMS error larger than the true median speed itself — that method's field is "
                     "not usable.")
    return {"title": "Surface velocities", "columns": ["method", "frame pairs (points)", "true median speed",
                                                       "RMS error", "median error", "RMS error ÷ true median speed",
                                                       "vent subtracted: median speed, measured / true",
                                                       "vent subtracted: RMS error"],
            "has_target": False, "rows": rows, "notes": notes}, rest


def _truth_skirt_table(sk: dict) -> tuple[dict | None, dict]:
    if not isinstance(sk, dict):
        return None, {}
    if sk.get("error"):
        return {"title": "Skirt", "error": str(sk["error"])}, {}
    said = {"n", "diameter_rms_error_m", "diameter_mean_error_m", "diameter_max_abs_error_m"}
    rest = {k: v for k, v in sk.items() if k not in said}
    if not sk.get("n"):
        return None, rest
    m = lambda x, sign=False: _with_unit(x, " m", sign)  # noqa: E731
    return {"title": "Skirt", "columns": ["", "frame sets", "RMS error", "mean error", "max |error|"],
            "has_target": False,
            "rows": [{"label": "diameter", "cells": [str(sk["n"]), m(sk.get("diameter_rms_error_m")),
                                                     m(sk.get("diameter_mean_error_m"), True),
                                                     m(sk.get("diameter_max_abs_error_m"))]}],
            "notes": ["Error: measured diameter minus the mean diameter of the true skirt ring about the true axis. "
                      "The issue sets no target for the skirt."]}, rest


def _truth_products(ctx: _Ctx, truth, truth_dir: Path | None) -> dict:
    """The accuracy tables of the data products (products_summary.json "truth", the area also
    from truth/area.csv), their verdicts, the area error plot and what else the truth block
    holds."""
    from ..products.plots.product_plots import area_errors, read_table

    truth = truth if isinstance(truth, dict) else ({} if truth is None else {"value": truth})
    tables, verdicts, rest = [], [], {}
    errors = None
    area = read_table(ctx.paths.products / "area.csv")
    if area is not None and truth_dir is not None and truth_dir.is_dir():
        try:
            errors = area_errors(area, truth_dir)
        except Exception as e:
            ctx.note("truth", f"area errors could not be computed from truth/area.csv: {type(e).__name__}: {e}")
    if isinstance(truth.get("area"), dict) and truth["area"].get("error"):
        tables.append({"title": "Projected area", "error": str(truth["area"]["error"])})
    else:
        t, v, r = _truth_area_table(truth.get("area"), errors)
        if t:
            tables.append(t)
        verdicts += v
        if r:
            rest["area"] = r
    t, v, r = _truth_tilt_table(truth.get("tilt"))
    if t:
        tables.append(t)
    verdicts += v
    if r:
        rest["tilt"] = r
    for name, build in (("velocity", _truth_velocity_table), ("skirt", _truth_skirt_table)):
        t, r = build(truth.get(name))
        if t:
            tables.append(t)
        if r:
            rest[name] = r
    rest.update({k: v for k, v in truth.items() if k not in ("area", "tilt", "velocity", "skirt")})
    plot = None
    if ctx.plots is not None and "area_error" in ctx.plots.written:
        plot = ctx.img(ctx.plots.written["area_error"])
    elif ctx.plots is None and (ctx.paths.products / "plots" / "area_error.png").is_file():
        plot = ctx.img(ctx.paths.products / "plots" / "area_error.png")
    blocks = []
    for name, d in rest.items():
        blocks.append({"title": f"{name}: further figures (products job)",
                       "rows": _flatten(d if isinstance(d, dict) else {"value": d})})
    return {"tables": tables, "verdicts": verdicts, "plot": plot, "blocks": blocks}


def _truth_section(ctx: _Ctx) -> dict:
    truth_dir = ctx.truth_dir
    pdir = ctx.paths.products
    blocks = []
    summary_truth = None
    if (pdir / "products_summary.json").is_file():
        try:
            summary_truth = _read_json(pdir / "products_summary.json").get("truth")
        except (OSError, ValueError, AttributeError):
            summary_truth = None
    if truth_dir is None and not summary_truth:
        return {"status": "none", "why": "the take carries no truth ([ground_truth] in take.toml names none): "
                                         "accuracy is known only for synthetic takes"}
    products = {"tables": [], "verdicts": [], "plot": None, "blocks": []}
    if summary_truth or (truth_dir is not None and (pdir / "area.csv").is_file()):
        try:
            products = _truth_products(ctx, summary_truth, truth_dir)
        except Exception as e:
            products["tables"] = [{"title": "data products", "error": f"{type(e).__name__}: {e}"}]
    blocks += products["blocks"]
    if truth_dir is not None and truth_dir.is_dir():
        for build in (_truth_drops, _truth_pose, _truth_vent):
            try:
                b = build(ctx, truth_dir)
            except Exception as e:
                b = {"title": build.__name__.removeprefix("_truth_"), "error": f"{type(e).__name__}: {e}"}
            if b:
                blocks.append(b)
    elif truth_dir is not None:
        ctx.note("truth", f"the take names truth in {truth_dir}, but that folder does not exist")
    if not blocks and not products["tables"]:
        return {"status": NOT_RUN, "why": "the take carries truth but nothing has been measured yet",
                "command": ctx.cmd("bin/chutescope reconstruct TAKE")}
    v = products["verdicts"]
    judged = [x["verdict"] for x in v if x["verdict"] in ("pass", "fail")]
    status = "ok" if not judged else "fail" if "fail" in judged else "pass"
    return {"status": status, "blocks": blocks, "tables": products["tables"], "verdicts": v,
            "area_plot": products["plot"],
            "n_pass": sum(x["verdict"] == "pass" for x in v), "n_judged": sum(x["verdict"] in ("pass", "fail")
                                                                                for x in v)}


def _truth_drops(ctx: _Ctx, truth_dir: Path) -> dict | None:
    path = truth_dir / "dropped.csv"
    if not path.is_file() or ctx.take is None or not ctx._tb_ok:
        return None
    true = {(r["camera"], int(r["slot"])) for r in _csv_rows(path)}
    found = {(t.name, int(s)) for t in ctx.take.time_base.timings for s in t.dropped_slots}
    return {"title": "time base: dropped frames", "rows": [
        ("dropped frames recovered", f"{len(found & true)} of {len(true)}"),
        ("false detections", str(len(found - true)))]}


def _rot(pitch, yaw, roll) -> np.ndarray:
    p, y, r = np.radians([pitch, yaw, roll])
    Rx = np.array([[1, 0, 0], [0, np.cos(p), -np.sin(p)], [0, np.sin(p), np.cos(p)]])
    Ry = np.array([[np.cos(y), 0, np.sin(y)], [0, 1, 0], [-np.sin(y), 0, np.cos(y)]])
    Rz = np.array([[np.cos(r), -np.sin(r), 0], [np.sin(r), np.cos(r), 0], [0, 0, 1]])
    return Rx @ Ry @ Rz


def _truth_pose(ctx: _Ctx, truth_dir: Path) -> dict | None:
    """The calibration's known error (truth [drift]: R_cal = D R_true) and what is left of it
    after the pose correction (R_corr = C R_cal): the angle of C D."""
    path = truth_dir / "truth.toml"
    if not path.is_file():
        return None
    drift = tomllib.loads(path.read_text()).get("drift")
    if not drift:
        return None
    from ..reconstruction.reconstruct_job import POSE_REPORT

    pose_path = ctx.paths.pose / POSE_REPORT
    corr = {}
    if pose_path.is_file():
        corr = {c["name"]: c for c in _read_json(pose_path).get("corrections", [])}
    rows = []
    for name, d in drift.items():
        D = _rot(d.get("pitch_deg", 0), d.get("yaw_deg", 0), d.get("roll_deg", 0))
        text = f"calibration off by {fmt(d.get('angle_deg'), 4)} deg"
        if name in corr:
            c = corr[name]
            C = _rot(c["pitch_deg"], c["yaw_deg"], c["roll_deg"])
            left = math.degrees(math.acos(max(-1.0, min(1.0, (np.trace(C @ D) - 1) / 2))))
            text += f"; after the pose correction {fmt(left, 4)} deg"
        rows.append((name, text))
    if not corr:
        rows.append(("pose correction", "not run (the reconstruction's pose correction corrects this drift)"))
    return {"title": "camera orientations: calibration drift (truth.toml [drift])", "rows": rows}


def _truth_vent(ctx: _Ctx, truth_dir: Path) -> dict | None:
    tdir = ctx.paths.tracks
    if not (tdir / "vent.csv").is_file() or not (tdir / "vent_2d.csv").is_file():
        return None
    text = (truth_dir / "truth.toml").read_text() if (truth_dir / "truth.toml").is_file() else ""
    if "uplook" not in text:
        return None
    from ..synth.vent_truth import vent_track_accuracy

    a = vent_track_accuracy(ctx.root, tdir)
    rows = []
    for name, e in a["views_2d"].items():
        rows.append((f"2D {name}: RMS", f"{fmt(e['rms_px'], 3)} px over {e['n']} views"))
    for key, e in a["views_2d_by_lines_crossing"].items():
        if e["n"]:
            rows.append((f"2D with {key} lines crossing the hole", f"{fmt(e['rms_px'], 3)} px ({e['n']} views)"))
    for label, e in a["points_3d"].items():
        if e["n"]:
            rows.append((f"3D {label}: depth RMS (mean) / lateral RMS",
                         f"{fmt(e['depth_rms_m'], 3)} m ({fmt(e['depth_mean_m'], 3)}) / "
                         f"{fmt(e['lateral_rms_m'], 4)} m"))
    b = a["bound"]
    if b.get("depth_rms_m") is not None:
        rows.append((f"rig geometry allows at {fmt(b['sigma_px_per_axis'], 3)} px per axis",
                     f"depth {fmt(b['depth_rms_m'], 3)} m, lateral {fmt(b['lateral_rms_m'], 4)} m"))
    return {"title": "vent track against the synthetic truth", "rows": rows}


# ---- the page ---------------------------------------------------------------------------------
def _version() -> str:
    try:
        return tomllib.loads((Path(__file__).resolve().parents[2] / "blender_manifest.toml").read_text())["version"]
    except Exception:
        return "unknown"


def report_context(take_dir: str | Path, *, make_plots: bool = True) -> dict:
    """Everything the report shows, as plain data (strings and lists) for the template.
    make_plots: redraw the product plots and the reconstruction plot first."""
    from ..footage.take import load_take

    take_dir = Path(take_dir)
    ctx = _Ctx(take_dir)
    ctx.make_plots = make_plots
    try:
        ctx.take = load_take(take_dir)
        ctx.root = ctx.take.root
        ctx.analysis = ctx.take.analysis_dir
    except Exception as e:
        ctx.take_error = f"the take cannot be loaded: {e}"
        ctx.note("take", ctx.take_error)
    if ctx.take is not None:
        try:
            _ = ctx.take.time_base
            ctx._tb_ok = True
        except Exception as e:
            ctx.note("time base", f"the time base cannot be built: {e}")
    if make_plots and (ctx.paths.products).is_dir():
        from ..products.plots.product_plots import plot_products

        try:
            ctx.plots = plot_products(ctx.paths.products, tracks_dir=ctx.paths.tracks,
                                      truth_dir=ctx.truth_dir)
        except Exception as e:
            ctx.note("plots", f"the product plots could not be drawn: {type(e).__name__}: {e}")
    elif make_plots and (ctx.paths.tracks / "vent.csv").is_file():
        # no products yet, but a vent track: its plot goes where the products' plots will go
        from ..products.plots.product_plots import Plots, plot_vent, read_table

        ctx.plots = Plots()
        try:
            got = plot_vent(read_table(ctx.paths.tracks / "vent.csv"),
                             ctx.paths.products / "plots" / "vent_track.png", ctx.truth_dir)
            ctx.plots.add("vent_track", got if isinstance(got, Path) else None,
                          None if isinstance(got, Path) else got)
        except Exception as e:
            ctx.note("plots", f"the vent track plot could not be drawn: {e}")
    sections = [
        _section("Take", "take", _take_section, ctx),
        _section("Time base", "timebase", _timebase_section, ctx),
        _section("Calibration", "calibration", _calibration_section, ctx),
        _section("Reconstruction", "reconstruction", _reconstruction_section, ctx),
        _section("Vent tracking", "vent", _vent_section, ctx),
        _section("Data products", "products", _products_section, ctx),
        _section("Accuracy against truth", "truth", _truth_section, ctx),
    ]
    if ctx.plots is not None:
        for name, why in ctx.plots.skipped.items():
            if not why.endswith("is missing") and not why.startswith("needs "):
                ctx.note("plots", f"{name} not drawn: {why}")
    name = ctx.take.name if ctx.take is not None else ctx.root.name
    return {"take_name": name, "take_dir": str(ctx.root), "written": _dt.datetime.now().astimezone()
            .isoformat(timespec="seconds"), "version": _version(), "sections": sections, "notes": ctx.notes,
            "products_command": ctx.cmd("bin/chutescope products TAKE")}


def render_report(context: dict) -> str:
    import jinja2

    env = jinja2.Environment(autoescape=True, undefined=jinja2.ChainableUndefined, trim_blocks=True,
                             lstrip_blocks=True)
    return env.from_string(TEMPLATE.read_text(encoding="utf-8")).render(**context)


def write_report(take_dir: str | Path, *, make_plots: bool = True) -> Path:
    """Write TAKE/analysis/report.html (and the plots it shows, unless make_plots is False);
    returns its path. Missing inputs give "not run" sections, never an exception."""
    from ..footage.take import write_atomic

    context = report_context(take_dir, make_plots=make_plots)
    html = render_report(context)
    root = Path(context["take_dir"])
    out = TakePaths.of(root).report
    out.parent.mkdir(parents=True, exist_ok=True)
    write_atomic(out, html)
    return out


@dataclass
class Config:
    """The job catalogue's options (core.jobs)."""
    make_plots: bool = True

    @classmethod
    def from_dict(cls, d: dict | None) -> "Config":
        from ..options import check_option_keys

        return cls(**check_option_keys(cls, d, "report"))


def run(take, config: Config | None = None, progress=None) -> dict:
    config = config or Config()
    return {"report": str(write_report(take.root, make_plots=config.make_plots))}
