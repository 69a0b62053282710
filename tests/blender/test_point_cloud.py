"""Animated point clouds: the per-frame cloud files of a take become one mesh per kind whose
Geometry Nodes modifier shows the points of the current frame (and a trailing window), placed
in the world frame so that the scene builder's cameras see them where the core projects them."""
import sys
import time
import types

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")
from bpy_extras.object_utils import world_to_camera_view  # noqa: E402
from mathutils import Matrix, Vector  # noqa: E402

from chutescope.core.geometry.blender_camera import camera_view_to_pixels  # noqa: E402
from chutescope.core.reconstruction.cloud_store import Cloud, FrameClouds, frame_file, write_frame_clouds  # noqa: E402
from chutescope.core.errors import InputError  # noqa: E402

pytestmark = pytest.mark.blender

N_FRAMES = 12


def _cloud(rng, n, frame, centre=(0.0, 0.0, 6.0)):
    xyz = rng.normal(0.0, 0.4, (n, 3)) + np.asarray(centre)
    return Cloud(xyz=xyz, reproj_px=rng.uniform(0.0, 1.0, n) + frame, n_views=rng.integers(2, 4, n),
                 cameras=np.full(n, 3), intensity=rng.uniform(0.0, 1.0, n), depth_m=xyz[:, 2],
                 angle_deg=rng.uniform(1.0, 30.0, n))


def _count(frame: int, kind: str) -> int:
    return (20 + 3 * frame) if kind == "pairwise" else (5 + frame % 4)  # varies per frame; never the same


def _write_clouds(root, frames=range(N_FRAMES), seed=0, centre=(0.0, 0.0, 6.0)):
    rng = np.random.default_rng(seed)
    written = {}
    for f in frames:
        clouds = {kind: _cloud(rng, _count(f, kind), f, centre) for kind in ("pairwise", "triplet")}
        write_frame_clouds(root / "analysis" / "clouds", FrameClouds(frame=f, clouds=clouds, meta={"time_s": f / 50}))
        written[f] = clouds
    return written


def _evaluated_points(obj, frame: int) -> dict[str, np.ndarray]:
    """The points the modifier shows at scene frame `frame`: position (world), frame, color_value."""
    scene = bpy.context.scene
    scene.frame_set(frame)
    dg = bpy.context.evaluated_depsgraph_get()
    ob_eval = obj.evaluated_get(dg)
    geometry = ob_eval.evaluated_geometry()  # owns the point cloud: keep it alive while reading
    pc = geometry.pointcloud
    if pc is None:
        return {"position": np.zeros((0, 3)), "frame": np.zeros(0, np.int32), "color_value": np.zeros(0)}
    n = len(pc.points)
    out = {"position": np.zeros(n * 3, np.float32), "frame": np.zeros(n, np.int32),
           "color_value": np.zeros(n, np.float32), "reproj_px": np.zeros(n, np.float32)}
    pc.attributes["position"].data.foreach_get("vector", out["position"])
    for name in ("frame", "color_value", "reproj_px"):
        pc.attributes[name].data.foreach_get("value", out[name])
    M = np.array(ob_eval.matrix_world)
    out["position"] = out["position"].reshape(-1, 3) @ M[:3, :3].T + M[:3, 3]
    return out


def _mesh_attribute(mesh, name, dtype):
    values = np.zeros(len(mesh.vertices), dtype)
    mesh.attributes[name].data.foreach_get("value", values)
    return values


