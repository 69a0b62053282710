"""Blender cameras built from OpenCV cameras image points exactly where the core projects them."""
import numpy as np
import pytest

bpy = pytest.importorskip("bpy")
from bpy_extras.object_utils import world_to_camera_view  # noqa: E402
from mathutils import Vector  # noqa: E402

from chutescope.core.geometry.blender_camera import camera_from_matrix_world, camera_view_to_pixels  # noqa: E402
from chutescope.core.geometry.camera import Camera  # noqa: E402


def _random_camera(rng, name, width, height, fy_over_fx):
    import cv2

    fx = rng.uniform(0.8, 1.6) * width
    K = [[fx, 0, width / 2 + rng.uniform(-0.08, 0.08) * width],
         [0, fx * fy_over_fx, height / 2 + rng.uniform(-0.08, 0.08) * height], [0, 0, 1]]
    R = cv2.Rodrigues(rng.normal(0, 0.6, 3))[0]
    return Camera(name, width, height, K, [-0.1, 0.02, 0.001, -0.001, 0.0], R, rng.normal(0, 1.0, 3))


@pytest.mark.parametrize("width,height,fy_over_fx", [(640, 480, 1.0), (3840, 2400, 0.982), (1280, 720, 1.037),
                                                     (481, 301, 1.2)])
def test_world_to_camera_view_matches_core_projection(clean_blend, width, height, fy_over_fx):
    from chutescope.addon.scene_builder import add_camera, set_render_frame

    rng = np.random.default_rng(width)
    cam = _random_camera(rng, "cam", width, height, fy_over_fx)
    scene = bpy.context.scene
    coll = bpy.data.collections.new("t")
    scene.collection.children.link(coll)
    obj, _ = add_camera(cam, coll)
    set_render_frame(scene, cam)
    bpy.context.view_layer.update()

    # points spread over the whole image, at several depths, in front of the camera
    uv = np.stack([rng.uniform(0, width - 1, 300), rng.uniform(0, height - 1, 300)], -1)
    depth = rng.uniform(0.5, 80.0, 300)
    pinhole = cam.copy(dist=np.zeros(5))
    X = pinhole.unproject(uv, depth=depth)
    core_px = pinhole.project(X)
    ndc = np.array([list(world_to_camera_view(scene, obj, Vector(p)))[:2] for p in X])
    blender_px = camera_view_to_pixels(ndc, width, height)
    err = np.linalg.norm(blender_px - core_px, axis=1)
    print(f"{width}x{height} fy/fx={fy_over_fx}: worst disagreement {err.max():.2e} px")
    assert err.max() < 0.01, f"worst disagreement {err.max():.4f} px"
    # and the pose survives the trip through Blender's float32 matrix
    R, t = camera_from_matrix_world(np.array(obj.matrix_world))
    assert np.abs(R - cam.R).max() < 1e-6
    assert np.abs(t - cam.t).max() < 1e-5
