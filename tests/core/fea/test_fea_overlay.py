"""FEA overlay: signed distance, axis + surface-fit alignment, offset recovery, refusal of a far
mesh or an undetermined fit, pooling, and run_fea on a hand-built take (no rendering: the
"measured" cloud is sampled from the true DGB canopy placed in the world as core/synth/uplook.py
places it; the clean cloud has 1 cm of noise along camera 1's line of sight, the reconstructed-like
one the triangulation covariance of the 1280x800 ASPIRE rig, depth sigma ~0.5 m against ~3 mm
laterally, and 20 % of its points on the suspension lines)."""
from __future__ import annotations

import csv
import json

import numpy as np
import pytest

from chutescope.core.fea import fea_align as fa
from chutescope.core.fea import mesh_frame as mf
from chutescope.core.fea import surface_fit as sf
from chutescope.core.fea import fea_compare as fc
from chutescope.core.reconstruction.cloud_store import Cloud, FrameClouds, write_frame_clouds
from chutescope.core.errors import InputError
from chutescope.core.fea.fea_job import COLUMNS, FIT_COLUMNS, run_fea
from chutescope.core.meshes.fea_mesh import SurfaceMesh, read_fea_mesh, revolve_profile
from chutescope.core.geometry.rotation import rot_z, rotation_from_rodrigues
from chutescope.core.synth import dgb_canopy as dgb
from chutescope.core.synth.uplook import aspire_rig, vehicle_to_world
from chutescope.core.tracking.track_files import Track3D, write_track_csv

N_POINTS = 8000
NOISE_M = 0.01


def _T(R, t):
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = t
    return T


class Scene:
    """The true canopy (canopy frame = the FEA file's frame) placed in the world with a swing
    and twist like uplook's Scene, and a measured cloud of its camera-facing inside."""

    def __init__(self, swing=(0.04, -0.03), twist=0.7, seed=1):
        dims, shape = dgb.DGBDimensions(), dgb.InflatedShape()
        cm = dgb.canopy_mesh(dims, shape)
        self.canopy = cm
        self.fea = SurfaceMesh(vertices=cm.vertices.astype(float), triangles=cm.triangles.astype(np.int64))
        R_wv, t_wv = vehicle_to_world()
        z_c = dgb.confluence_heights(dims, shape)[1]
        R_wc = R_wv @ rotation_from_rodrigues([swing[0], swing[1], 0.0]) @ rot_z(twist)
        self.confluence = R_wv @ np.array([0.0, 0.0, z_c]) + t_wv
        self.T_true = _T(R_wc, self.confluence)                      # FEA -> world
        self.world = SurfaceMesh(vertices=fc.transform_points(self.T_true, self.fea.vertices),
                                 triangles=self.fea.triangles)
        self.vent = fc.transform_points(self.T_true, np.array([0.0, 0.0, cm.profile["vent_z"]]))
        self.axis = R_wc[:, 2].copy()
        rng = np.random.default_rng(seed)
        p, n = mf.sample_surface(self.world, np.eye(4), 0.1, seed=seed)
        k = len(p) - len(self.world.vertices)
        p, n = p[:k], n[:k]
        seen = np.einsum("ij,ij->i", p, n) > 0          # camera 1 (origin) sees the inside
        p, n = p[seen], n[seen]
        pick = rng.choice(len(p), N_POINTS, replace=False)
        self.surface_points, self.surface_normals = p[pick], n[pick]
        los = self.surface_points / np.linalg.norm(self.surface_points, axis=1, keepdims=True)
        self.cloud = self.surface_points + los * rng.normal(0.0, NOISE_M, (N_POINTS, 1))

    def errors(self, T):
        """(axis angle deg, vent distance m, RMS m of the true vertices to the true surface) of
        an FEA -> world transform against the truth; the twist about the axis is free."""
        E = T @ np.linalg.inv(self.T_true)
        ang = float(np.degrees(np.arccos(np.clip((E[:3, :3] @ self.axis) @ self.axis, -1, 1))))
        vent = float(np.linalg.norm(fc.transform_points(E, self.vent) - self.vent))
        d, _ = fc.signed_distance(fc.transform_points(E, self.world.vertices[::7]), self.world)
        return ang, vent, float(np.sqrt(np.mean(d ** 2)))


