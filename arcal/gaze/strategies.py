"""What the renderer does with late, noisy eye-tracker samples: four prediction strategies.

Every strategy sees, at display frame time ``t_k``, only the tracker samples that have arrived by
then: sample ``j`` is taken at ``s_j = s_0 + j / R`` and arrives ``latency`` later, so frame ``k``
has samples ``0 .. j_k`` with ``j_k = floor((t_k - s_0 - latency) R)`` (the first frames, before
any sample has arrived, use the first sample). Samples are per-eye gaze angles
``[theta_h, theta_v]`` (radians, the conventions' signs), NaN during blinks and dropouts.
Everything is vectorised over frames (no per-frame Python loop).

``hold``
    the last valid sample.
``extrapolate``
    linear extrapolation of the last two samples to the frame time (hold when either is missing).
``filter``
    a constant-velocity Kalman filter per angle (steady-state gain from the discrete algebraic
    Riccati equation, scipy; white-noise acceleration process, measurement noise the tracker's),
    run as the equivalent linear recursive filter (``scipy.signal.lfilter``) and predicted to the
    frame time with its velocity. Gaps are filled with the last valid sample first. Filtering the
    four angles filters version and vergence (``theta_h,L - theta_h,R``) alike.
``saccade-aware``
    the filter, plus saccade detection by velocity (I-VT: the speed of the cyclopean gaze, the mean
    of the two eyes' angles, over the last ~20 ms of samples, above a threshold; Salvucci and
    Goldberg, "Identifying fixations and saccades in eye-tracking protocols", ETRA 2000): during a
    detected saccade the filtered eye points of the last sample before its onset are held (vision
    is suppressed then); when the speed drops below the threshold the renderer lands on the new
    fixation with the newest sample, and returns to the filter once its state has settled (50 ms).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from arcal.errors import ArcalValueError

__all__ = ["STRATEGIES", "TrackerSamples", "StrategyParams", "available_sample", "predict_gaze", "GazePredictor",
           "kalman_cv_gain", "kalman_cv_filter", "last_valid"]

STRATEGIES = ("hold", "extrapolate", "filter", "saccade-aware")


@dataclass(frozen=True)
class StrategyParams:
    """Tuning of the filter and the saccade detector.

    filter_accel_rad_s2 : the white-noise acceleration (standard deviation per sample period, rad/s^2)
        of the Kalman filter's process model (default 50 deg/s^2: the best of 20-2000 deg/s^2 on a
        simulated minute, seed 11, at 30 and 120 Hz with and without 0.27 deg of noise).
    measurement_noise_rad : the filter's measurement noise; ``None`` takes the tracker's noise
        (at least 0.001 deg, so that a noiseless tracker still gives a well-posed filter).
    saccade_threshold_rad_s : I-VT velocity threshold (default 75 deg/s).
    saccade_window_s : the saccade detector's speed is taken over this span of samples (at least
        one period; default 20 ms).
    saccade_settle_s : after a detected saccade, the newest sample is used for this long before the
        filter again (default 50 ms).
    """

    filter_accel_rad_s2: float = math.radians(50.0)
    measurement_noise_rad: float | None = None
    saccade_threshold_rad_s: float = math.radians(75.0)
    saccade_window_s: float = 0.02
    saccade_settle_s: float = 0.05


@dataclass(frozen=True)
class TrackerSamples:
    """Eye-tracker samples: ``t_s`` (n,) at ``rate_hz`` from ``t_s[0]``, ``gaze_rad`` (n, 2, 2)."""

    t_s: np.ndarray
    gaze_rad: np.ndarray
    rate_hz: float
    noise_rad: float = 0.0
    valid: np.ndarray | None = None  # (n,) bool: samples with a gaze (computed when not given)

    def __post_init__(self):
        if self.valid is None:
            object.__setattr__(self, "valid", np.all(np.isfinite(self.gaze_rad.reshape(len(self.t_s), 4)), axis=1))


def available_sample(samples: TrackerSamples, frame_t_s, latency_s: float) -> np.ndarray:
    """Index of the newest sample that has arrived by each frame time: (n_frames,) int."""
    if latency_s < 0:
        raise ArcalValueError(f"latency must be >= 0, got {latency_s!r} s")
    j = (np.asarray(frame_t_s, float) - (samples.t_s[0] + latency_s)) * samples.rate_hz + 1e-6
    np.maximum(j, 0.0, out=j)
    return np.minimum(j.astype(np.int64), len(samples.t_s) - 1)  # truncation = floor for j >= 0


def last_valid(valid: np.ndarray) -> np.ndarray:
    """For each sample, the index of the last valid sample at or before it (the first valid one
    for samples before any)."""
    if not valid.any():
        raise ArcalValueError("the tracker has no valid sample (the whole trace is a blink)")
    if valid.all():
        return np.arange(len(valid))
    idx = np.where(valid, np.arange(len(valid)), -1)
    lv = np.maximum.accumulate(idx)
    lv[lv < 0] = int(np.argmax(valid))
    return lv


def kalman_cv_gain(period_s: float, accel_rad_s2: float, noise_rad: float) -> np.ndarray:
    """Steady-state Kalman gain (2,) of the constant-velocity model ``x = (angle, rate)``.

    Process: piecewise-constant white acceleration of standard deviation ``accel_rad_s2``,
    ``Q = a^2 [[T^4/4, T^3/2], [T^3/2, T^2]]``; measurement: the angle with noise ``noise_rad``.
    The predicted covariance solves the discrete algebraic Riccati equation (scipy).
    """
    from scipy.linalg import solve_discrete_are

    T = float(period_s)
    F = np.array([[1.0, T], [0.0, 1.0]])
    H = np.array([[1.0, 0.0]])
    G = np.array([[T * T / 2.0], [T]])
    Q = (accel_rad_s2 ** 2) * (G @ G.T) + 1e-30 * np.eye(2)
    R = np.array([[noise_rad ** 2]])
    P = solve_discrete_are(F.T, H.T, Q, R)
    return (P @ H.T / (H @ P @ H.T + R)).ravel()


def _kalman_all_pole(z, period_s: float, gain):
    """The steady-state filter's shared all-pole pass: ``y`` (n, m) with ``y`` before the first
    sample ``y0`` (m,), and the two-tap numerators of the angle and the rate: output
    ``num[0] y_j + num[1] y_{j-1}``."""
    from scipy.signal import lfilter

    T = float(period_s)
    K = np.asarray(gain, float).reshape(2, 1)
    F = np.array([[1.0, T], [0.0, 1.0]])
    A = (np.eye(2) - K @ np.array([[1.0, 0.0]])) @ F
    den = np.array([1.0, -(A[0, 0] + A[1, 1]), A[0, 0] * A[1, 1] - A[0, 1] * A[1, 0]])
    b1, b2 = K[0, 0], K[1, 0]
    num_pos = (b1, A[0, 1] * b2 - A[1, 1] * b1)
    num_vel = (b2, A[1, 0] * b1 - A[0, 0] * b2)
    z = np.asarray(z, float)
    # started at rest on the first sample: y before it is z0 / sum(den)
    y0 = z[0] / den.sum()
    y, _ = lfilter([1.0], den, z, axis=0, zi=np.stack([-den[1] * y0 - den[2] * y0, -den[2] * y0]))
    return y, y0, num_pos, num_vel


def kalman_cv_filter(z, period_s: float, gain) -> tuple[np.ndarray, np.ndarray]:
    """Filtered angle and rate of each column of ``z`` (n, m) with the steady-state gain.

    The recursion ``x_j = (I - K H) F x_{j-1} + K z_j`` is linear and time-invariant, so it runs as
    an IIR filter (``scipy.signal.lfilter``: its poles once, then each output's two-tap numerator),
    started at rest on the first sample.
    """
    y, y0, num_pos, num_vel = _kalman_all_pole(z, period_s, gain)
    y_prev = np.empty_like(y)
    y_prev[0] = y0
    y_prev[1:] = y[:-1]
    return num_pos[0] * y + num_pos[1] * y_prev, num_vel[0] * y + num_vel[1] * y_prev


class GazePredictor:
    """A strategy's prediction of the gaze each display frame renders with (module docstring).

    The per-sample work (gap filling, the filter, the saccade detector) is done once here;
    :meth:`predict` then maps any batch of frame times to gaze angles, so a caller can stream
    frames in cache-sized chunks.
    """

    def __init__(self, samples: TrackerSamples, latency_s: float, strategy: str,
                 params: StrategyParams = StrategyParams()):
        if strategy not in STRATEGIES:
            raise ArcalValueError(f"unknown strategy {strategy!r}; choose from {', '.join(STRATEGIES)}")
        if not (math.isfinite(latency_s) and latency_s >= 0):
            raise ArcalValueError(f"latency must be >= 0, got {latency_s!r} s")
        self.samples, self.latency_s, self.strategy, self.params = samples, float(latency_s), strategy, params
        n = len(samples.t_s)
        g = samples.gaze_rad.reshape(n, 4)
        valid = samples.valid
        self._all_valid = bool(valid.all())
        self._lv = last_valid(valid)
        if self._all_valid:
            self._g = g
        else:  # gaps: the last valid sample
            self._g = g.copy()
            bad = np.flatnonzero(~valid)
            self._g[bad] = g[self._lv[bad]]
        self._valid = valid
        self._t0 = float(samples.t_s[0]) + self.latency_s
        if strategy in ("filter", "saccade-aware"):
            T = 1.0 / samples.rate_hz
            noise = params.measurement_noise_rad if params.measurement_noise_rad is not None else samples.noise_rad
            K = kalman_cv_gain(T, params.filter_accel_rad_s2, max(float(noise), math.radians(1e-3)))
            self._y, self._y0, self._num_pos, self._num_vel = _kalman_all_pole(self._g, T, K)
            if strategy == "saccade-aware":
                # I-VT on the cyclopean gaze (mean of the eyes' angles), its speed over the last
                # ~20 ms of samples (at least one period): short enough for a saccade, long enough
                # that tracker noise stays far below the threshold
                w = max(1, int(math.ceil(params.saccade_window_s * samples.rate_hz - 1e-9)))
                hx = self._g[:, 0] + self._g[:, 2]  # twice the cyclopean angles
                hy = self._g[:, 1] + self._g[:, 3]
                dx, dy = hx[w:] - hx[:-w], hy[w:] - hy[:-w]
                lim = (2.0 * params.saccade_threshold_rad_s * w / samples.rate_hz) ** 2
                fast = np.zeros(n, bool)
                fast[w:] = dx * dx + dy * dy > lim
                prev = np.empty(n, bool)
                prev[0] = False
                prev[1:] = fast[:-1]
                idx = np.arange(n)
                start = np.maximum.accumulate(np.where(fast & ~prev, idx, 0))
                self._fast = fast
                self._anchor = np.maximum(start - 1, 0)
                # after landing, the filter's state still carries the saccade: use the filtered
                # position without its rate for ``saccade_settle_s``, then the filter again
                last_end = np.maximum.accumulate(np.where(prev & ~fast, idx, -1))
                self._settling = (last_end >= 0) & (idx - last_end < params.saccade_settle_s * samples.rate_hz) & ~fast

    def _filtered(self, j, *, rate: bool = True):
        """The filter's angle (and rate) after samples ``j`` (m,): two taps of the all-pole pass."""
        y = np.take(self._y, j, axis=0)
        yp = np.take(self._y, np.maximum(j - 1, 0), axis=0)
        first = j == 0
        if first.any():
            yp[first] = self._y0
        pos = self._num_pos[0] * y + self._num_pos[1] * yp
        return (pos, self._num_vel[0] * y + self._num_vel[1] * yp) if rate else pos

    def available(self, frame_t_s) -> np.ndarray:
        """Index of the newest sample that has arrived by each frame time."""
        j = (np.asarray(frame_t_s, float) - self._t0) * self.samples.rate_hz + 1e-6
        np.maximum(j, 0.0, out=j)
        return np.minimum(j.astype(np.int64), len(self.samples.t_s) - 1)  # truncation = floor for j >= 0

    def held_sample(self, frame_t_s) -> np.ndarray:
        """``hold`` only: the index of the (valid) sample each frame renders with."""
        if self.strategy != "hold":
            raise ArcalValueError("only hold renders with a sample as it is")
        j = self.available(frame_t_s)
        return j if self._all_valid else self._lv[j]

    def predict(self, frame_t_s):
        """Gaze (m, 2, 2) for frame times (m,), and the (m,) flags of frames held in a saccade."""
        t = np.asarray(frame_t_s, float)
        j = self.available(t)
        s_t = self.samples.t_s
        held = None
        if self.strategy == "hold":
            out = np.take(self._g, j, axis=0)
        elif self.strategy == "extrapolate":
            g2 = np.take(self._g, j, axis=0)
            g1 = np.take(self._g, np.maximum(j - 1, 0), axis=0)
            ok = j >= 1
            if not self._all_valid:
                ok &= self._valid[j] & self._valid[np.maximum(j - 1, 0)]
            s2 = s_t[j]
            h = np.where(ok, (t - s2) / np.where(ok, s2 - s_t[np.maximum(j - 1, 0)], 1.0), 0.0)
            out = g2 + (g2 - g1) * h[:, None]
        else:
            h = (t - s_t[j])[:, None]
            pos, vel = self._filtered(j)
            out = pos + vel * h
            if self.strategy == "saccade-aware":
                held = self._fast[j]
                if held.any():
                    out[held] = self._filtered(self._anchor[j[held]], rate=False)
                settle = self._settling[j]
                if settle.any():
                    out[settle] = pos[settle]
        if self.strategy != "hold":  # predictions may overshoot: keep them within +-69 deg
            np.minimum(np.maximum(out, -1.2, out=out), 1.2, out=out)
        if held is None:
            held = np.zeros(len(t), bool)
        return out.reshape(len(t), 2, 2), held


def predict_gaze(samples: TrackerSamples, frame_t_s, latency_s: float, strategy: str,
                 params: StrategyParams = StrategyParams(), *, return_saccade: bool = False):
    """Gaze (n_frames, 2, 2) each frame renders with under ``strategy`` (module docstring).

    With ``return_saccade`` also the (n_frames,) flags of frames held by the saccade detector.
    """
    out, held = GazePredictor(samples, latency_s, strategy, params).predict(frame_t_s)
    return (out, held) if return_saccade else out
