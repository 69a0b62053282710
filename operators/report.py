"""Open Report: the take's report (TAKE/analysis/report.html) in the web browser."""
import bpy

from ..addon.job_operator import TakeOperator, fail, run_step
from ..addon.take_cache import scene_take
from ..core.errors import InputError


class CHUTESCOPE_OT_open_report(TakeOperator, bpy.types.Operator):
    """Open the take's report (analysis/report.html) in the web browser"""

    bl_idname = "chutescope.open_report"
    bl_label = "Open Report"
    bl_options = {"REGISTER"}

    def execute(self, context):
        return run_step(self, context.scene.chutescope_products, self.bl_label, self.open_report, context)

    def open_report(self, context):
        state = context.scene.chutescope_products
        path = scene_take(context.scene).paths.report
        if not path.is_file():
            raise InputError("no report yet", path=path,
                             fix="press Compute Products with Report on (or run `bin/chutescope products TAKE`)")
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


CLASSES = (CHUTESCOPE_OT_open_report,)
