"""Two-object scoring of one ground camera's video: the canopy and payload centres per frame
(paper 000, Sec. III; the outlier filtering of its Sec. IV). Pure image processing: frames
in, pixel positions and statuses out; nothing here knows about takes, gimbals or files.

    segment_bodies(gray) -> (bodies, sensitivity)
    classify_system(bodies) -> (canopy, payload, status)
    darkest_spot(gray, centre_uv, window_px) -> (uv, SpotQuality)
    score_camera(read_gray, frame_indices, middle=None, config=None) -> ScoredTrack
    filter_outliers(time_s, uv, partner_uv=None) -> outlier mask

1. Segmentation: Canny edges of the lightly blurred frame, closed and filled into bodies,
   the sensitivity rising logarithmically (thresholds falling geometrically) from low until
   two large bodies appear, so that the faint risers are not yet edges when the canopy and
   payload first are. An enclosed region is filled only where it is darker than the sky
   around it (a triangle of sky framed by risers is no body), and an opening cuts thin
   attachments off the bodies.
2. Classification: the smaller body's area (the filled pixel count: the "size") is 1/20 to
   1/4 of the larger's, and it lies below (larger image v), the vertical test relaxable.
   Of three or more bodies the qualifying pair that is clearly the closest (or clearly
   nearest a prior position) is taken; otherwise the frame is "ambiguous", never a guess.
3. Darkest-spot tracker: a square window centred at the previous centre (150 % of the
   canopy-payload distance for the canopy, 50 % for the payload) resampled to 40 x 40,
   inverted, Gaussian filtered 20 times with 5 x 5, and a least-squares paraboloid through
   the peak's neighbourhood for the sub-pixel centre. Additions for sub-pixel accuracy
   (level_fraction = 0 gives the paper's plain inversion, biased 1-2 px by the sky gradient
   and the risers): the window is placed to the sub-pixel so that the previous centre falls
   on a grid pixel centre (no "peak locking" once re-centred), and the inverted window is
   levelled: a grey opening removes the thin risers, a plane fitted around the body removes
   the sky gradient, and only the body at the peak is kept, its anti-aliased edge intact.
4. score_camera: classified at a middle frame, tracked forward to the end and backward to
   the start; a body whose peak nears its window edge, jumps, fades, or meets the other is
   re-detected by segmentation; a lost body is searched for again and recovered.
5. filter_outliers: a Hampel filter (+- k scaled MADs about a local robust line) on each
   coordinate and on the canopy-payload difference; the caller flags, nothing is dropped.

Bodies are dark on a brighter sky: the take-level job hands in the frame's difference from a
fitted sky (core.tracking.sky_model), where any body is, whatever its colour or brightness,
and segments it by a threshold (segment_by "difference"). Pixel coordinates follow OpenCV: pixel centres at
integers, u right, v down.
"""
from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, field
from typing import Callable, Sequence

import numpy as np

from ..errors import InputError
from ..options import check_option_keys

# statuses, per body and frame
OK = "ok"
REDETECTED = "redetected"            # measured after a re-detection (or recovery) by segmentation
LOST = "lost"                        # not measured, no segmentation ran on this frame
NO_FRAME = "no frame"
NO_BODIES = "no bodies"
ONE_BODY = "one body"
SIZE_RATIO = "size ratio"
NOT_BELOW = "payload not below"
AMBIGUOUS = "ambiguous"              # written "ambiguous: N bodies, K pairs fit" / "..., no pair fits"
FADED = "no dark spot"               # classified, but the darkest spot there has no contrast

GRID_PX = 40                         # the darkest-spot window is resampled to GRID_PX x GRID_PX
BODIES = ("canopy", "payload")
MIN_NEIGHBOURS = 3                   # filter_outliers' window holds at least this many samples each side


