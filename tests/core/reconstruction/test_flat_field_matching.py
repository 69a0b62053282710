"""Flat-field correction does not cost SIFT matches (the next step's input) on the synthetic take."""
import cv2
import numpy as np

from chutescope.core.footage.flat_field import compute_flat_fields, corrected_frame
from chutescope.core.synth.uplook import make_uplook_take
from chutescope.core.footage.take import load_take


def _matches(a, b):
    sift = cv2.SIFT_create()
    ka, da = sift.detectAndCompute(a, None)
    kb, db = sift.detectAndCompute(b, None)
    pairs = cv2.BFMatcher().knnMatch(da, db, k=2)
    return sum(1 for p in pairs if len(p) == 2 and p[0].distance < 0.8 * p[1].distance)


def _8bit(frame, full_scale):
    return np.clip(frame / full_scale * 255 + 0.5, 0, 255).astype(np.uint8)


def test_correction_keeps_or_adds_sift_matches(tmp_path):
    take = load_take(make_uplook_take(tmp_path / "t", width=480, height=300, n_frames=5, drops_per_camera=1,
                                      flat_cards=16).parent)
    compute_flat_fields(take)
    fs = take.sources["cam1"].full_scale
    raw, corrected = 0, 0
    for k in range(3):
        f = take.time_base.frame_set(k).frames
        if f["cam1"] is None or f["cam2"] is None:
            continue
        raw += _matches(_8bit(take.sources["cam1"].read(f["cam1"]), fs), _8bit(take.sources["cam2"].read(f["cam2"]), fs))
        corrected += _matches(_8bit(corrected_frame(take, "cam1", f["cam1"]), fs),
                              _8bit(corrected_frame(take, "cam2", f["cam2"]), fs))
    print(f"\nSIFT ratio-test matches cam1-cam2: raw {raw}, flat-field corrected {corrected}")
    assert raw > 50
    assert corrected >= 0.97 * raw


def test_take_reads_frames_with_or_without_the_correction(tmp_path):
    import pytest

    from chutescope.core.errors import InputError

    take = load_take(make_uplook_take(tmp_path / "t", width=160, height=100, n_frames=5, drops_per_camera=1).parent)
    raw = take.read_frame("cam1", 2)
    with pytest.raises(InputError, match="no flat-field map"):
        take.read_frame("cam1", 2, flat_field=True)
    compute_flat_fields(take)
    corrected = take.read_frame("cam1", 2, flat_field=True)
    assert raw.dtype == np.uint16 and corrected.dtype == np.float32
    assert 0.8 < float(np.median(corrected / np.maximum(raw, 1))) < 1.2 and not np.array_equal(corrected, raw)


def test_flat_field_bench_counts_the_reconstructions_own_matches(tmp_path, capsys):
    from chutescope.core.bench.flat_field_matching import count_matches, main_bench
    from chutescope.core.reconstruction.frame_reconstruction import ReconstructOptions

    import pytest

    from chutescope.core.errors import InputError
    from chutescope.core.geometry.rig_io import load_rig

    root = make_uplook_take(tmp_path / "t", width=640, height=400, n_frames=4, drops_per_camera=0,
                            flat_cards=4).parent
    with pytest.raises(InputError, match="no gain maps"):   # not a table of zeros
        main_bench([str(root)])
    take = load_take(root)
    compute_flat_fields(take)
    rig = load_rig(root / "truth" / "cameras_true.toml")   # the written calibration is drifted
    raw, raw_triplets, used = count_matches(take, rig, [0, 2], False, ReconstructOptions())
    corrected, cor_triplets, _ = count_matches(take, rig, [0, 2], True, ReconstructOptions())
    assert used == 2 and set(raw) == {"cam1-cam2", "cam1-cam3", "cam2-cam3"} and raw_triplets > 20
    # the correction is not allowed to cost the next step its matches
    assert cor_triplets >= 0.97 * raw_triplets and sum(corrected.values()) >= 0.97 * sum(raw.values())
    assert main_bench([str(root), "--rig", str(root / "truth" / "cameras_true.toml"), "--step", "2"]) == 0
    out = capsys.readouterr().out
    assert "triplets" in out and "cam1-cam2" in out
