"""Simulated dense display views: what a structured-light decoder reports for a camera behind the
display, computed ray by ray through the camera's lens and the display's optics (the analytic path).

For each camera pixel the camera's ray (mrcal's unprojection, the true lens) leaves the camera's
position; the display pixel seen along it is :meth:`arcal.display.VirtualScreen.seen_pixel` (the
optics' inverse for an eye at the camera's position). A decoder's error is added per camera pixel
(Gaussian, display px), and pixels outside the display decode to nothing. The idealisations: the
decoder's errors are independent from pixel to pixel (a real one's are correlated over a few
pixels, and a Gray-code decoder also makes whole-bit errors, which the fit drops as outliers), and
the display's light reaches every camera pixel it covers (no vignetting by the optics' aperture).
"""

from __future__ import annotations

import numpy as np

__all__ = ["camera_rays_head", "simulate_map"]


def camera_rays_head(K, distortion, size_px, R_head_cam, *, step: int = 1):
    """Unit rays (h, w, 3) of the camera's pixels (every ``step``-th), headset frame, through the
    OpenCV lens ``K``, ``distortion`` (k1, k2, p1, p2, k3; mrcal's LENSMODEL_OPENCV5 unprojects it); and the pixel grid (h, w, 2)."""
    import mrcal

    W, H = size_px
    ys, xs = np.mgrid[0:H:step, 0:W:step]
    pix = np.stack([xs, ys], -1).astype(np.float64)
    K = np.asarray(K, float)
    dist = np.zeros(5) if distortion is None else np.asarray(distortion, float).ravel()
    intr = np.r_[K[0, 0], K[1, 1], K[0, 2], K[1, 2], np.resize(np.r_[dist, np.zeros(5)][:5], 5)]
    v = mrcal.unproject(np.ascontiguousarray(pix.reshape(-1, 2)), "LENSMODEL_OPENCV5", intr, normalize=True)
    return (v @ np.asarray(R_head_cam, float).T).reshape(pix.shape[:2] + (3,)), pix


#: the exact map is computed every ``step`` camera pixels, the step spanning at most this angle,
#: and interpolated (bicubic) between: the map is smooth at that spacing (the interpolation's
#: error is measured in tests/test_display_optics.py)
COARSE_STEP_RAD = 0.0075


def _exact_map(screen, rays, E):
    """Display pixels (n, 2) along rays (n, 3) from E; NaN off the display (beyond a 15 % margin:
    the fields' polynomials are not extrapolated further)."""
    plane = screen.without_optics()
    front = (rays @ screen.normal_m) > 1e-3  # rays towards the screen
    q = np.full((len(rays), 2), np.nan)
    q0 = plane.point_to_pixel(plane.intersect(E, E + rays[front]))
    W, H = screen.width_px, screen.height_px
    near = (q0[:, 0] > -0.15 * W) & (q0[:, 0] < 1.15 * W) & (q0[:, 1] > -0.15 * H) & (q0[:, 1] < 1.15 * H)
    idx = np.flatnonzero(front)[near]
    if screen.optics is None:
        q[idx] = q0[near]
    else:
        q[idx] = screen.optics.seen_pixel(screen, E, E + rays[idx], unconverged="nan")
    return q


def simulate_map(screen, K, distortion, size_px, R_head_cam, position_m, *, noise_display_px: float = 0.0,
                 rng=None, step: int | None = None) -> np.ndarray:
    """Display pixels (H, W, 2) seen at each camera pixel (NaN: off the display), with the decoder's
    Gaussian noise of ``noise_display_px`` per axis: exact every ``step`` pixels, bicubic between."""
    from scipy.interpolate import RectBivariateSpline

    W, H = size_px
    E = np.asarray(position_m, float)
    if step is None:
        step = max(1, int(np.asarray(K, float)[0, 0] * COARSE_STEP_RAD))
    # the coarse grid covers the image and one step beyond it, so that every pixel is interpolated
    xs = np.arange(-step, W + 2 * step, step, dtype=float)
    ys = np.arange(-step, H + 2 * step, step, dtype=float)
    pix = np.stack(np.meshgrid(xs, ys), -1).reshape(-1, 2)
    rays = _rays_at(K, distortion, pix, R_head_cam)
    qc = _exact_map(screen, rays, E).reshape(len(ys), len(xs), 2)
    valid = np.all(np.isfinite(qc), -1)
    fill = np.where(valid[..., None], qc, 0.0)
    gx, gy = np.arange(W, dtype=float), np.arange(H, dtype=float)
    out = np.empty((H, W, 2))
    for k in range(2):
        out[..., k] = RectBivariateSpline(ys, xs, fill[..., k], kx=3, ky=3)(gy, gx)
    # a pixel is decoded where its whole interpolation stencil is valid
    from scipy.ndimage import binary_erosion

    okc = binary_erosion(valid, np.ones((5, 5), bool), border_value=1)
    iy = np.clip(np.rint((gy + step) / step).astype(int), 0, len(ys) - 1)
    ix = np.clip(np.rint((gx + step) / step).astype(int), 0, len(xs) - 1)
    ok = okc[iy][:, ix]
    if noise_display_px > 0:
        out += (rng if rng is not None else np.random.default_rng(0)).normal(0.0, noise_display_px, out.shape)
    off = ~(ok & (out[..., 0] >= -0.5) & (out[..., 0] <= screen.width_px - 0.5) & (out[..., 1] >= -0.5)
            & (out[..., 1] <= screen.height_px - 0.5))
    out[off] = np.nan
    return out


def _rays_at(K, distortion, pix, R_head_cam):
    import mrcal

    K = np.asarray(K, float)
    dist = np.zeros(5) if distortion is None else np.asarray(distortion, float).ravel()
    intr = np.r_[K[0, 0], K[1, 1], K[0, 2], K[1, 2], np.resize(np.r_[dist, np.zeros(5)][:5], 5)]
    v = mrcal.unproject(np.ascontiguousarray(pix, float), "LENSMODEL_OPENCV5", intr, normalize=True)
    return v @ np.asarray(R_head_cam, float).T
