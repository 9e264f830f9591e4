"""The station's registration capture, simulated (:mod:`calibration.registration` reads and
measures it): the station camera at the design eye point and at the eyebox positions the display
views were taken from, photographing physical targets and a dot grid shown on the display.

Per camera position and per depth (0.3-2 m) a 3 x 3 grid of targets spans the eye's field (placed
from the datasheet display, the station's target rig being built to it, and within the camera's
field); the camera, at its true pose,
sees each target and each dot (17 x 11 over the display, through the true display's optics, ray by
ray) at its projection through the station's lens (OpenCV's model, the station's distortion); the
detector adds ``detector_noise_px`` per axis (ChArUco-grade sub-pixel detection, 0.1 px). The rows
record the pose the rig reports (its position off by the rig's stated sd).

Idealisations: detections are simulated from the projection with Gaussian noise, not rendered and
detected in images; the target's pose is known exactly (a tracked target would add its own error);
the camera's entrance pupil is a point (a real eye's is 3-4 mm wide: the optics' swim is evaluated at
the pupil's centre).
"""

from __future__ import annotations

import numpy as np

__all__ = ["REGISTRATION_DEPTHS_M", "DETECTOR_NOISE_PX", "DOT_GRID", "field_targets", "simulate_registration_capture"]

REGISTRATION_DEPTHS_M = (0.3, 0.5, 1.0, 2.0)
DETECTOR_NOISE_PX = 0.1
#: dots across and down the display
DOT_GRID = (41, 25)


def field_targets(screen, eye_m, depth_m: float, *, fraction=0.6, n: int = 3) -> np.ndarray:
    """(n*n, 3) physical targets at ``depth_m`` ahead of the head, in the directions of an n x n grid
    spanning ``fraction`` (one number, or across and down) of the screen about its centre, seen from
    ``eye_m``."""
    W, H = screen.width_px, screen.height_px
    fx, fy = np.broadcast_to(np.asarray(fraction, float), (2,))
    gx, gy = (np.linspace(-fx, fx, n) + 1) / 2, (np.linspace(-fy, fy, n) + 1) / 2
    q = np.stack(np.meshgrid(gx * (W - 1), gy * (H - 1)), -1).reshape(-1, 2)
    S = screen.without_optics().pixel_to_point(q)
    E = np.asarray(eye_m, float)
    t = (depth_m + E[2]) / -(S - E)[:, 2]
    return E + (S - E) * t[:, None]


def _project(X_head, R_head_cam, pos, K, distortion, size_px):
    """Camera px (n, 2) of head-frame points through the station lens; NaN behind or off the image."""
    import cv2

    Xc = (np.asarray(X_head, float) - pos) @ R_head_cam
    q, _ = cv2.projectPoints(Xc.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), np.asarray(K, float),
                             np.asarray(distortion, float))
    q = q.reshape(-1, 2)
    W, H = size_px
    bad = (Xc[:, 2] <= 0) | (q[:, 0] < 0) | (q[:, 0] > W - 1) | (q[:, 1] < 0) | (q[:, 1] > H - 1)
    q[bad] = np.nan
    return q


def target_fraction(screen, K, size_px, *, display_fraction: float = 0.6, camera_fraction: float = 0.7):
    """The targets' spread (across, down) as a fraction of the screen: ``display_fraction`` of it, or
    less where the station camera's field (``camera_fraction`` of its half-angles) is narrower."""
    d = float(screen.distance_from(np.zeros(3)))
    half_disp = np.array([screen.width_px, screen.height_px]) * screen.pitch_m / 2 / d
    half_cam = np.array(size_px, float) / 2 / np.array([K[0][0], K[1][1]], float)
    return tuple(np.minimum(display_fraction, camera_fraction * half_cam / half_disp).tolist())


def simulate_registration_capture(true_display, nominal_display, poses, K, distortion, size_px, rng, *,
                                  depths_m=REGISTRATION_DEPTHS_M, detector_noise_px: float = DETECTOR_NOISE_PX):
    """(target rows, dot rows) of :mod:`calibration.registration`. ``poses``: per eye a list of
    ``(R_head_cam_true, position_true_m, position_reported_m, position_sd_m)``."""
    targets, dots = [], []
    for e, plist in poses.items():
        scr, nom = true_display.screen(e), nominal_display.screen(e)
        W, H = scr.width_px, scr.height_px
        frac = target_fraction(nom, K, size_px)
        gq = np.stack(np.meshgrid(np.linspace(0, W - 1, DOT_GRID[0]), np.linspace(0, H - 1, DOT_GRID[1])),
                      -1).reshape(-1, 2)
        for k, (R, pos, rep, sd) in enumerate(plist):
            pos, rep = np.asarray(pos, float), np.asarray(rep, float)
            c = _project(scr.seen_point(gq, pos), R, pos, K, distortion, size_px)
            c = c + rng.normal(0.0, detector_noise_px, c.shape)
            for qq, cc in zip(gq, c):
                if np.all(np.isfinite(cc)):
                    dots.append({"eye": e, "position": k, "display_u_px": qq[0], "display_v_px": qq[1],
                                 "camera_u_px": cc[0], "camera_v_px": cc[1]})
            for z in depths_m:
                X = field_targets(nom, rep, z, fraction=frac)
                c = _project(X, R, pos, K, distortion, size_px)
                c = c + rng.normal(0.0, detector_noise_px, c.shape)
                for XX, cc in zip(X, c):
                    if np.all(np.isfinite(cc)):
                        targets.append({"eye": e, "position": k, "camera_x_m": rep[0], "camera_y_m": rep[1],
                                        "camera_z_m": rep[2], "camera_position_sd_m": sd, "depth_m": z,
                                        "target_x_m": XX[0], "target_y_m": XX[1], "target_z_m": XX[2],
                                        "camera_u_px": cc[0], "camera_v_px": cc[1]})
    return targets, dots
