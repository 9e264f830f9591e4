"""The two sign-off verdicts, apart: the **unit** (what the station measures of the headset itself,
no wearer in it) and the **wearer** (what the calibration predicts for this person).

Unit, within tolerance (:func:`unit_tolerance_verdict`). The display measurement (display.json:
each screen's centre, rotation and pitch with their joint covariance) is compared with the
datasheet (the headset profile's nominal display). Its departures are taken as the parameters a
unit's ``[tolerance]`` draws and the station can tell apart (:data:`TOLERANCE_PARAMETERS`): the
virtual-image distance scale, the angular pixel scale, the screens' separation, their common
sideways offset, each screen's vertical offset, and each screen's rotation about x, y, z. The
screens' depth difference is not judged: the measurement's sd there (millimetres at 2 m) exceeds
the tolerance (tenths of a millimetre) many times, and the table says so. A parameter's 1-sd
tolerance ``t`` is what ``[tolerance]`` gives it (``separation``: ``sqrt(separation_sd^2 + 2
offset_sd^2)``, the screens' own offsets moving them apart too).

- Each parameter: its departure ``x`` with a 95 % interval from the measurement's covariance,
  against a limit of :data:`PARAMETER_LIMIT_SD` (3) tolerance sd: pass when the interval lies within,
  fail when it lies beyond, marginal otherwise.
- The unit: ``T = x^T (S_tol + S_meas)^-1 x`` is chi-square with k degrees of freedom for units
  drawn within their tolerance (the measurement's noise included), so ``T`` beyond its
  :data:`UNIT_LEVEL` (96 %) quantile, or a parameter that fails alone, makes the unit out of
  tolerance; ``out_of_tolerance`` names the parameters beyond 2 combined sd (else the largest
  shares of ``T``). On 13 parameters a unit at twice its tolerance gives ``T`` about four times
  larger, beyond that quantile in about 96 % of units.

Unit, registration (:func:`registration_verdict`): the station camera's photos of overlays drawn
with the display file (:mod:`simulation.registration` in simulation): per depth the mean
RMS misalignment over the field targets and positions (the detector's noise removed from the mean
square), its 95 % interval from that noise (and the rig's pose sd), against the tolerance in arcmin.

Wearer (:func:`wearer_verdict`): ``arcal predict alignment``'s records (the calibration's full
budget: its covariance, the eye model, the tracker's noise) against the tolerance, each eye's
misalignment in arcmin and the disparity error in JND (``jnd_between`` from fixation).

Verdicts: pass when every upper 95 % bound is within tolerance, fail when a lower bound is beyond,
marginal otherwise; each marginal or failing verdict says what limits it and what to redo.
"""

from __future__ import annotations

import math

import numpy as np

from arcal.conventions import EYES, RAD_TO_ARCMIN

__all__ = ["TOLERANCE_PARAMETERS", "PARAMETER_LIMIT_SD", "UNIT_LEVEL", "unit_tolerance_verdict",
           "registration_verdict", "wearer_verdict", "disparity_arcmin_for_jnd", "parse_tolerance"]

PASS, FAIL, MARGINAL, NOT_JUDGED = "pass", "fail", "marginal", "not judged"
PARAMETER_LIMIT_SD = 3.0
UNIT_LEVEL = 0.96
TOLERANCE_PARAMETERS = ("distance_scale", "pitch_scale", "separation", "offset_x_common", "left_offset_y",
                        "right_offset_y", "left_rotation_x", "left_rotation_y", "left_rotation_z", "right_rotation_x",
                        "right_rotation_y", "right_rotation_z", "offset_z_difference")


def parse_tolerance(text: str) -> tuple[float, float]:
    """``--tolerance 2arcmin,1jnd`` -> (arcmin, JND); either part may be given alone."""
    from arcal.errors import InputError

    arcmin, jnd = 2.0, 1.0
    for part in str(text).replace(" ", "").split(","):
        if not part:
            continue
        low = part.lower()
        try:
            if low.endswith("arcmin"):
                arcmin = float(low[:-6])
            elif low.endswith("jnd"):
                jnd = float(low[:-3])
            else:
                raise ValueError
        except ValueError:
            raise InputError(f"{part!r}: give each eye's misalignment in arcmin and the disparity error in JND, e.g. "
                             "2arcmin,1jnd", field="--tolerance") from None
    if not (0 < arcmin <= 60 and math.isfinite(arcmin)) or not (0 < jnd <= 50 and math.isfinite(jnd)):
        raise InputError(f"{text!r}: expected 0 to 60 arcmin and 0 to 50 JND", field="--tolerance")
    return arcmin, jnd


