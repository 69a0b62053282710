"""Cancel: stop the running job of a step (as Esc does), keeping what it finished."""
import bpy

from ..addon.job_operator import RUNNING_JOBS, job_key


class CHUTESCOPE_OT_cancel_job(bpy.types.Operator):
    """Stop this step's running job; the frames it finished are kept"""

    bl_idname = "chutescope.cancel_job"
    bl_label = "Cancel"
    bl_options = {"INTERNAL"}

    step: bpy.props.StringProperty(name="Step", description="The step's scene property, e.g. chutescope_reconstruction")

    def execute(self, context):
        job = RUNNING_JOBS.get(job_key(context.scene, self.step))
        state = getattr(context.scene, self.step, None)
        if job is None:
            # a state saved while running, or a job that ended a moment ago: nothing to stop
            if state is not None and state.status == "running":
                state.status, state.progress = "cancelled", ""
                state.message = "No job of this step was running (state saved while it ran); run the step again"
            return {"CANCELLED"}
        job.cancel()
        self.report({"INFO"}, "Cancelling: the frames finished so far are kept")
        return {"FINISHED"}


CLASSES = (CHUTESCOPE_OT_cancel_job,)
