"""Tracks in Blender: bulk keyframes, 2D tracks in the movie clips (frames and pixels exactly
as Blender reads them), hand guidance through clip tracks, the track empties and operators.

The take here: five cameras on a ring 0.8 m across looking at a point 6 m away, 640x480,
each with its own five-term distortion and principal point. Tolerances: marker positions are
float32 normalized coordinates (2^-24 relative: < 4e-5 px at 640 px) and keys are float32
(6 m · 6e-8 ≈ 4e-7 m); so a point triangulated from markers placed at its exact projections
comes back within 1e-5 m (a 1e-5 m error at 6 m is 1e-3 px on a 600 px focal length).
"""
import sys
import types

import cv2
import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from chutescope.core.geometry.camera import Camera, Rig  # noqa: E402
from chutescope.core.errors import InputError  # noqa: E402
from chutescope.core.geometry.rig_io import save_rig  # noqa: E402
from chutescope.core.footage.take import create_take  # noqa: E402
from chutescope.core.tracking.track_files import Track2D, Track3D, read_track_csv, write_track_2d_csv, write_track_csv

pytestmark = pytest.mark.blender

W, H = 640, 480
N_SETS = 6
XYZ_TOL = 1e-5


def _look_at(name, centre, target, f, cx, dist):
    z = np.asarray(target, float) - centre
    z /= np.linalg.norm(z)
    x = np.cross([0.0, 1.0, 0.0], z)
    x /= np.linalg.norm(x)
    R = np.stack([x, np.cross(z, x), z])
    # cy at the frame centre: Blender's Follow Track reads a camera's shift_y in units of the
    # frame height (the camera itself uses the width), which the evidence test must not mix in
    K = [[f, 0, cx], [0, f, H / 2 - 0.5], [0, 0, 1]]
    return Camera(name, W, H, K, dist, R, -R @ centre)


def _ring_rig(n):
    cams = []
    for i in range(n):
        a = 2 * np.pi * i / n
        cams.append(_look_at(f"cam{i + 1}", np.array([0.8 * np.cos(a), 0.8 * np.sin(a), 0.0]), [0, 0, 6],
                             600.0 + 10 * i, W / 2 - 0.5 + 3 - 2 * i, [-0.12 + 0.02 * i, 0.03, 0.001, -0.0005, 0.002]))
    return Rig(cams)


@pytest.fixture(scope="module")
def ring_take(tmp_path_factory):
    root = tmp_path_factory.mktemp("ring")
    rig = _ring_rig(5)
    save_rig(rig, root / "calibration.toml")
    sources = {}
    for cam in rig:
        folder = root / cam.name
        folder.mkdir()
        for k in range(N_SETS):
            cv2.imwrite(str(folder / f"img{k:04d}.png"), np.full((H, W), 40 + 10 * k, np.uint8))
        sources[cam.name] = folder
    return create_take(root / "take", calibration=root / "calibration.toml", sources=sources, fps=50.0)


@pytest.fixture
def scene(clean_blend, ring_take):
    from chutescope.addon.scene_builder import build_take_scene

    scene = bpy.context.scene
    build_take_scene(ring_take, scene)
    yield scene
    import shutil

    shutil.rmtree(ring_take.analysis_dir / "tracks", ignore_errors=True)


def _points(seed=0):
    """A point moving about 6 m in front of the rig, one position per frame set."""
    return np.array([0.3, -0.2, 6.0]) + np.random.default_rng(seed).normal(0, 0.3, (N_SETS, 3))


def _track_2d(cam, uv, status=None):
    n = len(uv)
    return Track2D(camera=cam.name, frame=np.arange(n), time_s=np.arange(n) / 50.0, camera_frame=np.arange(n),
                   uv=np.asarray(uv, float), score=np.ones(n), reproj_px=np.zeros(n),
                   status=list(status) if status is not None else ["ok"] * n)


