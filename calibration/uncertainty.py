"""Total uncertainty of the SPAAM estimates: the fit's own noise plus what the measured display's
uncertainty does to them.

The eye models (``eye``, ``gc-eye``, ``gc-eye-nc``) find each eye's centre of rotation C through the
measured screen; an error of that screen (its centre, orientation, pitch: the display fit's
covariance, which already includes the rig's pose uncertainty) moves C. It is a systematic term:
more alignments do not shrink it. It is propagated by refitting the same model on screens drawn
from the display fit's covariance (Monte Carlo, seeded), and added to the fit's own covariance
(independent sources: the alignments' noise and the station's measurement). The IPD's uncertainty
comes the same way. The propagation is linear: each screen parameter is perturbed by a small step,
the same model refitted (7 refits per eye), and the Jacobian carries the display covariance into C
(``J Sigma J^T``). The two screens' errors are correlated through the station camera's intrinsics
(one camera measured both): the display's cross-covariance carries that, so the IPD's display
term is ``var(x_R) + var(x_L) - 2 cov(x_L, x_R)`` (a common sideways shift of both screens
moves both centres alike and leaves the IPD).

The ``full`` model (a DLT) does not use the display: its uncertainty is the fit's own.

:func:`with_total_uncertainty` takes the eye stage's result (:class:`calibration.station.EyeCalibration`)
and returns a new one carrying a :class:`calibration.station.TotalUncertainty`; nothing is edited in place.
"""

from __future__ import annotations

import numpy as np

from arcal.conventions import EYES

__all__ = ["total_spaam_uncertainty", "screen_fits_from_display_record", "total_uncertainty", "with_total_uncertainty"]

#: Finite-difference steps of the screen parameters: centre (m), rotation vector (rad), log pitch.
_STEPS = np.array([1e-4, 1e-4, 1e-4, 1e-5, 1e-5, 1e-5, 1e-5])


def total_spaam_uncertainty(sets: dict, fits: dict, screen_fits: dict | None, eye_model, *,
                            cross_covariance=None) -> dict:
    """Per eye ``rotation_center_sd_m`` (3) and ``rotation_center_cov_m2`` (3x3), and ``ipd_sd_mm``,
    total: the fit's noise covariance (diagonal, from ``eye_position_sd_m``) plus the display's
    contribution. ``sets``: eye -> Alignments; ``fits``: eye -> SpaamFit; ``screen_fits``: eye ->
    :class:`calibration.display.ScreenFit` (with its covariance) or None (no display term);
    ``cross_covariance``: (7, 7) covariance of the left screen's parameters with the right's.
    Returns also ``display_term``: the display's share of each sd, for the error budget."""
    from calibration.spaam import fit_model, rotation_center_estimate, spaam_model

    noise = {e: np.diag(np.square(np.nan_to_num(np.asarray(fits[e].eye_position_sd_m, float)))) for e in EYES}
    C0 = {e: rotation_center_estimate(fits[e], eye_model, e) for e in EYES}
    uses_display = screen_fits is not None and all(spaam_model(fits[e].model).needs_display for e in EYES)
    disp_cov = {e: np.zeros((3, 3)) for e in EYES}
    ipd_disp_var = 0.0
    Js = {}
    out_cross = None
    if uses_display:
        for e in EYES:
            sf = screen_fits[e]
            cov = getattr(sf, "covariance", None)
            if cov is None:
                continue
            J = np.empty((3, 7))
            for j in range(7):
                dp = np.zeros(7)
                dp[j] = _STEPS[j]
                Cp = [rotation_center_estimate(fit_model(fits[e].model, sets[e], screen=sf.screen.perturbed(sgn * dp),
                                                         eye=e, model=eye_model, loo=False), eye_model, e)
                      for sgn in (1.0, -1.0)]
                J[:, j] = (Cp[0] - Cp[1]) / (2 * _STEPS[j])
            disp_cov[e] = J @ np.asarray(cov, float) @ J.T
            Js[e] = J
        # the IPD is the x separation of the eyes' N(0) = C + n0 (right minus left)
        cross = 0.0
        if cross_covariance is not None and len(Js) == 2:
            Xc = Js["left"] @ np.asarray(cross_covariance, float) @ Js["right"].T
            out_cross = Xc
            cross = float(Xc[0, 0])
        ipd_disp_var = max(float(disp_cov["left"][0, 0] + disp_cov["right"][0, 0] - 2 * cross), 0.0)
    out = {"eyes": {}, "display_term": {}}
    for e in EYES:
        cov = noise[e] + disp_cov[e]
        out["eyes"][e] = {"rotation_center_sd_m": np.sqrt(np.diag(cov)), "rotation_center_cov_m2": cov,
                          "rotation_center_noise_cov_m2": noise[e]}
        if e in Js:  # C's first-order response to the screen's 7 parameters: predictions draw C and the
            # screen together (a screen off sideways moves the centre fitted through it alike)
            out["eyes"][e]["rotation_center_display_jacobian"] = Js[e]
        out["display_term"][e] = np.sqrt(np.diag(disp_cov[e]))
    # the IPD (N separation at straight-ahead gaze) moves with the eyes' x: noise independent per eye
    ipd_noise_var = float(noise["left"][0, 0] + noise["right"][0, 0])
    out["ipd_sd_mm"] = float(np.sqrt(ipd_noise_var + ipd_disp_var) * 1e3)
    out["ipd_display_term_mm"] = float(np.sqrt(ipd_disp_var) * 1e3)
    out["display_propagated"] = bool(uses_display)
    out["rotation_center_cross_cov_m2"] = out_cross  # left C with right C, through the shared camera
    out["centers_m"] = {e: C0[e] for e in EYES}
    return out


