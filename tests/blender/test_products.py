"""The data products in Blender: the per-frame products keyed as custom properties of the
empty "ChuteScope Products" (exact values at exact frames, no key where a file has no
value), the skirt contours as curves in the world frame (as the vent empties), the panel's
current-frame values, and the operators' reports on bad input.

The products folder here is written by hand in the products job's format (six frame sets,
NaN cells, a failed row whose status has commas in it, a velocity pair that failed, a frame
without a contour). Keys are float32 and the files keep 6 decimals, so values compare to
float32 rounding of the written numbers.
"""
import csv
import json
import math
import sys
import time
import types

import cv2
import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from chutescope.core.geometry.camera import Camera, Rig  # noqa: E402
from chutescope.core.products.products_job import AREA_COLUMNS, SKIRT_COLUMNS, TILT_COLUMNS, VELOCITY_COLUMNS  # noqa: E402
from chutescope.core.geometry.rig_io import save_rig  # noqa: E402
from chutescope.core.footage.take import create_take  # noqa: E402

pytestmark = pytest.mark.blender

W, H = 160, 120
N_SETS = 6
FPS = 50.0
NAN = float("nan")
AREA_FAILED = "only 12 points, the area needs 20"            # commas: a quoted cell in the file
SKIRT_FAILED = "only 21 skirt points, the contour fit needs at least 30"
CONTOUR_FRAMES = (0, 1, 3, 4, 5)


def _rig():
    cams = []
    for i in range(3):
        a = 2 * np.pi * i / 3
        centre = np.array([0.8 * np.cos(a), 0.8 * np.sin(a), 0.0])
        z = np.array([0.0, 0.0, 6.0]) - centre
        z /= np.linalg.norm(z)
        x = np.cross([0.0, 1.0, 0.0], z)
        x /= np.linalg.norm(x)
        R = np.stack([x, np.cross(z, x), z])
        K = [[150.0, 0, W / 2 - 0.5], [0, 150.0, H / 2 - 0.5], [0, 0, 1]]
        cams.append(Camera(f"cam{i + 1}", W, H, K, [0.0] * 5, R, -R @ centre))
    return Rig(cams)


@pytest.fixture(scope="module")
def small_take(tmp_path_factory):
    root = tmp_path_factory.mktemp("products_take")
    rig = _rig()
    save_rig(rig, root / "calibration.toml")
    sources = {}
    for cam in rig:
        folder = root / cam.name
        folder.mkdir()
        for k in range(N_SETS):
            cv2.imwrite(str(folder / f"img{k:04d}.png"), np.full((H, W), 40 + 10 * k, np.uint8))
        sources[cam.name] = folder
    return create_take(root / "take", calibration=root / "calibration.toml", sources=sources, fps=FPS)


@pytest.fixture
def scene(clean_blend, small_take):
    from chutescope.addon.scene_builder import build_take_scene

    scene = bpy.context.scene
    build_take_scene(small_take, scene, footage=False)
    yield scene
    import shutil

    for sub in ("products", "tracks"):
        shutil.rmtree(small_take.analysis_dir / sub, ignore_errors=True)
    (small_take.analysis_dir / "report.html").unlink(missing_ok=True)


# --- a products folder written by hand ----------------------------------------------------------


def _cell(v):
    if isinstance(v, str):
        return v
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    return "" if not math.isfinite(v) else f"{v:.6f}"


