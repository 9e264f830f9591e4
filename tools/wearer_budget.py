"""What limits the wearer's calibrated error at arm's reach: the calibrated mode's disparity error at
0.5 m taken apart, per (unit, user) task, by giving the renderer one true part at a time.

Each task is error_budget_sweep.py's task of the same index (the same unit draw, user and seeds),
run through the station exactly as a user runs it (simulate, mrcal camera, display, SPAAM with the
near-field step). Then the calibrated mode is scored (analytic scorer, the same tracker noise) with:

- ``calibrated``: the calibration as it is;
- ``true display``: the calibration's eyes through the true screens;
- ``true eyes``: the true eyes (at use) through the measured screens;
- ``perfect settings``: the calibration made again with the wearer's near-field settings free of
  noise (the same settings, simulated with 0.01 arcmin sd, the least the reader takes): what the
  step's precision costs;
- ``nonius N, vernier M``: the calibration made again with the nonius made N times and each vernier
  M times per depth (the station's ASSUMED precision, the repeats' own noise drawn afresh): what
  more of the wearer's time buys, and what the same time spent otherwise buys (the station's 2 and
  2 are 20 settings; 6 and 1 are 20 too);
- ``floor``: the true eyes through the true screens: the tracker's noise alone.

The gaps between these say which part of the calibration to improve. docs/calibration.md quotes the
summary.

    .venv/bin/python tools/wearer_budget.py --tasks 16 --workers 2 --out wearer.jsonl
    .venv/bin/python tools/wearer_budget.py --summarise wearer.jsonl

Truth (truth.json) is read here, by the check, after the calibration; the perfect settings are
simulated from it as the station simulates every setting.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import error_budget_sweep as ebs  # noqa: E402  (the same tasks)

DEPTHS_M = (0.5, 1.0, 2.0)
VARIANTS = ("calibrated", "true display", "true eyes", "perfect settings", "floor")
#: (nonius, vernier) repeats per depth: 20 settings (5 minutes, as the station's 2 and 2), 80, 32
REPEATS = ((6, 1), (8, 8), (14, 1))
#: the perfect wearer's precision per setting (arcmin): the settings' noise removed, the update kept
PERFECT_SD_ARCMIN = 0.01


def run_task(k: int) -> dict:
    os.environ.setdefault("LP_NUM_THREADS", "1")
    from threadpoolctl import threadpool_limits

    with threadpool_limits(1):
        return _run_task(k)


def _scores(cfg, t_user, t_disp, k):
    from arcal.pipeline.mode_scoring import evaluate

    ev = evaluate({"calibrated": cfg}, true_viewer=t_user.viewer(), true_display=t_disp, depths_m=DEPTHS_M, seed=k,
                  rendered=False, quiet=True, pictures=False)
    return {str(r["depth_m"]): {"disparity_error_arcmin": r["disparity_error_arcmin"],
                                "misalignment_left_arcmin": r["misalignment_left_arcmin"],
                                "misalignment_right_arcmin": r["misalignment_right_arcmin"]} for r in ev.records}


def _run_task(k: int) -> dict:
    import cv2

    cv2.setNumThreads(1)
    from arcal.calfile import load_calibration
    from arcal.conventions import EYES
    from arcal.modes import TrackerSettings, calibrated_viewer, render_config
    from arcal.pipeline.demo import run_station
    from arcal.profiles import load_headset, load_station, load_user
    from calibration.capture import load_capture
    from calibration.near_field import NEAR_FIELD_CSV, NearFieldProcedure, simulate_settings, write_settings_csv
    from calibration.station import camera_stage
    from simulation.station import simulate_station
    from simulation.truth import load_capture_truth

    rng = np.random.default_rng([20261214, k])
    hs_name = ebs.HEADSETS[k % len(ebs.HEADSETS)]
    scale = ebs.SCALES[(k // len(ebs.HEADSETS)) % len(ebs.SCALES)]
    tracker = TrackerSettings()
    with tempfile.TemporaryDirectory(prefix="arcal-wearer-") as td:
        td = Path(td)
        (td / "user.toml").write_text(ebs._user_toml(k, rng))
        headset = load_headset(hs_name).draw_unit(0, k, tolerance_scale=scale)
        user = load_user(str(td / "user.toml"))
        station = load_station("default")
        simulate_station(headset, user, station, td / "cap", seed=1000 + k, quiet=True)
        cap = load_capture(td / "cap")
        cam = camera_stage(cap, quiet=True)
        (td / "cam.cameramodel").write_text(cam.cameramodel_text())
        (td / "a").mkdir()
        run_station(cap, cam.model, td / "a", camera_path=td / "cam.cameramodel", quiet=True)
        cal = load_calibration(td / "a" / "calibration.json")
        # --- the check: truth read only from here on
        t_headset, t_user, truth = load_capture_truth(td / "cap")
        t_disp = t_headset.true_display()
        # the same capture with noiseless near-field settings, calibrated again
        proc = NearFieldProcedure(tuple(station.near_field_depths_m), math.radians(PERFECT_SD_ARCMIN / 60),
                                  math.radians(PERFECT_SD_ARCMIN / 60), int(station.near_field_repeats))
        def recalibrated(name, procedure):
            """The capture with the near-field settings of ``procedure`` in place of its own, calibrated."""
            shutil.copytree(td / "cap", td / f"cap_{name}")
            (td / f"cap_{name}" / NEAR_FIELD_CSV).unlink()
            write_settings_csv(td / f"cap_{name}" / NEAR_FIELD_CSV,
                               simulate_settings(t_user.viewer(), t_disp, procedure,
                                                 np.random.default_rng([1000 + k, 13])))
            (td / name).mkdir()
            run_station(load_capture(td / f"cap_{name}"), cam.model, td / name, camera_path=td / "cam.cameramodel",
                        quiet=True)
            return load_calibration(td / name / "calibration.json")

        cal_p = recalibrated("perfect", proc)
        cal_n = {f"nonius {a}, vernier {b}": recalibrated(
            f"r{a}_{b}", NearFieldProcedure(tuple(station.near_field_depths_m), station.near_field_nonius_sd_rad,
                                            station.near_field_vernier_sd_rad, nonius_repeats=a, vernier_repeats=b))
            for a, b in REPEATS}

        def cfg(viewer, display):
            return render_config("calibrated", viewer=viewer, display=display, true_viewer=None, true_display=t_disp,
                                 tracker=tracker)

        variants = {"calibrated": cfg(calibrated_viewer(cal), cal["display"]),
                    "true display": cfg(calibrated_viewer(cal), t_disp),
                    "true eyes": cfg(t_user.viewer(), cal["display"]),
                    "perfect settings": cfg(calibrated_viewer(cal_p), cal_p["display"]),
                    "floor": cfg(t_user.viewer(), t_disp),
                    **{name: cfg(calibrated_viewer(c), c["display"]) for name, c in cal_n.items()}}
        row = {"task": k, "headset": hs_name, "tolerance_scale": scale, "near_field": bool(cal["raw"].get("near_field")),
               "scores": {name: _scores(c, t_user, t_disp, k) for name, c in variants.items()}}
        # the eye points the renderer uses against the true ones, straight ahead (mm, headset frame)
        true_N = np.asarray(t_user.viewer().static_points_m())
        for name, c in (("calibrated", cal), ("perfect settings", cal_p), *cal_n.items()):
            N = np.asarray(calibrated_viewer(c).static_points_m())
            row.setdefault("eye_point_error_mm", {})[name] = {e: ((N[i] - true_N[i]) * 1e3).tolist()
                                                             for i, e in enumerate(EYES)}
            row.setdefault("ipd_error_mm", {})[name] = float((np.linalg.norm(N[1] - N[0])
                                                              - np.linalg.norm(true_N[1] - true_N[0])) * 1e3)
    return row


def summarise(rows: list[dict]) -> dict:
    from arcal.report.verdicts import disparity_arcmin_for_jnd

    two_jnd = disparity_arcmin_for_jnd(2.0)
    out = {}
    for hs in sorted({r["headset"] for r in rows}):
        R = [r for r in rows if r["headset"] == hs]
        h = {"n": len(R), "variants": {}}
        floor = np.mean([r["scores"]["floor"]["0.5"]["disparity_error_arcmin"] for r in R])
        for v in [*VARIANTS, *(f"nonius {a}, vernier {b}" for a, b in REPEATS)]:
            if v not in R[0]["scores"]:
                continue
            d = np.array([r["scores"][v]["0.5"]["disparity_error_arcmin"] for r in R])
            mis = [r["scores"][v]["0.5"][f"misalignment_{e}_arcmin"] for r in R for e in ("left", "right")]
            h["variants"][v] = {"mean_0p5_arcmin": float(d.mean()), "ratio_to_floor": float(d.mean() / floor),
                                "within_2jnd_share": float(np.mean(d <= two_jnd)),
                                "median_misalignment_0p5_arcmin": float(np.median(mis)),
                                "mean_1m_arcmin": float(np.mean([r["scores"][v]["1.0"]["disparity_error_arcmin"]
                                                                 for r in R]))}
        for name in R[0]["ipd_error_mm"]:
            ipd = np.array([r["ipd_error_mm"][name] for r in R])
            ez = np.array([r["eye_point_error_mm"][name][e][2] for r in R for e in ("left", "right")])
            ex = np.array([r["eye_point_error_mm"][name][e][0] for r in R for e in ("left", "right")])
            h[f"eye_points_{name}"] = {"ipd_rms_mm": float(np.sqrt(np.mean(ipd ** 2))),
                                       "x_rms_mm": float(np.sqrt(np.mean(ex ** 2))),
                                       "z_rms_mm": float(np.sqrt(np.mean(ez ** 2)))}
        out[hs] = h
    return {"two_jnd_arcmin": two_jnd, "headsets": out}


def _table(s: dict) -> str:
    lines = []
    for hs, h in s["headsets"].items():
        lines += [f"**{hs}** ({h['n']} tasks): the calibrated mode at 0.5 m with one part true at a time", "",
                  "| renderer | mean disparity error (arcmin) | / floor | within 2 JND | median misalignment (arcmin) "
                  "| mean at 1 m |", "|---|---|---|---|---|---|"]
        for v, x in h["variants"].items():
            lines.append(f"| {v} | {x['mean_0p5_arcmin']:.3f} | {x['ratio_to_floor']:.2f}x | "
                         f"{100 * x['within_2jnd_share']:.0f} % | {x['median_misalignment_0p5_arcmin']:.2f} | "
                         f"{x['mean_1m_arcmin']:.3f} |")
        for name in (k[len("eye_points_"):] for k in h if k.startswith("eye_points_")):
            e = h[f"eye_points_{name}"]
            lines.append(f"- eye points, {name}: IPD RMS error {e['ipd_rms_mm']:.3f} mm, x {e['x_rms_mm']:.3f} mm, "
                         f"z {e['z_rms_mm']:.3f} mm")
        lines.append("")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ebs.sweep_arguments(ap, tasks=16, out="wearer.jsonl")
    ap.add_argument("--headset", choices=ebs.HEADSETS, default="hololens1",
                    help="run only the tasks of this headset at 1x tolerance (default hololens1)")
    args = ap.parse_args(argv)
    if args.summarise:
        rows = ebs.read_rows(args.summarise)
        s = summarise(rows)
        print(json.dumps(s, indent=1) if args.json else _table(s))
        return 0
    n_hs, n_sc = len(ebs.HEADSETS), len(ebs.SCALES)
    # the error-budget sweep's task indices of this headset at 1x tolerance
    ks = [k for k in range(args.first, args.first + 40 * args.tasks)
          if ebs.HEADSETS[k % n_hs] == args.headset and ebs.SCALES[(k // n_hs) % n_sc] == 1.0][:args.tasks]
    ebs.run_tasks(run_task, ks, Path(args.out), workers=args.workers)
    return 0

if __name__ == "__main__":
    sys.exit(main())
