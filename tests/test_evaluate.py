"""arcal evaluate spaam: held-out errors of a calibration, cross-session matrices, cross-session selection.

The oracle for held-out numbers is an independent computation: the calibration's P read from its
JSON with the json module, the session's text files read with numpy.loadtxt (rows flipped by hand
where the calibration flipped them), projected by a plain homogeneous product, statistics by numpy.
"""

import json
import os
from pathlib import Path

import numpy as np
import pytest

from arcal.cli.main import main
from arcal.profiles import load_headset, load_user
from arcal.viewer import StereoViewer
from calibration.spaam_validation import cross_session, cross_session_selected, error_summary
from simulation.users import simulate_alignments, spread_points
from conftest import SHARED

ITOH = Path(os.environ.get("ARCAL_ITOH_DATA", SHARED / "data" / "itoh-hmd-calibration"))
SESSIONS = [str(i) for i in range(1, 11)]


def _need_data():
    if not ITOH.is_dir():
        pytest.fail(f"the Itoh SPAAM dataset is not on this machine: expected it at {ITOH} (or set ARCAL_ITOH_DATA)")


def _run(capsys, argv):
    rc = main(argv)
    cap = capsys.readouterr()
    return rc, cap.out, cap.err


def _project(P, X):
    """Pixels of X under a 3x4 P: homogeneous multiplication and division, nothing of arcal's
    (OpenCV's projectPoints cannot be the oracle: it has no skew, and the full model's K has one)."""
    h = np.c_[X, np.ones(len(X))] @ P.T
    return h[:, :2] / h[:, 2:3]


def _independent(P, session, rows_up):
    q = np.loadtxt(ITOH / session / "MarkerSPAAM_DataSPAAM2D.txt")
    X = np.loadtxt(ITOH / session / "MarkerSPAAM_DataSPAAM3D.txt")
    if rows_up:
        q[:, 1] = 1023.0 - q[:, 1]
    e = np.hypot(*(_project(P, X) - q).T)
    return e


@pytest.mark.parametrize("model,extra", [("full", []), ("eye", ["--rows-up", "--display", "Base"]),
                                         ("full", ["--rows-up"])])
def test_held_out_matches_an_independent_computation(tmp_path, capsys, model, extra):
    _need_data()
    extra = [str(ITOH / "Base") if a == "Base" else a for a in extra]
    cal = tmp_path / "cal.json"
    rc, _, err = _run(capsys, ["calibrate", "spaam", str(ITOH / "3"), "--format", "itoh", "--model", model,
                               "--out", str(cal)] + extra)
    assert rc == 0, err
    P = np.array(json.loads(cal.read_text())["eyes"]["left"]["P"], float)
    rows_up = "--rows-up" in extra
    for test in ("5", "9"):
        # the calibration records its pixel convention: no --rows-up needed when evaluating
        rc, out, err = _run(capsys, ["evaluate", "spaam", "--calibration", str(cal), str(ITOH / test), "--format",
                                     "itoh", "--json"])
        assert rc == 0, err
        r = json.loads(out)["eyes"]["left"]
        e = _independent(P, test, rows_up)
        assert r["n"] == len(e)
        assert r["rms_px"] == pytest.approx(np.sqrt(np.mean(e ** 2)), abs=0.01)
        assert r["median_px"] == pytest.approx(np.median(e), abs=0.01)
        assert r["max_px"] == pytest.approx(e.max(), abs=0.01)
        assert 2.0 < r["rms_px"] < 20.0  # another wearing: a few pixels worse than within the session


def test_held_out_refuses_the_calibrations_own_data(tmp_path, capsys):
    _need_data()
    cal = tmp_path / "cal.json"
    assert _run(capsys, ["calibrate", "spaam", str(ITOH / "3"), "--format", "itoh", "--model", "full",
                         "--out", str(cal)])[0] == 0
    rc, out, err = _run(capsys, ["evaluate", "spaam", "--calibration", str(cal), str(ITOH / "3"), "--format", "itoh"])
    assert rc == 2 and out == "" and len(err.strip().splitlines()) == 1 and "never saw" in err


def test_cross_session_records_and_summary(capsys):
    _need_data()
    names = ["1", "4", "7", "10"]
    rc, out, err = _run(capsys, ["evaluate", "spaam", "--cross", *[str(ITOH / s) for s in names], "--format", "itoh",
                                 "--model", "full", "--json"])
    assert rc == 0, err
    r = json.loads(out)
    recs = r["records"]
    assert len(recs) == len(names) * (len(names) - 1)
    assert all(x["train"] != x["test"] for x in recs)
    assert {(x["train"], x["test"]) for x in recs} == {(a, b) for a in names for b in names if a != b}
    v = np.array([x["rms_px"] for x in recs])
    assert r["median_px"] == pytest.approx(np.median(v), abs=1e-12) and r["max_px"] == pytest.approx(v.max(), abs=1e-12)
    # each record is what evaluating a calibration trained on one session gives on the other
    x = next(x for x in recs if x["train"] == "4" and x["test"] == "10")
    rc, out, _ = _run(capsys, ["calibrate", "spaam", str(ITOH / "4"), "--format", "itoh", "--model", "full", "--json"])
    P = np.array(json.loads(out)["eyes"]["left"]["P"], float)
    e = _independent(P, "10", rows_up=False)
    assert x["rms_px"] == pytest.approx(np.sqrt(np.mean(e ** 2)), abs=0.01)


