"""Canopy twist and relative position from the payload's upward camera by colour segmentation
(paper 000, Sec. II): a red and a green panel on the canopy, off its centre on opposite sides
along the canopy's body x axis (red toward +x).

Per frame and per colour, one function per step:

1. grayscale: the colour's chroma along its hue (for red the paper's R - (G + B) / 2, for
   green G - (R + B) / 2; any hue the same way: PANEL_HUES, or degrees). The panel is found
   in that less the chroma across the hue, floored at 0: yellow fabric (60 deg from red and
   from green) scores half a red panel in R - (G + B) / 2 and 0 here; the sub-pixel moments
   (step 5) use the chroma along the hue, which is linear in a pixel's mix of colours;
2. contrast stretch: the background (the image median) to 0 and the colour's peak (the
   maximum of the 3x3 median-filtered grayscale) to 1; a peak under MIN_COLOUR of full scale,
   or less than MIN_CONTRAST above the background, means the colour is not in the frame;
3. threshold at half;
4. erode/dilate (an opening of growing size) until a single isolated body remains, the
   largest concentration of the colour; the body is then the thresholded component that
   holds it (the opening only chooses it). Other sizeable pieces near it are counted; pieces
   whose convex hull adds at most REJOIN_MAX_GAP of their area are one panel cut by a riser
   (rejoined: the hull is the body, the gap's pixels fully covered);
5. centroid and second central moments of the body from the grayscale's sub-pixel coverage
   (anti-aliased edges weigh what they cover), each pixel at its undistorted normalized
   coordinates and weighted by its area there, so that the wide-angle lens's distortion
   biases neither the centroid nor the axes;
6. principal axes from the second central moments.

Then the canopy centre is the midpoint of the two panels' centroids (normalized undistorted
x, y: dx, dy in metres = x, y times the trailing distance; u, v = that point through the
distorted camera). The twist is the direction from the green centroid to the red one, in
(-180, 180] deg, zero when red lies along camera +x from green, positive toward camera +y.
It needs nothing of the panels' shapes or layout: on the paper's canopy (panels on opposite
sides along the body x axis) it is the two panels' major axis; where a panel is a square cell
beside a wide one, their major axis says nothing of the direction between them.

A frame that cannot be measured is flagged and its values left empty, never guessed:
"no red panel" / "no green panel" (colour absent), "panel at image edge" (cut by the frame),
"glare" (washed-out pixels, every channel clipped, on a panel or along more than
GLARE_TOUCH_FRACTION of its outline: there the panel's colour is lost; one clipped channel
of a vivid panel, or clipped white fabric beside it, is not glare),
"occluded" (a panel in pieces that do not rejoin; over the take, flag_inconsistent: a panel's area,
elongation or own axis relative to the twist, or the panels' separation, departs from the
neighbouring frames', all constant while the canopy keeps its distance).

The panels are taken to lie in a plane parallel to the image plane (the camera looking up
the canopy axis), where the undistorted image is a scaled copy of them (the synthetic take's
geometry). A canopy tilted by tau foreshortens them: the twist can then be off by up to
about (1 - cos tau) / 2 rad (0.11 deg at 5 deg of tilt).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from ..geometry.camera import Camera
from ..errors import InputError
from .hints import GUIDED, MANUAL

OK = "ok"
NO_RED = "no red panel"
NO_GREEN = "no green panel"
AT_EDGE = "panel at image edge"
GLARE = "glare"
OCCLUDED = "occluded"

MIN_COLOUR = 0.10        # the colour's peak grayscale (e.g. R - (G+B)/2), fraction of full scale
MIN_CONTRAST = 0.10      # colour peak above the background, fraction of full scale
THRESHOLD = 0.5          # of the stretched grayscale
SEAM_PX = 2              # seams between a panel's cells up to this wide are bridged (a 3x3 closing)
MAX_OPENINGS = 12        # erode/dilate steps before the largest body is taken as it is
PIECE_FRACTION = 0.05    # a thresholded component this size of the body's, near it, is a piece
REJOIN_MAX_GAP = 0.25    # pieces whose convex hull adds at most this share of their area are one panel
SOFT_FULL = 0.85         # a pixel at 85 % of the panel's own level counts as fully covered
SATURATED = 0.98         # of full scale: a pixel with every channel this high is washed out
GLARE_TOUCH_FRACTION = 0.05  # washed-out pixels along this share of a panel's outline flag glare
# hues (degrees, the chromatic plane's angle from red toward green) of the panel colours by name
PANEL_HUES = {"red": 0.0, "orange": 30.0, "yellow": 60.0, "green": 120.0, "cyan": 180.0, "blue": 240.0,
              "magenta": 300.0}
DEFAULT_PANELS = ("red", "green")

_K3 = np.ones((3, 3), np.uint8)


# ---- camera maps ------------------------------------------------------------------------------
@dataclass
class UndistortionMaps:
    """Per pixel centre of a camera: undistorted normalized coordinates (H, W, 2) and the
    pixel's area there (H, W, normalized units squared)."""
    camera: Camera
    xy: np.ndarray
    area: np.ndarray


