"""Data products: Compute Products (core.jobs' products: whatever the take's clouds and tracks
allow, then the import below) and Import Products (the per-frame products on disk keyed as
custom properties of the empty "ChuteScope Products", the skirt contours as animated curves).
Open Report and the series list are in operators/report.py and operators/series.py."""
import bpy

from ..addon.job_operator import CoreJobOperator, TakeOperator, run_step
from ..addon.take_cache import scene_take


def import_products(operator, context, take) -> set:
    """Key the products of TAKE/analysis/products and build the skirt curves
    (addon.product_keys.import_take_products), reported."""
    from ..addon.product_keys import import_take_products

    state = context.scene.chutescope_products

    def build():
        done = import_take_products(context.scene, take, trailing_frames=state.skirt_trailing_frames,
                                    line_radius=state.skirt_line_radius)
        report = take.paths.report
        state.report_path = str(report) if report.is_file() else ""
        state.status, state.message = "done", "Imported " + "; ".join(done)
        operator.report({"INFO"}, state.message)
        return {"FINISHED"}

    return run_step(operator, state, "Import Products", build)


class CHUTESCOPE_OT_run_products(TakeOperator, CoreJobOperator, bpy.types.Operator):
    """Compute the data products (projected area, tilt, velocities, skirt contours, profile; swing,
    plumb angle and angle of attack on ground cameras; report) and show them"""

    bl_idname = "chutescope.run_products"
    bl_label = "Compute Products"
    bl_options = {"REGISTER"}
    job_label = "computing the products"
    job_step, job_name = "chutescope_products", "products"

    def job_config(self, context, take):
        return self.job_state(context).job_config()

    def show_result(self, context, take, result):
        outcome = import_products(self, context, take)
        summary = result if isinstance(result, dict) else {}
        for note in (summary.get("canopy") or {}).get("notes", []):
            self.report({"WARNING"}, note)
        if summary.get("report"):
            self.job_state(context).report_path = str(summary["report"])
        return outcome


class CHUTESCOPE_OT_import_products(TakeOperator, bpy.types.Operator):
    """Show the products already on disk (analysis/products): per-frame values as custom properties
    of "ChuteScope Products" (Graph Editor), skirt contours as curves"""

    bl_idname = "chutescope.import_products"
    bl_label = "Import Products"
    bl_options = {"REGISTER", "UNDO"}

    def execute(self, context):
        return run_step(self, context.scene.chutescope_products, self.bl_label,
                        lambda: import_products(self, context, scene_take(context.scene)))


CLASSES = (CHUTESCOPE_OT_run_products, CHUTESCOPE_OT_import_products)
