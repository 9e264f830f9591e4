"""``arcal predict alignment``: the calibrated mode's alignment error that a calibration predicts for
itself, from its own uncertainty and the eye tracker's noise (no truth read).

The calibration is an estimate; the truth it estimates is uncertain by the calibration's own
covariance. Draws of that truth, each scored like ``arcal score`` scores the calibrated mode:

- each eye's centre of rotation: the estimate plus a draw from ``rotation_center_cov_m2`` (the
  SPAAM fit's noise and the measured display's uncertainty: :mod:`calibration.uncertainty`);
- the user's eye: nc and alpha drawn from the adult population (:mod:`arcal.population`), since
  the calibration assumed the population's mean eye; a fixating alignment ray passes C at the lateral
  part of ``N - C``, so the centre the same rays imply moves with the eye drawn (C = E - lateral n0);
- each virtual screen: the measured one moved by a draw from ``display_covariance`` (both eyes'
  screens together, with ``display_cross_covariance``: one station camera measured both); the
  centres move with it through ``rotation_center_display_jacobian`` (SPAAM fitted C through the
  measured screen, so a screen off sideways carries C alike) plus a draw of the fit's own noise
  (``rotation_center_noise_cov_m2``). Calibrations without the Jacobian draw C from its total
  covariance, independently of the screens;
- the headset's slip between the SPAAM session and use (``slip_sd_m`` per axis, common to both
  eyes: a re-worn headset; an assumption, not measured by the calibration);
- the user's 2 m alignment at use, which refines the IPD (:func:`arcal.modes.refine_ipd`), made
  by the drawn user to within 1 JND;
- the eye tracker: ``draws`` noise draws per depth (the scored row is their mean, as in
  ``arcal score``).

Each truth draw gives the row ``arcal score`` would report for the calibrated mode (the mean over the
card's four dots and the tracker draws of |disparity error|, and each eye's misalignment); the
prediction is the median of those rows and their 2.5-97.5 % range, the interval in which the score
falls with 95 % probability given the calibration.
"""

from __future__ import annotations


import numpy as np

from arcal.conventions import EYES, RAD_TO_ARCMIN
from arcal.errors import InputError
from arcal.eye import EyeModel
from arcal.modes import TUNING_NOISE_ARCMIN, TrackerSettings, calibrated_viewer, refine_ipd, render_config
from arcal.population import ADULTS
from arcal.viewer import StereoViewer
from arcal.vergence import displayed_points_m, rendered_vergence_error_arcmin

__all__ = ["predict_alignment", "DEFAULT_TRUTH_DRAWS"]

DEFAULT_TRUTH_DRAWS = 400


def _angle(a, b):
    c = np.cross(a, b)
    return np.arctan2(np.linalg.norm(c, axis=-1), (a * b).sum(-1))


