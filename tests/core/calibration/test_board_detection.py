"""Board detection: dot grids with donut markers (our own detector), chessboards, circle grids and
ChArUco (OpenCV), on images rendered here with known truth, and on the real data in shared/data.

Synthetic images: the board's ink coverage is evaluated analytically at SS x SS sub-pixel samples
per pixel through the exact board->image homography, each sample anti-aliased by the signed
distance to the nearest edge over its footprint (no resampling of a raster, except for ChArUco,
whose marker bits come from OpenCV's own board image at 64 px per square),
then Gaussian blur, a smooth illumination gradient, noise and 8- or 12-bit quantisation.
Truth: the homography applied to Board.object_points()."""
from __future__ import annotations

import math
import time
import xml.etree.ElementTree as ET
from pathlib import Path

import cv2
import numpy as np
import pytest

from chutescope.core.calibration.boards.detect import Detection, Rejection, detect_board
from chutescope.core.calibration.boards.spec import board_from_dict, load_board

ROOT = Path(__file__).resolve().parents[3]
DATA = ROOT.parent / "shared" / "data"
DICE = DATA / "dice_sim_dots"
CALISCOPE = DATA / "caliscope_4cam"
TEST_DATA = ROOT / "tests" / "data"

SS = 3                    # sub-pixel samples per pixel side (each sample anti-aliased)
SIZE = (960, 720)         # synthetic image size (width, height)
SMALL = (640, 480)        # for the orientation tests
RMS_DOTS_MAX = 0.05       # px, dot centres at blur 1 px, noise 1 %


# ----------------------------------------------------------------------------- rendering

def _rot(ax_deg, ay_deg, roll_deg):
    ax, ay, az = (math.radians(v) for v in (ax_deg, ay_deg, roll_deg))
    Rx = np.array([[1, 0, 0], [0, math.cos(ax), -math.sin(ax)], [0, math.sin(ax), math.cos(ax)]])
    Ry = np.array([[math.cos(ay), 0, math.sin(ay)], [0, 1, 0], [-math.sin(ay), 0, math.cos(ay)]])
    Rz = np.array([[math.cos(az), -math.sin(az), 0], [math.sin(az), math.cos(az), 0], [0, 0, 1]])
    return Rx @ Ry @ Rz


def board_extent(board):
    """(x0, x1, y0, y1) of the printed board in the board frame, metres (a margin of one pitch
    around the outer points; two squares' worth for chessboards)."""
    obj = board.object_points()[:, :2]
    s = board.spacing_m
    if board.type == "charuco":
        return 0.0, board.columns * s, 0.0, board.rows * s
    m = 2.0 * s if board.type == "chessboard" else 1.0 * s
    return obj[:, 0].min() - m, obj[:, 0].max() + m, obj[:, 1].min() - m, obj[:, 1].max() + m


def view(board, size=SIZE, tilt=(20.0, -15.0), roll=5.0, fill=0.7, shift=(0.0, 0.0), f=None):
    """Board -> image homography: a pinhole camera (focal f px, principal point at the centre)
    looking at the board's centre, tilted about the board's x and y axes and rolled."""
    W, H = size
    f = f or 1.2 * W
    x0, x1, y0, y1 = board_extent(board)
    c = np.array([(x0 + x1) / 2, (y0 + y1) / 2, 0.0])
    span = max(x1 - x0, (y1 - y0) * W / H)
    Z = f * span / (fill * W)
    R = _rot(tilt[0], tilt[1], roll)
    t = np.array([shift[0] * Z / f, shift[1] * Z / f, Z]) - R @ c
    K = np.array([[f, 0, (W - 1) / 2], [0, f, (H - 1) / 2], [0, 0, 1]])
    Hm = K @ np.column_stack([R[:, 0], R[:, 1], t])
    return Hm / Hm[2, 2]


def project(Hm, xy):
    p = np.c_[xy, np.ones(len(xy))] @ Hm.T
    return p[:, :2] / p[:, 2:]


def _ramp(d, w):
    """Coverage of a sample of footprint w by the region d < 0 (d: signed distance)."""
    return np.clip(0.5 - d / w, 0.0, 1.0)


