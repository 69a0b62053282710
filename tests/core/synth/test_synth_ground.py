"""The synthetic ground-camera take: it loads as a take with gimbals, the same arguments give
the same bytes, the truth agrees with the footage and with the recorded gimbal, the motion is
the configured one, and the options (second parachute, a camera that loses the system, gimbal
files shorter than the video) do what they say."""
import csv
import math
import tomllib
from pathlib import Path

import cv2
import numpy as np
import pytest

from chutescope.core.errors import InputError
from chutescope.core.footage.gimbal import camera_pointed, pointing_rotation, read_gimbal_csv
from chutescope.core.synth import ground_cameras as gc
from chutescope.core.synth.ground_cameras import make_ground_take
from chutescope.core.footage.take import load_take

CI = dict(width=320, height=240, fps=10.0, duration_s=6.0, seed=0)
OPTIONS = dict(CI, n_cameras=4, second_parachute=True, lose_camera="cam2:2.5:3.5", gimbal_short_s=1.5, noise=False)
N = 60


@pytest.fixture(scope="module")
def take(tmp_path_factory):
    root = tmp_path_factory.mktemp("ground") / "take"
    assert make_ground_take(root, **CI) == root / "take.toml"
    return root


@pytest.fixture(scope="module")
def options_take(tmp_path_factory):
    root = tmp_path_factory.mktemp("ground_options") / "take"
    make_ground_take(root, **OPTIONS)
    return root


def rows(path):
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def truth(root):
    return tomllib.loads((root / "truth" / "truth.toml").read_text())


def column(table, *names):
    return np.array([[float(r[n]) for n in names] for r in table])


