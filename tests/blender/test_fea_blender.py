"""The FEA overlay in Blender: Overlay FEA on a small take (clouds over the crown of a "hat"
canopy, a vent track, one frame whose vent is missing) builds "ChuteScope FEA" with the FEA
surface keyed to alignment.json at each compared frame and the measured cloud coloured by the
core's signed distances; a time series shows its steps in turn; moving the FEA object and
pressing Compare Moved Overlay changes the frame's mean by the offset; bad input is reported.

The take data and the hat surface come from tests/core/fea/test_fea_follow.py: the points lie at
known heights over the flat crown, whose normal is the canopy axis, so a move of delta along
the axis changes every signed distance by exactly -delta."""
from __future__ import annotations

import shutil
import types

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from chutescope.core.fea import fea_overlay as fo  # noqa: E402
from chutescope.core.footage.take import create_take  # noqa: E402

from ..core.fea.test_fea_follow import (FRAMES, N_PER_FRAME, NO_VENT_FRAME, OFFSETS, hat_mesh,  # noqa: E402
                                    write_ply, write_take_data)
from .test_products import _rig  # noqa: E402

pytestmark = pytest.mark.blender

N_SETS = 5


def _sources(root):
    import cv2
    from chutescope.core.geometry.rig_io import save_rig

    rig = _rig()
    save_rig(rig, root / "calibration.toml")
    sources = {}
    for cam in rig:
        folder = root / cam.name
        folder.mkdir()
        for k in range(N_SETS):
            cv2.imwrite(str(folder / f"img{k:04d}.png"), np.full((cam.height, cam.width), 40 + 10 * k, np.uint8))
        sources[cam.name] = folder
    return sources


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    """A take with clouds and a vent track, a bare take (no clouds), the hat as .ply and a
    two-step series of it."""
    base = tmp_path_factory.mktemp("fea_blender")
    sources = _sources(base)
    take = create_take(base / "take", calibration=base / "calibration.toml", sources=sources, fps=20.0)
    bare = create_take(base / "bare", calibration=base / "calibration.toml", sources=sources, fps=20.0)
    hat = hat_mesh()
    truth = write_take_data(take.root, hat)
    series = base / "series"
    series.mkdir()
    write_ply(series / "canopy_000.ply", hat)
    write_ply(series / "canopy_010.ply", hat_mesh(r_skirt=1.4, lift=0.01))
    return types.SimpleNamespace(take=take, bare=bare, hat=hat, truth=truth, mesh=write_ply(base / "hat.ply", hat),
                                 series=series, base=base)


@pytest.fixture
def scene(clean_blend, files):
    from chutescope.addon.scene_builder import build_take_scene

    scene = bpy.context.scene
    build_take_scene(files.take, scene, footage=False)
    yield scene
    shutil.rmtree(files.take.analysis_dir / "fea", ignore_errors=True)


def _overlay(scene, mesh, align="axis", units="m"):
    state = scene.chutescope_fea
    state.mesh_path, state.align, state.units = str(mesh), align, units
    return bpy.ops.chutescope.overlay_fea()


class _RecordingLayout:
    """A panel layout that keeps every label's text and checks every property drawn exists."""

    def __init__(self, labels):
        object.__setattr__(self, "_labels", labels)

    def __getattr__(self, name):
        return lambda *a, **k: _RecordingLayout(self._labels)

    def __setattr__(self, name, value):
        pass

    def label(self, text="", **k):
        self._labels.append(text)
        return _RecordingLayout(self._labels)

    def prop(self, data, prop, **k):
        assert prop in data.bl_rna.properties, prop
        return _RecordingLayout(self._labels)


def _labels(context=None):
    from chutescope.panels.fea_panel import CHUTESCOPE_PT_fea

    labels = []
    CHUTESCOPE_PT_fea.draw(types.SimpleNamespace(layout=_RecordingLayout(labels)), context or bpy.context)
    return labels


def _shown(obj, frame):
    """(number of points the modifier shows at `frame`, their colour values)."""
    scene = bpy.context.scene
    scene.frame_set(frame)
    ev = obj.evaluated_get(bpy.context.evaluated_depsgraph_get())
    geometry = ev.evaluated_geometry()
    pc = geometry.pointcloud
    if pc is None:
        return 0, np.zeros(0)
    c = np.zeros(len(pc.points), np.float32)
    pc.attributes["fea_color_value"].data.foreach_get("value", c)
    return len(pc.points), c


