"""Plausibility ranges, in one place: every reader and flag checks its values against these.

A value outside its range is refused with :class:`~arcal.errors.InputError` naming the file and
field (``Range.check``); the message says the range and, where it helps, the unit that was
probably meant. Ranges are in SI units (m, rad, px, s), as the names say.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from arcal.errors import InputError

__all__ = [
    "Range", "IPD_M", "NC_M", "ALPHA_RAD", "DISPLAY_DISTANCE_M", "SCREEN_SEPARATION_M", "DIAGONAL_FOV_RAD",
    "PIXEL_PITCH_M", "PIXEL_ANGLE_RAD", "SCREEN_SIZE_PX", "FOCAL_PX", "CAMERA_SIZE_PX", "EYE_OFFSET_M",
    "HEADSET_OFFSET_M", "HEADSET_ROTATION_RAD", "SCALE_FACTOR", "ALIGNMENT_NOISE_PX", "ALIGNMENT_DEPTH_M",
    "ALIGNMENTS_PER_EYE", "INTRINSICS_IMAGES", "EYEBOX_OFFSET_M", "EYE_POSITION_M", "TARGET_DISTANCE_M", "POINT_DISTANCE_M",
    "MAX_INPUT_BYTES", "MAX_CSV_FIELD_BYTES", "MAX_CSV_ROWS", "ALL",
]


@dataclass(frozen=True)
class Range:
    """A closed range ``[lo, hi]`` of a quantity in ``unit``; ``show`` scales it for messages
    (1e3 shows metres as mm), ``hint`` is added to refusals (e.g. "did you mean mm?")."""

    name: str
    lo: float
    hi: float
    unit: str
    show: float = 1.0
    show_unit: str | None = None
    hint: str = ""

    def contains(self, value) -> bool:
        try:
            x = float(value)
        except (TypeError, ValueError):
            return False
        return math.isfinite(x) and self.lo <= x <= self.hi

    def describe(self) -> str:
        u = self.show_unit or self.unit
        return f"{self.lo * self.show:g} to {self.hi * self.show:g} {u}"

    def check(self, value, *, source: str | None = None, field: str | None = None) -> float:
        """``value`` as a float, or :class:`InputError` naming ``source`` and ``field``."""
        if isinstance(value, (bool, str, bytes)) or value is None:  # never coerced: "1280", true
            raise InputError(f"{value!r} is not a number", source=source, field=field)
        try:
            x = float(value)
        except (TypeError, ValueError):
            raise InputError(f"{value!r} is not a number", source=source, field=field) from None
        if not math.isfinite(x):
            raise InputError(f"{value!r} is not finite ({self.name}: {self.describe()})", source=source, field=field)
        if not (self.lo <= x <= self.hi):
            u = self.show_unit or self.unit
            hint = f"; {self.hint}" if self.hint else ""
            raise InputError(f"{x * self.show:g} {u} is implausible for {self.name} (expected {self.describe()}){hint}",
                             source=source, field=field)
        return x

    def check_all(self, values, *, source: str | None = None, field: str | None = None) -> list[float]:
        """Every element (of a flat or nested sequence) within range."""
        import numpy as np

        try:
            a = np.asarray(values, dtype=float).ravel()
        except (TypeError, ValueError):
            raise InputError(f"{values!r} is not numeric", source=source, field=field) from None
        return [self.check(x, source=source, field=field) for x in a]


IPD_M = Range("an IPD", 0.040, 0.090, "m", 1e3, "mm", "did you mean mm?")
NC_M = Range("nc (centre of rotation to no-parallax point)", 0.0, 0.020, "m", 1e3, "mm")
ALPHA_RAD = Range("the visual-axis angle alpha", -math.radians(20), math.radians(20), "rad", 180 / math.pi, "deg",
                  "the average eye: 5deg,3deg")
DISPLAY_DISTANCE_M = Range("a virtual image distance", 0.1, 100.0, "m")
SCREEN_SEPARATION_M = Range("the screen separation", 0.030, 0.100, "m", 1e3, "mm", "did you mean mm?")
DIAGONAL_FOV_RAD = Range("a diagonal field of view", math.radians(1), math.radians(170), "rad", 180 / math.pi, "deg")
#: pixel pitch on the virtual image plane (a 1 m image of a 1080p, 90 deg display has ~1.6 mm)
PIXEL_PITCH_M = Range("a virtual-image pixel pitch", 1e-6, 0.1, "m", 1e3, "mm")
#: the angle one display pixel subtends at the eye: 0.05 arcmin (retina-beating) to 2 deg
PIXEL_ANGLE_RAD = Range("the angle of one pixel", math.radians(0.05 / 60), math.radians(2.0), "rad", 60 * 180 / math.pi,
                        "arcmin")
SCREEN_SIZE_PX = Range("a display size", 1, 32768, "px")
CAMERA_SIZE_PX = Range("a camera image size", 16, 32768, "px")
#: a pinhole focal length in pixels: above a 170-deg field (0.04 x size) to a narrow telephoto
FOCAL_PX = Range("a focal length", 1.0, 1e6, "px")
#: an eye's centre of rotation or no-parallax point, each coordinate, headset frame
EYE_OFFSET_M = Range("an eye position coordinate (headset frame)", -0.15, 0.15, "m", 1e3, "mm",
                     "an eye sits within 150 mm of the headset origin")
#: a headset unit's deviation of a screen from its datasheet position, per coordinate
HEADSET_OFFSET_M = Range("a screen offset", -0.5, 0.5, "m", 1e3, "mm", "did you mean mm?")
HEADSET_ROTATION_RAD = Range("a screen rotation", -math.radians(45), math.radians(45), "rad", 180 / math.pi, "deg")
SCALE_FACTOR = Range("a scale factor", 0.2, 5.0, "")
ALIGNMENT_NOISE_PX = Range("an alignment noise", 0.0, 100.0, "px")
ALIGNMENT_DEPTH_M = Range("an alignment depth", 0.05, 100.0, "m")
ALIGNMENTS_PER_EYE = Range("a number of alignments per eye", 1, 10000, "")
INTRINSICS_IMAGES = Range("a number of intrinsics images", 1, 500, "")
#: where a user's eyes sit relative to the headset's design eye point (eye relief and eyebox position)
EYE_POSITION_M = Range("the eyes' position relative to the design eye point", -0.02, 0.02, "m", 1e3, "mm",
                       "did you mean mm?")
EYEBOX_OFFSET_M = Range("a camera position in the eyebox", -0.1, 0.1, "m", 1e3, "mm", "did you mean mm?")
TARGET_DISTANCE_M = Range("a target depth", 0.1, 20.0, "m")
#: a physical point of a SPAAM alignment or a scene, distance from the headset
POINT_DISTANCE_M = Range("a point distance", 0.0, 100.0, "m")

#: any single input file (a station's files are kilobytes; a capture's PNGs a few MB)
MAX_INPUT_BYTES = 64 * 1024 * 1024
#: one CSV field (a number or a name)
MAX_CSV_FIELD_BYTES = 4096
#: rows of one CSV file
MAX_CSV_ROWS = 200_000

ALL = {k: v for k, v in dict(globals()).items() if isinstance(v, Range)}