def _place_markers(scene, take, name, X, cameras, shift=None):
    """Clip markers at the projections (distortion included) of X in `cameras`; shift:
    {(camera, frame): (du, dv)} moves single markers off."""
    from chutescope.addon.clip_tracks import push_track_to_clips

    tracks = {}
    for cam in take.rig:
        if cam.name in cameras:
            uv = cam.project(X)
            for (c, f), d in (shift or {}).items():
                if c == cam.name:
                    uv[f] += d
            tracks[cam.name] = _track_2d(cam, uv)
    push_track_to_clips(scene, name, tracks)


def _keys(obj, data_path, index=0):
    from chutescope.addon.animation import fcurve_of

    fc = fcurve_of(obj, data_path, index)
    co = np.zeros(2 * len(fc.keyframe_points), np.float32)
    fc.keyframe_points.foreach_get("co", co)
    return co.reshape(-1, 2)


def _keyed_location(obj):
    """(frames, (n, 3) values) of the location keys; the three channels keyed alike."""
    keys = [_keys(obj, "location", i) for i in range(3)]
    assert all(np.array_equal(k[:, 0], keys[0][:, 0]) for k in keys)
    return keys[0][:, 0].astype(int), np.stack([k[:, 1] for k in keys], axis=1)


# --- frames and pixels: what Blender itself does with a marker --------------------------------


def test_follow_track_puts_an_object_on_the_ray_of_each_marker(scene, ring_take):
    """Evidence for the mapping in addon/clip_tracks.py: markers written at the distorted
    projections of known points, for clips starting at different scene frames (and with a
    frame offset, which must not matter), are undistorted by Blender's Follow Track constraint
    through the mirrored tracking camera and land on the camera ray of the point at the scene
    frame of its frame set. A half-pixel or one-frame slip would show as 0.5 px or a whole
    frame's motion (tens of pixels)."""
    from chutescope.addon.clip_tracks import take_clips
    from chutescope.addon.scene_builder import take_cameras

    X = _points()
    clips, cams = take_clips(scene), take_cameras(scene)
    starts = {"cam1": 0, "cam2": -4, "cam3": -2}  # -4: the clip's 5th image is frame set 0
    for name, start in starts.items():
        clips[name].frame_start = start
        clips[name].frame_offset = 3 if name == "cam2" else 0
    _place_markers(scene, ring_take, "p", X, set(starts))
    for name, start in starts.items():
        cam = ring_take.rig[name]
        marker_frames = [m.frame for m in clips[name].tracking.tracks["p"].markers if not m.mute]
        assert marker_frames == [k - start + 1 for k in range(N_SETS)]
        probe = bpy.data.objects.new(f"probe {name}", None)
        scene.collection.objects.link(probe)
        probe.location = X[0].tolist()
        con = probe.constraints.new("FOLLOW_TRACK")
        con.use_active_clip, con.clip, con.track, con.camera = False, clips[name], "p", cams[name]
        con.use_undistorted_position, con.frame_method = True, "STRETCH"
        for k in range(N_SETS):
            scene.frame_set(k)
            P = np.array(probe.evaluated_get(bpy.context.evaluated_depsgraph_get()).matrix_world.translation)
            miss = cam.project(P[None], distort=False)[0] - cam.project(X[k:k + 1], distort=False)[0]
            assert np.abs(miss).max() < 1e-3, (name, k, miss)


def test_clip_observations_recover_pushed_positions(scene, ring_take):
    from chutescope.addon.clip_tracks import clip_track_observations, take_clips

    X = _points(1)
    clips = take_clips(scene)
    clips["cam2"].frame_start = -3  # set k is clip frame k + 4
    status = ["ok", "ok", "low score", "ok", "ok", "ok"]
    tracks = {}
    for cam in ring_take.rig:
        uv = cam.project(X)
        uv[4] = np.nan  # not found at set 4
        tracks[cam.name] = _track_2d(cam, uv, status)
    from chutescope.addon.clip_tracks import push_track_to_clips

    push_track_to_clips(scene, "vent", tracks)
    obs = clip_track_observations(scene, ring_take.rig, N_SETS)["vent"]
    assert obs.shape == (N_SETS, 5, 2)
    for v, cam in enumerate(ring_take.rig):
        expected = tracks[cam.name].uv.copy()
        expected[2] = np.nan  # not "ok": a muted marker, left out
        np.testing.assert_array_equal(np.isnan(obs[:, v]), np.isnan(expected))
        good = np.isfinite(expected[:, 0])
        assert np.abs(obs[good, v] - expected[good]).max() < 1e-3
        markers = {m.frame: m for m in clips[cam.name].tracking.tracks["vent"].markers}
        start = clips[cam.name].frame_start
        assert sorted(markers) == [k - start + 1 for k in range(N_SETS + 1)]
        assert markers[2 - start + 1].mute and not markers[3 - start + 1].mute
        assert markers[4 - start + 1].mute and markers[N_SETS - start + 1].mute  # gaps end in disabled markers
        assert not any(m.is_keyed for m in markers.values())


