"""Detection in camera images (OpenCV): calibration boards (:func:`detect_board`) and the card's dots
(:func:`detect_dots`).

Boards (:mod:`targets.boards`): a chessboard's inner corners with ``findChessboardCorners`` and
``cornerSubPix``; ChArUco corners with ``CharucoDetector``; circle grids with ``findCirclesGrid``.
Each detection is returned in mrcal's layout, a (rows, cols, 3) grid of x, y, weight with weight -1
where a point was not seen.

Dots: intensity-weighted subpixel centres.

Dark dots on a bright card: threshold the red channel (the card's red print stays bright there, the
grey dots do not) with Otsu, take the holes of the bright card (``findContours`` with a two-level
hierarchy), keep the round ones, then refine each centre as the centroid (``cv2.moments``) of
``max(0, I_card - I)`` in a window around it, ``I_card`` the card's level at the window's border.
For a blob that is symmetric about its centre this centroid is unbiased; anti-aliased edges count
by their coverage. Pixels: OpenCV convention (:mod:`arcal.conventions`).
"""

from __future__ import annotations

import math

import numpy as np

from arcal.errors import InputError

__all__ = ["detect_dots", "NoDotsFound", "detect_board", "BoardNotFound", "to_grey",
           "read_corners_vnl", "corners_vnl_text"]


class NoDotsFound(InputError):
    """Fewer dots than expected were found."""


def detect_dots(image, *, expected_px=None, min_radius_px: float = 2.0, source: str = "image") -> np.ndarray:
    """Centres (k, 2) of the round dark holes in the bright region of ``image``.

    With ``expected_px`` (n, 2), returns the n dots matched to those predictions (nearest within a
    third of the smallest spacing), in their order; raises :class:`NoDotsFound` if one is missing.
    """
    import cv2

    img = np.asarray(image)
    chan = img[..., 0] if img.ndim == 3 else img
    chan = np.ascontiguousarray(chan)
    if chan.dtype != np.uint8:
        raise InputError(f"expected an 8-bit image, got {chan.dtype}", source=source)
    thr, bright = cv2.threshold(chan, 0, 255, cv2.THRESH_BINARY + cv2.THRESH_OTSU)
    contours, hierarchy = cv2.findContours(bright, cv2.RETR_CCOMP, cv2.CHAIN_APPROX_NONE)
    centres = []
    if hierarchy is not None:
        for c, h in zip(contours, hierarchy[0]):
            if h[3] < 0:  # an outer boundary, not a hole
                continue
            area = cv2.contourArea(c)
            if area < np.pi * min_radius_px ** 2:
                continue
            perim = cv2.arcLength(c, True)
            if perim <= 0 or 4 * np.pi * area / perim ** 2 < 0.7:
                continue
            centres.append(_refine(chan, c))
    centres = np.array([c for c in centres if c is not None]).reshape(-1, 2)
    if expected_px is None:
        return centres
    exp = np.asarray(expected_px, float).reshape(-1, 2)
    if len(exp) > 1:
        d = np.linalg.norm(exp[:, None] - exp[None], axis=-1)
        tol = d[d > 0].min() / 3
    else:
        tol = 20.0
    out = []
    for i, e in enumerate(exp):
        if len(centres) == 0:
            raise NoDotsFound(f"dot {i} not found (no dots detected)", source=source)
        j = int(np.argmin(np.linalg.norm(centres - e, axis=1)))
        if np.linalg.norm(centres[j] - e) > tol:
            raise NoDotsFound(f"dot {i} not found near ({e[0]:.1f}, {e[1]:.1f}) px", source=source)
        out.append(centres[j])
    return np.array(out)


def _refine(chan: np.ndarray, contour):
    import cv2

    x, y, w, h = cv2.boundingRect(contour)
    pad = max(3, int(0.6 * max(w, h) / 2) + 2)
    x0, y0 = max(x - pad, 0), max(y - pad, 0)
    x1, y1 = min(x + w + pad, chan.shape[1]), min(y + h + pad, chan.shape[0])
    win = chan[y0:y1, x0:x1].astype(np.float64)  # the window only (a whole-image copy per dot cost 0.3 s per task)
    border = np.concatenate([win[0], win[-1], win[:, 0], win[:, -1]])
    level = float(np.median(border))
    wgt = np.clip(level - win, 0.0, None)
    m = cv2.moments(wgt)
    if m["m00"] <= 0:
        return None
    return np.array([x0 + m["m10"] / m["m00"], y0 + m["m01"] / m["m00"]])


# -- calibration boards ---------------------------------------------------------------------------


class BoardNotFound(InputError):
    """The board was not found in an image."""


#: cornerSubPix's half window (px) at most, and its stopping rule: OpenCV's calibration sample.
SUBPIX_HALF_WINDOW_PX = 11
SUBPIX_CRITERIA = (3, 30, 0.001)  # cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 30 iterations, 0.001 px


