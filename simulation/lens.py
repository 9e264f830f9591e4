"""The station camera's lens: a pinhole render warped through OpenCV's distortion model, so that
the simulated station camera is not a pinhole (the error budget's realistic world) and mrcal has a
lens to find.

pyrender renders pinhole images. A distorted camera with intrinsics K and OpenCV coefficients
``(k1, k2, p1, p2, k3)`` sees at pixel ``q`` what a pinhole with the same K sees at
``K undistort(q)`` (mrcal's unprojection of LENSMODEL_OPENCV5, the same model); the pinhole render is made with a margin wide enough for every such point, then
resampled (bilinear, ``cv2.remap``) at those points. Pixels: OpenCV's convention (centres at
integers), as everywhere in arcal.
"""

from __future__ import annotations

import functools
import math

import numpy as np

__all__ = ["StationLens"]


#: Spacing (px) of the grid on which the lens is inverted exactly; between its nodes an
#: interpolating bicubic spline (scipy's RectBivariateSpline: the map is smooth, within 3e-8 px of
#: the exact inverse over 20000 random pixels; tests/test_lens.py holds the float32 maps to OpenCV's
#: model within 1e-3 px). 0.1 s instead of 1.6 s for the exact inverse at every pixel.
MAP_GRID_PX = 8


@functools.lru_cache(maxsize=4)
def _pinhole_points(K: tuple, distortion: tuple, W: int, H: int) -> np.ndarray:
    """(H, W, 2) pinhole pixels that the distorted camera's pixels see: mrcal's unprojection of
    LENSMODEL_OPENCV5 (the exact inverse of OpenCV's model) on a MAP_GRID_PX grid, a bicubic
    spline between the nodes. Cached: a sweep's stations share one lens."""
    import mrcal
    from scipy.interpolate import RectBivariateSpline

    K = np.asarray(K, float).reshape(3, 3)
    g = MAP_GRID_PX
    pad = 6  # nodes beyond the image on every side: the spline's end conditions stay outside it
    gu = np.arange(-pad * g, W - 1 + (pad + 1) * g, g, dtype=np.float64)
    gv = np.arange(-pad * g, H - 1 + (pad + 1) * g, g, dtype=np.float64)
    node = np.stack(np.meshgrid(gu, gv), -1).reshape(-1, 2)
    intr = np.r_[K[0, 0], K[1, 1], K[0, 2], K[1, 2], np.asarray(distortion, float)]
    ray = mrcal.unproject(node, "LENSMODEL_OPENCV5", intr)
    pin = ((ray[:, :2] / ray[:, 2:3]) * [K[0, 0], K[1, 1]] + [K[0, 2], K[1, 2]]).reshape(len(gv), len(gu), 2)
    v, u = np.arange(H, dtype=np.float64), np.arange(W, dtype=np.float64)
    return np.stack([RectBivariateSpline(gv, gu, pin[..., c], kx=3, ky=3, s=0)(v, u) for c in range(2)], -1)


@functools.lru_cache(maxsize=4)
def _render_maps(K: tuple, distortion: tuple, W: int, H: int):
    """The wider pinhole render's K and size, the remap's float32 maps and the lens's largest
    displacement (px). Cached like :func:`_pinhole_points` (the maps are read-only)."""
    p = _pinhole_points(K, distortion, W, H)
    lo = np.floor(p.reshape(-1, 2).min(0)) - 2
    hi = np.ceil(p.reshape(-1, 2).max(0)) + 2
    m = np.maximum(0.0, np.maximum(-lo, hi - [W - 1, H - 1]))  # margin per axis, px
    mx, my = int(math.ceil(m[0])), int(math.ceil(m[1]))
    K_render = np.asarray(K, float).reshape(3, 3).copy()
    K_render[0, 2] += mx
    K_render[1, 2] += my
    maps = ((p[..., 0] + mx).astype(np.float32), (p[..., 1] + my).astype(np.float32))
    for a in maps:
        a.flags.writeable = False
    K_render.flags.writeable = False
    # the largest displacement the lens makes, for the docs and the profile's sanity
    shift = max(float(np.abs(p[..., 0] - np.arange(W)).max()), float(np.abs(p[..., 1] - np.arange(H)[:, None]).max()))
    return K_render, (W + 2 * mx, H + 2 * my), maps, shift


class StationLens:
    """A distorted station camera rendered through a wider pinhole: ``K_render``/``size_render``
    for the pinhole render, :meth:`distort` to turn that render into the camera's image."""

    def __init__(self, K, distortion, size_px):
        self.K = np.asarray(K, float)
        self.distortion = np.asarray(distortion, float).ravel()
        self.size_px = (int(size_px[0]), int(size_px[1]))
        W, H = self.size_px
        self.pinhole = not np.any(self.distortion)
        if self.pinhole:
            self.K_render, self.size_render, self.maps = self.K, self.size_px, None
            return
        self.K_render, self.size_render, self.maps, self.max_displacement_px = _render_maps(
            tuple(self.K.ravel()), tuple(self.distortion), W, H)

    def distort(self, img_render: np.ndarray) -> np.ndarray:
        """The camera's image from the pinhole render (``size_render``)."""
        if self.pinhole:
            return img_render
        import cv2

        return cv2.remap(img_render, self.maps[0], self.maps[1], interpolation=cv2.INTER_LINEAR,
                         borderMode=cv2.BORDER_CONSTANT)
