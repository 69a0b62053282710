"""Canopy velocity (paper 001, Sec. V.C): KLT on images of a known plane motion, CPD on
samples of two consecutive true canopy surfaces, vent velocity and its subtraction, the
synthetic surface truth itself, and the refusals of bad input.

Images for KLT are rendered from an analytic texture (a sum of sinusoids) on a plane at a
known depth, image b with the plane moved by a known distance: exact at every sub-pixel
position. (cv2.warpAffine of a noise image is not: its bicubic interpolation misplaces
textured content by up to 0.03 px, 8 % of a 0.37 px shift.)
"""
import tomllib

import numpy as np
import open3d as o3d
import pytest

from chutescope.core.geometry.camera import Camera
from chutescope.core.products.canopy_velocity import KLT_REJECTIONS, VelocityField, cpd_velocity, klt_velocity, vent_velocity
from chutescope.core.errors import InputError
from chutescope.core.geometry.rig_io import load_rig
from chutescope.core.geometry.rotation import rotation_from_rodrigues
from chutescope.core.synth import dgb_canopy as dgb
from chutescope.core.synth.surface_truth import (surface_point_seen, true_rigid_velocity, true_surface_velocity,
                                                 true_vent_velocity)
from chutescope.core.synth.uplook import make_uplook_take

FPS = 250.0
DT = 1 / FPS
W, H = 320, 240


# ---- fixtures and helpers -------------------------------------------------------------------------
@pytest.fixture(scope="module")
def take(tmp_path_factory):
    """A tiny synthetic take: only its truth (meshes, vent, motion) is used."""
    root = tmp_path_factory.mktemp("velocity") / "take"
    make_uplook_take(root, width=64, height=40, n_frames=3, fps=FPS, seed=0, drops_per_camera=0, flat_cards=1)
    return root


def texture(rng, n=60):
    """T(x, y) on the plane (metres), 0..1: random sinusoids of 0.6-8 m wavelength, log-uniform
    (6-80 px in these cameras: above the Nyquist limit of the point-sampled images, and of the
    KLT pyramid's coarsest level, 1/8 of the resolution)."""
    wavelength = np.exp(rng.uniform(np.log(0.6), np.log(8.0), n))
    angle = rng.uniform(0, 2 * np.pi, n)
    k = (2 * np.pi / wavelength)[:, None] * np.stack([np.cos(angle), np.sin(angle)], 1)
    phase = rng.uniform(0, 2 * np.pi, n)

    def value(xy):
        unit = np.cos(xy @ k.T + phase).sum(axis=-1) / np.sqrt(n / 2)   # zero mean, unit variance
        return np.clip(0.5 + 0.12 * unit, 0.0, 1.0)
    return value


def render(cam, depth, shift_cam, tex):
    """Image of the plane z_cam = depth textured with tex, moved by shift_cam (camera x, y)."""
    u, v = np.meshgrid(np.arange(cam.width, dtype=float), np.arange(cam.height, dtype=float))
    X = cam.world_to_camera(cam.unproject(np.stack([u, v], -1), depth=np.full(u.shape, depth)))
    return tex(X[..., :2] - shift_cam)


def plane_points(cam, depth, rng, n, margin=25):
    uv = rng.uniform([margin, margin], [cam.width - 1 - margin, cam.height - 1 - margin], (n, 2))
    return cam.unproject(uv, depth=np.full(n, depth)), uv


def pinhole(**changes):
    return Camera("cam", W, H, [[400.0, 0, 159.5], [0, 400.0, 119.5], [0, 0, 1]], **changes)


def sample_surface(vertices, triangles, n, rng):
    """n area-uniform fabric points as (triangle ids, barycentric uv in open3d's convention)."""
    v0, v1, v2 = (vertices[triangles[:, i]] for i in range(3))
    area = np.linalg.norm(np.cross(v1 - v0, v2 - v0), axis=1)
    tri = rng.choice(len(triangles), n, p=area / area.sum())
    uv = rng.random((n, 2))
    outside = uv.sum(axis=1) > 1              # fold the unit square onto the triangle
    uv[outside] = 1 - uv[outside]
    return tri, uv


def at(vertices, triangles, tri, uv):
    c = triangles[tri]
    return (1 - uv.sum(1))[:, None] * vertices[c[:, 0]] + uv[:, :1] * vertices[c[:, 1]] + uv[:, 1:] * vertices[c[:, 2]]


