"""The sign-off verdict: each depth against a stated tolerance, with a 95 % interval.

The verdict is about the station's calibration, i.e. the ``calibrated`` mode (the measured display
and the SPAAM eyes); when a report has no calibrated rows it judges the best-scoring mode and says
so. A depth passes when the upper end of every interval is within tolerance (each eye's
misalignment in arcmin, the disparity error in JND), fails when a lower end is beyond it, and is
marginal when an interval straddles the tolerance. The interval is the folded normal (|x| with x
normal) around the measured value with the sd that the SPAAM eye-position uncertainty adds
(first order; its quantiles by :func:`folded_normal_ppf`); without that sd the interval is the point
value and says so. A row that could not be scored is reported as such, never as a pass.
"""

from __future__ import annotations

import math

__all__ = ["verdict", "folded_interval", "folded_normal_ppf", "versus_signoff"]

PASS, FAIL, MARGINAL, UNSCORED = "pass", "fail", "marginal", "not scored"


def folded_normal_ppf(q: float, mean: float, sd: float) -> float:
    """The ``q`` quantile of |x| for x ~ N(mean, sd²) (``scipy.stats.foldnorm.ppf(q, |mean| / sd,
    scale=sd)``, without importing scipy.stats, 0.7 s, for a few quantiles): the root y >= 0 of the
    folded normal's CDF, Phi(y - c) + Phi(y + c) - 1 = q with c = |mean| / sd, by bisection to the
    last bit, times sd. Each tail is evaluated where it is small (erfc, no cancellation): the CDF as
    Phi(y - c) - Q(y + c) for q <= 1/2, its complement Q(y - c) + Q(y + c) for q > 1/2."""
    q, sd = float(q), float(sd)
    if not 0.0 <= q <= 1.0 or not sd > 0 or not math.isfinite(sd):
        raise ValueError(f"folded_normal_ppf: q = {q!r} must be in [0, 1] and sd = {sd!r} > 0")
    c = abs(float(mean)) / sd
    if q == 0.0:
        return 0.0
    if q == 1.0:
        return math.inf
    r2 = math.sqrt(2.0)
    if q <= 0.5:
        def below(y):  # CDF(y) < q
            return 0.5 * math.erfc((c - y) / r2) - 0.5 * math.erfc((y + c) / r2) < q
    else:
        def below(y):  # 1 - CDF(y) > 1 - q
            return 0.5 * math.erfc((y - c) / r2) + 0.5 * math.erfc((y + c) / r2) > 1.0 - q
    lo, hi = 0.0, c + 40.0  # 1 - CDF(c + 40) < 1e-300
    for _ in range(2000):
        mid = 0.5 * (lo + hi)
        if mid <= lo or mid >= hi:  # adjacent floats
            break
        if below(mid):
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi) * sd


def folded_interval(value: float, sd: float | None, level: float = 0.95) -> tuple[float, float]:
    """Central ``level`` interval of |x| for x ~ N(value, sd²) (value >= 0, the measured magnitude)."""
    if sd is None or not sd > 0:
        return (float(value), float(value))
    lo = folded_normal_ppf((1 - level) / 2, value, sd)
    hi = folded_normal_ppf((1 + level) / 2, value, sd)
    return (float(lo), float(hi))


def _judge(intervals, tols) -> str:
    if any(lo > t for (lo, _), t in zip(intervals, tols)):
        return FAIL
    if all(hi <= t for (_, hi), t in zip(intervals, tols)):
        return PASS
    return MARGINAL


