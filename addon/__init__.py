"""Blender glue: registration of properties, operators and panels."""
import bpy

from . import properties
from ..operators import calibrate_rig, import_take, look_through, reconstruct, track
from ..operators import fea, products
from ..panels import calibration_panel, reconstruction_panel, take_panel, tracking_panel
from ..panels import fea_panel, products_panel

_MODULES = (properties, import_take, look_through, calibrate_rig, reconstruct, track, take_panel, calibration_panel,
            reconstruction_panel, tracking_panel, products, products_panel, fea, fea_panel)


def register():
    for module in _MODULES:
        for cls in module.CLASSES:
            bpy.utils.register_class(cls)
        if hasattr(module, "register"):
            module.register()


def unregister():
    for module in reversed(_MODULES):
        if hasattr(module, "unregister"):
            module.unregister()
        for cls in reversed(module.CLASSES):
            bpy.utils.unregister_class(cls)
