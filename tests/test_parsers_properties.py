"""Property tests of the parsers: units and CSV (hypothesis, seeded)."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from arcal.errors import InputError, UnitError
from arcal.tabular import read_csv
from arcal.units import parse_angle_rad, parse_distance_m, parse_length_m, parse_vector_m

FACT = {"mm": 1e-3, "cm": 1e-2, "m": 1.0}
ANG = {"deg": math.pi / 180, "arcmin": math.pi / 10800, "rad": 1.0}
finite = st.floats(-1e6, 1e6, allow_nan=False, allow_infinity=False)


@settings(max_examples=300, deadline=None, derandomize=True)
@given(finite, st.sampled_from(sorted(FACT)))
def test_length_round_trip(x, unit):
    assert parse_length_m(f"{x!r}{unit}") == pytest.approx(x * FACT[unit], rel=1e-15, abs=0)


@settings(max_examples=200, deadline=None, derandomize=True)
@given(finite, st.sampled_from(sorted(ANG)))
def test_angle_round_trip(x, unit):
    assert parse_angle_rad(f"{x!r}{unit}") == pytest.approx(x * ANG[unit], rel=1e-15, abs=0)


@settings(max_examples=200, deadline=None, derandomize=True)
@given(st.lists(finite, min_size=3, max_size=3), st.sampled_from(sorted(FACT)))
def test_vector_one_unit_applies_to_all(xs, unit):
    got = parse_vector_m(",".join(repr(x) for x in xs) + unit)
    np.testing.assert_allclose(got, np.array(xs) * FACT[unit], rtol=1e-15)


@settings(max_examples=200, deadline=None, derandomize=True)
@given(st.floats(1e-3, 1e3))
def test_diopters(D):
    assert parse_distance_m(f"{D!r}D") == pytest.approx(1 / D, rel=1e-15)


@settings(max_examples=500, deadline=None, derandomize=True)
@given(st.text(max_size=30))
def test_garbage_is_a_unit_error_never_a_crash(s):
    for parse in (parse_length_m, parse_angle_rad, parse_distance_m, parse_vector_m):
        try:
            v = parse(s)
        except UnitError:
            continue
        assert all(math.isfinite(x) or x == math.inf for x in np.atleast_1d(v))


@settings(max_examples=150, deadline=None, derandomize=True)
@given(st.lists(st.tuples(st.sampled_from(["left", "right"]), finite, finite), min_size=1, max_size=20))
def test_csv_round_trip(tmp_path_factory, rows):
    p = tmp_path_factory.mktemp("csv") / "t.csv"
    p.write_text("eye,a,b\n" + "".join(f"{e},{a!r},{b!r}\n" for e, a, b in rows))
    got = read_csv(p, {"eye": ("left", "right"), "a": float, "b": float})
    assert [(r["eye"], r["a"], r["b"]) for r in got] == rows


@settings(max_examples=300, deadline=None, derandomize=True)
@given(st.text(alphabet=st.characters(blacklist_categories=("Cs",)), max_size=200))
def test_csv_garbage_is_an_input_error_never_a_crash(tmp_path_factory, text):
    p = tmp_path_factory.mktemp("csv") / "g.csv"
    p.write_text(text, encoding="utf-8")
    try:
        read_csv(p, {"eye": ("left", "right"), "a": float})
    except InputError as exc:
        assert str(p) in str(exc)
