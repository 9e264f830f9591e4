"""Gaze traces: the simulator's main sequence and events, the CSV layouts, bad input."""

import math

import numpy as np
import pytest

from arcal.errors import InputError
from arcal.eye import solve_gaze
from arcal.gaze.trace import (ALL_EVENTS, GazeTrace, read_trace, saccade_duration_s, simulate_trace, trace_csv_text,
                              write_trace)
from arcal.profiles import load_user
from arcal.conventions import gaze_direction


@pytest.fixture(scope="module")
def long_trace():
    return simulate_trace(60.0, 1000.0, seed=5)


def _runs(mask):
    d = np.diff(np.r_[0, mask.astype(int), 0])
    return list(zip(np.nonzero(d == 1)[0], np.nonzero(d == -1)[0]))


def _angle(a, b):
    a, b = a / np.linalg.norm(a), b / np.linalg.norm(b)
    return math.acos(min(1.0, float(a @ b)))


def test_saccades_follow_the_main_sequence(long_trace):
    """Duration 21 ms + 2.2 ms/deg (Carpenter 1988) to one sample; peak velocity (pi/2) A / D."""
    tr = long_trace
    runs = _runs(tr.event == "saccade")
    assert len(runs) > 30
    amps = []
    for a, b in runs:
        F = tr.fixation_m
        A = _angle(F[a - 1], F[b])  # from the fixation before to the one after
        D = float(saccade_duration_s(A))
        assert (b - a) / 1000.0 == pytest.approx(D, abs=1.01e-3)
        step = [_angle(F[k], F[k + 1]) * 1000.0 for k in range(a - 1, b)]
        assert max(step) == pytest.approx(0.5 * math.pi * A / D, rel=0.03)
        amps.append(math.degrees(A))
    # drawn as 1-20 deg in azimuth/elevation, measured here on the great circle
    assert 0.9 <= min(amps) and max(amps) <= 20.5 and max(amps) > 15.0
    peak = 0.5 * math.pi * math.radians(20) / float(saccade_duration_s(math.radians(20)))
    assert math.degrees(peak) == pytest.approx(483.3, abs=0.5)  # the docs' figure for 20 deg


def test_events_depths_and_reproducibility(long_trace):
    tr = long_trace
    share = {e: float(np.mean(tr.event == e)) for e in ALL_EVENTS}
    for e in ("fixation", "saccade", "pursuit", "vergence", "blink"):
        assert share[e] > 0.005, e
    assert np.isnan(tr.fixation_m[tr.event == "blink"]).all()
    ok = tr.valid
    r = np.linalg.norm(tr.fixation_m[ok], axis=1)
    assert r.min() >= 0.3 - 1e-12 and r.max() <= 3.0 + 1e-12
    # pursuit moves at 5-25 deg/s
    for a, b in _runs(tr.event == "pursuit")[:10]:
        v = _angle(tr.fixation_m[a], tr.fixation_m[b - 1]) / ((b - 1 - a) / 1000.0)
        assert 4.9 <= math.degrees(v) <= 25.1
    again = simulate_trace(60.0, 1000.0, seed=5)
    assert np.array_equal(again.fixation_m, tr.fixation_m, equal_nan=True)
    other = simulate_trace(60.0, 1000.0, seed=6)
    assert not np.array_equal(other.fixation_m, tr.fixation_m, equal_nan=True)


def test_csv_round_trip_is_exact(tmp_path):
    tr = simulate_trace(3.0, 500.0, seed=2)
    p = tmp_path / "t.csv"
    write_trace(p, tr)
    back = read_trace(p)
    assert np.array_equal(back.t_s, tr.t_s)
    assert np.array_equal(back.fixation_m, tr.fixation_m, equal_nan=True)
    assert back.event.tolist() == tr.event.tolist()
    with pytest.raises(InputError, match="exists already"):
        write_trace(p, tr)


def test_recorded_log_without_events_marks_dropouts(tmp_path):
    p = tmp_path / "log.csv"
    p.write_text("t_s,fx_m,fy_m,fz_m\n0.0,0,0,-1\n0.01,,,\n0.02,0.1,0,-1\n")
    tr = read_trace(p)
    assert tr.event.tolist() == ["fixation", "dropout", "fixation"]
    assert tr.valid.tolist() == [True, False, True]


