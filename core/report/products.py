"""The report's data-product section: per product its key figures, failures and plots."""
from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from .context import NOT_RUN, ReportContext, not_run
from .format import (as_array, csv_failures, failure_counts_text, failure_rows, flatten_items, fmt, info_failures,
                     median_or_none, read_json, short_text, spread_text, summary_stat)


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
            "propagated analytically (with the rig's depth-scale uncertainty) and by Monte Carlo (the points' "
            "noise alone).",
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


def product_figures(key: str, pdir: Path, summary_products: dict) -> dict:
    """The key figures of product `key`: {"rows": [(label, value or [value per column])],
    "columns": [column names] or None, "failures": [{method, reason, n, frames, example}]}."""
    from ..products.plots.base import read_table

    rows, columns, failures, failures_label = [], None, [], "frame sets"
    info = summary_products.get(key) if isinstance(summary_products.get(key), dict) else {}
    if key == "area":
        t = read_table(pdir / "area.csv")
        a = t.num("area_m2")
        ok = np.isfinite(a)
        fails = csv_failures(t, ["area_m2"])
        failures = failure_rows(fails)
        rows.append(("frame sets with an area", f"{int(ok.sum())} of {len(t)}"))
        rows.append(("area, median (min – max)", spread_text(a, 2, "m²")))
        if t.any_finite("area_smooth_m2"):
            rows.append(("area smoothed in time, median (min – max)", spread_text(t.num("area_smooth_m2"), 2, "m²")))
        if t.any_finite("area_silhouette_m2"):
            rows.append(("area from the silhouettes, median (min – max)",
                         spread_text(t.num("area_silhouette_m2"), 2, "m²")))
        rows.append(("convex hull / tight boundary, median", f"{fmt(median_or_none(t.num('area_hull_m2')), 2)} / "
                                                             f"{fmt(median_or_none(t.num('area_tight_m2')), 2)} m²"))
        bias = summary_stat(info, "hull_bias_removed_percent", 2, "%")
        if bias is None and t.any_finite("area_hull_m2"):
            with np.errstate(invalid="ignore", divide="ignore"):
                bias = spread_text(100 * (t.num("area_hull_m2") - a) / a, 2, "%")
        rows.append(("hull bias removed, median (min – max)", bias or "—"))
        s, s_mc, a_med = median_or_none(t.num("sigma_m2")), median_or_none(t.num("sigma_mc_m2")), median_or_none(a)
        rel = ""
        if a_med:
            rel = " (" + " / ".join(fmt(None if x is None else 100 * x / a_med, 2) for x in (s, s_mc)) + \
                  " % of the area)"
        rows.append(("σ analytic / Monte Carlo, median", f"{fmt(s, 3)} / {fmt(s_mc, 3)} m²{rel}"))
        rows.append(("canopy / boundary points per frame set, median",
                     f"{fmt(median_or_none(t.num('n_points')), 0)} / {fmt(median_or_none(t.num('n_boundary')), 0)}"))
        rows.append(("frame sets without an area", failure_counts_text(failures)))
    elif key == "tilt":
        t = read_table(pdir / "tilt.csv")
        tilt = t.num("tilt_deg")
        failures = failure_rows(csv_failures(t, ["tilt_deg"], None, "no smoothed vent position"))
        rows.append(("frame sets with a tilt", f"{int(np.isfinite(tilt).sum())} of {len(t)}"))
        rows.append(("tilt, median (min – max)", spread_text(tilt, 2, "deg")))
        az = t.num("azimuth_deg")
        k = np.nonzero(np.isfinite(az))[0]
        if len(k):
            rows.append(("azimuth, first → last frame set", f"{fmt(az[k[0]], 1)} → {fmt(az[k[-1]], 1)} deg"))
        rows.append(("frame sets without a tilt", failure_counts_text(failures)))
    elif key == "velocity":
        tables = {name: read_table(pdir / file) for name, file in (("KLT", "velocity_klt.csv"),
                                                                   ("CPD", "velocity_cpd.csv"))}
        tables = {k: v for k, v in tables.items() if v is not None}
        columns = list(tables)
        per = {name: [] for name in columns}
        for name, t in tables.items():
            minfo = summary_products.get(f"velocity_{name.lower()}")
            fails = info_failures(minfo if isinstance(minfo, dict) else None)
            if fails is None:
                fails = csv_failures(t, ["median_speed_m_s"], None, "no field")
            g = failure_rows(fails, name)
            failures += g
            n_ok = int(np.isfinite(t.num("median_speed_m_s")).sum())
            per[name] = [f"{n_ok} of {len(t)}", spread_text(t.num("median_speed_m_s"), 2, "m/s"),
                         fmt(median_or_none(t.num("p95_speed_m_s")), 2, "m/s"),
                         spread_text(t.num("median_speed_rel_m_s"), 2, "m/s"),
                         fmt(median_or_none(t.num("n_points")), 0), str(sum(x["n"] for x in g))]
        labels = ["frame pairs with a field", "median speed, median over pairs (min – max)",
                  "95th-percentile speed, median over pairs", "vent subtracted: median speed, median (min – max)",
                  "points tracked per pair, median", "frame pairs without a field"]
        rows = [(label, [per[n][i] for n in columns]) for i, label in enumerate(labels)]
        failures_label = "frame pairs (k → k+1, CPD k → k+span; by k)"
    elif key == "skirt":
        t = read_table(pdir / "skirt.csv")
        if t is not None:
            d = t.num("diameter_m")
            fails = csv_failures(t, ["diameter_m", "mean_radius_m"])
            more = info_failures(info)
            if more:
                fails.update({k: v for k, v in more.items() if k not in fails})
            failures = failure_rows(fails)
            cov = t.num("coverage")
            rows += [("frame sets with a skirt", f"{int(np.isfinite(d).sum())} of {len(t)}"),
                     ("diameter, median (min – max)", spread_text(d, 3, "m")),
                     ("height, median (min – max)", spread_text(t.num("height_m"), 3, "m")),
                     ("contour fit RMS, median (min – max)", spread_text(t.num("rms_m"), 3, "m")),
                     ("points per contour, median", fmt(median_or_none(t.num("n_points")), 0)),
                     ("coverage, median", fmt(None if median_or_none(cov) is None else 100 * median_or_none(cov), 0, "%"))]
        axis = info.get("axis")
        if isinstance(axis, (list, tuple)) and len(axis) == 3:
            rows.append(("canopy axis (world; the contours' plane normal)",
                         "[" + ", ".join(f"{round(float(x), 3) + 0.0:+.3f}" for x in axis) + "]"))
        files = sorted((pdir / "skirt").glob("frame_*.csv")) if (pdir / "skirt").is_dir() else []
        rows.append(("contour files (skirt/frame_*.csv)", str(len(files))))
        if t is not None:
            rows.append(("frame sets without a skirt", failure_counts_text(failures)))
    elif key == "profile":
        t = read_table(pdir / "profile.csv")
        r, z = t.num("r_m"), t.num("z_m")
        rr, zz = as_array(r), as_array(z)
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
            rows.append(("canopy–payload distance, median (min – max)", spread_text(t.num("distance_m"), 2, "m")))
            rows.append(("plumb angle, median (min – max)", spread_text(plumb, 2, "deg")))
            rows.append(("angle of attack canopy / payload, median",
                         f"{fmt(median_or_none(t.num('canopy_aoa_deg')), 2)} / {fmt(median_or_none(t.num('payload_aoa_deg')), 2)} deg"))
            failures = failure_rows(csv_failures(t, ["plumb_deg"]))
        f = read_table(pdir / "swing_frequency.csv")
        if f is not None:
            with (pdir / "swing_frequency.csv").open(newline="") as fh:
                for r in csv.DictReader(fh):
                    text = (f"{fmt(float(r['frequency_hz']), 4)} Hz ± {fmt(float(r['sigma_hz']), 5)} "
                            f"(period {fmt(float(r['period_s']), 3)} s)") if r["frequency_hz"] else r["status"]
                    rows.append((f"swing frequency, {r['source']}", text))
        sys_summary = pdir / "system_summary.json"
        truth = read_json(sys_summary).get("truth") if sys_summary.is_file() else None
        if isinstance(truth, dict):
            rows.append(("against truth: plumb RMS / AoA RMS canopy, payload",
                         f"{fmt(truth.get('plumb_rms_deg'), 3)} / {fmt(truth.get('canopy_aoa_rms_deg'), 3)}, "
                         f"{fmt(truth.get('payload_aoa_rms_deg'), 3)} deg"))
            for name, e in (truth.get("swing_frequency_error_percent") or {}).items():
                rows.append((f"against truth: swing frequency error, {name}", f"{fmt(e, 3)} %"))
    elif key == "canopy_relative":
        rel_summary = pdir.parent / "tracks" / "canopy_relative_summary.json"
        info = read_json(rel_summary) if rel_summary.is_file() else {}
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
            rows += [(f"{k.replace('_', ' ')}", v) for k, v in flatten_items(rest)] if rest else []
    return {"rows": rows, "columns": columns, "failures": failures, "failures_label": failures_label}


