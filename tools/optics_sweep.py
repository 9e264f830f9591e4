#!/usr/bin/env python3
"""The display-optics targets over drawn headset units (issue #23; docs/calibration.md "Display models").

For each unit drawn from a headset profile's ``[tolerance]`` (its optics scaled per unit and eye):

1. the station camera at the 18 eyebox positions of ``data/stations/eyebox-grid.toml`` (3 x 3 across
   +-4 mm at two eye reliefs) sees each eye's display through the unit's true optics: correspondences
   on a grid of camera pixels (``--samples`` a view), ray by ray (:mod:`simulation.maps`' exact
   path), with the station's decoder noise (0.3 display px per axis) and the rig's pose noise;
2. each eye's display model is fitted (plane, distorted, eye-dependent) and ``auto`` chooses one;
3. each model corrects a renderer with the eye position known: the residual monocular misalignment
   is the angle between where the true optics and the model show each pixel of a 13 x 11 grid over
   the seen field, from each eye point of a 3 x 3 grid of +-4 mm at the design eye relief.

Idealisations (none flatters the comparison between models; each flatters the absolute numbers):
the station camera's model is the true one (its calibration's error is the display budget's own
line, docs/calibration.md); the decoder's errors are independent per correspondence; the eye
position is known (the wearer's SPAAM error is the eye stage's, issue #24).

    .venv/bin/python tools/optics_sweep.py --headset northstar --units 50 --seed 7 --json out.json
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

# one BLAS thread per worker: two workers each running a multithreaded BLAS on two cores were ten
# times slower (set before numpy loads its BLAS)
for _k in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_k, "1")

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

MODELS = ("plane", "distorted", "eye-dependent")


def _angle_arcmin(a, b):
    return np.degrees(np.arctan2(np.linalg.norm(np.cross(a, b), axis=-1), (a * b).sum(-1))) * 60


def run_unit(args):
    headset_name, seed, unit, samples = args
    import mrcal
    from scipy.spatial.transform import Rotation

    from arcal.profiles import load_headset, load_station
    from calibration.display_maps import MapView
    from calibration.display_models import _choose, _floor_px
    from calibration.display_optics import fit_display_model
    from simulation.maps import _exact_map, _rays_at

    h = load_headset(headset_name).draw_unit(seed, unit)
    true = h.true_display()
    st = load_station("eyebox-grid")
    K = st.K
    W, H = st.camera_width_px, st.camera_height_px
    lens = mrcal.cameramodel(intrinsics=("LENSMODEL_OPENCV5", np.r_[K[0, 0], K[1, 1], K[0, 2], K[1, 2], st.distortion]),
                             imagersize=(W, H))
    rng = np.random.default_rng([seed, unit, 23])
    n = int(np.sqrt(samples * W / H))
    pix = np.stack(np.meshgrid(np.linspace(4, W - 5, n), np.linspace(4, H - 5, max(int(n * H / W), 2))), -1).reshape(-1, 2)
    out = {"unit": unit, "eyes": {}}
    for i, eye in enumerate(("left", "right")):
        scr = true.screen(eye)
        E0 = h.design_eye_points_m()[i]
        views = []
        for k, off in enumerate(st.eyebox_positions_m):
            pos = E0 + off
            R = np.diag([1.0, -1.0, -1.0]) @ Rotation.from_rotvec([0, 0, rng.uniform(-1, 1) * st.camera_roll_rad]).as_matrix()
            q = _exact_map(scr, _rays_at(K, st.distortion, pix, R), pos)
            q = q + rng.normal(0.0, st.map_noise_px, q.shape)
            ok = np.all(np.isfinite(q), 1) & (q[:, 0] > -0.5) & (q[:, 0] < scr.width_px - 0.5) & (q[:, 1] > -0.5) \
                & (q[:, 1] < scr.height_px - 0.5)
            R_rep = R @ Rotation.from_rotvec(rng.normal(0.0, st.pose_rotation_sd_rad, 3)).as_matrix()
            pos_rep = pos + rng.normal(0.0, st.pose_position_sd_m, 3)
            noise_cam = st.map_noise_px * scr.pitch_m / float(scr.distance_from(pos)) * K[0, 0]
            views.append(MapView(f"{eye}_{k:02d}", eye, q[ok], pix[ok], R_rep, pos_rep, st.pose_position_sd_m,
                                 st.pose_rotation_sd_rad, noise_cam))
        t0 = time.time()
        fits = {m: fit_display_model(eye, views, lens, (scr.width_px, scr.height_px), m) for m in MODELS}
        chosen, rec = _choose(eye, views, lens, (scr.width_px, scr.height_px), None, list(MODELS), fits, None)
        fit_s = time.time() - t0
        # the residual after correction, over the seen field and a 3 x 3 eyebox of +-4 mm
        g = np.stack(np.meshgrid(np.linspace(0.06, 0.94, 13) * scr.width_px, np.linspace(0.06, 0.94, 11) * scr.height_px),
                     -1).reshape(-1, 2)
        cover = fits["distorted"].screen.optics
        g = g[cover.covers(g)] if cover is not None else g
        res = {}
        for m in MODELS:
            errs = []
            for dx in (-0.004, 0.0, 0.004):
                for dy in (-0.004, 0.0, 0.004):
                    E = E0 + [dx, dy, 0.0]
                    errs.append(_angle_arcmin(scr.seen_point(g, E) - E, fits[m].screen.seen_point(g, E) - E))
            res[m] = np.concatenate(errs).tolist()
        out["eyes"][eye] = {"chosen": chosen, "reason": rec["reason"], "residual_arcmin": res,
                            "rms_px": {m: fits[m].rms_px for m in MODELS}, "floor_px": _floor_px(views),
                            "fit_s": fit_s, "n_field_points": int(len(g))}
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--headset", default="northstar")
    p.add_argument("--units", type=int, default=50)
    p.add_argument("--seed", type=int, default=7)
    p.add_argument("--samples", type=int, default=600, help="correspondences per view")
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--json", help="write every unit's record here")
    a = p.parse_args(argv)
    t = time.time()
    rows = []
    with ProcessPoolExecutor(a.workers) as ex:
        for k, r in enumerate(ex.map(run_unit, [(a.headset, a.seed, u, a.samples) for u in range(a.units)])):
            rows.append(r)
            print(f"unit {k + 1}/{a.units}: " + ", ".join(f"{e} {v['chosen']}" for e, v in r["eyes"].items())
                  + f" ({time.time() - t:.0f} s)", file=sys.stderr, flush=True)
    pooled = {m: np.concatenate([np.asarray(r["eyes"][e]["residual_arcmin"][m]) for r in rows for e in r["eyes"]])
              for m in MODELS}
    chosen = {}
    for r in rows:
        for e, v in r["eyes"].items():
            chosen[v["chosen"]] = chosen.get(v["chosen"], 0) + 1
    auto = np.concatenate([np.asarray(v["residual_arcmin"][v["chosen"]]) for r in rows for v in r["eyes"].values()])
    summary = {"headset": a.headset, "units": a.units, "seed": a.seed, "samples_per_view": a.samples,
               "residual_arcmin": {m: {"median": float(np.median(x)), "p95": float(np.percentile(x, 95)),
                                       "max": float(x.max())} for m, x in pooled.items()},
               "auto": {"chosen": chosen, "median": float(np.median(auto)), "p95": float(np.percentile(auto, 95))},
               "seconds": time.time() - t}
    print("model            median   p95    max  (arcmin, over units x eyes x field x 3x3 eyebox)")
    for m, s in summary["residual_arcmin"].items():
        print(f"{m:15s} {s['median']:7.2f} {s['p95']:6.2f} {s['max']:6.1f}")
    print(f"auto            {summary['auto']['median']:7.2f} {summary['auto']['p95']:6.2f}   chose {chosen}")
    if a.json:
        Path(a.json).write_text(json.dumps({"summary": summary, "units": rows}) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