@dataclass
class ScoringConfig:
    # segmentation
    min_area_px: float = 30.0            # a "large" body covers at least this many pixels
    max_area_fraction: float = 0.25      # ... and at most this fraction of the frame (not ground, clouds)
    reject_border: bool = True           # bodies cut by the frame edge have no true centroid
    blur_sigma: float = 1.0              # the light blur before Canny, px
    canny_high_max: float = 1000.0       # least sensitive Canny high threshold (L2 Sobel magnitude)
    canny_high_min: float = 10.0         # most sensitive one ...
    noise_floor: float = 4.0             # ... but never below this many times the frame's median gradient
    canny_low_ratio: float = 0.4         # hysteresis low threshold / high
    sensitivity_steps: int = 25          # thresholds on the geometric ladder from max to min
    close_px: int = 5                    # closing of the edge map before filling
    open_px: int = 5                     # opening of the filled bodies: cuts risers thinner than this
    hole_contrast: float = 8.0           # an enclosed region is filled when this much darker than around it
    segment_by: str = "edges"            # edges: the paper's Canny ladder; difference: a threshold on a frame
                                         # whose sky is level (core.tracking.sky_model), noise_sigmas of its noise
    noise_sigmas: float = 5.0            # difference: bodies differ from the sky by this many robust sigmas ...
    min_difference: float = 8.0          # ... and at least this many grey levels
    # classification
    size_ratio: tuple = (1 / 20, 1 / 4)  # payload area / canopy area
    require_below: bool = True           # payload below the canopy in the image (v larger)
    ambiguity_ratio: float = 1.5         # the best pair must beat the next by this factor
    # darkest-spot tracking
    canopy_window: float = 1.5           # window side / canopy-payload distance
    payload_window: float = 0.5
    min_window_px: int = 12
    filter_passes: int = 20
    filter_ksize: int = 5
    fit_px: int = 5                      # paraboloid neighbourhood (5 or 3)
    level_fraction: float = 0.5          # body kept above this fraction of the peak; 0: the paper's plain inversion
    open_grid_px: int = 5                # widest grey opening of the 40 x 40 window (risers); 0: none
    refine_passes: int = 1               # re-centred windows after the first measurement
    canopy_centre: str = "darkest-spot"  # darkest-spot: the paper's tracker; silhouette: the centroid of the
                                         # canopy's outline filled, found around the tracked spot (a striped
                                         # canopy's darkest spot lies on its darkest stripes)
    # re-detection triggers and recovery
    edge_fraction: float = 0.25          # peak within this fraction of the half window of its edge
    max_jump: float = 0.25               # move from the previous centre, fraction of the distance ...
    max_jump_px: float = 4.0             # ... but at least this many px
    min_contrast: float = 6.0            # filtered peak above the window's background, gray levels
    min_distance_px: float = 8.0         # canopy and payload closer than this: one has taken the other
    search_every: int = 1                # frames between segmentations while a body is lost

    @classmethod
    def from_dict(cls, d: dict | None) -> "ScoringConfig":
        d = check_option_keys(cls, d, "two-object scoring")
        if "size_ratio" in d:
            ratio = d["size_ratio"]
            if not (isinstance(ratio, (list, tuple)) and len(ratio) == 2 and 0 < ratio[0] < ratio[1]):
                raise InputError(f"size_ratio must be [smallest, largest] payload/canopy area ratio, not {ratio!r}",
                                 fix="give e.g. [0.05, 0.25]")
            d["size_ratio"] = (float(ratio[0]), float(ratio[1]))
        if int(d.get("search_every", 1)) < 1:
            raise InputError("search_every must be at least 1", fix="give 1 to search every frame")
        if d.get("canopy_centre", "darkest-spot") not in CANOPY_CENTRES:
            raise InputError(f"canopy_centre {d['canopy_centre']!r} is not one of {', '.join(CANOPY_CENTRES)}",
                             fix="darkest-spot: the paper's tracker; silhouette: the filled outline's centroid")
        if d.get("segment_by", "edges") not in SEGMENT_BY:
            raise InputError(f"segment_by {d['segment_by']!r} is not one of {', '.join(SEGMENT_BY)}",
                             fix="edges: the Canny ladder on the gray frame; difference: a frame whose sky is level")
        return cls(**d)

    def segmentation(self) -> dict:
        return {name: getattr(self, name) for name in _SEGMENTATION}

    def spot(self) -> dict:
        return {name: getattr(self, name) for name in _SPOT}


_SEGMENTATION = ("min_area_px", "max_area_fraction", "reject_border", "blur_sigma", "canny_high_max",
                 "canny_high_min", "noise_floor", "canny_low_ratio", "sensitivity_steps", "close_px", "open_px",
                 "hole_contrast", "segment_by", "noise_sigmas", "min_difference")
SEGMENT_BY = ("edges", "difference")
CANOPY_CENTRES = ("darkest-spot", "silhouette")
_SPOT = ("filter_passes", "filter_ksize", "fit_px", "level_fraction", "open_grid_px", "min_window_px")


@dataclass
class SegmentedBody:
    """One dark body segmented in a ground camera's frame (canopy or payload, not yet told apart)."""
    centroid: np.ndarray      # (2,) u, v of the filled body's centroid, px
    area: float               # filled pixel count: the "size" compared in classification
    bbox: tuple               # (x, y, w, h), px
    contour: np.ndarray       # (K, 1, 2) int32 outer contour (OpenCV)


@dataclass
class SpotQuality:
    contrast: float           # filtered peak above the window's background, gray levels
    edge_margin: float        # peak to the nearest window edge / half window: 0 at the edge, 1 at the centre
    padded: float             # fraction of the window outside the frame (filled with the window's median)
    window_px: int            # side of the window used, px


@dataclass
class ScoredTrack:
    frames: np.ndarray                 # (N,) the camera's frame indices, in the order given
    canopy_uv: np.ndarray              # (N, 2) px, NaN where not measured
    payload_uv: np.ndarray             # (N, 2)
    canopy_status: list                # (N,) status strings
    payload_status: list
    sensitivity: np.ndarray            # (N,) segmentation sensitivity in [0, 1] where it ran, else NaN
    n_bodies: np.ndarray               # (N,) large bodies segmented; -1 where segmentation did not run
    canopy_contrast: np.ndarray        # (N,) darkest-spot peak contrast, gray levels; NaN where not measured
    payload_contrast: np.ndarray
    canopy_padded: np.ndarray          # (N,) fraction of the window off the frame; NaN where not measured
    payload_padded: np.ndarray
    start_frame: int | None = None     # the frame the scoring started from; None: never classified
    config: ScoringConfig = field(default_factory=ScoringConfig)


# ---------------------------------------------------------------- segmentation

