"""The rendering modes of the scoring report (paper Sec. 6, DESIGN.md), as renderer configurations.

``conventional``
    what an SDK does: eye points at the centres of rotation for the device's IPD setting, rendering
    onto the headset's datasheet display.
``fine-tuned``
    the datasheet display and static no-parallax points, the separation tuned by the user so that a
    target at the calibration distance (2 m) lines up.
``gaze-contingent``
    the fine-tuned set-up with the paper's modification: N(theta) of the tracked gaze (eye-tracker
    noise and latency settable), tuned likewise at 2 m.
``calibrated``
    the station's calibration: the measured display and the SPAAM centres of rotation, with
    gaze-contingent no-parallax points through the eye model.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from arcal.display import Display
from arcal.eye import EyeModel
from arcal.scoring import SCORE_MODES, RenderConfig, tune_image_separation
from arcal.viewer import StereoViewer

__all__ = ["TrackerSettings", "build_render_configs"]


@dataclass(frozen=True)
class TrackerSettings:
    noise_rad: float = math.radians(0.3)
    latency_s: float = 0.0
    gaze_speed_rad_s: float = 0.0


def build_render_configs(modes, *, nominal: Display, true_viewer: StereoViewer, true_display: Display,
                         ipd_setting_m: float, calibration: dict | None = None,
                         tracker: TrackerSettings = TrackerSettings(), calibration_distance_m: float = 2.0,
                         eye_model: EyeModel | None = None) -> dict[str, RenderConfig]:
    """RenderConfigs for ``modes``. ``calibration`` is :func:`arcal.calfile.load_calibration`'s dict."""
    avg = eye_model or EyeModel()
    out = {}
    for mode in modes:
        if mode == "conventional":
            out[mode] = RenderConfig(mode, nominal, StereoViewer.from_ipd(ipd_setting_m, avg), "rotation-center",
                                     notes=(f"device IPD setting {ipd_setting_m * 1e3:.2f} mm", "datasheet display"))
        elif mode in ("fine-tuned", "gaze-contingent"):
            kind = "static" if mode == "fine-tuned" else "gaze-contingent"
            viewer = StereoViewer.from_ipd(ipd_setting_m, avg)
            tuned, shift = tune_image_separation(nominal, viewer, kind, true_viewer, true_display,
                                                 calibration_distance_m=calibration_distance_m)
            cfg = RenderConfig(mode, tuned, viewer, kind,
                               notes=(f"image separation tuned at {calibration_distance_m:g} m: {shift * 1e3:+.3f} mm",
                                      f"device IPD setting {ipd_setting_m * 1e3:.2f} mm", "datasheet display"))
            if kind == "gaze-contingent":
                cfg = RenderConfig(mode, tuned, cfg.viewer, kind, tracker.noise_rad, tracker.latency_s,
                                   tracker.gaze_speed_rad_s, cfg.notes + (_tracker_note(tracker),))
            out[mode] = cfg
        elif mode == "calibrated":
            if calibration is None or calibration.get("display") is None:
                continue
            model = EyeModel(calibration["nc_m"], *calibration["alpha_rad"])
            viewer = StereoViewer(calibration["centers_m"], (model, model))
            out[mode] = RenderConfig(mode, calibration["display"], viewer, "gaze-contingent", tracker.noise_rad,
                                     tracker.latency_s, tracker.gaze_speed_rad_s,
                                     ("measured display", "SPAAM centres of rotation", _tracker_note(tracker)))
        elif mode not in SCORE_MODES:
            from arcal.errors import ArcalValueError

            raise ArcalValueError(f"unknown mode {mode!r}; choose from {', '.join(SCORE_MODES)}")
    return out


def _tracker_note(t: TrackerSettings) -> str:
    return (f"eye tracker noise {math.degrees(t.noise_rad):.2g} deg, latency {t.latency_s * 1e3:g} ms"
            + (f" at {math.degrees(t.gaze_speed_rad_s):g} deg/s" if t.gaze_speed_rad_s else ""))
