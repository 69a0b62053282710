"""Chessboards, circle grids and ChArUco boards, found by OpenCV (4.11 API), labelled with the ids
of Board.object_points() and oriented by the policy of detect.py.

What OpenCV's ordering guarantees, and what is done about it here:
- findChessboardCorners[SB] returns the columns x rows inner corners row by row ("row by row,
  left to right in every row"), i.e. index = row * columns + column of SOME reading of the
  pattern: which corner comes first depends on the view (it can start at any of the corners
  that the pattern's symmetry allows, and for a square pattern rows and columns can swap).
  Here: the labelling is made right-handed (board x, y with the image's handedness; a chessboard
  is mirror-symmetric, so a mirror image cannot be told apart); a square pattern (columns ==
  rows) is rejected as "ambiguous orientation"; where columns + rows is odd the square colours
  fix the half-turn: point 0 is the inner corner of a BLACK corner square (white when
  board.inverted), as in OpenCV's own chessboard pattern; where columns + rows is even the
  half-turn is fixed by the image convention of detect.orient_labelling (flagged
  quality["half_turn_ambiguous"]).
- findCirclesGrid (symmetric): the same row-major order with the same ambiguities as a plain
  grid: right-handed, square rejected, half-turn by the image convention (flagged).
- findCirclesGrid (asymmetric): OpenCV's layout is Board.object_points() for
  "asymmetric_circles" (x = (2 column + row % 2) spacing, y = row spacing). With an odd number of
  rows the pattern has no rotational symmetry (only a mirror one: made right-handed); with an
  even number of rows it is half-turn symmetric (image convention, flagged).
  Circle centres from OpenCV's blob detector are refined with the dot-grid detector's weighted
  centroid and perspective-bias correction (dot_grid.refine_centres).
- ChArUco (cv2.aruco.CharucoDetector, CharucoBoard((columns, rows), square, marker, dictionary)):
  corner ids are OpenCV's charucoIds, which index CharucoBoard.getChessboardCorners() in the same
  order as Board.object_points() (row * (columns - 1) + column, corners at (i + 1, j + 1) squares);
  the markers fix the orientation completely. board.inverted (white on black print) inverts the
  image before detection. Partial views are normal for ChArUco: at least min_points corners (not
  all on one line) are required.
"""
from __future__ import annotations

import numpy as np

from .detection import Detection, Rejection, apply_h, gray_float, gray_u8, homography, labelling_handedness, local_sharpness, orient_labelling
from .spec import Board

CHARUCO_MIN_POINTS = 6

_charuco_cache: dict = {}


def detect_opencv_target(board: Board, image: np.ndarray, *, min_points: int | None = None,
                         min_fraction: float | None = None, correct_perspective_bias: bool = True,
                         refine: bool = True) -> Detection | Rejection:
    """Chessboards and circle grids: all points or a Rejection. ChArUco: at least min_points
    corners (default CHARUCO_MIN_POINTS) and at least min_fraction of them (default none).
    refine / correct_perspective_bias (circle grids): weighted-centroid refinement with the
    perspective-bias correction of dot_grid."""
    gray = gray_float(image)
    g8 = gray_u8(gray)
    if board.type == "chessboard":
        return _chessboard(board, gray, g8)
    if board.type in ("circles", "asymmetric_circles"):
        return _circles(board, gray, g8, refine and correct_perspective_bias)
    if board.type == "charuco":
        need = CHARUCO_MIN_POINTS if min_points is None else int(min_points)
        if min_fraction is not None:
            need = max(need, int(np.ceil(min_fraction * board.n_points - 1e-9)))
        return _charuco(board, gray, g8, need)
    return Rejection(f"no detector for board type {board.type!r}")


