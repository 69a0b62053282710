"""Projected area of the canopy from one frame set's pairwise cloud (paper Sec. V.B).

The points are expressed in a projection frame (rows x, y, normal; by default the rig frame,
whose z is the mean line of sight) and their z is dropped. Three boundaries are measured:

* the convex hull of the cleaned points (the paper's choice: the largest cross section is
  nearly convex, and the hull bridges occluded stretches of the rim);
* a tighter, concave boundary, reported beside it: an alpha shape (the Delaunay triangles of
  circumradius below alpha, by default 0.15 sqrt(hull area), ~2 m for a 14 m canopy: wide
  enough to bridge the sparse stretches of a two-camera frame set), merged, interior gaps
  filled: they are coverage gaps, not holes in the canopy; like the paper's shrink-factor
  boundary it cuts into occluded stretches of the rim);
* the estimate `area_m2`: the hull area with its noise bias removed. The hull is spanned by
  the most extreme points, so point noise inflates it; the bias is measured by
  simulation-extrapolation (SIMEX: add the points' own noise again at a few multiples
  lambda of its variance, fit the hull area linearly in lambda, extrapolate to lambda = -1,
  i.e. no noise). What it leaves, measured on the synthetic take (README): the linear
  extrapolant takes off less than the whole inflation (the hull grows like the noise's
  standard deviation, concave in lambda), and the hull of even noiseless points falls short
  of the outline where the rim is sparsely sampled; on the 1280x800 take the two are of
  opposite sign and similar size (-2.1 to -3.1 % for the noiseless hull), so the estimate is
  unbiased there, but a take with a denser or sparser rim shifts that balance.

Cleaning before any of it, because two-view points have no redundancy and a false match at
the skirt edge lands metres behind the canopy and, through its diverging ray, outside the
outline: (1) a depth window (in front of the vent when the vent track is known, else a
robust band about the median depth); (2) depth consistency in viewing direction: among its
nearest neighbours in direction (x/z, y/z), the visible surface is one depth per direction
away from occluding edges, so a point deeper than their median by more than
`depth_sigmas` times the larger of their spread (MAD) and its own depth noise is a false
match (at the skirt edge these sit ~3 m behind the band, where the hull would take them);
(3) a robust envelope: in each azimuth sector the
outermost point, a low-order Fourier radius r(theta) fitted through them by reweighted least
squares, and points beyond it by more than `envelope_sigmas` of their own radial noise (and
of the fit's spread) removed, repeated until none is.

Uncertainty, both ways the issue asks for: by propagation of every hull vertex's covariance
through the shoelace formula (dA/dx_i = (y_{i+1} - y_{i-1}) / 2, dA/dy_i = (x_{i-1} -
x_{i+1}) / 2; the paper used one sigma_point = 0.5 m for all), and by Monte Carlo (the spread
of the hull area under the points' noise, the lambda = 1 draws of the SIMEX step).
Point covariances come from the triangulation Jacobians with the frame's matching noise
(core/reconstruction/cloud_accuracy.py).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import ConvexHull, Delaunay, QhullError, cKDTree

from ..geometry.camera import Rig
from ..reconstruction.cloud_accuracy import matching_noise_px, point_covariances
from ..reconstruction.cloud_store import FrameClouds

MIN_POINTS = 20                 # fewer points than this give no area
SIMEX_LAMBDAS = (0.5, 1.0, 1.5, 2.0)
ALPHA_SCALE = 0.15             # alpha-shape radius / sqrt(hull area)
DEFAULT_SIGMA_PX = 0.25         # matching noise when a frame has too few triplets to measure it


@dataclass
class AreaEstimate:
    area_m2: float               # hull area, noise bias removed (NaN when not measured)
    area_hull_m2: float
    area_tight_m2: float
    sigma_m2: float              # shoelace propagation of the hull vertices' covariances
    sigma_mc_m2: float           # Monte Carlo spread of the hull area under the point noise
    noise_bias_m2: float         # area_hull_m2 - area_m2
    n_points: int                # points kept for the boundary
    n_boundary: int              # hull vertices
    status: str = "ok"
    hull_xy: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))   # hull polygon, projection frame
    rejected: dict = field(default_factory=dict)                            # reason -> count
    kept_p: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))    # cleaned points, projection frame

    @classmethod
    def failed(cls, status: str, n_points: int = 0, rejected: dict | None = None) -> "AreaEstimate":
        nan = float("nan")
        return cls(nan, nan, nan, nan, nan, nan, n_points, 0, status, rejected=rejected or {})


def shoelace_sigma(polygon_xy: np.ndarray, cov_xy: np.ndarray) -> float:
    """Standard deviation of a polygon's area from independent vertex covariances (n, 2, 2)."""
    x, y = polygon_xy[:, 0], polygon_xy[:, 1]
    grad = 0.5 * np.stack([np.roll(y, -1) - np.roll(y, 1), np.roll(x, 1) - np.roll(x, -1)], axis=1)
    return float(np.sqrt(np.einsum("ni,nij,nj->", grad, cov_xy, grad)))