def segment_bodies(gray: np.ndarray, *, min_area_px: float = ScoringConfig.min_area_px,
                   max_area_fraction: float = ScoringConfig.max_area_fraction,
                   reject_border: bool = ScoringConfig.reject_border,
                   blur_sigma: float = ScoringConfig.blur_sigma,
                   canny_high_max: float = ScoringConfig.canny_high_max,
                   canny_high_min: float = ScoringConfig.canny_high_min,
                   noise_floor: float = ScoringConfig.noise_floor,
                   canny_low_ratio: float = ScoringConfig.canny_low_ratio,
                   sensitivity_steps: int = ScoringConfig.sensitivity_steps,
                   close_px: int = ScoringConfig.close_px, open_px: int = ScoringConfig.open_px,
                   hole_contrast: float = ScoringConfig.hole_contrast, segment_by: str = ScoringConfig.segment_by,
                   noise_sigmas: float = ScoringConfig.noise_sigmas,
                   min_difference: float = ScoringConfig.min_difference) -> tuple[list[SegmentedBody], float]:
    """The large bodies of an 8-bit gray frame, largest first, at the first sensitivity that
    gives at least two, and that sensitivity s in [0, 1] (Canny high threshold
    canny_high_max * (canny_high_min / canny_high_max) ** s). When none gives two: the
    bodies of the first sensitivity that gave one, or none and the highest sensitivity
    tried; NaN when none was tried (the frame's noise floor lies above every threshold).
    segment_by "difference": the bodies of a frame whose sky is level (see _by_difference)."""
    import cv2

    gray = _as_gray_u8(gray)
    H, W = gray.shape
    if segment_by == "difference":
        return _by_difference(gray, min_area_px, max_area_fraction * H * W, reject_border, close_px, open_px,
                              hole_contrast, noise_sigmas, min_difference), 1.0
    blurred = cv2.GaussianBlur(gray, (0, 0), blur_sigma) if blur_sigma > 0 else gray
    dx = cv2.Sobel(blurred, cv2.CV_16S, 1, 0)
    dy = cv2.Sobel(blurred, cv2.CV_16S, 0, 1)
    # sky dominates the frame, so the median gradient is the noise's: edges start above it
    median_grad = float(np.median(np.hypot(dx[::4, ::4].astype(np.float32), dy[::4, ::4].astype(np.float32))))
    high_floor = max(canny_high_min, noise_floor * median_grad)
    close_k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (close_px, close_px)) if close_px > 1 else None
    open_k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (open_px, open_px)) if open_px > 1 else None
    max_area = max_area_fraction * H * W

    best, best_s, last_s = [], math.nan, math.nan
    for s in np.linspace(0.0, 1.0, max(int(sensitivity_steps), 2)):
        high = canny_high_max * (canny_high_min / canny_high_max) ** s
        if high < high_floor:
            break
        last_s = float(s)
        edges = cv2.Canny(dx, dy, canny_low_ratio * high, high, L2gradient=True)
        if not edges.any():
            continue
        if close_k is not None:
            edges = cv2.morphologyEx(edges, cv2.MORPH_CLOSE, close_k)
        filled = _fill_dark_holes(edges, gray, min_area_px, hole_contrast)
        if open_k is not None:
            filled = cv2.morphologyEx(filled, cv2.MORPH_OPEN, open_k)
        bodies = _large_bodies(filled, min_area_px, max_area, reject_border)
        if len(bodies) > len(best):
            best, best_s = bodies, float(s)
        if len(bodies) >= 2:
            break
    return best, (best_s if best else last_s)


def _by_difference(gray: np.ndarray, min_area: float, max_area: float, reject_border: bool, close_px: int,
                   open_px: int, hole_contrast: float, noise_sigmas: float, min_difference: float) -> list[SegmentedBody]:
    """The large bodies of a frame whose sky is level at its brightest (sky_model.sky_contrast_gray):
    the pixels darker than the sky's level by noise_sigmas robust sigmas of the frame (the sky
    dominates it) and at least min_difference, opened (the risers cut off), closed (stripes of
    one canopy join), enclosed regions filled where darker than around them (not the sky framed
    by the risers)."""
    import cv2

    d = float(np.median(gray)) - gray.astype(np.float32)
    sigma = 1.4826 * float(np.median(np.abs(d)))
    mask = ((d > max(noise_sigmas * sigma, min_difference)) * 255).astype(np.uint8)
    # opened first: closed, the risers converging at the confluence would fill into a third body
    if open_px > 1:
        mask = cv2.morphologyEx(mask, cv2.MORPH_OPEN, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (open_px,) * 2))
    if close_px > 1:
        mask = cv2.morphologyEx(mask, cv2.MORPH_CLOSE, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (close_px,) * 2))
    filled = _fill_dark_holes(mask, gray, min_area, hole_contrast)
    return _large_bodies(filled, min_area, max_area, reject_border)


def _fill_dark_holes(edges: np.ndarray, gray: np.ndarray, min_area: float, hole_contrast: float) -> np.ndarray:
    """The closed edge map with the regions it encloses filled, those of min_area px or more
    only where their mean is darker than the median of the frame around them by
    hole_contrast: sky framed by the risers between canopy and payload is not a body."""
    import cv2

    H, W = edges.shape
    n, labels, stats, _ = cv2.connectedComponentsWithStats(255 - edges, connectivity=4)
    x, y, w, h, area = (stats[:, i] for i in range(5))
    enclosed = (x > 0) & (y > 0) & (x + w < W) & (y + h < H)
    enclosed[0] = False                          # label 0: the edges themselves
    fill = enclosed & (area < min_area)
    big = np.flatnonzero(enclosed & (area >= min_area))
    if len(big):
        mean = np.bincount(labels.ravel(), weights=gray.ravel(), minlength=n) / np.maximum(area, 1)
        for i in big:
            m = max(5, int(0.25 * max(w[i], h[i])))
            ya, yb, xa, xb = max(y[i] - m, 0), min(y[i] + h[i] + m, H), max(x[i] - m, 0), min(x[i] + w[i] + m, W)
            lab = labels[ya:yb, xa:xb]
            around = gray[ya:yb, xa:xb][(lab != i) & (lab != 0)]
            fill[i] = around.size == 0 or float(np.median(around)) - mean[i] >= hole_contrast
    return np.where(fill[labels] | (labels == 0), 255, 0).astype(np.uint8)


