"""Simulated SPAAM users (pure geometry, no rendering): what a user with a given eye would align.

A user aligning physical point X while fixating F sees X through the screen at the display pixel
seen in the direction from the no-parallax point N(theta(F)) to X (where that line meets the screen,
or through the display's optics where it has them: :meth:`arcal.display.VirtualScreen.seen_pixel`); the click lands there plus
Gaussian noise (per axis, pixels). Fixating SPAAM is ``F = X``.
"""

from __future__ import annotations

import numpy as np

from arcal.conventions import EYES
from arcal.errors import InputError
from arcal.display import Display
from arcal.viewer import StereoViewer
from calibration.spaam import Alignments

__all__ = ["spread_points", "simulate_alignments", "station_alignments"]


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
    q = scr.seen_pixel(N[:, i], X) + rng.normal(0.0, noise_px, size=(len(X), 2))
    ok = (q[:, 0] >= 0) & (q[:, 0] <= scr.width_px - 1) & (q[:, 1] >= 0) & (q[:, 1] <= scr.height_px - 1)
    return Alignments(q[ok], X[ok], F[ok])


def station_alignments(user, display, station, rng):
    """The station's SPAAM session (``arcal station simulate``): fixating SPAAM, both eyes, the
    station profile's number of alignments, depths and noise, drawn until each eye has them all
    (:func:`simulate_alignments` instead aligns given points, once, and drops those off the screen).
    For each eye, physical points X at the station's depths spread over the
    screen; the user fixates X with N(theta(X)) and aligns the screen pixel where N->X meets the true
    screen, with Gaussian noise; the tracker reports X off by the station's ``tracking_noise`` per
    axis. Returns rows ``(eye, u_px, v_px, x_m, y_m, z_m)``.""" 
    viewer = user.viewer()
    rows = []
    for i, eye in enumerate(EYES):
        scr = display.screen(eye)
        n = station.alignments_per_eye
        depths = np.resize(station.alignment_depths_m, n)
        rng.shuffle(depths)
        k, tries, max_tries = 0, 0, 100 * n + 1000
        while k < n:
            tries += 1
            if tries > max_tries:  # bounded: a geometry or noise that never lands on the screen is an error
                raise InputError(f"only {k} of {n} simulated {eye}-eye alignments landed on the screen in {max_tries} "
                                 f"tries (noise_px {station.alignment_noise_px:g}; the {eye} screen at "
                                 f"{scr.distance_from(np.zeros(3)):.3g} m)", source=station.source or None,
                                 field="spaam.noise_px")
            q_target = rng.uniform([0.08, 0.08], [0.92, 0.92]) * [scr.width_px, scr.height_px]
            S = scr.pixel_to_point(q_target)
            E0 = viewer.static_points_m()[i]
            X = E0 + (S - E0) * (depths[k] / -(S - E0)[2])
            _, N = viewer.gaze(X)
            q = scr.seen_pixel(N[i], X) + rng.normal(0.0, station.alignment_noise_px, 2)
            if not (0 <= q[0] <= scr.width_px - 1 and 0 <= q[1] <= scr.height_px - 1):
                continue
            # the point as the tracker reports it: off by its noise (the user aligned the true point)
            X_rec = X + rng.normal(0.0, station.tracking_noise_m, 3) if station.tracking_noise_m > 0 else X
            rows.append((eye, q[0], q[1], *X_rec))
            k += 1
    return rows
