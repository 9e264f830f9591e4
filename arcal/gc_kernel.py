"""The compiled kernels of the batch gaze-contingent update (numba): one pass over the frames.

Per frame and eye a kernel forms ``N - C = R(-theta_v, -theta_h, 0) n0``
(:func:`arcal.conventions.apply_gaze_rotation`, Eq. 2 of the paper) from the cosines and sines of
the two gaze angles, then the entries of both matrices that move with N
(:data:`arcal.gc_update.MOVING`, :mod:`arcal.gc_update` explains why each is affine in N): the
view's translation ``t = At + (N - C) Bt`` (three 3-term dot products), and the projection's P00,
P02, P11, P12, each affine in one entry of ``t`` (one multiply and one add each,
:data:`arcal.gc_update.PROJECTION_FROM`), in float64 and rounded once into the output's dtype. The
other 25 entries are the same in every frame: they are copied from a template already in the
output's dtype, eight at a time, all eight loaded before any is stored, so that the compiler
(which cannot tell that the template and the output do not overlap) moves them as vectors.

Two inputs:

- :func:`direction_gc_frames`, the gaze as visual-axis directions ``u`` (n, 2, 3): no
  trigonometric function in the loop. With ``u = (sin th cos tv, -sin tv, -cos th cos tv)``
  (:func:`arcal.conventions.gaze_direction`) of unit length and ``h = |(u_x, u_z)|``,
  ``cos tv = h``, ``sin tv = -u_y``, ``cos th = -u_z / h``, ``sin th = u_x / h``: one square root
  and one division per eye. A direction of another length is normalised: within 2^-26 of unit
  length by one Newton step on ``1 / |u|`` (exact to rounding there), otherwise by a second square
  root. Evaluating cos and sin was most of the angle kernel's time; without it the loop runs close
  to the memory's write bandwidth. The kernel checks each direction as it reads it and stops at the
  first it refuses (not finite, zero, or not pointing forward: ``u_z < 0``, i.e. both gaze angles
  within 90 deg, the range in which a direction gives the angles uniquely), returning that
  frame's index.
- :func:`affine_gc_frames`, the gaze as angles ``[theta_h, theta_v]`` (n, 2, 2): the same loop
  with ``cos`` and ``sin`` of both angles per eye (the caller checks the angles beforehand).

``nogil``: a run releases the GIL, so :meth:`arcal.gc_update.GCUpdater.update_batch` splits the
frames into one contiguous span per Python thread (numba's own parallel layers are not safe to call
from several threads at once). ``cache``: compiled once per machine (``__pycache__``), 0.2 s to load.
``fastmath=False``: no contraction into fused multiply-adds, so the numpy path forms the same float64
products (its matrix product may add them in another order).
"""
from __future__ import annotations

import math

import numba
import numpy as np

from arcal.gc_update import MIN_HXZ2, NORMALISE_BY_NEWTON

__all__ = ["affine_gc_frames", "direction_gc_frames"]


@numba.njit(nogil=True, cache=True, fastmath=False, boundscheck=False, inline="always")
def _copy8(dst, i, k, j, src, s):  # pragma: no cover - compiled
    """``dst[i, k, j:j + 8] = src[k, s:s + 8]``, all eight loaded before any is stored: the compiler
    need not rule out that the two overlap, and moves them as one vector."""
    a0 = src[k, s]
    a1 = src[k, s + 1]
    a2 = src[k, s + 2]
    a3 = src[k, s + 3]
    a4 = src[k, s + 4]
    a5 = src[k, s + 5]
    a6 = src[k, s + 6]
    a7 = src[k, s + 7]
    dst[i, k, j] = a0
    dst[i, k, j + 1] = a1
    dst[i, k, j + 2] = a2
    dst[i, k, j + 3] = a3
    dst[i, k, j + 4] = a4
    dst[i, k, j + 5] = a5
    dst[i, k, j + 6] = a6
    dst[i, k, j + 7] = a7


@numba.njit(nogil=True, cache=True, fastmath=False, boundscheck=False, inline="always")
def _store_eye(views, projections, i, k, d0, d1, d2, T, At, Bt, AL, BE):  # pragma: no cover - compiled
    """Frame ``i``, eye ``k`` for ``N - C = (d0, d1, d2)``: the template ``T[k]`` (32 entries in the
    output's dtype), then the view's translation ``t = At + (d0, d1, d2) Bt`` and the projection's
    four moving entries ``AL + BE t_m`` (:data:`arcal.gc_update.PROJECTION_FROM`), in float64, each
    rounded once."""
    _copy8(views, i, k, 0, T, 0)
    _copy8(views, i, k, 8, T, 8)
    _copy8(projections, i, k, 0, T, 16)
    _copy8(projections, i, k, 8, T, 24)
    t0 = At[k, 0] + (d0 * Bt[k, 0, 0] + d1 * Bt[k, 1, 0] + d2 * Bt[k, 2, 0])
    t1 = At[k, 1] + (d0 * Bt[k, 0, 1] + d1 * Bt[k, 1, 1] + d2 * Bt[k, 2, 1])
    t2 = At[k, 2] + (d0 * Bt[k, 0, 2] + d1 * Bt[k, 1, 2] + d2 * Bt[k, 2, 2])
    views[i, k, 3] = t0
    views[i, k, 7] = t1
    views[i, k, 11] = t2
    projections[i, k, 0] = AL[k, 0] + BE[k, 0] * t2
    projections[i, k, 2] = AL[k, 1] + BE[k, 1] * t0
    projections[i, k, 5] = AL[k, 2] + BE[k, 2] * t2
    projections[i, k, 6] = AL[k, 3] + BE[k, 3] * t1