@pytest.fixture(scope="module")
def scene():
    return Scene()


def _pivot_axis(scene, lateral=0.3):
    """The measured canopy axis from a pivot that misses the confluence by `lateral` metres
    (as from the default rig-origin pivot): a few tenths of a degree off."""
    pivot = scene.confluence + np.array([lateral, 0.0, 0.0])
    return pivot, scene.vent - pivot


def test_signed_distance_sign_and_size(scene):
    d0, _ = fc.signed_distance(scene.surface_points, scene.world)
    assert np.max(np.abs(d0)) < 1e-4
    out = scene.surface_points + 0.05 * scene.surface_normals     # outward: away from the cameras
    d, face = fc.signed_distance(out, scene.world)
    assert abs(np.mean(d) - 0.05) < 1e-3 and np.all(d > 0)
    assert face.shape == (N_POINTS,) and face.max() < len(scene.world.triangles)
    d, _ = fc.signed_distance(scene.surface_points - 0.05 * scene.surface_normals, scene.world)
    assert abs(np.mean(d) + 0.05) < 1e-3 and np.all(d < 0)
    # the outward side is away from camera 1 (world origin): the far side of the canopy
    assert np.all(np.linalg.norm(out, axis=1) > np.linalg.norm(scene.surface_points, axis=1) - 1e-6) or \
        np.mean(np.linalg.norm(out, axis=1) - np.linalg.norm(scene.surface_points, axis=1)) > 0.03
    st = fc.distance_stats(d)
    assert list(st) == list(fc.STAT_COLUMNS) and st["n_points"] == N_POINTS
    counts, edges = fc.distance_histogram(d, bins=20)
    assert counts.sum() == N_POINTS and len(edges) == 21


def test_mesh_axis_of_the_canopy(scene):
    axis, vent, info = mf.mesh_axis(scene.fea)
    assert abs(axis @ [0, 0, 1]) > 1 - 1e-9 and axis[2] > 0          # toward the crown
    assert np.linalg.norm(vent[:2]) < 1e-6
    assert abs(vent[2] - scene.fea.vertices[:, 2].max()) < 1e-9
    # the same from the world copy: its axis is the true world axis
    a_w, _, _ = mf.mesh_axis(scene.world)
    assert np.degrees(np.arccos(min(1.0, a_w @ scene.axis))) < 1e-6


@pytest.mark.parametrize("start", ["canopy_frame", "moved"])
def test_axis_then_icp_aligns_within_2cm_and_0p1deg(scene, start):
    pivot, axis_w = _pivot_axis(scene)
    if start == "canopy_frame":
        mesh, T_back = scene.fea, np.eye(4)
    else:   # the true world surface offset by 0.3 m and tilted by 2 deg
        P = _T(rotation_from_rodrigues(np.radians([2.0, 0.0, 0.0])), [0.3, -0.1, 0.2])
        mesh = SurfaceMesh(vertices=fc.transform_points(P, scene.world.vertices), triangles=scene.world.triangles)
        T_back = P @ scene.T_true         # this mesh's true FEA -> world is inv(P) (see errors())
    al_axis = fa.align_mesh(mesh, scene.cloud, mode="axis", vent_w=scene.vent, axis_w=axis_w)
    al = fa.align_mesh(mesh, scene.cloud, mode="icp", vent_w=scene.vent, axis_w=axis_w)
    ang_a, vent_a, _ = scene.errors(al_axis.transform @ T_back)
    ang, vent, rms = scene.errors(al.transform @ T_back)
    assert vent_a < 0.02 and 0.1 < ang_a < 1.0        # the axis step alone: the pivot's tilt error
    assert ang < 0.1 and vent < 0.02 and rms < 0.02
    steps = [s["step"] for s in al.steps]
    assert steps == ["initial", "axis", "icp"]
    icp = al.steps[-1]
    assert icp["residual"]["rms_m"] < 0.01 and icp["residual"]["rms_m"] <= al.steps[1]["residual"]["rms_m"]
    assert icp["change"]["rotation_deg"] > 0.1 and al.fit["inlier_fraction"] > 0.9
    # a dense clean cloud fixes the tilt (hold="auto" frees it), and the gores fix the twist
    assert {"tilt_x", "tilt_y", "twist", "axial", "offset"} <= set(al.fit["dofs_fitted"])
    assert al.fit["twist_search"]["period_deg"] == pytest.approx(4.5)
    for name, f in al.fit["fitted"].items():
        assert f["sigma"] > 0 and np.isfinite(f["sigma"])
    assert al.fit["fitted"]["tilt_x"]["sigma"] < np.radians(0.01)