def test_pushing_again_replaces_the_track(scene, ring_take):
    from chutescope.addon.clip_tracks import clip_track_observations, push_track_to_clips, take_clips

    cam = ring_take.rig["cam1"]
    push_track_to_clips(scene, "vent", {"cam1": _track_2d(cam, cam.project(_points(2)))})
    short = _track_2d(cam, cam.project(_points(3))[:3])
    push_track_to_clips(scene, "vent", {"cam1": short})
    tracks = [t for t in take_clips(scene)["cam1"].tracking.tracks if t.name == "vent"]
    assert len(tracks) == 1
    assert [m.frame for m in tracks[0].markers] == [1, 2, 3, 4]  # 4: the disabled end marker
    obs = clip_track_observations(scene, ring_take.rig, N_SETS)["vent"][:, 0]
    assert np.abs(obs[:3] - short.uv).max() < 1e-3 and np.isnan(obs[3:]).all()


# --- hand guidance -------------------------------------------------------------------------------


@pytest.mark.parametrize("cameras", [("cam1", "cam3"), ("cam1", "cam2", "cam4"),
                                     ("cam1", "cam2", "cam3", "cam4", "cam5")])
def test_clip_tracks_in_two_three_and_five_cameras_give_the_point(scene, ring_take, cameras):
    from chutescope.addon.track_empties import track_status_at, triangulate_clip_tracks

    X = _points(4)
    _place_markers(scene, ring_take, "buckle", X, cameras)
    results = triangulate_clip_tracks(scene, ring_take)
    assert set(results) == {"buckle"}
    tri = results["buckle"]
    assert tri.status == ["ok"] * N_SETS and np.all(tri.n_views == len(cameras))
    assert np.nanmax(tri.reproj_px) < 1e-3
    np.testing.assert_allclose(tri.xyz, X, atol=XYZ_TOL)
    obj = bpy.data.objects["track:buckle"]
    assert obj.users_collection[0].name == f"ChuteScope {ring_take.name}"
    frames, xyz = _keyed_location(obj)
    assert frames.tolist() == list(range(N_SETS))
    np.testing.assert_allclose(xyz, X, atol=XYZ_TOL)
    assert track_status_at(obj, 3) == "ok"
    on_disk = read_track_csv(ring_take.analysis_dir / "tracks" / "hand_buckle.csv")
    np.testing.assert_allclose(on_disk.xyz, X, atol=XYZ_TOL)
    assert np.isnan(on_disk.xyz_smooth).all() and on_disk.n_views.tolist() == [len(cameras)] * N_SETS


def test_a_wrong_marker_among_three_is_rejected_and_among_two_unkeys_the_frame(scene, ring_take):
    from chutescope.addon.track_empties import track_status_at, track_values_at, triangulate_clip_tracks

    X = _points(5)
    _place_markers(scene, ring_take, "three", X, ("cam1", "cam2", "cam3"), shift={("cam2", 2): (9.0, -6.0)})
    _place_markers(scene, ring_take, "two", X, ("cam1", "cam3"), shift={("cam3", 2): (9.0, -6.0)})
    results = triangulate_clip_tracks(scene, ring_take, max_reproj_px=1.0)

    three = results["three"]
    assert three.status == ["ok"] * N_SETS
    assert three.view_status[2, 1] == "reprojection" and three.n_views[2] == 2
    np.testing.assert_allclose(three.xyz, X, atol=XYZ_TOL)
    frames, xyz = _keyed_location(bpy.data.objects["track:three"])
    assert frames.tolist() == list(range(N_SETS))
    np.testing.assert_allclose(xyz, X, atol=XYZ_TOL)

    two = results["two"]
    assert two.status[2] == "views disagree" and np.isnan(two.xyz[2]).all()
    obj = bpy.data.objects["track:two"]
    frames, xyz = _keyed_location(obj)
    assert frames.tolist() == [0, 1, 3, 4, 5]
    np.testing.assert_allclose(xyz, X[[0, 1, 3, 4, 5]], atol=XYZ_TOL)
    assert 2 not in _keys(obj, '["reproj_px"]')[:, 0]
    assert track_status_at(obj, 2) == "views disagree" and track_values_at(obj, 2) == {"status": "views disagree"}
    assert read_track_csv(ring_take.analysis_dir / "tracks" / "hand_two.csv").status[2] == "views disagree"


