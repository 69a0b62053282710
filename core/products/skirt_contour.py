"""The parachute skirt as a closed smooth contour fitted to a point cloud (paper 001, Secs. V.C
and VI.B, Figs. 16-17).

    canopy_frame(vent_xyz, axis)                     -> (R, origin)
    select_skirt_points(xyz, R, origin, ...)         -> bool mask of the rim points
    fit_skirt_contour(points_xyz, R, origin, ...)    -> SkirtContour

Canopy frame: X_canopy = R (X_world - origin), rows of R = x, y, z; z along the canopy axis
pointing away from the cameras (toward the vent), origin at the vent centre, x the world x axis
projected onto the plane normal to the axis. Cylindrical coordinates about the axis: r, the
azimuth theta (from x toward y) and z (the skirt has z < 0: it is nearer the cameras).

Why the viewing angle: the cameras look up the canopy axis from ~50 m, so the depth noise of
the cloud (~0.5 m for the pairwise cloud at 1280x800) lies almost along the axis, while each
point's direction from the cameras is known to a fraction of a pixel. The rim is therefore
found in the viewing angle beta = atan(r / (z - z_view)) seen from the viewpoint's foot on
the axis (z_view: the cameras' axial position): from below the skirt is the outermost part of
the canopy in beta, the inside of the band a thin ring just within it, and the gap separates
it from the disk. A point's "inset" is its lateral distance, at its own range, inside the
rim's line of sight: (beta_rim - beta) * range; depth noise hardly changes it.

The contour is the rim's edge, not the centre of the rim points: the points fill the band (a
strip 2.6 m tall on the ASPIRE DGB, seen only ~5 deg off its own direction, so 0.2 m of inset
spans the whole band), and their mean lies ~1.2 m above the skirt. r and z are fitted as
Fourier series in theta plus a term linear in the inset from the strip's centre line (the
strip's slope) and evaluated where the strip begins, at the inset found by extrapolating the
quartiles of the points' insets (a uniformly filled strip [e, e + w] has quartiles e + w/4
and e + 3w/4). On the synthetic ASPIRE canopy with the pairwise cloud's noise
(tests/core/products/test_skirt_profile.py) the contour lies on average ~0.2 m too far up the band
and its diameter is ~0.06 m (0.4 %) large: the gore scallops (+-0.035 m) blur the rim and
dilute the strip's fitted slope.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..errors import InputError

HUBER_C = 1.345            # Huber's constant: 95 % efficiency for Gaussian residuals
MAD_TO_SIGMA = 1.4826      # median absolute deviation -> standard deviation (Gaussian)
COVERAGE_BIN_DEG = 5.0     # azimuth resolution of SkirtContour.coverage
SECTOR_MIN_POINTS = 5      # fewer points in a sector give no usable rim angle
POINTS_PER_COEFFICIENT = 5  # fewer points per Fourier coefficient lower the order used


def canopy_frame(vent_xyz, axis, *, viewpoint=(0.0, 0.0, 0.0)) -> tuple[np.ndarray, np.ndarray]:
    """(R, origin) of the canopy frame (module docstring): origin = vent_xyz, z = the unit
    axis, flipped if needed so that it points away from `viewpoint` (world coordinates; the
    default is the world origin, camera 1 of the take), x = world x projected onto the plane
    normal to z (world y when the axis is within ~0.1 deg of world x), y = z cross x."""
    origin = np.asarray(vent_xyz, dtype=float).reshape(-1)
    z = np.asarray(axis, dtype=float).reshape(-1)
    if origin.shape != (3,) or z.shape != (3,) or not (np.all(np.isfinite(origin)) and np.all(np.isfinite(z))):
        raise InputError(f"vent {np.asarray(vent_xyz).tolist()} and axis {np.asarray(axis).tolist()} must be "
                         "finite 3-vectors", fix="give the vent centre and the canopy axis in world coordinates")
    norm = np.linalg.norm(z)
    if norm == 0:
        raise InputError("the canopy axis is the zero vector", fix="give the axis direction (confluence -> vent)")
    z = z / norm
    if z @ (origin - np.asarray(viewpoint, dtype=float)) < 0:
        z = -z
    x = np.array([1.0, 0.0, 0.0])
    if abs(z @ x) > 1 - 1e-6:
        x = np.array([0.0, 1.0, 0.0])
    x = x - z * (x @ z)
    x /= np.linalg.norm(x)
    return np.stack([x, np.cross(z, x), z]), origin


def canopy_coordinates(xyz, R, origin) -> np.ndarray:
    """(n, 3) world points -> (n, 3) coordinates in the frame (R, origin): R (X - origin)."""
    X = np.asarray(xyz, dtype=float)
    if X.ndim != 2 or X.shape[1] != 3:
        raise InputError(f"points must be an (n, 3) array, got shape {X.shape}", fix="pass world xyz, metres")
    R = np.asarray(R, dtype=float)
    origin = np.asarray(origin, dtype=float).reshape(-1)
    if R.shape != (3, 3) or origin.shape != (3,):
        raise InputError(f"frame must be a 3x3 rotation and a 3-vector origin, got {R.shape} and {origin.shape}",
                         fix="use canopy_frame() or Rig.rig_frame()")
    if not np.allclose(R @ R.T, np.eye(3), atol=1e-6) or np.linalg.det(R) < 0:
        raise InputError("frame rotation is not orthonormal and right-handed",
                         fix="use canopy_frame() or Rig.rig_frame()")
    return (X - origin) @ R.T


def _view_geometry(xyz, R, origin, viewpoint):
    """Cylindrical coordinates (r, theta, z), viewing angle beta and range from the
    viewpoint's foot on the axis; `ahead` marks the finite points beyond the viewpoint."""
    L = canopy_coordinates(xyz, R, origin)
    z_view = canopy_coordinates(np.reshape(viewpoint, (1, 3)), R, origin)[0, 2]
    r = np.hypot(L[:, 0], L[:, 1])
    theta = np.mod(np.arctan2(L[:, 1], L[:, 0]), 2 * np.pi)
    height = L[:, 2] - z_view
    ahead = np.all(np.isfinite(L), axis=1) & (height > 0)
    return r, theta, L[:, 2], np.arctan2(r, height), np.hypot(r, height), ahead