def test_injected_normal_offset(scene):
    """An FEA surface inflated by 5 cm along its vertex normals: the measured points lie 5 cm
    inside it. The fit carries the offset as its own degree of freedom, so the free alignment
    (axial shift fitted) reports it instead of absorbing it along the axis (the crown's normal
    is the axis), and so does the mean signed distance under the fitted transform. Holding the
    axial position at the vent (axial="vent") compares with the vents coincident: the inflated
    FEA's vent edge has moved 5 cm up the axis with the offset, so the crown matches and only
    the band shows it (about -2 cm on average). Without the offset DOF the axial shift absorbs
    part of it, as the open3d point-to-plane ICP of the first version did."""
    pivot, axis_w = _pivot_axis(scene)
    inflated = SurfaceMesh(vertices=scene.fea.vertices + 0.05 * scene.fea.vertex_normals(),
                           triangles=scene.fea.triangles)
    al0 = fa.align_mesh(scene.fea, scene.cloud, mode="icp", vent_w=scene.vent, axis_w=axis_w)
    d, _ = fc.signed_distance(scene.cloud, inflated, al0.transform)
    assert abs(np.mean(d) + 0.05) < 0.003
    assert abs(al0.fit["fitted"]["offset"]["value"]) < 0.002
    al = fa.align_mesh(inflated, scene.cloud, mode="icp", vent_w=scene.vent, axis_w=axis_w)
    d, _ = fc.signed_distance(scene.cloud, inflated, al.transform)
    assert abs(np.mean(d) + 0.05) < 0.003
    off = al.fit["fitted"]["offset"]
    assert abs(off["value"] + 0.05) < 0.003 and 0 < off["sigma"] < 0.002
    assert abs(al.fit["window"]["weighted_mean_signed_m"] + 0.05) < 0.003
    ang, vent, _ = scene.errors(al.transform)
    assert ang < 0.1 and vent < 0.02 and "axial" in al.fit["dofs_fitted"]
    al = fa.align_mesh(inflated, scene.cloud, mode="icp", vent_w=scene.vent, axis_w=axis_w, axial="vent")
    d, _ = fc.signed_distance(scene.cloud, inflated, al.transform)
    assert -0.04 < np.mean(d) < -0.01 and "axial" in al.fit["dofs_held"]
    T_ax = mf.axis_transform(inflated, scene.vent, axis_w)
    T_no, info = fa.icp_refine(scene.cloud, inflated, T_ax, hold=("tilt_x", "tilt_y", "lateral_x", "lateral_y",
                                                                  "offset"))
    d, _ = fc.signed_distance(scene.cloud, inflated, T_no)
    assert -0.045 < np.mean(d) < -0.005 and "offset" in info["fit"]["dofs_held"]


def test_skirt_anchor(scene):
    """axial="skirt" holds the FEA skirt at the rim the skirt contour finds in the cloud. The
    contour sits ~0.2 m up the band (core/products/skirt_contour.py: the gore scallops blur the rim), so
    on this canopy the anchor is that far off: reported, not hidden."""
    a, p, _ = mf.mesh_axis(scene.fea)
    z = mf.fea_skirt_height(scene.fea, a, p)
    prof = scene.canopy.profile
    assert abs(z - (prof["skirt_z"] - p[2])) < 0.05
    frames = [sf.FitFrame(points=scene.cloud, covariances=None, T_init=mf.axis_transform(scene.fea, scene.vent,
                                                                                          scene.axis))]
    sk = fa.measured_skirt_shift(frames, a, p, z)
    assert 0.1 < sk["shift_m"] < 0.3 and sk["rim_points"] > 100
    al = fa.align_mesh(scene.fea, scene.cloud, mode="icp", vent_w=scene.vent, axis_w=scene.axis, axial="skirt")
    assert al.fit["anchor"]["skirt"]["shift_m"] == pytest.approx(sk["shift_m"])
    assert al.fit["held"]["axial"]["value"] == pytest.approx(sk["shift_m"], abs=1e-3)


