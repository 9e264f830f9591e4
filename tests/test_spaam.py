"""SPAAM models on synthetic users: truth, seeded noise, errors bounded by what the noise allows;
hard cases give a right answer, a warning, or a clear error."""

import math

import numpy as np
import pytest

from arcal.errors import DegenerateError
from arcal.eye import EyeModel
from arcal.profiles import load_headset, load_user
from simulation.users import simulate_alignments, spread_points
from calibration.spaam import (
    Alignments,
    decompose_projection,
    dlt,
    fit_auto,
    fit_eye,
    fit_full,
    fit_gc_eye,
    fit_gc_eye_nc,
    ipd_from_fits,
    reprojection_rms_px,
    rotation_center_estimate,
)

HEADSET = load_headset("hololens1")
DISPLAY = HEADSET.true_display()
USER = load_user("atypical")
VIEWER = USER.viewer()
DEPTHS = [0.5, 0.8, 1.1, 1.5, 2.0]


def _session(rng, n=20, noise=2.0, eye="left"):
    X = spread_points(VIEWER, DISPLAY, eye, n, DEPTHS, rng)
    return simulate_alignments(VIEWER, DISPLAY, eye, X, rng, noise_px=noise)


def test_dlt_exact_without_noise_and_rq_sign_rules():
    rng = np.random.default_rng(0)
    scr = DISPLAY.left
    E = np.array([-0.031, 0.001, 0.004])
    P_true = scr.projection_3x4(E)
    X = rng.uniform([-0.5, -0.4, -2.5], [0.5, 0.4, -0.4], size=(15, 3))
    h = np.c_[X, np.ones(15)] @ P_true.T
    q = h[:, :2] / h[:, 2:]
    P, cond = dlt(q, X)
    assert reprojection_rms_px(P, q, X) < 1e-8
    K, R, C = decompose_projection(P)
    np.testing.assert_allclose(C, E, atol=1e-10)
    assert K[0, 0] > 0 and K[1, 1] > 0 and K[2, 2] == pytest.approx(1.0)
    assert np.linalg.det(R) == pytest.approx(1.0)
    np.testing.assert_allclose(K, scr.intrinsics(E), rtol=1e-8, atol=1e-6)
    assert cond < 100  # Hartley normalisation keeps it small


def test_full_model_noise_level_and_lateral_centre():
    rng = np.random.default_rng(11)
    errs = []
    for _ in range(10):
        al = _session(rng)
        f = fit_full(al)
        # 2 px per axis -> 2D RMS about 2.8 px, less the 11 fitted DOF: sqrt((40 - 11) / 40) * 2.83
        assert 1.6 < f.rms_px < 3.6
        assert f.loo_rms_px > f.rms_px
        c = rotation_center_estimate(f, EyeModel(), "left")
        errs.append(c - VIEWER.centers_m[0])
    errs = np.array(errs)
    # lateral sd measured 0.5 mm at this noise; 1 mm bound over 10 seeded sessions
    assert np.abs(errs[:, 0]).max() < 1.5e-3 and np.abs(errs[:, :2]).mean() < 0.6e-3


def test_gc_eye_removes_the_ipd_bias_of_plain_intersection():
    """DESIGN.md: plain ray intersection puts the IPD ~1.3 mm too wide; with the eye model's lateral
    offset (or the gc-eye model) the bias goes."""
    rng = np.random.default_rng(5)
    raw, gc = [], []
    for _ in range(12):
        fits_eye, fits_gc = {}, {}
        for e in ("left", "right"):
            al = _session(rng, eye=e)
            fits_eye[e] = fit_eye(al, DISPLAY.screen(e), loo=False)
            fits_gc[e] = fit_gc_eye(al, DISPLAY.screen(e), e, USER.model, loo=False)
        E = [fits_eye[e].eye_position_m for e in ("left", "right")]
        raw.append(np.linalg.norm(E[1] - E[0]) + 2 * USER.model.offset_straight_m("right")[0] - USER.ipd_m)
        gc.append(ipd_from_fits(fits_gc, USER.model) - USER.ipd_m)
    assert np.mean(raw) > 0.5e-3  # the bias of plain intersection + naive N(0) offset
    assert abs(np.mean(gc)) < 0.3e-3 and np.std(gc) < 0.7e-3


