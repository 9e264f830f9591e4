"""``arcal gaze``: gaze in motion. Simulate traces, replay the gaze-contingent loop with a late,
noisy eye tracker, and sweep latency x tracker rate x strategy against the static eye model."""

from __future__ import annotations

import argparse
import math
import re
import time

import numpy as np

from arcal.cli.common import emit, format_table, seed_type
from arcal.errors import ArcalValueError, InputError, UnitError
from arcal.units import parse_angle_rad, parse_frequency_hz, parse_time_s, split_quantities

__all__ = ["register", "parse_latency_grid_s", "parse_rates_hz"]


def register(sub):
    g = sub.add_parser("gaze", help="gaze in motion: traces, tracker latency and prediction, the sweep")
    gsub = g.add_subparsers(dest="what", metavar="WHAT", parser_class=type(g))
    gsub.required = True

    s = gsub.add_parser("simulate", help="a synthetic gaze trace (fixations, saccades, pursuit, vergence, blinks)")
    s.add_argument("--duration", default="10s", help="trace length with a unit (default 10s)")
    s.add_argument("--rate", default="1000Hz", help="sampling rate (default 1000Hz)")
    s.add_argument("--seed", type=seed_type, default=0, help="random seed (default 0)")
    s.add_argument("--depths", default="0.3,3m", help="nearest and farthest content depth (default 0.3,3m)")
    s.add_argument("--out", required=True, help="CSV to write: t_s,fx_m,fy_m,fz_m,event")
    s.add_argument("--force", action="store_true", help="overwrite an existing file")
    s.add_argument("--json", action="store_true", help="print a JSON summary on stdout")
    s.set_defaults(func=cmd_simulate)

    r = gsub.add_parser("replay", help="replay the gaze-contingent loop on a trace: vergence error per frame")
    _common_replay_flags(r)
    r.add_argument("--tracker-rate", default="120Hz", help="eye-tracker rate (default 120Hz)")
    r.add_argument("--latency", default="20ms", help="eye-tracker latency, sample to renderer (default 20ms)")
    r.add_argument("--strategy", default="hold", choices=("hold", "extrapolate", "filter", "saccade-aware"),
                   help="what the renderer does with the samples (default hold)")
    r.add_argument("--path", default="closed-form", choices=("closed-form", "gc-update"),
                   help="closed-form eye points and screen intersection (default), or the renderer's GC update matrices")
    r.add_argument("--frames-out", metavar="FILE", help="CSV per display frame: t_s,event,vergence_error_arcmin,jnd")
    r.add_argument("--force", action="store_true", help="overwrite an existing --frames-out file")
    r.set_defaults(func=cmd_replay)

    w = gsub.add_parser("sweep", help="mean JND against latency per strategy and tracker rate vs the static eye model")
    _common_replay_flags(w)
    w.add_argument("--latency", default="0..60ms:5ms", help="latencies: START..STOP:STEP or a list (default 0..60ms:5ms)")
    w.add_argument("--tracker-rate", default="30,60,120,240Hz", help="tracker rates (default 30,60,120,240Hz)")
    w.add_argument("--strategies", default="hold,extrapolate,filter,saccade-aware",
                   help="comma-separated strategies (default all four)")
    w.add_argument("--out", required=True, help="folder to write sweep.png and sweep.json into")
    w.add_argument("--force", action="store_true", help="replace an existing non-empty --out folder")
    w.set_defaults(func=cmd_sweep)

    for p in (s, r, w):
        p.add_argument("--debug", action="store_true", help=argparse.SUPPRESS)


def _common_replay_flags(p):
    p.add_argument("trace", metavar="TRACE.csv", help="gaze trace: t_s,fx_m,fy_m,fz_m[,event] or per-eye directions")
    p.add_argument("--headset", default="hololens1", help="headset profile, name or TOML path (default hololens1)")
    p.add_argument("--user", default="average", help="user profile, name or TOML path (default average)")
    p.add_argument("--display-rate", default="90Hz", help="display refresh rate (default 90Hz)")
    p.add_argument("--tracker-noise", default="0deg", help="tracker noise, SD per eye and angle (default 0deg)")
    p.add_argument("--seed", type=seed_type, default=0, help="seed of the tracker noise (default 0)")
    p.add_argument("--json", action="store_true", help="print the summary as JSON on stdout")


# -- flags ------------------------------------------------------------------------------------------


def _parse(parse, text, flag):
    try:
        return parse(text, name=flag)
    except UnitError as exc:
        raise InputError(str(exc).split(": ", 1)[-1], field=flag) from None


