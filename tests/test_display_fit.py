"""The display bundle's uncertainty against the truth it was made from: with the rig's poses off by
their stated sd, the fit's 95 % interval of d covers the true distance about 95 % of the time; taking
the reported poses as exact does not. Pure geometry (no rendering): exact projections plus seeded
noise."""

import math

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from arcal.display import VirtualScreen
from calibration.display import fit_screen
from calibration.uncertainty import total_spaam_uncertainty

F, W_CAM, H_CAM = 1050.0, 1280, 960
TRUE = VirtualScreen.facing((-0.032, 0.001, -2.0), width_px=1280, height_px=720, pitch_m=1.64e-3)
GRID = np.array([(u, v) for v in np.linspace(60, 660, 9) for u in np.linspace(60, 1220, 15)])
POS_SD, ROT_SD, NOISE_PX = 5e-6, math.radians(0.001), 0.08


def _model():
    import mrcal

    return mrcal.cameramodel(intrinsics=("LENSMODEL_PINHOLE", np.array([F, F, 641.5, 479.5])),
                             imagersize=np.array([W_CAM, H_CAM]))


def _views(rng, *, with_sd=True):
    X = TRUE.pixel_to_point(GRID)
    ids = np.arange(len(GRID))
    views = []
    for off in ([0, 0, 0], [-0.01, 0, 0], [0.01, 0, 0], [0, -0.006, 0], [0, 0.006, 0]):
        pos = np.array([-0.032, 0.0, 0.0]) + off
        R = np.diag([1.0, -1.0, -1.0]) @ Rotation.from_rotvec([0, 0, rng.uniform(-0.05, 0.05)]).as_matrix()
        pc = (X - pos) @ R
        q = pc[:, :2] / pc[:, 2:3] * F + [641.5, 479.5] + rng.normal(0, NOISE_PX, (len(X), 2))
        R_rep = R @ Rotation.from_rotvec(rng.normal(0, ROT_SD, 3)).as_matrix()
        pos_rep = pos + rng.normal(0, POS_SD, 3)
        views.append((ids, q, R_rep, pos_rep, POS_SD if with_sd else None, ROT_SD if with_sd else None))
    return views


@pytest.mark.slow
def test_d_interval_covers_the_truth_with_the_pose_prior():
    model = _model()
    z_prior, z_fixed = [], []
    for seed in range(30):
        views = _views(np.random.default_rng(seed))
        f = fit_screen("left", views, model, GRID, (1280, 720))
        z_prior.append((f.distance_m - 2.0) / f.distance_sd_m)
        g = fit_screen("left", [v[:4] + (None, None) for v in views], model, GRID, (1280, 720))
        z_fixed.append((g.distance_m - 2.0) / g.distance_sd_m)
    cover_prior = np.mean(np.abs(z_prior) <= 1.96)
    cover_fixed = np.mean(np.abs(z_fixed) <= 1.96)
    # Binomial(30, 0.95) falls below 25 with probability 0.016; the noise-only sd covers far less
    assert cover_prior >= 25 / 30, z_prior
    assert cover_fixed <= 0.6, z_fixed
    assert 0.6 < np.std(z_prior) < 1.5


def test_the_screen_covariance_draws_like_the_fit():
    """The exported covariance's parametrisation (centre, rotation vector before R, log pitch) is the
    one VirtualScreen.perturbed applies: a step of one sd in log pitch scales the pitch by exp(sd)."""
    f = fit_screen("left", _views(np.random.default_rng(3)), _model(), GRID, (1280, 720))
    assert f.covariance.shape == (7, 7) and np.all(np.linalg.eigvalsh(f.covariance) > 0)
    assert math.sqrt(f.covariance[2, 2]) == pytest.approx(f.center_sd_m[2], rel=1e-12)
    s = f.screen.perturbed(np.r_[0, 0, 0, 0, 0, 0, 0.01])
    assert s.pitch_m == pytest.approx(f.screen.pitch_m * math.exp(0.01), rel=1e-12)
    np.testing.assert_allclose(f.screen.perturbed(np.zeros(7)).center_m, f.screen.center_m)