def _sector_of(theta: np.ndarray, n_sectors: int) -> np.ndarray:
    return np.minimum((theta * (n_sectors / (2 * np.pi))).astype(np.int64), n_sectors - 1)


def _sector_upper_quantile(values: np.ndarray, sector: np.ndarray, n_sectors: int, fraction: float) -> np.ndarray:
    """Per sector, the value exceeded by `fraction` of its values: its k-th largest,
    k = max(1, ceil(fraction * count)) (NaN where the sector has < SECTOR_MIN_POINTS)."""
    order = np.lexsort((-values, sector))
    counts = np.bincount(sector, minlength=n_sectors)
    starts = np.cumsum(counts) - counts
    out = np.full(n_sectors, np.nan)
    full = counts >= SECTOR_MIN_POINTS
    k = np.maximum(1, np.ceil(fraction * counts[full]).astype(np.int64))
    out[full] = values[order][starts[full] + k - 1]
    return out


def _sector_median(values: np.ndarray, sector: np.ndarray, n_sectors: int) -> np.ndarray:
    """Per sector, the median value (NaN for empty sectors)."""
    order = np.lexsort((values, sector))
    sorted_values = values[order]
    counts = np.bincount(sector, minlength=n_sectors)
    starts = np.cumsum(counts) - counts
    out = np.full(n_sectors, np.nan)
    full = counts > 0
    lo = starts[full] + (counts[full] - 1) // 2
    hi = starts[full] + counts[full] // 2
    out[full] = 0.5 * (sorted_values[lo] + sorted_values[hi])
    return out


