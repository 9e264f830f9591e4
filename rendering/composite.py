"""See-through compositing: display light over the physical view, as the eye camera sees it.

The display's pixels appear on the true virtual screen, a plane; the eye camera (a pinhole) sees
that plane through an exact homography (:func:`display_to_camera_homography`). Display light adds to
the physical view, which the combiner dims by its transmittance; it cannot darken it.
"""

from __future__ import annotations

import numpy as np

from arcal.display import VirtualScreen
from arcal.projection import PinholeCamera, plane_to_pixels_homography

__all__ = ["display_to_camera_homography", "overlay_in_camera", "composite"]


def display_to_camera_homography(screen: VirtualScreen, cam: PinholeCamera) -> np.ndarray:
    """3x3 H: display pixels (OpenCV) on the true ``screen`` -> eye-camera pixels. Exact: the
    screen is a plane, ``X(q) = c + (q - q0) pitch [x_s y_s]``."""
    A = screen.R_head_screen[:, :2] * screen.pitch_m
    origin = screen.center_m - A @ screen.principal_px
    return plane_to_pixels_homography(origin, A[:, 0], A[:, 1], cam)


#: the optics' inverse is computed every this many camera pixels and interpolated between
OPTICS_STEP_PX = 4


def overlay_in_camera(display_img, roi, screen: VirtualScreen, cam: PinholeCamera) -> np.ndarray:
    """The display pixels ``display_img`` (h, w, 3) uint8 of the box ``roi = (x0, y0, w, h)`` on the
    true ``screen``, as ``cam`` sees them (H, W, 3) uint8 (bilinear, black outside): the plane's
    exact homography, or through the screen's optics where it has them."""
    import cv2

    W, H = cam.size_px
    if getattr(screen, "optics", None) is not None:
        # through the true optics: each camera pixel's ray, the display pixel seen along it
        # (VirtualScreen.seen_pixel), sampled from the display image (bilinear)
        # exact every OPTICS_STEP_PX camera pixels, bicubic between (the map is smooth at that spacing)
        step = OPTICS_STEP_PX
        ys, xs = np.arange(-step, H + 2 * step, step, float), np.arange(-step, W + 2 * step, step, float)
        v, u = np.meshgrid(ys, xs, indexing="ij")
        rays = np.stack([u, v, np.ones_like(u)], -1) @ np.linalg.inv(cam.K).T @ cam.R_head_cam.T
        qc = screen.seen_pixel(cam.position_m, cam.position_m + rays, unconverged="nan")
        from scipy.interpolate import RectBivariateSpline

        gy, gx = np.arange(H, dtype=float), np.arange(W, dtype=float)
        bad = ~np.all(np.isfinite(qc), -1)
        mx = RectBivariateSpline(ys, xs, np.where(bad, 0.0, qc[..., 0]))(gy, gx) - roi[0]
        my = RectBivariateSpline(ys, xs, np.where(bad, 0.0, qc[..., 1]))(gy, gx) - roi[1]
        if bad.any():  # no display light where the optics' inverse has no answer
            from scipy.ndimage import binary_dilation

            badc = binary_dilation(bad, np.ones((5, 5), bool))
            iy = np.clip(np.rint((gy + step) / step).astype(int), 0, len(ys) - 1)
            ix = np.clip(np.rint((gx + step) / step).astype(int), 0, len(xs) - 1)
            mask = badc[iy][:, ix]
            mx[mask] = -1e6
            my[mask] = -1e6
        mx, my = mx.astype(np.float32), my.astype(np.float32)
        return cv2.remap(display_img, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    T = np.array([[1.0, 0, roi[0]], [0, 1.0, roi[1]], [0, 0, 1.0]])
    Hm = display_to_camera_homography(screen, cam) @ T
    return cv2.warpPerspective(display_img, Hm, (W, H), flags=cv2.INTER_LINEAR, borderValue=0)


def composite(physical, overlay, *, transmittance: float) -> np.ndarray:
    """``transmittance * physical + overlay``, saturated to uint8 (rounded down, as a sensor would).

    Computed as a lookup of ``floor(transmittance * p)`` (``cv2.LUT``) plus the overlay with OpenCV's
    saturating add: bit-identical to the float64 expression wherever that identity holds, which
    :func:`_floor_lut` checks for all 256 x 256 (physical, overlay) pairs of the transmittance
    (else the float64 path runs)."""
    import cv2

    lut = _floor_lut(float(transmittance))
    if lut is None or physical.dtype != np.uint8 or overlay.dtype != np.uint8 or physical.shape != overlay.shape:
        c = transmittance * physical.astype(np.float64) + overlay
        return np.clip(c, 0, 255).astype(np.uint8)
    return cv2.add(cv2.LUT(physical, lut), overlay)


_LUTS: dict = {}


def _floor_lut(t: float):
    """uint8 (256,) ``floor(t * p)`` if ``clip(t * p + o, 0, 255)`` rounded down equals
    ``min(floor(t * p) + o, 255)`` for every uint8 ``p`` and ``o`` in float64 (exhaustive check,
    once per ``t``); None otherwise (or for ``t`` outside [0, 1])."""
    if t not in _LUTS:
        lut = None
        if 0.0 <= t <= 1.0:
            p = np.arange(256, dtype=np.float64)
            f = np.floor(t * p)
            ref = np.clip(t * p[:, None] + p[None, :], 0, 255).astype(np.uint8)
            fast = np.minimum(f[:, None] + p[None, :], 255).astype(np.uint8)
            if np.array_equal(ref, fast):
                lut = f.astype(np.uint8)
        _LUTS[t] = lut
    return _LUTS[t]