def test_overlay_fea_builds_the_keyed_surface_and_the_coloured_cloud(scene, files):
    from chutescope.addon.animation import fcurve_of
    from chutescope.addon.fea_overlay import (COLLECTION_NAME, DISTANCE_ATTRIBUTE, distance_cloud, distance_display,
                                              fea_objects, frame_distances, frame_stats)

    assert _overlay(scene, files.mesh) == {"FINISHED"}
    state = scene.chutescope_fea
    assert state.status == "done", state.message
    assert "3 frames compared" in state.message and "1 frames not compared" in state.message
    coll = bpy.data.collections[COLLECTION_NAME]
    assert coll.name in scene.collection.children
    assert {o.name for o in coll.objects} == {"FEA canopy", "FEA signed distance"}
    (obj,) = fea_objects(scene)
    assert len(obj.data.vertices) == len(files.hat.vertices) and len(obj.data.polygons) == len(files.hat.triangles)
    co = np.zeros(3 * len(obj.data.vertices), np.float32)
    obj.data.vertices.foreach_get("co", co)
    np.testing.assert_allclose(co.reshape(-1, 3), files.hat.vertices, atol=1e-6)   # FEA coordinates, metres
    mat = obj.data.materials[0]
    assert mat.diffuse_color[3] == pytest.approx(state.opacity)
    assert mat.surface_render_method == "BLENDED"
    bsdf = next(n for n in mat.node_tree.nodes if n.bl_idname == "ShaderNodeBsdfPrincipled")
    assert bsdf.inputs["Alpha"].default_value == pytest.approx(state.opacity)
    state.opacity = 0.7                                            # the panel's slider
    assert bsdf.inputs["Alpha"].default_value == pytest.approx(0.7) and mat.diffuse_color[3] == pytest.approx(0.7)

    # the keyed matrix is alignment.json's at every compared frame; the frame that failed has no key
    transforms = fo.read_alignment(files.take)
    assert list(transforms) == list(FRAMES)
    for k in FRAMES:
        scene.frame_set(k)
        np.testing.assert_allclose(np.array(obj.matrix_world), transforms[k], atol=2e-6)
        np.testing.assert_allclose(transforms[k], files.truth[k][0], atol=1e-9)
    for path, n in (("location", 3), ("rotation_quaternion", 4), ("scale", 3)):
        for i in range(n):
            fc = fcurve_of(obj, path, i)
            keys = np.zeros(2 * len(fc.keyframe_points), np.float32)
            fc.keyframe_points.foreach_get("co", keys)
            assert keys[::2].tolist() == list(FRAMES), (path, i)

    # the cloud: every compared frame's points with the core's signed distances
    cloud = distance_cloud(scene)
    assert list(cloud["chutescope_scene_frames"]) == list(FRAMES)
    assert list(cloud["chutescope_frame_counts"]) == [N_PER_FRAME] * len(FRAMES)
    frame_attr = np.zeros(len(cloud.data.vertices), np.int32)
    cloud.data.attributes["frame"].data.foreach_get("value", frame_attr)
    assert np.array_equal(frame_attr, np.repeat(FRAMES, N_PER_FRAME))
    assert cloud.data.attributes[DISTANCE_ATTRIBUTE].data_type == "FLOAT"
    rows = fo.read_comparison(files.take)
    pooled = []
    for k in FRAMES:
        core = fo.compare_at_transform(files.take, files.mesh, k, transforms[k])
        np.testing.assert_allclose(frame_distances(cloud, k), core["distances"], atol=1e-7)
        np.testing.assert_allclose(frame_distances(cloud, k), files.truth[k][1], atol=3e-6)
        pooled.append(core["distances"])
        st = frame_stats(scene, k)
        assert st["n_points"] == N_PER_FRAME == rows[k]["n_points"]
        for c in ("mean_signed_m", "std_m", "rms_m", "p05_m", "p50_m", "p95_m"):
            assert st[c] == pytest.approx(core["stats"][c], abs=1e-12)
            assert st[c] == pytest.approx(rows[k][c], rel=1e-5)
    assert frame_stats(scene, NO_VENT_FRAME) is None
    r = np.percentile(np.abs(np.concatenate(pooled)), 95)
    assert cloud["chutescope_fea_range_m"] == pytest.approx(r)
    display = distance_display(cloud)
    assert display["Color Min"] == pytest.approx(-r) and display["Color Max"] == pytest.approx(r)

    # what Blender shows: the current frame's points, coloured on the symmetric scale
    n, colour = _shown(cloud, 2)
    assert n == N_PER_FRAME
    expected = np.clip((files.truth[2][1] + r) / (2 * r), 0, 1)
    np.testing.assert_allclose(np.sort(colour), np.sort(expected), atol=1e-4)
    assert _shown(cloud, NO_VENT_FRAME)[0] == 0


