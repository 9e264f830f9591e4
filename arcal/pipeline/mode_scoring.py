"""Alignment evaluation: every mode at every depth, scored analytically and from rendered images.

Data flow: calibration file -> render configurations (:mod:`arcal.modes`) -> renderer and eye
cameras (:mod:`rendering.eyecam`) -> scorer (:mod:`arcal.scoring`) -> scored rows (``results``) for
the report.
"""

from __future__ import annotations

import io
import time
import zlib
from dataclasses import dataclass, field

import numpy as np

from arcal.conventions import RAD_TO_ARCMIN
from arcal.display import Display
from arcal.modes import RenderConfig
from arcal.progress import progress, progress_done
from arcal.scoring import METRIC_KEYS, analytic_pixels, metrics_from_pixels, summarise_metrics
from arcal.viewer import StereoViewer

__all__ = ["Evaluation", "evaluate", "METRIC_KEYS", "DEFAULT_DRAWS", "SCORER_AGREEMENT_MAX_PX",
           "SCORER_AGREEMENT_MEAN_PX"]


@dataclass
class Evaluation:
    records: list  # the scored rows (report.json's ``results``)
    pictures: dict = field(default_factory=dict)  # (mode, depth) -> PNG bytes (left | right composites)
    timings_s: dict = field(default_factory=dict)
    display_arcmin_per_px: float = float("nan")


def _png(img) -> bytes:
    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(img).save(buf, format="PNG")  # zlib level 6; optimize=True: 5x the time for 2 % smaller
    return buf.getvalue()


def _picture(composites, dots_px, dot_radius_px, size=110) -> bytes:
    """Per eye: the eye camera's view, and a zoom on the top-left dot where the displayed dot and the
    physical one either coincide or show their misalignment (OpenCV: area-averaged thumbnail,
    Lanczos zoom; black beyond the image)."""
    import cv2

    tiles = []
    for c, q, r in zip(composites, dots_px, dot_radius_px):
        H, W = c.shape[:2]
        s = min(size / W, size / H, 1.0)
        tiles.append(cv2.resize(c, (max(1, round(W * s)), max(1, round(H * s))), interpolation=cv2.INTER_AREA))
        half = int(max(3 * r, 8))
        x, y = int(round(q[0][0])), int(round(q[0][1]))
        crop = np.zeros((2 * half, 2 * half) + c.shape[2:], np.uint8)
        x0, y0, x1, y1 = max(x - half, 0), max(y - half, 0), min(x + half, W), min(y + half, H)
        if x1 > x0 and y1 > y0:
            crop[y0 - (y - half):y1 - (y - half), x0 - (x - half):x1 - (x - half)] = c[y0:y1, x0:x1]
        tiles.append(cv2.resize(crop, (size, size), interpolation=cv2.INTER_LANCZOS4))
    h = max(t.shape[0] for t in tiles)
    tiles = [np.pad(t, ((0, h - t.shape[0]), (0, 4), (0, 0)), constant_values=255) for t in tiles]
    return _png(np.hstack(tiles))


def _rendered_scores(display_images, physical, cams, true_display, expected, P, scored, supersample, transmittance,
                     dot_radius_px):
    """The rendered scorer's work after the renders (no OpenGL: :func:`evaluate`'s worker thread):
    returns ``(metrics, features found by both scorers, picture PNG or None)``; ``physical`` is the fixation's future of
    :func:`rendering.eyecam.detect_physical`, queued before on the same thread."""
    from rendering.eyecam import finish_eye_views

    rv = finish_eye_views(display_images, physical.result(), cams, true_display, expected=expected,
                          supersample=supersample, transmittance=transmittance)
    m_re = metrics_from_pixels(cams, rv.phys_px, rv.overlay_px, P)
    found = scored & np.isfinite(m_re["disparity_error_signed_arcmin"])
    picture = _picture(rv.composite, rv.phys_px, dot_radius_px) if dot_radius_px is not None and found.any() else None
    return m_re, found, picture


#: The agreement the rendered and analytic scorers must reach (display pixels); rows over it are marked.
SCORER_AGREEMENT_MAX_PX = 0.1
SCORER_AGREEMENT_MEAN_PX = 0.02

#: Tracker-noise draws per (mode, depth): the sd of a mean over 16 draws is a quarter of
#: one draw's.
DEFAULT_DRAWS = 16