def undistortion_maps(camera: Camera) -> UndistortionMaps:
    """The camera's maps: xy from Camera.unproject, area = 1 / (fx fy |det J|) with J the
    Jacobian of Camera.distort_normalized there."""
    W, H = camera.width, camera.height
    uu, vv = np.meshgrid(np.arange(W, dtype=float), np.arange(H, dtype=float))
    rays = camera.unproject(np.stack([uu, vv], -1))
    with np.errstate(invalid="ignore", divide="ignore"):
        xy = rays[..., :2] / rays[..., 2:]
    h = 1e-6
    dist = camera.distort_normalized
    jx = (dist(xy + [h, 0]) - dist(xy - [h, 0])) / (2 * h)
    jy = (dist(xy + [0, h]) - dist(xy - [0, h])) / (2 * h)
    det = np.abs(jx[..., 0] * jy[..., 1] - jy[..., 0] * jx[..., 1])
    with np.errstate(invalid="ignore", divide="ignore"):
        area = 1.0 / (camera.fx * camera.fy * det)
    area = np.where(np.isfinite(area) & np.all(np.isfinite(xy), -1), area, 0.0)   # beyond a fold: no weight
    return UndistortionMaps(camera, np.nan_to_num(xy), area)


# ---- steps ------------------------------------------------------------------------------------
def rgb_from_frame(frame: np.ndarray, full_scale: float | None = None) -> np.ndarray:
    """A BGR frame (as core.footage.frames gives it) as float32 RGB with full scale at 1."""
    if frame.ndim != 3 or frame.shape[2] < 3:
        raise InputError("the upward camera's frames must be colour (red and green panels)",
                         fix="give the camera's colour footage, not a grayscale export")
    if full_scale is None:
        full_scale = {np.dtype(np.uint8): 255.0, np.dtype(np.uint16): 65535.0}.get(frame.dtype, 1.0)
    return (frame[:, :, 2::-1].astype(np.float32) / np.float32(full_scale))


def panel_hue_deg(colour: str) -> float:
    """A panel colour's hue: a name of PANEL_HUES or a number of degrees."""
    name = str(colour).strip().lower()
    if name in PANEL_HUES:
        return PANEL_HUES[name]
    try:
        return float(name) % 360.0
    except ValueError:
        raise InputError(f"panel colour {colour!r} is not a colour name or a hue in degrees",
                         fix=f"use two of {', '.join(PANEL_HUES)} (or hues in degrees), e.g. --panels red,green") from None


def check_panels(panels) -> tuple[str, str]:
    """The two panel colours (first: the panel the twist points to), checked."""
    panels = tuple(str(p).strip().lower() for p in panels)
    if len(panels) != 2:
        raise InputError(f"the upward camera needs two panel colours, got {len(panels)}: {', '.join(panels)}",
                         fix="give two, e.g. --panels red,green")
    a, b = (panel_hue_deg(p) for p in panels)
    if abs(wrap_deg(a - b)) < 60.0:
        raise InputError(f"panel colours {panels[0]} and {panels[1]} are hues {abs(wrap_deg(a - b)):.0f} deg apart",
                         fix="choose two colours at least 60 deg of hue apart (e.g. red and green)")
    return panels


