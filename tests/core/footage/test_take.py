"""Takes made from files ChuteScope did not write; every bad input is refused before writing."""
import cv2
import numpy as np
import pytest

from chutescope.core.errors import InputError
from chutescope.core.footage.take import create_take, load_take

# As aniposelib's CameraGroup.dump writes it (toml package style: trailing commas, [metadata]).
ANIPOSE_TOML = """\
[cam_0]
name = "left"
size = [ 64, 48,]
matrix = [ [ 70.5, 0.0, 31.7,], [ 0.0, 71.25, 23.1,], [ 0.0, 0.0, 1.0,],]
distortions = [ -0.12, 0.03, 0.001, -0.0005, 0.0,]
rotation = [ 0.0, 0.0, 0.0,]
translation = [ 0.0, 0.0, 0.0,]

[cam_1]
name = "right"
size = [ 64, 48,]
matrix = [ [ 69.9, 0.0, 32.4,], [ 0.0, 70.8, 24.6,], [ 0.0, 0.0, 1.0,],]
distortions = [ -0.1, 0.02, 0.0, 0.0, 0.0,]
rotation = [ 0.01, -0.2, 0.005,]
translation = [ -0.5, 0.01, 0.02,]

[metadata]
adjusted = false
error = 0.31
"""


def _png_folder(path, n, size=(64, 48), start=0):
    path.mkdir(parents=True)
    for i in range(n):
        img = np.full((size[1], size[0]), 20 + 7 * i, np.uint8)
        cv2.imwrite(str(path / f"img{start + i:04d}.png"), img)
    return path


@pytest.fixture
def external(tmp_path):
    root = tmp_path / "recorded"
    (root).mkdir()
    (root / "calibration.toml").write_text(ANIPOSE_TOML)
    _png_folder(root / "left", 10)
    _png_folder(root / "right", 10, start=100)
    return root


def test_take_from_foreign_anipose_and_png_folders(external, tmp_path):
    take_dir = tmp_path / "take"
    take = create_take(take_dir, calibration=external / "calibration.toml",
                       sources={"left": external / "left", "right": external / "right"}, fps=50.0)
    again = load_take(take_dir)
    assert again.camera_names == ["left", "right"]
    assert not (take_dir / "footage").exists()  # nothing copied
    rig = again.rig
    assert rig["right"].fx == 69.9 and rig["left"].cy == 23.1
    np.testing.assert_allclose(rig["right"].t, [-0.5, 0.01, 0.02])
    tb = again.time_base
    assert tb.n_sets == 10 and tb.fps == 50.0
    assert tb.frame_set(4).frames == {"left": 4, "right": 4}
    assert again.sources["right"].read(3)[0, 0] == 20 + 21
    assert take.analysis_dir == take_dir / "analysis"


def _refused(take_dir, **kwargs):
    with pytest.raises(InputError) as info:
        create_take(take_dir, **kwargs)
    assert not (take_dir / "take.toml").exists(), "nothing may be written when the input is refused"
    return str(info.value)


def test_bad_inputs_are_refused_with_the_file_named(external, tmp_path):
    take_dir = tmp_path / "take"
    cal = external / "calibration.toml"
    good = {"left": external / "left", "right": external / "right"}

    msg = _refused(take_dir, calibration=cal, sources={"left": external / "left", "rite": external / "right"}, fps=50)
    assert "calibration.toml" in msg and "'rite'" in msg and "'right'" in msg

    msg = _refused(take_dir, calibration=cal, sources={"left": external / "left", "right": tmp_path / "x.mp4"}, fps=50)
    assert "x.mp4" in msg and "does not exist" in msg

    small = _png_folder(tmp_path / "small", 10, size=(32, 24))
    msg = _refused(take_dir, calibration=cal, sources={"left": external / "left", "right": small}, fps=50)
    assert "small" in msg and "32x24" in msg and "64x48" in msg and "'right'" in msg

    corrupt = tmp_path / "corrupt.toml"
    corrupt.write_text(ANIPOSE_TOML.replace("[cam_1]", "[cam_1"))
    msg = _refused(take_dir, calibration=corrupt, sources=good, fps=50)
    assert "corrupt.toml" in msg

    nan = tmp_path / "nan.toml"
    nan.write_text(ANIPOSE_TOML.replace("69.9", "nan"))
    msg = _refused(take_dir, calibration=nan, sources=good, fps=50)
    assert "nan.toml" in msg and "NaN" in msg and "'right'" in msg

    stamps = tmp_path / "left.csv"
    stamps.write_text("frame,time_s\n" + "".join(f"{i},{0.02 * i if i != 6 else 0.01}\n" for i in range(10)))
    msg = _refused(take_dir, calibration=cal, sources=good, timestamps={"left": stamps}, fps=50)
    assert "left.csv" in msg and "not increasing" in msg

    msg = _refused(take_dir, calibration=cal, sources=good, timestamps={"middle": stamps}, fps=50)
    assert "'middle'" in msg


def test_corrupt_and_foreign_take_files(tmp_path):
    (tmp_path / "take.toml").write_text('format = "chutescope-take/1"\n[take\n')
    with pytest.raises(InputError, match="not valid TOML") as info:
        load_take(tmp_path)
    assert "take.toml" in str(info.value)
    (tmp_path / "take.toml").write_text('format = "something-else"\n')
    with pytest.raises(InputError, match="format is 'something-else'"):
        load_take(tmp_path)
    with pytest.raises(InputError, match="no take.toml"):
        load_take(tmp_path / "elsewhere")


def test_existing_take_is_not_replaced_without_force(external, tmp_path):
    take_dir = tmp_path / "take"
    args = dict(calibration=external / "calibration.toml",
                sources={"left": external / "left", "right": external / "right"}, fps=50.0)
    create_take(take_dir, **args)
    with pytest.raises(InputError, match="already exists"):
        create_take(take_dir, **args)
    assert create_take(take_dir, overwrite=True, **{**args, "fps": 25.0}).fps == 25.0