# ---------------------------------------------------------------- a reconstructed-like cloud

RIG = aspire_rig(1280, 800)
MATCH_PX = 0.15


def reconstructed_cloud(scene, n=1000, line_fraction=0.2, seed=3, match_px=MATCH_PX, band_fraction=None):
    """(points, covariances): n points on the camera-facing inside of the canopy with the
    triangulation covariance of the 1280x800 ASPIRE rig at MATCH_PX matching noise (depth sigma
    ~0.5 m along the ray, ~3 mm across), and line_fraction x n points on the lowest 30 % of
    the suspension lines, with the same noise. band_fraction: the share of the surface points
    on the band (r > 6 m; default: by area)."""
    rng = np.random.default_rng(seed)
    p, nn = mf.sample_surface(scene.world, np.eye(4), 0.1, seed=seed)
    k = len(p) - len(scene.world.vertices)
    p, nn = p[:k], nn[:k]
    p = p[np.einsum("ij,ij->i", p, nn) > 0]
    if band_fraction is None:
        p = p[rng.choice(len(p), n, replace=False)]
    else:
        band = fc.canopy_frame_coordinates(p, scene.vent, scene.axis)[1] > 6.0
        nb = int(band_fraction * n)
        p = np.concatenate([p[band][rng.choice(band.sum(), nb, replace=False)],
                            p[~band][rng.choice((~band).sum(), n - nb, replace=False)]])
    skirt = fc.transform_points(scene.T_true, scene.canopy.skirt_radials)
    m = int(line_fraction * n)
    i = rng.integers(0, len(skirt), m)
    lines = skirt[i] + rng.uniform(0, 0.3, (m, 1)) * (scene.confluence - skirt[i])
    x = np.concatenate([p, lines])
    C = fa.cloud_covariances(x, np.full(len(x), 7), np.full(len(x), match_px), RIG)
    L = np.linalg.cholesky(C)
    return x + np.einsum("nij,nj->ni", L, rng.normal(size=(len(x), 3))), C


@pytest.fixture(scope="module")
def noisy(scene):
    return reconstructed_cloud(scene)


def test_cloud_covariances_are_needles_along_the_ray(scene, noisy):
    x, C = noisy
    w, v = np.linalg.eigh(C)
    ray = x / np.linalg.norm(x, axis=1, keepdims=True)
    assert np.degrees(np.arccos(np.min(np.abs(np.einsum("ij,ij->i", v[:, :, -1], ray))))) < 2.0
    depth, lateral = np.sqrt(np.median(w[:, -1])), np.sqrt(np.median(w[:, 0]))
    assert 0.3 < depth < 1.0 and lateral < 0.01 and depth / lateral > 100
    s = fa.matching_sigma_px([0.0, 0.2, 0.4, np.nan])
    assert s[0] == pytest.approx(0.1) and s[1] == pytest.approx(np.hypot(0.2, 0.1))
    assert s[3] == pytest.approx(np.hypot(0.2, 0.1))        # unknown: the median
    los = fa.line_of_sight_covariances(x[:5], np.full(5, 0.2), np.full(5, 1.0))
    wl, vl = np.linalg.eigh(los)
    assert np.allclose(np.abs(np.einsum("ij,ij->i", vl[:, :, -1], ray[:5])), 1, atol=1e-9)
    assert np.allclose(np.sqrt(wl[:, -1] / wl[:, 0]), 1 / np.tan(np.radians(1.0)), rtol=1e-6)


