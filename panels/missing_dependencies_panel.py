"""The only panel shown when packages the core needs are missing: what is missing and how to get them."""
import bpy

from ..addon.preferences import draw_dependencies
from .base import ChuteScopePanel


class CHUTESCOPE_PT_missing_dependencies(ChuteScopePanel, bpy.types.Panel):
    bl_label = "ChuteScope needs packages"
    bl_idname = "CHUTESCOPE_PT_missing_dependencies"

    def draw(self, context):
        self.layout.label(text="ChuteScope cannot run yet", icon="ERROR")
        draw_dependencies(self.layout.box())


CLASSES = (CHUTESCOPE_PT_missing_dependencies,)
