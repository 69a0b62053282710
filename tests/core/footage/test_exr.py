"""EXR footage (core/footage/exr.py): half and float, grey and colour, read back as float32 in
0..1 with full scale 1.0; OpenCV's codec switched on by the package, and a clear error where it
is off; a take of EXR sequences reconstructs as its PNG original does."""
import os
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from chutescope.core.errors import InputError
from chutescope.core.footage import exr
from chutescope.core.footage.frames import ImageSequenceSource, open_source, to_float

TESTS = Path(__file__).resolve().parents[2]
TYPES = {"half": cv2.IMWRITE_EXR_TYPE_HALF, "float": cv2.IMWRITE_EXR_TYPE_FLOAT}


def _write_exr(path, img, kind):
    assert cv2.imwrite(str(path), np.asarray(img, np.float32), [cv2.IMWRITE_EXR_TYPE, TYPES[kind]])


def _frame(i, colour, w=40, h=30):
    rng = np.random.default_rng(i)
    return rng.random((h, w, 3) if colour else (h, w), dtype=np.float32)


@pytest.mark.parametrize("colour", [False, True], ids=["grey", "colour"])
@pytest.mark.parametrize("kind", ["half", "float"])
def test_exr_sequences_read_back_their_values(tmp_path, kind, colour):
    for i in range(11):                              # frame_10 after frame_9
        _write_exr(tmp_path / f"frame_{i}.exr", _frame(i, colour), kind)
    src = open_source(tmp_path, camera="cam1")
    assert isinstance(src, ImageSequenceSource)
    assert (len(src), src.width, src.height, src.dtype, src.channels) == (11, 40, 30, np.float32, 3 if colour else 1)
    assert src.full_scale == 1.0
    for i in (10, 0, 4, 9):
        want = _frame(i, colour)
        if kind == "half":                           # OpenCV rounds to half as numpy does, reads back float32
            want = want.astype(np.float16).astype(np.float32)
        got = src.read(i)
        assert got.dtype == np.float32 and got.shape == want.shape
        np.testing.assert_array_equal(got, want)
    grey = to_float(src.read(3), src.full_scale)
    assert grey.shape == (30, 40) and 0.0 <= grey.min() and grey.max() <= 1.0


@pytest.mark.parametrize("kind", ["half", "float"])
def test_scene_linear_values_are_clipped_to_full_scale(tmp_path, kind):
    img = np.full((8, 10), 0.5, np.float32)
    img[0, :5] = [1.7, -0.2, np.nan, np.inf, -np.inf]
    _write_exr(tmp_path / "0.exr", img, kind)
    got = open_source(tmp_path).read(0)
    np.testing.assert_array_equal(got[0, :5], [1.0, 0.0, 0.0, 1.0, 0.0])
    assert np.all(got[1:] == 0.5)


def test_bit_depth_is_refused_for_float_frames(tmp_path):
    _write_exr(tmp_path / "0.exr", np.zeros((4, 4)), "half")
    with pytest.raises(InputError, match="bit_depth 12 is for integer samples") as info:
        open_source(tmp_path, camera="cam2", bit_depth=12)
    assert "0.exr" in str(info.value) and "cam2" in str(info.value)


def _python(code, **env):
    environ = {k: v for k, v in os.environ.items() if k != exr.ENV}
    environ.update(env)
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=environ, timeout=120)


def test_the_package_switches_the_codec_on_and_names_the_file_where_it_is_off(tmp_path):
    _write_exr(tmp_path / "000.exr", np.zeros((4, 4)), "float")
    prelude = ("import os, sys; sys.path.insert(0, %r); import conftest; "
               "from chutescope.core.footage.frames import open_source; " % str(TESTS))
    read = f"open_source({str(tmp_path)!r}, camera='cam1'); print('read', os.environ.get({exr.ENV!r}))"
    res = _python(prelude + read)                    # not set: importing the package sets it
    assert res.returncode == 0 and res.stdout.strip() == "read 1", res.stderr
    catch = (f"\ntry:\n    open_source({str(tmp_path)!r}, camera='cam1')\n"
             f"except Exception as e:\n    print(type(e).__name__, e)\n")
    res = _python(prelude + catch, **{exr.ENV: "0"})           # the user's own setting is kept
    assert res.stdout.startswith("InputError") and "000.exr" in res.stdout and "camera 'cam1'" in res.stdout
    assert f"{exr.ENV} is '0'" in res.stdout and "Traceback" not in res.stdout
    # an EXR read through OpenCV before the switch was on: OpenCV has latched the codec off
    early = (f"os.environ.pop({exr.ENV!r})\nimport cv2\ntry:\n    cv2.imread({str(tmp_path / '000.exr')!r})\n"
             f"except cv2.error:\n    pass\nos.environ[{exr.ENV!r}] = '1'\n")
    res = _python(prelude + "\n" + early + catch)
    assert res.stdout.startswith("InputError") and "000.exr" in res.stdout
    assert "read or wrote an EXR through OpenCV before" in res.stdout


