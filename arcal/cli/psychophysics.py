"""``arcal noparallax`` (the Bingham experiment: fit, stimuli, plan, simulate) and ``arcal study``
(2AFC preference statistics)."""

from __future__ import annotations

import argparse
import csv
import io
import math

import numpy as np

from arcal.cli.common import emit, format_table, nc_from_flag, seed_type
from arcal.errors import InputError
from arcal.io import atomic_output_dir, atomic_write_bytes, atomic_write_text, check_can_write
from arcal.tabular import read_csv

__all__ = ["register"]


#: A 2AFC level with more trials than this is a unit mistake (psignifit fails far below 1e20).
MAX_TRIALS_PER_LEVEL = 1_000_000


def register(sub):
    p = sub.add_parser("noparallax", help="the no-parallax distance NC from the Bingham experiment")
    psub = p.add_subparsers(dest="what", metavar="WHAT", parser_class=type(p))
    psub.required = True

    f = psub.add_parser("fit", help="fit 2AFC trials (psignifit) and convert the threshold to NC")
    f.add_argument("trials", help="CSV: extent_px,correct  or  extent_px,n_correct,n_total")
    f.add_argument("--setup", help="setup TOML (l1, l2, theta, pitch with units); default: the paper's")
    f.add_argument("--plot", help="PNG of the fit to write")
    f.add_argument("--force", action="store_true", help="replace existing output files")
    f.add_argument("--json", action="store_true", help="print the result as JSON")
    f.set_defaults(func=cmd_fit)

    s = psub.add_parser("stimuli", help="far-LCD images and the two-block trial schedule")
    s.add_argument("--out", required=True, help="folder to write")
    s.add_argument("--setup", help="setup TOML (l1, l2, theta, pitch with units); default: the paper's")
    s.add_argument("--edge-px", type=int, default=None, help="column of E = 0 (default: the centre)")
    s.add_argument("--block1", help="first-block results (CSV extent_px,correct) to plan the second block")
    s.add_argument("--repeats", type=int, default=5, help="trials per extent (default 5)")
    s.add_argument("--seed", type=seed_type, default=0, help="seed of the random draws (default 0)")
    s.add_argument("--force", action="store_true", help="replace existing output files")
    s.add_argument("--json", action="store_true", help="print the result as JSON")
    s.set_defaults(func=cmd_stimuli)

    sim = psub.add_parser("simulate", help="trials of a simulated observer (the paper's schedule) as CSV")
    _observer_flags(sim)
    sim.add_argument("--seed", type=seed_type, default=0, help="seed of the random draws (default 0)")
    sim.add_argument("--out", required=True, help="CSV to write")
    sim.add_argument("--force", action="store_true", help="replace existing output files")
    sim.add_argument("--json", action="store_true", help="print the result as JSON")
    sim.set_defaults(func=cmd_simulate)

    pl = psub.add_parser("plan", help="95 %% CI width of NC against trial count, by simulation")
    _observer_flags(pl)
    pl.add_argument("--trials", default="60,120,240", help="total trials per observer (default 60,120,240)")
    pl.add_argument("--repeats", type=int, default=8, help="simulated observers per trial count (default 8)")
    pl.add_argument("--seed", type=seed_type, default=0, help="seed of the random draws (default 0)")
    pl.add_argument("--json", action="store_true", help="print the result as JSON")
    pl.set_defaults(func=cmd_plan)

    st = sub.add_parser("study", help="2AFC preference study: shares, SE, one-tailed binomial tests")
    st.add_argument("trials", help="CSV: condition_a,condition_b,depth_m,chosen")
    st.add_argument("--plot", help="PNG to write (paper Fig. 8c / 9c-d style)")
    st.add_argument("--force", action="store_true", help="replace existing output files")
    st.add_argument("--json", action="store_true", help="print the result as JSON")
    st.set_defaults(func=cmd_study)

    for parser in (f, s, sim, pl, st):
        parser.add_argument("--debug", action="store_true", help=argparse.SUPPRESS)


