"""Simulated SPAAM users (pure geometry, no rendering): what a user with a given eye would align.

A user aligning physical point X while fixating F sees X through the screen at the point where the
line from the no-parallax point N(theta(F)) to X meets the screen; the click lands there plus
Gaussian noise (per axis, pixels). Fixating SPAAM is ``F = X``.
"""

from __future__ import annotations

import numpy as np

from arcal.conventions import EYES
from arcal.display import Display
from arcal.viewer import StereoViewer
from calibration.spaam import Alignments

__all__ = ["spread_points", "simulate_alignments"]


def spread_points(viewer: StereoViewer, display: Display, eye: str, n: int, depths_m, rng, *, margin: float = 0.08):
    """``n`` physical points (n, 3) at the given depths, spread over the eye's screen."""
    i = EYES.index(eye)
    scr = display.screen(eye)
    depths = np.resize(np.asarray(depths_m, float), n)
    rng.shuffle(depths)
    q = rng.uniform([margin, margin], [1 - margin, 1 - margin], size=(n, 2)) * [scr.width_px, scr.height_px]
    S = scr.pixel_to_point(q)
    E0 = viewer.static_points_m()[i]
    t = depths / -(S - E0)[:, 2]
    return E0 + (S - E0) * t[:, None]


def simulate_alignments(viewer: StereoViewer, display: Display, eye: str, X_m, rng, *, noise_px: float = 2.0,
                        F_m=None) -> Alignments:
    """The alignments a user makes of points ``X_m`` (n, 3) while fixating ``F_m`` (default X).

    Points whose alignment falls off the screen are dropped.
    """
    i = EYES.index(eye)
    X = np.asarray(X_m, float)
    F = X if F_m is None else np.asarray(F_m, float)
    scr = display.screen(eye)
    _, N = viewer.gaze(F)
    q = scr.point_to_pixel(scr.intersect(N[:, i], X)) + rng.normal(0.0, noise_px, size=(len(X), 2))
    ok = (q[:, 0] >= 0) & (q[:, 0] <= scr.width_px - 1) & (q[:, 1] >= 0) & (q[:, 1] <= scr.height_px - 1)
    return Alignments(q[ok], X[ok], F[ok])
