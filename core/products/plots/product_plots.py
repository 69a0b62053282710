"""PNG plots of the take's data products (TAKE/analysis/products/) for the take report.

    plot_products(products_dir, *, tracks_dir=None, truth_dir=None) -> Plots (a list of PNG paths)
    plot_reconstruction_stats(clouds_dir, out_png) -> Path | None
    reconstruction_stats(clouds_dir) -> list of per-frame dicts (also used by the report)

Every plot is drawn on a `matplotlib.figure.Figure` rendered by the Agg canvas (no pyplot, so
nothing leaks into a caller's pyplot state) and written to `products_dir/plots/NAME.png`:

    area.png            projected area vs time: bias-corrected estimate with its ±1σ band,
                        the smoothed area, convex-hull and tight-boundary areas, the truth
                        when given; σ below
    area_error.png      per-frame and smoothed area error against a synthetic take's truth
                        (per cent), with the ±2 % target band (only with truth_dir)
    tilt.png            canopy tilt and azimuth vs time
    area_tilt.png       area and tilt on twin axes over time, and area vs tilt (paper Fig 11)
    velocity.png        median / 95th-percentile surface speed, raw and vent-subtracted, and
                        the mean in-plane velocity, KLT vs CPD
    skirt_contours.png  skirt contours projected on the plane normal to the canopy axis,
                        coloured by time (paper Fig 17)
    skirt.png           skirt diameter, height and contour RMS vs time
    profile.png         the canopy profile density, z vs r, with the reference profile as
                        markers (paper Figs 19-20)
    series_NAME.png     normalized area and the user series NAME vs time (paper Fig 15)
    vent_track.png      vent track components, raw vs distance-smoothed (tracks/vent.csv)
    other_NAME.png      any other per-frame CSV in products/ (e.g. of later jobs): each
                        numeric column vs time, units read from the column name's suffix

A plot whose input is missing or has no valid row is skipped, and `Plots.skipped[name]` says
why; NaN or empty cells are left out of the lines, never drawn as zeros.
"""
from __future__ import annotations

import csv
import json
import math
import re
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

import matplotlib

if "matplotlib.pyplot" not in sys.modules:     # never switch the backend under a caller's pyplot
    matplotlib.use("Agg")
from matplotlib.backends.backend_agg import FigureCanvasAgg  # noqa: E402
from matplotlib.cm import ScalarMappable  # noqa: E402
from matplotlib.colors import Normalize  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402

DPI = 100
PLOTS_DIR = "plots"
# file in products/ -> plot names it feeds (the known products; other CSVs get a generic plot)
KNOWN_FILES = ("area.csv", "tilt.csv", "velocity_klt.csv", "velocity_cpd.csv", "skirt.csv", "profile.csv",
               "profile_reference.csv")
_UNIT_SUFFIXES = (("_m2", "m²"), ("_m_s", "m/s"), ("_deg_s", "deg/s"), ("_rad_s", "rad/s"), ("_m", "m"),
                  ("_s", "s"), ("_deg", "deg"), ("_rad", "rad"), ("_px", "px"), ("_hz", "Hz"), ("_kn", "kN"),
                  ("_n", "N"), ("_pa", "Pa"), ("_kg", "kg"))


class Plots(list):
    """The PNG files written (a list of Paths), with `written` (plot name -> path) and
    `skipped` (plot name -> why it was not drawn)."""

    def __init__(self):
        super().__init__()
        self.written: dict[str, Path] = {}
        self.skipped: dict[str, str] = {}

    def add(self, name: str, path: Path | None, why: str = "no data") -> None:
        if path is not None:
            self.append(path)
            self.written[name] = path
        else:
            self.skipped[name] = why


# ---- reading ------------------------------------------------------------------------------
@dataclass
class Table:
    """A CSV with a header row; empty or non-numeric cells read as NaN in `num`."""

    path: Path
    columns: list[str]
    rows: list[dict]

    def __len__(self) -> int:
        return len(self.rows)

    def has(self, col: str) -> bool:
        return col in self.columns

    def num(self, col: str) -> np.ndarray:
        if col not in self.columns:
            return np.full(len(self.rows), np.nan)
        return np.array([_float(r.get(col)) for r in self.rows], float)

    def text(self, col: str) -> list[str]:
        return [str(r.get(col) or "").strip() for r in self.rows]

    def any_finite(self, col: str) -> bool:
        return bool(np.isfinite(self.num(col)).any())


