"""The no-parallax distance NC from the Bingham experiment (paper Sec. 3, Eq. 1).

Setup: a half surface at distance L1 and an LCD at L2 from the eye's centre of rotation; the
observer fixates a target at angle theta, which moves the no-parallax point sideways and reveals
an extent E of the LCD behind the half surface's edge. Eq. 1::

    NC = E L1 / ((L2 - L1) sin theta + E cos theta)
    E  = NC (L2 - L1) sin theta / (L1 - NC cos theta)        (its inverse)

In the experiment the red region of the LCD is shifted by ``extent_px`` pixels (of pitch p) from
the centreline position; the observer detects it (2AFC against an all-white control) while the
shift is smaller than the revealed extent. The threshold is the shift at 75 % correct on the fitted
psychometric function (psignifit, guess rate 0.5). Detection falls as the shift grows, so the fit
runs on the negated shift (psignifit's sigmoids rise with the stimulus).

psignifit is GPL-3.0-or-later and optional (``arcal[psychophysics]``); it is imported only here,
inside the functions that fit.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import asdict, dataclass

import numpy as np

from arcal.errors import ArcalValueError, DegenerateError, InputError

__all__ = [
    "BinghamSetup",
    "PAPER_SETUP",
    "nc_from_extent_m",
    "extent_from_nc_m",
    "aggregate_trials",
    "NoParallaxFit",
    "fit_trials",
    "SimulatedObserver",
    "FIRST_BLOCK_LEVELS_PX",
    "second_block_levels_px",
    "run_schedule",
    "load_setup",
]


@dataclass(frozen=True)
class BinghamSetup:
    """The experiment's geometry and far display (paper defaults)."""

    l1_m: float = 0.5
    l2_m: float = 1.0
    theta_rad: float = math.radians(30.0)
    pitch_m: float = 0.069e-3
    width_px: int = 1920
    height_px: int = 1080

    def __post_init__(self):
        for name in ("l1_m", "l2_m", "theta_rad", "pitch_m"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ArcalValueError(f"{name} must be a positive number, got {v!r}")
        if not self.l2_m > self.l1_m:
            raise ArcalValueError(f"L2 ({self.l2_m} m) must be farther than L1 ({self.l1_m} m)")
        if not self.theta_rad < math.pi / 2:
            raise ArcalValueError("theta must be below 90 deg")
        if int(self.width_px) < 1 or int(self.height_px) < 1:
            raise ArcalValueError("display resolution must be positive")

    def extent_px_to_m(self, extent_px):
        return np.asarray(extent_px, float) * self.pitch_m

    def as_dict(self) -> dict:
        d = asdict(self)
        d["theta_deg"] = math.degrees(d.pop("theta_rad"))
        d["pitch_mm"] = d.pop("pitch_m") * 1e3
        return d


PAPER_SETUP = BinghamSetup()


def nc_from_extent_m(extent_m, setup: BinghamSetup = PAPER_SETUP):
    """Eq. 1: revealed extent E (metres) -> NC (metres). Broadcasts."""
    E = np.asarray(extent_m, float)
    s, c = math.sin(setup.theta_rad), math.cos(setup.theta_rad)
    den = (setup.l2_m - setup.l1_m) * s + E * c
    if np.any(den <= 0):
        raise DegenerateError("Eq. 1 is undefined for this extent (denominator <= 0)")
    return E * setup.l1_m / den


def extent_from_nc_m(nc_m, setup: BinghamSetup = PAPER_SETUP):
    """Inverse of Eq. 1: NC (metres) -> revealed extent E (metres). Broadcasts."""
    nc = np.asarray(nc_m, float)
    s, c = math.sin(setup.theta_rad), math.cos(setup.theta_rad)
    den = setup.l1_m - nc * c
    if np.any(den <= 0):
        raise DegenerateError("NC too large for this setup (L1 - NC cos theta <= 0)")
    return nc * (setup.l2_m - setup.l1_m) * s / den


def load_setup(path) -> BinghamSetup:
    """A setup TOML: keys ``l1``, ``l2`` (lengths), ``theta`` (angle), ``pitch`` (length), all with
    units as strings, and ``width_px``, ``height_px``; any key may be left out (paper default)."""
    from arcal.tabular import read_toml
    from arcal.units import parse_angle_rad, parse_length_m

    raw = read_toml(path, field="--setup")
    allowed = {"l1", "l2", "theta", "pitch", "width_px", "height_px"}
    extra = sorted(set(raw) - allowed)
    if extra:
        raise InputError(f"unknown key(s) {', '.join(extra)}; allowed: {', '.join(sorted(allowed))}", source=str(path), field=extra[0])
    kw = {}
    try:
        for key, name, parse in (("l1", "l1_m", parse_length_m), ("l2", "l2_m", parse_length_m),
                                 ("theta", "theta_rad", parse_angle_rad), ("pitch", "pitch_m", parse_length_m)):
            if key in raw:
                kw[name] = parse(str(raw[key]), name=key)
    except ArcalValueError as exc:
        raise InputError(str(exc), source=str(path)) from None
    for key in ("width_px", "height_px"):
        if key in raw:
            if not isinstance(raw[key], int) or raw[key] < 1:
                raise InputError("must be a positive integer", source=str(path), field=key)
            kw[key] = raw[key]
    try:
        return BinghamSetup(**kw)
    except ArcalValueError as exc:
        raise InputError(str(exc), source=str(path)) from None


def aggregate_trials(extent_px, n_correct, n_total) -> np.ndarray:
    """Pool trials by level: (k, 3) array ``[extent_px, n_correct, n_total]``, sorted by extent."""
    e = np.asarray(extent_px, float)
    k = np.asarray(n_correct, float)
    n = np.asarray(n_total, float)
    levels = np.unique(e)
    out = np.array([[lv, k[e == lv].sum(), n[e == lv].sum()] for lv in levels])
    return out


@dataclass(frozen=True)
class NoParallaxFit:
    """A psignifit 2AFC fit and the NC it implies (extents in display pixels, NC in mm)."""

    threshold_px: float
    threshold_ci_px: tuple[float, float]
    nc_mm: float
    nc_ci_mm: tuple[float, float]
    width_px: float
    lapse: float
    data: np.ndarray  # (k, 3): extent_px, n_correct, n_total
    warnings: tuple[str, ...]
    ci_level: float
    threshold_unscaled_px: float  # psignifit's threshold parameter (50 % of the unscaled sigmoid)

    def as_dict(self) -> dict:
        return {
            "threshold_px": self.threshold_px,
            "threshold_ci_px": list(self.threshold_ci_px),
            "nc_mm": self.nc_mm,
            "nc_ci_mm": list(self.nc_ci_mm),
            "ci_level": self.ci_level,
            "width_px": self.width_px,
            "lapse_rate": self.lapse,
            "n_trials": int(self.data[:, 2].sum()),
            "n_levels": int(len(self.data)),
            "warnings": list(self.warnings),
        }

    def proportion_correct(self, extent_px):
        """The fitted psychometric function at ``extent_px`` (psignifit's 'norm' sigmoid)."""
        from scipy.stats import norm

        sd = self.width_px / (norm.ppf(0.95) - norm.ppf(0.05))
        z = (self.threshold_unscaled_px - np.asarray(extent_px, float)) / sd
        return 0.5 + (0.5 - self.lapse) * norm.cdf(z)


def _psignifit():
    try:
        from psignifit import psignifit
    except ImportError:
        raise InputError(
            "psignifit is not installed; install the optional extra: pip install 'arcal[psychophysics]'",
            field="psignifit",
        ) from None
    return psignifit


def fit_trials(data, setup: BinghamSetup = PAPER_SETUP, *, ci_level: float = 0.95) -> NoParallaxFit:
    """Fit a 2AFC psychometric function (psignifit, guess rate 0.5) to pooled trials.

    Parameters
    ----------
    data : (k, 3) float
        ``[extent_px, n_correct, n_total]`` per level (:func:`aggregate_trials`).

    Returns the 75 %-correct threshold (psignifit's ``threshold(0.75)`` on the scaled curve, which
    accounts for lapses) with its interval, and NC by Eq. 1.
    """
    data = np.asarray(data, float)
    if data.ndim != 2 or data.shape[1] != 3:
        raise ArcalValueError("trial data must be (k, 3): extent_px, n_correct, n_total")
    if len(data) < 3:
        raise DegenerateError(f"need at least 3 distinct extents to fit a psychometric function, got {len(data)}")
    if np.any(data[:, 1] > data[:, 2]) or np.any(data[:, 2] <= 0):
        raise ArcalValueError("each level needs n_total > 0 and n_correct <= n_total")
    pc = data[:, 1] / data[:, 2]
    if pc.min() > 0.75 or pc.max() < 0.75:
        notes = ["the data never cross 75 % correct: the threshold lies outside the tested extents"]
    else:
        notes = []
    psignifit = _psignifit()
    stim = np.column_stack([-data[:, 0], data[:, 1], data[:, 2]])
    caught = []
    with warnings.catch_warnings(record=True) as wlist:
        warnings.simplefilter("always")
        res = psignifit(stim, experiment_type="2AFC", verbose=False)
        caught = [str(w.message).split("\n")[0].strip() for w in wlist]
    th, ci = res.threshold(0.75)
    key = min(ci, key=lambda k: abs(float(k) - ci_level))
    lo, hi = ci[key]
    thr_px = -float(th)
    ci_px = (-float(hi), -float(lo))
    est = res.parameter_estimate
    E = setup.extent_px_to_m(np.array([thr_px, *ci_px]))
    nc = nc_from_extent_m(np.maximum(E, 0.0), setup) * 1e3
    fit = NoParallaxFit(
        threshold_px=thr_px,
        threshold_ci_px=ci_px,
        nc_mm=float(nc[0]),
        nc_ci_mm=(float(nc[1]), float(nc[2])),
        width_px=float(est["width"]),
        lapse=float(est["lambda"]),
        data=data,
        warnings=tuple(notes + caught),
        ci_level=float(key),
        threshold_unscaled_px=-float(est["threshold"]),
    )
    return fit


# -- simulated observers and the paper's schedule ----------------------------------------------

#: First block (paper Sec. 3): 6 evenly spaced extents from 20 to 80 px.
FIRST_BLOCK_LEVELS_PX = np.linspace(20.0, 80.0, 6)


@dataclass(frozen=True)
class SimulatedObserver:
    """An observer whose 75 %-correct extent is the one Eq. 1 gives for ``nc_m``.

    ``P(correct | e) = 0.5 + (0.5 - lapse) Phi((m - e) / sd)`` with ``sd`` from ``width_px``
    (psignifit's width: the 5 %-95 % span of the sigmoid) and ``m`` chosen so that
    ``P(correct | E(nc)) = 0.75`` exactly.
    """

    nc_m: float = 7.29e-3
    lapse: float = 0.02
    width_px: float = 25.0
    setup: BinghamSetup = PAPER_SETUP

    def __post_init__(self):
        if not (0 <= self.lapse < 0.25):
            raise ArcalValueError("lapse rate must be in [0, 0.25)")
        if not self.width_px > 0:
            raise ArcalValueError("width must be > 0 px")

    @property
    def threshold_px(self) -> float:
        return float(extent_from_nc_m(self.nc_m, self.setup) / self.setup.pitch_m)

    def p_correct(self, extent_px):
        from scipy.stats import norm

        sd = self.width_px / (norm.ppf(0.95) - norm.ppf(0.05))
        m = self.threshold_px + sd * norm.ppf(0.25 / (0.5 - self.lapse))
        return 0.5 + (0.5 - self.lapse) * norm.cdf((m - np.asarray(extent_px, float)) / sd)

    def respond(self, extent_px, rng) -> np.ndarray:
        """One 2AFC answer per extent: 1 correct, 0 wrong."""
        return (rng.random(np.shape(extent_px)) < self.p_correct(extent_px)).astype(int)


def second_block_levels_px(levels_px, p_correct, *, n: int = 6) -> np.ndarray:
    """The paper's second block: ``n`` evenly spaced extents between the first-block extents where
    the observer was below 90 % and above 60 % correct.

    Where no level falls in that band, the span brackets the crossing of 75 %: the last level above
    and the first below it (or the whole first-block range if the data never cross).
    """
    lv = np.asarray(levels_px, float)
    pc = np.asarray(p_correct, float)
    order = np.argsort(lv)
    lv, pc = lv[order], pc[order]
    band = lv[(pc < 0.9) & (pc > 0.6)]
    if band.size >= 2:
        lo, hi = band.min(), band.max()
    else:
        above = np.nonzero(pc >= 0.75)[0]
        below = np.nonzero(pc < 0.75)[0]
        if above.size and below.size and below.max() > above.min():
            i = above[above < below.max()].max() if np.any(above < below.max()) else above.min()
            j = below[below > i].min()
            lo, hi = lv[i], lv[j]
        else:
            lo, hi = lv.min(), lv.max()
        if band.size == 1:
            lo, hi = min(lo, band[0]), max(hi, band[0])
    if hi - lo < 1e-9:
        step = np.diff(lv).min() if lv.size > 1 else 10.0
        lo, hi = lo - step / 2, hi + step / 2
    return np.linspace(lo, hi, n)


def run_schedule(observer: SimulatedObserver, rng, *, repeats_per_level: int = 5, n_levels: int = 6):
    """Simulate the paper's two blocks; returns trial rows ``(extent_px, correct, block)``."""
    rows = []
    first = np.repeat(FIRST_BLOCK_LEVELS_PX if n_levels == 6 else np.linspace(20, 80, n_levels), repeats_per_level)
    rng.shuffle(first)
    r1 = observer.respond(first, rng)
    rows += [(float(e), int(c), 1) for e, c in zip(first, r1)]
    agg = aggregate_trials(first, r1, np.ones_like(r1))
    second_levels = second_block_levels_px(agg[:, 0], agg[:, 1] / agg[:, 2], n=n_levels)
    second = np.repeat(second_levels, repeats_per_level)
    rng.shuffle(second)
    r2 = observer.respond(second, rng)
    rows += [(float(e), int(c), 2) for e, c in zip(second, r2)]
    return rows