def _rate(text, flag, lo=0.1, hi=1e5):
    r = _parse(parse_frequency_hz, text, flag)
    if not (lo <= r <= hi):
        raise InputError(f"{r:g} Hz is implausible (expected {lo:g} Hz to {hi / 1e3:g} kHz)", field=flag)
    return r


def _latency(text, flag="--latency"):
    L = _parse(parse_time_s, text, flag)
    if not (0 <= L <= 10.0):
        raise InputError(f"{L * 1e3:g} ms is implausible (expected 0 to 10 s)", field=flag)
    return L


def parse_latency_grid_s(text: str, flag: str = "--latency") -> np.ndarray:
    """``0..60ms:5ms`` (start..stop:step, stop included) or ``0,10,20ms`` -> seconds."""
    s = str(text).strip()
    m = re.match(r"^(.+?)\.\.(.+?):(.+)$", s)
    if m:
        stop = _latency(m.group(2), flag)
        unit = re.search(r"(ms|s)$", m.group(2).strip())
        start_t = m.group(1).strip()
        if unit and not re.search(r"(ms|s)$", start_t):
            start_t += unit.group(1)
        start = _latency(start_t, flag)
        step = _latency(m.group(3), flag)
        if step <= 0:
            raise InputError("the step must be > 0", field=flag)
        if stop <= start:
            raise InputError("the stop must exceed the start", field=flag)
        n = int(math.floor((stop - start) / step + 1e-9)) + 1
        if n > 1000:
            raise InputError(f"{n} latencies; at most 1000", field=flag)
        return start + step * np.arange(n)
    vals = np.array([_latency(p, flag) for p in split_quantities(s, name=flag)])
    if len(vals) < 2 or np.any(np.diff(vals) <= 0):
        raise InputError("need at least two increasing latencies", field=flag)
    return vals


def parse_rates_hz(text: str, flag: str = "--tracker-rate") -> list[float]:
    """``30,60,120,240Hz`` (one unit at the end applies to all) -> hertz."""
    rates = [_rate(p, flag) for p in split_quantities(str(text), name=flag)]
    if len(set(rates)) != len(rates):
        raise InputError("repeated rate", field=flag)
    return rates


def _noise(text):
    n = _parse(parse_angle_rad, text, "--tracker-noise")
    if not (0 <= n <= math.radians(10)):
        raise InputError(f"{math.degrees(n):g} deg is implausible (expected 0 to 10 deg)", field="--tracker-noise")
    return n


def _setup(args):
    from arcal.gaze.replay import prepare_trace
    from arcal.gaze.trace import read_trace
    from arcal.profiles import load_headset, load_user

    headset, user = load_headset(args.headset), load_user(args.user)
    viewer, display = user.viewer(), headset.true_display()
    trace = read_trace(args.trace, viewer=viewer)
    return headset, user, display, prepare_trace(trace, viewer)


# -- commands ----------------------------------------------------------------------------------------


def cmd_simulate(args) -> int:
    from arcal.gaze.trace import ALL_EVENTS, simulate_trace, write_trace
    from arcal.io import check_can_write
    from arcal.units import parse_length_m

    check_can_write(args.out, force=args.force)
    duration = _parse(parse_time_s, args.duration, "--duration")
    if not (0 < duration <= 4 * 3600):
        raise InputError(f"{duration:g} s is implausible (expected up to 4 hours)", field="--duration")
    rate = _rate(args.rate, "--rate", 1.0, 1e4)
    parts = split_quantities(args.depths, name="--depths")
    if len(parts) != 2:
        raise InputError("expected two depths, near,far (e.g. 0.3,3m)", field="--depths")
    near, far = (_parse(parse_length_m, p, "--depths") for p in parts)
    if not (0.1 <= near < far <= 100):
        raise InputError("need 0.1 m <= near < far <= 100 m", field="--depths")
    if duration * rate > 2e7:
        raise InputError(f"{duration * rate:.3g} samples; at most 2e7", field="--duration")
    try:
        trace = simulate_trace(duration, rate, seed=args.seed, depth_range_m=(near, far))
    except ArcalValueError as exc:
        raise InputError(str(exc), field="--duration") from None
    write_trace(args.out, trace, force=args.force)
    counts = np.bincount(trace.event_code, minlength=len(ALL_EVENTS))
    share = {e: float(counts[k] / len(trace)) for k, e in sorted(enumerate(ALL_EVENTS), key=lambda ke: ke[1])
             if counts[k]}  # by label, as np.unique of the labels
    out = {"out": args.out, "n_samples": len(trace), "duration_s": trace.duration_s, "rate_hz": rate, "seed": args.seed,
           "share_by_event": share, "depth_range_m": [near, far]}
    text = (f"wrote {args.out}: {len(trace)} samples at {rate:g} Hz ("
            + ", ".join(f"{e} {100 * v:.0f}%" for e, v in share.items()) + ")")
    return emit(out, args, text)


