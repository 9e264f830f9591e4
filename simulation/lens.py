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

import math

import numpy as np

__all__ = ["StationLens"]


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
        import mrcal

        u, v = np.meshgrid(np.arange(W, dtype=np.float64), np.arange(H, dtype=np.float64))
        q = np.stack([u.ravel(), v.ravel()], -1)
        intr = np.r_[self.K[0, 0], self.K[1, 1], self.K[0, 2], self.K[1, 2], self.distortion]
        ray = mrcal.unproject(q, "LENSMODEL_OPENCV5", intr)  # mrcal's exact inverse of OpenCV's model
        xy = ray[:, :2] / ray[:, 2:3]
        p = xy * [self.K[0, 0], self.K[1, 1]] + [self.K[0, 2], self.K[1, 2]]
        lo = np.floor(p.min(0)) - 2
        hi = np.ceil(p.max(0)) + 2
        m = np.maximum(0.0, np.maximum(-lo, hi - [W - 1, H - 1]))  # margin per axis, px
        mx, my = int(math.ceil(m[0])), int(math.ceil(m[1]))
        self.K_render = self.K.copy()
        self.K_render[0, 2] += mx
        self.K_render[1, 2] += my
        self.size_render = (W + 2 * mx, H + 2 * my)
        self.maps = ((p[:, 0] + mx).reshape(H, W).astype(np.float32), (p[:, 1] + my).reshape(H, W).astype(np.float32))
        # the largest displacement the lens makes, for the docs and the profile's sanity
        self.max_displacement_px = float(np.abs(p - q).max())

    def distort(self, img_render: np.ndarray) -> np.ndarray:
        """The camera's image from the pinhole render (``size_render``)."""
        if self.pinhole:
            return img_render
        import cv2

        return cv2.remap(img_render, self.maps[0], self.maps[1], interpolation=cv2.INTER_LINEAR,
                         borderMode=cv2.BORDER_CONSTANT)
