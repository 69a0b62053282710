"""profile.png: the canopy profile density, z vs r, with the reference profile (paper Figs 19-20)."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from .base import Table, finish_axes, new_figure, save_figure


def plot_profile(profile: Table, reference: Table | None, out: Path) -> Path | str:
    r, z, d = profile.num("r_m"), profile.num("z_m"), profile.num("density")
    m = np.isfinite(r) & np.isfinite(z) & np.isfinite(d)
    if not m.any():
        return "profile.csv has no finite (r, z, density) row"
    r, z, d = r[m], z[m], d[m]
    rs, zs = np.unique(r), np.unique(z)
    grid = np.full((len(zs), len(rs)), np.nan)
    grid[np.searchsorted(zs, z), np.searchsorted(rs, r)] = d
    span_r, span_z = float(np.ptp(rs)) or 1.0, float(np.ptp(zs)) or 1.0
    equal = 0.1 < span_z / span_r < 10
    fig = new_figure(9, float(np.clip(7.0 * span_z / span_r + 1.0, 3.5, 9.0)) if equal else 5.2)
    ax = fig.subplots()
    if len(rs) > 1 and len(zs) > 1:
        shown = np.ma.masked_where(~np.isfinite(grid) | (grid <= 0), grid)   # empty bins stay white
        mesh = ax.pcolormesh(rs, zs, shown, shading="nearest", cmap="magma_r",
                             vmin=0, vmax=max(float(np.nanmax(d)), 1e-12))
        fig.colorbar(mesh, ax=ax, label="density, normalized per r bin (–)")
    else:
        sc = ax.scatter(r, z, c=d, cmap="magma_r", s=30, vmin=0, edgecolors="0.6", linewidths=0.3)
        fig.colorbar(sc, ax=ax, label="density, normalized per r bin (–)")
    if reference is not None:
        rr = reference.num("r") if reference.has("r") else reference.num("r_m")
        rz = reference.num("z") if reference.has("z") else reference.num("z_m")
        k = np.isfinite(rr) & np.isfinite(rz)
        if k.any():
            ax.plot(rr[k], rz[k], "o", ms=5, mfc="none", mec="#0090ff", mew=1.5, label="reference profile")
    if equal:
        ax.set_aspect("equal", adjustable="box")
    finish_axes(ax, "radius r (m)", "height z along the axis (m)")
    ax.set_title("Canopy profile (probability density)")
    return save_figure(fig, out)
