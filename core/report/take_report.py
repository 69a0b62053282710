"""The take report: one HTML page, TAKE/analysis/report.html, that a test engineer can send
a colleague.

    write_report(take_dir, *, make_plots=True) -> Path
    report_context(take_dir, *, make_plots=True) -> dict   (what the template is given)

Sections: take summary (cameras, resolution, frame rate, frames), time base (drops and sync
residuals per camera, from TimeBase.summary() as `take info` prints them), calibration
(intrinsics per camera; reprojection RMS and warnings when the calibration job's report.json
lies beside the calibration), reconstruction (run log, points and reprojection error per
frame set, failures, pose correction), vent tracking (vent_summary.json), every data product
(products/: a short table of its key figures with units, its failures grouped by reason, and
its plot(s)), accuracy against truth and notes.

Accuracy against truth: per product a table from products_summary.json "truth" (area per
frame / smoothed / hull, and the tight boundary from truth/area.csv; tilt; velocity per method;
skirt diameter), the per-frame area error plot, and a pass/fail badge for each figure the
issue sets a target for (area within AREA_TARGET_PERCENT = 2 % in every frame after
inflation, tilt within TILT_TARGET_DEG = 0.2 deg), computed from the numbers by
target_verdict(); then the vent track against a synthetic take's truth, drop recovery and the
pose correction against the known drift.

Every input is optional: a section whose input is missing says "not run" and gives the
command that makes it; one that cannot be read says why. Nothing from a file reaches the page
unescaped (Jinja2 autoescape). Images are linked by relative path (products/plots/*.png,
report_files/*.png), so the page stays light and renders when opened from disk beside them.
"""
from __future__ import annotations

import datetime as _dt
import tomllib
from dataclasses import dataclass
from pathlib import Path

from ..footage.take_paths import TakePaths
from .context import ReportContext
from .format import build_section
from .products import products_section
from .sections import calibration_section, reconstruction_section, take_section, timebase_section, vent_section
from .truth import truth_section
from ..options import JobOptions

TEMPLATE = Path(__file__).with_name("report_template.html.j2")


# ---- the page ---------------------------------------------------------------------------------
def _version() -> str:
    try:
        return tomllib.loads((Path(__file__).resolve().parents[2] / "blender_manifest.toml").read_text())["version"]
    except Exception:
        return "unknown"


def report_context(take_dir: str | Path, *, make_plots: bool = True) -> dict:
    """Everything the report shows, as plain data (strings and lists) for the template.
    make_plots: redraw the product plots and the reconstruction plot first."""
    from ..footage.take import load_take

    take_dir = Path(take_dir)
    ctx = ReportContext(take_dir)
    ctx.make_plots = make_plots
    try:
        ctx.take = load_take(take_dir)
        ctx.root = ctx.take.root
        ctx.analysis = ctx.take.analysis_dir
    except Exception as e:
        ctx.take_error = f"the take cannot be loaded: {e}"
        ctx.note("take", ctx.take_error)
    if ctx.take is not None:
        try:
            _ = ctx.take.time_base
            ctx._tb_ok = True
        except Exception as e:
            ctx.note("time base", f"the time base cannot be built: {e}")
    if make_plots and (ctx.paths.products).is_dir():
        from ..products.plots.product_plots import plot_products

        try:
            ctx.plots = plot_products(ctx.paths.products, tracks_dir=ctx.paths.tracks,
                                      truth_dir=ctx.truth_dir)
        except Exception as e:
            ctx.note("plots", f"the product plots could not be drawn: {type(e).__name__}: {e}")
    elif make_plots and (ctx.paths.tracks / "vent.csv").is_file():
        # no products yet, but a vent track: its plot goes where the products' plots will go
        from ..products.plots.base import Plots, read_table
        from ..products.plots.vent import plot_vent

        ctx.plots = Plots()
        try:
            got = plot_vent(read_table(ctx.paths.tracks / "vent.csv"),
                             ctx.paths.products / "plots" / "vent_track.png", ctx.truth_dir)
            ctx.plots.add("vent_track", got if isinstance(got, Path) else None,
                          None if isinstance(got, Path) else got)
        except Exception as e:
            ctx.note("plots", f"the vent track plot could not be drawn: {e}")
    sections = [
        build_section("Take", "take", take_section, ctx),
        build_section("Time base", "timebase", timebase_section, ctx),
        build_section("Calibration", "calibration", calibration_section, ctx),
        build_section("Reconstruction", "reconstruction", reconstruction_section, ctx),
        build_section("Vent tracking", "vent", vent_section, ctx),
        build_section("Data products", "products", products_section, ctx),
        build_section("Accuracy against truth", "truth", truth_section, ctx),
    ]
    if ctx.plots is not None:
        for name, why in ctx.plots.skipped.items():
            if not why.endswith("is missing") and not why.startswith("needs "):
                ctx.note("plots", f"{name} not drawn: {why}")
    name = ctx.take.name if ctx.take is not None else ctx.root.name
    return {"take_name": name, "take_dir": str(ctx.root), "written": _dt.datetime.now().astimezone()
            .isoformat(timespec="seconds"), "version": _version(), "sections": sections, "notes": ctx.notes,
            "products_command": ctx.cmd("bin/chutescope products TAKE")}


def render_report(context: dict) -> str:
    import jinja2

    env = jinja2.Environment(autoescape=True, undefined=jinja2.ChainableUndefined, trim_blocks=True,
                             lstrip_blocks=True)
    return env.from_string(TEMPLATE.read_text(encoding="utf-8")).render(**context)


def write_report(take_dir: str | Path, *, make_plots: bool = True) -> Path:
    """Write TAKE/analysis/report.html (and the plots it shows, unless make_plots is False);
    returns its path. Missing inputs give "not run" sections, never an exception."""
    from ..footage.take import write_atomic

    context = report_context(take_dir, make_plots=make_plots)
    html = render_report(context)
    root = Path(context["take_dir"])
    out = TakePaths.of(root).report
    out.parent.mkdir(parents=True, exist_ok=True)
    write_atomic(out, html)
    return out


@dataclass
class Config(JobOptions):
    """The job catalogue's options (core.jobs)."""
    what = "report"
    make_plots: bool = True


def run(take, config: Config | None = None, progress=None) -> dict:
    config = config or Config()
    return {"report": str(write_report(take.root, make_plots=config.make_plots))}
