"""Held-out and cross-session evaluation of SPAAM calibrations.

Errors are per alignment: the length of the 2-D pixel error between where the calibration puts an
aligned point and where the user aligned it (OpenCV pixels); ``rms_px`` is the root mean square of
those lengths, as everywhere in arcal.

- :func:`held_out` scores a calibration file's eyes on alignments it never saw.
- :func:`cross_session` trains a model on each session and predicts every other one (re-wearing
  the headset is what a user does): records ``{train, test, rms_px}``, train != test.
- :func:`select_cross_session` chooses a model by its median cross-session error, and
  :func:`cross_session_selected` evaluates that choice honestly: for each test session the model is
  chosen on the other sessions only.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from arcal.display import VirtualScreen
from arcal.errors import ArcalValueError, DegenerateError
from arcal.eye import EyeModel
from calibration.spaam import MODELS, Alignments, SpaamFit, fit_auto, fit_model, model_names, predict_px, spaam_model

__all__ = ["error_summary", "pixel_errors", "CalibratedEye", "held_out", "fit_sessions", "cross_session",
           "cross_summary", "select_cross_session", "cross_session_selected"]


def pixel_errors(pred_px, al: Alignments) -> np.ndarray:
    """Length of the 2-D error of each alignment (n,), pixels."""
    d = np.asarray(pred_px, float) - al.q_px
    return np.sqrt(np.sum(d * d, axis=1))


def error_summary(err_px) -> dict:
    """``rms_px``, ``median_px``, ``max_px``, ``n`` of per-alignment error lengths."""
    e = np.asarray(err_px, float)
    if e.size == 0:
        raise ArcalValueError("no alignments to score")
    return {"rms_px": float(np.sqrt(np.mean(e * e))), "median_px": float(np.median(e)), "max_px": float(e.max()),
            "n": int(e.size)}


@dataclass(frozen=True)
class CalibratedEye:
    """What a calibration file says about one eye, enough to predict its alignments.

    ``full`` and ``eye`` predict through the 3x4 ``P``; the gaze-contingent models through the
    centre of rotation ``C_m``, the eye model and the screen (N moves with each fixation)."""

    model: str
    P: np.ndarray
    C_m: np.ndarray | None = None
    eye_model: EyeModel | None = None
    screen: VirtualScreen | None = None
    eye: str = "left"

    def predict_px(self, al: Alignments) -> np.ndarray:
        if spaam_model(self.model).gaze_contingent:
            if self.screen is None or self.eye_model is None or self.C_m is None:
                raise ArcalValueError(f"a {self.model} calibration needs its screen, eye model and centre")
            fit = SpaamFit(self.model, self.P, self.C_m, 0.0, 0.0, 0, eye_model=self.eye_model, screen=self.screen,
                           eye=self.eye)
            return predict_px(fit, al)
        h = np.c_[al.X_m, np.ones(len(al))] @ np.asarray(self.P, float).T
        if np.any(h[:, 2] <= 0):
            i = int(np.nonzero(h[:, 2] <= 0)[0][0])
            raise DegenerateError(f"alignment {i + 1}'s point lies behind the calibrated eye")
        return h[:, :2] / h[:, 2:3]


def held_out(eyes: dict[str, CalibratedEye], data: dict[str, Alignments]) -> dict:
    """Per eye present in both: :func:`error_summary` of the calibration's predictions of ``data``."""
    out = {}
    for eye, al in data.items():
        if eye not in eyes:
            raise ArcalValueError(f"the calibration has no {eye} eye")
        out[eye] = error_summary(pixel_errors(eyes[eye].predict_px(al), al))
    return out


def fit_sessions(sessions: dict[str, Alignments], model: str, *, screen=None, eye: str = "left",
                 eye_model: EyeModel | None = None) -> tuple[dict, dict]:
    """One fit per session (no leave-one-out): ``({name: SpaamFit}, {name: why it failed})``.
    ``model="auto"``: the model :func:`~calibration.spaam.fit_auto` chooses on that session alone
    (leave-one-out selection)."""
    fits, failed = {}, {}
    for name, al in sessions.items():
        try:
            if model == "auto":
                fits[name] = fit_auto(al, screen=screen, eye=eye, model=eye_model)[0]
            else:
                fits[name] = fit_model(model, al, screen=screen, eye=eye, model=eye_model, loo=False)
        except DegenerateError as exc:
            failed[name] = str(exc)
    return fits, failed


def _pair_errors(fits: dict, sessions: dict) -> dict:
    """``{(train, test): per-alignment error lengths}`` for every fitted train session and every other test."""
    out = {}
    for i, f in fits.items():
        for j, al in sessions.items():
            if i != j:
                try:
                    out[(i, j)] = pixel_errors(predict_px(f, al), al)
                except DegenerateError:
                    out[(i, j)] = np.full(len(al), math.inf)
    return out


