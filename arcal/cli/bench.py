"""``arcal bench``: speed against error, side by side."""

from __future__ import annotations

import argparse
import json
import math

from arcal.cli.common import format_table
from arcal.io import atomic_write_bytes, atomic_write_text, check_can_write, to_jsonable

__all__ = ["register"]


def register(sub):
    b = sub.add_parser("bench", help="time and error of every computation, with the project's targets")
    b.add_argument("--quick", action="store_true", help="fewer repetitions (about a minute)")
    b.add_argument("--json", action="store_true", help="print the records as JSON on stdout instead of the table")
    b.add_argument("--out", metavar="FILE", help="also write the records as JSON to FILE")
    b.add_argument("--plot", metavar="FILE", help="PNG: time (log) against error per task")
    b.add_argument("--force", action="store_true", help="replace existing --out/--plot files")
    b.add_argument("--debug", action="store_true", help=argparse.SUPPRESS)
    b.set_defaults(func=cmd_bench)


def _fmt_s(s):
    if s is None or not math.isfinite(s):
        return "-"
    for unit, f in (("s", 1), ("ms", 1e-3), ("us", 1e-6), ("ns", 1e-9)):
        if abs(s) >= f:
            return f"{s / f:.3g} {unit}"
    return f"{s:.3g} s"


def cmd_bench(args) -> int:
    from arcal.pipeline.bench import bench_plot_png, run_bench

    for path, flag in ((args.out, "--out"), (args.plot, "--plot")):
        if path:
            check_can_write(path, force=args.force, flag=flag)
    records = run_bench(quick=args.quick)
    rows = []
    for r in records:
        t = r.get("target_seconds")
        verdict = ""
        if "meets_target" in r:
            if r["meets_target"]:
                verdict = "met"
            elif r["task"] == "render" and "target_ratio" in r:
                verdict = f"missed: ratio {r['error']:.3f} > {r['target_ratio']}"
            elif "speed_ratio" in r:
                verdict = f"missed: {r['speed_ratio']:.0f}x faster, not {r['target_ratio']:.0f}x"
            elif t:
                verdict = f"missed by {r['seconds'] / t:.2f}x"
        if "speed_up" in r:
            verdict = f"{'met' if r['meets_target'] else 'missed'}: {r['speed_up']:.2f}x (target {r['target_speed_up']}x)"
        if "speed_ratio" in r and r.get("meets_target"):
            verdict = f"met ({r['speed_ratio']:.0f}x)"
        if "ratio_to_opencv_script" in r:
            verdict = (f"{'met' if r['meets_target'] else 'missed'}: {r['ratio_to_opencv_script']:.2f}x the OpenCV "
                       f"script's CPU s (target {r['target_ratio']:g}x)")
        if "wall_ratio" in r:
            verdict = (f"{'met' if r['meets_target'] else 'missed'}: {r['wall_ratio']:.2f}x the serial wall time "
                       f"(target {r['target_wall_ratio']:g}x)")
        if "ratio_to_store_floor" in r:
            verdict += f" ({r['ratio_to_store_floor']:.2f}x the store floor)"
        if "skipped" in r:
            verdict = f"skipped: {r['skipped']}"
        err = r["error"]
        rows.append([r["task"], r["method"], _fmt_s(r["seconds"]), "-" if err is None or not math.isfinite(err)
                     else f"{err:.3g}", r["error_unit"], r["n"], _fmt_s(t) if t else "", verdict])
    text = format_table(rows, ["task", "method", "median time", "error", "error unit", "n", "target", ""])
    if args.plot:
        atomic_write_bytes(args.plot, bench_plot_png(records), force=args.force, flag="--plot")
        text += f"\nwrote {args.plot}"
    if args.out:
        atomic_write_text(args.out, json.dumps(to_jsonable({"records": records}), indent=1, allow_nan=False) + "\n",
                          force=args.force, flag="--out")
        text += f"\nwrote {args.out}"
    if args.json:
        print(json.dumps(to_jsonable({"records": records}), indent=1, allow_nan=False))
        return 0
    print(text)
    return 0
