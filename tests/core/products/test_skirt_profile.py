"""Skirt contour (core/products/skirt_contour.py) and canopy profile (core/products/canopy_profile.py) against
the true synthetic disk-gap-band canopy, without rendering: the canopy mesh is placed with a
tilt as core/synth/uplook.py places it, and cloud points are the hits of rays cast from camera
1 of the 1280x800 ASPIRE rig (uniform in image area, like features), moved by the pairwise
cloud's noise: 0.5 m along the line of sight, 1 cm across it, 3 % outliers 2-10 m off in depth.
"""
import math

import numpy as np
import pytest

from chutescope.core.products.canopy_profile import compare_profile, profile_pdf, profile_samples, read_reference_profile
from chutescope.core.errors import InputError
from chutescope.core.geometry.rotation import rot_z, rotation_from_rodrigues
from chutescope.core.products.skirt_contour import canopy_frame, fit_skirt_contour, select_skirt_points
from chutescope.core.synth import dgb_canopy as dgb
from chutescope.core.synth import uplook

DIMS, SHAPE = dgb.DGBDimensions(), dgb.InflatedShape()
CAMERA = uplook.aspire_rig(1280, 800, seed=0)[0]   # the world origin: the default viewpoint
SWING = (math.radians(2.6), math.radians(-1.7))    # canopy tilt ~3 deg, as the take's coning swing
GAP_DEG = (100.0, 140.0)                           # azimuths (canopy frame) with no points
THIN_DEG = (200.0, 260.0)                          # azimuths keeping only 30 % of their points


def place_canopy(swing=SWING, twist=0.4, scale=1.0) -> dict:
    """The canopy mesh in the world frame, as uplook._Scene places it."""
    mesh = dgb.canopy_mesh(DIMS, SHAPE, scale)
    R_wv, t_wv = uplook.vehicle_to_world()
    R_wc = R_wv @ rotation_from_rodrigues([swing[0], swing[1], 0.0]) @ rot_z(twist)
    o_w = R_wv @ np.array([0.0, 0.0, dgb.confluence_heights(DIMS, SHAPE)[1]]) + t_wv
    vent = R_wc @ np.array([0.0, 0.0, mesh.profile["vent_z"]]) + o_w
    return {"mesh": mesh, "vertices": mesh.vertices @ R_wc.T + o_w, "vent": vent, "axis": R_wc[:, 2].copy()}