def mesh(take, slot):
    m = o3d.io.read_triangle_mesh(str(take / "truth" / "canopy" / f"{slot:06d}.ply"))
    return np.asarray(m.vertices), np.asarray(m.triangles)


def in_plane_rms(v, R):
    return float(np.sqrt(np.mean(np.sum((v @ R[:2].T) ** 2, axis=1))))


# ---- KLT ------------------------------------------------------------------------------------------
def test_klt_pinhole_matches_the_papers_rescaling_for_12bit_and_float_images():
    rng = np.random.default_rng(1)
    cam, depth = pinhole(), 40.0
    tex = texture(rng)
    move = np.array([0.05, -0.03])                    # m in one frame: (0.5, -0.3) px
    a, b = render(cam, depth, 0.0, tex), render(cam, depth, move, tex)
    pts, _ = plane_points(cam, depth, rng, 300)
    v_px = move * cam.fx / depth                       # the image motion, px per frame
    expected = np.array([*(v_px * depth / cam.fx * FPS), 0.0])   # Eq. (1): v_px Z / f * frame_rate
    for img_a, img_b in ((np.round(a * 4095).astype(np.uint16), np.round(b * 4095).astype(np.uint16)),
                         (a.astype(np.float32), b.astype(np.float32))):
        vf = klt_velocity(img_a, img_b, pts, cam, DT)
        assert vf.valid.all() and vf.method == "klt"
        err_px = (vf.velocity - expected) * DT * cam.fx / depth   # 1 px per frame is 25 m/s here
        assert np.abs(err_px.mean(axis=0)).max() < 0.003
        assert np.sqrt(np.mean(np.sum(err_px ** 2, 1))) < 0.03
        assert np.allclose(vf.velocity @ cam.optical_axis, 0.0, atol=1e-9)
        assert vf.stats["median_pixel_step_px"] == pytest.approx(np.hypot(0.5, 0.3), abs=0.01)


def test_klt_through_lens_distortion_and_a_posed_camera():
    """The metric motion comes back through distortion and an arbitrary pose; the paper's
    plain rescaling by Z/f would be several per cent off near the image corners."""
    rng = np.random.default_rng(2)
    R = rotation_from_rodrigues([0.2, -0.1, 0.3])
    cam = pinhole(dist=[-0.12, 0.03, 0.0, 0.0, 0.0], R=R, t=np.array([0.3, -0.2, 1.0]))
    depth, move = 30.0, np.array([-0.04, 0.025])
    tex = texture(rng)
    a, b = render(cam, depth, 0.0, tex), render(cam, depth, move, tex)
    pts, uv = plane_points(cam, depth, rng, 400)
    vf = klt_velocity(a, b, pts, cam, DT)
    expected = R.T @ np.array([*move, 0.0]) * FPS              # world frame
    px_per_m_s = DT * cam.fx / depth                             # 1 px per frame is 18.75 m/s here
    err = np.linalg.norm(vf.velocity[vf.valid] - expected, axis=1)
    assert vf.valid.mean() > 0.98
    assert np.sqrt(np.mean(err ** 2)) * px_per_m_s < 0.03 and err.max() * px_per_m_s < 0.1
    # the naive rescaling of the distorted pixel motion, in the corners
    uv_b = cam.project(pts + expected * DT)
    naive = (uv_b - uv) * depth / cam.fx * FPS
    corner = np.hypot(uv[:, 0] - cam.cx, uv[:, 1] - cam.cy) > 150
    naive_err = np.linalg.norm(naive - move * FPS, axis=1)[corner]
    assert np.median(naive_err) > 0.02 * np.linalg.norm(expected)
    assert np.median(naive_err) > 2 * np.median(err[corner[vf.valid]])


def test_klt_rejections_are_counted_by_reason():
    rng = np.random.default_rng(3)
    cam, depth = pinhole(), 40.0
    tex, other = texture(rng), texture(np.random.default_rng(99))
    a = render(cam, depth, 0.0, tex)
    b = render(cam, depth, np.array([0.04, 0.0]), tex)
    b[:, 200:] = render(cam, depth, 0.0, other)[:, 200:]      # something else covers the right side in b
    pts, uv = plane_points(cam, depth, rng, 200)
    behind = cam.center + np.array([[0.0, 0.0, -5.0], [1.0, 1.0, -2.0]])
    outside = cam.unproject(np.array([[-30.0, 50.0], [W + 40.0, 100.0], [50.0, H + 10.0]]), depth=np.full(3, depth))
    vf = klt_velocity(a, b, np.concatenate([pts, behind, outside]), cam, DT)
    rej = vf.stats["rejected"]
    assert set(rej) == set(KLT_REJECTIONS)
    assert rej["behind_camera"] == 2 and rej["outside_image"] == 3
    assert sum(rej.values()) == len(vf) - vf.valid.sum() == len(vf) - vf.stats["n_valid"]
    covered = uv[:, 0] > 200 + 15                              # the whole window sees the other texture
    assert (~vf.valid[:200][covered]).mean() > 0.8
    assert rej["forward_backward"] + rej["not_tracked"] >= 0.8 * covered.sum()
    clear = uv[:, 0] < 200 - 15
    assert vf.valid[:200][clear].all()
    assert np.isnan(vf.velocity[~vf.valid]).all()


