"""The per-frame GC update against VirtualScreen.gl_view / gl_projection on random inputs, scalar and
batch, float64 and float32."""

import math

import numpy as np
import pytest

from arcal.conventions import EYES
from arcal.display import Display, VirtualScreen
from arcal.conventions import euler
from arcal.errors import ArcalValueError
from arcal.eye import EyeModel, no_parallax_point
from arcal.gc_update import CHUNK_FRAMES, GCUpdater
from arcal.viewer import StereoViewer

RNG = np.random.default_rng(7)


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
    np.testing.assert_array_equal(V32, Vr.astype(np.float32))
    assert np.all(np.abs(P32 - Pr) <= np.abs(Pr) * 2.0 ** -24 + 1e-12)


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


def test_compiled_and_numpy_engines_agree_bit_for_bit_in_float32():
    """The default engine above COMPILED_MIN_FRAMES is the compiled kernel: the same float32 output
    as the numpy chunks, in two threads' spans."""
    from arcal.gc_update import COMPILED_MIN_FRAMES

    v, disp = _setup(4)
    up = GCUpdater(v, disp)
    g = RNG.uniform(-0.8, 0.8, (COMPILED_MIN_FRAMES + 77, 2, 2))
    a = up.update_batch(g, threads=2)  # auto: compiled
    b = up.update_batch(g, threads=2, engine="numpy")
    np.testing.assert_array_equal(a[0], b[0])
    np.testing.assert_array_equal(a[1], b[1])
    c = up.update_batch(g, dtype=np.float64, threads=2, engine="compiled")
    d = up.update_batch(g, dtype=np.float64, threads=1, engine="numpy")
    np.testing.assert_allclose(c[0], d[0], atol=1e-15, rtol=0)
    np.testing.assert_allclose(c[1], d[1], atol=2e-15, rtol=0)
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
