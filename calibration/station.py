"""The station pipeline, once: camera -> display -> eyes, each stage returning a typed result.

- :func:`camera_stage` -> :class:`CameraResult`: the station camera's mrcal model and its residuals.
- :func:`display_stage` (a capture's display views through that camera) or
  :func:`display_from_file` (a ``display.json``, or a reference session's screens) ->
  :class:`DisplayResult`: the display, per-eye screens, their covariances, the fit's residuals.
- :func:`eye_stage` -> :class:`EyeCalibration`: per-eye SPAAM fits (:class:`EyeResult`), the model
  chosen and why, the centres of rotation, the IPD, with the total uncertainty
  (:func:`calibration.uncertainty.with_total_uncertainty` -> :class:`TotalUncertainty`) and the eye
  prior (:func:`calibration.posterior.with_eye_prior` -> :class:`EyePosterior`) applied. Both are
  pure: they return a new result.

``arcal calibrate display/spaam``, ``arcal demo``, ``arcal sweep``'s tasks and
``tools/error_budget_sweep.py`` call these stages. :meth:`EyeCalibration.as_dict` is the JSON
shape ``arcal.calfile.calibration_record`` writes into ``calibration.json``;
:meth:`EyeCalibration.from_dict` reads that back (:func:`read_eye_calibration`). Results compare
equal when they write the same file content.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Mapping

import numpy as np

from arcal.conventions import EYES
from arcal.errors import ArcalValueError, DegenerateError, InputError

__all__ = ["FrozenMap", "CameraResult", "DisplayResult", "EyeResult", "EyeUncertainty", "TotalUncertainty", "EyePosteriorEye",
           "EyePosterior", "EyeCalibration", "camera_stage", "display_stage", "display_from_file", "eye_stage",
           "read_eye_calibration", "frozen_map"]


def _jsonable(obj):
    from arcal.io import to_jsonable

    return to_jsonable(obj)


class FrozenMap(Mapping):
    """A read-only mapping (a copy of the dict given) that pickles, unlike ``MappingProxyType``:
    results cross processes (the demo's helper, Dask's workers)."""

    __slots__ = ("_d",)

    def __init__(self, d=()):
        object.__setattr__(self, "_d", dict(d))

    def __getitem__(self, k):
        return self._d[k]

    def __iter__(self):
        return iter(self._d)

    def __len__(self):
        return len(self._d)

    def __repr__(self):
        return f"FrozenMap({self._d!r})"

    def __setattr__(self, k, v):
        raise AttributeError("FrozenMap is read-only")

    def __getstate__(self):
        return self._d

    def __setstate__(self, d):
        object.__setattr__(self, "_d", d)


def frozen_map(d) -> Mapping | None:
    """``d`` as a read-only :class:`FrozenMap` (None stays None): the results' nested records."""
    return None if d is None else FrozenMap(d)


class _FileEqual:
    """Equality as the file content: two results are equal when they write the same JSON."""

    def as_dict(self) -> dict:  # pragma: no cover - each subclass has its own
        raise NotImplementedError

    def __eq__(self, other):
        if type(other) is not type(self):
            return NotImplemented
        return _jsonable(self.as_dict()) == _jsonable(other.as_dict())

    __hash__ = None


# -- camera ---------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class CameraResult:
    """The station camera: its mrcal model, the solve's RMS residual (px) and OpenCV's on the same
    corners; ``calibration``: :func:`calibration.camera.calibrate_camera`'s whole result, where it
    was solved in this process."""

    model: object
    rms_px: float | None = None
    opencv_rms_px: float | None = None
    calibration: object | None = field(default=None, repr=False)

    def cameramodel_text(self) -> str:
        if self.calibration is not None:
            return self.calibration.cameramodel_text()
        import io

        buf = io.StringIO()
        self.model.write(buf)
        return buf.getvalue()


