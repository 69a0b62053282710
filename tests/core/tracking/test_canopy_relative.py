"""The payload's upward camera (paper 000, Sec. II): the synthetic take and its truth, the
colour-segmentation twist and relative position against that truth over the full 360 deg at
the paper's 600x400, glare and riser occlusion flagged, and bad input handled."""
import csv
import math
import shutil
import tomllib
from pathlib import Path

import cv2
import numpy as np
import pytest

from chutescope.core.tracking import canopy_colour as cc
from chutescope.core.tracking.canopy_relative_job import COLUMNS, run_canopy_relative
from chutescope.core.errors import InputError
from chutescope.core.synth import payload_camera as pc
from chutescope.core.synth.payload_camera import make_payload_camera_take
from chutescope.core.footage.take import load_take

SMALL = dict(width=200, height=150, n_frames=10, seed=3)
TWIST_TARGET_DEG = 0.24     # the paper's figure on CAD images at 400x600
TWIST_AIM_DEG = 0.12        # half of it


@pytest.fixture(scope="module")
def take(tmp_path_factory):
    """The default take: 600x400, 72 frames, glare and occlusion episodes."""
    root = tmp_path_factory.mktemp("payload") / "take"
    assert make_payload_camera_take(root) == root / "take.toml"
    return root


@pytest.fixture(scope="module")
def summary(take):
    return run_canopy_relative(load_take(take))


@pytest.fixture(scope="module")
def paper_camera():
    """A 600x400 upward camera, its renderer and its undistortion maps."""
    cam = pc.payload_camera(600, 400, seed=5)
    return cam, pc.PayloadRenderer(cam, seed=5), cc.undistortion_maps(cam)


@pytest.fixture(scope="module")
def small(tmp_path_factory):
    root = tmp_path_factory.mktemp("payload_small") / "take"
    make_payload_camera_take(root, **SMALL)
    return root