def _quality(board, gray, ids, pts, method, **extra) -> dict:
    obj = board.object_points()[:, :2]
    q = {"method": method, "n_expected": board.n_points, "n_found": int(len(ids))}
    H = homography(obj[ids], pts)
    step = 10.0
    if H is not None:
        r = np.linalg.norm(apply_h(H, obj[ids]) - pts, axis=1)
        q["homography_rms_px"] = float(np.sqrt(np.mean(r ** 2)))
        c = obj[ids].mean(0)
        p = apply_h(H, np.array([c, c + [board.spacing_m, 0], c + [0, board.spacing_m]]))
        step = float(min(np.linalg.norm(p[1] - p[0]), np.linalg.norm(p[2] - p[0])))
    sharp, contrast = local_sharpness(gray, pts, radius=max(2, int(0.3 * step)))
    q["mean_sharpness"] = sharp
    q["edge_width_px"] = float(1.0 / sharp) if sharp == sharp and sharp > 0 else float("nan")
    q["mean_contrast"] = contrast
    q.update(extra)
    return q


# ----------------------------------------------------------------------------- chessboard

def _chessboard(board: Board, gray, g8) -> Detection | Rejection:
    import cv2

    C, R = board.columns, board.rows
    if C == R:
        return Rejection("ambiguous orientation: a square chessboard pattern looks the same turned "
                         "by 90 degrees; use columns != rows")
    ok, corners = cv2.findChessboardCorners(g8, (C, R), flags=cv2.CALIB_CB_ADAPTIVE_THRESH
                                            | cv2.CALIB_CB_NORMALIZE_IMAGE | cv2.CALIB_CB_FAST_CHECK)
    method = "findChessboardCorners"
    if not ok:
        ok, corners = cv2.findChessboardCornersSB(g8, (C, R), flags=cv2.CALIB_CB_NORMALIZE_IMAGE
                                                  | cv2.CALIB_CB_EXHAUSTIVE)
        method = "findChessboardCornersSB"
    if not ok or corners is None:
        return Rejection("board not found")
    grid = corners.reshape(R, C, 2).astype(np.float64)
    steps = np.concatenate([np.linalg.norm(np.diff(grid, axis=1), axis=2).ravel(),
                            np.linalg.norm(np.diff(grid, axis=0), axis=2).ravel()])
    half = int(np.clip(0.3 * np.percentile(steps, 10), 2, 15))
    corners = _corner_subpix(gray, corners, half)
    method += f"+cornerSubPix({half})"
    pts = corners.reshape(-1, 2).astype(np.float64)
    ids = np.arange(C * R)

    # columns + rows odd: the half-turn swaps the square colours, so they decide it
    colour_choice = ((lambda ids_now: _chessboard_by_colour(board, gray, ids_now, pts))
                     if (C + R) % 2 == 1 else None)
    res = orient_labelling(board, ids, pts, colour_choice=colour_choice)
    if isinstance(res, Rejection):
        return res
    ids, info = res
    order = np.argsort(ids)
    ids, pts = ids[order], pts[order]
    return Detection(ids=ids, image_points=pts, quality=_quality(board, gray, ids, pts, method, **info))


def _corner_subpix(gray, corners, half: int):
    """cv2.cornerSubPix on the float grey image (no 8-bit rounding), window (2 half + 1)^2."""
    import cv2

    pts = np.asarray(corners, np.float32).reshape(-1, 1, 2).copy()
    crit = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 100, 1e-4)
    return cv2.cornerSubPix(np.ascontiguousarray(gray, np.float32), pts, (half, half), (-1, -1), crit)


