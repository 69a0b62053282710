"""Frame sources: image sequences (8/16-bit, grey/colour) and videos, random access."""
import cv2
import numpy as np
import pytest

from chutescope.core.errors import InputError
from chutescope.core.footage.frames import ImageSequenceSource, VideoSource, open_source


def _frame(i, w=64, h=48, dtype=np.uint8, colour=False):
    rng = np.random.default_rng(i)
    peak = 255 if dtype == np.uint8 else 4095
    img = rng.integers(0, peak, (h, w, 3) if colour else (h, w)).astype(dtype)
    return img


@pytest.mark.parametrize("suffix,dtype,colour", [(".png", np.uint8, False), (".png", np.uint16, False),
                                                 (".tif", np.uint16, False), (".tif", np.uint8, True),
                                                 (".png", np.uint8, True)])
def test_image_sequence_reads_exact_frames_in_natural_order(tmp_path, suffix, dtype, colour):
    names = [f"frame_{i}{suffix}" for i in range(12)]  # frame_10 must come after frame_9
    for i, n in enumerate(names):
        cv2.imwrite(str(tmp_path / n), _frame(i, dtype=dtype, colour=colour))
    src = open_source(tmp_path, camera="cam1")
    assert isinstance(src, ImageSequenceSource)
    assert (len(src), src.width, src.height, src.dtype) == (12, 64, 48, np.dtype(dtype))
    for i in (11, 0, 5, 10, 10, 2):
        np.testing.assert_array_equal(src.read(i), _frame(i, dtype=dtype, colour=colour))
    assert src.channels == (3 if colour else 1)


def test_glob_pattern_and_out_of_range(tmp_path):
    for i in range(3):
        cv2.imwrite(str(tmp_path / f"a{i}.png"), _frame(i))
        cv2.imwrite(str(tmp_path / f"b{i}.png"), _frame(10 + i))
    src = open_source(str(tmp_path / "b*.png"), camera="cam2")
    np.testing.assert_array_equal(src.read(2), _frame(12))
    with pytest.raises(InputError, match="outside 0..2"):
        src.read(3)


def test_video_random_access_equals_sequential(tmp_path):
    path = tmp_path / "cam.mp4"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), 25.0, (64, 48))
    for i in range(30):
        img = np.zeros((48, 64, 3), np.uint8)
        cv2.putText(img, str(i), (5, 35), cv2.FONT_HERSHEY_SIMPLEX, 1.0, (255, 255, 255), 2)
        img[:, :, 1] = i * 8  # the frame number is readable from the green channel
        writer.write(img)
    writer.release()
    seq = VideoSource(path, camera="cam1")
    sequential = [seq.read(i).copy() for i in range(len(seq))]
    assert len(seq) == 30 and seq.fps == pytest.approx(25.0)
    rnd = VideoSource(path, camera="cam1", cache_frames=1)
    for i in (17, 3, 29, 0, 18, 12):
        np.testing.assert_array_equal(rnd.read(i), sequential[i])
        assert abs(int(np.median(rnd.read(i)[:, :, 1])) - i * 8) <= 2


def test_missing_and_corrupt_inputs_name_the_file(tmp_path):
    with pytest.raises(InputError, match="video file does not exist") as info:
        open_source(tmp_path / "nope.mp4", camera="cam3")
    assert "nope.mp4" in str(info.value) and "cam3" in str(info.value)
    bad = tmp_path / "broken.avi"
    bad.write_bytes(b"not a video at all" * 100)
    with pytest.raises(InputError, match="cannot be opened") as info:
        open_source(bad, camera="cam1")
    assert "broken.avi" in str(info.value)
    folder = tmp_path / "seq"
    folder.mkdir()
    for i in range(3):
        cv2.imwrite(str(folder / f"{i:03d}.png"), _frame(i))
    (folder / "001.png").write_bytes(b"\x89PNG truncated")
    src = open_source(folder, camera="cam2")
    with pytest.raises(InputError, match="cannot be read") as info:
        src.read(1)
    assert "001.png" in str(info.value) and "frame 1" in str(info.value)
    cv2.imwrite(str(folder / "001.png"), _frame(1, w=32))
    with pytest.raises(InputError, match="32x48 but the source's first frame is 64x48"):
        open_source(folder, camera="cam2").read(1)
    with pytest.raises(InputError, match="no images"):
        (tmp_path / "empty").mkdir()
        open_source(tmp_path / "empty")


def test_bit_depth_sets_full_scale(tmp_path):
    from chutescope.core.footage.frames import to_float

    cv2.imwrite(str(tmp_path / "0.png"), np.full((4, 4), 4095, np.uint16))
    plain = open_source(tmp_path)
    twelve = open_source(tmp_path, bit_depth=12)
    assert (plain.bit_depth, twelve.bit_depth, twelve.full_scale) == (16, 12, 4095.0)
    assert to_float(twelve.read(0), twelve.full_scale).max() == 1.0
    assert to_float(plain.read(0)).max() == pytest.approx(4095 / 65535)