def _fourier(theta: np.ndarray, harmonics: int) -> np.ndarray:
    cols = [np.ones_like(theta)]
    for h in range(1, harmonics + 1):
        cols += [np.cos(h * theta), np.sin(h * theta)]
    return np.stack(cols, axis=1)


def envelope_outliers(xy: np.ndarray, sigma_radial: np.ndarray, *, sectors: int = 48, harmonics: int = 4,
                      envelope_sigmas: float = 3.0) -> np.ndarray:
    """Points lying beyond the robust outer envelope of the set (see the module docstring)."""
    centre = np.median(xy, axis=0)
    d = xy - centre
    r = np.hypot(d[:, 0], d[:, 1])
    theta = np.arctan2(d[:, 1], d[:, 0])
    sector = ((theta + np.pi) / (2 * np.pi) * sectors).astype(int) % sectors
    order = np.lexsort((-r, sector))
    outermost = order[np.r_[True, sector[order][1:] != sector[order][:-1]]]
    h = min(harmonics, (len(outermost) - 1) // 3)
    if h < 1:
        return np.zeros(len(xy), bool)
    A = _fourier(theta[outermost], h)
    scale = np.maximum(sigma_radial[outermost], 1e-3)
    w = np.ones(len(outermost))
    for _ in range(10):   # Huber-reweighted fit in units of each point's own radial noise
        coef = np.linalg.lstsq(A * w[:, None], r[outermost] * w, rcond=None)[0]
        e = (r[outermost] - A @ coef) / scale
        spread = max(1.4826 * np.median(np.abs(e)), 1.0)
        w = 1.0 / np.maximum(1.0, np.abs(e) / (2.0 * spread))
    excess = (r - _fourier(theta, h) @ coef) / np.maximum(sigma_radial, 1e-3)
    return excess > envelope_sigmas * spread


def alpha_shape_area(xy: np.ndarray, alpha_m: float) -> float:
    """Area of the largest component of the alpha shape of the points, interior gaps filled."""
    import shapely

    tri = xy[Delaunay(xy).simplices]
    a = np.linalg.norm(tri[:, 1] - tri[:, 2], axis=1)
    b = np.linalg.norm(tri[:, 0] - tri[:, 2], axis=1)
    c = np.linalg.norm(tri[:, 0] - tri[:, 1], axis=1)
    e1, e2 = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    twice_area = np.abs(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0])
    circumradius = a * b * c / np.maximum(2 * twice_area, 1e-300)
    union = shapely.union_all(shapely.polygons(tri[circumradius < alpha_m]))
    parts = [g for g in getattr(union, "geoms", [union]) if g.geom_type == "Polygon"]
    return max((shapely.Polygon(g.exterior).area for g in parts), default=0.0)


def deeper_than_neighbours(p: np.ndarray, sigma_z: np.ndarray, *, neighbours: int = 16,
                           depth_sigmas: float = 3.0) -> np.ndarray:
    """Points (projection-frame coordinates, z the depth) deeper than their neighbours in
    viewing direction allow (module docstring, step 2)."""
    k = min(neighbours, len(p) - 1)
    direction = p[:, :2] / p[:, 2:3]
    _, nb = cKDTree(direction).query(direction, k + 1)
    z = p[nb[:, 1:], 2]
    median = np.median(z, axis=1)
    spread = 1.4826 * np.median(np.abs(z - median[:, None]), axis=1)
    return p[:, 2] - median > depth_sigmas * np.maximum(spread, sigma_z)


def frame_matching_noise_px(clouds: FrameClouds) -> float:
    """Per-coordinate matching noise of the frame, from its triplets' residuals (the pairwise
    points have one degree of freedom each, too few to tell noise from error): the paper's
    triplets' as the reconstruction measured it (meta `matching_noise_px`), else, for clouds
    stored before it did, every triplet's."""
    stored = clouds.meta.get("matching_noise_px")
    if isinstance(stored, (int, float)) and stored > 0:
        return float(stored)
    tri = clouds.clouds["triplet"]
    if len(tri) < MIN_POINTS:
        return DEFAULT_SIGMA_PX
    n = tri.n_views.astype(int)
    return matching_noise_px(tri.reproj_px.astype(float) ** 2 * n, n)


