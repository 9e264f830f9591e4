"""SPAAM's leave-one-out validation: refits for few alignments, the closed form (one Gauss-Newton
step per left-out alignment) for many; the two agree where both apply, and the closed form is exact
for linear least squares."""

import numpy as np
import pytest

import calibration.spaam as sp
from arcal.eye import EyeModel
from arcal.profiles import load_headset, load_user
from simulation.users import simulate_alignments, spread_points


def _alignments(n, seed, user="atypical"):
    h, u = load_headset("hololens1"), load_user(user)
    d, v = h.true_display(), u.viewer()
    rng = np.random.default_rng(seed)
    X = spread_points(v, d, "left", n, [0.5, 0.8, 1.1, 1.5, 2.0], rng)
    return simulate_alignments(v, d, "left", X, rng, noise_px=2.0), d.left


def test_one_step_is_exact_for_linear_least_squares():
    rng = np.random.default_rng(3)
    n, p = 40, 5
    J = rng.normal(size=(2 * n, p))
    y = J @ rng.normal(size=p) + rng.normal(0, 0.3, 2 * n)
    theta = np.linalg.lstsq(J, y, rcond=None)[0]
    r = J @ theta - y  # prediction - observation
    e, shifts = sp._loo_one_step(J, r, slice(0, p))
    for i in (0, 7, n - 1):
        keep = np.r_[0:2 * i, 2 * i + 2:2 * n]
        t_i = np.linalg.lstsq(J[keep], y[keep], rcond=None)[0]
        np.testing.assert_allclose(theta + shifts[i], t_i, rtol=0, atol=1e-12)
        np.testing.assert_allclose(e[i], J[2 * i:2 * i + 2] @ t_i - y[2 * i:2 * i + 2], rtol=0, atol=1e-12)


def test_leverage_one_is_refused():
    J = np.zeros((6, 2))
    J[0, 0] = 1.0  # only alignment 0 constrains the first parameter
    J[2:, 1] = 1.0
    with pytest.raises(np.linalg.LinAlgError):
        sp._loo_one_step(J, np.ones(6), slice(0, 2))


@pytest.mark.parametrize("model", ["full", "eye", "gc-eye"])
def test_one_step_agrees_with_refits(monkeypatch, model):
    al, screen = _alignments(60, 5)
    fits = {}
    for name, limit in (("refits", 10 ** 9), ("one-step", 0)):
        monkeypatch.setattr(sp, "LOO_REFIT_MAX_N", limit)
        monkeypatch.setattr(sp, "LOO_REFIT_PER_PARAMETER", 10 ** 9 if limit else 0)
        fits[name] = sp.fit_model(model, al, screen=screen, eye="left", model=EyeModel())
        assert fits[name].loo_method == name
    a, b = fits["refits"], fits["one-step"]
    assert b.loo_rms_px == pytest.approx(a.loo_rms_px, rel=5e-3)
    np.testing.assert_allclose(b.eye_position_sd_jackknife_m, a.eye_position_sd_jackknife_m, rtol=0.03)
    assert a.loo_rms_px > a.rms_px  # a prediction error, not the training residual


def test_which_method_by_count():
    # gc-eye has 3 parameters: refits below 30 alignments, the closed form from 30
    al20, scr = _alignments(20, 1)
    al30, _ = _alignments(30, 1)
    assert sp.fit_gc_eye(al20, scr, "left").loo_method == "refits"
    assert sp.fit_gc_eye(al30, scr, "left").loo_method == "one-step"
    # the full model's 11 parameters: refits up to LOO_REFIT_MAX_N (100)
    al100, _ = _alignments(100, 2)
    al101, _ = _alignments(101, 2)
    assert sp.fit_full(al100).loo_method == "refits"
    assert sp.fit_full(al101).loo_method == "one-step"
    assert sp.fit_full(al101).as_dict()["loo_method"] == "one-step"


def test_ten_thousand_alignments_validate_in_closed_form():
    al, scr = _alignments(10_000, 4, user="average")
    chosen, fits, reasons = sp.fit_auto(al, screen=scr, eye="left", model=EyeModel())
    for f in fits.values():
        assert f.loo_method == "one-step"
        # homoscedastic pixel noise of 2 px: leave-one-out error ~ the training RMS (1 + p/n)
        assert f.loo_rms_px == pytest.approx(f.rms_px, rel=2e-3)
        # and the jackknife spread of the centre ~ the Gauss-Newton sd
        np.testing.assert_allclose(f.eye_position_sd_jackknife_m, f.eye_position_sd_linear_m, rtol=0.15)
    assert "compared" in reasons


def test_one_step_agrees_with_refits_for_gc_eye_nc(monkeypatch):
    """The bounded fit of C and nc on gaze-held alignments (held 30 deg off): an interior solution,
    whose Jacobian the closed form uses as the unbounded ones'."""
    h, u = load_headset("hololens1"), load_user("atypical")
    d, v = h.true_display(), u.viewer()
    rng = np.random.default_rng(12)
    n = 60
    X = spread_points(v, d, "left", n, [0.5, 0.7, 1.0], rng)
    ecc = np.radians(rng.choice([-30, 30], size=n))
    F = np.column_stack([0.6 * np.sin(ecc), np.zeros(n), -0.6 * np.cos(ecc)])
    al = simulate_alignments(v, d, "left", X, rng, noise_px=2.0, F_m=F)
    fits = {}
    for name, limit in (("refits", 10 ** 9), ("one-step", 0)):
        monkeypatch.setattr(sp, "LOO_REFIT_MAX_N", limit)
        monkeypatch.setattr(sp, "LOO_REFIT_PER_PARAMETER", 10 ** 9 if limit else 0)
        fits[name] = sp.fit_gc_eye_nc(al, d.left, "left", u.model)
        assert fits[name].loo_method == name
    a, b = fits["refits"], fits["one-step"]
    assert b.loo_rms_px == pytest.approx(a.loo_rms_px, rel=5e-3)
    np.testing.assert_allclose(b.eye_position_sd_jackknife_m, a.eye_position_sd_jackknife_m, rtol=0.03)
