"""``arcal demo`` and ``arcal score``: the station end to end, then the evaluation report.

demo: simulate the station captures (pyrender) -> calibrate the camera (mrcal) -> measure the
display -> SPAAM on the simulated user's alignments -> render the card at each depth in every mode,
score -> report folder. score: the same evaluation for a given calibration file.
"""

from __future__ import annotations

import math
import time
from pathlib import Path

from arcal.calfile import calibration_record, load_calibration, provenance, write_calibration, write_display
from arcal.conventions import EYES
from arcal.errors import DegenerateError, InputError
from arcal.io import atomic_output_dir, read_input_bytes
from arcal.modes import SCORE_MODES, TUNING_NOISE_ARCMIN, TrackerSettings, build_render_configs
from arcal.pipeline.mode_scoring import evaluate
from arcal.pipeline.report import write_report
from arcal.progress import progress, progress_done
from arcal.profiles import HeadsetProfile, UserProfile, load_station

__all__ = ["run_demo", "run_score", "calibrate_station_camera", "run_station", "quality_known", "DEFAULT_DEPTHS_M",
           "DEFAULT_MODES"]

DEFAULT_DEPTHS_M = (0.5, 1.0, 1.5, 2.0)
DEFAULT_MODES = SCORE_MODES


def _setup_dict(headset: HeadsetProfile, user: UserProfile, ipd_setting_m: float, tracker: TrackerSettings) -> dict:
    td = headset.true_display()
    return {
        "headset": headset.name, "user": user.name,
        "user_ipd_mm": user.ipd_m * 1e3, "user_nc_mm": user.model.nc_m * 1e3,
        "user_alpha_deg": [math.degrees(user.model.alpha_nasal_rad), math.degrees(user.model.alpha_inferior_rad)],
        "device_ipd_setting_mm": ipd_setting_m * 1e3,
        "datasheet_display_distance_m": headset.distance_m,
        "true_display_distance_m": [float(td.screen(e).distance_from([0, 0, 0])) for e in EYES],
        "tracker_noise_deg": math.degrees(tracker.noise_rad), "tracker_latency_ms": tracker.latency_s * 1e3,
        "scene": "card (8 cm tall, 4 dots)",
    }


def _configs(headset, user, calibration, modes, tracker, ipd_setting_m, seed, tuning_noise_arcmin):
    """The renderers of every mode; the user's fine-tuning residuals drawn from the seed's own stream."""
    import numpy as np

    return build_render_configs(modes, nominal=headset.nominal_display(), true_viewer=user.viewer(),
                                true_display=headset.true_display(), ipd_setting_m=ipd_setting_m,
                                calibration=calibration, tracker=tracker, tuning_noise_arcmin=tuning_noise_arcmin,
                                rng=np.random.default_rng([int(seed), 7]))