def projected_area(clouds: FrameClouds, rig: Rig, *, plane_R: np.ndarray, origin: np.ndarray,
                   vent_depth_m: float | None = None, kind: str = "pairwise", sigma_px: float | None = None,
                   depth_window_m: float = 15.0, vent_margin_m: float = 0.5, depth_sigmas: float = 3.0,
                   envelope_sigmas: float = 3.0,
                   alpha_m: float | None = None, mc_draws: int = 40, seed: int = 0) -> AreaEstimate:
    """The projected area of one frame set (module docstring). `plane_R` rows: plane x, plane
    y, normal (the line of sight); `origin` a point of the plane; `vent_depth_m` the vent's
    coordinate along the normal, when the vent is tracked (points behind it are not canopy)."""
    cloud = clouds.clouds[kind]
    rejected = {}
    if len(cloud) < MIN_POINTS:
        return AreaEstimate.failed(f"{len(cloud)} {kind} points (need {MIN_POINTS})", len(cloud))
    p = (cloud.xyz - origin) @ plane_R.T
    z = p[:, 2]
    z_med = float(np.median(z))
    mad = 1.4826 * float(np.median(np.abs(z - z_med)))
    if vent_depth_m is not None and np.isfinite(vent_depth_m):
        far, near = vent_depth_m + vent_margin_m, vent_depth_m - depth_window_m
    else:
        far, near = z_med + 3 * mad, z_med - depth_window_m
    keep = (z <= far) & (z >= near)
    rejected["depth_window"] = int((~keep).sum())
    seen = ((cloud.cameras[:, None].astype(np.int64) >> np.arange(len(rig))) & 1).astype(bool)
    sigma = frame_matching_noise_px(clouds) if sigma_px is None else sigma_px
    C = plane_R @ point_covariances(cloud.xyz, seen, rig, sigma) @ plane_R.T
    cov_xy = C[:, :2, :2]
    xy = p[:, :2]
    rejected["deeper_than_neighbours"] = 0
    for _ in range(2):   # again: a cluster of false matches can shield its own members once
        idx = np.flatnonzero(keep)
        if len(idx) < MIN_POINTS:
            break
        deep = deeper_than_neighbours(p[idx], np.sqrt(C[idx, 2, 2]), depth_sigmas=depth_sigmas)
        keep[idx[deep]] = False
        rejected["deeper_than_neighbours"] += int(deep.sum())
    rejected["envelope"] = 0
    for _ in range(8):
        idx = np.flatnonzero(keep)
        if len(idx) < MIN_POINTS:
            break
        u = xy[idx] - np.median(xy[idx], axis=0)
        u /= np.maximum(np.linalg.norm(u, axis=1, keepdims=True), 1e-12)
        sigma_radial = np.sqrt(np.einsum("ni,nij,nj->n", u, cov_xy[idx], u))
        out = envelope_outliers(xy[idx], sigma_radial, envelope_sigmas=envelope_sigmas)
        if not out.any():
            break
        keep[idx[out]] = False
        rejected["envelope"] += int(out.sum())
    n = int(keep.sum())
    if n < MIN_POINTS:
        return AreaEstimate.failed(f"{n} points left after cleaning (need {MIN_POINTS})", n, rejected)
    q, cq = xy[keep], cov_xy[keep]
    try:
        hull = ConvexHull(q)
    except QhullError:
        return AreaEstimate.failed("the points are collinear: no area", n, rejected)
    area_hull = float(hull.volume)
    poly = q[hull.vertices]
    sigma_prop = shoelace_sigma(poly, cq[hull.vertices])
    # SIMEX: the hull area with the points' noise added again at lambda times its variance
    L = np.linalg.cholesky(cq + 1e-12 * np.eye(2))
    rng = np.random.default_rng(seed)
    lambdas = np.array(SIMEX_LAMBDAS)
    means, at_one = [], None
    for lam in lambdas:
        draws = np.array([ConvexHull(q + np.sqrt(lam) * np.einsum("nij,nj->ni", L, rng.standard_normal(q.shape))).volume
                          for _ in range(mc_draws)])
        means.append(draws.mean())
        if lam == 1.0:
            at_one = draws
    slope, intercept = np.polyfit(np.r_[0.0, lambdas], np.r_[area_hull, means], 1)
    area = float(intercept - slope)
    tight = alpha_shape_area(q, alpha_m or ALPHA_SCALE * np.sqrt(area_hull))
    return AreaEstimate(area_m2=area, area_hull_m2=area_hull, area_tight_m2=tight,
                        sigma_m2=sigma_prop, sigma_mc_m2=float(at_one.std(ddof=1)),
                        noise_bias_m2=area_hull - area, n_points=n, n_boundary=len(hull.vertices),
                        hull_xy=poly, rejected=rejected, kept_p=p[keep])

