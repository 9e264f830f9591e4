"""Calibration boards defined in a small TOML file: chessboard, ChArUco, circle grids.

A board file names its ``kind`` and its size; lengths carry units (``"24mm"``, ``"0.024m"``)::

    kind = "chessboard"          # inner corners, OpenCV's findChessboardCorners
    corners = [9, 6]             # inner corners across (x), down (y)
    square = "24mm"              # side of one square

    kind = "charuco"             # OpenCV's CharucoDetector
    squares = [10, 7]            # squares across, down
    square = "35mm"
    marker = "26mm"              # side of an ArUco marker
    dictionary = "DICT_5X5_100"

    kind = "circles"             # symmetric circle grid, findCirclesGrid
    circles = [7, 6]             # circles across, down
    spacing = "30mm"             # centre to centre

    kind = "asymmetric-circles"  # OpenCV's asymmetric grid (its pattern_size and square size)
    circles = [4, 11]            # circles in a row, rows
    spacing = "20mm"             # rows are `spacing` apart; circles in a row 2 x `spacing`

A file may carry the type tag and version ``arcal = "board"``, ``version = 1`` (what
``arcal station board`` writes); without them it reads as version 1.

Every board becomes a regular grid of points (rows, cols) with one spacing, the layout mrcal's
``observations_board`` takes: point (row r, col c) sits at board coordinates
``(c * spacing, r * spacing, 0)``. An asymmetric grid is a regular grid of step ``spacing`` with
every other point absent (mrcal weight -1); a ChArUco board's inner corners are its grid.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from arcal.errors import ArcalValueError, InputError, UnitError, reason_of
from arcal.units import parse_length_m

from arcal.tabular import read_toml  # bounded, regular files only (arcal.io's readers)

__all__ = ["Board", "KINDS", "load_board", "board_from_dict", "board_toml", "board_image"]

KINDS = ("chessboard", "charuco", "circles", "asymmetric-circles")
TYPE_TAG = "board"  # optional in a file: ``arcal = "board"``, ``version = 1``
VERSION = 1

_KEYS = {
    "chessboard": ("corners", "square"),
    "charuco": ("squares", "square", "marker", "dictionary"),
    "circles": ("circles", "spacing"),
    "asymmetric-circles": ("circles", "spacing"),
}


@dataclass(frozen=True)
class Board:
    """A calibration board.

    ``size`` is what the file gives: inner corners (chessboard), squares (ChArUco) or circles,
    across x down. ``spacing_m`` is the grid step of the point layout (module docstring);
    ``marker_m`` and ``dictionary`` are ChArUco's.
    """

    kind: str
    size: tuple[int, int]
    spacing_m: float
    marker_m: float | None = None
    dictionary: str | None = None
    source: str | None = None

    @property
    def grid_shape(self) -> tuple[int, int]:
        """(rows, cols) of mrcal's point grid."""
        a, d = self.size
        if self.kind == "chessboard" or self.kind == "circles":
            return (d, a)
        if self.kind == "charuco":
            return (d - 1, a - 1)
        return (d, 2 * a)  # asymmetric: each row holds every other point of a 2a-wide grid

    @property
    def opencv_pattern_size(self) -> tuple[int, int]:
        """``patternSize`` for findChessboardCorners / findCirclesGrid (across, down)."""
        return tuple(self.size)

    def grid_points_m(self) -> np.ndarray:
        """(rows, cols, 3) board coordinates of mrcal's grid points (z = 0)."""
        rows, cols = self.grid_shape
        g = np.zeros((rows, cols, 3))
        g[..., 0] = np.arange(cols)[None, :] * self.spacing_m
        g[..., 1] = np.arange(rows)[:, None] * self.spacing_m
        return g

    def detected_grid_index(self) -> tuple[np.ndarray, np.ndarray]:
        """For the points OpenCV returns (in its order), their (row, col) in mrcal's grid."""
        a, d = self.size
        if self.kind == "asymmetric-circles":
            # OpenCV's order: row i, then j along the row; x = (2 j + i % 2) s, y = i s
            i, j = np.divmod(np.arange(a * d), a)
            return i, 2 * j + i % 2
        rows, cols = self.grid_shape
        return np.divmod(np.arange(rows * cols), cols)

    def charuco(self):
        """The :class:`targets.charuco.CharucoBoard` of a ``charuco`` board."""
        from targets.charuco import CharucoBoard

        if self.kind != "charuco":
            raise ArcalValueError(f"a {self.kind} board is not a ChArUco board")
        return CharucoBoard(self.size[0], self.size[1], self.spacing_m, self.marker_m, self.dictionary)

    def as_dict(self) -> dict:
        d = {"kind": self.kind, "size": list(self.size), "spacing_m": self.spacing_m,
             "grid_rows_cols": list(self.grid_shape)}
        if self.kind == "charuco":
            d.update(marker_m=self.marker_m, dictionary=self.dictionary)
        return d


