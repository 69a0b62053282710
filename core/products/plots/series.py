"""series_NAME.png (a user series against the normalized area, paper Fig 15) and other_NAME.png
(any other per-frame table)."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from .base import Table, finish_axes, label_of, new_figure, plot_line, save_figure, time_axis


def plot_series(name: str, series: Table, area: Table | None, out: Path) -> Path | str:
    t, v = series.num("time_s"), series.num("value")
    m = np.isfinite(t) & np.isfinite(v)
    if not m.any():
        return f"series/{name}.csv has no finite (time_s, value) row"
    fig = new_figure(10, 4.2)
    ax = fig.subplots()
    vmax = float(np.nanmax(np.abs(v[m]))) or 1.0
    plot_line(ax, t, v / vmax, "-", color="C1", label=f"{name} (max {vmax:.4g})")
    if area is not None and area.any_finite("area_m2"):
        x, _ = time_axis(area)
        a = area.num("area_m2")
        amax = float(np.nanmax(a))
        plot_line(ax, x, a / amax, "-", color="C0", label=f"projected area (max {amax:.4g} m²)")
    finish_axes(ax, "time (s)", "normalized by maximum (–)")
    ax.set_title(f"Normalized area and {name}")
    return save_figure(fig, out)


def plot_generic(t: Table, out: Path, title: str) -> Path | str:
    x, xlabel = time_axis(t)
    if not np.isfinite(x).any():
        return f"{t.path.name} has neither time_s nor frame values"
    skip = {"frame", "time_s", "status"}
    cols = [c for c in t.columns if c not in skip and t.any_finite(c)][:6]
    if not cols:
        return f"{t.path.name} has no numeric column"
    fig = new_figure(10, 2.1 * len(cols) + 0.7)
    axes = fig.subplots(len(cols), 1, sharex=True, squeeze=False)[:, 0]
    for i, (ax, c) in enumerate(zip(axes, cols)):
        plot_line(ax, x, t.num(c), ".-", color=f"C{i % 10}", ms=3, lw=1)
        finish_axes(ax, "", label_of(c), legend=False)
    axes[-1].set_xlabel(xlabel)
    axes[0].set_title(title)
    return save_figure(fig, out)
