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
    #: display pixels of the true screen this camera looks through -> camera pixels (3, 3)
    display_homography: np.ndarray | None = None

    def project(self, X_m) -> np.ndarray:
        p = (np.asarray(X_m, float) - self.position_m) @ self.R_head_cam
        q = p @ self.K.T
        return q[..., :2] / q[..., 2:3]

    def directions(self, q_px) -> np.ndarray:
        """Unit rays (headset frame) through pixels (..., 2) (K has no skew)."""
        q = np.asarray(q_px, float)
        K = self.K
        x = (q[..., 0] - K[0, 2]) / K[0, 0]
        y = (q[..., 1] - K[1, 2]) / K[1, 1]
        R = self.R_head_cam
        d = x[..., None] * R[:, 0] + y[..., None] * R[:, 1] + R[:, 2]
        return d / np.sqrt((d * d).sum(-1))[..., None]

    @property
    def arcmin_per_px(self) -> float:
        return RAD_TO_ARCMIN / self.K[0, 0]


def _look_rotation(direction) -> np.ndarray:
    """OpenCV camera axes (columns) looking along ``direction``: x = z cross up, y = z cross x."""
    zx, zy, zz = (float(c) for c in direction)
    n = math.sqrt(zx * zx + zy * zy + zz * zz)
    zx, zy, zz = zx / n, zy / n, zz / n
    xx, xz = -zz, zx  # z cross (0, 1, 0) = (-zz, 0, zx)
    m = math.sqrt(xx * xx + xz * xz)
    xx, xz = xx / m, xz / m
    yx, yy, yz = zy * xz, zz * xx - zx * xz, -zy * xx  # z cross x
    return np.array([[xx, yx, zx], [0.0, yy, zy], [xz, yz, zz]])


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
        cam = EyeCamera(e, N[i], _look_rotation(P - N[i]), K, (size, size))
        cams.append(EyeCamera(e, N[i], cam.R_head_cam, K, (size, size), display_to_camera_homography(scr, cam)))
    return gaze, cams


def display_to_camera_homography(screen: VirtualScreen, cam: EyeCamera) -> np.ndarray:
    """3x3 H: display pixels (OpenCV) on the true ``screen`` -> eye-camera pixels. Exact: the
    screen is a plane, ``X(q) = c + (q - q0) pitch [x_s y_s]``."""
    A = screen.R_head_screen[:, :2] * screen.pitch_m
    c0 = screen.center_m - A @ screen.principal_px
    M = np.column_stack([A, c0 - cam.position_m])
    return cam.K @ cam.R_head_cam.T @ M


def _hom(X):
    out = np.ones((X.shape[0], X.shape[1] + 1))
    out[:, :-1] = X
    return out


def analytic_pixels(config: RenderConfig, eye_points_m, cams, true_display: Display, features_m):
    """Where each feature lands, per eye: physical (eye-camera px), displayed (display px of the
    renderer's screen) and displayed as the eye camera sees it through the true screen (camera px).

    Returns ``phys_px (2, n, 2)``, ``display_px (2, n, 2)``, ``overlay_px (2, n, 2)``. A feature
    that falls off the display is NaN.
    """
    Xh = _hom(np.asarray(features_m, float))
    n = len(Xh)
    phys = np.empty((2, n, 2))
    disp = np.empty((2, n, 2))
    over = np.empty((2, n, 2))
    for i, (e, cam) in enumerate(zip(EYES, cams)):
        phys[i] = cam.project(Xh[:, :3])
        h = Xh @ config.display.screen(e).projection_3x4(eye_points_m[i]).T
        q = h[:, :2] / h[:, 2:3]
        scr = true_display.screen(e)
        off = (q[:, 0] < -0.5) | (q[:, 0] > scr.width_px - 0.5) | (q[:, 1] < -0.5) | (q[:, 1] > scr.height_px - 0.5)
        if off.any():
            q[off] = np.nan
        disp[i] = q
        Hm = cam.display_homography if cam.display_homography is not None else display_to_camera_homography(scr, cam)
        g = _hom(q) @ Hm.T
        over[i] = g[:, :2] / g[:, 2:3]
    return phys, disp, over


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
    phys_px = np.asarray(phys_px, float)
    overlay_px = np.asarray(overlay_px, float)
    n = phys_px.shape[1]
    # rays of both pixel sets of both eyes at once: (2, 2n, 3); physical [:, :n], displayed [:, n:]
    q = np.concatenate([phys_px, overlay_px], axis=1)
    K = np.array([c.K for c in cams])
    R = np.array([c.R_head_cam for c in cams])
    x = (q[..., 0] - K[:, 0, 2, None]) / K[:, 0, 0, None]
    y = (q[..., 1] - K[:, 1, 2, None]) / K[:, 1, 1, None]
    d = x[..., None] * R[:, None, :, 0] + y[..., None] * R[:, None, :, 1] + R[:, None, :, 2]
    d /= np.sqrt((d * d).sum(-1))[..., None]
    dp, do = d[:, :n], d[:, n:]
    # angle between the rays; atan2(|a x b|, a.b) keeps full precision near zero (arccos does not)
    cx = dp[..., 1] * do[..., 2] - dp[..., 2] * do[..., 1]
    cy = dp[..., 2] * do[..., 0] - dp[..., 0] * do[..., 2]
    cz = dp[..., 0] * do[..., 1] - dp[..., 1] * do[..., 0]
    mis = np.arctan2(np.sqrt(cx * cx + cy * cy + cz * cz), (dp * do).sum(-1)) * RAD_TO_ARCMIN
    az = np.arctan2(d[..., 0], -d[..., 2])  # azimuths (2, 2n)
    verg = (az[0] - az[1]) * RAD_TO_ARCMIN
    verg_p, verg_o = verg[:n], verg[n:]
    N = np.array([c.position_m for c in cams])
    P = np.asarray(fixation_m, float)
    w = P - N
    vfix = float(np.arctan2(w[0, 0], -w[0, 2]) - np.arctan2(w[1, 0], -w[1, 2])) * RAD_TO_ARCMIN
    ped_p, ped_o = verg_p - vfix, verg_o - vfix
    X = _triangulate(N[0], d[0], N[1], d[1])
    Xp, Xo = X[:n], X[n:]
    offsets = (overlay_px - phys_px) * (RAD_TO_ARCMIN / K[:, 0, 0])[:, None, None]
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