def test_klt_refuses_bad_input():
    cam = pinhole()
    img = np.zeros((H, W), np.float32) + 0.5
    pts = np.array([[0.0, 0.0, 40.0]])
    with pytest.raises(InputError, match="dt_s"):
        klt_velocity(img, img, pts, cam, 0.0)
    with pytest.raises(InputError, match="dt_s"):
        klt_velocity(img, img, pts, cam, -DT)
    with pytest.raises(InputError, match="empty"):
        klt_velocity(img, img, np.zeros((0, 3)), cam, DT)
    with pytest.raises(InputError, match=r"shape \(4, 2\)"):
        klt_velocity(img, img, np.zeros((4, 2)), cam, DT)
    with pytest.raises(InputError, match="images are"):
        klt_velocity(img, img[:, :-1], pts, cam, DT)
    with pytest.raises(InputError, match="images are"):
        klt_velocity(img[:-1], img[:-1], pts, cam, DT)


# ---- CPD on two consecutive true surfaces ------------------------------------------------------------
def _consecutive_clouds(take, n, overlap, noise, rng):
    """Cloud a: n fabric points of slot 0; cloud b: the same fabric points at slot 1 (features
    re-detected) except a different (1 - overlap) share on each side, both with noise."""
    va, tri = mesh(take, 0)
    vb, _ = mesh(take, 1)
    t, uv = sample_surface(va, tri, n, rng)
    a, b = at(va, tri, t, uv), at(vb, tri, t, uv)
    keep_a, keep_b = rng.random(n) < overlap, rng.random(n) < overlap
    return (a[keep_a] + rng.normal(0, noise, (keep_a.sum(), 3)), b[keep_b] + rng.normal(0, noise, (keep_b.sum(), 3)),
            a[keep_a])


@pytest.mark.parametrize("dims, tolerance", [(2, 0.08), (3, 0.08)])
def test_cpd_velocity_of_the_true_canopy_motion(take, dims, tolerance):
    rng = np.random.default_rng(4)
    rig = load_rig(take / "truth" / "cameras_true.toml")
    R = rig.rig_frame()[0]
    a, b, a_clean = _consecutive_clouds(take, 700, 0.85, 0.003, rng)
    vf = cpd_velocity(a, b, DT, plane_R=R, dims=dims, max_points=2000)
    assert vf.method == f"cpd{dims}d" and vf.valid.all() and len(vf) == len(a)
    truth, dist = true_surface_velocity(take, 0, a_clean)
    assert dist.max() < 1e-4
    err = in_plane_rms(vf.velocity - truth, R)
    speed = in_plane_rms(truth, R)
    assert speed > 5.0                                  # the swing of this seed: ~10 m/s
    assert err < tolerance * speed, (err, speed)
    if dims == 2:
        assert np.allclose(vf.velocity @ R[2], 0.0, atol=1e-9)


def test_cpd_subsamples_deterministically(take):
    rng = np.random.default_rng(5)
    a, b, _ = _consecutive_clouds(take, 900, 0.9, 0.003, rng)
    one = cpd_velocity(a, b, DT, max_points=300, max_target_points=600)
    two = cpd_velocity(a, b, DT, max_points=300, max_target_points=600)
    assert len(one) == 300 and one.stats["n_target"] == 600
    assert np.array_equal(one.positions, two.positions) and np.array_equal(one.velocity, two.velocity)
    assert all(any(np.array_equal(p, q) for q in a) for p in one.positions[:5])