def _write(path, columns, rows):
    """As core/products/products_job.py writes: csv quoting (a status with commas is one quoted cell)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w", newline="") as f:
        w = csv.writer(f, lineterminator="\n")
        w.writerow(columns)
        w.writerows([_cell(v) for v in r] for r in rows)


def _contour(k):
    n = 24 + 4 * k
    th = np.arange(n) * 2 * np.pi / n
    return np.stack([0.3 + 2.0 * np.cos(th), -0.2 + 1.5 * np.sin(th), np.full(n, 6.0 + 0.1 * k)], axis=1)


def expected_products():
    """{file stem: {column: (N,) values}} as written by write_products (frame and time_s too)."""
    k = np.arange(N_SETS, dtype=float)
    area = {"area_m2": 10 + k, "area_hull_m2": 10.5 + k, "sigma_m2": 0.1 + 0.01 * k, "area_tight_m2": 9 + k,
            "sigma_mc_m2": np.full(N_SETS, 0.05), "n_points": 100 + k, "n_boundary": np.full(N_SETS, 20.0),
            "area_normalized": (10 + k) / 15, "area_smooth_m2": 10.1 + k, "area_silhouette_m2": 10.05 + k,
            "sigma_scale_m2": 0.02 * (10 + k)}
    for col in area:
        area[col][2] = NAN
    area["n_points"][2] = 12
    area["n_boundary"][2] = 0
    area["sigma_m2"][4] = NAN  # measured area, sigma missing: the area keyed, the sigma not
    tilt = {"tilt_deg": 5 + k, "azimuth_deg": 30 * k}
    tilt["tilt_deg"][1] = tilt["azimuth_deg"][1] = NAN
    p = np.arange(N_SETS - 1, dtype=float)
    klt = {"n_points": np.full(N_SETS - 1, 50.0), "median_speed_m_s": 1 + 0.1 * p, "p95_speed_m_s": 2 + 0.1 * p,
           "mean_vx_m_s": np.full(N_SETS - 1, 0.3), "mean_vy_m_s": np.full(N_SETS - 1, -0.2),
           "median_speed_rel_m_s": 0.5 + 0.1 * p}
    for col in klt:
        klt[col][3] = NAN
    klt["n_points"][3] = 0
    cpd = {"n_points": np.full(N_SETS - 1, 80.0), "median_speed_m_s": 1.5 + 0.1 * p, "p95_speed_m_s": 3 + 0.1 * p,
           "mean_vx_m_s": np.full(N_SETS - 1, 0.25), "mean_vy_m_s": np.full(N_SETS - 1, -0.1),
           "median_speed_rel_m_s": np.full(N_SETS - 1, NAN)}  # no vent: never measured
    skirt = {"diameter_m": 8 + 0.1 * k, "mean_radius_m": 4 + 0.05 * k, "height_m": np.full(N_SETS, -3.0),
             "rms_m": np.full(N_SETS, 0.05), "n_points": np.full(N_SETS, 60.0), "coverage": np.full(N_SETS, 0.9)}
    for col in skirt:
        skirt[col][2] = NAN
    skirt["n_points"][2] = 0
    return {"area": area, "tilt": tilt, "velocity_klt": klt, "velocity_cpd": cpd, "skirt": skirt}


def write_products(take):
    out = take.analysis_dir / "products"
    e = expected_products()
    t = np.arange(N_SETS) / FPS
    ints = {"n_points", "n_boundary"}

    def rows(columns, table, times, status=None):
        n = len(next(iter(table.values())))
        out_rows = []
        for i in range(n):
            row = []
            for c in columns:
                if c == "frame":
                    row.append(i)
                elif c == "time_s":
                    row.append(float(times[i]))
                elif c == "status":
                    row.append(status[i])
                else:
                    v = table[c][i]
                    row.append(int(v) if c in ints else float(v))
            out_rows.append(row)
        return out_rows

    area_status = ["ok"] * N_SETS
    area_status[2] = AREA_FAILED
    skirt_status = ["ok"] * N_SETS
    skirt_status[2] = SKIRT_FAILED
    _write(out / "area.csv", AREA_COLUMNS, rows(AREA_COLUMNS, e["area"], t, area_status))
    _write(out / "tilt.csv", TILT_COLUMNS, rows(TILT_COLUMNS, e["tilt"], t))
    mid = (np.arange(N_SETS - 1) + 0.5) / FPS
    _write(out / "velocity_klt.csv", VELOCITY_COLUMNS, rows(VELOCITY_COLUMNS, e["velocity_klt"], mid))
    _write(out / "velocity_cpd.csv", VELOCITY_COLUMNS, rows(VELOCITY_COLUMNS, e["velocity_cpd"], mid))
    _write(out / "skirt.csv", SKIRT_COLUMNS, rows(SKIRT_COLUMNS, e["skirt"], t, skirt_status))
    for k in CONTOUR_FRAMES:
        _write(out / "skirt" / f"frame_{k:06d}.csv", ["x", "y", "z"], _contour(k).tolist())
    return out


def _keys(obj, prop):
    from chutescope.addon.animation import fcurve_of

    fc = fcurve_of(obj, f'["{prop}"]')
    assert fc is not None, prop
    co = np.zeros(2 * len(fc.keyframe_points), np.float32)
    fc.keyframe_points.foreach_get("co", co)
    return co.reshape(-1, 2)


def _evaluated_vertices(obj):
    ev = obj.evaluated_get(bpy.context.evaluated_depsgraph_get())
    mesh = ev.to_mesh()
    co = np.empty(3 * len(mesh.vertices))
    mesh.vertices.foreach_get("co", co)
    ev.to_mesh_clear()
    M = np.array(ev.matrix_world)
    co = co.reshape(-1, 3)
    return co @ M[:3, :3].T + M[:3, 3]


# --- import: keys ------------------------------------------------------------------------------


def test_import_products_keys_every_value_at_its_frame_and_none_where_there_is_none(scene, small_take):
    from chutescope.addon.product_keys import CHANNELS, OBJECT_NAME, key_offset

    write_products(small_take)
    assert bpy.ops.chutescope.import_products() == {"FINISHED"}
    state = scene.chutescope_products
    assert state.status == "done" and "area 5/6 frames" in state.message and "5 skirt contours" in state.message
    obj = bpy.data.objects[OBJECT_NAME]
    assert obj.users_collection[0].name == "ChuteScope Products" and obj.type == "EMPTY"
    expected = expected_products()
    keyed = 0
    for ch in CHANNELS:
        values = expected[ch.table][ch.column]
        finite = np.isfinite(values)
        if not finite.any():
            assert ch.prop not in obj.keys(), ch.prop  # never measured: no property at all
            continue
        keys = _keys(obj, ch.prop)
        frames = np.arange(len(values)) + key_offset(ch.table)
        np.testing.assert_array_equal(keys[:, 0], frames[finite].astype(np.float32), err_msg=ch.prop)
        np.testing.assert_allclose(keys[:, 1], values[finite], rtol=1e-6, atol=1e-6, err_msg=ch.prop)
        ui = obj.id_properties_ui(ch.prop).as_dict()
        assert ui["description"] == ch.description and ch.description
        keyed += 1
    assert keyed == len(CHANNELS) - 1  # all but the CPD speed relative to the vent
    assert "speed_cpd_rel_m_s" not in obj.keys()
    # the documented names, and their units in the descriptions
    assert _keys(obj, "area_m2")[:, 0].tolist() == [0, 1, 3, 4, 5]
    assert _keys(obj, "area_sigma_m2")[:, 0].tolist() == [0, 1, 3, 5]
    assert _keys(obj, "tilt_deg")[:, 0].tolist() == [0, 2, 3, 4, 5]
    assert _keys(obj, "speed_klt_m_s")[:, 0].tolist() == [0.5, 1.5, 2.5, 4.5]  # pairs at their mid-time
    assert _keys(obj, "n_points_klt")[:, 0].tolist() == [0.5, 1.5, 2.5, 3.5, 4.5]  # a count of 0 is a value
    assert _keys(obj, "skirt_diameter_m")[:, 0].tolist() == [0, 1, 3, 4, 5]
    assert "square metres" in obj.id_properties_ui("area_m2").as_dict()["description"]
    assert "degrees" in obj.id_properties_ui("tilt_deg").as_dict()["description"]
    assert "metres per second" in obj.id_properties_ui("speed_cpd_m_s").as_dict()["description"]
    # the animated properties read back in playback
    scene.frame_set(3)
    assert obj["area_m2"] == pytest.approx(13.0, rel=1e-6)
    assert obj["skirt_diameter_m"] == pytest.approx(8.3, rel=1e-6)
    from chutescope.addon.animation import fcurve_of

    assert all(k.interpolation == "LINEAR" for k in fcurve_of(obj, '["area_m2"]').keyframe_points)


def test_values_and_statuses_at_a_frame_are_exact_keys_or_none(scene, small_take):
    from chutescope.addon.product_keys import product_status_at, product_value_at, product_values_at, products_object

    write_products(small_take)
    bpy.ops.chutescope.import_products()
    obj = products_object(scene)
    assert product_value_at(obj, "area_m2", 3) == pytest.approx(13.0, rel=1e-6)
    assert product_value_at(obj, "area_m2", 2) is None           # failed frame: not interpolated
    assert product_status_at(obj, "area", 2) == AREA_FAILED       # its status, commas and all
    assert product_status_at(obj, "skirt", 2) == SKIRT_FAILED
    assert product_status_at(obj, "area", 3) == "ok" and product_status_at(obj, "area", 40) is None
    assert product_value_at(obj, "speed_klt_m_s", 2) == pytest.approx(1.2, rel=1e-6)  # pair 2 -> 3
    assert product_value_at(obj, "speed_klt_m_s", 3) is None
    assert product_value_at(obj, "speed_cpd_rel_m_s", 0) is None
    assert product_value_at(obj, "area_m2", 99) is None and product_value_at(obj, "area_m2", -1) is None
    values = product_values_at(obj, 4)
    assert values["area_sigma_m2"] is None and values["area_m2"] == pytest.approx(14.0, rel=1e-6)
    assert values["tilt_deg"] == pytest.approx(9.0, rel=1e-6) and values["area_status"] == "ok"


def test_a_cpd_span_keys_each_pair_at_its_own_mid_time(scene, small_take):
    # `products --cpd-span 4`: pair k -> k+4 at k + 2; KLT stays at k + 0.5
    from chutescope.addon.product_keys import product_value_at, products_object

    out = write_products(small_take)
    (out / "products_summary.json").write_text(json.dumps(
        {"products": {"velocity_cpd": {"span": 4}, "velocity_klt": {"span": 1}}}))
    try:
        assert bpy.ops.chutescope.import_products() == {"FINISHED"}
        obj = products_object(scene)
        cpd = expected_products()["velocity_cpd"]["median_speed_m_s"]
        keys = _keys(obj, "speed_cpd_m_s")
        finite = np.isfinite(cpd)
        np.testing.assert_array_equal(keys[:, 0], (np.arange(len(cpd)) + 2.0)[finite].astype(np.float32))
        assert _keys(obj, "speed_klt_m_s")[0, 0] == 0.5
        k = int(np.flatnonzero(finite)[0])
        assert product_value_at(obj, "speed_cpd_m_s", k) == pytest.approx(cpd[k], rel=1e-6)
    finally:
        (out / "products_summary.json").unlink()


def test_import_again_replaces_the_keys_and_drops_what_is_gone(scene, small_take):
    from chutescope.addon.product_keys import products_object
    from chutescope.addon.skirt_curves import skirt_object

    out = write_products(small_take)
    bpy.ops.chutescope.import_products()
    (out / "velocity_klt.csv").unlink()
    (out / "velocity_cpd.csv").unlink()
    for k in CONTOUR_FRAMES[1:]:
        (out / "skirt" / f"frame_{k:06d}.csv").unlink()
    assert bpy.ops.chutescope.import_products() == {"FINISHED"}
    obj = products_object(scene)
    assert [o.name for o in scene.objects if o.get("chutescope_role") == "products"] == [obj.name]
    assert "speed_klt_m_s" not in obj.keys() and "area_m2" in obj.keys()
    assert len([a for a in bpy.data.actions if a.users]) == 1
    assert len(skirt_object(scene)["chutescope_scene_frames"]) == 1
    assert "no velocity_klt.csv" in scene.chutescope_products.message


# --- import: skirt curves -----------------------------------------------------------------------


def test_skirt_curves_hold_each_contour_and_show_it_on_its_frame_in_the_world_frame(scene, small_take):
    from chutescope.addon.skirt_curves import (PROFILE_RESOLUTION, contour_frames, contour_points, set_skirt_display,
                                               skirt_display, skirt_object)
    from chutescope.core.tracking.track_files import Track3D, write_track_csv

    write_products(small_take)
    bpy.ops.chutescope.import_products()
    obj = skirt_object(scene)
    assert obj.users_collection[0].name == "ChuteScope Products"
    assert obj.parent is None and np.allclose(np.array(obj.matrix_world), np.eye(4))
    assert contour_frames(obj) == list(CONTOUR_FRAMES)
    assert len(obj.data.vertices) == sum(len(_contour(k)) for k in CONTOUR_FRAMES) and not len(obj.data.edges)
    for k in CONTOUR_FRAMES:
        np.testing.assert_allclose(contour_points(obj, k), _contour(k), atol=1e-6)
    assert contour_points(obj, 2) is None
    # played back: frame k shows its own contour only, as a closed tube around the file's points
    set_skirt_display(obj, line_radius=0.01)
    for k in (0, 3, 5):
        scene.frame_set(k)
        v = _evaluated_vertices(obj)
        n = len(_contour(k))
        assert len(v) == n * PROFILE_RESOLUTION
        rings = v.reshape(n, PROFILE_RESOLUTION, 3)
        np.testing.assert_allclose(rings.mean(axis=1), _contour(k), atol=1e-5)
        np.testing.assert_allclose(np.linalg.norm(rings - rings.mean(axis=1, keepdims=True), axis=2), 0.01, atol=1e-5)
    scene.frame_set(2)
    assert len(_evaluated_vertices(obj)) == 0
    # the trailing window: frames 3 and 4 at frame 4 (2 has no contour)
    scene.chutescope_products.skirt_trailing_frames = 3
    assert skirt_display(obj)["trailing_frames"] == 3
    scene.frame_set(4)
    assert len(_evaluated_vertices(obj)) == (len(_contour(3)) + len(_contour(4))) * PROFILE_RESOLUTION
    # coloured by time: the first contour at the ramp's start, the last at its end
    colors = np.empty(4 * len(obj.data.vertices), np.float32)
    obj.data.attributes["skirt_color"].data.foreach_get("color", colors)
    colors = colors.reshape(-1, 4)
    np.testing.assert_allclose(colors[0, :3], (0.267, 0.005, 0.329), atol=1e-3)
    np.testing.assert_allclose(colors[-1, :3], (0.993, 0.906, 0.144), atol=1e-3)
    assert obj.data.materials[0].name == "ChuteScope Skirt"
    # the same world mapping as the vent empties: a vent at a contour point sits on the curve
    P = _contour(3)[5]
    xyz = np.full((N_SETS, 3), np.nan)
    xyz[3] = P
    status = ["no views"] * N_SETS
    status[3] = "ok"
    write_track_csv(small_take.analysis_dir / "tracks" / "vent.csv",
                    Track3D(frame=np.arange(N_SETS), time_s=np.arange(N_SETS) / FPS, xyz=xyz,
                            xyz_smooth=np.full((N_SETS, 3), np.nan), reproj_px=np.zeros(N_SETS),
                            n_views=np.full(N_SETS, 3), status=status))
    assert bpy.ops.chutescope.import_tracks() == {"FINISHED"}
    scene.chutescope_products.skirt_trailing_frames = 1
    scene.frame_set(3)
    vent = bpy.data.objects["vent"].evaluated_get(bpy.context.evaluated_depsgraph_get())
    ring_centres = _evaluated_vertices(obj).reshape(-1, PROFILE_RESOLUTION, 3).mean(axis=1)
    np.testing.assert_allclose(ring_centres[5], np.array(vent.matrix_world.translation), atol=1e-5)


# --- the panel ----------------------------------------------------------------------------------


class _RecordingLayout:
    """A panel layout that keeps every label's text and checks every property drawn exists."""

    def __init__(self, labels):
        self._labels = labels

    def __getattr__(self, name):
        return lambda *a, **k: _RecordingLayout(self._labels)

    def __setattr__(self, name, value):
        if name == "_labels":
            object.__setattr__(self, name, value)

    def label(self, text="", **k):
        self._labels.append(text)
        return _RecordingLayout(self._labels)

    def prop(self, data, prop, **k):
        assert prop in data.bl_rna.properties, prop
        return _RecordingLayout(self._labels)