def _float(value) -> float:
    if value is None:
        return math.nan
    try:
        v = float(str(value).strip())
    except ValueError:
        return math.nan
    return v if math.isfinite(v) else math.nan


def read_table(path: str | Path) -> Table | None:
    """The CSV at path, or None when it does not exist or cannot be read as CSV."""
    path = Path(path)
    if not path.is_file():
        return None
    try:
        with open(path, newline="", encoding="utf-8", errors="replace") as f:
            reader = csv.DictReader(row for row in f if row.strip() and not row.lstrip().startswith("#"))
            rows = list(reader)
            columns = [c.strip() for c in (reader.fieldnames or [])]
    except (OSError, csv.Error):
        return None
    rows = [{(k or "").strip(): v for k, v in r.items()} for r in rows]
    return Table(path, columns, rows)


def unit_of(column: str) -> str:
    """The unit a column name's suffix gives ('area_m2' -> 'm²'); '–' when it gives none."""
    c = column.lower()
    for suffix, unit in _UNIT_SUFFIXES:
        if c.endswith(suffix):
            return unit
    return "–"


def label_of(column: str) -> str:
    c = column
    for suffix, _ in _UNIT_SUFFIXES:
        if c.lower().endswith(suffix):
            c = c[: -len(suffix)]
            break
    return f"{c.replace('_', ' ')} ({unit_of(column)})"


def _time_axis(t: Table) -> tuple[np.ndarray, str]:
    """x values of a per-frame table: time_s when it has them, else the frame-set index."""
    x = t.num("time_s")
    if np.isfinite(x).any():
        return x, "time (s)"
    return t.num("frame"), "frame set (–)"


# ---- figure helpers ---------------------------------------------------------------------
def new_figure(w: float, h: float) -> Figure:
    fig = Figure(figsize=(w, h), dpi=DPI, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def save_figure(fig: Figure, path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.stem}.partial.png")
    fig.savefig(tmp, dpi=DPI, format="png")
    tmp.replace(path)
    return path


def _line(ax, x, y, *args, **kw) -> bool:
    """Plot y over x where both are finite (gaps stay gaps); False when nothing was drawn."""
    x, y = np.asarray(x, float), np.asarray(y, float)
    m = np.isfinite(x) & np.isfinite(y)
    if not m.any():
        return False
    yy = np.where(m, y, np.nan)
    order = np.argsort(np.where(np.isfinite(x), x, np.inf), kind="stable")
    ax.plot(x[order], yy[order], *args, **kw)
    if m.sum() == 1:                       # a single point would be an invisible line
        kw2 = {k: v for k, v in kw.items() if k in ("color", "label")}
        kw2.pop("label", None)
        ax.plot(x[m], y[m], "o", **kw2)
    return True


def finish_axes(ax, xlabel: str, ylabel: str, legend: bool = True) -> None:
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.grid(True, alpha=0.3)
    if legend and ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize="small", loc="best")


def _truth_table(truth_dir: Path | None, name: str) -> Table | None:
    return read_table(Path(truth_dir) / name) if truth_dir else None


