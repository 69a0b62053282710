"""Projected area from the canopy's silhouette in the images, its scale from the cloud.

    outline_radii(image, centre_uv, r_guess_px) -> (theta, r_px, ok)   outer edge along rays
    silhouette_area(image, camera, points_p, plane_R, origin) -> SilhouetteArea   one camera
    cloud_scaled_series(times, silhouette, cloud, window_s) -> (n,)      the fused series

Why. The hull of a frame set's pairwise cloud (core/products/projected_area.py) is spanned by ~50 rim
points, so its area scatters by ~1 % from frame to frame (white: independent frames). The
canopy's outline in an image is measured along every ray of 1440 to a few hundredths of a
pixel (on the synthetic take, 0.02 % of the radius), so an area built on it scatters by a
quarter of that. But the silhouette is a perspective outline: it is the skirt hem, as seen
from the cameras, while the projected area is the orthographic outline of the whole canopy,
whose widest part lies above the hem, hidden inside the hem's viewing cone (on the synthetic
take the hem's orthographic outline is 3.6-3.9 % short of the true projected area). That
shortfall is a property of the inflated shape, which changes slowly; the cloud measures it.

How.
1. Outline (`outline_radii`): from a centre and a first guess of the outline radius per ray
   (the image hull of the cloud's cleaned points), the image is sampled along each ray over
   +-8 % of the radius; the outermost crossing of half the contrast between the sky (the
   outer end of the ray) and the most different sample is the edge, to sub-pixel by linear
   interpolation. Either polarity (dark canopy on bright sky or the reverse). The sky level
   is the median of the neighbouring rays' outer ends. A ray is left out when it has no
   contrast, reaches the image border, or when something unlike the sky lies at its outer
   end (a suspension line or riser crossing the edge, or running along the ray); and where
   its radius departs from its angular neighbours' median (a line within the window).
2. Depth (`silhouette_area`): the cloud points near the outline (image radius beyond
   RIM_FRACTION of the outline at their angle) give the outline's depth along the
   projection normal as a robust plane in the angle, z = a + b cos(theta) + c sin(theta)
   (the tilt of the skirt plane).
3. Area: every outline ray meets that depth; the points, orthographically projected onto
   the projection plane, are a polygon whose shoelace area is the silhouette area of this
   camera.
4. Scale (`cloud_scaled_series`, per camera: each has its own perspective shortfall): the
   ratio of the cloud's area estimate (area_m2) to the camera's silhouette area, its median
   over a time window about each frame set, times that frame set's silhouette area; the
   products job takes the median over the cameras. The frame-to-frame detail is the silhouette's, the level the
   cloud's over the window. So the series inherits the cloud estimate's bias (README: it is
   unbiased on the 1280x800 synthetic take, -2.9 % at 640x400) and none of its frame noise.
"""
from __future__ import annotations

import warnings
from dataclasses import dataclass

import cv2
import numpy as np
from scipy.ndimage import map_coordinates
from scipy.spatial import ConvexHull, QhullError

from ..geometry.camera import Camera
from ..errors import InputError
from .skirt_contour import fourier_design, huber_fit

N_RAYS = 1440
MARGIN_FRACTION = 0.08          # the edge is searched within +-8 % of the first guess
MIN_MARGIN_PX = 8.0
STEP_PX = 0.25
BLUR_PX = 0.7                   # the edge's own sharpness; pixel noise averaged a little
MIN_CONTRAST = 0.2              # |canopy - sky| below this fraction of the sky: no edge
MIN_RAY_FRACTION = 0.6          # fewer rays with an edge: no silhouette in this camera
NEIGHBOUR_RAYS = 7              # each side, for the angular median test
OUTLIER_PX = 1.5                # least departure from that median that removes a ray
RIM_FRACTION = 0.97             # cloud points beyond this fraction of the outline radius: rim
MIN_RIM_POINTS = 12


@dataclass
class SilhouetteArea:
    area_m2: float               # NaN when not measured
    status: str = "ok"
    rays_used: float = 0.0       # fraction of the rays with an edge
    rim_points: int = 0
    rim_depth_m: float = float("nan")   # the outline's mean depth along the projection normal


def _ray_samples(r_guess: np.ndarray) -> tuple[np.ndarray, int]:
    margin = np.maximum(MIN_MARGIN_PX, MARGIN_FRACTION * r_guess)
    m = int(np.ceil(2 * margin.max() / STEP_PX)) + 1
    s = np.linspace(-1.0, 1.0, m)
    return r_guess[:, None] + s[None, :] * margin[:, None], m


