"""Rendering modes: the one vocabulary of ``arcal predict``, ``arcal score``, the report and the docs.

A mode is three choices (paper Sec. 5-6, DESIGN.md "Rendering modes"):

- the **eye-point policy**: where the renderer puts each eye's centre of projection
  (:data:`EYE_POINT_POLICIES`): ``rotation-center`` (C), ``static`` (N at straight-ahead gaze),
  ``gaze-contingent`` (N(theta) of the tracked gaze, Eq. 2), ``optical-axis`` (N on the line from C
  to the fixation, the model of Konrad et al. 2020);
- the **display the renderer believes in**: the headset's ``datasheet`` display, or the display the
  station ``measured``;
- the **image adjustment**: ``none``, or ``image-separation``: the user shifts the two rendered images
  apart or together until a straight-ahead target at the calibration distance (2 m) lines up in depth
  (the paper's fine-tuning task: "tune the horizontal separation of both virtual images in projection
  matrices", Sec. 5; the centres of projection stay at the static N), or ``ipd-refinement``: the
  same task done with the calibrated eyes' separation as the knob, the setting taken as a measurement
  of the IPD (its sd: the user's stereoacuity over the target's sensitivity to the separation) and
  combined with the calibration's IPD by their variances (:func:`refine_ipd`). Where the virtual
  image sits at the target's distance the task says nothing about the IPD and nothing changes.

========================  ===================  ===========  ==================
mode                      eye points           display      image adjustment
========================  ===================  ===========  ==================
``conventional``          rotation-center      datasheet    none
``static``                static               datasheet    none
``fine-tuned``            static               datasheet    image-separation
``gaze-contingent``       gaze-contingent      datasheet    image-separation
``optical-axis``          optical-axis         datasheet    none
``calibrated``            gaze-contingent      measured     ipd-refinement
========================  ===================  ===========  ==================

In ``arcal predict`` the renderer's eyes are the user's own and its display the true one, so
``conventional`` is the paper's centre-of-rotation model and ``gaze-contingent`` is exact; in
``arcal score`` the renderer's eyes come from the device's IPD setting and the average eye model
(``calibrated``: from the station's SPAAM), its display from the datasheet. :func:`render_config`
builds either from the same definitions, so both commands agree for the same eyes and display.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from arcal.display import Display, VirtualScreen
from arcal.errors import ArcalValueError
from arcal.perception import FIXATION_THRESHOLD_ARCMIN
from arcal.viewer import StereoViewer

__all__ = [
    "EYE_POINT_POLICIES",
    "TRACKED_POLICIES",
    "DISPLAY_SOURCES",
    "ADJUSTMENTS",
    "ModeSpec",
    "MODES",
    "MODE_NAMES",
    "PREDICT_MODES",
    "SCORE_MODES",
    "DEFAULT_CALIBRATION_DISTANCE_M",
    "TrackerSettings",
    "RenderConfig",
    "shifted_display",
    "tune_image_separation",
    "refine_ipd",
    "render_config",
    "build_render_configs",
    "calibrated_viewer",
    "TUNING_NOISE_ARCMIN",
    "mode_spec",
    "mode_label",
    "mode_colour",
]

EYE_POINT_POLICIES = ("rotation-center", "static", "gaze-contingent", "optical-axis")
#: The eye-point policies that follow the eye tracker every frame (its noise and latency apply).
TRACKED_POLICIES = ("gaze-contingent", "optical-axis")
#: The displays a renderer may believe in: the headset's datasheet, or the station's measurement.
DISPLAY_SOURCES = ("datasheet", "measured")
#: The image adjustments (module docstring).
ADJUSTMENTS = ("none", "image-separation", "ipd-refinement")
#: The paper's fine-tuning distance (Sec. 6): 2 m.
DEFAULT_CALIBRATION_DISTANCE_M = 2.0


@dataclass(frozen=True)
class ModeSpec:
    """One rendering mode, the one place it is defined: its three choices (module docstring), which
    say how :func:`render_config` and :func:`build_render_configs` build its renderer, and how the
    report and the plots show it (``label``, ``colour``). A new mode is one entry of :data:`MODES`."""

    name: str
    eye_points: str  # one of EYE_POINT_POLICIES
    display: str  # one of DISPLAY_SOURCES; 'measured': eyes and display from the calibration file
    adjustment: str  # one of ADJUSTMENTS
    label: str  # for legends and tables: the name, with the paper's abbreviation where it has one
    colour: str  # matplotlib colour of its lines in the report's and the sweeps' plots
    summary: str

    def __post_init__(self):
        for value, allowed, what in ((self.eye_points, EYE_POINT_POLICIES, "eye-point policy"),
                                     (self.display, DISPLAY_SOURCES, "display"),
                                     (self.adjustment, ADJUSTMENTS, "image adjustment")):
            if value not in allowed:
                raise ArcalValueError(f"mode {self.name!r}: unknown {what} {value!r}; choose from {', '.join(allowed)}")

    @property
    def tracked(self) -> bool:
        """Whether it needs an eye tracker every frame (its eye points follow the gaze)."""
        return self.eye_points in TRACKED_POLICIES

    @property
    def from_calibration(self) -> bool:
        """Whether its renderer assumes the calibration file's eyes and display (else the device's
        IPD setting, the average eye and the datasheet display)."""
        return self.display == "measured"


MODES = {
    m.name: m
    for m in (
        ModeSpec("conventional", "rotation-center", "datasheet", "none", "conventional", "tab:red",
                 "what an SDK does: centres of rotation at the device's IPD setting"),
        ModeSpec("static", "static", "datasheet", "none", "static", "tab:brown",
                 "no-parallax points of straight-ahead gaze, no tuning"),
        ModeSpec("fine-tuned", "static", "datasheet", "image-separation", "fine-tuned (FT)", "tab:orange",
                 "static no-parallax points, image separation tuned by the user at 2 m (the paper's FT)"),
        ModeSpec("gaze-contingent", "gaze-contingent", "datasheet", "image-separation", "gaze-contingent (GC)",
                 "tab:green", "fine-tuned, with N(theta) of the tracked gaze every frame (the paper's GC)"),
        ModeSpec("optical-axis", "optical-axis", "datasheet", "none", "optical-axis", "tab:purple",
                 "N on the line from C to the fixation (optical-axis eye, Konrad et al. 2020)"),
        ModeSpec("calibrated", "gaze-contingent", "measured", "ipd-refinement", "calibrated", "tab:blue",
                 "the station's measured display and SPAAM centres, N(theta) through the eye model; the IPD "
                 "refined by the user's 2 m alignment where it carries information"),
    )
}
MODE_NAMES = tuple(MODES)
#: Modes ``arcal predict`` can evaluate (``calibrated`` needs a calibration file: ``arcal score``).
PREDICT_MODES = tuple(m for m in MODES if not MODES[m].from_calibration)
#: The modes ``arcal score`` and ``arcal demo`` report by default.
SCORE_MODES = ("conventional", "fine-tuned", "gaze-contingent", "calibrated")


def mode_spec(name: str) -> ModeSpec:
    """The :class:`ModeSpec` of a mode's name (:class:`~arcal.errors.ArcalValueError` naming the modes
    for any other)."""
    try:
        return MODES[name]
    except KeyError:
        raise ArcalValueError(f"unknown rendering mode {name!r}; choose from {', '.join(MODE_NAMES)}") from None


def mode_label(name: str) -> str:
    """A mode's label for legends and tables; a name outside :data:`MODES` as it is."""
    return MODES[name].label if name in MODES else name