def other_figures(name: str, v) -> list[tuple[str, str]]:
    """Rows for a summary entry of a product this report does not know (e.g. of a later job)."""
    if not isinstance(v, dict):
        return [(name, short_text(v))]
    rows = []
    for k, x in v.items():
        if k == "file":
            rows.append((f"{name}: file", Path(str(x)).name))
        elif k == "frames_ok":
            rows.append((f"{name}: frame sets with a result", short_text(x)))
        elif k == "failed" and isinstance(x, dict):
            fails = info_failures(v) or {}
            rows.append((f"{name}: frame sets without a result", failure_counts_text(failure_rows(fails))))
        else:
            rows += [(f"{name}: {a.replace('_', ' ')}", b) for a, b in flatten_items({k: x})]
    return rows


def plot_caption(plot: str, pdir: Path) -> str:
    text = PLOT_CAPTIONS.get(plot, "")
    if plot == "velocity":
        from ..products.plots.base import read_table
        from ..products.plots.velocity import velocity_clip_text, velocity_limits

        try:
            clip = velocity_clip_text(velocity_limits({"KLT": read_table(pdir / "velocity_klt.csv"),
                                                       "CPD": read_table(pdir / "velocity_cpd.csv")}))
        except Exception as e:
            clip = f"(whether values are clipped is not known: {type(e).__name__}: {e})"
        text = f"{text} {clip}".strip()
    return text