def _int_pair(v, *, source, field, least):
    if (not isinstance(v, list) or len(v) != 2 or not all(isinstance(x, int) and not isinstance(x, bool) for x in v)):
        raise InputError(f"must be two whole numbers [across, down], got {v!r}", source=source, field=field)
    if min(v) < least or max(v) > 1000:
        raise InputError(f"{v[0]} x {v[1]} is not a usable board (each from {least} to 1000)", source=source,
                         field=field)
    return (int(v[0]), int(v[1]))


def _length(v, *, source, field):
    if isinstance(v, (int, float)) and not isinstance(v, bool):
        raise InputError(f"{v!r} has no unit; write e.g. \"24mm\"", source=source, field=field)
    if not isinstance(v, str):
        raise InputError(f"must be a length such as \"24mm\", got {v!r}", source=source, field=field)
    try:
        x = parse_length_m(v, name=field)
    except UnitError as exc:
        raise InputError(reason_of(exc, field), source=source, field=field) from None
    if not (1e-4 <= x <= 2.0) or not math.isfinite(x):
        raise InputError(f"{v} is implausible for a board (0.1 mm to 2 m)", source=source, field=field)
    return x


def board_from_dict(d: dict, *, source: str = "board") -> Board:
    """A :class:`Board` from a parsed TOML table, with one-line errors naming ``source`` and the key."""
    if not isinstance(d, dict):
        raise InputError("must be a table", source=source)
    kind = d.get("kind")
    if kind not in KINDS:
        raise InputError(f"kind must be one of {', '.join(KINDS)}, got {kind!r}", source=source, field="kind")
    if "arcal" in d and d["arcal"] != TYPE_TAG:
        raise InputError(f"not a board definition (expected arcal = \"{TYPE_TAG}\")", source=source, field="arcal")
    if "version" in d and (isinstance(d["version"], bool) or d["version"] != VERSION):
        raise InputError(f"unsupported version {d['version']!r} (this arcal reads {VERSION})", source=source,
                         field="version")
    allowed = set(_KEYS[kind]) | {"kind", "name", "note", "arcal", "version"}
    extra = sorted(set(d) - allowed)
    if extra:
        raise InputError(f"unknown key for a {kind} board (expected {', '.join(_KEYS[kind])})", source=source,
                         field=extra[0])
    for k in _KEYS[kind]:
        if k not in d and k != "dictionary":
            raise InputError(f"missing (a {kind} board needs {', '.join(_KEYS[kind])})", source=source, field=k)
    if kind == "chessboard":
        # OpenCV's chessboard detector needs more than 2 inner corners each way
        return Board(kind, _int_pair(d["corners"], source=source, field="corners", least=3),
                     _length(d["square"], source=source, field="square"), source=source)
    if kind == "charuco":
        from targets.charuco import DICTIONARIES

        size = _int_pair(d["squares"], source=source, field="squares", least=3)
        sq = _length(d["square"], source=source, field="square")
        mk = _length(d["marker"], source=source, field="marker")
        if not mk < sq:
            raise InputError(f"the marker ({mk * 1e3:g} mm) must be smaller than the square ({sq * 1e3:g} mm)",
                             source=source, field="marker")
        dic = d.get("dictionary", "DICT_5X5_100")
        if dic not in DICTIONARIES:
            raise InputError(f"unknown ArUco dictionary {dic!r}; choose from {', '.join(DICTIONARIES)}", source=source,
                             field="dictionary")
        n_markers = (size[0] * size[1]) // 2
        cap = int(dic.rsplit("_", 1)[-1]) if dic[-1].isdigit() and "APRILTAG" not in dic else 587
        if n_markers > cap:
            raise InputError(f"{size[0]} x {size[1]} squares need {n_markers} markers, {dic} has {cap}",
                             source=source, field="dictionary")
        return Board(kind, size, sq, mk, dic, source=source)
    least = 3 if kind == "asymmetric-circles" else 2
    return Board(kind, _int_pair(d["circles"], source=source, field="circles", least=least),
                 _length(d["spacing"], source=source, field="spacing"), source=source)