def mode_colour(name: str) -> str | None:
    """A mode's plot colour; None (the plot's next colour) for a name outside :data:`MODES`."""
    return MODES[name].colour if name in MODES else None


@dataclass(frozen=True)
class TrackerSettings:
    """The eye tracker of the gaze-contingent modes: noise (sd per angle), latency, gaze speed."""

    noise_rad: float = math.radians(0.3)
    latency_s: float = 0.0
    gaze_speed_rad_s: float = 0.0


#: A perfect tracker (``arcal predict``; tests).
NO_TRACKER_NOISE = TrackerSettings(0.0, 0.0, 0.0)


@dataclass(frozen=True)
class RenderConfig:
    """What a renderer assumes: the input of the renderer and of the analytic scorer.

    ``display`` is the display the renderer draws for, after the mode's image adjustment (``None``:
    screens at optical infinity, where the adjustment is ``image_shift_tan``, in normalised image
    coordinates, x / -z); ``viewer`` the eyes it assumes; ``eye_points`` the policy
    (:data:`EYE_POINT_POLICIES`).
    """

    mode: str
    display: Display | None
    viewer: StereoViewer
    eye_points: str
    tracker_noise_rad: float = 0.0
    tracker_latency_s: float = 0.0
    gaze_speed_rad_s: float = 0.0
    image_shift_m: float = 0.0
    image_shift_tan: float = 0.0
    notes: tuple = field(default=())

    def __post_init__(self):
        if self.eye_points not in EYE_POINT_POLICIES:
            raise ArcalValueError(f"unknown eye-point policy {self.eye_points!r}; choose from {', '.join(EYE_POINT_POLICIES)}")

    @property
    def follows_tracker(self) -> bool:
        """Whether its eye points follow the eye tracker (:data:`TRACKED_POLICIES`): only then do the
        tracker's noise and latency change them."""
        return self.eye_points in TRACKED_POLICIES

    def points_m(self, true_gaze_rad, fixation_m=None, rng=None) -> np.ndarray:
        """(..., 2, 3) eye points for the user's true gaze ``[[th, tv], [th, tv]]`` (radians) of a
        fixation ``fixation_m`` (needed by ``optical-axis``). Tracker noise needs ``rng``."""
        if self.eye_points == "rotation-center":
            pts = self.viewer.centers_m
        elif self.eye_points == "static":
            pts = self.viewer.static_points_m()
        elif self.eye_points == "optical-axis":
            if fixation_m is None:
                raise ArcalValueError("the optical-axis policy needs the fixation point")
            P = np.asarray(fixation_m, float)
            if self.tracker_noise_rad > 0:
                P = _perturb_fixation(P, self.viewer, self.tracker_noise_rad, rng)
            return self.viewer.with_gaze_axis("optical").no_parallax_points_m(P)
        else:
            g = np.array(true_gaze_rad, float)
            if self.tracker_latency_s > 0 and self.gaze_speed_rad_s > 0:
                # the gaze arrived from straight ahead; the tracker reports it latency_s late
                lag = self.gaze_speed_rad_s * self.tracker_latency_s
                norm = np.linalg.norm(g, axis=-1, keepdims=True)
                g = g - np.where(norm > 0, g / np.maximum(norm, 1e-300) * np.minimum(lag, norm), 0.0)
            if self.tracker_noise_rad > 0:
                if rng is None:
                    raise ArcalValueError("tracker noise needs a random generator")
                g = g + rng.normal(0.0, self.tracker_noise_rad, size=g.shape)
            return self.viewer.no_parallax_points_for_gaze_m(g)
        shape = np.shape(true_gaze_rad)[:-2] if true_gaze_rad is not None else ()
        return np.array(np.broadcast_to(pts, shape + (2, 3)))


