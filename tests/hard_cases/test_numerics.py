"""DESIGN.md "Hard cases": each gives a right answer, a warning, or a clear error.

(SPAAM's hard cases, coplanar or single-depth points, exactly 6 or too few alignments, 10 px of
noise and points at the image border, are in tests/test_spaam.py; the float32 GL matrices in
tests/test_projection.py.)"""

import math

import numpy as np
import pytest

from arcal.disparity import vergence_error_arcmin, vergence_rad
from arcal.errors import ArcalValueError, DegenerateError
from arcal.eye import EyeModel, gaze_axis_residual_m, solve_gaze
from arcal.modes import PREDICT_MODES as MODES
from arcal.viewer import StereoViewer

V = StereoViewer.from_ipd(0.064)


def test_fixation_at_optical_infinity():
    for far in (1e3, 1e6, 1e9):
        P = np.array([0.0, 0.0, -far])
        g, N = V.gaze(P)
        assert np.all(np.isfinite(g)) and np.all(np.isfinite(N))
        assert abs(vergence_rad(P, N)) < 0.07 / far + 1e-15  # -> 0 as the IPD over the distance
        np.testing.assert_allclose(N, V.static_points_m(), atol=1e-4 * 1 / far * 1e3 + 1e-12)
    # the error of every mode stays finite and tends to its d = inf value
    for mode in MODES:
        e = vergence_error_arcmin(V, [0, 0, -1e6], mode, screen_distance_m=math.inf)
        assert math.isfinite(float(e))


@pytest.mark.parametrize("deg", [-45.0, 45.0])
def test_gaze_at_45_degrees(deg):
    m = EyeModel()
    for eye, i in (("left", 0), ("right", 1)):
        C = V.centers_m[i]
        a = math.radians(deg)
        P = C + 0.4 * np.array([math.sin(a), 0.0, -math.cos(a)])
        th, tv, N = solve_gaze(C, P, m, eye)
        assert abs(math.degrees(th) - deg) < 1.0  # the visual axis is 5 deg off the optical one
        assert gaze_axis_residual_m(N, th, tv, P) < 1e-15


def test_display_distance_to_infinity_is_continuous():
    P = np.array([0.05, 0.02, -0.8])
    for mode in MODES:
        e_inf = float(vergence_error_arcmin(V, P, mode, screen_distance_m=math.inf))
        e_far = float(vergence_error_arcmin(V, P, mode, screen_distance_m=1e9))
        assert e_far == pytest.approx(e_inf, abs=1e-6)


def test_nc_to_zero_equals_the_conventional_model_exactly():
    v0 = StereoViewer.from_ipd(0.064, EyeModel(nc_m=0.0))
    P = np.array([[0.1, 0.0, -0.5], [-0.2, 0.1, -1.5]])
    for d in (0.7, math.inf):
        for mode in MODES:
            # the eye points are those of the rotation-centre model, bitwise ...
            from arcal.disparity import predict_config

            cfg, tv, _ = predict_config(v0, mode, screen_distance_m=d)
            E = cfg.points_m(tv.gaze(P)[0], P)
            np.testing.assert_array_equal(E, np.broadcast_to(v0.centers_m, (2, 2, 3)))
            # ... so the error is zero up to the rounding of the path through display pixels
            # (projection, pixel -> screen point: measured 3e-12 arcmin)
            assert np.abs(vergence_error_arcmin(v0, P, mode, screen_distance_m=d)).max() < 1e-11
    # and a tiny nc gives a tiny error, continuously
    v1 = StereoViewer.from_ipd(0.064, EyeModel(nc_m=1e-9))
    assert abs(float(vergence_error_arcmin(v1, P[0], "conventional", screen_distance_m=0.7))) < 1e-5


def test_fixation_inside_the_eye_is_an_error():
    with pytest.raises(DegenerateError):
        V.gaze(V.centers_m[0] + [0.0, 0.0, -0.001])