def predict_alignment(calibration: dict, depths_m, *, tracker: TrackerSettings = TrackerSettings(),
                      truth_draws: int = DEFAULT_TRUTH_DRAWS, tracker_draws: int = 16, seed: int = 0,
                      source: str = "calibration", slip_sd_m: float = 0.0) -> list[dict]:
    """``records`` per depth for the calibrated mode of ``calibration`` (:func:`arcal.calfile.load_calibration`)."""
    from targets.card import CardTarget

    raw = calibration["raw"]
    display = calibration["display"]
    if display is None:
        raise InputError("has no measured display: the calibrated mode, and its prediction, need one",
                         source=source, field="display")
    covs, dcovs = [], []
    for e in EYES:
        c = raw["eyes"][e].get("rotation_center_cov_m2")
        if c is None:
            raise InputError("has no covariance of the centre of rotation (calibrations from arcal before the "
                             "error budget: recalibrate)", source=source, field=f"eyes.{e}.rotation_center_cov_m2")
        covs.append(np.asarray(c, float).reshape(3, 3))
        dc = (raw.get("display_covariance") or {}).get(e)
        if dc is None:
            raise InputError("has no covariance of the measured display (recalibrate with this arcal)", source=source,
                             field=f"display_covariance.{e}")
        dcovs.append(np.asarray(dc, float).reshape(7, 7))
    # the screens' joint covariance (14, 14) and C's response to them, where the calibration has them
    cross = raw.get("display_cross_covariance")
    Sig14 = np.zeros((14, 14))
    Sig14[:7, :7], Sig14[7:, 7:] = dcovs
    if cross is not None:
        Sig14[:7, 7:] = np.asarray(cross, float).reshape(7, 7)
        Sig14[7:, :7] = Sig14[:7, 7:].T
    # both centres' response to both screens and the rest of their error (the posterior's, with the
    # eye prior: calibration.posterior), else per eye (the measurement's: calibration.uncertainty)
    J6, N6 = raw.get("rotation_center_joint_jacobian"), raw.get("rotation_center_joint_noise_cov_m2")
    if J6 is not None and N6 is not None:
        J6, N6 = np.asarray(J6, float).reshape(6, 14), np.asarray(N6, float).reshape(6, 6)
    else:
        jac = [raw["eyes"][e].get("rotation_center_display_jacobian") for e in EYES]
        noise = [raw["eyes"][e].get("rotation_center_noise_cov_m2") for e in EYES]
        J6 = np.zeros((6, 14))
        N6 = np.zeros((6, 6))
        if all(j is not None for j in jac) and all(n is not None for n in noise):
            J6[:3, :7], J6[3:, 7:] = (np.asarray(j, float).reshape(3, 7) for j in jac)
            N6[:3, :3], N6[3:, 3:] = (np.asarray(n, float).reshape(3, 3) for n in noise)
        else:  # calibrations before the display Jacobian: C independent of the screens
            N6[:3, :3], N6[3:, 3:] = covs
    w, V = np.linalg.eigh(Sig14)
    L14 = V * np.sqrt(np.clip(w, 0.0, None))
    ipd_sd = raw.get("ipd_sd_mm")
    ipd_sd_m = None if ipd_sd is None else float(ipd_sd) * 1e-3
    est = calibrated_viewer(calibration)
    est_model, C_est = est.models[0], est.centers_m
    cfg = render_config("calibrated", viewer=est, display=display, true_viewer=None, true_display=None,
                        tracker=tracker)
    rng = np.random.default_rng(seed)
    card = CardTarget()
    wn, Vn = np.linalg.eigh(0.5 * (N6 + N6.T))
    L6 = Vn * np.sqrt(np.clip(wn, 0.0, None))
    n0_est = [est_model.offset_straight_m(e) for e in EYES]
    rows = {float(z): [] for z in depths_m}
    from arcal.display import Display

    for _ in range(int(truth_draws)):
        nc = float(np.clip(rng.normal(ADULTS.nc_mean_m, ADULTS.nc_sd_m), *ADULTS.nc_range_m))
        an = float(np.clip(rng.normal(ADULTS.alpha_nasal_mean_rad, ADULTS.alpha_sd_rad), *ADULTS.alpha_range_rad))
        ai = float(np.clip(rng.normal(ADULTS.alpha_inferior_mean_rad, ADULTS.alpha_sd_rad), *ADULTS.alpha_range_rad))
        m = EyeModel(nc, an, ai)
        dp = L14 @ rng.standard_normal(14)  # the true screens about the measured ones
        dC = J6 @ dp + L6 @ rng.standard_normal(6)  # the true centres about the estimated ones
        C = []
        for i, e in enumerate(EYES):
            n0 = m.offset_straight_m(e)
            shift = np.array([n0_est[i][0] - n0[0], n0_est[i][1] - n0[1], 0.0])  # same rays, another eye
            C.append(C_est[i] + shift + dC[3 * i:3 * i + 3])
        slip = rng.normal(0.0, slip_sd_m, 3) if slip_sd_m > 0 else 0.0  # the headset re-worn: both eyes alike
        true_v = StereoViewer(np.array(C) + slip, (m, m))
        true_d = Display(*[display.screen(e).perturbed(dp[7 * i:7 * i + 7]) for i, e in enumerate(EYES)])
        # the user's 2 m alignment refines the IPD at use (the calibrated mode's last step, modes.refine_ipd),
        # done by the drawn user with their own eyes, to within their stereoacuity
        cfg_d = refine_ipd(cfg, true_v, true_d, ipd_sd_m=ipd_sd_m,
                           residual_arcmin=float(rng.normal(0.0, TUNING_NOISE_ARCMIN)))
        for z in rows:
            P = np.array([0.0, 0.0, -z])
            X = card.features_m() + P
            gaze, N = true_v.gaze(P)
            d_err, mis = [], []
            for _k in range(tracker_draws if tracker.noise_rad > 0 else 1):
                E = cfg_d.points_m(gaze, P, rng)
                verg = rendered_vergence_error_arcmin(E, X, N, believed=cfg_d.display, shown=true_d)  # (n,)
                d_err.append(np.mean(np.abs(verg)))
                S = displayed_points_m(E, X, cfg_d.display, true_d)  # (n, 2, 3) displayed points
                mis.append([np.mean(_angle(S[:, i] - N[i], X - N[i])) * RAD_TO_ARCMIN for i in range(2)])
            rows[z].append((np.mean(d_err), *np.mean(mis, axis=0)))
    out = []
    for z, r in rows.items():
        a = np.array(r)
        out.append({"depth_m": z, "mode": "calibrated", "disparity_error_arcmin": float(np.median(a[:, 0])),
                    "disparity_error_ci95_arcmin": [float(np.percentile(a[:, 0], 2.5)),
                                                    float(np.percentile(a[:, 0], 97.5))],
                    "misalignment_left_arcmin": float(np.median(a[:, 1])),
                    "misalignment_right_arcmin": float(np.median(a[:, 2])),
                    "misalignment_ci95_arcmin": {"left": [float(np.percentile(a[:, 1], 2.5)), float(np.percentile(a[:, 1], 97.5))],
                                                 "right": [float(np.percentile(a[:, 2], 2.5)), float(np.percentile(a[:, 2], 97.5))]},
                    "truth_draws": int(truth_draws), "tracker_draws": int(tracker_draws if tracker.noise_rad > 0 else 1)})
    return out