def test_import_builds_one_mesh_per_kind_with_attributes(clean_blend, tmp_path):
    from chutescope.addon.point_cloud import import_take_clouds

    written = _write_clouds(tmp_path)
    built = import_take_clouds(tmp_path)
    assert set(built) == {"pairwise", "triplet"}
    for kind, obj in built.items():
        mesh = obj.data
        assert obj.type == "MESH" and len(mesh.edges) == 0 and len(mesh.polygons) == 0
        assert len(mesh.vertices) == sum(_count(f, kind) for f in range(N_FRAMES))
        assert np.allclose(np.array(obj.matrix_world), np.eye(4))  # world frame as is
        frame = _mesh_attribute(mesh, "frame", np.int32)
        reproj = _mesh_attribute(mesh, "reproj_px", np.float32)
        n_views = _mesh_attribute(mesh, "n_views", np.int32)
        depth = _mesh_attribute(mesh, "depth_m", np.float32)
        xyz = np.zeros(len(mesh.vertices) * 3, np.float32)
        mesh.attributes["position"].data.foreach_get("vector", xyz)
        xyz = xyz.reshape(-1, 3)
        for f, clouds in written.items():
            sel = frame == f  # set f is scene frame f (the scene builder's mapping)
            cloud = clouds[kind]
            assert sel.sum() == len(cloud)
            np.testing.assert_array_equal(reproj[sel], cloud.reproj_px)
            np.testing.assert_array_equal(n_views[sel], cloud.n_views)
            np.testing.assert_array_equal(depth[sel], cloud.depth_m)
            np.testing.assert_allclose(xyz[sel], cloud.xyz, atol=1e-6)
        assert obj.modifiers["ChuteScope Cloud"].node_group.name == "ChuteScope Animated Cloud"


def test_scene_frame_shows_exactly_that_frames_points_and_the_trailing_window(clean_blend, tmp_path):
    from chutescope.addon.point_cloud import import_take_clouds, points_in_window, set_cloud_display

    _write_clouds(tmp_path)
    built = import_take_clouds(tmp_path)
    for kind, obj in built.items():
        for f in (0, 1, 5, N_FRAMES - 1):
            shown = _evaluated_points(obj, f)
            assert len(shown["frame"]) == _count(f, kind) == points_in_window(obj, f)
            assert set(shown["frame"].tolist()) == {f}
            assert np.all((shown["reproj_px"] >= f) & (shown["reproj_px"] < f + 1))  # the points of f
        assert len(_evaluated_points(obj, N_FRAMES + 3)["frame"]) == 0  # after the last frame: nothing
        window = 4
        set_cloud_display(obj, trailing_frames=window)
        for f in (0, 2, 7, N_FRAMES - 1, N_FRAMES + 1):
            shown = _evaluated_points(obj, f)
            frames = [g for g in range(f - window + 1, f + 1) if 0 <= g < N_FRAMES]
            assert sorted(set(shown["frame"].tolist())) == frames
            assert len(shown["frame"]) == sum(_count(g, kind) for g in frames) == points_in_window(obj, f, window)


def test_offset_or_function_maps_frame_sets_to_scene_frames(clean_blend):
    from chutescope.addon.point_cloud import build_animated_cloud

    rng = np.random.default_rng(1)
    frames = [(k, _cloud(rng, 7 + k, k)) for k in (3, 1, 2)]  # any order
    shifted = build_animated_cloud(frames, "triplet", "shifted", scene_frame_of=100)
    assert sorted(set(_mesh_attribute(shifted.data, "frame", np.int32).tolist())) == [101, 102, 103]
    assert len(_evaluated_points(shifted, 102)["frame"]) == 9
    doubled = build_animated_cloud(frames, "triplet", "doubled", scene_frame_of=lambda k: 2 * k + 1)
    assert sorted(set(_mesh_attribute(doubled.data, "frame", np.int32).tolist())) == [3, 5, 7]
    assert len(_evaluated_points(doubled, 7)["frame"]) == 10


def test_reimport_replaces_the_objects(clean_blend, tmp_path):
    from chutescope.addon.point_cloud import import_take_clouds, scene_clouds

    _write_clouds(tmp_path)
    first = import_take_clouds(tmp_path)
    names = {kind: obj.name for kind, obj in first.items()}
    _write_clouds(tmp_path, frames=range(N_FRAMES, N_FRAMES + 2))  # two more frames finished
    again = import_take_clouds(tmp_path)
    clouds = scene_clouds(bpy.context.scene)
    assert len(clouds) == 2 and {o.name for o in clouds} == set(names.values())
    assert {kind: obj.name for kind, obj in again.items()} == names
    assert len([m for m in bpy.data.meshes if m.name.startswith(tmp_path.name)]) == 2
    assert len(again["pairwise"].data.vertices) == sum(_count(f, "pairwise") for f in range(N_FRAMES + 2))
    assert len([g for g in bpy.data.node_groups if g.name.startswith("ChuteScope Animated Cloud")]) == 1
    only = import_take_clouds(tmp_path, kinds=("triplet",), frames=[2, 3])
    assert len(only["triplet"].data.vertices) == _count(2, "triplet") + _count(3, "triplet")


