"""What every board detector shares: the Detection and Rejection it returns, grey conversion,
homographies, the board's symmetries and the orientation policy (see boards/detect.py)."""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .spec import Board

HALF_TURN_TIE_DEG = 10.0


@dataclass
class Detection:
    """A board found in one image."""
    ids: np.ndarray            # (N,) int point ids, indices into board.object_points()
    image_points: np.ndarray   # (N, 2) float64, OpenCV pixel convention (pixel centres at integers)
    quality: dict = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.ids)

    def __bool__(self) -> bool:
        return True


@dataclass
class Rejection:
    """Nothing usable in this image, and why ("board not found", "partial: 63 of 140 dots",
    "mirrored", "ambiguous orientation: ...")."""
    reason: str
    details: dict = field(default_factory=dict)

    def __bool__(self) -> bool:      # `if det:` reads as "was the board found"
        return False


# ----------------------------------------------------------------------------- shared helpers

def gray_float(image: np.ndarray) -> np.ndarray:
    """Luminance as float32 in the frame's own units (no scaling: 12-bit data stay 0..4095)."""
    import cv2

    img = np.asarray(image)
    if img.ndim == 3:
        if img.shape[2] == 4:
            img = img[:, :, :3]
        if img.shape[2] == 1:
            img = img[:, :, 0]
        else:
            if img.dtype not in (np.uint8, np.uint16, np.float32):
                img = img.astype(np.float32)
            img = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
    return img.astype(np.float32, copy=False)


def gray_u8(gray: np.ndarray) -> np.ndarray:
    """An 8-bit view of a float grey image stretched over its actual range (0.1..99.9 percentile
    of a subsample), for thresholds and OpenCV detectors that need uint8. uint8 input with a
    full range is passed through unchanged."""
    g = np.asarray(gray, dtype=np.float32)
    sub = g[::4, ::4]
    lo, hi = np.percentile(sub, [0.1, 99.9])
    if hi - lo < 1e-6:
        return np.zeros(g.shape, np.uint8)
    out = (g - lo) * np.float32(255.0 / (hi - lo))
    return np.clip(out + 0.5, 0, 255).astype(np.uint8)


def homography(src: np.ndarray, dst: np.ndarray) -> np.ndarray | None:
    """Least-squares homography src (N, 2) -> dst (N, 2) (cv2.findHomography, all points); None
    when degenerate (fewer than 4 points, or all on a line)."""
    src = np.asarray(src, np.float64).reshape(-1, 2)
    dst = np.asarray(dst, np.float64).reshape(-1, 2)
    n = len(src)
    if n < 4 or len(dst) != n:
        return None
    for p in (src, dst):
        sv = np.linalg.svd(p - p.mean(0), compute_uv=False)
        if not sv[-1] > 1e-6 * sv[0]:
            return None
    import cv2

    H, _ = cv2.findHomography(src, dst, 0)
    if H is None or not np.all(np.isfinite(H)) or abs(H[2, 2]) < 1e-15:
        return None
    return H / H[2, 2]


def apply_h(H: np.ndarray, xy: np.ndarray) -> np.ndarray:
    xy = np.asarray(xy, np.float64)
    p = np.concatenate([xy.reshape(-1, 2), np.ones((xy.reshape(-1, 2).shape[0], 1))], 1) @ H.T
    return (p[:, :2] / p[:, 2:3]).reshape(xy.shape)


def h_jacobian(H: np.ndarray, xy) -> np.ndarray:
    """2x2 Jacobian d(image)/d(board) of homography H at board point xy."""
    x, y = float(xy[0]), float(xy[1])
    p = H @ np.array([x, y, 1.0])
    u, v, w = p
    J = np.empty((2, 2))
    J[0] = (H[0, :2] * w - u * H[2, :2]) / (w * w)
    J[1] = (H[1, :2] * w - v * H[2, :2]) / (w * w)
    return J


def d4_matrices():
    """The 8 integer matrices of the square's symmetry group (rotations and reflections)."""
    mats = []
    for a, b, c, d in ((1, 0, 0, 1), (0, -1, 1, 0), (-1, 0, 0, -1), (0, 1, -1, 0),
                       (1, 0, 0, -1), (-1, 0, 0, 1), (0, 1, 1, 0), (0, -1, -1, 0)):
        mats.append(np.array([[a, b], [c, d]], dtype=int))
    return mats


def point_symmetries(xy: np.ndarray, tol: float = 1e-6) -> list[tuple[np.ndarray, np.ndarray]]:
    """The D4 operations (about the point set's centre) that map the set `xy` (N, 2) onto itself:
    a list of (matrix, permutation) with perm[k] = index of the image of point k. The identity
    is included."""
    from scipy.spatial import cKDTree

    xy = np.asarray(xy, np.float64)
    c = xy.mean(0)
    tree = cKDTree(xy)
    scale = max(1e-12, float(np.abs(xy - c).max()))
    out = []
    for M in d4_matrices():
        moved = (xy - c) @ M.T.astype(float) + c
        d, idx = tree.query(moved)
        if np.all(d < tol * scale) and len(np.unique(idx)) == len(xy):
            out.append((M, idx))
    return out


