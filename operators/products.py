"""Data products: Compute Products (core.products.products_job on the take's clouds and vent track,
then the import below), Import Products (the per-frame products on disk keyed as custom
properties of the empty "ChuteScope Products", the skirt contours as animated curves), Open
Report (TAKE/analysis/report.html in the web browser), and the series list's add/remove."""
from pathlib import Path

import bpy

from ..addon.job_operator import JobProgress, ModalJobOperator, TakeOperator, error_text, fail, job_failed
from ..addon.jobs import Job
from ..addon.take_cache import scene_take
from ..core.errors import ChuteScopeError, InputError
from ..core.jobs import run_job_at

REPORT_FILE = "report.html"   # core/report/context.py REPORT_FILE, under TAKE/analysis/


def import_products(operator, context, take) -> set:
    """Key the products of TAKE/analysis/products and build the skirt curves
    (addon.product_keys.import_take_products), reported."""
    from ..addon.product_keys import import_take_products

    state = context.scene.chutescope_products
    try:
        done = import_take_products(context.scene, take, trailing_frames=state.skirt_trailing_frames,
                                    line_radius=state.skirt_line_radius)
    except ChuteScopeError as exc:
        return fail(operator, state, str(exc))
    except Exception as exc:  # never a traceback pop-up: report and keep Blender running
        return fail(operator, state, error_text(exc), "Import Products failed: ")
    report = take.paths.report
    state.report_path = str(report) if report.is_file() else ""
    state.status, state.message = "done", "Imported " + "; ".join(done)
    operator.report({"INFO"}, state.message)
    return {"FINISHED"}


def products_config(state) -> dict:
    """The panel's options as ProductsConfig fields (automatic ones left out). Raises
    InputError for a series entry without a name or a file."""
    config = {"velocity": bool(state.velocity), "report": bool(state.report)}
    if state.use_pivot:
        config["pivot"] = [float(v) for v in state.pivot]
    if state.reference_profile.strip():
        config["reference_profile"] = bpy.path.abspath(state.reference_profile.strip())
    series = {}
    for i, item in enumerate(state.series, start=1):
        name, path = item.name.strip(), item.path.strip()
        if not name and not path:
            continue
        if not name or not path:
            raise InputError(f"series {i}: give both a name and a file (name {name!r}, file {path!r})",
                             fix="fill in the series row or remove it")
        if name in series:
            raise InputError(f"series name {name!r} is given twice", fix="name each series once")
        series[name] = bpy.path.abspath(path)
    if series:
        config["series"] = series
    return config


class CHUTESCOPE_OT_run_products(TakeOperator, ModalJobOperator, bpy.types.Operator):
    """Compute the data products (projected area, tilt, velocities, skirt contours, profile, report)
    from the take's point clouds and vent track, and show them"""

    bl_idname = "chutescope.run_products"
    bl_label = "Compute Products"
    bl_options = {"REGISTER"}
    job_label = "computing the products"

    job_step = "chutescope_products"

    def execute(self, context):
        state = context.scene.chutescope_products
        try:
            take = scene_take(context.scene)
            config = products_config(state)
        except ChuteScopeError as exc:
            return fail(self, state, str(exc))
        self._tracker = JobProgress()
        job = Job(run_job_at, "products", str(take.file), {"canopy": config}, on_progress=self._tracker)
        state.status, state.message, state.progress = "running", "", ""
        return self.start_job(context, job)

    def finish_job(self, context, job):
        state = context.scene.chutescope_products
        state.progress = ""
        failed = job_failed(self, state, job, "Compute Products")
        if failed is not None:
            return failed
        try:
            take = scene_take(context.scene)
        except ChuteScopeError as exc:
            return fail(self, state, str(exc))
        result = import_products(self, context, take)
        summary = job.result if isinstance(job.result, dict) else {}
        for note in summary.get("notes", []):
            self.report({"WARNING"}, note)
        if summary.get("report"):
            state.report_path = str(summary["report"])
        return result


class CHUTESCOPE_OT_import_products(TakeOperator, bpy.types.Operator):
    """Show the products already on disk (analysis/products): per-frame values as custom properties
    of "ChuteScope Products" (Graph Editor), skirt contours as curves"""

    bl_idname = "chutescope.import_products"
    bl_label = "Import Products"
    bl_options = {"REGISTER", "UNDO"}

    def execute(self, context):
        try:
            take = scene_take(context.scene)
        except ChuteScopeError as exc:
            return fail(self, context.scene.chutescope_products, str(exc))
        return import_products(self, context, take)


class CHUTESCOPE_OT_open_report(TakeOperator, bpy.types.Operator):
    """Open the take's report (analysis/report.html) in the web browser"""

    bl_idname = "chutescope.open_report"
    bl_label = "Open Report"
    bl_options = {"REGISTER"}

    def execute(self, context):
        state = context.scene.chutescope_products
        try:
            path = Path(scene_take(context.scene).analysis_dir) / REPORT_FILE
        except ChuteScopeError as exc:
            return fail(self, state, str(exc))
        if not path.is_file():
            return fail(self, state, str(InputError(
                "no report yet", path=path, fix="press Compute Products with Report on "
                                                "(or run `bin/chutescope products TAKE`)")))
        state.report_path = str(path)
        if bpy.app.background:  # no browser to open: say where it is
            self.report({"INFO"}, f"Report: {path}")
            return {"FINISHED"}
        try:
            result = bpy.ops.wm.url_open(url=path.resolve().as_uri())
        except RuntimeError as exc:
            return fail(self, state, f"could not open {path}: {exc}")
        if "FINISHED" not in result:
            return fail(self, state, f"could not open {path} in a web browser; open it by hand")
        self.report({"INFO"}, f"Opened {path}")
        return {"FINISHED"}


class CHUTESCOPE_OT_products_add_series(bpy.types.Operator):
    """Add a time series (CSV time_s,value, e.g. the load) to set against the projected area"""

    bl_idname = "chutescope.products_add_series"
    bl_label = "Add Series"
    bl_options = {"REGISTER", "UNDO"}

    def execute(self, context):
        item = context.scene.chutescope_products.series.add()
        item.name = "load" if len(context.scene.chutescope_products.series) == 1 else ""
        return {"FINISHED"}


class CHUTESCOPE_OT_products_remove_series(bpy.types.Operator):
    """Remove this time series"""

    bl_idname = "chutescope.products_remove_series"
    bl_label = "Remove Series"
    bl_options = {"REGISTER", "UNDO"}

    index: bpy.props.IntProperty(name="Index", default=0, min=0)

    def execute(self, context):
        series = context.scene.chutescope_products.series
        if self.index >= len(series):
            self.report({"ERROR"}, f"no series {self.index + 1} (there are {len(series)})")
            return {"CANCELLED"}
        series.remove(self.index)
        return {"FINISHED"}


CLASSES = (CHUTESCOPE_OT_run_products, CHUTESCOPE_OT_import_products, CHUTESCOPE_OT_open_report,
           CHUTESCOPE_OT_products_add_series, CHUTESCOPE_OT_products_remove_series)
