"""One mode vocabulary: predict and score build the same renderer from the same definitions, and
agree on every mode; the fine-tuning is the paper's image-separation task."""

import math

import numpy as np
import pytest
from scipy.optimize import brentq

from arcal.display import Display, VirtualScreen
from arcal.disparity import plane_display, predict_config, vergence_error_arcmin, vergence_error_fast_arcmin
from arcal.errors import ArcalValueError
from arcal.eye import EyeModel
from arcal.modes import MODE_NAMES, MODES, PREDICT_MODES, SCORE_MODES, TrackerSettings, build_render_configs
from arcal.scoring import analytic_pixels, metrics_from_pixels
from arcal.viewer import StereoViewer
from rendering.eyecam import eye_cameras


def test_one_vocabulary():
    assert set(PREDICT_MODES) | {"calibrated"} == set(MODE_NAMES)
    assert set(SCORE_MODES) <= set(MODE_NAMES)
    for m in MODES.values():
        assert m.eye_points in ("rotation-center", "static", "gaze-contingent", "optical-axis")
        assert m.display in ("datasheet", "measured") and m.adjustment in ("none", "image-separation", "ipd-refinement")
    assert MODES["fine-tuned"].eye_points == "static" and MODES["fine-tuned"].adjustment == "image-separation"
    assert MODES["gaze-contingent"].adjustment == "image-separation"  # "identical to FT, with N(theta)"
    with pytest.raises(ArcalValueError, match="unknown rendering mode 'rotation-center'"):
        vergence_error_arcmin(StereoViewer.from_ipd(0.064), [0, 0, -1.0], "rotation-center", screen_distance_m=0.7)


def _displays(d):
    """A vr07-like unit: the truth and a datasheet that equals it (the check's 'same display')."""
    scr = [VirtualScreen.facing((sx * 0.0315, 0.0, -d), width_px=1440, height_px=1600, pitch_m=d * 1.3e-3)
           for sx in (-1, 1)]
    return Display(*scr)


@pytest.mark.parametrize("mode", ["conventional", "static", "fine-tuned", "gaze-contingent", "optical-axis"])
@pytest.mark.parametrize("d", [0.7, 2.0])
def test_predict_and_score_agree(mode, d):
    """Same eyes (the average eye at the device's IPD), same display, same target: the disparity
    error of ``arcal predict disparity`` and of the analytic scorer agree to 1e-9 arcmin."""
    ipd = 0.064
    viewer = StereoViewer.from_ipd(ipd)
    disp = _displays(d)
    cfgs = build_render_configs([mode], nominal=disp, true_viewer=viewer, true_display=disp, ipd_setting_m=ipd,
                                tracker=TrackerSettings(0.0))
    cfg = cfgs[mode]
    for P in ([0.0, 0.0, -0.5], [0.08, -0.03, -1.0], [-0.1, 0.05, -2.5]):
        P = np.array(P)
        gaze, cams = eye_cameras(viewer, P, disp, target_radius_m=0.05)
        phys, _, over, on = analytic_pixels(cfg, cfg.points_m(gaze, P), cams, disp, P[None])
        assert on.all()
        scored = metrics_from_pixels(cams, phys, over, P)["disparity_error_signed_arcmin"][0]
        predicted = float(vergence_error_arcmin(viewer, P, mode, screen_distance_m=d))
        assert predicted == pytest.approx(scored, abs=1e-9), (mode, d, P)
        assert float(vergence_error_arcmin(viewer, P, mode, display=disp)) == pytest.approx(scored, abs=1e-9)


