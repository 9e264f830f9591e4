"""The geometry against oracles from outside arcal: scipy's rotations and solvers, OpenCV's
projection, Kooima's construction from the screen's corners."""

import math
import zlib

import cv2
import numpy as np
import pytest
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from arcal.conventions import EYES, euler
from arcal.display import VirtualScreen, pitch_from_diagonal_fov
from arcal.eye import EyeModel, no_parallax_point, solve_gaze
from arcal.viewer import StereoViewer

RNG = None  # each test's own generator (the fixture below): its inputs do not depend on which tests ran before
EPS = np.finfo(float).eps


@pytest.fixture(autouse=True)
def _rng(request):
    global RNG
    RNG = np.random.default_rng([20261214, zlib.crc32(request.node.name.encode())])


def test_euler_is_scipys_intrinsic_yxz():
    for x, y, z in RNG.uniform(-math.pi, math.pi, (50, 3)):
        ref = Rotation.from_euler("YXZ", [y, x, z]).as_matrix()  # intrinsic: Ry(y) Rx(x) Rz(z)
        np.testing.assert_allclose(euler(x, y, z), ref, atol=1e-14)


def _n_scipy(C, th, tv, model, eye):
    """Eq. 2 with scipy's rotations: N = C + R(-tv, -th, 0) R(-alpha) (0, 0, -nc)."""
    ax, ay, az = model.alpha_euler_rad(eye)
    R_alpha = Rotation.from_euler("YXZ", [-ay, -ax, -az])
    R_gaze = Rotation.from_euler("YXZ", [-th, -tv, 0.0])
    return C + (R_gaze * R_alpha).apply([0.0, 0.0, -model.nc_m])


def test_eq2_against_scipy_rotations():
    m = EyeModel(nc_m=6.1e-3, alpha_nasal_rad=math.radians(4.2), alpha_inferior_rad=math.radians(2.1))
    for eye in EYES:
        C = RNG.normal(0, 0.03, 3)
        for th, tv in RNG.uniform(-0.8, 0.8, (20, 2)):
            np.testing.assert_allclose(no_parallax_point(C, th, tv, m, eye), _n_scipy(C, th, tv, m, eye), atol=1e-16)


def test_closed_form_gaze_against_a_numerical_solve():
    """solve_gaze's closed form equals scipy's least-squares solution of 'the visual axis through
    N(theta) passes through P' (residual: the ray's miss distance, from scipy's rotations)."""
    for trial in range(30):
        m = EyeModel(nc_m=RNG.uniform(5.5e-3, 7.5e-3), alpha_nasal_rad=math.radians(RNG.uniform(0, 6)),
                     alpha_inferior_rad=math.radians(RNG.uniform(0, 4)))
        eye = EYES[trial % 2]
        C = np.array([(-1 if eye == "left" else 1) * 0.032, 0.0, 0.007]) + RNG.normal(0, 0.002, 3)
        P = np.array([RNG.uniform(-0.4, 0.4), RNG.uniform(-0.3, 0.3), -RNG.uniform(0.25, 3.0)])

        def miss(t):
            N = _n_scipy(C, t[0], t[1], m, eye)
            d = Rotation.from_euler("YXZ", [-t[0], -t[1], 0.0]).apply([0.0, 0.0, -1.0])
            w = P - N
            return w - (w @ d) * d  # the part of N -> P off the visual axis

        w0 = P - C
        sol = least_squares(miss, [math.atan2(w0[0], -w0[2]), math.atan2(-w0[1], math.hypot(w0[0], w0[2]))],
                            xtol=1e-15, ftol=1e-15, gtol=1e-15)
        th, tv, N = solve_gaze(C, P, m, eye)
        assert th == pytest.approx(sol.x[0], abs=1e-10) and tv == pytest.approx(sol.x[1], abs=1e-10)
        np.testing.assert_allclose(N, _n_scipy(C, *sol.x, m, eye), atol=1e-12)


def _screen(d=2.0, tilt=(0.03, -0.05, 0.02)):
    R = euler(*tilt) @ np.diag([1.0, -1.0, -1.0])
    return VirtualScreen(np.array([0.031, -0.004, -d]), R, 1280, 720,
                         pitch_from_diagonal_fov(1280, 720, math.radians(34), d))


def test_projection_3x4_against_opencv_project_points():
    scr = _screen()
    E = np.array([0.0305, 0.0004, -0.0002])
    K = scr.intrinsics(E)
    R = scr.R_head_screen.T
    rvec, _ = cv2.Rodrigues(R)
    X = np.column_stack([RNG.uniform(-0.5, 0.5, 200), RNG.uniform(-0.3, 0.3, 200), -RNG.uniform(0.3, 6, 200)])
    q_cv, _ = cv2.projectPoints(X, rvec, -R @ E, K, None)
    from arcal.projection import project

    np.testing.assert_allclose(project(scr.projection_3x4(E), X), q_cv.reshape(-1, 2), atol=1e-8)


