"""Hand guidance (core.tracking.hints): a locked marker is the measurement (`manual`), an
unlocked one where to look on a frame the tracking failed (`guided`), for the ground cameras
and the upward camera; the CSV's bad rows are refused with the file and line."""
import csv

import cv2
import numpy as np
import pytest

from chutescope.core.errors import InputError
from chutescope.core.footage.take import load_take
from chutescope.core.jobs import run_job
from chutescope.core.tracking.hints import Hint, read_hints_csv, write_hints_csv


def _rows(path):
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


@pytest.fixture(scope="module")
def ground(tmp_path_factory):
    from chutescope.core.synth.ground_cameras import make_ground_take

    return load_take(make_ground_take(tmp_path_factory.mktemp("ground") / "take", width=320, height=240,
                                      duration_s=8.0))


def test_ground_markers_measure_or_guide_where_a_camera_saw_nothing(ground, tmp_path):
    take = ground
    truth = {int(r["frame"]): r for r in _rows(take.root / "truth" / "pixels_cam1.csv")}
    lost = [20, 21, 22]
    # cam1's frames of those sets made sky: no body there
    src = take.sources["cam1"]
    for k in lost:
        path = src.path / sorted(p.name for p in src.path.iterdir())[k]
        img = cv2.imread(str(path))
        img[:] = np.median(img.reshape(-1, 3), axis=0)
        cv2.imwrite(str(path), img)
    run_job("track-system", take, {})
    before = {int(r["frame"]): r for r in _rows(take.paths.tracks / "canopy_2d.csv") if r["camera"] == "cam1"}
    assert all(before[k]["status"] not in ("ok", "redetected") for k in lost)
    hints = [Hint(20, "cam1", "canopy", float(truth[20]["canopy_u"]), float(truth[20]["canopy_v"]), True),
             Hint(20, "cam1", "payload", float(truth[20]["payload_u"]), float(truth[20]["payload_v"]), True),
             Hint(21, "cam1", "canopy", float(truth[21]["canopy_u"]) + 2, float(truth[21]["canopy_v"]), False)]
    write_hints_csv(tmp_path / "hints.csv", hints)
    run_job("track-system", take, {"hints": str(tmp_path / "hints.csv")})
    after = {int(r["frame"]): r for r in _rows(take.paths.tracks / "canopy_2d.csv") if r["camera"] == "cam1"}
    assert after[20]["status"] == "manual"
    assert abs(float(after[20]["u"]) - float(truth[20]["canopy_u"])) < 1e-3
    # the frame is sky: an unlocked marker finds nothing there and says so
    assert after[21]["status"] not in ("guided", "ok")
    sets = {int(r["frame"]): r for r in _rows(take.paths.tracks / "canopy.csv")}
    assert sets[20]["n_views"] == "3"


def test_a_guided_panel_search_finds_the_panel_a_decoy_hid(tmp_path):
    from chutescope.core.synth.payload_camera import make_payload_camera_take

    root = tmp_path / "take"
    make_payload_camera_take(root, width=300, height=200, n_frames=8, seed=3, glare=False, occlusion=False)
    take = load_take(root)
    src = take.sources[take.camera_names[0]]
    files = sorted(p for p in src.path.iterdir() if p.suffix == ".png")
    img = cv2.imread(str(files[4]))
    img[:60, :50] = (40, 40, 230)                       # a large red decoy cut by the frame's edge
    cv2.imwrite(str(files[4]), img)
    s = run_job("track-canopy-relative", take, {})
    rows = _rows(s["files"]["track"])
    assert rows[4]["status"] == "panel at image edge"
    truth = {int(r["frame"]): r for r in _rows(root / "truth" / "canopy_relative.csv")}
    ok = [r for r in rows if r["status"] == "ok"]
    red_uv = None
    from chutescope.core.tracking import canopy_colour as cc
    maps = cc.undistortion_maps(take.rig[take.camera_names[0]])
    clean = cc.rgb_from_frame(cv2.imread(str(files[3])))
    red = cc.find_panel(clean, "red", maps)
    red_uv = np.argwhere(red.mask).mean(axis=0)[::-1]   # near enough: the panel moved little
    hints = [Hint(4, take.camera_names[0], "red", float(red_uv[0]), float(red_uv[1]), False)]
    write_hints_csv(tmp_path / "hints.csv", hints)
    s = run_job("track-canopy-relative", take, {"hints": str(tmp_path / "hints.csv")})
    rows = _rows(s["files"]["track"])
    assert rows[4]["status"] == "guided"
    assert abs(cc.wrap_deg(float(rows[4]["twist_deg"]) - float(truth[4]["twist_deg"]))) < 0.2
    assert s["frames_measured"] == len(ok) + 1
    # both panels marked and locked: the measurement is the markers'
    g = cc.find_panel(clean, "green", maps)
    g_uv = np.argwhere(g.mask).mean(axis=0)[::-1]
    write_hints_csv(tmp_path / "locked.csv", [Hint(4, take.camera_names[0], "red", *map(float, red_uv), True),
                                              Hint(4, take.camera_names[0], "green", *map(float, g_uv), True)])
    s = run_job("track-canopy-relative", take, {"hints": str(tmp_path / "locked.csv")})
    assert _rows(s["files"]["track"])[4]["status"] == "manual"