def _judge(lo, hi, limit):
    if lo > limit:
        return FAIL
    if hi <= limit:
        return PASS
    return MARGINAL


def _overall(statuses):
    if FAIL in statuses:
        return FAIL
    if MARGINAL in statuses or not statuses:
        return MARGINAL
    return PASS


# -- the unit: within tolerance ------------------------------------------------------------------------


def _departure_map(nominal, measured_eyes):
    """The parameters' departures (13,) from the datasheet and their linear map (13, 14) from the
    measurement's 14 screen parameters (per eye: centre (3), rotation vector before R (3), log pitch)."""
    from scipy.spatial.transform import Rotation

    d_nom = float(-nominal.screen("left").center_m[2])
    p = np.zeros(14)
    for i, e in enumerate(EYES):
        m, n = measured_eyes[e], nominal.screen(e)
        p[7 * i:7 * i + 3] = np.asarray(m["center_m"], float) - n.center_m
        R = np.asarray(m["R_head_screen"], float)
        p[7 * i + 3:7 * i + 6] = Rotation.from_matrix(R @ n.R_head_screen.T).as_rotvec()
        p[7 * i + 6] = math.log(float(m["pitch_m"]) / n.pitch_m)
    D = np.zeros((13, 14))
    L, R_ = 0, 7
    D[0, [L + 2, R_ + 2]] = -0.5 / d_nom               # distance scale: the screens' mean depth
    D[1, [L + 6, R_ + 6]] = 0.5                         # log pitch, less the distance's share
    D[1] -= D[0]
    D[2, R_ + 0], D[2, L + 0] = 1.0, -1.0               # separation
    D[3, [L + 0, R_ + 0]] = 0.5                         # common sideways offset
    D[4, L + 1] = 1.0
    D[5, R_ + 1] = 1.0
    for k in range(3):
        D[6 + k, L + 3 + k] = 1.0
        D[9 + k, R_ + 3 + k] = 1.0
    D[12, R_ + 2], D[12, L + 2] = 1.0, -1.0             # the screens' depth difference
    return D @ p, D, d_nom


def _tolerance_sd(tol, d_nom):
    o, r = tol.offset_sd_m, tol.rotation_sd_rad
    return np.array([math.hypot(tol.distance_scale_sd, o / d_nom / math.sqrt(2)), tol.pitch_scale_sd,
                     math.sqrt(tol.separation_sd_m ** 2 + 2 * o ** 2), o / math.sqrt(2), o, o, r, r, r, r, r, r,
                     math.sqrt(2) * o])


_UNITS = {"distance_scale": ("%", 100.0), "pitch_scale": ("%", 100.0), "separation": ("mm", 1e3),
          "offset_x_common": ("mm", 1e3), "left_offset_y": ("mm", 1e3), "right_offset_y": ("mm", 1e3),
          "offset_z_difference": ("mm", 1e3)}