def _draw(context):
    from chutescope.panels.products_panel import CHUTESCOPE_PT_products

    labels = []
    CHUTESCOPE_PT_products.draw(types.SimpleNamespace(layout=_RecordingLayout(labels)), context)
    return labels


def test_panel_shows_the_current_frame_values_with_units(scene, small_take, checking_panel):
    from chutescope.panels.products_panel import CHUTESCOPE_PT_products

    CHUTESCOPE_PT_products.draw(checking_panel, bpy.context)
    assert "Products: not computed" in _draw(bpy.context)
    write_products(small_take)
    bpy.ops.chutescope.import_products()
    scene.chutescope_products.series.add()
    scene.frame_set(0)
    labels = _draw(bpy.context)
    assert "Frame 0" in labels
    assert "Area: 10.000 ± 0.100 m²" in labels
    assert "    hull 10.500  tight 9.000  smooth 10.100 m²" in labels
    assert "    from the silhouettes 10.050 m²" in labels
    assert "Tilt: 5.00°  azimuth 0.0°" in labels
    assert "Skirt: diameter 8.000 m  height -3.000 m" in labels
    assert "KLT: median 1.000 m/s  p95 2.000  rel. vent 0.500" in labels
    assert "CPD: median 1.500 m/s  p95 3.000" in labels
    scene.frame_set(2)
    labels = _draw(bpy.context)
    assert f"Area: {AREA_FAILED}" in labels and f"Skirt: {SKIRT_FAILED}" in labels
    scene.frame_set(3)
    labels = _draw(bpy.context)
    assert "KLT: no value for frames 3-4" in labels and "Area: 13.000 ± 0.130 m²" in labels
    scene.frame_set(1)
    assert "Tilt: no value at this frame" in _draw(bpy.context)
    scene.frame_set(5)
    assert "KLT: no value for frames 5-6" in _draw(bpy.context)
    for frame in (0, 2, 99):
        scene.frame_set(frame)
        CHUTESCOPE_PT_products.draw(checking_panel, bpy.context)
    (small_take.analysis_dir / "products" / "velocity_cpd.csv").unlink()
    bpy.ops.chutescope.import_products()
    scene.frame_set(0)
    assert "CPD: not computed" in _draw(bpy.context)


