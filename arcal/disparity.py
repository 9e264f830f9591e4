"""Disparity distortion of the rendering modes (:mod:`arcal.modes`): predictions, thresholds, maps.

The vergence error of a mode: content at X is rendered for the mode's eye points onto the screen
(the plane ``z = -d``, or a :class:`~arcal.display.Display`), after the mode's image adjustment; the
true eyes, fixating with their gaze-contingent no-parallax points N(theta), see the rendered screen
points. The error is the rendered vergence minus the true vergence of X, signed
(:mod:`arcal.vergence`). ``d = inf`` puts the screen at optical infinity.

Here the renderer assumes the user's own eyes (``renderer_viewer`` to assume others) and the true
display, with a perfect eye tracker: the model's predictions. ``arcal score`` builds its renderers
from the same :func:`arcal.modes.render_config`.

Frames and units: :mod:`arcal.conventions`. Angles returned in arcmin where the name says so.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from arcal.conventions import EYES, RAD_TO_ARCMIN
from arcal.display import Display, VirtualScreen
from arcal.errors import ArcalValueError
from arcal.modes import DEFAULT_CALIBRATION_DISTANCE_M, RenderConfig, mode_spec, render_config
from arcal.perception import FIXATION_THRESHOLD_ARCMIN
from arcal.vergence import rendered_vergence_error_arcmin, vergence_rad
from arcal.viewer import StereoViewer

__all__ = [
    "vergence_rad",
    "plane_display",
    "predict_config",
    "vergence_error_arcmin",
    "straight_ahead_thresholds",
    "ThresholdResult",
    "disparity_map",
    "DisparityMap",
    "vieth_muller_circle",
    "vergence_error_fast_arcmin",
]


def plane_display(distance_m: float) -> Display | None:
    """Both eyes' screens on the plane ``z = -d`` facing the viewer (``None`` for ``d = inf``).

    Only the plane matters to the predictions; the pixel grid (4001 x 4001 px of d/1000 m) is a
    coordinate system on it.
    """
    d = float(distance_m)
    if not d > 0:
        raise ArcalValueError(f"screen distance must be > 0, got {d!r}")
    if math.isinf(d):
        return None
    scr = VirtualScreen.facing((0.0, 0.0, -d), width_px=4001, height_px=4001, pitch_m=d * 1e-3)
    return Display(scr, scr)


def _visual(viewer: StereoViewer) -> StereoViewer:
    return viewer if all(m.gaze_axis == "visual" for m in viewer.models) else viewer.with_gaze_axis("visual")


def predict_config(viewer: StereoViewer, mode: str, *, screen_distance_m: float | None = None,
                   display: Display | None = None, renderer_viewer: StereoViewer | None = None,
                   calibration_distance_m: float = DEFAULT_CALIBRATION_DISTANCE_M):
    """``(config, true_viewer, shown_display)`` of ``mode`` for the true eyes ``viewer`` (their
    visual-axis eyes), the renderer assuming ``renderer_viewer`` (default: those eyes) and the true
    display (``display``, or the plane at ``screen_distance_m``)."""
    spec = mode_spec(mode)
    if spec.display == "measured":
        raise ArcalValueError(f"mode {mode!r} needs a calibration file (arcal score --calibration)")
    if display is None:
        if screen_distance_m is None:
            raise ArcalValueError("need a screen distance or a display")
        display = plane_display(screen_distance_m)
    true_v = _visual(viewer)
    cfg = render_config(mode, viewer=renderer_viewer or true_v, display=display, true_viewer=true_v,
                        true_display=display, calibration_distance_m=calibration_distance_m)
    return cfg, true_v, display


def _config_error(cfg: RenderConfig, true_v: StereoViewer, shown, P, X):
    gaze, N = true_v.gaze(P)
    E = cfg.points_m(gaze, P)
    return rendered_vergence_error_arcmin(E, X, N, believed=cfg.display, shown=shown,
                                          image_shift_tan=cfg.image_shift_tan)


def vergence_error_arcmin(
    viewer: StereoViewer,
    fixation_m,
    mode: str,
    *,
    screen_distance_m: float | None = None,
    display: Display | None = None,
    content_m=None,
    renderer_viewer: StereoViewer | None = None,
    calibration_distance_m: float = DEFAULT_CALIBRATION_DISTANCE_M,
):
    """Signed vergence error (arcmin) of content rendered in ``mode``, seen by the true eyes.

    Parameters
    ----------
    viewer : StereoViewer
        The true user; its eyes fixate ``fixation_m`` with gaze-contingent N(theta).
    fixation_m : (..., 3) float, metres, headset frame
    mode : str
        One of :data:`arcal.modes.PREDICT_MODES`.
    screen_distance_m : float, metres, or ``inf``
        Screen plane ``z = -d`` (or give ``display``).
    content_m : (..., 3), optional
        The rendered point (defaults to the fixation point).
    renderer_viewer : StereoViewer, optional
        The eyes the renderer assumes (defaults to the true ones).

    Returns
    -------
    (...) float, arcmin: rendered minus true vergence.
    """
    cfg, true_v, shown = predict_config(viewer, mode, screen_distance_m=screen_distance_m, display=display,
                                        renderer_viewer=renderer_viewer, calibration_distance_m=calibration_distance_m)
    P = np.asarray(fixation_m, float)
    X = P if content_m is None else np.asarray(content_m, float)
    return _config_error(cfg, true_v, shown, P, X)


@dataclass(frozen=True)
class ThresholdResult:
    """Straight-ahead fixation distances where a mode's error reaches ``jnd_level`` JND."""

    near_m: float | None
    far_m: float | None
    jnd_level: float