def products_section(ctx: ReportContext) -> dict:
    from ..products.plots.base import PLOTS_DIR, read_table

    pdir = ctx.paths.products
    cmd = ctx.cmd("bin/chutescope products TAKE")
    if not pdir.is_dir():
        return not_run(cmd, "no data products (analysis/products/)")
    summary, summary_error = {}, None
    if (pdir / "products_summary.json").is_file():
        try:
            summary = read_json(pdir / "products_summary.json")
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
            figs = product_figures(key, pdir, info)
        except Exception as e:
            entry["error"] = f"key figures could not be computed: {type(e).__name__}: {e}"
        entry.update(figures=figs["rows"], columns=figs["columns"], failures=figs["failures"],
                     failures_label=figs.get("failures_label"))
        entry["plots"] = [{"src": ctx.img(written[p]), "alt": f"{title}: {p}", "caption": plot_caption(p, pdir)}
                          for p in plot_names if p in written]
        entry["skipped"] = [f"{p}: {skipped[p]}" for p in plot_names if p in skipped and p not in written]
        shown.update(plot_names)
        entry["status"] = "ok"
        items.append(entry)
    # user series (Fig 15)
    series_dir = pdir / "series"
    series = sorted(series_dir.glob("*.csv")) if series_dir.is_dir() else []
    if series:
        from ..products.plots.base import safe_name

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
            entry["figures"] += other_figures(k, v)
        items.append(entry)
    facts = []
    frames = summary.get("frames")
    if isinstance(frames, list) and frames:
        facts.append(("frame sets analysed", short_text(frames) if len(frames) <= 8 else
                      f"{len(frames)} ({frames[0]} – {frames[-1]})"))
    if summary.get("take") is not None and Path(str(summary["take"])).resolve() != Path(ctx.root).resolve():
        facts.append(("take (products_summary.json)", str(summary["take"])))
    if isinstance(summary.get("pivot"), list) and len(summary["pivot"]) == 3:
        facts.append(("tilt pivot (world)", "[" + ", ".join(f"{float(x):.3f}" for x in summary["pivot"]) + "] m"))
    if summary.get("seconds") is not None:
        facts.append(("products job run time", fmt(summary["seconds"], 1, "s")))
    return {"items": items, "facts": facts, "command": cmd}
