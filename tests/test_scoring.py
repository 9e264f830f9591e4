"""The analytic scorer, the render configurations of the modes, and the rendered scorer against it."""

import math

import numpy as np
import pytest

from arcal.modes import RenderConfig, TrackerSettings, build_render_configs, render_config, shifted_display
from arcal.profiles import load_headset, load_user
from arcal.scoring import analytic_pixels, metrics_from_pixels, summarise_metrics
from arcal.viewer import StereoViewer
from rendering.composite import display_to_camera_homography
from rendering.eyecam import eye_cameras

H = load_headset("hololens1")
U = load_user("atypical")
TD, TV, NOM = H.true_display(), U.viewer(), H.nominal_display()


def _features(P):
    return P[None] + np.array([[0.02, 0.03, 0.0], [-0.02, 0.03, 0.0], [0.02, -0.03, 0.0], [-0.02, -0.03, 0.0]])


def _score(cfg, z, rng=None):
    P = np.array([0.0, 0.0, -z])
    gaze, cams = eye_cameras(TV, P, TD, target_radius_m=0.05)
    E = cfg.points_m(gaze, P, rng)
    phys, disp, over, _ = analytic_pixels(cfg, E, cams, TD, _features(P))
    return metrics_from_pixels(cams, phys, over, P), cams, (phys, disp, over)


def test_perfect_renderer_scores_zero():
    cfg = RenderConfig("gaze-contingent", TD, TV, "gaze-contingent")
    for z in (0.4, 1.0, 3.0):
        m, _, _ = _score(cfg, z)
        for k in ("misalignment_left_arcmin", "misalignment_right_arcmin", "disparity_error_signed_arcmin",
                  "depth_error_mm"):
            assert np.abs(m[k]).max() < 1e-6, k
        assert np.abs(m["jnd"]).max() < 1e-5


def test_homography_matches_the_plane():
    P = np.array([0.1, -0.05, -1.0])
    _, cams = eye_cameras(TV, P, TD, target_radius_m=0.05)
    q = np.array([[100.0, 200.0], [640.0, 360.0], [1200.5, 50.25]])
    Hm = display_to_camera_homography(TD.left, cams[0])
    g = np.c_[q, np.ones(3)] @ Hm.T
    np.testing.assert_allclose(g[:, :2] / g[:, 2:], cams[0].project(TD.left.pixel_to_point(q)), atol=1e-9)


def test_a_shifted_screen_misaligns_by_its_angle():
    """Renderer believes the left screen 1 mm to the left (along its own x) of where it is: content
    appears 1 mm to the right on the true screen; the left eye sees it turned by exactly the angle
    that 1 mm subtends at the feature's screen point; the right eye is untouched; the left azimuth
    grows, so the disparity error is positive (nearer)."""
    from arcal.display import Display, VirtualScreen

    L = TD.left
    believed = Display(VirtualScreen(L.center_m - 1e-3 * L.R_head_screen[:, 0], L.R_head_screen, L.width_px,
                                     L.height_px, L.pitch_m),
                       TD.right)
    cfg = RenderConfig("x", believed, TV, "gaze-contingent")
    for z in (0.5, 1.0, 2.0):
        m, cams, _ = _score(cfg, z)
        # the exact angle: the displayed point moves 1 mm along the screen's x from S, seen from N
        P = np.array([0.0, 0.0, -z])
        N = cams[0].position_m
        S = L.intersect(N, _features(P))
        a, b = S - N, S + L.R_head_screen[:, 0] * 1e-3 - N
        expected = np.degrees(np.arctan2(np.linalg.norm(np.cross(a, b), axis=1), (a * b).sum(1))) * 60
        np.testing.assert_allclose(m["misalignment_left_arcmin"], expected, rtol=1e-9)
        assert np.abs(m["misalignment_right_arcmin"]).max() < 1e-6
        az = lambda v: np.arctan2(v[:, 0], -v[:, 2])  # noqa: E731
        np.testing.assert_allclose(m["disparity_error_signed_arcmin"], np.degrees(az(b) - az(a)) * 60, rtol=1e-9)
        assert np.all(m["disparity_error_signed_arcmin"] > 0)  # left azimuth grows: nearer


def test_fine_tuning_zeroes_the_calibration_target():
    v = StereoViewer.from_ipd(U.ipd_setting_m)
    cfg = render_config("fine-tuned", viewer=v, display=NOM, true_viewer=TV, true_display=TD)
    assert 0 < abs(cfg.image_shift_m) < 0.02
    P = np.array([0.0, 0.0, -2.0])
    gaze, cams = eye_cameras(TV, P, TD, target_radius_m=0.05)
    phys, _, over, on = analytic_pixels(cfg, cfg.points_m(gaze, P), cams, TD, P[None])
    assert on.all()
    assert abs(metrics_from_pixels(cams, phys, over, P)["disparity_error_signed_arcmin"][0]) < 1e-9
    np.testing.assert_allclose(shifted_display(NOM, 0.0).left.center_m, NOM.left.center_m)
    # the eye points stay the static N of the device's IPD: only the images moved
    np.testing.assert_allclose(cfg.points_m(gaze, P), v.static_points_m(), atol=0)


