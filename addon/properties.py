"""Scene-level state of ChuteScope, shown by the panels."""
import bpy


class ChuteScopeSceneState(bpy.types.PropertyGroup):
    take_path: bpy.props.StringProperty(name="Take", subtype="FILE_PATH",
                                        description="take.toml of the take in this scene")
    take_name: bpy.props.StringProperty(name="Take name")
    n_sets: bpy.props.IntProperty(name="Frame sets", description="Synchronized frame sets in the time base")
    dropped_frames: bpy.props.IntProperty(name="Dropped frames",
                                          description="Frames the cameras dropped, found by resequencing")
    status: bpy.props.StringProperty(name="Status", default="not run")
    message: bpy.props.StringProperty(name="Message")


CLASSES = (ChuteScopeSceneState,)


def register():
    bpy.types.Scene.chutescope = bpy.props.PointerProperty(type=ChuteScopeSceneState)


def unregister():
    del bpy.types.Scene.chutescope
