"""The per-frame GC update against VirtualScreen.gl_view / gl_projection on random inputs, scalar and
batch, float64 and float32, the gaze as angles and as visual-axis directions.

Tolerances between paths that compute differently come from the arithmetic: a moving entry is a
few float64 products and sums of ``N - C`` (the view's translation ``At + (d0 B0 + d1 B1 + d2 B2)``,
each projection entry ``alpha + beta t_m`` of it), each rounded once, so two ways of computing it
(the screen methods, numpy's matrix product, the compiled kernel's sums, cosines and sines from
angles or from a direction) differ by a few float64 ulps of the matrix's largest entry
(:func:`_tol`); float32 outputs are those values rounded once, so two of them are at most one
float32 ulp apart (:func:`_f32_close`), and each is within half a float32 ulp of the float64
reference plus that reference's own few ulps."""

import math
import zlib

import numpy as np
import pytest

from arcal.conventions import EYES
from arcal.display import Display, VirtualScreen
from arcal.conventions import euler
from arcal.errors import ArcalValueError
from arcal.eye import EyeModel, no_parallax_point
from arcal.gc_update import CHUNK_FRAMES, GCUpdater
from arcal.viewer import StereoViewer

RNG = None  # each test's own generator (the fixture below): its inputs do not depend on which tests ran before


@pytest.fixture(autouse=True)
def _rng(request):
    global RNG
    RNG = np.random.default_rng([7, zlib.crc32(request.node.name.encode())])
EPS = np.finfo(np.float64).eps


def _tol(ref, ulps):
    """``ulps`` float64 ulps of ``ref``'s largest entry (the measured spread is up to 3: 4 between
    two forms of the same sums, 8 against the screen methods, whose matrices add their own
    rounding and whose 1 cm finite differences give the affine coefficients)."""
    return ulps * EPS * float(np.abs(ref).max())


def _f32_close(a, b):
    """Two float32 roundings of float64 values a few float64 ulps apart: equal or one float32 ulp
    apart."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    assert np.all(np.abs(a - b) <= np.abs(b) * 2.0 ** -23), float(np.max(np.abs(a - b) / np.maximum(np.abs(b), 1e-300)))


def _f32_near_reference(x32, ref):
    """A float32 output against the float64 reference: half a float32 ulp of each entry plus the
    reference's own few float64 ulps."""
    assert np.all(np.abs(np.asarray(x32, float) - ref) <= np.abs(ref) * 2.0 ** -24 + _tol(ref, 8))


def _setup(seed):
    rng = np.random.default_rng(seed)
    left = EyeModel(nc_m=rng.uniform(5.5e-3, 7.5e-3), alpha_nasal_rad=math.radians(rng.uniform(0, 6)),
                    alpha_inferior_rad=math.radians(rng.uniform(0, 4)))
    right = EyeModel(nc_m=rng.uniform(5.5e-3, 7.5e-3))
    v = StereoViewer.from_ipd(rng.uniform(0.056, 0.072), left, right=right)
    screens = []
    for sx in (-1, 1):
        d = rng.uniform(0.5, 3.0)
        R = euler(*rng.uniform(-0.05, 0.05, 3)) @ np.diag([1.0, -1.0, -1.0])
        screens.append(VirtualScreen(np.array([sx * 0.032, 0.0, -d]) + rng.normal(0, 0.005, 3), R,
                                     int(rng.integers(800, 2000)), int(rng.integers(600, 1600)), rng.uniform(5e-4, 2e-3) * d))
    return v, Display(*screens)


def _reference(v, disp, g, znear=0.05, zfar=100.0):
    V = np.empty((len(g), 2, 4, 4))
    P = np.empty((len(g), 2, 4, 4))
    for k in range(len(g)):
        for i, e in enumerate(EYES):
            N = no_parallax_point(v.centers_m[i], g[k, i, 0], g[k, i, 1], v.models[i], e)
            V[k, i] = disp.screen(e).gl_view(N)
            P[k, i] = disp.screen(e).gl_projection(N, znear_m=znear, zfar_m=zfar)
    return V, P