def test_weighted_fit_on_a_reconstructed_like_cloud(scene, noisy):
    """The smoothed vent 10 cm off in depth (as on the 1280x800 take): the weighted fit brings
    the vent within 2 cm and keeps the axis within 0.1 deg, holds the tilt and lateral shift the
    points cannot fix (reported with the sigma they would have had), and reads an injected 5 cm
    normal offset to within 1 cm. Unweighted (each point alike, closest points) it is several
    times worse."""
    x, C = noisy
    vent_meas = scene.vent + 0.10 * scene.axis
    axis_w = vent_meas - scene.confluence
    results = {}
    for weights in ("covariance", "none"):
        for off in (0.0, 0.05):
            mesh = scene.fea if off == 0 else SurfaceMesh(
                vertices=scene.fea.vertices + off * scene.fea.vertex_normals(), triangles=scene.fea.triangles)
            al = fa.align_mesh(mesh, x, mode="icp", vent_w=vent_meas, axis_w=axis_w,
                               covariances=C if weights == "covariance" else None)
            results[weights, off] = (scene.errors(al.transform), al.fit)
    for off in (0.0, 0.05):
        (ang, vent, _), fit = results["covariance", off]
        assert ang < 0.1 and vent < 0.02, (off, ang, vent)
        assert fit["weighted"] and fit["inlier_fraction"] > 0.6
        assert {"axial", "offset", "twist"} <= set(fit["dofs_fitted"])
        assert {"tilt_x", "tilt_y"} <= set(fit["dofs_held"])
        assert fit["held"]["tilt_x"]["auto_sigma"] > np.radians(sf.AUTO_SIGMA_ANGLE_DEG)
        o = fit["fitted"]["offset"]
        assert abs(o["value"] + off) < 0.01 and o["sigma"] < 0.005, (off, o)
        assert abs(fit["window"]["weighted_mean_signed_m"] + off) < 0.01
        assert fit["fitted"]["axial"]["sigma"] < 0.03
        assert 0.7 < fit["scale"] < 1.5         # the covariances describe the noise
        # the twist search's best start is the grid point next to the refined twist (mod a gore)
        search, P = fit["twist_search"], 4.5
        assert len(search["costs"]) == sf.TWIST_GRID and search["period_deg"] == pytest.approx(P)
        phase = (np.degrees(fit["fitted"]["twist"]["value"]) - search["start_deg"] + P / 2) % P - P / 2
        assert abs(phase) <= P / sf.TWIST_GRID, (phase, search)
        assert search["start_deg"] > 0      # the true phase is not the FEA file's own (0)
    vent_w = max(results["covariance", o][0][1] for o in (0.0, 0.05))
    vent_u = max(results["none", o][0][1] for o in (0.0, 0.05))
    assert vent_u > 2 * vent_w


def test_band_heavy_cloud_errors_within_the_reported_sigma(scene):
    """As the 1280x800 take's triplet clouds: 70 % of the points on the band, seen nearly
    edge-on, and depth sigma ~1 m (0.3 px). A band point displaced along its ray lies beside
    another part of the band (or beyond the skirt): with closest-point correspondences the fit is
    pulled 0.2 m off; along the ray it stays within 3 sigma of the truth, and so does the offset,
    with and without a 5 cm injected offset."""
    x, C = reconstructed_cloud(scene, n=2000, match_px=0.3, band_fraction=0.7)
    vent_meas = scene.vent + 0.10 * scene.axis
    for off in (0.0, 0.05):
        mesh = scene.fea if off == 0 else SurfaceMesh(
            vertices=scene.fea.vertices + off * scene.fea.vertex_normals(), triangles=scene.fea.triangles)
        al = fa.align_mesh(mesh, x, mode="icp", vent_w=vent_meas, axis_w=vent_meas - scene.confluence, covariances=C)
        ang, vent, _ = scene.errors(al.transform)
        ax, o = al.fit["fitted"]["axial"], al.fit["fitted"]["offset"]
        assert ang < 0.1 and vent < 3 * ax["sigma"] and ax["sigma"] < 0.06, (off, vent, ax)
        assert abs(o["value"] + off) < 3 * o["sigma"] + 0.005, (off, o)


