"""Reconstruction panel: run the per-frame reconstruction, import its clouds, set how they show."""
import bpy

from .base import ChuteScopePanel, draw_step_state


class CHUTESCOPE_PT_reconstruction(ChuteScopePanel, bpy.types.Panel):
    bl_label = "Reconstruction"
    bl_idname = "CHUTESCOPE_PT_reconstruction"

    def draw(self, context):
        from ..addon.point_cloud import COLOR_BY, color_range, points_in_window, scene_clouds

        layout = self.layout
        scene = context.scene
        state = scene.chutescope_reconstruction
        col = layout.column()
        row = col.row(align=True)
        row.prop(state, "use_frame_range")
        sub = row.row(align=True)
        sub.enabled = state.use_frame_range
        sub.prop(state, "frame_first")
        sub.prop(state, "frame_last")
        col.prop(state, "workers")
        row = col.row(align=True)
        row.operator("chutescope.reconstruct", icon="POINTCLOUD_DATA")
        row.operator("chutescope.import_clouds", icon="IMPORT")
        draw_step_state(col, state, "chutescope_reconstruction", max_lines=4)

        clouds = scene_clouds(scene)
        box = layout.box()
        box.label(text="Display", icon="SHADING_RENDERED")
        row = box.row(align=True)
        row.prop(state, "show_pairwise", toggle=True)
        row.prop(state, "show_triplet", toggle=True)
        box.prop(state, "trailing_frames")
        box.prop(state, "point_radius")
        box.prop(state, "color_by")
        unit = COLOR_BY[state.color_by][3]
        for obj in clouds:
            kind = obj.get("chutescope_kind", obj.name)
            n = points_in_window(obj, scene.frame_current, state.trailing_frames)
            lo, hi = color_range(obj, state.color_by)
            row = box.row()
            row.label(text=f"{kind}: {n:,} points", icon="HIDE_ON" if obj.hide_viewport else "HIDE_OFF")
            row.label(text=f"{lo:.3g} – {hi:.3g} {unit}".rstrip())
        if not clouds:
            box.label(text="No clouds in the scene", icon="INFO")


CLASSES = (CHUTESCOPE_PT_reconstruction,)
