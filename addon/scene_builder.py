"""Build the Blender scene of a take: a collection, calibrated cameras, footage behind them."""
from __future__ import annotations

import bpy
from mathutils import Matrix

from ..core.footage.aligned_footage import prepare_aligned_footage
from ..core.geometry.blender_camera import blender_camera_params, gimbal_animation
from ..core.footage.take import Take
from .compat import set_principal_point_px, show_behind_the_scene
from ..core.footage.timebase import blender_fps

COLLECTION_PREFIX = "ChuteScope "


def _replace_collection(scene: bpy.types.Scene, name: str) -> bpy.types.Collection:
    """A fresh collection `name` linked to the scene (an earlier import of the take is removed)."""
    old = bpy.data.collections.get(name)
    if old is not None:
        for obj in list(old.all_objects):
            data = obj.data
            bpy.data.objects.remove(obj, do_unlink=True)
            if data is not None and data.users == 0:
                if isinstance(data, bpy.types.Camera):
                    bpy.data.cameras.remove(data)
        for child in list(old.children):
            bpy.data.collections.remove(child)
        bpy.data.collections.remove(old)
    coll = bpy.data.collections.new(name)
    scene.collection.children.link(coll)
    return coll


def _load_clip(path: str, name: str) -> bpy.types.MovieClip:
    for clip in bpy.data.movieclips:
        if bpy.path.abspath(clip.filepath) == path:
            bpy.data.movieclips.remove(clip)
            break
    clip = bpy.data.movieclips.load(path)
    clip.name = name
    return clip


def _mirror_distortion(clip: bpy.types.MovieClip, params) -> None:
    tc = clip.tracking.camera
    tc.sensor_width = params.sensor_width_mm
    tc.units = "PIXELS"
    tc.pixel_aspect = params.pixel_aspect[0] / params.pixel_aspect[1]  # = fy / fx, libmv's y scale
    tc.focal_length_pixels = params.focal_px
    set_principal_point_px(tc, params.principal_point_px)
    tc.distortion_model = "BROWN"
    tc.brown_k1, tc.brown_k2, tc.brown_k3, tc.brown_k4 = params.brown_k
    tc.brown_p1, tc.brown_p2 = params.brown_p


def add_camera(cam, coll: bpy.types.Collection, params=None):
    """A Blender camera object that images exactly like the OpenCV camera `cam` (undistorted)."""
    data = bpy.data.cameras.new(cam.name)
    data.sensor_fit = "HORIZONTAL"
    data.clip_start, data.clip_end = 0.05, 1.0e4
    obj = bpy.data.objects.new(cam.name, data)
    obj["chutescope_role"] = "camera"
    obj["chutescope_camera"] = cam.name
    coll.objects.link(obj)
    apply_camera(obj, cam, params)
    return obj, data


def apply_camera(obj: bpy.types.Object, cam, params=None) -> None:
    """Set an existing Blender camera to the OpenCV camera `cam`: pose, lens, shifts, and the
    distortion of the clip behind it (used on import and when a calibration updates the rig)."""
    params = params or blender_camera_params(cam)
    data = obj.data
    data.sensor_width = params.sensor_width_mm
    data.lens = params.lens_mm
    data.shift_x, data.shift_y = params.shift_x, params.shift_y
    obj.matrix_world = Matrix(params.matrix_world.tolist())
    obj["chutescope_K"] = cam.K.ravel().tolist()
    obj["chutescope_dist"] = cam.dist.tolist()
    obj["chutescope_size"] = [cam.width, cam.height]
    obj["chutescope_pixel_aspect"] = list(params.pixel_aspect)
    for bg in data.background_images:
        if bg.source == "MOVIE_CLIP" and bg.clip is not None:
            _mirror_distortion(bg.clip, params)


def take_cameras(scene: bpy.types.Scene) -> dict[str, bpy.types.Object]:
    """The take's camera objects in the scene, by rig camera name."""
    return {o["chutescope_camera"]: o for o in scene.objects if o.get("chutescope_role") == "camera"}


