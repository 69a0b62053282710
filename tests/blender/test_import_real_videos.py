"""Caliscope's real four-camera videos import as clips behind calibrated cameras."""
import pytest

bpy = pytest.importorskip("bpy")

from ..core.geometry.test_real_caliscope import caliscope_take  # noqa: E402,F401  (fixture)


def test_real_videos_become_camera_backgrounds(clean_blend, caliscope_take):
    from chutescope.addon.scene_builder import build_take_scene

    built = build_take_scene(caliscope_take, bpy.context.scene)
    assert sorted(built["cameras"]) == ["cam_0", "cam_1", "cam_2", "cam_3"]
    for name, obj in built["cameras"].items():
        clip = obj.data.background_images[0].clip
        assert bpy.path.abspath(clip.filepath).endswith(f"{name}.mp4")  # used as is, not copied
        assert tuple(clip.size) == (1280, 720) and clip.frame_duration == 48 and clip.frame_start == 0
    assert bpy.context.scene.frame_end == 47
    assert not (caliscope_take.analysis_dir / "blender" / "footage").exists()