def _kooima(scr, E, n, f):
    """Kooima 2008, 'Generalized Perspective Projection', from the screen's corners pa (lower left),
    pb (lower right), pc (upper left), written from the paper's construction."""
    w, h = scr.width_px * scr.pitch_m, scr.height_px * scr.pitch_m
    xs, ys = scr.R_head_screen[:, 0], scr.R_head_screen[:, 1]  # y_s points down the screen
    pa = scr.center_m - xs * w / 2 + ys * h / 2
    pb = scr.center_m + xs * w / 2 + ys * h / 2
    pc = scr.center_m - xs * w / 2 - ys * h / 2
    vr = (pb - pa) / np.linalg.norm(pb - pa)
    vu = (pc - pa) / np.linalg.norm(pc - pa)
    vn = np.cross(vr, vu)
    vn /= np.linalg.norm(vn)
    va, vb, vc = pa - E, pb - E, pc - E
    d = -(va @ vn)
    l, r = (vr @ va) * n / d, (vr @ vb) * n / d
    b, t = (vu @ va) * n / d, (vu @ vc) * n / d
    P = np.array([[2 * n / (r - l), 0, (r + l) / (r - l), 0], [0, 2 * n / (t - b), (t + b) / (t - b), 0],
                  [0, 0, -(f + n) / (f - n), -2 * f * n / (f - n)], [0, 0, -1, 0]])
    M = np.eye(4)
    M[:3, :3] = np.stack([vr, vu, vn])
    T = np.eye(4)
    T[:3, 3] = -E
    return P, M @ T


def test_gl_matrices_against_kooimas_construction():
    for d in (0.7, 2.0, 5.0):
        scr = _screen(d)
        for E in RNG.normal([0.031, 0, 0], 0.004, (10, 3)):
            P_ref, V_ref = _kooima(scr, E, 0.05, 100.0)
            np.testing.assert_allclose(scr.gl_projection(E, znear_m=0.05, zfar_m=100.0), P_ref, atol=1e-12)
            np.testing.assert_allclose(scr.gl_view(E), V_ref, atol=1e-14)


def test_screen_methods_broadcast_like_a_loop():
    scr = _screen()
    E = RNG.normal([0.031, 0, 0], 0.004, (4, 5, 3))
    for name in ("projection_3x4", "gl_view", "gl_projection", "intrinsics"):
        batch = getattr(scr, name)(E)
        loop = np.array([[getattr(scr, name)(e) for e in row] for row in E])
        # the same formulas, vectorised differently (SIMD lanes against scalar calls): each entry
        # within a few rounding steps of the matrix's largest (a dot product of 3 terms rounds 3 times)
        np.testing.assert_allclose(batch, loop, rtol=0, atol=8 * EPS * np.abs(loop).max(), err_msg=name)


def test_viewer_gaze_against_the_per_eye_closed_form():
    v = StereoViewer.from_ipd(0.061, EyeModel(nc_m=6.5e-3))
    P = RNG.uniform([-0.3, -0.2, -2.0], [0.3, 0.2, -0.3], (7, 3))
    g, N = v.gaze(P)
    for i, e in enumerate(EYES):
        for k in range(len(P)):
            th, tv, n = solve_gaze(v.centers_m[i], P[k], v.models[i], e)
            # batch against one point: the same closed form, vectorised differently (a few ulp)
            np.testing.assert_allclose(g[k, i], [th, tv], rtol=0, atol=16 * EPS)
            np.testing.assert_allclose(N[k, i], n, rtol=0, atol=16 * EPS * np.abs(n).max())


def test_trig_free_paths_equal_the_closed_form():
    """no_parallax_for_fixation and horizontal_gaze_rad (no trigonometric call) against solve_gaze."""
    from arcal.eye import horizontal_gaze_rad, no_parallax_for_fixation

    m = EyeModel(nc_m=6.4e-3, alpha_nasal_rad=math.radians(4.5), alpha_inferior_rad=math.radians(2.5))
    P = RNG.uniform([-0.8, -0.4, -3.0], [0.8, 0.4, -0.25], (200, 3))
    for eye, C in (("left", [-0.031, 0.0, 0.007]), ("right", [0.031, 0.0, 0.007])):
        th, _, N = solve_gaze(np.array(C), P, m, eye)
        np.testing.assert_allclose(horizontal_gaze_rad(np.array(C), P, m, eye), th, atol=1e-14)
        np.testing.assert_allclose(no_parallax_for_fixation(np.array(C), P, m, eye), N, atol=1e-15)