def camera_stage(cap, *, quiet: bool = False) -> CameraResult:
    """The station camera's intrinsics (mrcal) from the ChArUco corners of ``cap``'s intrinsics images."""
    from calibration.camera import calibrate_camera
    from calibration.capture import read_image
    from targets.charuco import detect_charuco

    from arcal.progress import progress

    dets = []
    for i, p in enumerate(cap.intrinsics_images):
        progress(f"camera: corners {i + 1}/{len(cap.intrinsics_images)}", quiet=quiet)
        dets.append(detect_charuco(read_image(p), cap.intrinsics_board, source=str(p)))
    progress("camera: mrcal", quiet=quiet)
    cal = calibrate_camera(dets, cap.intrinsics_board, cap.camera_size_px)
    return CameraResult(cal.model, cal.rms_px, (cal.opencv or {}).get("rms_px"), cal)


# -- display --------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class DisplayResult:
    """The display the eye stage fits through: ``display`` (:class:`arcal.display.Display`, or None
    where only per-eye screens are known: a reference session), ``screens`` (eye -> VirtualScreen),
    ``screen_fits`` (eye -> object with ``.screen`` and ``.covariance`` (7, 7), or None without
    covariances), ``cross_covariance`` (7, 7: left screen with right, through the one camera, or
    None), ``source`` (calibration.json's ``display_source``) and, where measured in this process,
    ``measurement`` (:func:`calibration.display.measure_display`'s result: per-view residuals,
    detections)."""

    display: object | None
    screens: Mapping
    screen_fits: Mapping | None = None
    cross_covariance: np.ndarray | None = None
    source: Mapping | None = None
    measurement: object | None = field(default=None, repr=False)

    @property
    def distance_m(self):
        return None if self.measurement is None else self.measurement.distance_m

    @property
    def distance_sd_m(self):
        return None if self.measurement is None else self.measurement.distance_sd_m

    @property
    def detections(self):
        return None if self.measurement is None else self.measurement.detections

    def fit(self, eye: str):
        """The measured screen fit of ``eye`` (:class:`calibration.display.ScreenFit` or
        :class:`calibration.display_optics.OpticsFit`: distance, sd, residuals), where measured in
        this process."""
        return None if self.measurement is None else getattr(self.measurement, eye)

    def record(self, *, inputs: dict) -> dict:
        """The ``display.json`` content (:func:`arcal.calfile.display_record`) of a measured display."""
        from arcal.calfile import display_record

        if self.measurement is None:
            raise ArcalValueError("only a measured display is written as display.json")
        return display_record(self.measurement.as_dict(), inputs=inputs)


def display_stage(cap, camera_model, *, progress=None, detections=None, path=None, optics: str = "auto") -> DisplayResult:
    """The display measured through the calibrated station camera with the display model ``optics``
    (:func:`calibration.display_models.measure_display_models`: ``plane`` on ChArUco photos is
    :func:`calibration.display.measure_display`). ``path``: where its display.json will be written
    (calibration.json's ``display_source``). A capture of one eye gives that eye's screen alone
    (``display`` None)."""
    from calibration.display_models import measure_display_models

    meas = measure_display_models(cap, camera_model, optics=optics, progress=progress, detections=detections)
    fits = {e: meas.fits[e] for e in meas.eyes}
    display = meas.display if len(fits) == 2 else None
    cross = (meas.cross_covariance if (meas.plane_measurement is not None and meas.intrinsics_cov is not None)
             or getattr(meas, "intrinsics_cross_cov", None) is not None else None)
    return DisplayResult(display, frozen_map({e: f.screen for e, f in fits.items()}), frozen_map(fits), cross,
                         frozen_map({"kind": "display.json", "path": str(path)}) if path is not None else None, meas)


def display_from_file(path, *, display=None) -> DisplayResult:
    """A ``display.json`` (``arcal calibrate display``), its screens' covariances with it where it
    has them. ``display``: the file's :class:`arcal.display.Display`, read already
    (:func:`arcal.calfile.load_display`)."""
    from arcal.calfile import load_display, read_json
    from calibration.uncertainty import screen_fits_from_display_record

    display = load_display(path) if display is None else display
    screens = {e: display.screen(e) for e in EYES}
    sfits, cross = screen_fits_from_display_record(read_json(path, kind="display", field="--display"), screens)
    return DisplayResult(display, frozen_map(screens), frozen_map(sfits), cross,
                         frozen_map({"kind": "display.json", "path": str(path)}))


def display_from_screens(screens: dict, source: dict) -> DisplayResult:
    """Per-eye screens without a measured display (a reference session's full DLT)."""
    return DisplayResult(None, frozen_map(screens), None, None, frozen_map(source))