def cast_points(canopy: dict, n_rays: int, rng) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Surface points hit by rays through random pixels of the canopy's image box:
    (points, unit ray directions, triangle of each hit)."""
    import open3d as o3d

    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(canopy["vertices"].astype(np.float32)),
                        o3d.core.Tensor(canopy["mesh"].triangles.astype(np.uint32)))
    uv = CAMERA.project(canopy["vertices"])
    rays = CAMERA.unproject(rng.uniform(uv.min(axis=0), uv.max(axis=0), (n_rays, 2)))
    origins = np.broadcast_to(CAMERA.center, rays.shape)
    hit = scene.cast_rays(o3d.core.Tensor(np.hstack([origins, rays]).astype(np.float32)))
    t = hit["t_hit"].numpy().astype(float)
    ok = np.isfinite(t)
    return CAMERA.center + rays[ok] * t[ok, None], rays[ok], hit["primitive_ids"].numpy()[ok].astype(np.int64)


def add_cloud_noise(X, rays, rng, outlier_fraction=0.03):
    """(noisy points, outlier mask): depth noise along the ray, lateral noise across it."""
    n = len(X)
    across = np.cross(rays, [0.0, 0.0, 1.0])
    across /= np.linalg.norm(across, axis=1, keepdims=True)
    across2 = np.cross(rays, across)
    depth = rng.normal(0.0, 0.5, n)
    outlier = rng.random(n) < outlier_fraction
    depth[outlier] = rng.choice([-1.0, 1.0], outlier.sum()) * rng.uniform(2.0, 10.0, outlier.sum())
    lateral = rng.normal(0.0, 0.01, (n, 2))
    return X + rays * depth[:, None] + across * lateral[:, :1] + across2 * lateral[:, 1:], outlier


def azimuth_deg(X, R, origin):
    local = (X - origin) @ R.T
    return np.degrees(np.arctan2(local[:, 1], local[:, 0])) % 360


@pytest.fixture(scope="module")
def canopy():
    c = place_canopy()
    c["R"], c["origin"] = canopy_frame(c["vent"], c["axis"])
    c["skirt"] = c["vertices"][c["mesh"].ring("skirt")]
    return c


def make_cloud(canopy, seed=0, gap_deg=GAP_DEG):
    rng = np.random.default_rng(seed)
    X, rays, tri = cast_points(canopy, 13000, rng)
    noisy, outlier = add_cloud_noise(X, rays, rng)
    az = azimuth_deg(X, canopy["R"], canopy["origin"])
    keep = ~((az > gap_deg[0]) & (az < gap_deg[1]))
    keep &= ~((az > THIN_DEG[0]) & (az < THIN_DEG[1])) | (rng.random(len(X)) < 0.3)
    on_band = canopy["mesh"].part[tri] == dgb.BAND
    return {"xyz": noisy[keep], "band": on_band[keep], "outlier": outlier[keep]}


@pytest.fixture(scope="module")
def cloud(canopy):
    return make_cloud(canopy)


@pytest.fixture(scope="module")
def contour(canopy, cloud):
    mask = select_skirt_points(cloud["xyz"], canopy["R"], canopy["origin"])
    return fit_skirt_contour(cloud["xyz"][mask], canopy["R"], canopy["origin"])


def distance_to_polyline_samples(points, samples):
    return np.linalg.norm(points[:, None, :] - samples[None, :, :], axis=-1).min(axis=1)


# ---- canopy frame -------------------------------------------------------------------------------
def test_canopy_frame_is_the_axis_at_the_vent(canopy):
    R, origin = canopy["R"], canopy["origin"]
    assert np.allclose(R @ R.T, np.eye(3), atol=1e-12) and np.linalg.det(R) > 0
    assert np.allclose(R[2], canopy["axis"]) and np.allclose(origin, canopy["vent"])
    assert R[0] @ [1.0, 0.0, 0.0] > 0.99 and abs(R[0] @ canopy["axis"]) < 1e-12   # world x, projected
    # the axis points away from the cameras whichever sign it is given with
    R_flipped, _ = canopy_frame(canopy["vent"], -canopy["axis"])
    assert np.allclose(R_flipped, R)
    # in it, the true skirt is a ring about the axis below the vent
    local = (canopy["skirt"] - origin) @ R.T
    assert np.ptp(local[:, 2]) < 0.01 and np.all(local[:, 2] < -6.0)


@pytest.mark.parametrize("vent, axis", [([0, 0, 50], [0, 0, 0]), ([0, 0, np.nan], [0, 0, 1]), ([0, 0], [0, 0, 1])])
def test_canopy_frame_rejects_bad_input(vent, axis):
    with pytest.raises(InputError):
        canopy_frame(vent, axis)


def test_frame_coordinates_reject_bad_frames_and_points(canopy):
    R, origin = canopy["R"], canopy["origin"]
    with pytest.raises(InputError, match="orthonormal"):
        profile_samples(canopy["skirt"], 2 * R, origin)
    with pytest.raises(InputError, match=r"\(n, 3\)"):
        select_skirt_points(canopy["skirt"][:, :2], R, origin)
    assert select_skirt_points(np.zeros((0, 3)), R, origin).shape == (0,)


# ---- skirt selection and contour ----------------------------------------------------------------
def test_selection_keeps_the_band_and_drops_the_disk(canopy, cloud):
    mask = select_skirt_points(cloud["xyz"], canopy["R"], canopy["origin"])
    inlier_band = cloud["band"] & ~cloud["outlier"]
    # measured (seed 0): 99.4 % of the selection on the band, 99.8 % of the band's inliers kept
    # (seeds 0-19: >= 99.3 %, >= 99.4 %); the band is only ~6 % of the cloud, and a plain radius
    # cut r >= 6.7 m keeps 96 % of it at 48 % purity: depth noise moves points across r
    assert cloud["band"].mean() < 0.08
    assert cloud["band"][mask].mean() > 0.97
    assert (mask & inlier_band).sum() / inlier_band.sum() > 0.9
    assert cloud["outlier"][mask].mean() < 0.02   # the depth outliers (3 % of the cloud) are mostly cut


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_contour_matches_the_true_skirt(canopy, seed):
    c = make_cloud(canopy, seed)
    mask = select_skirt_points(c["xyz"], canopy["R"], canopy["origin"])
    contour = fit_skirt_contour(c["xyz"][mask], canopy["R"], canopy["origin"])
    skirt_local = (canopy["skirt"] - canopy["origin"]) @ canopy["R"].T
    true_radius = np.hypot(skirt_local[:, 0], skirt_local[:, 1]).mean()
    distance = distance_to_polyline_samples(canopy["skirt"], contour.sample(3600))
    # measured over make_cloud seeds 0-19: mean distance 0.11-0.46 m,
    # diameter +0.03..+0.10 m, height +0.01..+0.46 m (here seeds 0-2: 0.17, 0.13, 0.25 m).
    # Bound: the band is 2.6 m tall but seen only ~5 deg off its own direction, so the rim's
    # inset edge (known to ~+-0.03 m: gore scallops +-0.035 m, quartile estimate from ~450
    # points) maps to ~+-0.35 m along the band; the plain mean of the rim points sits ~1.2 m up.
    assert distance.mean() < 0.5
    assert abs(contour.diameter_m - 2 * true_radius) < 0.12       # < 0.9 % of 13.55 m
    assert abs(contour.height_m - skirt_local[:, 2].mean()) < 0.5
    assert contour.n_harmonics == 4
    assert contour.n_points == mask.sum()
    assert 0.85 < contour.coverage < 0.92 and 39.0 < contour.max_gap_deg < 45.0
    assert 0.3 < contour.rms_m < 1.0   # the 0.5 m depth noise, mostly along z


def test_contour_reprojects_onto_the_true_skirt(canopy, contour):
    true_px = CAMERA.project(canopy["skirt"])
    px = distance_to_polyline_samples(true_px, contour.reproject(CAMERA, 3600))
    # measured (seeds 0-19): mean 0.73-1.09 px, max 1.7-2.9 px; the gore scallops alone are
    # ~2.3 px peak to peak, which a low-order contour cannot follow
    assert px.mean() < 1.5 and px.max() < 4.0
    assert np.allclose(contour.reproject(CAMERA, 8), CAMERA.project(contour.sample(8)))


def test_a_wide_gap_limits_the_harmonics(canopy):
    c = make_cloud(canopy, 0, gap_deg=(90.0, 175.0))
    mask = select_skirt_points(c["xyz"], canopy["R"], canopy["origin"])
    contour = fit_skirt_contour(c["xyz"][mask], canopy["R"], canopy["origin"], n_harmonics=6)
    assert 85.0 < contour.max_gap_deg < 90.0 and contour.n_harmonics == 2   # floor(180 / gap)
    # measured: max 2.4 px; 6 harmonics across this gap would ring to 10-14 px (4 m) inside it
    px = distance_to_polyline_samples(CAMERA.project(canopy["skirt"]), contour.reproject(CAMERA, 3600))
    assert px.max() < 4.0


def test_fit_refuses_too_few_points_or_too_little_azimuth(canopy, cloud):
    R, origin = canopy["R"], canopy["origin"]
    pts = cloud["xyz"][select_skirt_points(cloud["xyz"], R, origin)]
    with pytest.raises(InputError, match=r"only 10 skirt points.*at least 30"):
        fit_skirt_contour(pts[:10], R, origin)
    az = azimuth_deg(pts, R, origin)
    with pytest.raises(InputError, match=r"cover only 2\d% of the azimuth.*largest gap 2\d\d deg"):
        fit_skirt_contour(pts[az < 100], R, origin)
    with pytest.raises(InputError, match="not finite"):
        fit_skirt_contour(np.vstack([pts, [[np.nan, 0.0, 0.0]]]), R, origin)
    with pytest.raises(InputError, match="n_harmonics"):
        fit_skirt_contour(pts, R, origin, n_harmonics=-1)


# ---- canopy profile -------------------------------------------------------------------------------
def write_csv(path, text):
    path.write_text(text)
    return path


def test_profile_of_the_true_surface_follows_the_meridian(canopy, tmp_path):
    X, _, _ = cast_points(canopy, 20000, np.random.default_rng(5))
    prof = canopy["mesh"].profile
    disk_r, disk_z = prof["disk"]["r"], prof["disk"]["z"] - prof["vent_z"]
    ref = write_csv(tmp_path / "meridian.csv", "r,z\n" + "".join(f"{a:.6f},{b:.6f}\n" for a, b in zip(disk_r, disk_z)))
    ref_r, ref_z = read_reference_profile(ref)
    assert np.allclose(ref_r, disk_r, atol=1e-6)
    r_edges, z_edges = np.arange(0.0, 7.26, 0.25), np.arange(-7.0, 0.51, 0.1)
    pdf = profile_pdf(*profile_samples(X, canopy["R"], canopy["origin"]), r_edges, z_edges)
    filled = pdf.counts > 0
    assert np.allclose(pdf.probability[filled].sum(axis=1), 1.0) and np.all(pdf.probability[~filled] == 0)
    # the disk, away from the vent hole and the band (nearly vertical at r 6.73-6.91 m)
    disk = (pdf.r_centres > 1.0) & (pdf.r_centres < 6.5)
    on_disk = (ref_r > 0.9) & (ref_r < 6.6)
    result = compare_profile(pdf, ref_r[on_disk], ref_z[on_disk])
    assert np.array_equal(result["compared"], disk)
    # measured: median - meridian 0.007-0.053 m, growing with r: the gore bulges lift the cloth
    # off the radials' meridian by up to 0.08 m
    assert np.nanmax(np.abs(result["difference_m"][disk])) < 0.1        # one z bin
    assert np.nanmax(np.abs(pdf.mode_z[disk] - result["reference_z_m"][disk])) < 0.15
    # the paper's frame (rig axes, about the vent) smears the ~3 deg tilted canopy over z: the
    # medians hardly move (the smear is symmetric) but each r bin's PDF spreads out
    # (measured: mean peak probability 0.75 in the canopy frame, 0.3 in the rig frame)
    R_rig = uplook.aspire_rig(1280, 800, seed=0).rig_frame()[0]
    rig = profile_pdf(*profile_samples(X, R_rig, canopy["origin"]), r_edges, z_edges)
    assert pdf.probability[disk].max(axis=1).mean() > 2 * rig.probability[disk].max(axis=1).mean()


def test_profile_pdf_normalizes_each_r_bin_and_takes_its_median():
    r = np.array([0.1, 0.2, 0.3, 0.4, 1.5, 1.6, 9.0, np.nan])
    z = np.array([0.05, 0.15, 0.15, 0.95, 0.45, 0.55, 0.5, 0.5])
    pdf = profile_pdf(r, z, [0.0, 1.0, 2.0, 3.0], np.linspace(0.0, 1.0, 11))
    assert pdf.counts.tolist() == [4, 2, 0]
    assert np.allclose(pdf.probability[0, [0, 1, 9]], [0.25, 0.5, 0.25]) and np.allclose(pdf.probability[0].sum(), 1)
    assert np.allclose(pdf.median_z[:2], [0.15, 0.5]) and np.isnan(pdf.median_z[2])
    assert np.isclose(pdf.mode_z[0], 0.15) and np.isnan(pdf.mode_z[2])
    with pytest.raises(InputError, match="r_edges"):
        profile_pdf(r, z, [1.0, 1.0], [0.0, 1.0])


@pytest.mark.parametrize("text, message", [
    ("", r"line 1: expected the header r,z"),
    ("radius,z\n0,1\n", r"line 1: expected the header r,z"),
    ("r,z\n0,0\n1,x\n", r"line 3: '1,x' is not two numbers"),
    ("r,z\n0,0\n1,2,3\n", r"line 3: expected 2 values"),
    ("r,z\n-0.5,0\n1,0\n", r"line 2: r = -0.5 is negative"),
    ("r,z\n0,0\n\n2,0\n1,0\n", r"line 5: r = 1.0 does not increase \(previous r = 2.0 on line 4\)"),
    ("r,z\n0,0\n", r"1 data rows, at least 2"),
])
def test_read_reference_profile_names_the_bad_line(tmp_path, text, message):
    path = write_csv(tmp_path / "ref.csv", text)
    with pytest.raises(InputError, match=message) as err:
        read_reference_profile(path)
    assert str(path) in str(err.value)


def test_compare_profile_needs_overlap():
    pdf = profile_pdf([0.5, 0.6], [1.0, 1.1], [0.0, 1.0], [0.0, 2.0])
    with pytest.raises(InputError, match="no r bin holds both"):
        compare_profile(pdf, [3.0, 4.0], [0.0, 0.0])
    result = compare_profile(pdf, [0.0, 1.0], [1.0, 1.0])
    assert result["n_bins"] == 1 and np.isclose(result["mean_m"], 0.05) and np.isclose(result["shape_rms_m"], 0.0)


def test_reference_profile_from_an_fea_mesh_is_the_disk_meridian(tmp_path):
    """The DGB canopy written as an FEA mesh (Abaqus .inp, millimetres) gives back its disk
    meridian about the mesh's z axis with z = 0 at the vent."""
    import meshio

    from chutescope.core.products.canopy_profile import reference_profile_from_mesh

    dims, shape = dgb.DGBDimensions(), dgb.InflatedShape()
    mesh = dgb.canopy_mesh(dims, shape)
    path = tmp_path / "canopy.inp"
    meshio.write(path, meshio.Mesh(mesh.vertices * 1000.0, [("triangle", mesh.triangles)]))
    r, z = reference_profile_from_mesh(path, units="mm")
    prof = dgb.meridian(dims, shape)
    disk_r, disk_z = prof["disk"]["r"], prof["disk"]["z"] - prof["vent_z"]
    inside = (r > disk_r.min()) & (r < disk_r.max())
    dz = z[inside] - np.interp(r[inside], disk_r, disk_z)
    assert inside.sum() > 50
    assert np.all(np.diff(r) > 0)
    # the median over azimuths crosses the gores between seams (the meridian) and their bulge
    assert np.abs(dz).max() < 0.1, np.abs(dz).max()
