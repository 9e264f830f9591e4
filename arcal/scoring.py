"""Scoring alignment of virtual overlays with physical targets (DESIGN.md "Scoring alignment").

A renderer (:class:`RenderConfig`: the display it believes in, and its eye points) draws a target's
features into display pixels; the true display shows those pixels on the true virtual screens; the
simulated eye camera of each eye sits at the user's true no-parallax point N(theta) fixating the
target and sees both the physical feature and the displayed one. The metrics compare the two rays:

- ``misalignment_{left,right}_arcmin``: angle between them, per eye;
- ``disparity_error_arcmin``: vergence of the displayed feature minus that of the physical one
  (azimuths ``atan2(x, -z)``, left minus right);
- ``jnd``: that difference in JND (Didyk et al. 2011 at 0.4 cpd, integrated from the physical
  feature's pedestal disparity relative to the fixation);
- ``depth_error_mm``: depth (-z) of the triangulated perceived point minus the physical one.

:func:`analytic_pixels` projects the features directly; the rendered scorer
(:mod:`rendering.eyecam`) renders and detects them; both feed :func:`metrics_from_pixels`.
Frames and units: :mod:`arcal.conventions`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from arcal.conventions import EYES, azimuth
from arcal.display import Display, VirtualScreen
from arcal.errors import ArcalValueError
from arcal.eye import EyeModel
from arcal.perception import jnd_between
from arcal.viewer import StereoViewer

__all__ = [
    "SCORE_MODES",
    "RenderConfig",
    "EyeCamera",
    "eye_cameras",
    "display_to_camera_homography",
    "analytic_pixels",
    "metrics_from_pixels",
    "RAD_TO_ARCMIN",
]

RAD_TO_ARCMIN = 180.0 * 60.0 / math.pi
SCORE_MODES = ("conventional", "fine-tuned", "gaze-contingent", "calibrated")


@dataclass(frozen=True)
class RenderConfig:
    """What a renderer assumes.

    ``eye_points`` is ``'rotation-center'``, ``'static'`` (N at straight-ahead gaze) or
    ``'gaze-contingent'`` (N(theta) of the tracked gaze: the true gaze angles plus tracker noise,
    and, with latency, lagging behind a gaze moving at ``gaze_speed_rad_s``).
    """

    mode: str
    display: Display
    viewer: StereoViewer
    eye_points: str
    tracker_noise_rad: float = 0.0
    tracker_latency_s: float = 0.0
    gaze_speed_rad_s: float = 0.0
    notes: tuple = field(default=())

    def points_m(self, true_gaze_rad, rng=None) -> np.ndarray:
        """(2, 3) eye points for the true gaze ``[[th, tv], [th, tv]]`` (radians) of the user."""
        if self.eye_points == "rotation-center":
            return self.viewer.centers_m.copy()
        if self.eye_points == "static":
            return self.viewer.static_points_m()
        if self.eye_points != "gaze-contingent":
            raise ArcalValueError(f"unknown eye points {self.eye_points!r}")
        g = np.array(true_gaze_rad, float)
        if self.tracker_latency_s > 0 and self.gaze_speed_rad_s > 0:
            # the gaze arrived from straight ahead; the tracker reports it latency_s late
            lag = self.gaze_speed_rad_s * self.tracker_latency_s
            norm = np.linalg.norm(g, axis=-1, keepdims=True)
            g = g - np.where(norm > 0, g / np.maximum(norm, 1e-300) * np.minimum(lag, norm), 0.0)
        if self.tracker_noise_rad > 0:
            if rng is None:
                raise ArcalValueError("tracker noise needs a random generator")
            g = g + rng.normal(0.0, self.tracker_noise_rad, size=g.shape)
        return self.viewer.no_parallax_points_for_gaze_m(g)


@dataclass(frozen=True)
class EyeCamera:
    """The simulated eye camera of one eye: a pinhole at the true N(theta), looking along the
    visual axis. ``R_head_cam`` holds its OpenCV axes as columns (headset frame)."""

    eye: str
    position_m: np.ndarray
    R_head_cam: np.ndarray
    K: np.ndarray
    size_px: tuple[int, int]

    def project(self, X_m) -> np.ndarray:
        p = (np.asarray(X_m, float) - self.position_m) @ self.R_head_cam
        q = p @ self.K.T
        return q[..., :2] / q[..., 2:3]

    def directions(self, q_px) -> np.ndarray:
        """Unit rays (headset frame) through pixels (..., 2)."""
        q = np.asarray(q_px, float)
        v = np.concatenate([q, np.ones(q.shape[:-1] + (1,))], -1) @ np.linalg.inv(self.K).T
        d = v @ self.R_head_cam.T
        return d / np.linalg.norm(d, axis=-1, keepdims=True)

    @property
    def arcmin_per_px(self) -> float:
        return RAD_TO_ARCMIN / self.K[0, 0]


def _look_rotation(direction) -> np.ndarray:
    z = np.asarray(direction, float)
    z = z / np.linalg.norm(z)
    x = np.cross(z, [0.0, 1.0, 0.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return np.column_stack([x, y, z])


def eye_cameras(true_viewer: StereoViewer, fixation_m, true_display: Display, *, target_radius_m: float,
                px_per_display_px: float = 2.0, margin: float = 1.35):
    """Both eye cameras for a fixation: at the true N(theta), looking at the fixation point, with
    ``px_per_display_px`` camera pixels across one display pixel's angle and a field of view just
    covering the target (regions of interest only). Returns ``(gaze_rad (2, 2), [EyeCamera, EyeCamera])``."""
    P = np.asarray(fixation_m, float)
    gaze, N = true_viewer.gaze(P)
    cams = []
    for i, e in enumerate(EYES):
        scr = true_display.screen(e)
        f = px_per_display_px * float(scr.distance_from(N[i])) / scr.pitch_m
        dist = float(np.linalg.norm(P - N[i]))
        half = margin * f * target_radius_m / dist
        size = int(2 * math.ceil(half / 8.0) * 8)
        size = max(size, 64)
        K = np.array([[f, 0.0, (size - 1) / 2.0], [0.0, f, (size - 1) / 2.0], [0.0, 0.0, 1.0]])
        cams.append(EyeCamera(e, N[i], _look_rotation(P - N[i]), K, (size, size)))
    return gaze, cams


def display_to_camera_homography(screen: VirtualScreen, cam: EyeCamera) -> np.ndarray:
    """3x3 H: display pixels (OpenCV) on the true ``screen`` -> eye-camera pixels. Exact: the
    screen is a plane, ``X(q) = c + (q - q0) pitch [x_s y_s]``."""
    A = screen.R_head_screen[:, :2] * screen.pitch_m
    c0 = screen.center_m - A @ screen.principal_px
    M = np.column_stack([A, c0 - cam.position_m])
    return cam.K @ cam.R_head_cam.T @ M


def analytic_pixels(config: RenderConfig, eye_points_m, cams, true_display: Display, features_m):
    """Where each feature lands, per eye: physical (eye-camera px), displayed (display px of the
    renderer's screen) and displayed as the eye camera sees it through the true screen (camera px).

    Returns ``phys_px (2, n, 2)``, ``display_px (2, n, 2)``, ``overlay_px (2, n, 2)``. A feature
    that falls off the display is NaN.
    """
    X = np.asarray(features_m, float)
    phys, disp, over = [], [], []
    for i, (e, cam) in enumerate(zip(EYES, cams)):
        phys.append(cam.project(X))
        P = config.display.screen(e).projection_3x4(eye_points_m[i])
        h = np.c_[X, np.ones(len(X))] @ P.T
        q = h[:, :2] / h[:, 2:3]
        scr = true_display.screen(e)
        off = (q[:, 0] < -0.5) | (q[:, 0] > scr.width_px - 0.5) | (q[:, 1] < -0.5) | (q[:, 1] > scr.height_px - 0.5)
        q = np.where(off[:, None], np.nan, q)
        disp.append(q)
        H = display_to_camera_homography(scr, cam)
        g = np.c_[q, np.ones(len(q))] @ H.T
        over.append(g[:, :2] / g[:, 2:3])
    return np.array(phys), np.array(disp), np.array(over)


def _triangulate(o1, d1, o2, d2):
    """Midpoint of the shortest segment between rays o + t d (..., 3)."""
    w = o1 - o2
    a, b, c = (d1 * d1).sum(-1), (d1 * d2).sum(-1), (d2 * d2).sum(-1)
    d, e = (d1 * w).sum(-1), (d2 * w).sum(-1)
    den = a * c - b * b
    den = np.where(np.abs(den) < 1e-18, np.nan, den)
    t = (b * e - c * d) / den
    s = (a * e - b * d) / den
    return 0.5 * ((o1 + t[..., None] * d1) + (o2 + s[..., None] * d2))


def metrics_from_pixels(cams, phys_px, overlay_px, fixation_m) -> dict:
    """Per-feature metrics from camera pixels of the physical and the displayed features.

    Returns arrays (n,): ``misalignment_left_arcmin``, ``misalignment_right_arcmin``,
    ``disparity_error_arcmin``, ``jnd``, ``depth_error_mm``, and the (2, n, 2) angular offsets
    ``offset_arcmin`` (overlay minus physical, camera x and y) of each eye.
    """
    dp = np.array([cams[i].directions(phys_px[i]) for i in range(2)])
    do = np.array([cams[i].directions(overlay_px[i]) for i in range(2)])
    # angle between the rays; atan2(|a x b|, a.b) keeps full precision near zero (arccos does not)
    mis = np.arctan2(np.linalg.norm(np.cross(dp, do), axis=-1), (dp * do).sum(-1)) * RAD_TO_ARCMIN
    az_p, az_o = azimuth(dp), azimuth(do)
    verg_p = (az_p[0] - az_p[1]) * RAD_TO_ARCMIN
    verg_o = (az_o[0] - az_o[1]) * RAD_TO_ARCMIN
    N = np.array([c.position_m for c in cams])
    P = np.asarray(fixation_m, float)
    vfix = (azimuth(P - N[0]) - azimuth(P - N[1])) * RAD_TO_ARCMIN
    ped_p, ped_o = verg_p - vfix, verg_o - vfix
    Xp = _triangulate(N[0], dp[0], N[1], dp[1])
    Xo = _triangulate(N[0], do[0], N[1], do[1])
    offsets = np.array([(np.asarray(overlay_px[i]) - np.asarray(phys_px[i])) * cams[i].arcmin_per_px
                        for i in range(2)])
    return {
        "misalignment_left_arcmin": mis[0],
        "misalignment_right_arcmin": mis[1],
        "disparity_error_arcmin": verg_o - verg_p,
        "jnd": jnd_between(ped_p, ped_o),
        "depth_error_mm": (Xp[:, 2] - Xo[:, 2]) * 1e3,
        "offset_arcmin": offsets,
    }


def shifted_display(display: Display, shift_m: float) -> Display:
    """The display with its two screens moved apart by ``shift_m`` in x (left -shift/2, right +shift/2):
    what changing the rendered images' separation does."""
    out = []
    for sx, scr in ((-0.5, display.left), (0.5, display.right)):
        out.append(VirtualScreen(scr.center_m + np.array([sx * shift_m, 0.0, 0.0]), scr.R_head_screen, scr.width_px,
                                 scr.height_px, scr.pitch_m))
    return Display(*out)


def tune_image_separation(display: Display, viewer: StereoViewer, eye_points: str, true_viewer: StereoViewer,
                          true_display: Display, *, calibration_distance_m: float = 2.0):
    """The fine-tuning task (paper Sec. 5-6): the user shifts the two rendered images apart or together
    until a straight-ahead target at the calibration distance lines up in depth. Returns the tuned
    display (the renderer's model with its screens moved apart by the tuned amount) and that amount
    (metres). Solved by Brent's method on the analytic disparity error; the renderer keeps its eye
    points (``eye_points``: 'static' or 'gaze-contingent', of ``viewer``)."""
    from scipy.optimize import brentq

    P = np.array([0.0, 0.0, -calibration_distance_m])
    gaze, cams = eye_cameras(true_viewer, P, true_display, target_radius_m=0.05)

    def err(shift):
        cfg = RenderConfig("tuning", shifted_display(display, shift), viewer, eye_points)
        phys, _, over = analytic_pixels(cfg, cfg.points_m(gaze), cams, true_display, P[None])
        return float(metrics_from_pixels(cams, phys, over, P)["disparity_error_arcmin"][0])

    lo, hi = -0.02, 0.02
    if not err(lo) * err(hi) < 0:
        raise ArcalValueError("fine-tuning found no image separation that aligns the calibration target")
    shift = float(brentq(err, lo, hi, xtol=1e-10))
    return shifted_display(display, shift), shift
