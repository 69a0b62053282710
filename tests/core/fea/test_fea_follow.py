"""The FEA comparison follows the transform it is given (core/fea/fea_overlay.py): the signed
distances of a frame's measured points under any placement of the FEA surface, the files of a
`fea` run read back, a time series compared step by step, and clear errors on bad input.

The surface is a "hat" (a flat crown disc, the canopy's vent end, on a frustum that widens
toward the skirt) so that the answers are exact: the measured points lie over the crown disc
at known heights along its normal, which is the canopy axis, so moving the surface by delta
along the axis changes every signed distance by exactly -delta."""
from __future__ import annotations

import json

import numpy as np
import pytest

from chutescope.core.fea import fea_overlay as fo
from chutescope.core.reconstruction.cloud_store import Cloud, FrameClouds, write_frame_clouds
from chutescope.core.errors import InputError
from chutescope.core.fea.mesh_frame import axis_transform
from chutescope.core.fea.fea_compare import distance_stats, transform_points
from chutescope.core.meshes.fea_mesh import SurfaceMesh
from chutescope.core.tracking.track_files import Track3D, write_track_csv

R_CROWN, R_SKIRT, DEPTH = 1.0, 1.3, 1.0
N_PER_FRAME = 300
FRAMES = (0, 1, 2)            # compared frames (vent tracked)
NO_VENT_FRAME = 3             # a cloud, but the vent's smoothed position is missing
OFFSETS = {0: 0.02, 1: -0.01, 2: 0.035, 3: 0.0}   # mean height of the points over the crown, metres
SPREAD = 0.004                # points lie uniformly within +-SPREAD of their frame's offset
PIVOT = np.array([0.1, -0.05, 0.0])


def hat_mesh(r_crown=R_CROWN, r_skirt=R_SKIRT, depth=DEPTH, n_az=48, n_rings=6, n_side=4, lift=0.0):
    """A flat crown disc (z = lift, radius r_crown) on a frustum widening to r_skirt at
    z = lift - depth; face normals outward (the crown's +z, away from uplook cameras)."""
    az = 2 * np.pi * np.arange(n_az) / n_az
    radii = [r_crown * i / n_rings for i in range(1, n_rings + 1)] + \
            [r_crown + (r_skirt - r_crown) * s / n_side for s in range(1, n_side + 1)]
    heights = [0.0] * n_rings + [-depth * s / n_side for s in range(1, n_side + 1)]
    v = [[0.0, 0.0, 0.0]]
    for r, z in zip(radii, heights):
        v += [[r * np.cos(a), r * np.sin(a), z] for a in az]
    v = np.asarray(v, float)
    tri = [[0, 1 + i, 1 + (i + 1) % n_az] for i in range(n_az)]
    for ring in range(len(radii) - 1):
        a0, b0 = 1 + ring * n_az, 1 + (ring + 1) * n_az
        for i in range(n_az):
            j = (i + 1) % n_az
            tri += [[a0 + i, b0 + i, b0 + j], [a0 + i, b0 + j, a0 + j]]
    t = np.asarray(tri, np.int64)
    n = np.cross(v[t[:, 1]] - v[t[:, 0]], v[t[:, 2]] - v[t[:, 0]])
    c = v[t].mean(axis=1)
    flip = np.einsum("ij,ij->i", n, c + [0.0, 0.0, depth + 1.0]) < 0
    t[flip] = t[flip][:, [0, 2, 1]]
    v[:, 2] += lift
    return SurfaceMesh(vertices=v, triangles=t)


def write_ply(path, mesh, scale=1.0):
    import meshio

    meshio.write(str(path), meshio.Mesh(mesh.vertices * scale, [("triangle", mesh.triangles.astype(np.int32))]))
    return path


def vent_of(k):
    return np.array([0.3 + 0.05 * k, -0.2 + 0.02 * k, 8.0 + 0.1 * k])


def true_transform(mesh, k):
    """FEA -> world of frame k: what the axis alignment finds from vent_of(k) and PIVOT."""
    return axis_transform(mesh, vent_of(k), vent_of(k) - PIVOT)


def crown_points(k, T, rng, n=N_PER_FRAME, offset=None):
    """World points over the crown disc (radius < 0.8 r_crown) at OFFSETS[k] +- SPREAD along its
    normal; returns (xyz, their true signed distances)."""
    r = 0.8 * R_CROWN * np.sqrt(rng.uniform(0, 1, n))
    a = rng.uniform(0, 2 * np.pi, n)
    h = (OFFSETS[k] if offset is None else offset) + rng.uniform(-SPREAD, SPREAD, n)
    local = np.column_stack([r * np.cos(a), r * np.sin(a), h])
    return transform_points(T, local), h


