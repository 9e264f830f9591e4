"""``arcal demo`` (the main job on built-in defaults) and ``arcal score`` (any calibrated headset)."""

from __future__ import annotations

import argparse
import math
import time

from arcal.cli.common import emit, flag_length, flag_lengths, format_table, seed_type
from arcal.errors import InputError, reason_of
from arcal.modes import MODE_NAMES, SCORE_MODES
from arcal.units import parse_angle_rad, parse_time_s

__all__ = ["register"]


def _tracker_flags(p):
    p.add_argument("--tracker-noise", default="0.3deg", help="eye-tracker gaze noise, 1 sd per axis (default 0.3deg)")
    p.add_argument("--tracker-latency", default="0ms", help="eye-tracker latency, e.g. 20ms (default 0ms)")
    p.add_argument("--gaze-speed", default="0deg", help="gaze speed per second while the latency bites (default 0deg)")
    p.add_argument("--seed", type=seed_type, default=None,
                   help="seed of the simulation's random draws (default: demo 0; score: drawn from the capture, so "
                        "that scores of different captures do not share their noise)")
    p.add_argument("--tuning-noise", default=None,
                   help="sd of the user's fine-tuning residual at 2 m, an angle (default: the stereoacuity "
                        "threshold, 1 JND = 0.199arcmin; 0arcmin for a perfect tuner)")


def register(sub):
    d = sub.add_parser("demo", help="the station end to end, then the alignment report (built-in defaults)")
    d.add_argument("--out", default="arcal-report", help="report folder (default arcal-report)")
    d.add_argument("--headset", default="hololens1", help="headset profile: a name in data/headsets or a TOML path (default hololens1)")
    d.add_argument("--user", default="atypical", help="user profile: a name in data/users or a TOML path (default atypical)")
    d.add_argument("--force", action="store_true", help="replace an existing report folder")
    d.add_argument("--json", action="store_true", help="print the result as JSON")
    _tracker_flags(d)
    d.set_defaults(func=cmd_demo)

    s = sub.add_parser("score", help="alignment of overlays with physical targets: a calibration in simulation, "
                                     "or photos taken through a headset (--images)")
    s.add_argument("--calibration", help="calibration file (arcal calibrate spaam --out); scored in simulation")
    s.add_argument("--images", metavar="DIR",
                   help="an evaluation capture: photos through a real (or simulated) headset, display off and on, "
                        "with mrcal camera models and the target's pose (docs/scoring.md); replaces --calibration")
    s.add_argument("--write-photos", metavar="DIR",
                   help="with --calibration: also write the simulated photos of every mode and depth as an "
                        "evaluation capture (what --images reads)")
    s.add_argument("--capture", metavar="DIR",
                   help="with --calibration: the simulated station capture it was made from; scored against that "
                        "capture's own truth (its headset unit and user), and a calibration made from another "
                        "capture is refused")
    s.add_argument("--headset", default=None,
                   help="the headset the eye camera looks through (profile; default: the one calibration.json "
                        "records, else hololens1)")
    s.add_argument("--user", default=None,
                   help="the user whose eyes the eye camera stands in for (profile; default: the one "
                        "calibration.json records, else atypical)")
    s.add_argument("--scene", default="card", choices=("card",), help="target scene (default card)")
    s.add_argument("--depths", default="0.5,1,1.5,2m", help="target depths (default 0.5,1,1.5,2m)")
    s.add_argument("--modes", default=",".join(SCORE_MODES),
                   help=f"comma-separated rendering modes, from {', '.join(MODE_NAMES)} (default {','.join(SCORE_MODES)})")
    s.add_argument("--ipd-setting-error", default="0mm", help="error of the device's IPD setting (default 0mm)")
    s.add_argument("--analytic-only", action="store_true", help="skip rendering: the analytic scorer alone")
    s.add_argument("--display", metavar="D",
                   help="with --calibration: judge the unit's registration and tolerance with this display.json "
                        "instead of the calibration's (another unit's file must fail registration)")
    s.add_argument("--tolerance", default="2arcmin,1jnd",
                   help="sign-off tolerance: each eye's misalignment and the disparity error (default 2arcmin,1jnd)")
    s.add_argument("--unit-serial", default=None, help="the unit's serial number, recorded in report.json")
    s.add_argument("--out", help="report folder (required with --calibration)")
    s.add_argument("--force", action="store_true", help="replace an existing report folder")
    s.add_argument("--json", action="store_true", help="print the result as JSON")
    _tracker_flags(s)
    s.set_defaults(func=cmd_score)
    for p in (d, s):
        p.add_argument("--debug", action="store_true", help=argparse.SUPPRESS)
        p.add_argument("--pdf", action="store_true", help="also print the report to report.pdf (headless Chromium)")