def test_gc_eye_recovers_centre_of_rotation_with_true_eye_model():
    rng = np.random.default_rng(8)
    al = _session(rng, n=60, noise=1.0)
    f = fit_gc_eye(al, DISPLAY.left, "left", USER.model)
    err = f.eye_position_m - VIEWER.centers_m[0]
    assert np.abs(err[:2]).max() < 0.5e-3 and abs(err[2]) < 2.5e-3
    assert f.rms_px == pytest.approx(math.sqrt(2) * 1.0, rel=0.25)


def test_gc_eye_nc_refuses_fixating_spaam():
    rng = np.random.default_rng(3)
    al = _session(rng, n=20, noise=1.5)
    with pytest.raises(DegenerateError, match="cannot constrain nc"):
        fit_gc_eye_nc(al, DISPLAY.left, "left", EyeModel())


def test_gc_eye_nc_with_gaze_held_alignments():
    """Alignments made while the gaze is held on points 20-30 deg off move N by nc x gaze: nc
    becomes observable. 60 alignments at 0.5 px noise give it to +-0.5 mm (see docs/calibration.md)."""
    rng = np.random.default_rng(4)
    X = spread_points(VIEWER, DISPLAY, "left", 60, [0.5, 0.7, 1.0], rng)
    ecc = np.radians(rng.choice([-30, -20, 20, 30], size=60))
    F = np.column_stack([0.6 * np.sin(ecc), np.zeros(60), -0.6 * np.cos(ecc)])
    al = simulate_alignments(VIEWER, DISPLAY, "left", X, rng, noise_px=0.5, F_m=F)
    assert al.gaze_held
    f = fit_gc_eye_nc(al, DISPLAY.left, "left", USER.model)
    assert f.nc_ci_m[0] <= USER.model.nc_m <= f.nc_ci_m[1]
    assert abs(f.nc_m - USER.model.nc_m) < 0.5e-3
    assert f.nc_ci_m[1] - f.nc_ci_m[0] < 2e-3


@pytest.mark.parametrize("gaze_held", [False, True])
def test_the_nc_check_before_the_fit_refuses_only_what_the_fit_refuses(gaze_held, monkeypatch):
    """fit_gc_eye_nc's pre-check (nc's half-width at the gc-eye solution) against the bounded fit's
    own refusal, on seeded sessions of fixating and of gaze-held alignments at several noise levels
    and sizes: it may let through what the fit then refuses, never the other way round."""
    import calibration.spaam as sp

    check = sp._refuse_unconstrained_nc
    decided = {"pre-check": 0, "fit": 0, "accepted": 0}
    rng = np.random.default_rng(41 + gaze_held)
    for n, noise in [(8, 0.5), (20, 0.5), (20, 2.0), (60, 0.5), (60, 2.0)] * 2:
        X = spread_points(VIEWER, DISPLAY, "left", n, [0.5, 0.7, 1.0], rng)
        F = None
        if gaze_held:
            ecc = np.radians(rng.choice([-30, -20, 20, 30], size=n))
            F = np.column_stack([0.6 * np.sin(ecc), np.zeros(n), -0.6 * np.cos(ecc)])
        al = simulate_alignments(VIEWER, DISPLAY, "left", X, rng, noise_px=noise, F_m=F)
        monkeypatch.setattr(sp, "_refuse_unconstrained_nc", check)
        try:
            fit_gc_eye_nc(al, DISPLAY.left, "left", USER.model, loo=False)
            decided["accepted"] += 1
            continue
        except DegenerateError as exc:
            by = "pre-check" if "at the gc-eye solution" in str(exc) else "fit"
        decided[by] += 1
        if by == "pre-check":  # the fit without the pre-check refuses these alignments too
            monkeypatch.setattr(sp, "_refuse_unconstrained_nc", lambda *a: None)
            with pytest.raises(DegenerateError, match="cannot constrain nc"):
                fit_gc_eye_nc(al, DISPLAY.left, "left", USER.model, loo=False)
    if gaze_held:
        assert decided["accepted"] >= 4, decided  # the check lets well-constrained nc through
    else:
        assert decided["accepted"] == 0 and decided["pre-check"] >= 8, decided  # refused before any fit


