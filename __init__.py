"""ChuteScope: photogrammetric analysis of parachute tests (Blender extension entry point).

Importing this package never imports bpy: the headless core, the command line and the tests
import it as `chutescope`. Blender calls register()/unregister(). Blender 4.2+ reads blender_manifest.toml (an extension);
older Blender (Debian's 3.4) loads it as a legacy add-on from bl_info.
"""
import os as _os

# first, before anything reads an image: OpenCV's OpenEXR codec on unless the user set the switch
# (core/footage/exr.py, whose enable() does the same; no relative import here, pytest imports this file alone)
_os.environ.setdefault("OPENCV_IO_ENABLE_OPENEXR", "1")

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