def _observer_flags(p):
    p.add_argument("--nc", default="7.29mm", help="the observer's NC (default 7.29mm)")
    p.add_argument("--lapse", type=float, default=0.02, help="lapse rate (default 0.02)")
    p.add_argument("--width", default="25", help="psychometric width in px, 5 %%-95 %% (default 25)")
    p.add_argument("--setup", help="setup TOML (l1, l2, theta, pitch with units); default: the paper's")


def _setup(args):
    from calibration.noparallax import PAPER_SETUP, load_setup

    return load_setup(args.setup) if getattr(args, "setup", None) else PAPER_SETUP


def _observer(args):
    from calibration.noparallax import SimulatedObserver

    nc = nc_from_flag(args.nc)
    if nc == 0:
        raise InputError("must be > 0 mm: an observer without a no-parallax offset sees no parallax to measure",
                         field="--nc")
    try:
        width = float(args.width.removesuffix("px"))
    except ValueError:
        raise InputError(f"{args.width!r} is not a width in px", field="--width") from None
    if not (width > 0 and math.isfinite(width)):
        raise InputError("must be > 0 px", field="--width")
    if not (0 <= args.lapse < 0.25):
        raise InputError("must be in [0, 0.25)", field="--lapse")
    return SimulatedObserver(nc_m=nc, lapse=args.lapse, width_px=width, setup=_setup(args))


def read_trials(path):
    """Trials as ``extent_px,correct`` (0/1) or ``extent_px,n_correct,n_total`` -> (k, 3) pooled."""
    from calibration.noparallax import aggregate_trials

    from arcal.tabular import read_text

    text = read_text(_existing(path))
    header = [h.strip() for h in (text.splitlines() or [""])[0].split(",")]
    if "n_correct" in header or "n_total" in header:
        rows = read_csv(path, {"extent_px": float, "n_correct": int, "n_total": int})
        for i, r in enumerate(rows, start=2):
            if r["n_total"] < 1 or r["n_correct"] > r["n_total"]:
                raise InputError("needs 1 <= n_total and n_correct <= n_total", source=str(path), field=f"n_total (line {i})")
            if r["n_total"] > MAX_TRIALS_PER_LEVEL:
                raise InputError(f"{r['n_total']} trials at one level is implausible (at most {MAX_TRIALS_PER_LEVEL:,})",
                                 source=str(path), field=f"n_total (line {i})")
            if not (-1e4 <= r["extent_px"] <= 1e4):
                raise InputError(f"{r['extent_px']:g} px is implausible for an extent (at most 10,000 px)",
                                 source=str(path), field=f"extent_px (line {i})")
        e, k, n = ([r[c] for r in rows] for c in ("extent_px", "n_correct", "n_total"))
    else:
        rows = read_csv(path, {"extent_px": float, "correct": ("0", "1")})
        e = [r["extent_px"] for r in rows]
        k = [int(r["correct"]) for r in rows]
        n = [1] * len(rows)
    if min(e) < 0:
        raise InputError("extents must be >= 0 px", source=str(path), field="extent_px")
    return aggregate_trials(e, k, n)


def _existing(path):
    from arcal.tabular import require_file

    return require_file(path)


def cmd_fit(args) -> int:
    from calibration.noparallax import fit_trials

    setup = _setup(args)
    data = read_trials(args.trials)
    if args.plot:
        check_can_write(args.plot, force=args.force, flag="--plot")
    try:
        fit = fit_trials(data, setup)
    except ValueError as exc:
        raise InputError(str(exc), source=str(args.trials)) from None
    out = fit.as_dict()
    out["setup"] = setup.as_dict()
    if args.plot:
        atomic_write_bytes(args.plot, _fit_png(fit), force=args.force, flag="--plot")
        out["plot"] = args.plot
    lo, hi = fit.threshold_ci_px
    text = format_table(
        [
            ["threshold (75 % correct)", f"{fit.threshold_px:.2f} px", f"[{lo:.2f}, {hi:.2f}] px"],
            ["NC (Eq. 1)", f"{fit.nc_mm:.3f} mm", f"[{fit.nc_ci_mm[0]:.3f}, {fit.nc_ci_mm[1]:.3f}] mm"],
        ],
        ["", "estimate", f"{100 * fit.ci_level:g} % interval"],
    )
    text += f"\n{out['n_trials']} trials at {out['n_levels']} extents; lapse {fit.lapse:.3g}, width {fit.width_px:.3g} px"
    for w in fit.warnings:
        text += f"\nwarning: {w}"
    return emit(out, args, text)