def _pdf(args, *, check: bool = False):
    """--pdf: Chromium is looked for before the run (check=True); report.pdf is printed after it."""
    from pathlib import Path

    from arcal.report.pdf import find_chromium, html_to_pdf

    if not getattr(args, "pdf", False) or not args.out:
        return
    if check:
        if find_chromium() is None:
            raise InputError("needs Chromium (Debian: apt-get install chromium; make env installs it)", field="--pdf")
        return
    html_to_pdf(Path(args.out) / "report.html", Path(args.out) / "report.pdf")


def _written(out) -> list[str]:
    """What a command wrote into its output folder ``out`` (top level; folders with a slash), the
    PDF included, for the closing line."""
    from pathlib import Path

    from arcal.io import OUTPUT_MARKER

    d = Path(out)
    return sorted(p.name + ("/" if p.is_dir() else "") for p in d.iterdir()
                  if not p.name.startswith(".") and p.name != OUTPUT_MARKER)


def _flag_value(parse, text, flag):
    """``parse(text, name=flag)`` (an :mod:`arcal.units` parser), its refusal an InputError naming ``flag``."""
    try:
        return parse(text, name=flag)
    except ValueError as exc:
        raise InputError(reason_of(exc, flag), field=flag) from None


def _tracker(args):
    from arcal.modes import TrackerSettings

    noise = _flag_value(parse_angle_rad, args.tracker_noise, "--tracker-noise")
    speed = _flag_value(parse_angle_rad, args.gaze_speed, "--gaze-speed")
    latency = _flag_value(parse_time_s, args.tracker_latency, "--tracker-latency")
    if not (0 <= latency < 1):
        raise InputError(f"{args.tracker_latency!r} is not a latency between 0 and 1 s (e.g. 20ms)", field="--tracker-latency")
    if not (0 <= noise < math.radians(10)):
        raise InputError("must be between 0 and 10 deg", field="--tracker-noise")
    if not (0 <= speed < math.radians(1000)):
        raise InputError("must be between 0 and 1000 deg", field="--gaze-speed")
    return TrackerSettings(noise, latency, speed)


def _tuning_noise(args):
    from arcal.modes import TUNING_NOISE_ARCMIN

    if args.tuning_noise is None:
        return TUNING_NOISE_ARCMIN
    v = _flag_value(parse_angle_rad, args.tuning_noise, "--tuning-noise")
    arcmin = math.degrees(v) * 60
    if not (0 <= arcmin <= 10):
        raise InputError(f"{arcmin:g} arcmin is implausible (0 to 10 arcmin)", field="--tuning-noise")
    return arcmin


def _print_results(report) -> str:
    rows = [[r["mode"], r["depth_m"], r["misalignment_left_arcmin"], r["misalignment_right_arcmin"],
             r["disparity_error_arcmin"], r["jnd"], r["depth_error_mm"], r.get("scorer_disagreement_px")]
            for r in report["results"]]
    return format_table(rows, ["mode", "depth (m)", "mis. L (arcmin)", "mis. R (arcmin)", "|disparity| (arcmin)",
                               "JND", "|depth err| (mm)", "scorers differ (px)"])


def cmd_demo(args) -> int:
    from arcal.pipeline.demo import run_demo
    from arcal.profiles import load_headset, load_user

    headset, user = load_headset(args.headset), load_user(args.user)
    _pdf(args, check=True)
    t0 = time.perf_counter()
    report = run_demo(args.out, headset=headset, user=user, seed=0 if args.seed is None else args.seed, force=args.force, tracker=_tracker(args),
                      tuning_noise_arcmin=_tuning_noise(args))
    _pdf(args)
    dt = time.perf_counter() - t0
    st = report["station"]
    text = (f"station: display distance {st['display_distance_m']:.4f} m (true {st['display_distance_true_m'][0]:.4f} / "
            f"{st['display_distance_true_m'][1]:.4f}), IPD {st['ipd_mm']:.2f} mm (true {st['ipd_true_mm']:.2f}), "
            f"SPAAM model {st['spaam_models']['left']}\n" + _print_results(report) + _verdicts_text(report) +
            f"\n{report['summary']}\nwrote {args.out}/: {', '.join(_written(args.out))} in {dt:.1f} s")
    return emit({"out": args.out, "seconds": dt, "wrote": _written(args.out), **report}, args, text)