@numba.njit(nogil=True, cache=True, fastmath=False, boundscheck=False, inline="always")
def _store_gaze(views, projections, i, k, cv, sv, ch, sh, n0_m, T, At, Bt, AL, BE, offs, off0):  # pragma: no cover - compiled
    """Frame ``i``, eye ``k`` from the cosines and sines of its gaze angles: ``N - C =
    Ry(-theta_h) Rx(-theta_v) n0`` (Eq. 2), then both matrices (:func:`_store_eye`) and, where
    ``offs`` has frames, the eye offset ``N - C + off0[k]`` (a display optics' warp input)."""
    x = n0_m[k, 0]
    y = n0_m[k, 1]
    z = n0_m[k, 2]
    y1 = cv * y + sv * z  # Rx(-tv)
    z1 = -sv * y + cv * z
    d0 = ch * x - sh * z1  # Ry(-th)
    d2 = sh * x + ch * z1
    _store_eye(views, projections, i, k, d0, y1, d2, T, At, Bt, AL, BE)
    if offs.shape[0] > 0:
        offs[i, k, 0] = d0 + off0[k, 0]
        offs[i, k, 1] = y1 + off0[k, 1]
        offs[i, k, 2] = d2 + off0[k, 2]


@numba.njit(nogil=True, cache=True, fastmath=False, boundscheck=False)
def direction_gc_frames(gaze_dir, n0_m, T, At, Bt, AL, BE, views, projections, start, stop, offs, off0):  # pragma: no cover - compiled
    """Fill frames ``start:stop`` of ``views`` and ``projections`` (n, 2, 16), row-major 4 x 4 per
    eye, from visual-axis directions ``gaze_dir`` (n, 2, 3), any length. ``n0_m`` (2, 3) each
    eye's straight-ahead ``N - C``; ``T`` (2, 32) the matrices at C in the output's dtype (view
    0-15, projection 16-31); ``At`` (2, 3), ``Bt`` (2, 3, 3) the view's translation at C and its
    change per metre of N; ``AL``, ``BE`` (2, 4) the projection's moving entries as
    ``AL + BE t_m`` (:data:`arcal.gc_update.PROJECTION_FROM`); ``offs`` (n, 2, 3) or (0, 2, 3): each
    frame's eye offset ``N - C + off0`` where it has frames. Returns ``stop``, or the index of the
    first frame with a direction it refuses (frames before it are written, that one perhaps in
    part, later ones not)."""
    for i in range(np.uint64(start), np.uint64(stop)):  # unsigned: no negative-index wraparound checks
        for k in range(2):
            ux = gaze_dir[i, k, 0]
            uy = gaze_dir[i, k, 1]
            uz = gaze_dir[i, k, 2]
            h2 = ux * ux + uz * uz
            r2 = h2 + uy * uy
            # forward (NaN fails every comparison), (x, z) long enough for a finite 1 / h, finite length
            if not (uz < 0.0 and h2 >= MIN_HXZ2 and r2 < math.inf):
                return np.int64(i)
            if abs(r2 - 1.0) <= NORMALISE_BY_NEWTON:
                ir = 1.5 - 0.5 * r2  # 1 / |u|, one Newton step from 1
            else:
                ir = 1.0 / math.sqrt(r2)
            h = math.sqrt(h2)
            ih = 1.0 / h
            cv = h * ir
            sv = -uy * ir
            ch = -uz * ih
            sh = ux * ih
            _store_gaze(views, projections, i, k, cv, sv, ch, sh, n0_m, T, At, Bt, AL, BE, offs, off0)
    return np.int64(stop)


@numba.njit(nogil=True, cache=True, fastmath=False, boundscheck=False)
def affine_gc_frames(gaze_rad, n0_m, T, At, Bt, AL, BE, views, projections, start, stop, offs, off0):  # pragma: no cover - compiled
    """:func:`direction_gc_frames` for gaze angles ``gaze_rad`` (n, 2, 2) ``[theta_h, theta_v]``
    per eye, checked by the caller: ``cos`` and ``sin`` of both per eye. Returns ``stop``."""
    for i in range(np.uint64(start), np.uint64(stop)):
        for k in range(2):
            th = gaze_rad[i, k, 0]
            tv = gaze_rad[i, k, 1]
            cv = math.cos(tv)
            sv = math.sin(tv)
            ch = math.cos(th)
            sh = math.sin(th)
            _store_gaze(views, projections, i, k, cv, sv, ch, sh, n0_m, T, At, Bt, AL, BE, offs, off0)
    return np.int64(stop)