def test_pooled_window_with_drifting_vent_error(scene):
    """Five frame sets of 500 points each (depth sigma ~0.3 m) whose smoothed vents are 6 to 14
    cm off in depth (a drift of 2 cm per frame set): one pooled fit with the axial drift rate
    puts every frame's vent within 2 cm and recovers the rate; a single frame's fit is more than
    twice as uncertain."""
    frames = []
    for j in range(5):
        x, C = reconstructed_cloud(scene, n=500, line_fraction=0.1, seed=10 + j, match_px=0.08)
        v = scene.vent + (0.06 + 0.02 * j) * scene.axis
        frames.append(sf.FitFrame(points=x, covariances=C, frame=10 + j,
                                  T_init=mf.axis_transform(scene.fea, v, v - scene.confluence)))
    transforms, info = fa.align_window([scene.fea], frames, ref_frame=12)
    assert sorted(transforms) == [10, 11, 12, 13, 14] and info["ref_frame"] == 12
    assert {"axial", "axial_rate", "twist", "offset"} <= set(info["dofs_fitted"])
    assert "twist_rate" in info["dofs_held"]          # only on request (hold="auto")
    assert [p["frame"] for p in info["per_frame"]] == [10, 11, 12, 13, 14]
    for k, T in transforms.items():
        ang, vent, _ = scene.errors(T)
        assert ang < 0.1 and vent < 0.02, (k, ang, vent)
    rate = info["fitted"]["axial_rate"]
    assert abs(rate["value"] + 0.02) < 3 * rate["sigma"] and rate["sigma"] < 0.01   # 2 cm per frame toward the vent
    _, single = fa.align_window([scene.fea], frames[2:3])
    assert single["fitted"]["axial"]["sigma"] > 2 * info["fitted"]["axial"]["sigma"]
    assert "axial_rate" in single["dofs_held"]


def test_undetermined_fits_are_refused(scene, noisy):
    x, C = noisy
    axis_w = scene.vent - scene.confluence
    # an axisymmetric FEA surface (a revolved meridian): no gores, so the twist is held ...
    m = dgb.meridian(dgb.DGBDimensions(), dgb.InflatedShape())
    r, z = np.r_[m["disk"]["r"], m["band"]["r"]], np.r_[m["disk"]["z"], m["band"]["z"]]
    v, t = revolve_profile(r, z, n_azimuth=180)
    smooth = SurfaceMesh(vertices=v, triangles=t)
    a, p, _ = mf.mesh_axis(smooth)
    assert mf.gore_period(smooth, a, p)["order"] is None
    assert mf.gore_period(scene.fea, *mf.mesh_axis(scene.fea)[:2])["order"] == 80
    al = fa.align_mesh(smooth, x, mode="icp", vent_w=scene.vent, axis_w=axis_w, covariances=C)
    assert "twist" in al.fit["dofs_held"]
    # ... and fitting it anyway is refused: the normal equations are singular
    with pytest.raises(InputError, match="not determined"):
        fa.align_mesh(smooth, x, mode="icp", vent_w=scene.vent, axis_w=axis_w, covariances=C, twist="fit",
                      hold=("tilt_x", "tilt_y", "lateral_x", "lateral_y"))
    # a cloud of the crown only cannot fix tilt and lateral shift at once
    h, rr, _ = fc.canopy_frame_coordinates(x, scene.vent, scene.axis)
    crown = rr < 3.0
    T_ax = mf.axis_transform(scene.fea, scene.vent, axis_w)
    with pytest.raises(InputError, match="not determined"):
        fa.icp_refine(x[crown], scene.fea, T_ax, covariances=C[crown], hold=())
    with pytest.raises(InputError, match="unknown degree"):
        fa.align_mesh(scene.fea, x, mode="icp", vent_w=scene.vent, axis_w=axis_w, hold=("roll",))
    with pytest.raises(InputError, match="unknown axial anchor"):
        fa.align_mesh(scene.fea, x, mode="icp", vent_w=scene.vent, axis_w=axis_w, axial="rim")


