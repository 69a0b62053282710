"""Reconstruct: per-frame point clouds of the take (core.reconstruct_job), then the animated
clouds in the scene; Import Clouds: only the second half, for clouds already on disk."""
import bpy

from ..addon.jobs import Cancelled, Job
from ..addon.take_cache import scene_take
from ..core.errors import ChuteScopeError


class _Progress:
    """The job's progress callback, whatever it passes: each call is one unit of the Job (which
    raises Cancelled there when the user pressed Esc); (done, total) or a message is kept for
    the status line."""

    def __init__(self):
        self.job_progress = None  # the Job's own callback, set when the job starts
        self.text = ""

    def __call__(self, *args, **kwargs):
        numbers = [a for a in args if isinstance(a, (int, float)) and not isinstance(a, bool)]
        words = [a for a in args if isinstance(a, str)] + [str(v) for v in kwargs.values() if isinstance(v, str)]
        if len(numbers) >= 2:
            self.text = f"{int(numbers[0])}/{int(numbers[1])} frames"
        elif isinstance(kwargs.get("done"), int) and isinstance(kwargs.get("total"), int):
            self.text = f"{kwargs['done']}/{kwargs['total']} frames"
        if words:
            self.text = (self.text + " " if self.text else "") + words[0]
        if self.job_progress is not None:
            self.job_progress(1)


def _reconstruct(run_reconstruction, take_root, frames, workers, tracker, progress=None):
    tracker.job_progress = progress
    return run_reconstruction(str(take_root), frames=frames, workers=workers, progress=tracker)


def take_unavailable(context) -> str | None:
    """Why no take-level operator can run now, or None."""
    if not context.scene.chutescope.take_path:
        return "Import a take first"
    try:
        scene_take(context.scene)
    except ChuteScopeError as exc:
        return str(exc)
    return None


def _error_text(exc: BaseException) -> str:
    return str(exc) if isinstance(exc, ChuteScopeError) else f"{type(exc).__name__}: {exc}"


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
        state.status, state.message = "failed", _error_text(exc)
        operator.report({"ERROR"}, f"Import Clouds failed: {_error_text(exc)}")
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


class CHUTESCOPE_OT_reconstruct(bpy.types.Operator):
    """Reconstruct the take's per-frame point clouds (pairwise and triplet) and show them animated"""

    bl_idname = "chutescope.reconstruct"
    bl_label = "Reconstruct"
    bl_options = {"REGISTER"}

    _job = None
    _timer = None
    _tracker = None

    @classmethod
    def poll(cls, context):
        reason = take_unavailable(context)
        if reason:
            cls.poll_message_set(reason)
        return reason is None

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
        self._tracker = _Progress()
        job = Job(_reconstruct, run_reconstruction, take.root, frames, state.workers or None, self._tracker)
        state.status, state.message, state.progress = "running", "", ""
        if bpy.app.background:
            return self._finish(context, job.run_blocking())
        self._job = job.start()
        wm = context.window_manager
        self._timer = wm.event_timer_add(0.25, window=context.window)
        wm.modal_handler_add(self)
        return {"RUNNING_MODAL"}

    def modal(self, context, event):
        state = context.scene.chutescope_reconstruction
        if event.type == "ESC":
            self._job.cancel()
        if event.type != "TIMER":
            return {"PASS_THROUGH"}
        state.progress = self._tracker.text or f"{self._job.done_units} steps done"
        context.workspace.status_text_set(f"ChuteScope: reconstructing — {state.progress} (Esc to cancel)")
        for area in context.screen.areas if context.screen else ():
            if area.type == "VIEW_3D":
                area.tag_redraw()
        if not self._job.finished:
            return {"PASS_THROUGH"}
        context.window_manager.event_timer_remove(self._timer)
        context.workspace.status_text_set(None)
        return self._finish(context, self._job)

    def _finish(self, context, job):
        state = context.scene.chutescope_reconstruction
        state.progress = ""
        if isinstance(job.error, Cancelled):
            state.status = "cancelled"
            state.message = "Cancelled; the frames finished so far are kept and a new run resumes after them"
            self.report({"WARNING"}, state.message)
            return {"CANCELLED"}
        if job.error is not None:
            msg = _error_text(job.error)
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


class CHUTESCOPE_OT_import_clouds(bpy.types.Operator):
    """Show the point clouds already reconstructed for the take (analysis/clouds), animated"""

    bl_idname = "chutescope.import_clouds"
    bl_label = "Import Clouds"
    bl_options = {"REGISTER"}  # no undo step: it would copy clouds of millions of points

    @classmethod
    def poll(cls, context):
        reason = take_unavailable(context)
        if reason:
            cls.poll_message_set(reason)
        return reason is None

    def execute(self, context):
        try:
            take = scene_take(context.scene)
        except ChuteScopeError as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        return import_clouds(self, context, take)


CLASSES = (CHUTESCOPE_OT_reconstruct, CHUTESCOPE_OT_import_clouds)