def _large_bodies(mask: np.ndarray, min_area: float, max_area: float, reject_border: bool) -> list[SegmentedBody]:
    import cv2

    H, W = mask.shape
    n, labels, stats, centroids = cv2.connectedComponentsWithStats(mask, connectivity=8)
    bodies = []
    for i in range(1, n):
        x, y, w, h, area = (int(v) for v in stats[i])
        if area < min_area or area > max_area:
            continue
        if reject_border and (x == 0 or y == 0 or x + w == W or y + h == H):
            continue
        sub = (labels[y:y + h, x:x + w] == i).astype(np.uint8)
        contours, _ = cv2.findContours(sub, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE, offset=(x, y))
        bodies.append(SegmentedBody(np.array(centroids[i], dtype=np.float64), float(area), (x, y, w, h),
                           max(contours, key=len)))
    bodies.sort(key=lambda b: -b.area)
    return bodies


# -------------------------------------------------------------- classification

def classify_system(bodies: Sequence[SegmentedBody], *, size_ratio=ScoringConfig.size_ratio,
                    require_below: bool = ScoringConfig.require_below,
                    ambiguity_ratio: float = ScoringConfig.ambiguity_ratio,
                    prior=None) -> tuple[SegmentedBody | None, SegmentedBody | None, str]:
    """(canopy, payload, status) from segmented bodies. A pair qualifies when the smaller
    body's area is within size_ratio of the larger's and (require_below) its centroid is
    below the larger's. Two bodies: "ok", or why not ("size ratio", "payload not below").
    Three or more: the qualifying pair with the shortest canopy-payload distance, or, with
    prior = (canopy_uv, payload_uv), the one nearest those positions; "ambiguous: N bodies,
    ..." when none qualifies or the best does not beat the next by ambiguity_ratio."""
    n = len(bodies)
    if n == 0:
        return None, None, NO_BODIES
    if n == 1:
        return None, None, ONE_BODY
    lo, hi = size_ratio
    pairs, failure = [], None           # (key, canopy, payload); the first reason a pair failed
    for i in range(n):
        for j in range(i + 1, n):
            big, small = (bodies[i], bodies[j]) if bodies[i].area >= bodies[j].area else (bodies[j], bodies[i])
            if not lo <= small.area / big.area <= hi:
                failure = failure or SIZE_RATIO
                continue
            if require_below and not small.centroid[1] > big.centroid[1]:
                failure = NOT_BELOW
                continue
            if prior is None:
                key = float(np.linalg.norm(big.centroid - small.centroid))
            else:
                key = float(np.linalg.norm(big.centroid - np.asarray(prior[0], float))
                            + np.linalg.norm(small.centroid - np.asarray(prior[1], float)))
            pairs.append((key, big, small))
    if n == 2:
        return (pairs[0][1], pairs[0][2], OK) if pairs else (None, None, failure)
    if not pairs:
        return None, None, f"{AMBIGUOUS}: {n} bodies, no pair fits"
    pairs.sort(key=lambda p: p[0])
    if len(pairs) > 1 and pairs[1][0] <= ambiguity_ratio * max(pairs[0][0], 1.0):
        return None, None, f"{AMBIGUOUS}: {n} bodies, {len(pairs)} pairs fit"
    return pairs[0][1], pairs[0][2], OK


# ------------------------------------------------------------ darkest spot

