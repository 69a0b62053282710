"""Calibration panel: run the rig calibration and read its report."""
import bpy

from .base import ChuteScopePanel


class CHUTESCOPE_PT_calibration(ChuteScopePanel, bpy.types.Panel):
    bl_label = "Calibration"
    bl_idname = "CHUTESCOPE_PT_calibration"

    def draw(self, context):
        layout = self.layout
        state = context.scene.chutescope_calibration
        col = layout.column()
        col.prop(state, "model")
        col.prop(state, "warn_px")
        col.operator("chutescope.calibrate_rig", icon="CAMERA_DATA")
        col.operator("chutescope.show_detections", icon="HIDE_OFF" if not state.showing_detections else "HIDE_ON",
                     text="Hide Detections" if state.showing_detections else "Show Detections")
        icon = {"failed": "ERROR", "done": "CHECKMARK", "running": "SORTTIME"}.get(state.status, "INFO")
        col.label(text=f"Status: {state.status}", icon=icon)
        if state.status == "running" and state.progress:
            col.label(text=state.progress)
        if state.status == "done":
            col.label(text=f"RMS {state.rms_px:.3f} px")
            box = layout.box()
            for cam in state.cameras:
                row = box.row()
                row.label(text=cam.name, icon="ERROR" if cam.rms_px > state.warn_px else "CHECKMARK")
                row.label(text=f"{cam.rms_px:.3f} px")
                row.label(text=f"{cam.views} views")
        if state.message:
            for line in state.message.split("; ")[:4]:
                layout.label(text=line)


CLASSES = (CHUTESCOPE_PT_calibration,)
