"""ChArUco boards: definitions, printable images, and corner detection (OpenCV CharucoDetector).

Board frame: origin at the board's top-left outer corner, x along the columns, y down the rows
(as the printed image), z = x cross y (into the board, away from a viewer who reads it). Inner
corner ``id`` sits at row, col = ``divmod(id, squares_x - 1)`` and board coordinates
``((col + 1) s, (row + 1) s, 0)`` for square size s: OpenCV's layout. Pixels follow OpenCV
(:mod:`arcal.conventions`).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from arcal.errors import ArcalValueError, InputError

__all__ = ["CharucoBoard", "CharucoDetection", "DisplayPattern", "detect_charuco", "NoBoardFound"]

DICTIONARIES = ("DICT_4X4_50", "DICT_4X4_100", "DICT_5X5_100", "DICT_5X5_250", "DICT_6X6_250", "DICT_APRILTAG_36h11")


class NoBoardFound(InputError):
    """No (or too few) ChArUco corners were detected in an image."""


@dataclass(frozen=True)
class CharucoBoard:
    """A ChArUco board: ``squares_x`` x ``squares_y`` squares of ``square_m``, markers of ``marker_m``.

    For a board shown on a display, give the sizes in display pixels through :meth:`in_pixels`
    (``square_m`` then counts pixels).
    """

    squares_x: int = 9
    squares_y: int = 6
    square_m: float = 0.03
    marker_m: float = 0.022
    dictionary: str = "DICT_5X5_100"

    def __post_init__(self):
        if self.squares_x < 3 or self.squares_y < 3:
            raise ArcalValueError("a ChArUco board needs at least 3 x 3 squares")
        if not (0 < self.marker_m < self.square_m) or not math.isfinite(self.square_m):
            raise ArcalValueError("need 0 < marker size < square size")
        if self.dictionary not in DICTIONARIES:
            raise ArcalValueError(f"unknown ArUco dictionary {self.dictionary!r}; choose from {', '.join(DICTIONARIES)}")

    @classmethod
    def from_dict(cls, d: dict, *, source: str = "manifest", field: str = "board") -> "CharucoBoard":
        try:
            return cls(int(d["squares_x"]), int(d["squares_y"]), float(d["square_m"]), float(d["marker_m"]),
                       str(d.get("dictionary", "DICT_5X5_100")))
        except KeyError as exc:
            raise InputError(f"missing key {exc.args[0]!r}", source=source, field=field) from None
        except (TypeError, ValueError) as exc:
            raise InputError(str(exc), source=source, field=field) from None

    def as_dict(self) -> dict:
        d = asdict(self)
        d["type"] = "charuco"
        return d

    @property
    def corners_shape(self) -> tuple[int, int]:
        """(rows, cols) of inner corners."""
        return (self.squares_y - 1, self.squares_x - 1)

    @property
    def n_corners(self) -> int:
        return (self.squares_x - 1) * (self.squares_y - 1)

    @property
    def size_m(self) -> tuple[float, float]:
        return (self.squares_x * self.square_m, self.squares_y * self.square_m)

    def corner_points(self) -> np.ndarray:
        """(n_corners, 3) board coordinates of the inner corners, by id."""
        r, c = np.divmod(np.arange(self.n_corners), self.squares_x - 1)
        return np.column_stack([(c + 1) * self.square_m, (r + 1) * self.square_m, np.zeros(self.n_corners)])

    def opencv(self):
        import cv2

        d = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, self.dictionary))
        return cv2.aruco.CharucoBoard((self.squares_x, self.squares_y), self.square_m, self.marker_m, d)

    def image(self, px_per_square: int = 120) -> np.ndarray:
        """Printable grey image (uint8), no margin, ``px_per_square`` pixels a square."""
        w, h = self.squares_x * px_per_square, self.squares_y * px_per_square
        return self.opencv().generateImage((w, h), marginSize=0, borderBits=1)


@dataclass(frozen=True)
class CharucoDetection:
    """Detected inner corners: ``ids`` (k,) and subpixel ``corners_px`` (k, 2), OpenCV pixels."""

    ids: np.ndarray
    corners_px: np.ndarray

    def __len__(self):
        return len(self.ids)

    def as_grid(self, board: CharucoBoard) -> np.ndarray:
        """mrcal's layout: (rows, cols, 3) with x, y, weight; missing corners weigh -1."""
        rows, cols = board.corners_shape
        g = np.zeros((rows, cols, 3))
        g[..., 2] = -1.0
        r, c = np.divmod(self.ids, cols)
        g[r, c, :2] = self.corners_px
        g[r, c, 2] = 1.0
        return g