# -- eyes -----------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class EyeResult(_FileEqual):
    """One eye's SPAAM: the chosen fit (``fit``, a :class:`calibration.spaam.SpaamFit` where fitted in
    this process; ``fit_record`` its ``as_dict()``), the centre of rotation it implies (SPAAM alone),
    the models compared (``models``: name -> their numbers, with ``--model auto``), the reference
    session's screen where the display came from one, and Ubitrack's RMS on the same alignments."""

    fit_record: Mapping
    rotation_center_m: np.ndarray
    models: Mapping | None = None
    screen: Mapping | None = None
    ubitrack_rms_px: float | None = None
    fit: object | None = field(default=None, repr=False)

    @property
    def model(self) -> str:
        return self.fit_record["model"]

    def as_dict(self) -> dict:
        d = dict(self.fit_record)
        if self.models is not None:
            d["models"] = dict(self.models)
        d["rotation_center_m"] = self.rotation_center_m
        if self.screen is not None:
            d["screen"] = dict(self.screen)
        if self.ubitrack_rms_px is not None:
            d["ubitrack_rms_px"] = self.ubitrack_rms_px
        return d


@dataclass(frozen=True, eq=False)
class EyeUncertainty:
    """One eye's centre of rotation, total (the fit's noise + the display's): sd (3), covariance (3,
    3), the noise part, C's response to the screen's 7 parameters (3, 7; None without the display
    term) and the display's share of the sd. ``sd_m``/``cov_m2`` are None in a result read back
    from a file with the eye prior (the file keeps the posterior's)."""

    sd_m: np.ndarray | None
    cov_m2: np.ndarray | None
    noise_cov_m2: np.ndarray
    display_jacobian: np.ndarray | None
    display_sd_m: np.ndarray


@dataclass(frozen=True, eq=False)
class TotalUncertainty:
    """:func:`calibration.uncertainty.total_uncertainty`: per eye :class:`EyeUncertainty`; the IPD's
    sd and its display term (mm); the left-right covariance of the centres (None without it); the
    display's covariances where the display has them; whether the display term was propagated."""

    eyes: Mapping
    ipd_sd_mm: float | None
    ipd_display_sd_mm: float
    cross_cov_m2: np.ndarray | None = None
    display_covariance: Mapping | None = None
    display_cross_covariance: np.ndarray | None = None
    display_propagated: bool | None = None


@dataclass(frozen=True, eq=False)
class EyePosteriorEye:
    """One eye's posterior centre (:mod:`calibration.posterior`) and what it combined."""

    rotation_center_m: np.ndarray
    sd_m: np.ndarray
    cov_m2: np.ndarray
    measured_m: np.ndarray
    measured_sd_m: np.ndarray
    measured_cov_m2: np.ndarray
    eye_model_sd_m: np.ndarray
    prior_m: np.ndarray
    prior_sd_m: np.ndarray
    prior_weight: np.ndarray

    def record(self) -> dict:
        """The eye's keys in ``calibration.json``."""
        return {"rotation_center_measured_m": self.measured_m, "rotation_center_measured_sd_m": self.measured_sd_m,
                "rotation_center_measured_cov_m2": self.measured_cov_m2,
                "rotation_center_eye_model_sd_m": self.eye_model_sd_m, "rotation_center_prior_m": self.prior_m,
                "rotation_center_prior_sd_m": self.prior_sd_m, "rotation_center_m": self.rotation_center_m,
                "rotation_center_sd_m": self.sd_m, "rotation_center_cov_m2": self.cov_m2,
                "prior_weight": self.prior_weight}