def test_cross_session_selection_beats_the_full_model_on_the_itoh_sessions(capsys):
    """Issue 13's target. Measured (sessions 1-10, screen from Base's DLT at 2 m): full 8.23 px
    median (worst 22.8), eye 7.04 (18.9), gc-eye 6.95 (17.6); auto with cross-session selection,
    chosen for each test session on the other nine only: 6.95."""
    _need_data()
    common = ["--format", "itoh", "--rows-up", "--display", str(ITOH / "Base"), "--json"]
    cross = ["evaluate", "spaam", "--cross", *[str(ITOH / s) for s in SESSIONS]]
    med = {}
    for m in ("full", "auto"):
        rc, out, err = _run(capsys, cross + ["--model", m] + common)
        assert rc == 0, err
        med[m] = json.loads(out)
    assert med["auto"]["select"] == "cross-session"
    assert med["auto"]["median_px"] < med["full"]["median_px"]
    assert med["full"]["median_px"] == pytest.approx(8.23, abs=0.01)
    assert set(med["auto"]["chosen_per_test"].values()) <= {"eye", "gc-eye"}


def test_calibrate_with_cross_session_selection(tmp_path, capsys):
    _need_data()
    cal = tmp_path / "cal.json"
    rc, out, err = _run(capsys, ["calibrate", "spaam", *[str(ITOH / s) for s in ("1", "2", "3", "5")], "--format",
                                 "itoh", "--rows-up", "--display", str(ITOH / "Base"), "--select", "cross-session",
                                 "--out", str(cal), "--json"])
    assert rc == 0, err
    r = json.loads(out)
    why = r["reasons"]["left"]
    assert "median cross-session RMS over 4 sessions" in why["compared"]
    assert r["eyes"]["left"]["model"] == r["model"] and r["model"] in why["compared"].split("chose ")[1]
    assert r["eyes"]["left"]["n_alignments"] == 82  # the four sessions pooled (20 + 20 + 20 + 22)
    # one session cannot be cross-validated
    rc, _, err = _run(capsys, ["calibrate", "spaam", str(ITOH / "1"), "--format", "itoh", "--select", "cross-session"])
    assert rc == 2 and "--select" in err and "at least two sessions" in err


def test_cross_session_on_simulated_rewearings():
    """Re-wearing moves the eye 2 mm: a fit to one session predicts another to within what the
    noise and the shift allow; the nested selection picks a 3-parameter model (the display is known)."""
    h, u = load_headset("hololens1"), load_user("atypical")
    disp = h.true_display()
    rng = np.random.default_rng(3)
    sessions = {}
    for k in range(4):
        shift = rng.normal(0, 0.002, 3)
        v0 = u.viewer()
        v = StereoViewer(v0.centers_m + shift, v0.models)
        X = spread_points(v, disp, "left", 20, [0.5, 0.8, 1.1, 1.5, 2.0], rng)
        sessions[str(k)] = simulate_alignments(v, disp, "left", X, rng, noise_px=1.0)
    r = cross_session(sessions, "eye", screen=disp.left)
    assert len(r["records"]) == 12 and 1.0 < r["median_px"] < 15.0
    s = cross_session_selected(sessions, screen=disp.left, candidates=["full", "eye", "gc-eye"])
    assert set(s["chosen_per_test"].values()) <= {"eye", "gc-eye"}


def test_error_summary_definitions():
    e = np.array([3.0, 4.0, 12.0])
    s = error_summary(e)
    assert s == {"rms_px": pytest.approx(np.sqrt((9 + 16 + 144) / 3)), "median_px": 4.0, "max_px": 12.0, "n": 3}


@pytest.mark.parametrize("argv,needle", [
    (["--cross", "ONE", "--model", "full"], "at least two sessions"),
    (["--cross", "A", "B"], "--model"),
    ([], "either --calibration"),
])
def test_bad_invocations_are_one_line(capsys, argv, needle):
    rc, out, err = _run(capsys, ["evaluate", "spaam", *argv])
    assert rc == 2 and out == "" and len(err.strip().splitlines()) == 1 and needle in err


def test_cross_eye_model_needs_a_display(capsys):
    _need_data()
    rc, _, err = _run(capsys, ["evaluate", "spaam", "--cross", str(ITOH / "1"), str(ITOH / "2"), "--format", "itoh",
                               "--model", "eye"])
    assert rc == 2 and "--display" in err


