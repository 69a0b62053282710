"""ChuteScope: photogrammetric analysis of parachute tests (Blender extension entry point).

Importing this package never imports bpy: the headless core, the command line and the tests
import it as `chutescope`. Blender calls register()/unregister(). Blender 4.2+ reads blender_manifest.toml (an extension);
older Blender (Debian's 3.4) loads it as a legacy add-on from bl_info.
"""

bl_info = {
    "name": "ChuteScope",
    "author": "ChuteScope developers",
    "version": (0, 1, 0),
    "blender": (3, 4, 0),
    "location": "3D View > Sidebar > ChuteScope",
    "description": "Measure parachute tests from synchronized multi-camera video",
    "category": "Camera",
}


def register():
    from .registration import register as _register
    _register()


def unregister():
    from .registration import unregister as _unregister
    _unregister()
