"""The gaze-contingent replay against an independent computation of the eye model and vergence.

The oracle here shares no code with arcal's gaze solve or replay: each eye's gaze is found by a
numerical solve (scipy.optimize.least_squares) of "the visual axis through N(theta) hits the
fixated point", with rotations from scipy.spatial.transform and the eye's constants written from
docs/conventions.md; rendered points are line-plane intersections with the true screens; vergence
is the difference of atan2 azimuths. Under the issue's contract (rates equal to the trace's,
whole-period latency, no noise, hold) frame k is rendered with the gaze of sample k - m.
"""

import csv
import json
import math

import numpy as np
import pytest
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from arcal.cli.main import main
from arcal.errors import InputError
from arcal.gaze.replay import prepare_trace, replay
from arcal.gaze.trace import GazeTrace, write_trace
from arcal.profiles import load_headset, load_user

#: Didyk et al. 2011 at zero pedestal and 0.4 cpd, written out: one JND in arcmin.
JND_ARCMIN = 0.2978 + 0.5047 * math.log10(0.4) + 0.6456 * math.log10(0.4) ** 2
#: The issue's agreement bound for the frame-by-frame check.
CONTRACT_ARCMIN = 1e-6


class OracleEyes:
    """Both eyes of a user from the conventions page: N(0) = (-+IPD/2, 0, 0),
    N - C = Ry(+-nasal) Rx(inferior) (0, 0, -nc) at straight-ahead gaze (left +nasal)."""

    def __init__(self, ipd_m, nc_m, nasal_rad, inferior_rad):
        self.n0 = [Rotation.from_euler("YX", [s * nasal_rad, inferior_rad]).apply([0.0, 0.0, -nc_m]) for s in (1.0, -1.0)]
        self.C = [np.array([s * ipd_m / 2, 0.0, 0.0]) - n0 for s, n0 in zip((-1.0, 1.0), self.n0)]

    def N(self, i, th, tv):
        return self.C[i] + Rotation.from_euler("YX", [-th, -tv]).apply(self.n0[i])

    def solve(self, i, P):
        """Numerical gaze (theta_h, theta_v) whose visual axis from N(theta) passes through P."""
        P = np.asarray(P, float)

        def resid(x):
            R = Rotation.from_euler("YX", [-x[0], -x[1]])
            N = self.C[i] + R.apply(self.n0[i])
            w = P - N
            return w / np.linalg.norm(w) - R.apply([0.0, 0.0, -1.0])

        q = P - self.C[i]
        x0 = [math.atan2(q[0], -q[2]), math.atan2(-q[1], math.hypot(q[0], q[2]))]
        sol = least_squares(resid, x0, method="lm", xtol=1e-15, ftol=1e-15, gtol=1e-15)
        assert np.abs(sol.fun).max() < 1e-13
        return sol.x


def oracle_error_arcmin(eyes, display, X, gaze_rendered):
    """Signed vergence error (arcmin, rendered minus true) of content X rendered from eye points
    N(gaze_rendered) onto the true screens and seen by the true eyes fixating X."""
    az = lambda v: math.atan2(v[0], -v[2])  # noqa: E731
    rendered = true = 0.0
    for i, scr in enumerate(display.screens):
        Nt = eyes.N(i, *eyes.solve(i, X))
        E = eyes.N(i, *gaze_rendered[i])
        n = scr.R_head_screen[:, 2]
        t = ((scr.center_m - E) @ n) / ((X - E) @ n)
        S = E + t * (X - E)
        sign = 1.0 if i == 0 else -1.0
        rendered += sign * az(S - Nt)
        true += sign * az(X - Nt)
    return (rendered - true) * 180 * 60 / math.pi


