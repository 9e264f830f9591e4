"""The whole station in simulation: pyrender images -> OpenCV corners -> mrcal -> display fit ->
SPAAM, against the ground truth the simulation kept aside (truth.json)."""

import json

import numpy as np
import pytest

from arcal.cli.main import main

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def station(station_calibrated, station_capture):
    truth = json.loads((station_capture / "truth.json").read_text())
    return station_calibrated, station_capture, truth


def test_camera_intrinsics_recovered(station, capsys):
    d, cap, truth = station
    import mrcal

    m = mrcal.cameramodel(str(d / "cam.cameramodel"))
    lens, intr = m.intrinsics()
    assert lens == "LENSMODEL_OPENCV8"
    K = np.array(truth["camera_K"])
    # focal within 0.05 %; principal point within 1 px (it trades against the board poses)
    assert intr[0] == pytest.approx(K[0, 0], rel=5e-4) and intr[1] == pytest.approx(K[1, 1], rel=5e-4)
    assert abs(intr[2] - K[0, 2]) < 1.0 and abs(intr[3] - K[1, 2]) < 1.0


def test_display_distance_within_half_a_percent(station):
    d, cap, truth = station
    disp = json.loads((d / "display.json").read_text())
    for eye in ("left", "right"):
        got = disp["eyes"][eye]["distance_m"]
        want = truth["display"][eye]["distance_m"]
        assert got == pytest.approx(want, rel=5e-3)
        # the reported uncertainty is honest: within 4 sd
        assert abs(got - want) < 4 * disp["eyes"][eye]["distance_sd_m"] + 1e-4
        assert disp["eyes"][eye]["pitch_m"] == pytest.approx(truth["display"][eye]["pitch_m"], rel=5e-3)
    assert set(disp["inputs"]) == {"captures", "camera"} and len(disp["inputs"]["camera"]["sha256"]) == 64


def test_spaam_recovers_eyes_and_ipd(station, capsys):
    d, cap, truth = station
    out = d / "cal.json"
    rc = main(["calibrate", "spaam", str(cap), "--display", str(d / "display.json"), "--model", "gc-eye",
               "--out", str(out), "--json"])
    res = json.loads(capsys.readouterr().out)
    assert rc == 0
    C_true = np.array(truth["user"]["rotation_centers_m"])
    for i, eye in enumerate(("left", "right")):
        C = np.array(res["eyes"][eye]["rotation_center_m"])
        assert np.abs(C[:2] - C_true[i][:2]).max() < 1e-3  # laterally and vertically within 1 mm
        assert abs(C[2] - C_true[i][2]) < 4e-3  # depth: sd ~1.7 mm at 2 px noise (docs/calibration.md)
        assert res["eyes"][eye]["rms_px"] < 2.0 * np.sqrt(2) * 1.3
    assert res["ipd_mm"] == pytest.approx(truth["user"]["ipd_m"] * 1e3, abs=0.5)
    cal = json.loads(out.read_text())
    assert cal["arcal"] == "calibration" and cal["display"] is not None
    assert set(cal["inputs"]) == {"alignments", "display", "near_field"}  # the capture's near-field settings
    # never overwritten without --force
    rc = main(["calibrate", "spaam", str(cap), "--display", str(d / "display.json"), "--out", str(out)])
    assert rc == 2


def test_full_model_on_station_alignments(station, capsys):
    d, cap, truth = station
    rc = main(["calibrate", "spaam", str(cap / "alignments.csv"), "--model", "full", "--json"])
    res = json.loads(capsys.readouterr().out)
    assert rc == 0
    C_true = np.array(truth["user"]["rotation_centers_m"])
    for i, eye in enumerate(("left", "right")):
        E = np.array(res["eyes"][eye]["eye_position_m"])
        assert abs(E[0] - C_true[i][0]) < 1.0e-3 + 0.5e-3  # centre of projection: C + ~0.4 mm temporal
    assert res["ipd_mm"] == pytest.approx(truth["user"]["ipd_m"] * 1e3, abs=1.5)
