"""The compiled kernel of the batch gaze-contingent update (numba): one pass over the frames.

Per frame and eye it computes ``N - C = R(-theta_v, -theta_h, 0) n0`` (:func:`arcal.conventions.apply_gaze_rotation`,
Eq. 2 of the paper) and writes both matrices as ``A + (N - C) B`` (:mod:`arcal.gc_update` explains
why every entry is affine in N), in float64 and rounded once into the output's dtype: the same
arithmetic, in the same order, as the numpy path, whose output it reproduces bit for bit (tests).
Written once, with no temporaries: 1e7 frames of both eyes in about 0.33 s on two threads here,
the memory's write bandwidth (2.56 GB of float32) against ~2 s for the chunked numpy path.

``nogil``: a run releases the GIL, so :meth:`arcal.gc_update.GCUpdater.update_batch` splits the
frames into one contiguous span per Python thread (numba's own parallel layers are not safe to call
from several threads at once). ``cache``: compiled once per machine (``__pycache__``), 0.2 s to load.
"""

from __future__ import annotations

import math

import numba
import numpy as np

__all__ = ["affine_gc_frames"]


@numba.njit(nogil=True, cache=True, fastmath=False, boundscheck=False)
def affine_gc_frames(gaze_rad, n0_m, A, B, views, projections, start, stop):  # pragma: no cover - compiled
    """Fill frames ``start:stop`` of ``views`` and ``projections`` (n, 2, 16), row-major 4 x 4 per
    eye. ``gaze_rad`` (n, 2, 2) ``[theta_h, theta_v]`` per eye; ``n0_m`` (2, 3) each eye's
    straight-ahead ``N - C``; ``A`` (2, 32) both matrices at C, ``B`` (2, 3, 32) their change per
    metre of N (view entries 0-15, projection 16-31)."""
    for i in range(np.uint64(start), np.uint64(stop)):  # unsigned: no negative-index wraparound checks
        for k in range(2):
            th = gaze_rad[i, k, 0]
            tv = gaze_rad[i, k, 1]
            cv = math.cos(tv)
            sv = math.sin(tv)
            ch = math.cos(th)
            sh = math.sin(th)
            x = n0_m[k, 0]
            y = n0_m[k, 1]
            z = n0_m[k, 2]
            y1 = cv * y + sv * z  # Rx(-tv)
            z1 = -sv * y + cv * z
            d0 = ch * x - sh * z1  # Ry(-th)
            d1 = y1
            d2 = sh * x + ch * z1
            for j in range(16):
                views[i, k, j] = A[k, j] + (d0 * B[k, 0, j] + d1 * B[k, 1, j] + d2 * B[k, 2, j])
                projections[i, k, j] = A[k, 16 + j] + (d0 * B[k, 0, 16 + j] + d1 * B[k, 1, 16 + j]
                                                       + d2 * B[k, 2, 16 + j])
