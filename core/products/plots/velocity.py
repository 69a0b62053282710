"""velocity.png: surface speeds, raw and vent-subtracted, and the mean in-plane velocity, KLT vs CPD."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from .base import Table, finish_axes, new_figure, plot_line, save_figure, time_axis


# the velocity plot's panels: key, columns, y label
VELOCITY_PANELS = [("speed", ["median_speed_m_s", "p95_speed_m_s"], "speed (m/s)"),
                   ("rel", ["median_speed_rel_m_s"], "speed, vent subtracted (m/s)"),
                   ("mean", ["mean_vx_m_s", "mean_vy_m_s"], "mean velocity (m/s)")]


VELOCITY_REFERENCE = "KLT"     # the y range follows this method when the methods disagree wildly


def velocity_limits(tables: dict[str, Table | None]) -> dict[str, dict]:
    """The y range of each velocity panel (VELOCITY_PANELS) and what falls outside it.

    Per panel: {"ylim": (lo, hi) or None (autoscale), "reference": method the range follows,
    "clipped": {method: {"n": values outside, "of": values, "max_abs": largest |value|}}}.
    The range is robust: the 2nd-98th percentile of the reference method's values (KLT when it
    has any, else every method's) widened by 30 % of that span (speeds from 0). It is applied
    only when the full range of all values is over twice as wide, so that one wild method (or a
    few wild frames) cannot squash the others into a flat line; otherwise nothing is clipped."""
    usable = {k: t for k, t in tables.items() if t is not None and len(t)}
    out = {}
    for key, cols, _ in VELOCITY_PANELS:
        vals = {m: np.concatenate([t.num(c) for c in cols]) for m, t in usable.items()}
        vals = {m: v[np.isfinite(v)] for m, v in vals.items()}
        vals = {m: v for m, v in vals.items() if len(v)}
        if not vals:
            continue
        ref_name = VELOCITY_REFERENCE if VELOCITY_REFERENCE in vals else None
        ref = vals[ref_name] if ref_name else np.concatenate(list(vals.values()))
        q_lo, q_hi = (float(q) for q in np.percentile(ref, [2, 98]))
        span = q_hi - q_lo or 0.1 * max(abs(q_hi), abs(q_lo)) or 1.0
        lo, hi = q_lo - 0.3 * span, q_hi + 0.3 * span
        every = np.concatenate(list(vals.values()))
        if key != "mean" and every.min() >= 0:
            lo = 0.0
        entry = {"ylim": None, "reference": ref_name or "all methods", "clipped": {}}
        if float(every.max() - every.min()) > 2 * (hi - lo):
            entry["ylim"] = (lo, hi)
            for m, v in vals.items():
                n = int(((v < lo) | (v > hi)).sum())
                if n:
                    entry["clipped"][m] = {"n": n, "of": int(len(v)), "max_abs": float(np.abs(v).max())}
        out[key] = entry
    return out


def velocity_clip_text(limits: dict[str, dict]) -> str:
    """One sentence on what the velocity plot clips ('' when nothing is clipped)."""
    names = {"speed": "speed", "rel": "vent-subtracted speed", "mean": "mean velocity"}
    parts = []
    for key, e in limits.items():
        for m, c in e["clipped"].items():
            parts.append(f"{names.get(key, key)}: {m} {c['n']} of {c['of']} values (|value| up to "
                         f"{c['max_abs']:.3g} m/s)")
    if not parts:
        return ""
    refs = sorted({e["reference"] for e in limits.values() if e["clipped"]})
    return (f"The y axes follow the {' and '.join(refs)} values (2nd–98th percentile plus a margin); values "
            f"outside are clipped and marked ▲/▼ at the edge — " + "; ".join(parts) + ".")


def plot_velocity(tables: dict[str, Table], out: Path) -> Path | str:
    usable = {k: t for k, t in tables.items() if t is not None and len(t)}
    if not usable:
        return "no velocity file"
    panels = [p for p in VELOCITY_PANELS if any(t.any_finite(c) for t in usable.values() for c in p[1])]
    if not panels:
        return "the velocity files have no speed values"
    limits = velocity_limits(usable)
    fig = new_figure(10, 2.7 * len(panels) + 0.6)
    axes = fig.subplots(len(panels), 1, sharex=True, squeeze=False)[:, 0]
    colours = {"KLT": ("C0", "C9"), "CPD": ("C1", "C3")}
    xlabel = "time (s)"
    for ax, (key, cols, ylabel) in zip(axes, panels):
        lim = limits.get(key, {}).get("ylim")
        for method, t in usable.items():
            x, xlabel = time_axis(t)
            c1, c2 = colours.get(method, ("C2", "C4"))
            if key == "speed":
                lines = [(cols[0], "-", c1, f"{method} median", 1.0),
                         (cols[1], "--", c1, f"{method} 95th percentile", 0.7)]
            elif key == "rel":
                lines = [(cols[0], "-", c1, f"{method} median", 1.0)]
            else:
                lines = [(cols[0], "-", c1, f"{method} vx", 1.0), (cols[1], ":", c2, f"{method} vy", 1.0)]
            for col, style, colour, label, alpha in lines:
                y = t.num(col)
                if lim is not None:          # no strokes to values off the axes: those are marked
                    with np.errstate(invalid="ignore"):
                        shown = np.where((y >= lim[0]) & (y <= lim[1]), y, np.nan)
                    if not plot_line(ax, x, shown, style, color=colour, alpha=alpha, label=label):
                        ax.plot([], [], style, color=colour, alpha=alpha, label=label)
                else:
                    plot_line(ax, x, y, style, color=colour, alpha=alpha, label=label)
                if lim is not None:
                    for side, edge, marker in (("hi", lim[1], "^"), ("lo", lim[0], "v")):
                        out_ = np.isfinite(x) & np.isfinite(y) & ((y > edge) if side == "hi" else (y < edge))
                        if out_.any():
                            ax.plot(x[out_], np.full(int(out_.sum()), edge), marker, color=colour, ms=5,
                                    alpha=alpha, clip_on=False, zorder=5)
        if lim is not None:
            ax.set_ylim(*lim)
            clipped = limits[key]["clipped"]
            if clipped:
                ax.text(0.995, 0.97, "clipped (▲▼): " + ", ".join(
                    f"{m} {c['n']} of {c['of']}, |v| up to {c['max_abs']:.3g} m/s" for m, c in clipped.items()),
                    transform=ax.transAxes, ha="right", va="top", fontsize="small",
                    bbox=dict(boxstyle="round,pad=0.25", fc="#fff3e0", ec="#a06000", lw=0.8))
        finish_axes(ax, "", ylabel, legend=False)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize="small", loc="upper left", ncol=len(usable), framealpha=0.9)
    axes[-1].set_xlabel(xlabel)
    axes[0].set_title("Canopy surface velocities (" + " vs ".join(usable) + ")")
    return save_figure(fig, out)
