"""Quantities with units, as the command line and profile files write them.

``64mm``, ``0.7m``, ``70cm``, ``inf``, ``1.5D`` (diopters, distances only), ``5deg``, ``30arcmin``,
``0.1rad``, ``20ms``, ``90Hz``; lists ``0.5,1,2m`` (one unit at the end applies to all). A bare
number is refused: the unit is part of the value; the hint in the message suggests the unit the
flag usually takes (``example_unit``). Space between number and unit is allowed (``64 mm``).
Only ASCII digits are read (``6_40`` and other scripts' digits are refused). Everything converts
to SI (metres, radians, seconds, hertz); see :mod:`arcal.conventions`.
"""

from __future__ import annotations

import math
import re

from arcal.errors import UnitError

__all__ = ["parse_length_m", "parse_angle_rad", "parse_distance_m", "parse_vector_m", "parse_angles_rad",
           "parse_lengths_m", "parse_time_s", "parse_frequency_hz", "split_quantities"]

_LENGTH = {"mm": 1e-3, "cm": 1e-2, "m": 1.0}
_ANGLE = {"deg": math.pi / 180.0, "arcmin": math.pi / 180.0 / 60.0, "arcsec": math.pi / 180 / 3600, "rad": 1.0}
_NUM = r"[+-]?(?:[0-9]+\.?[0-9]*|\.[0-9]+)(?:[eE][+-]?[0-9]+)?"
_QTY = re.compile(rf"^[ \t]*({_NUM})[ \t]*([A-Za-z]*)[ \t]*$", re.ASCII)


def _unit_error(name: str, detail: str) -> UnitError:
    """A :class:`UnitError` whose message is ``"name: detail"``, with ``detail`` kept apart
    (:func:`arcal.errors.reason_of` re-raises it for a location of its own)."""
    exc = UnitError(f"{name}: {detail}")
    exc.detail = detail
    return exc


def _split(text: str, what: str, units: dict, *, name: str, example_unit: str | None = None) -> tuple[float, str]:
    m = _QTY.match(str(text))
    eg = example_unit or _example_unit(units)
    if not m:
        raise _unit_error(name, f"cannot read {text!r} as a {what} (e.g. 1.5{eg})")
    value, unit = float(m.group(1)), m.group(2)
    if not unit:
        t = str(text).strip()
        shown = [u for u in units if units[u] is not None]  # (diopters, "D", are not a length's unit)
        eg = ", ".join(t + u for u in shown[:-1]) + f" or {t}{shown[-1]}" if len(shown) > 1 else t + shown[0]
        raise _unit_error(name, f"{text!r} has no unit; write it with one of {', '.join(units)} ({eg})")
    if unit not in units:
        raise _unit_error(name, f"unknown unit {unit!r} in {text!r}; expected a {what} in {', '.join(units)}")
    if not math.isfinite(value):
        raise _unit_error(name, f"{text!r} is not finite")
    return value, unit


def _example_unit(units: dict) -> str:
    return "mm" if "mm" in units else next(iter(units))


def parse_length_m(text: str, *, name: str = "length", example_unit: str | None = None) -> float:
    """A length with a unit (mm, cm, m) -> metres."""
    value, unit = _split(text, "length", _LENGTH, name=name, example_unit=example_unit)
    return value * _LENGTH[unit]


def split_quantities(text: str, *, name: str = "values") -> list[str]:
    """``30,60,240Hz`` -> ``["30Hz", "60Hz", "240Hz"]``: the comma-separated parts, a unit written once
    at the end given to every bare part (what every list flag means)."""
    return _components(text, None, name)


def parse_lengths_m(text: str, *, name: str = "lengths", example_unit: str = "m") -> list[float]:
    """``0.5,1,2m`` (one unit at the end for all) or ``50cm,1m`` -> metres; at least one value."""
    parts = _components(text, None, name, (example_unit, *(u for u in _LENGTH if u != example_unit)))
    if not parts or any(p == "" for p in parts):
        raise _unit_error(name, f"{text!r} has an empty entry; write e.g. 0.5,1,2{example_unit}")
    return [parse_length_m(p, name=name, example_unit=example_unit) for p in parts]


def parse_distance_m(text: str, *, name: str = "distance") -> float:
    """A viewing distance: a length (mm, cm, m), ``inf``, or diopters ``D`` (``0D`` is infinity) -> metres."""
    s = str(text).strip()
    if s.lower() in ("inf", "infinity", "+inf"):
        return math.inf
    m = _QTY.match(s)
    if m and m.group(2) == "D":
        diopters = float(m.group(1))
        if diopters < 0:
            raise _unit_error(name, f"{text!r}: diopters must be >= 0")
        return math.inf if diopters == 0 else 1.0 / diopters
    units = dict(_LENGTH)
    units["D"] = None
    value, unit = _split(s, "distance", units, name=name, example_unit="m")
    return value * _LENGTH[unit]


def parse_angle_rad(text: str, *, name: str = "angle") -> float:
    """An angle with a unit (deg, arcmin, arcsec, rad) -> radians."""
    value, unit = _split(text, "angle", _ANGLE, name=name)
    return value * _ANGLE[unit]


def _components(text: str, n: int | None, name: str, units: tuple = ()) -> list[str]:
    parts = [p.strip() for p in str(text).split(",")]
    if n is not None and len(parts) != n:
        raise _unit_error(name, f"expected {n} comma-separated values, got {len(parts)} in {text!r}")
    # A unit written once at the end applies to all: "0,0,-0.3m".
    m = _QTY.match(parts[-1])
    if m and m.group(2):
        unit = m.group(2)
        parts = [p if (_QTY.match(p) and _QTY.match(p).group(2)) else p + unit for p in parts]
    elif len(parts) > 1 and all(_QTY.match(p) for p in parts) and units:
        # a list of bare numbers: the hint is for the whole list (one unit at the end is for all)
        t = ",".join(parts)
        raise _unit_error(name, f"{text!r} has no unit; write one at the end for all of them: "
                                f"{t}{units[0]} (or {', '.join(units[1:])})" if len(units) > 1 else
                          f"{text!r} has no unit; write one at the end for all of them: {t}{units[0]}")
    return parts


def parse_vector_m(text: str, *, name: str = "point") -> tuple[float, float, float]:
    """``X,Y,Z<unit>`` (one unit for all) or ``Xmm,Ycm,Zm`` -> metres, headset frame."""
    return tuple(parse_length_m(p, name=name) for p in _components(text, 3, name, ("m", "mm", "cm")))


def parse_angles_rad(text: str, *, name: str = "angles", n: int = 2) -> tuple[float, ...]:
    """``A,B<unit>`` (one unit for all) or ``Adeg,Barcmin`` -> ``n`` angles in radians."""
    return tuple(parse_angle_rad(p, name=name) for p in _components(text, n, name, tuple(_ANGLE)))


_TIME = {"ms": 1e-3, "s": 1.0}
_FREQUENCY = {"Hz": 1.0, "kHz": 1e3}


def parse_time_s(text: str, *, name: str = "time") -> float:
    """A duration with a unit (ms, s) -> seconds (``20ms``, ``10s``)."""
    value, unit = _split(text, "time", _TIME, name=name)
    return value * _TIME[unit]


def parse_frequency_hz(text: str, *, name: str = "rate") -> float:
    """A rate with a unit (Hz, kHz) -> hertz (``90Hz``, ``1kHz``)."""
    value, unit = _split(text, "rate", _FREQUENCY, name=name)
    return value * _FREQUENCY[unit]
