"""Gimbal cameras, TSPI triangulation of bearings, the swing frequency and the system's
attitude products (paper 000, Secs. III-IV), checked against analytic truth."""
import csv
import math

import numpy as np
import pytest

from chutescope.core.geometry.camera import Camera
from chutescope.core.errors import InputError
from chutescope.core.footage.gimbal import GimbalHistory, camera_pointed, pointing_angles, pointing_rotation, read_gimbal_csv, write_gimbal_csv
from chutescope.core.products.swing import dominant_frequency
from chutescope.core.products.system_motion import angle_of_attack_deg, groundspeed, image_swing_deg, mean_wind, principal_swing, system_geometry
from chutescope.core.tracking.tspi import NO_POINTING, position_sigma_m, triangulate_bearings


def _camera_at(name, C, f=4000.0, w=640, h=480):
    R0 = pointing_rotation(0.0, 0.0)
    return Camera(name, w, h, K=[[f, 0, (w - 1) / 2], [0, f, (h - 1) / 2], [0, 0, 1]], R=R0, t=-R0 @ np.asarray(C, float))


def test_pointing_rotation_is_a_rotation_and_points_where_asked():
    for az, el in ((0.0, 0.0), (0.7, 0.3), (-2.5, 1.2), (3.0, -0.1)):
        R = pointing_rotation(az, el)
        assert np.allclose(R @ R.T, np.eye(3)) and np.isclose(np.linalg.det(R), 1.0)
        assert np.allclose(pointing_angles(R[2]), (az, el))
        assert abs(R[0, 2]) < 1e-15          # x stays horizontal (no roll)
        assert R[1, 2] < 0 or el < 0         # image down has a downward component when looking up


def test_pointed_camera_sees_its_pointing_at_the_principal_point_and_zooms():
    cam0 = _camera_at("c", [100.0, -800.0, 2.0])
    az, el = math.radians(25.0), math.radians(18.0)
    d = np.array([math.sin(az) * math.cos(el), math.cos(az) * math.cos(el), math.sin(el)])
    X = cam0.center + 900.0 * d
    cam = camera_pointed(cam0, az, el)
    assert np.allclose(cam.project(X[None])[0], [cam.cx, cam.cy], atol=1e-9)
    up = cam.project((X + [0, 0, 5.0])[None])[0]
    assert up[1] < cam.cy and abs(up[0] - cam.cx) < 1e-6       # higher in the world: higher in the image
    zoomed = camera_pointed(cam0, az, el, focal_px=8000.0)
    assert zoomed.fx == pytest.approx(8000.0) and zoomed.fy == pytest.approx(8000.0)
    off = X + 3.0 * pointing_rotation(az, el)[0]
    assert (zoomed.project(off[None])[0, 0] - cam.cx) == pytest.approx(2 * (cam.project(off[None])[0, 0] - cam.cx))


def test_gimbal_file_round_trip_and_bad_files(tmp_path):
    h = GimbalHistory("cam1", np.arange(5), np.arange(5) / 10.0, np.radians([10, 11, 12, 13, 14.0]),
                      np.radians([5, 5.5, 6, 6.5, 7.0]), focal_px=np.array([4000, 4100, 4200, 4300, 4400.0]))
    p = write_gimbal_csv(tmp_path / "g.csv", h)
    back = read_gimbal_csv(p, "cam1")
    assert np.allclose(back.azimuth_rad, h.azimuth_rad) and np.allclose(back.focal_px, h.focal_px)
    assert back.at(3)[0] == pytest.approx(math.radians(13)) and back.at(7) is None
    bad = tmp_path / "bad.csv"
    bad.write_text("frame,time_s,azimuth\n0,0,1\n")
    with pytest.raises(InputError, match="header"):
        read_gimbal_csv(bad, "cam1")
    bad.write_text("frame,time_s,azimuth_deg,elevation_deg\n0,0,1,2\n0,0.1,1,2\n")
    with pytest.raises(InputError, match="increase"):
        read_gimbal_csv(bad, "cam1")
    bad.write_text("frame,time_s,azimuth_deg,elevation_deg\n0,0,x,2\n")
    with pytest.raises(InputError, match="line 2"):
        read_gimbal_csv(bad, "cam1")