def _perturb_fixation(P, viewer, noise_rad, rng):
    """The fixation an optical-axis renderer infers from a noisy tracker: the cyclopean ray turned
    by the noise, at the same distance."""
    if rng is None:
        raise ArcalValueError("tracker noise needs a random generator")
    o = viewer.static_points_m().mean(axis=0)
    w = P - o
    r = np.linalg.norm(w, axis=-1, keepdims=True)
    dh, dv = rng.normal(0.0, noise_rad, size=(2,) + P.shape[:-1])
    az = np.arctan2(w[..., 0], -w[..., 2]) + dh
    el = np.arcsin(np.clip(w[..., 1] / r[..., 0], -1, 1)) + dv
    return o + r * np.stack([np.sin(az) * np.cos(el), np.sin(el), -np.cos(az) * np.cos(el)], -1)


def shifted_display(display: Display, shift_m: float) -> Display:
    """The display with its two screens moved apart by ``shift_m`` along the headset's x (left
    -shift/2, right +shift/2): what changing the rendered images' separation does, as the renderer
    sees it (a positive shift moves the left image right and the right image left on the real
    screens: nearer content)."""
    out = []
    for sx, scr in ((-0.5, display.left), (0.5, display.right)):
        out.append(VirtualScreen(scr.center_m + np.array([sx * shift_m, 0.0, 0.0]), scr.R_head_screen, scr.width_px,
                                 scr.height_px, scr.pitch_m))
    return Display(*out)