def test_fine_tuning_against_an_independent_solve():
    """The tuned image shift, from an independent computation: for a plane screen at d, the left
    image moves by +s/2 and the right by -s/2; the true eyes (N at their fixation, numerically from
    scipy through the closed form's definition) see the displayed points; Brent's root of the
    vergence difference at 2 m."""
    from arcal.eye import solve_gaze

    v = StereoViewer.from_ipd(0.062, EyeModel(nc_m=6.8e-3))
    d, Pc = 0.7, np.array([0.0, 0.0, -2.0])
    N = np.array([solve_gaze(v.centers_m[i], Pc, v.models[i], e)[2] for i, e in enumerate(("left", "right"))])
    E = v.static_points_m()

    def verg(s):
        S = []
        for i, sign in ((0, 0.5), (1, -0.5)):
            t = (-d - E[i, 2]) / (Pc[2] - E[i, 2])
            S.append(E[i] + t * (Pc - E[i]) + [sign * s, 0, 0])
        az = [math.atan2(S[i][0] - N[i][0], -(S[i][2] - N[i][2])) for i in (0, 1)]
        az_true = [math.atan2(Pc[0] - N[i][0], -(Pc[2] - N[i][2])) for i in (0, 1)]
        return (az[0] - az[1]) - (az_true[0] - az_true[1])

    s_ref = brentq(verg, -0.02, 0.02, xtol=1e-16)
    cfg, _, _ = predict_config(v, "fine-tuned", screen_distance_m=d)
    assert cfg.image_shift_m == pytest.approx(s_ref, abs=1e-13)
    assert abs(s_ref) > 1e-5  # the test has something to find
    np.testing.assert_array_equal(cfg.points_m(None), E)  # the eye points are the static N


def test_fine_tuned_at_infinity_is_the_limit_of_far_planes():
    v = StereoViewer.from_ipd(0.064)
    P = np.array([0.05, 0.02, -0.8])
    e_inf = float(vergence_error_arcmin(v, P, "fine-tuned", screen_distance_m=math.inf))
    for far, tol in ((1e4, 1e-3), (1e7, 1e-6)):  # converges as 1/d
        assert float(vergence_error_arcmin(v, P, "fine-tuned", screen_distance_m=far)) == pytest.approx(e_inf, abs=tol)


@pytest.mark.parametrize("mode", PREDICT_MODES)
@pytest.mark.parametrize("d", [0.7, 2.0, math.inf])
def test_fast_path_equals_the_general_path(mode, d):
    v = StereoViewer.from_ipd(0.066, EyeModel(nc_m=6.0e-3, alpha_nasal_rad=math.radians(4)))
    e = np.radians(np.linspace(-50, 50, 9))[None, :]
    r = np.linspace(0.25, 3.0, 6)[:, None]
    P = np.stack(np.broadcast_arrays(r * np.sin(e), 0.01 + 0 * r * e, -r * np.cos(e)), -1)
    general = vergence_error_arcmin(v, P, mode, screen_distance_m=d)
    fast = vergence_error_fast_arcmin(v, P, mode, screen_distance_m=d)
    np.testing.assert_allclose(fast, general, atol=1e-10, rtol=0)
    assert np.abs(general).max() > 1e-4 or mode == "gaze-contingent"


def test_plane_display_and_calibrated_mode_need_what_they_need():
    assert plane_display(math.inf) is None
    with pytest.raises(ArcalValueError, match="screen distance must be > 0"):
        plane_display(0.0)
    with pytest.raises(ArcalValueError, match="needs a calibration file"):
        predict_config(StereoViewer.from_ipd(0.064), "calibrated", screen_distance_m=1.0)