def test_import_without_clouds_or_with_a_bad_file_raises_a_clear_error(clean_blend, tmp_path):
    from chutescope.addon.point_cloud import import_take_clouds

    with pytest.raises(InputError, match="no finished point clouds"):
        import_take_clouds(tmp_path)
    _write_clouds(tmp_path, frames=[0, 1])
    frame_file(tmp_path / "analysis" / "clouds", 1).write_bytes(b"not a zip")
    with pytest.raises(InputError, match="frame_000001.npz"):
        import_take_clouds(tmp_path)


def test_colour_by_and_display_settings_drive_the_modifier_live(clean_blend, tmp_path):
    from chutescope.addon.point_cloud import cloud_display, color_range, import_take_clouds

    _write_clouds(tmp_path)
    built = import_take_clouds(tmp_path)
    state = bpy.context.scene.chutescope_reconstruction
    obj = built["pairwise"]
    state.trailing_frames = 3
    state.point_radius = 0.05
    state.color_by = "reprojection"
    shown = cloud_display(obj)
    assert shown["Trailing Frames"] == 3 and shown["Point Radius"] == pytest.approx(0.05)
    assert shown["Color By"] == 1
    lo, hi = color_range(obj, "reprojection")
    assert (shown["Color Min"], shown["Color Max"]) == pytest.approx((lo, hi))
    assert lo == 0.0 and N_FRAMES - 1 < hi <= N_FRAMES  # 98th percentile of reproj_px over all frames
    points = _evaluated_points(obj, 6)
    assert set(points["frame"].tolist()) == {4, 5, 6}
    np.testing.assert_allclose(points["color_value"], np.clip((points["reproj_px"] - lo) / (hi - lo), 0, 1), atol=1e-5)
    state.show_triplet = False
    assert built["triplet"].hide_viewport and built["triplet"].hide_render and not obj.hide_viewport
    state.show_triplet = True
    assert not built["triplet"].hide_viewport


def test_render_colours_points_by_the_chosen_attribute(clean_blend, tmp_path):
    from chutescope.addon.point_cloud import build_animated_cloud, set_cloud_display

    cloud = Cloud(xyz=[[-0.5, 0, 0], [0.5, 0, 0]], reproj_px=[0, 0], n_views=[2, 3], cameras=[3, 3],
                  intensity=[0.0, 1.0], depth_m=[1.0, 0.0], angle_deg=[1, 1])
    obj = build_animated_cloud([(1, cloud)], "pairwise", "two points")
    scene = bpy.context.scene
    scene.frame_set(1)
    cam = bpy.data.objects.new("cam", bpy.data.cameras.new("cam"))
    scene.collection.objects.link(cam)
    cam.matrix_world = Matrix.Translation((0, -4, 0)) @ Matrix.Rotation(np.pi / 2, 4, "X")
    scene.camera = cam
    scene.render.engine = "CYCLES"
    scene.cycles.samples, scene.cycles.device = 4, "CPU"
    scene.view_settings.view_transform = "Standard"
    scene.render.resolution_x, scene.render.resolution_y, scene.render.resolution_percentage = 64, 32, 100
    scene.render.filepath = str(tmp_path / "r.png")
    scene.render.image_settings.file_format = "PNG"

    def rendered():
        bpy.ops.render.render(write_still=True)
        img = bpy.data.images.load(scene.render.filepath, check_existing=False)
        px = np.array(img.pixels[:]).reshape(32, 64, 4)
        bpy.data.images.remove(img)
        return px[16, 16, :3], px[16, 48, :3]  # left point, right point

    purple, yellow = np.array([0.55, 0.07, 0.61]), np.array([1.0, 0.95, 0.42])  # the ramp's ends in sRGB
    set_cloud_display(obj, point_radius=0.3, color_by="intensity", color_min=0.0, color_max=1.0)
    left, right = rendered()
    np.testing.assert_allclose(left, purple, atol=0.06)
    np.testing.assert_allclose(right, yellow, atol=0.06)
    set_cloud_display(obj, color_by="depth", color_min=0.0, color_max=1.0)  # the other way round
    left, right = rendered()
    np.testing.assert_allclose(left, yellow, atol=0.06)
    np.testing.assert_allclose(right, purple, atol=0.06)


