"""``arcal bench``: speed against error for everything arcal computes, side by side.

Each record: ``task``, ``method``, ``seconds`` (median per operation), ``error``, ``error_unit``,
``n`` (samples timed) with their spread ``seconds_min``, ``seconds_median``, ``seconds_max`` (a
record timed once says so: ``n`` = 1 and all three equal), and where the project has a target,
``target_seconds`` (or ``target_ratio``) and ``meets_target``. Timings are over repetitions on this
machine; errors are against a reference path or the simulated truth, for the path that is timed.
"""

from __future__ import annotations

import math
import tempfile
import time
from pathlib import Path

import numpy as np

from arcal.conventions import EYES
from arcal.progress import progress, progress_done

__all__ = ["run_bench", "TARGETS", "bench_plot_png"]

#: The project's targets on a 2-core machine (seconds per operation), and ratios.
TARGETS = {
    ("gc-update", "scalar"): 10e-6,
    ("gc-update", "batch"): 1 / 5e6,  # >= 10 M eye-frames/s = 5 M frames of both eyes
    ("disparity-map-512", "batch"): 50e-3,
    ("spaam", "full-dlt"): 100e-6,
    ("spaam", "full-refine"): 2e-3,
    ("spaam", "eye"): 50e-6,
    # rendered scoring per (mode, depth): a budget of 3 CPU s per (unit, user) with rendered
    # scoring, less the 1 CPU s of the analytic path, over the demo's 4 modes x 4 depths
    ("scoring", "rendered"): 2.0 / 16,
    # SPAAM with its validation at n = 10,000; 1e7 GC frames; CPU s per sweep task
    ("spaam", "auto-10000"): 1.0,
    ("gc-update", "batch-1e7"): 1.0,
    ("sweep-task", "analytic"): 1.0,
    ("sweep-task", "rendered"): 3.0,
    # one hour of 1000 Hz gaze replayed (CPU seconds, the file left out)
    ("gaze-replay-1h-1000Hz", "closed-form"): 2.0,
}
#: 2 Dask workers at least this much faster than one on a 2-core machine
SWEEP_SPEEDUP_TARGET = 1.7
#: working memory of 1e7 GC frames beyond the output arrays
GC_1E7_MEMORY_TARGET_MB = 500.0


def _times(fn, n: int, *, warm: int = 2) -> list:
    """``n`` timed calls of ``fn`` after ``warm`` untimed ones (seconds each)."""
    for _ in range(warm):
        fn()
    ts = []
    for _ in range(n):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return ts


def _spread(samples, per: float = 1.0) -> dict:
    """``n`` and min/median/max of timed samples, each divided by ``per`` (operations per sample)."""
    a = np.asarray(samples, float) / per
    return {"n": int(a.size), "seconds_min": float(a.min()), "seconds_median": float(np.median(a)),
            "seconds_max": float(a.max())}


def _rec(task, method, seconds, error, unit, n, *, samples=None, per: float = 1.0, target_seconds=None, **extra):
    """One record. ``samples``: the timed samples (seconds each, ``per`` operations each); without
    them ``seconds`` is a single sample."""
    spread = _spread(samples if samples is not None else [seconds * per], per)
    r = {"task": task, "method": method, "seconds": spread["seconds_median"] if samples is not None else seconds,
         "error": error, "error_unit": unit, **spread}
    if per != 1:
        r["operations_per_sample"] = per
    elif samples is None and n != 1:
        r["operations"] = n  # a single timing of n operations
    t = TARGETS.get((task, method), target_seconds)
    if t is not None:
        r["target_seconds"] = t
        r["meets_target"] = bool(r["seconds"] <= t)
    r.update(extra)
    return r


def _gc_update(records, quick):
    from arcal.eye import no_parallax_point
    from arcal.gc_update import GCUpdater
    from arcal.profiles import load_headset, load_user

    h, u = load_headset("hololens1"), load_user("atypical")
    v, d = u.viewer(), h.true_display()
    g = GCUpdater(v, d)
    rng = np.random.default_rng(0)

    def reference(Gs):
        """The screen methods' matrices at N(theta) (float64), (n, 2, 4, 4) each."""
        rv = np.empty((len(Gs), 2, 4, 4))
        rp = np.empty_like(rv)
        for i in range(len(Gs)):
            for k, e in enumerate(EYES):
                N = no_parallax_point(v.centers_m[k], Gs[i, k, 0], Gs[i, k, 1], v.models[k], e)
                rv[i, k], rp[i, k] = d.screen(e).gl_view(N), d.screen(e).gl_projection(N)
        return rv, rp

    G = rng.uniform(-0.6, 0.6, (64, 2, 2))
    rv, rp = reference(G)
    V, P = g.update_batch(G, dtype=np.float64)
    err_b = max(float(np.abs(V - rv).max()), float(np.abs(P - rp).max()))
    err_s = 0.0
    for i in range(len(G)):
        s = g.update(*G[i, 0], *G[i, 1])
        for k in range(2):
            err_s = max(err_s, np.abs(GCUpdater.as_matrix(s[2 * k]) - rv[i, k]).max(),
                        np.abs(GCUpdater.as_matrix(s[2 * k + 1]) - rp[i, k]).max())
    n = 500 if quick else 5000
    th = G[0]
    ts = _times(lambda: g.update(th[0, 0], th[0, 1], th[1, 0], th[1, 1]), n)
    records.append(_rec("gc-update", "scalar", None, float(err_s), "matrix entry (float64)", n, samples=ts))
    nb = 1_000_000 if not quick else 400_000
    GB = rng.uniform(-0.6, 0.6, (nb, 2, 2))
    # the timed path: float32 output, the default engine (compiled at this size); its error measured
    # on the same path: the float32 output of frames from GB against the screen methods in float64
    out = (np.ones((nb, 2, 4, 4), np.float32), np.ones((nb, 2, 4, 4), np.float32))  # touched: no page faults timed
    idx = np.linspace(0, nb - 1, 256).astype(int)
    ref_v, ref_p = reference(GB[idx])
    scale = max(float(np.abs(ref_v).max()), float(np.abs(ref_p).max()))
    for engine in ("auto", "numpy"):
        ts = _times(lambda: g.update_batch(GB, out=out, engine=engine), 3 if quick else 7, warm=1)
        V32, P32 = out
        err32 = max(float(np.abs(V32[idx].astype(float) - ref_v).max()), float(np.abs(P32[idx].astype(float) - ref_p).max()))
        records.append(_rec("gc-update", "batch" if engine == "auto" else "batch-numpy", None, err32,
                            "matrix entry (float32 output vs float64 screen methods)", nb, samples=ts, per=nb,
                            eye_frames_per_s=2 * nb / float(np.median(ts)), float64_error=float(err_b),
                            largest_entry=scale, error_frames=len(idx), threads=2,
                            engine="compiled (arcal.gc_kernel)" if engine == "auto" else "numpy chunks",
                            target_seconds=TARGETS[("gc-update", "batch")]))
    # the same frames as gaze directions: the trig-free kernel (arcal.gc_kernel.direction_gc_frames)
    from arcal.conventions import gaze_direction

    UB = gaze_direction(GB[..., 0], GB[..., 1])
    ts = _times(lambda: g.update_batch(gaze_dir=UB, out=out), 3 if quick else 7, warm=1)
    V32, P32 = out
    err32 = max(float(np.abs(V32[idx].astype(float) - ref_v).max()), float(np.abs(P32[idx].astype(float) - ref_p).max()))
    Vd, Pd = g.update_batch(gaze_dir=gaze_direction(G[..., 0], G[..., 1]), dtype=np.float64)
    err_bd = max(float(np.abs(Vd - rv).max()), float(np.abs(Pd - rp).max()))
    records.append(_rec("gc-update", "batch-dir", None, err32, "matrix entry (float32 output vs float64 screen methods)",
                        nb, samples=ts, per=nb, eye_frames_per_s=2 * nb / float(np.median(ts)),
                        float64_error=err_bd, largest_entry=scale, error_frames=len(idx), threads=2,
                        engine="compiled, gaze as visual-axis directions (no trigonometry in the loop)",
                        target_seconds=TARGETS[("gc-update", "batch")]))
    out = V32 = P32 = UB = None  # the 1e7 run below needs the memory
    _gc_1e7(records, quick, g, reference)
    _gc_optics(records, quick)


