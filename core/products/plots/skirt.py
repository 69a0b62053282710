"""skirt_contours.png and skirt.png: the skirt contours on the plane normal to the canopy axis,
coloured by time (paper Fig 17), and the skirt's diameter, height and RMS over time."""
from __future__ import annotations

import re
from pathlib import Path

import numpy as np

import matplotlib

from matplotlib.cm import ScalarMappable
from matplotlib.colors import Normalize

from .base import Table, finish_axes, new_figure, plot_line, read_table, save_figure, time_axis


def contour_files(skirt_dir: Path) -> list[tuple[int, Path]]:
    if not skirt_dir.is_dir():
        return []
    out = []
    for p in skirt_dir.iterdir():
        m = re.match(r"^frame_(\d+)\.csv$", p.name)
        if m:
            out.append((int(m.group(1)), p))
    return sorted(out)


def skirt_plane(points: np.ndarray, axis=None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(n, u, v): the plane normal n (the given axis, else the direction of least spread of
    the points) pointing away from the rig (+z of the world), and in-plane axes u (world x
    projected) and v = n x u."""
    if axis is not None and np.all(np.isfinite(axis)) and np.linalg.norm(axis) > 0:
        n = np.asarray(axis, float) / np.linalg.norm(axis)
    else:
        c = points - points.mean(0)
        n = np.linalg.svd(c, full_matrices=False)[2][-1]
    if n[2] < 0:
        n = -n
    ref = np.array([1.0, 0, 0]) if abs(n[0]) < 0.9 else np.array([0, 1.0, 0])
    u = ref - (ref @ n) * n
    u /= np.linalg.norm(u)
    return n, u, np.cross(n, u)


def plot_skirt_contours(skirt_dir: Path, skirt: Table | None, out: Path, axis=None) -> Path | str:
    files = contour_files(skirt_dir)
    if not files:
        return "no contour files in products/skirt/"
    contours = []
    for frame, path in files:
        t = read_table(path)
        if t is None:
            continue
        xyz = np.stack([t.num("x"), t.num("y"), t.num("z")], 1)
        xyz = xyz[np.all(np.isfinite(xyz), axis=1)]
        if len(xyz) >= 3:
            contours.append((frame, xyz))
    if not contours:
        return "the contour files have no points"
    if len(contours) > 60:                       # a readable number of contours
        keep = np.unique(np.linspace(0, len(contours) - 1, 60).round().astype(int))
        contours = [contours[i] for i in keep]
    times = {}
    if skirt is not None:
        for f, ts in zip(skirt.num("frame"), skirt.num("time_s")):
            if np.isfinite(f) and np.isfinite(ts):
                times[int(f)] = float(ts)
    use_time = all(f in times for f, _ in contours)
    cval = np.array([times[f] if use_time else f for f, _ in contours], float)
    allp = np.concatenate([c for _, c in contours])
    n, u, v = skirt_plane(allp, axis)
    centre = allp.mean(0)
    lo, hi = float(cval.min()), float(cval.max())
    norm = Normalize(lo, hi if hi > lo else lo + 1.0)
    cmap = matplotlib.colormaps["viridis"]
    fig = new_figure(7.4, 6.2)
    ax = fig.subplots()
    for (frame, xyz), c in zip(contours, cval):
        d = xyz - centre
        p = np.stack([d @ u, d @ v], 1)
        ang = np.arctan2(*(p - p.mean(0)).T[::-1])
        p = p[np.argsort(ang)]
        p = np.vstack([p, p[:1]])
        ax.plot(p[:, 0], p[:, 1], "-", color=cmap(norm(c)), lw=1.0)
    ax.set_aspect("equal", adjustable="datalim")
    sm = ScalarMappable(norm=norm, cmap=cmap)
    fig.colorbar(sm, ax=ax, label="time (s)" if use_time else "frame set (–)")
    finish_axes(ax, "x′ in the skirt plane, from the mean centre (m)", "y′ in the skirt plane (m)", legend=False)
    ax.set_title(f"Skirt contours, {len(contours)} frames (normal ≈ "
                 f"[{n[0]:.2f}, {n[1]:.2f}, {n[2]:.2f}])", fontsize="medium")
    return save_figure(fig, out)


def plot_skirt(skirt: Table, out: Path) -> Path | str:
    x, xlabel = time_axis(skirt)
    if not (skirt.any_finite("diameter_m") or skirt.any_finite("mean_radius_m")) or not np.isfinite(x).any():
        return "skirt.csv has no row with a diameter"
    lower = [(c, label, colour) for c, label, colour in
             (("height_m", "skirt height (m)", "C2"), ("rms_m", "contour RMS (m)", "C4")) if skirt.any_finite(c)]
    fig = new_figure(10, 3.2 + 2.0 * len(lower))
    axes = fig.subplots(1 + len(lower), 1, sharex=True, squeeze=False, height_ratios=[1.6] + [1] * len(lower))[:, 0]
    ax = axes[0]
    plot_line(ax, x, skirt.num("diameter_m"), "-", color="C0", label="diameter")
    plot_line(ax, x, 2 * skirt.num("mean_radius_m"), "--", color="C1", label="2 × mean radius")
    finish_axes(ax, "", "skirt diameter (m)")
    ax.set_title("Skirt")
    for a, (c, label, colour) in zip(axes[1:], lower):
        plot_line(a, x, skirt.num(c), "-", color=colour)
        finish_axes(a, "", label, legend=False)
    axes[-1].set_xlabel(xlabel)
    return save_figure(fig, out)
