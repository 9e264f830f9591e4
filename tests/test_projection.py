"""Virtual screens: the 3x4 pixel projection and the OpenGL off-axis matrices agree; float32 error."""

import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from arcal.display import Display, VirtualScreen, pitch_from_diagonal_fov
from arcal.conventions import euler
from arcal.modes import PREDICT_MODES as MODES
from arcal.viewer import StereoViewer
from tolerances import PIXEL_F64


def _project_3x4(P, X):
    h = P @ np.append(X, 1.0)
    return h[:2] / h[2]


def _project_gl(screen, E, X, dtype=np.float64):
    M = (screen.gl_projection(E, znear_m=0.05, zfar_m=100.0) @ screen.gl_view(E)).astype(dtype)
    h = M @ np.append(X, 1.0).astype(dtype)
    ndc = (h[:2] / h[3]).astype(np.float64)
    return screen.ndc_to_pixel(ndc)


@st.composite
def screens_eyes_points(draw):
    d = draw(st.floats(0.3, 5.0))
    tilt = euler(draw(st.floats(-0.3, 0.3)), draw(st.floats(-0.3, 0.3)), draw(st.floats(-0.2, 0.2)))
    R = tilt @ np.diag([1.0, -1.0, -1.0])
    c = np.array([draw(st.floats(-0.1, 0.1)), draw(st.floats(-0.1, 0.1)), -d])
    scr = VirtualScreen(c, R, 1280, 720, pitch_from_diagonal_fov(1280, 720, math.radians(34), d))
    E = np.array([draw(st.floats(-0.04, 0.04)), draw(st.floats(-0.01, 0.01)), draw(st.floats(-0.01, 0.01))])
    X = np.array([draw(st.floats(-0.5, 0.5)), draw(st.floats(-0.5, 0.5)), -draw(st.floats(0.3, 8.0))])
    return scr, E, X


@settings(max_examples=200, deadline=None, derandomize=True)
@given(screens_eyes_points())
def test_gl_and_3x4_give_the_same_pixel(case):
    scr, E, X = case
    q1 = _project_3x4(scr.projection_3x4(E), X)
    q2 = _project_gl(scr, E, X)
    np.testing.assert_allclose(q1, q2, atol=PIXEL_F64 * max(1.0, np.abs(q1).max()))
    # and the pixel is where the line E -> X meets the screen
    S = scr.intersect(E, X)
    np.testing.assert_allclose(scr.point_to_pixel(S), q1, atol=1e-8)


def test_screen_centre_and_edges_in_pixels():
    scr = VirtualScreen.facing((0.03, 0.0, -2.0), width_px=1280, height_px=720, pitch_m=1e-3)
    E = np.array([0.03, 0.0, 0.0])
    q = _project_3x4(scr.projection_3x4(E), np.array([0.03, 0.0, -2.0]))
    np.testing.assert_allclose(q, [639.5, 359.5], atol=1e-12)
    # Top-left outer corner -> NDC (-1, +1) -> pixel (-0.5, -0.5)
    corner = scr.pixel_to_point([-0.5, -0.5])
    np.testing.assert_allclose(_project_gl(scr, E, corner), [-0.5, -0.5], atol=1e-9)
    # +y in the headset is up: a point above the centre has a smaller row.
    assert _project_3x4(scr.projection_3x4(E), np.array([0.03, 0.1, -2.0]))[1] < 359.5


def test_point_on_screen_plane_has_no_error_in_any_mode():
    """Content on the screen plane is drawn where it is, from any eye point; only an image
    adjustment moves it (fine-tuned's tuned shift, tested in test_modes.py)."""
    from arcal.disparity import predict_config, vergence_error_arcmin

    v = StereoViewer.from_ipd(0.061)
    rng = np.random.default_rng(7)
    d = 0.9
    xy = rng.uniform(-0.4, 0.4, size=(50, 2))
    P = np.column_stack([xy, np.full(50, -d)])
    disp = Display.symmetric(distance_m=d, separation_m=0.064, width_px=1280, height_px=720, diagonal_fov_rad=0.6)
    for mode in [m for m in MODES if m != "fine-tuned"]:
        assert abs(predict_config(v, mode, display=disp)[0].image_shift_m) < 1e-12, mode
        err = vergence_error_arcmin(v, P, mode, screen_distance_m=d)
        assert np.abs(err).max() < 1e-9, mode
        err = vergence_error_arcmin(v, P, mode, display=disp)
        assert np.abs(err).max() < 1e-9, mode