def darkest_spot(gray: np.ndarray, centre_uv, window_px: float, *, grid_px: int = GRID_PX,
                 filter_passes: int = ScoringConfig.filter_passes,
                 filter_ksize: int = ScoringConfig.filter_ksize, fit_px: int = ScoringConfig.fit_px,
                 level_fraction: float = ScoringConfig.level_fraction,
                 open_grid_px: int = ScoringConfig.open_grid_px,
                 min_window_px: int = ScoringConfig.min_window_px) -> tuple[np.ndarray, SpotQuality]:
    """Sub-pixel centre (u, v) of the dark body in the square window of side window_px
    (at least min_window_px) centred at centre_uv, and its quality. The window is resampled
    to grid_px x grid_px (INTER_AREA down, bilinear up: both put grid pixel i's centre at
    window pixel (i + 0.5) * scale - 0.5), inverted, levelled (level_fraction > 0),
    filtered filter_passes times, and the peak refined by a least-squares paraboloid.
    The part of a window off the frame is filled with the median of the part on it
    (SpotQuality.padded says how much); a window wholly off the frame gives NaN."""
    import cv2

    gray = _as_gray_u8(gray)
    H, W = gray.shape
    side = max(int(round(window_px)), int(min_window_px))
    scale = side / grid_px
    cu, cv_ = float(centre_uv[0]), float(centre_uv[1])
    nothing = np.full(2, np.nan), SpotQuality(0.0, 0.0, 1.0, side)
    if not (math.isfinite(cu) and math.isfinite(cv_)):
        return nothing
    # window centre (pu, pv), placed to the sub-pixel so that centre_uv falls on the centre of
    # grid pixel grid_px // 2: a peak found again where it was is fitted at a pixel centre,
    # where the paraboloid has no bias toward the grid ("peak locking")
    shift = (grid_px // 2 + 0.5) * scale - 0.5 - (side - 1) / 2
    pu, pv = cu - shift, cv_ - shift
    n = side + 3                                     # the crop: the window and an interpolation margin
    x0, y0 = int(math.floor(pu - (side - 1) / 2)) - 1, int(math.floor(pv - (side - 1) / 2)) - 1
    xa, xb, ya, yb = max(x0, 0), min(x0 + n, W), max(y0, 0), min(y0 + n, H)
    if xb <= xa or yb <= ya:
        return nothing
    on_frame = gray[ya:yb, xa:xb]
    wu = np.clip([pu - side / 2 + 0.5, pu + side / 2 + 0.5], 0, W)
    wv = np.clip([pv - side / 2 + 0.5, pv + side / 2 + 0.5], 0, H)
    padded = float(np.clip(1.0 - (wu[1] - wu[0]) * (wv[1] - wv[0]) / (side * side), 0.0, 1.0))
    if padded >= 1.0:
        return nothing
    if on_frame.shape != (n, n):
        crop = np.full((n, n), np.median(on_frame), dtype=np.float32)
        crop[ya - y0:yb - y0, xa - x0:xb - x0] = on_frame
    else:
        crop = on_frame.astype(np.float32)
    window = cv2.getRectSubPix(crop, (side, side), (pu - x0, pv - y0))
    interp = cv2.INTER_AREA if side >= grid_px else cv2.INTER_LINEAR
    grid = 255.0 - cv2.resize(window, (grid_px, grid_px), interpolation=interp)
    grid -= float(np.median(grid))
    if level_fraction > 0:
        grid = _level(grid, level_fraction, open_grid_px)
    for _ in range(int(filter_passes)):
        grid = cv2.GaussianBlur(grid, (filter_ksize, filter_ksize), 0)
    iy, ix = np.unravel_index(int(np.argmax(grid)), grid.shape)
    contrast = float(grid[iy, ix]) - (0.0 if level_fraction > 0 else float(np.median(grid)))
    dx, dy = _paraboloid_peak(grid, iy, ix, fit_px)
    gx, gy = ix + dx, iy + dy
    # grid pixel g -> window pixel (g + 0.5) * scale - 0.5 -> frame pixel
    uv = np.array([pu - (side - 1) / 2 + (gx + 0.5) * scale - 0.5,
                   pv - (side - 1) / 2 + (gy + 0.5) * scale - 0.5])
    margin = min(gx + 0.5, grid_px - 0.5 - gx, gy + 0.5, grid_px - 0.5 - gy) / (grid_px / 2)
    return uv, SpotQuality(contrast, float(max(margin, 0.0)), padded, side)


def silhouette_centroid(gray: np.ndarray, centre_uv, window_px: float, cfg: ScoringConfig) -> np.ndarray:
    """The centroid (u, v) of the body at `centre_uv` in a window of side window_px: the pixels
    darker than the sky (the window border's median) by cfg.noise_sigmas robust sigmas of the
    border and at least cfg.min_difference, closed, their holes filled, opened (the risers
    cut off); the piece holding the centre, else the largest. NaN when nothing is there."""
    import cv2

    H, W = gray.shape
    half = max(int(math.ceil(window_px / 2)), cfg.min_window_px // 2)
    cx, cy = int(round(centre_uv[0])), int(round(centre_uv[1]))
    x0, y0, x1, y1 = max(cx - half, 0), max(cy - half, 0), min(cx + half + 1, W), min(cy + half + 1, H)
    crop = gray[y0:y1, x0:x1].astype(np.float32)
    if crop.shape[0] < 5 or crop.shape[1] < 5:
        return np.full(2, np.nan)
    border = np.concatenate([crop[0], crop[-1], crop[:, 0], crop[:, -1]])
    sky = float(np.median(border))
    sigma = 1.4826 * float(np.median(np.abs(border - sky)))
    mask = ((sky - crop) > max(cfg.noise_sigmas * sigma, cfg.min_difference)).astype(np.uint8)
    if cfg.close_px > 1:
        mask = cv2.morphologyEx(mask, cv2.MORPH_CLOSE, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (cfg.close_px,) * 2))
    outer = np.zeros((mask.shape[0] + 2, mask.shape[1] + 2), np.uint8)
    outer[1:-1, 1:-1] = mask
    cv2.floodFill(outer, None, (0, 0), 2)                   # what the border reaches is outside
    mask = (outer[1:-1, 1:-1] != 2).astype(np.uint8)
    if cfg.open_px > 1:
        mask = cv2.morphologyEx(mask, cv2.MORPH_OPEN, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (cfg.open_px,) * 2))
    n, labels, stats, centroids = cv2.connectedComponentsWithStats(mask, connectivity=8)
    if n <= 1:
        return np.full(2, np.nan)
    at = labels[min(max(cy - y0, 0), mask.shape[0] - 1), min(max(cx - x0, 0), mask.shape[1] - 1)]
    pick = at if at > 0 else 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    return np.array([centroids[pick][0] + x0, centroids[pick][1] + y0], float)


