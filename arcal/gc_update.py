"""The per-frame gaze-contingent update: tracked gaze -> N(theta) -> view and projection matrices.

The matrices are those of :meth:`arcal.display.VirtualScreen.gl_view` / ``gl_projection`` at
:func:`arcal.eye.no_parallax_point`; this module only lays them out for a renderer:

- :meth:`GCUpdater.update_batch`: many frames, stored as ``dtype`` (default float32, what OpenGL
  takes) in ``(n, 2, 4, 4)`` arrays (frame, eye, row, column), or into arrays given as ``out``; by
  the compiled kernels of :mod:`arcal.gc_kernel` (one pass, no temporaries), or with
  ``engine="numpy"`` in cache-sized chunks of numpy. For a fixed screen every entry of both
  matrices is affine in the eye point (the view's translation is ``-M^T N``; Kooima's ``d/hw``,
  ``d/hh``, ``-fx/hw``, ``fy/hh`` are affine in N because d and the foot (fx, fy) are), so a frame
  is ``A + (N - C) B``, with A (32,) and B (3, 32) taken from those broadcasting methods at C and
  C + 1 cm steps (exact for an affine map up to rounding; tests hold the result to the methods at
  a few float64 ulps). Only the 7 entries of :data:`MOVING` change from frame to frame: the view's
  translation t, and four projection entries, each affine in one entry of t
  (:data:`PROJECTION_FROM`); the other 25 are copied from A.

  The gaze comes as angles (``gaze_rad``, ``[theta_h, theta_v]`` per eye) or as each eye's
  visual-axis direction (``gaze_dir``, :func:`arcal.conventions.gaze_direction`): ``N - C =
  R(-theta_v, -theta_h, 0) n0`` needs only the cosines and sines of the two angles, and a
  direction ``(sin th cos tv, -sin tv, -cos th cos tv)`` gives them with one square root and one
  division, as :mod:`arcal.eye`'s closed forms do from a fixated point. Evaluating cos and sin was
  most of the compiled kernel's time per frame; the direction form has no trigonometric function
  in its loop and runs near the memory's write bandwidth, so a tracker or predictor that has the
  gaze as a vector should hand it over as one;
- :meth:`GCUpdater.update`: one frame of both eyes in plain Python floats (a numpy call costs more
  than the whole frame's arithmetic), each matrix as 16 floats in OpenGL's column-major order,
  ready for ``glUniformMatrix4fv``. Its arithmetic is the same closed form written out; tests hold it
  to the broadcasting methods at 1e-12.

Conventions: :mod:`arcal.conventions`.
"""

from __future__ import annotations

import functools
import math

import numpy as np

from arcal.conventions import EYES, T_GL_CV, apply_gaze_rotation
from arcal.display import Display
from arcal.errors import ArcalValueError
from arcal.eye import no_parallax_point
from arcal.viewer import StereoViewer

__all__ = ["GCUpdater"]

#: Frames per chunk of the batch path: the chunk's temporaries and output stay in the L2 cache
#: (4096: 214 ns per frame of both eyes against 288 at 16384, one thread, 1e6 frames).
CHUNK_FRAMES = 4096

#: The entries that move with N, as positions in a frame's 32 (the view row-major 0-15, then the
#: projection 16-31): the view's translation (0, 3), (1, 3), (2, 3), and the projection's (0, 0),
#: (0, 2), (1, 1), (1, 2). The other 25 are the same in every frame.
MOVING = (3, 7, 11, 16, 18, 21, 22)

#: Each of the projection's moving entries is affine in one entry of the view's translation
#: ``t = (-ax . N, ay . N, nz . N)`` (the screen's axes): P00 = d / hw and P11 = d / hh in the
#: distance ``d = nz . c - t2`` to the screen's plane, P02 in the foot's x (``ax . N = -t0``), P12 in
#: its y (``ay . N = t1``). Pairs (position in the projection, row-major; index into t), so the
#: batch paths form these entries as ``alpha + beta t_m``: one multiply-add instead of a dot product.
PROJECTION_FROM = ((0, 2), (2, 0), (5, 2), (6, 1))
_TRANSLATION = list(MOVING[:3])
_P_POS, _P_FROM = [pos for pos, _ in PROJECTION_FROM], [m for _, m in PROJECTION_FROM]