# ---- the plots ----------------------------------------------------------------------------
def _plot_area(area: Table, out: Path, truth_dir: Path | None) -> Path | str:
    x, xlabel = _time_axis(area)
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
    _line(ax, x, a, "-", color="C0", lw=1.3, label="area (bias-corrected, per frame)")
    _line(ax, x, area.num("area_smooth_m2"), "-", color="C3", lw=2.0, label="area, smoothed in time")
    _line(ax, x, area.num("area_silhouette_m2"), "-", color="C5", lw=1.3, label="area from the silhouettes")
    _line(ax, x, hull, "--", color="C1", lw=1.1, label="convex hull")
    _line(ax, x, tight, ":", color="C2", lw=1.4, label="tight boundary")
    truth = _truth_table(truth_dir, "area.csv")
    if truth is not None and truth.any_finite("area_m2"):
        tx, _ = _time_axis(truth)
        lo, hi = np.nanmin(x), np.nanmax(x)
        keep = (tx >= lo - 1e-9) & (tx <= hi + 1e-9)
        _line(ax, tx[keep], truth.num("area_m2")[keep], "-", color="k", lw=1.0, alpha=0.85, label="truth")
    status = area.text("status")
    bad = np.array([s not in ("", "ok") for s in status]) & np.isfinite(x)
    if bad.any():
        y_bad = np.where(np.isfinite(a), a, np.nanmedian(a) if np.isfinite(a).any() else np.nanmedian(hull))
        ax.plot(x[bad], y_bad[bad], "x", color="C3", ms=6, label=f"status not ok ({int(bad.sum())})")
    finish_axes(ax, "" if ax_s is not None else xlabel, "projected area (m²)")
    ax.set_title("Projected area")
    if ax_s is not None:
        _line(ax_s, x, sig, "-", color="C0", label="σ (analytic)")
        _line(ax_s, x, sig_mc, "--", color="C4", label="σ (Monte Carlo)")
        finish_axes(ax_s, xlabel, "σ (m²)")
    return save_figure(fig, out)


AREA_TARGET_PERCENT = 2.0      # the issue's target: the area within 2 % of the truth in every frame


def area_errors(area: Table, truth_dir: Path | None) -> dict | None:
    """Per-frame error of the area products against a synthetic take's truth/area.csv, in per
    cent of the true area: {"frame", "time_s", "estimate", "smoothed", "silhouette", "hull", "tight"} (arrays
    over area.csv's rows; NaN where a frame has no value or no true area). Each frame set is
    matched to the truth sample nearest its time (as core/synth/products_truth.py matches slot
    round(time_s * fps)); None when there is no truth."""
    truth = _truth_table(truth_dir, "area.csv")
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


def _plot_area_error(area: Table, out: Path, truth_dir: Path | None) -> Path | str:
    e = area_errors(area, truth_dir)
    if e is None:
        return "needs the take's truth (truth/area.csv)"
    if not (np.isfinite(e["estimate"]).any() or np.isfinite(e["smoothed"]).any()):
        return "no frame has both an area and a true area"
    x, xlabel = _time_axis(area)
    fig = new_figure(12, 3.3)
    ax = fig.subplots()
    lim = AREA_TARGET_PERCENT
    ax.axhspan(-lim, lim, color="C2", alpha=0.12, lw=0, label=f"target ±{lim:g} %")
    ax.axhline(0, color="0.4", lw=0.8)
    _line(ax, x, e["estimate"], ".-", color="C0", lw=0.8, ms=4, alpha=0.85, label="per frame (bias-corrected)")
    _line(ax, x, e["smoothed"], "-", color="C3", lw=2.0, label="smoothed in time")
    _line(ax, x, e["silhouette"], "-", color="C5", lw=1.3, label="from the silhouettes")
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


def _plot_tilt(tilt: Table, out: Path, truth_dir: Path | None) -> Path | str:
    x, xlabel = _time_axis(tilt)
    if not tilt.any_finite("tilt_deg") or not np.isfinite(x).any():
        return "tilt.csv has no row with a tilt"
    fig = new_figure(10, 5)
    ax, ax2 = fig.subplots(2, 1, sharex=True)
    _line(ax, x, tilt.num("tilt_deg"), "-", color="C0", label="tilt")
    truth = _truth_table(truth_dir, "motion.csv")
    if truth is not None and truth.any_finite("tilt_deg"):
        tx, _ = _time_axis(truth)
        keep = (tx >= np.nanmin(x) - 1e-9) & (tx <= np.nanmax(x) + 1e-9)
        _line(ax, tx[keep], truth.num("tilt_deg")[keep], "--", color="k", lw=0.9, alpha=0.8, label="truth")
    finish_axes(ax, "", "tilt (deg)")
    ax.set_title("Canopy tilt")
    if not _line(ax2, *_break_wraps(x, tilt.num("azimuth_deg")), ".-", color="C1", ms=3, label="azimuth"):
        ax2.text(0.5, 0.5, "no azimuth values", transform=ax2.transAxes, ha="center", va="center")
    ax2.set_ylim(-185, 185)
    ax2.set_yticks([-180, -90, 0, 90, 180])
    finish_axes(ax2, xlabel, "azimuth (deg)")
    return save_figure(fig, out)


