"""Hand guidance through the Movie Clip Editor: Push Vent to Clips (the automatic 2D vent track
into each camera's clip, to check and correct it) and Triangulate Clip Tracks (tracks named
alike in two or more cameras' clips into empties and hand_<name>.csv)."""
import bpy

from ..addon.job_operator import TakeOperator, fail, run_step
from ..addon.take_cache import scene_take
from ..addon.track_empties import VENT
from ..core.errors import InputError


class CHUTESCOPE_OT_push_vent_to_clips(TakeOperator, bpy.types.Operator):
    """Put the automatic 2D vent track (analysis/tracks/vent_2d.csv) into each camera's movie clip as
    the track "vent", to check and correct it in the Movie Clip Editor"""

    bl_idname = "chutescope.push_vent_to_clips"
    bl_label = "Push Vent to Clips"
    bl_options = {"REGISTER", "UNDO"}

    def execute(self, context):
        return run_step(self, context.scene.chutescope_tracking, self.bl_label, self.push, context)

    def push(self, context):
        from ..addon.clip_tracks import push_track_to_clips, take_clips
        from ..core.tracking.track_files import read_track_2d_csv

        state = context.scene.chutescope_tracking
        tracks = read_track_2d_csv(scene_take(context.scene).paths.tracks / f"{VENT}_2d.csv")
        if not take_clips(context.scene):
            raise InputError("the take's cameras have no footage clips", fix="import the take with Footage on")
        written = push_track_to_clips(context.scene, VENT, tracks)
        for camera in tracks:
            if camera not in written:
                self.report({"WARNING"}, f"camera {camera!r}: no clip or no vent position; nothing pushed")
        counts = ", ".join(f"{cam} {sum(1 for m in tr.markers if not m.mute)}" for cam, tr in written.items())
        state.status, state.message = "done", f"Pushed vent markers (enabled): {counts}"
        self.report({"INFO"}, state.message)
        return {"FINISHED"}


class CHUTESCOPE_OT_triangulate_clip_tracks(TakeOperator, bpy.types.Operator):
    """Triangulate every movie-clip track whose name appears in two or more cameras into an
    animated empty "track:<name>" (written to analysis/tracks/hand_<name>.csv)"""

    bl_idname = "chutescope.triangulate_clip_tracks"
    bl_label = "Triangulate Clip Tracks"
    bl_options = {"REGISTER", "UNDO"}

    def execute(self, context):
        return run_step(self, context.scene.chutescope_tracking, self.bl_label, self.triangulate, context)

    def triangulate(self, context):
        from ..addon.clip_tracks import clip_track_observations
        from ..addon.track_empties import triangulate_clip_tracks

        state = context.scene.chutescope_tracking
        take = scene_take(context.scene)
        results = triangulate_clip_tracks(context.scene, take, max_reproj_px=state.max_reproj_px)
        alone = sorted(set(clip_track_observations(context.scene, take.rig, take.time_base.n_sets)) - set(results))
        if alone:
            self.report({"WARNING"}, f"tracks in one camera only, not triangulated: {', '.join(alone)}")
        if not results:
            return fail(self, state, "no movie-clip track has the same name in two or more cameras "
                                      "(name a track alike in each camera's clip)")
        parts = [f"{name} {int(tri.ok.sum())}/{len([s for s in tri.status if s != 'no views'])} frames"
                 for name, tri in results.items()]
        state.status, state.message = "done", "Triangulated " + "; ".join(parts)
        self.report({"INFO"}, state.message)
        return {"FINISHED"}


CLASSES = (CHUTESCOPE_OT_push_vent_to_clips, CHUTESCOPE_OT_triangulate_clip_tracks)