def all_files(root: Path) -> dict:
    return {p.relative_to(root).as_posix(): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def image(root, cam, k):
    return cv2.imread(str(root / "footage" / cam / f"frame_{k:06d}.png"), cv2.IMREAD_UNCHANGED)


def dark_blobs(img, level=0.5, min_area=40):
    """Connected regions darker than halfway between the sky and the canopy, largest first
    (at least min_area pixels: not the few-pixel knot where the lines meet)."""
    sky = float(np.median(img))
    mask = (img < sky - level * (sky - gc.CANOPY_RADIANCE * gc.DN_PER_RADIANCE)).astype(np.uint8)
    n, labels, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
    order = np.argsort(-stats[1:, cv2.CC_STAT_AREA]) + 1
    return [(labels == i, int(stats[i, cv2.CC_STAT_AREA])) for i in order if stats[i, cv2.CC_STAT_AREA] >= min_area]


def blob_centroid(img, blob, body_dn):
    """Darkness-weighted centroid over the blob grown by 1 px (its anti-aliased edge; more
    would take in the risers)."""
    grown = cv2.dilate(blob.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
    ring = cv2.dilate(grown.astype(np.uint8), np.ones((5, 5), np.uint8)).astype(bool) & ~grown
    sky = float(np.median(img[ring]))
    w = np.clip((sky - img.astype(float)) / (sky - body_dn), 0, 1) * grown
    v, u = np.mgrid[:img.shape[0], :img.shape[1]]
    return np.array([(w * u).sum(), (w * v).sum()]) / w.sum(), w.sum()


def test_take_loads_with_gimbals_and_a_zero_pointing_calibration(take):
    t = load_take(take)
    t.validate()
    assert t.camera_names == ["cam1", "cam2", "cam3"] and t.fps == 10.0
    assert t.ground_truth == take / "truth" / "truth.toml"
    tr = truth(take)
    assert tr["format"] == "chutescope-truth/1" and tr["kind"] == "ground"
    for cam in t.rig:
        assert cam.size == (320, 240) and not np.any(cam.dist)
        assert np.allclose(cam.R, pointing_rotation(0.0, 0.0), atol=1e-12)
        assert np.allclose(cam.center, tr["cameras"][cam.name]["position_enu_m"], atol=1e-9)
        assert 1.0 <= cam.center[2] <= 2.0
        assert 600 < np.hypot(*cam.center[:2]) < 3000
        assert len(t.sources[cam.name]) == N and len(t.gimbals[cam.name].frame) == N
        assert t.sources[cam.name].read(0).dtype == np.uint8
    # lines of sight to the system at least ~60 deg apart in azimuth: good triangulation geometry
    az = sorted(math.degrees(math.atan2(-c.center[0], -c.center[1])) % 360 for c in t.rig)
    gaps = np.diff(az + [az[0] + 360])
    assert gaps.min() > 60


def test_same_arguments_same_bytes_other_seed_differs(take, tmp_path):
    again = make_ground_take(tmp_path / "again", **CI).parent
    assert all_files(again) == all_files(take)
    other = make_ground_take(tmp_path / "other", **{**CI, "seed": 1}).parent
    assert image(other, "cam1", 0).tobytes() != image(take, "cam1", 0).tobytes()
    assert (other / "footage" / "cam1_gimbal.csv").read_bytes() != (take / "footage" / "cam1_gimbal.csv").read_bytes()


def test_dark_blobs_are_where_the_truth_projects_them(take):
    """Two bodies per frame; each blob's centroid lies on the rendered silhouette centroid
    (up to the risers' pull, ~0.3 px here) and on the projected 3D centre (up to that and the
    perspective offset), and its area is the truth's."""
    for cam in ("cam1", "cam2", "cam3"):
        px = rows(take / "truth" / f"pixels_{cam}.csv")
        sil = rows(take / "truth" / f"silhouette_{cam}.csv")
        for k in (0, 25, 59):
            img = image(take, cam, k)
            blobs = dark_blobs(img)
            assert len(blobs) == 2
            for body, dn, blob in (("canopy", gc.CANOPY_RADIANCE, blobs[0][0]), ("payload", gc.PAYLOAD_RADIANCE,
                                                                                   blobs[1][0])):
                c, area = blob_centroid(img, blob, dn * gc.DN_PER_RADIANCE)
                centre = np.array([float(px[k][f"{body}_u"]), float(px[k][f"{body}_v"])])
                silhouette = np.array([float(sil[k][f"{body}_u"]), float(sil[k][f"{body}_v"])])
                assert np.abs(silhouette - centre).max() < 0.2
                assert np.abs(c - silhouette).max() < 0.4
                assert np.abs(c - centre).max() < 0.5
                assert area == pytest.approx(float(px[k][f"{body}_area_px"]), rel=0.06)
                assert px[k][f"{body}_visible"] == "1"
            # the payload is between 1/20 and 1/4 of the canopy's size (the paper's classification)
            assert 1 / 20 < blobs[1][1] / blobs[0][1] < 1 / 4


def test_recorded_gimbal_reprojects_the_truth_within_the_encoder_noise(take):
    t = load_take(take)
    tr = truth(take)
    sigma = math.radians(tr["encoder_noise"]["sigma_deg"])
    system = rows(take / "truth" / "system.csv")
    normalized, exact = [], []
    for cam in t.rig:
        px = column(rows(take / "truth" / f"pixels_{cam.name}.csv"), "canopy_u", "canopy_v")
        true_history = read_gimbal_csv(take / "truth" / f"{cam.name}_gimbal_true.csv")
        for k in range(N):
            X = column([system[k]], "canopy_x", "canopy_y", "canopy_z")
            recorded = t.pointed_cameras(k)[cam.name].project(X)[0]
            normalized.append((recorded - px[k]) / (cam.fx * sigma))
            exact.append(np.abs(true_history.camera_at(cam, k).project(X)[0] - px[k]).max())
    normalized = np.array(normalized)
    assert max(exact) < 2e-3                      # the true pointing is what the footage was rendered with
    rms = np.sqrt((normalized ** 2).mean(axis=0))
    assert np.all((0.7 < rms) & (rms < 1.3))      # about one sigma of encoder noise in each axis
    assert np.abs(normalized).max() < 5


def test_the_system_wanders_in_the_frame_by_tens_of_pixels(take):
    t = load_take(take)
    for cam in t.rig:
        px = column(rows(take / "truth" / f"pixels_{cam.name}.csv"), "canopy_u", "canopy_v", "payload_u", "payload_v")
        mid = 0.5 * (px[:, :2] + px[:, 2:]) - [cam.cx, cam.cy]
        wander = np.abs(mid).max(axis=0)
        assert wander.max() > 3 and wander.max() < 0.25 * cam.height * 320 / 240
        # a third of the frame height from canopy top to payload bottom, roughly
        extent = px[:, 3] - px[:, 1]
        assert 0.15 * cam.height < extent.mean() < 0.4 * cam.height


def test_motion_is_the_configured_wind_descent_and_swing(take):
    tr = truth(take)
    s = rows(take / "truth" / "system.csv")
    time = column(s, "time_s")[:, 0]
    canopy = column(s, "canopy_x", "canopy_y", "canopy_z")
    payload = column(s, "payload_x", "payload_y", "payload_z")
    d = np.linalg.norm(canopy - payload, axis=1)
    assert np.allclose(d, tr["system"]["canopy_payload_m"], atol=1e-5)
    lc = tr["swing"]["pivot_below_canopy_m"]
    pivot = canopy + lc / d[:, None] * (payload - canopy)
    velocity = np.diff(pivot, axis=0) / np.diff(time)[:, None]
    assert np.allclose(velocity, [2.1, 3.5, -6.0], atol=1e-3)
    assert (tr["wind"]["east_m_s"], tr["wind"]["north_m_s"], tr["descent"]["rate_m_s"]) == (2.1, 3.5, 6.0)
    # the swing repeats with the period (43 frames = 4.3 s) and not sooner
    period = tr["swing"]["period_s"]
    assert period == 4.3 and tr["swing"]["frequency_hz"] == pytest.approx(1 / 4.3)
    lag = round(period * CI["fps"])
    dp = canopy - payload
    assert np.allclose(dp[lag:], dp[:-lag], atol=1e-5)
    plumb = column(rows(take / "truth" / "attitude.csv"), "plumb_deg")[:, 0]
    assert np.allclose(plumb, np.degrees(np.arccos(dp[:, 2] / d)), atol=1e-4)
    assert 3.0 - 1e-6 <= plumb.min() and plumb.max() <= 12.0 + 1e-6 and plumb.max() > 11.0
    for shift in range(3, lag - 2):
        assert np.abs(dp[shift:] - dp[:-shift]).max() > 0.5
    # the written velocities are the derivatives of the written positions
    for body in ("canopy", "payload"):
        p = column(s, f"{body}_x", f"{body}_y", f"{body}_z")
        v = column(s, f"{body}_vx", f"{body}_vy", f"{body}_vz")
        central = (p[2:] - p[:-2]) / (time[2:] - time[:-2])[:, None]
        assert np.abs(central - v[1:-1]).max() < 0.03
    # the payload swings more than the canopy (the pivot is nearer the canopy)
    pv = column(s, "payload_vx", "payload_vy")
    cv = column(s, "canopy_vx", "canopy_vy")
    assert np.std(pv - [2.1, 3.5], axis=0).sum() > 1.5 * np.std(cv - [2.1, 3.5], axis=0).sum()


def test_second_parachute_is_a_third_body_then_gone(options_take):
    tr = truth(options_take)["second_parachute"]
    assert tr["enabled"] and tr["release_s"] == pytest.approx(1.2)
    drogue = rows(options_take / "truth" / "drogue.csv")
    present = [int(r["present"]) for r in drogue]
    gone = round(tr["gone_s"] * CI["fps"])
    assert present == [1] * gone + [0] * (N - gone)
    for cam in ("cam1", "cam3"):
        for k in (0, 5):
            assert len(dark_blobs(image(options_take, cam, k))) == 3
            assert drogue[k][f"{cam}_visible"] == "1"
            # above the main canopy in the image
            canopy_v = float(rows(options_take / "truth" / f"pixels_{cam}.csv")[k]["canopy_v"])
            assert float(drogue[k][f"{cam}_v"]) < canopy_v
        assert len(dark_blobs(image(options_take, cam, N - 1))) == 2


def test_lost_camera_loses_the_system_and_the_others_do_not(options_take):
    t0, t1 = 2.5, 3.5
    slew = truth(options_take)["lose_camera"]["slew_s"]
    for cam in ("cam1", "cam2", "cam3"):
        px = rows(options_take / "truth" / f"pixels_{cam}.csv")
        for r in px:
            k = int(r["frame"])
            lost = cam == "cam2" and t0 <= k / CI["fps"] <= t1
            slewing = cam == "cam2" and t0 - slew < k / CI["fps"] < t1 + slew and not lost
            if not slewing:
                assert r["canopy_visible"] == r["payload_visible"] == ("0" if lost else "1")
            if lost:
                assert float(r["canopy_area_px"]) == 0 and float(r["payload_area_px"]) == 0
        if cam == "cam2":
            assert dark_blobs(image(options_take, cam, 30)) == []
            # the recorded azimuth follows the slew
            g = read_gimbal_csv(options_take / "footage" / "cam2_gimbal.csv")
            assert abs(math.degrees(g.azimuth_rad[30] - g.azimuth_rad[10])) > 0.5
            assert len(dark_blobs(image(options_take, cam, 10))) >= 2


def test_short_gimbal_files_end_before_the_video(options_take):
    t = load_take(options_take)
    t.validate()
    assert t.camera_names == ["cam1", "cam2", "cam3", "cam4"]
    missing = round(1.5 * CI["fps"])
    for name in t.camera_names:
        assert len(t.sources[name]) == N
        assert list(t.gimbals[name].frame) == list(range(N - missing))
        assert len(read_gimbal_csv(options_take / "truth" / f"{name}_gimbal_true.csv").frame) == N
    assert all(c is not None for c in t.pointed_cameras(N - missing - 1).values())
    assert all(c is None for c in t.pointed_cameras(N - missing).values())
    # noise=False: the recorded pointing is the true one
    g = read_gimbal_csv(options_take / "footage" / "cam1_gimbal.csv")
    true = read_gimbal_csv(options_take / "truth" / "cam1_gimbal_true.csv")
    assert np.array_equal(g.azimuth_rad, true.azimuth_rad[:N - missing])
    assert truth(options_take)["gimbal_short"]["missing_frames"] == missing


def test_ground_below_the_horizon_is_textured_and_darker_than_the_sky_and_the_bodies_darker_still(take):
    """The gimbals never look below the horizon in these takes; point one there."""
    cam0 = load_take(take).rig["cam3"]
    el = -0.1 * cam0.height / cam0.fx                     # horizon a tenth of the frame above the centre
    cam = camera_pointed(cam0, 1.0, el)
    img = gc._View(cam0, 0, 2).background(cam)
    horizon = cam0.cy + cam0.fx * math.tan(el)
    sky, ground = img[: int(horizon) - 2], img[int(horizon) + 3:]
    assert ground.max() < sky.min()
    assert np.std(ground.mean(axis=1)) > 0.005          # texture (fading into haze at the horizon)
    assert gc.CANOPY_RADIANCE < ground.min() and gc.PAYLOAD_RADIANCE < gc.CANOPY_RADIANCE


@pytest.mark.parametrize("bad", [
    dict(n_cameras=2), dict(n_cameras=5), dict(n_cameras=3.0), dict(width=10), dict(height=True),
    dict(fps=0.0), dict(fps=float("nan")), dict(duration_s=-1.0), dict(duration_s=0.1), dict(duration_s=600.0),
    dict(seed=-1), dict(gimbal_short_s=-1.0), dict(gimbal_short_s=6.0), dict(lose_camera="cam9:1:2"),
    dict(lose_camera="cam2:3:1"), dict(lose_camera="cam2:1:9"), dict(lose_camera="cam2-1-2"),
    dict(lose_camera="cam2:a:b"), dict(lose_camera="cam4:1:2"),
])
def test_bad_arguments_raise_input_error(tmp_path, bad):
    with pytest.raises(InputError):
        make_ground_take(tmp_path / "t", **{**CI, **bad})
    assert not (tmp_path / "t").exists()


def test_refuses_a_non_empty_folder(tmp_path):
    (tmp_path / "t").mkdir()
    (tmp_path / "t" / "keep.txt").write_text("x")
    with pytest.raises(InputError):
        make_ground_take(tmp_path / "t", **CI)
    assert sorted(p.name for p in (tmp_path / "t").iterdir()) == ["keep.txt"]
