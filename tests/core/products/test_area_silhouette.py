"""core/products/area_silhouette.py on images whose outline is known exactly: a flat disk facing a
pinhole camera, drawn with 8x8 supersampling (so its edge is where the disk is), with and
without a dark line crossing the edge the way suspension lines do."""
import numpy as np
import pytest

from chutescope.core.products.area_silhouette import cloud_scaled_series, outline_radii, silhouette_area
from chutescope.core.geometry.camera import Camera

W, H, F = 1280, 800, 1000.0
SKY, CANOPY = 0.84, 0.25
DEPTH, RADIUS = 48.0, 7.0


def _camera():
    return Camera("cam", W, H, [[F, 0, (W - 1) / 2], [0, F, (H - 1) / 2], [0, 0, 1]])


def _disk_image(centre, r_px, line_angle_deg=None, line_width_px=2.0, ss=8):
    """Coverage-weighted image: sky SKY, disk CANOPY; an optional dark line from the centre
    out past the edge to the image border."""
    ys, xs = np.mgrid[0:H * ss, 0:W * ss]
    x = (xs + 0.5) / ss - 0.5 - centre[0]
    y = (ys + 0.5) / ss - 0.5 - centre[1]
    dark = x * x + y * y <= r_px * r_px
    if line_angle_deg is not None:
        a = np.radians(line_angle_deg)
        along = x * np.cos(a) + y * np.sin(a)
        across = -x * np.sin(a) + y * np.cos(a)
        dark |= (np.abs(across) <= line_width_px / 2) & (along > 0)
    cover = dark.reshape(H, ss, W, ss).mean(axis=(1, 3))
    return SKY + (CANOPY - SKY) * cover


@pytest.fixture(scope="module")
def disk():
    centre = np.array([(W - 1) / 2 + 13.3, (H - 1) / 2 - 7.6])
    r_px = F * RADIUS / DEPTH
    return centre, r_px, _disk_image(centre, r_px), _disk_image(centre, r_px, line_angle_deg=37.0)


def test_outline_of_a_disk_is_found_to_a_few_hundredths_of_a_pixel(disk):
    centre, r_px, image, _ = disk
    theta, r, ok = outline_radii(image, centre, r_px * 0.97)    # a first guess 3 % inside
    assert ok.mean() > 0.99
    err = r[ok] - r_px
    assert abs(np.median(err)) < 0.02 and np.percentile(np.abs(err), 99) < 0.06, (np.median(err), err.max())


def test_a_line_crossing_the_edge_loses_its_rays_not_the_radius(disk):
    centre, r_px, _, crossed = disk
    theta, r, ok = outline_radii(crossed, centre, r_px)
    off_line = np.abs(np.angle(np.exp(1j * (theta - np.radians(37.0)))))
    on = off_line < np.arctan(1.0 / r_px)              # rays through the 2 px line at the edge
    near = off_line < np.radians(1.0)
    assert on.any() and not ok[on].any()
    assert np.all(np.abs(r[near & ok] - r_px) < 0.2)  # beside it: the line's blurred flank only
    assert ok[~near].mean() > 0.99
    assert abs(np.median(r[ok]) - r_px) < 0.02


def test_silhouette_area_of_a_disk_from_noisy_rim_depths(disk):
    centre, r_px, _, crossed = disk
    cam = _camera()
    rng = np.random.default_rng(3)
    # the disk's points in the projection frame (= camera frame here): 2000 points (~120 at the rim,
    # as a 1280x800 pairwise cloud has), depth noise 0.3 m
    c_xy = (centre - cam.K[:2, 2]) / F * DEPTH
    rho = RADIUS * np.sqrt(rng.uniform(0, 1, 2000))
    phi = rng.uniform(-np.pi, np.pi, 2000)
    P = np.c_[c_xy[0] + rho * np.cos(phi), c_xy[1] + rho * np.sin(phi), DEPTH + rng.normal(0, 0.3, 2000)]
    s = silhouette_area(crossed, cam, P, np.eye(3), np.zeros(3))
    assert s.status == "ok" and s.rim_points >= 12
    assert s.area_m2 == pytest.approx(np.pi * RADIUS ** 2, rel=3e-3)
    assert s.rim_depth_m == pytest.approx(DEPTH, abs=0.1)


def test_a_canopy_cut_by_the_image_border_gives_no_silhouette_and_says_why():
    cam = _camera()
    centre = np.array([40.0, 400.0])                   # most of the disk outside the image
    image = _disk_image(centre, 300.0, ss=2)
    rng = np.random.default_rng(0)
    rho, phi = 300.0 * np.sqrt(rng.uniform(0, 1, 300)), rng.uniform(-np.pi, np.pi, 300)
    uv = np.c_[centre[0] + rho * np.cos(phi), centre[1] + rho * np.sin(phi)]
    P = np.c_[(uv - cam.K[:2, 2]) / F * DEPTH, np.full(300, DEPTH)]
    s = silhouette_area(image, cam, P, np.eye(3), np.zeros(3))
    assert not np.isfinite(s.area_m2) and "rays" in s.status and "border" in s.status


def test_the_scaled_series_takes_the_level_from_the_cloud_and_the_detail_from_the_silhouette():
    t = np.arange(40) * 0.004
    truth = 150 + 3 * np.sin(2 * np.pi * 2.5 * t)
    silhouette = truth * 0.987                          # a steady shortfall, no frame noise
    cloud = truth * (1 + np.random.default_rng(1).normal(0, 0.01, len(t)))
    silhouette[5] = np.nan                              # a frame set without a silhouette
    cloud[9] = np.nan                                   # ... and one without a cloud area
    fused = cloud_scaled_series(t, silhouette, cloud, window_s=0.1)
    assert np.isnan(fused[5]) and np.isfinite(fused[9])
    fin = np.isfinite(fused)
    err = fused[fin] / truth[fin] - 1
    assert np.abs(err).max() < 0.006 and np.std(cloud[np.isfinite(cloud)] / truth[np.isfinite(cloud)] - 1) > 0.007