def test_far_mesh_is_refused(scene):
    far = SurfaceMesh(vertices=scene.world.vertices + [500.0, 0, 0], triangles=scene.world.triangles)
    with pytest.raises(InputError, match="far from the measured cloud"):
        fa.align_mesh(far, scene.cloud, mode="none")
    with pytest.raises(InputError, match="far from the measured cloud"):
        fa.icp_refine(scene.cloud, far, np.eye(4))
    # a model in inches read as mm (0.55 m across): placed at the vent it is the wrong size
    small = SurfaceMesh(vertices=scene.fea.vertices / 25.4, triangles=scene.fea.triangles)
    with pytest.raises(InputError, match="check --units"):
        fa.align_mesh(small, scene.cloud, mode="icp", vent_w=scene.vent, axis_w=scene.vent - scene.confluence)
    # as given (no alignment), the true world surface is accepted
    al = fa.align_mesh(scene.world, scene.cloud, mode="none")
    assert al.steps[0]["residual"]["rms_m"] < 0.01


def _hand_built_take(tmp_path, scene, frames=(3, 4)):
    root = tmp_path / "take"
    n = len(scene.cloud)
    for k in frames:
        cloud = Cloud(xyz=scene.cloud, reproj_px=np.zeros(n), n_views=np.full(n, 3), cameras=np.full(n, 7),
                      intensity=np.full(n, 0.5), depth_m=scene.cloud[:, 2], angle_deg=np.full(n, 2.0))
        write_frame_clouds(root / "analysis" / "clouds", FrameClouds(frame=k, clouds={"triplet": cloud}))
    m = len(frames)
    v = np.tile(scene.vent, (m, 1))
    write_track_csv(root / "analysis" / "tracks" / "vent.csv",
                    Track3D(frame=np.array(frames), time_s=np.array(frames) / 20.0, xyz=v, xyz_smooth=v,
                            reproj_px=np.full(m, 0.3), n_views=np.full(m, 3), status=["ok"] * m))
    (root / "analysis" / "tracks" / "vent_summary.json").write_text(
        json.dumps({"tilt_pivot": (scene.confluence + [0.3, 0, 0]).tolist()}))
    return root


@pytest.mark.parametrize("suffix,units", [(".ply", "m"), (".stl", "mm")])
def test_run_fea_on_a_hand_built_take(tmp_path, scene, suffix, units):
    import meshio

    root = _hand_built_take(tmp_path, scene)
    mesh_file = tmp_path / f"fea{suffix}"
    scale = {"m": 1.0, "mm": 1e3}[units]
    meshio.write(str(mesh_file), meshio.Mesh(scene.fea.vertices * scale,
                                             [("triangle", scene.fea.triangles.astype(np.int32))]),
                 **({"binary": True} if suffix == ".stl" else {}))
    back = read_fea_mesh(mesh_file, units=units)
    assert len(back.triangles) == len(scene.fea.triangles)
    s = run_fea(root, mesh_file, units=units, align="icp", pool=5)
    out = root / "analysis" / "fea"
    with open(out / "comparison.csv") as f:
        rows = list(csv.reader(f))
    assert tuple(rows[0]) == COLUMNS
    assert [int(r[0]) for r in rows[1:]] == [3, 4]
    for r in rows[1:]:
        assert int(r[1]) == N_POINTS and abs(float(r[2])) < 0.002 and float(r[4]) < 0.01
    doc = json.loads((out / "alignment.json").read_text())
    assert doc["units"] == units and doc["frames"] == [3, 4]
    T = np.array(doc["per_frame"]["3"]["transform"])
    ang, vent, rms = scene.errors(T)
    assert ang < 0.1 and vent < 0.02
    assert [st["step"] for st in doc["per_frame"]["3"]["steps"]] == ["initial", "axis", "icp"]
    fit = doc["per_frame"]["3"]["fit"]
    assert fit["pooled_frames"] == [3, 4] and fit["frame"]["frame"] == 3 and fit["weighted"]
    assert {"axial", "offset"} <= set(fit["dofs_fitted"]) and abs(fit["fitted"]["offset"]["value"]) < 0.005
    assert doc["options"]["pool"] == 5 and "line of sight" in doc["options"]["weights"]
    assert doc["window_fit"]["frames"] == [3, 4] and "offset" in doc["window_fit"]["fitted"]
    with open(out / "fit.csv") as f:
        fit_rows = list(csv.reader(f))
    assert tuple(fit_rows[0]) == FIT_COLUMNS and [int(r[0]) for r in fit_rows[1:]] == [3, 4]
    assert abs(float(fit_rows[1][3])) < 0.005 and float(fit_rows[1][4]) > 0
    assert (out / "histogram.png").stat().st_size > 1000
    assert abs(s["extent_differences_median"]["fea_minus_measured_diameter_m"]) < 0.3
    # --align none: the FEA file is in the canopy frame, ~45 m from the cloud
    with pytest.raises(InputError, match="far from the measured cloud"):
        run_fea(root, mesh_file, units=units, align="none", frames=[3])