def _field_table(report) -> str:
    """The field and eyebox rows (arcal.pipeline.field_scoring) as a table, or nothing."""
    rows = report.get("field_eyebox") or []
    if not rows:
        return ""
    f = rows[0]
    body = [[r["mode"], r["correction"], *(("-" if r[k] is None else f"{r[k]:.2f}")
                                          for k in ("median_arcmin", "p95_arcmin", "max_arcmin")),
             f"{r['n_scored']}/{r['n_targets']}"] for r in rows]
    return (f"\n\nmonocular misalignment over the field ({f['grid'][0]} x {f['grid'][1]} targets per eye and depth) and "
            f"the eyebox (3 x 3 across +-{f['eyebox_mm']:g} mm, the eye points moved with the eye; no tracker noise):\n"
            + format_table(body, ["mode", "correction", "median (arcmin)", "p95", "max", "scored"]))


def cmd_score(args) -> int:
    from arcal.pipeline.demo import run_score, run_score_photos

    if args.capture and not args.calibration:
        raise InputError("goes with --calibration (the calibration made from that capture)", field="--capture")
    if bool(args.images) == bool(args.calibration):
        raise InputError("give either --calibration FILE (scored in simulation) or --images DIR (photos)",
                         field="--calibration")
    if args.images:
        if args.write_photos:
            raise InputError("goes with --calibration, not --images", field="--write-photos")
        t0 = time.perf_counter()
        report = run_score_photos(args.images, args.out, force=args.force)
        dt = time.perf_counter() - t0
        text = _print_results(report) + f"\nscored {len(report['results'])} views from {args.images} in {dt:.1f} s"
        wrote = _written(args.out) if args.out else []
        if args.out:
            text += f"; wrote {args.out}/: {', '.join(wrote)}"
        return emit({"out": args.out, "seconds": dt, "wrote": wrote, **report}, args, text)
    if not args.out:
        raise InputError("is required with --calibration (the report folder)", field="--out")

    headset, user, notes = _score_world(args)
    depths = flag_lengths("--depths")(args.depths)
    if any(not (0.1 <= d <= 20) for d in depths):
        raise InputError("depths must lie between 0.1 m and 20 m", field="--depths")
    modes = [m.strip() for m in args.modes.split(",") if m.strip()]
    bad = [m for m in modes if m not in MODE_NAMES]
    if bad or not modes:
        raise InputError(f"unknown mode {bad[0] if bad else ''!r}; choose from {', '.join(MODE_NAMES)}", field="--modes")
    err = flag_length("--ipd-setting-error")(args.ipd_setting_error)
    if abs(err) > 0.01:
        raise InputError(f"{err * 1e3:g} mm is implausible (at most 10 mm)", field="--ipd-setting-error")
    from arcal.pipeline.verdicts import capture_seed
    from arcal.report.verdicts import parse_tolerance

    tol_arcmin, tol_jnd = parse_tolerance(args.tolerance)
    if args.display and not args.capture:
        raise InputError("goes with --capture (the unit's registration is scored in its capture's world)",
                         field="--display")
    if args.seed is not None and args.seed < 0:
        raise InputError("must be a whole number >= 0", field="--seed")
    seed = args.seed if args.seed is not None else capture_seed(args.capture, args.calibration)
    _pdf(args, check=True)
    t0 = time.perf_counter()
    report = run_score(args.out, calibration_path=args.calibration, headset=headset, user=user, modes=modes,
                       depths_m=depths, tracker=_tracker(args), ipd_setting_m=user.ipd_setting_m + err, seed=seed,
                       rendered=not args.analytic_only, force=args.force, photos_out=args.write_photos,
                       tuning_noise_arcmin=_tuning_noise(args), capture=args.capture, notes=notes,
                       display_path=args.display, tolerance=(tol_arcmin, tol_jnd), unit_serial=args.unit_serial)
    _pdf(args)
    dt = time.perf_counter() - t0
    text = _print_results(report) + _field_table(report) + _verdicts_text(report)
    text += f"\n{report['summary']}\nwrote {args.out}/: {', '.join(_written(args.out))} in {dt:.1f} s"
    return emit({"out": args.out, "seconds": dt, "wrote": _written(args.out), **report}, args, text)


