"""The station layer (calibration.station): the stages' typed results round-trip through
calibration.json, the uncertainty and the eye prior are pure functions of them, the CLI and the demo
give the same calibration for the same capture, and the SPAAM models come from one registry."""

import copy
import json
import shutil

import numpy as np
import pytest

from arcal.io import to_jsonable


def _plain(x):
    return json.loads(json.dumps(to_jsonable(x)))


def test_one_registry_of_spaam_models():
    from arcal.cli.calibrate import SPAAM_MODEL_CHOICES
    from calibration import spaam_validation as validation
    from calibration.spaam import MIN_ALIGNMENTS, MODELS, SPAAM_MODELS, fit_auto, model_names, spaam_model
    from arcal.errors import ArcalValueError

    assert SPAAM_MODEL_CHOICES == MODELS + ("auto",)  # the parser's copy (it imports no calibration module)
    assert MODELS == tuple(m.name for m in SPAAM_MODELS)
    assert MIN_ALIGNMENTS == {m.name: m.min_alignments for m in SPAAM_MODELS}
    assert validation._N_PARAMS == {m.name: m.n_params for m in SPAAM_MODELS}
    assert model_names(display=False) == ("full",)
    assert validation._candidates(None) == ["full"] and validation._candidates(object()) == list(MODELS)
    assert spaam_model("full-dlt") is spaam_model("full")
    with pytest.raises(ArcalValueError, match="unknown SPAAM model 'nope'"):
        spaam_model("nope")
    # without the display, fit_auto names every model that needs it as not compared
    from calibration.spaam import Alignments

    rng = np.random.default_rng(0)
    X = rng.uniform([-0.3, -0.2, -1.5], [0.3, 0.2, -0.5], (20, 3))
    P = np.array([[800.0, 0, 640, 0], [0, 800, 360, 0], [0, 0, 1, 0]]) @ np.diag([1.0, -1, -1, 1])
    h = np.c_[X, np.ones(20)] @ P.T
    _, _, why = fit_auto(Alignments(h[:, :2] / h[:, 2:] + rng.normal(0, 0.5, (20, 2)), X))
    assert [k for k, v in why.items() if "needs the display" in v] == list(model_names(needs_display=True))


@pytest.fixture(scope="module")
def stage_result(station_capture, station_calibrated):
    """The eye stage on the shared capture through its display.json, as ``calibrate spaam`` runs it."""
    from arcal.eye import EyeModel
    from calibration.alignments import read_session
    from calibration.capture import capture_device, capture_profiles, load_capture
    from calibration.station import display_from_file, eye_stage

    sets, _, _ = read_session(station_capture)
    cap = load_capture(station_capture, allow_missing_poses=True)
    disp = display_from_file(station_calibrated / "display.json")
    cal = eye_stage({"cap": sets}, disp, eye_model=EyeModel(), profiles=capture_profiles(cap),
                    device=capture_device(cap))
    return cal, disp, sets, capture_device(cap)


def test_the_eye_stage_round_trips_through_calfile(stage_result, tmp_path):
    from arcal.calfile import calibration_record, read_json, write_calibration
    from arcal.eye import EyeModel
    from calibration.station import EyeCalibration, read_eye_calibration

    cal, disp, _, _ = stage_result
    assert cal.uncertainty is not None and cal.prior is not None
    p = tmp_path / "calibration.json"
    write_calibration(p, calibration_record(cal, display=disp.display, eye_model=EyeModel(), inputs={}))
    back = read_eye_calibration(p)
    assert isinstance(back, EyeCalibration)
    assert back == cal
    assert back.model == cal.model and back.final_ipd_mm == cal.final_ipd_mm
    for e in ("left", "right"):
        assert np.array_equal(back.rotation_centers_m[e], cal.rotation_centers_m[e])
        assert np.array_equal(back.eyes[e].rotation_center_m, cal.eyes[e].rotation_center_m)  # SPAAM's own
    # written again from what was read: the same file content
    p2 = tmp_path / "again.json"
    write_calibration(p2, calibration_record(back, display=disp.display, eye_model=EyeModel(), inputs={}))
    a, b = read_json(p, kind="calibration"), read_json(p2, kind="calibration")
    a.pop("created"), b.pop("created")
    assert a == b
    # without the prior too (the pre-prior covariances are in the file then)
    from dataclasses import replace

    bare = replace(cal, prior=None)
    p3 = tmp_path / "bare.json"
    write_calibration(p3, calibration_record(bare, display=disp.display, eye_model=EyeModel(), inputs={}))
    back = read_eye_calibration(p3)
    assert back == bare and back.uncertainty.eyes["left"].cov_m2 is not None