@dataclass(frozen=True, eq=False)
class EyePosterior:
    """:func:`calibration.posterior.eye_posterior`: both eyes' posterior, their left-right covariance,
    the joint response to both screens (6, 14) and the rest of its error (6, 6) for predictions,
    the IPD after the prior (and SPAAM's alone), what the prior used, and a warning where the
    measurement contradicts it."""

    eyes: Mapping
    cross_cov_m2: np.ndarray
    joint_jacobian: np.ndarray | None
    joint_noise_cov_m2: np.ndarray | None
    ipd_mm: float | None
    ipd_sd_mm: float | None
    ipd_measured_mm: float | None
    ipd_measured_sd_mm: float | None
    used: Mapping
    warning: str | None = None

    def record(self) -> dict:
        """Its top-level keys in ``calibration.json`` (the joint response's apart: a prediction's)."""
        out = {"rotation_center_cross_cov_m2": self.cross_cov_m2}
        if self.ipd_mm is not None:
            out.update(ipd_measured_mm=self.ipd_measured_mm, ipd_measured_sd_mm=self.ipd_measured_sd_mm,
                       ipd_mm=self.ipd_mm, ipd_sd_mm=self.ipd_sd_mm)
        out["eye_prior"] = dict(self.used)
        return out


#: top-level keys of calibration.json that the eye stage writes (the rest is calfile's)
_OWN_KEYS = ("model", "eyes", "warnings", "alignments_input", "display_source", "profiles", "reasons", "ipd_mm",
             "ipd_sd_mm", "rotation_center_cross_cov_m2", "ipd_display_sd_mm", "display_covariance",
             "display_cross_covariance", "rotation_center_joint_jacobian", "rotation_center_joint_noise_cov_m2",
             "ipd_measured_mm", "ipd_measured_sd_mm", "eye_prior", "near_field")
#: per-eye keys that are not the fit's own
_EYE_KEYS = ("models", "rotation_center_m", "screen", "ubitrack_rms_px", "rotation_center_sd_m",
             "rotation_center_cov_m2", "rotation_center_noise_cov_m2", "rotation_center_display_jacobian",
             "rotation_center_display_sd_m", "rotation_center_measured_m", "rotation_center_measured_sd_m",
             "rotation_center_measured_cov_m2", "rotation_center_eye_model_sd_m", "rotation_center_prior_m",
             "rotation_center_prior_sd_m", "prior_weight")