def _scene(n=20):
    """Three ground cameras pointed exactly at a descending point."""
    centres = {"cam1": [0.0, -900.0, 1.5], "cam2": [800.0, 300.0, 2.0], "cam3": [-700.0, 500.0, 1.0]}
    cams0 = {k: _camera_at(k, c) for k, c in centres.items()}
    t = np.arange(n) / 10.0
    X = np.column_stack([2.1 * t, 3.5 * t, 400.0 - 6.0 * t])
    cameras, uv = [], np.full((n, 3, 2), np.nan)
    for k in range(n):
        per = {}
        for v, (name, c0) in enumerate(cams0.items()):
            az, el = pointing_angles(X[k] + [1.0, -2.0, 3.0] - c0.center)   # pointing a little off
            per[name] = camera_pointed(c0, az, el)
            uv[k, v] = per[name].project(X[k][None])[0]
        cameras.append(per)
    return list(cams0), cameras, uv, X


def test_bearings_triangulate_to_the_point_and_missing_pointing_is_said():
    names, cameras, uv, X = _scene()
    tri = triangulate_bearings(cameras, names, uv)
    assert all(s == "ok" for s in tri.status)
    assert np.abs(tri.xyz - X).max() < 1e-6
    cameras[3] = dict(cameras[3], cam2=None)
    cameras[4] = dict(cameras[4], cam2=None, cam3=None)
    tri = triangulate_bearings(cameras, names, uv)
    assert tri.status[3] == "ok" and tri.view_status[3, 1] == NO_POINTING
    assert tri.status[4] == "one view" and np.all(np.isnan(tri.xyz[4]))
    sigma = position_sigma_m(cameras, names, tri, sigma_px=0.2)
    assert np.all(np.isfinite(sigma[0])) and np.all(sigma[0] > 0)
    # at ~1 km with f = 4000 px, 0.2 px is 5 cm across the rays: the bound is of that order
    assert 0.01 < sigma[0].max() < 0.5
    assert np.all(np.isnan(sigma[4]))


def test_bearings_error_matches_the_geometry_bound_under_pixel_noise():
    names, cameras, uv, X = _scene(200)
    rng = np.random.default_rng(1)
    noisy = uv + rng.normal(0, 0.3, uv.shape)
    tri = triangulate_bearings(cameras, names, noisy, max_reproj_px=5.0)
    err = tri.xyz - X
    sigma = position_sigma_m(cameras, names, tri, sigma_px=0.3)
    ratio = np.sqrt(np.mean(err ** 2, axis=0)) / np.sqrt(np.mean(sigma ** 2, axis=0))
    assert np.all((ratio > 0.75) & (ratio < 1.3)), ratio


def test_dominant_frequency_of_a_swing_within_its_bound():
    rng = np.random.default_rng(0)
    t = np.arange(600) / 10.0
    for f0 in (0.154, 0.2326, 0.41):
        y = 12.0 * np.sin(2 * np.pi * f0 * t + 0.4) + rng.normal(0, 0.5, t.size) + 0.03 * t
        y[200:206] = np.nan
        d = dominant_frequency(t, y)
        assert d.status == "ok" and d.n_filled == 6
        assert abs(d.frequency_hz - f0) < 4 * d.sigma_hz + 1e-9
        assert abs(d.frequency_hz - f0) / f0 < 0.005              # the 0.5 % over 60 s
        assert d.amplitude == pytest.approx(12.0, rel=0.05)


def test_dominant_frequency_says_why_not():
    t = np.arange(30) / 10.0
    assert dominant_frequency(t[:5], np.ones(5)).status == "too few samples"
    gappy = np.where(np.arange(30) % 2 == 0, np.nan, np.sin(t))      # half the samples missing
    assert "missing" in dominant_frequency(t, gappy).status
    assert "too short" in dominant_frequency(t, np.sin(t), f_min_hz=0.1).status


