"""The lens distortion mirrored into the clip's tracking camera is the calibration's: Blender's
own Movie Distortion node, undistorting footage recorded through the OpenCV model, puts every
dot back where the pinhole camera images it.

The node also translates its whole output by a constant (about one pixel, more when the
principal point is off centre: it re-centres the undistorted frame), so positions are compared
after removing their mean offset. Square pixels only: with fx != fy the node's result matches
neither reading of the tracking camera's pixel aspect (see README, known limits)."""
from dataclasses import replace
import cv2
import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from chutescope.core.geometry.blender_camera import blender_camera_params  # noqa: E402
from chutescope.core.geometry.camera import Camera  # noqa: E402


def _render_undistorted(clip, width, height, out_path):
    scene = bpy.context.scene
    tree = bpy.data.node_groups.new("undistort", "CompositorNodeTree")
    scene.compositing_node_group = tree
    src = tree.nodes.new("CompositorNodeMovieClip")
    src.clip = clip
    dist = tree.nodes.new("CompositorNodeMovieDistortion")
    dist.clip = clip
    dist.inputs["Type"].default_value = "Undistort"
    tree.interface.new_socket("Image", in_out="OUTPUT", socket_type="NodeSocketColor")
    out = tree.nodes.new("NodeGroupOutput")
    tree.links.new(src.outputs["Image"], dist.inputs["Image"])
    tree.links.new(dist.outputs["Image"], out.inputs[0])
    cam = bpy.data.objects.new("render_cam", bpy.data.cameras.new("render_cam"))
    scene.collection.objects.link(cam)
    scene.camera = cam
    r = scene.render
    r.engine = "CYCLES"
    scene.cycles.samples = 1
    r.resolution_x, r.resolution_y, r.resolution_percentage = width, height, 100
    r.use_compositing = True
    r.image_settings.color_mode = "BW"
    r.image_settings.color_depth = "16"
    scene.view_settings.view_transform = "Standard"
    r.filepath = str(out_path)
    bpy.ops.render.render(write_still=True)
    return cv2.imread(str(out_path), cv2.IMREAD_UNCHANGED).astype(float)


def _centroids(img, expected, radius=3):
    found = []
    for u, v in expected:
        iu, iv = int(round(u)), int(round(v))
        patch = img[iv - radius:iv + radius + 1, iu - radius:iu + radius + 1]
        patch = np.clip(patch - np.median(img), 0, None)
        vv, uu = np.mgrid[iv - radius:iv + radius + 1, iu - radius:iu + radius + 1]
        found.append([(patch * uu).sum() / patch.sum(), (patch * vv).sum() / patch.sum()])
    return np.array(found)


def _undistortion_residual(cam, params, tmp_path):
    from chutescope.addon.scene_builder import _mirror_distortion

    W, H = cam.width, cam.height
    pinhole = cam.copy(dist=np.zeros(5))
    ideal = np.stack(np.meshgrid(np.arange(30, W - 29, 26.0), np.arange(24, H - 23, 24.0)), -1).reshape(-1, 2)
    recorded_at = cam.normalized_to_pixels(cam.distort_normalized(pinhole.pixels_to_normalized(ideal)))
    vv, uu = np.mgrid[0:H, 0:W]
    img = np.zeros((H, W))
    for u, v in recorded_at:
        img += np.exp(-((uu - u) ** 2 + (vv - v) ** 2) / (2 * 1.1 ** 2))
    cv2.imwrite(str(tmp_path / "dots.png"), (np.clip(img, 0, 1) * 60000).astype(np.uint16))
    bpy.ops.wm.read_homefile(use_empty=True)
    clip = bpy.data.movieclips.load(str(tmp_path / "dots.png"))
    _mirror_distortion(clip, params)
    out = _render_undistorted(clip, W, H, tmp_path / "undistorted.png")
    offset = _centroids(out, ideal) - ideal
    moved = np.linalg.norm(recorded_at - ideal, axis=1).max()
    return np.linalg.norm(offset - offset.mean(axis=0), axis=1), moved


def test_movie_distortion_node_undoes_the_calibrated_distortion(clean_blend, tmp_path):
    cam = Camera("c", 320, 200, [[260.0, 0, 166.3], [0, 260.0, 95.6], [0, 0, 1]], [-0.22, 0.06, 0.01, -0.008, 0.0])
    params = blender_camera_params(cam)
    err, moved = _undistortion_residual(cam, params, tmp_path)
    print(f"Blender undistortion vs pinhole (mean offset removed): median {np.median(err):.3f} px, "
          f"max {err.max():.3f} px; the distortion moved dots up to {moved:.1f} px")
    assert moved > 5
    # libmv undistorts through an interpolated lookup grid: ~0.3 px at worst is Blender's own precision
    assert np.median(err) < 0.1 and err.max() < 0.35
    # OpenCV's p1, p2 passed straight through would be wrong: the check can tell
    naive, _ = _undistortion_residual(cam, replace(params, brown_p=(cam.dist[2], cam.dist[3])), tmp_path)
    print(f"with OpenCV's p1, p2 unswapped: median {np.median(naive):.3f} px, max {naive.max():.3f} px")
    assert np.median(naive) > 2 * np.median(err) and naive.max() > 1.0