def contract_trace(rate=1000.0):
    """Fixations, a smooth vergence step, horizontal pursuit, a saccade and a blink, at ``rate``."""
    t = np.arange(int(1.6 * rate)) / rate
    F = np.empty((len(t), 3))
    ev = np.empty(len(t), object)
    for k, tk in enumerate(t):
        if tk < 0.3:
            F[k], ev[k] = (0.1, -0.05, -0.6), "fixation"
        elif tk < 0.6:  # vergence: 0.6 m -> 2 m along a raised cosine in diopters
            w = 0.5 * (1 - math.cos(math.pi * (tk - 0.3) / 0.3))
            z = 1.0 / (1 / 0.6 + (1 / 2.0 - 1 / 0.6) * w)
            F[k], ev[k] = np.array([0.1, -0.05, -0.6]) / 0.6 * z, "vergence"
        elif tk < 1.1:  # pursuit at 20 deg/s, 1 m
            a = math.radians(20.0) * (tk - 0.6) - 0.2
            F[k], ev[k] = (math.sin(a), 0.0, -math.cos(a)), "pursuit"
        elif tk < 1.15:  # saccade of 12 deg
            a = math.radians(20.0) * 0.5 - 0.2 + math.radians(12.0) * 0.5 * (1 - math.cos(math.pi * (tk - 1.1) / 0.05))
            F[k], ev[k] = (math.sin(a), 0.0, -math.cos(a)), "saccade"
        elif tk < 1.25:
            F[k], ev[k] = np.nan, "blink"
        else:
            F[k], ev[k] = (-0.2, 0.1, -0.8), "fixation"
    return GazeTrace(t, F, np.array(ev.tolist()))


@pytest.fixture(scope="module")
def setup():
    user, headset = load_user("average"), load_headset("hololens1")
    eyes = OracleEyes(user.ipd_m, user.model.nc_m, user.model.alpha_nasal_rad, user.model.alpha_inferior_rad)
    return user.viewer(), headset.true_display(), eyes


def test_oracle_eye_matches_the_documented_offsets(setup):
    _, _, eyes = setup
    assert eyes.n0[0] * 1e3 == pytest.approx([-0.6345, 0.3815, -7.2523], abs=1e-4)
    assert eyes.n0[1] * 1e3 == pytest.approx([0.6345, 0.3815, -7.2523], abs=1e-4)


def test_prepared_gaze_equals_the_numerical_solve(setup):
    viewer, _, eyes = setup
    tr = contract_trace()
    p = prepare_trace(tr, viewer)
    for k in range(0, len(tr), 97):
        if not tr.valid[k]:
            assert np.isnan(p.gaze_rad[k]).all()
            continue
        for i in range(2):
            assert p.gaze_rad[k, i] == pytest.approx(eyes.solve(i, tr.fixation_m[k]), abs=1e-12)
            assert p.no_parallax_m[k, i] == pytest.approx(eyes.N(i, *p.gaze_rad[k, i]), abs=1e-14)