# ---- a take of EXR sequences through `take init` and `reconstruct` ------------------------------------
FULL_12_BIT = np.float32(4095)
CAMERAS = ("cam1", "cam2", "cam3")


@pytest.fixture(scope="module")
def png_take(tmp_path_factory):
    """A small synthetic uplook take (12-bit data in 16-bit PNG) with the true calibration, so
    that one frame set reconstructs without pose correction; reconstructed once."""
    from chutescope.cli.main import main
    from chutescope.core.synth.uplook import make_uplook_take

    root = make_uplook_take(tmp_path_factory.mktemp("exr") / "png", width=480, height=300, n_frames=2,
                            drops_per_camera=0, flat_cards=1).parent
    toml = root / "take.toml"
    toml.write_text(toml.read_text().replace('calibration = "calibration.toml"',
                                             'calibration = "truth/cameras_true.toml"'))
    assert main(["reconstruct", str(root), "--workers", "1", "--no-pose-correction", "--flat-field", "off"]) == 0
    return root


def _exr_take(png_root, out, kinds):
    """`take init` of EXR copies of the PNG take's frames (value / 4095: full scale at 1.0);
    kinds: camera -> (half|float, colour)."""
    from chutescope.cli.main import main

    args = ["take", "init", str(out / "take"), "--calibration", str(png_root / "truth" / "cameras_true.toml"),
            "--fps", "250"]
    for cam, (kind, colour) in kinds.items():
        (out / cam).mkdir(parents=True)
        for png in sorted((png_root / "footage" / cam).iterdir()):
            img = cv2.imread(str(png), cv2.IMREAD_UNCHANGED).astype(np.float32) / FULL_12_BIT
            _write_exr(out / cam / f"{png.stem}.exr", np.dstack([img] * 3) if colour else img, kind)
        args += ["--source", f"{cam}={out / cam}", "--timestamps", f"{cam}={png_root / 'footage' / f'{cam}_timestamps.csv'}"]
    assert main(args) == 0
    return out / "take"


def _clouds(root):
    from chutescope.core.reconstruction.cloud_store import finished_frames, frame_file, read_frame_clouds

    d = root / "analysis" / "clouds"
    return {k: read_frame_clouds(frame_file(d, k)).clouds for k in finished_frames(d)}


def test_float_exr_take_reconstructs_exactly_as_its_png(png_take, tmp_path, capsys):
    from chutescope.cli.main import main

    take = _exr_take(png_take, tmp_path, {cam: ("float", False) for cam in CAMERAS})
    assert main(["reconstruct", str(take), "--frames", "0", "--workers", "1", "--no-pose-correction",
                 "--flat-field", "off"]) == 0
    assert "1 reconstructed" in capsys.readouterr().out
    png, ours = _clouds(png_take)[0], _clouds(take)[0]
    assert len(png["pairwise"].xyz) > 100 and len(png["triplet"].xyz) > 20
    for kind in ("pairwise", "triplet"):       # float32 of value/4095 is what the 12-bit path computes
        np.testing.assert_array_equal(ours[kind].xyz, png[kind].xyz)


def test_half_and_colour_exr_take_reconstructs_close_to_its_png_in_workers(png_take, tmp_path):
    from scipy.spatial import cKDTree

    from chutescope.cli.main import main

    take = _exr_take(png_take, tmp_path, {"cam1": ("float", False), "cam2": ("half", False), "cam3": ("half", True)})
    assert main(["reconstruct", str(take), "--workers", "2", "--no-pose-correction", "--flat-field", "off"]) == 0
    png, ours = _clouds(png_take), _clouds(take)
    assert sorted(ours) == sorted(png) == [0, 1]       # both frame sets, read in spawned workers
    for k in png:
        for kind in ("pairwise", "triplet"):
            a, b = png[k][kind].xyz, ours[k][kind].xyz
            assert abs(len(b) - len(a)) <= 0.1 * len(a) + 2, (k, kind, len(a), len(b))
            assert np.median(cKDTree(a).query(b)[0]) < 0.02       # metres, on a canopy ~13 m across