# float32 error of the GL path, measured at the scene scales the tool supports (content from
# 0.1 m to 10 m, screens from 0.5 m to 5 m, HoloLens-like 1280 x 720 over 34 deg).
FLOAT32_BOUND_PX = 5e-4  # measured worst: 1.7e-4 px (d = 2 m); headroom for other BLAS summation orders


def test_float32_gl_matrix_error_is_bounded():
    rng = np.random.default_rng(3)
    worst = 0.0
    for d in (0.5, 0.7, 2.0, 5.0):
        scr = VirtualScreen.facing((0.032, 0.0, -d), width_px=1280, height_px=720,
                                   pitch_m=pitch_from_diagonal_fov(1280, 720, math.radians(34), d))
        E = np.array([0.0312, 0.0003, -0.00003])
        for z in (0.1, 0.3, 1.0, 3.0, 10.0):
            X = np.column_stack([rng.uniform(-0.25, 0.25, 200) * z, rng.uniform(-0.15, 0.15, 200) * z, np.full(200, -z)])
            for x in X:
                q64 = _project_gl(scr, E, x, np.float64)
                q32 = _project_gl(scr, E, x, np.float32)
                worst = max(worst, float(np.abs(q64 - q32).max()))
    assert worst < FLOAT32_BOUND_PX, worst
    assert worst > 0  # float32 really does round


def test_fine_tuned_is_exact_at_the_calibration_distance():
    from arcal.disparity import vergence_error_arcmin

    v = StereoViewer.from_ipd(0.064)
    for d in (0.7, 1.2, math.inf):
        e = vergence_error_arcmin(v, [0, 0, -2.0], "fine-tuned", screen_distance_m=d)
        assert abs(e) < 1e-9
        assert abs(vergence_error_arcmin(v, [0, 0, -2.0], "static", screen_distance_m=d)) > 0.05
    # d at the calibration distance: every image shift is exact there; none is applied.
    from arcal.disparity import predict_config

    assert predict_config(v, "fine-tuned", screen_distance_m=2.0)[0].image_shift_m == 0.0


# -- the one 3x4 decomposition (arcal.projection.decompose_projection_3x4) ------------------------------


def _tilted_screen_and_eye(rng):
    tilt = euler(*rng.uniform(-0.2, 0.2, 3))
    d = rng.uniform(0.5, 3.0)
    scr = VirtualScreen(np.array([*rng.uniform(-0.1, 0.1, 2), -d]), tilt @ np.diag([1.0, -1.0, -1.0]), 1280, 720,
                        pitch_from_diagonal_fov(1280, 720, math.radians(34), d))
    return scr, rng.uniform([-0.04, -0.01, -0.01], [0.04, 0.01, 0.01])


def _rows_flipped(P, height_px):
    """The same camera with its pixel rows counted upwards: v -> H - 1 - v."""
    return np.array([[1.0, 0.0, 0.0], [0.0, -1.0, height_px - 1.0], [0.0, 0.0, 1.0]]) @ P


def test_export_and_spaam_decompose_a_projection_alike():
    """Both call sites, on the same rows-down P of positive depth: the same K, R and C."""
    from arcal.conventions import T_GL_CV
    from arcal.export import pose_fov_from_projection
    from calibration.spaam import decompose_projection

    rng = np.random.default_rng(22)
    for _ in range(20):
        scr, E = _tilted_screen_and_eye(rng)
        P = scr.projection_3x4(E) * rng.uniform(0.01, 5.0)
        K, R, C = decompose_projection(P)
        rec = pose_fov_from_projection(P, scr.width_px, scr.height_px)
        i = rec["intrinsics_px"]
        np.testing.assert_allclose([i["fx"], i["fy"], i["cx"], i["cy"], i["skew"]],
                                   [K[0, 0], K[1, 1], K[0, 2], K[1, 2], K[0, 1]], rtol=1e-12, atol=1e-9)
        np.testing.assert_allclose(rec["R_head_view"], R.T @ T_GL_CV, atol=1e-12)
        np.testing.assert_allclose(rec["pose"]["position_m"], C, atol=1e-12)
        np.testing.assert_allclose(C, E, atol=1e-10)
        np.testing.assert_allclose(K, scr.intrinsics(E), rtol=1e-9, atol=1e-6)
        assert K[1, 1] > 0 and R[2] @ [0.0, 0.0, -1.0] > 0.9  # rows down, looking down -z


