"""The report's accuracy against a synthetic take's truth: per product tables and pass/fail badges."""
from __future__ import annotations

import math
import tomllib
from pathlib import Path

import numpy as np

from .context import NOT_RUN, ReportContext
from .format import (csv_rows, finite_or_none, flatten_items, fmt, percent_stats, percent_text, read_json, share_text,
                     target_verdict, with_unit)


TILT_TARGET_DEG = 0.2         # the target: tilt within 0.2 deg of the truth


def truth_area_table(truth: dict | None, errors: dict | None) -> tuple[dict | None, list, dict]:
    """The area accuracy table from products_summary.json truth.area (and, for what it lacks,
    the errors the report computes from area.csv and truth/area.csv); the verdicts; the
    entries of truth.area not shown."""
    from ..products.plots.area import AREA_TARGET_PERCENT as lim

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
            st = percent_stats(errors[key], lim)
            if st.get("n"):
                label += " *"
                computed = True
        if not isinstance(st, dict) or not st.get("n"):
            continue
        within = st.get(f"within_{lim:g}_percent")
        verdict = target_verdict(st.get("n"), st.get("max_abs_percent"), within, lim) if has_target else None
        rows.append({"label": label, "cells": [str(st.get("n")), percent_text(st.get("mean_percent"), 2, True),
                                               percent_text(st.get("std_percent")), percent_text(st.get("max_abs_percent")),
                                               share_text(within)],
                     "target": target if has_target else "— (for comparison)", "verdict": verdict})
        if verdict:
            detail = f"max |error| {percent_text(st.get('max_abs_percent'))} (limit {lim:g} %), " \
                     f"{share_text(within)} of {st.get('n')} frame sets within"
            verdicts.append({"label": f"area, {label.rstrip(' *')}", "verdict": verdict, "detail": detail})
    rest = {k: v for k, v in truth.items() if k not in {"estimate", "smoothed", "silhouette", "hull", "worst_frames",
                                                        "per_frame_error_percent"}}
    if not rows:
        return None, verdicts, rest
    notes = []
    per = truth.get("per_frame_error_percent")
    if isinstance(per, dict) and per:
        worst = sorted(((int(k), finite_or_none(v)) for k, v in per.items() if finite_or_none(v) is not None), key=lambda kv: -abs(kv[1]))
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


def truth_tilt_table(t: dict) -> tuple[dict | None, list, dict]:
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
    d = lambda x, sign=False: with_unit(x, "°", sign)  # noqa: E731
    row = {"label": "tilt", "cells": [str(t.get("n", "—")), d(t.get("rms_deg")), d(t.get("mean_deg"), True),
                                      d(t.get("max_abs_deg")), share_text(within)],
           "target": f"|error| ≤ {lim:g}° in every frame", "verdict": verdict}
    verdicts = [{"label": "tilt", "verdict": verdict,
                 "detail": f"max |error| {d(t.get('max_abs_deg'))} (limit {lim:g}°), RMS {d(t.get('rms_deg'))}"}]
    table = {"title": "Canopy tilt", "columns": ["", "frame sets", "RMS error", "mean error", "max |error|",
                                                 f"within ±{lim:g}°"], "has_target": True, "rows": [row],
             "notes": ["Error: measured minus true tilt of the canopy axis against the projection axis "
                       "(truth/motion.csv)."]}
    return table, verdicts, rest


_VEL_SAID = {"pairs", "points", "rms_error_m_s", "median_error_m_s", "true_median_speed_m_s", "rel_rms_error_m_s",
             "rel_median_speed_m_s", "rel_true_median_speed_m_s", "near_surface", "within_m"}


def _velocity_row(label: str, e: dict) -> dict:
    ms = lambda x: fmt(finite_or_none(x), 3, "m/s")  # noqa: E731
    rms, true = finite_or_none(e.get("rms_error_m_s")), finite_or_none(e.get("true_median_speed_m_s"))
    ratio = 100 * rms / true if rms is not None and true else None
    return {"label": label,
            "cells": [f"{e.get('pairs')} ({fmt(e.get('points'))})", ms(true), ms(rms),
                      ms(e.get("median_error_m_s")), "—" if ratio is None else f"{ratio:.0f} %",
                      f"{fmt(finite_or_none(e.get('rel_median_speed_m_s')), 3)} / "
                      f"{fmt(finite_or_none(e.get('rel_true_median_speed_m_s')), 3)} m/s",
                      ms(e.get("rel_rms_error_m_s"))],
            "warn": [4] if ratio is not None and ratio > 100 else []}