def _break_wraps(x: np.ndarray, angle_deg: np.ndarray, period: float = 360.0) -> tuple[np.ndarray, np.ndarray]:
    """x and angle with a gap (angle NaN) inserted where the angle wraps (a jump over half a period),
    so that the line is not drawn across the plot at ±180 deg."""
    x, a = np.asarray(x, float), np.asarray(angle_deg, float)
    m = np.isfinite(x) & np.isfinite(a)
    x, a = x[m], a[m]
    order = np.argsort(x, kind="stable")
    x, a = x[order], a[order]
    jumps = np.nonzero(np.abs(np.diff(a)) > period / 2)[0] + 1
    return np.insert(x, jumps, 0.5 * (x[jumps - 1] + x[jumps])), np.insert(a, jumps, np.nan)


def _join(a: Table, b: Table, cols_a: list[str], cols_b: list[str]) -> dict[str, np.ndarray]:
    """Rows of a and b with the same frame: columns of both (NaN where b has no such frame)."""
    fa, fb = a.num("frame"), b.num("frame")
    index = {int(f): i for i, f in enumerate(fb) if np.isfinite(f)}
    pick = np.array([index.get(int(f), -1) if np.isfinite(f) else -1 for f in fa], int)
    out = {c: a.num(c) for c in cols_a}
    for c in cols_b:
        v = b.num(c)
        out[c] = np.where(pick >= 0, v[np.maximum(pick, 0)] if len(v) else np.nan, np.nan)
    return out


def _plot_area_tilt(area: Table, tilt: Table, out: Path) -> Path | str:
    j = _join(area, tilt, ["time_s", "frame", "area_m2"], ["tilt_deg"])
    x = j["time_s"] if np.isfinite(j["time_s"]).any() else j["frame"]
    xlabel = "time (s)" if np.isfinite(j["time_s"]).any() else "frame set (–)"
    both = np.isfinite(x) & np.isfinite(j["area_m2"]) & np.isfinite(j["tilt_deg"])
    if not both.any():
        return "no frame has both an area and a tilt"
    fig = new_figure(12, 4.4)
    ax, ax_sc = fig.subplots(1, 2, width_ratios=[1.6, 1])
    _line(ax, x, j["area_m2"], "-", color="C0", label="area")
    ax.set_ylabel("projected area (m²)", color="C0")
    ax.tick_params(axis="y", colors="C0")
    ax.set_xlabel(xlabel)
    ax.grid(True, alpha=0.3)
    tw = ax.twinx()
    _line(tw, x, j["tilt_deg"], "-", color="C3", label="tilt")
    tw.set_ylabel("tilt (deg)", color="C3")
    tw.tick_params(axis="y", colors="C3")
    ax.set_title("Area and tilt over time")
    norm = Normalize(float(np.nanmin(x[both])), float(np.nanmax(x[both])) or 1.0)
    sc = ax_sc.scatter(j["tilt_deg"][both], j["area_m2"][both], c=x[both], cmap="viridis", norm=norm, s=14)
    fig.colorbar(sc, ax=ax_sc, label=xlabel)
    finish_axes(ax_sc, "tilt (deg)", "projected area (m²)", legend=False)
    ax_sc.set_title("Area vs tilt")
    return save_figure(fig, out)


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


def _plot_velocity(tables: dict[str, Table], out: Path) -> Path | str:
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
            x, xlabel = _time_axis(t)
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
                    if not _line(ax, x, shown, style, color=colour, alpha=alpha, label=label):
                        ax.plot([], [], style, color=colour, alpha=alpha, label=label)
                else:
                    _line(ax, x, y, style, color=colour, alpha=alpha, label=label)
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


def _contour_files(skirt_dir: Path) -> list[tuple[int, Path]]:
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


def _plot_skirt_contours(skirt_dir: Path, skirt: Table | None, out: Path, axis=None) -> Path | str:
    files = _contour_files(skirt_dir)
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