def test_panel_draws(clean_blend, tmp_path, checking_panel):
    from chutescope.panels.reconstruction_panel import CHUTESCOPE_PT_reconstruction

    panel = checking_panel
    CHUTESCOPE_PT_reconstruction.draw(panel, bpy.context)
    _write_clouds(tmp_path)
    from chutescope.addon.point_cloud import import_take_clouds

    import_take_clouds(tmp_path)
    CHUTESCOPE_PT_reconstruction.draw(panel, bpy.context)


# --- placement in the take's world frame, seen through the scene builder's cameras -------------


@pytest.fixture
def small_take(tmp_path):
    from chutescope.core.footage.take import create_take

    from ..core.footage.test_take import ANIPOSE_TOML, _png_folder

    root = tmp_path / "rec"
    root.mkdir()
    (root / "calibration.toml").write_text(ANIPOSE_TOML)
    _png_folder(root / "left", 4)
    _png_folder(root / "right", 4, start=100)
    return create_take(tmp_path / "take", calibration=root / "calibration.toml",
                       sources={"left": root / "left", "right": root / "right"}, fps=50.0)


def test_points_project_through_the_scene_cameras_where_the_core_projects_them(clean_blend, small_take):
    from chutescope.addon.point_cloud import import_take_clouds
    from chutescope.addon.scene_builder import build_take_scene, set_render_frame, take_cameras

    scene = bpy.context.scene
    build_take_scene(small_take, scene, footage=False)
    rig = small_take.rig
    # points that both cameras see: unprojected from the left camera's image at 2..9 m
    rng = np.random.default_rng(5)
    left = rig["left"]
    for f in range(4):
        clouds = {}
        for kind in ("pairwise", "triplet"):
            n = 40
            uv = np.stack([rng.uniform(5, left.width - 6, n), rng.uniform(5, left.height - 6, n)], -1)
            X = left.unproject(uv, depth=rng.uniform(2.0, 9.0, n))
            clouds[kind] = Cloud(xyz=X, reproj_px=np.zeros(n), n_views=np.full(n, 2), cameras=np.full(n, 3),
                                 intensity=np.full(n, 0.5), depth_m=X[:, 2], angle_deg=np.full(n, 5.0))
        write_frame_clouds(small_take.analysis_dir / "clouds", FrameClouds(frame=f, clouds=clouds))
    built = import_take_clouds(small_take.root)
    coll = bpy.data.collections[f"ChuteScope {small_take.name}"]
    assert {o.name for o in coll.all_objects} >= {o.name for o in built.values()}  # inside the take's collection
    cams = take_cameras(scene)
    worst = 0.0
    for kind, obj in built.items():
        X = _evaluated_points(obj, 2)["position"].astype(float)  # what Blender shows at frame 2
        assert len(X) == 40
        for name, cam_obj in cams.items():
            cam = rig[name]
            set_render_frame(scene, cam)
            bpy.context.view_layer.update()
            ndc = np.array([list(world_to_camera_view(scene, cam_obj, Vector(p)))[:2] for p in X])
            blender_px = camera_view_to_pixels(ndc, cam.width, cam.height)
            core_px = cam.project(X, distort=False)  # the Blender camera images undistorted
            err = np.linalg.norm(blender_px - core_px, axis=1).max()
            worst = max(worst, err)
            assert err < 1e-2, f"{kind} through {name}: {err:.4f} px"
    print(f"cloud points through the scene cameras: worst disagreement {worst:.2e} px")


# --- the operators ------------------------------------------------------------------------------