@pytest.mark.parametrize("m", [0, 7, 40])
def test_contract_frames_equal_the_independent_computation(setup, tmp_path, capsys, m):
    """The CLI with the contract's flags, frame by frame against the oracle (1e-6 arcmin)."""
    viewer, display, eyes = setup
    tr = contract_trace()
    path = tmp_path / "trace.csv"
    write_trace(path, tr)
    frames = tmp_path / "frames.csv"
    rc = main(["gaze", "replay", str(path), "--headset", "hololens1", "--user", "average", "--display-rate", "1000Hz",
               "--tracker-rate", "1000Hz", "--latency", f"{m}ms", "--tracker-noise", "0deg", "--strategy", "hold",
               "--frames-out", str(frames), "--json"])
    out = capsys.readouterr()
    assert rc == 0, out.err
    summary = json.loads(out.out)
    rows = list(csv.DictReader(frames.open()))
    assert len(rows) == len(tr)
    assert list(rows[0]) == ["t_s", "event", "vergence_error_arcmin", "jnd"]
    err = np.array([float(r["vergence_error_arcmin"]) if r["vergence_error_arcmin"] else np.nan for r in rows])
    jnd = np.array([float(r["jnd"]) if r["jnd"] else np.nan for r in rows])
    assert [r["event"] for r in rows] == tr.event.tolist()
    assert np.isnan(err[~tr.valid]).all() and np.isfinite(err[tr.valid]).all()
    # every 9th frame, plus the frames around each transition
    ks = sorted(set(range(0, len(tr), 9)) | {299, 300, 301, 600 + m, 1100, 1120, 1149, 1250 + m, 1251 + m})
    worst = 0.0
    for k in ks:
        if not tr.valid[k]:
            continue
        src = max(k - m, 0)
        if not tr.valid[src]:  # hold keeps the last sample before the blink
            src = max(j for j in range(src + 1) if tr.valid[j])
        g = [eyes.solve(i, tr.fixation_m[src]) for i in range(2)]
        ref = oracle_error_arcmin(eyes, display, tr.fixation_m[k], g)
        worst = max(worst, abs(err[k] - ref))
        assert jnd[k] == pytest.approx(abs(ref) / JND_ARCMIN, abs=1e-6)
    assert worst < CONTRACT_ARCMIN
    if m == 0:
        assert np.nanmax(np.abs(err)) < 1e-9
        assert summary["mean_jnd"] < 1e-9
    else:
        assert summary["mean_jnd"] > 1e-3  # the vergence step and the saccade show up
    ok = np.isfinite(jnd)
    assert summary["mean_jnd"] == pytest.approx(jnd[ok].mean(), rel=1e-12)
    assert summary["p95_jnd"] == pytest.approx(np.percentile(jnd[ok], 95), rel=1e-12)
    assert summary["share_over_1jnd"] == pytest.approx(np.mean(jnd[ok] > 1), abs=1e-12)
    assert set(summary["by_event"]) == {"fixation", "vergence", "pursuit", "saccade"}
    sac = np.array([r["event"] == "saccade" for r in rows])
    assert summary["by_event"]["saccade"]["mean_jnd"] == pytest.approx(jnd[sac].mean(), rel=1e-12)
    assert summary["vs_static"]["n_frames"] == int(ok.sum())


def test_static_baseline_equals_the_independent_computation(setup):
    viewer, display, eyes = setup
    tr = contract_trace()
    r = replay(prepare_trace(tr, viewer), display, display_rate_hz=1000, tracker_rate_hz=1000, latency_s=0.0)
    static_gaze = [(0.0, 0.0), (0.0, 0.0)]
    for k in range(0, len(tr), 53):
        if tr.valid[k]:
            ref = oracle_error_arcmin(eyes, display, tr.fixation_m[k], static_gaze)
            assert abs(r.static_error_arcmin[k] - ref) < CONTRACT_ARCMIN
    assert np.nanmean(r.static_jnd) > 1.0  # near content on a 2 m display: the static model is visibly off


@pytest.mark.parametrize("strategy, noise_deg", [("filter", 0.3), ("hold", 0.0)])
def test_gc_update_path_equals_the_closed_form_path(setup, strategy, noise_deg):
    """Projecting through the renderer's per-frame GC update matrices lands where the closed form
    does (hold without noise reuses the held sample's eye points; the GC path recomputes them)."""
    viewer, display, _ = setup
    p = prepare_trace(contract_trace(), viewer)
    kw = dict(display_rate_hz=90, tracker_rate_hz=120, latency_s=0.03, tracker_noise_rad=math.radians(noise_deg),
              strategy=strategy, seed=3)
    a = replay(p, display, **kw)
    b = replay(p, display, path="gc-update", **kw)
    ok = np.isfinite(a.error_arcmin)
    assert np.array_equal(ok, np.isfinite(b.error_arcmin))
    assert np.abs(a.error_arcmin[ok] - b.error_arcmin[ok]).max() < 1e-9
    assert np.abs(a.error_arcmin[ok]).max() > 1e-3


