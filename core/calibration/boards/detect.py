"""Find a calibration board in one image: point ids (indices into Board.object_points()) and
their sub-pixel image positions, or a Rejection that says why nothing usable was found.

    det = detect_board(board, frame)      # native frame: uint8/uint16, grey or BGR
    if isinstance(det, Rejection): print(det.reason)

Image coordinates follow OpenCV: x to the right, y down, pixel centres at integer coordinates.

Handedness of the board frame (spec.py: x along the columns, y along the rows): seen from the
front of the print, +y is 90 degrees clockwise from +x, like an image's axes, so z = x cross y
points into the board, away from a camera in front of it (OpenCV's chessboard and ChArUco
frames). A front view therefore maps the board's x, y to the image with a positive Jacobian
determinant. (DICe's dot-target frame has the other handedness: see tests/data/dice_board.toml
for how its description is written as a BOARD.toml.)

Orientation policy (the same for every board type; see orient_labelling):
- A detection whose labelling would show the board mirrored (negative determinant) is rejected
  as "mirrored" when the pattern can tell: dots with markers (the marker triple's handedness),
  ChArUco (the markers decode only in the mirror image). For a mirror-symmetric pattern (plain
  grids, chessboards, circle grids) a mirror image cannot be told from a rotated view and the
  un-mirrored labelling is taken.
- A pattern that looks the same turned by 90 degrees (square plain grid) is rejected as
  "ambiguous orientation".
- Chessboards with columns + rows odd: the half-turn swaps the square colours, so the colours
  decide it (point 0 at the corner of a black corner square; white when inverted).
- A pattern that looks the same turned by 180 degrees (plain non-square grids, chessboards with
  columns + rows even, symmetric circle grids, asymmetric grids with an even row count) is
  labelled by a convention, flagged quality["half_turn_ambiguous"] = True: of the two
  labellings, the one whose board +x axis points to the image's right. Where that axis is
  within HALF_TURN_TIE_DEG of vertical the choice would flip between neighbouring views, so the
  detection is rejected as "ambiguous orientation". Two cameras that see such a board from very
  different roll angles can label it differently: use a marked board (dots with markers,
  ChArUco) for multi-camera calibration.
"""
from __future__ import annotations

import numpy as np

from .detection import Detection, Rejection, homography  # noqa: F401  (what a caller gets back)
from .dot_grid import detect_dot_grid
from .opencv_targets import detect_opencv_target
from .spec import Board


def detect_board(board: Board, image: np.ndarray, **options) -> Detection | Rejection:
    """Detect `board` in a native frame (uint8 or uint16, grey (H, W) or BGR (H, W, 3)).

    options go to the type's detector: dot grids take min_fraction (default 1.0 without markers,
    0.8 with) and correct_perspective_bias (default True); OpenCV targets take min_points."""
    image = np.asarray(image)
    if image.ndim not in (2, 3) or image.size == 0:
        return Rejection(f"not an image: array of shape {image.shape}")
    if board.type == "dots":
        return detect_dot_grid(board, image, **options)
    return detect_opencv_target(board, image, **options)
