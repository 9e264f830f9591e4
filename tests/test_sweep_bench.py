"""Bench records that can fail: sample counts and spread on every record, targets
judged on what was measured."""

from __future__ import annotations

import numpy as np
import pytest

from arcal.pipeline.bench import _rec, _spread


def test_record_carries_sample_count_and_spread():
    r = _rec("spaam", "eye", None, 0.5, "mm", 4, samples=[3e-5, 1e-5, 2e-5, 9e-5])
    assert r["n"] == 4
    assert (r["seconds_min"], r["seconds_median"], r["seconds_max"]) == pytest.approx((1e-5, 2.5e-5, 9e-5))
    assert r["seconds"] == r["seconds_median"]
    # the spaam eye target is 50 us: the median 25 us meets it
    assert r["target_seconds"] == 50e-6 and r["meets_target"] is True


def test_target_judged_on_the_median_per_operation():
    # 3 samples of 1e6 operations: 0.3, 0.4, 2.0 s -> 0.4 us per operation, over the 0.2 us target
    r = _rec("gc-update", "batch", None, 1e-7, "entry", 10**6, samples=[0.3, 0.4, 2.0], per=10**6)
    assert r["seconds"] == pytest.approx(4e-7) and r["seconds_max"] == pytest.approx(2e-6)
    assert r["operations_per_sample"] == 10**6 and r["meets_target"] is False


def test_a_single_timing_says_so():
    r = _rec("demo", "total", 7.5, float("nan"), "-", 1, target_seconds=6.0)
    assert r["n"] == 1 and r["seconds_min"] == r["seconds_max"] == 7.5
    assert r["meets_target"] is False


def test_spread_divides_by_operations():
    s = _spread(np.array([2.0, 4.0]), per=2)
    assert s == {"n": 2, "seconds_min": 1.0, "seconds_median": 1.5, "seconds_max": 2.0}