def _error_at_calibration_target(cfg: RenderConfig, true_viewer: StereoViewer, true_display, P) -> float:
    from arcal.vergence import rendered_vergence_error_arcmin

    gaze, N = true_viewer.gaze(P)
    E = cfg.points_m(gaze, P)
    return float(rendered_vergence_error_arcmin(E, P, N, believed=cfg.display, shown=true_display,
                                                image_shift_tan=cfg.image_shift_tan))


def tune_image_separation(cfg: RenderConfig, true_viewer: StereoViewer, true_display: Display | None, *,
                          calibration_distance_m: float = DEFAULT_CALIBRATION_DISTANCE_M,
                          residual_arcmin: float = 0.0) -> RenderConfig:
    """The fine-tuning task: the image separation that makes a straight-ahead target at the
    calibration distance line up in depth for the true eyes fixating it (with a perfect tracker).

    Returns ``cfg`` with the adjustment applied (``display`` shifted by ``image_shift_m``; at
    optical infinity ``image_shift_tan``). The rendered vergence is monotonic in the shift; Brent's
    method finds the root within +-0.05 d of shift (2.9 deg) to 1e-14 m per 0.05 m of span.

    ``residual_arcmin``: where the person stops, as a vergence error left at the calibration target
    (a person cannot tune below their stereoacuity; :func:`build_render_configs` draws it). Where the screen passes through the target, every
    shift is exact for that target and none is applied.
    """
    from scipy.optimize import brentq

    if not (calibration_distance_m > 0 and math.isfinite(calibration_distance_m)):
        raise ArcalValueError("calibration distance must be positive and finite")
    P = np.array([0.0, 0.0, -calibration_distance_m])
    exact = replace(cfg, tracker_noise_rad=0.0, tracker_latency_s=0.0)
    r = float(residual_arcmin)
    if not np.isfinite(r):
        raise ArcalValueError("the tuning residual must be finite")
    if cfg.display is None:
        def err(s):
            return _error_at_calibration_target(replace(exact, image_shift_tan=s), true_viewer, None, P) - r
    else:
        def err(s):
            return _error_at_calibration_target(replace(exact, display=shifted_display(cfg.display, s)),
                                                true_viewer, true_display, P) - r
    # search +-0.05 (2.9 deg) of image shift: metres on a screen at distance d, x / -z at infinity
    span = 0.05 if cfg.display is None else 0.05 * max(float(abs(cfg.display.left.distance_from(np.zeros(3)))), 1e-3)
    e0 = err(0.0)
    if e0 == 0.0:
        return cfg
    elo, ehi = err(-span), err(span)
    if not elo * ehi < 0:
        raise ArcalValueError("fine-tuning found no image separation within 2.9 deg that aligns the calibration target")
    s = float(brentq(err, -span, span, xtol=1e-14 * max(span / 0.05, 1.0), rtol=4 * np.finfo(float).eps, maxiter=200))
    if cfg.display is None:
        return replace(cfg, image_shift_tan=s)
    return replace(cfg, display=shifted_display(cfg.display, s), image_shift_m=s)


