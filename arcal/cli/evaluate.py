"""``arcal evaluate spaam``: a calibration's error on alignments it never saw, and cross-session errors.

    arcal evaluate spaam --calibration cal.json DATA [DATA ...] [--format itoh] [--json]
    arcal evaluate spaam --cross S1 S2 ... --model M [--display D] [--format itoh] [--json]

Errors are per alignment, the length of the 2-D pixel error (``rms_px``, ``median_px``, ``max_px``).
"""

from __future__ import annotations

import argparse
import math

import numpy as np

from arcal.cli.common import emit, format_table
from arcal.errors import ArcalValueError, DegenerateError, InputError
from arcal.io import atomic_write_json, check_can_write, to_jsonable

__all__ = ["register"]


def register(sub):
    from arcal.cli.calibrate import SPAAM_MODEL_CHOICES, add_spaam_input_flags

    e = sub.add_parser("evaluate", help="held-out and cross-session errors of SPAAM calibrations")
    esub = e.add_subparsers(dest="what", metavar="WHAT", parser_class=type(e))
    esub.required = True
    s = esub.add_parser(
        "spaam", help="a calibration on alignments it never saw, or train-on-one/test-on-another across sessions",
        description="With --calibration: per eye, the error of the calibration's prediction of each alignment of "
                    "DATA (which it must not have been fitted to). With --cross: fit --model to each session and "
                    "predict every other session (re-wearing the headset). Errors are per alignment, the length of "
                    "the 2-D pixel error.")
    s.add_argument("data", nargs="*", help="with --calibration: alignments the calibration never saw (several pooled)")
    s.add_argument("--calibration", help="calibration.json to evaluate (arcal calibrate spaam --out)")
    s.add_argument("--cross", nargs="+", metavar="SESSION",
                   help="two or more sessions: train on each, test on every other")
    s.add_argument("--model", choices=SPAAM_MODEL_CHOICES,
                   help="with --cross: the model to train (auto: chosen by --select; with cross-session selection "
                        "the model for each test session is chosen on the other sessions only)")
    s.add_argument("--select", default="cross-session", choices=("loo", "cross-session"),
                   help="with --cross --model auto: choose by leave-one-out on each training session, or by the "
                        "median cross-session error among the other sessions (default)")
    add_spaam_input_flags(s)
    s.add_argument("--out", help="also write the JSON result to this file")
    s.add_argument("--force", action="store_true", help="overwrite an existing --out")
    s.add_argument("--json", action="store_true", help="print the result as JSON on stdout")
    s.add_argument("--debug", action="store_true", help=argparse.SUPPRESS)
    s.set_defaults(func=cmd_evaluate_spaam)


def cmd_evaluate_spaam(args) -> int:
    if bool(args.calibration) == bool(args.cross):
        raise InputError("give either --calibration CAL DATA or --cross SESSION SESSION ...", field="--calibration")
    if args.out:
        check_can_write(args.out, force=args.force)
    out, text = (_held_out(args) if args.calibration else _cross(args))
    if args.out:
        atomic_write_json(args.out, to_jsonable(out), force=args.force)
        text += f"\nwrote {args.out}"
    return emit(out, args, text)


# -- a calibration on held-out alignments -----------------------------------------------------------


def _calibration(path):
    """The calibration file through :func:`arcal.calfile.load_calibration`; a one-eye file (the Itoh
    dataset has one eye) is read with the same reader's type and version checks."""
    from arcal.calfile import load_calibration, read_json

    try:
        cal = load_calibration(path)
        return cal["raw"], cal["display"], list(cal.get("warnings", []))
    except InputError as exc:
        if exc.field != "eyes":
            raise
        raw = read_json(path, kind="calibration", field="--calibration")
        eyes = raw.get("eyes")
        if not isinstance(eyes, dict) or not any(isinstance(eyes.get(e), dict) for e in ("left", "right")):
            raise
        return raw, None, []


def _mat(d, key, shape, src, field):
    try:
        a = np.asarray(d[key], float)
    except KeyError:
        raise InputError("missing", source=src, field=field) from None
    except (TypeError, ValueError):
        raise InputError("not numeric", source=src, field=field) from None
    if a.shape != shape or not np.all(np.isfinite(a)):
        raise InputError(f"must be finite with shape {shape}", source=src, field=field)
    return a