def test_plumb_angle_hodograph_and_angle_of_attack():
    n = 400
    t = np.arange(n) / 20.0
    L, theta0, f = 11.0, math.radians(12.0), 0.25
    theta = theta0 * np.sin(2 * np.pi * f * t)
    wind = np.array([2.1, 3.5, 0.0])
    canopy = np.column_stack([wind[0] * t, wind[1] * t, 500.0 - 6.0 * t])
    swing_dir = np.array([math.cos(0.6), math.sin(0.6), 0.0])
    payload = canopy - L * (np.cos(theta)[:, None] * [0, 0, 1] - np.sin(theta)[:, None] * swing_dir)
    g = system_geometry(canopy, payload)
    assert np.allclose(g.distance_m, L)
    assert np.allclose(g.plumb_deg, np.degrees(np.abs(theta)), atol=1e-9)
    ps = principal_swing(g.delta)
    assert dominant_frequency(t, ps).frequency_hz == pytest.approx(f, rel=1e-3)
    vc, vp = groundspeed(t, canopy, 1.0), groundspeed(t, payload, 1.0)
    assert np.allclose(vc[10:-10], [2.1, 3.5, -6.0], atol=1e-6)
    w = mean_wind(vc, vp)
    assert np.allclose(w[:2], wind[:2], atol=0.05)
    # the canopy descends along the axis when plumb: its angle of attack is then zero
    aoa_c = angle_of_attack_deg(canopy, payload, vc - wind)
    plumb = np.abs(theta) < 1e-3
    assert np.all(aoa_c[plumb] < 0.01)
    assert np.nanmax(aoa_c) == pytest.approx(12.0, abs=0.2)


def test_image_swing_angle_sign():
    canopy = np.array([[100.0, 100.0], [100.0, 100.0]])
    payload = np.array([[110.0, 200.0], [90.0, 200.0]])
    a = image_swing_deg(canopy, payload)
    assert a[0] > 0 > a[1] and a[0] == pytest.approx(math.degrees(math.atan2(10, 100)))


