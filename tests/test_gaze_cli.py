"""`arcal gaze` as a user runs it: simulate -> replay -> sweep; the sweep's crossing latency
against frame-by-frame replays; flags with units; one-line errors with exit code 2."""

import csv
import json
import math

import numpy as np
import pytest

from arcal.cli.gaze import parse_latency_grid_s, parse_rates_hz
from arcal.cli.main import main
from arcal.errors import InputError
from arcal.gaze.sweep import crossing_latency_ms


def run(args, capsys):
    rc = main(args)
    out = capsys.readouterr()
    return rc, out.out, out.err


@pytest.fixture(scope="module")
def far_trace(tmp_path_factory):
    """20 s at 1000 Hz with content at 1.5-3 m (near the 2 m display, where the static model is good)."""
    p = tmp_path_factory.mktemp("gaze") / "trace.csv"
    assert main(["gaze", "simulate", "--duration", "20s", "--rate", "1000Hz", "--seed", "3", "--depths", "1.5,3m",
                 "--out", str(p)]) == 0
    return p


def test_simulate_json(tmp_path, capsys):
    p = tmp_path / "t.csv"
    rc, out, err = run(["gaze", "simulate", "--duration", "2s", "--rate", "500Hz", "--seed", "4", "--out", str(p),
                        "--json"], capsys)
    assert rc == 0, err
    d = json.loads(out)
    assert d["n_samples"] == 1000 and d["rate_hz"] == 500.0
    assert sum(d["share_by_event"].values()) == pytest.approx(1.0)
    assert p.read_text().splitlines()[0] == "t_s,fx_m,fy_m,fz_m,event"