def test_boards_at_grazing_angles():
    """At a grazing angle the detector either finds the corners where they are or says it found
    none: it never returns wrong corners."""
    import pyrender
    from scipy.spatial.transform import Rotation

    from rendering.cameras import MatrixCamera, gl_projection_from_K
    from rendering.context import get_renderer, pose_gl_from_cv
    from rendering.scene import textured_quad
    from targets.charuco import CharucoBoard, NoBoardFound, detect_charuco

    board = CharucoBoard(9, 6, 0.04, 0.03)
    K = np.array([[1100.0, 0, 639.5], [0, 1100.0, 479.5], [0, 0, 1]])
    found = {}
    for tilt in (0, 45, 65, 80, 88):
        scene = pyrender.Scene(bg_color=[0.5, 0.5, 0.5, 1.0])
        R = Rotation.from_euler("y", tilt, degrees=True).as_matrix()
        t = np.array([0.0, 0.0, 0.6]) - R @ np.array([board.size_m[0] / 2, board.size_m[1] / 2, 0])
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = R, t
        scene.add(textured_quad(board.image(160), *board.size_m), pose=T)
        cam = scene.add(MatrixCamera(gl_projection_from_K(K, 1280, 960)), pose=pose_gl_from_cv(np.eye(3), np.zeros(3)))
        img = get_renderer().render(scene, cam, size_px=(1280, 960))
        try:
            det = detect_charuco(img, board)
        except NoBoardFound:
            found[tilt] = None
            continue
        p = board.corner_points()[det.ids] @ R.T + t
        q = p @ K.T
        err = np.linalg.norm(q[:, :2] / q[:, 2:] - det.corners_px, axis=1)
        found[tilt] = float(err.max())
        assert err.max() < 0.5, (tilt, err.max())
    assert found[0] is not None and found[0] < 0.2 and found[45] is not None
    assert found[88] is None  # edge-on: a clear "no board", not a guess


# -- magnitudes pinned against closed forms: a scaled, sign-flipped or zeroed error fails --

ARCMIN = 60 * 180 / math.pi
NO_ALPHA = dict(alpha_nasal_rad=0.0, alpha_inferior_rad=0.0)


@pytest.mark.parametrize("z, d", [(0.5, 1.5), (0.3, 0.7), (2.0, 0.7), (1.0, math.inf), (0.7, 0.7)])
@pytest.mark.parametrize("delta", [0.004, -0.0025, 0.01])
def test_a_common_depth_error_of_both_eye_points_matches_the_closed_form(z, d, delta):
    """The renderer's eye points sit ``delta`` behind the true ones (+z, both eyes); content straight
    ahead at depth ``z`` on screens at ``d``. The left eye at (-a, 0, 0) sees the point drawn for
    (-a, 0, delta) at S_x = -a (1 - t), t = (d + delta) / (z + delta), so the rendered minus true
    vergence is exactly 2 [atan(a t / d) - atan(a / z)] (d = inf: 2 [atan(a / (z + delta)) - atan(a / z)]),
    to first order -IPD delta (1/z^2 - 1/(z d))."""
    ipd, a = 0.064, 0.032
    m0 = EyeModel(nc_m=0.0, **NO_ALPHA)  # N = C: the eye points do not move with gaze
    v = StereoViewer.from_ipd(ipd, m0)
    np.testing.assert_allclose(v.centers_m, [[-a, 0, 0], [a, 0, 0]], atol=1e-15)
    renderer = StereoViewer(v.centers_m + [0.0, 0.0, delta], (m0, m0))
    got = float(vergence_error_arcmin(v, [0.0, 0.0, -z], "conventional", screen_distance_m=d, renderer_viewer=renderer))
    t_over_d = 1.0 / (z + delta) if math.isinf(d) else (d + delta) / (d * (z + delta))
    exact = 2.0 * (math.atan(a * t_over_d) - math.atan(a / z)) * ARCMIN
    assert got == pytest.approx(exact, rel=1e-9, abs=1e-9)
    first_order = -ipd * delta * (1 / z**2 - (0.0 if math.isinf(d) else 1 / (z * d))) * ARCMIN
    assert got == pytest.approx(first_order, rel=0.02 + 1.5 * abs(delta) / z, abs=1e-9)  # second order: delta / z
    if z == d:
        assert abs(got) < 1e-9  # content on the screen plane: no eye point moves it
    else:
        assert abs(got) > 0.1  # arcmin: not a vanishing error
        assert math.copysign(1, got) == -math.copysign(1, delta) * math.copysign(1, 1 / z - (0 if math.isinf(d) else 1 / d))


