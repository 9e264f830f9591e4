"""Scoring alignment of virtual overlays with physical targets (DESIGN.md "Scoring alignment").

A renderer (:class:`arcal.modes.RenderConfig`: the display it believes in, and its eye points) draws a
target's features into display pixels; the true display shows those pixels on the true virtual
screens; the eye camera of each eye (a :class:`~arcal.projection.PinholeCamera` placed by
:mod:`rendering.eyecam` at the user's true no-parallax point N(theta), fixating the target) sees both
the physical feature and the displayed one. The metrics compare the two rays:

- ``misalignment_{left,right}_arcmin``: angle between them, per eye;
- ``disparity_error_signed_arcmin``: vergence of the displayed feature minus that of the physical one
  (azimuths ``atan2(x, -z)``, left minus right); ``disparity_error_arcmin`` is its magnitude;
- ``jnd``: that difference in JND (Didyk et al. 2011 at 0.4 cpd, integrated from the physical
  feature's pedestal disparity relative to the fixation);
- ``depth_error_mm``: depth (-z) of the triangulated perceived point minus the physical one.

The scorer consumes camera models and pixels: :func:`analytic_pixels` projects the features
directly; the rendered scorer (:mod:`rendering.eyecam`) renders and detects them; both feed
:func:`metrics_from_pixels`. Photos from a real camera behind a real headset (any lens model, via
mrcal) feed :func:`metrics_from_rays` (:mod:`arcal.pipeline.photos`). Frames and units: :mod:`arcal.conventions`.
"""

from __future__ import annotations

import numpy as np

from arcal.conventions import EYES, RAD_TO_ARCMIN
from arcal.display import Display
from arcal.perception import jnd_between
from arcal.projection import PinholeCamera, project

__all__ = ["analytic_pixels", "metrics_from_pixels", "metrics_from_rays", "summarise_metrics", "METRIC_KEYS"]

#: Per-feature metrics; a scored row holds the mean magnitude of each over the scored features.
METRIC_KEYS = ("misalignment_left_arcmin", "misalignment_right_arcmin", "disparity_error_arcmin", "jnd",
               "depth_error_mm")


def analytic_pixels(config, eye_points_m, cams: list[PinholeCamera], true_display: Display, features_m):
    """Where each feature lands, per eye: physical (eye-camera px), displayed (display px of the
    renderer's screen) and displayed as the eye camera sees it on the true screen (camera px).

    ``config`` is a :class:`arcal.modes.RenderConfig`. Both displays may carry optics
    (:mod:`arcal.optics`): the renderer's pre-distorts through what it measured, and the eye camera
    sees the true display through the true optics from where it is. Returns ``phys_px (2, n, 2)``,
    ``display_px (2, n, 2)``, ``overlay_px (2, n, 2)`` and ``on_display (2, n)`` (bool): a feature
    the display cannot show (it falls off the pixel grid) has NaN display and overlay pixels there.
    """
    X = np.asarray(features_m, float)
    n = len(X)
    phys = np.empty((2, n, 2))
    disp = np.empty((2, n, 2))
    over = np.empty((2, n, 2))
    on = np.empty((2, n), bool)
    for i, (e, cam) in enumerate(zip(EYES, cams)):
        phys[i] = cam.project(X)
        shown = config.display.screen(e)
        # the renderer's pixel: its plane's pinhole, or through the optics it measured (the
        # pre-distortion that makes the point appear in its direction from the eye point)
        q = (project(shown.projection_3x4(eye_points_m[i]), X) if shown.optics is None else
             shown.seen_pixel(eye_points_m[i], X, unconverged="nan"))
        scr = true_display.screen(e)
        on[i] = (q[:, 0] >= -0.5) & (q[:, 0] <= scr.width_px - 0.5) & (q[:, 1] >= -0.5) & (q[:, 1] <= scr.height_px - 0.5)
        q[~on[i]] = np.nan
        disp[i] = q
        over[i] = cam.project(scr.seen_point(q, cam.position_m))  # the true display, through its true optics
    return phys, disp, over, on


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
    """Per-feature metrics from pinhole-camera pixels of the physical and the displayed features:
    :func:`metrics_from_rays` on the rays through them."""
    phys_px = np.asarray(phys_px, float)
    overlay_px = np.asarray(overlay_px, float)
    dp = np.stack([c.directions(phys_px[i]) for i, c in enumerate(cams)])
    do = np.stack([c.directions(overlay_px[i]) for i, c in enumerate(cams)])
    return metrics_from_rays([c.position_m for c in cams], [c.R_head_cam for c in cams], dp, do, fixation_m)