def _score_into(folder: Path, *, headset, user, calibration, modes, depths_m, tracker, ipd_setting_m, seed,
                rendered, timings, extra=None, quiet=False, tuning_noise_arcmin=TUNING_NOISE_ARCMIN, quality=None,
                helper=None):
    """Score every mode at every depth and write the report into ``folder``. ``quality``: a future
    of the report's calibration-quality section, made meanwhile, and ``helper`` the process making it,
    which makes the results plot too, from the analytic rows while the rendered scorer runs (the
    rows' metrics are the analytic scorer's) (``arcal demo``)."""
    t0 = time.perf_counter()
    configs = _configs(headset, user, calibration, modes, tracker, ipd_setting_m, seed, tuning_noise_arcmin)
    timings["render_configs"] = time.perf_counter() - t0
    made = {}

    def plot_meanwhile(rows):  # the results plot, from the rows' (analytic) metrics, made in the helper
        from arcal.pipeline.report import results_plot

        made["plot"] = _submit(helper, results_plot, rows)

    t0 = time.perf_counter()
    ev = evaluate(configs, true_viewer=user.viewer(), true_display=headset.true_display(), depths_m=depths_m,
                  seed=seed, rendered=rendered, quiet=quiet, on_analytic=plot_meanwhile if helper is not None else None)
    timings["scoring"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    from arcal.pipeline.field_scoring import field_eyebox_rows

    field_rows = field_eyebox_rows(configs, true_viewer=user.viewer(), true_display=headset.true_display(),
                                   depths_m=depths_m)
    timings["field_eyebox"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    setup = _setup_dict(headset, user, ipd_setting_m, tracker)
    from arcal.choose import choose_mode

    # The mode choice is a prediction: it uses what the station measured (the calibration's eyes and
    # display) or, without a calibration, the device's IPD setting and the datasheet; never the
    # simulated user's true eyes.
    from arcal.modes import calibrated_viewer
    from arcal.viewer import StereoViewer

    if calibration and calibration.get("display") is not None:
        d = calibration["display"].left.distance_from([0, 0, 0])
        viewer = calibrated_viewer(calibration)
    else:
        d = headset.distance_m
        viewer = StereoViewer.from_ipd(ipd_setting_m)
    choice = choose_mode(viewer, [[0.0, 0.0, -z] for z in depths_m], screen_distance_m=float(d))
    extra = {**(extra or {}), "choice": choice.as_dict(), "field_eyebox": field_rows}
    timings["mode_choice"] = time.perf_counter() - t0
    if quality is not None:
        future = quality

        def quality():  # called by write_report once the results plot is made
            t0 = time.perf_counter()
            q, timings["calibration_quality"] = future.result()
            timings["calibration_quality_wait"] = time.perf_counter() - t0
            return q
    plots = None
    if helper is not None:
        from arcal.pipeline.report import results_plot

        plots = _Fallback(made.get("plot"), lambda: results_plot(ev.records)).result
    return write_report(folder, ev, setup=setup, timings_s=timings, mode_notes={m: list(c.notes) for m, c in configs.items()},
                        extra=extra, quality=quality, plots=plots)


def _timed_quality(folder: Path, known: dict | None = None):
    """The report's calibration-quality section of ``folder`` (``known``: what the calibration
    computed already, :func:`arcal.pipeline.report.calibration_quality`) and the seconds it took."""
    from arcal.pipeline.report import calibration_quality

    t0 = time.perf_counter()
    q = calibration_quality(folder, {}, known)
    return q, time.perf_counter() - t0


def _camera_section(path: Path) -> None:
    """Make (and remember, in this process) the report's camera section of the model at ``path``."""
    from arcal.pipeline.report import camera_quality

    camera_quality(path)


def _warm_quality_process():
    """The helper's imports (most of a fresh process's first second) and matplotlib's first-figure
    costs, while the station is simulated; what the camera calibration needs first, and each later
    step only while no call waits (the calibration must not wait for a warm cache)."""
    from arcal.pipeline.helper_process import requests_waiting

    import cv2  # noqa: F401 - what the camera calibration, the first call, needs
    import mrcal  # noqa: F401

    import calibration.camera  # noqa: F401

    if requests_waiting():
        return
    import matplotlib.pyplot  # noqa: F401

    import arcal.pipeline.report  # noqa: F401

    if requests_waiting():
        return
    from arcal.report.plots import warm_up

    warm_up()  # the first figure's font loading and caches


def _start_helper():
    """The helper process (:mod:`arcal.pipeline.helper_process`) for the report's calibration-quality
    section, started now so that its imports overlap this process's work; None where it cannot start."""
    from arcal.pipeline.helper_process import HelperGone, HelperProcess

    try:
        helper = HelperProcess()
        helper.submit(_warm_quality_process)
        return helper
    except HelperGone:
        return None


def _submit(helper, fn, *args):
    """``helper.submit(fn, *args)``, or None where the helper is missing or gone."""
    from arcal.pipeline.helper_process import HelperGone

    if helper is None:
        return None
    try:
        return helper.submit(fn, *args)
    except HelperGone:
        return None


def _submit_quality(helper, folder: Path, known: dict | None = None):
    """A future of :func:`_timed_quality` in ``helper``; made here, when asked for, where the helper
    is missing or gone."""
    return _Fallback(_submit(helper, _timed_quality, folder, known), lambda: _timed_quality(folder, known))


class _Fallback:
    """The worker's result, or ``here()`` if there is no worker or it died."""

    def __init__(self, fut, here):
        self.fut, self.here = fut, here

    def result(self):
        from arcal.pipeline.helper_process import HelperGone

        if self.fut is None:
            return self.here()
        try:
            return self.fut.result()
        except HelperGone:
            return self.here()


def _written(cam, model_path: Path) -> dict:
    """``cam`` (:func:`calibration.camera.calibrate_camera`'s result) written to ``model_path``; the
    RMS residuals the demo reports."""
    Path(model_path).write_text(cam.cameramodel_text())
    return {"rms_px": cam.rms_px, "opencv_rms_px": cam.opencv["rms_px"]}


def _calibrate_camera_into(model_path: Path, detections, board, size_px) -> dict:
    """The station camera calibrated (mrcal) from the station's ChArUco ``detections`` of its
    intrinsics photos, written to ``model_path`` (:func:`_written`). ``arcal demo``'s helper process
    runs this while the station renders its display views."""
    from calibration.camera import calibrate_camera

    return _written(calibrate_camera(detections, board, size_px), model_path)


def _calibrate_camera_here(cap, model_path: Path, quiet: bool) -> dict:
    """As :func:`_calibrate_camera_into`, the corners detected in the capture's written photos."""
    return _written(calibrate_station_camera(cap, quiet=quiet), model_path)


def quality_known(display, eyes) -> dict:
    """What the report's calibration-quality section takes from the station's stage results
    (:func:`arcal.pipeline.report.known_from_station`): the display stage's result or its
    measurement, the eye stage's or its fits."""
    from arcal.pipeline.report import known_from_station

    return known_from_station(display, eyes)


def calibrate_station_camera(cap, *, quiet: bool = False):
    """The station camera's intrinsics (mrcal) from the ChArUco corners in the capture's intrinsics
    images. Returns :func:`calibration.camera.calibrate_camera`'s result (the camera stage's
    :attr:`calibration.station.CameraResult.calibration`)."""
    from calibration.station import camera_stage

    return camera_stage(cap, quiet=quiet).calibration


def run_station(cap, camera_model, folder: Path, *, camera_path, timings: dict | None = None,
                quiet: bool = False, display_detections=None):
    """The display and eye stages of :mod:`calibration.station` on a capture, through the calibrated
    station camera; writes ``folder/display.json`` and ``folder/calibration.json``. Returns
    ``(DisplayResult, EyeCalibration, calibration record)``. ``camera_path`` is the camera model file
    recorded as an input; ``display_detections``: :func:`calibration.display.detect_display_views`
    of ``cap``, made already."""
    from arcal.eye import EyeModel
    from arcal.io import final_path
    from calibration.alignments import read_alignments_csv
    from calibration.capture import capture_device, capture_profiles
    from calibration.station import display_stage, eye_stage

    timings = {} if timings is None else timings
    folder = Path(folder)
    t0 = time.perf_counter()
    disp_path = folder / "display.json"
    disp = display_stage(cap, camera_model, progress=lambda m: progress(m, quiet=quiet), detections=display_detections,
                         path=final_path(disp_path))
    write_display(disp_path, disp.record(inputs=dict(captures=cap.folder, camera=camera_path)))
    timings["display_measurement"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    progress("spaam: fitting", quiet=quiet)
    model = EyeModel()
    # never worse than no calibration: the posterior of C (docs/calibration.md)
    from calibration.near_field import capture_near_field

    near = capture_near_field(cap)  # the wearer's near-field settings, where the capture has them
    eyes = eye_stage({Path(cap.folder).name: read_alignments_csv(cap.alignments)}, disp, eye_model=model,
                     profiles=capture_profiles(cap), device=capture_device(cap), source=str(cap.alignments),
                     near_field=near)
    ins = dict(alignments=cap.alignments, display=disp_path)
    if near is not None:
        ins["near_field"] = cap.near_field
    cal = calibration_record(eyes, display=disp.display, eye_model=model, inputs=ins)
    write_calibration(folder / "calibration.json", cal)
    timings["spaam"] = time.perf_counter() - t0
    return disp, eyes, cal


def run_demo(out, *, headset: HeadsetProfile, user: UserProfile, station: str = "default", seed: int = 0,
             force: bool = False, tracker: TrackerSettings = TrackerSettings(), quiet: bool = False,
             tuning_noise_arcmin: float = TUNING_NOISE_ARCMIN) -> dict:
    """The main job on built-in defaults; writes the report folder ``out`` atomically."""
    from calibration.capture import load_capture
    from simulation.station import simulate_station

    st = load_station(station)
    timings = {}
    with atomic_output_dir(out, force=force) as tmp:
        helper = _start_helper()  # its imports overlap this process's own (pyrender, OpenGL) below
        try:
            model_path = tmp / "station.cameramodel"
            calibrating = {}

            def on_intrinsics(detections, board, size_px):
                # the camera is calibrated in the helper while the display views are rendered here, and
                # its report section made there next (remembered for the report)
                calibrating["camera"] = _submit(helper, _calibrate_camera_into, model_path, detections, board, size_px)
                if calibrating["camera"] is not None:
                    _submit(helper, _camera_section, model_path)

            t0 = time.perf_counter()
            truth = simulate_station(headset, user, st, tmp / "capture", seed=seed, quiet=quiet,
                                     on_intrinsics=on_intrinsics if helper is not None else None)
            timings["station_simulate"] = time.perf_counter() - t0
            from arcal.profiles import user_from_dict

            user = user_from_dict(truth["user_profile"])  # where the user sits at use (seated, the headset slipped)

            t0 = time.perf_counter()
            cap = load_capture(tmp / "capture")
            made = calibrating.get("camera")
            dets = None
            if made is not None:  # the display views' corners need no camera: found while the helper calibrates it
                from calibration.display import detect_display_views

                dets = detect_display_views(cap, progress=lambda m: progress(m, quiet=quiet))
                timings["display_detection"] = time.perf_counter() - t0
                t0 = time.perf_counter()
            # without the helper, or where it failed: the corners detected in the written photos, here
            # (the same detections: tests/test_helper_process.py); either way the model used is the written file's
            cam = _Fallback(made, lambda: _calibrate_camera_here(cap, model_path, quiet)).result()
            from calibration.camera import load_cameramodel

            camera_model = load_cameramodel(model_path, field="station.cameramodel")
            timings["camera_intrinsics"] = time.perf_counter() - t0  # with the helper: the wait for its model
            if made is None:
                _submit(helper, _camera_section, model_path)  # made now, remembered there for the report

            disp, eyes, cal = run_station(cap, camera_model, tmp, camera_path=model_path, timings=timings,
                                          quiet=quiet, display_detections=dets)
            progress_done(quiet=quiet)

            calibration = load_calibration(tmp / "calibration.json")
            centers = eyes.rotation_centers_m
            station_summary = {
                "display_distance_m": disp.distance_m, "display_distance_sd_m": disp.distance_sd_m,
                "display_distance_true_m": [truth["display"][e]["distance_m"] for e in EYES],
                "camera_rms_px": cam["rms_px"], "camera_opencv_rms_px": cam["opencv_rms_px"],
                "spaam_models": {e: eyes.eyes[e].model for e in EYES}, "ipd_mm": eyes.final_ipd_mm,
                "ipd_true_mm": user.ipd_m * 1e3,
                "rotation_centers_m": [centers[e] for e in EYES],
                "rotation_centers_true_m": truth["user"]["rotation_centers_m"],
            }
            # The report's calibration-quality section reads the calibration outputs written above
            # and what the calibration computed (not detected and refitted again): the helper makes
            # it while this process scores. Same report; without a helper, here.
            quality = _submit_quality(helper, tmp, quality_known(disp, eyes))
            # the sign-off: the unit's verdicts (its display against the datasheet; registration from
            # the capture's photos) and the wearer's (the calibration's budget)
            from arcal.pipeline.report import DEFAULT_TOLERANCE_ARCMIN, DEFAULT_TOLERANCE_JND
            from arcal.pipeline.verdicts import score_verdicts

            t0 = time.perf_counter()
            verdicts = score_verdicts(calibration, tmp / "calibration.json", capture=tmp / "capture",
                                      tolerance_arcmin=DEFAULT_TOLERANCE_ARCMIN, tolerance_jnd=DEFAULT_TOLERANCE_JND,
                                      depths_m=DEFAULT_DEPTHS_M, tracker=tracker, seed=seed)
            timings["verdicts"] = time.perf_counter() - t0
            report = _score_into(tmp, headset=headset, user=user, calibration=calibration, modes=DEFAULT_MODES,
                                 depths_m=DEFAULT_DEPTHS_M, tracker=tracker, ipd_setting_m=user.ipd_setting_m,
                                 seed=seed, rendered=True, timings=timings,
                                 extra={"station": station_summary, "verdicts": verdicts,
                                        "tolerance": {"arcmin": DEFAULT_TOLERANCE_ARCMIN, "jnd": DEFAULT_TOLERANCE_JND}},
                                 quiet=quiet, tuning_noise_arcmin=tuning_noise_arcmin, quality=quality, helper=helper)
        except BaseException:
            if helper is not None:  # it may be writing into tmp, which is about to go: stopped, waited for
                helper.stop()
            raise
        if helper is not None:  # its process exits once it has answered (nothing is left for it)
            helper.close()
    return report


def run_score_photos(images_dir, out=None, *, force: bool = False, quiet: bool = False) -> dict:
    """Score an evaluation capture (photos through a headset: :mod:`calibration.evaluation_capture`);
    with ``out``, write its report folder (report.json)."""
    from arcal.pipeline.photos import score_photos
    from calibration.evaluation_capture import load_evaluation_capture

    t0 = time.perf_counter()
    cap = load_evaluation_capture(images_dir)
    rows = score_photos(cap, quiet=quiet)
    report = {"arcal": "report", "version": 1, "source": {"images": str(Path(images_dir))},
              "results": [{k: v for k, v in r.items() if k != "offset_arcmin"} for r in rows],
              "timings_s": {"scoring_photos": time.perf_counter() - t0}}
    if out is not None:
        from arcal.pipeline.report import write_report_json

        with atomic_output_dir(out, force=force) as tmp:
            write_report_json(tmp, report)
    return report


def run_score(out, *, calibration_path, headset: HeadsetProfile, user: UserProfile, modes, depths_m,
              tracker: TrackerSettings, ipd_setting_m: float, seed: int = 0, rendered: bool = True,
              force: bool = False, quiet: bool = False, photos_out=None,
              tuning_noise_arcmin: float = TUNING_NOISE_ARCMIN, capture=None, notes=(), display_path=None,
              tolerance=(2.0, 1.0), unit_serial=None) -> dict:
    """Score a calibration file against the simulated unit and user; with ``photos_out``, also write
    the simulated photos of every mode and depth as an evaluation capture (what a camera behind the
    headset would take: ``arcal score --images`` scores them)."""
    calibration = load_calibration(calibration_path)
    if "calibrated" in modes and calibration["display"] is None:
        raise InputError("has no measured display, which the calibrated mode needs (run calibrate spaam with "
                         "--display)", source=str(calibration_path), field="display")
    timings = {}
    from arcal.pipeline.verdicts import score_verdicts

    t0 = time.perf_counter()
    verdicts = score_verdicts(calibration, calibration_path, capture=capture, display_path=display_path,
                              tolerance_arcmin=tolerance[0], tolerance_jnd=tolerance[1], depths_m=depths_m,
                              tracker=tracker, seed=seed)
    timings["verdicts"] = time.perf_counter() - t0
    with atomic_output_dir(out, force=force) as tmp:
        try:
            report = _score_into(tmp, headset=headset, user=user, calibration=calibration, modes=modes,
                                 depths_m=depths_m, tracker=tracker, ipd_setting_m=ipd_setting_m, seed=seed,
                                 rendered=rendered, timings=timings,
                                 extra={"verdicts": verdicts, "unit_serial": unit_serial,
                                        "tolerance": {"arcmin": tolerance[0], "jnd": tolerance[1]},
                                        "calibration": provenance(calibration=calibration_path),
                                        "scored_against": {"headset": headset.name, "user": user.name,
                                                           "capture": str(capture) if capture else None,
                                                           "notes": list(notes)}},
                                 quiet=quiet, tuning_noise_arcmin=tuning_noise_arcmin)
        except DegenerateError as exc:
            raise InputError(str(exc), source=str(calibration_path)) from None
        if not any(r.get("disparity_error_arcmin") is not None for r in report["results"]):
            why = sorted({str(r.get("unscored_reason") or "no reason recorded") for r in report["results"]})
            raise InputError(f"nothing could be scored ({'; '.join(why)})", source=str(calibration_path))
        (tmp / "calibration.json").write_bytes(read_input_bytes(calibration_path, field="--calibration"))
    if photos_out is not None:
        from simulation.photos import write_simulated_photos

        configs = _configs(headset, user, calibration, modes, tracker, ipd_setting_m, seed, tuning_noise_arcmin)
        with atomic_output_dir(photos_out, force=force, flag="--write-photos") as tmp:
            write_simulated_photos(tmp, configs, true_viewer=user.viewer(), true_display=headset.true_display(),
                                   depths_m=depths_m, seed=seed, quiet=quiet)
        report["photos"] = str(photos_out)
    return report