# --- bad input: a clear report, never a traceback -----------------------------------------------


def test_import_without_a_products_folder_says_which_and_what_to_do(scene, small_take):
    with pytest.raises(RuntimeError, match=r"analysis/products: no products folder.*Compute Products"):
        bpy.ops.chutescope.import_products()
    assert scene.chutescope_products.status == "failed"
    (small_take.analysis_dir / "products").mkdir(parents=True)
    with pytest.raises(RuntimeError, match=r"none of area\.csv"):
        bpy.ops.chutescope.import_products()


@pytest.mark.parametrize("file, edit, message", [
    ("area.csv", lambda s: s.replace("11.000000", "abc", 1), r"area\.csv: line 3, column 'area_m2': 'abc' is not"),
    ("tilt.csv", lambda s: s.replace(",azimuth_deg", "", 1), r"tilt\.csv: the header lacks column\(s\) azimuth_deg"),
    ("velocity_klt.csv", lambda s: s.replace("\n2,", "\n2\n", 1), r"velocity_klt\.csv: line 4 has 1 cells"),
    ("skirt.csv", lambda s: s.replace("\n3,", "\n3.5,", 1), r"skirt\.csv: line 5: frame '3.5' is not a whole"),
    ("area.csv", lambda s: s.replace("\n4,", "\n3,", 1), r"area\.csv: line 6: frame 3 again"),
    ("area.csv", lambda s: "", r"area\.csv: empty file"),
    ("skirt/frame_000003.csv", lambda s: s.replace("\n", "\n1,2\n", 1), r"frame_000003\.csv: line 2: '1,2' is not"),
    ("skirt/frame_000004.csv", lambda s: "x,y,z\n0,0,0\n", r"frame_000004\.csv: a contour needs at least 3"),
])
def test_a_malformed_file_is_named_with_its_line_and_the_earlier_import_stays(scene, small_take, file, edit, message):
    from chutescope.addon.product_keys import products_object

    out = write_products(small_take)
    bpy.ops.chutescope.import_products()
    before = _keys(products_object(scene), "area_m2").copy()
    path = out / file
    path.write_text(edit(path.read_text()))
    with pytest.raises(RuntimeError, match=message):
        bpy.ops.chutescope.import_products()
    assert scene.chutescope_products.status == "failed"
    np.testing.assert_array_equal(_keys(products_object(scene), "area_m2"), before)


