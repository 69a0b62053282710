"""The add-on in a real Blender window: Debian's Blender (3.4, a legacy add-on there) under
Xvfb with software OpenGL, driven through its UI by tests/gui/driver.py on the demo take.
Asserts on what the UI showed; the screenshots and figures are kept in the test's folder
(and copied to $CHUTESCOPE_GUI_KEEP when set)."""
import os
import shutil

import numpy as np
import pytest

from chutescope.core.bench.gui_bench import gui_tools, run_gui_driver, table

SCREEN = (1600, 1000)
BLENDER, XVFB_RUN = gui_tools()

pytestmark = pytest.mark.skipif(not (BLENDER and XVFB_RUN),
                                reason="needs Debian's blender and xvfb-run (tools/setup.sh installs them)")


@pytest.fixture(scope="module")
def gui_run(tmp_path_factory):
    result, out = run_gui_driver(tmp_path_factory.mktemp("gui"), screen=SCREEN)
    keep = os.environ.get("CHUTESCOPE_GUI_KEEP")
    if keep:
        shutil.copytree(out, keep, dirs_exist_ok=True)
    if not result.get("error"):
        print(table(result))
    return result, out


def test_the_gui_run_went_through_every_step(gui_run):
    result, out = gui_run
    assert result["error"] is None, result["error"]
    assert result["steps"][-1] == "camera_screenshot"
    assert result["addon"]["id"] == "chutescope" and result["addon"]["preferences"] == "ChuteScopePreferences"


def test_import_take_through_the_panel_builds_cameras_with_footage(gui_run):
    result, _ = gui_run
    imported = result["import"]
    assert imported["outcome"] == ["FINISHED"] and imported["cameras"] == ["cam1", "cam2", "cam3"]
    assert imported["n_sets"] == 40 and all(n == 1 for n in imported["backgrounds"].values())


def test_esc_cancels_a_modal_reconstruction_and_keeps_the_finished_frames(gui_run):
    result, _ = gui_run
    cancel = result["cancel"]
    assert cancel["status"] == "cancelled"
    assert cancel["frames_at_esc"] >= 3
    # it stopped early, and kept what it finished; the clouds were in the viewport while it ran
    assert cancel["frames_at_esc"] <= cancel["frames_kept"] < 40
    assert cancel["live_clouds"]["pairwise"] > 0 and cancel["clouds_after"]["pairwise"] >= cancel["live_clouds"][
        "pairwise"]


def test_a_second_run_resumes_to_the_end_and_shows_every_frame(gui_run):
    result, _ = gui_run
    rec = result["reconstruct"]
    assert rec["status"] == "done" and rec["frames"] == 40
    assert f"{40 - result['cancel']['frames_kept']} frames reconstructed, 0 failed" in rec["message"]
    assert rec["operator_ticks"] >= 1 and rec["operator_max_handler_ms"] > 0


def test_tracking_and_scrubbing_show_the_vent_and_each_frames_points(gui_run):
    result, _ = gui_run
    assert result["track"]["status"] == "done" and result["track"]["vent_keys"] == 40
    scrub = result["scrub"]
    assert set(scrub) == {"0", "10", "20", "30", "39"}
    for frame in scrub.values():
        assert frame["points"]["pairwise"] > 0 and frame["points"]["triplet"] > 0
    vents = np.array([frame["vent"] for frame in scrub.values()])
    assert np.all(np.isfinite(vents)) and np.ptp(vents[:, 0]) > 0.1   # the empty moves with the canopy
    assert result["look_through"] == {"scene_camera": "cam1", "view": "CAMERA"}


def test_screenshots_show_the_window(gui_run):
    from PIL import Image

    result, out = gui_run
    assert result["screenshots"] == ["reconstruct_running.png", "sidebar_and_viewport.png", "look_through_cam1.png"]
    for name in result["screenshots"]:
        image = np.asarray(Image.open(out / name).convert("RGB"), dtype=float)
        assert image.shape[:2] == (SCREEN[1], SCREEN[0])
        assert image.std() > 10   # drawn, not a blank frame
    # looking through cam1, the middle of the view is the footage (the canopy), not a plain frame
    view = np.asarray(Image.open(out / "look_through_cam1.png").convert("L"), dtype=float)
    assert view[380:620, 500:820].std() > 20
