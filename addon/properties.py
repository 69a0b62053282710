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


class ChuteScopeCameraResult(bpy.types.PropertyGroup):
    name: bpy.props.StringProperty(name="Camera")
    rms_px: bpy.props.FloatProperty(name="RMS", description="Reprojection error of the calibration, pixels")
    views: bpy.props.IntProperty(name="Views", description="Board views used")
    fx: bpy.props.FloatProperty(name="fx")
    fy: bpy.props.FloatProperty(name="fy")


class ChuteScopeCalibrationState(bpy.types.PropertyGroup):
    status: bpy.props.StringProperty(name="Status", default="not run")
    message: bpy.props.StringProperty(name="Message")
    rms_px: bpy.props.FloatProperty(name="RMS", description="Reprojection error over all points, pixels")
    warn_px: bpy.props.FloatProperty(name="Warn above", default=0.5, min=0.0,
                                     description="Warn when a camera's reprojection error exceeds this, pixels")
    model: bpy.props.EnumProperty(name="Distortion", default="k1k2p1p2k3", items=[
        ("k1k2", "k1 k2", "Radial, two terms"), ("k1k2p1p2", "k1 k2 p1 p2", "Radial and tangential"),
        ("k1k2p1p2k3", "k1 k2 p1 p2 k3", "OpenCV's five-term model"), ("rational", "Rational", "k1..k6, p1 p2")])
    report_path: bpy.props.StringProperty(name="Report", subtype="FILE_PATH")
    progress: bpy.props.StringProperty(name="Progress")
    showing_detections: bpy.props.BoolProperty(name="Showing detections", default=False)
    cameras: bpy.props.CollectionProperty(type=ChuteScopeCameraResult)


CLASSES = (ChuteScopeSceneState, ChuteScopeCameraResult, ChuteScopeCalibrationState)


def register():
    bpy.types.Scene.chutescope = bpy.props.PointerProperty(type=ChuteScopeSceneState)
    bpy.types.Scene.chutescope_calibration = bpy.props.PointerProperty(type=ChuteScopeCalibrationState)


def unregister():
    del bpy.types.Scene.chutescope_calibration
    del bpy.types.Scene.chutescope
