"""Vergence, disparity distortion of rendering modes, its visibility (JND), and horopters.

Vergence of a point for two viewpoints is the difference of the horizontal azimuths
``atan2(x, -z)`` of the two rays, left minus right (positive for a point in front).

The vergence error of a mode: content at X is rendered for the mode's eye points onto the screen
(the plane ``z = -d``, or a :class:`~arcal.display.Display`); the true eyes, fixating with their
gaze-contingent no-parallax points N(theta), see the rendered screen points. The error is the
rendered vergence minus the true vergence of X, signed. ``d = inf`` puts the screen at optical
infinity: the rendered ray then keeps the direction from the mode's eye point to X.

Frames and units: :mod:`arcal.conventions`. Angles returned in arcmin where the name says so.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.optimize import brentq

from arcal.conventions import EYES, azimuth
from arcal.display import Display
from arcal.errors import ArcalValueError
from arcal.perception import FIXATION_THRESHOLD_ARCMIN
from arcal.viewer import DEFAULT_CALIBRATION_DISTANCE_M, StereoViewer

__all__ = [
    "RAD_TO_ARCMIN",
    "vergence_rad",
    "screen_points_m",
    "vergence_error_arcmin",
    "straight_ahead_thresholds",
    "ThresholdResult",
    "disparity_map",
    "DisparityMap",
    "vieth_muller_circle",
    "vergence_error_fast_arcmin",
]

RAD_TO_ARCMIN = 180.0 * 60.0 / math.pi


def vergence_rad(point_m, eye_points_m):
    """Vergence (radians) of points (..., 3) seen from eye points (..., 2, 3): left minus right azimuth."""
    X = np.asarray(point_m, float)[..., None, :]
    az = azimuth(X - np.asarray(eye_points_m, float))
    return az[..., 0] - az[..., 1]


def screen_points_m(eye_points_m, point_m, *, screen_distance_m=None, display: Display | None = None):
    """Where content at ``point_m`` (..., 3) rendered from ``eye_points_m`` (..., 2, 3) lands.

    Returns (..., 2, 3) points on each eye's screen, or, for ``screen_distance_m = inf``, the
    (unnormalised) directions of the rendered rays.
    """
    E = np.asarray(eye_points_m, float)
    X = np.asarray(point_m, float)[..., None, :]
    if display is not None:
        return np.stack([display.screen(e).intersect(E[..., i, :], X[..., 0, :]) for i, e in enumerate(EYES)], -2)
    if screen_distance_m is None:
        raise ArcalValueError("need a screen distance or a display")
    d = float(screen_distance_m)
    if not d > 0:
        raise ArcalValueError(f"screen distance must be > 0, got {d!r}")
    if math.isinf(d):
        return X - E
    w = X - E
    t = (-d - E[..., 2]) / w[..., 2]
    return E + t[..., None] * w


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
        One of :data:`arcal.viewer.MODES`.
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
    P = np.asarray(fixation_m, float)
    X = P if content_m is None else np.asarray(content_m, float)
    rv = renderer_viewer or viewer
    true_viewer = viewer if all(m.gaze_axis == "visual" for m in viewer.models) else viewer.with_gaze_axis("visual")
    N_true = true_viewer.no_parallax_points_m(P)
    E = rv.eye_points_m(
        mode, P, screen_distance_m=screen_distance_m, display=display, calibration_distance_m=calibration_distance_m
    )
    S = screen_points_m(E, X, screen_distance_m=screen_distance_m, display=display)
    if display is None and math.isinf(float(screen_distance_m)):
        rays = S
    else:
        rays = S - N_true
    az = azimuth(rays)
    rendered = az[..., 0] - az[..., 1]
    true = vergence_rad(X, N_true)
    return (rendered - true) * RAD_TO_ARCMIN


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

    def excess(z):
        z = np.asarray(z, float)
        P = np.stack(np.broadcast_arrays(0.0 * z, 0.0 * z, -z), -1)
        e = vergence_error_arcmin(viewer, P, mode, screen_distance_m=d, calibration_distance_m=calibration_distance_m)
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
    """The larger horizontal eye rotation of the two eyes (degrees), without the full gaze solve:
    theta_h's tangent is the x-z rotation from (qz, qx) to (vz, vx) (see eye.solve_gaze)."""
    out = None
    for i, e in enumerate(EYES):
        m = viewer.models[i]
        n0x, n0y, _ = m.offset_straight_m(e)
        q = P - viewer.centers_m[i]
        qx, qy, qz = q[..., 0], q[..., 1], q[..., 2]
        hxz2 = qx * qx + qz * qz
        qq = hxz2 + qy * qy
        sq = np.sqrt(qq - n0x * n0x - n0y * n0y)
        h = np.sqrt(np.maximum(hxz2 - n0x * n0x, 0.0))
        rv2 = qq - n0x * n0x
        cv, sv = (n0y * qy + sq * h) / rv2, (n0y * h - sq * qy) / rv2
        vz = -sv * n0y - sq * cv
        th = np.abs(np.arctan2(n0x * qz - vz * qx, vz * qz + n0x * qx))
        out = th if out is None else np.maximum(out, th)
    return np.degrees(out)


def vergence_error_fast_arcmin(viewer: StereoViewer, fixation_m, mode: str, *, screen_distance_m: float,
                               calibration_distance_m: float = DEFAULT_CALIBRATION_DISTANCE_M, threads: int = 2):
    """:func:`vergence_error_arcmin` for content at the fixation on the plane ``z = -d``, for large
    batches: no trigonometric gaze solve (:func:`arcal.eye.no_parallax_for_fixation`), two
    ``arctan2`` per point, split over ``threads`` (numpy releases the GIL). Same result to ~1e-12."""
    from concurrent.futures import ThreadPoolExecutor

    from arcal.eye import no_parallax_for_fixation

    P = np.asarray(fixation_m, float)
    true_v = viewer if all(m.gaze_axis == "visual" for m in viewer.models) else viewer.with_gaze_axis("visual")
    d = float(screen_distance_m)
    if mode in ("rotation-center", "static", "fine-tuned"):
        E_const = viewer.eye_points_m(mode, screen_distance_m=d, calibration_distance_m=calibration_distance_m)
    elif mode in ("gaze-contingent", "optical-axis"):
        E_const = None
        render_v = true_v if mode == "gaze-contingent" else viewer.with_gaze_axis("optical")
    else:
        raise ArcalValueError(f"unknown rendering mode {mode!r}")

    def chunk(Pc):
        err = np.zeros(Pc.shape[:-1])
        for i, eye in enumerate(EYES):
            N = no_parallax_for_fixation(true_v.centers_m[i], Pc, true_v.models[i], eye)
            E = E_const[i] if E_const is not None else no_parallax_for_fixation(
                render_v.centers_m[i], Pc, render_v.models[i], eye)
            b = Pc - N
            if math.isinf(d):
                a = Pc - E
            else:
                w = Pc - E
                t = (-d - E[..., 2]) / w[..., 2]
                a = E + t[..., None] * w - N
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
