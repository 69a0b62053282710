"""FEA overlay: Overlay FEA (core.jobs' fea-overlay: the FEA comparison and what the overlay shows,
in a worker, then the collection "ChuteScope FEA": the FEA canopy keyed to each frame's alignment
and the measured cloud coloured by signed distance) and Compare Moved Overlay (the current
frame compared again under the FEA object's matrix as the user left it)."""
from __future__ import annotations

import bpy
import numpy as np

from ..addon.job_operator import CoreJobOperator, run_step, step_running

def _mm(x, sign: str = "+") -> str:
    return "—" if x is None or not np.isfinite(x) else f"{1e3 * x:{sign}.1f} mm"


class CHUTESCOPE_OT_overlay_fea(CoreJobOperator, bpy.types.Operator):
    """Read the FEA canopy, align it to each frame set's measured cloud and compare them
    (TAKE/analysis/fea), then show the FEA surface and the cloud coloured by signed distance"""

    bl_idname = "chutescope.overlay_fea"
    bl_label = "Overlay FEA"
    bl_options = {"REGISTER"}
    job_label = "comparing with the FEA canopy"
    job_step, job_name = "chutescope_fea", "fea-overlay"
    kind = "triplet"

    @classmethod
    def poll(cls, context):
        from ..addon.fea_overlay import overlay_unavailable

        reason = overlay_unavailable(context) or step_running(context, cls.job_step)
        if reason:
            cls.poll_message_set(reason)
        return reason is None

    def job_config(self, context, take):
        return self.job_state(context).job_config(self.kind)

    def show_result(self, context, take, result):
        from ..addon.fea_overlay import build_fea_overlay

        state = self.job_state(context)
        build_fea_overlay(context.scene, result, opacity=state.opacity, take_path=str(take.root))
        summary, window = result["summary"], result["summary"].get("window", {})
        parts = [f"{len(result['frames'])} frames compared"
                 + (f" with {len(result['steps'])} steps" if result["series"] else "") + f" (align {result['align']})",
                 f"window mean {_mm(window.get('mean_signed_m'))}, RMS {_mm(window.get('rms_m'), '')}",
                 f"colours ±{1e3 * result['range_m']:.1f} mm"]
        failed_frames = summary.get("failed", {})
        if failed_frames:
            parts.append(f"{len(failed_frames)} frames not compared")
            for k, why in list(failed_frames.items())[:5]:
                self.report({"WARNING"}, f"FEA frame {k}: {why}")
        state.status, state.message = "done", "; ".join(parts)
        self.report({"INFO"}, "FEA overlay: " + state.message)
        return {"FINISHED"}


class CHUTESCOPE_OT_fea_compare_moved(bpy.types.Operator):
    """Compare the current frame again with the FEA overlay where it is now (move, turn or scale
    the FEA object first): the cloud's colours and the panel's statistics follow, and the new
    placement is keyed at this frame"""

    bl_idname = "chutescope.fea_compare_moved"
    bl_label = "Compare Moved Overlay"
    bl_options = {"REGISTER", "UNDO"}

    @classmethod
    def poll(cls, context):
        from ..addon.fea_overlay import compare_unavailable

        reason = compare_unavailable(context)
        if reason:
            cls.poll_message_set(reason)
        return reason is None

    def execute(self, context):
        return run_step(self, context.scene.chutescope_fea, self.bl_label, self.compare, context)

    def compare(self, context):
        from ..addon.fea_overlay import compare_moved_overlay

        scene, state = context.scene, context.scene.chutescope_fea
        frame = int(scene.frame_current)
        context.view_layer.update()   # the user's edit into matrix_world (keeps unkeyed changes)
        stats, before = compare_moved_overlay(scene, frame)
        was = f" (was {_mm(before['mean_signed_m'])})" if before else ""
        state.status = "done"
        state.message = (f"Frame {frame} under the moved overlay: mean {_mm(stats['mean_signed_m'])}{was}; "
                         f"RMS {_mm(stats['rms_m'], '')}; placement keyed at frame {frame}")
        self.report({"INFO"}, state.message)
        return {"FINISHED"}


CLASSES = (CHUTESCOPE_OT_overlay_fea, CHUTESCOPE_OT_fea_compare_moved)