def _plot_skirt(skirt: Table, out: Path) -> Path | str:
    x, xlabel = _time_axis(skirt)
    if not (skirt.any_finite("diameter_m") or skirt.any_finite("mean_radius_m")) or not np.isfinite(x).any():
        return "skirt.csv has no row with a diameter"
    lower = [(c, label, colour) for c, label, colour in
             (("height_m", "skirt height (m)", "C2"), ("rms_m", "contour RMS (m)", "C4")) if skirt.any_finite(c)]
    fig = new_figure(10, 3.2 + 2.0 * len(lower))
    axes = fig.subplots(1 + len(lower), 1, sharex=True, squeeze=False, height_ratios=[1.6] + [1] * len(lower))[:, 0]
    ax = axes[0]
    _line(ax, x, skirt.num("diameter_m"), "-", color="C0", label="diameter")
    _line(ax, x, 2 * skirt.num("mean_radius_m"), "--", color="C1", label="2 × mean radius")
    finish_axes(ax, "", "skirt diameter (m)")
    ax.set_title("Skirt")
    for a, (c, label, colour) in zip(axes[1:], lower):
        _line(a, x, skirt.num(c), "-", color=colour)
        finish_axes(a, "", label, legend=False)
    axes[-1].set_xlabel(xlabel)
    return save_figure(fig, out)


def _plot_profile(profile: Table, reference: Table | None, out: Path) -> Path | str:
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


def _plot_series(name: str, series: Table, area: Table | None, out: Path) -> Path | str:
    t, v = series.num("time_s"), series.num("value")
    m = np.isfinite(t) & np.isfinite(v)
    if not m.any():
        return f"series/{name}.csv has no finite (time_s, value) row"
    fig = new_figure(10, 4.2)
    ax = fig.subplots()
    vmax = float(np.nanmax(np.abs(v[m]))) or 1.0
    _line(ax, t, v / vmax, "-", color="C1", label=f"{name} (max {vmax:.4g})")
    if area is not None and area.any_finite("area_m2"):
        x, _ = _time_axis(area)
        a = area.num("area_m2")
        amax = float(np.nanmax(a))
        _line(ax, x, a / amax, "-", color="C0", label=f"projected area (max {amax:.4g} m²)")
    finish_axes(ax, "time (s)", "normalized by maximum (–)")
    ax.set_title(f"Normalized area and {name}")
    return save_figure(fig, out)


def plot_vent(vent: Table, out: Path, truth_dir: Path | None) -> Path | str:
    x, xlabel = _time_axis(vent)
    comps = [c for c in ("x", "y", "z") if vent.any_finite(c) or vent.any_finite(f"{c}_smooth")]
    if not comps or not np.isfinite(x).any():
        return "tracks/vent.csv has no triangulated point"
    truth = _truth_table(truth_dir, "vent.csv")
    fig = new_figure(10, 2.3 * len(comps) + 0.7)
    axes = fig.subplots(len(comps), 1, sharex=True, squeeze=False)[:, 0]
    for i, (ax, c) in enumerate(zip(axes, comps)):
        _line(ax, x, vent.num(c), ".", color="C0", ms=3, alpha=0.7, label="raw")
        _line(ax, x, vent.num(f"{c}_smooth"), "-", color="C3", lw=1.3, label="distance-smoothed")
        if truth is not None and truth.any_finite(c):
            tx, _ = _time_axis(truth)
            keep = (tx >= np.nanmin(x) - 1e-9) & (tx <= np.nanmax(x) + 1e-9)
            _line(ax, tx[keep], truth.num(c)[keep], "-", color="k", lw=0.8, alpha=0.8, label="truth")
        finish_axes(ax, "", f"vent {c} (m)", legend=i == 0)
    axes[-1].set_xlabel(xlabel)
    axes[0].set_title("Vent track, world frame (camera 1)")
    return save_figure(fig, out)


def _plot_generic(t: Table, out: Path, title: str) -> Path | str:
    x, xlabel = _time_axis(t)
    if not np.isfinite(x).any():
        return f"{t.path.name} has neither time_s nor frame values"
    skip = {"frame", "time_s", "status"}
    cols = [c for c in t.columns if c not in skip and t.any_finite(c)][:6]
    if not cols:
        return f"{t.path.name} has no numeric column"
    fig = new_figure(10, 2.1 * len(cols) + 0.7)
    axes = fig.subplots(len(cols), 1, sharex=True, squeeze=False)[:, 0]
    for i, (ax, c) in enumerate(zip(axes, cols)):
        _line(ax, x, t.num(c), ".-", color=f"C{i % 10}", ms=3, lw=1)
        finish_axes(ax, "", label_of(c), legend=False)
    axes[-1].set_xlabel(xlabel)
    axes[0].set_title(title)
    return save_figure(fig, out)