def _over_draws(rows: list[dict]) -> dict:
    """The metrics of several draws of one (mode, depth): means, and the 2.5-97.5 % range of the
    per-draw |disparity error|. Unscored draws (no feature on the display) are left out and counted."""
    ok = [r for r in rows if r.get("disparity_error_arcmin") is not None]
    out = dict(rows[0])
    out["n_draws"] = len(rows)
    if not ok:
        out["disparity_error_ci95_arcmin"] = None
        return out
    for key in METRIC_KEYS + ("disparity_error_signed_arcmin", "depth_error_signed_mm"):
        out[key] = float(np.mean([r[key] for r in ok]))
    d = np.array([r["disparity_error_arcmin"] for r in ok])
    out["disparity_error_ci95_arcmin"] = [float(np.percentile(d, 2.5)), float(np.percentile(d, 97.5))]
    out["n_draws_scored"] = len(ok)
    return out


def evaluate(configs: dict[str, RenderConfig], *, true_viewer: StereoViewer, true_display: Display, depths_m,
             card=None, seed: int = 0, rendered: bool = True, px_per_display_px: float = 3.0,
             supersample: int = 4, transmittance: float = 0.6, target_xy_m=(0.0, 0.0), quiet: bool = False,
             pictures: bool = True, draws: int = DEFAULT_DRAWS, on_analytic=None) -> Evaluation:
    """Score each configuration at each depth on the card target (fixated at its centre).

    Each (mode, depth) is scored by the analytic scorer over ``draws`` seeded draws of the eye
    tracker's noise (one draw for the modes without a tracker): the row's metrics are the means of
    the per-draw values, ``disparity_error_ci95_arcmin`` the 2.5-97.5 % range of the per-draw
    ``disparity_error_arcmin``. The rendered scorer (``rendered``) renders the first draw once and
    is compared with the analytic scorer on that draw (``scorer_disagreement_px``); its own
    numbers are under ``rendered``. Draws come from a stream per (seed, mode, depth), so a row does
    not change when other modes or depths are added. ``on_analytic(rows)``: called once every
    (mode, depth) is scored analytically, before the renders, with ``{mode, depth_m, metrics...}``
    per row: the rows' metrics as they will be (``arcal demo`` has its results plot made meanwhile)."""
    from rendering.eyecam import eye_cameras
    from targets.card import CardTarget

    card = card or CardTarget()
    if not (isinstance(draws, int) and 1 <= draws <= 10000):
        from arcal.errors import ArcalValueError

        raise ArcalValueError(f"draws must be a whole number from 1 to 10000, got {draws!r}")
    scr = true_display.left
    arcmin_px = float(scr.pitch_m / scr.distance_from(np.zeros(3)) * RAD_TO_ARCMIN)
    ev = Evaluation([], display_arcmin_per_px=arcmin_px)
    t_render = t_analytic = 0.0
    n_steps = len(depths_m) * len(configs)
    k = 0
    # The rendered scorer: the renders here (one OpenGL context), the rest of each (mode, depth) -
    # box filter, overlay, composite, dots, metrics, picture - in one worker thread while the next
    # renders (arcal.workers). Finished in order, one behind: the same rows and pictures.
    pool = behind = None
    if rendered:
        from arcal.workers import render_worker

        pool = render_worker("scoring")

    def finish(rec, an, m_an, fut):
        m_re, found, picture = fut.result()
        rec["rendered"] = summarise_metrics(m_re, found)
        rec.update(an)
        # disagreement of the two scorers: the same feature's misalignment, in display pixels
        if found.any():
            diff = np.linalg.norm(m_re["offset_arcmin"] - m_an["offset_arcmin"], axis=-1)[:, found] / arcmin_px
            rec["scorer_disagreement_px"] = float(diff.max())
            rec["scorer_disagreement_mean_px"] = float(diff.mean())
            rec["scorers_agree"] = bool(diff.max() <= SCORER_AGREEMENT_MAX_PX
                                        and diff.mean() <= SCORER_AGREEMENT_MEAN_PX)
            if not rec["scorers_agree"]:
                rec["scorer_note"] = (f"the rendered and analytic scorers differ by up to {diff.max():.2f} display px "
                                      f"(mean {diff.mean():.3f}), over the {SCORER_AGREEMENT_MAX_PX:g} px (max) / "
                                      f"{SCORER_AGREEMENT_MEAN_PX:g} px (mean) the report promises: the dots span "
                                      f"few display pixels here")
        else:
            rec["scorer_disagreement_px"] = rec["scorer_disagreement_mean_px"] = None
            rec["scorers_agree"] = None
        rec["scorer"] = "rendered"  # the analytic draws, checked against one rendered draw
        if picture is not None:
            ev.pictures[(rec["mode"], rec["depth_m"])] = picture
        ev.records.append(rec)

    # 1. the analytic scorer, every (mode, depth): fast, and what the rows' metrics are
    plan = []  # per depth: (T, P, cams, [(cfg, rec, an, E, phys, over, scored, m_an)])
    for depth in depths_m:
        T = np.eye(4)
        T[:3, 3] = [target_xy_m[0], target_xy_m[1], -float(depth)]
        P = T[:3, 3].copy()
        gaze, cams = eye_cameras(true_viewer, P, true_display, target_radius_m=card.bounding_radius_m(),
                                 px_per_display_px=px_per_display_px)
        X = card.features_m() @ T[:3, :3].T + T[:3, 3]
        pairs = []
        for mode, cfg in configs.items():
            if not rendered:
                k += 1
                progress(f"scoring: {mode} at {depth:g} m ({k}/{n_steps})", quiet=quiet)
            t0 = time.perf_counter()
            rng = np.random.default_rng([int(seed), zlib.crc32(mode.encode()), int(round(float(depth) * 1e6))])
            noisy = cfg.tracker_noise_rad > 0 and cfg.follows_tracker
            rows = []
            for j in range(draws if noisy else 1):
                Ej = cfg.points_m(gaze, P, rng)
                phys_j, _, over_j, on_j = analytic_pixels(cfg, Ej, cams, true_display, X)
                m_j = metrics_from_pixels(cams, phys_j, over_j, P)
                rows.append(summarise_metrics(m_j, on_j.all(axis=0)))
                if j == 0:  # the draw the rendered scorer renders
                    E, phys, over, on, m_an = Ej, phys_j, over_j, on_j, m_j
            t_analytic += time.perf_counter() - t0
            rec = {"mode": mode, "depth_m": float(depth), "eye_points_m": E, "notes": list(cfg.notes)}
            an = _over_draws(rows)
            rec["analytic"] = an
            if not rendered:
                rec.update(an)
                rec["scorer"] = "analytic"
                ev.records.append(rec)
            pairs.append((cfg, rec, an, E, phys, over, on.all(axis=0), m_an))
        plan.append((T, P, cams, pairs))
    if on_analytic is not None:
        # the rows' metrics are the analytic scorer's (the rendered one checks them): known now
        on_analytic([{"mode": rec["mode"], "depth_m": rec["depth_m"], **an}
                     for _, _, _, pairs in plan for _, rec, an, *_ in pairs])
    # 2. the rendered scorer, one draw of each (mode, depth)
    try:
        for T, P, cams, pairs in (plan if rendered else ()):
            from rendering.eyecam import CardScene, detect_physical, render_display_images, render_physical

            scene, physical = CardScene(card, T), None
            for cfg, rec, an, E, phys, over, scored, m_an in pairs:
                k += 1
                progress(f"scoring: {rec['mode']} at {rec['depth_m']:g} m ({k}/{n_steps})", quiet=quiet)
                t0 = time.perf_counter()
                if physical is None:  # the physical view depends on the fixation only: once per depth
                    physical = pool.submit(detect_physical, [render_physical(scene, c) for c in cams], expected_px=phys)
                disp = render_display_images(scene, cfg, E, supersample=supersample)
                fut = pool.submit(_rendered_scores, disp, physical, cams, true_display, (phys, over), P, scored,
                                  supersample, transmittance, [card.dot_radius_m / np.linalg.norm(P - c.position_m)
                                                               * c.K[0, 0] for c in cams] if pictures else None)
                if behind is not None:
                    finish(*behind)
                behind = (rec, an, m_an, fut)
                t_render += time.perf_counter() - t0
        if behind is not None:
            t0 = time.perf_counter()
            finish(*behind)
            t_render += time.perf_counter() - t0
    finally:
        if pool is not None:
            pool.shutdown(wait=True, cancel_futures=True)
    progress_done(quiet=quiet)
    ev.timings_s = {"scoring_analytic": t_analytic, "scoring_rendered": t_render}
    return ev
