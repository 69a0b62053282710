"""Tracking: Track Vent (core.tracking.track_job, then the empties), Track Canopy and Payload (ground
cameras, core.tracking.system_track_job), Track Canopy from Payload (the upward camera,
core.tracking.canopy_relative_job), Import Tracks (empties from the track files on disk), Push Vent to Clips (the automatic 2D vent track into the Movie Clip
Editor for checking and correcting), Triangulate Clip Tracks (hand guidance)."""
import bpy

from ..addon.job_operator import JobProgress, ModalJobOperator, TakeOperator, error_text, fail, job_failed
from ..addon.jobs import Job
from ..addon.take_cache import scene_take
from ..core.errors import ChuteScopeError, InputError
from ..core.jobs import run_job_at

from ..addon.track_empties import VENT


def import_tracks(operator, context, take) -> set:
    """Empties from TAKE/analysis/tracks (addon.track_empties.import_take_tracks), reported."""
    from ..addon.track_empties import import_take_tracks

    state = context.scene.chutescope_tracking
    try:
        done, warnings = import_take_tracks(context.scene, take)
    except ChuteScopeError as exc:
        return fail(operator, state, str(exc))
    except Exception as exc:  # never a traceback pop-up: report and keep Blender running
        return fail(operator, state, error_text(exc), "Import Tracks failed: ")
    for warning in warnings:
        operator.report({"WARNING"}, warning)
    state.status, state.message = "done", "Imported " + "; ".join(done)
    operator.report({"INFO"}, state.message)
    return {"FINISHED"}


def clip_hints(scene, take, start):
    """The user's click: markers of a clip track named "vent" at the start frame (the first
    frame with one when the start is automatic) are the vent's positions there. Returns
    (hints {camera: [u, v]}, start)."""
    import numpy as np

    from ..addon.clip_tracks import clip_track_observations

    obs = clip_track_observations(scene, take.rig, take.time_base.n_sets).get(VENT)
    if obs is None:
        return {}, start
    seen = np.all(np.isfinite(obs), axis=2)
    if start is None:
        frames = np.flatnonzero(seen.any(axis=1))
        if not len(frames):
            return {}, start
        start = int(frames[0])
    hints = {cam.name: obs[start, v].tolist() for v, cam in enumerate(take.rig) if seen[start, v]}
    return hints, start


def track_config(state) -> dict:
    """The panel's options as TrackConfig fields (automatic ones left out)."""
    config = {"max_reproj_px": float(state.max_reproj_px)}
    if state.vent_radius_px > 0:
        config["vent_radius_px"] = float(state.vent_radius_px)
    return config


class _TrackingJob(TakeOperator, ModalJobOperator):
    """A tracking job in a worker, then its empties (Import Tracks)."""

    bl_options = {"REGISTER"}

    job_step = "chutescope_tracking"

    def make_job(self, context, take, state):
        raise NotImplementedError

    def execute(self, context):
        state = context.scene.chutescope_tracking
        try:
            take = scene_take(context.scene)
            self._tracker = JobProgress()
            job = self.make_job(context, take, state)
        except ChuteScopeError as exc:
            return fail(self, state, str(exc))
        state.status, state.message, state.progress = "running", "", ""
        return self.start_job(context, job)

    def finish_job(self, context, job):
        state = context.scene.chutescope_tracking
        state.progress = ""
        failed = job_failed(self, state, job, self.bl_label)
        if failed is not None:
            return failed
        try:
            take = scene_take(context.scene)
        except ChuteScopeError as exc:
            return fail(self, state, str(exc))
        return import_tracks(self, context, take)


class CHUTESCOPE_OT_track_vent(_TrackingJob, bpy.types.Operator):
    """Track the vent hole in every camera, triangulate it, and show it as animated empties"""

    bl_idname = "chutescope.track_vent"
    bl_label = "Track Vent"
    job_label = "tracking the vent"

    def make_job(self, context, take, state):
        start = state.start_frame if state.start_frame >= 0 else None
        config = track_config(state)
        config["hints"], start = clip_hints(context.scene, take, start)
        if start is not None:
            config["start"] = start
        return Job(run_job_at, "track-vent", str(take.file), config, on_progress=self._tracker)


class CHUTESCOPE_OT_track_system(_TrackingJob, bpy.types.Operator):
    """Find and track the canopy and the payload in every ground (gimbal) camera, triangulate them
    into east-north-up positions, and show them as animated empties"""

    bl_idname = "chutescope.track_system"
    bl_label = "Track Canopy and Payload"
    job_label = "tracking canopy and payload"

    def make_job(self, context, take, state):
        start = state.start_frame if state.start_frame >= 0 else None
        # the panel's gate is the vent's (1 px default); ground cameras' pointing noise needs more
        return Job(run_job_at, "track-system", str(take.file),
                   {"middle": start, "max_reproj_px": max(float(state.max_reproj_px), 3.0)}, on_progress=self._tracker)


