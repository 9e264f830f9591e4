"""The analytic scorer, the render configurations of the modes, and the rendered scorer against it."""

import math

import numpy as np
import pytest

from arcal.modes import TrackerSettings, build_render_configs
from arcal.profiles import load_headset, load_user
from arcal.scoring import (
    RenderConfig,
    analytic_pixels,
    display_to_camera_homography,
    eye_cameras,
    metrics_from_pixels,
    shifted_display,
    tune_image_separation,
)
from arcal.viewer import StereoViewer

H = load_headset("hololens1")
U = load_user("atypical")
TD, TV, NOM = H.true_display(), U.viewer(), H.nominal_display()


def _features(P):
    return P[None] + np.array([[0.02, 0.03, 0.0], [-0.02, 0.03, 0.0], [0.02, -0.03, 0.0], [-0.02, -0.03, 0.0]])


def _score(cfg, z, rng=None):
    P = np.array([0.0, 0.0, -z])
    gaze, cams = eye_cameras(TV, P, TD, target_radius_m=0.05)
    E = cfg.points_m(gaze, rng)
    phys, disp, over = analytic_pixels(cfg, E, cams, TD, _features(P))
    return metrics_from_pixels(cams, phys, over, P), cams, (phys, disp, over)


def test_perfect_renderer_scores_zero():
    cfg = RenderConfig("gaze-contingent", TD, TV, "gaze-contingent")
    for z in (0.4, 1.0, 3.0):
        m, _, _ = _score(cfg, z)
        for k in ("misalignment_left_arcmin", "misalignment_right_arcmin", "disparity_error_arcmin", "depth_error_mm"):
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
    """Renderer believes the left screen 1 mm to the left of where it is: content appears 1 mm to the
    right on the true screen, an angle of 1 mm / d for the left eye at every depth; the right eye is
    untouched; the disparity error is that angle (displayed point moves right -> smaller azimuth
    difference... sign by the conventions: left azimuth grows)."""
    from arcal.display import Display, VirtualScreen

    L = TD.left
    believed = Display(VirtualScreen(L.center_m - [1e-3, 0, 0], L.R_head_screen, L.width_px, L.height_px, L.pitch_m),
                       TD.right)
    cfg = RenderConfig("x", believed, TV, "gaze-contingent")
    for z in (0.5, 1.0, 2.0):
        m, cams, _ = _score(cfg, z)
        d = float(L.distance_from(cams[0].position_m))
        expected = math.degrees(1e-3 / d) * 60
        np.testing.assert_allclose(m["misalignment_left_arcmin"], expected, rtol=0.02)
        assert np.abs(m["misalignment_right_arcmin"]).max() < 1e-6
        np.testing.assert_allclose(m["disparity_error_arcmin"], expected, rtol=0.02)


def test_fine_tuning_zeroes_the_calibration_target():
    v = StereoViewer.from_ipd(U.ipd_setting_m)
    tuned, shift = tune_image_separation(NOM, v, "static", TV, TD)
    assert abs(shift) < 0.02
    cfg = RenderConfig("fine-tuned", tuned, v, "static")
    P = np.array([0.0, 0.0, -2.0])
    gaze, cams = eye_cameras(TV, P, TD, target_radius_m=0.05)
    phys, _, over = analytic_pixels(cfg, cfg.points_m(gaze), cams, TD, P[None])
    assert abs(metrics_from_pixels(cams, phys, over, P)["disparity_error_arcmin"][0]) < 1e-6
    np.testing.assert_allclose(shifted_display(NOM, 0.0).left.center_m, NOM.left.center_m)


def test_mode_ordering_as_in_the_paper():
    """Fig. 9: fine-tuned beats conventional at every depth, gaze-contingent beats fine-tuned at
    0.5 and 1 m (analytic, no tracker noise)."""
    cfgs = build_render_configs(["conventional", "fine-tuned", "gaze-contingent"], nominal=NOM, true_viewer=TV,
                                true_display=TD, ipd_setting_m=U.ipd_setting_m, tracker=TrackerSettings(0.0))
    err = {(m, z): np.abs(_score(c, z)[0]["disparity_error_arcmin"]).mean() for m, c in cfgs.items()
           for z in (0.5, 1.0, 1.5, 2.0)}
    for z in (0.5, 1.0, 1.5, 2.0):
        assert err[("fine-tuned", z)] < err[("conventional", z)]
    for z in (0.5, 1.0):
        assert err[("gaze-contingent", z)] < err[("fine-tuned", z)]


def test_tracker_noise_and_latency():
    cfg = RenderConfig("gc", TD, TV, "gaze-contingent", tracker_noise_rad=math.radians(1.0))
    with pytest.raises(ValueError):
        cfg.points_m(np.zeros((2, 2)))
    rng = np.random.default_rng(0)
    errs = [abs(_score(cfg, 1.0, rng)[0]["disparity_error_arcmin"]).mean() for _ in range(30)]
    # 1 deg of gaze noise moves N by nc sin(1 deg) = 0.11 mm: ~0.2 arcmin of disparity at 1 m
    assert 0.02 < np.mean(errs) < 0.6
    lag = RenderConfig("gc", TD, TV, "gaze-contingent", tracker_latency_s=0.05, gaze_speed_rad_s=math.radians(100))
    g = np.radians([[3.0, 0.0], [-3.0, 0.0]])
    np.testing.assert_allclose(lag.points_m(g), TV.no_parallax_points_for_gaze_m(np.radians([[0, 0], [0, 0]])) +
                               0 * g.sum(), atol=1e-12)  # a 5 deg lag exceeds the 3 deg saccade: gaze still at 0


@pytest.mark.slow
def test_rendered_and_analytic_scorers_agree():
    from arcal.pipeline.evaluate import evaluate

    cfgs = build_render_configs(["conventional", "gaze-contingent"], nominal=NOM, true_viewer=TV, true_display=TD,
                                ipd_setting_m=U.ipd_setting_m, tracker=TrackerSettings(math.radians(0.3)))
    ev = evaluate(cfgs, true_viewer=TV, true_display=TD, depths_m=[0.5, 1.25, 2.0], quiet=True, pictures=False)
    worst = max(r["scorer_disagreement_px"] for r in ev.records)
    mean = np.mean([r["scorer_disagreement_mean_px"] for r in ev.records])
    assert worst <= 0.1 and mean <= 0.02
    for r in ev.records:
        for k in ("misalignment_left_arcmin", "disparity_error_arcmin"):
            assert r[k] == pytest.approx(r["analytic"][k], abs=0.02 * ev.display_arcmin_per_px + 1e-3)
