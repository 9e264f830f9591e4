"""The station's registration photos, simulated: the station camera in the eyebox photographs
overlays of physical targets that the renderer drew with a display file, and what it measures.

For each camera position (the design eye point and the eyebox positions the display measurement
visited) and each physical target X (depths 0.3-2 m, a 3 x 3 grid over the eye's field), the
renderer puts X's overlay at the display pixel the display file says the camera sees X at, from
the position the rig reports (``seen_pixel`` through the file's optics); the camera, at its true
position, sees that pixel where the true display shows it. The misalignment is the angle at the
camera between the overlay and the target. Both are found in the photo by a detector with noise
``detector_noise_px`` per axis (camera px; ChArUco-grade sub-pixel detection, 0.1 px), so the
measured misalignment vector carries the two detections' noise.

Idealisations: the target's pose is known exactly (a tracked target would add its own error), the
camera's entrance pupil is a point (a real eye's is 3-4 mm wide: arcal.optics' swim is evaluated
at the pupil's centre), and the overlay is a point (no rendering or rasterisation error).
"""

from __future__ import annotations

import math

import numpy as np

from arcal.conventions import EYES, RAD_TO_ARCMIN

__all__ = ["REGISTRATION_DEPTHS_M", "DETECTOR_NOISE_PX", "field_targets", "simulate_registration"]

REGISTRATION_DEPTHS_M = (0.3, 0.5, 1.0, 2.0)
DETECTOR_NOISE_PX = 0.1


def field_targets(screen, eye_m, depth_m: float, *, fraction: float = 0.6, n: int = 3) -> np.ndarray:
    """(n*n, 3) physical targets at ``depth_m`` ahead of the head, in the directions of an n x n grid
    spanning ``fraction`` of the screen about its centre, seen from ``eye_m``."""
    W, H = screen.width_px, screen.height_px
    g = (np.linspace(-fraction, fraction, n) + 1) / 2
    q = np.stack(np.meshgrid(g * (W - 1), g * (H - 1)), -1).reshape(-1, 2)
    S = screen.without_optics().pixel_to_point(q)
    E = np.asarray(eye_m, float)
    t = (depth_m + E[2]) / -(S - E)[:, 2]
    return E + (S - E) * t[:, None]


def _angle_vec(a, b):
    """Small-angle (horizontal, vertical) difference of directions a and b (rad)."""
    ha = np.arctan2(a[..., 0], -a[..., 2])
    va = np.arctan2(a[..., 1], np.hypot(a[..., 0], a[..., 2]))
    hb = np.arctan2(b[..., 0], -b[..., 2])
    vb = np.arctan2(b[..., 1], np.hypot(b[..., 0], b[..., 2]))
    return np.stack([ha - hb, va - vb], -1)


def simulate_registration(render_display, true_display, positions, rng, *, focal_px: float,
                          depths_m=REGISTRATION_DEPTHS_M, detector_noise_px: float = DETECTOR_NOISE_PX) -> list[dict]:
    """Per (eye, position, depth, target): the measured misalignment vector (arcmin, horizontal and
    vertical) and its true value. ``positions``: per eye a list of ``(reported_m, true_m)`` camera
    positions; ``focal_px``: the station camera's focal length (its px per radian)."""
    sd_rad = detector_noise_px / float(focal_px) * math.sqrt(2.0)  # target and overlay, each detected
    out = []
    for i, e in enumerate(EYES):
        believed, true = render_display.screen(e), true_display.screen(e)
        for k, (rep, tru) in enumerate(positions[e]):
            rep, tru = np.asarray(rep, float), np.asarray(tru, float)
            for z in depths_m:
                X = field_targets(true, tru, z)
                q = believed.seen_pixel(rep, X, unconverged="nan")
                V = true.seen_point(q, tru)
                ok = np.all(np.isfinite(q), axis=1) & (q[:, 0] >= 0) & (q[:, 0] <= believed.width_px - 1) & \
                    (q[:, 1] >= 0) & (q[:, 1] <= believed.height_px - 1)
                v_true = _angle_vec(V - tru, X - tru)
                v_meas = v_true + rng.normal(0.0, sd_rad, v_true.shape)
                for j in np.nonzero(ok)[0]:
                    out.append({"eye": e, "position": k, "depth_m": float(z),
                                "measured_arcmin": (v_meas[j] * RAD_TO_ARCMIN).tolist(),
                                "true_arcmin": (v_true[j] * RAD_TO_ARCMIN).tolist()})
    return out