def _cloud(xyz):
    n = len(xyz)
    return Cloud(xyz=xyz, reproj_px=np.zeros(n), n_views=np.full(n, 3), cameras=np.full(n, 7),
                 intensity=np.full(n, 0.5), depth_m=xyz[:, 2], angle_deg=np.full(n, 2.0))


def write_take_data(root, mesh, frames=FRAMES + (NO_VENT_FRAME,), seed=3, nan_points=2):
    """TAKE/analysis/clouds (triplet and pairwise) and tracks/vent.csv + vent_summary.json of a
    canopy shaped like `mesh` at true_transform(k); a couple of NaN points per cloud. Returns
    {frame: (T, true distances of the finite points)}."""
    rng = np.random.default_rng(seed)
    truth = {}
    for k in frames:
        T = true_transform(mesh, k)
        xyz, h = crown_points(k, T, rng)
        bad = np.full((nan_points, 3), np.nan)
        xyz_file = np.vstack([xyz[:5], bad, xyz[5:]])
        write_frame_clouds(root / "analysis" / "clouds",
                           FrameClouds(frame=k, clouds={"triplet": _cloud(xyz_file), "pairwise": _cloud(xyz[:10])}))
        truth[k] = (T, h)
    m = len(frames)
    v = np.array([vent_of(k) for k in frames])
    smooth = v.copy()
    smooth[list(frames).index(NO_VENT_FRAME)] = np.nan if NO_VENT_FRAME in frames else smooth[0]
    write_track_csv(root / "analysis" / "tracks" / "vent.csv",
                    Track3D(frame=np.array(frames), time_s=np.array(frames) / 20.0, xyz=v, xyz_smooth=smooth,
                            reproj_px=np.full(m, 0.3), n_views=np.full(m, 3),
                            status=["ok" if k != NO_VENT_FRAME else "rejected" for k in frames]))
    (root / "analysis" / "tracks" / "vent_summary.json").write_text(json.dumps({"tilt_pivot": PIVOT.tolist()}))
    return truth


def _translate(v):
    T = np.eye(4)
    T[:3, 3] = v
    return T


@pytest.fixture(scope="module")
def hat():
    return hat_mesh()


@pytest.fixture(scope="module")
def take(tmp_path_factory, hat):
    root = tmp_path_factory.mktemp("fea_follow") / "take"
    truth = write_take_data(root, hat)
    mesh_file = write_ply(root.parent / "hat.ply", hat)
    return root, mesh_file, truth


def test_hat_normals_point_outward(hat):
    n = hat.face_normals()
    c = hat.vertices[hat.triangles].mean(axis=1)
    crown = np.abs(c[:, 2]) < 1e-12
    assert np.allclose(n[crown], [0, 0, 1])
    radial = np.einsum("ij,ij->i", n[~crown][:, :2], c[~crown][:, :2])
    assert np.all(radial > 0) and np.all(n[~crown][:, 2] > 0)


def test_at_the_true_transform_the_distances_are_the_heights(take, hat):
    root, mesh_file, truth = take
    for k in FRAMES:
        T, h = truth[k]
        res = fo.compare_at_transform(root, mesh_file, k, T)
        assert res["frame"] == k and res["kind"] == "triplet" and res["units"] == "m"
        assert len(res["distances"]) == N_PER_FRAME == len(res["xyz"])      # the NaN points left out
        np.testing.assert_allclose(res["distances"], h, atol=2e-6)
        assert res["stats"] == distance_stats(res["distances"])
        assert list(res["stats"]) == ["n_points", "mean_signed_m", "std_m", "rms_m", "p05_m", "p50_m", "p95_m"]
        assert abs(res["stats"]["mean_signed_m"] - OFFSETS[k]) < SPREAD / 5
        # the SurfaceMesh already read gives the same
        same = fo.compare_at_transform(root, None, k, T, mesh=hat)
        np.testing.assert_array_equal(same["distances"], res["distances"])