#: Gaze directions with ``| |u|^2 - 1 | <=`` this are normalised by one Newton step,
#: ``1 / |u| ~ 1.5 - |u|^2 / 2``, whose error ``3/8 (|u|^2 - 1)^2`` is then below 2^-53 (half an
#: ulp of 1); longer or shorter ones by a square root.
NORMALISE_BY_NEWTON = 2.0 ** -26

#: The smallest ``u_x^2 + u_z^2`` of a gaze direction ``u`` accepted (the smallest normal float64):
#: ``1 / |(u_x, u_z)|`` stays finite.
MIN_HXZ2 = float(np.finfo(np.float64).tiny)

#: ``engine="auto"`` takes the compiled kernel from this many frames on: below, loading it (import
#: numba, the cached machine code: ~0.4 s once per process) costs more than numpy's ~0.2 us per frame.
COMPILED_MIN_FRAMES = 200_000


class GCUpdater:
    """Precomputes everything that does not change per frame (screens, centres, eye offsets)."""

    def __init__(self, viewer: StereoViewer, display: Display, *, znear_m: float = 0.05, zfar_m: float = 100.0):
        self.znear, self.zfar = float(znear_m), float(zfar_m)
        self._eyes = []
        for i, e in enumerate(EYES):
            scr = display.screen(e)
            M = scr.R_head_screen @ T_GL_CV  # GL camera axes: right, up, back
            half = np.array([scr.width_px, scr.height_px]) / 2.0
            self._eyes.append({
                "C": tuple(float(x) for x in viewer.centers_m[i]),
                "n0": tuple(float(x) for x in viewer.models[i].offset_straight_m(e)),
                "M": M, "Mt": [tuple(float(x) for x in M[:, k]) for k in range(3)],
                "c": tuple(float(x) for x in scr.center_m),
                "ax": tuple(float(x) for x in scr.R_head_screen[:, 0]),
                "ay": tuple(float(x) for x in scr.R_head_screen[:, 1]),
                "nz": tuple(float(x) for x in scr.R_head_screen[:, 2]),
                "pitch": float(scr.pitch_m),
                "hw": float(half[0] * scr.pitch_m), "hh": float(half[1] * scr.pitch_m),
                "screen": scr, "model": viewer.models[i],
            })
        n, f = self.znear, self.zfar
        self._A = -(f + n) / (f - n)
        self._B = -2 * f * n / (f - n)
        # the batch path's affine coefficients: matrices(N) = A + (N - C) @ B
        h = 0.01
        for e in self._eyes:
            C = np.asarray(e["C"])
            pts = C + np.vstack([np.zeros(3), h * np.eye(3)])
            F = np.concatenate([e["screen"].gl_view(pts).reshape(4, 16),
                                e["screen"].gl_projection(pts, znear_m=n, zfar_m=f).reshape(4, 16)], axis=1)
            e["A"] = F[0]
            B = (F[1:] - F[0]) / h
            # only 7 of the 32 entries move with N (MOVING); the others are the same in every frame
            # (their differences are exactly zero)
            moving = set(np.flatnonzero(np.any(B != 0.0, axis=0)).tolist())
            if not moving <= set(MOVING):  # never, by the algebra above: a guard on the screen methods' layout
                raise ArcalValueError(f"matrix entries {sorted(moving - set(MOVING))} move with the eye point; "
                                      f"the batch kernels expect only those of {MOVING}")
            e["Av"], e["Ap"] = F[0, :16].reshape(4, 4), F[0, 16:].reshape(4, 4)
            e["n0_arr"] = np.asarray(e["n0"])
            e["At"], e["Bt"] = F[0, _TRANSLATION], B[:, _TRANSLATION]  # the view's translation
            # the projection's moving entries as alpha + beta t_m: beta the least-squares ratio of the
            # coefficient rows (parallel in exact arithmetic), alpha matching them at C
            e["AL"], e["BE"] = np.empty(4), np.empty(4)
            for q, (pos, m) in enumerate(PROJECTION_FROM):
                bj, bm = B[:, 16 + pos], e["Bt"][:, m]
                beta = float(bj @ bm / (bm @ bm))
                if not np.abs(bj - beta * bm).max() <= 1e-9 * np.abs(bj).max():  # never, by the algebra above
                    raise ArcalValueError(f"projection entry {pos} is not affine in the view's translation entry {m}")
                e["BE"][q], e["AL"][q] = beta, F[0, 16 + pos] - beta * e["At"][m]
        # the compiled kernels': the matrices at C as a template in each output dtype, and the moving
        # entries' coefficients for both eyes
        A2 = np.array([e["A"] for e in self._eyes])
        self._kernel_n0 = np.array([e["n0_arr"] for e in self._eyes])
        self._kernel_T = {np.dtype(np.float32): A2.astype(np.float32), np.dtype(np.float64): A2}
        self._kernel_coef = tuple(np.ascontiguousarray(np.array([e[key] for e in self._eyes]))
                                  for key in ("At", "Bt", "AL", "BE"))

    # -- one frame, plain floats ------------------------------------------------------------------
    def _eye(self, k, th, tv):
        e = self._eyes[k]
        cv, sv, ch, sh = math.cos(tv), math.sin(tv), math.cos(th), math.sin(th)
        x, y, z = e["n0"]
        y1 = cv * y + sv * z
        z1 = -sv * y + cv * z
        C = e["C"]
        Nx, Ny, Nz = C[0] + ch * x - sh * z1, C[1] + y1, C[2] + sh * x + ch * z1
        (r0, r1, r2), (u0, u1, u2), (b0, b1, b2) = e["Mt"]
        view = (r0, u0, b0, 0.0, r1, u1, b1, 0.0, r2, u2, b2, 0.0,
                -(r0 * Nx + r1 * Ny + r2 * Nz), -(u0 * Nx + u1 * Ny + u2 * Nz), -(b0 * Nx + b1 * Ny + b2 * Nz), 1.0)
        c, ax, ay, nz = e["c"], e["ax"], e["ay"], e["nz"]
        wx, wy, wz = Nx - c[0], Ny - c[1], Nz - c[2]
        dist = -(wx * nz[0] + wy * nz[1] + wz * nz[2])
        fx = wx * ax[0] + wy * ax[1] + wz * ax[2]  # foot of the perpendicular, metres from the centre
        fy = wx * ay[0] + wy * ay[1] + wz * ay[2]
        s = self.znear / dist
        l, r = (-e["hw"] - fx) * s, (e["hw"] - fx) * s
        t, b = (e["hh"] + fy) * s, (-e["hh"] + fy) * s
        n2 = 2 * self.znear
        proj = (n2 / (r - l), 0.0, 0.0, 0.0, 0.0, n2 / (t - b), 0.0, 0.0,
                (r + l) / (r - l), (t + b) / (t - b), self._A, -1.0, 0.0, 0.0, self._B, 0.0)
        return view, proj

    def update(self, th_left, tv_left, th_right, tv_right):
        """One frame: ``(view_L, proj_L, view_R, proj_R)``, each 16 floats, column-major."""
        vl, pl = self._eye(0, th_left, tv_left)
        vr, pr = self._eye(1, th_right, tv_right)
        return vl, pl, vr, pr

    # -- many frames ------------------------------------------------------------------------------
    def update_batch(self, gaze_rad=None, *, gaze_dir=None, dtype=np.float32, out=None, threads: int = 2,
                     engine: str = "auto", eye_offsets_out=None, eye_reference_m=None):
        """Many frames: the gaze of both eyes -> views, projections (n, 2, 4, 4).

        The gaze, one of (exactly one is given):

        ``gaze_rad`` (n, 2, 2)
            ``[theta_h, theta_v]`` per eye, radians, finite and within (-pi, pi); the compiled
            kernel evaluates the cosine and sine of both angles of every eye.
        ``gaze_dir`` (n, 2, 3)
            each eye's visual-axis direction in the headset frame, ``(sin th cos tv, -sin tv,
            -cos th cos tv)`` for unit length (:func:`arcal.conventions.gaze_direction`; any other
            length is normalised, unit ones cost least; float64, other dtypes are converted): the
            cosines and sines follow with one square root and one division, and no trigonometric
            function is evaluated, so this is the fast form for 1e6 frames and more. Each must be finite,
            non-zero and point forward (z < 0: both gaze angles within 90 deg). A refused direction
            raises :class:`~arcal.errors.ArcalValueError` naming the first one's frame and eye; the
            output arrays may then be partly written.

        Computed in float64 and stored as ``dtype``; ``out=(views, projections)`` writes into given
        arrays (shape (n, 2, 4, 4)) instead, so a renderer can reuse its buffers. ``engine``:
        ``"compiled"`` (:mod:`arcal.gc_kernel`, one contiguous span of frames per thread),
        ``"numpy"`` (chunks of :data:`CHUNK_FRAMES`), or ``"auto"``: compiled from
        :data:`COMPILED_MIN_FRAMES` frames on. Both engines form the same float64 products and differ
        only in the order the 3-term sums of the moving entries are added (a few ulp of the
        entry's size; float32 output: at most one float32 ulp apart, almost always equal). Working
        memory beyond the outputs: none (compiled), a few chunks' temporaries (numpy), whatever n.
        Non-contiguous ``out`` arrays take the screen methods' own path.

        ``eye_offsets_out`` (n, 2, 3), with ``eye_reference_m`` (2, 3): also each frame's eye point
        N(theta) minus the reference, per eye (metres): the per-frame input of a display optics'
        warp mesh (:class:`arcal.optics.WarpMesh`), written by the same pass."""
        if engine not in ("auto", "compiled", "numpy"):
            raise ArcalValueError(f"unknown engine {engine!r} (auto, compiled or numpy)")
        if (gaze_rad is None) == (gaze_dir is None):
            raise ArcalValueError("give the gaze as exactly one of gaze_rad (angles) or gaze_dir (directions)")
        dirs = gaze_dir is not None
        if dirs:
            g = np.asarray(gaze_dir, float)
            if g.ndim != 3 or g.shape[1:] != (2, 3):
                raise ArcalValueError(f"gaze_dir must have shape (n, 2, 3), got {g.shape}")
        else:
            g = np.asarray(gaze_rad, float)
            if g.ndim != 3 or g.shape[1:] != (2, 2):
                raise ArcalValueError(f"gaze_rad must have shape (n, 2, 2), got {g.shape}")
            lo, hi = (float(g.min()), float(g.max())) if g.size else (0.0, 0.0)  # no temporaries: NaN propagates
            if not (math.isfinite(lo) and math.isfinite(hi)) or max(-lo, hi) >= math.pi:
                raise ArcalValueError("gaze angles must be finite and lie within (-pi, pi)")
            # directions are checked as they are read: by the kernel, or chunk by chunk
        n = g.shape[0]
        if out is None:
            Vs = np.empty((n, 2, 4, 4), dtype)
            Ps = np.empty((n, 2, 4, 4), dtype)
        else:
            Vs, Ps = out
            if Vs.shape != (n, 2, 4, 4) or Ps.shape != (n, 2, 4, 4):
                raise ArcalValueError(f"out arrays must have shape ({n}, 2, 4, 4)")
        # the compiled kernel takes native float32/float64 arrays it may write; anything else (float16,
        # longdouble, big-endian, read-only) goes through numpy, which converts or refuses cleanly
        contiguous = (Vs.flags.c_contiguous and Ps.flags.c_contiguous and Vs.dtype == Ps.dtype
                      and Vs.dtype in (np.dtype(np.float32), np.dtype(np.float64))
                      and Vs.flags.writeable and Ps.flags.writeable)
        if engine == "auto":
            engine = "compiled" if n >= COMPILED_MIN_FRAMES else "numpy"
        offs, off0 = np.zeros((0, 2, 3), Vs.dtype), np.zeros((2, 3))
        if eye_offsets_out is not None:
            if eye_reference_m is None:
                raise ArcalValueError("eye_offsets_out needs eye_reference_m (2, 3)")
            offs = eye_offsets_out
            if offs.shape != (n, 2, 3) or not offs.flags.c_contiguous or offs.dtype != Vs.dtype:
                raise ArcalValueError(f"eye_offsets_out must be a contiguous ({n}, 2, 3) array of the views' dtype")
            off0 = np.array([e["C"] for e in self._eyes]) - np.asarray(eye_reference_m, float).reshape(2, 3)
        if engine == "compiled" and contiguous and n:
            from arcal.gc_kernel import affine_gc_frames, direction_gc_frames

            kernel = direction_gc_frames if dirs else affine_gc_frames
            args = (np.ascontiguousarray(g), self._kernel_n0, self._kernel_T[Vs.dtype], *self._kernel_coef,
                    Vs.reshape(n, 2, 16), Ps.reshape(n, 2, 16))
            kernel = functools.partial(_with_offsets, kernel, offs, off0)
            nt = max(1, min(int(threads), n // 1024 or 1))
            bounds = [t * n // nt for t in range(nt + 1)]
            if nt == 1:
                stops = [kernel(*args, 0, n)]
            else:
                from concurrent.futures import ThreadPoolExecutor

                with ThreadPoolExecutor(nt) as ex:  # the kernel releases the GIL
                    stops = list(ex.map(lambda t: kernel(*args, bounds[t], bounds[t + 1]), range(nt)))
            if any(s != b for s, b in zip(stops, bounds[1:])):
                raise ArcalValueError(_refused_direction(g))
            return Vs, Ps
        if eye_offsets_out is not None:
            Vr, Pr = self.update_batch(g if not dirs else None, gaze_dir=g if dirs else None, dtype=dtype, out=(Vs, Ps),
                                       threads=threads, engine="numpy" if engine != "compiled" else engine)
            self.eye_offsets(Vr, np.asarray(eye_reference_m, float).reshape(2, 3), out=offs)
            return Vr, Pr
        bounds = list(range(0, n, CHUNK_FRAMES)) + [n]
        spans = list(zip(bounds[:-1], bounds[1:]))
        if threads > 1 and len(spans) > 1:
            from concurrent.futures import ThreadPoolExecutor

            # one contiguous run of chunks per thread (numpy releases the GIL in its loops; one task
            # per chunk would spend the gain on the pool's hand-offs)
            groups = [spans[t * len(spans) // threads:(t + 1) * len(spans) // threads] for t in range(threads)]

            def run(group):
                for a, b in group:
                    self._fill(g, Vs, Ps, a, b, dirs)

            with ThreadPoolExecutor(threads) as ex:
                list(ex.map(run, [grp for grp in groups if grp]))
        else:
            for a, b in spans:
                self._fill(g, Vs, Ps, a, b, dirs)
        return Vs, Ps

    def eye_offsets(self, views, reference_m, *, out=None) -> np.ndarray:
        """Each frame's eye point minus ``reference_m`` (2, 3) per eye, (n, 2, 3) metres, from the
        batch's views (n, 2, 4, 4): the per-frame input of a display optics' warp mesh
        (:class:`arcal.optics.WarpMesh`). A view's translation is ``-M^T E`` (M the screen's GL axes),
        so ``E = -M t``: nine multiply-adds per eye and frame, in the views' dtype (float32 views:
        float32 rounding of the ~0.05 m eye point, some 1e-9 m). ``out``: an (n, 2, 3) array to fill."""
        V = np.asarray(views)
        if V.ndim != 4 or V.shape[1:] != (2, 4, 4):
            raise ArcalValueError(f"views must have shape (n, 2, 4, 4), got {V.shape}")
        ref = np.asarray(reference_m, float).reshape(2, 3)
        res = np.empty((V.shape[0], 2, 3), V.dtype) if out is None else out
        for k, e in enumerate(self._eyes):
            t = np.ascontiguousarray(V[:, k, :3, 3].T)  # (3, n): one pass over the views
            E = (-e["M"].astype(V.dtype)) @ t  # (3, n)
            E -= ref[k].astype(V.dtype)[:, None]
            res[:, k] = E.T
        return res

    def _fill(self, g, Vs, Ps, a, b, dirs=False):
        if dirs:
            cs = _direction_cos_sin(g[a:b])
            if cs is None:
                raise ArcalValueError(_refused_direction(g))
        if not (Vs.flags.c_contiguous and Ps.flags.c_contiguous):
            if dirs:  # the reference path takes angles
                cv, sv, ch, sh = cs
                ga = np.stack([np.arctan2(sh, ch), np.arctan2(sv, cv)], -1)
                return self._fill_reference(ga, Vs[a:b], Ps[a:b], 0, b - a)
            return self._fill_reference(g, Vs, Ps, a, b)
        n = Vs.shape[0]
        Vf, Pf = Vs.reshape(n, 2, 16), Ps.reshape(n, 2, 16)
        for k, e in enumerate(self._eyes):
            if dirs:  # N - C (Eq. 2) from the cosines and sines, the kernels' arithmetic
                cv, sv, ch, sh = (c[:, k] for c in cs)
                x, y, z = e["n0"]
                y1 = cv * y + sv * z
                z1 = -sv * y + cv * z
                D = np.stack([ch * x - sh * z1, y1, sh * x + ch * z1], -1)
            else:
                D = apply_gaze_rotation(g[a:b, k, 0], g[a:b, k, 1], e["n0_arr"])  # N - C (Eq. 2)
            Vs[a:b, k] = e["Av"]  # the constant entries (and the moving ones at C) ...
            Ps[a:b, k] = e["Ap"]
            # ... then the moving entries, computed in float64 and rounded once
            t = e["At"] + D @ e["Bt"]
            Vf[a:b, k, _TRANSLATION] = t
            Pf[a:b, k, _P_POS] = e["AL"] + e["BE"] * t[:, _P_FROM]

    def _fill_reference(self, g, Vs, Ps, a, b):
        """The batch path through the screen methods themselves (the affine kernel's oracle); ``g``
        gaze angles."""
        for k, e in enumerate(self._eyes):
            scr = e["screen"]
            N = no_parallax_point(np.asarray(e["C"]), g[a:b, k, 0], g[a:b, k, 1], e["model"], EYES[k])
            scr.gl_view(N, out=Vs[a:b, k])
            scr.gl_projection(N, znear_m=self.znear, zfar_m=self.zfar, out=Ps[a:b, k])

    @staticmethod
    def as_matrix(col_major16) -> np.ndarray:
        """16 column-major floats -> a (4, 4) array."""
        return np.array(col_major16, float).reshape(4, 4).T


def _with_offsets(kernel, offs, off0, *args):
    """A compiled kernel's call with the eye-offset outputs appended."""
    return kernel(*args, offs, off0)


def _direction_ok(ux, uy, uz):
    """The directions the kernels accept, and ``|u|^2``: forward, ``u_x^2 + u_z^2`` at least
    :data:`MIN_HXZ2`, a finite length (NaN fails every comparison)."""
    with np.errstate(over="ignore", invalid="ignore"):
        h2 = ux * ux + uz * uz
        r2 = h2 + uy * uy
        return (uz < 0.0) & (h2 >= MIN_HXZ2) & (r2 < math.inf), h2, r2


def _direction_cos_sin(u):
    """``cos tv, sin tv, cos th, sin th`` (m, 2) each of gaze directions ``u`` (m, 2, 3), with the
    compiled kernel's arithmetic; ``None`` where one is refused."""
    ux, uy, uz = u[..., 0], u[..., 1], u[..., 2]
    ok, h2, r2 = _direction_ok(ux, uy, uz)
    if not ok.all():
        return None
    ir = np.where(np.abs(r2 - 1.0) <= NORMALISE_BY_NEWTON, 1.5 - 0.5 * r2, 1.0 / np.sqrt(r2))
    h = np.sqrt(h2)
    ih = 1.0 / h
    return h * ir, -uy * ir, -uz * ih, ux * ih


def _refused_direction(g) -> str:
    """The message for the first refused gaze direction of ``g`` (n, 2, 3)."""
    ok, _, r2 = _direction_ok(g[..., 0], g[..., 1], g[..., 2])
    i, k = (int(x) for x in np.argwhere(~ok)[0])
    u = g[i, k]
    where = f"gaze_dir frame {i}, {EYES[k]} eye, ({u[0]:.6g}, {u[1]:.6g}, {u[2]:.6g})"
    if not np.all(np.isfinite(u)):
        why = "is not finite"
    elif not np.any(u):
        why = "is zero: a direction needs a length"
    elif u[2] >= 0.0:
        why = "does not point forward: z must be negative (straight ahead is -z; both gaze angles within 90 deg)"
    elif not r2[i, k] < math.inf:
        why = "is too long: its squared length overflows"
    else:
        why = f"is too close to vertical or too short: x^2 + z^2 must be at least {MIN_HXZ2:.3g}"
    return f"{where} {why}"