def _rim_inset(theta, beta, rho, n_sectors: int, rim_fraction: float) -> np.ndarray:
    """Each point's lateral distance (m) inside its sector's rim line of sight. The rim angle
    of a sector is the viewing angle exceeded by rim_fraction of its points: robust to that
    share of stray points beyond the silhouette and, unlike a fixed rank, as deep into the
    band in a sparsely sampled sector as in a dense one. Sparse sectors take it interpolated
    from their neighbours."""
    sector = _sector_of(theta, n_sectors)
    rim = _sector_upper_quantile(beta, sector, n_sectors, rim_fraction)
    known = np.isfinite(rim)
    if not known.any():
        return np.full(len(theta), np.nan)
    centres = (np.arange(n_sectors) + 0.5) * (2 * np.pi / n_sectors)
    rim[~known] = np.interp(centres[~known], centres[known], rim[known], period=2 * np.pi)
    return (rim[sector] - beta) * rho


def select_skirt_points(xyz, R, origin, *, viewpoint=(0.0, 0.0, 0.0), rim_window_m: float = 0.25,
                        n_sectors: int = 36, rim_fraction: float = 0.01, outlier_sigmas: float = 4.0) -> np.ndarray:
    """Mask of the points on the skirt region: the paper's "prethreshold by distance".

    Rule (canopy frame (R, origin), seen from `viewpoint`, world coordinates, the cameras):
    1. a point is in the rim window when its inset (module docstring) relative to its
       azimuth sector's rim (n_sectors sectors; the rim: the viewing angle exceeded by
       rim_fraction of the sector's points) is within +-rim_window_m: the inside of the
       band, not the disk beyond the gap (on the ASPIRE DGB at ~45 m the band spans ~0.2 m
       of inset and the disk edge starts ~0.3 m in); the depth noise hardly moves the inset;
    2. of those, points whose z is more than outlier_sigmas robust standard deviations
       (median absolute deviation over all window points) from their sector's median z are
       dropped: wrong depths, or suspension lines just below the skirt.
    Non-finite points and points not beyond the viewpoint along the axis are never selected.
    """
    r, theta, z, beta, rho, ahead = _view_geometry(xyz, R, origin, viewpoint)
    mask = np.zeros(len(r), dtype=bool)
    idx = np.flatnonzero(ahead)
    if idx.size == 0:
        return mask
    inset = _rim_inset(theta[idx], beta[idx], rho[idx], n_sectors, rim_fraction)
    window = np.abs(inset) <= rim_window_m
    idx = idx[window]
    if idx.size == 0:
        return mask
    sector = _sector_of(theta[idx], n_sectors)
    deviation = z[idx] - _sector_median(z[idx], sector, n_sectors)[sector]
    sigma = MAD_TO_SIGMA * np.median(np.abs(deviation))
    mask[idx[np.abs(deviation) <= outlier_sigmas * sigma]] = True
    return mask


def fourier_design(theta: np.ndarray, n_harmonics: int) -> np.ndarray:
    """Columns 1, cos θ, sin θ, cos 2θ, sin 2θ, ... (the coefficient layout of SkirtContour)."""
    k = np.arange(1, n_harmonics + 1)
    kt = np.multiply.outer(np.asarray(theta, dtype=float), k)
    trig = np.stack([np.cos(kt), np.sin(kt)], axis=-1).reshape(kt.shape[:-1] + (2 * n_harmonics,))
    return np.concatenate([np.ones(kt.shape[:-1] + (1,)), trig], axis=-1)