def _level(grid: np.ndarray, level_fraction: float, open_grid_px: int) -> np.ndarray:
    """The inverted, median-subtracted window reduced to the body at its peak: a grey opening
    (the widest of open_grid_px, ..., 3 that keeps the peak) removes ridges thinner than
    its square (the risers); a plane fitted to the window around the body removes the sky
    gradient; the region above level_fraction of the peak that holds it, grown by one
    pixel so that its anti-aliased edge keeps its values, is kept and the rest zeroed (a
    cut subtracted from every pixel would lose the edge and bias the centre)."""
    import cv2

    top = float(grid.max())
    if top <= 0:
        return np.zeros_like(grid)
    for k in range(int(open_grid_px) | 1, 2, -2):
        opened = cv2.morphologyEx(grid, cv2.MORPH_OPEN, np.ones((k, k), np.uint8))
        if float(opened.max()) >= 0.8 * top:   # a flat canopy seen edge-on may be only a few pixels tall
            grid = opened
            break

    def peak_region(z: np.ndarray, grow: int) -> np.ndarray | None:
        peak = float(z.max())
        if peak <= 0:
            return None
        _, labels = cv2.connectedComponents((z > level_fraction * peak).astype(np.uint8), connectivity=8)
        iy, ix = np.unravel_index(int(np.argmax(z)), z.shape)
        region = (labels == labels[iy, ix]).astype(np.uint8)
        return cv2.dilate(region, np.ones((2 * grow + 1, 2 * grow + 1), np.uint8))

    region = peak_region(grid, 3)
    if region is None:
        return np.zeros_like(grid)
    yy, xx = np.nonzero(region == 0)
    if len(yy) > 20:
        A = np.column_stack([np.ones(len(xx)), xx, yy]).astype(np.float64)
        coef, *_ = np.linalg.lstsq(A, grid[yy, xx].astype(np.float64), rcond=None)
        Y, X = np.mgrid[0:grid.shape[0], 0:grid.shape[1]]
        grid = (grid - (coef[0] + coef[1] * X + coef[2] * Y)).astype(np.float32)
    region = peak_region(grid, 1)
    if region is None:
        return np.zeros_like(grid)
    return np.where(region > 0, np.maximum(grid, 0.0), 0.0).astype(np.float32)


def _paraboloid_peak(z: np.ndarray, iy: int, ix: int, fit_px: int) -> tuple[float, float]:
    """Sub-pixel offset (dx, dy) of the maximum of the least-squares paraboloid
    a + bx + cy + dx^2 + exy + fy^2 through the fit_px x fit_px (5, else 3) neighbourhood of
    (iy, ix); (0, 0) where no neighbourhood fits or the surface has no maximum in it."""
    H, W = z.shape
    for size in ((5, 3) if fit_px >= 5 else (3,)):
        r = size // 2
        if r <= iy < H - r and r <= ix < W - r:
            break
    else:
        return 0.0, 0.0
    yy, xx = np.mgrid[-r:r + 1, -r:r + 1]
    x, y = xx.ravel().astype(np.float64), yy.ravel().astype(np.float64)
    A = np.column_stack([np.ones_like(x), x, y, x * x, x * y, y * y])
    coef, *_ = np.linalg.lstsq(A, z[iy - r:iy + r + 1, ix - r:ix + r + 1].astype(np.float64).ravel(), rcond=None)
    _, b, c, d, e, f = coef
    hess = np.array([[2 * d, e], [e, 2 * f]])
    if not (hess[0, 0] < 0 and np.linalg.det(hess) > 0):
        return 0.0, 0.0
    off = np.linalg.solve(hess, [-b, -c])
    if np.any(np.abs(off) > r):
        return 0.0, 0.0
    return float(off[0]), float(off[1])


# ------------------------------------------------------------ whole camera

def body_window_px(name: str, distance: float, cfg: ScoringConfig) -> float:
    """The side of a body's tracking window at a canopy-payload distance (px) in the image."""
    return (cfg.canopy_window if name == "canopy" else cfg.payload_window) * distance


def measure_body(gray: np.ndarray, centre, window_px: float, name: str, cfg: ScoringConfig):
    """A body near `centre`: the darkest spot, re-centred cfg.refine_passes times; (first,
    final) as (uv, SpotQuality) pairs, the canopy's final position its silhouette's centroid
    where cfg.canopy_centre says so."""
    first = darkest_spot(gray, centre, window_px, **cfg.spot())
    uv, q = first
    for _ in range(cfg.refine_passes):
        if not np.all(np.isfinite(uv)):
            break
        uv, q = darkest_spot(gray, uv, window_px, **cfg.spot())
    if name == "canopy" and cfg.canopy_centre == "silhouette" and np.all(np.isfinite(uv)):
        uv = silhouette_centroid(gray, uv, window_px, cfg)
    return first, (uv, q)


def score_camera(read_gray: Callable[[int], np.ndarray | None], frame_indices: Sequence[int], *,
                 middle: int | None = None, config: ScoringConfig | None = None) -> ScoredTrack:
    """Canopy and payload centres on every frame of one camera. read_gray(k) gives frame k as
    an 8-bit gray image (colour is converted), or None where the frame is missing. Scoring
    starts at `middle` (a frame index; default the middle of frame_indices) or, where the
    system does not classify there, at the nearest frame where it does, and runs from there
    forward to the end and backward to the first frame."""
    cfg = config or ScoringConfig()
    frames = np.asarray(list(frame_indices), dtype=np.int64)
    n = len(frames)
    nan2, nan1 = np.full((n, 2), np.nan), np.full(n, np.nan)
    track = ScoredTrack(frames=frames, canopy_uv=nan2.copy(), payload_uv=nan2.copy(),
                        canopy_status=[LOST] * n, payload_status=[LOST] * n, sensitivity=nan1.copy(),
                        n_bodies=np.full(n, -1, dtype=np.int64), canopy_contrast=nan1.copy(),
                        payload_contrast=nan1.copy(), canopy_padded=nan1.copy(), payload_padded=nan1.copy(),
                        config=cfg)
    if n == 0:
        return track
    if middle is None:
        m = n // 2
    else:
        where = np.flatnonzero(frames == int(middle))
        if len(where) == 0:
            raise InputError(f"the start frame {middle} is not among the camera's frames "
                             f"({frames.min()}..{frames.max()})", frame=int(middle),
                             fix="give a frame the camera recorded, or none for the middle one")
        m = int(where[0])
    scorer = _Scorer(read_gray, track, cfg)
    outward = [m] + [p for step in range(1, n) for p in (m + step, m - step) if 0 <= p < n]
    for count, pos in enumerate(outward):
        if count % cfg.search_every:
            continue
        state = scorer.detect(pos, prior=None)
        if state is not None:
            track.start_frame = int(frames[pos])
            for name in BODIES:
                _status_list(track, name)[pos] = OK
            scorer.run(range(pos + 1, n), state.copy())
            scorer.run(range(pos - 1, -1, -1), state.copy())
            break
    return track