def unit_tolerance_verdict(display_raw: dict, headset) -> dict:
    """The within-tolerance verdict of the display measurement ``display_raw`` (display.json's
    content) against ``headset``'s datasheet and ``[tolerance]`` (a datasheet profile, never the
    simulated unit's truth). See the module notes."""
    from scipy.stats import chi2

    tol = getattr(headset, "tolerance", None)
    if tol is None:
        return {"verdict": NOT_JUDGED, "out_of_tolerance": [],
                "reason": f"the headset profile {headset.name} has no [tolerance] section to judge the unit against"}
    eyes = display_raw.get("eyes") or {}
    if any(e not in eyes or "screen_covariance" not in eyes[e] for e in EYES):
        return {"verdict": NOT_JUDGED, "out_of_tolerance": [],
                "reason": "the display file lacks an eye or its screen covariance (remeasure with this arcal)"}
    models = {e: str(eyes[e].get("optics") or "plane") for e in EYES}  # display.json: the model's name
    if any(m != "plane" for m in models.values()):
        return {"verdict": NOT_JUDGED, "out_of_tolerance": [],
                "reason": (f"the display file's optics model ({', '.join(sorted(set(models.values())))}) shares the "
                           "plane's distance, pose and pitch with its field, so they are not the datasheet's "
                           "parameters; the within-tolerance verdict judges plane fits")}
    nominal = headset.nominal_display()
    x, D, d_nom = _departure_map(nominal, eyes)
    S14 = np.zeros((14, 14))
    S14[:7, :7], S14[7:, 7:] = (np.asarray(eyes[e]["screen_covariance"], float) for e in EYES)
    if display_raw.get("screen_cross_covariance") is not None:
        S14[:7, 7:] = np.asarray(display_raw["screen_cross_covariance"], float)
        S14[7:, :7] = S14[:7, 7:].T
    Sm = D @ S14 @ D.T
    t = _tolerance_sd(tol, d_nom)
    sm = np.sqrt(np.clip(np.diag(Sm), 0.0, None))
    judged = [i for i in range(13) if t[i] > 0 and 1.96 * sm[i] < PARAMETER_LIMIT_SD * t[i]]
    params = []
    for i, name in enumerate(TOLERANCE_PARAMETERS):
        unit, f = _UNITS.get(name, ("deg", math.degrees(1.0)))
        lo_hi = (x[i] - 1.96 * sm[i], x[i] + 1.96 * sm[i])
        rec = {"name": name, "unit": unit, "departure": x[i] * f, "ci95": [lo_hi[0] * f, lo_hi[1] * f],
               "measurement_sd": sm[i] * f, "tolerance_sd": t[i] * f, "limit": PARAMETER_LIMIT_SD * t[i] * f,
               "z": float(x[i] / math.hypot(t[i], sm[i])) if (t[i] > 0 or sm[i] > 0) else 0.0}
        if i in judged:
            mag_lo = 0.0 if lo_hi[0] <= 0 <= lo_hi[1] else min(abs(lo_hi[0]), abs(lo_hi[1]))
            rec["verdict"] = _judge(mag_lo, max(abs(lo_hi[0]), abs(lo_hi[1])), PARAMETER_LIMIT_SD * t[i])
        else:
            rec["verdict"] = NOT_JUDGED
            rec["reason"] = (f"the measurement's sd ({sm[i] * f:.3g} {unit}) is too large against the limit "
                             f"({PARAMETER_LIMIT_SD * t[i] * f:.3g} {unit}): the station cannot tell")
        params.append(rec)
    J = np.array(judged)
    Sj = np.diag(t[J] ** 2) + Sm[np.ix_(J, J)]
    xj = x[J]
    w = np.linalg.solve(Sj, xj)
    T = float(xj @ w)
    k = len(J)
    thr = float(chi2.ppf(UNIT_LEVEL, k))
    single_fail = [p["name"] for p in params if p["verdict"] == FAIL]
    joint_fail = T > thr
    out = []
    if joint_fail or single_fail:
        verdict = FAIL
        out = sorted({p["name"] for p in params if p["verdict"] != NOT_JUDGED and abs(p["z"]) >= 2.0} | set(single_fail),
                     key=lambda n: -abs(params[TOLERANCE_PARAMETERS.index(n)]["z"]))
        if not out:  # a joint excess: the largest shares of T
            share = xj * w
            order = np.argsort(-share)
            acc = 0.0
            for j in order:
                out.append(TOLERANCE_PARAMETERS[J[j]])
                acc += share[j]
                if acc >= 0.5 * T:
                    break
    else:
        verdict = MARGINAL if any(p["verdict"] == MARGINAL for p in params) else PASS
    res = {"verdict": verdict, "out_of_tolerance": out, "parameters": params,
           "joint": {"statistic": T, "dof": k, "threshold": thr, "level": UNIT_LEVEL,
                     "p_within_tolerance": float(chi2.sf(T, k))},
           "criterion": (f"each parameter within {PARAMETER_LIMIT_SD:g} tolerance sd of the datasheet (95 % interval), "
                         f"and the departures jointly within the {UNIT_LEVEL:.0%} range of units within tolerance "
                         f"(chi-square, {k} parameters)")}
    if verdict == FAIL and single_fail:
        res["redo"] = (f"out of tolerance on {', '.join(out)}: the unit departs from its datasheet beyond its "
                       "[tolerance] (a calibration would hide it); check the optics' mounting before calibrating")
    elif verdict == FAIL:
        zs = ", ".join(f"{n} ({abs(params[TOLERANCE_PARAMETERS.index(n)]['z']):.1f} sd)" for n in out)
        res["redo"] = (f"jointly out of tolerance (chi-square {T:.1f} on {k} parameters, limit {thr:.1f}) though each "
                       f"parameter is within its own limit: the largest departures are {zs}; the unit departs from "
                       "its datasheet beyond its [tolerance] (a calibration would hide it); check the optics' mounting "
                       "before calibrating")
    elif verdict == MARGINAL:
        names = [p["name"] for p in params if p["verdict"] == MARGINAL]
        res["redo"] = (f"{', '.join(names)}: the interval straddles the limit; more display views (eyebox positions) "
                       "narrow it")
    return res