def test_binary_garbage_is_reported_not_raised(scene, small_take):
    out = write_products(small_take)
    (out / "tilt.csv").write_bytes(b"\xff\xfe\x00\x01garbage")
    with pytest.raises(RuntimeError, match=r"tilt\.csv: not a text CSV"):
        bpy.ops.chutescope.import_products()


def test_compute_products_on_a_take_without_clouds_says_what_to_run(scene):
    with pytest.raises(RuntimeError, match=r"Compute Products failed: .*clouds: the take has no point clouds"
                                           r" — run `bin/chutescope reconstruct"):
        bpy.ops.chutescope.run_products()
    state = scene.chutescope_products
    assert state.status == "failed" and "reconstruct" in state.message
    assert "ChuteScope Products" not in bpy.data.objects


def test_a_series_row_without_a_file_is_reported_before_any_work(scene):
    item = scene.chutescope_products.series.add()
    item.name = "load"
    with pytest.raises(RuntimeError, match=r"series 1: give both a name and a file"):
        bpy.ops.chutescope.run_products()


def test_operators_need_an_imported_take(clean_blend):
    for op in (bpy.ops.chutescope.run_products, bpy.ops.chutescope.import_products, bpy.ops.chutescope.open_report):
        assert not op.poll()


# --- Compute Products: the job and its hand-over ------------------------------------------------