def cross_summary(records: list[dict]) -> dict:
    """Median and max over the records' ``rms_px`` (one value per train/test pair)."""
    v = np.array([r["rms_px"] for r in records], float)
    if v.size == 0:
        raise DegenerateError("no train/test pair could be evaluated")
    return {"median_px": float(np.median(v)), "max_px": float(v.max()), "n_pairs": int(v.size)}


def cross_session(sessions: dict[str, Alignments], model: str, *, screen=None, eye: str = "left",
                  eye_model: EyeModel | None = None) -> dict:
    """Train ``model`` on each session, test on every other: ``{"records": [{train, test, rms_px,
    median_px, max_px, n}], "median_px", "max_px", "n_pairs", "failed": {session: why}}``."""
    if len(sessions) < 2:
        raise ArcalValueError("cross-session evaluation needs at least two sessions")
    fits, failed = fit_sessions(sessions, model, screen=screen, eye=eye, eye_model=eye_model)
    errs = _pair_errors(fits, sessions)
    records = [{"train": i, "test": j, "model": fits[i].model, **error_summary(e)} for (i, j), e in errs.items()]
    if not records:
        raise DegenerateError(f"the {model} model could not be fitted to any session: "
                              + "; ".join(f"{k}: {v}" for k, v in failed.items()))
    return {"model": model, "records": records, **cross_summary(records), "failed": failed}


def _candidates(screen) -> list[str]:
    return list(model_names(display=screen is not None))


def _choose(medians: dict, n_params: dict) -> str:
    """Lowest median; more parameters must lower it by more than 2 % (as leave-one-out selection)."""
    order = sorted(medians, key=lambda k: (n_params[k], MODELS.index(k)))
    best = order[0]
    for k in order[1:]:
        same = n_params[k] == n_params[best]
        if medians[k] < (1.0 if same else 0.98) * medians[best]:
            best = k
    return best


_N_PARAMS = {m: spaam_model(m).n_params for m in MODELS}


def select_cross_session(sessions: dict[str, Alignments], *, screen=None, eye: str = "left",
                         eye_model: EyeModel | None = None, candidates=None):
    """Choose the model with the lowest median cross-session error. Returns ``(model, {model:
    summary or None}, reasons)``; ``reasons["compared"]`` names the models compared."""
    cands = list(candidates or _candidates(screen))
    results, reasons = {}, {}
    for m in cands:
        try:
            results[m] = cross_session(sessions, m, screen=screen, eye=eye, eye_model=eye_model)
        except DegenerateError as exc:
            reasons[m] = f"not compared: {exc}"
            results[m] = None
    ok = {m: r["median_px"] for m, r in results.items() if r is not None and math.isfinite(r["median_px"])}
    if not ok:
        raise DegenerateError("no model could be evaluated across sessions: " + "; ".join(reasons.values()))
    best = _choose(ok, _N_PARAMS)
    for m, v in ok.items():
        reasons[m] = (("chosen: " if m == best else "") + f"median cross-session RMS {v:.3f} px, worst "
                      f"{results[m]['max_px']:.3f} px over {results[m]['n_pairs']} train/test pairs")
    if screen is None:
        for m in model_names(needs_display=True):
            reasons[m] = "not compared: needs the display (--display: a display.json or a reference session)"
    listing = ", ".join(f"{m} {v:.3f} px" for m, v in sorted(ok.items(), key=lambda kv: kv[1]))
    reasons["compared"] = (f"compared {len(ok)} model{'s' if len(ok) > 1 else ''} by median cross-session RMS over "
                           f"{len(sessions)} sessions (train on one, test on another): {listing}; chose {best}")
    return best, results, reasons


def cross_session_selected(sessions: dict[str, Alignments], *, screen=None, eye: str = "left",
                           eye_model: EyeModel | None = None, candidates=None) -> dict:
    """Cross-session error of ``auto --select cross-session``, nested so that no test session takes
    part in choosing the model it is tested with: for each test session j, the model is the one
    with the lowest median error over the pairs among the other sessions, trained on each session
    i != j and tested on j. Needs at least three sessions. Records carry the ``model`` chosen."""
    if len(sessions) < 3:
        raise ArcalValueError("a nested cross-session evaluation of the selection needs at least three sessions")
    cands = list(candidates or _candidates(screen))
    pair = {}
    for m in cands:
        fits, _ = fit_sessions(sessions, m, screen=screen, eye=eye, eye_model=eye_model)
        pair[m] = _pair_errors(fits, sessions)
    records, chosen = [], {}
    for j in sessions:
        med = {}
        for m, e in pair.items():
            inner = [float(np.sqrt(np.mean(v * v))) for (a, b), v in e.items() if a != j and b != j]
            if inner and all(math.isfinite(v) for v in inner):
                med[m] = float(np.median(inner))
        if not med:
            raise DegenerateError(f"no model can be chosen without session {j}")
        m = _choose(med, _N_PARAMS)
        chosen[j] = m
        for (i, jj), e in pair[m].items():
            if jj == j:
                records.append({"train": i, "test": j, "model": m, **error_summary(e)})
    return {"model": "auto", "select": "cross-session", "chosen_per_test": chosen, "records": records,
            **cross_summary(records)}