def load_board(path) -> Board:
    """Read a board TOML file (module docstring)."""
    p = Path(path)
    return board_from_dict(read_toml(p, field="--board"), source=str(p))


def _mm(x: float) -> str:
    return f"{x * 1e3:.6g}mm"


def board_toml(board: Board, *, comment: str = "", tagged: bool = True) -> str:
    """The TOML text of ``board`` (what :func:`load_board` reads back); ``tagged``: with the type tag
    and version (a file of its own), else the bare table (inside a capture manifest)."""
    head = "".join(f"# {line}\n" for line in comment.splitlines())
    if tagged:
        head += f'arcal = "{TYPE_TAG}"\nversion = {VERSION}\n'
    if board.kind == "chessboard":
        body = (f'kind = "chessboard"\ncorners = [{board.size[0]}, {board.size[1]}]  # inner corners across, down\n'
                f'square = "{_mm(board.spacing_m)}"\n')
    elif board.kind == "charuco":
        body = (f'kind = "charuco"\nsquares = [{board.size[0]}, {board.size[1]}]  # squares across, down\n'
                f'square = "{_mm(board.spacing_m)}"\nmarker = "{_mm(board.marker_m)}"\n'
                f'dictionary = "{board.dictionary}"\n')
    else:
        body = (f'kind = "{board.kind}"\ncircles = [{board.size[0]}, {board.size[1]}]  # across, down\n'
                f'spacing = "{_mm(board.spacing_m)}"\n')
    return head + body


def board_image(board: Board, px_per_spacing: int) -> np.ndarray:
    """A printable grey image (uint8) of ``board``, ``px_per_spacing`` pixels a grid step.

    Chessboards and circle grids get a white margin of one step (the detectors need a quiet border);
    ChArUco boards are drawn by OpenCV without a margin, as before.
    """
    import cv2

    s = int(px_per_spacing)
    if board.kind == "charuco":
        return board.charuco().image(s)
    if board.kind == "chessboard":
        nx, ny = board.size[0] + 1, board.size[1] + 1  # squares
        img = np.full(((ny + 2) * s, (nx + 2) * s), 255, np.uint8)
        for r in range(ny):
            for c in range(nx):
                if (r + c) % 2 == 0:
                    img[(r + 1) * s:(r + 2) * s, (c + 1) * s:(c + 2) * s] = 0
        return img
    rows, cols = board.grid_shape
    img = np.full(((rows + 1) * s, (cols + 1) * s), 255, np.uint8)  # centres one step from the edges
    r_i, c_i = board.detected_grid_index()
    radius = CIRCLE_DIAMETER_FRACTION[board.kind] * s / 2
    shift = 4  # cv2.circle's sub-pixel bits
    for r, c in zip(r_i, c_i):
        centre = (int(round((c + 1) * s * 16)) - 8, int(round((r + 1) * s * 16)) - 8)
        cv2.circle(img, centre, int(round(radius * 16)), 0, thickness=-1, lineType=cv2.LINE_AA, shift=shift)
    return img


#: Printed circle diameter as a fraction of the grid step.
CIRCLE_DIAMETER_FRACTION = {"circles": 0.5, "asymmetric-circles": 0.7}