def straight_ahead_thresholds(
    viewer: StereoViewer,
    mode: str,
    *,
    screen_distance_m: float,
    jnd_level: float = 1.0,
    near_limit_m: float = 0.05,
    far_limit_m: float = 1e4,
    calibration_distance_m: float = DEFAULT_CALIBRATION_DISTANCE_M,
) -> ThresholdResult:
    """Nearest-to-the-screen distances, nearer than d and beyond it, where the error of a
    straight-ahead fixation ``(0, 0, -z)`` reaches ``jnd_level`` (default 1 JND).

    Scans in diopters outwards from the screen, then refines with Brent's method (the error is
    smooth in z). ``near_m`` or ``far_m`` is ``None`` where the error never reaches the level
    between the screen and ``near_limit_m`` / ``far_limit_m``. For ``d = inf`` only ``near_m``.
    """
    d = float(screen_distance_m)
    cfg, true_v, shown = predict_config(viewer, mode, screen_distance_m=d, calibration_distance_m=calibration_distance_m)

    def excess(z):
        z = np.asarray(z, float)
        P = np.stack(np.broadcast_arrays(0.0 * z, 0.0 * z, -z), -1)
        e = _config_error(cfg, true_v, shown, P, P)
        return np.abs(e) / FIXATION_THRESHOLD_ARCMIN - jnd_level

    def first_crossing(diopters):
        z = 1.0 / diopters
        vals = excess(z)  # one batched scan
        idx = np.nonzero(vals >= 0)[0]
        if idx.size == 0:
            return None
        i = idx[0]
        if i == 0:
            return float(z[0])
        from scipy.optimize import brentq  # here, not at import: the command line loads this module for its flags

        return float(brentq(lambda zz: float(excess(zz)), z[i - 1], z[i], xtol=1e-13, rtol=1e-13))

    screen_D = 0.0 if math.isinf(d) else 1.0 / d
    n = 2000
    near = first_crossing(np.linspace(screen_D, 1.0 / near_limit_m, n)[1:])
    far = None
    if not math.isinf(d):
        far = first_crossing(np.linspace(screen_D, 1.0 / far_limit_m, n)[1:])
    return ThresholdResult(near, far, jnd_level)


@dataclass(frozen=True)
class DisparityMap:
    """Vergence error over fixations at eccentricity x distance from the headset origin."""

    eccentricity_deg: np.ndarray  # (n_e,)
    distance_m: np.ndarray  # (n_d,)
    error_arcmin: np.ndarray  # (n_d, n_e)
    jnd: np.ndarray  # (n_d, n_e)
    max_abs_theta_h_deg: np.ndarray  # (n_d, n_e): the larger horizontal eye rotation of the two eyes


def disparity_map(
    viewer: StereoViewer,
    mode: str,
    *,
    screen_distance_m: float,
    eccentricity_deg=None,
    distance_m=None,
    calibration_distance_m: float = DEFAULT_CALIBRATION_DISTANCE_M,
) -> DisparityMap:
    """The paper's Fig. 6: error of ``mode`` against the gaze-contingent eyes over a grid of
    fixations ``r (sin e, 0, -cos e)`` (horizontal eccentricity e, distance r from the origin).

    One batched evaluation, no per-point Python loop.
    """
    ecc = np.linspace(-60.0, 60.0, 241) if eccentricity_deg is None else np.asarray(eccentricity_deg, float)
    dist = np.linspace(0.2, 3.0, 281) if distance_m is None else np.asarray(distance_m, float)
    e = np.radians(ecc)[None, :]
    r = dist[:, None]
    P = np.stack(np.broadcast_arrays(r * np.sin(e), 0.0 * r * e, -r * np.cos(e)), -1)
    err = vergence_error_fast_arcmin(viewer, P, mode, screen_distance_m=screen_distance_m,
                                     calibration_distance_m=calibration_distance_m)
    th = _max_abs_theta_h_deg(viewer, P)
    return DisparityMap(ecc, dist, err, np.abs(err) / FIXATION_THRESHOLD_ARCMIN, th)