@pytest.mark.parametrize("delta", [0.05, -0.03, 0.2])
def test_moving_the_surface_along_its_normal_shifts_the_mean_by_that_offset(take, hat, delta):
    root, mesh_file, truth = take
    k = 1
    T, h = truth[k]
    axis = T[:3, 2]                       # the crown normal (the canopy axis) in the world
    before = fo.compare_at_transform(root, mesh_file, k, T, mesh=hat)
    after = fo.compare_at_transform(root, mesh_file, k, _translate(delta * axis) @ T, mesh=hat)
    np.testing.assert_allclose(after["distances"], before["distances"] - delta, atol=3e-6)
    shift = after["stats"]["mean_signed_m"] - before["stats"]["mean_signed_m"]
    assert abs(shift + delta) < 2e-6
    assert abs(after["stats"]["std_m"] - before["stats"]["std_m"]) < 2e-6


def test_turning_about_the_axis_and_moving_across_it_change_nothing_on_the_crown(take, hat):
    """Only the placement matters: a twist about the canopy axis (through the vent) and a small
    slide across it keep every point over the flat crown at its height."""
    from chutescope.core.geometry.rotation import rotation_from_rodrigues

    root, mesh_file, truth = take
    T, h = truth[2]
    axis, vent = T[:3, 2], T[:3, 3]
    R = rotation_from_rodrigues(0.4 * axis)
    twist = _translate(vent) @ np.block([[R, np.zeros((3, 1))], [np.zeros((1, 3)), np.ones((1, 1))]]) \
        @ _translate(-vent)
    across = np.cross(axis, [1.0, 0.0, 0.0])
    across *= 0.05 / np.linalg.norm(across)
    for M in (twist, _translate(across)):
        res = fo.compare_at_transform(root, mesh_file, 2, M @ T, mesh=hat)
        np.testing.assert_allclose(res["distances"], h, atol=3e-6)


def test_units_of_the_file_are_applied(take, hat, tmp_path):
    root, _mesh_file, truth = take
    mm_file = write_ply(tmp_path / "hat_mm.ply", hat, scale=1000.0)
    T, h = truth[0]
    res = fo.compare_at_transform(root, mm_file, 0, T, units="mm")
    np.testing.assert_allclose(res["distances"], h, atol=2e-6)
    with pytest.raises(InputError, match="units"):
        fo.compare_at_transform(root, mm_file, 0, T, units="m")


def test_bad_inputs_are_refused_with_the_reason(take, hat, tmp_path):
    root, mesh_file, truth = take
    T = truth[0][0]
    with pytest.raises(InputError, match="not found") as e:
        fo.compare_at_transform(root, tmp_path / "nope.ply", 0, T)
    assert "nope.ply" in str(e.value)
    with pytest.raises(InputError, match="frame set 7 has no point cloud") as e:
        fo.compare_at_transform(root, mesh_file, 7, T, mesh=hat)
    assert e.value.frame == 7 and "frame_000007" in str(e.value)
    with pytest.raises(InputError, match="4x4"):
        fo.compare_at_transform(root, mesh_file, 0, np.eye(3), mesh=hat)
    with pytest.raises(InputError, match="4x4"):
        fo.compare_at_transform(root, mesh_file, 0, np.full((4, 4), np.nan), mesh=hat)
    with pytest.raises(InputError, match="4x4"):
        fo.compare_at_transform(root, mesh_file, 0, "identity", mesh=hat)
    with pytest.raises(InputError, match="determinant"):
        fo.compare_at_transform(root, mesh_file, 0, np.diag([1.0, 1.0, -1.0, 1.0]) @ T, mesh=hat)
    with pytest.raises(InputError, match="determinant"):
        fo.compare_at_transform(root, mesh_file, 0, np.diag([1.0, 1.0, 0.0, 1.0]) @ T, mesh=hat)
    P = T.copy()
    P[3, 0] = 0.1
    with pytest.raises(InputError, match="affine"):
        fo.compare_at_transform(root, mesh_file, 0, P, mesh=hat)
    with pytest.raises(InputError, match="unknown cloud kind"):
        fo.compare_at_transform(root, mesh_file, 0, T, mesh=hat, kind="both")
    with pytest.raises(InputError, match="no points to compare"):
        fo.compare_at_transform(root, mesh_file, 0, T, mesh=hat, points=np.zeros((0, 3)))