def ink_dots(board, hole_fraction=0.45, diameter=None):
    """Ink coverage of a dot board (donut markers: a hole of hole_fraction of the radius)."""
    s = board.spacing_m
    r = 0.5 * (diameter or board.dot_diameter_m or s / 2)
    o = np.array(board.markers.origin if board.markers else (0, 0), float)
    mk = np.zeros((board.rows, board.columns), bool)
    if board.markers:
        for i, j in board.markers.grid_positions().values():
            mk[j, i] = True

    def fn(X, Y, w):
        fi, fj = X / s + o[0], Y / s + o[1]
        ni, nj = np.rint(fi), np.rint(fj)
        valid = (ni >= 0) & (ni < board.columns) & (nj >= 0) & (nj < board.rows)
        d = np.hypot(fi - ni, fj - nj) * s
        ink = _ramp(d - r, w)
        ii = np.clip(ni, 0, board.columns - 1).astype(int)
        jj = np.clip(nj, 0, board.rows - 1).astype(int)
        hole = np.where(mk[jj, ii], _ramp(d - hole_fraction * r, w), 0.0)
        return np.where(valid, ink - hole, 0.0)

    return fn


def ink_circles(board, diameter=None):
    """Ink coverage of a symmetric or asymmetric circle grid (OpenCV layouts, Board.object_points)."""
    s = board.spacing_m
    r = 0.5 * (diameter or board.dot_diameter_m or s / 2)
    asym = board.type == "asymmetric_circles"

    def fn(X, Y, w):
        best = np.full(X.shape, np.inf)
        j0 = np.floor(Y / s)
        for dj in (0, 1):
            j = j0 + dj
            off = (j % 2) if asym else 0.0
            pitch = 2.0 if asym else 1.0
            i = np.rint((X / s - off) / pitch)
            ok = (j >= 0) & (j < board.rows) & (i >= 0) & (i < board.columns)
            d = np.hypot(X - (pitch * i + off) * s, Y - j * s)
            best = np.where(ok, np.minimum(best, d), best)
        return _ramp(best - r, w)

    return fn


def ink_chessboard(board):
    """Chessboard with columns x rows inner corners at (i s, j s); the corner square next to
    point 0 is black (ink); white beyond the (columns + 1) x (rows + 1) squares."""
    s = board.spacing_m

    def fn(X, Y, w):
        a = np.floor(X / s) + 1          # square index 0..columns
        b = np.floor(Y / s) + 1
        inside = (a >= 0) & (a <= board.columns) & (b >= 0) & (b <= board.rows)
        # signed distances to the nearest square edge, positive inside an even square
        fx = X / s - np.floor(X / s)
        fy = Y / s - np.floor(Y / s)
        dx = (0.5 - np.abs(fx - 0.5)) * s
        dy = (0.5 - np.abs(fy - 0.5)) * s
        tx = np.where((a % 2) == 0, 1.0, -1.0) * np.clip(2 * dx / w, 0, 1)
        ty = np.where((b % 2) == 0, 1.0, -1.0) * np.clip(2 * dy / w, 0, 1)
        # outer edge of the squares: fade to white
        ex = np.minimum(X + s, board.columns * s - X)
        ey = np.minimum(Y + s, board.rows * s - Y)
        edge = np.clip(0.5 + np.minimum(ex, ey) / w, 0, 1)
        return np.where(inside | (edge > 0), (0.5 + 0.5 * tx * ty) * edge, 0.0)

    return fn


def _square_cover(X, Y, s, w, black_parity):
    """Anti-aliased coverage of the black squares of an unbounded chessboard with squares
    [a s, (a + 1) s) x [b s, (b + 1) s), black where (a + b) % 2 == black_parity."""
    a, b = np.floor(X / s), np.floor(Y / s)
    fx, fy = X / s - a, Y / s - b
    tx = np.clip(2 * (0.5 - np.abs(fx - 0.5)) * s / w, 0, 1)
    ty = np.clip(2 * (0.5 - np.abs(fy - 0.5)) * s / w, 0, 1)
    sign = np.where((a + b) % 2 == black_parity, 1.0, -1.0)
    return 0.5 + 0.5 * sign * tx * ty, (a + b) % 2 == black_parity


