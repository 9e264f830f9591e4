"""The gaze-contingent loop replayed on a gaze trace: per display frame, the vergence error of
content rendered with the gaze a strategy predicts from late, noisy tracker samples.

Per display frame ``k`` at ``t_k = t_0 + k / display_rate``:

1. the true fixation ``F_k`` is the trace sample at or before ``t_k``; the true eyes fixate it with
   their gaze-contingent no-parallax points ``N(theta(F_k))`` (closed-form gaze,
   :func:`arcal.eye.solve_gaze`), and the content rendered is the fixated point ``F_k``;
2. the tracker samples the trace at its own rate (the sample at or before each tracker time), adds
   Gaussian noise of ``tracker_noise`` to each eye's two angles, and delivers each sample
   ``latency`` later; the strategy (:mod:`arcal.gaze.strategies`) predicts the frame's gaze;
3. the renderer's per-frame gaze-contingent update (:meth:`arcal.gc_update.GCUpdater.update_batch`,
   in float64) turns that gaze into view and off-axis projection matrices for the user's own eye
   model (as after calibration) and the headset's true display, so that only the gaze differs
   between the rendered and the true eyes; ``F_k`` is projected through them to normalised device
   coordinates and placed on the true screen;
4. the true eyes see those screen points: the vergence error is rendered minus true vergence
   (left minus right azimuths, arcmin), the sign convention of ``arcal predict disparity``; the JND
   is ``|error| / Delta_d(0, 0.4 cpd)`` (Didyk et al. 2011; a fixated point has zero pedestal).

Under equal rates (display = tracker = the trace's), a latency of a whole number ``m`` of periods,
no noise and ``hold``, frame ``k`` renders with the gaze of sample ``k - m`` (the first ``m`` frames
with the first sample); latency 0 gives zero error (to float64 rounding). Frames during blinks and
dropouts have no true fixation: their error is NaN and they are left out of every statistic.

The static eye model (the no-parallax points at straight-ahead gaze, ``N(0)``: what a renderer
without an eye tracker would use) is replayed on the same frames beside it (``vs_static``).

Everything is batched in chunks of frames that stay in cache; no per-frame Python.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from arcal.conventions import EYES, RAD_TO_ARCMIN
from arcal.display import Display
from arcal.errors import ArcalValueError, InputError
from arcal.gaze.strategies import STRATEGIES, GazePredictor, StrategyParams, TrackerSamples, last_valid
from arcal.gaze.trace import ALL_EVENTS, GazeTrace
from arcal.gc_update import GCUpdater
from arcal.perception import FIXATION_THRESHOLD_ARCMIN
from arcal.viewer import StereoViewer

__all__ = ["PreparedTrace", "prepare_trace", "tracker_samples", "ReplayResult", "replay", "summarize",
           "RAD_TO_ARCMIN", "CHUNK_FRAMES"]

#: Frames per batch: small enough that every intermediate array stays in the CPU cache.
CHUNK_FRAMES = 8192
#: Frame and tracker times are matched to trace samples within this fraction of a trace period.
_TIME_TOL = 1e-3


@dataclass
class PreparedTrace:
    """A trace with the true eye points of the user's eyes at every sample (computed once per
    trace); the gaze angles are solved when first asked for (``hold`` without tracker noise never
    needs them)."""

    trace: GazeTrace
    viewer: StereoViewer
    no_parallax_m: np.ndarray  # (n, 2, 3), NaN where no gaze
    _gaze: np.ndarray | None = field(default=None, repr=False)
    _static: dict = field(default_factory=dict, repr=False)
    _index: dict = field(default_factory=dict, repr=False)
    chunk: int = field(default=CHUNK_FRAMES, repr=False)

    @property
    def gaze_rad(self) -> np.ndarray:
        """(n, 2, 2) ``[theta_h, theta_v]`` per eye, NaN where no gaze (solved once, then kept)."""
        if self._gaze is None:
            F = self.trace.fixation_m
            G = np.empty((len(F), 2, 2))
            for a in range(0, len(F), self.chunk):
                P = F[a:a + self.chunk]
                for i, (C, n0) in enumerate(_eyes(self.viewer)):
                    ch, sh, cv, sv, _, _ = _gaze_kernel(C, n0, P)
                    np.arctan2(sh, ch, out=G[a:a + self.chunk, i, 0])
                    np.arctan2(sv, cv, out=G[a:a + self.chunk, i, 1])
            self._gaze = G
        return self._gaze

    def index(self, rate_hz: float):
        """Times ``t_0 + k / rate`` and the trace sample at or before each (cached per rate);
        the index is ``None`` where it is the identity (the rate is the trace's own)."""
        key = float(rate_hz)
        if key not in self._index:
            t = frame_times(self.trace, rate_hz)
            fi = _trace_index(self.trace.t_s, t, uniform=self._uniform())
            if len(fi) == len(self.trace.t_s) and fi[0] == 0 and fi[-1] == len(fi) - 1:
                fi = None  # monotone, n values from 0 to n - 1: the identity
            self._index[key] = (t, fi)
        return self._index[key]

    def _uniform(self) -> bool:
        if "uniform" not in self._index:
            t = self.trace.t_s
            period = (t[-1] - t[0]) / (len(t) - 1)
            self._index["uniform"] = _uniform(t, period, _TIME_TOL * period)
        return self._index["uniform"]


def _eyes(viewer: StereoViewer):
    """Each eye's centre of rotation and its no-parallax offset at straight-ahead gaze (floats)."""
    return [(viewer.centers_m[i], tuple(float(x) for x in viewer.models[i].offset_straight_m(e)))
            for i, e in enumerate(EYES)]


def _gaze_kernel(C, n0, P, out=None):
    """Closed-form gaze of one eye (docs/conventions.md, :func:`arcal.eye.solve_gaze`) for points
    ``P`` (m, 3): the cosines and sines of theta_h and theta_v from the same closed form without
    trigonometric calls (as :func:`arcal.eye.no_parallax_for_fixation`); the angles are
    ``atan2(sh, ch)`` and ``atan2(sv, cv)``. Returns ch, sh, cv, sv (m,), N (m, 3) (written into
    ``out`` when given) and the smallest squared distance of a point from C."""
    n0x, n0y, n0z = n0
    qx, qy, qz = P[:, 0] - C[0], P[:, 1] - C[1], P[:, 2] - C[2]
    hxz2 = qx * qx + qz * qz
    qq = hxz2 + qy * qy
    s = np.sqrt(qq - (n0x * n0x + n0y * n0y))
    h = np.sqrt(np.maximum(hxz2 - n0x * n0x, 0.0))
    inv = 1.0 / (qq - n0x * n0x)
    cv = (n0y * qy + s * h) * inv
    sv = (n0y * h - s * qy) * inv
    vz = -sv * n0y - s * cv
    inv = 1.0 / hxz2
    ch = (vz * qz + n0x * qx) * inv
    sh = (n0x * qz - vz * qx) * inv
    y1 = cv * n0y + sv * n0z
    z1 = cv * n0z - sv * n0y
    N = np.empty_like(P) if out is None else out
    N[:, 0] = C[0] + ch * n0x - sh * z1
    N[:, 1] = C[1] + y1
    N[:, 2] = C[2] + sh * n0x + ch * z1
    return ch, sh, cv, sv, N, float(np.fmin.reduce(qq))


#: cos(60 deg) with a margin: a gaze whose two cosines both exceed it is surely within 60 deg
#: (its angles are then checked no further); the others get their angles.
_COS_60_MARGIN = 0.5 + 1e-6


def prepare_trace(trace: GazeTrace, viewer: StereoViewer, *, chunk: int = CHUNK_FRAMES) -> PreparedTrace:
    """Solve the eye points of both eyes for every sample of ``trace`` (closed form, batched; equal
    to :func:`arcal.eye.solve_gaze` to rounding); the gaze angles follow when first needed.

    Refuses fixated points within 2 cm of an eye's centre of rotation, or that need more than
    60 deg of eye rotation (beyond the eye's range), naming the trace and its first such row.
    """
    F = trace.fixation_m
    n = len(F)
    N = np.empty((n, 2, 3))
    src = trace.source or "trace"
    eyes = _eyes(viewer)
    wide = []  # chunks' rows whose cosines come near cos(60 deg): their angles decide
    for a in range(0, n, chunk):  # rows without gaze are NaN and stay NaN; fmin and comparisons skip them
        b = min(a + chunk, n)
        P = F[a:b]
        for i, (C, n0) in enumerate(eyes):
            ch, sh, cv, sv, _, qq_min = _gaze_kernel(C, n0, P, out=N[a:b, i])
            if qq_min < 0.02 ** 2:
                d2 = np.sum((P - C) ** 2, axis=1)
                raise InputError(f"row {a + int(np.argmax(d2 < 0.02 ** 2)) + 2}: fixated point within 2 cm of the "
                                 f"{EYES[i]} eye", source=src, field="fx_m")
            near = (ch < _COS_60_MARGIN) | (cv < _COS_60_MARGIN)
            if near.any():
                wide.append(a + np.flatnonzero(near))
    if wide:
        rows = np.unique(np.concatenate(wide))
        lim = math.radians(60.0)
        beyond = np.zeros(len(rows), bool)
        for C, n0 in eyes:
            ch, sh, cv, sv, _, _ = _gaze_kernel(C, n0, F[rows])
            beyond |= (np.abs(np.arctan2(sh, ch)) > lim) | (np.abs(np.arctan2(sv, cv)) > lim)
        if beyond.any():
            raise InputError(f"row {int(rows[np.argmax(beyond)]) + 2}: the fixated point needs more than 60 deg of eye "
                             "rotation", source=src, field="fx_m")
    return PreparedTrace(trace, viewer, N, chunk=chunk)


def _trace_index(t_trace: np.ndarray, times: np.ndarray, *, uniform: bool | None = None) -> np.ndarray:
    """Index of the trace sample at or before each time (the first sample for earlier times),
    within a thousandth of a trace period. Uniformly sampled traces take it arithmetically."""
    n = len(t_trace)
    period = (t_trace[-1] - t_trace[0]) / (n - 1)
    tol = _TIME_TOL * period
    if uniform is None:
        uniform = _uniform(t_trace, period, tol)
    if uniform:
        idx = ((times - t_trace[0]) * (1.0 / period) + _TIME_TOL)
        np.maximum(idx, 0.0, out=idx)
        idx = idx.astype(np.int64)  # truncation = floor for values >= 0
    else:
        idx = np.maximum(np.searchsorted(t_trace, times + tol, side="right") - 1, 0)
    return np.minimum(idx, n - 1)


def _uniform(t, period, tol, *, chunk: int = 1 << 14) -> bool:
    """Whether every sample lies within a tenth of ``tol`` of ``t_0 + i period`` (chunked: in cache)."""
    base = np.arange(chunk, dtype=float) * period
    for a in range(0, len(t), chunk):
        seg = t[a:a + chunk]
        if np.abs(seg - (t[0] + a * period) - base[:len(seg)]).max() >= 0.1 * tol:
            return False
    return True


def frame_times(trace: GazeTrace, rate_hz: float) -> np.ndarray:
    """Display refresh (or tracker sample) times from the trace's first sample to its last:
    ``t_0 + k / rate``."""
    _check_rate(rate_hz, "display")
    n = int(math.floor(trace.duration_s * rate_hz + 1e-6)) + 1
    return trace.t_s[0] + np.arange(n) / rate_hz


def _check_rate(rate_hz, what):
    if not (math.isfinite(rate_hz) and 0 < rate_hz <= 1e5):
        raise ArcalValueError(f"{what} rate must be between 0 and 100 kHz, got {rate_hz!r} Hz")


def tracker_samples(prepared: PreparedTrace, rate_hz: float, *, noise_rad: float = 0.0, seed: int = 0) -> TrackerSamples:
    """What an eye tracker at ``rate_hz`` reports on the trace: the true gaze of the sample at or
    before each tracker time ``t_0 + j / rate``, plus Gaussian noise ``noise_rad`` (standard
    deviation per eye and angle, seeded); NaN where the trace has no gaze."""
    _check_rate(rate_hz, "tracker")
    if not (math.isfinite(noise_rad) and noise_rad >= 0):
        raise ArcalValueError(f"tracker noise must be >= 0, got {noise_rad!r} rad")
    s, idx = prepared.index(rate_hz)
    g = prepared.gaze_rad if idx is None else prepared.gaze_rad[idx]
    valid = prepared.trace.valid if idx is None else prepared.trace.valid[idx]
    if noise_rad > 0:  # standard normals drawn in float32 (twice as fast), scaled and added in float64
        g = g + noise_rad * np.random.default_rng(seed).standard_normal(g.shape, dtype=np.float32)
    return TrackerSamples(s, g, float(rate_hz), float(noise_rad), valid)


@dataclass
class ReplayResult:
    """Per display frame: time, the true event (codes into :data:`arcal.gaze.trace.ALL_EVENTS`), the
    signed vergence error (arcmin, NaN in blinks) and its JND; the same for the static eye model;
    the frames the saccade detector held; the parameters."""

    t_s: np.ndarray
    event_code: np.ndarray
    error_arcmin: np.ndarray
    static_error_arcmin: np.ndarray
    held: np.ndarray
    params: dict

    @property
    def jnd(self) -> np.ndarray:
        return np.abs(self.error_arcmin) * (1.0 / FIXATION_THRESHOLD_ARCMIN)

    @property
    def static_jnd(self) -> np.ndarray:
        return np.abs(self.static_error_arcmin) * (1.0 / FIXATION_THRESHOLD_ARCMIN)

    @property
    def event(self) -> np.ndarray:
        return np.array(ALL_EVENTS)[self.event_code]

    def summary(self) -> dict:
        """``{mean_jnd, p95_jnd, share_over_1jnd, ..., by_event, outside_saccades, vs_static}``."""
        out = summarize(self.error_arcmin, self.event_code)
        out["vs_static"] = summarize(self.static_error_arcmin, self.event_code)
        out["params"] = dict(self.params)
        out["n_frames_held_in_saccades"] = int(np.count_nonzero(self.held))
        return out


def _p95(x: np.ndarray) -> float:
    """95th percentile with linear interpolation (numpy's default), one partition."""
    n = len(x)
    k = 0.95 * (n - 1)
    lo = int(math.floor(k))
    hi = min(lo + 1, n - 1)
    part = np.partition(x, [lo, hi])
    return float(part[lo] + (part[hi] - part[lo]) * (k - lo))


def _stats(abs_err: np.ndarray) -> dict:
    """Statistics of unsigned errors (arcmin) in JND (Delta_d(0, 0.4 cpd))."""
    n = int(abs_err.size)
    if n == 0:
        return {"n_frames": 0, "mean_jnd": None, "p95_jnd": None, "share_over_1jnd": None,
                "mean_abs_error_arcmin": None, "max_abs_error_arcmin": None}
    mean = float(abs_err.mean())
    return {"n_frames": n, "mean_jnd": mean / FIXATION_THRESHOLD_ARCMIN,
            "p95_jnd": _p95(abs_err) / FIXATION_THRESHOLD_ARCMIN,
            "share_over_1jnd": float(np.count_nonzero(abs_err > FIXATION_THRESHOLD_ARCMIN) / n),
            "mean_abs_error_arcmin": mean, "max_abs_error_arcmin": float(abs_err.max())}


def summarize(error_arcmin, event_code) -> dict:
    """Statistics over frames with a true fixation: all, per event, and outside saccades.

    ``mean_jnd``, ``p95_jnd``, ``share_over_1jnd`` (the share of frames above 1 JND), the mean and
    largest unsigned error (arcmin), the frame count; frames without gaze (NaN) are counted apart.
    """
    e = np.abs(np.asarray(error_arcmin, float))
    ok = ~np.isnan(e)
    all_ok = bool(ok.all())
    out = _stats(e if all_ok else e[ok])
    out["n_frames_without_gaze"] = int(len(e) - np.count_nonzero(ok))
    out["by_event"] = {}
    codes = np.asarray(event_code)
    counts = np.bincount(codes, minlength=len(ALL_EVENTS))
    sacc = ALL_EVENTS.index("saccade")
    for c in np.nonzero(counts)[0]:
        m = codes == c
        if not all_ok:
            m &= ok
        if m.any():
            out["by_event"][ALL_EVENTS[c]] = _stats(e[m])
    m = codes != sacc
    if not all_ok:
        m &= ok
    out["outside_saccades"] = _stats(e[m])
    return out


def _azimuth_difference(ax, az, bx, bz):
    """``azimuth(a) - azimuth(b)`` (radians) of x-z vectors as one atan2; azimuth = atan2(x, -z)."""
    return np.arctan2(az * bx - ax * bz, ax * bx + az * bz)


class _Screens:
    """The true display's screens as plain floats for the chunk kernels."""

    def __init__(self, display: Display):
        self.s = []
        for e in EYES:
            scr = display.screen(e)
            nrm = scr.normal_m
            self.s.append({"n": tuple(float(x) for x in nrm), "cn": float(scr.center_m @ nrm), "c": scr.center_m,
                           "ux": scr.R_head_screen[:, 0] * (scr.width_px * scr.pitch_m / 2.0),
                           "uy": -scr.R_head_screen[:, 1] * (scr.height_px * scr.pitch_m / 2.0)})

    def hit_xz(self, i, Ex, Ey, Ez, X):
        """x and z of where the line from eye points ``(Ex, Ey, Ez)`` (m,) each, or scalars, through
        X (m, 3) meets screen i: the pixel a pinhole at E on that screen draws X at, back on the
        screen."""
        nx, ny, nz = self.s[i]["n"]
        wx, wy, wz = X[:, 0] - Ex, X[:, 1] - Ey, X[:, 2] - Ez
        t = (self.s[i]["cn"] - (Ex * nx + Ey * ny + Ez * nz)) / (wx * nx + wy * ny + wz * nz)
        return Ex + t * wx, Ez + t * wz


def _eye_points_kernel(C, n0, th, tv):
    """Eq. 2, ``N = C + R(-tv, -th, 0) n0``, written out (x and z only are needed): (m,) each."""
    cv, sv, ch, sh = np.cos(tv), np.sin(tv), np.cos(th), np.sin(th)
    z1 = cv * n0[2] - sv * n0[1]
    return C[0] + ch * n0[0] - sh * z1, C[1] + cv * n0[1] + sv * n0[2], C[2] + sh * n0[0] + ch * z1


PATHS = ("closed-form", "gc-update")


class _HeldRows:
    """``hold`` with a noiseless tracker: the trace row each display frame renders with, the row
    of :meth:`GazePredictor.held_sample`'s sample (the same arithmetic), without forming the
    tracker's gaze angles."""

    def __init__(self, prepared: PreparedTrace, rate_hz: float, latency_s: float):
        _check_rate(rate_hz, "tracker")
        s_t, rows = prepared.index(rate_hz)
        valid = prepared.trace.valid if rows is None else prepared.trace.valid[rows]
        lv = None if valid.all() else last_valid(valid)  # gaps: the last valid sample
        if rows is None:
            self.lookup = lv
        else:
            self.lookup = rows if lv is None else rows[lv]
        self.t0 = float(s_t[0]) + float(latency_s)
        self.rate = float(rate_hz)
        self.n = len(s_t)

    def rows(self, frame_t_s: np.ndarray) -> np.ndarray:
        j = (frame_t_s - self.t0) * self.rate + 1e-6
        np.maximum(j, 0.0, out=j)
        j = np.minimum(j.astype(np.int64), self.n - 1)  # truncation = floor for j >= 0
        return j if self.lookup is None else self.lookup[j]


def replay(prepared: PreparedTrace, display: Display, *, display_rate_hz: float, tracker_rate_hz: float,
           latency_s: float, tracker_noise_rad: float = 0.0, strategy: str = "hold",
           params: StrategyParams = StrategyParams(), seed: int = 0, with_static: bool = True,
           path: str = "closed-form", chunk: int = CHUNK_FRAMES) -> ReplayResult:
    """Replay the gaze-contingent loop on a prepared trace (module docstring). float64 throughout.

    ``path`` picks how a frame's gaze becomes screen points: ``"closed-form"`` (default, the fast
    path) places each eye point with Eq. 2 and intersects the line to the content with the screen,
    which is where the renderer's off-axis pinhole draws it; ``"gc-update"`` runs the renderer's own
    per-frame update (:meth:`arcal.gc_update.GCUpdater.update_batch`, float64) and projects the
    content through its view and projection matrices to NDC and back onto the screen. The two agree
    to ~1e-9 arcmin (``tests/test_gaze_replay.py``; ``arcal bench`` times both).
    """
    if strategy not in STRATEGIES:
        raise ArcalValueError(f"unknown strategy {strategy!r}; choose from {', '.join(STRATEGIES)}")
    if path not in PATHS:
        raise ArcalValueError(f"unknown path {path!r}; choose from {', '.join(PATHS)}")
    if not (math.isfinite(latency_s) and 0 <= latency_s <= 10.0):
        raise ArcalValueError(f"latency must be between 0 and 10 s, got {latency_s!r} s")
    trace, viewer = prepared.trace, prepared.viewer
    t, fi = prepared.index(display_rate_hz)
    upd = GCUpdater(viewer, display) if path == "gc-update" else None
    # hold with a noiseless tracker renders with a sample's true gaze: its eye points N(theta) are
    # the ones solved for that sample already (Eq. 2 at the same angles), so they are reused and
    # the tracker's angles are never formed
    reuse = strategy == "hold" and tracker_noise_rad == 0.0 and upd is None
    if reuse:
        hold = _HeldRows(prepared, tracker_rate_hz, latency_s)
        n_samples = hold.n
    else:
        samples = tracker_samples(prepared, tracker_rate_hz, noise_rad=tracker_noise_rad, seed=seed)
        predictor = GazePredictor(samples, latency_s, strategy, params)
        n_samples = len(samples.t_s)
    F, Nall = trace.fixation_m, prepared.no_parallax_m
    identity = fi is None
    ok = trace.valid if identity else trace.valid[fi]
    scr = _Screens(display)
    eyes = _eyes(viewer)
    n = len(t)
    err = np.empty(n)
    held = np.zeros(n, bool)
    # frames without a true fixation go through with the others (NaN in, NaN out) and are set to
    # NaN at the end: no gathers of the frames with gaze
    for a in range(0, n, chunk):
        b = min(a + chunk, n)
        if identity:
            X, Nt = F[a:b], Nall[a:b]
        else:
            sel = fi[a:b]
            X, Nt = F[sel], Nall[sel]
        if reuse:
            Es = Nall[hold.rows(t[a:b])]
        else:
            gz, held[a:b] = predictor.predict(t[a:b])
            if upd is not None:
                V, P = upd.update_batch(gz, dtype=np.float64, threads=1)
        e = None
        for i in range(2):
            if reuse:
                Sx, Sz = scr.hit_xz(i, Es[:, i, 0], Es[:, i, 1], Es[:, i, 2], X)
            elif upd is None:
                Ex, Ey, Ez = _eye_points_kernel(eyes[i][0], eyes[i][1], gz[:, i, 0], gz[:, i, 1])
                Sx, Sz = scr.hit_xz(i, Ex, Ey, Ez, X)
            else:
                Sx, Sz = _gl_screen_xz(V[:, i], P[:, i], X, scr.s[i])
            Nx, Nz = Nt[:, i, 0], Nt[:, i, 2]
            ang = _azimuth_difference(Sx - Nx, Sz - Nz, X[:, 0] - Nx, X[:, 2] - Nz)
            e = ang if e is None else e - ang
        np.multiply(e, RAD_TO_ARCMIN, out=err[a:b])
    if not ok.all():
        err[~ok] = np.nan
    s_err = static_error_arcmin(prepared, display, display_rate_hz) if with_static else np.full(n, np.nan)
    params_out = {"strategy": strategy, "display_rate_hz": float(display_rate_hz),
                  "tracker_rate_hz": float(tracker_rate_hz), "latency_ms": latency_s * 1e3,
                  "tracker_noise_deg": math.degrees(tracker_noise_rad), "seed": seed, "n_frames": n,
                  "n_tracker_samples": n_samples, "trace_rate_hz": trace.rate_hz, "path": path}
    codes = trace.event_code if identity else trace.event_code[fi]
    return ReplayResult(t, codes, err, s_err, held, params_out)


def _gl_screen_xz(V, P, X, s):
    """Content X (m, 3) through per-frame GL view V and projection P (m, 4, 4) to NDC, then onto
    the screen: ``S = c + ndc_x (W/2 pitch) x_axis - ndc_y (H/2 pitch) y_axis`` (x and z)."""
    x0, x1, x2 = X[:, 0], X[:, 1], X[:, 2]
    xe = V[:, 0, 0] * x0 + V[:, 0, 1] * x1 + V[:, 0, 2] * x2 + V[:, 0, 3]
    ye = V[:, 1, 0] * x0 + V[:, 1, 1] * x1 + V[:, 1, 2] * x2 + V[:, 1, 3]
    ze = V[:, 2, 0] * x0 + V[:, 2, 1] * x1 + V[:, 2, 2] * x2 + V[:, 2, 3]
    we = V[:, 3, 0] * x0 + V[:, 3, 1] * x1 + V[:, 3, 2] * x2 + V[:, 3, 3]
    cw = P[:, 3, 0] * xe + P[:, 3, 1] * ye + P[:, 3, 2] * ze + P[:, 3, 3] * we
    ndx = (P[:, 0, 0] * xe + P[:, 0, 1] * ye + P[:, 0, 2] * ze + P[:, 0, 3] * we) / cw
    ndy = (P[:, 1, 0] * xe + P[:, 1, 1] * ye + P[:, 1, 2] * ze + P[:, 1, 3] * we) / cw
    c, ux, uy = s["c"], s["ux"], s["uy"]
    return c[0] + ndx * ux[0] + ndy * uy[0], c[2] + ndx * ux[2] + ndy * uy[2]


def static_error_arcmin(prepared: PreparedTrace, display: Display, display_rate_hz: float,
                        *, chunk: int = CHUNK_FRAMES) -> np.ndarray:
    """Per-frame vergence error (arcmin) of the static eye model, N(0), on the same frames
    (cached per display and rate: it does not depend on the tracker)."""
    key = (id(display), float(display_rate_hz))
    if key in prepared._static:
        return prepared._static[key]
    trace = prepared.trace
    t, fi = prepared.index(display_rate_hz)
    ok = trace.valid if fi is None else trace.valid[fi]
    E = prepared.viewer.static_points_m()
    scr = _Screens(display)
    F, Nall = trace.fixation_m, prepared.no_parallax_m
    err = np.empty(len(t))
    for a in range(0, len(t), chunk):  # frames without gaze: NaN through, set below (as in replay)
        b = min(a + chunk, len(t))
        if fi is None:
            X, Nt = F[a:b], Nall[a:b]
        else:
            sel = fi[a:b]
            X, Nt = F[sel], Nall[sel]
        e = None
        for i in range(2):
            Sx, Sz = scr.hit_xz(i, *E[i].tolist(), X)
            Nx, Nz = Nt[:, i, 0], Nt[:, i, 2]
            ang = _azimuth_difference(Sx - Nx, Sz - Nz, X[:, 0] - Nx, X[:, 2] - Nz)
            e = ang if e is None else e - ang
        np.multiply(e, RAD_TO_ARCMIN, out=err[a:b])
    if not ok.all():
        err[~ok] = np.nan
    prepared._static[key] = err
    return err
