"""The products panel's list of time series (e.g. the load, CSV time_s,value) set against the
projected area: add and remove a row."""
import bpy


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


CLASSES = (CHUTESCOPE_OT_products_add_series, CHUTESCOPE_OT_products_remove_series)