def test_eye_direction_layout_recovers_the_fixation(tmp_path):
    viewer = load_user("atypical").viewer()
    rng = np.random.default_rng(0)
    P = np.c_[rng.uniform(-0.4, 0.4, 50), rng.uniform(-0.3, 0.3, 50), rng.uniform(-3.0, -0.3, 50)]
    rows = ["t_s,left_dx,left_dy,left_dz,right_dx,right_dy,right_dz,event"]
    for k, X in enumerate(P):
        d = []
        for i, e in enumerate(("left", "right")):
            th, tv, _ = solve_gaze(viewer.centers_m[i], X, viewer.models[i], e)
            d += list(gaze_direction(th, tv) * (1.0 + i))  # any length
        rows.append(f"{k / 100!r}," + ",".join(repr(float(x)) for x in d) + ",fixation")
    rows.append("0.5,,,,,,,blink")
    p = tmp_path / "dirs.csv"
    p.write_text("\n".join(rows) + "\n")
    tr = read_trace(p, viewer=viewer)
    assert tr.layout == "eye-directions"
    assert np.abs(tr.fixation_m[:-1] - P).max() < 1e-9
    assert not tr.valid[-1] and tr.event[-1] == "blink"
    with pytest.raises(InputError, match="needs the user's eye model"):
        read_trace(p)


@pytest.mark.parametrize("text, match", [
    ("t,x,y,z\n0,0,0,-1\n", "neither layout"),
    ("t_s,fx_m,fy_m,fz_m\n0,0,0,-1\n0,0,0,-1\n", "row 3: times must increase"),
    ("t_s,fx_m,fy_m,fz_m\n0,0,0,-1\n1,0,0,1\n", "row 3: the fixated point must lie in front"),
    ("t_s,fx_m,fy_m,fz_m,event\n0,0,0,-1,fixation\n1,0,0,-1,nap\n", "unknown event 'nap'"),
    ("t_s,fx_m,fy_m,fz_m\n0,0,0,-1\n1,0,,-1\n", "row 3: not a number: ''"),
    ("t_s,fx_m,fy_m,fz_m\n0,0,0,-1\n1,0,0,abc\n", "fz_m: row 3: not a number"),
    ("t_s,fx_m,fy_m,fz_m\n0,0,0,-1\n", "fewer than two samples"),
    ("", "empty file"),
])
def test_bad_traces_name_file_row_and_column(tmp_path, text, match):
    p = tmp_path / "bad.csv"
    p.write_text(text)
    with pytest.raises(InputError, match=match) as exc:
        read_trace(p)
    assert str(p) in str(exc.value)


def test_missing_file_and_folder(tmp_path):
    with pytest.raises(InputError, match="no such file"):
        read_trace(tmp_path / "nope.csv")
    with pytest.raises(InputError, match="is a folder"):
        read_trace(tmp_path)


def test_csv_text_leaves_blinks_empty():
    tr = GazeTrace([0.0, 0.1], [[0, 0, -1], [np.nan] * 3], ["fixation", "blink"])
    assert trace_csv_text(tr).splitlines()[2] == "0.1,,,,blink"


# -- the fast reader and writer ------------------------------------------------------------------------

import csv as _csv  # noqa: E402  (the oracle's parser: Python's csv module, nothing of arcal's)

from arcal.gaze import trace as trace_mod  # noqa: E402


def _oracle(text):
    """The fixation layout parsed with Python's csv module and float(): (t, F, labels)."""
    rows = list(_csv.reader(text.lstrip("\ufeff").splitlines()))
    head = [h.strip() for h in rows[0]]
    ix = [head.index(c) for c in ("t_s", "fx_m", "fy_m", "fz_m")]
    ev = head.index("event") if "event" in head else None
    t, F, lab = [], [], []
    for r in rows[1:]:
        if not r or all(not c.strip() for c in r):
            continue
        t.append(float(r[ix[0]]))
        v = [r[i].strip() for i in ix[1:]]
        F.append([float(x) for x in v] if any(v) else [math.nan] * 3)
        e = r[ev].strip() if ev is not None else ""
        lab.append(e or ("dropout" if not any(v) else "fixation"))
    return np.array(t), np.array(F), lab


