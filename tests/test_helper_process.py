"""The demo's helper process: answers in order, large answers and requests without a deadlock, the
child's printing kept off stdout, failures reported so that the caller does the work.
(The called functions are the standard library's and numpy's: the helper imports them by name.)"""

import math
import operator
import os

import numpy as np
import pytest

from arcal.pipeline.helper_process import HelperGone, HelperProcess


def test_answers_in_order_and_large_payloads():
    h = HelperProcess()
    try:
        noise = h.submit(print, "noise on the helper's stdout")  # must not corrupt the answers
        calls = [h.submit(operator.neg, i) for i in range(5)]
        big = h.submit(np.arange, 2_000_000.0)  # a 16 MB answer, drained while the caller keeps submitting
        req = h.submit(np.sum, np.ones(500_000))  # a 4 MB request while the helper is busy
        assert noise.result() is None
        assert [c.result() for c in calls] == [0, -1, -2, -3, -4]
        np.testing.assert_array_equal(big.result(), np.arange(2_000_000.0))
        assert req.result() == 500_000
    finally:
        h.close()


def test_a_failing_call_and_a_dead_helper_raise_helper_gone():
    h = HelperProcess()
    try:
        bad = h.submit(math.sqrt, -1.0)
        unpicklable = h.submit(lambda: 1)  # cannot be sent
        ok = h.submit(operator.neg, 7)
        with pytest.raises(HelperGone, match="ValueError: math domain error"):
            bad.result()
        with pytest.raises(HelperGone, match="failed"):
            unpicklable.result()
        assert ok.result() == -7
        dead = h.submit(os._exit, 3)
        with pytest.raises(HelperGone, match="gone"):
            dead.result()
        with pytest.raises(HelperGone):
            h.submit(operator.neg, 1).result()
    finally:
        h.close()


def test_unpicklable_call_is_refused_and_the_helper_exits_when_closed():
    import threading

    h = HelperProcess()
    try:
        with pytest.raises(HelperGone, match="failed"):
            h.submit(operator.neg, threading.Lock()).result()
        assert h.submit(operator.neg, 2).result() == -2  # the refusal did not break the helper
    finally:
        h.close()
    assert h.processes and all(p.exitcode == 0 for p in h.processes)  # exited, and waited for


@pytest.mark.slow
def test_the_demo_makes_the_same_report_when_its_helper_dies(tmp_path, monkeypatch):
    """arcal demo with its helper process, and with a helper that dies at once (the demo then makes
    the calibration-quality section and the plots itself): the same report.json, timings aside."""
    import json

    import arcal.pipeline.demo as D
    from arcal.profiles import load_headset, load_user

    def run(out):
        D.run_demo(out, headset=load_headset("hololens1"), user=load_user("atypical"), quiet=True)
        text = (out / "report.json").read_text()
        rep = json.loads(text.replace(str(out.parent / ("." + out.name)), "OUT").replace(str(out), "OUT"))
        for k in ("timings_s", "provenance"):
            rep.pop(k)
        return rep, (out / "plots.png").read_bytes()

    with_helper = run(tmp_path / "a")
    real = D._start_helper

    def dying():
        h = real()
        h.submit(os._exit, 1)
        return h

    monkeypatch.setattr(D, "_start_helper", dying)
    without = run(tmp_path / "b")
    assert with_helper[0]["calibration_quality"]["camera"]["n_corners"] > 0
    assert with_helper[0] == without[0]
    assert with_helper[1] == without[1]


def test_the_camera_calibrated_from_the_stations_detections_is_the_one_from_its_photos(tmp_path):
    """arcal demo's helper calibrates the station camera from the station's own detections of its
    intrinsics photos (its retake check), while the display views are rendered; without a helper
    the corners are detected in the written PNGs. The same detections, the same model file."""
    from arcal.pipeline.demo import _calibrate_camera_here, _calibrate_camera_into
    from arcal.profiles import load_headset, load_station, load_user
    from calibration.capture import load_capture, read_image
    from simulation.station import simulate_station
    from targets.charuco import detect_charuco

    seen = []
    simulate_station(load_headset("hololens1"), load_user("atypical"), load_station("default"), tmp_path / "cap",
                     seed=5, quiet=True, on_intrinsics=lambda *a: seen.append(a))
    assert len(seen) == 1
    dets, board, size_px = seen[0]
    cap = load_capture(tmp_path / "cap")
    assert board == cap.intrinsics_board and tuple(size_px) == tuple(cap.camera_size_px)
    assert len(dets) == len(cap.intrinsics_images) > 10
    for d, p in zip(dets, cap.intrinsics_images):
        again = detect_charuco(read_image(p), board)
        np.testing.assert_array_equal(d.ids, again.ids)
        np.testing.assert_array_equal(d.corners_px, again.corners_px)
    a = _calibrate_camera_into(tmp_path / "a.cameramodel", dets, board, size_px)
    b = _calibrate_camera_here(cap, tmp_path / "b.cameramodel", True)
    assert a == b and a["rms_px"] < 0.5
    assert (tmp_path / "a.cameramodel").read_text() == (tmp_path / "b.cameramodel").read_text()


def test_requests_waiting_counts_the_calls_behind_the_current_one():
    """What the demo's warm-up (the first call) asks before each step: 0 outside a helper and while
    no other call has been submitted; 1 once one has."""
    from arcal.pipeline.helper_process import requests_waiting

    assert requests_waiting() == 0
    h = HelperProcess()
    try:
        assert h.submit(requests_waiting).result() == 0
        assert h.submit(requests_waiting).result() == 1
    finally:
        h.close()


def test_a_demo_that_fails_early_stops_its_helper_and_leaves_no_folder(tmp_path, monkeypatch):
    """A failure before the scoring (here the display views' detection): the helper, which may be
    writing the camera model into the temporary folder, is stopped and waited for before the
    folder is removed; nothing is left behind."""
    import arcal.pipeline.demo as D
    import calibration.display as CD
    from arcal.profiles import load_headset, load_user

    started = []
    real = D._start_helper

    def keep():
        h = real()
        started.append(h)
        return h

    def fail(*a, **k):
        raise OSError("disk gone")

    monkeypatch.setattr(D, "_start_helper", keep)
    monkeypatch.setattr(CD, "detect_display_views", fail)
    with pytest.raises(OSError, match="disk gone"):
        D.run_demo(tmp_path / "out", headset=load_headset("hololens1"), user=load_user("atypical"), quiet=True)
    assert started and started[0].processes and all(p.exitcode is not None for p in started[0].processes)  # gone
    assert list(tmp_path.iterdir()) == []
