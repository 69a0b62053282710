"""Reconstruct: the reconstruct job (pose correction and per-frame point clouds, core.jobs) with the
clouds shown as they finish, then the animated clouds; Import Clouds: the clouds already on disk."""
import bpy

from ..addon.job_operator import CoreJobOperator, TakeOperator, run_step
from ..addon.live_clouds import LiveClouds


def import_clouds(operator, context, take) -> set:
    """Build the take's clouds in the scene and report; {'FINISHED'} or {'CANCELLED'}."""
    from ..addon.point_cloud import import_take_clouds, points_in_window

    state = context.scene.chutescope_reconstruction

    def build():
        built = import_take_clouds(take.root, scene=context.scene)
        frame = context.scene.frame_current
        counts = ", ".join(f"{kind} {len(obj.data.vertices):,} points "
                           f"({points_in_window(obj, frame, state.trailing_frames):,} at frame {frame})"
                           for kind, obj in built.items())
        n_frames = max((len(obj.get("chutescope_scene_frames", [])) for obj in built.values()), default=0)
        state.status, state.message = "done", f"{n_frames} frames imported: {counts}"
        operator.report({"INFO"}, f"Imported clouds of {n_frames} frames: {counts}")
        return {"FINISHED"}

    return run_step(operator, state, "Import Clouds", build)


class CHUTESCOPE_OT_reconstruct(TakeOperator, CoreJobOperator, bpy.types.Operator):
    """Reconstruct the take's per-frame point clouds (pairwise and triplet) and show them animated"""

    bl_idname = "chutescope.reconstruct"
    bl_label = "Reconstruct"
    bl_options = {"REGISTER"}
    job_label = "reconstructing"
    job_step = "chutescope_reconstruction"
    job_name, job_what = "reconstruct", "reconstruction"
    job_cancelled = "Cancelled; the frames finished so far are kept and a new run resumes after them"

    def job_config(self, context, take):
        return self.job_state(context).job_config(context)

    def before_start(self, context, take):
        self._live = LiveClouds.last = LiveClouds(take)

    def on_tick(self, context) -> bool:
        return self._live.update(context)

    def show_result(self, context, take, result):
        result = result or {}
        done, failed = result.get("frames_done", []), result.get("frames_failed", [])
        n_done = done if isinstance(done, int) else len(done)
        n_failed = failed if isinstance(failed, int) else len(failed)
        if n_failed:
            self.report({"WARNING"}, f"{n_failed} frames failed (their reasons are in "
                                     f"{result.get('clouds_dir', 'analysis/clouds')}/frame_*.failed.json)")
        self.report({"INFO"}, f"Reconstructed {n_done} frames, {n_failed} failed")
        outcome = import_clouds(self, context, take)
        if outcome == {"FINISHED"}:
            state = self.job_state(context)
            state.message = f"{n_done} frames reconstructed, {n_failed} failed; " + state.message
        return outcome


class CHUTESCOPE_OT_import_clouds(TakeOperator, bpy.types.Operator):
    """Show the point clouds already reconstructed for the take (analysis/clouds), animated"""

    bl_idname = "chutescope.import_clouds"
    bl_label = "Import Clouds"
    bl_options = {"REGISTER"}  # no undo step: it would copy clouds of millions of points

    def execute(self, context):
        from ..addon.take_cache import scene_take

        return run_step(self, context.scene.chutescope_reconstruction, self.bl_label,
                        lambda: import_clouds(self, context, scene_take(context.scene)))


CLASSES = (CHUTESCOPE_OT_reconstruct, CHUTESCOPE_OT_import_clouds)