@dataclass(frozen=True, eq=False)
class EyeCalibration(_FileEqual):
    """The eye stage's result: per eye :class:`EyeResult`, the fits' warnings, how the alignments
    were read (``alignments_input``), where the display came from (``display_source``), the
    simulation profiles of the capture, why each model was chosen (``reasons``), SPAAM's IPD (mm:
    the no-parallax separation at straight-ahead gaze), and the total uncertainty and eye prior
    where applied. :attr:`rotation_centers_m` and :attr:`final_ipd_mm` are the calibration's answer
    (the posterior's where the prior was applied); ``extra``: keys of a file read back that this
    arcal does not write, kept."""

    eyes: Mapping
    warnings: tuple = ()
    alignments_input: Mapping | None = None
    display_source: Mapping | None = None
    profiles: Mapping | None = None
    reasons: Mapping | None = None
    ipd_mm: float | None = None
    uncertainty: TotalUncertainty | None = None
    prior: EyePosterior | None = None
    extra: Mapping | None = None
    #: the wearer's near-field step folded into the posterior (calibration.near_field): its summary
    near_field: Mapping | None = None

    @property
    def fits(self) -> dict:
        """eye -> :class:`calibration.spaam.SpaamFit` (fitted in this process)."""
        return {e: r.fit for e, r in self.eyes.items()}

    @property
    def model(self):
        """The SPAAM model, or the sorted list of models where the eyes differ."""
        chosen = {r.model for r in self.eyes.values()}
        return chosen.pop() if len(chosen) == 1 else sorted(chosen)

    @property
    def rotation_centers_m(self) -> dict:
        """eye -> the calibration's centre of rotation (with the eye prior where applied)."""
        if self.prior is not None:
            return {e: self.prior.eyes[e].rotation_center_m for e in self.eyes}
        return {e: r.rotation_center_m for e, r in self.eyes.items()}

    @property
    def final_ipd_mm(self) -> float | None:
        return self.prior.ipd_mm if self.prior is not None and self.prior.ipd_mm is not None else self.ipd_mm

    @property
    def all_warnings(self) -> list:
        return list(self.warnings) + ([self.prior.warning] if self.prior is not None and self.prior.warning else [])

    def as_dict(self) -> dict:
        """The JSON shape :func:`arcal.calfile.calibration_record` takes (its keys in the order the
        calibration file has always had them)."""
        unc, post = self.uncertainty, self.prior
        eyes = {}
        for e, r in self.eyes.items():
            d = r.as_dict()
            if unc is not None and e in unc.eyes:
                u = unc.eyes[e]
                d["rotation_center_sd_m"] = u.sd_m
                d["rotation_center_cov_m2"] = u.cov_m2
                d["rotation_center_noise_cov_m2"] = u.noise_cov_m2
                if u.display_jacobian is not None:
                    d["rotation_center_display_jacobian"] = u.display_jacobian
                d["rotation_center_display_sd_m"] = u.display_sd_m
            if post is not None:
                d.update(post.eyes[e].record())
            eyes[e] = d
        out = {"model": self.model, "eyes": eyes, "warnings": self.all_warnings,
               "alignments_input": None if self.alignments_input is None else dict(self.alignments_input),
               "display_source": None if self.display_source is None else dict(self.display_source)}
        if self.profiles:
            out["profiles"] = dict(self.profiles)
        if self.reasons:
            out["reasons"] = {k: dict(v) for k, v in self.reasons.items()}
        if self.ipd_mm is not None:
            out["ipd_mm"] = self.ipd_mm
        if unc is not None:
            out["ipd_sd_mm"] = unc.ipd_sd_mm
            if unc.cross_cov_m2 is not None:
                out["rotation_center_cross_cov_m2"] = unc.cross_cov_m2
            out["ipd_display_sd_mm"] = unc.ipd_display_sd_mm
            if unc.display_covariance is not None:
                out["display_covariance"] = dict(unc.display_covariance)
                if unc.display_cross_covariance is not None:
                    out["display_cross_covariance"] = unc.display_cross_covariance
        if post is not None:
            if post.joint_jacobian is not None:
                out["rotation_center_joint_jacobian"] = post.joint_jacobian
                out["rotation_center_joint_noise_cov_m2"] = post.joint_noise_cov_m2
            out.update(post.record())
        if self.near_field is not None:
            out["near_field"] = dict(self.near_field)
        for k, v in (self.extra or {}).items():
            out.setdefault(k, v)
        return out

    @classmethod
    def from_dict(cls, d: dict) -> "EyeCalibration":
        """The result back from :meth:`as_dict`'s shape (a calibration.json's content): the fits
        are their records (``EyeResult.fit`` is None), and where the eye prior was applied the
        pre-prior sd and covariance of the centres, which the file does not keep, are None."""
        A = lambda v: None if v is None else np.asarray(v, float)  # noqa: E731
        src_eyes = d.get("eyes") or {}
        post_on = "eye_prior" in d
        unc_on = "ipd_display_sd_mm" in d
        eyes, ueyes, peyes = {}, {}, {}
        for e in EYES:
            if e not in src_eyes:
                continue
            r = src_eyes[e]
            fit_rec = {k: v for k, v in r.items() if k not in _EYE_KEYS}
            measured = r.get("rotation_center_measured_m") if post_on else r.get("rotation_center_m")
            eyes[e] = EyeResult(frozen_map(fit_rec), A(measured), frozen_map(r.get("models")),
                                frozen_map(r.get("screen")), r.get("ubitrack_rms_px"))
            if unc_on and "rotation_center_noise_cov_m2" in r:
                ueyes[e] = EyeUncertainty(None if post_on else A(r["rotation_center_sd_m"]),
                                          None if post_on else A(r["rotation_center_cov_m2"]),
                                          A(r["rotation_center_noise_cov_m2"]), A(r.get("rotation_center_display_jacobian")),
                                          A(r["rotation_center_display_sd_m"]))
            if post_on:
                peyes[e] = EyePosteriorEye(A(r["rotation_center_m"]), A(r["rotation_center_sd_m"]),
                                           A(r["rotation_center_cov_m2"]), A(r["rotation_center_measured_m"]),
                                           A(r["rotation_center_measured_sd_m"]), A(r["rotation_center_measured_cov_m2"]),
                                           A(r["rotation_center_eye_model_sd_m"]), A(r["rotation_center_prior_m"]),
                                           A(r["rotation_center_prior_sd_m"]), A(r["prior_weight"]))
        ipd_spaam = d.get("ipd_measured_mm") if post_on and "ipd_measured_mm" in d else d.get("ipd_mm")
        unc = None
        if unc_on:
            dc = d.get("display_covariance")
            unc = TotalUncertainty(frozen_map(ueyes),
                                   d.get("ipd_measured_sd_mm") if post_on and "ipd_measured_mm" in d else d.get("ipd_sd_mm"),
                                   d["ipd_display_sd_mm"],
                                   None if post_on else A(d.get("rotation_center_cross_cov_m2")),
                                   None if dc is None else frozen_map({k: A(v) for k, v in dc.items()}),
                                   A(d.get("display_cross_covariance")))
        post = None
        if post_on:
            w = [x for x in d.get("warnings", []) if str(x).startswith("SPAAM's centres of rotation are ")]
            has_ipd = "ipd_measured_mm" in d
            post = EyePosterior(frozen_map(peyes), A(d["rotation_center_cross_cov_m2"]),
                                A(d.get("rotation_center_joint_jacobian")), A(d.get("rotation_center_joint_noise_cov_m2")),
                                d["ipd_mm"] if has_ipd else None, d.get("ipd_sd_mm") if has_ipd else None,
                                d.get("ipd_measured_mm"), d.get("ipd_measured_sd_mm"), frozen_map(d["eye_prior"]),
                                w[-1] if w else None)
        warns = list(d.get("warnings", []))
        if post is not None and post.warning is not None:
            warns.remove(post.warning)
        extra = {k: v for k, v in d.items() if k not in _OWN_KEYS and k not in _CALFILE_KEYS}
        return cls(frozen_map(eyes), tuple(warns), frozen_map(d.get("alignments_input")),
                   frozen_map(d.get("display_source")), frozen_map(d.get("profiles")), frozen_map(d.get("reasons")),
                   ipd_spaam, unc, post, frozen_map(extra) if extra else None, frozen_map(d.get("near_field")))


