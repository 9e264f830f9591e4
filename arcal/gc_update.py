"""The per-frame gaze-contingent update: tracked gaze -> N(theta) -> view and projection matrices.

This is the renderer's hot path, so it has two implementations of the same arithmetic:

- :meth:`GCUpdater.update`: one frame of both eyes in plain Python floats (no numpy call
  overhead), returning each matrix as 16 floats in OpenGL's column-major order, ready for
  ``glUniformMatrix4fv``;
- :meth:`GCUpdater.update_batch`: many frames at once with numpy, ``(n, 2, 4, 4)`` arrays.

Both equal :meth:`arcal.display.VirtualScreen.gl_view` / ``gl_projection`` at
:func:`arcal.eye.no_parallax_point` (tests and ``arcal bench`` measure the difference). Conventions:
:mod:`arcal.conventions`.
"""

from __future__ import annotations

import math

import numpy as np

from arcal.conventions import EYES
from arcal.display import Display
from arcal.viewer import StereoViewer

__all__ = ["GCUpdater"]


class GCUpdater:
    """Precomputes everything that does not change per frame (screens, centres, eye offsets)."""

    def __init__(self, viewer: StereoViewer, display: Display, *, znear_m: float = 0.05, zfar_m: float = 100.0):
        self.znear, self.zfar = float(znear_m), float(zfar_m)
        self._eyes = []
        for i, e in enumerate(EYES):
            scr = display.screen(e)
            M = scr.R_head_screen * np.array([1.0, -1.0, -1.0])  # GL camera axes: right, up, back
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
                "screen": scr,
            })
        n, f = self.znear, self.zfar
        self._A = -(f + n) / (f - n)
        self._B = -2 * f * n / (f - n)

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
    def update_batch(self, gaze_rad, *, dtype=np.float32, threads: int = 2):
        """``gaze_rad`` (n, 2, 2) ``[theta_h, theta_v]`` per eye -> views, projections (n, 2, 4, 4).

        Computed in float64, stored as ``dtype`` (default float32, what OpenGL takes). The arrays
        are frame-last in memory (the returned (n, 2, 4, 4) arrays are views of (2, 4, 4, n) ones),
        so every entry is written in one contiguous pass. Sines come from cosines
        (``sin x = sign(x) sqrt(1 - cos^2 x)`` for |x| < pi) and the projection simplifies to
        ``P00 = d / hw``, ``P11 = d / hh``, ``P02 = -fx / hw``, ``P12 = fy / hh`` (d the eye's
        distance to the screen, (fx, fy) the foot of its perpendicular from the screen centre,
        hw, hh the screen's half sizes, all metres)."""
        g = np.asarray(gaze_rad, float)
        n = g.shape[0]
        if np.abs(g).max(initial=0.0) >= math.pi:
            from arcal.errors import ArcalValueError

            raise ArcalValueError("gaze angles must lie within (-pi, pi)")
        Vs = np.zeros((2, 4, 4, n), dtype)
        Ps = np.zeros((2, 4, 4, n), dtype)
        if threads > 1 and n >= 20000:
            from concurrent.futures import ThreadPoolExecutor

            bounds = np.linspace(0, n, threads + 1).astype(int)
            with ThreadPoolExecutor(threads) as ex:  # numpy releases the GIL in its loops
                list(ex.map(lambda ab: self._fill(g[ab[0]:ab[1]], Vs[..., ab[0]:ab[1]], Ps[..., ab[0]:ab[1]]),
                            zip(bounds[:-1], bounds[1:])))
        else:
            self._fill(g, Vs, Ps)
        return np.moveaxis(Vs, -1, 0), np.moveaxis(Ps, -1, 0)

    def _fill(self, g, Vs, Ps):
        for k, e in enumerate(self._eyes):
            th = g[:, k, 0]
            tv = g[:, k, 1]
            cv, ch = np.cos(tv), np.cos(th)
            sv = np.copysign(np.sqrt(np.maximum(1.0 - cv * cv, 0.0)), tv)
            sh = np.copysign(np.sqrt(np.maximum(1.0 - ch * ch, 0.0)), th)
            x, y, z = e["n0"]
            z1 = cv * z - sv * y
            Nx = ch * x - sh * z1 + e["C"][0]
            Ny = cv * y + sv * z + e["C"][1]
            Nz = sh * x + ch * z1 + e["C"][2]
            V = Vs[k]
            Mt = e["M"].T
            for i in range(3):
                for j in range(3):
                    V[i, j] = Mt[i, j]
                a0, a1, a2 = e["Mt"][i]
                V[i, 3] = -(a0 * Nx + a1 * Ny + a2 * Nz)
            V[3, 3] = 1.0
            c, ax, ay, nz = e["c"], e["ax"], e["ay"], e["nz"]
            wx, wy, wz = Nx - c[0], Ny - c[1], Nz - c[2]
            dist = -(wx * nz[0] + wy * nz[1] + wz * nz[2])
            P = Ps[k]
            P[0, 0] = dist * (1.0 / e["hw"])
            P[1, 1] = dist * (1.0 / e["hh"])
            P[0, 2] = (wx * ax[0] + wy * ax[1] + wz * ax[2]) * (-1.0 / e["hw"])
            P[1, 2] = (wx * ay[0] + wy * ay[1] + wz * ay[2]) * (1.0 / e["hh"])
            P[2, 2] = self._A
            P[2, 3] = self._B
            P[3, 2] = -1.0

    @staticmethod
    def as_matrix(col_major16) -> np.ndarray:
        """16 column-major floats -> a (4, 4) array."""
        return np.array(col_major16, float).reshape(4, 4).T