def test_single_camera_tracks_are_skipped_and_removed_tracks_lose_their_empty(scene, ring_take):
    from chutescope.addon.track_empties import hand_track_file, triangulate_clip_tracks

    X = _points(6)
    _place_markers(scene, ring_take, "odd name/ü", X, ("cam2", "cam5"))
    _place_markers(scene, ring_take, "lonely", X, ("cam1",))
    assert set(triangulate_clip_tracks(scene, ring_take)) == {"odd name/ü"}
    path = hand_track_file(ring_take, "odd name/ü")
    assert path.is_file() and path.parent == ring_take.analysis_dir / "tracks" and "/" not in path.name[5:]
    assert hand_track_file(ring_take, "odd name/ü") != hand_track_file(ring_take, "odd name_ü")
    assert "track:odd name/ü" in bpy.data.objects
    # the user renames the track in one camera: it no longer pairs
    bpy.data.movieclips[f"{ring_take.name}:cam2"].tracking.tracks["odd name/ü"].name = "renamed"
    triangulate_clip_tracks(scene, ring_take)
    assert "track:odd name/ü" not in bpy.data.objects


def test_operator_reports_when_no_track_pairs(scene, ring_take):
    _place_markers(scene, ring_take, "lonely", _points(), ("cam1",))
    with pytest.raises(RuntimeError, match="two or more cameras"):
        bpy.ops.chutescope.triangulate_clip_tracks()
    assert scene.chutescope_tracking.status == "failed"


# --- bulk keys -----------------------------------------------------------------------------------


def test_key_track_keys_exactly_the_finite_frames_and_the_properties(clean_blend):
    from chutescope.addon.animation import fcurve_of, key_track

    n = 5000
    rng = np.random.default_rng(7)
    frames = np.arange(n) + 10
    xyz = rng.normal(0, 5, (n, 3))
    xyz[rng.random(n) < 0.1] = np.nan
    xyz[17, 1] = np.nan  # one NaN coordinate rejects the whole row
    reproj = np.where(rng.random(n) < 0.2, np.nan, rng.uniform(0, 2, n))
    views = rng.integers(0, 6, n).astype(float)
    obj = bpy.data.objects.new("e", None)
    bpy.context.scene.collection.objects.link(obj)
    key_track(obj, frames, -xyz, {"reproj_px": reproj})  # replaced below
    key_track(obj, frames, xyz, {"reproj_px": reproj, "n_views": views})
    assert len(bpy.data.actions) == 1
    good = np.all(np.isfinite(xyz), axis=1)
    for axis in range(3):
        keys = _keys(obj, "location", axis)
        np.testing.assert_array_equal(keys[:, 0], frames[good])
        np.testing.assert_array_equal(keys[:, 1], xyz[good, axis].astype(np.float32))
        assert all(k.interpolation == "LINEAR" for k in fcurve_of(obj, "location", axis).keyframe_points[:50])
    for name, values in (("reproj_px", reproj), ("n_views", views)):
        assert name in obj.keys()
        keys = _keys(obj, f'["{name}"]')
        fin = np.isfinite(values)
        np.testing.assert_array_equal(keys[:, 0], frames[fin])
        np.testing.assert_array_equal(keys[:, 1], values[fin].astype(np.float32))
    k = int(np.flatnonzero(good & np.isfinite(reproj))[100])
    bpy.context.scene.frame_set(int(frames[k]))
    np.testing.assert_allclose(np.array(obj.location), xyz[k], rtol=1e-6)
    assert obj["reproj_px"] == pytest.approx(reproj[k], rel=1e-6)


