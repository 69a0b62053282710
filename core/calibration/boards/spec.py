"""BOARD.toml: what a calibration target looks like, and its points in the board's own frame.

    type = "dots"            # dots | circles | asymmetric_circles | chessboard | charuco
    columns = 14             # dots/circles: dots per row; chessboard: inner corners per row;
    rows = 10                #   charuco: squares per row / column
    spacing_m = 0.007        # centre-to-centre pitch (dots, circles), square side (chessboard, charuco)
    dot_diameter_m = 0.0035  # optional, dots and circles (default spacing / 2)
    [markers]                # dots only: donut-shaped marker dots fix origin and axes
    origin = [2, 7]          # grid (column, row) of the origin marker
    x_steps = 9              # the x marker lies x_steps columns from the origin (negative: toward -x)
    y_steps = -5             # the y marker lies |y_steps| rows from the origin, here toward -y
    # charuco only:
    dictionary = "DICT_4X4_1000"
    marker_scale = 0.75      # marker side / square side
    inverted = true          # white on black print
    transparent = true       # charuco: the board may be seen from behind (transparent or two-sided
                             # display); mirror-image views are then accepted as back views

Board frame: z = 0 on the board; x along the columns, y along the rows, so that seen from the
front the board's +y is 90° clockwise from +x, as an image's axes (OpenCV's chessboard and
ChArUco frames; z points into the board). For a dot board with markers the origin is the origin
marker's centre. Point ids are row * columns + column. (tests/data/dice_board.toml shows how
DICe's cal_origin_x/y and num_cal_fiducials_origin_to_x/y_marker map onto [markers].)
"""
from __future__ import annotations

import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ...errors import InputError

TYPES = ("dots", "circles", "asymmetric_circles", "chessboard", "charuco")


@dataclass
class Markers:
    origin: tuple[int, int]
    x_steps: int
    y_steps: int

    def grid_positions(self) -> dict[str, tuple[int, int]]:
        i0, j0 = self.origin
        return {"origin": (i0, j0), "x": (i0 + self.x_steps, j0), "y": (i0, j0 + self.y_steps)}


@dataclass
class Board:
    type: str
    columns: int
    rows: int
    spacing_m: float
    dot_diameter_m: float | None = None
    markers: Markers | None = None
    dictionary: str | None = None
    marker_scale: float | None = None
    inverted: bool = False
    source: str | None = None
    extra: dict = field(default_factory=dict)

    @property
    def n_points(self) -> int:
        if self.type == "charuco":
            return (self.columns - 1) * (self.rows - 1)
        return self.columns * self.rows

    def grid_index(self, point_id: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(column, row) of point ids (dots, circles, chessboard; charuco inner corners)."""
        cols = self.columns - 1 if self.type == "charuco" else self.columns
        pid = np.asarray(point_id)
        return pid % cols, pid // cols

    def object_points(self) -> np.ndarray:
        """(n_points, 3) point coordinates in metres in the board frame, indexed by point id."""
        if self.type == "charuco":
            cols, rows = self.columns - 1, self.rows - 1
            i, j = np.meshgrid(np.arange(cols), np.arange(rows))
            # cv2.aruco.CharucoBoard's inner corners: (i + 1, j + 1) squares from the board corner
            xy = np.stack([(i.ravel() + 1) * self.spacing_m, (j.ravel() + 1) * self.spacing_m], -1)
        elif self.type == "asymmetric_circles":
            i, j = np.meshgrid(np.arange(self.columns), np.arange(self.rows))
            # OpenCV's asymmetric grid: every other row shifted by half the (doubled) pitch
            xy = np.stack([(2 * i.ravel() + j.ravel() % 2) * self.spacing_m, j.ravel() * self.spacing_m], -1)
        else:
            i, j = np.meshgrid(np.arange(self.columns), np.arange(self.rows))
            xy = np.stack([i.ravel() * self.spacing_m, j.ravel() * self.spacing_m], -1)
            if self.markers is not None:
                xy -= np.array(self.markers.origin, dtype=float) * self.spacing_m
        return np.concatenate([xy, np.zeros((len(xy), 1))], axis=1)


def load_board(path: str | Path) -> Board:
    path = Path(path)
    if not path.is_file():
        raise InputError("board file does not exist", path=path, fix="give the BOARD.toml that describes the target")
    try:
        data = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise InputError(f"not valid TOML: {exc}", path=path) from exc
    return board_from_dict(data, source=str(path))


def board_from_dict(data: dict, source: str | None = None) -> Board:
    def bad(what, fix="see the BOARD.toml layout in the README"):
        raise InputError(what, path=source, fix=fix)

    kind = data.get("type")
    if kind not in TYPES:
        bad(f"type is {kind!r}; it must be one of {', '.join(TYPES)}")
    for key in ("columns", "rows", "spacing_m"):
        if key not in data:
            bad(f"missing {key!r}")
    columns, rows, spacing = data["columns"], data["rows"], data["spacing_m"]
    if not (isinstance(columns, int) and isinstance(rows, int) and columns >= 2 and rows >= 2):
        bad(f"columns and rows must be integers >= 2, got {columns!r}, {rows!r}")
    if not isinstance(spacing, (int, float)) or not spacing > 0:
        bad(f"spacing_m must be a positive number of metres, got {spacing!r}")
    markers = None
    if "markers" in data:
        if kind != "dots":
            bad("a [markers] table is only for type = \"dots\"")
        m = data["markers"]
        try:
            markers = Markers(origin=(int(m["origin"][0]), int(m["origin"][1])), x_steps=int(m["x_steps"]),
                              y_steps=int(m["y_steps"]))
        except (KeyError, TypeError, IndexError, ValueError):
            bad("[markers] needs origin = [column, row], x_steps and y_steps (integers)")
        for label, (i, j) in markers.grid_positions().items():
            if not (0 <= i < columns and 0 <= j < rows):
                bad(f"the {label} marker at grid ({i}, {j}) is outside the {columns}x{rows} grid")
        if markers.x_steps == 0 or markers.y_steps == 0:
            bad("x_steps and y_steps must not be zero")
    if kind == "charuco":
        for key in ("dictionary", "marker_scale"):
            if key not in data:
                bad(f"a charuco board needs {key!r}")
        import cv2

        if not hasattr(cv2.aruco, str(data["dictionary"])):
            bad(f"unknown ArUco dictionary {data['dictionary']!r}", fix="use an OpenCV name such as DICT_4X4_1000")
        if not 0 < float(data["marker_scale"]) < 1:
            bad(f"marker_scale must be between 0 and 1, got {data['marker_scale']!r}")
    known = {"type", "columns", "rows", "spacing_m", "dot_diameter_m", "markers", "dictionary", "marker_scale",
             "inverted"}
    return Board(type=kind, columns=columns, rows=rows, spacing_m=float(spacing),
                 dot_diameter_m=float(data["dot_diameter_m"]) if "dot_diameter_m" in data else None,
                 markers=markers, dictionary=data.get("dictionary"),
                 marker_scale=float(data["marker_scale"]) if "marker_scale" in data else None,
                 inverted=bool(data.get("inverted", False)), source=source,
                 extra={k: v for k, v in data.items() if k not in known})
