"""tilt.png: canopy tilt and azimuth over time."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from .base import Table, break_wraps, finish_axes, new_figure, plot_line, save_figure, time_axis, truth_table


def plot_tilt(tilt: Table, out: Path, truth_dir: Path | None) -> Path | str:
    x, xlabel = time_axis(tilt)
    if not tilt.any_finite("tilt_deg") or not np.isfinite(x).any():
        return "tilt.csv has no row with a tilt"
    fig = new_figure(10, 5)
    ax, ax2 = fig.subplots(2, 1, sharex=True)
    plot_line(ax, x, tilt.num("tilt_deg"), "-", color="C0", label="tilt")
    truth = truth_table(truth_dir, "motion.csv")
    if truth is not None and truth.any_finite("tilt_deg"):
        tx, _ = time_axis(truth)
        keep = (tx >= np.nanmin(x) - 1e-9) & (tx <= np.nanmax(x) + 1e-9)
        plot_line(ax, tx[keep], truth.num("tilt_deg")[keep], "--", color="k", lw=0.9, alpha=0.8, label="truth")
    finish_axes(ax, "", "tilt (deg)")
    ax.set_title("Canopy tilt")
    if not plot_line(ax2, *break_wraps(x, tilt.num("azimuth_deg")), ".-", color="C1", ms=3, label="azimuth"):
        ax2.text(0.5, 0.5, "no azimuth values", transform=ax2.transAxes, ha="center", va="center")
    ax2.set_ylim(-185, 185)
    ax2.set_yticks([-180, -90, 0, 90, 180])
    finish_axes(ax2, xlabel, "azimuth (deg)")
    return save_figure(fig, out)