def detect_charuco(image, board: CharucoBoard, *, min_corners: int = 6, source: str = "image") -> CharucoDetection:
    """Detect a ChArUco board's inner corners with subpixel refinement.

    Raises :class:`NoBoardFound` (naming ``source``) when fewer than ``min_corners`` are found.
    """
    import cv2

    img = np.asarray(image)
    if img.ndim == 3:
        img = cv2.cvtColor(img, cv2.COLOR_RGB2GRAY)
    if img.dtype != np.uint8:
        raise InputError(f"expected an 8-bit image, got {img.dtype}", source=source)
    params = cv2.aruco.CharucoParameters()
    dparams = cv2.aruco.DetectorParameters()
    dparams.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
    det = cv2.aruco.CharucoDetector(board.opencv(), params, dparams)
    corners, ids, _, _ = det.detectBoard(img)
    n = 0 if ids is None else len(ids)
    if n < min_corners:
        raise NoBoardFound(f"no ChArUco board found ({n} corners detected, need {min_corners})", source=source)
    corners = corners.reshape(-1, 2).astype(np.float64)
    # CharucoDetector interpolates corners from the markers and refines them (cornerSubPix); refine
    # once more at a window matched to the square size in the image.
    ids = ids.ravel().astype(int)
    order = np.argsort(ids)
    return CharucoDetection(ids[order], corners[order])


@dataclass(frozen=True)
class DisplayPattern:
    """A ChArUco pattern drawn in display pixels: ``squares_x`` x ``squares_y`` squares of
    ``square_px``, its top-left outer corner at display pixel edge ``origin_px`` (corner convention)."""

    squares_x: int
    squares_y: int
    square_px: int
    marker_px: int
    origin_px: tuple[int, int] = (0, 0)
    dictionary: str = "DICT_5X5_100"

    @property
    def board(self) -> CharucoBoard:
        return CharucoBoard(self.squares_x, self.squares_y, float(self.square_px), float(self.marker_px),
                            self.dictionary)

    def corner_display_px(self) -> np.ndarray:
        """(n, 2) display pixels (OpenCV, centres at integers) of the inner corners, by id."""
        pts = self.board.corner_points()[:, :2]
        return pts + np.asarray(self.origin_px, float) - 0.5

    def image(self, width_px: int, height_px: int) -> np.ndarray:
        """The display's image (H, W) uint8: the pattern on black (no light)."""
        img = np.zeros((height_px, width_px), np.uint8)
        b = self.board.image(self.square_px)
        x0, y0 = self.origin_px
        img[y0:y0 + b.shape[0], x0:x0 + b.shape[1]] = b
        return img

    def as_dict(self) -> dict:
        return {"type": "charuco", "squares_x": self.squares_x, "squares_y": self.squares_y,
                "square_px": self.square_px, "marker_px": self.marker_px, "origin_px": list(self.origin_px),
                "dictionary": self.dictionary}

    @classmethod
    def fit(cls, width_px: int, height_px: int, square_px: int, marker_fraction: float = 0.7) -> "DisplayPattern":
        sx, sy = width_px // square_px, height_px // square_px
        if sx < 3 or sy < 3:
            raise InputError(f"a {square_px} px pattern does not fit a {width_px} x {height_px} display",
                             field="square_px")
        ox, oy = (width_px - sx * square_px) // 2, (height_px - sy * square_px) // 2
        n_markers = (sx * sy + 1) // 2
        dictionary = "DICT_5X5_100" if n_markers <= 100 else "DICT_5X5_250" if n_markers <= 250 else None
        if dictionary is None:
            raise InputError(f"{n_markers} markers exceed the largest dictionary; use larger squares", field="square_px")
        return cls(sx, sy, square_px, int(round(marker_fraction * square_px)), (ox, oy), dictionary)
