"""area.png, area_error.png, area_tilt.png: the projected area over time, its error against truth
(with the ±AREA_TARGET_PERCENT band), and area against tilt (paper Fig 11)."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from matplotlib.colors import Normalize

from .base import Table, finish_axes, join_tables, new_figure, plot_line, save_figure, time_axis, truth_table


def plot_area(area: Table, out: Path, truth_dir: Path | None) -> Path | str:
    x, xlabel = time_axis(area)
    a = area.num("area_m2")
    hull, tight = area.num("area_hull_m2"), area.num("area_tight_m2")
    if not (np.isfinite(a) | np.isfinite(hull) | np.isfinite(tight)).any() or not np.isfinite(x).any():
        return "area.csv has no row with an area"
    sig, sig_mc = area.num("sigma_m2"), area.num("sigma_mc_m2")
    has_sigma = bool((np.isfinite(sig) | np.isfinite(sig_mc)).any())
    fig = new_figure(10, 5.6 if has_sigma else 4.4)
    if has_sigma:
        ax, ax_s = fig.subplots(2, 1, sharex=True, height_ratios=[3, 1])
    else:
        ax, ax_s = fig.subplots(), None
    m = np.isfinite(x) & np.isfinite(a) & np.isfinite(sig)
    if m.any():
        o = np.argsort(x[m])
        ax.fill_between(x[m][o], (a - sig)[m][o], (a + sig)[m][o], color="C0", alpha=0.25, lw=0, label="±1σ")
    plot_line(ax, x, a, "-", color="C0", lw=1.3, label="area (bias-corrected, per frame)")
    plot_line(ax, x, area.num("area_smooth_m2"), "-", color="C3", lw=2.0, label="area, smoothed in time")
    plot_line(ax, x, area.num("area_silhouette_m2"), "-", color="C5", lw=1.3, label="area from the silhouettes")
    plot_line(ax, x, hull, "--", color="C1", lw=1.1, label="convex hull")
    plot_line(ax, x, tight, ":", color="C2", lw=1.4, label="tight boundary")
    truth = truth_table(truth_dir, "area.csv")
    if truth is not None and truth.any_finite("area_m2"):
        tx, _ = time_axis(truth)
        lo, hi = np.nanmin(x), np.nanmax(x)
        keep = (tx >= lo - 1e-9) & (tx <= hi + 1e-9)
        plot_line(ax, tx[keep], truth.num("area_m2")[keep], "-", color="k", lw=1.0, alpha=0.85, label="truth")
    status = area.text("status")
    bad = np.array([s not in ("", "ok") for s in status]) & np.isfinite(x)
    if bad.any():
        y_bad = np.where(np.isfinite(a), a, np.nanmedian(a) if np.isfinite(a).any() else np.nanmedian(hull))
        ax.plot(x[bad], y_bad[bad], "x", color="C3", ms=6, label=f"status not ok ({int(bad.sum())})")
    finish_axes(ax, "" if ax_s is not None else xlabel, "projected area (m²)")
    ax.set_title("Projected area")
    if ax_s is not None:
        plot_line(ax_s, x, sig, "-", color="C0", label="σ (analytic)")
        plot_line(ax_s, x, sig_mc, "--", color="C4", label="σ (Monte Carlo)")
        finish_axes(ax_s, xlabel, "σ (m²)")
    return save_figure(fig, out)


AREA_TARGET_PERCENT = 2.0      # the target: the area within 2 % of the truth in every frame


def area_errors(area: Table, truth_dir: Path | None) -> dict | None:
    """Per-frame error of the area products against a synthetic take's truth/area.csv, in per
    cent of the true area: {"frame", "time_s", "estimate", "smoothed", "silhouette", "hull", "tight"} (arrays
    over area.csv's rows; NaN where a frame has no value or no true area). Each frame set is
    matched to the truth sample nearest its time (as core/synth/products_truth.py matches slot
    round(time_s * fps)); None when there is no truth."""
    truth = truth_table(truth_dir, "area.csv")
    if truth is None or not truth.any_finite("area_m2"):
        return None
    tt, ta = truth.num("time_s"), truth.num("area_m2")
    x = area.num("time_s")
    if np.isfinite(tt).any() and np.isfinite(x).any():
        k = np.isfinite(tt) & np.isfinite(ta)
        tt, ta = tt[k], ta[k]
        if not len(tt):
            return None
        order = np.argsort(tt)
        tt, ta = tt[order], ta[order]
        if len(tt) > 1:
            step = float(np.median(np.diff(tt)))
            idx = np.clip(np.searchsorted(tt, x), 1, len(tt) - 1)      # NaN times sort last
            idx = np.where(np.abs(x - tt[idx - 1]) <= np.abs(x - tt[idx]), idx - 1, idx)
        else:
            step, idx = 1.0, np.zeros(len(x), int)
        with np.errstate(invalid="ignore"):
            near = np.isfinite(x) & (np.abs(x - tt[idx]) <= 0.5 * step + 1e-9)
        true = np.where(near, ta[idx], np.nan)
    else:                          # no times: match by frame index
        by_frame = {int(f): v for f, v in zip(truth.num("frame"), ta) if np.isfinite(f) and np.isfinite(v)}
        true = np.array([by_frame.get(int(f), np.nan) if np.isfinite(f) else np.nan for f in area.num("frame")])
    if not np.isfinite(true).any():
        return None
    with np.errstate(invalid="ignore", divide="ignore"):
        err = {key: 100 * (area.num(col) / true - 1) for key, col in
               (("estimate", "area_m2"), ("smoothed", "area_smooth_m2"), ("silhouette", "area_silhouette_m2"),
                ("hull", "area_hull_m2"), ("tight", "area_tight_m2"))}
    return {"frame": area.num("frame"), "time_s": x, **err}


def plot_area_error(area: Table, out: Path, truth_dir: Path | None) -> Path | str:
    e = area_errors(area, truth_dir)
    if e is None:
        return "needs the take's truth (truth/area.csv)"
    if not (np.isfinite(e["estimate"]).any() or np.isfinite(e["smoothed"]).any()):
        return "no frame has both an area and a true area"
    x, xlabel = time_axis(area)
    fig = new_figure(12, 3.3)
    ax = fig.subplots()
    lim = AREA_TARGET_PERCENT
    ax.axhspan(-lim, lim, color="C2", alpha=0.12, lw=0, label=f"target ±{lim:g} %")
    ax.axhline(0, color="0.4", lw=0.8)
    plot_line(ax, x, e["estimate"], ".-", color="C0", lw=0.8, ms=4, alpha=0.85, label="per frame (bias-corrected)")
    plot_line(ax, x, e["smoothed"], "-", color="C3", lw=2.0, label="smoothed in time")
    plot_line(ax, x, e["silhouette"], "-", color="C5", lw=1.3, label="from the silhouettes")
    names = {"estimate": "per frame", "smoothed": "smoothed", "silhouette": "silhouettes"}
    for key, colour in (("estimate", "C0"), ("smoothed", "C3"), ("silhouette", "C5")):
        bad = np.isfinite(x) & (np.abs(e[key]) > lim)
        if bad.any():
            ax.plot(x[bad], e[key][bad], "o", ms=8, mfc="none", mec=colour, mew=1.4,
                    label=f"{names[key]} outside ±{lim:g} % ({int(bad.sum())})")
    finite = np.concatenate([v[np.isfinite(v)] for v in (e["estimate"], e["smoothed"], e["silhouette"])])
    top = max(lim * 1.6, float(np.abs(finite).max()) * 1.1 if len(finite) else lim)
    ax.set_ylim(-top, top)
    finish_axes(ax, xlabel, "area error vs truth (%)", legend=False)
    fig.legend(*ax.get_legend_handles_labels(), loc="outside right center", fontsize="small")
    ax.set_title("Projected area: error against the truth, per frame")
    return save_figure(fig, out)


def plot_area_tilt(area: Table, tilt: Table, out: Path) -> Path | str:
    j = join_tables(area, tilt, ["time_s", "frame", "area_m2"], ["tilt_deg"])
    x = j["time_s"] if np.isfinite(j["time_s"]).any() else j["frame"]
    xlabel = "time (s)" if np.isfinite(j["time_s"]).any() else "frame set (–)"
    both = np.isfinite(x) & np.isfinite(j["area_m2"]) & np.isfinite(j["tilt_deg"])
    if not both.any():
        return "no frame has both an area and a tilt"
    fig = new_figure(12, 4.4)
    ax, ax_sc = fig.subplots(1, 2, width_ratios=[1.6, 1])
    plot_line(ax, x, j["area_m2"], "-", color="C0", label="area")
    ax.set_ylabel("projected area (m²)", color="C0")
    ax.tick_params(axis="y", colors="C0")
    ax.set_xlabel(xlabel)
    ax.grid(True, alpha=0.3)
    tw = ax.twinx()
    plot_line(tw, x, j["tilt_deg"], "-", color="C3", label="tilt")
    tw.set_ylabel("tilt (deg)", color="C3")
    tw.tick_params(axis="y", colors="C3")
    ax.set_title("Area and tilt over time")
    norm = Normalize(float(np.nanmin(x[both])), float(np.nanmax(x[both])) or 1.0)
    sc = ax_sc.scatter(j["tilt_deg"][both], j["area_m2"][both], c=x[both], cmap="viridis", norm=norm, s=14)
    fig.colorbar(sc, ax=ax_sc, label=xlabel)
    finish_axes(ax_sc, "tilt (deg)", "projected area (m²)", legend=False)
    ax_sc.set_title("Area vs tilt")
    return save_figure(fig, out)