def _fake_products_job(monkeypatch, run):
    module = types.ModuleType("chutescope.core.products.products_job")

    class ProductsConfig:
        def __init__(self, d):
            self.d = d

        @classmethod
        def from_dict(cls, d):
            return cls(dict(d))

    module.ProductsConfig, module.run_products = ProductsConfig, run
    module.Config, module.run = ProductsConfig, run   # core.jobs' entry
    monkeypatch.setitem(sys.modules, "chutescope.core.products.products_job", module)


def test_compute_products_passes_the_settings_and_imports_the_result(scene, small_take, monkeypatch, tmp_path):
    calls = []

    def run_products(take, config, progress=None):
        calls.append((take.root, config.d))
        progress(1, 2, stage="area", frame=0)
        write_products(take)
        report = take.analysis_dir / "report.html"
        report.write_text("<html></html>")
        return {"notes": ["no vent track: tilt needs `track`"], "report": str(report)}

    _fake_products_job(monkeypatch, run_products)
    state = scene.chutescope_products
    state.use_pivot, state.pivot = True, (0.5, -1.0, 30.0)
    state.velocity, state.report = False, True
    item = state.series.add()
    item.name, item.path = "load", str(tmp_path / "load.csv")
    assert bpy.ops.chutescope.run_products() == {"FINISHED"}
    assert calls == [(small_take.root, {"velocity": False, "report": True, "pivot": [0.5, -1.0, 30.0],
                                        "series": {"load": str(tmp_path / "load.csv")}})]
    assert state.status == "done" and state.report_path.endswith("report.html")
    assert "ChuteScope Products" in bpy.data.objects and "ChuteScope Skirt Contours" in bpy.data.objects
    state.use_pivot = False
    state.series.clear()
    bpy.ops.chutescope.run_products()
    assert "pivot" not in calls[-1][1] and "series" not in calls[-1][1]


