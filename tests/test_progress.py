"""Progress off a terminal: plain ``arcal: stage: detail`` lines on stderr for long work, none for
quick work (arcal.progress)."""

from __future__ import annotations

import os
import subprocess
import sys


def _run(args, tmp_path, **extra_env):
    env = {k: v for k, v in os.environ.items() if k != "ARCAL_PROGRESS"}
    env.update(extra_env)
    return subprocess.run([sys.executable, "-m", "arcal.cli.main", *args], cwd=tmp_path, env=env,
                          capture_output=True, text=True, timeout=600)


def test_long_work_prints_plain_stage_lines_to_a_pipe(monkeypatch):
    """The schedule, on a clock the test sets: nothing in the first PLAIN_AFTER_S, then a line, the
    same stage again only after PLAIN_EVERY_S, a new stage at once."""
    import contextlib
    import io

    from arcal import progress

    clock = {"t": 100.0}
    monkeypatch.setattr(progress.time, "monotonic", lambda: clock["t"])
    monkeypatch.setattr(progress, "_state", {"t0": None, "last_t": None, "stage": None})
    monkeypatch.setenv("ARCAL_PROGRESS", "auto")
    buf = io.StringIO()
    with contextlib.redirect_stderr(buf):
        for t, msg in ((0.0, "station: image 1"), (1.0, "station: image 2"), (3.5, "station: image 3"),
                       (4.0, "station: image 4"), (8.6, "station: image 5"), (9.0, "display: left eye")):
            clock["t"] = 100.0 + t
            progress.progress(msg)
    assert buf.getvalue().splitlines() == ["arcal: station: image 3", "arcal: station: image 5",
                                           "arcal: display: left eye"]


def test_a_quick_command_and_a_bad_input_stay_one_line(tmp_path):
    r = _run(["station", "init", "RIG"], tmp_path)
    assert r.returncode == 0 and r.stderr == ""
    r = _run(["calibrate", "display", "RIG", "--camera", "nope.cameramodel", "--out", "d.json"], tmp_path)
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1


def test_station_simulate_reports_its_stages_to_a_pipe(tmp_path):
    """A real command with stages (the station's renders) off a terminal: plain lines, here from the
    start (``on``: the default waits PLAIN_AFTER_S, which a fast machine may not reach)."""
    r = _run(["station", "simulate", "--out", "cap"], tmp_path, ARCAL_PROGRESS="on")
    assert r.returncode == 0, r.stderr
    lines = [x for x in r.stderr.splitlines() if x.startswith("arcal: ")]
    assert lines and all(x.startswith("arcal: station: ") for x in lines), r.stderr