def hue_components(rgb: np.ndarray, hue_deg: float) -> tuple[np.ndarray, np.ndarray]:
    """The colour's chroma along hue_deg and across it (the chromatic plane: the red axis
    R - (G + B) / 2 and (sqrt 3 / 2)(G - B) turned by the hue). Along red it is the paper's
    R - (G + B) / 2, along green G - (R + B) / 2; both are linear in the pixel's mix of colours."""
    alpha = rgb[..., 0] - 0.5 * (rgb[..., 1] + rgb[..., 2])
    beta = np.float32(math.sqrt(3) / 2) * (rgb[..., 1] - rgb[..., 2])
    h = math.radians(hue_deg)
    along = np.float32(math.cos(h)) * alpha + np.float32(math.sin(h)) * beta
    across = np.float32(-math.sin(h)) * alpha + np.float32(math.cos(h)) * beta
    return along, across


def selective_grayscale(along: np.ndarray, across: np.ndarray) -> np.ndarray:
    """For finding the panel: chroma along the hue less the chroma across it, floored at 0:
    bright for the hue, 0 for neutral fabric, sky, risers and hues 45 deg or more away."""
    return np.maximum(along - np.abs(across), 0.0)


@dataclass
class Stretch:
    image: np.ndarray      # stretched grayscale, clipped to [0, 1]
    low: float
    high: float

    @property
    def contrast(self) -> float:
        return self.high - self.low


def contrast_stretch(gray: np.ndarray) -> Stretch:
    """Background (median) to 0, the colour's peak (max of the 3x3 median filter: one hot
    pixel is not a peak) to 1."""
    import cv2

    low = float(np.median(gray))
    high = float(cv2.medianBlur(np.ascontiguousarray(gray, np.float32), 3).max())
    span = max(high - low, 1e-6)
    return Stretch(np.clip((gray - low) / span, 0, 1), low, high)