def _fit_png(fit) -> bytes:
    import matplotlib.pyplot as plt

    d = fit.data
    fig, ax = plt.subplots(figsize=(6, 4))
    x = np.linspace(0, max(d[:, 0].max(), fit.threshold_ci_px[1]) * 1.1, 400)
    ax.plot(x, fit.proportion_correct(x), "k-", label="psignifit fit")
    ax.scatter(d[:, 0], d[:, 1] / d[:, 2], s=20 + 10 * d[:, 2], color="tab:red", zorder=3, label="data")
    ax.axhline(0.75, color="0.5", ls=":")
    ax.axvline(fit.threshold_px, color="tab:blue")
    ax.axvspan(*fit.threshold_ci_px, color="tab:blue", alpha=0.15, label=f"{100 * fit.ci_level:g} % interval")
    ax.set_xlabel("extent (display px)")
    ax.set_ylabel("proportion correct")
    ax.set_ylim(0.4, 1.02)
    ax.set_title(f"threshold {fit.threshold_px:.1f} px  ->  NC {fit.nc_mm:.2f} mm")
    ax.legend(fontsize=8)
    from arcal.figures import figure_png

    return figure_png(fig, dpi=110, tight=True)


def stimulus_image(setup, extent_px: float | None, edge_px: int):
    """The far LCD's image: white at 80 % left of the red region, whose left border sits
    ``extent_px`` to the right of the E = 0 column; ``None`` gives the all-white control."""
    img = np.full((setup.height_px, setup.width_px, 3), 204, np.uint8)
    if extent_px is not None:
        start = int(round(edge_px + extent_px))
        if start < setup.width_px:
            img[:, max(start, 0):] = (255, 0, 0)
    return img


def cmd_stimuli(args) -> int:
    from PIL import Image

    from calibration.noparallax import FIRST_BLOCK_LEVELS_PX, second_block_levels_px

    setup = _setup(args)
    edge = setup.width_px // 2 if args.edge_px is None else args.edge_px
    if not (0 <= edge < setup.width_px):
        raise InputError(f"must lie on the display (0 to {setup.width_px - 1})", field="--edge-px")
    if not (1 <= args.repeats <= 1000):
        raise InputError("must be between 1 and 1000", field="--repeats")
    blocks = [("1", FIRST_BLOCK_LEVELS_PX)]
    if args.block1:
        data = read_trials(args.block1)
        blocks.append(("2", second_block_levels_px(data[:, 0], data[:, 1] / data[:, 2])))
    rng = np.random.default_rng(args.seed)
    with atomic_output_dir(args.out, force=args.force) as tmp:
        Image.fromarray(stimulus_image(setup, None, edge)).save(tmp / "control.png")
        rows = []
        for block, levels in blocks:
            for lv in levels:
                name = f"extent_{lv:06.2f}px.png"
                Image.fromarray(stimulus_image(setup, float(lv), edge)).save(tmp / name)
            trials = np.repeat(levels, args.repeats)
            rng.shuffle(trials)
            for lv in trials:
                rows.append([block, f"{lv:.2f}", f"extent_{lv:06.2f}px.png", "control.png", rng.choice(["first", "second"])])
        buf = io.StringIO()
        w = csv.writer(buf, lineterminator="\n")
        w.writerow(["block", "extent_px", "extent_image", "control_image", "extent_shown"])
        w.writerows(rows)
        (tmp / "schedule.csv").write_text(buf.getvalue())
    out = {"out": args.out, "n_trials": len(rows), "blocks": {b: [float(x) for x in lv] for b, lv in blocks}, "edge_px": edge}
    text = f"wrote {args.out}: control.png, {sum(len(lv) for _, lv in blocks)} extent images, schedule.csv ({len(rows)} trials)"
    for b, lv in blocks:
        text += f"\nblock {b}: " + ", ".join(f"{x:.1f}" for x in lv) + " px"
    return emit(out, args, text)


