"""Import Take: a take folder becomes calibrated, synchronized cameras with their footage."""
import bpy
from bpy_extras.io_utils import ImportHelper

from ..core.errors import ChuteScopeError
from ..core.footage.take import load_take


class CHUTESCOPE_OT_import_take(bpy.types.Operator, ImportHelper):
    """Import a take (take.toml): calibrated cameras, footage as their backgrounds, the time base"""

    bl_idname = "chutescope.import_take"
    bl_label = "Import Take"
    bl_options = {"REGISTER", "UNDO"}

    filename_ext = ".toml"
    filter_glob: bpy.props.StringProperty(default="take.toml;*.toml", options={"HIDDEN"})
    footage: bpy.props.BoolProperty(name="Footage", default=True,
                                    description="Show each camera's footage as its background")

    def execute(self, context):
        from ..addon.preferences import footage_cache_dir, settings
        from ..addon.scene_builder import build_take_scene

        state = context.scene.chutescope
        try:
            take = load_take(self.filepath)
            built = build_take_scene(take, context.scene, footage=self.footage,
                                     footage_dir=footage_cache_dir(settings(context), take))
        except ChuteScopeError as exc:
            state.status, state.message = "failed", str(exc)
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        except Exception as exc:  # never a traceback pop-up: report and keep Blender running
            state.status, state.message = "failed", f"{type(exc).__name__}: {exc}"
            self.report({"ERROR"}, f"Import Take failed: {type(exc).__name__}: {exc}")
            return {"CANCELLED"}
        for note in built["notes"]:
            self.report({"WARNING"}, note)
        tb = built["time_base"]
        self.report({"INFO"}, f"Imported {take.name}: {len(built['cameras'])} cameras, {tb['n_sets']} frame sets, "
                              f"{sum(c['dropped_frames'] for c in tb['cameras'])} dropped frames")
        return {"FINISHED"}


CLASSES = (CHUTESCOPE_OT_import_take,)
