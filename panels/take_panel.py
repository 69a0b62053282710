"""Take panel: import a take and see its cameras and time base."""
import bpy

from .base import ChuteScopePanel


class CHUTESCOPE_PT_take(ChuteScopePanel, bpy.types.Panel):
    bl_label = "Take"
    bl_idname = "CHUTESCOPE_PT_take"

    def draw(self, context):
        layout = self.layout
        state = context.scene.chutescope
        layout.operator("chutescope.import_take", icon="IMPORT")
        if not state.take_path:
            layout.label(text="No take imported", icon="INFO")
            return
        col = layout.column(align=True)
        col.label(text=f"Take: {state.take_name}")
        col.label(text=f"Frame sets: {state.n_sets}   Dropped frames: {state.dropped_frames}")
        col.label(text=f"Status: {state.status}", icon="ERROR" if state.status == "failed" else "CHECKMARK")
        if state.message:
            for line in state.message.split("; ")[:4]:
                col.label(text=line)
        cams = [o for o in context.scene.objects if o.get("chutescope_role") == "camera"]
        box = layout.box()
        box.label(text="Look through camera")
        for obj in cams:
            row = box.row()
            op = row.operator("chutescope.look_through", text=obj.name, icon="CAMERA_DATA")
            op.camera = obj.name
            missing = obj.get("chutescope_missing_sets", 0)
            if missing:
                row.label(text=f"{missing} missing")


CLASSES = (CHUTESCOPE_PT_take,)