def cmd_simulate(args) -> int:
    from calibration.noparallax import run_schedule

    obs = _observer(args)
    rows = run_schedule(obs, np.random.default_rng(args.seed))
    text = "extent_px,correct\n" + "".join(f"{e:.4f},{c}\n" for e, c, _ in rows)
    atomic_write_text(args.out, text, force=args.force)
    out = {"out": args.out, "n_trials": len(rows), "nc_mm": obs.nc_m * 1e3, "threshold_px": obs.threshold_px,
           "lapse_rate": obs.lapse, "width_px": obs.width_px}
    return emit(out, args, f"wrote {args.out}: {len(rows)} trials of an observer with NC {obs.nc_m * 1e3:g} mm "
                           f"(75 % at {obs.threshold_px:.2f} px)")


def cmd_plan(args) -> int:
    import sys

    from calibration.noparallax import aggregate_trials, fit_trials, run_schedule

    obs = _observer(args)
    try:
        counts = [int(x) for x in args.trials.split(",")]
    except ValueError:
        raise InputError(f"{args.trials!r} is not a list of whole numbers", field="--trials") from None
    if any(c < 24 or c % 12 for c in counts):
        raise InputError("each count must be a multiple of 12 (two blocks of 6 extents), at least 24", field="--trials")
    if not (1 <= args.repeats <= 500):
        raise InputError("must be between 1 and 500", field="--repeats")
    rng = np.random.default_rng(args.seed)
    records = []
    for n in counts:
        widths, covered = [], 0
        for r in range(args.repeats):
            print(f"\rplan: {n} trials, observer {r + 1}/{args.repeats}", end="", file=sys.stderr, flush=True)
            rows = run_schedule(obs, rng, repeats_per_level=n // 12)
            e = np.array([x[0] for x in rows])
            c = np.array([x[1] for x in rows])
            fit = fit_trials(aggregate_trials(e, c, np.ones_like(c)), obs.setup)
            widths.append(fit.nc_ci_mm[1] - fit.nc_ci_mm[0])
            covered += fit.nc_ci_mm[0] <= obs.nc_m * 1e3 <= fit.nc_ci_mm[1]
        records.append({"n_trials": n, "ci_width_mm_median": float(np.median(widths)),
                        "ci_width_mm_mean": float(np.mean(widths)), "coverage": covered / args.repeats,
                        "repeats": args.repeats})
    print(file=sys.stderr)
    text = format_table([[r["n_trials"], r["ci_width_mm_median"], r["coverage"]] for r in records],
                        ["trials", "median 95 % CI width of NC (mm)", "coverage"])
    return emit({"observer": {"nc_mm": obs.nc_m * 1e3, "lapse": obs.lapse, "width_px": obs.width_px},
                 "records": records}, args, text)


def cmd_study(args) -> int:
    from calibration.study import analyse_trials, study_png

    rows = read_csv(args.trials, {"condition_a": str, "condition_b": str, "depth_m": float, "chosen": str})
    if args.plot:
        check_can_write(args.plot, force=args.force, flag="--plot")
    results = analyse_trials(rows, source=str(args.trials))
    if args.plot:
        atomic_write_bytes(args.plot, study_png(results), force=args.force, flag="--plot")
    recs = [r.as_dict() for r in results]
    if getattr(args, "json", False):
        return emit(recs, args, "")
    text = format_table(
        [[r.condition_a, r.condition_b, r.depth_m, r.n, f"{100 * r.share_a:.1f} %", f"{100 * r.se:.1f} %", f"{r.p:.3g}"]
         for r in results],
        ["condition_a", "condition_b", "depth (m)", "n", "prefer a", "SE", "p (one-tailed)"],
    )
    return emit(recs, args, text)