def test_rigid_translation_minus_the_vent_velocity_leaves_nothing(take):
    """A solid-body translation seen by CPD, and the same motion in a vent track: subtracting
    the vent velocity (at the pair's mid-time) leaves near-zero motion, as in the paper's Fig. 13."""
    rng = np.random.default_rng(6)
    va, tri = mesh(take, 0)
    t, uv = sample_surface(va, tri, 600, rng)
    a = at(va, tri, t, uv)
    velocity = np.array([3.0, -2.0, 0.4])
    b = a + velocity * DT + rng.normal(0, 0.001, a.shape)
    times = np.arange(-3, 5) * DT
    vent_track = np.array([1.0, 2.0, 50.0]) + times[:, None] * velocity
    vent_track[5] = np.nan                               # a rejected vent frame is skipped
    v_vent = vent_velocity(times, vent_track, DT / 2)
    assert np.allclose(v_vent, velocity, atol=1e-9)
    for dims in (2, 3):
        vf = cpd_velocity(a, b, DT, dims=dims)
        raw = np.linalg.norm(vf.velocity, axis=1)
        rel = vf.subtract(v_vent)
        residual = np.linalg.norm(rel.velocity, axis=1)
        assert np.median(raw) > 3.0
        assert np.sqrt(np.mean(residual ** 2)) < 0.05 * np.linalg.norm(velocity[:dims]), dims
        assert rel.stats["subtracted_m_s"] == pytest.approx(list(velocity[:2]) + [0.0] if dims == 2 else list(velocity))


def test_cpd_refuses_bad_input():
    a = np.random.default_rng(0).normal(size=(50, 3))
    with pytest.raises(InputError, match="cloud a .* empty"):
        cpd_velocity(np.zeros((0, 3)), a, DT)
    with pytest.raises(InputError, match="cloud b .* empty"):
        cpd_velocity(a, np.zeros((0, 3)), DT)
    with pytest.raises(InputError, match=r"cloud b .* shape \(50, 2\)"):
        cpd_velocity(a, a[:, :2], DT)
    with pytest.raises(InputError, match="dt_s"):
        cpd_velocity(a, a, 0)
    with pytest.raises(InputError, match="dims"):
        cpd_velocity(a, a, DT, dims=4)
    with pytest.raises(InputError, match="plane_R"):
        cpd_velocity(a, a, DT, plane_R=np.diag([1.0, 2.0, 1.0]))
    with pytest.raises(InputError, match="non-finite"):
        cpd_velocity(np.vstack([a, [np.nan, 0, 0]]), a, DT)


# ---- vent velocity and the field's arithmetic -----------------------------------------------------
def test_vent_velocity_of_a_quadratic_track_with_gaps():
    times = np.array([0.0, 1, 2, 3, 5, 6, 7, 8, 9]) * DT     # slot 4 dropped
    accel, v0 = np.array([40.0, -10.0, 2.0]), np.array([5.0, 1.0, -0.5])
    xyz = np.array([1.0, 2.0, 48.0]) + v0 * times[:, None] + 0.5 * accel * times[:, None] ** 2
    xyz[2] = np.nan
    t = np.array([1.5, 4.0, 5.5]) * DT
    v = vent_velocity(times, xyz, t)
    assert v.shape == (3, 3)
    assert np.allclose(v, v0 + accel * t[:, None], atol=1e-6)
    assert vent_velocity(times, xyz, 6 * DT).shape == (3,)
    outside = vent_velocity(times, xyz, np.array([-DT, 9.5 * DT]))
    assert np.isnan(outside).all()
    with pytest.raises(InputError, match="do not match"):
        vent_velocity(times[:-1], xyz, 0.0)
    with pytest.raises(InputError, match="usable samples"):
        vent_velocity(times[:2], xyz[:2], 0.0)


def test_velocity_field_subtract_and_summary():
    n = np.array([0.0, 0.0, 1.0])
    v = np.array([[1.0, 0, 0], [0, 2.0, 0], [3.0, 0, 0], [np.nan, np.nan, np.nan]])
    vf = VelocityField(positions=np.zeros((4, 3)), velocity=v, valid=np.array([1, 1, 1, 0], bool),
                       method="cpd2d", plane_normal=n)
    s = vf.summary()
    assert s["n"] == 4 and s["n_valid"] == 3
    assert s["median_speed_m_s"] == pytest.approx(2.0)
    assert s["p95_speed_m_s"] == pytest.approx(np.percentile([1, 2, 3], 95))
    assert s["mean_velocity_m_s"] == pytest.approx([4 / 3, 2 / 3, 0.0])
    rel = vf.subtract(np.array([1.0, 0.0, 7.0]))          # the normal part is not measured: not taken off
    assert np.allclose(rel.velocity[:3], [[0, 0, 0], [-1, 2, 0], [2, 0, 0]])
    assert np.isnan(rel.velocity[3]).all()
    assert np.array_equal(vf.velocity[:3], v[:3])          # the original is unchanged
    with pytest.raises(InputError, match="shape"):
        vf.subtract(np.zeros(2))
    with pytest.raises(InputError, match="not finite"):
        vf.subtract(np.array([np.nan, 0, 0]))