def _with_separation(viewer: StereoViewer, delta_m: float) -> StereoViewer:
    """The eyes moved apart by ``delta_m`` (left -delta/2, right +delta/2 along head x)."""
    return StereoViewer(viewer.centers_m + np.array([[-delta_m / 2, 0.0, 0.0], [delta_m / 2, 0.0, 0.0]]), viewer.models)


#: The calibrated mode's separation knob reaches +-5 mm (a larger setting means the calibration failed).
MAX_REFINEMENT_M = 5e-3
#: The IPD's 1-sd effect at the 2 m target below which its alignment is not taken as a measurement of
#: the IPD: 5 JND (~1 arcmin). On a 0.7 m display an IPD sd of 0.6 mm is 1.9 arcmin there; on a 2 m
#: display (d within its 1.5 % tolerance) 0.01 arcmin, below every other error source.
INFORMATIVE_ARCMIN = 5 * FIXATION_THRESHOLD_ARCMIN


def refine_ipd(cfg: RenderConfig, true_viewer: StereoViewer, true_display: Display, *, ipd_sd_m: float,
               calibration_distance_m: float = DEFAULT_CALIBRATION_DISTANCE_M, residual_arcmin: float = 0.0,
               tuning_sd_arcmin: float = None) -> RenderConfig:
    """The calibrated mode's last step: the user aligns the straight-ahead target at the calibration
    distance with the eyes' separation as the knob (``residual_arcmin`` left, as in
    :func:`tune_image_separation`); the setting is a measurement of the separation with sd
    ``tuning_sd_arcmin / |k|`` (k: the target's vergence error per metre of separation), combined
    with the calibration's (``ipd_sd_m``) by inverse variances: the eyes move by ``w * delta`` with
    ``w = sd_cal^2 / (sd_cal^2 + sd_tune^2)``. The error is linear in the separation over the
    millimetres involved; the setting is found by two Newton steps (its second-order error is
    below 1e-9 arcmin at 1 mm). ``cfg`` unchanged where the task carries too little information
    (``|k| ipd_sd`` below :data:`INFORMATIVE_ARCMIN`, a fixed 5 JND whatever ``tuning_sd_arcmin``:
    the setting also absorbs every other error at the target, so the IPD's share must dominate
    it; the screen at the target's distance is the extreme case), or without a calibration sd."""
    sd_t = TUNING_NOISE_ARCMIN if tuning_sd_arcmin is None else float(tuning_sd_arcmin)
    if not (ipd_sd_m and math.isfinite(ipd_sd_m) and ipd_sd_m > 0) or cfg.display is None:
        return cfg
    P = np.array([0.0, 0.0, -calibration_distance_m])
    exact = replace(cfg, tracker_noise_rad=0.0, tracker_latency_s=0.0)

    def err(delta):
        return _error_at_calibration_target(replace(exact, viewer=_with_separation(cfg.viewer, delta)), true_viewer,
                                            true_display, P)

    h = 1e-4
    k = (err(h) - err(-h)) / (2 * h)  # arcmin per metre of separation
    # the alignment measures the IPD only where the IPD's uncertainty dominates the target's error:
    # its effect there must reach INFORMATIVE_ARCMIN (5 JND); elsewhere (a virtual image near the
    # target's distance) the setting would absorb every other error source and is not taken
    if not (math.isfinite(k) and abs(k) * ipd_sd_m >= INFORMATIVE_ARCMIN):
        return replace(cfg, notes=cfg.notes + (f"IPD not refined: the {calibration_distance_m:g} m alignment carries "
                                               "too little information about it here",))
    delta = (residual_arcmin - err(0.0)) / k
    delta += (residual_arcmin - err(delta)) / k
    if not abs(delta) <= MAX_REFINEMENT_M:
        return replace(cfg, notes=cfg.notes + (f"IPD not refined: the alignment asked for {delta * 1e3:+.1f} mm, beyond "
                                               f"the knob's +-{MAX_REFINEMENT_M * 1e3:g} mm",))
    sd_tune = sd_t / abs(k) if sd_t > 0 else 0.0
    w = ipd_sd_m ** 2 / (ipd_sd_m ** 2 + sd_tune ** 2)
    note = (f"IPD refined by the user's {calibration_distance_m:g} m alignment: {w * delta * 1e3:+.3f} mm "
            f"(setting {delta * 1e3:+.3f} mm, sd {sd_tune * 1e3:.3f} mm, weight {w:.2f})")
    return replace(cfg, viewer=_with_separation(cfg.viewer, w * delta), notes=cfg.notes + (note,))


