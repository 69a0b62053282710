"""What every product plot shares: reading a product table, units from column names, the figure on
the Agg canvas (no pyplot: nothing leaks into a caller's pyplot state), lines without NaN gaps, saving."""
from __future__ import annotations

import csv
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
from matplotlib.figure import Figure  # noqa: E402


DPI = 100


PLOTS_DIR = "plots"


UNIT_SUFFIXES = (("_m2", "m²"), ("_m_s", "m/s"), ("_deg_s", "deg/s"), ("_rad_s", "rad/s"), ("_m", "m"),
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
        return np.array([cell_float(r.get(col)) for r in self.rows], float)

    def text(self, col: str) -> list[str]:
        return [str(r.get(col) or "").strip() for r in self.rows]

    def any_finite(self, col: str) -> bool:
        return bool(np.isfinite(self.num(col)).any())


def cell_float(value) -> float:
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
    for suffix, unit in UNIT_SUFFIXES:
        if c.endswith(suffix):
            return unit
    return "–"


def label_of(column: str) -> str:
    c = column
    for suffix, _ in UNIT_SUFFIXES:
        if c.lower().endswith(suffix):
            c = c[: -len(suffix)]
            break
    return f"{c.replace('_', ' ')} ({unit_of(column)})"


def time_axis(t: Table) -> tuple[np.ndarray, str]:
    """x values of a per-frame table: time_s when it has them, else the frame-set index."""
    x = t.num("time_s")
    if np.isfinite(x).any():
        return x, "time (s)"
    return t.num("frame"), "frame set (–)"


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


def plot_line(ax, x, y, *args, **kw) -> bool:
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


def truth_table(truth_dir: Path | None, name: str) -> Table | None:
    return read_table(Path(truth_dir) / name) if truth_dir else None


def break_wraps(x: np.ndarray, angle_deg: np.ndarray, period: float = 360.0) -> tuple[np.ndarray, np.ndarray]:
    """x and angle with a gap (angle NaN) inserted where the angle wraps (a jump over half a period),
    so that the line is not drawn across the plot at ±180 deg."""
    x, a = np.asarray(x, float), np.asarray(angle_deg, float)
    m = np.isfinite(x) & np.isfinite(a)
    x, a = x[m], a[m]
    order = np.argsort(x, kind="stable")
    x, a = x[order], a[order]
    jumps = np.nonzero(np.abs(np.diff(a)) > period / 2)[0] + 1
    return np.insert(x, jumps, 0.5 * (x[jumps - 1] + x[jumps])), np.insert(a, jumps, np.nan)


def join_tables(a: Table, b: Table, cols_a: list[str], cols_b: list[str]) -> dict[str, np.ndarray]:
    """Rows of a and b with the same frame: columns of both (NaN where b has no such frame)."""
    fa, fb = a.num("frame"), b.num("frame")
    index = {int(f): i for i, f in enumerate(fb) if np.isfinite(f)}
    pick = np.array([index.get(int(f), -1) if np.isfinite(f) else -1 for f in fa], int)
    out = {c: a.num(c) for c in cols_a}
    for c in cols_b:
        v = b.num(c)
        out[c] = np.where(pick >= 0, v[np.maximum(pick, 0)] if len(v) else np.nan, np.nan)
    return out


def safe_name(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", name) or "series"