def test_spaam_display_term_matches_a_monte_carlo():
    """The linear propagation of the display's covariance into C against refits on drawn screens."""
    from arcal.eye import EyeModel
    from arcal.viewer import StereoViewer
    from arcal.display import Display
    from simulation.users import simulate_alignments, spread_points
    from calibration.spaam import fit_model, rotation_center_estimate

    class _Fit:  # a screen fit's interface as the uncertainty code reads it
        def __init__(self, screen, cov):
            self.screen, self.covariance = screen, cov

    rng = np.random.default_rng(11)
    right = VirtualScreen.facing((0.032, 0.001, -2.0), width_px=1280, height_px=720, pitch_m=1.64e-3)
    disp = Display(TRUE, right)
    viewer = StereoViewer.from_ipd(0.062)
    model = EyeModel()
    sets, fits = {}, {}
    for e in ("left", "right"):
        X = spread_points(viewer, disp, e, 30, [0.5, 0.8, 1.1, 1.5, 2.0], rng)
        sets[e] = simulate_alignments(viewer, disp, e, X, rng, noise_px=2.0)
        fits[e] = fit_model("gc-eye", sets[e], screen=disp.screen(e), eye=e, model=model, loo=False)
    # a deliberately large display uncertainty, so that its term dominates and can be compared
    sd = np.array([2e-3, 2e-3, 5e-3, 1e-3, 1e-3, 1e-3, 2e-3])
    cov = np.diag(sd ** 2)
    sf = {e: _Fit(disp.screen(e), cov) for e in ("left", "right")}
    lin = total_spaam_uncertainty(sets, fits, sf, model)["display_term"]["left"]
    L = np.linalg.cholesky(cov)
    Cs = [rotation_center_estimate(fit_model("gc-eye", sets["left"], screen=TRUE.perturbed(L @ z), eye="left",
                                             model=model, loo=False), model, "left")
          for z in rng.standard_normal((150, 7))]
    mc = np.std(np.array(Cs), axis=0, ddof=1)
    np.testing.assert_allclose(lin, mc, rtol=0.25)  # sd of an sd from 150 draws: 6 %; plus nonlinearity
    assert lin[0] > 1e-4  # the term is there to compare


def test_screen_residual_jacobian_matches_central_differences():
    """The display fit's closed-form Jacobian (screen centre, rotation, pitch, and each view's
    pose) against central differences of its own residuals, through a distorted lens."""
    from calibration.display import screen_residuals_jacobian

    rng = np.random.default_rng(8)
    lens = "LENSMODEL_OPENCV5"
    intr = np.array([900.0, 905.0, 640.0, 480.0, -0.05, 0.02, 1e-4, -2e-4, 0.001])
    R0 = np.diag([1.0, -1.0, -1.0])  # screen x right, y down, facing the viewer
    px = rng.uniform(0, 1000, (40, 2))
    obs = []
    for k in range(3):
        ids = np.sort(rng.choice(40, 25, replace=False))
        Rc = np.diag([1.0, -1.0, -1.0]) @ cv2.Rodrigues(rng.normal(0, 0.02, 3))[0]
        obs.append((ids, rng.uniform(300, 700, (25, 2)), Rc, rng.normal(0, 0.01, 3)))
    p = np.r_[0.01, -0.02, -1.9, rng.normal(0, 0.01, 3), 0.003]
    poses = rng.normal(0, 1e-3, 6 * len(obs))
    q0 = np.array([499.5, 499.5])
    for ps in (None, poses):
        r, J = screen_residuals_jacobian(p, ps, obs, R0, 5e-4, q0, px, lens, intr)
        x = np.r_[p, ps] if ps is not None else p
        num = np.empty_like(J)
        for j in range(len(x)):
            h = 1e-6 if j < 3 or j >= 7 and (j - 7) % 6 >= 3 else 1e-7
            e = np.zeros(len(x))
            e[j] = h
            f = [screen_residuals_jacobian((x + s * e)[:7], None if ps is None else (x + s * e)[7:], obs, R0, 5e-4, q0,
                                           px, lens, intr)[0] for s in (1, -1)]
            num[:, j] = (f[0] - f[1]) / (2 * h)
        scale = np.abs(num).max(axis=0)
        assert np.all(np.abs(J - num).max(axis=0) <= 1e-5 * scale + 1e-6), np.abs(J - num).max(axis=0) / scale