def _calibrated_eyes(raw, display, src):
    from dataclasses import replace

    from arcal.calfile import screen_from_dict
    from arcal.eye import EyeModel
    from calibration.spaam_validation import CalibratedEye
    from calibration.spaam import spaam_model

    em = raw.get("eye_model") or {}
    try:
        nc = float(em.get("nc_mm", 7.29)) * 1e-3
        alpha = [math.radians(float(a)) for a in em.get("alpha_deg", [5.0, 3.0])]
    except (TypeError, ValueError):
        raise InputError("not numeric", source=src, field="eye_model") from None
    base = EyeModel(nc, alpha[0], alpha[1])
    out = {}
    for eye, d in raw["eyes"].items():
        if eye not in ("left", "right") or not isinstance(d, dict):
            continue
        model = d.get("model", "full")
        try:
            spec = spaam_model(model)
        except ArcalValueError:
            raise InputError(f"unknown SPAAM model {model!r}", source=src, field=f"eyes.{eye}.model") from None
        P = _mat(d, "P", (3, 4), src, f"eyes.{eye}.P")
        nm = float(np.linalg.norm(P[:, :3]))
        if not (nm > 0 and abs(np.linalg.det(P[:, :3])) > 1e-12 * nm ** 3):
            raise InputError("singular (the centre of projection at infinity)", source=src, field=f"eyes.{eye}.P")
        C = screen = m = None
        if spec.gaze_contingent:
            C = _mat(d, "eye_position_m", (3,), src, f"eyes.{eye}.eye_position_m")
            if isinstance(d.get("screen"), dict):
                screen = screen_from_dict(d["screen"], source=src, prefix=f"eyes.{eye}.screen.")
            elif display is not None:
                screen = display.screen(eye)
            else:
                raise InputError(f"a {model} calibration needs its display", source=src, field="display")
            m = base
            if spec.fits_nc:
                nc_eye = float(_mat(d, "nc_mm", (), src, f"eyes.{eye}.nc_mm")) * 1e-3
                if not (0 < nc_eye <= 0.02):
                    raise InputError("implausible nc", source=src, field=f"eyes.{eye}.nc_mm")
                m = replace(base, nc_m=nc_eye)
        out[eye] = CalibratedEye(model, P, C, m, screen, eye)
    return out


def _held_out(args):
    from arcal.calfile import provenance
    from arcal.cli.calibrate import load_spaam_inputs
    from calibration.spaam_validation import error_summary, pixel_errors

    if not args.data:
        raise InputError("give the alignments to evaluate on (DATA)", field="data")
    src = str(args.calibration)
    raw, display, notes = _calibration(args.calibration)
    rec = raw.get("alignments_input") if isinstance(raw.get("alignments_input"), dict) else {}
    fmt = args.format or rec.get("format") or "csv"
    rows_up = bool(rec.get("rows_up", False))
    if args.rows_up and not rows_up and "rows_up" in rec:
        raise InputError("the calibration was fitted to rows-down pixels (alignments_input.rows_up is false): drop "
                         "--rows-up", field="--rows-up")
    rows_up = rows_up or args.rows_up
    if fmt != (rec.get("format") or fmt):
        raise InputError(f"the calibration was fitted to {rec['format']} alignments, not {fmt}", field="--format")
    # alignments the calibration was fitted to are not held out
    recorded = raw.get("inputs") if isinstance(raw.get("inputs"), dict) else {}
    for p in args.data:
        h = provenance(data=p)["inputs"]["data"]["sha256"]
        for name, r in recorded.items():
            if isinstance(r, dict) and r.get("sha256") == h:
                raise InputError(f"the calibration's own input {name} (same sha256): held-out evaluation needs "
                                 "alignments the calibration never saw", source=str(p))
    eyes = _calibrated_eyes(raw, display, src)
    args.display = None  # the calibration carries its display
    inp = load_spaam_inputs(args, args.data, fmt=fmt, rows_up=rows_up)
    per_session, pooled = {}, {}
    for name, sets in inp.sessions.items():
        per_session[name] = {}
        for eye, al in sets.items():
            if eye not in eyes:
                raise InputError(f"has {eye}-eye alignments but the calibration has no {eye} eye",
                                 source=str(inp.paths[name]))
            try:
                e = pixel_errors(eyes[eye].predict_px(al), al)
            except (DegenerateError, ArcalValueError) as exc:
                raise InputError(f"{eye} eye: {exc}", source=str(inp.paths[name])) from None
            per_session[name][eye] = error_summary(e)
            pooled.setdefault(eye, []).append(e)
    out_eyes = {eye: {"model": eyes[eye].model, **error_summary(np.concatenate(v))} for eye, v in pooled.items()}
    out = {"calibration": src, "data": [str(p) for p in inp.paths.values()], "format": fmt, "rows_up": rows_up,
           "eyes": out_eyes, "warnings": notes}
    if len(per_session) > 1:
        out["sessions"] = per_session
    rows = [[eye, r["model"], r["n"], f"{r['rms_px']:.3f}", f"{r['median_px']:.3f}", f"{r['max_px']:.3f}"]
            for eye, r in out_eyes.items()]
    text = format_table(rows, ["eye", "model", "n", "RMS (px)", "median (px)", "max (px)"])
    text += (f"\n{args.calibration} on {', '.join(out['data'])}: held-out alignments; errors per alignment, the length "
             "of the 2-D pixel error")
    for w in notes:
        text += f"\nwarning: {w}"
    return out, text