def test_system_products_job_on_analytic_tracks(tmp_path):
    """The job from hand-written track files: files and columns as documented, truth recovered."""
    from chutescope.core.products.system_products_job import FREQUENCY_COLUMNS, SYSTEM_COLUMNS, run_system_products
    from chutescope.core.footage.take import create_take
    from chutescope.core.tracking.track_files import Track2D, Track3D, write_track_2d_csv, write_track_csv
    import cv2
    import tomli_w
    from chutescope.core.geometry.rig_io import save_rig
    from chutescope.core.geometry.camera import Rig

    root = tmp_path / "take"
    (root / "footage" / "cam1").mkdir(parents=True)
    n = 600
    for k in range(n):
        cv2.imwrite(str(root / "footage" / "cam1" / f"frame_{k:06d}.png"), np.zeros((8, 8), np.uint8))
    save_rig(Rig([Camera("cam1", 8, 8, K=np.eye(3))]), root / "calibration.toml")
    t = np.arange(n) / 10.0
    f0, L = 0.2326, 11.0
    theta = math.radians(10.0) * np.sin(2 * np.pi * f0 * t)
    canopy = np.column_stack([2.1 * t, 3.5 * t, 500.0 - 6.0 * t])
    payload = canopy - L * np.column_stack([-np.sin(theta), np.zeros(n), np.cos(theta)])
    (root / "truth").mkdir()
    (root / "truth" / "truth.toml").write_text(tomli_w.dumps({"format": "chutescope-truth/1", "kind": "ground",
                                                              "wind": {"east_m_s": 2.1, "north_m_s": 3.5},
                                                              "swing": {"frequency_hz": f0}}))
    vel_c = np.tile([2.1, 3.5, -6.0], (n, 1))
    dtheta = math.radians(10.0) * 2 * np.pi * f0 * np.cos(2 * np.pi * f0 * t)
    vel_p = vel_c - L * np.column_stack([-np.cos(theta) * dtheta, np.zeros(n), -np.sin(theta) * dtheta])
    with (root / "truth" / "system.csv").open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["frame", "time_s"] + [f"{b}_{a}" for b in ("canopy", "payload") for a in "xyz"]
                   + [f"{b}_v{a}" for b in ("canopy", "payload") for a in "xyz"])
        for k in range(n):
            w.writerow([k, t[k], *canopy[k], *payload[k], *vel_c[k], *vel_p[k]])
    take = create_take(root, calibration=root / "calibration.toml", sources={"cam1": root / "footage" / "cam1"},
                       fps=10.0, ground_truth=root / "truth" / "truth.toml")
    tracks = root / "analysis" / "tracks"
    tracks.mkdir(parents=True)
    status = ["ok"] * n
    status[50] = "views disagree"
    for name, P in (("canopy", canopy), ("payload", payload)):
        xyz = P.copy()
        xyz[50] = np.nan
        write_track_csv(tracks / f"{name}.csv", Track3D(np.arange(n), t, xyz, xyz, np.zeros(n), np.full(n, 3), status))
        uv = np.column_stack([P[:, 0] * 10, -P[:, 2] * 10])   # an image of the x-z plane, v down
        write_track_2d_csv(tracks / f"{name}_2d.csv", [Track2D("cam1", np.arange(n), t, np.arange(n), uv,
                                                               np.ones(n), np.zeros(n), ["ok"] * n)])
    from chutescope.core.products.system_products_job import SystemProductsConfig

    default = run_system_products(take, SystemProductsConfig(plots=False))
    assert default["derivative_window_s"] == pytest.approx(0.5 / f0, rel=0.01)   # half the measured period
    s = run_system_products(take, SystemProductsConfig(window_s=1.0))
    out = root / "analysis" / "products"
    with (out / "system.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert list(rows[0]) == SYSTEM_COLUMNS
    assert rows[50]["plumb_deg"] == "" and "canopy: views disagree" in rows[50]["status"]
    with (out / "swing_frequency.csv").open() as fh:
        freqs = {r["source"]: r for r in csv.DictReader(fh)}
    assert list(next(iter(freqs.values()))) == FREQUENCY_COLUMNS
    assert float(freqs["cam1"]["frequency_hz"]) == pytest.approx(f0, rel=0.005)
    assert float(freqs["tspi"]["frequency_hz"]) == pytest.approx(f0, rel=0.005)
    truth = s["truth"]
    assert truth["plumb_rms_deg"] < 0.05 and truth["payload_aoa_rms_deg"] < 0.1
    assert abs(truth["swing_frequency_error_percent"]["tspi"]) < 0.5
    assert s["wind"]["ve_mps"] == pytest.approx(2.1, abs=0.1)
    assert (out / "plots" / "system_attitude.png").is_file() and (out / "plots" / "system_spectrum.png").is_file()


def test_a_rotated_gimbal_base_is_modelled_exactly():
    """A base turned 1 deg in azimuth (north alignment error) and tilted: the calibrated pose
    at az = el = 0 carries it, and every other pointing follows exactly."""
    from scipy.spatial.transform import Rotation

    B = Rotation.from_euler("zx", [1.0, 0.3], degrees=True).as_matrix()
    C = np.array([10.0, -900.0, 2.0])
    R0 = pointing_rotation(0.0, 0.0) @ B
    cam0 = Camera("c", 640, 480, K=[[3000, 0, 319.5], [0, 3000, 239.5], [0, 0, 1]], R=R0, t=-R0 @ C)
    for az, el in ((0.35, 0.8), (-1.2, 0.2), (2.5, 1.1)):
        assert np.allclose(camera_pointed(cam0, az, el).R, pointing_rotation(az, el) @ B, atol=1e-14)


def test_gimbal_zoom_must_be_positive(tmp_path):
    bad = tmp_path / "zoom.csv"
    bad.write_text("# recorded by the mount\nframe,time_s,azimuth_deg,elevation_deg,focal_px\n0,0,1,2,4000\n1,0.1,1,2,0\n")
    with pytest.raises(InputError, match="line 4: focal_px"):
        read_gimbal_csv(bad, "cam1")