# ---- the surface truth ---------------------------------------------------------------------------
def test_surface_truth_follows_the_fabric(take):
    va, tri = mesh(take, 0)
    vb, _ = mesh(take, 1)
    rng = np.random.default_rng(7)
    t, uv = sample_surface(va, tri, 400, rng)
    on = at(va, tri, t, uv)
    v, dist = true_surface_velocity(take, 0, on)
    assert dist.max() < 1e-4
    assert np.abs(v - (at(vb, tri, t, uv) - on) / DT).max() < 2e-3     # m/s: the same fabric point
    # points off the surface: the nearest fabric point's motion, and how far off they are
    normal = np.cross(va[tri[t, 1]] - va[tri[t, 0]], va[tri[t, 2]] - va[tri[t, 0]])
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    v_off, d_off = true_surface_velocity(take, 0, on + 0.02 * normal)
    assert np.median(np.abs(d_off - 0.02)) < 1e-4
    assert np.median(np.linalg.norm(v_off - v, axis=1)) < 0.01
    v2, _ = true_surface_velocity(take, 0, on, dt_frames=2)
    assert np.all(np.isfinite(v2))
    with pytest.raises(InputError, match="slot 3"):
        true_surface_velocity(take, 1, on, dt_frames=2)
    with pytest.raises(InputError, match="dt_frames"):
        true_surface_velocity(take, 0, on, dt_frames=0)


def test_surface_point_seen_lies_on_the_camera_ray(take):
    cam = load_rig(take / "truth" / "cameras_true.toml")["cam1"]
    va, tri = mesh(take, 0)
    uv = cam.project(va[tri[::300]].mean(axis=1))     # pixels where the canopy is
    seen = surface_point_seen(take, 0, cam, np.vstack([uv, [[0.0, 0.0]]]))
    assert np.isnan(seen[-1]).all()                   # the image corner sees sky
    seen = seen[:-1]
    assert np.all(np.isfinite(seen))
    assert np.abs(cam.project(seen) - uv).max() < 1e-3
    _, dist = true_surface_velocity(take, 0, seen)
    assert dist.max() < 1e-3


def test_vent_and_rigid_truth(take):
    """The vent centre (centroid of the vent-edge radial points) moves as those fabric points
    do; the solid-body part leaves the breathing only (along the canopy axis at the vent);
    subtracting the vent velocity from the swing leaves ~nothing at the vent, not at the skirt."""
    va, _ = mesh(take, 0)
    canopy = dgb.canopy_mesh(dgb.DGBDimensions(), dgb.InflatedShape())
    vent_ring = va[canopy.ring("vent")[::dgb.InflatedShape().n_across]]
    skirt_ring = va[canopy.ring("skirt")]
    v_vent = true_vent_velocity(take, 0)
    v_ring, _ = true_surface_velocity(take, 0, vent_ring)
    assert np.allclose(v_ring.mean(axis=0), v_vent, atol=2e-3)
    vent_centre = vent_ring.mean(axis=0)
    rigid_vent = true_rigid_velocity(take, 0, vent_centre[None])[0]
    confluence = tomllib.loads((take / "truth" / "truth.toml").read_text())["parachute"]["confluence_world"]
    axis = vent_centre - np.asarray(confluence)
    axis /= np.linalg.norm(axis)
    breathing = v_vent - rigid_vent
    assert np.linalg.norm(np.cross(breathing, axis)) < 0.01 * np.linalg.norm(v_vent)
    swing_of_vent = true_rigid_velocity(take, 0, vent_centre[None], twist=False)[0]
    swing_vent = true_rigid_velocity(take, 0, vent_ring, twist=False) - swing_of_vent
    swing_skirt = true_rigid_velocity(take, 0, skirt_ring, twist=False) - swing_of_vent
    speed = np.linalg.norm(swing_of_vent)
    assert np.linalg.norm(swing_vent, axis=1).max() < 0.04 * speed
    assert np.linalg.norm(swing_skirt, axis=1).mean() > 5 * np.linalg.norm(swing_vent, axis=1).mean()