def test_auto_chooses_and_says_why():
    rng = np.random.default_rng(9)
    al = _session(rng)
    best, fits, why = fit_auto(al, screen=DISPLAY.left, eye="left", model=EyeModel())
    assert best.model in ("eye", "gc-eye")  # 3 parameters explain fixating SPAAM as well as 11
    assert "chosen" in why[best.model] and "gc-eye-nc" in why and "not compared" in why["gc-eye-nc"]
    assert "compared 3 models" in why["compared"] and "not compared: gc-eye-nc" in why["compared"]
    best_full, _, why2 = fit_auto(al)
    assert best_full.model == "full" and "chosen" in why2["full"]


# -- hard cases ------------------------------------------------------------------------------------


def test_coplanar_points_full_refuses_eye_model_answers():
    rng = np.random.default_rng(1)
    X = spread_points(VIEWER, DISPLAY, "left", 20, [1.0], rng)  # all at one depth: a plane
    al = simulate_alignments(VIEWER, DISPLAY, "left", X, rng, noise_px=1.0)
    with pytest.raises(DegenerateError, match="coplanar"):
        fit_full(al)
    f = fit_eye(al, DISPLAY.left)
    assert any("coplanar" in w for w in f.warnings) or any("depth spread" in w for w in f.warnings)
    # with one depth the eye's depth is weak but its lateral position is still right (~1 mm)
    c = rotation_center_estimate(f, USER.model, "left")
    assert np.abs(c[:2] - VIEWER.centers_m[0][:2]).max() < 2e-3


def test_exactly_six_and_too_few():
    rng = np.random.default_rng(2)
    al = _session(rng, n=8, noise=0.5)
    # 6 alignments leave 11 parameters 1 degree of freedom: refused; 7 are fitted, with a warning
    with pytest.raises(DegenerateError, match="exactly 6 alignments: the full model is barely determined"):
        fit_full(al.subset(np.arange(6)))
    f = fit_full(al.subset(np.arange(7)))
    assert any("only 7 alignments" in w and "3 degrees of freedom" in w for w in f.warnings)
    assert f.loo_rms_px is None and any("leave-one-out" in w for w in f.warnings)
    assert fit_full(al).loo_rms_px is not None  # 8: each refit has 7
    with pytest.raises(DegenerateError, match="at least 7"):
        fit_full(al.subset(np.arange(5)))


def test_heavy_noise_reports_it():
    rng = np.random.default_rng(6)
    al = _session(rng, n=25, noise=10.0)
    f = fit_full(al)
    assert 8 < f.rms_px < 18
    g = fit_gc_eye(al, DISPLAY.left, "left", USER.model)
    assert g.eye_position_sd_m[0] > 1e-3  # its uncertainty says how weak it is
    assert np.abs(g.eye_position_m[:2] - VIEWER.centers_m[0][:2]).max() < 5 * g.eye_position_sd_m[:2].max()


def test_points_at_the_image_border():
    rng = np.random.default_rng(7)
    X = spread_points(VIEWER, DISPLAY, "left", 20, DEPTHS, rng, margin=0.0)
    al = simulate_alignments(VIEWER, DISPLAY, "left", X, rng, noise_px=1.0)
    f = fit_gc_eye(al, DISPLAY.left, "left", USER.model)
    assert np.abs(f.eye_position_m[:2] - VIEWER.centers_m[0][:2]).max() < 1.5e-3


def test_bad_alignments_shapes():
    with pytest.raises(ValueError):
        Alignments(np.zeros((3, 2)), np.zeros((4, 3)))
    with pytest.raises(ValueError):
        Alignments(np.full((3, 2), np.nan), np.zeros((3, 3)))


# -- Jacobians, linear systems and derived screens ---------------------------------------------------


def test_reprojection_jacobian_matches_finite_differences():
    from calibration.spaam import reprojection_residuals_jacobian

    rng = np.random.default_rng(12)
    al = _session(rng, n=15)
    P, _ = dlt(al.q_px, al.X_m)
    Xh = np.c_[al.X_m, np.ones(len(al))]
    r0, J = reprojection_residuals_jacobian(P, al.q_px, Xh)
    Jn = np.empty_like(J)
    for k in range(12):
        h = 1e-7 * max(abs(P.flat[k]), 1e-3)
        Pp, Pm = P.copy(), P.copy()
        Pp.flat[k] += h
        Pm.flat[k] -= h
        Jn[:, k] = (reprojection_residuals_jacobian(Pp, al.q_px, Xh)[0]
                    - reprojection_residuals_jacobian(Pm, al.q_px, Xh)[0]) / (2 * h)
    np.testing.assert_allclose(J, Jn, rtol=1e-5, atol=1e-6 * np.abs(J).max())
    # and the residuals are the pixel errors
    h = Xh @ P.T
    np.testing.assert_allclose(r0.reshape(-1, 2), h[:, :2] / h[:, 2:] - al.q_px, atol=1e-9)