def test_files_of_a_run_read_back(take, hat, tmp_path):
    from chutescope.core.fea.fea_job import run_fea

    root, mesh_file, truth = take
    with pytest.raises(InputError, match="no FEA alignment yet") as e:
        fo.read_alignment(tmp_path)
    assert "Overlay FEA" in str(e.value) and "alignment.json" in str(e.value)
    with pytest.raises(InputError, match="no FEA comparison yet"):
        fo.read_comparison(tmp_path)
    summary = run_fea(root, mesh_file, align="axis")
    assert [int(k) for k in summary["failed"]] == [NO_VENT_FRAME]
    transforms = fo.read_alignment(root)
    rows = fo.read_comparison(root)
    assert list(transforms) == list(rows) == list(FRAMES)
    for k in FRAMES:
        np.testing.assert_allclose(transforms[k], truth[k][0], atol=1e-9)
        res = fo.compare_at_transform(root, mesh_file, k, transforms[k], mesh=hat)
        for column, value in res["stats"].items():
            assert rows[k][column] == pytest.approx(value, rel=1e-5, abs=1e-9), column
    assert fo.read_alignment_file(root)["align"] == "axis"
    # a damaged file is named, never a traceback
    bad = tmp_path / "bad"
    (bad / "analysis" / "fea").mkdir(parents=True)
    (bad / "analysis" / "fea" / "alignment.json").write_text("{not json")
    with pytest.raises(InputError, match="not a readable alignment.json"):
        fo.read_alignment(bad)
    (bad / "analysis" / "fea" / "alignment.json").write_text(json.dumps({"per_frame": {"2": {"transform": [1, 2]}}}))
    with pytest.raises(InputError, match="frame 2: the transform is not a finite 4x4"):
        fo.read_alignment(bad)
    (bad / "analysis" / "fea" / "comparison.csv").write_text("frame,n_points\n1,3\n")
    with pytest.raises(InputError, match="header lacks mean_signed_m"):
        fo.read_comparison(bad)


def test_series_schedule():
    assert fo.series_schedule(2, [5, 3, 4]) == {3: 0, 4: 1, 5: 1}
    assert fo.series_schedule(4, [0, 1]) == {0: 0, 1: 1}
    with pytest.raises(InputError):
        fo.series_schedule(0, [1])


def test_prepare_overlay_single_mesh_and_series(take, hat, tmp_path):
    root, mesh_file, truth = take
    res = fo.prepare_overlay(root, mesh_file, align="axis")
    assert not res["series"] and list(res["frames"]) == list(FRAMES) and len(res["steps"]) == 1
    assert res["steps"][0]["frames"] == list(FRAMES)
    all_d = np.concatenate([res["frames"][k]["distances"] for k in FRAMES])
    assert res["range_m"] == pytest.approx(np.percentile(np.abs(all_d), 95))
    for k in FRAMES:
        np.testing.assert_allclose(res["frames"][k]["distances"], truth[k][1], atol=2e-6)

    # a series: step 1 is the hat lifted 1 cm (its vent too), so the alignment (vent on vent)
    # puts the same crown on the measured vent and only the skirt differs; step j on the j-th frame
    folder = tmp_path / "series"
    folder.mkdir()
    write_ply(folder / "canopy_000.ply", hat)
    write_ply(folder / "canopy_010.ply", hat_mesh(r_skirt=1.4, lift=0.01))
    res = fo.prepare_overlay(root, folder, align="axis")
    assert res["series"] and [s["key"] for s in res["steps"]] == [0, 10]
    assert res["step_of_frame"] == {0: 0, 1: 1, 2: 1}
    assert [s["frames"] for s in res["steps"]] == [[0], [1, 2]]
    assert res["steps"][1]["vertices"][:, 2].max() == pytest.approx(0.01)
    rows = fo.read_comparison(root)
    assert list(rows) == list(FRAMES)
    data = fo.read_alignment_file(root)
    assert [s["frames"] for s in data["series"]] == [[0], [1, 2]]
    assert data["failed"] == {str(NO_VENT_FRAME): "no smoothed vent position"}
    assert data["window"]["n_points"] == 3 * N_PER_FRAME
    for k in FRAMES:
        assert rows[k]["mean_signed_m"] == pytest.approx(res["frames"][k]["stats"]["mean_signed_m"], rel=1e-5)
        np.testing.assert_allclose(res["frames"][k]["distances"], truth[k][1], atol=2e-6)
    assert (root / "analysis" / "fea" / "histogram.png").is_file()

    with pytest.raises(InputError, match="not found"):
        fo.prepare_overlay(root, tmp_path / "missing.ply")
    empty = tmp_path / "empty_series"
    empty.mkdir()
    with pytest.raises(InputError, match="no FEA step files"):
        fo.prepare_overlay(root, empty)
    with pytest.raises(InputError, match="no point clouds"):
        fo.prepare_overlay(tmp_path / "no_take", mesh_file)