def _verdicts_text(report) -> str:
    """The unit's and the wearer's verdicts (report.json ``verdicts``), a few lines each."""
    v = report.get("verdicts")
    if not v:
        return ""
    u, w = v["unit"], v["wearer"]
    t = u["tolerance"]
    lines = [f"\nunit {report.get('unit_serial') or ''}".rstrip() + ":",
             f"  within tolerance: {t['verdict'].upper()}"
             + (f" (out: {', '.join(t['out_of_tolerance'])})" if t.get("out_of_tolerance") else "")
             + (f" -- {t['reason']}" if t.get("reason") else "")]
    if t.get("joint"):
        j = t["joint"]
        lines[-1] += f"; joint chi-square {j['statistic']:.1f} on {j['dof']} (limit {j['threshold']:.1f})"
    r = u["registration"]
    lines.append(f"  registration: {r['verdict'].upper()}" + (f" -- {r['reason']}" if r.get("reason") else ""))
    for rec in r.get("records", []):
        lo, hi = rec["misalignment_ci95_arcmin"]
        lines.append(f"    {rec['depth_m']:g} m: {rec['misalignment_arcmin']:.2f} arcmin [{lo:.2f}, {hi:.2f}] "
                     f"({rec['n_targets']} targets, {rec['n_positions']} positions) {rec['status']}")
    lines.append(f"wearer: {w['verdict'].upper()}" + (f" -- {w['reason']}" if w.get("reason") else ""))
    for rec in w.get("records", []):
        lo, hi = rec["disparity_error_ci95_arcmin"]
        lines.append(f"    {rec['depth_m']:g} m: disparity {rec['disparity_error_arcmin']:.2f} arcmin [{lo:.2f}, {hi:.2f}], "
                     f"misalignment L {rec['misalignment_left_arcmin']:.2f} R {rec['misalignment_right_arcmin']:.2f} "
                     f"arcmin {rec['status']}")
    for what, x in (("unit tolerance", t), ("registration", r), ("wearer", w)):
        if x.get("redo"):
            lines.append(f"  {what}: {x['redo']}")
    return "\n".join(lines)


def _score_world(args):
    """The headset unit and user that ``arcal score --calibration`` scores against, and notes on
    where they came from: ``--capture``'s truth; else the profiles calibration.json records (a flag
    naming another is refused); else the flags or the defaults (said in a note)."""
    from arcal.calfile import read_json
    from arcal.profiles import load_headset, load_user

    if args.capture:
        if args.headset or args.user:
            raise InputError("the capture's truth decides the headset unit and the user: drop --headset/--user",
                             field="--capture")
        from simulation.truth import check_calibration_from_capture, load_capture_truth

        raw = read_json(args.calibration, kind="calibration", field="--calibration")
        check_calibration_from_capture(raw, args.capture, source=str(args.calibration))
        headset, user, _ = load_capture_truth(args.capture)
        return headset, user, [f"scored against the truth of capture {args.capture} (unit {headset.name}, "
                               f"user {user.name})"]
    rec = read_json(args.calibration, kind="calibration", field="--calibration").get("profiles") or {}
    notes = []
    picked = {}
    for kind, flag, default, loader in (("headset", args.headset, "hololens1", load_headset),
                                        ("user", args.user, "atypical", load_user)):
        name, source = rec.get(kind) or "", rec.get(f"{kind}_source") or ""
        if kind == "headset" and rec.get("unit_drawn"):
            if flag:
                raise InputError(f"the calibration was made on a drawn unit ({name}); score it against that "
                                 "unit with --capture DIR, not another headset", source=str(args.calibration),
                                 field="profiles.headset")
            raise InputError(f"was made on a drawn unit ({name}): give the capture it came from (--capture DIR)",
                             source=str(args.calibration), field="profiles.headset")
        if flag:
            prof = loader(flag)
            if name and prof.name != name:
                raise InputError(f"the calibration was made with {kind} {name!r}, not {prof.name!r} (drop "
                                 f"--{kind} to use it)", source=str(args.calibration), field=f"profiles.{kind}")
        elif name:
            from pathlib import Path

            prof = loader(source if source and Path(source).is_file() else name)
            notes.append(f"{kind} {prof.name}: the one calibration.json records")
        else:
            prof = loader(default)
            notes.append(f"calibration.json records no {kind}: scored against {prof.name} (the default; "
                         f"--{kind} to choose)")
        picked[kind] = prof
    return picked["headset"], picked["user"], notes



