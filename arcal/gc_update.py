"""The per-frame gaze-contingent update: tracked gaze -> N(theta) -> view and projection matrices.

The matrices are those of :meth:`arcal.display.VirtualScreen.gl_view` / ``gl_projection`` at
:func:`arcal.eye.no_parallax_point`; this module only lays them out for a renderer:

- :meth:`GCUpdater.update_batch`: many frames, stored as ``dtype`` (default float32, what OpenGL
  takes) in ``(n, 2, 4, 4)`` arrays (frame, eye, row, column), or into arrays given as ``out``; by
  the compiled kernel of :mod:`arcal.gc_kernel` (one pass, no temporaries), or with
  ``engine="numpy"`` in cache-sized chunks of numpy. For a fixed screen every entry of both matrices is affine in the eye point
  (the view's translation is ``-M^T N``; Kooima's ``d/hw``, ``d/hh``, ``-fx/hw``, ``fy/hh`` are
  affine in N because d and the foot (fx, fy) are), so a frame is ``A + (N - C) B``: one small
  matrix product per chunk, with A (32,) and B (3, 32) taken from those broadcasting methods at C
  and C + 1 cm steps (exact for an affine map up to rounding; tests hold the result to the
  methods at 1e-12);
- :meth:`GCUpdater.update`: one frame of both eyes in plain Python floats (a numpy call costs more
  than the whole frame's arithmetic), each matrix as 16 floats in OpenGL's column-major order,
  ready for ``glUniformMatrix4fv``. Its arithmetic is the same closed form written out; tests hold it
  to the broadcasting methods at 1e-12.

Conventions: :mod:`arcal.conventions`.
"""

