"""Disparity perception: the Didyk et al. 2011 discrimination threshold and JND.

``Delta_d(s, f) = 0.2978 + 0.0508 s + 0.5047 L + 0.002987 s^2 + 0.002588 s L + 0.6456 L^2``
(arcmin), for pedestal disparity magnitude ``s`` (arcmin) and spatial frequency ``f`` (cycles per
degree), ``L = log10 f`` (Didyk, Ritschel, Eisemann, Myszkowski, Seidel, "A Perceptual Model for
Disparity", SIGGRAPH 2011, as the fit is usually quoted). Its minimum over f at s = 0 lies near
0.41 cpd, about 0.199 arcmin (12 arcsec): the paper evaluates at 0.4 cpd.

A fixated point has zero pedestal, so a vergence error Delta there is ``|Delta| / Delta_d(0, 0.4)``
JND. Away from fixation, the JND between two disparities integrates ``1 / Delta_d`` (the model's
transducer), which for a difference far below the pedestal is ``|Delta| / Delta_d(s, f)``.
"""

from __future__ import annotations

import functools
import math

import numpy as np

from arcal.errors import ArcalValueError

__all__ = ["DEFAULT_FREQUENCY_CPD", "threshold_arcmin", "jnd", "jnd_between", "FIXATION_THRESHOLD_ARCMIN"]

#: The paper's spatial frequency for JNDs (the optimum of the threshold): 0.4 cycles per degree.
DEFAULT_FREQUENCY_CPD = 0.4

_C0, _CS, _CL, _CSS, _CSL, _CLL = 0.2978, 0.0508, 0.5047, 0.002987, 0.002588, 0.6456


def threshold_arcmin(pedestal_arcmin=0.0, frequency_cpd=DEFAULT_FREQUENCY_CPD):
    """Didyk et al. 2011 disparity discrimination threshold, arcmin (broadcasts).

    The pedestal enters by magnitude (the fit is made for ``s >= 0``).
    """
    f = np.asarray(frequency_cpd, float)
    if np.any(~(f > 0)):
        raise ArcalValueError(f"spatial frequency must be > 0 cpd, got {frequency_cpd!r}")
    s = np.abs(np.asarray(pedestal_arcmin, float))
    L = np.log10(f)
    return _C0 + _CS * s + _CL * L + _CSS * s * s + _CSL * s * L + _CLL * L * L


#: Delta_d(0, 0.4 cpd) = 0.19919 arcmin: one JND of vergence error at the fixated point.
FIXATION_THRESHOLD_ARCMIN = float(threshold_arcmin(0.0, DEFAULT_FREQUENCY_CPD))


def jnd(error_arcmin, pedestal_arcmin=0.0, frequency_cpd=DEFAULT_FREQUENCY_CPD):
    """A small disparity error in JND: ``|error| / Delta_d(pedestal, f)`` (broadcasts)."""
    return np.abs(np.asarray(error_arcmin, float)) / threshold_arcmin(pedestal_arcmin, frequency_cpd)


@functools.lru_cache(maxsize=64)
def _transducer_constants(L: float):
    """For ``Delta_d(s) = a + b s + c s^2`` at fixed L: the closed form of ``int dx / Delta_d``."""
    a = _C0 + _CL * L + _CLL * L * L
    b = _CS + _CSL * L
    c = _CSS
    disc = b * b - 4 * a * c
    if disc < 0:
        r = math.sqrt(-disc)
        return ("atan", r, b, c, 2.0 / r * math.atan(b / r))
    r = math.sqrt(disc)
    r1, r2 = (-b + r) / (2 * c), (-b - r) / (2 * c)  # both negative for the published fit
    if max(r1, r2) >= 0:
        raise ArcalValueError("threshold model has a root at a non-negative pedestal")
    k = 1.0 / (c * (r1 - r2))
    return ("log", r1, r2, k, k * math.log(r1 / r2))


def _transducer(s_arcmin, L):
    """``F(s) = int_0^s dx / Delta_d(x)`` for ``s >= 0`` at fixed ``L = log10 f`` (closed form)."""
    s = np.asarray(s_arcmin, float)
    kind, p, q, k, F0 = _transducer_constants(float(L))
    if kind == "atan":
        r, b, c = p, q, k
        return 2.0 / r * np.arctan((2 * c * s + b) / r) - F0
    return k * np.log((s - p) / (s - q)) - F0


def jnd_between(disparity_a_arcmin, disparity_b_arcmin, frequency_cpd=DEFAULT_FREQUENCY_CPD):
    """JND between two disparities (arcmin, relative to fixation): ``|int_a^b dx / Delta_d(|x|)|``."""
    L = math.log10(float(frequency_cpd))
    a = np.asarray(disparity_a_arcmin, float)
    b = np.asarray(disparity_b_arcmin, float)
    F = _transducer(np.abs(np.stack(np.broadcast_arrays(a, b))), L)
    return np.abs(np.copysign(F[1], b) - np.copysign(F[0], a))
