"""The main job end to end at CI size: synthetic take -> checked time base -> .blend whose
cameras show the synthetic footage, in sync across the dropped frames."""
import os

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")


def test_demo_builds_a_scene_showing_the_synthetic_footage(tmp_path, capsys):
    from chutescope.cli.main import main
    from chutescope.core.take import load_take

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
            target = os.path.realpath(os.path.join(folder, f"{k:06d}.png"))
            i = tb.frame_index[c, k]
            if i >= 0:  # Blender frame k shows the camera's recorded frame of set k
                assert target == os.path.realpath(take.sources[name].files[i])
            else:
                assert target.endswith("_missing.png")
    bpy.ops.wm.read_homefile(use_empty=True)