@pytest.fixture
def fake_reconstruct_job(monkeypatch):
    """A stand-in core.reconstruction.reconstruct_job: writes clouds like the real one and reports progress."""
    calls = {}

    def run_reconstruction(take, *, frames=None, workers=None, scheduler=None, config=None, progress=None):
        from pathlib import Path

        from chutescope.core.footage.take import load_take

        t = load_take(take)
        calls.update(take=take, frames=frames, workers=workers, scheduler=scheduler, config=config)
        done = list(frames if frames is not None else range(t.time_base.n_sets))
        if calls.get("fail"):
            from chutescope.core.errors import ChuteScopeError

            raise ChuteScopeError("no features in any frame", path=take, fix="check the footage")
        for i, f in enumerate(done):
            _write_clouds(Path(t.root), frames=[f], seed=f)
            if progress is not None:
                progress(i + 1, len(done))
        return {"frames_done": done, "frames_failed": [], "clouds_dir": str(t.analysis_dir / "clouds")}

    from chutescope.core.reconstruction import reconstruct_job

    module = types.ModuleType("chutescope.core.reconstruction.reconstruct_job")
    module.run_reconstruction = run_reconstruction
    module.ReconstructConfig = module.Config = reconstruct_job.ReconstructConfig

    def run_job(take, config, progress=None):   # core.jobs' entry
        return run_reconstruction(str(take.root), frames=config.frames, workers=config.workers,
                                  scheduler=config.scheduler, config=config, progress=progress)

    module.run = run_job
    monkeypatch.setitem(sys.modules, "chutescope.core.reconstruction.reconstruct_job", module)
    return calls


def test_reconstruct_operator_runs_the_job_and_imports_the_clouds(clean_blend, small_take, fake_reconstruct_job):
    from chutescope.addon.point_cloud import scene_clouds
    from chutescope.addon.scene_builder import build_take_scene

    scene = bpy.context.scene
    build_take_scene(small_take, scene, footage=False)
    state = scene.chutescope_reconstruction
    state.use_frame_range, state.frame_first, state.frame_last, state.workers = True, 1, 2, 0
    assert bpy.ops.chutescope.reconstruct() == {"FINISHED"}
    assert fake_reconstruct_job["frames"] == [1, 2] and fake_reconstruct_job["workers"] is None
    # the preferences' defaults (Blender keeps none for an add-on registered without addon_utils)
    from chutescope.core.reconstruction.sift_options import SiftOptions
    assert fake_reconstruct_job["config"].options.sift == SiftOptions() and fake_reconstruct_job["scheduler"] is None
    assert state.status == "done" and "2 frames reconstructed" in state.message
    clouds = {o["chutescope_kind"]: o for o in scene_clouds(scene)}
    assert len(clouds["pairwise"].data.vertices) == _count(1, "pairwise") + _count(2, "pairwise")
    # Import Clouds alone: the same objects again, not new ones
    assert bpy.ops.chutescope.import_clouds() == {"FINISHED"}
    assert len(scene_clouds(scene)) == 2


def test_reconstruct_operator_reports_errors_without_raising_inside_blender(clean_blend, small_take,
                                                                             fake_reconstruct_job, monkeypatch):
    from chutescope.addon.scene_builder import build_take_scene

    scene = bpy.context.scene
    build_take_scene(small_take, scene, footage=False)
    state = scene.chutescope_reconstruction
    fake_reconstruct_job["fail"] = True
    with pytest.raises(RuntimeError, match="no features in any frame"):  # bpy turns a reported ERROR into this
        bpy.ops.chutescope.reconstruct()
    assert state.status == "failed" and "no features" in state.message
    with pytest.raises(RuntimeError, match="no finished point clouds"):
        bpy.ops.chutescope.import_clouds()
    monkeypatch.setitem(sys.modules, "chutescope.core.reconstruction.reconstruct_job", None)  # not installed / not written
    with pytest.raises(RuntimeError, match="reconstruction is not available"):
        bpy.ops.chutescope.reconstruct()


def test_operators_need_a_take(clean_blend):
    assert not bpy.ops.chutescope.reconstruct.poll()
    assert not bpy.ops.chutescope.import_clouds.poll()


