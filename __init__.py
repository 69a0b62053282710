"""ChuteScope: photogrammetric analysis of parachute tests (Blender extension entry point).

Importing this package never imports bpy: the headless core, the command line and the tests
import it as `chutescope`. Blender calls register()/unregister().
"""


def register():
    from .addon import register as _register
    _register()


def unregister():
    from .addon import unregister as _unregister
    _unregister()
