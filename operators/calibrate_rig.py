"""Calibrate Rig: fit the rig from the take's board footage and update the cameras in place."""
import bpy

from ..addon.job_operator import JobProgress, ModalJobOperator, job_failed, step_running
from ..addon.compat import show_behind_the_scene
from ..addon.jobs import Job
from ..addon.take_cache import scene_take
from ..core.errors import ChuteScopeError
from ..core.jobs import run_job_at


def calibration_unavailable(context) -> str | None:
    """Why the operator cannot run now, or None."""
    state = context.scene.chutescope
    if not state.take_path:
        return "Import a take first"
    try:
        take = scene_take(context.scene)
    except ChuteScopeError as exc:
        return str(exc)
    if not take.calibration_board or not take.calibration_sources:
        return "The take has no [calibration_footage] (board and footage) in take.toml"
    return None


class CHUTESCOPE_OT_calibrate_rig(ModalJobOperator, bpy.types.Operator):
    """Calibrate every camera and the camera poses from the take's target-board footage"""

    bl_idname = "chutescope.calibrate_rig"
    bl_label = "Calibrate Rig"
    bl_options = {"REGISTER"}
    job_label = "calibrating rig"

    job_step = "chutescope_calibration"

    @classmethod
    def poll(cls, context):
        reason = calibration_unavailable(context) or step_running(context, cls.job_step)
        if reason:
            cls.poll_message_set(reason)
        return reason is None

    def execute(self, context):
        take = scene_take(context.scene)
        state = context.scene.chutescope_calibration
        self._tracker = JobProgress()
        from ..addon.preferences import job_workers, settings

        job = Job(run_job_at, "calibrate", str(take.file),
                  {"model": state.model, "workers": job_workers(0, settings(context))}, on_progress=self._tracker)
        state.status, state.message = "running", ""
        return self.start_job(context, job)

    def finish_job(self, context, job):
        from ..addon.scene_builder import apply_camera, take_cameras

        state = context.scene.chutescope_calibration
        failed = job_failed(self, state, job, "Calibrate Rig", "Cancelled; nothing was changed")
        if failed is not None:
            return failed
        result = job.result
        report = result.report
        objects = take_cameras(context.scene)
        for cam in result.rig:
            if cam.name in objects:
                apply_camera(objects[cam.name], cam)
        state.status, state.rms_px = "done", report["rms_px"]
        state.report_path = str(scene_take(context.scene).paths.calibration / "report.json")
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
        state = context.scene.chutescope_calibration
        if state.status != "done":
            cls.poll_message_set("Calibrate the rig first")
            return False
        return True

    def execute(self, context):
        from ..addon.scene_builder import take_cameras
        from ..core.calibration.calibration_overlay import write_overlays

        take = scene_take(context.scene)
        showing = context.scene.chutescope_calibration.showing_detections
        try:
            first = {} if showing else write_overlays(take.paths.calibration, take.calibration_sources,
                                                      take.calibration_board)
        except (ChuteScopeError, OSError, ValueError) as exc:
            self.report({"ERROR"}, f"Show Detections failed: {exc}")
            return {"CANCELLED"}
        for name, obj in take_cameras(context.scene).items():
            backgrounds = obj.data.background_images
            overlay = next((bg for bg in backgrounds if bg.clip and bg.clip.name.endswith(":detections")), None)
            if not showing and name in first:
                if overlay is None:
                    overlay = backgrounds.new()
                    overlay.source = "MOVIE_CLIP"
                    overlay.clip = bpy.data.movieclips.load(str(first[name]))
                    overlay.clip.name = f"{name}:detections"
                    overlay.frame_method = "STRETCH"
                    show_behind_the_scene(overlay)
                overlay.clip.frame_start = 0
                overlay.show_background_image = True
                obj.data.show_background_images = True
            for bg in backgrounds:  # the take's footage: hidden while the detections show
                if not (bg.clip and bg.clip.name.endswith(":detections")):
                    bg.show_background_image = showing
            if showing and overlay is not None:
                overlay.show_background_image = False
        context.scene.chutescope_calibration.showing_detections = not showing
        self.report({"INFO"}, "Showing calibration detections" if not showing else "Showing the take's footage")
        return {"FINISHED"}


CLASSES = (CHUTESCOPE_OT_calibrate_rig, CHUTESCOPE_OT_show_detections)