def test_rows_up_projection_decomposes_consistently():
    """A rows-up P: told so (or by its depth's sign) it keeps the true view direction -z and gives
    fy < 0; told rows-down it keeps fy > 0 and looks backwards, which the export refuses."""
    from arcal.export import pose_fov_from_projection
    from arcal.projection import decompose_projection_3x4
    from calibration.spaam import decompose_projection

    rng = np.random.default_rng(23)
    for _ in range(20):
        scr, E = _tilted_screen_and_eye(rng)
        P = scr.projection_3x4(E)
        K0, R0, C0 = decompose_projection_3x4(P, rows="down")
        up = _rows_flipped(P, scr.height_px)
        for sign in (1.0, -2.5):
            K, R, C = decompose_projection_3x4(sign * up, rows="up")
            np.testing.assert_allclose(R, R0, atol=1e-10)  # the view direction stays -z: no (0, 0, +1)
            np.testing.assert_allclose(C, C0, atol=1e-10)
            assert K[0, 0] > 0 and K[1, 1] < 0
            np.testing.assert_allclose(K[1, 1], -K0[1, 1], rtol=1e-10)
            np.testing.assert_allclose(K[1, 2], scr.height_px - 1 - K0[1, 2], rtol=1e-10)
            Kd, Rd, _ = decompose_projection_3x4(sign * up, rows="down")
            assert Kd[1, 1] > 0 and Rd[2] @ R0[2] < -0.99  # no negative fy where rows-down is stated
        Ks, Rs, Cs = decompose_projection(up)  # SPAAM's: P's sign as the DLT gives it (positive depth)
        np.testing.assert_allclose(Rs, R0, atol=1e-10)
        np.testing.assert_allclose(Cs, C0, atol=1e-10)
        np.testing.assert_allclose(Ks, decompose_projection_3x4(up, rows="up")[0], rtol=1e-10, atol=1e-9)
        with pytest.raises(ValueError, match="mirrored: .*rows counted upwards"):
            pose_fov_from_projection(up, scr.width_px, scr.height_px)


@settings(max_examples=100, deadline=None, derandomize=True)
@given(st.lists(st.floats(-10, 10), min_size=12, max_size=12), st.sampled_from(["down", "up", "from-depth"]))
def test_decomposition_reproduces_P_with_its_sign_rules(values, rows):
    from arcal.errors import DegenerateError
    from arcal.projection import decompose_projection_3x4

    P = np.reshape(values, (3, 4))
    try:
        K, R, C = decompose_projection_3x4(P, rows=rows)
    except DegenerateError:
        assert abs(np.linalg.det(P[:, :3])) < 1e-12 * np.linalg.norm(P[:, :3]) ** 3 + 1e-300
        return
    assume(np.linalg.cond(P[:, :3]) < 1e6)  # the reconstruction's rounding grows with the condition number
    assert np.allclose(np.tril(K, -1), 0) and K[2, 2] == 1.0 and K[0, 0] > 0
    assert np.linalg.det(R) == pytest.approx(1.0) and np.allclose(R @ R.T, np.eye(3), atol=1e-9)
    Q = K @ np.c_[R, -R @ C]
    s = np.sum(P * Q) / np.sum(Q * Q)  # P = s Q
    np.testing.assert_allclose(P, s * Q, atol=1e-9 * np.abs(P).max())
    if rows == "down":
        assert K[1, 1] > 0
    elif rows == "up":
        assert K[1, 1] < 0
    else:
        assert s > 0  # P's own sign kept: positive depth is R[2] . (X - C) > 0


def test_decomposition_refuses_what_it_cannot_split():
    from arcal.errors import ArcalValueError, DegenerateError
    from arcal.projection import decompose_projection_3x4

    with pytest.raises(DegenerateError, match="singular"):
        decompose_projection_3x4(np.zeros((3, 4)), rows="down")
    with pytest.raises(ArcalValueError, match="finite 3x4"):
        decompose_projection_3x4(np.full((3, 4), np.nan), rows="down")
    with pytest.raises(ArcalValueError, match="rows must be"):
        decompose_projection_3x4(np.eye(3, 4), rows="sideways")
