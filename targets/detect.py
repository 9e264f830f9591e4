"""Detection of the card's dots in camera images (OpenCV), with intensity-weighted subpixel centres.

Dark dots on a bright card: threshold the red channel (the card's red print stays bright there, the
grey dots do not) with Otsu, take the holes of the bright card (``findContours`` with a two-level
hierarchy), keep the round ones, then refine each centre as the centroid (``cv2.moments``) of
``max(0, I_card - I)`` in a window around it, ``I_card`` the card's level at the window's border.
For a blob that is symmetric about its centre this centroid is unbiased; anti-aliased edges count
by their coverage. Pixels: OpenCV convention (:mod:`arcal.conventions`).
"""

from __future__ import annotations

import numpy as np

from arcal.errors import InputError

__all__ = ["detect_dots", "NoDotsFound"]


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
            centres.append(_refine(chan.astype(np.float64), c))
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
    win = chan[y0:y1, x0:x1]
    border = np.concatenate([win[0], win[-1], win[:, 0], win[:, -1]])
    level = float(np.median(border))
    wgt = np.clip(level - win, 0.0, None)
    m = cv2.moments(wgt.astype(np.float64))
    if m["m00"] <= 0:
        return None
    return np.array([x0 + m["m10"] / m["m00"], y0 + m["m01"] / m["m00"]])