def test_bench_keying_reports_a_time_and_leaves_nothing(clean_blend):
    from chutescope.addon.bench_keys import bench_keying

    before = (len(bpy.data.objects), len(bpy.data.actions))
    result = bench_keying(200)
    assert result["n_frames"] == 200 and result["seconds"] > 0
    assert (len(bpy.data.objects), len(bpy.data.actions)) == before


# --- vent track files and operators --------------------------------------------------------------


def _vent_track(X):
    n = len(X)
    xyz = X.copy()
    status = ["ok"] * n
    xyz[1] = np.nan
    status[1] = "views disagree"
    smooth = X + 0.001
    smooth[1] = np.nan
    return Track3D(frame=np.arange(n), time_s=np.arange(n) / 50.0, xyz=xyz, xyz_smooth=smooth,
                   reproj_px=np.where(np.isnan(xyz[:, 0]), np.nan, 0.25), n_views=np.where(np.isnan(xyz[:, 0]), 0, 3),
                   status=status)


def test_import_tracks_builds_raw_and_smooth_empties_with_rejected_frames_unkeyed(scene, ring_take):
    from chutescope.addon.track_empties import track_values_at

    X = _points(8)
    write_track_csv(ring_take.analysis_dir / "tracks" / "vent.csv", _vent_track(X))
    assert bpy.ops.chutescope.import_tracks() == {"FINISHED"}
    coll = bpy.data.collections[f"ChuteScope {ring_take.name}"]
    raw, smooth = coll.objects["vent"], coll.objects["vent smooth"]
    frames, xyz = _keyed_location(raw)
    assert frames.tolist() == [0, 2, 3, 4, 5]
    np.testing.assert_allclose(xyz, X[[0, 2, 3, 4, 5]], atol=2e-6)  # 6 decimals in the file, float32 keys
    frames, xyz = _keyed_location(smooth)
    np.testing.assert_allclose(xyz, X[[0, 2, 3, 4, 5]] + 0.001, atol=2e-6)
    assert _keys(raw, '["reproj_px"]')[:, 0].tolist() == [0, 2, 3, 4, 5]
    np.testing.assert_array_equal(_keys(raw, '["n_views"]')[:, 1], [3, 0, 3, 3, 3, 3])
    values = track_values_at(raw, 3)
    assert values["status"] == "ok" and values["n_views"] == 3 and values["reproj_px"] == pytest.approx(0.25)
    np.testing.assert_allclose(values["xyz"], X[3], atol=2e-6)
    assert track_values_at(raw, 1) == {"status": "views disagree"}
    assert track_values_at(raw, 40)["status"] is None
    # again, without a smoothed track: the same raw object, the smooth one gone
    track = _vent_track(X)
    track.xyz_smooth[:] = np.nan
    write_track_csv(ring_take.analysis_dir / "tracks" / "vent.csv", track)
    assert bpy.ops.chutescope.import_tracks() == {"FINISHED"}
    assert [o.name for o in coll.objects if o.get("chutescope_role") == "track"] == ["vent"]


def test_import_tracks_without_files_says_which_file(scene, ring_take):
    with pytest.raises(RuntimeError, match=r"vent\.csv"):
        bpy.ops.chutescope.import_tracks()
    assert scene.chutescope_tracking.status == "failed"
    with pytest.raises(RuntimeError, match=r"vent_2d\.csv"):
        bpy.ops.chutescope.push_vent_to_clips()