def _frames_csv(res):
    """The frames as CSV bytes (a pyarrow buffer): ``t_s,event,vergence_error_arcmin,jnd``, floats
    in the shortest digits that read back exactly (Arrow's formatter), error and JND empty for
    frames without gaze."""
    import pyarrow as pa
    import pyarrow.csv as pacsv

    from arcal.gaze.trace import ALL_EVENTS

    gap = ~np.isfinite(res.error_arcmin)
    mask = gap if gap.any() else None
    table = pa.table({"t_s": pa.array(res.t_s, pa.float64()),
                      "event": pa.DictionaryArray.from_arrays(pa.array(res.event_code, pa.int8()),
                                                              pa.array(ALL_EVENTS, pa.string())),
                      "vergence_error_arcmin": pa.array(res.error_arcmin, pa.float64(), mask=mask),
                      "jnd": pa.array(res.jnd, pa.float64(), mask=mask)})
    out = pa.BufferOutputStream()
    out.write(b"t_s,event,vergence_error_arcmin,jnd\n")
    pacsv.write_csv(table, out, pacsv.WriteOptions(include_header=False, quoting_style="none", batch_size=1 << 16))
    return out.getvalue()


def _event_rows(sm):
    rows = []
    st = sm["vs_static"]
    for ev, s in sm["by_event"].items():
        t = st["by_event"].get(ev, {})
        rows.append([ev, s["n_frames"], s["mean_jnd"], s["p95_jnd"], s["share_over_1jnd"], t.get("mean_jnd"), t.get("p95_jnd")])
    rows.append(["all", sm["n_frames"], sm["mean_jnd"], sm["p95_jnd"], sm["share_over_1jnd"], st["mean_jnd"], st["p95_jnd"]])
    rows.append(["outside saccades", sm["outside_saccades"]["n_frames"], sm["outside_saccades"]["mean_jnd"],
                 sm["outside_saccades"]["p95_jnd"], sm["outside_saccades"]["share_over_1jnd"],
                 st["outside_saccades"]["mean_jnd"], st["outside_saccades"]["p95_jnd"]])
    return rows


#: the longest pause between two samples a replay holds through (a longer one is two recordings)
MAX_SAMPLE_GAP_S = 10.0


def _check_trace_times(trace, latency_s: float, source) -> None:
    """Refuse a trace whose times the replay cannot mean: a latency as long as the trace (every
    frame would show the first sample), a pause between samples over :data:`MAX_SAMPLE_GAP_S`
    (the replay would hold one sample through it)."""
    t = np.asarray(trace.t_s, float)
    span = float(t[-1] - t[0]) if len(t) else 0.0
    if latency_s >= span:
        raise InputError(f"a latency of {latency_s:g} s is not shorter than the trace ({span:g} s): every frame would "
                         "show its first sample", field="--latency")
    if len(t) > 1:
        d = np.diff(t)
        k = int(np.argmax(d))
        if d[k] > MAX_SAMPLE_GAP_S:
            raise InputError(f"rows {k + 2} and {k + 3} are {d[k]:g} s apart (at t = {t[k]:g} s): a pause over "
                             f"{MAX_SAMPLE_GAP_S:g} s is two recordings; split the trace there", source=str(source),
                             field="t_s")