def _random_log(rng, n):
    """A recorded-log-like CSV: columns in a shuffled order with extra ones, numbers written in
    several ways (repr, %.17g, %.6e, integers, padded with spaces), quoted labels, dropouts,
    blank lines, CRLF or LF, a BOM or not."""
    cols = ["t_s", "fx_m", "fy_m", "fz_m", "event", "note", "pupil_mm"]
    rng.shuffle(cols)
    t = np.cumsum(rng.uniform(1e-4, 2e-2, n))
    F = np.c_[rng.uniform(-0.5, 0.5, n), rng.uniform(-0.4, 0.4, n), -rng.uniform(0.2, 5.0, n)]
    F[rng.integers(0, n, 3)] = [0.0, -0.0, -1.0]
    fmts = [repr, lambda x: "%.17g" % x, lambda x: "%.6e" % x, lambda x: f" {x!r} "]
    labels = ["fixation", "saccade", "pursuit", "vergence", "blink", "dropout"]
    lines = [",".join(cols)]
    for i in range(n):
        gap = rng.random() < 0.1
        fmt = fmts[rng.integers(len(fmts))]
        lab = labels[rng.integers(len(labels))]
        vals = {"t_s": fmt(float(t[i])), "note": rng.choice(["", "ok", "a b"]), "pupil_mm": "%.2f" % rng.uniform(2, 6),
                "event": f'"{lab}"' if rng.random() < 0.3 else f" {lab}",
                "fx_m": "" if gap else fmt(float(F[i, 0])), "fy_m": "" if gap else fmt(float(F[i, 1])),
                "fz_m": "" if gap else fmt(float(F[i, 2]))}
        if gap and rng.random() < 0.5:
            vals["event"] = ""  # a dropout without a label
        lines.append(",".join(vals[c] for c in cols))
        if rng.random() < 0.02:
            lines.append("")
    nl = "\r\n" if rng.random() < 0.5 else "\n"
    return ("\ufeff" if rng.random() < 0.5 else "") + nl.join(lines) + nl


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_fast_reader_equals_a_csv_module_parse(tmp_path, monkeypatch, seed):
    """Bit for bit the arrays of Python's csv module and float(), and the fast path took the file
    (the row-by-row parser is made to fail)."""
    text = _random_log(np.random.default_rng(seed), 3000)
    p = tmp_path / "log.csv"
    p.write_bytes(text.encode("utf-8"))
    t, F, lab = _oracle(text)

    def no_reference(*a, **k):
        raise AssertionError("the fast path gave this file to the reference parser")

    monkeypatch.setattr(trace_mod, "_read_reference", no_reference)
    tr = read_trace(p)
    assert np.array_equal(tr.t_s.view(np.uint64), t.view(np.uint64))
    assert np.array_equal(tr.fixation_m.view(np.uint64), F.view(np.uint64))
    assert tr.event.tolist() == lab


def test_eye_direction_layout_fast_path_equals_the_reference(tmp_path):
    viewer = load_user("average").viewer()
    rng = np.random.default_rng(4)
    n = 500
    D = np.c_[rng.uniform(-0.3, 0.3, (n, 2)), -rng.uniform(0.8, 1.2, n), rng.uniform(-0.3, 0.3, (n, 2)),
              -rng.uniform(0.8, 1.2, n)][:, [0, 1, 2, 3, 4, 5]]
    rows = ["t_s,left_dx,left_dy,left_dz,right_dx,right_dy,right_dz"]
    for k in range(n):
        rows.append(f"{k / 250!r}," + ("" if k % 50 == 7 else ",".join(repr(float(x)) for x in D[k])) + (",,,,,"
                                                                                                   if k % 50 == 7 else ""))
    text = "\n".join(rows) + "\n"
    p = tmp_path / "dirs.csv"
    p.write_text(text)
    fast = read_trace(p, viewer=viewer)
    ref = trace_mod._read_reference(str(p), text, viewer)
    assert fast.layout == ref.layout == "eye-directions"
    assert np.array_equal(fast.fixation_m, ref.fixation_m, equal_nan=True)
    assert np.array_equal(fast.event_code, ref.event_code) and fast.event[7] == "dropout"


def _random_bits_trace(rng, n):
    """Floats of every magnitude (random exponents and mantissas, subnormals, -0.0), runs of
    repeated points, blinks: what the writer must write exactly."""
    t = np.unique(np.r_[rng.uniform(-1e3, 1e4, n - 10), 10.0 ** rng.uniform(-300, -1, 10)])
    assert len(t) == n
    mag = 10.0 ** rng.uniform(-300, 3.5, (n, 3))
    F = rng.choice([-1.0, 1.0], (n, 3)) * mag
    F[:, 2] = -np.abs(F[:, 2])
    F[rng.integers(0, n, 20), 0] = -0.0
    F[rng.integers(0, n, 20), 1] = 0.0
    F[rng.integers(0, n, 10), 1] = 5e-324
    F[rng.integers(0, n, 10), 0] = -2.2250738585072014e-308
    for a in rng.integers(0, n - 40, 30):  # fixations: the same point for a while (-0.0 beside 0.0 too)
        F[a:a + 25] = F[a]
        F[a + 25, 0] = -F[a, 0] if F[a, 0] == 0 else F[a, 0]
    codes = rng.integers(0, 4, n).astype(np.int8)
    blink = rng.random(n) < 0.05
    F[blink] = np.nan
    codes[blink] = 4
    return GazeTrace(t, F, codes)