def _static_closed_form_arcmin(ipd, nc, z, d):
    """Straight-ahead static error, alpha = 0: the renderer draws from the straight-ahead no-parallax
    points N0 = (-+a, 0, 0); the eyes, rotating about C = (-+a, 0, nc) to fixate P = (0, 0, -z), see
    from N = C + nc (P - C)/|P - C|. Left image point: S_x = -a (1 - d/z) on z = -d (d = inf: the
    direction of P from N0). Rendered minus true vergence = 2 [az(S - N) - az(P - N)]."""
    a = ipd / 2
    C = np.array([-a, 0.0, nc])
    P = np.array([0.0, 0.0, -z])
    N = C + nc * (P - C) / np.linalg.norm(P - C)
    true_az = math.atan2(-N[0], z + N[2])
    rendered_az = math.atan2(a, z) if math.isinf(d) else math.atan2(-a * (1 - d / z) - N[0], d + N[2])
    return 2.0 * (rendered_az - true_az) * ARCMIN


@pytest.mark.parametrize("nc", [7.29e-3, 3e-3])
@pytest.mark.parametrize("z, d", [(0.5, 1.5), (0.3, 0.7), (3.0, 0.7), (1.0, math.inf), (0.7, 0.7)])
def test_straight_ahead_static_error_matches_the_closed_form(nc, z, d):
    ipd = 0.064
    v = StereoViewer.from_ipd(ipd, EyeModel(nc_m=nc, **NO_ALPHA))
    np.testing.assert_allclose(v.static_points_m(), [[-ipd / 2, 0, 0], [ipd / 2, 0, 0]], atol=1e-15)
    exact = _static_closed_form_arcmin(ipd, nc, z, d)
    got = float(vergence_error_arcmin(v, [0.0, 0.0, -z], "static", screen_distance_m=d))
    assert got == pytest.approx(exact, rel=1e-9, abs=1e-9)
    # the fast path (no trigonometric gaze solve) gives the same number
    from arcal.disparity import vergence_error_fast_arcmin

    fast = float(np.asarray(vergence_error_fast_arcmin(v, np.array([[0.0, 0.0, -z]]), "static",
                                                       screen_distance_m=d, threads=1)).ravel()[0])
    assert fast == pytest.approx(exact, rel=1e-9, abs=1e-9)
    # first order: the eyes' no-parallax points move nc * a / z toward the nose
    first_order = ipd * nc * (1 / z**2 - (0.0 if math.isinf(d) else 1 / (z * d))) * ARCMIN
    assert got == pytest.approx(first_order, rel=0.05, abs=1e-9)
    if z != d:
        assert abs(got) > 0.05


def test_no_parallax_for_fixation_against_a_numerical_solve():
    """The trig-free fast path against scipy: find the gaze (theta_h, theta_v) whose Eq. 2 gaze axis
    passes through P by least squares, then N = C + R(theta) n0."""
    from scipy.optimize import least_squares

    from arcal.eye import gaze_direction, no_parallax_for_fixation, no_parallax_point

    rng = np.random.default_rng(12)
    m = EyeModel()  # nc 7.29 mm, alpha 5, 3 deg
    for eye, C in zip(("left", "right"), V.centers_m):
        for _ in range(40):
            r = rng.uniform(0.15, 5.0)
            az, el = rng.uniform(-0.7, 0.7), rng.uniform(-0.5, 0.5)
            P = C + r * np.array([math.sin(az) * math.cos(el), math.sin(el), -math.cos(az) * math.cos(el)])

            def resid(x):  # P - N(theta) parallel to the gaze direction: their cross product vanishes
                return np.cross(P - no_parallax_point(C, x[0], x[1], m, eye), gaze_direction(x[0], x[1]))

            sol = least_squares(resid, [az, el], xtol=1e-15, ftol=1e-15, gtol=1e-15)
            N_num = no_parallax_point(C, sol.x[0], sol.x[1], m, eye)
            assert float(gaze_axis_residual_m(N_num, sol.x[0], sol.x[1], P)) < 1e-12
            np.testing.assert_allclose(no_parallax_for_fixation(C, P, m, eye), N_num, rtol=0, atol=1e-10)