def _chessboard_by_colour(board: Board, gray, ids, pts):
    """The labelling (ids or its half-turn) whose corner square at point 0 is black (white when
    inverted): compare the mean grey of the squares of that square's colour class with the other
    class, over all inner squares."""
    C, R = board.columns, board.rows
    g = np.stack([ids % C, ids // C], 1).astype(float)
    H = homography(g, pts)
    if H is None:
        return ids
    # squares whose four corners are all inner corners: centres (a + 0.5, b + 0.5), a < C-1, b < R-1
    a, b = np.meshgrid(np.arange(C - 1), np.arange(R - 1))
    a, b = a.ravel(), b.ravel()
    offs = np.array([(dx, dy) for dx in (-0.2, 0, 0.2) for dy in (-0.2, 0, 0.2)])
    means = []
    for ai, bi in zip(a, b):
        p = apply_h(H, offs + [ai + 0.5, bi + 0.5])
        xi = np.clip(np.round(p[:, 0]).astype(int), 0, gray.shape[1] - 1)
        yi = np.clip(np.round(p[:, 1]).astype(int), 0, gray.shape[0] - 1)
        means.append(gray[yi, xi].mean())
    means = np.array(means)
    # the corner square at point 0 is square (-1, -1) in these units: parity of (a + b) even
    same = (a + b) % 2 == 0
    dark_at_origin = means[same].mean() < means[~same].mean()
    want_dark = not board.inverted
    if dark_at_origin == want_dark:
        return ids
    return (C * R - 1) - ids          # half-turn: (c, r) -> (C-1-c, R-1-r)


# ----------------------------------------------------------------------------- circle grids

def _blob_detector(shape, inverted: bool):
    import cv2

    p = cv2.SimpleBlobDetector_Params()
    p.filterByArea = True
    p.minArea = 9
    p.maxArea = 0.05 * shape[0] * shape[1]
    p.filterByColor = True
    p.blobColor = 0           # dark blobs: the image is inverted first for white circles
    p.filterByCircularity = False
    p.filterByConvexity = True
    p.minConvexity = 0.8
    p.filterByInertia = True
    p.minInertiaRatio = 0.05
    p.minDistBetweenBlobs = 2
    return cv2.SimpleBlobDetector_create(p)


def _circles(board: Board, gray, g8, refine: bool) -> Detection | Rejection:
    import cv2

    C, R = board.columns, board.rows
    asym = board.type == "asymmetric_circles"
    img = 255 - g8 if board.inverted else g8
    flags = cv2.CALIB_CB_ASYMMETRIC_GRID if asym else cv2.CALIB_CB_SYMMETRIC_GRID
    det = _blob_detector(gray.shape, board.inverted)
    ok, centres = cv2.findCirclesGrid(img, (C, R), flags=flags, blobDetector=det)
    if not ok and not asym:
        ok, centres = cv2.findCirclesGrid(img, (C, R), flags=flags | cv2.CALIB_CB_CLUSTERING, blobDetector=det)
    if not ok or centres is None:
        return Rejection("board not found")
    pts = centres.reshape(-1, 2).astype(np.float64)
    ids = np.arange(C * R)
    res = orient_labelling(board, ids, pts)
    if isinstance(res, Rejection):
        return res
    ids, info = res
    order = np.argsort(ids)
    ids, pts = ids[order], pts[order]
    method = "findCirclesGrid"
    if refine:
        from .dot_grid import refine_centres

        new, extra = refine_centres(board, gray, ids, pts)
        if new is not None:
            pts = new
            method += "+weighted centroid"
            info.update(extra)
    return Detection(ids=ids, image_points=pts, quality=_quality(board, gray, ids, pts, method, **info))


# ----------------------------------------------------------------------------- charuco

def charuco_board(board: Board):
    """The cv2.aruco.CharucoBoard of a Board (cached)."""
    import cv2

    key = (board.columns, board.rows, board.spacing_m, board.marker_scale, board.dictionary,
           bool(board.extra.get("legacy_pattern", False)))
    if key not in _charuco_cache:
        dictionary = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, board.dictionary))
        cb = cv2.aruco.CharucoBoard((board.columns, board.rows), board.spacing_m,
                                    board.spacing_m * board.marker_scale, dictionary)
        if key[-1]:
            cb.setLegacyPattern(True)
        _charuco_cache[key] = (cb, cv2.aruco.CharucoDetector(cb))
    return _charuco_cache[key]