ENGINES = ("numpy", "compiled")


@pytest.mark.parametrize("engine", ENGINES)
@pytest.mark.parametrize("seed", range(5))
def test_scalar_and_batch_equal_the_screen_methods(seed, engine):
    v, disp = _setup(seed)
    g = np.random.default_rng(seed).uniform(-0.7, 0.7, (200, 2, 2))
    up = GCUpdater(v, disp, znear_m=0.02, zfar_m=50.0)
    Vr, Pr = _reference(v, disp, g, 0.02, 50.0)
    V64, P64 = up.update_batch(g, dtype=np.float64, engine=engine)
    np.testing.assert_allclose(V64, Vr, atol=1e-15, rtol=0)
    np.testing.assert_allclose(P64, Pr, atol=1e-13, rtol=0)
    for k in range(0, len(g), 17):
        vl, pl, vr, pr = up.update(*g[k, 0], *g[k, 1])
        for i, (vm, pm) in enumerate(((vl, pl), (vr, pr))):
            np.testing.assert_allclose(GCUpdater.as_matrix(vm), Vr[k, i], atol=1e-14, rtol=0)
            np.testing.assert_allclose(GCUpdater.as_matrix(pm), Pr[k, i], atol=1e-12, rtol=0)
    # float32: the float64 matrices rounded once (half an ulp of each entry)
    V32, P32 = up.update_batch(g, engine=engine)
    assert V32.dtype == np.float32 and P32.dtype == np.float32
    _f32_near_reference(V32, Vr)
    _f32_near_reference(P32, Pr)
    np.testing.assert_array_equal(V32, V64.astype(np.float32))  # the same arithmetic, rounded once
    np.testing.assert_array_equal(P32, P64.astype(np.float32))


@pytest.mark.parametrize("engine", ENGINES)
def test_batch_spans_chunks_and_threads_and_fills_given_arrays(engine):
    v, disp = _setup(11)
    n = 2 * CHUNK_FRAMES + 123
    g = RNG.uniform(-0.5, 0.5, (n, 2, 2))
    up = GCUpdater(v, disp)
    one = up.update_batch(g, dtype=np.float64, threads=1, engine=engine)
    two = up.update_batch(g, dtype=np.float64, threads=2, engine=engine)
    np.testing.assert_array_equal(one[0], two[0])
    np.testing.assert_array_equal(one[1], two[1])
    idx = [0, CHUNK_FRAMES - 1, CHUNK_FRAMES, n - 1]
    Vr, Pr = _reference(v, disp, g[idx])
    np.testing.assert_allclose(one[0][idx], Vr, atol=1e-15)
    np.testing.assert_allclose(one[1][idx], Pr, atol=1e-13)
    out = (np.zeros((n, 2, 4, 4), np.float32), np.zeros((n, 2, 4, 4), np.float32))
    res = up.update_batch(g, out=out, engine=engine)
    assert res[0] is out[0] and res[1] is out[1]
    np.testing.assert_array_equal(out[0], one[0].astype(np.float32))