# -- mutation-testing survivors (docs/mutation.md): the fast paths, defaults and helpers pinned ----------


@pytest.mark.parametrize("d", [0.7, 2.5, math.inf])
def test_the_fast_path_equals_the_general_path_for_every_mode(d):
    """vergence_error_fast_arcmin (trig-free gaze, threads) against vergence_error_arcmin, every
    predict mode, the average eye (nc 7.29 mm, alpha 5, 3 deg), fixations over +-40 deg and 0.25-4 m."""
    from arcal.disparity import vergence_error_fast_arcmin
    from arcal.modes import PREDICT_MODES

    rng = np.random.default_rng(3)
    v = StereoViewer.from_ipd(0.062)
    e, r = rng.uniform(-0.7, 0.7, 300), rng.uniform(0.25, 4.0, 300)
    P = np.stack([r * np.sin(e), rng.uniform(-0.3, 0.3, 300), -r * np.cos(e)], -1)
    for mode in PREDICT_MODES:
        for c in (2.0, 1.0):  # the default calibration distance and another
            general = vergence_error_arcmin(v, P, mode, screen_distance_m=d, calibration_distance_m=c)
            fast = vergence_error_fast_arcmin(v, P, mode, screen_distance_m=d, calibration_distance_m=c, threads=1)
            np.testing.assert_allclose(fast, general, rtol=0, atol=1e-9, err_msg=f"{mode} d={d} c={c}")
    # the threaded split (above 20000 points) and the output shape
    big = np.tile(P, (70, 1)).reshape(70, 300, 3)
    fast = vergence_error_fast_arcmin(v, big, "gaze-contingent", screen_distance_m=d, threads=2)
    assert fast.shape == (70, 300)
    np.testing.assert_allclose(fast[17], vergence_error_arcmin(v, P, "gaze-contingent", screen_distance_m=d),
                               rtol=0, atol=1e-9)


@pytest.mark.parametrize("c", [1.0, 3.0])
def test_fine_tuned_is_exact_at_its_calibration_distance(c):
    """The paper's fine-tuning zeroes the error where the user tuned (straight ahead at c), whatever c;
    the untuned static points are off there by a fraction of an arcmin."""
    v = StereoViewer.from_ipd(0.062)
    P = [0.0, 0.0, -c]
    assert abs(float(vergence_error_arcmin(v, P, "fine-tuned", screen_distance_m=0.7, calibration_distance_m=c))) < 1e-9
    assert abs(float(vergence_error_arcmin(v, P, "static", screen_distance_m=0.7))) > 0.3
    other = 3.0 if c == 1.0 else 1.0
    assert abs(float(vergence_error_arcmin(v, P, "fine-tuned", screen_distance_m=0.7, calibration_distance_m=other))) > 0.01


def test_the_true_eyes_see_along_their_visual_axis():
    """predict always scores the true eyes with the visual axis: a viewer given with the optical gaze
    axis (whose no-parallax points differ by ~0.1 mm) gives the same error as its visual-axis self."""
    v = StereoViewer.from_ipd(0.062)
    vo = v.with_gaze_axis("optical")
    P = np.array([[0.1, 0.05, -0.6], [-0.2, 0.0, -1.2]])
    assert np.abs(vo.gaze(P)[1] - v.gaze(P)[1]).max() > 5e-5
    for mode in ("static", "conventional", "gaze-contingent"):
        np.testing.assert_array_equal(vergence_error_arcmin(vo, P, mode, screen_distance_m=0.7),
                                      vergence_error_arcmin(v, P, mode, screen_distance_m=0.7))