def test_uncertainty_and_prior_are_pure(stage_result):
    from calibration.posterior import apply_eye_prior, with_eye_prior
    from calibration.station import replace
    from calibration.uncertainty import with_total_uncertainty

    cal, disp, sets, device = stage_result
    bare = replace(cal, uncertainty=None, prior=None)
    before = _plain(bare.as_dict())
    unc = with_total_uncertainty(bare, sets, disp.screen_fits, cal.fits["left"].eye_model,
                                 cross_covariance=disp.cross_covariance)
    assert bare.uncertainty is None and _plain(bare.as_dict()) == before
    from arcal.eye import EyeModel

    post = with_eye_prior(unc, device=device, eye_model=EyeModel())  # the eye model the stage was given
    assert unc.prior is None and post.prior is not None
    assert post == cal  # the stage is these two steps
    d = unc.as_dict()
    snapshot = copy.deepcopy(_plain(d))
    out = apply_eye_prior(d, device=device, eye_model=EyeModel())
    assert _plain(d) == snapshot  # the dict form leaves its input alone too
    assert _plain(out) == _plain(post.as_dict())


def test_the_cli_and_the_demo_give_the_same_calibration(station_capture, station_calibrated, tmp_path):
    """run_station (what arcal demo, the sweep's tasks and the error budget call) and arcal calibrate
    spaam on the display.json it wrote: the same keys, the same numbers to 1e-4 of each array's
    scale. The CLI's screens are display.json's, read back, the demo's those measured in memory (1e-8
    apart); the display term of the uncertainty, finite differences of refits, carries that at 1e-5."""
    from arcal.calfile import read_json
    from arcal.cli.main import main
    from calibration.camera import load_cameramodel
    from calibration.capture import load_capture
    from arcal.pipeline.demo import run_station

    cap_dir = tmp_path / "cap"
    shutil.copytree(station_capture, cap_dir)
    out = tmp_path / "demo"
    out.mkdir()
    disp, eyes, _ = run_station(load_capture(cap_dir), load_cameramodel(station_calibrated / "cam.cameramodel"), out,
                                camera_path=station_calibrated / "cam.cameramodel")
    # the report's quality section takes the stage results as they are, or as the demo hands them on
    from arcal.pipeline.demo import quality_known
    from arcal.pipeline.report import calibration_quality

    q_stages = calibration_quality(out, {}, (disp, eyes))
    q_known = calibration_quality(out, {}, quality_known(disp.measurement, eyes.fits))
    for e in ("left", "right"):
        assert np.array_equal(q_stages["spaam"]["eyes"][e]["residuals_px"], q_known["spaam"]["eyes"][e]["residuals_px"])
        assert q_stages["spaam"]["eyes"][e]["loo_rms_px"] == eyes.eyes[e].fit.loo_rms_px
        assert q_stages["display"]["residuals"][e] == q_known["display"]["residuals"][e]
    assert main(["calibrate", "spaam", str(cap_dir), "--display", str(out / "display.json"),
                 "--out", str(tmp_path / "cli.json")]) == 0
    a, b = read_json(out / "calibration.json", kind="calibration"), read_json(tmp_path / "cli.json", kind="calibration")
    for d in (a, b):
        d.pop("created"), d.pop("inputs")

    def close(x, y, path):
        if isinstance(x, dict):
            assert isinstance(y, dict) and list(x) == list(y), path
            for k in x:
                close(x[k], y[k], f"{path}.{k}")
        elif isinstance(x, list) and x and all(isinstance(u, (int, float, list)) for u in x) and \
                not any(isinstance(u, bool) for u in x):
            u, v = np.asarray(x, float), np.asarray(y, float)  # an array: to its own scale
            assert u.shape == v.shape and np.allclose(u, v, rtol=1e-4, atol=1e-4 * np.abs(u).max()), path
        elif isinstance(x, list):
            assert isinstance(y, list) and len(x) == len(y), path
            for i, (u, v) in enumerate(zip(x, y)):
                close(u, v, f"{path}[{i}]")
        elif isinstance(x, float):
            assert y == pytest.approx(x, rel=1e-4), path
        else:
            assert x == y, path

    close(a, b, "calibration.json")
