"""The upward camera on footage the project did not make (../shared/data/rendered/
upward_yellowwhite: Cycles, yellow and white cells whose white clips at 255, a red region over
three cells and a green cell beside it, risers across it): the panels found by hue (yellow is
no red), clipped white beside a panel is not glare, and the twist against the take's truth."""
import json
from pathlib import Path

import numpy as np
import pytest

from chutescope.core.errors import InputError
from chutescope.core.footage.take import create_take
from chutescope.core.jobs import run_job
from chutescope.core.tracking import canopy_colour as cc

RENDERED = Path(__file__).resolve().parents[3].parent / "shared" / "data" / "rendered" / "upward_yellowwhite"
TWIST_TARGET_DEG = 0.24      # the paper's figure
MEASURED_AT_LEAST = 20      # of 24: two of them with a riser across the red region (rejoined)


@pytest.fixture(scope="module")
def take(tmp_path_factory):
    if not (RENDERED / "calibration.toml").is_file():
        pytest.skip(f"{RENDERED} is absent (the shared data folder beside the project)")
    root = tmp_path_factory.mktemp("upward") / "take"
    take = create_take(root, calibration=RENDERED / "calibration.toml", sources={"cam": RENDERED / "cam"}, fps=24.0)
    with open(take.file, "a") as fh:
        fh.write('\n[payload_camera]\ncamera = "cam"\ntrailing_distance_m = 12.0\n')
    from chutescope.core.footage.take import load_take
    return load_take(root)


def test_rendered_upward_take_measured_by_hue_with_clipped_white_beside_the_panels(take):
    s = run_job("track-canopy-relative", take, {})
    truth = json.loads((RENDERED / "truth.json").read_text())["frames"]
    import csv
    with open(s["files"]["track"], newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert "glare" not in s["counts"]             # white fabric clips beside the panels, not on them
    measured = [r for r in rows if r["status"] == "ok"]
    assert len(measured) >= MEASURED_AT_LEAST, s["counts"]
    err = np.array([cc.wrap_deg(float(r["twist_deg"]) - truth[int(r["frame"])]["twist_deg"]) for r in measured])
    assert np.sqrt(np.mean(err ** 2)) <= TWIST_TARGET_DEG, err
    # the same panels named the other way round: the twist turns by 180 deg
    s2 = run_job("track-canopy-relative", take, {"panels": ("green", "red")})
    with open(s2["files"]["track"], newline="") as fh:
        swapped = {r["frame"]: r for r in csv.DictReader(fh)}
    for r in measured:
        if swapped[r["frame"]]["status"] == "ok":
            assert abs(cc.wrap_deg(float(swapped[r["frame"]]["twist_deg"]) - float(r["twist_deg"]) - 180)) < 1e-6


def test_panel_colours_are_checked():
    assert cc.check_panels(["Red", "240"]) == ("red", "240")
    for bad in (["red"], ["red", "orange"], ["red", "teal"]):
        with pytest.raises(InputError):
            cc.check_panels(bad)


def test_yellow_fabric_is_neither_panel_and_seams_do_not_split_a_panel():
    H, W = 60, 90
    rgb = np.zeros((H, W, 3), np.float32) + np.array([0.45, 0.6, 0.95], np.float32)   # blue sky
    rgb[10:50, 5:85] = [1.0, 1.0, 0.35]                     # yellow fabric
    rgb[20:40, 20:50] = [1.0, 0.3, 0.3]                     # red panel of two cells...
    rgb[20:40, 35] = [0.7, 0.8, 0.95]                       # ...with a 1 px seam between them
    rgb[20:40, 60:70] = [0.3, 1.0, 0.4]                     # green panel
    from chutescope.core.geometry.camera import Camera
    maps = cc.undistortion_maps(Camera("c", W, H, [[100, 0, W / 2 - 0.5], [0, 100, H / 2 - 0.5], [0, 0, 1]]))
    red = cc.find_panel(rgb, "red", maps)
    green = cc.find_panel(rgb, "green", maps)
    assert red.pieces == 1 and 590 <= red.area_px <= 610
    assert green.pieces == 1 and 190 <= green.area_px <= 210


def test_a_panel_cut_by_a_riser_is_rejoined_with_its_centroid():
    H, W = 80, 120
    rgb = np.zeros((H, W, 3), np.float32) + np.array([0.45, 0.6, 0.95], np.float32)
    rgb[20:50, 30:90] = [1.0, 0.3, 0.3]                     # a red panel, centroid (59.5, 34.5)
    from chutescope.core.geometry.camera import Camera
    maps = cc.undistortion_maps(Camera("c", W, H, [[100, 0, 0], [0, 100, 0], [0, 0, 1]]))
    whole = cc.find_panel(rgb, "red", maps)
    rgb[10:60, 55:59] = [0.1, 0.1, 0.12]                    # a dark riser 4 px wide across it
    cut = cc.find_panel(rgb, "red", maps)
    assert cut.rejoined and cut.pieces == 1 and not whole.rejoined
    assert np.allclose(cut.centroid, whole.centroid, atol=2e-4)   # normalized units: 0.02 px
    rgb[20:50, 40:80] = [0.45, 0.6, 0.95]                   # two panels far apart are not one
    assert not cc.find_panel(rgb, "red", maps).rejoined
