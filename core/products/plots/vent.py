"""vent_track.png: the vent track's components, raw and distance-smoothed."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from .base import Table, finish_axes, new_figure, plot_line, save_figure, time_axis, truth_table


def plot_vent(vent: Table, out: Path, truth_dir: Path | None) -> Path | str:
    x, xlabel = time_axis(vent)
    comps = [c for c in ("x", "y", "z") if vent.any_finite(c) or vent.any_finite(f"{c}_smooth")]
    if not comps or not np.isfinite(x).any():
        return "tracks/vent.csv has no triangulated point"
    truth = truth_table(truth_dir, "vent.csv")
    fig = new_figure(10, 2.3 * len(comps) + 0.7)
    axes = fig.subplots(len(comps), 1, sharex=True, squeeze=False)[:, 0]
    for i, (ax, c) in enumerate(zip(axes, comps)):
        plot_line(ax, x, vent.num(c), ".", color="C0", ms=3, alpha=0.7, label="raw")
        plot_line(ax, x, vent.num(f"{c}_smooth"), "-", color="C3", lw=1.3, label="distance-smoothed")
        if truth is not None and truth.any_finite(c):
            tx, _ = time_axis(truth)
            keep = (tx >= np.nanmin(x) - 1e-9) & (tx <= np.nanmax(x) + 1e-9)
            plot_line(ax, tx[keep], truth.num(c)[keep], "-", color="k", lw=0.8, alpha=0.8, label="truth")
        finish_axes(ax, "", f"vent {c} (m)", legend=i == 0)
    axes[-1].set_xlabel(xlabel)
    axes[0].set_title("Vent track, world frame (camera 1)")
    return save_figure(fig, out)
