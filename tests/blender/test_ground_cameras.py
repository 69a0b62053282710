"""Ground gimbal cameras in Blender: each camera's pointing animated from its azimuth/elevation
history (the Blender camera at every frame images like the pointed OpenCV camera), and the
canopy/payload tracks and the payload camera's canopy-relative track as empties."""
import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from chutescope.core.geometry.blender_camera import matrix_world  # noqa: E402
from chutescope.core.footage.take import load_take  # noqa: E402

pytestmark = pytest.mark.blender


@pytest.fixture(scope="module")
def ground_take(tmp_path_factory):
    from chutescope.core.synth.ground_cameras import make_ground_take

    path = make_ground_take(tmp_path_factory.mktemp("ground") / "take", width=320, height=240, duration_s=4.0,
                            gimbal_short_s=0.5)
    return load_take(path)


@pytest.fixture
def ground_scene(clean_blend, ground_take):
    from chutescope.addon.scene_builder import build_take_scene

    scene = bpy.context.scene
    scene.chutescope.take_path = str(ground_take.file)
    build_take_scene(ground_take, scene)
    return scene


def test_gimbal_cameras_follow_their_recorded_pointing(ground_scene, ground_take):
    from chutescope.addon.scene_builder import take_cameras

    cams = take_cameras(ground_scene)
    n = ground_take.time_base.n_sets
    for k in (0, n // 3, n // 2):
        ground_scene.frame_set(k)
        pointed = ground_take.pointed_cameras(k)
        for name, obj in cams.items():
            assert obj.get("chutescope_gimbal")
            want = matrix_world(pointed[name])
            got = np.array(obj.matrix_world)
            assert np.allclose(got[:3, 3], want[:3, 3], atol=1e-3)
            assert np.allclose(got[:3, :3], want[:3, :3], atol=1e-6), (name, k)
    # the gimbal files end half a second early: those frames have no key, the pose holds
    frames_without = [k for k in range(n) if ground_take.pointed_cameras(k)["cam1"] is None]
    assert frames_without and frames_without[0] > n // 2


def test_system_tracks_become_empties(ground_scene, ground_take):
    from chutescope.addon.track_empties import scene_track_objects, track_values_at
    from chutescope.core.tracking.system_track_job import run_system_tracking
    from chutescope.core.tracking.track_files import read_track_csv

    run_system_tracking(ground_take)
    assert bpy.ops.chutescope.import_tracks() == {"FINISHED"}
    assert ground_scene.chutescope_tracking.status == "done"
    # the operator runs the same job (blocking in background mode) and imports its empties
    assert bpy.ops.chutescope.track_system() == {"FINISHED"}
    assert "canopy" in ground_scene.chutescope_tracking.message
    names = {o["chutescope_track"] for o in scene_track_objects(ground_scene)}
    assert {"canopy", "payload"} <= names
    canopy = read_track_csv(ground_take.analysis_dir / "tracks" / "canopy.csv")
    k = int(np.flatnonzero(canopy.ok)[0])
    obj = next(o for o in scene_track_objects(ground_scene) if o["chutescope_track"] == "canopy")
    values = track_values_at(obj, k)
    assert values["status"] == "ok"
    assert np.allclose(values["xyz"], canopy.xyz[k], atol=1e-3)


def test_compute_products_on_a_ground_take_writes_the_system_products(ground_scene, ground_take):
    """Blender's Compute Products runs core.jobs' products, as the CLI does: on ground cameras'
    tracks that is swing frequency, plumb angle and angle of attack, keyed on the products object."""
    import csv

    from chutescope.addon.product_keys import product_value_at, products_object
    from chutescope.core.jobs import run_job

    products = ground_take.analysis_dir / "products"
    for name in ("system.csv", "swing_frequency.csv"):
        (products / name).unlink(missing_ok=True)
    run_job("track-system", ground_take)
    assert bpy.ops.chutescope.run_products() == {"FINISHED"}
    assert (products / "system.csv").is_file() and (products / "swing_frequency.csv").is_file()
    state = ground_scene.chutescope_products
    assert state.status == "done" and "plumb angle" in state.message
    rows = list(csv.DictReader(open(products / "system.csv")))
    row = next(r for r in rows if r["plumb_deg"] not in ("", "nan"))
    keyed = product_value_at(products_object(ground_scene), "plumb_deg", int(row["frame"]))
    assert keyed == pytest.approx(float(row["plumb_deg"]), abs=1e-3)


@pytest.fixture(scope="module")
def payload_take(tmp_path_factory):
    from chutescope.core.tracking.canopy_relative_job import run_canopy_relative
    from chutescope.core.synth.payload_camera import make_payload_camera_take

    take = load_take(make_payload_camera_take(tmp_path_factory.mktemp("payload") / "take", width=300, height=200,
                                              n_frames=12))
    run_canopy_relative(take)
    return take


def test_canopy_relative_empty_carries_position_and_twist(clean_blend, payload_take):
    import math

    from chutescope.addon.scene_builder import build_take_scene
    from chutescope.core.tracking.canopy_relative_pose import read_canopy_relative

    scene = bpy.context.scene
    scene.chutescope.take_path = str(payload_take.file)
    build_take_scene(payload_take, scene)
    assert bpy.ops.chutescope.import_tracks() == {"FINISHED"}
    obj = bpy.data.objects["canopy relative"]
    rel = read_canopy_relative(payload_take.analysis_dir / "tracks" / "canopy_relative.csv")
    cam = payload_take.rig[payload_take.payload_camera.camera]
    L = payload_take.payload_camera.trailing_distance_m
    for k in np.flatnonzero([s == "ok" for s in rel.status])[:3]:
        scene.frame_set(int(rel.frame[k]))
        M = np.array(obj.matrix_world)
        # back in the camera frame: (dx, dy, L), and the empty's x axis turned by the twist
        Xc = cam.R @ M[:3, 3] + cam.t
        assert np.allclose(Xc, [rel.dxy_m[k, 0], rel.dxy_m[k, 1], L], atol=1e-4)
        x_cam = cam.R @ M[:3, 0]
        assert math.degrees(math.atan2(x_cam[1], x_cam[0])) == pytest.approx(rel.twist_deg[k], abs=1e-3)
        assert obj["twist_deg"] == pytest.approx(rel.twist_deg[k], abs=1e-3)


def test_clip_markers_named_payload_are_hand_markers_of_the_system_tracking(ground_scene, ground_take):
    """A locked clip track named "payload" in cam1's clip: its marker is cam1's payload position
    at that frame set (status manual), through the Movie Clip API as a user leaves it."""
    import csv

    from chutescope.addon.clip_tracks import pixels_to_normalized, scene_to_clip_frame, take_clips

    clip = take_clips(ground_scene)["cam1"]
    k = 10
    with open(ground_take.root / "truth" / "pixels_cam1.csv", newline="") as fh:
        t = next(r for r in csv.DictReader(fh) if int(r["frame"]) == k)
    uv = np.array([float(t["payload_u"]), float(t["payload_v"])]) + 0.05   # where the person put it
    frame = int(scene_to_clip_frame(clip, k))
    track = clip.tracking.tracks.new(name="payload", frame=frame)
    marker = track.markers.find_frame(frame)
    marker.co = tuple(pixels_to_normalized(uv, 320, 240))
    track.lock = True
    assert bpy.ops.chutescope.track_system() == {"FINISHED"}
    with open(ground_take.analysis_dir / "tracks" / "payload_2d.csv", newline="") as fh:
        row = next(r for r in csv.DictReader(fh) if r["camera"] == "cam1" and int(r["frame"]) == k)
    assert row["status"] == "manual"
    assert np.allclose([float(row["u"]), float(row["v"])], uv, atol=1e-3)


def test_the_panel_settings_reach_the_jobs(ground_scene, ground_take):
    state = ground_scene.chutescope_tracking
    state.body_contrast, state.canopy_centre, state.panels = "dark", "silhouette", "orange,blue"
    config = state.system_config(ground_scene, ground_take)
    assert config["body_contrast"] == "dark" and config["scoring"] == {"canopy_centre": "silhouette"}
    assert state.canopy_relative_config(ground_scene, ground_take)["panels"] == ("orange", "blue")
    state.panels = "red"
    from chutescope.core.errors import InputError
    with pytest.raises(InputError):
        state.canopy_relative_config(ground_scene, ground_take)
    state.body_contrast, state.canopy_centre, state.panels = "sky", "darkest-spot", "red,green"