def test_push_vent_operator_round_trips_the_2d_file(scene, ring_take):
    from chutescope.addon.clip_tracks import clip_track_observations

    X = _points(9)
    tracks = [_track_2d(cam, cam.project(X)) for cam in ring_take.rig]
    write_track_2d_csv(ring_take.analysis_dir / "tracks" / "vent_2d.csv", tracks)
    assert bpy.ops.chutescope.push_vent_to_clips() == {"FINISHED"}
    obs = clip_track_observations(scene, ring_take.rig, N_SETS)["vent"]
    for v, tr in enumerate(tracks):
        # the file keeps 4 decimals; the clips must add no more than float32 rounding to that
        written = np.round(tr.uv, 4)
        assert np.abs(obs[:, v] - written).max() < 1e-3


def _fake_track_job(monkeypatch, run):
    module = types.ModuleType("chutescope.core.tracking.track_job")

    class TrackConfig:
        def __init__(self, d):
            self.d = d

        @classmethod
        def from_dict(cls, d):
            return cls(dict(d))

    module.TrackConfig, module.run_tracking = TrackConfig, run

    def run_job(take, config, progress=None):   # core.jobs' entry: the start travels in the config
        return run(take, target="vent", start=config.d.pop("start", None), config=config, progress=progress)

    module.Config, module.run = TrackConfig, run_job
    monkeypatch.setitem(sys.modules, "chutescope.core.tracking.track_job", module)


def test_track_vent_runs_the_core_job_and_imports_its_tracks(scene, ring_take, monkeypatch):
    calls = []
    X = _points(10)

    def run_tracking(take, *, target="vent", start=None, config=None, progress=None):
        calls.append((take.root, target, start, config.d))
        progress(1, 2)
        write_track_csv(take.analysis_dir / "tracks" / "vent.csv", _vent_track(X))
        return {"frames": N_SETS}

    _fake_track_job(monkeypatch, run_tracking)
    state = scene.chutescope_tracking
    state.start_frame, state.vent_radius_px, state.max_reproj_px = 2, 12.5, 0.7
    assert bpy.ops.chutescope.track_vent() == {"FINISHED"}
    assert calls == [(ring_take.root, "vent", 2, {"max_reproj_px": pytest.approx(0.7), "vent_radius_px": 12.5,
                                                   "hints": {}})]
    assert "vent" in bpy.data.objects and state.status == "done"
    state.start_frame, state.vent_radius_px = -1, 0.0
    bpy.ops.chutescope.track_vent()
    assert calls[-1][2] is None and "vent_radius_px" not in calls[-1][3] and "confluence" not in calls[-1][3]
    state.find_confluence = False         # the tilt about the rig origin: the job is told so
    bpy.ops.chutescope.track_vent()
    assert calls[-1][3]["confluence"] is False
    state.find_confluence = True
    # the user's click: a clip track named "vent" gives the start frame and the hint positions
    P = _points()
    _place_markers(scene, ring_take, "vent", P, ("cam2",))
    bpy.ops.chutescope.track_vent()
    start, hints = calls[-1][2], calls[-1][3]["hints"]
    assert start == 0 and set(hints) == {"cam2"}
    assert np.allclose(hints["cam2"], ring_take.rig["cam2"].project(P[:1])[0], atol=1e-3)


def test_track_vent_reports_a_core_error_with_its_camera_and_frame(scene, monkeypatch):
    def run_tracking(take, **kwargs):
        raise InputError("the vent is not in the search window", camera="cam2", frame=4)

    _fake_track_job(monkeypatch, run_tracking)
    with pytest.raises(RuntimeError, match=r"camera 'cam2', frame 4: the vent is not"):
        bpy.ops.chutescope.track_vent()
    assert scene.chutescope_tracking.status == "failed"


def test_panel_draws_with_and_without_tracks(scene, ring_take, checking_panel):
    from chutescope.panels.tracking_panel import CHUTESCOPE_PT_tracking

    panel = checking_panel
    CHUTESCOPE_PT_tracking.draw(panel, bpy.context)
    write_track_csv(ring_take.analysis_dir / "tracks" / "vent.csv", _vent_track(_points()))
    bpy.ops.chutescope.import_tracks()
    _place_markers(scene, ring_take, "buckle", _points(), ("cam1", "cam2"))
    bpy.ops.chutescope.triangulate_clip_tracks()
    for frame in (0, 1, 99):
        scene.frame_set(frame)
        CHUTESCOPE_PT_tracking.draw(panel, bpy.context)