def verdict(results, *, tolerance_arcmin: float, tolerance_jnd: float, uncertainty: dict | None = None) -> dict:
    """The verdict dict: ``mode`` judged, ``overall``, ``tolerance_*``, ``interval_source``, and
    ``depths``: per depth the values, intervals and ``status``; ``modes``: every mode's status per
    depth on its point values (for comparison)."""
    from arcal.perception import jnd_between

    uncertainty = uncertainty or {}
    scored = [r for r in results if r.get("disparity_error_arcmin") is not None]
    modes = list(dict.fromkeys(r["mode"] for r in results))
    if any(r["mode"] == "calibrated" for r in results):
        mode, why = "calibrated", "the station's calibration (measured display, SPAAM eyes)"
    elif scored:
        by_mode = {}
        for r in scored:
            by_mode.setdefault(r["mode"], []).append(r["jnd"])
        mode = min(by_mode, key=lambda m: max(by_mode[m]))
        why = "no calibrated rows in this report: the mode with the lowest worst-case JND"
    else:
        mode, why = (modes[0] if modes else None), "no row could be scored"
    rows = []
    for r in sorted((r for r in results if r["mode"] == mode), key=lambda r: r["depth_m"]):
        d = float(r["depth_m"])
        if r.get("disparity_error_arcmin") is None:
            rows.append({"depth_m": d, "status": UNSCORED, "reason": r.get("unscored_reason", "not scored")})
            continue
        u = uncertainty.get(d, {}) if mode == "calibrated" else {}
        sd_disp = u.get("disparity_sd_arcmin")
        dis = folded_interval(r["disparity_error_arcmin"], sd_disp)
        # the interval's ends through the JND function (not linearly: JND is not proportional to arcmin)
        jnd = ((float(jnd_between(0.0, dis[0])), float(jnd_between(0.0, dis[1]))) if sd_disp
               else (r["jnd"], r["jnd"]))
        mis = {}
        for e in ("left", "right"):
            mis[e] = folded_interval(r[f"misalignment_{e}_arcmin"], (u.get("misalignment_sd_arcmin") or {}).get(e))
        status = _judge([jnd, mis["left"], mis["right"]], [tolerance_jnd, tolerance_arcmin, tolerance_arcmin])
        row = {"depth_m": d, "status": status, "disparity_error_arcmin": r["disparity_error_arcmin"],
               "disparity_interval_arcmin": list(dis), "jnd": r["jnd"], "jnd_interval": list(jnd),
               "misalignment_left_arcmin": r["misalignment_left_arcmin"], "misalignment_left_interval_arcmin": list(mis["left"]),
               "misalignment_right_arcmin": r["misalignment_right_arcmin"],
               "misalignment_right_interval_arcmin": list(mis["right"]), "scorer": r.get("scorer", "rendered")}
        if r.get("unscored_reason"):
            row["reason"] = r["unscored_reason"]
        rows.append(row)
    statuses = [x["status"] for x in rows]
    if not rows or all(s == UNSCORED for s in statuses):
        overall = UNSCORED
    elif FAIL in statuses:
        overall = FAIL
    elif MARGINAL in statuses or UNSCORED in statuses:
        overall = MARGINAL
    else:
        overall = PASS
    has_sd = bool(uncertainty) and mode == "calibrated"
    matrix = {}
    for r in results:
        if r.get("disparity_error_arcmin") is None:
            s = UNSCORED
        else:
            pt = [(r["jnd"], r["jnd"]), (r["misalignment_left_arcmin"],) * 2, (r["misalignment_right_arcmin"],) * 2]
            s = _judge(pt, [tolerance_jnd, tolerance_arcmin, tolerance_arcmin])
        matrix.setdefault(r["mode"], {})[float(r["depth_m"])] = s
    return {
        "mode": mode, "mode_reason": why, "overall": overall,
        "tolerance_arcmin": tolerance_arcmin, "tolerance_jnd": tolerance_jnd,
        "criterion": (f"each eye's misalignment ≤ {tolerance_arcmin:g} arcmin and the disparity error ≤ "
                      f"{tolerance_jnd:g} JND, at every depth; pass when the whole 95 % interval is within, fail when "
                      "it is all beyond, marginal otherwise"),
        "interval_source": ("95 % interval from the eye centres' sd alone (calibration.json rotation_center_sd_m, "
                            "each coordinate and eye independent) propagated to first order through the measured "
                            "display, folded around the scored value; the sign-off verdicts above carry the full "
                            "budget" if has_sd else
                            "no calibration uncertainty available: the interval is the measured value alone"),
        "scorer": (scored[0].get("scorer", "rendered") if scored else None),
        "depths": rows, "modes": matrix,
    }


def versus_signoff(scored_verdict: dict, verdicts: dict) -> list[str]:
    """Sentences where the scored point values (this verdict's depths) and the sign-off's wearer
    verdict (:func:`arcal.report.verdicts.wearer_verdict`) disagree at a depth, saying why."""
    wearer = {float(r["depth_m"]): r for r in (verdicts.get("wearer") or {}).get("records", [])}
    out = []
    for x in scored_verdict.get("depths", []):
        w = wearer.get(float(x["depth_m"]))
        if w is None or x["status"] == UNSCORED or x["status"] == w["status"]:
            continue
        lo, hi = w["disparity_error_ci95_arcmin"]
        out.append(f"at {x['depth_m']:g} m the scored values {x['status']} (disparity "
                   f"{x['disparity_error_arcmin']:.2f} arcmin, misalignment {x['misalignment_left_arcmin']:.2f} / "
                   f"{x['misalignment_right_arcmin']:.2f}) while the wearer's verdict is {w['status']} (predicted "
                   f"{w['disparity_error_arcmin']:.2f} [{lo:.2f}, {hi:.2f}] arcmin): the table is one draw of this "
                   "simulated world, scored against its truth; the verdict judges every truth the calibration allows "
                   "(its 95 % range), which a real station has in place of a truth")
    return out
