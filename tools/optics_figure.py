#!/usr/bin/env python3
"""docs/optics-field.png: a simulated northstar unit's distortion field and how it changes across the
eyebox, true against measured (docs/calibration.md "Display models").

The station camera (640 x 480, about 12 arcmin per pixel) takes correspondence maps at six eyebox
positions per eye (``arcal station simulate --station`` with the test suite's grid station); the
eye-dependent model is fitted to them (``arcal calibrate display --optics eye-dependent``). Panels,
left eye, arrows in display px (scaled as the key says):

1. the true distortion as the design eye point sees it: where each pixel appears on the measured
   plane (the image's best similarity), minus the pixel;
2. the measured one, the same way;
3. the true change of what the eye sees between eye heights -4 mm and +4 mm (the pupil swim and
   parallax against the curved image);
4. the measured change;

and the residual after correction (measured against true, from a 3 x 3 grid of eye points across
+-4 mm) as a histogram, per model.

    .venv/bin/python tools/optics_figure.py --out docs/optics-field.png
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

STATION = """name = "figure-grid"
[camera]
width_px = 640
height_px = 480
focal_px = 280.0
principal_px = [320.6, 239.1]
[intrinsics]
images = 1
[display_measurement]
positions = ["-4mm,-4mm,0mm", "4mm,-4mm,0mm", "0mm,0mm,0mm", "-4mm,4mm,0mm", "4mm,4mm,0mm", "0mm,0mm,4mm"]
views = "maps"
map_noise_px = 0.3
camera_roll = "3deg"
[spaam]
alignments_per_eye = 8
depths = ["0.3m", "0.5m"]
"""


def _angle_arcmin(a, b):
    return np.degrees(np.arctan2(np.linalg.norm(np.cross(a, b), axis=-1), (a * b).sum(-1))) * 60


def main(argv=None) -> int:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import mrcal

    from arcal.calfile import display_from_dict
    from arcal.cli.main import main as arcal
    from arcal.profiles import headset_from_dict

    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--out", default="docs/optics-field.png")
    p.add_argument("--seed", type=int, default=4)
    a = p.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        (tmp / "st.toml").write_text(STATION)
        assert arcal(["station", "simulate", "--headset", "northstar", "--station", str(tmp / "st.toml"), "--out",
                      str(tmp / "cap"), "--seed", str(a.seed)]) == 0
        truth = json.loads((tmp / "cap" / "truth.json").read_text())
        K = np.array(truth["camera_K"])
        mrcal.cameramodel(intrinsics=("LENSMODEL_PINHOLE", np.array([K[0, 0], K[1, 1], K[0, 2], K[1, 2]])),
                          imagersize=(640, 480)).write(str(tmp / "cam.cameramodel"))
        fits = {}
        for m in ("plane", "distorted", "eye-dependent"):
            assert arcal(["calibrate", "display", str(tmp / "cap"), "--camera", str(tmp / "cam.cameramodel"), "--out",
                          str(tmp / f"{m}.json"), "--optics", m]) == 0
            fits[m] = display_from_dict(json.loads((tmp / f"{m}.json").read_text())["eyes"], source=m)
    h = headset_from_dict(truth["headset_profile"])
    true = h.true_display().left
    meas = fits["eye-dependent"].left
    E0 = h.design_eye_points_m()[0]
    g = np.stack(np.meshgrid(np.linspace(60, true.width_px - 60, 17), np.linspace(60, true.height_px - 60, 15)),
                 -1).reshape(-1, 2)
    cover = meas.optics.covers(g)

    common = meas.without_optics()  # both fields on one plane: the measured one (the image's best similarity)

    def field(scr, E):
        """Where each pixel appears on the common plane from E, minus the pixel (display px)."""
        return common.point_to_pixel(common.intersect(E, scr.seen_point(g, E))) - g

    dy = np.array([0.0, 0.004, 0.0])
    f_t, f_m = field(true, E0), field(meas, E0)
    c_t, c_m = field(true, E0 + dy) - field(true, E0 - dy), field(meas, E0 + dy) - field(meas, E0 - dy)
    s1 = 80.0 / max(np.linalg.norm(f_t, axis=1).max(), 1e-9)
    s2 = 80.0 / max(np.linalg.norm(c_t, axis=1).max(), 1e-9)
    panels = [("true distortion, design eye point", f_t, s1), ("measured (eye-dependent fit)", f_m, s1),
              ("true change, eye -4 mm to +4 mm in y", c_t, s2), ("measured change", c_m, s2)]
    fig, ax = plt.subplots(2, 3, figsize=(15, 8.5))
    for k, (title, v, scale) in enumerate(panels):
        A = ax[k // 2, k % 2]
        c = np.where(cover, "tab:blue", "0.7")
        A.quiver(g[:, 0], g[:, 1], v[:, 0] * scale, v[:, 1] * scale, color=c, angles="xy", scale_units="xy", scale=1,
                 width=0.004)
        A.set_xlim(0, true.width_px)
        A.set_ylim(true.height_px, 0)
        A.set_aspect("equal")
        A.set_title(f"{title}\n(arrows x{scale:.3g}; max {np.linalg.norm(v, axis=1).max():.1f} display px; grey: unseen)",
                    fontsize=9)
    res = {}
    for m, d in fits.items():
        errs = []
        for ox in (-0.004, 0.0, 0.004):
            for oy in (-0.004, 0.0, 0.004):
                E = E0 + [ox, oy, 0.0]
                gg = g[cover]
                errs.append(_angle_arcmin(true.seen_point(gg, E) - E, d.left.seen_point(gg, E) - E))
        res[m] = np.concatenate(errs)
    A = ax[0, 2]
    bins = np.logspace(-2, 2.5, 40)
    for m, e in res.items():
        A.hist(e, bins=bins, histtype="step", label=f"{m}: median {np.median(e):.2f}, p95 {np.percentile(e, 95):.2f}")
    A.set_xscale("log")
    A.set_xlabel("residual after correction (arcmin), 3 x 3 eye points across +-4 mm")
    A.legend(fontsize=8)
    A.set_title("measured against true, per model", fontsize=9)
    ax[1, 2].axis("off")
    ax[1, 2].text(0, 0.5, "northstar unit (simulated), left eye\nstation: 640 x 480 camera, 6 eyebox positions,\n"
                          "maps with 0.3 display px of decoder noise\n(tools/optics_figure.py)", fontsize=10)
    fig.tight_layout()
    fig.savefig(a.out, dpi=80)
    for m, e in res.items():
        print(f"{m:14s} median {np.median(e):.2f} p95 {np.percentile(e, 95):.2f} arcmin")
    print(f"wrote {a.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
