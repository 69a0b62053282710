"""Import Take builds cameras with footage that stays aligned across dropped frames."""
import os

import cv2
import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from chutescope.core.footage.take import create_take  # noqa: E402

from ..core.footage.test_take import ANIPOSE_TOML, _png_folder  # noqa: E402


@pytest.fixture
def take_with_drop(tmp_path):
    root = tmp_path / "rec"
    root.mkdir()
    (root / "calibration.toml").write_text(ANIPOSE_TOML)
    _png_folder(root / "left", 10)
    _png_folder(root / "right", 9, start=100)  # the right camera dropped slot 4
    slots = [0, 1, 2, 3, 5, 6, 7, 8, 9]
    (root / "right.csv").write_text("frame,time_s\n" + "".join(f"{i},{s / 50 + 3e-6:.9f}\n" for i, s in enumerate(slots)))
    (root / "left.csv").write_text("frame,time_s\n" + "".join(f"{i},{i / 50:.9f}\n" for i in range(10)))
    return create_take(tmp_path / "take", calibration=root / "calibration.toml",
                       sources={"left": root / "left", "right": root / "right"},
                       timestamps={"left": root / "left.csv", "right": root / "right.csv"}, fps=50.0)


def test_import_take_operator_builds_synchronized_scene(clean_blend, take_with_drop):
    result = bpy.ops.chutescope.import_take(filepath=str(take_with_drop.file))
    assert result == {"FINISHED"}
    scene = bpy.context.scene
    assert (scene.frame_start, scene.frame_end) == (0, 9)
    assert scene.render.fps / scene.render.fps_base == pytest.approx(50.0)
    assert scene.chutescope.dropped_frames == 1 and scene.chutescope.n_sets == 10
    coll = bpy.data.collections[f"ChuteScope {take_with_drop.name}"]
    cams = {o.name: o for o in coll.objects if o.type == "CAMERA"}
    assert set(cams) == {"left", "right"}
    rig_frame = coll.objects["Rig frame"]
    centre = (np.array(cams["left"].matrix_world.translation) + np.array(cams["right"].matrix_world.translation)) / 2
    np.testing.assert_allclose(np.array(rig_frame.matrix_world.translation), centre, atol=1e-6)
    for name, obj in cams.items():
        bg = obj.data.background_images[0]
        assert bg.source == "MOVIE_CLIP" and obj.data.show_background_images
        clip = bg.clip
        assert tuple(clip.size) == (64, 48)
        assert clip.frame_start == 0 and clip.frame_duration == 10
        tc = clip.tracking.camera
        assert tc.distortion_model == "BROWN"
        assert tc.brown_k1 == pytest.approx(take_with_drop.rig[name].dist[0])
    # footage frame k belongs to set k: right's set 4 is the missing card, set 5 its 5th recorded image
    folder = os.path.dirname(bpy.path.abspath(cams["right"].data.background_images[0].clip.filepath))
    img5 = cv2.imread(os.path.join(folder, "000005.png"), cv2.IMREAD_UNCHANGED)
    assert img5[0, 0] == 20 + 7 * 4
    assert os.path.realpath(os.path.join(folder, "000004.png")).endswith("_missing.png")
    assert cams["right"]["chutescope_missing_sets"] == 1


def test_import_take_reports_a_bad_take_without_raising(clean_blend, tmp_path):
    (tmp_path / "take.toml").write_text("format = 'chutescope-take/1'\n[take]\ncalibration='nope.toml'\n"
                                        "[[camera]]\nname='a'\nsource='a'\n")
    with pytest.raises(RuntimeError, match="nope.toml"):  # bpy turns a reported ERROR into RuntimeError
        bpy.ops.chutescope.import_take(filepath=str(tmp_path / "take.toml"))
    assert bpy.context.scene.chutescope.status == "failed"
    assert "nope.toml" in bpy.context.scene.chutescope.message
    assert not [c for c in bpy.data.collections if c.name.startswith("ChuteScope")]


def test_blend_command_writes_a_scene_that_reopens(take_with_drop, tmp_path):
    from chutescope.cli.blend_file import build_blend

    out = tmp_path / "scene.blend"
    build_blend(take_with_drop.root, out)
    bpy.ops.wm.open_mainfile(filepath=str(out))
    cams = [o for o in bpy.data.objects if o.get("chutescope_role") == "camera"]
    assert sorted(o.name for o in cams) == ["left", "right"]
    assert all(o.data.background_images[0].clip is not None for o in cams)
    bpy.ops.wm.read_homefile(use_empty=True)


def test_batch_script_runs_under_plain_python(take_with_drop, tmp_path):
    """scripts/blend_take.py is the `blender -b -P` script; with the bpy module it runs as is."""
    import subprocess
    import sys
    from pathlib import Path

    script = Path(__file__).resolve().parents[2] / "scripts" / "blend_take.py"
    out = tmp_path / "batch.blend"
    res = subprocess.run([sys.executable, str(script), str(take_with_drop.root), "-o", str(out)],
                         capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    assert out.is_file() and "2 cameras, 10 frame sets" in res.stdout
    bad = subprocess.run([sys.executable, str(script), str(tmp_path / "nowhere"), "-o", str(tmp_path / "x.blend")],
                         capture_output=True, text=True, timeout=300)
    assert bad.returncode == 2 and "no take.toml" in bad.stderr and not (tmp_path / "x.blend").exists()
