"""Print the markdown tables of docs/calibration.md: every SPAAM model on the 11 real Itoh sessions,
within a session (leave-one-out) and across sessions (train on one, test on another).

    .venv/bin/python tools/itoh_table.py [../shared/data/itoh-hmd-calibration]

The dataset has no display measurement, so the eye models (eye, gc-eye) use the virtual screen of
the Base session's full DLT (pixel rows flipped to rows-down, image plane at 2 m: what
``--rows-up --display DATA/Base`` does) and are fitted to sessions 1-10, which Base is not part of.
Errors are per alignment, the length of the 2-D pixel error.
"""

import sys
from pathlib import Path

import numpy as np

from calibration.alignments import ITOH_SCREEN_PX, read_itoh_session
from calibration.spaam_validation import cross_session, cross_session_selected
from calibration.spaam import fit_eye, fit_full, fit_gc_eye, reprojection_rms_px, screen_from_projection

SESSIONS = [str(i) for i in range(1, 11)]


def main(root):
    root = Path(root)
    al = {s: read_itoh_session(root / s, rows_up=True) for s in ["Base"] + SESSIONS}
    base = al["Base"][0]
    scr = screen_from_projection(fit_full(base, loo=False).P, width_px=ITOH_SCREEN_PX[0], height_px=ITOH_SCREEN_PX[1],
                                 distance_m=2.0)
    sessions = {s: al[s][0] for s in SESSIONS}
    cross = {m: cross_session(sessions, m, screen=scr) for m in ("full", "eye", "gc-eye")}
    trained = {m: {s: np.median([r["rms_px"] for r in cross[m]["records"] if r["train"] == s]) for s in SESSIONS}
               for m in cross}

    print("| session | n | Ubitrack RMS | full RMS | full LOO | eye LOO | gc-eye LOO | full → others | eye → others "
          "| gc-eye → others |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for s in ["Base"] + SESSIONS:
        a, P = al[s]
        f = fit_full(a)
        cells = [s, str(len(a)), f"{reprojection_rms_px(P, a.q_px, a.X_m):.3f}", f"{f.rms_px:.3f}",
                 f"{f.loo_rms_px:.3f}"]
        if s == "Base":
            cells += ["(the screen)"] * 2 + ["-"] * 3
        else:
            cells += [f"{fit_eye(a, scr).loo_rms_px:.3f}", f"{fit_gc_eye(a, scr, 'left').loo_rms_px:.3f}"]
            cells += [f"{trained[m][s]:.3f}" for m in ("full", "eye", "gc-eye")]
        print("| " + " | ".join(cells) + " |")
    print()
    auto = cross_session_selected(sessions, screen=scr, candidates=["full", "eye", "gc-eye"])
    loo = cross_session(sessions, "auto", screen=scr)
    print("| model | median cross-session RMS (px) | worst (px) | pairs |")
    print("|---|---|---|---|")
    for name, r in [("full", cross["full"]), ("eye", cross["eye"]), ("gc-eye", cross["gc-eye"]),
                    ("auto, leave-one-out selection", loo), ("auto, cross-session selection (nested)", auto)]:
        print(f"| {name} | {r['median_px']:.3f} | {r['max_px']:.3f} | {r['n_pairs']} |")
    print()
    print("auto with leave-one-out selection chose: "
          + ", ".join(f"{s} {m}" for s, m in sorted({(r['train'], r['model']) for r in loo['records']},
                                                     key=lambda t: int(t[0]))))
    print("auto with cross-session selection chose, per test session: "
          + ", ".join(f"{k} {v}" for k, v in auto["chosen_per_test"].items()))


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else Path(__file__).resolve().parents[2] / "shared/data/itoh-hmd-calibration")