def test_bad_hint_files_are_refused_with_the_line(tmp_path):
    f = tmp_path / "h.csv"
    kw = dict(cameras=["cam1"], targets=("canopy", "payload"), n_frames=10)
    for text, words in (("frame,camera\n", "header"), ("frame,camera,target,u,v,locked\n3,cam9,canopy,1,2,0\n", "cam9"),
                        ("frame,camera,target,u,v,locked\n30,cam1,canopy,1,2,0\n", "outside"),
                        ("frame,camera,target,u,v,locked\n3,cam1,vent,1,2,0\n", "vent"),
                        ("frame,camera,target,u,v,locked\n3,cam1,canopy,x,2,0\n", "numbers"),
                        ("frame,camera,target,u,v,locked\n3,cam1,canopy,1,2,yes\n", "locked")):
        f.write_text(text)
        with pytest.raises(InputError) as e:
            read_hints_csv(f, **kw)
        assert words in str(e.value) and "h.csv" in str(e.value)
    f.write_text("frame,camera,target,u,v,locked\n3,cam1,canopy,1.5,2,1\n\n")
    assert read_hints_csv(f, **kw) == [Hint(3, "cam1", "canopy", 1.5, 2.0, True)]


def test_footage_without_the_system_fails_with_pictures_of_what_the_search_saw(ground, tmp_path):
    # ground cameras that show only sky, and an upward camera without its panels: the runs
    # fail (exit status 1) and name one picture per camera of what the search found
    import shutil

    from chutescope.cli.main import main as cli_main
    from chutescope.core.synth.payload_camera import make_payload_camera_take

    root = tmp_path / "sky"
    shutil.copytree(ground.root, root, ignore=shutil.ignore_patterns("analysis"))
    take = load_take(root)
    for name in take.camera_names:
        for f in sorted(take.sources[name].path.iterdir()):
            img = cv2.imread(str(f))
            if img is not None:
                img[:] = np.median(img.reshape(-1, 3), axis=0)
                cv2.imwrite(str(f), img)
    assert cli_main(["track", str(root), "--target", "canopy,payload"]) == 1
    s = __import__("json").loads((root / "analysis" / "tracks" / "system_summary.json").read_text())
    assert s["status"] == "failed" and len(s["diagnostics"]) == 3
    assert all(cv2.imread(p) is not None and p in s["notes"][-1] for p in s["diagnostics"])

    up = tmp_path / "up"
    make_payload_camera_take(up, width=200, height=150, n_frames=4, seed=3, glare=False, occlusion=False)
    take = load_take(up)
    for f in sorted(take.sources[take.camera_names[0]].path.iterdir()):
        img = cv2.imread(str(f))
        if img is not None:
            cv2.imwrite(str(f), cv2.cvtColor(cv2.cvtColor(img, cv2.COLOR_BGR2GRAY), cv2.COLOR_GRAY2BGR))
    assert cli_main(["track", str(up), "--target", "canopy-relative"]) == 1
    s = __import__("json").loads((up / "analysis" / "tracks" / "canopy_relative_summary.json").read_text())
    assert s["status"] == "failed" and len(s["diagnostics"]) == 1
    assert cv2.imread(s["diagnostics"][0]).shape[:2] == (150, 600)       # the frame and both panels' searches