from __future__ import annotations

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
            # only 7 of the 32 entries move with N (the view's translation, P00, P11, P02, P12);
            # the others are the same in every frame (their differences are exactly zero)
            e["idx_v"] = np.flatnonzero(np.any(B[:, :16] != 0.0, axis=0))
            e["idx_p"] = np.flatnonzero(np.any(B[:, 16:] != 0.0, axis=0))
            e["Bv"], e["Bp"] = B[:, e["idx_v"]], B[:, 16 + e["idx_p"]]
            e["Av"], e["Ap"] = F[0, :16].reshape(4, 4), F[0, 16:].reshape(4, 4)
            e["n0_arr"] = np.asarray(e["n0"])
            e["B"] = B  # the compiled kernel's: all 32 entries (exactly zero where one does not move)
        self._kernel_consts = (np.array([e["n0_arr"] for e in self._eyes]), np.array([e["A"] for e in self._eyes]),
                               np.array([e["B"] for e in self._eyes]))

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

    # -- many frames, numpy -------------------------------------------------------------------------
    def update_batch(self, gaze_rad, *, dtype=np.float32, out=None, threads: int = 2, engine: str = "auto"):
        """``gaze_rad`` (n, 2, 2) ``[theta_h, theta_v]`` per eye -> views, projections (n, 2, 4, 4).

        Computed in float64 and stored as ``dtype``; ``out=(views, projections)`` writes into given
        arrays (shape (n, 2, 4, 4)) instead, so a renderer can reuse its buffers. ``engine``:
        ``"compiled"`` (:mod:`arcal.gc_kernel`, one contiguous span of frames per thread),
        ``"numpy"`` (chunks of :data:`CHUNK_FRAMES`), or ``"auto"``: compiled from
        :data:`COMPILED_MIN_FRAMES` frames on. The same numbers (float32: bit for bit; float64:
        within 1e-15, the order of a dot product's rounding). Working memory beyond the outputs:
        none (compiled), a few chunks' temporaries (numpy), whatever n. Non-contiguous ``out``
        arrays take the screen methods' own path."""
        if engine not in ("auto", "compiled", "numpy"):
            raise ArcalValueError(f"unknown engine {engine!r} (auto, compiled or numpy)")
        g = np.asarray(gaze_rad, float)
        if g.ndim != 3 or g.shape[1:] != (2, 2):
            raise ArcalValueError(f"gaze_rad must have shape (n, 2, 2), got {g.shape}")
        n = g.shape[0]
        lo, hi = (float(g.min()), float(g.max())) if g.size else (0.0, 0.0)  # no temporaries: NaN propagates
        if not (math.isfinite(lo) and math.isfinite(hi)) or max(-lo, hi) >= math.pi:
            raise ArcalValueError("gaze angles must be finite and lie within (-pi, pi)")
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
        if engine == "compiled" and contiguous and n:
            from arcal.gc_kernel import affine_gc_frames

            g = np.ascontiguousarray(g)
            n0, A, B = self._kernel_consts
            Vf, Pf = Vs.reshape(n, 2, 16), Ps.reshape(n, 2, 16)
            nt = max(1, min(int(threads), n // 1024 or 1))
            bounds = [t * n // nt for t in range(nt + 1)]
            if nt == 1:
                affine_gc_frames(g, n0, A, B, Vf, Pf, 0, n)
            else:
                from concurrent.futures import ThreadPoolExecutor

                with ThreadPoolExecutor(nt) as ex:  # the kernel releases the GIL
                    list(ex.map(lambda t: affine_gc_frames(g, n0, A, B, Vf, Pf, bounds[t], bounds[t + 1]), range(nt)))
            return Vs, Ps
        bounds = list(range(0, n, CHUNK_FRAMES)) + [n]
        spans = list(zip(bounds[:-1], bounds[1:]))
        if threads > 1 and len(spans) > 1:
            from concurrent.futures import ThreadPoolExecutor

            # one contiguous run of chunks per thread (numpy releases the GIL in its loops; one task
            # per chunk would spend the gain on the pool's hand-offs)
            groups = [spans[t * len(spans) // threads:(t + 1) * len(spans) // threads] for t in range(threads)]

            def run(group):
                for a, b in group:
                    self._fill(g, Vs, Ps, a, b)

            with ThreadPoolExecutor(threads) as ex:
                list(ex.map(run, [grp for grp in groups if grp]))
        else:
            for a, b in spans:
                self._fill(g, Vs, Ps, a, b)
        return Vs, Ps

    def _fill(self, g, Vs, Ps, a, b):
        if not (Vs.flags.c_contiguous and Ps.flags.c_contiguous):
            return self._fill_reference(g, Vs, Ps, a, b)
        n = Vs.shape[0]
        Vf, Pf = Vs.reshape(n, 2, 16), Ps.reshape(n, 2, 16)
        for k, e in enumerate(self._eyes):
            D = apply_gaze_rotation(g[a:b, k, 0], g[a:b, k, 1], e["n0_arr"])  # N - C (Eq. 2)
            Vs[a:b, k] = e["Av"]  # the constant entries (and the moving ones at C) ...
            Ps[a:b, k] = e["Ap"]
            iv, ip = e["idx_v"], e["idx_p"]
            # ... then the moving entries, computed in float64 and rounded once
            Vf[a:b, k, iv] = e["A"][iv] + D @ e["Bv"]
            Pf[a:b, k, ip] = e["A"][16 + ip] + D @ e["Bp"]

    def _fill_reference(self, g, Vs, Ps, a, b):
        """The batch path through the screen methods themselves (the affine kernel's oracle)."""
        for k, e in enumerate(self._eyes):
            scr = e["screen"]
            N = no_parallax_point(np.asarray(e["C"]), g[a:b, k, 0], g[a:b, k, 1], e["model"], EYES[k])
            scr.gl_view(N, out=Vs[a:b, k])
            scr.gl_projection(N, znear_m=self.znear, zfar_m=self.zfar, out=Ps[a:b, k])

    @staticmethod
    def as_matrix(col_major16) -> np.ndarray:
        """16 column-major floats -> a (4, 4) array."""
        return np.array(col_major16, float).reshape(4, 4).T