def to_grey(image, *, source: str = "image") -> np.ndarray:
    """An 8-bit grey image from grey or RGB(A) input."""
    import cv2

    img = np.asarray(image)
    if img.dtype != np.uint8:
        raise InputError(f"expected an 8-bit image, got {img.dtype}", source=source)
    if img.ndim == 3:
        img = cv2.cvtColor(img, cv2.COLOR_RGBA2GRAY if img.shape[2] == 4 else cv2.COLOR_RGB2GRAY)
    return np.ascontiguousarray(img)


def _subpix_half_window(corners: np.ndarray, pattern: tuple[int, int]) -> int:
    """Half window for cornerSubPix: OpenCV's 11 px, shrunk where the squares are small (the window
    must not reach the next corner: at most 0.4 of the smallest corner spacing)."""
    a, d = pattern
    g = corners.reshape(d, a, 2)
    steps = np.concatenate([np.linalg.norm(np.diff(g, axis=1), axis=-1).ravel(),
                            np.linalg.norm(np.diff(g, axis=0), axis=-1).ravel()])
    return int(np.clip(np.floor(0.4 * steps.min()), 2, SUBPIX_HALF_WINDOW_PX))


#: findChessboardCorners first runs on a copy of at most this many pixels on the long side (it
#: slows down steeply with the image size and noise); cornerSubPix then refines at full size.
CHESSBOARD_SEARCH_LONG_SIDE_PX = 640


def _find_chessboard(grey, pattern):
    """findChessboardCorners on a reduced copy (corners mapped back to full-size pixels), else at full
    size. The reduced start changes the refined corners by less than cornerSubPix's own stopping
    tolerance (0.001 px)."""
    import cv2

    flags = cv2.CALIB_CB_ADAPTIVE_THRESH + cv2.CALIB_CB_NORMALIZE_IMAGE
    long_side = max(grey.shape)
    if long_side > 1.5 * CHESSBOARD_SEARCH_LONG_SIDE_PX:
        f = CHESSBOARD_SEARCH_LONG_SIDE_PX / long_side
        small = cv2.resize(grey, None, fx=f, fy=f, interpolation=cv2.INTER_AREA)
        ok, corners = cv2.findChessboardCorners(small, pattern, flags + cv2.CALIB_CB_FAST_CHECK)
        if ok:
            sx, sy = grey.shape[1] / small.shape[1], grey.shape[0] / small.shape[0]
            c = corners.reshape(-1, 2).astype(np.float64)
            c = np.column_stack([(c[:, 0] + 0.5) * sx - 0.5, (c[:, 1] + 0.5) * sy - 0.5])
            return True, c.reshape(-1, 1, 2).astype(np.float32)
    return cv2.findChessboardCorners(grey, pattern, flags)


def detect_board(image, board, *, source: str = "image", subpix_half_window_px: int | None = None) -> np.ndarray:
    """The board's points in ``image``: mrcal's (rows, cols, 3) grid (x, y, weight; -1 = not seen).

    ``subpix_half_window_px`` fixes cornerSubPix's half window for chessboards (default: 11 px,
    shrunk for small squares, :func:`_subpix_half_window`).

    Pixels: OpenCV's convention (:mod:`arcal.conventions`). Raises :class:`BoardNotFound` naming
    ``source`` when the board is not found.
    """
    import cv2

    grey = to_grey(image, source=source)
    rows, cols = board.grid_shape
    grid = np.zeros((rows, cols, 3))
    grid[..., 2] = -1.0
    if board.kind == "charuco":
        from targets.charuco import NoBoardFound, detect_charuco

        try:
            det = detect_charuco(grey, board.charuco(), source=source)
        except NoBoardFound as exc:
            raise BoardNotFound(exc.detail, source=source) from None
        r, c = np.divmod(det.ids, cols)
        grid[r, c, :2] = det.corners_px
        grid[r, c, 2] = 1.0
        return grid
    pattern = board.opencv_pattern_size
    if board.kind == "chessboard":
        ok, corners = _find_chessboard(grey, pattern)
        if not ok:
            raise BoardNotFound(f"no {pattern[0]} x {pattern[1]} chessboard (inner corners) found", source=source)
        h = int(subpix_half_window_px) if subpix_half_window_px else _subpix_half_window(corners, pattern)
        corners = cv2.cornerSubPix(grey, corners, (h, h), (-1, -1), SUBPIX_CRITERIA)
    else:
        flags = cv2.CALIB_CB_SYMMETRIC_GRID if board.kind == "circles" else cv2.CALIB_CB_ASYMMETRIC_GRID
        ok, corners = cv2.findCirclesGrid(grey, pattern, flags=flags)
        if not ok:
            raise BoardNotFound(f"no {pattern[0]} x {pattern[1]} {board.kind.replace('-', ' ')} grid found", source=source)
    pts = corners.reshape(-1, 2).astype(np.float64)
    r, c = board.detected_grid_index()
    grid[r, c, :2] = pts
    grid[r, c, 2] = 1.0
    return grid