# -- the unit: registration ----------------------------------------------------------------------------


def registration_verdict(measurements, *, tolerance_arcmin: float, detector_sd_arcmin: float = 0.0,
                         pose_sd_arcmin: float = 0.0, display_source: str = "") -> dict:
    """Per depth, the RMS misalignment (arcmin) of the station's registration photos
    (:func:`calibration.registration.measure_registration`'s vectors) with its 95 % interval, and the
    verdict against ``tolerance_arcmin``. A vector's noise sd per axis is its ``noise_sd_arcmin``
    (else ``detector_sd_arcmin``); ``pose_sd_arcmin``: the rig's pose sd, common to a position's
    targets."""
    by = {}
    for m in measurements:
        by.setdefault(float(m["depth_m"]), []).append(m)
    records = []
    for z in sorted(by):
        ms = by[z]
        v = np.array([m["measured_arcmin"] for m in ms])
        s2 = np.array([float(m.get("noise_sd_arcmin", detector_sd_arcmin)) ** 2 for m in ms])
        sq = np.sum(v ** 2, axis=1)
        n = len(ms)
        n_pos = len({(m["eye"], m["position"]) for m in ms})
        # the RMS misalignment with the noise's share removed: E|v + n|^2 = |v|^2 + 2 sd^2 (2-D), and
        # the variance of |v + n|^2 is 4 |v|^2 sd^2 + 4 sd^4; the rig's pose sd moves a position's
        # targets together (its share of the mean square: 2 |v| sd_pose per position, first order)
        ms2 = float(np.mean(sq - 2 * s2))
        var = float(np.mean(4 * np.clip(sq - 2 * s2, 0.0, None) * s2 + 4 * s2 ** 2)) / n
        var += float(np.mean(np.clip(sq - 2 * s2, 0.0, None))) * 4 * pose_sd_arcmin ** 2 / max(n_pos, 1)
        half = 1.96 * math.sqrt(var)
        rms = math.sqrt(max(ms2, 0.0))
        ci = [math.sqrt(max(ms2 - half, 0.0)), math.sqrt(max(ms2 + half, 0.0) + 2 * pose_sd_arcmin ** 2)]
        mag = np.sqrt(sq)
        records.append({"depth_m": z, "misalignment_arcmin": rms, "misalignment_ci95_arcmin": ci,
                        "p95_arcmin": float(np.percentile(mag, 95)), "max_arcmin": float(mag.max()), "n_targets": n,
                        "n_positions": n_pos, "status": _judge(ci[0], ci[1], tolerance_arcmin)})
    verdict = _overall([r["status"] for r in records]) if records else NOT_JUDGED
    res = {"verdict": verdict, "records": records, "tolerance_arcmin": tolerance_arcmin, "display": display_source,
           "criterion": (f"the RMS misalignment over the field and the eyebox positions ≤ {tolerance_arcmin:g} arcmin "
                         "at every depth (the detector's noise removed; 95 % interval: that noise and the rig's pose sd)")}
    if verdict == FAIL:
        worst = max(records, key=lambda r: r["misalignment_arcmin"])
        res["redo"] = (f"overlays drawn with {display_source or 'this display file'} miss their targets by "
                       f"{worst['misalignment_arcmin']:.2f} arcmin at {worst['depth_m']:g} m: the display file is "
                       "not this unit's, is stale, or the unit's optics are beyond the model; remeasure the display "
                       "(arcal calibrate display, --optics auto)")
    elif verdict == MARGINAL:
        res["redo"] = "the interval straddles the tolerance: more registration photos (positions, targets) narrow it"
    return res