def _working_memory_mb(fn) -> float:
    """Peak of Python/numpy allocations (tracemalloc) during ``fn()``, MB."""
    import tracemalloc

    tracemalloc.start()
    try:
        fn()
        return tracemalloc.get_traced_memory()[1] / 2 ** 20
    finally:
        tracemalloc.stop()


def _gc_optics(records, quick):
    """The GC update with the display's optics over 1e6 frames (``gc-optics-1e6``, northstar): the
    plane-only batch (views and projections) against the same batch writing each frame's eye
    offsets too, the warp mesh's per-frame input (``update_batch(eye_offsets_out=...)``), timed in the
    same rounds; target: at most twice the plane-only time. The error: the 65-vertex warp mesh
    (:class:`arcal.optics.WarpMesh`, bilinear between vertices, float32 eye offsets) against the
    float64 per-pixel inverse of the optics at 300 display pixels of 200 of the frames, in arcmin."""
    from arcal.gc_update import GCUpdater
    from arcal.optics import WarpMesh, arcmin_per_px
    from arcal.profiles import load_headset, load_user

    h, u = load_headset("northstar"), load_user("average")
    d, v = h.true_display(), u.viewer()
    g = GCUpdater(v, d)
    ref = h.design_eye_points_m()
    meshes = [WarpMesh.from_screen(s, ref[i]) for i, s in enumerate(d.screens)]
    n = 1_000_000
    rng = np.random.default_rng(2)
    th, tv = rng.uniform(-0.5, 0.5, (n, 2)), rng.uniform(-0.4, 0.4, (n, 2))
    U = np.stack([np.sin(th) * np.cos(tv), -np.sin(tv), -np.cos(th) * np.cos(tv)], -1)
    out = (np.ones((n, 2, 4, 4), np.float32), np.ones((n, 2, 4, 4), np.float32))
    offsets = np.empty((n, 2, 3), np.float32)

    def plane():
        g.update_batch(gaze_dir=U, out=out)

    def with_optics():
        g.update_batch(gaze_dir=U, out=out, eye_offsets_out=offsets, eye_reference_m=ref)

    plane()
    with_optics()
    ts = {"plane": [], "optics": []}
    for _ in range(3 if quick else 7):
        ts["plane"] += _times(plane, 1, warm=0)
        ts["optics"] += _times(with_optics, 1, warm=0)
    ratio = float(np.median(ts["optics"]) / np.median(ts["plane"]))
    errs = []
    qs = rng.uniform([0, 0], [d.left.width_px - 1, d.left.height_px - 1], (300, 2))
    for k in np.linspace(0, n - 1, 200).astype(int):
        for e, scr in enumerate(d.screens):
            E = offsets[k, e].astype(np.float64) + ref[e]
            exact = scr.optics.apparent_px(scr.without_optics(), qs, E)
            errs.append(np.linalg.norm(meshes[e].sample(qs, offsets[k, e]) - exact, axis=1) * arcmin_per_px(scr, E))
    errs = np.concatenate(errs)
    t = np.asarray(ts["optics"])
    records.append(_rec("gc-optics-1e6", "mesh-offsets", None, float(errs.max()),
                        "arcmin (warp mesh vs float64 per-pixel inverse)", len(t), samples=t,
                        target_seconds=2.0 * float(np.median(ts["plane"])), plane_only_seconds=float(np.median(ts["plane"])),
                        plane_only_samples=ts["plane"], ratio_to_plane_only=ratio, ratio_target=2.0,
                        error_median_arcmin=float(np.median(errs)), error_p99_arcmin=float(np.percentile(errs, 99)),
                        mesh_vertices=list(meshes[0].q_px.shape[:2]), frames=n))