def test_eye_point_linear_residual_is_the_pixel_error():
    """The docstring's claim: with weights taken at E, (A E - b) per alignment is the on-screen error
    (pixels) of the ray from E through X. Checked at a point that is not the solution."""
    from calibration.spaam import eye_point_linear

    rng = np.random.default_rng(13)
    al = _session(rng, n=12)
    scr = DISPLAY.left
    E0, _, _ = eye_point_linear(al.q_px, al.X_m, scr, passes=4)
    E = E0 + np.array([2e-3, -1e-3, 3e-3])
    # the system reweighted at E: one more pass started from E gives Aw, bw at E's weights
    nrm = scr.R_head_screen[:, 2]
    depth = al.X_m @ nrm - E @ nrm
    _, A, b = eye_point_linear(al.q_px, al.X_m, scr, passes=1)  # weights at the origin
    w0 = np.repeat(1.0 / (al.X_m @ nrm), 2)
    A, b = A / w0[:, None], b / w0  # unweighted rows
    w = np.repeat(1.0 / depth, 2)
    r = (A * w[:, None]) @ E - b * w
    pix = scr.point_to_pixel(scr.intersect(E, al.X_m)) - al.q_px
    np.testing.assert_allclose(np.abs(r), np.abs(pix.ravel()), rtol=1e-9, atol=1e-9)


def test_screen_from_projection_reproduces_the_projection_at_its_centre():
    from calibration.spaam import screen_from_projection

    scr = DISPLAY.left
    E = np.array([-0.031, 0.002, 0.006])
    P = scr.projection_3x4(E)
    s2 = screen_from_projection(P, width_px=1280, height_px=1024, distance_m=1.7)
    X = np.random.default_rng(2).uniform([-0.4, -0.3, -2.0], [0.4, 0.3, -0.5], size=(30, 3))
    # the same pinhole at E whatever the assumed screen distance
    assert reprojection_rms_px(s2.projection_3x4(E), reprojection_px(P, X), X) < 1e-6
    assert s2.distance_from(E) == pytest.approx(1.7)
    with pytest.raises(DegenerateError, match="rows count upwards"):
        screen_from_projection(np.diag([1.0, -1.0, 1.0]) @ P, width_px=1280, height_px=1024, distance_m=2.0)


def reprojection_px(P, X):
    h = np.c_[X, np.ones(len(X))] @ P.T
    return h[:, :2] / h[:, 2:]


def test_merge_duplicates_keeps_order_and_distinct_fixations():
    from calibration.spaam import merge_duplicates

    X = np.array([[0, 0, -1.0], [0.1, 0, -1.0], [0, 0, -1.0], [0.2, 0, -1.0]])
    q = np.array([[10, 10], [20, 20], [12, 14], [30, 30.0]])
    u, msg = merge_duplicates(Alignments(q, X))
    assert len(u) == 3 and "1 of 4" in msg
    np.testing.assert_allclose(u.q_px, [[11, 12], [20, 20], [30, 30]])
    # the same point aligned under another fixation is another measurement (gc-eye-nc needs it)
    F = X.copy()
    F[2] = [0.3, 0, -0.6]
    u2, msg2 = merge_duplicates(Alignments(q, X, F))
    assert len(u2) == 4 and msg2 is None


def test_jackknife_sd_is_reported_and_bounds_the_linear_one():
    rng = np.random.default_rng(14)
    f = fit_full(_session(rng, n=20))
    assert f.eye_position_sd_jackknife_m is not None and f.eye_position_sd_linear_m is not None
    np.testing.assert_allclose(f.eye_position_sd_m, np.maximum(f.eye_position_sd_jackknife_m,
                                                               f.eye_position_sd_linear_m))
    # the two estimates agree within a factor of 2 on a healthy geometry
    ratio = f.eye_position_sd_jackknife_m / f.eye_position_sd_linear_m
    assert np.all((ratio > 0.5) & (ratio < 2.0)), ratio