def test_unequal_rates_use_the_sample_at_or_before(setup):
    """90 Hz display, 120 Hz tracker, 25 ms latency: frame k uses tracker sample
    floor((t_k - 25 ms) * 120), which measured the trace sample at or before its time."""
    viewer, display, eyes = setup
    tr = contract_trace()
    r = replay(prepare_trace(tr, viewer), display, display_rate_hz=90, tracker_rate_hz=120, latency_s=0.025)
    for k in range(0, len(r.t_s), 7):
        tk = r.t_s[k]
        ki = int(math.floor(tk * 1000 + 1e-6))
        if not tr.valid[ki]:
            assert np.isnan(r.error_arcmin[k])
            continue
        j = max(int(math.floor((tk - 0.025) * 120 + 1e-6)), 0)
        src = int(math.floor(j / 120 * 1000 + 1e-6))
        while not tr.valid[src]:
            j -= 1
            src = int(math.floor(j / 120 * 1000 + 1e-6))
        g = [eyes.solve(i, tr.fixation_m[src]) for i in range(2)]
        assert abs(r.error_arcmin[k] - oracle_error_arcmin(eyes, display, tr.fixation_m[ki], g)) < CONTRACT_ARCMIN


def test_extrapolation_beats_hold_on_a_smooth_vergence_trace(setup):
    viewer, display, _ = setup
    t = np.arange(4000) / 1000.0
    D = 1 / 1.2 + 0.8 * np.sin(2 * math.pi * 0.5 * t)  # diopters: 0.33 m .. 0.56 m ... 1.6 D swing
    F = np.stack([0.05 / D, 0 * t, -1.0 / D], -1)
    p = prepare_trace(GazeTrace(t, F, np.full(len(t), "vergence")), viewer)
    res = {s: replay(p, display, display_rate_hz=90, tracker_rate_hz=120, latency_s=0.03, strategy=s).summary()
           for s in ("hold", "extrapolate")}
    assert res["extrapolate"]["mean_jnd"] < 0.5 * res["hold"]["mean_jnd"]
    assert res["hold"]["mean_jnd"] > 0.05


def test_tracker_noise_is_seeded_and_raises_the_error(setup):
    viewer, display, _ = setup
    p = prepare_trace(contract_trace(), viewer)
    kw = dict(display_rate_hz=90, tracker_rate_hz=120, latency_s=0.0, strategy="hold")
    quiet = replay(p, display, **kw).summary()["mean_jnd"]
    a = replay(p, display, tracker_noise_rad=math.radians(0.5), seed=1, **kw).error_arcmin
    b = replay(p, display, tracker_noise_rad=math.radians(0.5), seed=1, **kw).error_arcmin
    c = replay(p, display, tracker_noise_rad=math.radians(0.5), seed=2, **kw).error_arcmin
    assert np.array_equal(a, b, equal_nan=True) and not np.array_equal(a, c, equal_nan=True)
    assert np.nanmean(np.abs(a)) / JND_ARCMIN > 3 * quiet