def metrics_from_rays(positions_m, R_head_cams, phys_dirs, overlay_dirs, fixation_m) -> dict:
    """Per-feature metrics from the rays (headset frame) of both eye cameras to the physical and the
    displayed features: positions (2, 3), camera axes (2, 3, 3), unit directions (2, n, 3).

    Works for any camera model (a pinhole's rays, or mrcal's unprojection of a distorted lens).
    Returns arrays (n,): ``misalignment_left_arcmin``, ``misalignment_right_arcmin``,
    ``disparity_error_signed_arcmin``, ``jnd``, ``depth_error_mm`` (signed), and the (2, n, 2)
    angular offsets ``offset_arcmin`` (overlay minus physical, in each camera's x and y tangent).
    """
    dp = np.asarray(phys_dirs, float)
    do = np.asarray(overlay_dirs, float)
    R = np.asarray(R_head_cams, float)
    n = dp.shape[1]
    d = np.concatenate([dp, do], axis=1)  # (2, 2n, 3): physical [:, :n], displayed [:, n:]
    # angle between the rays; atan2(|a x b|, a.b) keeps full precision near zero (arccos does not)
    cx = dp[..., 1] * do[..., 2] - dp[..., 2] * do[..., 1]
    cy = dp[..., 2] * do[..., 0] - dp[..., 0] * do[..., 2]
    cz = dp[..., 0] * do[..., 1] - dp[..., 1] * do[..., 0]
    mis = np.arctan2(np.sqrt(cx * cx + cy * cy + cz * cz), (dp * do).sum(-1)) * RAD_TO_ARCMIN
    az = np.arctan2(d[..., 0], -d[..., 2])  # azimuths (2, 2n)
    verg = (az[0] - az[1]) * RAD_TO_ARCMIN
    verg_p, verg_o = verg[:n], verg[n:]
    N = np.asarray(positions_m, float)
    P = np.asarray(fixation_m, float)
    w = P - N
    vfix = float(np.arctan2(w[0, 0], -w[0, 2]) - np.arctan2(w[1, 0], -w[1, 2])) * RAD_TO_ARCMIN
    ped_p, ped_o = verg_p - vfix, verg_o - vfix
    X = _triangulate(N[0], d[0], N[1], d[1])
    Xp, Xo = X[:n], X[n:]
    # offsets in each camera's image plane, as angles: tangents x/z, y/z of the camera-frame rays
    cam = np.einsum("eij,eni->enj", R, d)  # (2, 2n, 3) camera coordinates
    tan = cam[..., :2] / cam[..., 2:3]
    offsets = (tan[:, n:] - tan[:, :n]) * RAD_TO_ARCMIN
    return {
        "misalignment_left_arcmin": mis[0],
        "misalignment_right_arcmin": mis[1],
        "disparity_error_signed_arcmin": verg_o - verg_p,
        "jnd": jnd_between(ped_p, ped_o),
        "depth_error_mm": (Xp[:, 2] - Xo[:, 2]) * 1e3,
        "offset_arcmin": offsets,
    }


def summarise_metrics(m: dict, scored) -> dict:
    """One row from per-feature metrics: the mean magnitude of each metric over the ``scored``
    features (bool (n,)), the signed means beside them, and the counts. With no feature scored the
    metrics are ``None`` and ``unscored_reason`` says why."""
    scored = np.asarray(scored, bool)
    row = {"n_features": int(scored.size), "n_features_scored": int(scored.sum())}
    if not scored.any():
        for k in METRIC_KEYS + ("disparity_error_signed_arcmin", "depth_error_signed_mm"):
            row[k] = None
        row["unscored_reason"] = "no feature of the target falls on the display"
        return row
    signed = {"disparity_error_arcmin": m["disparity_error_signed_arcmin"]}
    for k in METRIC_KEYS:
        row[k] = float(np.mean(np.abs(signed.get(k, m.get(k))[scored])))
    row["disparity_error_signed_arcmin"] = float(np.mean(m["disparity_error_signed_arcmin"][scored]))
    row["depth_error_signed_mm"] = float(np.mean(m["depth_error_mm"][scored]))
    if not scored.all():
        row["unscored_reason"] = f"{int((~scored).sum())} of {scored.size} features fall off the display"
    return row