def _max_abs_theta_h_deg(viewer: StereoViewer, P):
    """The larger horizontal eye rotation of the two eyes (degrees), from the closed-form gaze."""
    from arcal.eye import horizontal_gaze_rad

    th = [np.abs(horizontal_gaze_rad(viewer.centers_m[i], P, viewer.models[i], e)) for i, e in enumerate(EYES)]
    return np.degrees(np.maximum(*th))


def vergence_error_fast_arcmin(viewer: StereoViewer, fixation_m, mode: str, *, screen_distance_m: float,
                               calibration_distance_m: float = DEFAULT_CALIBRATION_DISTANCE_M, threads: int = 2):
    """:func:`vergence_error_arcmin` for content at the fixation on the plane ``z = -d``, for large
    batches: no trigonometric gaze solve (:func:`arcal.eye.no_parallax_for_fixation`), the rendered
    point as the ray's intersection with the plane moved by the mode's image shift, two ``arctan2``
    per point, split over ``threads`` (numpy releases the GIL). Same result to ~1e-12 arcmin
    (tests compare it with the general path for every mode)."""
    from concurrent.futures import ThreadPoolExecutor

    from arcal.eye import no_parallax_for_fixation

    P = np.asarray(fixation_m, float)
    d = float(screen_distance_m)
    cfg, true_v, _ = predict_config(viewer, mode, screen_distance_m=d, calibration_distance_m=calibration_distance_m)
    policy = cfg.eye_points
    E_const = None
    if policy in ("rotation-center", "static"):
        E_const = cfg.points_m(None)
    render_v = cfg.viewer if policy != "optical-axis" else cfg.viewer.with_gaze_axis("optical")
    half_shift = 0.5 * cfg.image_shift_m  # left image moves +x on the real screen, right -x
    if policy == "gaze-contingent" and render_v is not true_v:
        raise ArcalValueError("the fast path renders gaze-contingent content for the true eyes only")

    def chunk(Pc):
        err = np.zeros(Pc.shape[:-1])
        for i, eye in enumerate(EYES):
            N = no_parallax_for_fixation(true_v.centers_m[i], Pc, true_v.models[i], eye)
            if E_const is not None:
                E = E_const[i]
            elif render_v is true_v:  # gaze-contingent for the true eyes: rendered from N itself
                E = N
            else:
                E = no_parallax_for_fixation(render_v.centers_m[i], Pc, render_v.models[i], eye)
            b = Pc - N
            if math.isinf(d):
                a = Pc - E
                if cfg.image_shift_tan:
                    a = a.copy()
                    a[..., 0] += (0.5 if i == 0 else -0.5) * cfg.image_shift_tan * -a[..., 2]
            else:
                w = Pc - E
                t = (-d - E[..., 2]) / w[..., 2]
                a = E + t[..., None] * w - N
                a[..., 0] += half_shift if i == 0 else -half_shift
            ang = np.arctan2(a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2], a[..., 0] * b[..., 0] + a[..., 2] * b[..., 2])
            err += ang if i == 0 else -ang
        return err * RAD_TO_ARCMIN

    flat = P.reshape(-1, 3)
    if threads <= 1 or len(flat) < 20000:
        return chunk(flat).reshape(P.shape[:-1])
    parts = np.array_split(flat, threads)
    with ThreadPoolExecutor(threads) as ex:
        res = list(ex.map(chunk, parts))
    return np.concatenate(res).reshape(P.shape[:-1])


def vieth_muller_circle(a_m, b_m, p_m):
    """The Vieth-Mueller circle through two eye points and a fixation point, in the x-z plane.

    Parameters: three (3,) points, headset frame (y is ignored). Returns ``(center_xz, radius)``
    in metres. Raises :class:`DegenerateError` for collinear points (fixation at infinity).
    """
    from arcal.errors import DegenerateError

    pts = np.array([[a_m[0], a_m[2]], [b_m[0], b_m[2]], [p_m[0], p_m[2]]], float)
    (ax, az), (bx, bz), (px, pz) = pts
    den = 2.0 * (ax * (bz - pz) + bx * (pz - az) + px * (az - bz))
    scale = max(np.ptp(pts[:, 0]), np.ptp(pts[:, 1]), 1e-300)
    if abs(den) < 1e-12 * scale * scale:
        raise DegenerateError("eye points and fixation are collinear: the horopter circle is a line")
    a2, b2, p2 = ax * ax + az * az, bx * bx + bz * bz, px * px + pz * pz
    cx = (a2 * (bz - pz) + b2 * (pz - az) + p2 * (az - bz)) / den
    cz = (a2 * (px - bx) + b2 * (ax - px) + p2 * (bx - ax)) / den
    center = np.array([cx, cz])
    return center, float(np.linalg.norm(pts[0] - center))
