"""The add-on in a real Blender window: Debian's Blender (3.4, a legacy add-on there) under
Xvfb with software OpenGL, driven through its UI by tests/gui/driver.py on the demo take.
Asserts on what the UI showed; the screenshots and figures are kept in the test's folder
(and copied to $CHUTESCOPE_GUI_KEEP when set)."""
import json
import os
import shutil
import subprocess
import sysconfig
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[2]
BLENDER = os.environ.get("CHUTESCOPE_GUI_BLENDER") or shutil.which("blender")
XVFB_RUN = shutil.which("xvfb-run")
SCREEN = (1600, 1000)

pytestmark = pytest.mark.skipif(not (BLENDER and XVFB_RUN),
                                reason="needs Debian's blender and xvfb-run (tools/setup.sh installs them)")


@pytest.fixture(scope="module")
def gui_run(tmp_path_factory):
    from chutescope.core.synth.uplook import make_uplook_take

    work = tmp_path_factory.mktemp("gui")
    make_uplook_take(work / "take", width=480, height=300, n_frames=40, seed=0)   # the demo take
    addons = work / "scripts" / "addons"
    addons.mkdir(parents=True)
    (addons / "chutescope").symlink_to(ROOT, target_is_directory=True)
    out = work / "out"
    out.mkdir()
    env = dict(os.environ, CHUTESCOPE_GUI_TAKE=str(work / "take" / "take.toml"), CHUTESCOPE_GUI_OUT=str(out),
               CHUTESCOPE_GUI_SITE=sysconfig.get_paths()["purelib"], BLENDER_USER_SCRIPTS=str(work / "scripts"),
               BLENDER_USER_CONFIG=str(work / "config"), LIBGL_ALWAYS_SOFTWARE="1")
    cmd = [XVFB_RUN, "-a", "-s", f"-screen 0 {SCREEN[0]}x{SCREEN[1]}x24", BLENDER, "--factory-startup",
           "--enable-event-simulate", "--python", str(ROOT / "tests" / "gui" / "driver.py")]
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=420)
    (out / "blender.log").write_text(proc.stdout + proc.stderr)
    result_file = out / "result.json"
    assert result_file.is_file(), f"Blender wrote no result (exit {proc.returncode}):\n{proc.stderr[-3000:]}"
    result = json.loads(result_file.read_text())
    keep = os.environ.get("CHUTESCOPE_GUI_KEEP")
    if keep:
        shutil.copytree(out, keep, dirs_exist_ok=True)
    print(json.dumps({k: result.get(k) for k in ("cancel", "reconstruct", "redraw_cost")}, indent=1))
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
