"""Calibration panel: run the rig calibration and read its report."""
import bpy

from .base import ChuteScopePanel, draw_step_state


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
        draw_step_state(col, state, "chutescope_calibration", max_lines=4)
        if state.status == "done":
            col.label(text=f"RMS {state.rms_px:.3f} px")
            box = layout.box()
            for cam in state.cameras:
                row = box.row()
                row.label(text=cam.name, icon="ERROR" if cam.rms_px > state.warn_px else "CHECKMARK")
                row.label(text=f"{cam.rms_px:.3f} px")
                row.label(text=f"{cam.views} views")


CLASSES = (CHUTESCOPE_PT_calibration,)
