"""Calibrate Rig: fit the rig from the take's board footage and update the cameras in place."""
import bpy

from ..addon.jobs import Cancelled, Job
from ..core.errors import ChuteScopeError
from ..core.take import load_take


def _calibrate(take, model, progress=None):
    from ..core.calibration_job import run_calibration

    # worker processes are not started from inside Blender: detection runs in this job's thread
    return run_calibration(take.analysis_dir / "calibration", take.calibration_board,
                           {n: str(p) for n, p in take.calibration_sources.items()},
                           timestamps={n: str(p) for n, p in take.calibration_timestamps.items()} or None,
                           model=model, workers=1, progress=progress)


def calibration_unavailable(context) -> str | None:
    """Why the operator cannot run now, or None."""
    state = context.scene.chutescope
    if not state.take_path:
        return "Import a take first"
    try:
        take = load_take(state.take_path)
    except ChuteScopeError as exc:
        return str(exc)
    if not take.calibration_board or not take.calibration_sources:
        return "The take has no [calibration_footage] (board and footage) in take.toml"
    return None


class CHUTESCOPE_OT_calibrate_rig(bpy.types.Operator):
    """Calibrate every camera and the camera poses from the take's target-board footage"""

    bl_idname = "chutescope.calibrate_rig"
    bl_label = "Calibrate Rig"
    bl_options = {"REGISTER"}

    _job = None
    _timer = None

    @classmethod
    def poll(cls, context):
        reason = calibration_unavailable(context)
        if reason:
            cls.poll_message_set(reason)
        return reason is None

    def execute(self, context):
        take = load_take(context.scene.chutescope.take_path)
        state = context.scene.chutescope_calibration
        job = Job(_calibrate, take, state.model)
        state.status, state.message = "running", ""
        if bpy.app.background:
            return self._finish(context, job.run_blocking())
        self._job = job.start()
        wm = context.window_manager
        self._timer = wm.event_timer_add(0.25, window=context.window)
        wm.modal_handler_add(self)
        return {"RUNNING_MODAL"}

    def modal(self, context, event):
        state = context.scene.chutescope_calibration
        if event.type == "ESC":
            self._job.cancel()
        if event.type != "TIMER":
            return {"PASS_THROUGH"}
        state.progress = f"{self._job.done_units} detection chunks done"
        context.workspace.status_text_set(f"ChuteScope: calibrating rig — {state.progress} (Esc to cancel)")
        if not self._job.finished:
            return {"PASS_THROUGH"}
        context.window_manager.event_timer_remove(self._timer)
        context.workspace.status_text_set(None)
        return self._finish(context, self._job)

    def _finish(self, context, job):
        from ..addon.scene_builder import apply_camera, take_cameras

        state = context.scene.chutescope_calibration
        if isinstance(job.error, Cancelled):
            state.status, state.message = "cancelled", "Cancelled; nothing was changed"
            self.report({"WARNING"}, state.message)
            return {"CANCELLED"}
        if job.error is not None:
            msg = str(job.error) if isinstance(job.error, ChuteScopeError) else \
                f"{type(job.error).__name__}: {job.error}"
            state.status, state.message = "failed", msg
            self.report({"ERROR"}, f"Calibrate Rig failed: {msg}")
            return {"CANCELLED"}
        result = job.result
        report = result.report
        objects = take_cameras(context.scene)
        for cam in result.rig:
            if cam.name in objects:
                apply_camera(objects[cam.name], cam)
        state.status, state.rms_px = "done", report["rms_px"]
        state.report_path = str(load_take(context.scene.chutescope.take_path).analysis_dir / "calibration" / "report.json")
        state.cameras.clear()
        worst = []
        for c in report["cameras"]:
            item = state.cameras.add()
            item.name, item.rms_px, item.views, item.fx, item.fy = c["name"], c["rms_px"], c["views_used"], c["fx"], c["fy"]
            if c["rms_px"] > state.warn_px:
                worst.append(f"{c['name']} {c['rms_px']:.2f} px")
        state.message = "; ".join(report["warnings"])
        if worst:
            self.report({"WARNING"}, f"reprojection error above {state.warn_px:.2f} px: {', '.join(worst)}")
        self.report({"INFO"}, f"Rig calibrated: RMS {report['rms_px']:.3f} px; cameras updated")
        return {"FINISHED"}


CLASSES = (CHUTESCOPE_OT_calibrate_rig,)