def _status_list(track: ScoredTrack, name: str) -> list:
    return getattr(track, f"{name}_status")


class _State(dict):
    """What the tracker knows going into a frame: per body its position (None while lost)
    and its last known one ('last_canopy', 'last_payload'), and the last canopy-payload
    'distance' (which sizes both windows)."""

    def copy(self) -> "_State":
        return _State({k: (np.array(v, dtype=float) if isinstance(v, np.ndarray) else v) for k, v in self.items()})

    def set(self, name: str, uv) -> None:
        self[name] = uv
        if uv is not None:
            self[f"last_{name}"] = uv
        if self.get("canopy") is not None and self.get("payload") is not None:
            self["distance"] = float(np.linalg.norm(self["canopy"] - self["payload"]))


class _Scorer:
    def __init__(self, read_gray, track: ScoredTrack, cfg: ScoringConfig):
        self.read_gray, self.track, self.cfg = read_gray, track, cfg
        self._held: tuple[int, np.ndarray | None] | None = None      # one frame at a time

    def image(self, pos: int) -> np.ndarray | None:
        if self._held is None or self._held[0] != pos:
            k = int(self.track.frames[pos])
            img = self.read_gray(k)
            try:
                self._held = (pos, None if img is None else _as_gray_u8(img))
            except InputError as e:
                raise InputError(e.what, frame=k, fix=e.fix) from None
        return self._held[1]

    def measure(self, img, centre, window_px, name: str = "payload"):
        return measure_body(img, centre, window_px, name, self.cfg)

    def record(self, pos: int, name: str, status: str, uv=None, quality: SpotQuality | None = None):
        t = self.track
        getattr(t, f"{name}_uv")[pos] = np.nan if uv is None else uv
        _status_list(t, name)[pos] = status
        getattr(t, f"{name}_contrast")[pos] = math.nan if quality is None else quality.contrast
        getattr(t, f"{name}_padded")[pos] = math.nan if quality is None else quality.padded

    def window(self, name: str, distance: float) -> float:
        return body_window_px(name, distance, self.cfg)

    def detect(self, pos: int, prior) -> _State | None:
        """Segment and classify frame `pos`; when the system is found, measure both bodies
        there (status REDETECTED) and return the new state. Otherwise record the reason for
        both bodies (the caller overwrites those it still tracks) and return None."""
        img = self.image(pos)
        if img is None:
            for name in BODIES:
                self.record(pos, name, NO_FRAME)
            return None
        cfg = self.cfg
        bodies, sensitivity = segment_bodies(img, **cfg.segmentation())
        self.track.sensitivity[pos] = sensitivity
        self.track.n_bodies[pos] = len(bodies)
        canopy, payload, status = classify_system(bodies, size_ratio=cfg.size_ratio, require_below=cfg.require_below,
                                                  ambiguity_ratio=cfg.ambiguity_ratio, prior=prior)
        if status == OK:
            distance = float(np.linalg.norm(canopy.centroid - payload.centroid))
            found = {}
            for name, body in (("canopy", canopy), ("payload", payload)):
                _, (uv, q) = self.measure(img, body.centroid, self.window(name, distance), name)
                if not (np.all(np.isfinite(uv)) and q.contrast >= cfg.min_contrast):
                    status = FADED
                    break
                found[name] = (uv, q)
            if status == OK:
                state = _State(distance=distance)
                for name, (uv, q) in found.items():
                    self.record(pos, name, REDETECTED, uv, q)
                    state.set(name, uv)
                return state
        for name in BODIES:
            self.record(pos, name, status)
        return None

    def run(self, positions, state: _State) -> None:
        """Track frame by frame through `positions` from `state`."""
        cfg = self.cfg
        lost_frames = 0
        for pos in positions:
            img = self.image(pos)
            if img is None:
                for name in BODIES:
                    self.record(pos, name, NO_FRAME)
                continue
            d = state["distance"]
            passed, failed = {}, []
            for name in BODIES:
                prev = state.get(name)
                if prev is None:
                    failed.append(name)
                    continue
                (_, first), (uv, q) = self.measure(img, prev, self.window(name, d), name)
                if (np.all(np.isfinite(uv)) and q.contrast >= cfg.min_contrast
                        and first.edge_margin >= cfg.edge_fraction
                        and np.linalg.norm(uv - prev) <= max(cfg.max_jump * d, cfg.max_jump_px)):
                    passed[name] = (uv, q)
                else:
                    failed.append(name)
            if len(passed) == 2 and np.linalg.norm(passed["canopy"][0] - passed["payload"][0]) < cfg.min_distance_px:
                passed, failed = {}, list(BODIES)
            if not failed:
                for name, (uv, q) in passed.items():
                    self.record(pos, name, OK, uv, q)
                    state.set(name, uv)
                lost_frames = 0
                continue
            # a body that failed just now is re-detected at once; one already lost is
            # searched for every search_every frames
            newly_failed = any(state.get(name) is not None for name in failed)
            lost_frames = 0 if newly_failed else lost_frames + 1
            searched = newly_failed or lost_frames % cfg.search_every == 0
            if searched:
                prior = tuple(passed[nm][0] if nm in passed else state.get(f"last_{nm}") for nm in BODIES)
                found = self.detect(pos, prior=None if any(p is None for p in prior) else prior)
                if found is not None:
                    state.update(found)
                    lost_frames = 0
                    continue
            for name in BODIES:
                if name in passed:
                    self.record(pos, name, OK, *passed[name])
                    state.set(name, passed[name][0])
                else:
                    if not searched:
                        self.record(pos, name, LOST)
                    state.set(name, None)