def test_compute_products_reports_an_unexpected_error_with_its_type(scene, monkeypatch):
    def run_products(take, config, progress=None):
        raise ValueError("boom")

    _fake_products_job(monkeypatch, run_products)
    with pytest.raises(RuntimeError, match=r"Compute Products failed: ValueError: boom"):
        bpy.ops.chutescope.run_products()
    assert scene.chutescope_products.status == "failed"


def test_open_report_names_the_file_or_says_how_to_make_it(scene, small_take):
    with pytest.raises(RuntimeError, match=r"report\.html: no report yet"):
        bpy.ops.chutescope.open_report()
    report = small_take.analysis_dir / "report.html"
    report.write_text("<html></html>")
    assert bpy.ops.chutescope.open_report() == {"FINISHED"}  # background: reports the path
    assert scene.chutescope_products.report_path == str(report)


# --- scale: 1000 frames -------------------------------------------------------------------------


def test_a_thousand_frames_import_and_play_back_fast(scene, small_take):
    """Import Products on 1000 frames (every table, 1000 contours of 180 points, as the
    products job writes them), keying alone, and playback; the times are printed (pytest -s)
    for the record. The bounds are loose: a shared test machine's times vary 2-3 times."""
    from chutescope.addon.product_keys import key_products, products_folder, read_products
    from chutescope.addon.skirt_curves import set_skirt_display, skirt_object

    n = 1000
    rng = np.random.default_rng(0)
    out = products_folder(small_take)
    for name, columns in (("area", AREA_COLUMNS), ("tilt", TILT_COLUMNS), ("velocity_klt", VELOCITY_COLUMNS),
                          ("velocity_cpd", VELOCITY_COLUMNS), ("skirt", SKIRT_COLUMNS)):
        rows = []
        for k in range(n):
            row = [k, k / 1000.0]
            for c in columns[2:]:
                row.append("ok" if c == "status" else (NAN if rng.random() < 0.05 else float(rng.uniform(0, 10))))
            rows.append(row)
        _write(out / f"{name}.csv", columns, rows)
    th = np.arange(180) * 2 * np.pi / 180
    for k in range(n):
        _write(out / "skirt" / f"frame_{k:06d}.csv", ["x", "y", "z"],
               np.stack([7 * np.cos(th), 7 * np.sin(th), np.full(180, 30.0 + 0.01 * k)], 1).tolist())
    scene.frame_start, scene.frame_end = 0, n - 1
    t0 = time.perf_counter()
    assert bpy.ops.chutescope.import_products() == {"FINISHED"}
    t_import = time.perf_counter() - t0
    tables, _ = read_products(out)
    t0 = time.perf_counter()
    obj = key_products(scene, tables)
    t_keys = time.perf_counter() - t0
    curves = skirt_object(scene)
    assert len(curves.data.vertices) == 180 * n

    def playback():
        scene.frame_set(0)
        t0 = time.perf_counter()
        for k in range(n):
            scene.frame_set(k)
        return (time.perf_counter() - t0) / n

    per_frame = playback()
    set_skirt_display(curves, trailing_frames=30)
    per_frame_30 = playback()
    bpy.data.objects.remove(curves)
    baseline = playback()   # the keyed empty alone
    result = {"frames": n, "channels": len(obj["chutescope_keyed"]), "import_s": t_import, "keying_s": t_keys,
              "playback_ms_per_frame": 1e3 * per_frame, "playback_trailing30_ms_per_frame": 1e3 * per_frame_30,
              "playback_without_curves_ms_per_frame": 1e3 * baseline}
    print("\nproducts 1000-frame bench:", json.dumps(result))
    assert t_import < 5.0 and t_keys < 1.0
    assert per_frame < 0.02