def _blinky_trace(n=6000, rate=1000.0, seed=0):
    """Smooth gaze with blinks at random places (and one at the start)."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) / rate
    a = 0.3 * np.sin(2 * math.pi * 0.7 * t)
    F = np.stack([np.sin(a), 0.1 * np.cos(3 * t), -np.cos(a)], -1) * (0.5 + 0.3 * np.sin(t))[:, None]
    ev = np.full(n, "pursuit", object)
    for s in np.r_[0, rng.integers(0, n - 200, 8)]:
        F[s:s + 150], ev[s:s + 150] = np.nan, "blink"
    return GazeTrace(t, F, np.array(ev.tolist()))


@pytest.mark.parametrize("tracker_hz, display_hz, latency", [(120.0, 90.0, 0.02), (1000.0, 1000.0, 0.013),
                                                              (333.0, 144.0, 0.0)])
def test_noiseless_hold_renders_with_the_predictors_held_sample(setup, tracker_hz, display_hz, latency):
    """The noiseless hold path finds each frame's sample without the predictor: the same trace
    row as GazePredictor.held_sample, through the tracker's index; and its frames equal those of
    the GC update path, which goes through the predictor (1e-9 arcmin)."""
    from arcal.gaze.replay import _HeldRows, tracker_samples
    from arcal.gaze.strategies import GazePredictor

    viewer, display, _ = setup
    p = prepare_trace(_blinky_trace(), viewer)
    t, _ = p.index(display_hz)
    samples = tracker_samples(p, tracker_hz)
    want = GazePredictor(samples, latency, "hold").held_sample(t)
    rows = p.index(tracker_hz)[1]
    want = want if rows is None else rows[want]
    assert np.array_equal(_HeldRows(p, tracker_hz, latency).rows(t.copy()), want)
    kw = dict(display_rate_hz=display_hz, tracker_rate_hz=tracker_hz, latency_s=latency, strategy="hold")
    p2 = prepare_trace(_blinky_trace(), viewer)
    a = replay(p2, display, **kw)
    assert p2._gaze is None  # the hold path never formed the gaze angles
    b = replay(p2, display, path="gc-update", **kw)
    ok = np.isfinite(a.error_arcmin)
    assert np.array_equal(ok, np.isfinite(b.error_arcmin)) and not ok.all()
    assert np.abs(a.error_arcmin[ok] - b.error_arcmin[ok]).max() < 1e-9


def test_sixty_degree_refusal_at_the_boundary(setup):
    """prepare_trace skips the angles of gazes whose cosines are clearly above cos(60 deg); right at
    the boundary the angles decide: a point needing 60 deg minus a hair is taken, plus a hair refused."""
    from arcal.gaze.replay import _eyes, _gaze_kernel

    viewer, _, _ = setup
    eyes = _eyes(viewer)

    def worst(P):
        P = np.atleast_2d(P)
        out = 0.0
        for C, n0 in eyes:
            ch, sh, cv, sv, _, _ = _gaze_kernel(C, n0, P)
            out = max(out, float(np.abs(np.arctan2(sh, ch)).max()), float(np.abs(np.arctan2(sv, cv)).max()))
        return out

    lim = math.radians(60.0)
    for direction in ((1.0, 0.0), (0.0, 1.0), (-0.7, -0.7)):  # right, up, down-left
        def point(ang):
            return 0.8 * np.array([math.sin(ang) * direction[0], math.sin(ang) * direction[1], -math.cos(ang)])
        lo, hi = 0.5, 1.3  # worst(point(lo)) < lim < worst(point(hi))
        for _ in range(200):
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if worst(point(mid)) <= lim else (lo, mid)
        inside, outside = point(lo), point(hi)
        assert worst(inside) <= lim < worst(outside)
        base = np.array([[0.0, 0.0, -1.0]] * 3)
        F_in, F_out = base.copy(), base.copy()
        F_in[1], F_out[2] = inside, outside
        prepare_trace(GazeTrace([0.0, 0.01, 0.02], F_in, ["fixation"] * 3), viewer)
        with pytest.raises(InputError, match="row 4: the fixated point needs more than 60 deg"):
            prepare_trace(GazeTrace([0.0, 0.01, 0.02], F_out, ["fixation"] * 3), viewer)
    # random points over a wide field: refused exactly where some angle exceeds 60 deg, at the first
    rng = np.random.default_rng(1)
    for _ in range(20):
        az, el = rng.uniform(-1.3, 1.3, 400), rng.uniform(-1.2, 1.2, 400)
        F = rng.uniform(0.3, 3.0, 400)[:, None] * np.c_[np.cos(el) * np.sin(az), np.sin(el), -np.cos(el) * np.cos(az)]
        beyond = [worst(P) > lim for P in F]
        tr = GazeTrace(np.arange(400) / 100, F, ["fixation"] * 400)
        if any(beyond):
            with pytest.raises(InputError, match=f"row {beyond.index(True) + 2}: "):
                prepare_trace(tr, viewer)
        else:
            prepare_trace(tr, viewer)


def test_gaze_angles_are_solved_when_asked(setup):
    viewer, _, eyes = setup
    p = prepare_trace(contract_trace(), viewer)
    assert p._gaze is None
    G = p.gaze_rad
    assert p.gaze_rad is G and np.isnan(G[~p.trace.valid]).all()
    k = 333
    for i in range(2):
        assert G[k, i] == pytest.approx(eyes.solve(i, p.trace.fixation_m[k]), abs=1e-12)