def test_content_away_from_the_fixation_matches_the_closed_form():
    """With nc = 0 the eye points do not move with gaze, so content at depth z_c drawn from eye points
    delta behind the true ones has the closed-form error of depth z_c whatever the fixation."""
    a, delta, d = 0.032, 0.004, 1.5
    m0 = EyeModel(nc_m=0.0, **NO_ALPHA)
    v = StereoViewer.from_ipd(2 * a, m0)
    renderer = StereoViewer(v.centers_m + [0.0, 0.0, delta], (m0, m0))
    for z_c, z_f in ((0.5, 2.0), (3.0, 0.4)):
        got = float(vergence_error_arcmin(v, [0.0, 0.0, -z_f], "conventional", screen_distance_m=d,
                                          content_m=[0.0, 0.0, -z_c], renderer_viewer=renderer))
        exact = 2.0 * (math.atan(a * (d + delta) / (d * (z_c + delta))) - math.atan(a / z_c)) * ARCMIN
        assert got == pytest.approx(exact, rel=1e-9)


@pytest.mark.parametrize("mode, level, c", [("static", 1.0, 2.0), ("static", 2.5, 2.0), ("conventional", 1.0, 2.0),
                                            ("fine-tuned", 5.0, 1.0)])
def test_thresholds_are_the_first_crossings_of_the_level(mode, level, c):
    from arcal.disparity import straight_ahead_thresholds
    from arcal.perception import FIXATION_THRESHOLD_ARCMIN

    v = StereoViewer.from_ipd(0.062)
    d = 0.7
    r = straight_ahead_thresholds(v, mode, screen_distance_m=d, jnd_level=level, calibration_distance_m=c)
    assert r.jnd_level == level

    def jnd(z):
        return abs(float(vergence_error_arcmin(v, [0.0, 0.0, -z], mode, screen_distance_m=d,
                                               calibration_distance_m=c))) / FIXATION_THRESHOLD_ARCMIN

    for z_t, limit_D in ((r.near_m, 1 / 0.05), (r.far_m, 1e-4)):
        if z_t is None:  # never reached between the screen and the limit
            assert all(jnd(1 / D) < level for D in np.linspace(1 / d, limit_D, 200)[1:])
            continue
        assert jnd(z_t) == pytest.approx(level, rel=1e-7)  # on the level ...
        between = np.linspace(1 / d, 1 / z_t, 12)[1:-1]  # ... and below it all the way from the screen
        assert all(jnd(1 / D) < level for D in between)
    assert r.near_m is not None


def test_the_disparity_map_is_the_general_error_over_its_grid():
    from arcal.disparity import disparity_map
    from arcal.perception import FIXATION_THRESHOLD_ARCMIN

    v = StereoViewer.from_ipd(0.062)
    ecc, dist = np.array([-40.0, 0.0, 25.0]), np.array([0.3, 1.1])
    m = disparity_map(v, "static", screen_distance_m=0.7, eccentricity_deg=ecc, distance_m=dist)
    np.testing.assert_array_equal(m.eccentricity_deg, ecc)
    np.testing.assert_array_equal(m.distance_m, dist)
    for i, r in enumerate(dist):
        for j, e in enumerate(np.radians(ecc)):
            P = [r * math.sin(e), 0.0, -r * math.cos(e)]  # horizontal plane, from the headset origin
            want = float(vergence_error_arcmin(v, P, "static", screen_distance_m=0.7))
            assert m.error_arcmin[i, j] == pytest.approx(want, abs=1e-9)
            assert m.jnd[i, j] == pytest.approx(abs(want) / FIXATION_THRESHOLD_ARCMIN, rel=1e-9)