def set_render_frame(scene: bpy.types.Scene, cam) -> None:
    """Resolution and pixel aspect of `cam` (Blender has one per scene)."""
    params = blender_camera_params(cam)
    scene.render.resolution_x, scene.render.resolution_y = cam.width, cam.height
    scene.render.resolution_percentage = 100
    scene.render.pixel_aspect_x, scene.render.pixel_aspect_y = params.pixel_aspect


def _animate_gimbal(obj, data, moving, notes: list) -> None:
    """Key a gimbal camera's pointing (and zoom) from its recorded azimuth/elevation."""
    from .animation import key_pose, key_property

    key_pose(obj, moving.frames, moving.location, moving.quaternion, action_name=f"{obj.name} gimbal")
    if moving.lens_mm is not None:
        key_property(data, "lens", moving.frames, moving.lens_mm, action_name=f"{obj.name} zoom")
    obj["chutescope_gimbal"] = True
    if len(moving.frames) == 0:
        notes.append(f"{obj.name}: its gimbal file has no pointing for any frame set")


def build_take_scene(take: Take, scene: bpy.types.Scene | None = None, *, footage: bool = True,
                     footage_dir=None) -> dict:
    """Cameras, clips and the rig frame of `take` in `scene`. Returns what was built. The
    re-timed display footage goes to footage_dir (default TAKE/analysis/blender/footage)."""
    scene = scene or bpy.context.scene
    rig = take.rig
    tb = take.time_base
    take.validate()
    aligned = prepare_aligned_footage(take, footage_dir) if footage else {}

    fps, fps_base = blender_fps(tb.fps)
    scene.render.fps, scene.render.fps_base = fps, fps_base
    scene.frame_start, scene.frame_end = 0, tb.n_sets - 1
    first = rig[0]
    set_render_frame(scene, first)
    notes = []

    coll = _replace_collection(scene, COLLECTION_PREFIX + take.name)
    R_rig, origin = rig.rig_frame()
    rig_empty = bpy.data.objects.new("Rig frame", None)
    rig_empty.empty_display_type = "ARROWS"
    rig_empty.empty_display_size = 0.3
    M = Matrix.Identity(4)
    for i in range(3):
        for j in range(3):
            M[i][j] = R_rig[j][i]  # columns are the rig axes in world coordinates
        M[i][3] = origin[i]
    rig_empty.matrix_world = M
    rig_empty["chutescope_role"] = "rig_frame"
    coll.objects.link(rig_empty)

    cameras = {}
    for cam in rig:
        params = blender_camera_params(cam)
        if cam.size != first.size:
            notes.append(f"{cam.name} is {cam.width}x{cam.height}; the scene renders at {first.width}x{first.height}")
        obj, data = add_camera(cam, coll, params)
        if cam.name in aligned:
            footage_info = aligned[cam.name]
            clip = _load_clip(str(footage_info.path), f"{take.name}:{cam.name}")
            clip.frame_start = footage_info.first_set_frame
            _mirror_distortion(clip, params)
            if params.distortion_fit_max_px > 0:
                notes.append(f"{cam.name}: rational distortion mirrored as Brown, worst error "
                             f"{params.distortion_fit_max_px:.3f} px")
            bg = data.background_images.new()
            bg.source = "MOVIE_CLIP"
            bg.clip = clip
            bg.frame_method = "STRETCH"
            show_behind_the_scene(bg)
            bg.clip_user.use_render_undistorted = True
            data.show_background_images = True
            obj["chutescope_missing_sets"] = footage_info.n_missing
        moving = gimbal_animation(take, cam.name)
        if moving is not None:
            _animate_gimbal(obj, data, moving, notes)
        cameras[cam.name] = obj
    scene.camera = cameras[first.name]

    state = scene.chutescope if hasattr(scene, "chutescope") else None
    summary = tb.summary()
    if state is not None:
        state.take_path = str(take.file)
        state.take_name = take.name
        state.n_sets = tb.n_sets
        state.dropped_frames = sum(c["dropped_frames"] for c in summary["cameras"])
        state.status = "done"
        state.message = "; ".join(notes)
    scene["chutescope_take"] = str(take.file)
    return {"collection": coll, "cameras": cameras, "rig_frame": rig_empty, "notes": notes, "time_base": summary}