def huber_fit(A: np.ndarray, y: np.ndarray, max_iter: int = 50) -> tuple[np.ndarray, np.ndarray]:
    """Linear least squares with Huber weights by iterative reweighting; the residual scale
    is re-estimated from the median absolute residual each round. Returns (coef, residuals)."""
    weights = np.ones(len(y))
    for _ in range(max_iter):
        sw = np.sqrt(weights)
        coef = np.linalg.lstsq(A * sw[:, None], y * sw, rcond=None)[0]
        residual = y - A @ coef
        scale = max(MAD_TO_SIGMA * np.median(np.abs(residual)), 1e-12)
        new = np.minimum(1.0, HUBER_C * scale / np.maximum(np.abs(residual), 1e-300))
        if np.max(np.abs(new - weights)) < 1e-6:
            break
        weights = new
    return coef, residual


def _largest_gap(theta: np.ndarray) -> tuple[float, float]:
    """(width, start) in radians of the largest azimuth interval without points."""
    t = np.sort(theta)
    gaps = np.diff(np.concatenate([t, [t[0] + 2 * np.pi]]))
    i = int(np.argmax(gaps))
    return float(gaps[i]), float(t[i])


@dataclass
class SkirtContour:
    """The skirt as r(θ), z(θ) about the canopy axis, θ in the frame (R, origin) from x
    toward y. Coefficients [a0, a1, b1, a2, b2, ...]: f(θ) = a0 + Σ a_k cos kθ + b_k sin kθ."""

    R: np.ndarray
    origin: np.ndarray
    radius_coeffs: np.ndarray   # r(θ), metres from the axis
    height_coeffs: np.ndarray   # z(θ), metres along the axis from the vent (negative: below it)
    rms_m: float                # robust RMS distance (meridian plane) of the points from the fitted strip model
    n_points: int
    coverage: float             # fraction of COVERAGE_BIN_DEG azimuth bins holding points
    max_gap_deg: float          # largest azimuth interval without points

    @property
    def n_harmonics(self) -> int:
        return (len(self.radius_coeffs) - 1) // 2

    @property
    def mean_radius_m(self) -> float:
        """Mean of r(θ) over θ."""
        return float(self.radius_coeffs[0])

    @property
    def diameter_m(self) -> float:
        """Mean diameter: twice the mean radius."""
        return 2.0 * self.mean_radius_m

    @property
    def height_m(self) -> float:
        """Mean axial position relative to the vent (negative: the skirt is below the vent)."""
        return float(self.height_coeffs[0])

    def radius(self, theta) -> np.ndarray:
        """r(θ), metres, at azimuths θ (radians)."""
        return fourier_design(theta, self.n_harmonics) @ self.radius_coeffs

    def height(self, theta) -> np.ndarray:
        """z(θ), metres from the vent along the axis, at azimuths θ (radians)."""
        return fourier_design(theta, self.n_harmonics) @ self.height_coeffs

    def sample(self, n: int = 360) -> np.ndarray:
        """(n, 3) world points of the contour at n equally spaced azimuths from θ = 0."""
        theta = np.arange(n) * (2 * np.pi / n)
        r = self.radius(theta)
        local = np.stack([r * np.cos(theta), r * np.sin(theta), self.height(theta)], axis=1)
        return local @ self.R + self.origin

    def reproject(self, camera, n: int = 360) -> np.ndarray:
        """(n, 2) pixels of sample(n) in the camera (Camera.project, lens distortion included)."""
        return camera.project(self.sample(n))