def test_a_datasheet_display_subtends_its_field_of_view():
    """pitch_from_diagonal_fov and Display.symmetric against geometry: from the straight-ahead eye
    point in front of a screen's centre, the two outer corners of its pixel grid are the diagonal
    field of view apart; the screens sit at +-separation/2, at the distance, facing the viewer."""
    from arcal.display import Display

    fov, d, sep, W, H = math.radians(34.0), 2.0, 0.064, 1268, 720
    disp = Display.symmetric(distance_m=d, separation_m=sep, width_px=W, height_px=H, diagonal_fov_rad=fov)
    for sx, s in ((-1, disp.left), (1, disp.right)):
        np.testing.assert_allclose(s.center_m, [sx * sep / 2, 0.0, -d], rtol=0, atol=1e-15)
        E = s.center_m + [0.0, 0.0, d]
        c1, c2 = s.pixel_to_point([-0.5, -0.5]), s.pixel_to_point([W - 0.5, H - 0.5])
        u, w = c1 - E, c2 - E
        angle = math.acos(u @ w / np.linalg.norm(u) / np.linalg.norm(w))
        assert angle == pytest.approx(fov, rel=1e-12)
        assert s.distance_from([0.0, 0.0, 0.0]) == pytest.approx(d)
        assert s.distance_from([0.01, 0.02, 0.3]) == pytest.approx(d + 0.3)  # signed, along the normal
        assert s.distance_from([0.0, 0.0, -d - 0.5]) == pytest.approx(-0.5)  # behind the screen


def test_gl_projection_defaults_are_5_cm_and_100_m():
    """Kooima's off-axis frustum: with near n and far f the depth row is (-(f+n)/(f-n), -2fn/(f-n))."""
    from arcal.display import VirtualScreen

    s = VirtualScreen.facing([0.0, 0.0, -2.0], width_px=1000, height_px=800, pitch_m=0.002)
    M = s.gl_projection(np.zeros(3))
    n, f = 0.05, 100.0
    assert M[2, 2] == pytest.approx(-(f + n) / (f - n), rel=1e-12)
    assert M[2, 3] == pytest.approx(-2 * f * n / (f - n), rel=1e-12)
    assert M[0, 0] == pytest.approx(2 * 2.0 / (1000 * 0.002), rel=1e-12)  # 2 d / width


def test_a_fixation_inside_the_eye_names_nc_in_mm():
    m = EyeModel()
    with pytest.raises(DegenerateError, match=r"nc = 7\.29 mm"):
        solve_gaze(V.centers_m[0], V.centers_m[0] + [0.0, 0.0, -0.005], m, "left")
    N = np.array([[0.0, 0.0, 0.0], [0.01, 0.0, 0.0]])
    P = np.array([[0.0, 0.1, -1.0], [0.0, 0.0, -1.0]])
    res = gaze_axis_residual_m(N, np.zeros(2), np.zeros(2), P)  # one residual per point
    np.testing.assert_allclose(res, [0.1, 0.01], rtol=1e-12)


def test_a_threshold_already_crossed_beside_the_screen_is_the_first_scan_point():
    """Fine-tuned at 1 m on a 0.7 m display is over 1 JND right at the screen (3.3 JND): the near
    threshold is then the first scanned distance, a step of (20 D - 1/d) / 1999 from the screen."""
    from arcal.disparity import straight_ahead_thresholds

    v = StereoViewer.from_ipd(0.062)
    d = 0.7
    r = straight_ahead_thresholds(v, "fine-tuned", screen_distance_m=d, jnd_level=1.0, calibration_distance_m=1.0)
    step_D = (1 / 0.05 - 1 / d) / 1999
    assert r.near_m == pytest.approx(1 / (1 / d + step_D), rel=1e-12)


def test_a_fixation_just_outside_nc_still_solves_and_calibrated_needs_a_file():
    """The refusal is for fixations within nc of the centre of rotation, not for ones just outside:
    at 1.2 nc the gaze axis still passes through the point (to 1e-12 m)."""
    from arcal.disparity import predict_config

    m = EyeModel()
    C = V.centers_m[0]
    for direction in ([0.0, 0.0, -1.0], [0.6, 0.0, -0.8]):
        P = C + 1.2 * m.nc_m * np.array(direction)
        th, tv, N = solve_gaze(C, P, m, "left")
        assert float(gaze_axis_residual_m(N, th, tv, P)) < 1e-12
    with pytest.raises(ArcalValueError, match="needs a calibration file"):
        predict_config(V, "calibrated", screen_distance_m=0.7)