def test_off_display_features_are_not_averaged_away():
    """A feature the display cannot show is reported as unscored, never silently dropped."""
    cfg = RenderConfig("gaze-contingent", TD, TV, "gaze-contingent")
    P = np.array([0.0, 0.0, -1.0])
    gaze, cams = eye_cameras(TV, P, TD, target_radius_m=0.05)
    X = np.array([[0.0, 0.0, -1.0], [5.0, 0.0, -1.0]])  # the second one 79 deg off to the side
    phys, _, over, on = analytic_pixels(cfg, cfg.points_m(gaze, P), cams, TD, X)
    assert on[:, 0].all() and not on[:, 1].any()
    m = metrics_from_pixels(cams, phys, over, P)
    row = summarise_metrics(m, on.all(axis=0))
    assert row["n_features"] == 2 and row["n_features_scored"] == 1
    assert "1 of 2 features fall off the display" in row["unscored_reason"]
    none = summarise_metrics(m, np.zeros(2, bool))
    assert none["disparity_error_arcmin"] is None and "no feature" in none["unscored_reason"]


def test_mode_ordering_as_in_the_paper():
    """Fig. 9: fine-tuned beats conventional at every depth, gaze-contingent beats fine-tuned at
    0.5 and 1 m (analytic, no tracker noise)."""
    cfgs = build_render_configs(["conventional", "fine-tuned", "gaze-contingent"], nominal=NOM, true_viewer=TV,
                                true_display=TD, ipd_setting_m=U.ipd_setting_m, tracker=TrackerSettings(0.0))
    err = {(m, z): np.abs(_score(c, z)[0]["disparity_error_signed_arcmin"]).mean() for m, c in cfgs.items()
           for z in (0.5, 1.0, 1.5, 2.0)}
    for z in (0.5, 1.0, 1.5, 2.0):
        assert err[("fine-tuned", z)] < err[("conventional", z)]
    for z in (0.5, 1.0):
        assert err[("gaze-contingent", z)] < err[("fine-tuned", z)]


def test_tracker_noise_and_latency():
    cfg = RenderConfig("gc", TD, TV, "gaze-contingent", tracker_noise_rad=math.radians(1.0))
    with pytest.raises(ValueError, match="tracker noise needs a random generator"):
        cfg.points_m(np.zeros((2, 2)))
    rng = np.random.default_rng(0)
    n = 300
    errs = np.array([_score(cfg, 1.0, rng)[0]["disparity_error_signed_arcmin"][0] for _ in range(n)])
    # the reference, independently: the gaze perturbed the same way, N through scipy's rotations
    # (Eq. 2), the displayed point where N_tracked -> X meets the true screen, seen from the true N
    from scipy.spatial.transform import Rotation

    P = np.array([0.0, 0.0, -1.0])
    X = _features(P)[0]
    gaze, N_true = TV.gaze(P)
    ref = []
    rng2 = np.random.default_rng(1)
    for _ in range(4000):
        g = gaze + rng2.normal(0, math.radians(1.0), (2, 2))
        az = []
        for i, e in enumerate(("left", "right")):
            m = TV.models[i]
            ax, ay, _ = m.alpha_euler_rad(e)
            R = Rotation.from_euler("YXZ", [-g[i, 0], -g[i, 1], 0]) * Rotation.from_euler("YXZ", [-ay, -ax, 0])
            E = TV.centers_m[i] + R.apply([0, 0, -m.nc_m])
            S = TD.screen(e).intersect(E, X)
            az.append(math.atan2(S[0] - N_true[i, 0], -(S[2] - N_true[i, 2])))
        true = math.atan2(X[0] - N_true[0, 0], -(X[2] - N_true[0, 2])) - math.atan2(X[0] - N_true[1, 0], -(X[2] - N_true[1, 2]))
        ref.append((az[0] - az[1] - true) * 60 * 180 / math.pi)
    ref = np.array(ref)
    # same distribution: mean |error| and sd within 4 standard errors of the scorer's 300 draws
    se_abs = np.abs(errs).std() / math.sqrt(n)
    assert np.abs(errs).mean() == pytest.approx(np.abs(ref).mean(), abs=4 * se_abs)
    assert errs.std() == pytest.approx(ref.std(), rel=4 / math.sqrt(2 * n))
    assert np.abs(ref).mean() > 0.05  # 1 deg of gaze noise is visible: nc sin(1 deg) = 0.11 mm at N
    lag = RenderConfig("gc", TD, TV, "gaze-contingent", tracker_latency_s=0.05, gaze_speed_rad_s=math.radians(100))
    g = np.radians([[3.0, 0.0], [-3.0, 0.0]])
    np.testing.assert_allclose(lag.points_m(g), TV.no_parallax_points_for_gaze_m(np.radians([[0, 0], [0, 0]])) +
                               0 * g.sum(), atol=1e-12)  # a 5 deg lag exceeds the 3 deg saccade: gaze still at 0