def _write_csv_session(path, rng, shift_m):
    import csv

    h, u = load_headset("hololens1"), load_user("atypical")
    disp = h.true_display()
    v0 = u.viewer()
    v = StereoViewer(v0.centers_m + shift_m, v0.models)
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["eye", "u_px", "v_px", "x_m", "y_m", "z_m"])
        for eye in ("left", "right"):
            X = spread_points(v, disp, eye, 24, [0.5, 0.8, 1.1, 1.5, 2.0], rng)
            al = simulate_alignments(v, disp, eye, X, rng, noise_px=1.5)
            for q, x in zip(al.q_px, al.X_m):
                w.writerow([eye, *q, *x])
    return path


def test_two_eye_csv_held_out_and_cross(tmp_path, capsys):
    import csv

    rng = np.random.default_rng(21)
    paths = [_write_csv_session(tmp_path / f"s{k}.csv", rng, rng.normal(0, 0.0015, 3)) for k in range(3)]
    cal = tmp_path / "cal.json"
    rc, _, err = _run(capsys, ["calibrate", "spaam", str(paths[0]), "--model", "full", "--out", str(cal)])
    assert rc == 0, err
    rc, out, err = _run(capsys, ["evaluate", "spaam", "--calibration", str(cal), str(paths[1]), "--json"])
    assert rc == 0, err
    r = json.loads(out)
    Ps = {e: np.array(v["P"]) for e, v in json.loads(cal.read_text())["eyes"].items()}
    rows = list(csv.DictReader(open(paths[1])))
    for eye in ("left", "right"):
        q = np.array([[float(x["u_px"]), float(x["v_px"])] for x in rows if x["eye"] == eye])
        X = np.array([[float(x[k]) for k in ("x_m", "y_m", "z_m")] for x in rows if x["eye"] == eye])
        e = np.hypot(*(_project(Ps[eye], X) - q).T)
        assert r["eyes"][eye]["rms_px"] == pytest.approx(np.sqrt(np.mean(e ** 2)), abs=0.01)
        assert r["eyes"][eye]["n"] == len(e)
        # a 1.5 mm re-wearing shift and 1.5 px of noise: a few pixels
        assert 1.5 < r["eyes"][eye]["rms_px"] < 15
    rc, out, err = _run(capsys, ["evaluate", "spaam", "--cross", *map(str, paths), "--model", "full", "--json"])
    assert rc == 0, err
    r = json.loads(out)
    assert set(r["eyes"]) == {"left", "right"} and len(r["records"]) == 12
    assert all(x["train"] != x["test"] and x["eye"] in ("left", "right") for x in r["records"])


def test_gc_eye_calibration_round_trips_through_its_file(tmp_path, capsys):
    """A gc-eye calibration predicts through C, the eye model and the screen it records: evaluating
    the file on another session gives the cross-session record of the same train/test pair."""
    _need_data()
    base = ["--format", "itoh", "--rows-up", "--display", str(ITOH / "Base")]
    cal = tmp_path / "gc.json"
    assert _run(capsys, ["calibrate", "spaam", str(ITOH / "3"), "--model", "gc-eye", "--out", str(cal)] + base)[0] == 0
    rc, out, err = _run(capsys, ["evaluate", "spaam", "--calibration", str(cal), str(ITOH / "5"), "--json"])
    assert rc == 0, err
    held = json.loads(out)["eyes"]["left"]
    rc, out, _ = _run(capsys, ["evaluate", "spaam", "--cross", str(ITOH / "3"), str(ITOH / "5"), "--model", "gc-eye",
                               "--json"] + base)
    rec = next(x for x in json.loads(out)["records"] if x["train"] == "3")
    assert held["model"] == "gc-eye"
    assert held["rms_px"] == pytest.approx(rec["rms_px"], abs=1e-6) and held["n"] == rec["n"] == 22


@pytest.mark.parametrize("edit,needle", [
    (lambda e: e.update(P=[[1, 2, 3]]), "eyes.left.P"),
    (lambda e: e.update(P=[[0.0] * 4] * 3), "singular"),
    (lambda e: e.update(model="magic"), "eyes.left.model"),
])
def test_a_broken_calibration_is_one_line(tmp_path, capsys, edit, needle):
    _need_data()
    cal = tmp_path / "cal.json"
    assert _run(capsys, ["calibrate", "spaam", str(ITOH / "3"), "--format", "itoh", "--model", "full",
                         "--out", str(cal)])[0] == 0
    d = json.loads(cal.read_text())
    edit(d["eyes"]["left"])
    cal.write_text(json.dumps(d))
    rc, out, err = _run(capsys, ["evaluate", "spaam", "--calibration", str(cal), str(ITOH / "5")])
    assert rc == 2 and out == "" and len(err.strip().splitlines()) == 1 and needle in err and str(cal) in err