# --- size ---------------------------------------------------------------------------------------


def _build_timing(n_frames: int, n_points: int):
    from chutescope.addon.point_cloud import build_animated_cloud

    rng = np.random.default_rng(2)
    base = _cloud(rng, n_points, 0)
    frames = [(k, base) for k in range(n_frames)]  # the same arrays each frame: the build copies them
    t0 = time.perf_counter()
    obj = build_animated_cloud(frames, "pairwise", "big")
    build_s = time.perf_counter() - t0
    assert len(obj.data.vertices) == n_frames * n_points
    _evaluated_points(obj, 0)
    t0 = time.perf_counter()
    for f in (n_frames // 3, n_frames // 2, n_frames - 1):
        assert len(_evaluated_points(obj, f)["frame"]) == n_points
    frame_s = (time.perf_counter() - t0) / 3
    print(f"\n{n_frames} frames x {n_points} points = {n_frames * n_points / 1e6:.1f} M points: "
          f"build {build_s:.2f} s, one frame change (evaluate + read back) {frame_s * 1e3:.0f} ms")


def test_build_time_500_frames(clean_blend):
    _build_timing(500, 3000)


@pytest.mark.slow
def test_build_time_5000_frames(clean_blend):
    _build_timing(5000, 3000)


def test_a_step_already_running_is_not_started_twice(clean_blend, small_take, fake_reconstruct_job, monkeypatch):
    from chutescope.addon import job_operator
    from chutescope.addon.scene_builder import build_take_scene

    class Running:
        finished = False

    build_take_scene(small_take, bpy.context.scene, footage=False)
    key = job_operator.job_key(bpy.context.scene, "chutescope_reconstruction")
    monkeypatch.setitem(job_operator.RUNNING_JOBS, key, Running())
    assert not bpy.ops.chutescope.reconstruct.poll()     # greyed out, with the reason
    assert job_operator.step_running(bpy.context, "chutescope_reconstruction").startswith("This step is running")
    assert "frames" not in fake_reconstruct_job   # the job was never run


def test_a_file_saved_while_a_step_ran_opens_without_a_running_step(clean_blend, tmp_path):
    state = bpy.context.scene.chutescope_reconstruction
    state.status, state.progress = "running", "3/40 frames"
    bpy.ops.wm.save_as_mainfile(filepath=str(tmp_path / "running.blend"))
    bpy.ops.wm.open_mainfile(filepath=str(tmp_path / "running.blend"))
    state = bpy.context.scene.chutescope_reconstruction
    assert state.status == "cancelled" and state.progress == "" and "saved while this step ran" in state.message


def test_export_panel_writes_the_clouds_as_ply(clean_blend, small_take, tmp_path):
    from chutescope.addon.scene_builder import build_take_scene
    from chutescope.core.reconstruction.ply_export import read_cloud_ply

    scene = bpy.context.scene
    build_take_scene(small_take, scene, footage=False)
    _write_clouds(small_take.root, frames=[1, 2])
    out = tmp_path / "ply"
    assert bpy.ops.chutescope.export_clouds(directory=str(out)) == {"FINISHED"}
    assert sorted(p.name for p in out.glob("*.ply")) == [
        "frame_000001_pairwise.ply", "frame_000001_triplet.ply", "frame_000002_pairwise.ply",
        "frame_000002_triplet.ply"]
    assert len(read_cloud_ply(out / "frame_000002_pairwise.ply")["x"]) == _count(2, "pairwise")
    state = scene.chutescope_export
    assert state.status == "done" and "4 PLY files" in state.message
    scene.frame_set(7)   # no clouds there
    with pytest.raises(RuntimeError, match="no reconstructed clouds for frame set 7"):
        bpy.ops.chutescope.export_clouds(directory=str(out), current_frame_only=True)


def test_cancel_with_no_job_running_clears_a_stale_running_state(clean_blend):
    state = bpy.context.scene.chutescope_reconstruction
    state.status = "running"
    assert bpy.ops.chutescope.cancel_job(step="chutescope_reconstruction") == {"CANCELLED"}
    assert state.status == "cancelled" and "No job of this step was running" in state.message