def test_a_person_tunes_to_within_their_stereoacuity():
    """The tuned renderer leaves exactly the drawn residual at the calibration target; the draws
    scatter with the stated sd (1 JND at the fixation)."""
    from arcal.modes import TUNING_NOISE_ARCMIN, render_config
    from arcal.perception import FIXATION_THRESHOLD_ARCMIN

    assert TUNING_NOISE_ARCMIN == FIXATION_THRESHOLD_ARCMIN
    v = StereoViewer.from_ipd(0.064)
    disp = _displays(0.7)
    P = np.array([0.0, 0.0, -2.0])
    for r in (-0.3, 0.12):
        cfg = render_config("fine-tuned", viewer=v, display=disp, true_viewer=v, true_display=disp,
                            tuning_residual_arcmin=r)
        gaze, cams = eye_cameras(v, P, disp, target_radius_m=0.05)
        phys, _, over, _ = analytic_pixels(cfg, cfg.points_m(gaze, P), cams, disp, P[None])
        assert metrics_from_pixels(cams, phys, over, P)["disparity_error_signed_arcmin"][0] == pytest.approx(r, abs=1e-9)
    rng = np.random.default_rng(5)
    shifts = [build_render_configs(["fine-tuned"], nominal=disp, true_viewer=v, true_display=disp, ipd_setting_m=0.064,
                                   tuning_noise_arcmin=TUNING_NOISE_ARCMIN, rng=rng)["fine-tuned"].image_shift_m
              for _ in range(200)]
    exact = predict_config(v, "fine-tuned", display=disp)[0].image_shift_m
    # the shift's scatter maps back to the residual's sd through d(error)/d(shift) at 2 m
    h = 1e-7
    from arcal.modes import shifted_display
    from arcal.vergence import rendered_vergence_error_arcmin

    gaze, N = v.gaze(P)
    E = v.static_points_m()
    slope = (rendered_vergence_error_arcmin(E, P, N, believed=shifted_display(disp, exact + h), shown=disp)
             - rendered_vergence_error_arcmin(E, P, N, believed=shifted_display(disp, exact - h), shown=disp)) / (2 * h)
    sd = np.std(np.array(shifts) - exact) * abs(slope)
    assert sd == pytest.approx(TUNING_NOISE_ARCMIN, rel=4 / np.sqrt(2 * 200))
    with pytest.raises(ArcalValueError, match="tuning noise needs a random generator"):
        build_render_configs(["fine-tuned"], nominal=disp, true_viewer=v, true_display=disp, ipd_setting_m=0.064,
                             tuning_noise_arcmin=0.2)


def test_every_mode_has_a_report_colour():
    from arcal.report.plots import MODE_COLORS

    assert set(MODE_COLORS) == set(MODE_NAMES)
    assert all(MODE_COLORS[m] == MODES[m].colour for m in MODE_NAMES)
    assert len({m.colour for m in MODES.values()}) == len(MODES) and all(m.label for m in MODES.values())


def test_the_registry_is_all_a_new_mode_needs(monkeypatch):
    """One entry of arcal.modes.MODES: render_config builds it, the evaluation draws its tracker's
    noise by its eye-point policy, and the plots colour and label it."""
    from matplotlib.colors import is_color_like

    from arcal.modes import ModeSpec, mode_colour, mode_label, render_config
    from arcal.report.plots import results_png

    for m in MODES.values():
        assert is_color_like(m.colour), m.name
        assert m.tracked == (m.eye_points in ("gaze-contingent", "optical-axis"))
    with pytest.raises(ArcalValueError, match="unknown eye-point policy 'sideways'"):
        ModeSpec("x", "sideways", "datasheet", "none", "x", "k", "")
    with pytest.raises(ArcalValueError, match="unknown display 'guessed'"):
        ModeSpec("x", "static", "guessed", "none", "x", "k", "")
    new = ModeSpec("tracked-static", "gaze-contingent", "datasheet", "none", "tracked, untuned", "tab:olive",
                   "N(theta) of the tracked gaze, no tuning")
    monkeypatch.setitem(MODES, new.name, new)
    disp = _displays(0.7)
    v = StereoViewer.from_ipd(0.064)
    cfg = render_config(new.name, viewer=v, display=disp, true_viewer=v, true_display=disp,
                        tracker=TrackerSettings(math.radians(0.3), 0.0, 0.0))
    assert cfg.eye_points == "gaze-contingent" and cfg.follows_tracker and cfg.tracker_noise_rad > 0
    assert cfg.image_shift_m == 0.0
    assert not build_render_configs(["static"], nominal=disp, true_viewer=v, true_display=disp,
                                    ipd_setting_m=0.064)["static"].follows_tracker
    assert (mode_colour(new.name), mode_label(new.name)) == ("tab:olive", "tracked, untuned")
    assert (mode_colour("not-a-mode"), mode_label("not-a-mode")) == (None, "not-a-mode")
    row = {"mode": new.name, "depth_m": 1.0, "disparity_error_arcmin": 1.0, "jnd": 5.0, "misalignment_left_arcmin": 1.0,
           "misalignment_right_arcmin": 1.0, "depth_error_mm": 3.0}
    assert results_png([row, {**row, "depth_m": 2.0}])[:4] == b"\x89PNG"