def _summary_axis(products_dir: Path):
    try:
        s = json.loads((products_dir / "products_summary.json").read_text())
        axis = s.get("products", {}).get("skirt", {}).get("axis")
        return None if axis is None else np.asarray(axis, float).reshape(3)
    except (OSError, ValueError, AttributeError, TypeError):
        return None


def plot_products(products_dir: str | Path, *, tracks_dir: str | Path | None = None,
                  truth_dir: str | Path | None = None) -> Plots:
    """Draw every product present in products_dir into products_dir/plots/ (see the module
    doc). tracks_dir: TAKE/analysis/tracks (default: beside products_dir) for the vent track;
    truth_dir: a synthetic take's truth/ to overlay the true area and tilt. Returns the
    files written, with `.skipped` saying why each other plot was not drawn."""
    products_dir = Path(products_dir)
    plots_dir = products_dir / PLOTS_DIR
    tracks_dir = Path(tracks_dir) if tracks_dir is not None else products_dir.parent / "tracks"
    truth_dir = Path(truth_dir) if truth_dir is not None else None
    result = Plots()

    def run(name: str, make) -> None:
        """Draw plot `name` into plots/NAME.png with make(out) -> Path | reason; a plot not
        drawn this time has its old PNG removed, so no page shows data that is gone."""
        out = plots_dir / f"{name}.png"
        try:
            got = make(out)
        except Exception as e:     # a malformed file must not cost the other plots
            got = f"could not be drawn: {type(e).__name__}: {e}"
        if isinstance(got, Path):
            result.add(name, got)
        else:
            out.unlink(missing_ok=True)
            result.add(name, None, got)

    def missing(file: str) -> str:
        return f"{file} is missing"

    area, tilt = read_table(products_dir / "area.csv"), read_table(products_dir / "tilt.csv")
    skirt = read_table(products_dir / "skirt.csv")
    vel = {"KLT": read_table(products_dir / "velocity_klt.csv"), "CPD": read_table(products_dir / "velocity_cpd.csv")}
    profile, reference = read_table(products_dir / "profile.csv"), read_table(products_dir / "profile_reference.csv")

    run("area", lambda out: missing("area.csv") if area is None else _plot_area(area, out, truth_dir))
    run("area_error", lambda out: missing("area.csv") if area is None else
        "needs the take's truth (truth/area.csv)" if truth_dir is None else _plot_area_error(area, out, truth_dir))
    run("tilt", lambda out: missing("tilt.csv") if tilt is None else _plot_tilt(tilt, out, truth_dir))
    run("area_tilt", lambda out: "needs area.csv and tilt.csv" if area is None or tilt is None else
        _plot_area_tilt(area, tilt, out))
    run("velocity", lambda out: "velocity_klt.csv and velocity_cpd.csv are missing"
        if all(v is None for v in vel.values()) else _plot_velocity(vel, out))
    run("skirt_contours", lambda out: _plot_skirt_contours(products_dir / "skirt", skirt, out,
                                                           _summary_axis(products_dir)))
    run("skirt", lambda out: missing("skirt.csv") if skirt is None else _plot_skirt(skirt, out))
    run("profile", lambda out: missing("profile.csv") if profile is None else _plot_profile(profile, reference, out))
    series_dir = products_dir / "series"
    for path in sorted(series_dir.glob("*.csv")) if series_dir.is_dir() else []:
        table = read_table(path)
        run(f"series_{safe_name(path.stem)}", lambda out, t=table, n=path.stem:
            f"series/{n}.csv is unreadable" if t is None else _plot_series(n, t, area, out))
    vent = read_table(tracks_dir / "vent.csv")
    run("vent_track", lambda out: missing("tracks/vent.csv") if vent is None else plot_vent(vent, out, truth_dir))
    for path in sorted(products_dir.glob("*.csv")) if products_dir.is_dir() else []:
        if path.name in KNOWN_FILES:
            continue
        table = read_table(path)
        run(f"other_{safe_name(path.stem)}", lambda out, t=table, p=path: f"{p.name} is unreadable" if t is None else
            _plot_generic(t, out, p.stem.replace("_", " ")))
    return result