def test_compare_moved_overlay_follows_the_users_transform(scene, files):
    from chutescope.addon.fea_overlay import distance_cloud, fea_objects, frame_distances, frame_stats

    assert _overlay(scene, files.mesh) == {"FINISHED"}
    (obj,) = fea_objects(scene)
    cloud = distance_cloud(scene)
    scene.frame_set(1)
    before = frame_stats(scene, 1)
    d_before = {k: frame_distances(cloud, k).copy() for k in FRAMES}
    assert f"  mean {1e3 * before['mean_signed_m']:+.1f}  std" in " ".join(_labels())
    T = np.array(obj.matrix_world)
    delta = 0.05
    axis = T[:3, 2] / np.linalg.norm(T[:3, 2])       # the crown normal = the canopy axis
    obj.location = (np.array(obj.location) + delta * axis).tolist()   # the user moves it (no key)

    assert bpy.ops.chutescope.fea_compare_moved() == {"FINISHED"}
    after = frame_stats(scene, 1)
    assert after["mean_signed_m"] - before["mean_signed_m"] == pytest.approx(-delta, abs=3e-6)
    assert after["std_m"] == pytest.approx(before["std_m"], abs=3e-6)
    np.testing.assert_allclose(frame_distances(cloud, 1), d_before[1] - delta, atol=5e-6)
    for k in (0, 2):                                     # other frames untouched
        np.testing.assert_array_equal(frame_distances(cloud, k), d_before[k])
        assert frame_stats(scene, k)["mean_signed_m"] == pytest.approx(OFFSETS[k], abs=0.001)
    labels = _labels()
    assert any(f"mean {1e3 * after['mean_signed_m']:+.1f}" in line for line in labels), labels
    assert any("(moved overlay)" in line for line in labels)
    state = scene.chutescope_fea
    assert state.status == "done" and f"mean {1e3 * after['mean_signed_m']:+.1f} mm" in state.message
    assert f"(was {1e3 * before['mean_signed_m']:+.1f} mm)" in state.message
    # the new placement is keyed at frame 1 (it survives a frame change); frame 2 keeps its own
    moved = T.copy()
    moved[:3, 3] += delta * axis
    scene.frame_set(2)
    np.testing.assert_allclose(np.array(obj.matrix_world), fo.read_alignment(files.take)[2], atol=2e-6)
    scene.frame_set(1)
    np.testing.assert_allclose(np.array(obj.matrix_world), moved, atol=2e-6)
    from chutescope.addon.animation import fcurve_of

    for path, n in (("location", 3), ("rotation_quaternion", 4), ("scale", 3)):
        for i in range(n):      # the key at frame 1 replaced, none added
            assert [p.co[0] for p in fcurve_of(obj, path, i).keyframe_points] == list(FRAMES)
    # the comparison is the core's under the object's matrix, whatever the move (a turn too)
    obj.rotation_quaternion = (0.9998, 0.02, 0.0, 0.0)
    assert bpy.ops.chutescope.fea_compare_moved() == {"FINISHED"}
    core = fo.compare_at_transform(files.take, files.mesh, 1, np.array(obj.matrix_world))
    np.testing.assert_allclose(frame_distances(cloud, 1), core["distances"], atol=1e-7)
    # a mirrored overlay is refused with the reason, the frame's values stay
    held = frame_stats(scene, 1)
    obj.scale = (1.0, 1.0, -1.0)
    with pytest.raises(RuntimeError, match="determinant"):
        bpy.ops.chutescope.fea_compare_moved()
    assert frame_stats(scene, 1) == held and state.status == "failed"


def test_a_time_series_shows_each_step_at_its_frames(scene, files):
    from chutescope.addon.fea_overlay import distance_cloud, fea_object_at, fea_objects, frame_distances

    assert _overlay(scene, files.series) == {"FINISHED"}, scene.chutescope_fea.message
    objs = fea_objects(scene)
    assert [o.name for o in objs] == ["FEA canopy step 0", "FEA canopy step 10"]
    assert [list(o["chutescope_fea_frames"]) for o in objs] == [[0], [1, 2]]
    assert "with 2 steps" in scene.chutescope_fea.message
    for k, shown in ((0, 0), (1, 1), (2, 1), (NO_VENT_FRAME, 1)):
        scene.frame_set(k)
        for j, o in enumerate(objs):
            assert o.hide_viewport == o.hide_render == (j != shown), (k, j)
    assert fea_object_at(scene, 0) is objs[0] and fea_object_at(scene, 2) is objs[1]
    scene.frame_set(2)
    np.testing.assert_allclose(np.array(objs[1].matrix_world), fo.read_alignment(files.take)[2], atol=2e-6)
    cloud = distance_cloud(scene)
    for k in FRAMES:
        np.testing.assert_allclose(frame_distances(cloud, k), files.truth[k][1], atol=3e-6)
    # Compare Moved Overlay compares the step shown at the frame (step 0's surface under step
    # 10's placement would read 1 cm off: its crown is 1 cm lower in the FEA frame)
    assert bpy.ops.chutescope.fea_compare_moved() == {"FINISHED"}
    np.testing.assert_allclose(frame_distances(cloud, 2), files.truth[2][1], atol=3e-6)


