"""Tracking: Track Vent, Track Canopy and Payload (ground cameras) and Track Canopy from Payload
(the upward camera), each a job of core.jobs followed by the empties; Import Tracks: the
empties of the track files on disk. Clip guidance is in operators/clip_guidance.py."""
import bpy

from ..addon.job_operator import CoreJobOperator, TakeOperator, run_step
from ..addon.take_cache import scene_take


def import_tracks(operator, context, take) -> set:
    """Empties from TAKE/analysis/tracks (addon.track_empties.import_take_tracks), reported."""
    from ..addon.track_empties import import_take_tracks

    state = context.scene.chutescope_tracking

    def build():
        done = import_take_tracks(context.scene, take, warn=lambda text: operator.report({"WARNING"}, text))
        state.status, state.message = "done", "Imported " + "; ".join(done)
        operator.report({"INFO"}, state.message)
        return {"FINISHED"}

    return run_step(operator, state, "Import Tracks", build)


class _TrackingJob(TakeOperator, CoreJobOperator):
    """A tracking job of core.jobs, then its empties (Import Tracks)."""

    bl_options = {"REGISTER"}
    job_step = "chutescope_tracking"

    def show_result(self, context, take, result):
        return import_tracks(self, context, take)


class CHUTESCOPE_OT_track_vent(_TrackingJob, bpy.types.Operator):
    """Track the vent hole in every camera, triangulate it, and show it as animated empties"""

    bl_idname = "chutescope.track_vent"
    bl_label = "Track Vent"
    job_label, job_name = "tracking the vent", "track-vent"

    def job_config(self, context, take):
        return self.job_state(context).vent_config(context.scene, take)


class CHUTESCOPE_OT_track_system(_TrackingJob, bpy.types.Operator):
    """Find and track the canopy and the payload in every ground (gimbal) camera, triangulate them
    into east-north-up positions, and show them as animated empties"""

    bl_idname = "chutescope.track_system"
    bl_label = "Track Canopy and Payload"
    job_label, job_name = "tracking canopy and payload", "track-system"

    def job_config(self, context, take):
        return self.job_state(context).system_config(context.scene, take)


class CHUTESCOPE_OT_track_canopy_relative(_TrackingJob, bpy.types.Operator):
    """Measure the canopy's position and twist relative to the payload from the payload's upward
    camera (colour segmentation of the red and green panels)"""

    bl_idname = "chutescope.track_canopy_relative"
    bl_label = "Track Canopy from Payload"
    job_label, job_name = "measuring the canopy from the payload camera", "track-canopy-relative"

    def job_config(self, context, take):
        return self.job_state(context).canopy_relative_config(context.scene, take)

    @classmethod
    def poll(cls, context):
        if not super().poll(context):
            return False
        if scene_take(context.scene).payload_camera is None:
            cls.poll_message_set("the take has no [payload_camera] (an upward camera on the payload)")
            return False
        return True


class CHUTESCOPE_OT_import_tracks(TakeOperator, bpy.types.Operator):
    """Show the tracks already on disk (analysis/tracks: vent.csv, canopy.csv, payload.csv,
    canopy_relative.csv, hand_*.csv) as animated empties"""

    bl_idname = "chutescope.import_tracks"
    bl_label = "Import Tracks"
    bl_options = {"REGISTER", "UNDO"}

    def execute(self, context):
        return run_step(self, context.scene.chutescope_tracking, self.bl_label,
                        lambda: import_tracks(self, context, scene_take(context.scene)))


CLASSES = (CHUTESCOPE_OT_track_vent, CHUTESCOPE_OT_track_system, CHUTESCOPE_OT_track_canopy_relative,
           CHUTESCOPE_OT_import_tracks)