def render_config(mode: str, *, viewer: StereoViewer, display: Display | None, true_viewer: StereoViewer,
                  true_display: Display | None, tracker: TrackerSettings = NO_TRACKER_NOISE,
                  calibration_distance_m: float = DEFAULT_CALIBRATION_DISTANCE_M, notes: tuple = (),
                  tuning_residual_arcmin: float = 0.0, ipd_sd_m: float | None = None,
                  tuning_sd_arcmin: float | None = None) -> RenderConfig:
    """The renderer's configuration for ``mode``, from the eyes (``viewer``) and display it assumes.

    ``true_viewer``/``true_display`` are used only by the image adjustment (the user aligns a
    target by looking at it, to within ``tuning_residual_arcmin``); ``true_viewer=None`` skips the
    calibrated mode's refinement (a prediction made before the user aligns anything).
    ``display=None``: screens at optical infinity. ``ipd_sd_m``: the calibration's IPD sd, for
    ``ipd-refinement``.
    """
    spec = mode_spec(mode)
    cfg = RenderConfig(mode, display, viewer, spec.eye_points, notes=tuple(notes))
    if spec.tracked:
        cfg = replace(cfg, tracker_noise_rad=tracker.noise_rad, tracker_latency_s=tracker.latency_s,
                      gaze_speed_rad_s=tracker.gaze_speed_rad_s)
    if spec.adjustment == "image-separation":
        cfg = tune_image_separation(cfg, true_viewer, true_display, calibration_distance_m=calibration_distance_m,
                                    residual_arcmin=tuning_residual_arcmin)
        shift = (f"{cfg.image_shift_m * 1e3:+.3f} mm" if display is not None
                 else f"{math.degrees(math.atan(cfg.image_shift_tan)) * 60:+.3f} arcmin")
        left = f", left at {tuning_residual_arcmin:+.3f} arcmin" if tuning_residual_arcmin else ""
        cfg = replace(cfg, notes=cfg.notes + (f"image separation tuned at {calibration_distance_m:g} m: {shift}{left}",))
    elif spec.adjustment == "ipd-refinement" and true_viewer is not None:
        cfg = refine_ipd(cfg, true_viewer, true_display, ipd_sd_m=ipd_sd_m, calibration_distance_m=calibration_distance_m,
                         residual_arcmin=tuning_residual_arcmin, tuning_sd_arcmin=tuning_sd_arcmin)
    return cfg


#: The sd of a person's fine-tuning residual: their stereoacuity, 1 JND at the fixated target
#: (Didyk et al. 2011 at 0.4 cpd, 0.199 arcmin): a person stops adjusting where they no longer see
#: a difference. An assumption about the method of adjustment (its settings scatter by about the
#: discrimination threshold), stated in docs/scoring.md.
TUNING_NOISE_ARCMIN = FIXATION_THRESHOLD_ARCMIN