# -- the wearer ----------------------------------------------------------------------------------------


def disparity_arcmin_for_jnd(jnd: float) -> float:
    """The disparity error from fixation that is ``jnd`` JND (``jnd_between(0, x) = jnd``, bisection)."""
    from arcal.perception import jnd_between

    lo, hi = 0.0, 1.0
    while float(jnd_between(0.0, hi)) < jnd:
        hi *= 2
    for _ in range(80):
        mid = 0.5 * (lo + hi)
        if float(jnd_between(0.0, mid)) < jnd:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


def wearer_verdict(predicted, *, tolerance_arcmin: float, tolerance_jnd: float, budget: dict | None = None,
                   near_field: bool = False) -> dict:
    """The wearer's verdict from ``predict alignment``'s records (:func:`arcal.pipeline.alignment.
    predict_alignment`): per depth the predicted disparity error and each eye's misalignment with
    their 95 % intervals, against the tolerance. ``budget``: per depth the dominant term (optional,
    for the sentence on what to redo)."""
    from arcal.perception import jnd_between

    tol_disp = disparity_arcmin_for_jnd(tolerance_jnd)
    records = []
    for r in predicted:
        d_ci = r["disparity_error_ci95_arcmin"]
        m_ci = r["misalignment_ci95_arcmin"]
        st = [_judge(d_ci[0], d_ci[1], tol_disp)] + [_judge(m_ci[e][0], m_ci[e][1], tolerance_arcmin) for e in EYES]
        records.append({"depth_m": float(r["depth_m"]), "disparity_error_arcmin": r["disparity_error_arcmin"],
                        "disparity_error_ci95_arcmin": list(d_ci),
                        "jnd": float(jnd_between(0.0, r["disparity_error_arcmin"])),
                        "misalignment_left_arcmin": r["misalignment_left_arcmin"],
                        "misalignment_right_arcmin": r["misalignment_right_arcmin"],
                        "misalignment_left_ci95_arcmin": list(m_ci["left"]),
                        "misalignment_right_ci95_arcmin": list(m_ci["right"]),
                        "status": _overall(st)})
    verdict = _overall([r["status"] for r in records]) if records else NOT_JUDGED
    res = {"verdict": verdict, "records": records, "tolerance_arcmin": tolerance_arcmin,
           "tolerance_jnd": tolerance_jnd, "tolerance_disparity_arcmin": tol_disp,
           "criterion": (f"each eye's misalignment ≤ {tolerance_arcmin:g} arcmin and the disparity error ≤ "
                         f"{tolerance_jnd:g} JND ({tol_disp:.3f} arcmin from fixation) at every depth, as predicted "
                         "from the calibration's full budget (arcal predict alignment: 95 % of the truths it allows)"),
           "near_field": bool(near_field)}
    if verdict != PASS and records:
        worst = max(records, key=lambda r: r["disparity_error_ci95_arcmin"][1] / tol_disp)
        why = f"at {worst['depth_m']:g} m the predicted disparity error reaches {worst['disparity_error_ci95_arcmin'][1]:.2f} arcmin"
        if budget and budget.get(worst["depth_m"]):
            why += f"; {budget[worst['depth_m']]} dominates"
        if near_field:
            res["redo"] = (why + ": repeat the near-field step with more nonius settings (the station's [near_field] "
                           "nonius_repeats: the nonius carries the IPD and the eye points' depth), or add SPAAM "
                           "alignments at 0.3-0.5 m")
        else:
            res["redo"] = (why + ": make the near-field step (nonius and vernier settings at 0.35 and 0.7 m; "
                           "docs/calibration.md) or add SPAAM alignments at 0.3-0.5 m")
    return res
