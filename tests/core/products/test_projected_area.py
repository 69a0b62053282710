"""Projected area from a cloud (core/products/projected_area.py) on clouds with a known outline: a flat
disk facing the ASPIRE rig at the canopy's range, its rim densely sampled as the band is, each
point displaced by noise drawn from its own triangulation covariance (what the rig's geometry
and the matching noise give), plus the false matches that the reconstruction leaves at the
skirt edge: two-view points metres behind the canopy, on their pair's ray (4-7 m: the
pairwise depth noise of this rig at 46 m is ~1 m, and the real ones reach 9 m)."""
import math

import numpy as np
import pytest

from chutescope.core.reconstruction.cloud_accuracy import point_covariances
from chutescope.core.reconstruction.cloud_store import Cloud, FrameClouds
from chutescope.core.products.projected_area import projected_area, shoelace_sigma
from chutescope.core.synth.uplook import aspire_rig

RADIUS_M = 7.0
DEPTH_M = 46.0
SIGMA_PX = 0.25
PAIRS = ((0, 1), (0, 2), (1, 2))


@pytest.fixture(scope="module")
def rig():
    return aspire_rig(1280, 800)


def _disk_cloud(rig, seed, *, n_inside=1200, n_rim=900, n_false=0, sigma_px=SIGMA_PX):
    """(FrameClouds, true area): pairwise points of a disk normal to the rig axis."""
    rng = np.random.default_rng(seed)
    R, o = rig.rig_frame()
    r = np.r_[RADIUS_M * np.sqrt(rng.random(n_inside)), np.full(n_rim, RADIUS_M)]
    th = rng.uniform(0, 2 * np.pi, len(r))
    local = np.stack([r * np.cos(th), r * np.sin(th), np.full(len(r), DEPTH_M)], axis=1)
    X = local @ R + o
    pair = rng.integers(0, 3, len(X))
    seen = np.zeros((len(X), 3), bool)
    for i, (a, b) in enumerate(PAIRS):
        seen[pair == i, a] = seen[pair == i, b] = True
    C = point_covariances(X, seen, rig, sigma_px)
    X = X + np.einsum("nij,nj->ni", np.linalg.cholesky(C), rng.standard_normal(X.shape))
    if n_false:
        # false matches at the rim: 4-7 m behind, along the ray from their pair's midpoint
        idx = rng.choice(np.flatnonzero(r == RADIUS_M), n_false, replace=False)
        centres = np.array([c.center for c in rig])
        mid = (seen[idx, :, None] * centres[None]).sum(1) / 2
        d = X[idx] - mid
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        extra = X[idx] + d * rng.uniform(4.0, 7.0, (n_false, 1))
        X = np.r_[X, extra]
        seen = np.r_[seen, seen[idx]]
    n = len(X)
    bits = (seen * (1 << np.arange(3))).sum(1).astype(np.uint32)
    cloud = Cloud(xyz=X, reproj_px=np.full(n, 0.1), n_views=np.full(n, 2), cameras=bits,
                  intensity=np.full(n, 0.5), depth_m=X[:, 2], angle_deg=np.full(n, 0.6))
    return FrameClouds(0, {"pairwise": cloud, "triplet": Cloud.empty()}), math.pi * RADIUS_M ** 2


def _area(rig, clouds, **kw):
    R, o = rig.rig_frame()
    return projected_area(clouds, rig, plane_R=R, origin=o, sigma_px=SIGMA_PX, **kw)


def test_shoelace_propagation_matches_monte_carlo():
    rng = np.random.default_rng(1)
    th = np.sort(rng.uniform(0, 2 * np.pi, 40))
    poly = np.stack([7 * np.cos(th), 5 * np.sin(th)], axis=1)
    A = rng.normal(size=(40, 2, 2)) * 0.05
    cov = A @ A.transpose(0, 2, 1) + 1e-4 * np.eye(2)
    L = np.linalg.cholesky(cov)

    def area(p):
        x, y = p[:, 0], p[:, 1]
        return 0.5 * abs(x @ np.roll(y, -1) - y @ np.roll(x, -1))

    draws = [area(poly + np.einsum("nij,nj->ni", L, rng.standard_normal(poly.shape))) for _ in range(4000)]
    assert shoelace_sigma(poly, cov) == pytest.approx(np.std(draws), rel=0.05)


def test_noise_bias_is_measured_and_taken_off_the_hull(rig):
    """The rim here lies exactly on the outline (900 points on the circle), so the hull of the
    noiseless points is the true area to 0.1 % and all the hull's excess is noise. Linear
    SIMEX measures part of it (the hull grows like the noise's standard deviation, concave in
    lambda, so a line through lambda = 0..2 takes off less than the whole excess): the
    estimate lies between the true area and the hull, and the bias it removes is a
    substantial share of the excess, the same in every draw."""
    shares = []
    for seed in range(4):
        clouds, true = _disk_cloud(rig, seed)
        a = _area(rig, clouds, seed=seed)
        assert a.status == "ok" and a.n_boundary > 10
        assert 0.3 < a.sigma_mc_m2 < 3 and 0.3 < a.sigma_m2 < 3
        excess = a.area_hull_m2 - true
        assert excess > 0.03 * true                   # the noisy hull is inflated
        assert true < a.area_m2 < a.area_hull_m2
        shares.append(a.noise_bias_m2 / excess)
    assert 0.35 < min(shares) and max(shares) < 0.7, shares
    assert np.ptp(shares) < 0.15


def test_false_matches_behind_the_skirt_do_not_inflate_the_area(rig):
    clean, _ = _disk_cloud(rig, 7)
    dirty, _ = _disk_cloud(rig, 7, n_false=40)
    vent = DEPTH_M + 8.0   # a vent far behind: the depth window alone would let them through
    a_clean, a = _area(rig, clean, vent_depth_m=vent), _area(rig, dirty, vent_depth_m=vent)
    assert a.rejected["deeper_than_neighbours"] >= 36
    assert abs(a.area_hull_m2 / a_clean.area_hull_m2 - 1) < 0.005
    # without the direction test they would have been taken: metres behind, ~8 deg off axis
    unchecked = _area(rig, dirty, vent_depth_m=vent, depth_sigmas=1e9)
    assert unchecked.area_hull_m2 / a_clean.area_hull_m2 - 1 > 0.01


def test_tight_boundary_is_inside_the_hull(rig):
    clouds, true = _disk_cloud(rig, 3)
    a = _area(rig, clouds)
    assert a.area_tight_m2 <= a.area_hull_m2
    assert a.area_tight_m2 / true > 0.97


def test_too_few_points_give_a_reason_not_an_error(rig):
    clouds, _ = _disk_cloud(rig, 0, n_inside=5, n_rim=5)
    a = _area(rig, clouds)
    assert math.isnan(a.area_m2) and "need" in a.status