def truth_velocity_table(v: dict) -> tuple[dict | None, dict]:
    if not isinstance(v, dict):
        return None, {}
    if v.get("error"):
        return {"title": "Surface velocities", "error": str(v["error"])}, {}
    rows, rest = [], {}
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
        rows.append(_velocity_row(f"{method.upper()}, all points", e))
        near = e.get("near_surface")
        if isinstance(near, dict) and near.get("points"):
            rows.append(_velocity_row(f"{method.upper()}, within {near.get('within_m', 0.5):g} m of the surface", near))
    if not rows:
        return None, rest
    notes = ["Error: |measured − true| in-plane velocity of each tracked point against the fabric point nearest it "
             "(core/synth/surface_truth.py); vent subtracted: both relative to the (measured / true) vent. "
             "Every tracked point is scored (points on the lines and gross depth errors included); the second row "
             "of each method keeps only the points near the true surface. "
             "The issue sets no target for the velocities."]
    if any(r.get("warn") for r in rows):
        notes.append("Highlighted: an RMS error larger than the true median speed itself — that method's field is "
                     "not usable.")
    return {"title": "Surface velocities", "columns": ["method", "frame pairs (points)", "true median speed",
                                                       "RMS error", "median error", "RMS error ÷ true median speed",
                                                       "vent subtracted: median speed, measured / true",
                                                       "vent subtracted: RMS error"],
            "has_target": False, "rows": rows, "notes": notes}, rest


def truth_skirt_table(sk: dict) -> tuple[dict | None, dict]:
    if not isinstance(sk, dict):
        return None, {}
    if sk.get("error"):
        return {"title": "Skirt", "error": str(sk["error"])}, {}
    said = {"n", "diameter_rms_error_m", "diameter_mean_error_m", "diameter_max_abs_error_m"}
    rest = {k: v for k, v in sk.items() if k not in said}
    if not sk.get("n"):
        return None, rest
    m = lambda x, sign=False: with_unit(x, " m", sign)  # noqa: E731
    return {"title": "Skirt", "columns": ["", "frame sets", "RMS error", "mean error", "max |error|"],
            "has_target": False,
            "rows": [{"label": "diameter", "cells": [str(sk["n"]), m(sk.get("diameter_rms_error_m")),
                                                     m(sk.get("diameter_mean_error_m"), True),
                                                     m(sk.get("diameter_max_abs_error_m"))]}],
            "notes": ["Error: measured diameter minus the mean diameter of the true skirt ring about the true axis. "
                      "The issue sets no target for the skirt."]}, rest


def truth_products(ctx: ReportContext, truth, truth_dir: Path | None) -> dict:
    """The accuracy tables of the data products (products_summary.json "truth", the area also
    from truth/area.csv), their verdicts, the area error plot and what else the truth block
    holds."""
    from ..products.plots.area import area_errors
    from ..products.plots.base import read_table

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
        t, v, r = truth_area_table(truth.get("area"), errors)
        if t:
            tables.append(t)
        verdicts += v
        if r:
            rest["area"] = r
    t, v, r = truth_tilt_table(truth.get("tilt"))
    if t:
        tables.append(t)
    verdicts += v
    if r:
        rest["tilt"] = r
    for name, build in (("velocity", truth_velocity_table), ("skirt", truth_skirt_table)):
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
                       "rows": flatten_items(d if isinstance(d, dict) else {"value": d})})
    return {"tables": tables, "verdicts": verdicts, "plot": plot, "blocks": blocks}


def truth_section(ctx: ReportContext) -> dict:
    truth_dir = ctx.truth_dir
    pdir = ctx.paths.products
    blocks = []
    summary_truth = None
    if (pdir / "products_summary.json").is_file():
        try:
            summary_truth = read_json(pdir / "products_summary.json").get("truth")
        except (OSError, ValueError, AttributeError):
            summary_truth = None
    if truth_dir is None and not summary_truth:
        return {"status": "none", "why": "the take carries no truth ([ground_truth] in take.toml names none): "
                                         "accuracy is known only for synthetic takes"}
    products = {"tables": [], "verdicts": [], "plot": None, "blocks": []}
    if summary_truth or (truth_dir is not None and (pdir / "area.csv").is_file()):
        try:
            products = truth_products(ctx, summary_truth, truth_dir)
        except Exception as e:
            products["tables"] = [{"title": "data products", "error": f"{type(e).__name__}: {e}"}]
    blocks += products["blocks"]
    if truth_dir is not None and truth_dir.is_dir():
        for build in (truth_drops, truth_pose, truth_vent):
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


def truth_drops(ctx: ReportContext, truth_dir: Path) -> dict | None:
    path = truth_dir / "dropped.csv"
    if not path.is_file() or ctx.take is None or not ctx._tb_ok:
        return None
    true = {(r["camera"], int(r["slot"])) for r in csv_rows(path)}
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


def truth_pose(ctx: ReportContext, truth_dir: Path) -> dict | None:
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
        corr = {c["name"]: c for c in read_json(pose_path).get("corrections", [])}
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


def truth_vent(ctx: ReportContext, truth_dir: Path) -> dict | None:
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
