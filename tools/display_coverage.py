"""How often the display measurement's 95 % interval covers the true display distance, over seeded
simulated stations (the realistic station of data/stations/default.toml: rolled camera, rig pose
errors). Prints a table and a JSON summary; docs/calibration.md quotes its output.

    .venv/bin/python tools/display_coverage.py --seeds 24 [--headset hololens1] [--flawless]

``--flawless`` removes the headset's [display.actual] departures (a unit built to its datasheet).
Truth (truth.json) is read here, by the check, never by the measurement.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

import numpy as np


def _flawless(headset: str, folder: Path) -> str:
    from arcal.profiles import resolve_profile

    text = Path(resolve_profile(headset, "headsets")).read_text()
    out, skip = [], False
    for line in text.splitlines():
        if line.strip().startswith("["):
            skip = line.strip() == "[display.actual]"
        if not skip:
            out.append(line)
    p = folder / f"{headset}-flawless.toml"
    p.write_text("\n".join(out) + "\n")
    return str(p)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=24)
    ap.add_argument("--first-seed", type=int, default=100)
    ap.add_argument("--headset", default="hololens1")
    ap.add_argument("--flawless", action="store_true")
    args = ap.parse_args(argv)

    from arcal.conventions import EYES
    from arcal.pipeline.demo import calibrate_station_camera
    from arcal.profiles import load_headset, load_station, load_user
    from calibration.capture import load_capture
    from calibration.display import measure_display
    from simulation.station import simulate_station

    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        hs = _flawless(args.headset, tmp) if args.flawless else args.headset
        headset, user, station = load_headset(hs), load_user("atypical"), load_station("default")
        for k in range(args.seeds):
            seed = args.first_seed + k
            cap_dir = tmp / f"cap{seed}"
            truth = simulate_station(headset, user, station, cap_dir, seed=seed, quiet=True)
            cap = load_capture(cap_dir)
            cam = calibrate_station_camera(cap, quiet=True)
            m = measure_display(cap, cam.model)
            for e, f in zip(EYES, (m.left, m.right)):
                d_true = truth["display"][e]["distance_m"]
                z = (f.distance_m - d_true) / f.distance_sd_m
                zc = (f.screen.center_m - np.asarray(truth["display"][e]["center_m"])) / f.center_sd_m
                rows.append({"seed": seed, "eye": e, "d_m": f.distance_m, "d_true_m": d_true,
                             "error_pct": (f.distance_m - d_true) / d_true * 100, "sd_pct": f.distance_sd_m / d_true * 100,
                             "z": z, "z_center_x": float(zc[0]), "z_center_y": float(zc[1]),
                             "center_error_mm": ((f.screen.center_m - np.asarray(truth["display"][e]["center_m"])) * 1e3).tolist()})
                print(f"seed {seed} {e:5s} d {f.distance_m:.5f} m (true {d_true:.5f}) error {rows[-1]['error_pct']:+.3f} % "
                      f"sd {rows[-1]['sd_pct']:.3f} %  z {z:+.2f}  centre x,y z {zc[0]:+.2f} {zc[1]:+.2f}", file=sys.stderr, flush=True)
    z = np.array([r["z"] for r in rows])
    err = np.array([r["error_pct"] for r in rows])
    summary = {"headset": args.headset, "flawless": args.flawless, "n": len(rows),
               "coverage_95": float(np.mean(np.abs(z) <= 1.96)), "z_sd": float(np.std(z)),
               "mean_error_pct": float(err.mean()), "max_abs_error_pct": float(np.abs(err).max()),
               "median_sd_pct": float(np.median([r["sd_pct"] for r in rows])),
               "coverage_95_center_x": float(np.mean(np.abs([r["z_center_x"] for r in rows]) <= 1.96)),
               "coverage_95_center_y": float(np.mean(np.abs([r["z_center_y"] for r in rows]) <= 1.96)),
               "z_sd_center_x": float(np.std([r["z_center_x"] for r in rows])),
               "z_sd_center_y": float(np.std([r["z_center_y"] for r in rows]))}
    print(json.dumps(summary, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
