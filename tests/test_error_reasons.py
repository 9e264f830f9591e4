"""Refusals re-raised as InputError keep what is wrong and name the location once:
arcal.errors.reason_of, not a split of the message text."""

import pytest

from arcal.cli.main import main
from arcal.errors import InputError, UnitError, reason_of
from arcal.units import parse_length_m


def test_reason_of_strips_only_the_name_it_is_given():
    with pytest.raises(UnitError) as exc:
        parse_length_m("64", name="--ipd")
    assert str(exc.value).startswith("--ipd: ")
    assert reason_of(exc.value, "--ipd") == str(exc.value)[len("--ipd: "):]
    # arcal.units keeps the detail apart: the same reason whatever name the caller knows
    assert reason_of(exc.value) == reason_of(exc.value, "--nc") == str(exc.value)[len("--ipd: "):]
    # an error without a detail: only the name given is stripped
    assert reason_of(UnitError("a: b: c"), "a") == "b: c"  # a colon in the reason stays
    assert reason_of(UnitError("a: b: c"), "--nc") == "a: b: c"
    e = InputError("must be > 0: see the docs", source="f.toml", field="x")
    assert str(e) == "f.toml: x: must be > 0: see the docs"
    assert reason_of(e) == reason_of(e, "f.toml") == "must be > 0: see the docs"


@pytest.mark.parametrize("args, flag", [
    (["demo", "--out", "o", "--tracker-latency", "20"], "--tracker-latency"),
    (["demo", "--out", "o", "--gaze-speed", "abc"], "--gaze-speed"),
    (["demo", "--out", "o", "--tracker-noise", "1"], "--tracker-noise"),
    (["demo", "--out", "o", "--tuning-noise", "1"], "--tuning-noise"),
    (["predict", "alignment", "--calibration", "c.json", "--tracker-noise", "1"], "--tracker-noise"),
    (["predict", "eyes", "--fixation=0,0,-1m", "--ipd", "64"], "--ipd"),
])
def test_the_flag_is_named_once(tmp_path, monkeypatch, capsys, args, flag):
    monkeypatch.chdir(tmp_path)
    assert main(args) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"arcal: error: {flag}: ") and err.count(flag) == 1 + err.count(f"e.g. {flag}"), err
