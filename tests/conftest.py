"""Test set-up: headless OpenGL through EGL must be chosen before OpenGL is first imported."""

import os
import sys
from pathlib import Path

os.environ.setdefault("PYOPENGL_PLATFORM", "egl")
os.environ.setdefault("MPLBACKEND", "Agg")
# Plain progress lines off a terminal (arcal.progress) are silenced here: tests read stderr as the
# error channel; tests/test_progress.py checks the lines themselves.
os.environ.setdefault("ARCAL_PROGRESS", "off")

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared"
sys.path.insert(0, str(Path(__file__).resolve().parent))


import pytest  # noqa: E402


@pytest.fixture(scope="session")
def station_capture(tmp_path_factory):
    """The suite's one simulated station capture (hololens1, atypical user, seed 1): made once,
    shared read-only. A test that changes files copies it first."""
    from arcal.cli.main import main

    cap = tmp_path_factory.mktemp("station") / "cap"
    assert main(["station", "simulate", "--headset", "hololens1", "--user", "atypical", "--out", str(cap),
                 "--seed", "1"]) == 0
    return cap


@pytest.fixture(scope="session")
def station_calibrated(tmp_path_factory, station_capture):
    """The shared capture's camera (``cam.cameramodel``) and display (``display.json``), calibrated once
    as a user runs it (arcal calibrate camera / display); a folder tests may add their own files to."""
    from arcal.cli.main import main

    d = tmp_path_factory.mktemp("station-calibrated")
    assert main(["calibrate", "camera", str(station_capture), "--out", str(d / "cam.cameramodel")]) == 0
    assert main(["calibrate", "display", str(station_capture), "--camera", str(d / "cam.cameramodel"),
                 "--out", str(d / "display.json")]) == 0
    return d