class CHUTESCOPE_OT_track_canopy_relative(_TrackingJob, bpy.types.Operator):
    """Measure the canopy's position and twist relative to the payload from the payload's upward
    camera (colour segmentation of the red and green panels)"""

    bl_idname = "chutescope.track_canopy_relative"
    bl_label = "Track Canopy from Payload"
    job_label = "measuring the canopy from the payload camera"

    @classmethod
    def poll(cls, context):
        if not super().poll(context):
            return False
        if scene_take(context.scene).payload_camera is None:
            cls.poll_message_set("the take has no [payload_camera] (an upward camera on the payload)")
            return False
        return True

    def make_job(self, context, take, state):
        return Job(run_job_at, "track-canopy-relative", str(take.file), {}, on_progress=self._tracker)


class CHUTESCOPE_OT_import_tracks(TakeOperator, bpy.types.Operator):
    """Show the tracks already on disk (analysis/tracks: vent.csv, canopy.csv, payload.csv,
    canopy_relative.csv, hand_*.csv) as animated empties"""

    bl_idname = "chutescope.import_tracks"
    bl_label = "Import Tracks"
    bl_options = {"REGISTER", "UNDO"}

    def execute(self, context):
        try:
            take = scene_take(context.scene)
        except ChuteScopeError as exc:
            return fail(self, context.scene.chutescope_tracking, str(exc))
        return import_tracks(self, context, take)


class CHUTESCOPE_OT_push_vent_to_clips(TakeOperator, bpy.types.Operator):
    """Put the automatic 2D vent track (analysis/tracks/vent_2d.csv) into each camera's movie clip as
    the track "vent", to check and correct it in the Movie Clip Editor"""

    bl_idname = "chutescope.push_vent_to_clips"
    bl_label = "Push Vent to Clips"
    bl_options = {"REGISTER", "UNDO"}

    def execute(self, context):
        from ..addon.clip_tracks import push_track_to_clips, take_clips
        from ..core.tracking.track_files import read_track_2d_csv

        state = context.scene.chutescope_tracking
        try:
            take = scene_take(context.scene)
            tracks = read_track_2d_csv(take.paths.tracks / f"{VENT}_2d.csv")
            clips = take_clips(context.scene)
            if not clips:
                raise InputError("the take's cameras have no footage clips",
                                 fix="import the take with Footage on")
            written = push_track_to_clips(context.scene, VENT, tracks)
        except ChuteScopeError as exc:
            return fail(self, state, str(exc))
        except Exception as exc:  # never a traceback pop-up
            return fail(self, state, error_text(exc), "Push Vent to Clips failed: ")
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
        from ..addon.clip_tracks import clip_track_observations
        from ..addon.track_empties import triangulate_clip_tracks

        state = context.scene.chutescope_tracking
        try:
            take = scene_take(context.scene)
            results = triangulate_clip_tracks(context.scene, take, max_reproj_px=state.max_reproj_px)
            seen = clip_track_observations(context.scene, take.rig, take.time_base.n_sets)
        except ChuteScopeError as exc:
            return fail(self, state, str(exc))
        except Exception as exc:  # never a traceback pop-up
            return fail(self, state, error_text(exc), "Triangulate Clip Tracks failed: ")
        alone = sorted(set(seen) - set(results))
        if alone:
            self.report({"WARNING"}, f"tracks in one camera only, not triangulated: {', '.join(alone)}")
        if not results:
            return fail(self, state, "no movie-clip track has the same name in two or more cameras "
                                      "(name a track alike in each camera's clip)")
        parts = []
        for name, tri in results.items():
            marked = [s for s in tri.status if s != "no views"]
            parts.append(f"{name} {int(tri.ok.sum())}/{len(marked)} frames")
        state.status, state.message = "done", "Triangulated " + "; ".join(parts)
        self.report({"INFO"}, state.message)
        return {"FINISHED"}


CLASSES = (CHUTESCOPE_OT_track_vent, CHUTESCOPE_OT_track_system, CHUTESCOPE_OT_track_canopy_relative,
           CHUTESCOPE_OT_import_tracks, CHUTESCOPE_OT_push_vent_to_clips, CHUTESCOPE_OT_triangulate_clip_tracks)