#: calibration.json's keys that :func:`arcal.calfile.calibration_record` adds
_CALFILE_KEYS = ("arcal", "version", "created", "display", "eye_model", "arcal_version", "inputs")


def read_eye_calibration(path) -> EyeCalibration:
    """The eye stage's result of a ``calibration.json`` (:func:`arcal.calfile.read_calibration_result`:
    the reader's checks first)."""
    from arcal.calfile import read_calibration_result

    return read_calibration_result(path, EyeCalibration)


def _screen_dict(s) -> dict:
    return {"center_m": s.center_m, "R_head_screen": s.R_head_screen, "width_px": s.width_px,
            "height_px": s.height_px, "pitch_m": s.pitch_m}


def _pooled(sessions: dict) -> dict:
    """eye -> the alignments of every session together."""
    from calibration.spaam import Alignments

    out = {}
    for eye in EYES:
        parts = [s[eye] for s in sessions.values() if eye in s]
        if parts:
            out[eye] = Alignments(np.vstack([a.q_px for a in parts]), np.vstack([a.X_m for a in parts]),
                                  np.vstack([a.F_m for a in parts]))
    return out


def eye_stage(sessions: dict, display: DisplayResult | None, *, eye_model, model: str = "auto",
              select: str = "loo", alignments_input: dict | None = None, profiles: dict | None = None,
              ubitrack: dict | None = None, device: dict | None = None, eye_prior: bool = True,
              source: str = "", near_field=None) -> EyeCalibration:
    """SPAAM on ``sessions`` (name -> {eye: Alignments}; several are pooled, and ``select=
    "cross-session"`` chooses the model by how a fit to one predicts the others) through
    ``display``'s screens; then, with both eyes, the IPD, the total uncertainty and (``eye_prior``)
    the eye prior with ``device`` (:func:`calibration.capture.capture_device`). ``model``: a
    registered SPAAM model or ``"auto"``. ``alignments_input``: how the alignments were read
    (``format``, ``rows_up``, ``flip_height_px``); ``ubitrack``: session -> Ubitrack's P. A fit
    that cannot be made is an :class:`InputError` naming the eye (``source``: the alignments).
    ``near_field``: ``(settings, slip_sd_m)``, the wearer's near-field settings
    (:func:`calibration.near_field.read_settings_csv`), folded in last
    (:func:`calibration.near_field.with_near_field`)."""
    from calibration.spaam_validation import select_cross_session
    from calibration.spaam import fit_auto, fit_model, ipd_from_fits, reprojection_rms_px, rotation_center_estimate

    screens = dict(display.screens) if display is not None else {}
    sets = _pooled(sessions)
    eyes, warnings, reasons = {}, [], {}
    # a display measured with its optics: each click is where the user saw the pixel, which the
    # SPAAM models (planes and pinholes) take at the plane pixel it appears at from the optics'
    # reference eye point (the eye's own offset from it is second order: the swim times the offset)
    for eye, al in list(sets.items()):
        scr = screens.get(eye)
        if scr is not None and getattr(scr, "optics", None) is not None:
            from dataclasses import replace as _replace

            sets[eye] = _replace(al, q_px=scr.optics.apparent_px(scr.without_optics(), al.q_px, scr.optics.eye_reference_m))
            screens[eye] = scr.without_optics()
    kind = (display.source or {}).get("kind") if display is not None else None
    for eye, al in sets.items():
        screen = screens.get(eye)
        models = None
        try:
            if model == "auto" and select == "cross-session":
                per = {n: s[eye] for n, s in sessions.items() if eye in s}
                if len(per) < 2:
                    raise InputError(f"the {eye} eye is in only one session", field="--select")
                best, results, why = select_cross_session(per, screen=screen, eye=eye, eye_model=eye_model)
                fit = fit_model(best, al, screen=screen, eye=eye, model=eye_model)
                reasons[eye] = why
                models = {k: None if r is None else {"median_px": r["median_px"], "max_px": r["max_px"],
                                                     "n_pairs": r["n_pairs"]} for k, r in results.items()}
            elif model == "auto":
                fit, allfits, why = fit_auto(al, screen=screen, eye=eye, model=eye_model)
                reasons[eye] = why
                models = {k: {"rms_px": f.rms_px, "loo_rms_px": f.loo_rms_px, "n_params": f.n_params,
                              "eye_position_m": f.eye_position_m} for k, f in allfits.items()}
            else:
                fit = fit_model(model, al, screen=screen, eye=eye, model=eye_model)
        except DegenerateError as exc:
            raise InputError(f"{eye} eye: {exc}", source=source) from None
        ub = None
        if len(sessions) == 1 and ubitrack:
            ub = reprojection_rms_px(next(iter(ubitrack.values())), al.q_px, al.X_m)
        eyes[eye] = EyeResult(frozen_map(fit.as_dict()), rotation_center_estimate(fit, eye_model, eye),
                              frozen_map(models),
                              frozen_map(_screen_dict(screen)) if screen is not None and kind == "reference-session"
                              else None, ub, fit)
        warnings += [f"{eye}: {w}" for w in fit.warnings]
    ai = dict(alignments_input or {})
    ai = {"format": ai.get("format", "csv"), "rows_up": bool(ai.get("rows_up", False)),
          "flip_height_px": ai.get("flip_height_px") if ai.get("rows_up") else None,
          "sessions": list(sessions), "select": select if model == "auto" else None}
    fits = {e: r.fit for e, r in eyes.items()}
    cal = EyeCalibration(frozen_map(eyes), tuple(warnings), frozen_map(ai),
                         None if display is None or display.source is None else frozen_map(display.source),
                         frozen_map(profiles) if profiles else None, frozen_map(reasons) if reasons else None,
                         ipd_from_fits(fits, eye_model) * 1e3 if "left" in fits and "right" in fits else None)
    if cal.ipd_mm is None:
        return cal
    from calibration.uncertainty import with_total_uncertainty

    cal = with_total_uncertainty(cal, sets, display.screen_fits if display is not None else None, eye_model,
                                 cross_covariance=display.cross_covariance if display is not None else None)
    if eye_prior:
        from calibration.posterior import with_eye_prior

        cal = with_eye_prior(cal, device=device, eye_model=eye_model)
    if near_field is not None:
        from calibration.near_field import with_near_field

        rows, slip = near_field
        cal = with_near_field(cal, rows, display, eye_model, slip_sd_m=slip, source=source)
    return cal


def replace(result, **changes):
    """``dataclasses.replace`` for the stage results (a new result; the old one unchanged)."""
    return dataclasses.replace(result, **changes)
