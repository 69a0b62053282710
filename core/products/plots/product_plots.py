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

import json
from pathlib import Path

import numpy as np

from .base import PLOTS_DIR, Plots, read_table, safe_name
from .area import plot_area, plot_area_error, plot_area_tilt
from .tilt import plot_tilt
from .velocity import plot_velocity
from .skirt import plot_skirt, plot_skirt_contours
from .profile import plot_profile
from .series import plot_generic, plot_series
from .vent import plot_vent


# file in products/ -> plot names it feeds (the known products; other CSVs get a generic plot)
KNOWN_FILES = ("area.csv", "tilt.csv", "velocity_klt.csv", "velocity_cpd.csv", "skirt.csv", "profile.csv",
               "profile_reference.csv")


def summary_axis(products_dir: Path):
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

    run("area", lambda out: missing("area.csv") if area is None else plot_area(area, out, truth_dir))
    run("area_error", lambda out: missing("area.csv") if area is None else
        "needs the take's truth (truth/area.csv)" if truth_dir is None else plot_area_error(area, out, truth_dir))
    run("tilt", lambda out: missing("tilt.csv") if tilt is None else plot_tilt(tilt, out, truth_dir))
    run("area_tilt", lambda out: "needs area.csv and tilt.csv" if area is None or tilt is None else
        plot_area_tilt(area, tilt, out))
    run("velocity", lambda out: "velocity_klt.csv and velocity_cpd.csv are missing"
        if all(v is None for v in vel.values()) else plot_velocity(vel, out))
    run("skirt_contours", lambda out: plot_skirt_contours(products_dir / "skirt", skirt, out,
                                                           summary_axis(products_dir)))
    run("skirt", lambda out: missing("skirt.csv") if skirt is None else plot_skirt(skirt, out))
    run("profile", lambda out: missing("profile.csv") if profile is None else plot_profile(profile, reference, out))
    series_dir = products_dir / "series"
    for path in sorted(series_dir.glob("*.csv")) if series_dir.is_dir() else []:
        table = read_table(path)
        run(f"series_{safe_name(path.stem)}", lambda out, t=table, n=path.stem:
            f"series/{n}.csv is unreadable" if t is None else plot_series(n, t, area, out))
    vent = read_table(tracks_dir / "vent.csv")
    run("vent_track", lambda out: missing("tracks/vent.csv") if vent is None else plot_vent(vent, out, truth_dir))
    for path in sorted(products_dir.glob("*.csv")) if products_dir.is_dir() else []:
        if path.name in KNOWN_FILES:
            continue
        table = read_table(path)
        run(f"other_{safe_name(path.stem)}", lambda out, t=table, p=path: f"{p.name} is unreadable" if t is None else
            plot_generic(t, out, p.stem.replace("_", " ")))
    return result