def rows(path):
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def files_under(root: Path) -> dict:
    return {p.relative_to(root).as_posix(): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def test_same_arguments_same_bytes_other_seed_differs(small, tmp_path):
    again = make_payload_camera_take(tmp_path / "again", **SMALL).parent
    ref = files_under(small)
    assert len([f for f in ref if f.startswith("footage/up/frame_")]) == SMALL["n_frames"]
    assert files_under(again) == ref
    other = make_payload_camera_take(tmp_path / "other", **{**SMALL, "seed": 4}).parent
    got = files_under(other)
    assert got["footage/up/frame_000000.png"] != ref["footage/up/frame_000000.png"]
    assert got["truth/canopy_relative.csv"] != ref["truth/canopy_relative.csv"]


def test_take_camera_and_truth_agree(take):
    t = load_take(take)
    assert t.payload_camera.camera == "up"
    doc = tomllib.loads((take / "truth" / "truth.toml").read_text())
    assert doc["format"] == "chutescope-truth/1" and doc["kind"] == "payload_camera"
    D = doc["trailing_distance_m"]
    assert t.payload_camera.trailing_distance_m == D
    cam = t.rig["up"]
    assert (cam.width, cam.height) == (600, 400)
    k1, k2 = cam.dist[:2]
    assert k1 < -0.1 and k2 > 0.01                     # barrel, clearly
    left, right = cam.unproject(np.array([[-0.5, cam.cy], [cam.width - 0.5, cam.cy]]))
    hfov = math.degrees(math.acos(left @ right))
    assert 100 <= hfov <= 120
    truth = rows(take / "truth" / "canopy_relative.csv")
    assert list(truth[0]) == ["frame", "time_s", "u_px", "v_px", "dx_m", "dy_m", "twist_deg", "glare", "occluded"]
    assert len(truth) == 72
    for r in truth:   # u, v is the canopy centre through the distorted camera
        uv = cam.project(np.array([[float(r["dx_m"]), float(r["dy_m"]), D]]))[0]
        assert np.allclose(uv, [float(r["u_px"]), float(r["v_px"])], atol=1e-5)
    twist = np.sort([float(r["twist_deg"]) for r in truth])
    assert -180 < twist.min() and twist.max() <= 180
    gaps = np.diff(np.concatenate([twist, [twist[0] + 360]]))
    assert gaps.max() < 12                               # the full circle
    assert sum(r["glare"] == "1" for r in truth) >= 3 and sum(r["occluded"] == "1" for r in truth) >= 3


def test_track_columns_and_empty_cells(take, summary):
    track = take / "analysis" / "tracks" / "canopy_relative.csv"
    assert track.read_text().splitlines()[0] == ",".join(COLUMNS)
    got = rows(track)
    assert len(got) == 72 and [int(r["frame"]) for r in got] == list(range(72))
    for r in got:
        values = [r[c] for c in ("u_px", "v_px", "dx_m", "dy_m", "twist_deg")]
        if r["status"] == "ok":
            assert all(values) and -180 < float(r["twist_deg"]) <= 180
        else:
            assert not any(values)                       # flagged, never guessed
    assert summary["counts"]["ok"] == sum(r["status"] == "ok" for r in got)
    assert (take / "analysis" / "tracks" / "canopy_relative_summary.json").is_file()


def test_twist_and_centre_within_target_and_glare_occlusion_flagged(take, summary):
    truth = {int(r["frame"]): r for r in rows(take / "truth" / "canopy_relative.csv")}
    got = rows(take / "analysis" / "tracks" / "canopy_relative.csv")
    events = {int(r["frame"]): r["event"] for r in rows(take / "truth" / "events.csv")}
    twist_err, centre_err, disp_err = [], [], []
    for r in got:
        t = truth[int(r["frame"])]
        if t["glare"] == "1":
            assert r["status"] == "glare", r
        if t["occluded"] == "1":
            assert r["status"] == "occluded", r
        if t["glare"] == t["occluded"] == "0":
            assert r["status"] == "ok", r                # incl. a sun far away and a riser clear of the panels
        if r["status"] == "ok":
            twist_err.append(abs(cc.wrap_deg(float(r["twist_deg"]) - float(t["twist_deg"]))))
            centre_err.append(math.hypot(float(r["u_px"]) - float(t["u_px"]), float(r["v_px"]) - float(t["v_px"])))
            disp_err.append(math.hypot(float(r["dx_m"]) - float(t["dx_m"]), float(r["dy_m"]) - float(t["dy_m"])))
    assert {pc.FAR_SUN, pc.CLEAR_RISER} <= set(events.values())
    assert len(twist_err) >= 50
    assert max(twist_err) <= TWIST_AIM_DEG
    assert max(centre_err) < 0.1
    assert max(disp_err) < 0.003
    s = summary["truth"]
    assert s["twist_error_deg"]["max"] == pytest.approx(max(twist_err), abs=1e-3)
    assert s["glare_flagged"] == s["glare_frames"] >= 3 and s["occluded_flagged"] == s["occluded_frames"] >= 3
    assert s["clean_flagged"] == 0


def test_twist_sweep_full_circle_at_the_paper_resolution(paper_camera):
    cam, renderer, maps = paper_camera
    rng = np.random.default_rng(2)
    angles = [180.0, 179.95, -179.9, 90.0, 89.97, 0.0, 0.03, -0.02, -90.0, -90.05, 45.0, -135.0]
    angles += list(rng.uniform(-180, 180, 4))
    for i, a in enumerate(angles):
        state = pc.CanopyState(float(rng.uniform(-0.8, 0.8)), float(rng.uniform(-0.6, 0.6)), a)
        img, info = renderer.render(state, noise_rng=np.random.default_rng(i))
        assert not info["glare"] and info["occluded_px"] == 0
        m = cc.measure_frame(img, maps, pc.TRAILING_DISTANCE_M)
        assert m.status == cc.OK
        assert -180 < m.twist_deg <= 180
        assert abs(cc.wrap_deg(m.twist_deg - a)) <= TWIST_AIM_DEG, (a, m.twist_deg)
        uv = cam.project(pc.panel_centres(state)["canopy"][None])[0]
        assert math.hypot(m.u_px - uv[0], m.v_px - uv[1]) < 0.1


def _paint_out(img: np.ndarray, colour: str) -> np.ndarray:
    b, g, r = (img[..., i].astype(int) for i in range(3))
    hit = (r - (g + b) / 2 > 40) if colour == "red" else (g - (r + b) / 2 > 40)
    out = img.copy()
    out[hit] = (200, 205, 210)       # the fabric's grey, no panel colour
    return out


def test_missing_colours_are_statuses():
    cam = pc.payload_camera(300, 200, seed=1)
    renderer = pc.PayloadRenderer(cam, seed=1)
    maps = cc.undistortion_maps(cam)
    sky_only, _ = renderer.render(pc.CanopyState(30.0, 0.0, 0.0), noise_rng=np.random.default_rng(0))
    m = cc.measure_frame(sky_only, maps, 7.0)
    assert m.status == cc.NO_RED and m.twist_deg is None and m.u_px is None
    img, _ = renderer.render(pc.CanopyState(0.3, -0.2, 40.0), noise_rng=np.random.default_rng(1))
    assert cc.measure_frame(img, maps, 7.0).status == cc.OK
    assert cc.measure_frame(_paint_out(img, "red"), maps, 7.0).status == cc.NO_RED
    m = cc.measure_frame(_paint_out(img, "green"), maps, 7.0)
    assert m.status == cc.NO_GREEN and m.twist_deg is None
    cut, _ = renderer.render(pc.CanopyState(9.3, 0.1, 0.0))      # red panel across the image edge
    assert cc.measure_frame(cut, maps, 7.0).status == cc.AT_EDGE
    with pytest.raises(InputError, match="colour"):
        cc.measure_frame(cv2.cvtColor(img, cv2.COLOR_BGR2GRAY), maps, 7.0)


def test_take_without_red_gives_statuses_not_a_crash(small, tmp_path):
    root = tmp_path / "nored"
    shutil.copytree(small, root)
    for f in sorted((root / "footage" / "up").glob("*.png")):
        cv2.imwrite(str(f), _paint_out(cv2.imread(str(f)), "red"))
    calls = []
    s = run_canopy_relative(load_take(root), progress=lambda *a, **k: calls.append(a + (k,)))
    assert s["counts"] == {cc.NO_RED: SMALL["n_frames"]}
    got = rows(root / "analysis" / "tracks" / "canopy_relative.csv")
    assert all(r["status"] == cc.NO_RED and r["twist_deg"] == "" and r["u_px"] == "" for r in got)
    # progress in core.jobs' shape: (done, total, frame=frame set, failed=...), once per frame set
    assert [c[0] for c in calls] == list(range(1, SMALL["n_frames"] + 1))
    assert all(c[1] == SMALL["n_frames"] and c[2]["failed"] and "frame" in c[2] for c in calls)


def test_take_without_payload_camera_or_distance(small, tmp_path):
    import tomli_w

    doc = tomllib.loads((small / "take.toml").read_text())
    doc["take"]["calibration"] = str(small / "calibration.toml")
    doc["camera"][0]["source"] = str(small / "footage" / "up")
    del doc["payload_camera"], doc["ground_truth"]
    root = tmp_path / "plain"
    root.mkdir()
    (root / "take.toml").write_text(tomli_w.dumps(doc))
    with pytest.raises(InputError, match="payload camera"):
        run_canopy_relative(load_take(root))
    with pytest.raises(InputError, match="trailing distance"):
        run_canopy_relative(load_take(root), camera="up")
    with pytest.raises(InputError, match="no camera 'down'"):
        run_canopy_relative(load_take(root), camera="down", trailing_distance_m=7.0)
    with pytest.raises(InputError, match="positive"):
        run_canopy_relative(load_take(root), camera="up", trailing_distance_m=-1.0)
    s = run_canopy_relative(load_take(root), camera="up", trailing_distance_m=7.0)
    assert s["frame_sets"] == SMALL["n_frames"] and "truth" not in s
    assert s["counts"].get(cc.OK, 0) >= SMALL["n_frames"] // 2


def test_riser_clipping_a_panel_corner_is_flagged_by_the_take_check(paper_camera):
    """A riser over a panel's corner leaves it in one piece (the frame alone looks fine) but
    turns its axis and shrinks it: the take-level check flags it, the clean frames stay ok."""
    cam, renderer, maps = paper_camera
    D = pc.TRAILING_DISTANCE_M
    states = [pc.CanopyState(0.3 + 0.01 * i, -0.2, -40.0 + 5 * i) for i in range(10)]
    s = states[5]
    t = math.radians(s.twist_deg)
    along, perp = np.array([math.cos(t), math.sin(t)]), np.array([-math.sin(t), math.cos(t)])
    corner = pc.panel_centres(s)["red"][:2] + pc.PANEL_LENGTH_M / 2 * along + 0.95 * pc.PANEL_WIDTH_M / 2 * perp
    riser = pc.riser_through(corner / D, 2.0, D, 0.1)
    frames = []
    for i, st in enumerate(states):
        img, info = renderer.render(st, risers=(riser,) if i == 5 else (), noise_rng=np.random.default_rng(i))
        assert (info["occluded_px"] > 0) == (i == 5)
        frames.append(cc.measure_frame(img, maps, D))
    assert all(m.ok for m in frames)                 # one piece: each frame alone passes
    assert 0 < renderer.render(s, risers=(riser,))[1]["occluded_px"] < 20
    checked = cc.flag_inconsistent(frames)
    assert [m.status for m in checked] == [cc.OK] * 5 + [cc.OCCLUDED] + [cc.OK] * 4
    assert checked[5].twist_deg is None and "red axis offset" in checked[5].detail
