"""Reconstruct: per-frame point clouds of the take (core.reconstruction.reconstruct_job), then the animated
clouds in the scene; Import Clouds: only the second half, for clouds already on disk."""
import bpy

from ..addon.job_operator import JobProgress, ModalJobOperator, TakeOperator, error_text, job_failed
from ..addon.jobs import Job
from ..addon.take_cache import scene_take
from ..core.errors import ChuteScopeError
from ..core.jobs import run_job_at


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


class LiveClouds:
    """The clouds of the frames finished so far, shown while the job runs: rebuilt when new
    frames are on disk, at most every LIVE_PERIOD_S and never more than a tenth of the time
    (a rebuild runs on the main thread)."""

    LIVE_PERIOD_S = 0.5
    last = None   # the latest run's, for its figures

    def __init__(self, take):

        self.clouds_dir = take.paths.clouds
        self.take_root = take.root
        self.shown = None
        self.next_check = 0.0
        self.updates, self.max_update_ms = 0, 0.0   # what the live display cost the main thread

    def update(self, operator, context) -> bool:
        import time

        from ..addon.point_cloud import import_take_clouds
        from ..core.reconstruction.cloud_store import finished_frames

        now = time.perf_counter()
        if now < self.next_check:
            return False
        self.next_check = now + self.LIVE_PERIOD_S
        n = len(finished_frames(self.clouds_dir)) if self.clouds_dir.is_dir() else 0
        if n == 0 or n == self.shown:
            return False
        try:
            import_take_clouds(self.take_root, scene=context.scene)
        except (ChuteScopeError, OSError, ValueError):
            return False  # a frame being written: the next tick tries again
        spent = time.perf_counter() - now
        self.next_check = now + max(self.LIVE_PERIOD_S, 10.0 * spent)
        self.shown = n
        self.updates, self.max_update_ms = self.updates + 1, max(self.max_update_ms, 1000.0 * spent)
        return True


class CHUTESCOPE_OT_reconstruct(TakeOperator, ModalJobOperator, bpy.types.Operator):
    """Reconstruct the take's per-frame point clouds (pairwise and triplet) and show them animated"""

    bl_idname = "chutescope.reconstruct"
    bl_label = "Reconstruct"
    bl_options = {"REGISTER"}
    job_label = "reconstructing"

    job_step = "chutescope_reconstruction"

    def execute(self, context):
        state = context.scene.chutescope_reconstruction
        try:
            take = scene_take(context.scene)
            from ..core.reconstruction.reconstruct_job import run_reconstruction  # noqa: F401  (is the reconstruction there?)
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
        from ..addon.preferences import job_workers, settings, sift_options
        from ..core.reconstruction.reconstruct_job import ReconstructConfig

        prefs = settings(context)
        config = ReconstructConfig()
        config.options.sift = sift_options(prefs)
        workers = job_workers(state.workers, prefs)
        self._tracker = JobProgress()
        self._live = LiveClouds.last = LiveClouds(take)
        config.frames, config.workers, config.scheduler = frames, workers, prefs.scheduler or None
        job = Job(run_job_at, "reconstruct", str(take.file), config, on_progress=self._tracker)
        state.status, state.message, state.progress = "running", "", ""
        return self.start_job(context, job)

    def on_tick(self, context) -> bool:
        return self._live.update(self, context)

    def finish_job(self, context, job):
        state = context.scene.chutescope_reconstruction
        state.progress = ""
        failed = job_failed(self, state, job, "Reconstruct",
                            "Cancelled; the frames finished so far are kept and a new run resumes after them")
        if failed is not None:
            return failed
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
