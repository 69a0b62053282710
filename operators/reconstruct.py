"""Reconstruct: per-frame point clouds of the take (core.reconstruct_job), then the animated
clouds in the scene; Import Clouds: only the second half, for clouds already on disk."""
import bpy

from ..addon.job_operator import JobProgress, ModalJobOperator, TakeOperator, error_text
from ..addon.jobs import Cancelled, Job
from ..addon.take_cache import scene_take
from ..core.errors import ChuteScopeError


def _reconstruct(run_reconstruction, take_root, frames, workers, tracker, progress=None):
    tracker.job_progress = progress
    return run_reconstruction(str(take_root), frames=frames, workers=workers, progress=tracker)


def import_clouds(operator, context, take) -> set:
    """Build the take's clouds in the scene and report; {'FINISHED'} or {'CANCELLED'}."""
    from ..addon.point_cloud import import_take_clouds, points_in_window

    state = context.scene.chutescope_reconstruction
    try:
        built = import_take_clouds(take.root, scene=context.scene)
    except ChuteScopeError as exc:
        state.status, state.message = "failed", str(exc)
        operator.report({"ERROR"}, str(exc))
        return {"CANCELLED"}
    except Exception as exc:  # never a traceback pop-up: report and keep Blender running
        state.status, state.message = "failed", error_text(exc)
        operator.report({"ERROR"}, f"Import Clouds failed: {error_text(exc)}")
        return {"CANCELLED"}
    frame = context.scene.frame_current
    counts = ", ".join(f"{kind} {len(obj.data.vertices):,} points "
                       f"({points_in_window(obj, frame, state.trailing_frames):,} at frame {frame})"
                       for kind, obj in built.items())
    n_frames = max((len(obj.get("chutescope_scene_frames", [])) for obj in built.values()), default=0)
    state.status = "done"
    state.message = f"{n_frames} frames imported: {counts}"
    operator.report({"INFO"}, f"Imported clouds of {n_frames} frames: {counts}")
    return {"FINISHED"}


class CHUTESCOPE_OT_reconstruct(TakeOperator, ModalJobOperator, bpy.types.Operator):
    """Reconstruct the take's per-frame point clouds (pairwise and triplet) and show them animated"""

    bl_idname = "chutescope.reconstruct"
    bl_label = "Reconstruct"
    bl_options = {"REGISTER"}
    job_label = "reconstructing"
    redraw_view3d = True

    def job_state(self, context):
        return context.scene.chutescope_reconstruction

    def execute(self, context):
        state = context.scene.chutescope_reconstruction
        try:
            take = scene_take(context.scene)
            from ..core.reconstruct_job import run_reconstruction
        except ChuteScopeError as exc:
            state.status, state.message = "failed", str(exc)
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        except ImportError as exc:
            state.status, state.message = "failed", f"reconstruction is not available: {exc}"
            self.report({"ERROR"}, state.message)
            return {"CANCELLED"}
        frames = None
        if state.use_frame_range:
            if state.frame_last < state.frame_first:
                self.report({"ERROR"}, f"frame range {state.frame_first}..{state.frame_last} is empty")
                return {"CANCELLED"}
            frames = list(range(state.frame_first, state.frame_last + 1))
        self._tracker = JobProgress()
        job = Job(_reconstruct, run_reconstruction, take.root, frames, state.workers or None, self._tracker)
        state.status, state.message, state.progress = "running", "", ""
        return self.start_job(context, job)

    def finish_job(self, context, job):
        state = context.scene.chutescope_reconstruction
        state.progress = ""
        if isinstance(job.error, Cancelled):
            state.status = "cancelled"
            state.message = "Cancelled; the frames finished so far are kept and a new run resumes after them"
            self.report({"WARNING"}, state.message)
            return {"CANCELLED"}
        if job.error is not None:
            msg = error_text(job.error)
            state.status, state.message = "failed", msg
            self.report({"ERROR"}, f"Reconstruct failed: {msg}")
            return {"CANCELLED"}
        result = job.result or {}
        done, failed = result.get("frames_done", []), result.get("frames_failed", [])
        n_done = done if isinstance(done, int) else len(done)
        n_failed = failed if isinstance(failed, int) else len(failed)
        if n_failed:
            self.report({"WARNING"}, f"{n_failed} frames failed (their reasons are in "
                                     f"{result.get('clouds_dir', 'analysis/clouds')}/frame_*.failed.json)")
        self.report({"INFO"}, f"Reconstructed {n_done} frames, {n_failed} failed")
        outcome = import_clouds(self, context, scene_take(context.scene))
        if outcome == {"FINISHED"}:
            state.message = f"{n_done} frames reconstructed, {n_failed} failed; " + state.message
        return outcome


class CHUTESCOPE_OT_import_clouds(TakeOperator, bpy.types.Operator):
    """Show the point clouds already reconstructed for the take (analysis/clouds), animated"""

    bl_idname = "chutescope.import_clouds"
    bl_label = "Import Clouds"
    bl_options = {"REGISTER"}  # no undo step: it would copy clouds of millions of points

    def execute(self, context):
        try:
            take = scene_take(context.scene)
        except ChuteScopeError as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        return import_clouds(self, context, take)


CLASSES = (CHUTESCOPE_OT_reconstruct, CHUTESCOPE_OT_import_clouds)