def _charuco(board: Board, gray, g8, min_points: int) -> Detection | Rejection:
    """ChArUco corners. A board printed on transparent material (BOARD.toml `transparent = true`)
    may be seen from behind: its mirror image then holds the same physical corners, found in the
    flipped frame and flipped back."""
    found = _charuco_front(board, gray, g8, min_points)
    if isinstance(found, Rejection) and found.reason.startswith("mirrored") and board.extra.get("transparent"):
        back = _charuco_front(board, np.ascontiguousarray(gray[:, ::-1]), np.ascontiguousarray(g8[:, ::-1]),
                              min_points)
        if isinstance(back, Detection):
            back.image_points[:, 0] = gray.shape[1] - 1 - back.image_points[:, 0]
            back.quality["seen_from_behind"] = True
            return back
    return found


def _charuco_front(board: Board, gray, g8, min_points: int) -> Detection | Rejection:
    cb, detector = charuco_board(board)
    img = 255 - g8 if board.inverted else g8
    corners, cids, mcorners, mids = detector.detectBoard(img)
    n_markers = 0 if mids is None else len(mids)
    n = 0 if cids is None else len(cids)
    if n < min_points:
        # a mirrored view decodes (almost) no marker: say so rather than "not found"
        mc, mi, _, _ = detector.detectBoard(np.ascontiguousarray(img[:, ::-1]))
        if mi is not None and len(mi) >= max(min_points, n + 1):
            return Rejection(f"mirrored: the board is found ({len(mi)} corners) only in the mirror image "
                             "(a mirrored video, or the board seen from behind)",
                             {"n_found_mirrored": int(len(mi)), "n_markers": n_markers})
    if n == 0:
        if n_markers:
            return Rejection(f"partial: {n_markers} markers but no chessboard corner interpolated",
                             {"n_markers": n_markers})
        return Rejection("board not found")
    ids = cids.reshape(-1).astype(int)
    pts = corners.reshape(-1, 2).astype(np.float64)
    if n < min_points:
        return Rejection(f"partial: {n} of {board.n_points} corners (at least {min_points} needed)",
                         {"n_found": n, "n_markers": n_markers})
    obj = board.object_points()[:, :2]
    sign, H = labelling_handedness(obj[ids], pts)
    if H is None:
        return Rejection(f"degenerate: the {n} corners found lie on a line")
    if sign < 0:
        return Rejection("mirrored: the board's axes appear with inverted handedness")
    # OpenCV 4.11's CharucoDetector returns corners shifted by +0.5 px (opencv/opencv#25539,
    # fixed upstream by #28380): refine them again. The window stays inside the 12.5 % of a square
    # between a corner and the nearest marker edge.
    c = obj[ids].mean(0)
    p = apply_h(H, np.array([c, c + [board.spacing_m, 0], c + [0, board.spacing_m]]))
    sq = float(min(np.linalg.norm(p[1] - p[0]), np.linalg.norm(p[2] - p[0])))
    gap = 0.5 * (1.0 - board.marker_scale) * sq
    half = int(np.clip(0.8 * gap, 2, 12))
    refined = _corner_subpix(255.0 - gray_u8(gray).astype(np.float32) if board.inverted else gray,
                             pts, half).reshape(-1, 2).astype(np.float64)
    moved = np.linalg.norm(refined - pts, axis=1)
    keep = moved < max(1.5, 0.25 * sq)          # a refinement that runs away is not kept
    pts = np.where(keep[:, None], refined, pts)
    order = np.argsort(ids)
    ids, pts = ids[order], pts[order]
    return Detection(ids=ids, image_points=pts,
                     quality=_quality(board, gray, ids, pts, f"CharucoDetector+cornerSubPix({half})",
                                      n_markers=n_markers, orientation="fixed by the markers",
                                      half_turn_ambiguous=False, n_refine_rejected=int((~keep).sum())))
