"""Bad inputs, third round (docs/bad-inputs.md counts them): seeds out of numpy's range, headsets
that put a screen behind the eye, rig folders that name no alignments. Each: exit code 2, one line
on stderr naming the file or flag and the field, no traceback, nothing written."""

from __future__ import annotations

import pytest

from arcal.cli.main import main

def _listing(d):
    return sorted(str(p.relative_to(d)) for p in d.rglob("*"))


def _one_bad(args, capsys, tmp_path, *, names):
    before = _listing(tmp_path)
    rc = main(args)
    err = capsys.readouterr().err
    assert rc == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in err, err
    for n in names:
        assert n in err, (n, err)
    assert _listing(tmp_path) == before
    return err


@pytest.mark.parametrize("args", [
    ["station", "simulate", "--out", "OUT", "--seed", "-1"],
    ["station", "simulate", "--out", "OUT", "--unit-seed", "-3"],
    ["gaze", "simulate", "--out", "OUT.csv", "--seed", "-5"],
    ["sweep", "--units", "2", "--users", "2", "--out", "OUT", "--seed", "-1"],
    ["noparallax", "simulate", "--out", "OUT.csv", "--seed", "2e3"],
    ["score", "--calibration", "cal.json", "--out", "OUT", "--seed", "99999999999999999999"],
])
def test_seeds_outside_numpys_range_are_refused(args, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    _one_bad(args, capsys, tmp_path, names=["--seed" if "--seed" in args else "--unit-seed"])


@pytest.mark.parametrize("edit, field", [
    ((('distance = "2m"', 'distance = "0.1m"'), ('left_offset = "0.4mm,-0.6mm,0mm"', 'left_offset = "0.4mm,-0.6mm,300mm"')),
     "display.actual.left_offset"),
    ((('distance = "2m"', 'distance = "0.02m"'),), "display.distance"),
    ((('distance = "2m"', 'distance = "500m"'),), "display.distance"),
])
def test_impossible_headsets_are_refused_before_a_capture(edit, field, capsys, tmp_path, monkeypatch):
    from tests.conftest import REPO

    t = (REPO / "data" / "headsets" / "hololens1.toml").read_text()
    for old, new in edit:
        assert old in t
        t = t.replace(old, new)
    (tmp_path / "h.toml").write_text(t)
    monkeypatch.chdir(tmp_path)
    _one_bad(["station", "simulate", "--headset", "h.toml", "--out", "cap"], capsys, tmp_path,
             names=["h.toml", field])
