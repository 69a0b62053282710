"""Look through one of the take's cameras, with its footage behind the view."""
import bpy


class CHUTESCOPE_OT_look_through(bpy.types.Operator):
    """Make this camera the scene camera and look through it in the 3D views"""

    bl_idname = "chutescope.look_through"
    bl_label = "Look Through Camera"
    bl_options = {"REGISTER", "UNDO"}

    camera: bpy.props.StringProperty(name="Camera")

    def execute(self, context):
        obj = context.scene.objects.get(self.camera)
        if obj is None or obj.type != "CAMERA":
            self.report({"ERROR"}, f"no camera named {self.camera!r} in this scene; import the take again")
            return {"CANCELLED"}
        context.scene.camera = obj
        size = obj.get("chutescope_size")
        if size:
            context.scene.render.resolution_x, context.scene.render.resolution_y = int(size[0]), int(size[1])
        aspect = obj.get("chutescope_pixel_aspect")
        if aspect:
            context.scene.render.pixel_aspect_x, context.scene.render.pixel_aspect_y = float(aspect[0]), float(aspect[1])
        for area in (context.screen.areas if context.screen else []):
            if area.type == "VIEW_3D":
                area.spaces.active.region_3d.view_perspective = "CAMERA"
        return {"FINISHED"}


CLASSES = (CHUTESCOPE_OT_look_through,)