# -- cross-session ----------------------------------------------------------------------------------


def _cross(args):
    from arcal.cli.calibrate import load_spaam_inputs
    from arcal.cli.common import eye_model_from_flags
    from calibration.spaam_validation import cross_session, cross_session_selected

    if args.data:
        raise InputError("with --cross every session goes after --cross", field="data")
    if not args.model:
        raise InputError("say which model to train: --model full, eye, gc-eye, gc-eye-nc or auto", field="--model")
    if len(args.cross) < 2:
        raise InputError("needs at least two sessions", field="--cross")
    model = eye_model_from_flags(args.nc, args.alpha)
    inp = load_spaam_inputs(args, args.cross)
    from calibration.spaam import spaam_model

    if args.model != "auto" and spaam_model(args.model).needs_display and not inp.screens:
        raise InputError(f"the {args.model} model needs the display: a display.json or a reference session",
                         field="--display")
    eyes = sorted({e for s in inp.sessions.values() for e in s})
    res = {}
    for eye in eyes:
        per = {n: s[eye] for n, s in inp.sessions.items() if eye in s}
        screen = inp.screens.get(eye)
        try:
            if args.model == "auto" and args.select == "cross-session":
                if len(per) < 3:
                    raise InputError("a cross-session evaluation of cross-session selection needs three or more "
                                     "sessions", field="--cross")
                res[eye] = cross_session_selected(per, screen=screen, eye=eye, eye_model=model)
            else:
                res[eye] = cross_session(per, args.model, screen=screen, eye=eye, eye_model=model)
        except (DegenerateError, ArcalValueError) as exc:
            raise InputError(f"{eye} eye: {exc}", field="--cross") from None
    one = res[eyes[0]]
    out = {"model": args.model, "select": args.select if args.model == "auto" else None,
           "sessions": list(inp.sessions), "display_source": inp.display_source}
    if len(eyes) == 1:
        out.update({k: v for k, v in one.items() if k not in ("model",)})
        out["eye"] = eyes[0]
    else:
        out["eyes"] = {e: {k: v for k, v in r.items() if k != "model"} for e, r in res.items()}
        out["records"] = [{"eye": e, **r} for e, rr in res.items() for r in rr["records"]]
        allv = [r["rms_px"] for r in out["records"]]
        out.update({"median_px": float(np.median(allv)), "max_px": float(np.max(allv)), "n_pairs": len(allv)})
    text = ""
    for eye, r in res.items():
        names = list(inp.sessions)
        cell = {(x["train"], x["test"]): x for x in r["records"]}
        rows = [[f"train {i}"] + [("-" if (i, j) not in cell else f"{cell[(i, j)]['rms_px']:.2f}") for j in names]
                for i in names]
        text += (f"{eye} eye, model {args.model}: RMS (px) of a fit to one session (row) on another (column)\n"
                 + format_table(rows, [""] + [f"test {j}" for j in names]))
        text += f"\nmedian {r['median_px']:.3f} px, worst {r['max_px']:.3f} px over {r['n_pairs']} pairs"
        if r.get("chosen_per_test"):
            text += "; models chosen per test session: " + ", ".join(f"{k} {v}" for k, v in r["chosen_per_test"].items())
        for k, v in (r.get("failed") or {}).items():
            text += f"\nnot trained on {k}: {v}"
        text += "\n"
    return out, text.rstrip("\n")


