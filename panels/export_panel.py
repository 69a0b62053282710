"""Export panel: write the clouds as PLY files, open the analysis folder."""
import bpy

from .base import ChuteScopePanel, draw_step_state


class CHUTESCOPE_PT_export(ChuteScopePanel, bpy.types.Panel):
    bl_label = "Export"
    bl_idname = "CHUTESCOPE_PT_export"
    bl_options = {"DEFAULT_CLOSED"}

    def draw(self, context):
        layout = self.layout
        state = context.scene.chutescope_export
        col = layout.column()
        row = col.row(align=True)
        row.operator("chutescope.export_clouds", icon="EXPORT")
        op = row.operator("chutescope.export_clouds", text="Current Frame", icon="EXPORT")
        op.current_frame_only = True
        col.operator("chutescope.open_analysis_folder", icon="FILE_FOLDER")
        draw_step_state(col, state, "chutescope_export")


CLASSES = (CHUTESCOPE_PT_export,)