# -- mrcal's corners file (corners.vnl) -----------------------------------------------------------


def corners_vnl_text(names, grids) -> str:
    """mrcal's corners file (``mrcal-calibrate-cameras --corners-cache``): one row per grid point,
    ``filename x y level``, the grid row by row; ``- - -`` for a point not seen and a single
    ``filename - - -`` row for an image without the board (``grids[i] is None``). Weights w are
    written as decimation levels, ``level = -log2(w)``."""
    lines = ["# filename x y level"]
    for name, g in zip(names, grids):
        if any(c.isspace() for c in str(name)):
            raise InputError("a file name with white space cannot go into a corners file", source=str(name))
        if g is None:
            lines.append(f"{name} - - -")
            continue
        for x, y, w in np.asarray(g, float).reshape(-1, 3):
            if w > 0:
                lvl = -math.log2(w)
                lvl_text = str(int(round(lvl))) if abs(lvl - round(lvl)) < 1e-9 else repr(float(lvl))
                lines.append(f"{name} {float(x)!r} {float(y)!r} {lvl_text}")
            else:
                lines.append(f"{name} - - -")
    return "\n".join(lines) + "\n"


def read_corners_vnl(path, grid_shape: tuple[int, int], *, min_points: int | None = None):
    """Read mrcal's corners file for a board of ``grid_shape`` (rows, cols).

    Returns ``(names, grids, skipped)``: the image names in file order with their (rows, cols, 3)
    grids (x, y, weight; -1 = not seen), and the names of images without a usable board (a single
    ``- -`` row, or no more than ``min_points`` points seen: mrcal's rule, default 2 min(rows, cols)).
    The fourth column is a decimation level (weight = 2^-level), or a weight when the header names
    it ``weight``; ``-`` or a negative value marks a point not seen. Errors name the file and line.
    """
    from arcal.tabular import read_text, require_file

    p = require_file(path, field="--corners")
    src = str(p)
    rows, cols = grid_shape
    n_grid = rows * cols
    if min_points is None:
        min_points = 2 * min(rows, cols)
    kind = "level"
    order, data = [], {}
    for lineno, raw in enumerate(read_text(p).splitlines(), start=1):
        line = raw.strip()
        if not line:
            continue
        if line.startswith("#"):
            head = line.lstrip("#").split()
            if head[:3] == ["filename", "x", "y"]:
                kind = head[3] if len(head) > 3 and head[3] in ("level", "weight") else ("level" if len(head) > 3 else None)
            continue
        f = line.split()
        if len(f) not in (3, 4):
            raise InputError(f"expected 'filename x y [level]', got {len(f)} fields", source=src, field=f"line {lineno}")
        name = f[0]
        if name not in data:
            if order and name in order:
                raise InputError(f"rows of {name} are not together", source=src, field=f"line {lineno}")
            order.append(name)
            data[name] = []
        pt = [-1.0, -1.0, -1.0]
        if f[1] != "-" and f[2] != "-":
            try:
                x, y = float(f[1]), float(f[2])
            except ValueError:
                raise InputError(f"x and y must be numbers or '-', got {f[1]!r} {f[2]!r}", source=src,
                                 field=f"line {lineno}") from None
            if not (math.isfinite(x) and math.isfinite(y)):
                raise InputError("x and y must be finite", source=src, field=f"line {lineno}")
            w = 1.0
            if len(f) == 4 and kind is not None:
                if f[3] == "-":
                    w = -1.0
                else:
                    try:
                        v = float(f[3])
                    except ValueError:
                        raise InputError(f"the {kind} must be a number or '-', got {f[3]!r}", source=src,
                                         field=f"line {lineno}") from None
                    w = (v if v > 0 else -1.0) if kind == "weight" else (2.0 ** -v if v >= 0 else -1.0)
            if x >= 0 and y >= 0 and w > 0:
                pt = [x, y, w]
        data[name].append(pt)
    names, grids, skipped = [], [], []
    for name in order:
        pts = data[name]
        if len(pts) == 1 and pts[0][2] < 0:
            skipped.append(name)
            continue
        if len(pts) != n_grid:
            raise InputError(f"{name} has {len(pts)} points, the board's grid {rows} x {cols} = {n_grid}"
                             " (check --board)", source=src, field=name)
        g = np.array(pts, float).reshape(rows, cols, 3)
        if int((g[..., 2] > 0).sum()) <= min_points:
            skipped.append(name)
            continue
        names.append(name)
        grids.append(g)
    if not names:
        raise InputError("no image in the file has the board", source=src)
    return names, grids, skipped