@pytest.mark.parametrize("engine", ENGINES)
def test_affine_kernel_equals_the_screen_methods_on_tilted_screens(engine):
    """The batch path's affine kernel (A + (N - C) B) against the screen methods through the
    reference path, on screens turned up to 10 deg and gaze up to 60 deg, and the reference path
    taken for output arrays that are not contiguous."""
    from scipy.spatial.transform import Rotation

    from arcal.display import Display, VirtualScreen

    rng = np.random.default_rng(5)
    scr = [VirtualScreen(np.array([sx * 0.03, 0.002, -0.9]), Rotation.from_rotvec(rng.normal(0, 0.08, 3)).as_matrix()
                         @ np.diag([1.0, -1.0, -1.0]), 1440, 1600, 6e-4) for sx in (-1, 1)]
    v, _ = _setup(7)
    up = GCUpdater(v, Display(*scr))
    g = rng.uniform(-1.05, 1.05, (5000, 2, 2))
    V, P = up.update_batch(g, dtype=np.float64, threads=1, engine=engine)
    Vr, Pr = np.empty_like(V), np.empty_like(P)
    up._fill_reference(g, Vr, Pr, 0, len(g))
    np.testing.assert_allclose(V, Vr, atol=1e-14, rtol=0)
    np.testing.assert_allclose(P, Pr, atol=1e-12, rtol=0)
    big = (np.zeros((5000, 2, 4, 8)), np.zeros((5000, 2, 4, 8)))
    Vn, Pn = up.update_batch(g, dtype=np.float64, out=(big[0][..., :4], big[1][..., :4]), engine=engine)
    np.testing.assert_array_equal(Vn, Vr)
    np.testing.assert_array_equal(Pn, Pr)


@pytest.mark.parametrize("form", ("angles", "directions"))
def test_compiled_and_numpy_engines_agree(form):
    """The default engine above COMPILED_MIN_FRAMES is the compiled kernel: the numpy chunks' output,
    in two threads' spans, to the order of the 3-term sums (float64: a few ulps; float32: at most
    one float32 ulp apart)."""
    from arcal.conventions import gaze_direction
    from arcal.gc_update import COMPILED_MIN_FRAMES

    v, disp = _setup(4)
    up = GCUpdater(v, disp)
    g = RNG.uniform(-0.8, 0.8, (COMPILED_MIN_FRAMES + 77, 2, 2))
    kw = {"gaze_rad": g} if form == "angles" else {"gaze_dir": gaze_direction(g[..., 0], g[..., 1])}
    a = up.update_batch(**kw, threads=2)  # auto: compiled
    b = up.update_batch(**kw, threads=2, engine="numpy")
    _f32_close(a[0], b[0])
    _f32_close(a[1], b[1])
    c = up.update_batch(**kw, dtype=np.float64, threads=2, engine="compiled")
    d = up.update_batch(**kw, dtype=np.float64, threads=1, engine="numpy")
    np.testing.assert_allclose(c[0], d[0], atol=_tol(d[0], 4), rtol=0)
    np.testing.assert_allclose(c[1], d[1], atol=_tol(d[1], 4), rtol=0)
    with pytest.raises(ArcalValueError, match="engine"):
        up.update_batch(g[:3], engine="gpu")


def test_bad_gaze_is_refused():
    v, disp = _setup(3)
    up = GCUpdater(v, disp)
    with pytest.raises(ArcalValueError, match=r"shape \(n, 2, 2\)"):
        up.update_batch(np.zeros((5, 2)))
    with pytest.raises(ArcalValueError, match="finite"):
        up.update_batch(np.full((3, 2, 2), np.nan))
    with pytest.raises(ArcalValueError, match="out arrays"):
        up.update_batch(np.zeros((3, 2, 2)), out=(np.zeros((2, 2, 4, 4)), np.zeros((2, 2, 4, 4))))


def test_outputs_the_compiled_kernel_cannot_take_go_through_numpy():
    from arcal.gc_update import COMPILED_MIN_FRAMES

    v, disp = _setup(2)
    up = GCUpdater(v, disp)
    g = RNG.uniform(-0.5, 0.5, (COMPILED_MIN_FRAMES, 2, 2))
    ref = up.update_batch(g, dtype=np.float64, engine="numpy")
    V16, _ = up.update_batch(g, dtype=np.float16)
    np.testing.assert_array_equal(V16, ref[0].astype(np.float16))
    big = (np.zeros(ref[0].shape, ">f8"), np.zeros(ref[1].shape, ">f8"))
    up.update_batch(g, out=big)
    np.testing.assert_array_equal(big[0], ref[0])
    np.testing.assert_array_equal(big[1], ref[1])


# -- the gaze as visual-axis directions (no trigonometry in the kernel) ----------------------------