def labelling_handedness(object_xy: np.ndarray, image_points: np.ndarray) -> tuple[float, np.ndarray | None]:
    """Sign of det d(image)/d(board) for a labelled detection (+1: the board's axes have the
    image's handedness), and the board->image homography used."""
    H = homography(object_xy, image_points)
    if H is None:
        return 0.0, None
    J = h_jacobian(H, object_xy.mean(0))
    return float(np.sign(np.linalg.det(J))), H


def orient_labelling(board: Board, ids: np.ndarray, image_points: np.ndarray,
                     symmetries: list | None = None,
                     colour_choice=None) -> tuple[np.ndarray, dict] | Rejection:
    """Apply the orientation policy of this module to a labelling from a detector that cannot
    tell the pattern's symmetric views apart (OpenCV's grids, unmarked dot grids).

    ids: the detector's labelling of image_points. symmetries: point_symmetries of the board's
    object points (computed when None). colour_choice(ids) -> ids: where the pattern's colours
    fix a half-turn that its geometry does not (chessboards), returns the labelling that agrees
    with the colours. Returns (ids, quality entries) or a Rejection."""
    obj = board.object_points()[:, :2]
    ids = np.asarray(ids, int)
    if symmetries is None:
        symmetries = point_symmetries(obj)
    info: dict = {}
    sign, H = labelling_handedness(obj[ids], image_points)
    if H is None:
        return Rejection("degenerate: the points found lie on a line")
    if sign < 0:
        mirrors = [perm for M, perm in symmetries if round(np.linalg.det(M)) < 0]
        if not mirrors:
            return Rejection("mirrored: the pattern is seen with its axes' handedness inverted "
                             "(a mirror image, or the board seen from behind)")
        ids = mirrors[0][ids]
        info["relabelled_mirror"] = True
    rotations = [(M, perm) for M, perm in symmetries
                 if round(np.linalg.det(M)) > 0 and not np.array_equal(M, np.eye(2, dtype=int))]
    if any(M[0, 0] == 0 for M, _ in rotations):
        return Rejection("ambiguous orientation: the pattern looks the same turned by 90 degrees "
                         "(square grid); use a non-square grid or a marked board")
    half = [perm for M, perm in rotations if M[0, 0] == -1]
    if half:
        if colour_choice is not None:
            ids = colour_choice(ids)
            info["orientation"] = "fixed by the square colours"
            info["half_turn_ambiguous"] = False
        else:
            H = homography(obj[ids], image_points)
            J = h_jacobian(H, obj[ids].mean(0))
            xdir = J[:, 0] / max(1e-12, np.linalg.norm(J[:, 0]))
            if abs(xdir[0]) < math.sin(math.radians(HALF_TURN_TIE_DEG)):
                return Rejection("ambiguous orientation: the pattern looks the same turned by 180 "
                                 "degrees and its x axis is near vertical in the image, so the "
                                 "convention (+x toward the image's right) cannot be applied")
            if xdir[0] < 0:
                ids = half[0][ids]
            info["half_turn_ambiguous"] = True
            info["orientation"] = "convention: board +x toward the image's right (half-turn symmetric pattern)"
    else:
        info["orientation"] = "fixed by the pattern"
        info["half_turn_ambiguous"] = False
    return ids, info


def local_sharpness(gray: np.ndarray, points: np.ndarray, radius: int) -> tuple[float, float]:
    """Mean contrast-normalised peak gradient (1/px; about 1 / the 10-90 % edge width) in windows
    of `radius` px around points, and the mean local contrast (max - min) in frame units."""
    H, W = gray.shape
    sharp, contrast = [], []
    r = max(2, int(radius))
    for x, y in np.asarray(points, float).reshape(-1, 2):
        xi, yi = int(round(x)), int(round(y))
        xa, xb, ya, yb = max(xi - r, 0), min(xi + r + 1, W), max(yi - r, 0), min(yi + r + 1, H)
        patch = gray[ya:yb, xa:xb].astype(np.float64)
        if patch.shape[0] < 3 or patch.shape[1] < 3:
            continue
        lo, hi = np.percentile(patch, [5, 95])
        if hi - lo <= 0:
            continue
        gy, gx = np.gradient(patch)
        sharp.append(np.percentile(np.hypot(gx, gy), 98) / (hi - lo))
        contrast.append(hi - lo)
    if not sharp:
        return float("nan"), float("nan")
    return float(np.mean(sharp)), float(np.mean(contrast))