# --- end to end on a small synthetic take -------------------------------------------------------


@pytest.fixture(scope="module")
def analysed_uplook(tmp_path_factory):
    """A 320x200, 5 frame-set synthetic uplook take, reconstructed with the true rig and its
    vent tracked (about 8 s)."""
    import shutil

    from chutescope.core.reconstruction.reconstruct_job import ReconstructConfig, run_reconstruction
    from chutescope.core.synth.uplook import make_uplook_take
    from chutescope.core.footage.take import load_take
    from chutescope.core.tracking.track_job import TrackConfig, run_tracking

    root = make_uplook_take(tmp_path_factory.mktemp("uplook") / "take", width=320, height=200, n_frames=5,
                            drops_per_camera=0).parent
    shutil.copy(root / "truth" / "cameras_true.toml", root / "calibration.toml")
    run_reconstruction(load_take(root), workers=1, config=ReconstructConfig(pose_correction=False))
    run_tracking(load_take(root), config=TrackConfig(pose="off"))
    return load_take(root)


@pytest.mark.slow
def test_compute_products_end_to_end_in_background_mode(clean_blend, analysed_uplook):
    from chutescope.addon.product_keys import product_status_at, product_value_at, products_object
    from chutescope.addon.scene_builder import build_take_scene

    scene = bpy.context.scene
    build_take_scene(analysed_uplook, scene, footage=False)
    state = scene.chutescope_products
    state.velocity = False
    assert bpy.ops.chutescope.run_products() == {"FINISHED"}
    assert state.status == "done", state.message
    summary = json.loads((analysed_uplook.analysis_dir / "products" / "products_summary.json").read_text())
    obj = products_object(scene)
    area_ok = summary["products"]["area"]["frames_ok"]
    assert area_ok >= 3 and len(_keys(obj, "area_m2")) == area_ok
    for k in summary["frames"]:
        value = product_value_at(obj, "area_m2", k)
        assert (value is None) == (str(k) in summary["products"]["area"]["failed"])
        status = product_status_at(obj, "skirt", k)
        assert status == summary["products"]["skirt"]["failed"].get(str(k), "ok")
    assert "velocity" not in " ".join(obj.get("chutescope_tables", []))
    assert state.report_path == str(analysed_uplook.analysis_dir / "report.html")
    assert bpy.ops.chutescope.open_report() == {"FINISHED"}
    labels = _draw(bpy.context)
    assert any(label.startswith("Area: ") and "m²" in label for label in labels)
