"""``arcal sweep``: a population of users x headset units, simulated, calibrated and scored (docs/sweeps.md)."""

from __future__ import annotations

import argparse
import time

from arcal.cli.common import emit, flag_lengths, format_table, seed_type
from arcal.errors import InputError
from arcal.modes import MODE_NAMES, SCORE_MODES

__all__ = ["register"]

MAX_TASKS = 1_000_000


def register(sub):
    p = sub.add_parser("sweep", help="Monte Carlo over users x headset units: share over 1 JND per mode and depth")
    p.add_argument("--headset", default="hololens1",
                   help="headset profile with a [tolerance] section: a name in data/headsets or a TOML path "
                        "(default hololens1)")
    p.add_argument("--users", type=int, required=True, help="users drawn from the adult population (arcal/population.py)")
    p.add_argument("--units", type=int, required=True, help="headset units drawn from the profile's [tolerance]")
    p.add_argument("--seed", type=seed_type, default=0, help="sweep seed: every draw is a function of it (default 0)")
    p.add_argument("--modes", default=",".join(SCORE_MODES),
                   help=f"comma-separated rendering modes, from {', '.join(MODE_NAMES)} (default {','.join(SCORE_MODES)})")
    p.add_argument("--depths", default="0.5,1,2m", help="target depths (default 0.5,1,2m)")
    p.add_argument("--analytic-only", action="store_true",
                   help="score with the analytic scorer alone (the station's images are still rendered and measured)")
    p.add_argument("--station", default="default", help="station profile (default default)")
    p.add_argument("--engine", choices=("auto", "serial", "dask"), default="auto",
                   help="serial: in this process; dask: Dask's distributed scheduler; auto (default): dask where "
                        "the sweep is large enough to gain from its workers, else serial (the choice and why are "
                        "printed)")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--workers", type=int, default=2, help="LocalCluster worker processes (default 2)")
    g.add_argument("--scheduler", metavar="ADDRESS", help="an existing Dask scheduler, e.g. tcp://host:8786")
    p.add_argument("--out", required=True, help="sweep folder: results.parquet, summary.json, report.html, tasks/")
    p.add_argument("--resume", action="store_true", help="continue a stopped sweep in --out, keeping finished tasks")
    p.add_argument("--force", action="store_true", help="start again in an --out that holds a sweep")
    p.add_argument("--sensitivity", action="store_true",
                   help="also rank the tolerances by what removing each buys in share over 1 JND (one rerun each)")
    p.add_argument("--json", action="store_true", help="print the summary as JSON on stdout (progress stays on stderr)")
    p.add_argument("--debug", action="store_true", help=argparse.SUPPRESS)
    p.set_defaults(func=cmd_sweep)


def _modes(text):
    modes = [m.strip() for m in text.split(",") if m.strip()]
    bad = [m for m in modes if m not in MODE_NAMES]
    if bad or not modes:
        raise InputError(f"unknown mode {bad[0] if bad else ''!r}; choose from {', '.join(MODE_NAMES)}", field="--modes")
    return tuple(dict.fromkeys(modes))


def cmd_sweep(args) -> int:
    from pathlib import Path

    from arcal.pipeline.sweep import SweepSpec, run_sweep, sensitivity, summarise
    from arcal.pipeline.sweep_report import write_sweep_outputs
    from arcal.profiles import load_headset, load_station

    for flag, v in (("--users", args.users), ("--units", args.units)):
        if v < 1:
            raise InputError(f"{v} (at least 1)", field=flag)
    if args.users * args.units > MAX_TASKS:
        raise InputError(f"{args.users * args.units} tasks (at most {MAX_TASKS})", field="--users")
    if args.workers < 1 or args.workers > 1024:
        raise InputError(f"{args.workers} workers (1 to 1024)", field="--workers")
    depths = flag_lengths("--depths")(args.depths)
    if any(not (0.1 <= d <= 20) for d in depths):
        raise InputError("depths must lie between 0.1 m and 20 m", field="--depths")
    headset = load_headset(args.headset)
    if headset.tolerance is None:
        raise InputError("has no [tolerance] section, which arcal sweep needs to draw units (see "
                         "data/headsets/hololens1.toml)", source=headset.source, field="tolerance")
    spec = SweepSpec(headset=headset, n_users=args.users, n_units=args.units, seed=args.seed, modes=_modes(args.modes),
                     depths_m=tuple(float(d) for d in depths), rendered=not args.analytic_only,
                     station=load_station(args.station))
    t0 = time.perf_counter()
    eng = None
    engine, n_planned = args.engine, None
    try:
        if args.sensitivity:  # one engine, and one cluster, for the base sweep and every rerun
            from arcal.pipeline.sweep import SENSITIVITY_FACTORS, DaskEngine, choose_engine

            n_planned = args.users * args.units * (1 + len(SENSITIVITY_FACTORS))
            if engine == "auto":
                engine, why = choose_engine(n_planned, rendered=spec.rendered, workers=args.workers,
                                            scheduler=args.scheduler)
            if engine == "dask":
                eng = DaskEngine(workers=args.workers, scheduler=args.scheduler, lp_threads=spec.lp_threads,
                                 station=spec.station)
        res = run_sweep(spec, args.out, engine=engine, workers=args.workers, scheduler=args.scheduler,
                        resume=args.resume, force=args.force, dask_engine=eng, engine_tasks=n_planned)
        summary = summarise(res["table"], seed=args.seed)
        sens = None
        if args.sensitivity:
            from arcal.io import read_input_text

            cam = read_input_text(Path(args.out) / "station.cameramodel")
            sens = sensitivity(spec, res["table"], Path(args.out), engine=res["engine"], workers=args.workers,
                               scheduler=args.scheduler, quiet=False, camera_text=cam, dask_engine=eng)
    finally:
        if eng is not None:
            eng.close()
    dt = time.perf_counter() - t0
    result = {"engine": res["engine"], "engine_reason": res["engine_reason"], "n_tasks": res["n_tasks"],
              "n_run": res["n_run"], "n_resumed": res["n_resumed"],
              "workers": None if res["engine"] == "serial" or args.scheduler else args.workers,
              "headset": headset.name, "seed": args.seed, "rendered": spec.rendered,
              "seconds": {**res["seconds"], "total": dt}, "summary": summary, "out": args.out}
    if sens is not None:
        result["sensitivity"] = sens
    write_sweep_outputs(Path(args.out), result, res["table"], spec)
    rows = [[s["mode"], s["depth_m"], s["n"], s["mean_jnd"], s["p95_jnd"], s["share_over_1jnd"],
             s["share_over_1jnd_ci95"][0], s["share_over_1jnd_ci95"][1], s["yield_units"]] for s in summary]
    text = format_table(rows, ["mode", "depth (m)", "n", "mean JND", "p95 JND", "share > 1 JND", "ci95 lo", "ci95 hi",
                               "unit yield"])
    if sens:
        text += "\n\nsensitivity (share over 1 JND, all depths, with -> without the tolerance):\n" + format_table(
            [[r["rank"], r["tolerance"]] + [f"{v['share_over_1jnd']:.3f}->{v['share_over_1jnd_without']:.3f}"
                                             for v in r["modes"].values()] for r in sens],
            ["rank", "tolerance"] + list(spec.modes))
    text += (f"\n{res['n_tasks']} tasks ({res['n_run']} run now, {res['n_resumed']} resumed) with {res['engine']} "
             f"in {dt:.1f} s; wrote {args.out}/results.parquet, summary.json, report.html")
    return emit(result, args, text)