def calibrated_viewer(calibration: dict) -> StereoViewer:
    """The eyes a calibration describes (:func:`arcal.calfile.load_calibration`'s dict): the SPAAM
    centres of rotation with the eye model the fits assumed."""
    from arcal.eye import EyeModel

    model = EyeModel(calibration["nc_m"], *calibration["alpha_rad"])
    return StereoViewer(calibration["centers_m"], (model, model))


def build_render_configs(modes, *, nominal: Display, true_viewer: StereoViewer, true_display: Display,
                         ipd_setting_m: float, calibration: dict | None = None,
                         tracker: TrackerSettings = TrackerSettings(),
                         calibration_distance_m: float = DEFAULT_CALIBRATION_DISTANCE_M,
                         eye_model=None, tuning_noise_arcmin: float = 0.0, rng=None) -> dict[str, RenderConfig]:
    """RenderConfigs of ``arcal score`` for ``modes``: the datasheet modes assume the device's IPD
    setting with the average eye (``eye_model``) and the ``nominal`` display; ``calibrated`` assumes
    ``calibration`` (:func:`arcal.calfile.load_calibration`'s dict: measured display, SPAAM centres,
    eye model). A mode that cannot be built (no calibration) is left out. Each tuned mode's user
    stops within a residual drawn from N(0, ``tuning_noise_arcmin``) (``rng`` needed when > 0)."""
    from arcal.eye import EyeModel

    if tuning_noise_arcmin and rng is None:
        raise ArcalValueError("tuning noise needs a random generator")

    avg = eye_model or EyeModel()
    device = StereoViewer.from_ipd(ipd_setting_m, avg)
    out = {}
    for mode in modes:
        spec = mode_spec(mode)
        if spec.from_calibration:
            if calibration is None or calibration.get("display") is None:
                continue
            notes = ("measured display", "SPAAM centres of rotation")
            residual = float(rng.normal(0.0, tuning_noise_arcmin)) if tuning_noise_arcmin else 0.0
            ipd_sd = (calibration.get("raw") or {}).get("ipd_sd_mm")
            if (calibration.get("raw") or {}).get("near_field"):
                # the wearer's near-field step set the IPD where it shows: no 2 m alignment at use
                ipd_sd = None
                notes = notes + ("IPD and eye points from the near-field step (no 2 m alignment)",)
            cfg = render_config(mode, viewer=calibrated_viewer(calibration), display=calibration["display"], true_viewer=true_viewer,
                                true_display=true_display, tracker=tracker, notes=notes,
                                calibration_distance_m=calibration_distance_m, tuning_residual_arcmin=residual,
                                ipd_sd_m=None if ipd_sd is None else float(ipd_sd) * 1e-3,
                                tuning_sd_arcmin=tuning_noise_arcmin)
        else:
            notes = (f"device IPD setting {ipd_setting_m * 1e3:.2f} mm", "datasheet display")
            residual = 0.0
            if spec.adjustment != "none" and tuning_noise_arcmin:
                residual = float(rng.normal(0.0, tuning_noise_arcmin))
            cfg = render_config(mode, viewer=device, display=nominal, true_viewer=true_viewer,
                                true_display=true_display, tracker=tracker,
                                calibration_distance_m=calibration_distance_m, notes=notes,
                                tuning_residual_arcmin=residual)
        if spec.tracked:
            cfg = replace(cfg, notes=cfg.notes + (_tracker_note(tracker),))
        out[mode] = cfg
    return out


def _tracker_note(t: TrackerSettings) -> str:
    return (f"eye tracker noise {math.degrees(t.noise_rad):.2g} deg, latency {t.latency_s * 1e3:g} ms"
            + (f" at {math.degrees(t.gaze_speed_rad_s):g} deg/s" if t.gaze_speed_rad_s else ""))