def _gc_1e7(records, quick, g, reference):
    """1e7 frames of both eyes into given float32 arrays (2.56 GB, touched before: fresh memory's page
    faults are the allocator's, not the update's), the gaze as angles (``batch-1e7``) and as
    visual-axis directions (``batch-1e7-dir``, the kernel without trigonometry), against the store
    floor: a numpy copy of the output's bytes (the views into the projections and back), timed in
    the same rounds, so a slower spell of the shared machine slows all three. The direction form's
    target: at most ``floor_ratio_target`` times the floor. Errors: the float32 output of 256 of the
    timed frames against the screen methods in float64 (``reference``). --quick times 1e6 and
    states the projection of the per-frame rate instead."""
    from arcal.conventions import gaze_direction

    floor_ratio_target = 2.0
    n = 1_000_000 if quick else 10_000_000
    G = np.random.default_rng(1).uniform(-0.6, 0.6, (n, 2, 2))
    U = np.empty((n, 2, 3))
    for a in range(0, n, 1_000_000):  # in chunks: no temporaries the size of the run
        U[a:a + 1_000_000] = gaze_direction(G[a:a + 1_000_000, :, 0], G[a:a + 1_000_000, :, 1])
    V, P = out = (np.ones((n, 2, 4, 4), np.float32), np.ones((n, 2, 4, 4), np.float32))

    def floor():
        np.copyto(P, V)
        np.copyto(V, P)

    runs = {"angles": lambda: g.update_batch(G, out=out), "directions": lambda: g.update_batch(gaze_dir=U, out=out),
            "floor": floor}
    for fn in runs.values():  # untimed: the kernels loaded, each array once through the caches
        fn()
    ts = {k: [] for k in runs}
    for _ in range(3 if quick else 5):  # rounds of all three, so that the ratios compare like with like
        for k, fn in runs.items():
            ts[k] += _times(fn, 1, warm=0)
    idx = np.linspace(0, n - 1, 256).astype(int)
    ref_v, ref_p = reference(G[idx])
    largest = max(float(np.abs(ref_v).max()), float(np.abs(ref_p).max()))
    nz_v, nz_p = ref_v != 0, ref_p != 0

    def errors(run):
        """Max abs error of the float32 entries, and the largest per-entry relative error."""
        run()
        ev, ep = np.abs(V[idx].astype(float) - ref_v), np.abs(P[idx].astype(float) - ref_p)
        rel = max(float((ev[nz_v] / np.abs(ref_v[nz_v])).max()), float((ep[nz_p] / np.abs(ref_p[nz_p])).max()))
        return max(float(ev.max()), float(ep.max())), rel

    scale = 1e7 / n
    floor_s = np.asarray(ts["floor"]) * scale
    common = dict(frames_timed=n, projected_from_frames=n if quick else None, output_gb=2 * V.nbytes / 1e9, threads=2,
                  store_floor_seconds=float(np.median(floor_s)), store_floor_seconds_min=float(floor_s.min()),
                  store_floor_samples=floor_s.tolist(), store_floor="numpy copy of the output's bytes (np.copyto)",
                  largest_entry=largest, error_frames=len(idx))
    unit = "matrix entry (float32 output vs float64 screen methods)"
    for form, method in (("angles", "batch-1e7"), ("directions", "batch-1e7-dir")):
        err, rel = errors(runs[form])
        mem = _working_memory_mb(runs[form])
        t = np.asarray(ts[form]) * scale
        ratio = float(np.median(t) / np.median(floor_s))
        extra = dict(error_relative_to_largest_entry=err / largest, error_relative_per_entry_max=rel,
                     working_memory_mb=mem, working_memory_target_mb=GC_1E7_MEMORY_TARGET_MB,
                     ratio_to_store_floor=ratio, ratio_to_store_floor_best=float(t.min() / floor_s.min()),
                     ratio_to_store_floor_rounds=(np.asarray(ts[form]) / np.asarray(ts["floor"])).tolist(),
                     gaze_input="angles [theta_h, theta_v] (cos, sin per eye)" if form == "angles"
                     else "visual-axis directions (no trigonometry in the loop)")
        if form == "directions":  # judged against the floor measured in the same rounds
            extra.update(target_seconds=floor_ratio_target * float(np.median(floor_s)), target_ratio=floor_ratio_target)
        r = _rec("gc-update", method, None, err, unit, len(t), samples=t, **common, **extra)
        r["meets_target"] = bool(r["meets_target"] and mem <= GC_1E7_MEMORY_TARGET_MB)
        records.append(r)


def _disparity_map(records, quick):
    from arcal.disparity import vergence_error_arcmin, vergence_error_fast_arcmin
    from arcal.perception import FIXATION_THRESHOLD_ARCMIN
    from arcal.viewer import StereoViewer

    v = StereoViewer.from_ipd(0.064)
    ecc = np.radians(np.linspace(-60, 60, 512))[None, :]
    r = np.linspace(0.2, 3.0, 512)[:, None]
    P = np.stack(np.broadcast_arrays(r * np.sin(ecc), 0 * r * ecc, -r * np.cos(ecc)), -1)

    from arcal.modes import PREDICT_MODES

    # every mode the map draws, at the demo's virtual image distance (2 m) and at infinity
    for mode in PREDICT_MODES:
        for d in (2.0, math.inf):
            def run(mode=mode, d=d):
                e = vergence_error_fast_arcmin(v, P, mode, screen_distance_m=d)
                return e, np.abs(e) / FIXATION_THRESHOLD_ARCMIN

            ts = _times(run, 3 if quick else 9, warm=1)
            sub = P[::37, ::37]
            ref = vergence_error_arcmin(v, sub, mode, screen_distance_m=d)
            err = float(np.nanmax(np.abs(run()[0][::37, ::37] - ref)))
            method = "batch" if (mode, d) == ("conventional", math.inf) else f"{mode} (d {d:g} m)"
            records.append(_rec("disparity-map-512", method, None, err, "arcmin vs the general path", 1, samples=ts,
                                target_seconds=TARGETS[("disparity-map-512", "batch")], mode=mode,
                                screen_distance_m=d))