def test_pool_auto_fits_a_determined_frame_alone_and_pools_an_undetermined_one(tmp_path, scene, monkeypatch):
    import meshio

    from chutescope.core.fea import fea_job

    root = _hand_built_take(tmp_path, scene)
    mesh_file = tmp_path / "fea.ply"
    meshio.write(str(mesh_file), meshio.Mesh(scene.fea.vertices, [("triangle", scene.fea.triangles.astype(np.int32))]))
    out = root / "analysis" / "fea"
    run_fea(root, mesh_file, align="icp")                      # pool="auto" is the default
    doc = json.loads((out / "alignment.json").read_text())
    fit = doc["per_frame"]["3"]["fit"]
    assert doc["options"]["pool"] == "auto"
    assert fit["pooled_frames"] == [3] and fit["fitted"]["axial"]["sigma"] <= fea_job.POOL_ABOVE_AXIAL_SIGMA_M
    ang, vent, _ = scene.errors(np.array(doc["per_frame"]["3"]["transform"]))
    assert ang < 0.1 and vent < 0.02
    # the same frames when a lone frame's axial sigma counts as undetermined: pooled
    monkeypatch.setattr(fea_job, "POOL_ABOVE_AXIAL_SIGMA_M", 0.0)
    run_fea(root, mesh_file, align="icp")
    doc = json.loads((out / "alignment.json").read_text())
    assert doc["per_frame"]["3"]["fit"]["pooled_frames"] == [3, 4]


def test_fit_scale_recovers_a_scaled_copy_and_is_held_unless_asked(scene):
    # the FEA canopy 4 % larger about its vent: held, the size difference stays in the fit's
    # residuals; with fit_scale the factor comes back and the copy lands on the truth
    pivot, axis_w = _pivot_axis(scene)
    vent = np.array([0.0, 0.0, scene.canopy.profile["vent_z"]])
    S = np.eye(4)
    S[:3, :3] *= 1.04
    S[:3, 3] = vent - 1.04 * vent
    big = SurfaceMesh(vertices=fc.transform_points(S, scene.fea.vertices), triangles=scene.fea.triangles)
    T_axis = fa.align_mesh(big, scene.cloud, mode="axis", vent_w=scene.vent, axis_w=axis_w).transform
    frames = [sf.FitFrame(points=scene.cloud, covariances=None, T_init=T_axis)]
    held_T, held = fa.align_window([big], frames)
    fit_T, fit = fa.align_window([big], frames, fit_scale=True)
    assert "log_scale" in held["dofs_held"] and "log_scale" in fit["dofs_fitted"]
    assert np.exp(fit["fitted"]["log_scale"]["value"]) == pytest.approx(1 / 1.04, rel=2e-3)
    # a size is not a rotation: the step report's change of a pure scaling is no rotation
    assert fa.transform_change(np.eye(4), S, vent)["rotation_deg"] < 1e-6
    with pytest.raises(InputError) as e:
        fa.align_window([big], frames, fit_scale=True, axial="skirt")
    assert "skirt" in str(e.value)
    ang, vent_err, rms = scene.errors(fit_T[None] @ S)
    assert ang < 0.1 and vent_err < 0.02 and rms < 0.01
    assert scene.errors(held_T[None] @ S)[2] > 3 * rms