# ------------------------------------------------------------ outlier filter

def filter_outliers(time_s, uv, *, partner_uv=None, window_s: float = 0.5, n_sigmas: float = 4.0,
                    min_scale_px: float = 0.5) -> np.ndarray:
    """(N,) bool: the samples of the pixel history uv (N, 2) that are outliers. A Hampel
    filter about a local robust line: a sample is an outlier when a coordinate lies more than
    n_sigmas robust standard deviations (1.4826 MAD of the window's residuals, at least
    min_scale_px) from the Theil-Sen line through the samples within window_s / 2 of it, at
    least MIN_NEIGHBOURS on each side where there are (a line, not a median, so that the
    steady drift of a wandering camera and the one-sided windows at the ends flag nothing). With partner_uv (the other body's history), the
    same test on uv - partner_uv, which is free of the camera's pointing motion; a sample
    flagged there is charged to this body when its own deviation is at least the partner's.
    NaN samples are never outliers and take no part."""
    t = np.asarray(time_s, dtype=np.float64)
    x = np.asarray(uv, dtype=np.float64).reshape(len(t), -1)
    own_dev, own_scale = _local_line_deviation(t, x, window_s)
    out = _exceeds(own_dev, own_scale, n_sigmas, min_scale_px)
    if partner_uv is not None:
        y = np.asarray(partner_uv, dtype=np.float64).reshape(len(t), -1)
        other_dev, _ = _local_line_deviation(t, y, window_s)
        diff_dev, diff_scale = _local_line_deviation(t, x - y, window_s)
        charged = np.nan_to_num(np.linalg.norm(own_dev, axis=1)) >= np.nan_to_num(np.linalg.norm(other_dev, axis=1))
        out |= _exceeds(diff_dev, diff_scale, n_sigmas, min_scale_px) & charged
    return out


def _local_line_deviation(t: np.ndarray, x: np.ndarray, window_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Per sample and column: its deviation from the Theil-Sen line (median pairwise slope,
    median intercept) through the finite samples within window_s / 2 of it, and the scaled
    MAD of those samples' residuals; NaN where the sample is not finite."""
    good = np.isfinite(t) & np.all(np.isfinite(x), axis=1)
    dev = np.full_like(x, np.nan)
    scale = np.full_like(x, np.nan)
    idx = np.flatnonzero(good)
    order = idx[np.argsort(t[idx], kind="stable")]
    tg, xg = t[order], x[order]
    k_all = np.arange(len(order))
    lo = np.minimum(np.searchsorted(tg, tg - window_s / 2, side="left"), np.maximum(k_all - MIN_NEIGHBOURS, 0))
    hi = np.minimum(np.maximum(np.searchsorted(tg, tg + window_s / 2, side="right"), k_all + MIN_NEIGHBOURS + 1),
                    len(order))
    if len(order) == 0:
        return dev, scale
    n_win = hi - lo
    width = int(n_win.max())
    i, j = np.triu_indices(width, 1)
    offsets = np.arange(width)
    block = max(1, 2_000_000 // max(len(i) * x.shape[1], 1))     # bounded memory for long windows
    for start in range(0, len(order), block):
        ks = np.arange(start, min(start + block, len(order)))
        at = np.minimum(lo[ks, None] + offsets[None, :], len(tg) - 1)
        valid = offsets[None, :] < n_win[ks, None]
        tw = np.where(valid, tg[at] - tg[ks, None], np.nan)                   # (n, width)
        xw = np.where(valid[..., None], xg[at], np.nan)                       # (n, width, C)
        dt = tw[:, j] - tw[:, i]
        with np.errstate(invalid="ignore", divide="ignore"), warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)                  # all-NaN slices
            slopes = (xw[:, j] - xw[:, i]) / np.where(dt > 0, dt, np.nan)[..., None]   # repeated times: none
            slope = np.nan_to_num(np.nanmedian(slopes, axis=1))
            detrended = xw - slope[:, None, :] * tw[..., None]
            line = np.nanmedian(detrended, axis=1)
            dev[order[ks]] = xg[ks] - line
            scale[order[ks]] = 1.4826 * np.nanmedian(np.abs(detrended - line[:, None, :]), axis=1)
    return dev, scale


def _exceeds(dev, scale, n_sigmas, min_scale) -> np.ndarray:
    with np.errstate(invalid="ignore"):
        return np.any(np.abs(dev) / np.maximum(scale, min_scale) > n_sigmas, axis=1)


# ------------------------------------------------------------ helpers

def _as_gray_u8(img) -> np.ndarray:
    import cv2

    a = np.asarray(img)
    if a.ndim == 3 and a.shape[2] in (3, 4):
        a = cv2.cvtColor(a, cv2.COLOR_BGR2GRAY if a.shape[2] == 3 else cv2.COLOR_BGRA2GRAY)
    if a.ndim != 2 or a.dtype != np.uint8:
        raise InputError(f"a frame for two-object scoring must be an 8-bit gray or colour image, "
                         f"not {a.dtype} of shape {a.shape}", fix="convert the footage to 8 bits")
    return a
