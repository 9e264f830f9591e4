"""Print the markdown table of docs/calibration.md: every SPAAM model on the 11 real Itoh sessions.

    .venv/bin/python tools/itoh_table.py [../shared/data/itoh-hmd-calibration]

The display of that HMD is not measured in the dataset, so the models that need it (eye, gc-eye,
gc-eye-nc) use the virtual screen implied by the session's own full fit (its K and R at the fitted
centre): they then answer how well a 3-parameter eye explains the data once the screen is known.
"""

import sys
from pathlib import Path

import numpy as np

from arcal.display import VirtualScreen
from arcal.errors import DegenerateError
from arcal.eye import EyeModel
from calibration.alignments import read_itoh_session
from calibration.spaam import Alignments, fit_eye, fit_full, fit_gc_eye, reprojection_rms_px


def screen_from_full(fit, *, width_px=1280, height_px=1024, distance_m=2.0):
    """The virtual screen a full fit implies: its image plane at ``distance_m`` along the optical axis,
    square pixels of pitch ``distance_m / sqrt(fx fy)``, principal point at the foot of the eye's
    perpendicular (skew ignored). Needs rows counting downwards (fy > 0)."""
    K, R, C = fit.K, fit.R, fit.eye_position_m
    pitch = distance_m / np.sqrt(K[0, 0] * K[1, 1])
    Rs = R.T  # columns: camera x, y, z in the data's frame = screen x (columns), y (rows), z (away)
    foot = C + distance_m * Rs[:, 2]
    centre_px = np.array([(width_px - 1) / 2, (height_px - 1) / 2])
    centre = foot + (centre_px[0] - K[0, 2]) * pitch * Rs[:, 0] + (centre_px[1] - K[1, 2]) * pitch * Rs[:, 1]
    return VirtualScreen(centre, Rs, width_px, height_px, pitch)


def main(root):
    root = Path(root)
    print("| session | n | Ubitrack RMS (px) | full RMS | full LOO | full-DLT RMS | eye RMS | eye LOO | gc-eye RMS | gc-eye LOO |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for s in ["Base"] + [str(i) for i in range(1, 11)]:
        al, P = read_itoh_session(root / s)
        full = fit_full(al)
        dlt = fit_full(al, refine=False)
        cells = [s, str(len(al)), f"{reprojection_rms_px(P, al.q_px, al.X_m):.3f}", f"{full.rms_px:.3f}",
                 f"{full.loo_rms_px:.3f}", f"{dlt.rms_px:.3f}"]
        try:
            # the dataset's rows count upwards; flip them (1024-px-high screen) for a right-handed screen
            alf = Alignments(np.c_[al.q_px[:, 0], 1023.0 - al.q_px[:, 1]], al.X_m)
            scr = screen_from_full(fit_full(alf, loo=False))
            e = fit_eye(alf, scr)
            g = fit_gc_eye(alf, scr, "left", EyeModel())
            cells += [f"{e.rms_px:.3f}", f"{e.loo_rms_px:.3f}", f"{g.rms_px:.3f}", f"{g.loo_rms_px:.3f}"]
        except (DegenerateError, ValueError) as exc:
            cells += [f"({exc})"] * 4
        print("| " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else Path(__file__).resolve().parents[2] / "shared/data/itoh-hmd-calibration")