def _directions(g, rng=None):
    """Unit visual-axis directions of gaze angles ``g`` (n, 2, 2); with ``rng``, each scaled by a
    random length from 1e-3 to 1e3, a third of them instead within 1e-9 of unit length (the
    kernel's Newton-step normalisation)."""
    from arcal.conventions import gaze_direction

    u = gaze_direction(g[..., 0], g[..., 1])
    if rng is None:
        return u
    s = np.exp(rng.uniform(-7.0, 7.0, g.shape[:2] + (1,)))
    near = rng.random(g.shape[:2]) < 1 / 3
    s[near, 0] = 1.0 + rng.uniform(-1e-9, 1e-9, int(near.sum()))
    return u * s


@pytest.mark.parametrize("engine", ENGINES)
@pytest.mark.parametrize("seed", range(4))
def test_directions_equal_the_angles_and_the_screen_methods(seed, engine):
    """Gaze directions (any length) give the angle form's matrices and the screen methods' at the
    same gaze, within a few float64 ulps (the cosines and sines come from the direction with one
    square root and one division instead of cos and sin); float32: within one float32 ulp of the
    angle form, half an ulp of the reference."""
    v, disp = _setup(seed)
    rng = np.random.default_rng(100 + seed)
    g = rng.uniform(-1.4, 1.4, (3000, 2, 2))  # up to 80 deg: directions cover |angles| < 90 deg
    up = GCUpdater(v, disp, znear_m=0.02, zfar_m=50.0)
    Vr, Pr = _reference(v, disp, g, 0.02, 50.0)
    Va, Pa = up.update_batch(g, dtype=np.float64, engine=engine)
    for u in (_directions(g), _directions(g, rng)):
        Vd, Pd = up.update_batch(gaze_dir=u, dtype=np.float64, engine=engine)
        np.testing.assert_allclose(Vd, Va, atol=_tol(Va, 4), rtol=0)
        np.testing.assert_allclose(Pd, Pa, atol=_tol(Pa, 4), rtol=0)
        np.testing.assert_allclose(Vd, Vr, atol=_tol(Vr, 8), rtol=0)
        np.testing.assert_allclose(Pd, Pr, atol=_tol(Pr, 8), rtol=0)
        V32, P32 = up.update_batch(gaze_dir=u, engine=engine)
        assert V32.dtype == np.float32 and P32.dtype == np.float32
        np.testing.assert_array_equal(V32, Vd.astype(np.float32))  # the same arithmetic, rounded once
        np.testing.assert_array_equal(P32, Pd.astype(np.float32))
        _f32_near_reference(V32, Vr)
        _f32_near_reference(P32, Pr)
        _f32_close(V32, Va.astype(np.float32))
        _f32_close(P32, Pa.astype(np.float32))


@pytest.mark.parametrize("engine", ENGINES)
def test_directions_span_chunks_threads_and_given_arrays(engine):
    """Threads and chunks do not change the direction path's numbers; given arrays are filled in
    place, and non-contiguous ones take the screen methods' path (angles from the directions)."""
    v, disp = _setup(12)
    n = 2 * CHUNK_FRAMES + 321
    g = RNG.uniform(-0.9, 0.9, (n, 2, 2))
    u = _directions(g, np.random.default_rng(3))
    up = GCUpdater(v, disp)
    one = up.update_batch(gaze_dir=u, dtype=np.float64, threads=1, engine=engine)
    two = up.update_batch(gaze_dir=u, dtype=np.float64, threads=2, engine=engine)
    np.testing.assert_array_equal(one[0], two[0])
    np.testing.assert_array_equal(one[1], two[1])
    out = (np.zeros((n, 2, 4, 4), np.float32), np.zeros((n, 2, 4, 4), np.float32))
    res = up.update_batch(gaze_dir=u, out=out, engine=engine)
    assert res[0] is out[0] and res[1] is out[1]
    np.testing.assert_array_equal(out[0], one[0].astype(np.float32))
    np.testing.assert_array_equal(out[1], one[1].astype(np.float32))
    big = (np.zeros((n, 2, 4, 8)), np.zeros((n, 2, 4, 8)))
    Vn, Pn = up.update_batch(gaze_dir=u, dtype=np.float64, out=(big[0][..., :4], big[1][..., :4]), engine=engine)
    Vr, Pr = _reference(v, disp, g[::97])
    np.testing.assert_allclose(Vn[::97], Vr, atol=_tol(Vr, 8), rtol=0)
    np.testing.assert_allclose(Pn[::97], Pr, atol=_tol(Pr, 8), rtol=0)


