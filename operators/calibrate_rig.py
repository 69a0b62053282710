"""Calibrate Rig: fit the rig from the take's board footage (core.jobs' calibrate) and update the
cameras in place; Show Detections: the board footage with its detections behind each camera."""
import bpy

from ..addon.job_operator import CoreJobOperator, run_step, step_running
from ..addon.take_cache import scene_take
from ..core.errors import ChuteScopeError


def calibration_unavailable(context) -> str | None:
    """Why the operator cannot run now, or None."""
    if not context.scene.chutescope.take_path:
        return "Import a take first"
    try:
        take = scene_take(context.scene)
    except ChuteScopeError as exc:
        return str(exc)
    if not take.calibration_board or not take.calibration_sources:
        return "The take has no [calibration_footage] (board and footage) in take.toml"
    return None


class CHUTESCOPE_OT_calibrate_rig(CoreJobOperator, bpy.types.Operator):
    """Calibrate every camera and the camera poses from the take's target-board footage"""

    bl_idname = "chutescope.calibrate_rig"
    bl_label = "Calibrate Rig"
    bl_options = {"REGISTER"}
    job_label = "calibrating rig"
    job_step, job_name = "chutescope_calibration", "calibrate"
    job_cancelled = "Cancelled; nothing was changed"

    @classmethod
    def poll(cls, context):
        reason = calibration_unavailable(context) or step_running(context, cls.job_step)
        if reason:
            cls.poll_message_set(reason)
        return reason is None

    def job_config(self, context, take):
        from ..addon.preferences import job_workers, settings

        return {"model": self.job_state(context).model, "workers": job_workers(0, settings(context))}

    def show_result(self, context, take, result):
        from ..addon.scene_builder import apply_camera, take_cameras

        state, report = self.job_state(context), result.report
        objects = take_cameras(context.scene)
        for cam in result.rig:
            if cam.name in objects:
                apply_camera(objects[cam.name], cam)
        state.status, state.rms_px = "done", report["rms_px"]
        state.report_path = str(take.paths.calibration / "report.json")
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


class CHUTESCOPE_OT_show_detections(bpy.types.Operator):
    """Show the calibration footage behind each camera with the detected board points (green) and
    their reprojection through the fitted rig (red); run again to return to the take's footage"""

    bl_idname = "chutescope.show_detections"
    bl_label = "Show Detections"
    bl_options = {"REGISTER"}

    @classmethod
    def poll(cls, context):
        if context.scene.chutescope_calibration.status != "done":
            cls.poll_message_set("Calibrate the rig first")
            return False
        return True

    def execute(self, context):
        from ..addon.calibration_view import toggle_detections

        def toggle():
            shown = toggle_detections(context.scene, scene_take(context.scene))
            self.report({"INFO"}, "Showing calibration detections" if shown else "Showing the take's footage")
            return {"FINISHED"}

        # a failure here is the view's, not the calibration's: the calibration stays done
        return run_step(self, None, self.bl_label, toggle)


CLASSES = (CHUTESCOPE_OT_calibrate_rig, CHUTESCOPE_OT_show_detections)