def threshold(stretched: np.ndarray, level: float = THRESHOLD) -> np.ndarray:
    """The pixels at `level` or above, closed over seams up to SEAM_PX wide: a panel sewn from
    several cells is one body, a riser across it (wider) still cuts it."""
    import cv2

    size = 2 * (SEAM_PX // 2) + 1      # odd: an even kernel's anchor shifts the body by half a pixel
    kernel = cv2.getStructuringElement(cv2.MORPH_RECT, (size, size))
    return cv2.morphologyEx((stretched >= level).astype(np.uint8), cv2.MORPH_CLOSE, kernel)


@dataclass
class ColourBody:
    """The isolated body of one colour: its thresholded component (mask), how many openings
    isolated it, and the sizeable thresholded pieces near it, itself included."""
    mask: np.ndarray
    openings: int
    pieces: int
    pieces_mask: np.ndarray | None = None     # the body and the pieces counted, together

    @property
    def area_px(self) -> int:
        return int(self.mask.sum())


def isolate_body(binary: np.ndarray) -> ColourBody | None:
    """Erode/dilate until a single isolated body remains (the paper's step); None when the
    threshold found nothing."""
    import cv2

    n, labels, stats, _ = cv2.connectedComponentsWithStats(binary, connectivity=8)
    if n <= 1:
        return None
    current, openings = binary, 0
    while True:
        m, lab_c, st_c, _ = cv2.connectedComponentsWithStats(current, connectivity=8)
        if m == 2 or openings >= MAX_OPENINGS:
            break
        if m == 1:   # this opening removed everything: the previous one's largest body
            openings -= 1
            current = binary if openings == 0 else cv2.dilate(cv2.erode(binary, _K3, iterations=openings), _K3,
                                                              iterations=openings)
            m, lab_c, st_c, _ = cv2.connectedComponentsWithStats(current, connectivity=8)
            break
        openings += 1
        current = cv2.dilate(cv2.erode(binary, _K3, iterations=openings), _K3, iterations=openings)
    biggest = 1 + int(np.argmax(st_c[1:, cv2.CC_STAT_AREA]))
    overlap = np.bincount(labels[lab_c == biggest], minlength=n)
    overlap[0] = 0
    keep = int(np.argmax(overlap))
    mask = labels == keep
    area = stats[keep, cv2.CC_STAT_AREA]
    x, y, w, h = stats[keep, :4]
    reach = max(w, h)
    counted = [keep]
    for i in range(1, n):
        if i == keep or stats[i, cv2.CC_STAT_AREA] < max(4, PIECE_FRACTION * area):
            continue
        xi, yi, wi, hi = stats[i, :4]
        if xi <= x + w + reach and xi + wi >= x - reach and yi <= y + h + reach and yi + hi >= y - reach:
            counted.append(i)
    return ColourBody(mask, openings, len(counted), np.isin(labels, counted))


def rejoined(body: ColourBody) -> tuple[ColourBody, np.ndarray] | None:
    """A panel cut into pieces by a thin occluder (a riser across it), made whole again: the
    convex hull of its pieces, when that adds at most REJOIN_MAX_GAP of their area (a strip,
    not a missing part). With the pixels of the hull the pieces leave out, which then count
    as fully covered. None when the pieces do not close up so."""
    import cv2

    if body.pieces < 2 or body.pieces_mask is None:
        return None
    ys, xs = np.nonzero(body.pieces_mask)
    hull = cv2.convexHull(np.column_stack([xs, ys]).astype(np.int32))
    filled = np.zeros(body.mask.shape, np.uint8)
    cv2.fillConvexPoly(filled, hull, 1)
    filled = filled.astype(bool) | body.pieces_mask
    if filled.sum() > (1 + REJOIN_MAX_GAP) * body.pieces_mask.sum():
        return None
    gap = cv2.erode(filled.astype(np.uint8), _K3).astype(bool) & ~body.pieces_mask
    return ColourBody(filled, body.openings, 1, filled), gap


def coverage_weights(gray: np.ndarray, body: ColourBody, covered: np.ndarray | None = None
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(rows, cols, weights) of the body's pixels and their 2-pixel surround: the fraction of
    each pixel the panel covers, from the grayscale between the surround's level (median of
    a ring 4-5 px out) and the panel's own (median of its interior), full from SOFT_FULL of
    the way up (so the panel's shading does not weigh its interior unevenly); full too on the
    `covered` pixels (a rejoined panel's gap)."""
    import cv2

    rows, cols = np.nonzero(body.mask)
    H, W = gray.shape
    y0, y1 = max(rows.min() - 8, 0), min(rows.max() + 9, H)
    x0, x1 = max(cols.min() - 8, 0), min(cols.max() + 9, W)
    m = body.mask[y0:y1, x0:x1].astype(np.uint8)
    g = gray[y0:y1, x0:x1]
    inner = cv2.erode(m, _K3, iterations=2).astype(bool)
    if not inner.any():
        inner = m.astype(bool)
    near = cv2.dilate(m, _K3, iterations=2).astype(bool)
    ring = cv2.dilate(m, _K3, iterations=5).astype(bool) & ~cv2.dilate(m, _K3, iterations=3).astype(bool)
    hi = float(np.median(g[inner]))
    lo = float(np.median(g[ring])) if ring.any() else float(np.median(gray))
    r, c = np.nonzero(near)
    w = np.clip((g[r, c] - lo) / max(SOFT_FULL * (hi - lo), 1e-6), 0, 1)
    if covered is not None:
        w = np.where(covered[r + y0, c + x0], 1.0, w)
    return r + y0, c + x0, w.astype(np.float64)


@dataclass
class Panel:
    """One colour's panel, in undistorted normalized coordinates (x right, y down)."""
    colour: str
    area: float                 # normalized units squared (x trailing distance squared: m^2)
    centroid: np.ndarray        # (x, y)
    cov: np.ndarray             # 2x2 second central moments
    area_px: int
    pieces: int
    openings: int
    at_edge: bool
    contrast: float
    mask: np.ndarray | None = field(default=None, repr=False)   # the body (H, W); measure_frame drops it
    rejoined: bool = False      # cut by a thin occluder and made whole (rejoined)

    @property
    def axes(self) -> tuple[float, float, float]:
        return principal_axes(self.cov)

    @property
    def elongation(self) -> float:
        _, major, minor = self.axes
        return major / max(minor, 1e-12)


def weighted_moments(rows, cols, weights, maps: UndistortionMaps) -> tuple[float, np.ndarray, np.ndarray]:
    """(area, centroid, second central moments) of weighted pixels at their undistorted
    normalized coordinates, each weighted by its area there."""
    xy = maps.xy[rows, cols]
    a = weights * maps.area[rows, cols]
    m0 = float(a.sum())
    if not m0 > 0:
        return 0.0, np.full(2, np.nan), np.full((2, 2), np.nan)
    c = (a[:, None] * xy).sum(0) / m0
    d = xy - c
    cov = np.array([[np.sum(a * d[:, 0] ** 2), np.sum(a * d[:, 0] * d[:, 1])],
                    [0.0, np.sum(a * d[:, 1] ** 2)]]) / m0
    cov[1, 0] = cov[0, 1]
    return m0, c, cov


def principal_axes(cov: np.ndarray) -> tuple[float, float, float]:
    """(angle of the major axis in degrees, in (-90, 90], from +x toward +y; major and minor
    standard deviations)."""
    a, b, d = cov[0, 0], cov[0, 1], cov[1, 1]
    angle = 0.5 * math.degrees(math.atan2(2 * b, a - d))
    if angle <= -90.0:
        angle += 180.0
    mean, diff = (a + d) / 2, math.hypot((a - d) / 2, b)
    return angle, math.sqrt(max(mean + diff, 0.0)), math.sqrt(max(mean - diff, 0.0))


def find_panel(rgb: np.ndarray, colour: str, maps: UndistortionMaps) -> Panel | None:
    """Steps 1-6 for one colour (a name of PANEL_HUES or a hue in degrees); None when the
    colour is not there."""
    gray, across = hue_components(rgb, panel_hue_deg(colour))
    st = contrast_stretch(selective_grayscale(gray, across))
    if st.high < MIN_COLOUR or st.contrast < MIN_CONTRAST:   # a blue sky's reddest part is no panel
        return None
    body = isolate_body(threshold(st.image))
    if body is None:
        return None
    whole = rejoined(body)
    covered = None
    if whole is not None:
        body, covered = whole
    rows, cols, w = coverage_weights(gray, body, covered)
    area, c, cov = weighted_moments(rows, cols, w, maps)
    if not area > 0:
        return None
    H, W = gray.shape
    br, bc = np.nonzero(body.mask)
    at_edge = bool(br.min() <= 1 or bc.min() <= 1 or br.max() >= H - 2 or bc.max() >= W - 2)
    return Panel(colour, area, c, cov, body.area_px, body.pieces, body.openings, at_edge, st.contrast, body.mask,
                 rejoined=whole is not None)


def washed_out_on_panels(rgb: np.ndarray, panels: list[Panel]) -> tuple[int, str]:
    """(washed-out pixels that count, which panel): those on a panel (its body with its holes
    filled: a washed-out patch fails the threshold) and, where they run along more than
    GLARE_TOUCH_FRACTION of a panel's outline, those touching it."""
    import cv2

    washed = rgb.min(axis=2) >= SATURATED
    if not washed.any():
        return 0, ""
    total, which = 0, []
    for p in panels:
        m = p.mask.astype(np.uint8)
        contours, _ = cv2.findContours(m, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
        filled = cv2.drawContours(np.zeros_like(m), contours, -1, 1, thickness=cv2.FILLED).astype(bool)
        outline = cv2.dilate(m, _K3).astype(bool) & ~cv2.erode(m, _K3).astype(bool)
        on = int((washed & filled & ~outline).sum())
        touching = int((washed & outline).sum())
        if on or touching > GLARE_TOUCH_FRACTION * max(int(outline.sum()), 1):
            total += on + touching
            which.append(p.colour)
    return total, ", ".join(which)


def canopy_twist_deg(red: Panel, green: Panel) -> float:
    """The direction from the green centroid to the red one, degrees in (-180, 180]."""
    return twist_between(red.centroid, green.centroid)


def twist_between(first_xy, second_xy) -> float:
    """The direction from the second panel's centre to the first's (undistorted normalized
    coordinates), degrees in (-180, 180]."""
    v = np.asarray(first_xy, float) - np.asarray(second_xy, float)
    return wrap_deg(math.degrees(math.atan2(v[1], v[0])))


def canopy_measurement(status: str, first_xy, second_xy, cam: Camera, trailing_distance_m: float,
                       **panels) -> CanopyMeasurement:
    """The canopy's centre (the midpoint of the panels' centres, in pixels through the
    distorted camera and in metres at the trailing distance) and twist from the two panels'
    centres (undistorted normalized coordinates); `panels`: the red/green Panels and the
    saturated count to keep with it."""
    c = 0.5 * (np.asarray(first_xy, float) + np.asarray(second_xy, float))
    uv = cam.normalized_to_pixels(cam.distort_normalized(c))
    return CanopyMeasurement(status, float(uv[0]), float(uv[1]), float(trailing_distance_m * c[0]),
                             float(trailing_distance_m * c[1]), twist_between(first_xy, second_xy), **panels)


def wrap_deg(a: float) -> float:
    """Degrees wrapped to (-180, 180]."""
    w = math.fmod(a + 180.0, 360.0)
    w = w + 360.0 if w < 0 else w
    w -= 180.0
    return 180.0 if w == -180.0 else w


# ---- one frame --------------------------------------------------------------------------------
@dataclass
class CanopyMeasurement:
    """One frame's result: values only where status is "ok" (None otherwise); the panels
    found are kept for the take-level checks and diagnostics."""
    status: str
    u_px: float | None = None
    v_px: float | None = None
    dx_m: float | None = None
    dy_m: float | None = None
    twist_deg: float | None = None
    red: Panel | None = field(default=None, repr=False)
    green: Panel | None = field(default=None, repr=False)
    saturated_px: int = 0
    detail: str = ""

    @property
    def ok(self) -> bool:
        return self.status == OK

    @property
    def measured(self) -> bool:
        """Values present: measured, or guided or measured by hand (core.tracking.hints)."""
        return self.status in (OK, GUIDED, MANUAL)

    def flagged(self, status: str, detail: str = "") -> "CanopyMeasurement":
        """The same frame flagged: values cleared."""
        return replace(self, status=status, detail=detail, u_px=None, v_px=None, dx_m=None, dy_m=None,
                       twist_deg=None)


def measure_frame(frame: np.ndarray, maps: UndistortionMaps, trailing_distance_m: float, *,
                  full_scale: float | None = None, panels=DEFAULT_PANELS, near: dict | None = None) -> CanopyMeasurement:
    """The canopy's centre and twist in one BGR frame of the upward camera (see the module doc);
    `panels`: the two panel colours, the first in the role of the paper's red; `near`: per
    colour a pixel (u, v) a panel is sought around (a hand marker): within a quarter of the
    image's shorter side of it."""
    rgb = rgb_from_frame(frame, full_scale)
    near = near or {}
    cam = maps.camera
    if rgb.shape[:2] != (cam.height, cam.width):
        raise InputError(f"frame is {rgb.shape[1]}x{rgb.shape[0]} but the calibration says {cam.width}x{cam.height}",
                         camera=cam.name, fix="use the calibration made for this footage")
    first, second = check_panels(panels)
    search = {c: _only_near(rgb, near[c]) if c in near else rgb for c in (first, second)}
    red = find_panel(search[first], first, maps)
    if red is None:
        return CanopyMeasurement(f"no {first} panel")
    green = find_panel(search[second], second, maps)
    if green is None:
        return CanopyMeasurement(f"no {second} panel", red=replace(red, mask=None))
    sat, where = washed_out_on_panels(rgb, [red, green])
    red, green = replace(red, mask=None), replace(green, mask=None)   # a take's worth of masks is too much to keep
    m = canopy_measurement(OK, red.centroid, green.centroid, cam, trailing_distance_m, red=red, green=green,
                           saturated_px=sat)
    if red.at_edge or green.at_edge:
        return m.flagged(AT_EDGE, ", ".join(p.colour for p in (red, green) if p.at_edge))
    if sat:
        return m.flagged(GLARE, f"{sat} washed-out pixels on or along the {where} panel")
    split = [f"{p.colour} in {p.pieces} pieces" for p in (red, green) if p.pieces > 1]
    if split:
        return m.flagged(OCCLUDED, ", ".join(split))
    return m


def _only_near(rgb: np.ndarray, uv) -> np.ndarray:
    """The frame with everything farther than a quarter of its shorter side from uv turned
    grey (no colour: no panel there)."""
    H, W = rgb.shape[:2]
    v, u = np.ogrid[0:H, 0:W]
    far = (u - uv[0]) ** 2 + (v - uv[1]) ** 2 > (0.25 * min(H, W)) ** 2
    out = rgb.copy()
    out[far] = out[far].mean(axis=-1, keepdims=True)
    return out


def manual_measurement(uv_first, uv_second, maps: UndistortionMaps, trailing_distance_m: float,
                       status: str) -> CanopyMeasurement:
    """The centre and twist from two hand-marked panel centres (pixels)."""
    cam = maps.camera
    first, second = (cam.undistort_normalized(cam.pixels_to_normalized(np.asarray(p, float)))
                     for p in (uv_first, uv_second))
    return canopy_measurement(status, first, second, cam, trailing_distance_m)


# ---- over the take ----------------------------------------------------------------------------
# Per feature the smallest departure that flags a frame (log features: relative): the
# features' own scatter over the take (robust sigma of the residuals from the running
# median) raises it to CONSISTENCY_SIGMAS of that where the footage is noisier.
FLOORS = {"red area": 0.01, "green area": 0.01, "panel separation": 0.002,
          "red elongation": 0.015, "green elongation": 0.015,
          "red axis offset": 0.3, "green axis offset": 0.3}     # the axis offsets in degrees
LOG_FEATURES = ("red area", "green area", "panel separation", "red elongation", "green elongation")
CONSISTENCY_SIGMAS = 6.0
AXIS_MIN_ELONGATION = 1.25   # a panel whose median elongation is below this has no axis to compare
CONSISTENCY_WINDOW = 15      # frames either side
MIN_REFERENCE = 4


def panel_features(m: CanopyMeasurement) -> dict[str, float]:
    """What stays constant while the canopy keeps its distance: each panel's area and
    elongation, the panels' separation, and each panel's own major axis relative to the
    twist (a riser clipping a corner turns it long before it moves the twist)."""
    twist = canopy_twist_deg(m.red, m.green)
    f = {"red area": m.red.area, "green area": m.green.area,
         "panel separation": float(np.linalg.norm(m.red.centroid - m.green.centroid)),
         "red elongation": m.red.elongation, "green elongation": m.green.elongation}
    f = {k: math.log(max(v, 1e-300)) for k, v in f.items()}
    for role, p in (("red", m.red), ("green", m.green)):   # the roles: the panels may be other colours
        f[f"{role} axis offset"] = (p.axes[0] - twist + 90.0) % 180.0 - 90.0
    return f


def flag_inconsistent(measurements: list[CanopyMeasurement], *, window: int = CONSISTENCY_WINDOW,
                      floors: dict | None = None, sigmas: float = CONSISTENCY_SIGMAS) -> list[CanopyMeasurement]:
    """Flag "occluded" the ok frames whose panel features (panel_features) depart from the
    median of the ok frames within `window` frames (all ok frames when fewer than
    MIN_REFERENCE are that close) by more than max(floor, sigmas x the take's robust scatter
    of those departures): with the panel plane at a fixed distance they are constant, and a
    riser or a fold over a panel changes them."""
    floor = {**FLOORS, **(floors or {})}
    ok = [i for i, m in enumerate(measurements) if m.ok]
    if len(ok) <= MIN_REFERENCE:
        return list(measurements)
    names = list(floor)
    table = np.array([[panel_features(measurements[i])[n] for n in names] for i in ok])
    # a panel's axis offset is an angle modulo 180: centred on its take-wide (doubled-angle)
    # mean, so an axis across the twist (offsets near +-90) does not wrap between frames
    for colour in ("red", "green"):
        c = names.index(f"{colour} axis offset")
        doubled = np.radians(2 * table[:, c])
        mean = 0.5 * math.degrees(math.atan2(np.sin(doubled).mean(), np.cos(doubled).mean()))
        table[:, c] = (table[:, c] - mean + 90.0) % 180.0 - 90.0
    # a square panel's own major axis turns at random with noise: its offset says nothing
    for colour in ("red", "green"):
        elongation = np.exp(np.median(table[:, names.index(f"{colour} elongation")]))
        if elongation < AXIS_MIN_ELONGATION:
            keep = [c for c, n in enumerate(names) if n != f"{colour} axis offset"]
            names, table = [names[c] for c in keep], table[:, keep]
    pos = np.array(ok)
    resid = np.empty_like(table)
    for row, i in enumerate(ok):
        near = (np.abs(pos - i) <= window) & (pos != i)
        if near.sum() < MIN_REFERENCE:
            near = pos != i
        resid[row] = table[row] - np.median(table[near], axis=0)
    scatter = 1.4826 * np.median(np.abs(resid), axis=0)
    limit = np.maximum([floor[n] for n in names], sigmas * scatter)
    out = list(measurements)
    for row, i in enumerate(ok):
        bad = [f"{n} {100 * r:+.2f}%" if n in LOG_FEATURES else f"{n} {r:+.2f} deg"
               for n, r, lim in zip(names, resid[row], limit) if abs(r) > lim]
        if bad:
            out[i] = measurements[i].flagged(OCCLUDED, "departs from the neighbouring frames': " + "; ".join(bad))
    return out
