"""Synthetic dot-board calibration footage (paper 001, Sec. IV.B): the truth agrees with the
images (dot centres projected through the true cameras land on the rendered dots, to a small
fraction of a pixel), the placements cover the sensors and spread in tilt and distance, the
files are complete and deterministic, and the uplook take can carry the footage."""
import csv
import math
import time
import tomllib
from pathlib import Path

import cv2
import numpy as np
import pytest

from chutescope.core.calibration.boards.spec import load_board
from chutescope.core.errors import InputError
from chutescope.core.geometry.rig_io import load_rig
from chutescope.core.geometry.rotation import rotation_from_rodrigues
from chutescope.core.synth import calibration_footage as cf
from chutescope.core.synth import uplook
from chutescope.core.footage.take import load_take

W, H = 480, 300


def rows(path):
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def poses(root):
    out = {}
    for r in rows(root / "board_poses.csv"):
        R = rotation_from_rodrigues([float(r["rx"]), float(r["ry"]), float(r["rz"])])
        out[int(r["placement"])] = (R, np.array([float(r["tx"]), float(r["ty"]), float(r["tz"])]), r)
    return out


def files_under(root: Path) -> dict:
    return {p.relative_to(root).as_posix(): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def rig():
    return uplook.aspire_rig(W, H, 0)


@pytest.fixture(scope="module")
def footage(tmp_path_factory, rig):
    root = tmp_path_factory.mktemp("calib") / "footage"
    gains = [uplook.gain_pattern(c, 0, i) for i, c in enumerate(rig)]
    t = time.perf_counter()
    summary = cf.make_calibration_footage(root, rig, cf.calibration_board(rig), n_placements=12, seed=0, gain=gains)
    summary["wall_s"] = time.perf_counter() - t
    return root, summary


@pytest.fixture(scope="module")
def clean(tmp_path_factory, rig):
    """Noise-free, unity gain: for sub-pixel checks."""
    root = tmp_path_factory.mktemp("calib_clean") / "footage"
    cf.make_calibration_footage(root, rig, cf.calibration_board(rig), n_placements=9, seed=3, noise=False)
    return root


def test_files_are_complete_and_consistent(footage, rig):
    root, summary = footage
    assert summary["wall_s"] < 15, summary["wall_s"]               # CI size: a few seconds
    for cam in rig:
        files = sorted(p.name for p in (root / cam.name).iterdir())
        assert files == [f"{k:06d}.png" for k in range(12)]        # every instant, every camera
        img = cv2.imread(str(root / cam.name / "000000.png"), cv2.IMREAD_UNCHANGED)
        assert img.dtype == np.uint16 and img.shape == (H, W) and img.max() <= 4095
    board = load_board(root / "board.toml")
    assert board.type == "dots" and (board.columns, board.rows) == (10, 10) and board.markers is not None
    assert board.spacing_m == pytest.approx(summary["board"].spacing_m)
    true = load_rig(root / "cameras_true.toml")
    for a, b in zip(true, rig):
        assert np.allclose(a.K, b.K) and np.allclose(a.R, b.R) and np.allclose(a.t, b.t)
    assert sorted(poses(root)) == list(range(12))
    vis = rows(root / "visible.csv")
    assert len(vis) == 12 * 3
    assert {(int(r["placement"]), r["camera"]): int(r["n_points_in_view"]) for r in vis} == summary["visible"]
    truth = tomllib.loads((root / "truth.toml").read_text())
    assert truth["format"] == cf.TRUTH_FORMAT and truth["parameters"]["n_placements"] == 12
    assert truth["parameters"]["gain_pattern"] is True
    assert truth["statistics"]["coverage_4x4"] == summary["coverage"]
    assert not list(root.parent.glob(".footage.*"))                # no temporary folder left


def test_same_seed_same_bytes_other_seed_differs(tmp_path):
    small = uplook.aspire_rig(160, 100, 0)
    board = cf.calibration_board(small)
    args = dict(n_placements=5, seed=4, gain=[uplook.gain_pattern(c, 4, i) for i, c in enumerate(small)])
    cf.make_calibration_footage(tmp_path / "a", small, board, **args)
    cf.make_calibration_footage(tmp_path / "b", small, board, **args)
    cf.make_calibration_footage(tmp_path / "c", small, board, **{**args, "seed": 5})
    a, b, c = (files_under(tmp_path / n) for n in "abc")
    assert len(a) == 5 * 3 + 5 and a == b
    assert a["cam1/000000.png"] != c["cam1/000000.png"] and a["board_poses.csv"] != c["board_poses.csv"]


def _sample(img, uv):
    """Bilinear sample of img at (u, v) points (pixel centres at integers)."""
    u, v = uv[:, 0], uv[:, 1]
    u0, v0 = np.floor(u).astype(int), np.floor(v).astype(int)
    fu, fv = u - u0, v - v0
    u0, v0 = np.clip(u0, 0, img.shape[1] - 2), np.clip(v0, 0, img.shape[0] - 2)
    a = img.astype(float)
    return ((1 - fu) * (1 - fv) * a[v0, u0] + fu * (1 - fv) * a[v0, u0 + 1] + (1 - fu) * fv * a[v0 + 1, u0]
            + fu * fv * a[v0 + 1, u0 + 1])


def _views(root):
    """Per (placement, camera): image, projected dot centres, in-view mask, pitch in pixels."""
    true = load_rig(root / "cameras_true.toml")
    board = load_board(root / "board.toml")
    obj = board.object_points()
    for k, (R, t, _) in sorted(poses(root).items()):
        for cam in true:
            img = cv2.imread(str(root / cam.name / f"{k:06d}.png"), cv2.IMREAD_UNCHANGED)
            uv = cam.project(obj @ R.T + t)
            ok = np.all(np.isfinite(uv), 1) & (uv[:, 0] >= 0) & (uv[:, 0] <= cam.width - 1) \
                & (uv[:, 1] >= 0) & (uv[:, 1] <= cam.height - 1)
            grid = uv.reshape(board.rows, board.columns, 2)
            pitch = float(np.nanmin([np.nanmedian(np.linalg.norm(np.diff(grid, axis=a), axis=2)) for a in (0, 1)]))
            yield k, cam, board, R, t, img, uv, ok, pitch


def test_true_dot_centres_land_on_dark_dots(footage):
    root, summary = footage
    n_dots = n_dark = n_rings = n_ring_dark = 0
    for k, cam, board, R, t, img, uv, ok, pitch in _views(root):
        assert int(ok.sum()) == summary["visible"][(k, cam.name)]
        if not ok.any():
            continue
        # local white: the board between four dots, projected the same way
        i, j = np.meshgrid(np.arange(board.columns - 1) + 0.5, np.arange(board.rows - 1) + 0.5)
        o = np.array(board.markers.origin)
        mid = np.stack([(i.ravel() - o[0]) * board.spacing_m, (j.ravel() - o[1]) * board.spacing_m,
                        np.zeros(i.size)], 1)
        muv = cam.project(mid @ R.T + t)
        inside = np.all(np.isfinite(muv), 1) & (muv[:, 0] >= 1) & (muv[:, 0] <= W - 2) & (muv[:, 1] >= 1) \
            & (muv[:, 1] <= H - 2)
        if inside.sum() < 3:
            continue
        white = np.median(_sample(img, muv[inside]))
        markers = {j_ * board.columns + i_ for i_, j_ in board.markers.grid_positions().values()}
        for pid in np.flatnonzero(ok):
            if pid in markers:
                if pitch < 10:      # the hole is then too small to resolve
                    continue
                # a donut: white hole at the centre, dark ring around it
                ring = uv[pid] + 0.75 * 0.25 * pitch * np.array([[1, 0], [-1, 0], [0, 1], [0, -1]])
                n_rings += 1
                n_ring_dark += bool(np.all(_sample(img, ring) < 0.5 * white))
            else:
                n_dots += 1
                n_dark += bool(_sample(img, uv[pid][None])[0] < 0.5 * white)
    assert n_dots > 500 and n_dark / n_dots > 0.995, (n_dark, n_dots)
    assert n_rings >= 3 and n_ring_dark == n_rings


def test_dot_centroids_agree_with_the_truth_to_hundredths_of_a_pixel(clean):
    """Darkness-weighted centroids of the rendered (noise-free) dots against the projected
    centres: the renderer's rays, distortion and pixel convention agree with Camera.project."""
    errors = []
    for k, cam, board, R, t, img, uv, ok, pitch in _views(clean):
        white = 0.80 * cf.BOARD_WHITE * uplook.EXPOSURE_DN          # below the dimmest shading of the board
        markers = {j_ * board.columns + i_ for i_, j_ in board.markers.grid_positions().values()}
        for pid in np.flatnonzero(ok):
            if pid in markers:
                continue
            u, v = uv[pid]
            r = 0.45 * pitch
            x0, x1, y0, y1 = int(u - r), int(u + r) + 1, int(v - r), int(v + r) + 1
            if x0 < 0 or y0 < 0 or x1 >= W or y1 >= H:
                continue
            yy, xx = np.mgrid[y0:y1 + 1, x0:x1 + 1]
            w = np.clip(white - img[y0:y1 + 1, x0:x1 + 1].astype(float), 0, None) * (np.hypot(xx - u, yy - v) <= r)
            errors.append(math.hypot((w * xx).sum() / w.sum() - u, (w * yy).sum() / w.sum() - v))
    errors = np.array(errors)
    assert len(errors) > 1000
    assert errors.mean() < 0.03 and np.percentile(errors, 99) < 0.1, (errors.mean(), np.percentile(errors, 99))


def test_placements_cover_the_sensors_and_spread_in_tilt_and_distance(footage, rig):
    root, summary = footage
    board = summary["board"]
    near, far = summary["distance_range_m"]
    assert 10 < near < far <= 60.0 and far / near > 3
    centre = np.mean([c.center for c in rig], axis=0)
    tilts, dists, uv_all = [], [], {c.name: [] for c in rig}
    for k, (R, t, r) in poses(root).items():
        c_b = cf._centre(board)
        C = R @ c_b + t
        los = (C - centre) / np.linalg.norm(C - centre)
        tilt = math.degrees(math.acos(np.clip(R[:, 2] @ los, -1, 1)))
        assert tilt == pytest.approx(float(r["tilt_deg"]), abs=1e-4)
        tilts.append(tilt)
        dists.append(float(np.linalg.norm(C - centre)))
        assert dists[-1] == pytest.approx(float(r["distance_m"]), abs=1e-5)
        for cam in rig:
            uv, ok = cf.in_view(cam, board, R, t)
            uv_all[cam.name].append(uv[ok])
    tilts, dists = np.array(tilts), np.array(dists)
    assert tilts.min() >= 10 - 1e-9 and tilts.max() <= 50 + 1e-9 and tilts.max() - tilts.min() > 25
    assert dists.min() >= near * 0.999 and dists.max() <= far * 1.001 and dists.max() / dists.min() > 2
    for cam in rig:
        cov = cf.sensor_coverage(cam, uv_all[cam.name])
        assert cov == summary["coverage"][cam.name]
        assert cov >= 0.8, (cam.name, cov)                    # 12 placements: most of each 4x4 grid
    full = summary["full_views_per_placement"]
    assert sum(n == 3 for n in full) >= 5                     # whole board in all three: triplets
    assert any(n < 3 for n in full)                           # and some only in one or two cameras


def test_one_hundred_placements_cover_every_cell_of_every_sensor(tmp_path):
    small = uplook.aspire_rig(160, 100, 0)
    s = cf.make_calibration_footage(tmp_path / "f", small, cf.calibration_board(small), n_placements=100, seed=0,
                                    noise=False)
    assert all(v == 1.0 for v in s["coverage"].values()), s["coverage"]
    assert sum(n == 3 for n in s["full_views_per_placement"]) >= 50
    assert sum(n >= 1 for n in s["full_views_per_placement"]) >= 95      # nearly all usable somewhere


def test_the_gain_pattern_is_applied(tmp_path, rig):
    small = uplook.aspire_rig(160, 100, 0)
    board = cf.calibration_board(small)
    gains = [uplook.gain_pattern(c, 0, i) for i, c in enumerate(small)]
    cf.make_calibration_footage(tmp_path / "g", small, board, n_placements=2, noise=False, gain=gains)
    cf.make_calibration_footage(tmp_path / "u", small, board, n_placements=2, noise=False)
    for i, cam in enumerate(small):
        a = cv2.imread(str(tmp_path / "g" / cam.name / "000001.png"), cv2.IMREAD_UNCHANGED).astype(float)
        b = cv2.imread(str(tmp_path / "u" / cam.name / "000001.png"), cv2.IMREAD_UNCHANGED).astype(float)
        m = b > 500
        assert np.allclose(a[m] / b[m], gains[i][m], atol=2e-3)
        assert np.std(gains[i][m]) > 0.02


def test_bit_depth_scales_the_sensor(tmp_path):
    small = uplook.aspire_rig(160, 100, 0)
    board = cf.calibration_board(small)
    cf.make_calibration_footage(tmp_path / "b8", small, board, n_placements=1, noise=False, bit_depth=8)
    cf.make_calibration_footage(tmp_path / "b12", small, board, n_placements=1, noise=False)
    a = cv2.imread(str(tmp_path / "b8" / "cam1" / "000000.png"), cv2.IMREAD_UNCHANGED)
    b = cv2.imread(str(tmp_path / "b12" / "cam1" / "000000.png"), cv2.IMREAD_UNCHANGED)
    assert a.dtype == np.uint8 and b.dtype == np.uint16
    assert np.abs(a.astype(float) - b / 4095 * 255).max() <= 1.0


def test_refusals(tmp_path, rig):
    board = cf.calibration_board(rig)
    busy = tmp_path / "busy"
    busy.mkdir()
    (busy / "keep.txt").write_text("x")
    with pytest.raises(InputError, match="not empty"):
        cf.make_calibration_footage(busy, rig, board, n_placements=1)
    assert [p.name for p in busy.iterdir()] == ["keep.txt"]
    chess = cf.Board(type="chessboard", columns=9, rows=6, spacing_m=0.1)
    with pytest.raises(InputError, match="only dot boards"):
        cf.make_calibration_footage(tmp_path / "x", rig, chess, n_placements=1)
    with pytest.raises(InputError, match="gain pattern"):
        cf.make_calibration_footage(tmp_path / "y", rig, board, n_placements=1, gain=[np.ones((10, 10))] * 3)
    with pytest.raises(InputError, match="n_placements"):
        cf.make_calibration_footage(tmp_path / "z", rig, board, n_placements=0)
    assert not (tmp_path / "x").exists() and not (tmp_path / "y").exists() and not (tmp_path / "z").exists()


def test_uplook_take_with_calibration_footage(tmp_path):
    ci = dict(width=160, height=100, n_frames=3, seed=0, drops_per_camera=0)
    path = uplook.make_uplook_take(tmp_path / "take", **ci, calibration_placements=4)
    root = path.parent
    take = load_take(root)                                       # ignores the unknown table
    take.validate()
    doc = tomllib.loads(path.read_text())
    assert doc["calibration_footage"] == {"path": "calibration", "board": "calibration/board.toml"}
    assert load_board(root / doc["calibration_footage"]["board"]).type == "dots"
    for n in take.camera_names:
        assert sorted(p.name for p in (root / "calibration" / n).iterdir()) == [f"{k:06d}.png" for k in range(4)]
    # rendered through the TRUE cameras (not the drifted calibration)
    true = load_rig(root / "truth" / "cameras_true.toml")
    cal = load_rig(root / "calibration" / "cameras_true.toml")
    for a, b in zip(true, cal):
        assert np.allclose(a.R, b.R, atol=1e-12) and np.allclose(a.t, b.t, atol=1e-12)
    truth = tomllib.loads((root / "truth" / "truth.toml").read_text())
    assert truth["parameters"]["calibration_placements"] == 4
    assert (root / "truth" / truth["files"]["calibration_footage"]["path"]).resolve().is_file()
    # with the take's gain pattern: the background's fixed pattern is the truth gain's
    g = np.load(root / "truth" / "gain" / "cam1.npy").astype(float)
    imgs = np.array([cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
                     for p in sorted((root / "calibration" / "cam1").glob("*.png"))], dtype=float)
    hp = lambda a: a - cv2.GaussianBlur(a, (0, 0), 2)  # noqa: E731
    board = load_board(root / "calibration" / "board.toml")
    mask = np.ones((100, 160), bool)
    for k, (R, t, _) in poses(root / "calibration").items():
        uv = true["cam1"].project(board.object_points() @ R.T + t)
        uv = uv[np.all(np.isfinite(uv), 1)]
        if len(uv):
            x0, y0 = np.floor(uv.min(0) - 12).astype(int)
            x1, y1 = np.ceil(uv.max(0) + 12).astype(int)
            mask[max(y0, 0):max(y1, 0), max(x0, 0):max(x1, 0)] = False
    # away from the board and the horizon
    m = mask & (np.abs(hp(imgs.mean(0) / g)) < 40)
    assert m.sum() > 1000
    r = np.corrcoef(hp(imgs.mean(0))[m], hp(g)[m])[0, 1]
    assert r > 0.5, r


def test_default_take_has_no_calibration_footage(tmp_path):
    path = uplook.make_uplook_take(tmp_path / "take", width=160, height=100, n_frames=2, drops_per_camera=0)
    doc = tomllib.loads(path.read_text())
    assert "calibration_footage" not in doc and not (path.parent / "calibration").exists()
    truth = tomllib.loads((path.parent / "truth" / "truth.toml").read_text())
    assert "calibration_placements" not in truth["parameters"] and "flat_cards" not in truth["parameters"]
    assert "calibration_footage" not in truth["files"]
    with pytest.raises(InputError, match="calibration_placements"):
        uplook.make_uplook_take(tmp_path / "bad", width=160, height=100, n_frames=2, calibration_placements=-1)