def safe_name(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", name) or "series"


# ---- reconstruction statistics ---------------------------------------------------------------
def reconstruction_stats(clouds_dir: str | Path) -> list[dict]:
    """Per frame set on disk (finished or failed), in frame order: frame, time_s, status
    ('ok' or the failure reason), points kept per kind, median reprojection error per kind,
    cameras used, and the meta's counts."""
    from ...reconstruction.cloud_store import failed_file, failed_frames, finished_frames, frame_file, read_failure, read_frame_clouds

    d = Path(clouds_dir)
    out = []
    for k in finished_frames(d):
        try:
            fc = read_frame_clouds(frame_file(d, k))
        except Exception as e:
            out.append({"frame": k, "time_s": None, "status": f"unreadable: {e}"})
            continue
        meta = fc.meta
        row = {"frame": k, "time_s": meta.get("time_s"), "status": "ok",
               "cameras_used": meta.get("cameras_used") or [], "n_tracks": meta.get("n_tracks"),
               "n_features": meta.get("n_features") or {}, "n_matches": meta.get("n_matches") or {}}
        for kind in ("pairwise", "triplet"):
            c = fc.clouds[kind]
            row[f"{kind}_points"] = len(c)
            row[f"{kind}_reproj_px"] = float(np.median(c.reproj_px)) if len(c) else None
            row[f"{kind}_triangulated"] = (meta.get(kind) or {}).get("triangulated")
        out.append(row)
    done = {r["frame"] for r in out}
    for k in failed_frames(d):
        if k in done:
            continue
        try:
            reason = str(read_failure(failed_file(d, k)).get("reason", "failed"))
        except Exception as e:
            reason = f"failed (record unreadable: {e})"
        out.append({"frame": k, "time_s": None, "status": reason})
    return sorted(out, key=lambda r: r["frame"])


def plot_reconstruction_stats(clouds_dir: str | Path, out_png: str | Path, stats: list[dict] | None = None) \
        -> Path | None:
    """Points per frame set (pairwise and triplet clouds) and their median reprojection
    error, failed frame sets marked; None (nothing written) when there is no cloud."""
    stats = reconstruction_stats(clouds_dir) if stats is None else stats
    ok = [r for r in stats if r.get("status") == "ok"]
    if not ok:
        return None
    use_time = all(r.get("time_s") is not None for r in ok)
    xs = lambda rows: np.array([r["time_s"] if use_time else r["frame"] for r in rows], float)  # noqa: E731
    x = xs(ok)
    fig = new_figure(10, 5.4)
    ax, ax2 = fig.subplots(2, 1, sharex=True)
    for kind, colour in (("pairwise", "C0"), ("triplet", "C1")):
        _line(ax, x, [r[f"{kind}_points"] for r in ok], ".-", color=colour, ms=3, label=f"{kind} cloud")
        _line(ax2, x, [np.nan if r[f"{kind}_reproj_px"] is None else r[f"{kind}_reproj_px"] for r in ok], ".-",
              color=colour, ms=3, label=f"{kind} cloud")
    failed = [r for r in stats if r.get("status") != "ok"]
    if failed:
        if use_time:     # failed frames have no time: place them between their neighbours' times
            f_ok = np.array([r["frame"] for r in ok], float)
            fx = np.interp([r["frame"] for r in failed], f_ok, x)
        else:
            fx = np.array([r["frame"] for r in failed], float)
        ax.plot(fx, np.zeros(len(fx)), "v", color="C3", ms=7, label=f"failed ({len(failed)})")
    finish_axes(ax, "", "points kept (–)")
    ax.set_ylim(bottom=0)
    ax.set_title("Reconstruction per frame set")
    finish_axes(ax2, "time (s)" if use_time else "frame set (–)", "median reprojection (px)")
    ax2.set_ylim(bottom=0)
    return save_figure(fig, Path(out_png))
