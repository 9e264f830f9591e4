"""Scoring photos: misalignment measured from images taken by a camera behind a headset.

Data flow: evaluation capture (:mod:`calibration.evaluation_capture`: photos with the display off
and on, mrcal camera models with their poses, the target's pose) -> dot detection (OpenCV,
:mod:`targets.detect`) in the display-off frame (the physical target) and in ``on - off`` (the
overlay) -> rays through mrcal's unprojection (any lens model) -> :func:`arcal.scoring.metrics_from_rays`.

The simulation is one producer of such captures (:func:`simulation.photos.write_simulated_photos`):
it renders the eye cameras' views with pyrender (:mod:`rendering.eyecam`) and writes them in the same
format, so the code that scores a real rig's photos is the code the simulation tests.
"""

from __future__ import annotations

import numpy as np

from arcal.conventions import EYES
from arcal.errors import InputError
from arcal.progress import progress, progress_done
from arcal.scoring import metrics_from_rays, summarise_metrics

__all__ = ["score_photos"]

def _pose(model):
    """(position_m (3,), R_head_cam (3, 3)) of an mrcal model whose reference frame is the headset."""
    import mrcal

    Rt = mrcal.Rt_from_rt(model.extrinsics_rt_fromref())  # ref (headset) -> camera: x_cam = R x + t
    R, t = Rt[:3], Rt[3]
    return -R.T @ t, R.T


def _rays(model, q_px, R_head_cam):
    """Unit rays (headset frame) through pixels of an mrcal model with axes ``R_head_cam``."""
    import mrcal

    v = mrcal.unproject(np.ascontiguousarray(q_px, dtype=float), *model.intrinsics(), normalize=True)
    return v @ R_head_cam.T


def _similarity_residual_px(expected_px, detected_px) -> float:
    """RMS residual (px) of ``detected_px`` after the best 2-D similarity (shift, rotation, scale) from
    ``expected_px``: what a small error of the camera's rotation or the target's distance cannot
    explain, chiefly the card's keystone, which depends on where the camera stands."""
    e = expected_px - expected_px.mean(0)
    d = detected_px - detected_px.mean(0)
    n = float(np.sum(e * e))
    s = float(np.sum(e * d)) / n
    t = float(np.sum(e[:, 0] * d[:, 1] - e[:, 1] * d[:, 0])) / n
    fit = e @ np.array([[s, -t], [t, s]]).T
    return float(np.sqrt(np.mean(np.sum((fit - d) ** 2, axis=1))))


#: A photo set contradicts its eyes' poses when its keystone residual exceeds this (px, several
#: times a dot detector's noise) and fits the other eye's pose at least this many times better.
SWAP_RESIDUAL_FLOOR_PX = 0.3
SWAP_RATIO = 3.0


def _check_eyes(keystone, source):
    """Refuse photos whose card is seen from the other eye's position: ``keystone[eye]`` lists
    (residual against the eye's own pose, residual against the other eye's pose) per view, in px.
    Near targets decide it (the keystone between the eyes falls with the square of the distance)."""
    flagged = []
    for e in EYES:
        own = float(np.sqrt(sum(a * a for a, _ in keystone[e])))
        other = float(np.sqrt(sum(b * b for _, b in keystone[e])))
        if own > SWAP_RESIDUAL_FLOOR_PX and own > SWAP_RATIO * other:
            flagged.append((e, own, other))
    if not flagged:
        return
    if len(flagged) == 2:
        (_, a, b), (_, c, d) = flagged
        raise InputError(f"the left and right photos look swapped: each eye's card fits the other eye's camera "
                         f"pose better ({b:.2f} and {d:.2f} px) than its own ({a:.2f} and {c:.2f} px)",
                         source=source, field="eyes")
    e, a, b = flagged[0]
    o = "right" if e == "left" else "left"
    raise InputError(f"the {e} photos contradict the {e} camera's pose: the card is seen as from the {o} eye "
                     f"({b:.2f} px against {a:.2f} px from its own pose); are they mirrored, or the {o} eye's?",
                     source=source, field=f"eyes.{e}")


def score_photos(capture, *, quiet: bool = False) -> list[dict]:
    """One scored row per view (mode, depth) of an :class:`~calibration.evaluation_capture.EvaluationCapture`.

    Before scoring, the physical card's keystone in each photo is checked against the eye's camera
    pose and the other eye's (:func:`_check_eyes`): mirrored photos or swapped eyes are refused,
    since they would be scored as plausible, wrong numbers."""
    import cv2
    import mrcal

    from targets.detect import detect_dots

    card = capture.card()
    measured = []
    keystone = {e: [] for e in EYES}
    for k, view in enumerate(capture.views):
        progress(f"scoring photos: {view.mode} at {view.depth_m:g} m ({k + 1}/{len(capture.views)})", quiet=quiet)
        X = card.features_m() @ view.T_head_target[:3, :3].T + view.T_head_target[:3, 3]
        models = {e: view.eyes[e].camera_model() for e in EYES}
        pos, Rs, dp, do = [], [], [], []
        for e in EYES:
            shot = view.eyes[e]
            model = models[e]
            off, on = shot.images()
            lens, intr = model.intrinsics()
            W, H = model.imagersize()
            if (off.shape[1], off.shape[0]) != (W, H):
                raise InputError(f"image is {off.shape[1]} x {off.shape[0]} px, its camera model says {W} x {H}",
                                 source=str(shot.display_off))
            p_cam = mrcal.transform_point_rt(model.extrinsics_rt_fromref(), X)
            if np.any(p_cam[:, 2] <= 0):
                raise InputError("the target lies behind this camera (check its extrinsics and T_head_target)",
                                 source=str(shot.camera), field="extrinsics")
            expected = mrcal.project(p_cam, lens, intr)
            phys = detect_dots(off, expected_px=expected, source=str(shot.display_off))
            overlay = cv2.subtract(on, off)  # what the display added
            over = detect_dots(overlay, expected_px=expected, source=f"{shot.display_on} minus {shot.display_off.name}")
            other = models["right" if e == "left" else "left"]
            p_other = mrcal.transform_point_rt(other.extrinsics_rt_fromref(), X)
            if np.all(p_other[:, 2] > 0):
                expected_other = mrcal.project(p_other, *other.intrinsics())
                keystone[e].append((_similarity_residual_px(expected, phys),
                                    _similarity_residual_px(expected_other, phys)))
            c, R = _pose(model)
            if e == "right" and c[0] <= pos[0][0]:
                raise InputError(f"the left eye's camera stands {1e3 * (pos[0][0] - c[0]):.1f} mm to the right of the "
                                 "right eye's (headset x is to the right): are the eyes swapped?",
                                 source=str(capture.folder / "evaluation.json"), field=f"views[{k}].eyes")
            pos.append(c)
            Rs.append(R)
            dp.append(_rays(model, phys, R))
            do.append(_rays(model, over, R))
        measured.append((view, X, pos, Rs, dp, do))
    from calibration.evaluation_capture import MANIFEST

    _check_eyes(keystone, str(capture.folder / MANIFEST))
    rows = []
    for view, X, pos, Rs, dp, do in measured:
        m = metrics_from_rays(pos, Rs, np.array(dp), np.array(do), view.fixation_m)
        row = {"mode": view.mode, "depth_m": view.depth_m, "scorer": "photos", **summarise_metrics(m, np.ones(len(X), bool))}
        row["offset_arcmin"] = m["offset_arcmin"]
        rows.append(row)
    progress_done(quiet=quiet)
    return rows