def fit_skirt_contour(points_xyz, R, origin, *, n_harmonics: int = 4, viewpoint=(0.0, 0.0, 0.0),
                      min_points: int = 30, min_coverage: float = 0.5, max_gap_deg: float = 120.0) -> SkirtContour:
    """Fit the closed skirt contour to rim points (select_skirt_points) in the frame (R, origin),
    seen from `viewpoint` (world; the cameras).

    r(θ) and z(θ) are Fourier series of order up to n_harmonics plus a term linear in the
    points' inset from the strip's centre line (itself a Fourier series in viewing angle),
    fitted with Huber weights, and evaluated at the inset where the strip of rim points
    begins (module docstring). The order actually used is at most π / (largest azimuth gap),
    so that the highest harmonic's half-wave is no shorter than the gap and cannot ring inside
    it (a 90 deg gap allows order 2), and at most what POINTS_PER_COEFFICIENT points per
    coefficient allow.

    Raises InputError for fewer than min_points points, non-finite points or points not beyond
    the viewpoint, azimuth coverage below min_coverage or a gap wider than max_gap_deg."""
    if isinstance(n_harmonics, bool) or not isinstance(n_harmonics, (int, np.integer)) or n_harmonics < 0:
        raise InputError(f"n_harmonics must be a whole number >= 0, got {n_harmonics!r}", fix="give e.g. 4")
    r, theta, z, beta, rho, ahead = _view_geometry(points_xyz, R, origin, viewpoint)
    n = len(r)
    if n < min_points:
        raise InputError(f"only {n} skirt points, the contour fit needs at least {min_points}",
                         fix="check the vent centre and canopy axis, widen rim_window_m of select_skirt_points, "
                             "or use the pairwise cloud, which covers more of the skirt")
    if not ahead.all():
        raise InputError(f"{int((~ahead).sum())} of {n} skirt points are not finite or lie at or below the "
                         "viewpoint along the canopy axis",
                         fix="pass the points chosen by select_skirt_points with the same frame and viewpoint")
    gap, gap_start = _largest_gap(theta)
    bins = np.unique(np.floor(np.degrees(theta) / COVERAGE_BIN_DEG).astype(int))
    coverage = len(bins) / math.ceil(360.0 / COVERAGE_BIN_DEG)
    if coverage < min_coverage or math.degrees(gap) > max_gap_deg:
        raise InputError(
            f"the {n} skirt points cover only {coverage:.0%} of the azimuth around the canopy axis, largest gap "
            f"{math.degrees(gap):.0f} deg (from {math.degrees(gap_start):.0f} to "
            f"{math.degrees(gap_start + gap) % 360:.0f} deg); the fit needs at least {min_coverage:.0%} and gaps "
            f"of at most {max_gap_deg:.0f} deg",
            fix="the skirt is occluded or missing on that side: use the pairwise cloud, another frame, or check "
                "the vent centre and canopy axis")
    order = max(0, min(n_harmonics, int(math.floor(math.pi / gap)), (n // POINTS_PER_COEFFICIENT - 2) // 2))
    fourier = fourier_design(theta, order)
    # the strip's centre line in viewing angle, then each point's lateral offset inside it (m);
    # a centre, unlike an extreme, does not depend on how densely a stretch of rim is sampled
    centre_fit, _ = huber_fit(fourier, beta)
    inset = (fourier @ centre_fit - beta) * rho
    A = np.concatenate([fourier, inset[:, None]], axis=1)
    radius_fit, radius_residual = huber_fit(A, r)
    height_fit, height_residual = huber_fit(A, z)
    q25, q75 = np.percentile(inset, [25, 75])
    edge = 1.5 * q25 - 0.5 * q75
    radius_coeffs, height_coeffs = radius_fit[:-1].copy(), height_fit[:-1].copy()
    radius_coeffs[0] += radius_fit[-1] * edge
    height_coeffs[0] += height_fit[-1] * edge
    # robust RMS: from the median squared distance (for a 2D Gaussian residual the median of
    # d^2 is ln 2 times its mean), so the few false matches the Huber fit ignores do not set it
    rms = float(np.sqrt(np.median(radius_residual ** 2 + height_residual ** 2) / math.log(2)))
    return SkirtContour(R=np.asarray(R, dtype=float).copy(), origin=np.asarray(origin, dtype=float).copy(),
                        radius_coeffs=radius_coeffs, height_coeffs=height_coeffs, rms_m=rms, n_points=n,
                        coverage=float(coverage), max_gap_deg=math.degrees(gap))
