"""Calibrate Rig in Blender (background: the job runs blocking) updates the cameras in place."""
import numpy as np
import pytest

bpy = pytest.importorskip("bpy")


def test_calibrate_rig_operator_updates_cameras(clean_blend, tmp_path):
    from chutescope.core.geometry.rig_io import load_rig
    from chutescope.core.synth.uplook import make_uplook_take

    take = make_uplook_take(tmp_path / "take", width=480, height=300, n_frames=5, drops_per_camera=1,
                            calibration_placements=30).parent
    assert bpy.ops.chutescope.import_take(filepath=str(take / "take.toml"), footage=False) == {"FINISHED"}
    cam2 = bpy.data.objects["cam2"]
    before = np.array(cam2.matrix_world)
    assert bpy.ops.chutescope.calibrate_rig() == {"FINISHED"}
    state = bpy.context.scene.chutescope_calibration
    assert state.status == "done" and 0 < state.rms_px < 0.2 and len(state.cameras) == 3
    truth = load_rig(take / "truth" / "cameras_true.toml")["cam2"]
    R_after = np.array(cam2.matrix_world)[:3, :3] @ np.diag([1, -1, -1])  # Blender -> OpenCV axes
    moved = np.degrees(np.arccos(np.clip((np.trace(before[:3, :3] @ np.linalg.inv(np.array(cam2.matrix_world)[:3, :3])) - 1) / 2, -1, 1)))
    err = np.degrees(np.arccos(np.clip((np.trace(R_after.T @ truth.R.T) - 1) / 2, -1, 1)))
    assert moved > 0.1 and err < 0.05  # the drift is gone: the camera now sits on the true pose
    assert (take / "analysis" / "calibration" / "report.json").is_file()
    # the detections over the calibration footage, behind each camera, and back
    assert bpy.ops.chutescope.show_detections() == {"FINISHED"}
    shown = [bg for bg in cam2.data.background_images if bg.show_background_image]
    assert len(shown) == 1 and shown[0].clip.name == "cam2:detections"
    assert tuple(shown[0].clip.size) == (480, 300)
    assert (take / "analysis" / "calibration" / "overlay" / "cam2" / "000029.png").is_file()
    assert bpy.ops.chutescope.show_detections() == {"FINISHED"}
    assert not any(bg.show_background_image for bg in cam2.data.background_images if bg.clip.name.endswith("detections"))
    # the view failing (its detections gone) is reported, and the calibration stays done
    (take / "analysis" / "calibration" / "detections.json").unlink()
    with pytest.raises(RuntimeError, match="detections"):
        bpy.ops.chutescope.show_detections()
    assert state.status == "done" and bpy.ops.chutescope.show_detections.poll()


def test_calibrate_rig_is_disabled_without_footage(clean_blend):
    assert not bpy.ops.chutescope.calibrate_rig.poll()
