"""Tracking panel: track the vent, import tracks, hand guidance through movie-clip tracks, and
the current frame's values of every track."""
import bpy

from .base import ChuteScopePanel, draw_step_state


def _draw_track(layout, obj, frame: int) -> None:
    from ..addon.track_empties import track_values_at

    values = track_values_at(obj, frame)
    box = layout.box()
    status = values["status"] or "not tracked"
    box.label(text=f"{obj.get('chutescope_track', obj.name)}: {status}",
              icon="CHECKMARK" if status == "ok" else "X")
    if "xyz" in values:
        x, y, z = values["xyz"]
        box.label(text=f"x {x:.4f}  y {y:.4f}  z {z:.4f} m")
    if "reproj_px" in values or "n_views" in values:
        box.label(text=f"reproj {values.get('reproj_px', float('nan')):.3f} px   "
                       f"views {int(round(values.get('n_views', 0)))}")


class CHUTESCOPE_PT_tracking(ChuteScopePanel, bpy.types.Panel):
    bl_label = "Tracking"
    bl_idname = "CHUTESCOPE_PT_tracking"

    def draw(self, context):
        from ..addon.track_empties import scene_track_objects

        layout = self.layout
        scene = context.scene
        state = scene.chutescope_tracking
        col = layout.column()
        col.prop(state, "start_frame")
        col.prop(state, "vent_radius_px")
        col.prop(state, "max_reproj_px")
        col.prop(state, "find_confluence")
        row = col.row(align=True)
        row.operator("chutescope.track_vent", icon="TRACKER")
        row.operator("chutescope.import_tracks", icon="IMPORT")
        box = col.box()
        box.label(text="Ground cameras and payload camera")
        box.prop(state, "body_contrast")
        box.prop(state, "canopy_centre")
        box.prop(state, "panels")
        row = col.row(align=True)
        row.operator("chutescope.track_system", icon="CON_TRACKTO")
        row.operator("chutescope.track_canopy_relative", icon="ORIENTATION_GIMBAL")
        row = col.row(align=True)
        row.operator("chutescope.push_vent_to_clips", icon="EXPORT")
        row.operator("chutescope.triangulate_clip_tracks", icon="EMPTY_AXIS")
        draw_step_state(col, state, "chutescope_tracking", max_lines=4)
        tracks = scene_track_objects(scene)
        if not tracks:
            layout.label(text="No tracks in the scene", icon="INFO")
            return
        layout.label(text=f"Frame {scene.frame_current}")
        for obj in tracks:
            _draw_track(layout, obj, scene.frame_current)


CLASSES = (CHUTESCOPE_PT_tracking,)