def test_panel_draws_and_says_why_a_button_is_greyed(scene, files, checking_panel, tmp_path):
    from chutescope.panels.fea_panel import CHUTESCOPE_PT_fea

    CHUTESCOPE_PT_fea.draw(checking_panel, bpy.context)
    labels = _labels()
    assert "Choose the FEA mesh (file, folder of steps or .pvd)" in labels
    assert "No FEA overlay yet: press Overlay FEA" in labels and "No FEA overlay yet" in labels
    assert not bpy.ops.chutescope.overlay_fea.poll() and not bpy.ops.chutescope.fea_compare_moved.poll()
    scene.chutescope_fea.mesh_path = str(files.mesh)
    assert bpy.ops.chutescope.overlay_fea.poll()
    vent = files.take.analysis_dir / "tracks" / "vent.csv"
    hidden = tmp_path / "vent.csv"
    shutil.move(vent, hidden)
    try:
        assert "No vent track (needed to align): Track Vent first, or Align None" in _labels()
        scene.chutescope_fea.align = "none"
        assert bpy.ops.chutescope.overlay_fea.poll()
    finally:
        shutil.move(hidden, vent)
    scene.chutescope_fea.align = "axis"
    assert _overlay(scene, files.mesh) == {"FINISHED"}
    scene.frame_set(1)
    CHUTESCOPE_PT_fea.draw(checking_panel, bpy.context)
    labels = _labels()
    assert "Frame 1" in labels and f"  {N_PER_FRAME} points" in labels
    from chutescope.addon.fea_overlay import frame_stats

    st = frame_stats(scene, 1)
    assert abs(st["mean_signed_m"] - OFFSETS[1]) < 0.001
    assert (f"  mean {1e3 * st['mean_signed_m']:+.1f}  std {1e3 * st['std_m']:.1f}  RMS {1e3 * st['rms_m']:.1f} mm"
            in labels), labels
    assert any(line.startswith("  p05 ") for line in labels)
    assert any(line.startswith("Colours: blue -") and "red +" in line for line in labels)
    assert bpy.ops.chutescope.fea_compare_moved.poll()
    scene.frame_set(NO_VENT_FRAME)
    assert "  not compared with the FEA mesh" in _labels()
    assert f"Frame {NO_VENT_FRAME} was not compared with the FEA mesh" in _labels()
    assert not bpy.ops.chutescope.fea_compare_moved.poll()


def test_a_take_without_clouds_or_without_a_take(clean_blend, files):
    from chutescope.addon.scene_builder import build_take_scene

    assert "Import a take first" in _labels()
    assert not bpy.ops.chutescope.overlay_fea.poll()
    build_take_scene(files.bare, bpy.context.scene, footage=False)
    bpy.context.scene.chutescope_fea.mesh_path = str(files.mesh)
    assert "The take has no point clouds: Reconstruct first" in _labels()
    assert not bpy.ops.chutescope.overlay_fea.poll()


@pytest.mark.parametrize("case", ["missing", "units", "far", "empty_series"])
def test_bad_input_is_reported_not_raised(scene, files, case, tmp_path):
    if case == "missing":
        mesh, align, units, message = tmp_path / "nope.ply", "axis", "m", r"FEA mesh not found"
    elif case == "units":
        mesh, align, units, message = write_ply(tmp_path / "hat_mm.ply", files.hat, 1000.0), "axis", "m", r"units"
    elif case == "far":   # as given, the FEA file's frame is not the world: refused, not a wrong answer
        mesh, align, units, message = files.mesh, "none", "m", r"far from the measured cloud"
    else:
        (tmp_path / "steps").mkdir()
        mesh, align, units, message = tmp_path / "steps", "axis", "m", r"no FEA step files"
    with pytest.raises(RuntimeError, match=r"Overlay FEA failed: .*" + message):
        _overlay(scene, mesh, align=align, units=units)
    state = scene.chutescope_fea
    assert state.status == "failed" and "Traceback" not in state.message
    assert "ChuteScope FEA" not in bpy.data.collections