class _ScreenWithCovariance:
    """What the propagation needs of a display fit: the screen and its (7, 7) covariance."""

    def __init__(self, screen, covariance):
        self.screen, self.covariance = screen, covariance


def screen_fits_from_display_record(record: dict, screens: dict):
    """The screens of a ``display.json`` with their covariances (``eyes.<eye>.screen_covariance``) and
    the cross-covariance between the eyes (``screen_cross_covariance``, or None): ``(fits, cross)``;
    ``(None, None)`` where the file has no covariances (files written before the error budget)."""
    out = {}
    for e, scr in screens.items():
        cov = (record.get("eyes", {}).get(e) or {}).get("screen_covariance")
        if cov is None:
            return None, None
        cov = np.asarray(cov, float)
        if cov.shape != (7, 7) or not np.all(np.isfinite(cov)):
            return None, None
        out[e] = _ScreenWithCovariance(scr, cov)
    cross = record.get("screen_cross_covariance")
    if cross is not None:
        cross = np.asarray(cross, float)
        if cross.shape != (7, 7) or not np.all(np.isfinite(cross)):
            cross = None
    return out, cross


def total_uncertainty(sets: dict, fits: dict, screen_fits: dict | None, eye_model, *,
                      cross_covariance=None):
    """:func:`total_spaam_uncertainty` as a :class:`calibration.station.TotalUncertainty`, with the
    display's covariances where ``screen_fits`` has them."""
    from calibration.station import EyeUncertainty, TotalUncertainty, frozen_map

    unc = total_spaam_uncertainty(sets, fits, screen_fits, eye_model, cross_covariance=cross_covariance)
    eyes = {e: EyeUncertainty(unc["eyes"][e]["rotation_center_sd_m"], unc["eyes"][e]["rotation_center_cov_m2"],
                              unc["eyes"][e]["rotation_center_noise_cov_m2"],
                              unc["eyes"][e].get("rotation_center_display_jacobian"), unc["display_term"][e])
            for e in EYES}
    disp_cov = disp_cross = None
    if screen_fits:
        disp_cov = frozen_map({e: screen_fits[e].covariance for e in EYES})
        if cross_covariance is not None:
            disp_cross = np.asarray(cross_covariance, float)
    return TotalUncertainty(frozen_map(eyes), unc["ipd_sd_mm"], unc["ipd_display_term_mm"],
                            unc["rotation_center_cross_cov_m2"], disp_cov, disp_cross, unc["display_propagated"])


def with_total_uncertainty(cal, sets: dict, screen_fits: dict | None, eye_model, *, cross_covariance=None):
    """A new :class:`calibration.station.EyeCalibration`: ``cal`` (both eyes fitted in this process)
    with its :func:`total_uncertainty`; ``cal`` is unchanged. ``sets``: eye -> the alignments fitted;
    ``screen_fits``: eye -> a display fit with its covariance, or None (no display term)."""
    from calibration.station import replace

    return replace(cal, uncertainty=total_uncertainty(sets, cal.fits, screen_fits, eye_model,
                                                      cross_covariance=cross_covariance))