def outline_radii(image: np.ndarray, centre_uv, r_guess_px) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(theta (N_RAYS,), radius px, ok) of the outer silhouette edge along N_RAYS rays from
    centre_uv (image pixels as recorded), searched about r_guess_px (scalar or per ray)."""
    theta = np.linspace(-np.pi, np.pi, N_RAYS, endpoint=False)
    r_guess = np.broadcast_to(np.asarray(r_guess_px, float), theta.shape).copy()
    R, m = _ray_samples(r_guess)
    X = centre_uv[0] + R * np.cos(theta)[:, None]
    Y = centre_uv[1] + R * np.sin(theta)[:, None]
    H, W = image.shape[:2]
    inside = ((X >= 1) & (X <= W - 2) & (Y >= 1) & (Y <= H - 2)).all(axis=1)
    # only the band the rays sample is blurred (a 4K frame costs ~0.1 s whole); the pad is
    # wider than the blur kernel, so the samples are those of the whole image blurred
    pad = 4 + int(np.ceil(3 * BLUR_PX))
    x0, y0 = (max(0, int(np.floor(np.nanmin(a))) - pad) for a in (X, Y))
    x1, y1 = (min(n, int(np.ceil(np.nanmax(a))) + pad + 1) for a, n in ((X, W), (Y, H)))
    if x1 - x0 < 2 or y1 - y0 < 2:
        return theta, np.full(N_RAYS, np.nan), np.zeros(N_RAYS, bool)
    img = image[y0:y1, x0:x1].astype(np.float32)
    if img.ndim == 3:
        img = img.mean(axis=2)
    img = cv2.GaussianBlur(img, (0, 0), BLUR_PX)
    prof = map_coordinates(img, [(Y - y0).ravel(), (X - x0).ravel()], order=1, mode="nearest").reshape(X.shape)
    tail = max(2, m // 10)
    own_sky = np.median(prof[:, -tail:], axis=1)
    # the sky level from the neighbouring rays too: a ray running along a radial line (the
    # suspension lines converge near the middle of the view) has the line at its outer end
    sky = _circular_median(own_sky, 2 * NEIGHBOUR_RAYS)
    diff = np.abs(prof - sky[:, None])
    peak = diff.max(axis=1)
    contrast = peak >= MIN_CONTRAST * np.maximum(np.abs(sky), 1e-12)
    clear = np.abs(own_sky - sky) <= 0.1 * peak
    beyond = diff > 0.5 * peak[:, None]
    last = m - 1 - np.argmax(beyond[:, ::-1], axis=1)      # outermost sample unlike the sky
    ok = inside & contrast & clear & beyond.any(axis=1) & (last < m - tail - 1)
    rows = np.arange(N_RAYS)
    j = np.clip(last, 0, m - 2)
    d0, d1 = diff[rows, j], diff[rows, j + 1]
    f = np.clip((d0 - 0.5 * peak) / np.where(d0 > d1, d0 - d1, np.inf), 0.0, 1.0)
    r = R[rows, j] + f * (R[rows, j + 1] - R[rows, j])
    r[~ok] = np.nan
    # a line inside the search window moves a ray's edge off its neighbours'
    med, spread = _circular_median(r, NEIGHBOUR_RAYS, spread=True)
    off = np.abs(r - med) > np.maximum(OUTLIER_PX, 4 * np.nan_to_num(spread))
    ok &= np.isfinite(r) & ~off
    r[~ok] = np.nan
    return theta, r, ok


def _circular_median(values: np.ndarray, half: int, spread: bool = False):
    """Median (and 1.4826 MAD) over each entry's +-half neighbours on the circle, NaNs left out."""
    padded = np.concatenate([values[-half:], values, values[:half]])
    windows = np.lib.stride_tricks.sliding_window_view(padded, 2 * half + 1)
    with np.errstate(all="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)      # a window of rejected rays is all NaN
        med = np.nanmedian(windows, axis=1)
        if not spread:
            return med
        return med, 1.4826 * np.nanmedian(np.abs(windows - med[:, None]), axis=1)


def _polygon_radius(poly: np.ndarray, centre: np.ndarray, theta: np.ndarray) -> np.ndarray:
    """Radius along each direction theta from centre (inside it) to the convex polygon."""
    d = np.stack([np.cos(theta), np.sin(theta)], axis=1)
    a = poly - centre
    e = np.roll(poly, -1, axis=0) - poly
    den = d[:, None, 0] * e[None, :, 1] - d[:, None, 1] * e[None, :, 0]
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (a[None, :, 0] * e[None, :, 1] - a[None, :, 1] * e[None, :, 0]) / den
        s = (a[None, :, 0] * d[:, None, 1] - a[None, :, 1] * d[:, None, 0]) / den
    t = np.where((s >= -1e-9) & (s <= 1 + 1e-9) & (t > 0), t, np.inf)
    return t.min(axis=1)


def _shoelace(xy: np.ndarray) -> float:
    return 0.5 * abs(float(np.sum(xy[:, 0] * np.roll(xy[:, 1], -1) - np.roll(xy[:, 0], -1) * xy[:, 1])))


def silhouette_area(image: np.ndarray, camera: Camera, points_p: np.ndarray, plane_R: np.ndarray,
                    origin: np.ndarray) -> SilhouetteArea:
    """The silhouette area of one camera's image (module docstring, steps 1-3). points_p:
    the frame set's cleaned canopy points in the projection frame (rows of plane_R: x, y,
    normal; origin a point of the plane), e.g. AreaEstimate.kept_p."""
    P = np.asarray(points_p, float)
    if P.ndim != 2 or P.shape[1] != 3 or len(P) < 3:
        raise InputError(f"silhouette area: points must be (n >= 3, 3), got {P.shape}")
    world = P @ plane_R + origin
    uv = camera.project(world)
    fin = np.all(np.isfinite(uv), axis=1)
    if fin.sum() < 3:
        return SilhouetteArea(float("nan"), "the canopy points do not project into this camera")
    try:
        hull = ConvexHull(uv[fin])
    except QhullError:
        return SilhouetteArea(float("nan"), "the canopy points are collinear in this camera")
    poly = uv[fin][hull.vertices]
    centre = poly.mean(axis=0)
    theta0 = np.linspace(-np.pi, np.pi, N_RAYS, endpoint=False)
    theta, r, ok = outline_radii(image, centre, _polygon_radius(poly, centre, theta0))
    used = float(ok.mean())
    if used < MIN_RAY_FRACTION:
        return SilhouetteArea(float("nan"), f"outline found on {100 * used:.0f} % of the rays "
                              f"(need {100 * MIN_RAY_FRACTION:.0f} %): canopy cut by the image border, "
                              "occluded or without contrast", used)
    th_p = np.arctan2(uv[fin, 1] - centre[1], uv[fin, 0] - centre[0])
    r_p = np.hypot(uv[fin, 0] - centre[0], uv[fin, 1] - centre[1])
    r_at = np.interp(th_p, theta[ok], r[ok], period=2 * np.pi)
    rim = r_p > RIM_FRACTION * r_at
    if rim.sum() < MIN_RIM_POINTS:
        return SilhouetteArea(float("nan"), f"{int(rim.sum())} cloud points at the outline (need {MIN_RIM_POINTS})",
                              used, int(rim.sum()))
    (a, b, c), _ = huber_fit(fourier_design(th_p[rim], 1), P[fin][rim, 2])   # a tilted plane in the angle
    t = theta[ok]
    z_out = a + b * np.cos(t) + c * np.sin(t)
    uv_out = np.c_[centre[0] + r[ok] * np.cos(t), centre[1] + r[ok] * np.sin(t)]
    rays = camera.unproject(uv_out)
    along = rays @ plane_R[2]
    c_z = float((camera.center - origin) @ plane_R[2])
    with np.errstate(divide="ignore", invalid="ignore"):
        s = (z_out - c_z) / along
    good = np.isfinite(s) & (s > 0)
    if good.mean() < MIN_RAY_FRACTION:
        return SilhouetteArea(float("nan"), "the outline's rays do not reach the rim depth", used, int(rim.sum()))
    xy = ((camera.center + rays[good] * s[good, None]) - origin) @ plane_R[:2].T
    return SilhouetteArea(_shoelace(xy), "ok", used, int(rim.sum()), float(a))


def cloud_scaled_series(times_s, silhouette_m2, cloud_m2, window_s: float) -> np.ndarray:
    """Module docstring step 4: silhouette_m2[k] x the median of cloud_m2 / silhouette_m2 over
    the frame sets within window_s / 2 of frame set k. NaN where frame set k has no silhouette
    or the window no ratio; a frame set without a cloud area of its own still gets a value."""
    t = np.asarray(times_s, float)
    sil = np.asarray(silhouette_m2, float)
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.asarray(cloud_m2, float) / sil
    fin = np.isfinite(ratio)
    out = np.full(len(t), np.nan)
    for i in np.flatnonzero(np.isfinite(sil)):
        near = fin & (np.abs(t - t[i]) <= 0.5 * window_s + 1e-12)
        if near.any():
            out[i] = sil[i] * float(np.median(ratio[near]))
    return out
