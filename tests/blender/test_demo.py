"""The main job end to end at CI size: synthetic take -> checked time base -> every step of the
pipeline -> .blend whose cameras show the synthetic footage, in sync across the dropped frames,
with the clouds, the vent empty and the product keys."""
import csv
import os

import cv2
import numpy as np
import pytest

bpy = pytest.importorskip("bpy")


def test_demo_builds_a_scene_showing_the_synthetic_footage(tmp_path, capsys):
    from chutescope.cli.main import main
    from chutescope.core.footage.aligned_footage import display_frame
    from chutescope.core.footage.take import load_take

    assert main(["demo", str(tmp_path / "demo"), "--width", "160", "--height", "100", "--frames", "8"]) == 0
    out = capsys.readouterr().out
    assert "resequencing: 6/6 dropped frames recovered, 0 false detections" in out
    take = load_take(tmp_path / "demo" / "take")
    tb = take.time_base
    spread = np.nanmax(tb.residual_s, axis=0) - np.nanmin(tb.residual_s, axis=0)
    assert spread.max() <= 0.5 / tb.fps

    bpy.ops.wm.open_mainfile(filepath=str(tmp_path / "demo" / "scene.blend"))
    scene = bpy.context.scene
    assert (scene.frame_start, scene.frame_end) == (0, 7)
    cams = {o.name: o for o in bpy.data.objects if o.get("chutescope_role") == "camera"}
    assert sorted(cams) == ["cam1", "cam2", "cam3"]
    for c, name in enumerate(tb.camera_names):
        clip = cams[name].data.background_images[0].clip
        assert tuple(clip.size) == (160, 100) and clip.frame_duration == 8
        folder = os.path.dirname(bpy.path.abspath(clip.filepath))
        for k in range(tb.n_sets):
            path = os.path.join(folder, f"{k:06d}.png")
            i = tb.frame_index[c, k]
            if i >= 0:  # Blender frame k shows the camera's recorded frame of set k (12-bit -> 8-bit display)
                src = take.sources[name]
                expected = display_frame(src.read(i), src.full_scale)
                np.testing.assert_array_equal(cv2.imread(path, cv2.IMREAD_UNCHANGED), expected)
                assert expected.max() > 128  # the sky is bright, not 12 bits in a 16-bit range
            else:
                assert os.path.realpath(path).endswith("_missing.png")
    # The Blender camera and its background register: the true vent centre, projected through the
    # Blender camera (pinhole) and distorted by the calibration, falls in the bright vent hole of
    # the footage frame Blender shows (the calibration's small drift stays inside the hole).
    from bpy_extras.object_utils import world_to_camera_view
    from mathutils import Vector

    from chutescope.core.geometry.blender_camera import camera_view_to_pixels

    vent = {int(r["frame"]): [float(r[a]) for a in "xyz"]
            for r in csv.DictReader(open(take.root / "truth" / "vent.csv"))}
    hits = total = 0
    for c, name in enumerate(tb.camera_names):
        cam = take.rig[name]
        for k in range(tb.n_sets):
            scene.frame_set(k)
            ndc = np.array(world_to_camera_view(scene, cams[name], Vector(vent[k])))[:2]
            pinhole_px = camera_view_to_pixels(ndc, cam.width, cam.height)
            u, v = cam.normalized_to_pixels(cam.distort_normalized(cam.copy(dist=np.zeros(5))
                                                                   .pixels_to_normalized(pinhole_px)))
            folder = os.path.dirname(bpy.path.abspath(cams[name].data.background_images[0].clip.filepath))
            img = cv2.imread(os.path.join(folder, f"{k:06d}.png"), cv2.IMREAD_UNCHANGED).astype(float)
            if tb.frame_index[c, k] < 0:
                continue
            around = img[max(0, int(v) - 12):int(v) + 13, max(0, int(u) - 12):int(u) + 13]
            hits += img[int(round(v)), int(round(u))] > 1.3 * np.median(around)
            total += 1
    print(f"vent through Blender cameras lands on the vent hole in {hits}/{total} frames")
    assert total == tb.frame_index.size - 6 and hits >= 0.75 * total
    # the demo ran every step of the uplook pipeline and the scene holds its results
    from chutescope.addon.point_cloud import scene_clouds
    from chutescope.addon.product_keys import products_object
    from chutescope.addon.track_empties import scene_track_objects

    assert "uplook take: reconstruct -> track-vent -> canopy-products -> report" in out
    assert (take.root / "analysis" / "report.html").is_file() and f"report: {take.root}" in out
    assert len(scene_clouds(scene)) == 2
    assert {o["chutescope_track"] for o in scene_track_objects(scene)} == {"vent"}
    keyed = products_object(scene)
    assert keyed is not None and "tilt_deg" in keyed.keys()
    bpy.ops.wm.read_homefile(use_empty=True)