def test_tracker_draws_give_an_interval():
    """16 seeded tracker-noise draws per (mode, depth): the row is their mean, the interval their
    2.5-97.5 % range; a mode without a tracker has one draw and a zero-width interval; the draws
    are a stream per (seed, mode, depth)."""
    from arcal.pipeline.mode_scoring import evaluate

    cfgs = build_render_configs(["conventional", "gaze-contingent"], nominal=NOM, true_viewer=TV, true_display=TD,
                                ipd_setting_m=U.ipd_setting_m, tracker=TrackerSettings(math.radians(0.3)))
    ev = evaluate(cfgs, true_viewer=TV, true_display=TD, depths_m=[0.5], rendered=False, quiet=True, seed=4)
    conv, gc = ev.records
    assert conv["n_draws"] == 1 and conv["disparity_error_ci95_arcmin"] == [conv["disparity_error_arcmin"]] * 2
    assert gc["n_draws"] == 16
    lo, hi = gc["disparity_error_ci95_arcmin"]
    assert lo < gc["disparity_error_arcmin"] < hi and hi - lo > 0.05  # 0.3 deg of noise at 0.5 m: visible spread
    # the same (seed, mode, depth) gives the same row whatever else is scored
    only = evaluate({"gaze-contingent": cfgs["gaze-contingent"]}, true_viewer=TV, true_display=TD, depths_m=[0.5],
                    rendered=False, quiet=True, seed=4)
    assert only.records[0]["disparity_error_ci95_arcmin"] == gc["disparity_error_ci95_arcmin"]
    again = evaluate(cfgs, true_viewer=TV, true_display=TD, depths_m=[0.5], rendered=False, quiet=True, seed=4)
    assert again.records[1]["disparity_error_arcmin"] == gc["disparity_error_arcmin"]


@pytest.mark.slow
def test_rendered_and_analytic_scorers_agree():
    from arcal.pipeline.mode_scoring import evaluate

    cfgs = build_render_configs(["conventional", "gaze-contingent"], nominal=NOM, true_viewer=TV, true_display=TD,
                                ipd_setting_m=U.ipd_setting_m, tracker=TrackerSettings(math.radians(0.3)))
    ev = evaluate(cfgs, true_viewer=TV, true_display=TD, depths_m=[0.5, 1.25, 2.0], quiet=True, pictures=False)
    worst = max(r["scorer_disagreement_px"] for r in ev.records)
    mean = np.mean([r["scorer_disagreement_mean_px"] for r in ev.records])
    assert worst <= 0.1 and mean <= 0.02
    for r in ev.records:
        # the row reports the analytic scorer over the tracker draws; the rendered draw is beside it
        assert r["disparity_error_arcmin"] == r["analytic"]["disparity_error_arcmin"]
        assert r["n_draws"] == (16 if r["mode"] == "gaze-contingent" else 1)
        lo, hi = r["disparity_error_ci95_arcmin"]
        assert lo <= r["disparity_error_arcmin"] <= hi
        assert set(r["rendered"]) >= {"disparity_error_arcmin", "misalignment_left_arcmin", "n_features_scored"}
    # without tracker noise the rendered draw is the analytic one: their values agree to a fraction of a pixel
    cfgs0 = build_render_configs(["conventional", "gaze-contingent"], nominal=NOM, true_viewer=TV, true_display=TD,
                                 ipd_setting_m=U.ipd_setting_m, tracker=TrackerSettings(0.0))
    ev0 = evaluate(cfgs0, true_viewer=TV, true_display=TD, depths_m=[0.5, 2.0], quiet=True, pictures=False)
    for r in ev0.records:
        assert r["disparity_error_ci95_arcmin"][0] == r["disparity_error_ci95_arcmin"][1]
        for k in ("misalignment_left_arcmin", "disparity_error_arcmin"):
            assert r["rendered"][k] == pytest.approx(r[k], abs=0.02 * ev0.display_arcmin_per_px + 1e-3)