def _spaam(records, quick):
    from arcal.eye import EyeModel
    from arcal.profiles import load_headset, load_user
    from simulation.users import simulate_alignments, spread_points
    from calibration.spaam import (dlt, eye_point_linear, fit_gc_eye, fit_gc_eye_nc, refine_projection,
                                   rotation_center_estimate, SpaamFit)

    h, u = load_headset("hololens1"), load_user("atypical")
    d, v = h.true_display(), u.viewer()
    rng = np.random.default_rng(1)
    X = spread_points(v, d, "left", 20, [0.5, 0.8, 1.1, 1.5, 2.0], rng)
    al = simulate_alignments(v, d, "left", X, rng, noise_px=2.0)
    C = v.centers_m[0]
    avg = EyeModel()
    n = 100 if quick else 1000

    def centre_err(E, kind):
        fit = SpaamFit(kind, np.zeros((3, 4)), E, 0.0, 0.0, 20)
        return float(np.linalg.norm(rotation_center_estimate(fit, avg, "left") - C) * 1e3)

    from calibration.spaam import decompose_projection

    ts = _times(lambda: dlt(al.q_px, al.X_m), n)
    P0, _ = dlt(al.q_px, al.X_m)
    records.append(_rec("spaam", "full-dlt", None, centre_err(decompose_projection(P0)[2], "full"), "mm (|C - C_true|)",
                        n, samples=ts))
    ts = _times(lambda: refine_projection(P0, al.q_px, al.X_m), max(n // 10, 20))
    P1 = refine_projection(P0, al.q_px, al.X_m)
    records.append(_rec("spaam", "full-refine", None, centre_err(decompose_projection(P1)[2], "full"),
                        "mm (|C - C_true|)", len(ts), samples=ts))
    ts = _times(lambda: eye_point_linear(al.q_px, al.X_m, d.left), n)
    E, _, _ = eye_point_linear(al.q_px, al.X_m, d.left)
    records.append(_rec("spaam", "eye", None, centre_err(E, "eye"), "mm (|C - C_true|)", n, samples=ts))
    ts = _times(lambda: fit_gc_eye(al, d.left, "left", avg, loo=False), 10 if quick else 50)
    g = fit_gc_eye(al, d.left, "left", avg, loo=False)
    records.append(_rec("spaam", "gc-eye", None, float(np.linalg.norm(g.eye_position_m - C) * 1e3), "mm (|C - C_true|)",
                        len(ts), samples=ts))
    # gc-eye-nc needs gaze-held alignments (fixating SPAAM cannot see nc): 20 at +-30 deg
    Xh = spread_points(v, d, "left", 20, [0.5, 0.7, 1.0], rng)
    ecc = np.radians(rng.choice([-30, 30], size=20))
    F = np.column_stack([0.6 * np.sin(ecc), np.zeros(20), -0.6 * np.cos(ecc)])
    alh = simulate_alignments(v, d, "left", Xh, rng, noise_px=2.0, F_m=F)
    ts = _times(lambda: fit_gc_eye_nc(alh, d.left, "left", u.model, loo=False, refuse=False), 5 if quick else 20)
    f = fit_gc_eye_nc(alh, d.left, "left", u.model, loo=False, refuse=False)
    records.append(_rec("spaam", "gc-eye-nc", None, abs(f.nc_m - u.model.nc_m) * 1e3, "mm (|nc - nc_true|)",
                        len(ts), samples=ts, centre_error_mm=float(np.linalg.norm(f.eye_position_m - C) * 1e3)))
    # SPAAM as `calibrate spaam` runs it (every model, each validated by leave-one-out, the best
    # chosen) on 10,000 alignments of one eye: the closed-form leave-one-out's scale
    from calibration.spaam import fit_auto, rotation_center_estimate as rce

    X10 = spread_points(v, d, "left", 10_000, [0.5, 0.8, 1.1, 1.5, 2.0], rng)
    al10 = simulate_alignments(v, d, "left", X10, rng, noise_px=2.0)
    ts = _times(lambda: fit_auto(al10, screen=d.left, eye="left", model=avg), 2 if quick else 5, warm=1)
    best, fits10, _ = fit_auto(al10, screen=d.left, eye="left", model=avg)
    records.append(_rec("spaam", "auto-10000", None, float(np.linalg.norm(rce(best, avg, "left") - C) * 1e3),
                        "mm (|C - C_true|)", len(ts), samples=ts, chosen=best.model,
                        validation={k: f.loo_method for k, f in fits10.items()}, n_alignments=10_000))


def _station(records, quick, workdir: Path):
    """Camera intrinsics (mrcal, OpenCV) and the display measurement on a simulated capture."""
    import cv2
    import mrcal

    from arcal.profiles import load_headset, load_station, load_user
    from calibration.camera import calibrate_camera
    from calibration.capture import load_capture, read_image
    from calibration.display import measure_display
    from simulation.station import simulate_station
    from targets.charuco import detect_charuco

    h, u, st = load_headset("hololens1"), load_user("atypical"), load_station()
    truth = simulate_station(h, u, st, workdir / "cap", seed=3, quiet=True)
    cap = load_capture(workdir / "cap")
    dets = [detect_charuco(read_image(p), cap.intrinsics_board) for p in cap.intrinsics_images]
    cal = calibrate_camera(dets, cap.intrinsics_board, cap.camera_size_px)
    K = np.asarray(truth["camera_K"])
    dist_true = np.asarray(truth["camera_distortion_opencv"], float)
    W, H = cap.camera_size_px
    gu, gv = np.meshgrid(np.linspace(0.05, 0.95, 7) * (W - 1), np.linspace(0.05, 0.95, 5) * (H - 1))
    q = np.stack([gu.ravel(), gv.ravel()], -1)
    # the true camera's rays (its OpenCV lens, mrcal's exact unprojection of that model) at 2 m
    p = mrcal.unproject(q, "LENSMODEL_OPENCV5", np.r_[K[0, 0], K[1, 1], K[0, 2], K[1, 2], dist_true], normalize=True)
    p = p / p[:, 2:3] * 2.0
    e_mr = np.linalg.norm(mrcal.project(p, *cal.model.intrinsics()) - q, axis=1)
    oc = cal.opencv
    Ko = np.array([[oc["fx"], 0, oc["cx"]], [0, oc["fy"], oc["cy"]], [0, 0, 1]])
    qo, _ = cv2.projectPoints(p, np.zeros(3), np.zeros(3), Ko, np.asarray(oc["distortion"], float))
    e_oc = np.linalg.norm(qo.reshape(-1, 2) - q, axis=1)
    records.append(_rec("camera-intrinsics", "mrcal", cal.seconds, float(np.sqrt(np.mean(e_mr ** 2))),
                        "px RMS vs the true camera (7x5 grid, 2 m)", 1, rms_px=cal.rms_px, true_lens="OpenCV5 " + str(dist_true.tolist())))
    records.append(_rec("camera-intrinsics", "opencv", oc["seconds"], float(np.sqrt(np.mean(e_oc ** 2))),
                        "px RMS vs the true camera (7x5 grid, 2 m)", 1, rms_px=oc["rms_px"]))
    t0 = time.perf_counter()
    m = measure_display(cap, cal.model)
    t = time.perf_counter() - t0
    d_true = np.mean([truth["display"][e]["distance_m"] for e in EYES])
    records.append(_rec("display-measurement", "triangulation", t, abs(m.distance_m - d_true) / d_true * 100,
                        "% of d", 1, includes="pattern detection in 10 views and both screen fits"))


def _scoring_and_render(records, quick):
    from arcal.gc_update import GCUpdater
    from arcal.modes import TrackerSettings, build_render_configs
    from arcal.profiles import load_headset, load_user
    from arcal.scoring import analytic_pixels, metrics_from_pixels
    from rendering.cameras import MatrixCamera
    from rendering.context import get_renderer
    from rendering.eyecam import CardScene, display_roi, eye_cameras, physical_views, render_eye_views, sub_screen
    from targets.card import CardTarget

    h, u = load_headset("hololens1"), load_user("atypical")
    tv, td = u.viewer(), h.true_display()
    cfgs = build_render_configs(["conventional", "gaze-contingent"], nominal=h.nominal_display(), true_viewer=tv,
                                true_display=td, ipd_setting_m=u.ipd_setting_m, tracker=TrackerSettings(0.0))
    card = CardTarget()
    cfg = cfgs["gaze-contingent"]
    arcmin_px = float(td.left.pitch_m / td.left.distance_from(np.zeros(3)) * 180 * 60 / math.pi)
    # the demo's scene: the card at 0.5, 1, 1.5 and 2 m. The set-up both scorers share (eye
    # cameras at the true N(theta), the renderer's eye points) is made once per depth, not timed.
    t_an, t_re, diffs = [], [], []
    nr = 2 if quick else 5
    for depth in (0.5, 1.0, 1.5, 2.0):
        T = np.eye(4)
        T[:3, 3] = [0, 0, -depth]
        P = T[:3, 3].copy()
        scene = CardScene(card, T)
        X = scene.features_m()
        gaze, cams = eye_cameras(tv, P, td, target_radius_m=card.bounding_radius_m(), px_per_display_px=3.0)
        E = cfg.points_m(gaze, P)

        def analytic():
            phys, _, over, _ = analytic_pixels(cfg, E, cams, td, X)
            return metrics_from_pixels(cams, phys, over, P), phys, over

        t_an += _times(analytic, 30 if quick else 200)
        m_an, phys, over = analytic()

        def rendered():
            # as evaluate() scores a depth: its physical views once, then each mode's overlay; a
            # (mode, depth) here carries a quarter of the physical views (the demo scores 4 modes)
            t0 = time.perf_counter()
            pv = physical_views(scene, cams, expected_px=phys)
            t_phys = time.perf_counter() - t0
            t0 = time.perf_counter()
            rv = render_eye_views(scene, cfg, E, cams, td, expected=(phys, over), physical=pv)
            m = metrics_from_pixels(cams, rv.phys_px, rv.overlay_px, P)
            return m, t_phys / 4 + (time.perf_counter() - t0)

        rendered()
        for _ in range(nr):
            m_re, t = rendered()
            t_re.append(t)
        diffs.append(np.linalg.norm(m_re["offset_arcmin"] - m_an["offset_arcmin"], axis=-1) / arcmin_px)
    diff = np.concatenate([d.ravel() for d in diffs])
    records.append(_rec("scoring", "analytic", None, 0.0, "display px (reference)", len(t_an), samples=t_an,
                        unit_of_work="(mode, depth), both eyes, 4 features; samples over the 4 depths"))
    rec = _rec("scoring", "rendered", None, float(np.mean(diff)), "display px (mean |rendered - analytic|)", len(t_re),
               samples=t_re, max_error=float(diff.max()), target_error_px=0.02,
               unit_of_work="(mode, depth), both eyes: a quarter of the depth's physical views, the mode's overlay, "
                            "detection",
               times_analytic=float(np.median(t_re) / np.median(t_an)))
    rec["meets_target"] = bool(rec["meets_target"] and diff.mean() <= 0.02)
    records.append(rec)
    depth = 1.0
    T = np.eye(4)
    T[:3, 3] = [0, 0, -depth]
    scene = CardScene(card, T)
    gaze, cams = eye_cameras(tv, T[:3, 3], td, target_radius_m=card.bounding_radius_m())

    # one rendered display frame per mode: full 1280 x 720, and the card's region of interest only
    r = get_renderer()
    scr = h.nominal_display().left
    W, H = scr.width_px, scr.height_px
    upd = {m: GCUpdater(c.viewer, c.display) for m, c in cfgs.items()}

    def matrices(mode, roi):
        """The mode-dependent work of a frame: eye point and matrices (GC: the per-frame update)."""
        c = cfgs[mode]
        if c.eye_points == "gaze-contingent":
            vl, pl, _, _ = upd[mode].update(*gaze[0], *gaze[1])
            Vm, Pm = GCUpdater.as_matrix(vl), GCUpdater.as_matrix(pl)
            Em = None
        else:
            Em = c.points_m(gaze, T[:3, 3])[0]
            Vm, Pm = c.display.left.gl_view(Em), c.display.left.gl_projection(Em)
        size = (W, H)
        if roi:
            if Em is None:
                Em = c.viewer.no_parallax_points_for_gaze_m(gaze)[0]
            s = c.display.left
            box = display_roi(s, Em, scene.corners_m())
            sub = sub_screen(s, box, 1)
            Vm, Pm, size = sub.gl_view(Em), sub.gl_projection(Em), (box[2], box[3])
        return Vm, Pm, size

    def frame(mode, roi):
        Vm, Pm, size = matrices(mode, roi)
        node = scene.overlay_scene.add(MatrixCamera(Pm), pose=np.linalg.inv(Vm))
        img = r.render(scene.overlay_scene, node, size)
        scene.overlay_scene.remove_node(node)
        return img

    nf = 8 if quick else 30
    times = {(m, roi): [] for m in cfgs for roi in (False, True)}
    for m in cfgs:
        for roi in (False, True):
            frame(m, roi)
    # Full frames: the two modes alternate frame by frame at one size (so drifts of the machine hit
    # both alike), the order within a pair alternating too; each pair gives one ratio of frame times.
    reps = 40 if quick else 150
    order = list(cfgs)
    ratios = []
    for i in range(reps):
        pair = {}
        for m in (order if i % 2 == 0 else order[::-1]):
            t0 = time.perf_counter()
            frame(m, False)
            pair[m] = time.perf_counter() - t0
            times[(m, False)].append(pair[m])
        ratios.append(pair["gaze-contingent"] / pair["conventional"])
    # Regions of interest differ in size between modes: timed in blocks of one mode.
    for _ in range(4 if quick else 10):
        for m in cfgs:
            frame(m, True)
            for _ in range(max(nf // 4, 2)):
                t0 = time.perf_counter()
                frame(m, True)
                times[(m, True)].append(time.perf_counter() - t0)
    for (m, roi), ts in times.items():
        records.append(_rec("render", m + ("-roi" if roi else ""), None, float("nan"), "-", len(ts), samples=ts,
                            size_px="card region" if roi else f"{W}x{H}"))
    # The measured ratio: the median over interleaved pairs, with its spread and a bootstrap 95 %
    # interval of that median; the target (GC costs at most 1 % more per frame) is met when the
    # interval's upper end is at most 1.01, so noise cannot pass it.
    r = np.asarray(ratios)
    boot = np.median(np.random.default_rng(0).choice(r, size=(2000, r.size)), axis=1)
    ci = [float(np.percentile(boot, 2.5)), float(np.percentile(boot, 97.5))]
    gc_t = times[("gaze-contingent", False)]
    rec = _rec("render", "gc-over-conventional", None, float(np.median(r)),
               "ratio of frame times (gc / conventional, median of interleaved pairs)", len(gc_t), samples=gc_t,
               target_ratio=1.01, meets_target=bool(ci[1] <= 1.01), ratio_min=float(r.min()),
               ratio_median=float(np.median(r)), ratio_max=float(r.max()), ratio_ci95=ci, n_pairs=int(r.size),
               ratio_of_medians=float(np.median(gc_t) / np.median(times[("conventional", False)])))
    records.append(rec)


def _demo(records, quick, workdir: Path):
    """``arcal demo`` as a user runs it (a new process through the ``arcal`` program's entry,
    :func:`arcal.cli.main.console_main`: start-up and exit counted), wall seconds, 3 runs (1 with
    ``--quick``); the stages from the report's ``timings_s`` of the median run."""
    import json
    import subprocess
    import sys

    out = workdir / "demo"
    cmd = [sys.executable, "-c", "import sys; from arcal.cli.main import console_main; sys.exit(console_main())",
           "demo", "--out", str(out), "--force"]
    runs = []
    for _ in range(1 if quick else 3):
        t0 = time.perf_counter()
        subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        runs.append((time.perf_counter() - t0, json.loads((out / "report.json").read_text())["timings_s"]))
    totals = [t for t, _ in runs]
    stages = sorted(runs, key=lambda r: r[0])[len(runs) // 2][1]
    for k, v in stages.items():
        records.append(_rec("demo", k, float(v), float("nan"), "-", 1))
    records.append(_rec("demo", "total", float(np.median(totals)), float("nan"), "-", len(totals), samples=totals,
                        target_seconds=6.0, includes="the arcal process's start-up (python, imports), every stage "
                                                     "and its exit"))


def _sweep_spec(rendered: bool, n_users: int, n_units: int = 1):
    from arcal.modes import SCORE_MODES
    from arcal.pipeline.sweep import SweepSpec
    from arcal.profiles import load_headset, load_station

    return SweepSpec(headset=load_headset("hololens1"), n_users=n_users, n_units=n_units, seed=0,
                     modes=tuple(SCORE_MODES), depths_m=(0.5, 1.0, 2.0), rendered=rendered, station=load_station())


def _sweep_camera(workdir: Path) -> Path:
    """The bench's sweeps' station camera (``.cameramodel``), calibrated once per bench run."""
    from arcal.pipeline.sweep import calibrate_sweep_camera
    from arcal.profiles import load_station

    p = workdir / "sweep-camera" / "station.cameramodel"
    if not p.exists():
        p.parent.mkdir(parents=True, exist_ok=True)
        calibrate_sweep_camera(load_station(), p.parent, seed=0)
    return p


def sweep_task_seconds(camera_path: str, rendered: bool, k: int) -> dict:
    """CPU and wall seconds of ``k`` sweep tasks (users 1..k of unit 0) in this process after one
    untimed task, as a Dask worker runs them: set up by :func:`arcal.pipeline.sweep.warm_process`,
    one thread for BLAS and OpenCV (:func:`arcal.pipeline.sweep.run_task`)."""
    from arcal.pipeline.sweep import run_task, warm_process

    cam = Path(camera_path).read_text()
    warm_process()
    spec = _sweep_spec(rendered, n_users=k + 1)
    run_task(spec, cam, 0, 0)  # warm: the renderer's framebuffers, the kernels' caches
    cpu, wall = [], []
    for user in range(1, k + 1):
        c0, t0 = time.process_time(), time.perf_counter()
        run_task(spec, cam, 0, user)
        cpu.append(time.process_time() - c0)
        wall.append(time.perf_counter() - t0)
    return {"cpu": cpu, "wall": wall}


def _sweep_task(records, quick, workdir: Path):
    """CPU seconds of one sweep task (unit, user: simulate the station, calibrate, score 4 modes x 3
    depths), in a fresh process set up as a Dask worker is (LP_NUM_THREADS=1: Mesa's llvmpipe
    single-threaded, as :class:`arcal.pipeline.sweep.DaskEngine` starts its workers)."""
    import json
    import os
    import subprocess
    import sys

    from arcal.pipeline.sweep import worker_environ

    cam = _sweep_camera(workdir)
    env = {**os.environ, **worker_environ(1)}
    k = 3 if quick else 6
    for rendered in (False, True):
        code = ("import json, sys; from arcal.pipeline.bench import sweep_task_seconds; "
                f"print(json.dumps(sweep_task_seconds({str(cam)!r}, {rendered}, {k})))")
        out = subprocess.run([sys.executable, "-c", code], env=env, check=True, capture_output=True, text=True).stdout
        res = json.loads(out.strip().splitlines()[-1])
        records.append(_rec("sweep-task", "rendered" if rendered else "analytic", None, float("nan"), "-",
                            len(res["cpu"]), samples=res["cpu"],
                            seconds_kind="CPU seconds of the process (all its threads) per task",
                            wall_seconds_median=float(np.median(res["wall"])), unit_of_work="(unit, user): "
                            "hololens1, station simulated and calibrated, 4 modes x 3 depths scored",
                            process="fresh, as a Dask worker: LP_NUM_THREADS=1, one BLAS thread"))


def _sweep_speedup(records, quick, workdir: Path):
    """Tasks only (submit to last result) of the same analytic sweep on a LocalCluster of 1 and of
    2 single-threaded workers, started once each and warm: a warm-up pair (1, 2), not counted, then
    runs alternating 2, 1, 1, 2, 2, 1 ..., so that drifts of the machine hit both alike. The
    speed-up: the ratio of the medians."""
    from dataclasses import replace

    from arcal.pipeline.sweep import DaskEngine, run_sweep

    cam = _sweep_camera(workdir).read_text()
    n_tasks = 4 if quick else 8
    pairs = 1 if quick else 3
    times = {1: [], 2: []}
    engines = {w: DaskEngine(workers=w) for w in (1, 2)}
    try:
        for i in range(pairs + 1):  # the first pair warms both clusters' workers: not counted
            for w in ((1, 2) if i % 2 == 0 else (2, 1)):
                spec = _sweep_spec(False, n_users=n_tasks, n_units=1)
                spec = replace(spec, seed=100 + i)  # new tasks each run, alike for both
                res = run_sweep(spec, workdir / f"sweep-{w}-{i}", engine="dask", quiet=True, camera_text=cam,
                                dask_engine=engines[w], write_results=False)
                if i:
                    times[w].append(res["seconds"]["tasks_only"])
    finally:
        for e in engines.values():
            e.close()
    up = float(np.median(times[1]) / np.median(times[2]))
    r = _rec("sweep-dask", "2 workers vs 1", None, float("nan"), "-", len(times[2]), samples=np.asarray(times[2]) / n_tasks,
             seconds_kind="wall seconds per task with 2 workers", speed_up=up, target_speed_up=SWEEP_SPEEDUP_TARGET,
             one_worker_seconds_per_task=[t / n_tasks for t in times[1]],
             two_workers_seconds_per_task=[t / n_tasks for t in times[2]], tasks_per_run=n_tasks)
    r["meets_target"] = bool(up >= SWEEP_SPEEDUP_TARGET)
    records.append(r)


#: 32 analytic tasks on 2 Dask workers finish in at most this share of the serial wall time.
SWEEP_ENGINES_TARGET = 0.8


def _sweep_engines(records, quick, workdir: Path):
    """``arcal sweep`` as a user runs it (a fresh process, the station camera calibrated, every
    output written) on 32 analytic tasks (16 users x 2 units of hololens1), ``--engine serial``
    against ``--engine dask --workers 2``, alternating (serial, dask), (dask, serial), ... so that
    the machine's drifts hit both alike; the ratio of the median wall times."""
    import json
    import subprocess
    import sys

    walls = {"serial": [], "dask": []}
    starts = []
    pairs = 1 if quick else 2
    for i in range(pairs):
        for eng in (("serial", "dask") if i % 2 == 0 else ("dask", "serial")):
            out = workdir / f"sweep-engines-{eng}-{i}"
            cmd = [sys.executable, "-m", "arcal.cli.main", "sweep", "--headset", "hololens1", "--users", "16",
                   "--units", "2", "--analytic-only", "--engine", eng, "--workers", "2", "--seed", str(200 + i),
                   "--out", str(out), "--json"]
            w0 = time.perf_counter()
            r = subprocess.run(cmd, capture_output=True, text=True)
            walls[eng].append(time.perf_counter() - w0)
            if r.returncode != 0:
                raise RuntimeError(f"arcal sweep --engine {eng} failed: {r.stderr.strip().splitlines()[-1:]}")
            if eng == "dask":
                starts.append(json.loads(r.stdout)["seconds"].get("cluster_start"))
    ratio = float(np.median(walls["dask"]) / np.median(walls["serial"]))
    r = _rec("sweep-engines", "32 tasks, dask 2 workers vs serial", float(np.median(walls["dask"])), float("nan"), "-",
             len(walls["dask"]), samples=walls["dask"], seconds_kind="wall seconds of the whole command (dask)",
             serial_seconds=walls["serial"], dask_seconds=walls["dask"], wall_ratio=ratio,
             target_wall_ratio=SWEEP_ENGINES_TARGET, dask_cluster_start_seconds=starts,
             unit_of_work="32 analytic (unit, user) tasks, camera calibration and outputs included")
    r["meets_target"] = bool(ratio <= SWEEP_ENGINES_TARGET)
    records.append(r)


def _gaze_replay(records, quick):
    """One hour of 1000 Hz gaze (3,600,000 frames; ``--quick``: ten minutes, 600,000 frames, and the
    record's name says so) through the gaze-contingent replay under the record's contract (display =
    tracker = 1000 Hz, 20 ms latency, hold, no noise), one core: the true gaze solve, the strategy,
    the vergence error per frame, the static baseline and the summary; ``seconds`` (and the CPU
    target) leave the file out. The same trace is then written to CSV (:func:`write_trace`) and, in
    interleaved rounds, read by a bare ``pyarrow.csv.read_csv`` (inferred types, the floor of reading
    the file), by :func:`read_trace`, and replayed end to end from the file (read, solve, replay,
    summary): CPU seconds with pyarrow's threads, their ratios to the bare read against the
    targets (1.5x for the reader, 4x for the job and for simulating and writing the trace). Error:
    the closed-form path against the renderer's GC update matrices on 100 k frames."""
    import pyarrow.csv as pacsv

    from arcal.gaze.replay import prepare_trace, replay
    from arcal.gaze.trace import GazeTrace, read_trace, simulate_trace, write_trace
    from arcal.profiles import load_headset, load_user

    read_ratio_target, job_ratio_target, write_ratio_target = 1.5, 4.0, 4.0
    v, d = load_user("average").viewer(), load_headset("hololens1").true_display()
    n_s = 600.0 if quick else 3600.0
    task = "gaze-replay-10min-1000Hz-quick" if quick else "gaze-replay-1h-1000Hz"
    rounds = 2 if quick else 3
    c0 = time.process_time()
    trace = simulate_trace(n_s, 1000.0, seed=0)
    simulate_cpu = time.process_time() - c0
    kw = dict(display_rate_hz=1000.0, tracker_rate_hz=1000.0, latency_s=0.02, strategy="hold")
    walls, cpus = [], []
    for _ in range(rounds):
        w0, c0 = time.perf_counter(), time.process_time()
        replay(prepare_trace(trace, v), d, **kw).summary()
        walls.append(time.perf_counter() - w0)
        cpus.append(time.process_time() - c0)
    sub = GazeTrace(trace.t_s[:100_000], trace.fixation_m[:100_000], trace.event_code[:100_000])
    ps = prepare_trace(sub, v)
    a, b = replay(ps, d, **kw).error_arcmin, replay(ps, d, path="gc-update", **kw).error_arcmin
    err = float(np.nanmax(np.abs(a - b)))
    w0 = time.perf_counter()
    replay(ps, d, path="gc-update", **kw)
    t_gc = (time.perf_counter() - w0) * len(trace) / len(sub)
    cpu_filter = []  # the same trace with a predicting strategy and a noisy tracker
    for _ in range(2):
        c0 = time.process_time()
        replay(prepare_trace(trace, v), d, **{**kw, "strategy": "filter", "tracker_noise_rad": math.radians(0.27)}).summary()
        cpu_filter.append(time.process_time() - c0)

    def timed(fn):
        w0, c0 = time.perf_counter(), time.process_time()
        out = fn()
        return out, time.perf_counter() - w0, time.process_time() - c0

    with tempfile.TemporaryDirectory(prefix="arcal-bench-gaze-") as tmp:
        path = Path(tmp) / "trace.csv"
        _, write_wall, write_cpu = timed(lambda: write_trace(path, trace))
        file_bytes = path.stat().st_size
        back = read_trace(path)
        exact = bool(np.array_equal(back.t_s.view(np.uint64), trace.t_s.view(np.uint64))
                     and np.array_equal(back.fixation_m.view(np.uint64), trace.fixation_m.view(np.uint64))
                     and np.array_equal(back.event_code, trace.event_code))
        del back
        steps = {"bare": lambda: pacsv.read_csv(str(path)), "reader": lambda: read_trace(path),
                 "job": lambda: replay(prepare_trace(read_trace(path), v), d, **kw).summary()}
        got = {k: [] for k in steps}
        for i in range(rounds + 1):  # the first round warms the page cache and the imports: not counted
            for k in (list(steps) if i % 2 == 0 else list(steps)[::-1]):
                _, w, c = timed(steps[k])
                if i:
                    got[k].append((w, c))
    med = {k: (float(np.median([x[0] for x in v_])), float(np.median([x[1] for x in v_]))) for k, v_ in got.items()}
    bare_cpu = med["bare"][1]
    read_ratio = med["reader"][1] / bare_cpu
    job_ratio = med["job"][1] / bare_cpu
    write_ratio = (simulate_cpu + write_cpu) / bare_cpu
    t = float(np.median(walls))
    target = 2.0 * len(trace) / 3_600_000  # the 1 h target, per frame
    extra = {}
    if quick:
        extra["quick"] = (f"a {n_s / 60:g}-minute trace ({len(trace):,} frames), not the 1 h of the target; "
                          "the CPU target is the 1 h one scaled by the frames")
    records.append(_rec(task, "closed-form", t, err, "arcmin vs the GC update path", len(trace), samples=walls,
                        target_seconds=target, meets_target=bool(np.median(cpus) <= target), cpu_seconds_min=min(cpus),
                        cpu_seconds_median=float(np.median(cpus)), target_judged_on="the median CPU seconds",
                        cpu_seconds_samples=cpus, frames_per_s=len(trace) / t, gc_update_path_seconds=t_gc,
                        filter_noisy_cpu_seconds_min=min(cpu_filter), trace_duration_s=n_s, n_frames=len(trace),
                        trace_file_bytes=file_bytes, csv_round_trip_exact=exact,
                        ratios_judged_on="CPU seconds (pyarrow's threads included), medians of interleaved rounds",
                        bare_pyarrow_read_cpu_seconds=[x[1] for x in got["bare"]],
                        bare_pyarrow_read_wall_seconds=[x[0] for x in got["bare"]],
                        read_trace_cpu_seconds=[x[1] for x in got["reader"]],
                        read_trace_wall_seconds=[x[0] for x in got["reader"]],
                        read_ratio_to_bare_pyarrow=read_ratio, target_read_ratio=read_ratio_target,
                        meets_read_ratio_target=bool(read_ratio <= read_ratio_target),
                        end_to_end_cpu_seconds=[x[1] for x in got["job"]],
                        end_to_end_wall_seconds=[x[0] for x in got["job"]],
                        end_to_end_includes="read_trace, prepare_trace, replay, summary (no process start-up)",
                        end_to_end_ratio_to_bare_pyarrow=job_ratio, target_end_to_end_ratio=job_ratio_target,
                        meets_end_to_end_ratio_target=bool(job_ratio <= job_ratio_target),
                        simulate_cpu_seconds=simulate_cpu, write_trace_cpu_seconds=write_cpu,
                        write_trace_wall_seconds=write_wall, simulate_and_write_ratio_to_bare_pyarrow=write_ratio,
                        target_simulate_and_write_ratio=write_ratio_target,
                        meets_simulate_and_write_ratio_target=bool(write_ratio <= write_ratio_target), **extra))


#: ``arcal calibrate camera`` on OpenCV's photos within this many times the plain OpenCV
#: script's CPU seconds
CALIBRATE_CAMERA_RATIO_TARGET = 3.0
#: The plain OpenCV script ``arcal calibrate camera`` is compared with: the photos' chessboard corners
#: (findChessboardCorners, cornerSubPix), then one calibrateCamera (no warp, uncertainty or
#: cross-validation). Its argument: the photos' glob.
_OPENCV_CAMERA_SCRIPT = """
import glob, sys
import cv2
import numpy as np
objp = np.zeros((6 * 9, 3), np.float32)
objp[:, :2] = np.mgrid[0:9, 0:6].T.reshape(-1, 2) * 0.025
crit = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 30, 0.001)
obj, img = [], []
for p in sorted(glob.glob(sys.argv[1])):
    g = cv2.imread(p, cv2.IMREAD_GRAYSCALE)
    ok, c = cv2.findChessboardCorners(g, (9, 6), None)
    if ok:
        obj.append(objp)
        img.append(cv2.cornerSubPix(g, c, (11, 11), (-1, -1), crit))
rms, K, dist, rvecs, tvecs = cv2.calibrateCamera(obj, img, g.shape[::-1], None, None)
print(len(img), rms)
"""


def _calibrate_camera(records, quick, workdir: Path):
    """``arcal calibrate camera --images --board --out`` on OpenCV's 13 sample photos (Debian's
    opencv-doc, or the folder in ARCAL_OPENCV_SAMPLES) against the plain OpenCV script
    (:data:`_OPENCV_CAMERA_SCRIPT`), each a new process (start-up, imports and exit counted), CPU
    seconds (user + system, from the children's resource usage), runs interleaved (arcal, script,
    arcal, ...) so that drifts of the machine hit both alike; the ratio of the medians against
    :data:`CALIBRATE_CAMERA_RATIO_TARGET`. Every run's model file is compared: the same bytes."""
    import hashlib
    import os
    import resource
    import subprocess
    import sys

    folder = Path(os.environ.get("ARCAL_OPENCV_SAMPLES", "/usr/share/doc/opencv-doc/examples/data"))
    if len(sorted(folder.glob("left[0-9][0-9].jpg"))) != 13:
        records.append(_rec("calibrate-camera", "arcal", float("nan"), float("nan"), "-", 0,
                            skipped=f"OpenCV's 13 sample photos left01..left14.jpg are not in {folder} (opencv-doc)"))
        return
    images = str(folder / "left[0-9][0-9].jpg")
    board = workdir / "opencv-board.toml"
    board.write_text('kind = "chessboard"\ncorners = [9, 6]\nsquare = "25mm"\n')
    model = workdir / "opencv-left.cameramodel"
    arcal_cmd = [sys.executable, "-c", "import sys; from arcal.cli.main import console_main; sys.exit(console_main())",
                 "calibrate", "camera", "--images", images, "--board", str(board), "--out", str(model), "--force"]
    script_cmd = [sys.executable, "-c", _OPENCV_CAMERA_SCRIPT, images]

    def cpu_seconds(cmd) -> float:
        before = resource.getrusage(resource.RUSAGE_CHILDREN)
        subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
        return (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)

    n = 3 if quick else 5
    arcal_s, script_s, models = [], [], set()
    for i in range(n):
        for which in (("arcal", "script") if i % 2 == 0 else ("script", "arcal")):
            if which == "arcal":
                arcal_s.append(cpu_seconds(arcal_cmd))
                models.add(hashlib.sha256(model.read_bytes()).hexdigest())
            else:
                script_s.append(cpu_seconds(script_cmd))
    ratio = float(np.median(arcal_s) / np.median(script_s))
    kind = "CPU seconds (user + system) of a new process"
    records.append(_rec("calibrate-camera", "OpenCV script", None, float("nan"), "-", n, samples=script_s,
                        seconds_kind=kind, includes="findChessboardCorners + cornerSubPix on 13 photos, one "
                                                    "calibrateCamera; python's start-up and imports"))
    r = _rec("calibrate-camera", "arcal", None, float("nan"), "-", n, samples=arcal_s, seconds_kind=kind,
             ratio_to_opencv_script=ratio, target_ratio=CALIBRATE_CAMERA_RATIO_TARGET,
             ratios=[a / s for a, s in zip(arcal_s, script_s)], model_files_identical=len(models) == 1,
             includes="the arcal program's start-up and exit, detection, mrcal's solve with the board warp, "
                      "calibrateCamera on the same corners, the projection uncertainty and the cross-validation")
    r["meets_target"] = bool(ratio <= CALIBRATE_CAMERA_RATIO_TARGET)
    records.append(r)


def run_bench(*, quick: bool = False, quiet: bool = False) -> list[dict]:
    records: list[dict] = []
    with tempfile.TemporaryDirectory(prefix="arcal-bench-") as tmp:
        work = Path(tmp)
        steps = [("gc-update", lambda: _gc_update(records, quick)),
                 ("disparity map", lambda: _disparity_map(records, quick)),
                 ("spaam", lambda: _spaam(records, quick)),
                 ("station", lambda: _station(records, quick, work)),
                 ("scoring and rendering", lambda: _scoring_and_render(records, quick)),
                 ("demo", lambda: _demo(records, quick, work)),
                 ("calibrate camera (OpenCV's photos)", lambda: _calibrate_camera(records, quick, work)),
                 ("sweep task", lambda: _sweep_task(records, quick, work)),
                 ("sweep speed-up (Dask, 1 and 2 workers)", lambda: _sweep_speedup(records, quick, work)),
                 ("sweep engines (32 tasks, Dask against serial)", lambda: _sweep_engines(records, quick, work)),
                 ("gaze replay", lambda: _gaze_replay(records, quick))]
        for i, (name, fn) in enumerate(steps):
            progress(f"bench: {name} ({i + 1}/{len(steps)})", quiet=quiet)
            fn()
    progress_done(quiet=quiet)
    return records


def bench_plot_png(records) -> bytes:
    """Time (log x) against error, one point per method, one panel per task."""
    import matplotlib.pyplot as plt

    def plottable(r):
        return r["error"] is not None and math.isfinite(r["error"]) and r["seconds"] > 0

    tasks = [t for t in dict.fromkeys(r["task"] for r in records) if any(plottable(r) for r in records if r["task"] == t)]
    cols = 3
    rows = math.ceil(len(tasks) / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, 3.4 * rows), squeeze=False)
    for ax, task in zip(axes.ravel(), tasks):
        rs = [r for r in records if r["task"] == task and plottable(r)]
        for r in rs:
            ax.scatter([r["seconds"]], [r["error"]], s=40)
            ax.annotate(r["method"], (r["seconds"], r["error"]), fontsize=8, xytext=(4, 4), textcoords="offset points")
            t = r.get("target_seconds")
            if t:
                ax.axvline(t, color="red", ls=":", lw=1)
        ax.set_xscale("log")
        ax.set_title(task, fontsize=10)
        ax.set_xlabel("seconds per operation (log)")
        ax.set_ylabel(rs[0]["error_unit"] if rs else "", fontsize=8)
        ax.grid(True, which="both", alpha=0.3)
    for ax in axes.ravel()[len(tasks):]:
        ax.axis("off")
    fig.tight_layout()
    from arcal.figures import figure_png

    return figure_png(fig, dpi=100, tight=False)