@pytest.mark.parametrize("seed", [0, 1])
def test_round_trip_is_bit_exact_for_any_float(tmp_path, monkeypatch, seed):
    tr = _random_bits_trace(np.random.default_rng(seed), 5000)
    whole = trace_mod.trace_csv_bytes(tr)
    monkeypatch.setattr(trace_mod, "_WRITE_PART_ROWS", 37)  # many parts on the two threads
    assert trace_mod.trace_csv_bytes(tr) == whole
    p = tmp_path / "bits.csv"
    write_trace(p, tr)
    assert p.read_bytes() == whole

    def no_reference(*a, **k):
        raise AssertionError("the fast path gave the writer's file to the reference parser")

    monkeypatch.setattr(trace_mod, "_read_reference", no_reference)
    back = read_trace(p)
    assert np.array_equal(back.t_s.view(np.uint64), tr.t_s.view(np.uint64))
    assert np.array_equal(back.fixation_m.view(np.uint64), tr.fixation_m.view(np.uint64))
    assert np.array_equal(back.event_code, tr.event_code)


def _digits(s):
    m = s.lstrip("-").split("e")[0].replace(".", "").strip("0")
    return len(m)


def test_written_floats_are_shortest_and_each_value_reads_back():
    """Each number has no more significant digits than Python's repr (the shortest round trip),
    and float() of it is the value; the text has no quotes."""
    tr = _random_bits_trace(np.random.default_rng(5), 2000)
    lines = trace_mod.trace_csv_text(tr).splitlines()
    assert lines[0] == "t_s,fx_m,fy_m,fz_m,event" and '"' not in "".join(lines)
    for k, line in enumerate(lines[1:]):
        ts, *xyz, ev = line.split(",")
        assert ev == tr.event[k]
        for s, v in zip([ts] + xyz, [tr.t_s[k], *tr.fixation_m[k]]):
            if not tr.valid[k] and s is not ts:
                assert s == ""
                continue
            assert float(s) == v and math.copysign(1, float(s)) == math.copysign(1, v)
            assert _digits(s) <= _digits(repr(float(v))), (s, repr(float(v)))


HEADER = "t_s,fx_m,fy_m,fz_m\n"
LONG = "9" * 200_000


