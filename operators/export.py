"""Export: the reconstructed clouds as PLY files (every finished frame set, or the current
one), and the take's analysis folder opened in the file manager."""
import bpy

from ..addon.job_operator import CoreJobOperator, TakeOperator
from ..addon.take_cache import scene_take
from ..core.errors import InputError


class CHUTESCOPE_OT_export_clouds(TakeOperator, CoreJobOperator, bpy.types.Operator):
    """Write the reconstructed clouds (pairwise and triplet) as PLY files, one per frame set and kind"""

    bl_idname = "chutescope.export_clouds"
    bl_label = "Export Clouds (PLY)"
    bl_options = {"REGISTER"}
    job_label = "exporting clouds"

    directory: bpy.props.StringProperty(name="Folder", subtype="DIR_PATH",
                                        description="Folder the PLY files are written to")
    current_frame_only: bpy.props.BoolProperty(name="Current Frame Only", default=False,
                                               description="Only the frame set shown now (otherwise every "
                                                           "reconstructed frame set)")

    job_step, job_name = "chutescope_export", "export"

    def invoke(self, context, event):
        if not self.directory:
            self.directory = str(scene_take(context.scene).paths.export / "ply") + "/"
        context.window_manager.fileselect_add(self)
        return {"RUNNING_MODAL"}

    def job_config(self, context, take):
        from ..addon.point_cloud import SCENE_FRAME_OFFSET
        from ..core.reconstruction.cloud_store import finished_frames

        src = take.paths.clouds
        frames = finished_frames(src) if src.is_dir() else []
        k = context.scene.frame_current - SCENE_FRAME_OFFSET
        if self.current_frame_only:
            frames = [f for f in frames if f == k]
        if not frames:
            which = f"frame set {k}" if self.current_frame_only else "any frame set"
            raise InputError(f"no reconstructed clouds for {which}", path=src, fix="run Reconstruct first")
        out_dir = bpy.path.abspath(self.directory) if self.directory else str(take.paths.export / "ply")
        self.job_state(context).folder = out_dir
        return {"out_dir": out_dir, "frames": frames}

    def show_result(self, context, take, result):
        state = self.job_state(context)
        state.status = "done"
        state.message = f"{len(result['files'])} PLY files written to {state.folder}"
        self.report({"INFO"}, state.message)
        return {"FINISHED"}


class CHUTESCOPE_OT_open_analysis_folder(TakeOperator, bpy.types.Operator):
    """Open the take's analysis folder (clouds, tracks, products, report) in the file manager"""

    bl_idname = "chutescope.open_analysis_folder"
    bl_label = "Open Analysis Folder"

    def execute(self, context):
        folder = scene_take(context.scene).analysis_dir
        if not folder.is_dir():
            self.report({"ERROR"}, f"{folder} does not exist yet: run a step first")
            return {"CANCELLED"}
        bpy.ops.wm.path_open(filepath=str(folder))
        return {"FINISHED"}


CLASSES = (CHUTESCOPE_OT_export_clouds, CHUTESCOPE_OT_open_analysis_folder)
