"""Ground-camera scoring and TSPI end to end on a synthetic take (paper 000, Secs. III-IV):
classification on every frame where both bodies are visible, sub-pixel centres, positions
within what the geometry explains, a camera that loses the system and finds it again,
gimbal files shorter than the video, and the system products against truth."""
import csv
import json

import numpy as np
import pytest

from chutescope.core.errors import InputError
from chutescope.core.products.system_products_job import run_system_products
from chutescope.core.tracking.system_track_job import run_system_tracking
from chutescope.core.footage.take import load_take


@pytest.fixture(scope="module")
def tracked(tmp_path_factory):
    from chutescope.core.synth.ground_cameras import make_ground_take

    take = load_take(make_ground_take(tmp_path_factory.mktemp("ground") / "take", width=320, height=240,
                                      duration_s=18.0, lose_camera="cam2:6:8", gimbal_short_s=1.0))
    summary = run_system_tracking(take)
    return take, summary


def _rows(path):
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def test_classification_and_subpixel_centres(tracked):
    take, s = tracked
    for name, c in s["truth"]["cameras"].items():
        assert c["classified_wrong"] == 0, name
        measured = c["frames_both_visible"] - c["not_measured"]
        assert c["classified_right"] == measured
        # every frame with both bodies in view is measured, but for the frames after the
        # lost camera finds the system again (segmentation needs the whole system in view)
        assert c["not_measured"] <= 3, (name, c)
        assert c["canopy_centre_error_px"]["rms"] < 0.25 and c["payload_centre_error_px"]["rms"] < 0.25


def test_positions_within_what_the_geometry_explains(tracked):
    take, s = tracked
    for body, b in s["truth"]["bodies"].items():
        for axis in ("east", "north", "up"):
            assert b["rms_m"][axis] < 1.5 * b["expected_sigma_m"][axis], (body, axis, b)
        assert b["frames"] >= 0.8 * s["frame_sets"]


def test_lost_camera_recovers_and_short_gimbal_files_are_said(tracked):
    take, s = tracked
    rows = _rows(take.analysis_dir / "tracks" / "canopy_2d.csv")
    cam2 = [r for r in rows if r["camera"] == "cam2"]
    t = np.array([float(r["time_s"]) for r in cam2])
    lost = [r["status"] for r, ti in zip(cam2, t) if 6.6 <= ti <= 7.4]
    assert lost and all(st not in ("ok", "redetected") for st in lost)
    assert all(r["u"] == "" for r, ti in zip(cam2, t) if 6.6 <= ti <= 7.4)     # nothing invented
    after = [r["status"] for r, ti in zip(cam2, t) if 9.0 <= ti <= 16.0]
    assert after and all(st in ("ok", "redetected", "outlier") for st in after)
    canopy = _rows(take.analysis_dir / "tracks" / "canopy.csv")
    end = [r for r in canopy if float(r["time_s"]) > 17.2]
    assert end and all(r["x"] == "" and "no gimbal angles" in r["status"] for r in end), end[:1]


def test_system_products_against_truth(tracked):
    take, _ = tracked
    s = run_system_products(take)
    truth = s["truth"]
    assert abs(truth["swing_frequency_error_percent"]["tspi"]) < 0.5
    assert truth["plumb_rms_deg"] < 0.2
    assert truth["canopy_aoa_rms_deg"] < 1.0 and truth["payload_aoa_rms_deg"] < 1.0
    summary = json.loads((take.analysis_dir / "products" / "system_summary.json").read_text())
    assert summary["derivative_window"].startswith("half the 3D swing period")


def test_a_take_where_no_camera_finds_the_system_fails_and_says_so(tmp_path):
    """Static cameras (no gimbal files) are allowed; here the one camera looks at a coloured canopy
    from below and never sees a canopy with a payload: the run fails, nothing is invented."""
    from chutescope.core.synth.payload_camera import make_payload_camera_take

    take = load_take(make_payload_camera_take(tmp_path / "up", width=120, height=80, n_frames=3))
    s = run_system_tracking(take)
    assert s["status"] == "failed" and s["never_classified"] == ["up"]
    rows = _rows(take.analysis_dir / "tracks" / "canopy.csv")
    assert all(r["x"] == "" for r in rows)


def test_a_corrupt_frame_is_one_missing_view_and_partial_track_files_are_named(tmp_path):
    import shutil

    from chutescope.core.synth.ground_cameras import make_ground_take

    take = load_take(make_ground_take(tmp_path / "take", width=320, height=240, duration_s=3.0))
    (take.root / "footage" / "cam3" / "frame_000010.png").write_bytes(b"not a png")
    take = load_take(take.root)
    run_system_tracking(take)
    cam3 = [r for r in _rows(take.analysis_dir / "tracks" / "canopy_2d.csv") if r["camera"] == "cam3"]
    assert cam3[10]["status"].startswith("unreadable") and cam3[10]["u"] == ""
    assert cam3[11]["status"] in ("ok", "redetected")
    canopy = _rows(take.analysis_dir / "tracks" / "canopy.csv")
    assert canopy[10]["status"] == "ok" and canopy[10]["n_views"] == "2"     # the other two cameras
    (take.analysis_dir / "tracks" / "payload_2d.csv").unlink()
    with pytest.raises(InputError, match="payload_2d.csv"):
        run_system_products(take)
    shutil.rmtree(take.analysis_dir)