def ink_charuco(board, px_per_square=64):
    """ChArUco: the squares analytic (anti-aliased), the marker bits from OpenCV's own board
    image (nearest raster cell)."""
    from chutescope.core.calibration.boards.opencv_targets import charuco_board

    cb, _ = charuco_board(board)
    n = px_per_square
    W, H = board.columns * n, board.rows * n
    img = cb.generateImage((W, H), marginSize=0, borderBits=1)
    raster = (img < 128).astype(np.float32)
    black_parity = 0 if raster[n // 16, n // 16] > 0.5 else 1     # inside the marker margin
    s = board.spacing_m
    ppm = n / s

    def fn(X, Y, w):
        cover, black = _square_cover(X, Y, s, w, black_parity)
        c = np.floor(X * ppm).astype(int)
        r = np.floor(Y * ppm).astype(int)
        inside = (c >= 0) & (c < W) & (r >= 0) & (r < H)
        marker = np.zeros(X.shape, np.float32)
        marker[inside] = raster[r[inside], c[inside]]
        marker = np.where(black, 0.0, marker)
        return np.where(inside, np.clip(cover + (1 - cover) * marker, 0, 1), 0.0)

    return fn


def render(Hm, ink_fn, size=SIZE, *, blur=1.0, noise=0.01, white=0.88, black=0.08, surround=0.45,
           extent=None, inverted=False, gradient=0.15, bits=8, seed=0, ss=SS):
    """Render the board seen through homography Hm (board metres -> pixels)."""
    W, H = size
    Hi = np.linalg.inv(Hm)
    o = (np.arange(ss) + 0.5) / ss - 0.5
    out = np.zeros((H, W), np.float32)
    step = max(1, 200000 // (W * ss * ss))
    for y0 in range(0, H, step):
        ys = np.arange(y0, min(H, y0 + step))
        py, px = np.broadcast_arrays(ys[:, None, None, None] + o[None, None, :, None],
                                     np.arange(W)[None, :, None, None] + o[None, None, None, :])
        den = Hi[2, 0] * px + Hi[2, 1] * py + Hi[2, 2]
        X = (Hi[0, 0] * px + Hi[0, 1] * py + Hi[0, 2]) / den
        Y = (Hi[1, 0] * px + Hi[1, 1] * py + Hi[1, 2]) / den
        w = np.sqrt(abs(np.linalg.det(Hi)) / np.abs(den) ** 3) / ss    # sample footprint, metres
        ink = ink_fn(X, Y, w)
        if inverted:
            val = black + (white - black) * ink
        else:
            val = white - (white - black) * ink
        if extent is not None:
            x0, x1, yb0, yb1 = extent
            on = (X >= x0) & (X <= x1) & (Y >= yb0) & (Y <= yb1) & (den > 0)
            val = np.where(on, val, surround)
        out[ys[0]:ys[-1] + 1] = val.mean(axis=(2, 3))
    if blur > 0:
        out = cv2.GaussianBlur(out, (0, 0), blur)
    yy, xx = np.mgrid[0:H, 0:W]
    out = out * (1.0 - gradient * (xx / W) + 0.5 * gradient * (yy / H))
    rng = np.random.default_rng(seed)
    out = out + rng.normal(0, noise, out.shape)
    full = 2 ** bits - 1
    img = np.clip(np.rint(out * full), 0, full)
    return img.astype(np.uint8 if bits <= 8 else np.uint16)


def synth(board, *, ink=None, **kw):
    """(image, homography, true image points of all ids) for a board type's default look."""
    view_kw = {k: kw.pop(k) for k in ("tilt", "roll", "fill", "shift", "f") if k in kw}
    size = kw.get("size", SIZE)
    Hm = view(board, size=size, **view_kw)
    if ink is None:
        ink = {"dots": ink_dots, "circles": ink_circles, "asymmetric_circles": ink_circles,
               "chessboard": ink_chessboard, "charuco": ink_charuco}[board.type](board)
    kw.setdefault("inverted", board.inverted)
    img = render(Hm, ink, extent=board_extent(board), **kw)
    truth = project(Hm, board.object_points()[:, :2])
    return img, Hm, truth


def errors(det, truth):
    e = det.image_points - truth[det.ids]
    return np.linalg.norm(e, axis=1)


def rms(det, truth):
    return float(np.sqrt(np.mean(errors(det, truth) ** 2)))


# ----------------------------------------------------------------------------- boards

def dice_board():
    return load_board(TEST_DATA / "dice_board.toml")


MARKED = dict(type="dots", columns=14, rows=10, spacing_m=0.007, dot_diameter_m=0.0035,
              markers={"origin": [2, 2], "x_steps": 5, "y_steps": 4})


def marked_board(**over):
    return board_from_dict({**MARKED, **over})


FIGURES: dict = {}


@pytest.fixture(scope="module", autouse=True)
def report():
    yield
    if FIGURES:
        print("\nboard detection figures:")
        for k, v in FIGURES.items():
            print(f"  {k}: {v}")


def _found(det, what=""):
    assert isinstance(det, Detection), f"{what}: rejected: {getattr(det, 'reason', det)}"
    return det


# ----------------------------------------------------------------------------- synthetic: dots

@pytest.mark.parametrize("name, board, kw", [
    ("dots, markers, moderate view", marked_board(), {}),
    ("dots, markers, steep view", marked_board(), dict(tilt=(45.0, -30.0), roll=30.0)),
    ("dots, markers, blur 2 px noise 2 %", marked_board(), dict(blur=2.0, noise=0.02)),
    ("dots, markers, small (pitch ~8 px)", marked_board(), dict(fill=0.15, blur=0.8)),
    ("dots, DICe layout", None, dict(tilt=(25.0, 20.0), roll=-10.0)),
    ("dots, markers, white on black, 12-bit", marked_board(inverted=True), dict(bits=12, noise=0.005)),
])
def test_marked_dots_every_dot_with_its_id_and_subpixel_centre(name, board, kw):
    board = board or dice_board()
    img, Hm, truth = synth(board, **kw)
    det = _found(detect_board(board, img), name)
    assert len(det.ids) == board.n_points and np.array_equal(det.ids, np.arange(board.n_points))
    err = errors(det, truth)
    FIGURES[f"RMS {name}"] = f"{rms(det, truth):.4f} px (max {err.max():.3f}, bias corrected "
    FIGURES[f"RMS {name}"] += f"{det.quality['perspective_bias_max_px']:.3f} px max)"
    limit = RMS_DOTS_MAX * (2 if kw.get("blur", 1.0) > 1.5 else 1)
    assert rms(det, truth) < limit and err.max() < 0.5 / 2.5 + limit
    assert det.quality["orientation"] == "fixed by the markers" and not det.quality["half_turn_ambiguous"]


def test_perspective_bias_correction_is_what_makes_steep_views_accurate():
    board = marked_board()
    img, _, truth = synth(board, tilt=(45.0, -30.0), roll=30.0)
    on = _found(detect_board(board, img))
    off = _found(detect_board(board, img, correct_perspective_bias=False))
    FIGURES["RMS dots steep view without bias correction"] = f"{rms(off, truth):.4f} px"
    assert rms(on, truth) < 0.6 * rms(off, truth)


def test_a_marked_board_turned_half_round_keeps_its_ids():
    board = marked_board()
    for roll in (180.0, 95.0, -60.0):
        img, _, truth = synth(board, roll=roll, fill=0.55, size=SMALL)
        det = _found(detect_board(board, img), f"roll {roll}")
        assert len(det.ids) == board.n_points
        assert errors(det, truth).max() < 0.2, f"roll {roll}: ids wrong"


def test_a_mirrored_image_of_a_marked_board_is_rejected():
    board = marked_board()
    img, _, _ = synth(board)
    det = detect_board(board, cv2.flip(img, 1))
    assert isinstance(det, Rejection) and det.reason.startswith("mirrored")
    det = detect_board(board, cv2.flip(img, 0))
    assert isinstance(det, Rejection) and det.reason.startswith("mirrored")


def test_partial_boards_are_rejected_as_partial():
    board = marked_board()
    img, _, truth = synth(board, roll=0.0, tilt=(0.0, 0.0))
    # all three markers in view, about 60 % of the dots
    x_cut = int(np.sort(truth[:, 0])[int(0.6 * len(truth))]) + 2
    x_cut = max(x_cut, int(truth[:, 0].min()) + 1)
    det = detect_board(board, img[:, :x_cut].copy())
    assert isinstance(det, Rejection) and det.reason.startswith("partial"), det
    # a crop that loses a marker
    xm = truth[board.markers.grid_positions()["x"][1] * board.columns + board.markers.grid_positions()["x"][0], 0]
    det = detect_board(board, img[:, :int(xm) - 3].copy())
    assert isinstance(det, Rejection) and det.reason.startswith("partial"), det
    # a lower threshold accepts the 60 % view, with the right ids
    det = _found(detect_board(board, img[:, :x_cut].copy(), min_fraction=0.5))
    assert errors(det, truth).max() < 0.2


def test_nothing_in_an_empty_image():
    board = marked_board()
    rng = np.random.default_rng(3)
    empty = np.clip(120 + rng.normal(0, 3, (SIZE[1], SIZE[0])), 0, 255).astype(np.uint8)
    for img in (empty, np.zeros((480, 640, 3), np.uint8)):
        det = detect_board(board, img)
        assert isinstance(det, Rejection) and det.reason.startswith("board not found"), det


def test_unmarked_grid_complete_and_non_square_is_labelled_by_the_convention():
    board = board_from_dict(dict(type="dots", columns=9, rows=6, spacing_m=0.01))
    img, _, truth = synth(board)
    det = _found(detect_board(board, img))
    assert len(det.ids) == 54 and errors(det, truth).max() < 0.1
    assert det.quality["half_turn_ambiguous"]
    FIGURES["RMS dots, no markers"] = f"{rms(det, truth):.4f} px"
    # turned half round, the convention (+x toward the image's right) gives the half-turned ids
    img, _, truth = synth(board, roll=180.0)
    det = _found(detect_board(board, img))
    assert errors(det, truth[::-1]).max() < 0.1
    # x axis near vertical: the convention cannot decide
    img, _, _ = synth(board, roll=90.0)
    det = detect_board(board, img)
    assert isinstance(det, Rejection) and det.reason.startswith("ambiguous orientation")
    # a partial view of an unmarked grid cannot be labelled
    img, _, truth = synth(board, roll=0.0)
    det = detect_board(board, img[:, :int(np.median(truth[:, 0]))].copy())
    assert isinstance(det, Rejection) and det.reason.startswith("partial")


def test_unmarked_square_grid_is_ambiguous():
    board = board_from_dict(dict(type="dots", columns=7, rows=7, spacing_m=0.01))
    img, _, _ = synth(board)
    det = detect_board(board, img)
    assert isinstance(det, Rejection) and det.reason.startswith("ambiguous orientation")


def test_dot_detection_is_fast_on_a_large_frame():
    board = marked_board()
    img, _, truth = synth(board, size=(1920, 1200), fill=0.5, ss=2)
    detect_board(board, img)
    best = min(_timed(detect_board, board, img) for _ in range(3))
    FIGURES["time, 1920x1200 synthetic dots"] = f"{best:.3f} s"
    assert best < 1.0


def _timed(fn, *args):
    t = time.perf_counter()
    fn(*args)
    return time.perf_counter() - t


# ----------------------------------------------------------------------------- synthetic: OpenCV targets

@pytest.mark.parametrize("name, spec, kw, limit", [
    ("chessboard 9x6", dict(type="chessboard", columns=9, rows=6, spacing_m=0.02), {}, 0.06),
    ("chessboard 9x6 blur 2", dict(type="chessboard", columns=9, rows=6, spacing_m=0.02), dict(blur=2.0), 0.1),
    ("circles 7x5", dict(type="circles", columns=7, rows=5, spacing_m=0.02), {}, RMS_DOTS_MAX),
    ("asymmetric circles 4x11", dict(type="asymmetric_circles", columns=4, rows=11, spacing_m=0.015), {},
     RMS_DOTS_MAX),
    ("charuco 7x5 white on black", dict(type="charuco", columns=7, rows=5, spacing_m=0.03,
                                        dictionary="DICT_4X4_1000", marker_scale=0.75, inverted=True), {}, 0.06),
    ("charuco 5x7", dict(type="charuco", columns=5, rows=7, spacing_m=0.03, dictionary="DICT_5X5_100",
                         marker_scale=0.7), dict(tilt=(35.0, 10.0), roll=-20.0), 0.06),
])
def test_opencv_targets_every_point_with_its_id(name, spec, kw, limit):
    board = board_from_dict(spec)
    img, _, truth = synth(board, **kw)
    det = _found(detect_board(board, img), name)
    assert np.array_equal(det.ids, np.arange(board.n_points))
    err = errors(det, truth)
    FIGURES[f"RMS {name}"] = f"{rms(det, truth):.4f} px (max {err.max():.3f}) [{det.quality['method']}]"
    assert rms(det, truth) < limit and err.max() < 3 * limit


def test_charuco_corner_ids_are_our_ids():
    from chutescope.core.calibration.boards.opencv_targets import charuco_board

    for c, r in ((4, 5), (7, 5), (5, 7)):
        board = board_from_dict(dict(type="charuco", columns=c, rows=r, spacing_m=0.054,
                                     dictionary="DICT_4X4_1000", marker_scale=0.75))
        cb, _ = charuco_board(board)
        assert np.allclose(np.asarray(cb.getChessboardCorners()), board.object_points(), atol=1e-7)


def test_chessboard_colours_fix_the_half_turn_and_square_patterns_are_refused():
    board = board_from_dict(dict(type="chessboard", columns=9, rows=6, spacing_m=0.02))   # 9 + 6 odd
    for roll in (0.0, 180.0, 90.0, -120.0):
        img, _, truth = synth(board, roll=roll, size=SMALL, fill=0.6)
        det = _found(detect_board(board, img), f"roll {roll}")
        assert errors(det, truth).max() < 0.3, f"roll {roll}: ids wrong"
        assert det.quality["orientation"] == "fixed by the square colours"
    even = board_from_dict(dict(type="chessboard", columns=8, rows=6, spacing_m=0.02))   # half-turn symmetric
    img, _, truth = synth(even, roll=180.0, size=SMALL)
    det = _found(detect_board(even, img))
    assert det.quality["half_turn_ambiguous"] and errors(det, truth[::-1]).max() < 0.3
    square = board_from_dict(dict(type="chessboard", columns=7, rows=7, spacing_m=0.02))
    img, _, _ = synth(square, size=SMALL)
    det = detect_board(square, img)
    assert isinstance(det, Rejection) and det.reason.startswith("ambiguous orientation")


def test_asymmetric_grid_with_odd_rows_has_one_labelling_at_any_roll():
    board = board_from_dict(dict(type="asymmetric_circles", columns=4, rows=11, spacing_m=0.015))
    for roll in (0.0, 180.0, 90.0, 250.0):
        img, _, truth = synth(board, roll=roll, size=SMALL, fill=0.6)
        det = _found(detect_board(board, img), f"roll {roll}")
        assert errors(det, truth).max() < 0.2, f"roll {roll}: ids wrong"
        assert not det.quality.get("half_turn_ambiguous", False)


def test_mirrored_charuco_is_reported_as_mirrored():
    board = board_from_dict(dict(type="charuco", columns=7, rows=5, spacing_m=0.03, dictionary="DICT_4X4_1000",
                                 marker_scale=0.75))
    img, _, _ = synth(board)
    det = detect_board(board, cv2.flip(img, 1))
    assert isinstance(det, Rejection) and det.reason.startswith("mirrored")


# ----------------------------------------------------------------------------- real data: DICe

def _dice_input():
    root = ET.parse(DICE / "sim_dot_input.xml").getroot()
    return {p.get("name"): p.get("value") for p in root.iter("Parameter")}


@pytest.fixture(scope="module")
def dice_detections():
    if not DICE.is_dir():
        pytest.skip(f"shared data folder {DICE} is absent")
    board = dice_board()
    out = {}
    for path in sorted(DICE.glob("dot_*_*.jpeg")):
        img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        out[path.stem] = (img.shape, detect_board(board, img))
    return board, out


def test_dice_board_toml_is_dices_own_description():
    if not DICE.is_dir():
        pytest.skip(f"shared data folder {DICE} is absent")
    p = _dice_input()
    board = dice_board()
    nx, ny = int(p["num_cal_fiducials_x"]), int(p["num_cal_fiducials_y"])
    ox, oy = int(p["cal_origin_x"]), int(p["cal_origin_y"])
    to_x, to_y = int(p["num_cal_fiducials_origin_to_x_marker"]), int(p["num_cal_fiducials_origin_to_y_marker"])
    assert (board.columns, board.rows) == (nx, ny)
    assert board.spacing_m == pytest.approx(float(p["cal_target_spacing_size"]) / 1000)
    assert p["cal_target_type"] == "BLACK_ON_WHITE_W_DONUT_DOTS" and not board.inverted

    # DICe grid (x index, y index, y "up") -> ours (column, row = ny - 1 - y index)
    def ours(i, j):
        return (i, ny - 1 - j)

    pos = board.markers.grid_positions()
    assert pos["origin"] == ours(ox, oy)
    assert pos["x"] == ours(ox + to_x - 1, oy)          # DICe counts the end dots: 10 dots = 9 steps
    assert pos["y"] == ours(ox, oy + to_y - 1)


def test_dice_every_image_detected_with_dices_origin_and_axes(dice_detections):
    board, dets = dice_detections
    assert len(dets) == 42
    C = board.columns
    pos = board.markers.grid_positions()
    mid = {k: v[1] * C + v[0] for k, v in pos.items()}
    counts = {}
    for name, (shape, det) in dets.items():
        det = _found(det, name)
        counts[name] = len(det.ids)
        assert len(det.ids) >= 0.8 * board.n_points
        p = dict(zip(det.ids.tolist(), det.image_points))
        for k in mid.values():
            assert k in p, f"{name}: a marker is missing"
        o, x, y = p[mid["origin"]], p[mid["x"]], p[mid["y"]]
        # DICe's own rule (reorder_keypoints): cross(x - origin, y - origin) < 0 in image coordinates
        cross = (x[0] - o[0]) * (y[1] - o[1]) - (x[1] - o[1]) * (y[0] - o[0])
        assert cross < 0, f"{name}: DICe would read the axes the other way"
        # the marker ids sit on the donuts: their centres are lighter than their neighbours'
        g = cv2.cvtColor(cv2.imread(str(DICE / f"{name}.jpeg")), cv2.COLOR_BGR2GRAY).astype(float)
        for k in mid.values():
            cx, cy = np.rint(p[k]).astype(int)
            assert g[cy, cx] > 60, f"{name}: id {k} is not on a donut"
        some = [k for k in p if k not in mid.values()][:10]
        assert all(g[int(round(p[k][1])), int(round(p[k][0]))] < 60 for k in some)
        # every dot of the grid that lies wholly inside the image was found
        from chutescope.core.calibration.boards.detect import homography

        Hm = homography(board.object_points()[det.ids, :2], det.image_points)
        missing = np.setdiff1d(np.arange(board.n_points), det.ids)
        q = project(Hm, board.object_points()[missing, :2])
        r = math.sqrt(det.quality["mean_dot_area_px"] / math.pi) + 3
        h, w = shape[:2]
        inside = (q[:, 0] > r) & (q[:, 1] > r) & (q[:, 0] < w - 1 - r) & (q[:, 1] < h - 1 - r)
        assert not inside.any(), f"{name}: dots {missing[inside]} in view but not found"
    # the origin marker stays in the lower left quadrant in every view (the poses vary moderately)
    for name, (shape, det) in dets.items():
        o = det.image_points[list(det.ids).index(mid["origin"])]
        assert o[0] < shape[1] / 2 and o[1] > shape[0] / 2, name
    # left and right views of a pair see the origin in about the same place (baseline)
    for k in range(21):
        a, b = dets[f"dot_{k:02d}_0"][1], dets[f"dot_{k:02d}_1"][1]
        pa = a.image_points[list(a.ids).index(mid["origin"])]
        pb = b.image_points[list(b.ids).index(mid["origin"])]
        assert np.linalg.norm(pa - pb) < 200
    FIGURES["DICe images detected"] = f"{len(counts)} of 42; dots per image {min(counts.values())}-" \
        f"{max(counts.values())} (total {sum(counts.values())}; the rest are cut by the image border)"
    hr = [d.quality["homography_rms_px"] for _, d in dets.values()]
    FIGURES["DICe homography residual RMS"] = f"median {np.median(hr):.3f} px (lens distortion included)"


def test_dice_description_read_literally_does_not_fit_the_images():
    """DICe's numbers taken as BOARD.toml steps (origin [2, 2], x_steps 10, y_steps 6) do not match
    the donuts (9 and 5 pitches apart); with the steps right but DICe's handedness (y_steps = +5)
    every view reads as mirrored."""
    if not DICE.is_dir():
        pytest.skip(f"shared data folder {DICE} is absent")
    img = cv2.imread(str(DICE / "dot_00_0.jpeg"), cv2.IMREAD_UNCHANGED)
    base = dict(type="dots", columns=14, rows=10, spacing_m=0.007)
    literal = board_from_dict({**base, "markers": {"origin": [2, 2], "x_steps": 10, "y_steps": 6}})
    det = detect_board(literal, img)
    assert isinstance(det, Rejection) and det.reason.startswith("markers: the donut markers found do not match")
    dice_handed = board_from_dict({**base, "markers": {"origin": [2, 2], "x_steps": 9, "y_steps": 5}})
    det = detect_board(dice_handed, img)
    assert isinstance(det, Rejection) and det.reason.startswith("mirrored")


def test_dice_detection_is_fast():
    if not DICE.is_dir():
        pytest.skip(f"shared data folder {DICE} is absent")
    board = dice_board()
    img = cv2.imread(str(DICE / "dot_08_1.jpeg"), cv2.IMREAD_UNCHANGED)
    detect_board(board, img)
    best = min(_timed(detect_board, board, img) for _ in range(3))
    FIGURES["time, DICe 1920x1200"] = f"{best:.3f} s"
    assert best < 1.0


# ----------------------------------------------------------------------------- real data: Caliscope

def test_caliscope_board_toml_is_caliscopes_own_description():
    if not CALISCOPE.is_dir():
        pytest.skip(f"shared data folder {CALISCOPE} is absent")
    import tomllib

    theirs = tomllib.loads((CALISCOPE / "charuco.toml").read_text())
    board = load_board(TEST_DATA / "caliscope_charuco.toml")
    assert (board.columns, board.rows) == (theirs["columns"], theirs["rows"])
    assert board.dictionary == theirs["dictionary"] and board.inverted == theirs["inverted"]
    assert board.marker_scale == theirs["aruco_scale"]
    assert board.spacing_m == pytest.approx(theirs["square_size_override_cm"] / 100)
    assert not theirs["legacy_pattern"] and not board.extra.get("legacy_pattern", False)


def test_caliscope_charuco_in_the_four_videos():
    if not CALISCOPE.is_dir():
        pytest.skip(f"shared data folder {CALISCOPE} is absent")
    from chutescope.core.footage.frames import open_source

    board = load_board(TEST_DATA / "caliscope_charuco.toml")
    summary = {}
    for cam in range(4):
        src = open_source(CALISCOPE / "calibration" / "extrinsic" / f"cam_{cam}.mp4")
        n_det, corners, behind = 0, [], 0
        for i in range(len(src)):
            det = detect_board(board, src.read(i))
            if isinstance(det, Detection):
                n_det += 1
                corners.append(len(det.ids))
                behind += bool(det.quality.get("seen_from_behind"))
                assert det.quality["homography_rms_px"] < 3.0
        summary[cam] = (len(src), n_det, corners, behind)
        FIGURES[f"Caliscope cam_{cam}"] = (f"{n_det} of {len(src)} frames detected, corners per detection "
                                           f"{np.mean(corners) if corners else 0:.1f} "
                                           f"(min {min(corners, default=0)}, max {max(corners, default=0)}); "
                                           f"{behind} seen from behind")
        if cam == 1:  # without `transparent` the same frames are mirror images, reported as such
            from dataclasses import replace

            opaque = replace(board, extra={k: v for k, v in board.extra.items() if k != "transparent"})
            reasons = [detect_board(opaque, src.read(i)) for i in range(0, len(src), 6)]
            assert all(isinstance(r, Rejection) for r in reasons)
            assert sum(r.reason.startswith("mirrored") for r in reasons) >= len(reasons) - 1
        src.close()
    # cameras 0, 2 and 3 see the board's front in most frames; camera 1 sees it only from behind
    # (its frames show the board only in the mirror image): accepted because the board is transparent
    for cam in (0, 2, 3):
        assert summary[cam][1] >= 20 and summary[cam][3] == 0
    assert summary[1][1] >= 40 and summary[1][3] == summary[1][1]