def test_sweep_crossing_matches_frame_by_frame_replays(far_trace, tmp_path, capsys):
    """With HoloLens-2-class noise (0.27 deg) extrapolating noisy samples stops beating the static
    model at some latency; the sweep's crossing equals the one interpolated from replays' frames."""
    out_dir = tmp_path / "sweep"
    rc, out, err = run(["gaze", "sweep", str(far_trace), "--latency", "0..60ms:10ms", "--tracker-rate", "120Hz",
                        "--strategies", "hold,extrapolate", "--tracker-noise", "0.27deg", "--out", str(out_dir),
                        "--json"], capsys)
    assert rc == 0, err
    d = json.loads(out)
    assert (out_dir / "sweep.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert json.loads((out_dir / "sweep.json").read_text())["crossing_latency_ms"] == d["crossing_latency_ms"]
    c = d["crossing_latency_ms"]["extrapolate"]["120"]
    assert c is not None and 0 < c < 60
    means, static = [], None
    for L in range(0, 61, 10):
        frames = tmp_path / f"f{L}.csv"
        rc, o, e = run(["gaze", "replay", str(far_trace), "--display-rate", "90Hz", "--tracker-rate", "120Hz",
                        "--latency", f"{L}ms", "--tracker-noise", "0.27deg", "--strategy", "extrapolate",
                        "--frames-out", str(frames), "--json"], capsys)
        assert rc == 0, e
        jnd = np.array([float(r["jnd"]) for r in csv.DictReader(frames.open()) if r["jnd"]])
        means.append(jnd.mean())
        static = json.loads(o)["vs_static"]["mean_jnd"]
    assert static == pytest.approx(d["static"]["mean_jnd"], rel=1e-12)
    ref, status = crossing_latency_ms(list(range(0, 61, 10)), means, static)
    assert status == "crosses"
    assert c == pytest.approx(ref, abs=1e-9)
    i = int(c // 10)
    assert means[i] < static <= means[i + 1]
    # hold does not amplify the noise: it stays below the static line here
    assert d["crossing_latency_ms"]["hold"]["120"] is None
    assert {x["strategy"]: x["crossing_status"] for x in d["crossings"]}["hold"] == "below static throughout"
    rec = [r for r in d["records"] if r["strategy"] == "hold"]
    assert all(r["mean_jnd_saccades"] is not None for r in rec)


def test_crossing_latency_interpolates():
    assert crossing_latency_ms([0, 10, 20], [0.5, 0.9, 1.3], 1.1) == (pytest.approx(15.0), "crosses")
    assert crossing_latency_ms([0, 10], [1.2, 1.3], 1.1) == (None, "above static throughout")
    assert crossing_latency_ms([0, 10], [0.2, 0.3], 1.1) == (None, "below static throughout")


def test_latency_and_rate_grids():
    assert parse_latency_grid_s("0..60ms:5ms") == pytest.approx(np.arange(13) * 0.005)
    assert parse_latency_grid_s("0..0.02s:10ms") == pytest.approx([0, 0.01, 0.02])
    assert parse_latency_grid_s("0,10,25ms") == pytest.approx([0, 0.01, 0.025])
    assert parse_rates_hz("30,60,120,240Hz") == [30.0, 60.0, 120.0, 240.0]
    assert parse_rates_hz("1kHz") == [1000.0]
    with pytest.raises(InputError, match="has no unit"):
        parse_rates_hz("30,60")
    with pytest.raises(InputError, match="step must be > 0"):
        parse_latency_grid_s("0..60ms:0ms")


@pytest.mark.parametrize("args, match", [
    (["--latency", "20"], "--latency: '20' has no unit"),
    (["--latency", "20Hz"], "unknown unit 'Hz'"),
    (["--tracker-rate", "120"], "--tracker-rate: '120' has no unit"),
    (["--display-rate", "0Hz"], "--display-rate: 0 Hz is implausible"),
    (["--tracker-noise", "0.3"], "--tracker-noise: '0.3' has no unit"),
    (["--user", "nobody"], "unknown user profile 'nobody'"),
])
def test_replay_bad_flags_one_line_exit_2(far_trace, capsys, args, match):
    rc, out, err = run(["gaze", "replay", str(far_trace), *args], capsys)
    assert rc == 2 and out == ""
    assert err.startswith("arcal: error: ") and len(err.strip().splitlines()) == 1
    assert match in err


def test_replay_missing_trace_and_no_half_written_frames(tmp_path, capsys):
    frames = tmp_path / "frames.csv"
    rc, _, err = run(["gaze", "replay", str(tmp_path / "none.csv"), "--frames-out", str(frames)], capsys)
    assert rc == 2 and "none.csv: no such file" in err
    assert not frames.exists()
    bad = tmp_path / "bad.csv"
    bad.write_text("t_s,fx_m,fy_m,fz_m\n0,0,0,-1\n0.001,0,0,0.5\n")
    rc, _, err = run(["gaze", "replay", str(bad), "--frames-out", str(frames)], capsys)
    assert rc == 2 and "bad.csv: fz_m: row 3" in err
    assert not frames.exists()


def test_replay_refuses_a_fixation_at_the_eye(tmp_path, capsys):
    p = tmp_path / "eye.csv"
    p.write_text("t_s,fx_m,fy_m,fz_m\n0,0,0,-1\n0.001,-0.032,0,-0.01\n")
    rc, _, err = run(["gaze", "replay", str(p)], capsys)
    assert rc == 2 and "row 3: fixated point within 2 cm of the left eye" in err


def test_sweep_text_output_and_existing_folder(far_trace, tmp_path, capsys):
    out_dir = tmp_path / "s"
    rc, out, err = run(["gaze", "sweep", str(far_trace), "--latency", "0,30ms", "--tracker-rate", "60Hz",
                        "--strategies", "filter,saccade-aware", "--out", str(out_dir)], capsys)
    assert rc == 0, err
    assert "crossing latency (ms)" in out and "static eye model: mean" in out
    rc, _, err = run(["gaze", "sweep", str(far_trace), "--latency", "0,30ms", "--out", str(out_dir)], capsys)
    assert rc == 2 and "exists already" in err
    rc, _, err = run(["gaze", "sweep", str(far_trace), "--strategies", "psychic", "--out", str(tmp_path / "x")], capsys)
    assert rc == 2 and "unknown strategy 'psychic'" in err
    assert not (tmp_path / "x").exists()


def test_replay_text_has_events_and_static(far_trace, capsys):
    rc, out, err = run(["gaze", "replay", str(far_trace), "--tracker-rate", "30Hz", "--latency", "50ms",
                        "--strategy", "saccade-aware"], capsys)
    assert rc == 0, err
    for word in ("fixation", "saccade", "pursuit", "vergence", "outside saccades", "static mean JND"):
        assert word in out
    assert math.isfinite(float(out.split("all")[1].split()[1]))


def test_replay_refuses_a_doubled_column_and_a_huge_field_in_one_line(tmp_path, capsys):
    p = tmp_path / "twice.csv"
    p.write_text("t_s,fx_m,fy_m,fz_m,fz_m\n0,0,0,-1,-2\n0.001,0,0,-1,-2\n")
    rc, out, err = run(["gaze", "replay", str(p)], capsys)
    assert rc == 2 and out == "" and len(err.strip().splitlines()) == 1
    assert f"{p}: header: column 'fz_m' appears twice in the header" in err
    p.write_text("t_s,fx_m,fy_m,fz_m,event\n0,0,0,-1,fixation\n0.001,0,0,-1," + "x" * 200_000 + "\n")
    rc, out, err = run(["gaze", "replay", str(p)], capsys)
    assert rc == 2 and len(err.strip().splitlines()) == 1
    assert f"{p}: row 3: a line of 200013 characters (at most 131072)" in err


def test_simulate_round_trips_through_replay_of_the_file(tmp_path, capsys):
    """The CSV that simulate writes reads back to the simulator's trace bit for bit, and the share
    of each event in its summary is the trace's, by label."""
    from arcal.gaze.trace import read_trace, simulate_trace

    p = tmp_path / "t.csv"
    rc, out, err = run(["gaze", "simulate", "--duration", "30s", "--rate", "500Hz", "--seed", "9", "--out", str(p),
                        "--json"], capsys)
    assert rc == 0, err
    tr, back = simulate_trace(30.0, 500.0, seed=9), read_trace(p)
    assert np.array_equal(back.t_s.view(np.uint64), tr.t_s.view(np.uint64))
    assert np.array_equal(back.fixation_m.view(np.uint64), tr.fixation_m.view(np.uint64))
    share = json.loads(out)["share_by_event"]
    labels, counts = np.unique(tr.event, return_counts=True)
    assert list(share) == labels.tolist()
    assert list(share.values()) == [c / len(tr) for c in counts.tolist()]


def test_frames_out_holds_the_replays_floats_exactly(far_trace, tmp_path, capsys):
    from arcal.gaze.replay import prepare_trace, replay
    from arcal.gaze.trace import read_trace
    from arcal.profiles import load_headset, load_user

    frames = tmp_path / "frames.csv"
    rc, _, err = run(["gaze", "replay", str(far_trace), "--tracker-rate", "60Hz", "--latency", "35ms",
                      "--frames-out", str(frames)], capsys)
    assert rc == 0, err
    viewer = load_user("average").viewer()
    res = replay(prepare_trace(read_trace(far_trace, viewer=viewer), viewer), load_headset("hololens1").true_display(),
                 display_rate_hz=90.0, tracker_rate_hz=60.0, latency_s=0.035)
    rows = list(csv.DictReader(frames.open()))
    assert [r["event"] for r in rows] == res.event.tolist()
    back = {k: np.array([float(r[k]) if r[k] else np.nan for r in rows]) for k in ("t_s", "vergence_error_arcmin", "jnd")}
    assert np.array_equal(back["t_s"], res.t_s)
    assert np.array_equal(back["vergence_error_arcmin"], res.error_arcmin, equal_nan=True)
    assert np.array_equal(back["jnd"], res.jnd, equal_nan=True)
    assert np.isnan(res.error_arcmin).any()  # blinks: empty fields