@pytest.mark.parametrize("text, match, field", [
    ("t_s,fx_m,fy_m,fz_m,fx_m\n0,0,0,-1,1\n1,0,0,-1,1\n", "column 'fx_m' appears twice in the header (columns 2 and 5)",
     "header"),
    ("t_s, event,fx_m,fy_m,fz_m,event \n0,x,0,0,-1,x\n", "column 'event' appears twice", "header"),
    ("t_s,fx_m,fy_m,fz_m,note\n0,0,0,-1,a\n1,0,0,-1," + LONG + "\n", "row 3: a line of 200009 characters (at most 131072)", None),
    ("t_s,fx_m,fy_m,fz_m,event\n0,0,0,-1,fixation\n1,0,0,-1," + LONG + "\n", "row 3: a line of", None),
    (HEADER + "0,0,0,-1\n1,0," + LONG + ",-1\n", "row 3: a line of", None),
    ("t_s,fx_m,fy_m,fz_m\r\n0,0,0,-1\r\n\r\n1,0,abc,-1\r\n", "row 4: not a number: 'abc'", "fy_m"),
    (HEADER + "0,0,0,-1\n\n\n1,0,nan,-1\n", "row 5: not finite: 'nan'", "fy_m"),
    (HEADER + "0,0,0,-1\n1,inf,0,-1\n", "row 3: not finite: 'inf'", "fx_m"),
    (HEADER + "0,0,0,-1\n1,NaN(1),0,-1\n", "row 3: not a number: 'NaN(1)'", "fx_m"),
    (HEADER + "0,0,0,-1\n1,0,,-1\n", "row 3: not a number: ''", "fy_m"),
    ("t_s,fx_m,fy_m,fz_m,event\n0,0,0,-1,fixation\n\n1,0,0,-1,nap\n", "row 4: unknown event 'nap'", "event"),
    ("t_s,fx_m,fy_m,fz_m,event\n0,0,0,-1,fixation\n1,0,0,-1,\n", "row 3: empty event", "event"),
    (HEADER + "0,0,0,-1\n1,0,0\n", "row 3: 3 fields, the header has 4", None),
    (HEADER + "0,0,0,-1\n\n0,0,0,-1\n", "row 4: times must increase strictly (0.0 after 0.0)", "t_s"),
    (HEADER + "0,0,0,-1\nnan,0,0,-1\n", "row 3: non-finite time", "t_s"),
    (HEADER + "0,0,0,-1\n,0,0,-1\n", "row 3: not a number: ''", "t_s"),
    (HEADER + "0,0,0,-1\n1,20000,0,-1\n", "row 3: fixated point farther than 10 km", "fx_m"),
    (HEADER + "\n0,0,0,-1\n1,0,0,0\n", "row 4: the fixated point must lie in front", "fz_m"),
    (HEADER, "fewer than two samples", None),
    ("\ufeff" + HEADER + "0,0,0,-1\n", "fewer than two samples", None),
    ("  \n" + HEADER, "empty file", None),
])
def test_refusals_name_file_row_and_column(tmp_path, text, match, field):
    p = tmp_path / "bad.csv"
    p.write_text(text, newline="")
    with pytest.raises(InputError, match=match.replace("(", r"\(").replace(")", r"\)")) as exc:
        read_trace(p)
    assert exc.value.source == str(p) and exc.value.field == field
    assert str(p) in str(exc.value)
    # the row-by-row parser says the same
    with pytest.raises(InputError) as ref:
        trace_mod._read_reference(str(p), text.lstrip("\ufeff"), None)
    assert str(ref.value) == str(exc.value)


@pytest.mark.parametrize("text, row, field, match", [
    ("t_s,left_dx,left_dy,left_dz,right_dx,right_dy,right_dz\n0,0,0,-1,0,0,-1\n\n1,0,0,0,0,0,-1\n", 4, "left_dx",
     "a zero gaze direction"),
    ("t_s,left_dx,left_dy,left_dz,right_dx,right_dy,right_dz\n0,0,0,-1,0,0,-1\n1,0,0,-1,0.1,0,0.2\n", 3, "left_dz",
     "a gaze direction must point forward"),
])
def test_eye_direction_refusals_name_the_row(tmp_path, text, row, field, match):
    p = tmp_path / "dirs.csv"
    p.write_text(text)
    with pytest.raises(InputError, match=f"row {row}: {match}") as exc:
        read_trace(p, viewer=load_user("average").viewer())
    assert exc.value.source == str(p) and exc.value.field == field


def test_not_utf8_too_large_and_odd_but_valid_files(tmp_path, monkeypatch):
    p = tmp_path / "latin1.csv"
    p.write_bytes(b"t_s,fx_m,fy_m,fz_m,note\n0,0,0,-1,caf\xe9\n1,0,0,-1,x\n")
    with pytest.raises(InputError, match="not a UTF-8 text file"):
        read_trace(p)
    p.write_bytes("t_s,fx_m,fy_m,fz_m,note\n0,0,0,-1,café\n1,0,0,-1,x\n".encode())
    assert len(read_trace(p)) == 2
    monkeypatch.setattr(trace_mod, "MAX_TRACE_BYTES", 16)
    with pytest.raises(InputError, match="file larger than 16 bytes") as exc:
        read_trace(p)
    assert exc.value.source == str(p)
    monkeypatch.undo()
    # what the fast path leaves to the row-by-row parser still reads as before: rows of empty
    # fields are skipped, longer rows than the header are taken, '1_0' is Python's ten
    p.write_text(HEADER + "0,0,0,-1\n,,,\n1_0,0,0,-1,extra\n")
    tr = read_trace(p)
    assert tr.t_s.tolist() == [0.0, 10.0] and len(tr) == 2


def test_a_fifo_is_refused_without_waiting_for_a_writer(tmp_path):
    import os

    fifo = tmp_path / "trace.csv"
    os.mkfifo(fifo)
    with pytest.raises(InputError, match="is not a regular file") as exc:
        read_trace(fifo)
    assert exc.value.source == str(fifo)