BAD_DIRECTIONS = [
    ((0.0, 0.0, 0.0), "is zero"),
    ((np.nan, 0.0, -1.0), "not finite"),
    ((0.1, np.inf, -1.0), "not finite"),
    ((0.0, 0.0, 1.0), "does not point forward"),  # backward
    ((0.3, -0.2, 0.9), "does not point forward"),
    ((1.0, 0.0, 0.0), "does not point forward"),  # sideways: theta_h = 90 deg
    ((0.0, 1.0, -0.0), "does not point forward"),  # straight up
    ((0.0, -1.0, -1e-170), "too close to vertical or too short"),
    ((1e-170, 1e-170, -1e-170), "too close to vertical or too short"),
    ((1e200, 0.0, -1e200), "too long"),
]


@pytest.mark.parametrize("engine", ENGINES)
@pytest.mark.parametrize("bad, why", BAD_DIRECTIONS)
def test_degenerate_directions_are_refused(bad, why, engine):
    """Zero, non-finite, backward or sideways, nearly vertical to underflow, and overflowing
    directions: one ArcalValueError naming the frame, the eye and why, from both engines and
    whichever thread met it (the first refused frame is named)."""
    from arcal.gc_update import COMPILED_MIN_FRAMES

    v, disp = _setup(1)
    up = GCUpdater(v, disp)
    n = COMPILED_MIN_FRAMES if engine == "compiled" else 3 * CHUNK_FRAMES
    u = _directions(RNG.uniform(-0.5, 0.5, (n, 2, 2)))
    first = n // 2 + 5  # in the second thread's span
    u[first, 1] = bad
    u[n - 3, 0] = (0.0, 0.0, 0.0)  # a later one, also refused
    with pytest.raises(ArcalValueError, match=rf"gaze_dir frame {first}, right eye.* {why}"):
        up.update_batch(gaze_dir=u, engine=engine, threads=2)
    with pytest.raises(ArcalValueError, match=rf"gaze_dir frame {first}, right eye"):
        up.update_batch(gaze_dir=u, engine=engine, threads=1, dtype=np.float64)


def test_gaze_forms_are_checked():
    v, disp = _setup(3)
    up = GCUpdater(v, disp)
    u = _directions(np.zeros((4, 2, 2)))
    with pytest.raises(ArcalValueError, match="exactly one"):
        up.update_batch()
    with pytest.raises(ArcalValueError, match="exactly one"):
        up.update_batch(np.zeros((4, 2, 2)), gaze_dir=u)
    with pytest.raises(ArcalValueError, match=r"gaze_dir must have shape \(n, 2, 3\)"):
        up.update_batch(gaze_dir=np.zeros((4, 2, 2)))
    with pytest.raises(ArcalValueError, match="out arrays"):
        up.update_batch(gaze_dir=u, out=(np.zeros((2, 2, 4, 4)), np.zeros((2, 2, 4, 4))))
    V, P = up.update_batch(gaze_dir=np.zeros((0, 2, 3)))
    assert V.shape == (0, 2, 4, 4) and P.shape == (0, 2, 4, 4)
    # straight ahead: the direction (0, 0, -1) is theta = 0
    a = up.update_batch(np.zeros((4, 2, 2)), dtype=np.float64)
    b = up.update_batch(gaze_dir=u, dtype=np.float64)
    np.testing.assert_array_equal(a[0], b[0])
    np.testing.assert_array_equal(a[1], b[1])