def cmd_replay(args) -> int:
    from arcal.gaze.replay import replay
    from arcal.io import atomic_write_bytes, check_can_write

    if args.frames_out:
        check_can_write(args.frames_out, force=args.force, flag="--frames-out")
    display_rate = _rate(args.display_rate, "--display-rate")
    tracker_rate = _rate(args.tracker_rate, "--tracker-rate")
    latency = _latency(args.latency)
    noise = _noise(args.tracker_noise)
    headset, user, display, prepared = _setup(args)
    _check_trace_times(prepared.trace, latency, args.trace)
    if args.strategy in ("filter", "saccade-aware"):
        import scipy.linalg  # noqa: F401  (imported before the clock starts: the filter uses them)
        import scipy.signal  # noqa: F401

    t0 = time.process_time()
    res = replay(prepared, display, display_rate_hz=display_rate, tracker_rate_hz=tracker_rate, latency_s=latency,
                 tracker_noise_rad=noise, strategy=args.strategy, seed=args.seed, path=args.path)
    sm = res.summary()
    compute_s = time.process_time() - t0
    if args.frames_out:
        atomic_write_bytes(args.frames_out, memoryview(_frames_csv(res)), force=args.force)
    out = {"mean_jnd": sm["mean_jnd"], "p95_jnd": sm["p95_jnd"], "share_over_1jnd": sm["share_over_1jnd"],
           "mean_abs_error_arcmin": sm["mean_abs_error_arcmin"], "max_abs_error_arcmin": sm["max_abs_error_arcmin"],
           "n_frames": sm["n_frames"], "n_frames_without_gaze": sm["n_frames_without_gaze"],
           "by_event": sm["by_event"], "outside_saccades": sm["outside_saccades"], "vs_static": sm["vs_static"],
           "n_frames_held_in_saccades": sm["n_frames_held_in_saccades"],
           "params": {**sm["params"], "headset": headset.name, "user": user.name, "trace": args.trace},
           "compute_s": compute_s}
    if args.frames_out:
        out["frames_out"] = args.frames_out
    text = format_table(_event_rows(sm), ["event", "frames", "mean JND", "p95 JND", "share > 1 JND",
                                          "static mean JND", "static p95 JND"])
    text += (f"\n{args.strategy}, tracker {tracker_rate:g} Hz, latency {latency * 1e3:g} ms, noise "
             f"{math.degrees(noise):g} deg, display {display_rate:g} Hz ({headset.name}, user {user.name}); "
             f"{sm['n_frames']} frames in {compute_s:.3g} s of compute")
    if args.frames_out:
        text += f"\nwrote {args.frames_out}"
    return emit(out, args, text)


def cmd_sweep(args) -> int:
    from arcal.gaze.sweep import sweep, sweep_figure
    from arcal.io import atomic_output_dir, to_jsonable
    from arcal.progress import progress, progress_done

    import json

    lat = parse_latency_grid_s(args.latency)
    rates = parse_rates_hz(args.tracker_rate)
    strategies = [s.strip() for s in args.strategies.split(",") if s.strip()]
    known = ("hold", "extrapolate", "filter", "saccade-aware")
    for s in strategies:
        if s not in known:
            raise InputError(f"unknown strategy {s!r}; choose from {', '.join(known)}", field="--strategies")
    display_rate = _rate(args.display_rate, "--display-rate")
    noise = _noise(args.tracker_noise)
    with atomic_output_dir(args.out, force=args.force) as tmp:
        headset, user, display, prepared = _setup(args)
        _check_trace_times(prepared.trace, float(np.max(lat)), args.trace)
        t0 = time.perf_counter()
        res = sweep(prepared, display, latencies_s=lat, tracker_rates_hz=rates, strategies=strategies,
                    display_rate_hz=display_rate, tracker_noise_rad=noise, seed=args.seed, progress=progress)
        progress_done()
        res["params"].update({"headset": headset.name, "user": user.name, "trace": args.trace})
        res["seconds"] = time.perf_counter() - t0
        from arcal.figures import figure_png

        fig = sweep_figure(res, title=f"{headset.name}, user {user.name}: gaze-contingent vs static eye model "
                                      f"(display {display_rate:g} Hz, noise {math.degrees(noise):g} deg; dotted: outside saccades)")
        (tmp / "sweep.png").write_bytes(figure_png(fig, dpi=110, tight=False))
        (tmp / "sweep.json").write_text(json.dumps(to_jsonable(res), indent=1, allow_nan=False) + "\n")
    res["out"] = args.out
    st = res["static"]
    rows = []
    for c in res["crossings"]:
        rows.append([c["strategy"], f"{c['tracker_rate_hz']:g}",
                     "-" if c["crossing_latency_ms"] is None else f"{c['crossing_latency_ms']:.1f}", c["crossing_status"],
                     "-" if c["crossing_latency_outside_saccades_ms"] is None else f"{c['crossing_latency_outside_saccades_ms']:.1f}"])
    text = format_table(rows, ["strategy", "tracker (Hz)", "crossing latency (ms)", "status", "outside saccades (ms)"])
    text += (f"\nstatic eye model: mean {st['mean_jnd']:.3g} JND (outside saccades {st['mean_jnd_outside_saccades']:.3g})"
             f"; {len(res['records'])} replays in {res['seconds']:.1f} s; wrote {args.out}/sweep.png, sweep.json")
    return emit(res, args, text)
