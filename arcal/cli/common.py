"""Shared command-line pieces: unit-carrying flags, plausibility checks, output and the warnings
collected while a command runs (:func:`collecting_warnings`, :func:`take_warnings`)."""

from __future__ import annotations

import contextlib
import json
import math
import sys
import warnings
from pathlib import Path
from typing import TYPE_CHECKING

from arcal import limits
from arcal.errors import ArcalWarning, InputError, UnitError, reason_of
from arcal.io import to_jsonable
from arcal.units import parse_angles_rad, parse_distance_m, parse_length_m, parse_lengths_m, parse_vector_m

if TYPE_CHECKING:  # imported where they are built: every command's flags come from this module, few build a viewer
    from arcal.eye import EyeModel
    from arcal.viewer import StereoViewer

__all__ = ["add_eye_flags", "viewer_from_args", "emit", "flag_length", "flag_lengths", "flag_distance", "flag_point",
           "format_table", "collecting_warnings", "take_warnings", "printable", "nc_from_flag", "alpha_from_flag",
           "eye_model_from_flags"]


def _wrap(parse, flag):
    def conv(text):
        try:
            return parse(text, name=flag)
        except UnitError as exc:
            raise InputError(reason_of(exc, flag), field=flag) from None

    return conv


def flag_length(flag):
    return _wrap(parse_length_m, flag)


def flag_lengths(flag):
    """A comma-separated list of lengths (``0.5,1,2m``) -> metres."""
    return _wrap(parse_lengths_m, flag)


def flag_distance(flag):
    return _wrap(parse_distance_m, flag)


def flag_point(flag):
    return _wrap(parse_vector_m, flag)


def flag_angles(flag):
    return _wrap(parse_angles_rad, flag)


def seed_type(text: str) -> int:
    """argparse type of a ``--seed``: a whole number from 0 to 2**63 - 1 (numpy's seeds are
    non-negative)."""
    import argparse

    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a whole number (a seed is 0 or more)") from None
    if not (0 <= v < 2 ** 63):
        raise argparse.ArgumentTypeError(f"{v} is out of range (a seed is a whole number from 0 to 2**63 - 1)")
    return v


def add_eye_flags(p, *, ipd=True):
    if ipd:
        p.add_argument("--ipd", default="64mm", help="no-parallax separation at straight-ahead gaze (default 64mm)")
    p.add_argument("--nc", default="7.29mm", help="centre of rotation to no-parallax point (default 7.29mm)")
    p.add_argument("--alpha", default="5deg,3deg", help="visual-axis angle: nasal,inferior (default 5deg,3deg)")
    p.add_argument("--nc-right", default=None, help="the right eye's nc, when it differs")
    p.add_argument("--alpha-right", default=None, help="the right eye's alpha, when it differs")
    p.add_argument("--gaze-axis", choices=("visual", "optical"), default="visual", help="gaze vector model")


def nc_from_flag(text: str, flag: str = "--nc") -> float:
    """An ``--nc`` value in metres, within :data:`arcal.limits.NC_M`: a length with its unit, or the
    JSON that ``arcal noparallax fit --json`` printed for this wearer (its ``nc_mm``)."""
    from pathlib import Path

    if str(text).endswith(".json"):
        from arcal.io import read_input_text, require_input_file

        try:
            d = json.loads(read_input_text(require_input_file(text, field=flag), field=flag))
        except json.JSONDecodeError as exc:
            raise InputError(f"not valid JSON ({exc})", source=str(Path(text))) from None
        nc_mm = d.get("nc_mm") if isinstance(d, dict) else None
        if isinstance(nc_mm, bool) or not isinstance(nc_mm, (int, float)) or "threshold_px" not in d:
            raise InputError("is not the output of arcal noparallax fit --json (no nc_mm and threshold_px)",
                             source=str(Path(text)), field="nc_mm")
        return limits.NC_M.check(float(nc_mm) * 1e-3, field=f"{text}: nc_mm")
    return limits.NC_M.check(flag_length(flag)(text), field=flag)


def alpha_from_flag(text: str, flag: str = "--alpha") -> tuple[float, float]:
    """An ``--alpha`` value, ``nasal,inferior`` angles with units, in radians, each within
    :data:`arcal.limits.ALPHA_RAD`."""
    a_n, a_i = limits.ALPHA_RAD.check_all(flag_angles(flag)(text), field=flag)
    return a_n, a_i


def eye_model_from_flags(nc_text: str, alpha_text: str, *, gaze_axis: str = "visual", nc_flag: str = "--nc",
                         alpha_flag: str = "--alpha") -> EyeModel:
    """The eye model of an ``--nc`` and an ``--alpha`` value (:func:`nc_from_flag`,
    :func:`alpha_from_flag`): every command that takes them reads them here."""
    from arcal.eye import EyeModel

    nc = nc_from_flag(nc_text, nc_flag)
    a_n, a_i = alpha_from_flag(alpha_text, alpha_flag)
    return EyeModel(nc_m=nc, alpha_nasal_rad=a_n, alpha_inferior_rad=a_i, gaze_axis=gaze_axis)


def viewer_from_args(args) -> StereoViewer:
    from arcal.conventions import DEFAULT_IPD_M
    from arcal.viewer import StereoViewer

    ipd = flag_length("--ipd")(args.ipd) if hasattr(args, "ipd") else DEFAULT_IPD_M
    limits.IPD_M.check(ipd, field="--ipd")
    left = eye_model_from_flags(args.nc, args.alpha, gaze_axis=args.gaze_axis)
    right = eye_model_from_flags(
        args.nc_right or args.nc,
        args.alpha_right or args.alpha,
        gaze_axis=args.gaze_axis,
        nc_flag="--nc-right" if args.nc_right else "--nc",
        alpha_flag="--alpha-right" if args.alpha_right else "--alpha",
    )
    return StereoViewer.from_ipd(ipd, left, right=right)


def check_fixation(point, *, field="--fixation"):
    x, y, z = point
    r = math.sqrt(x * x + y * y + z * z)
    if z >= 0:
        raise InputError("the fixation point must lie in front of the viewer (z < 0; the view direction is -z)", field=field)
    if r > 1e4:
        raise InputError(f"{r:g} m is implausibly far (at most 10 km)", field=field)
    return point


def format_table(rows, headers) -> str:
    cells = [[str(h) for h in headers]] + [[c if isinstance(c, str) else _fmt(c) for c in r] for r in rows]
    widths = [max(len(r[i]) for r in cells) for i in range(len(headers))]
    line = lambda r: "  ".join(c.rjust(w) if i else c.ljust(w) for i, (c, w) in enumerate(zip(r, widths)))  # noqa: E731
    return "\n".join([line(cells[0]), "  ".join("-" * w for w in widths)] + [line(r) for r in cells[1:]])


def _fmt(v):
    if v is None:
        return "-"
    if isinstance(v, float):
        return f"{v:.6g}"
    if isinstance(v, (list, tuple)):
        return "(" + ", ".join(_fmt(x) for x in v) + ")"
    return str(v)


# -- output and the warnings raised while a command runs ----------------------------------------------

_CAUGHT: list | None = None  # the warnings recorded since the command started (None: no command runs)
_TAKEN = 0  # how many of them take_warnings has handed out


@contextlib.contextmanager
def collecting_warnings():
    """Record every warning raised inside (deprecation, import and resource warnings aside: they
    concern arcal's code, not the result) for :func:`take_warnings`; the command line runs each
    command inside."""
    global _CAUGHT, _TAKEN
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        for cat in (DeprecationWarning, PendingDeprecationWarning, ImportWarning, ResourceWarning):
            warnings.simplefilter("ignore", cat)
        _CAUGHT, _TAKEN = caught, 0
        try:
            yield
        finally:
            _CAUGHT, _TAKEN = None, 0


def _where(w) -> str:
    """Where a library's warning was raised, as a path inside arcal's tree or the library's name."""
    f = Path(w.filename)
    parts = f.parts
    for root in ("arcal", "calibration", "simulation", "rendering", "targets"):
        if root in parts:
            return f"{'/'.join(parts[parts.index(root):])}:{w.lineno}"
    return f"{f.name}:{w.lineno}"


def take_warnings() -> tuple[list[str], list[str]]:
    """The warnings raised since the command started (and not yet taken), one line each, in order,
    as ``(arcal's, notes)``: arcal's own (:class:`~arcal.errors.ArcalWarning`, about the input or the
    result) as their text; the others (a library's, e.g. numpy's floating-point RuntimeWarning:
    about a computation inside arcal, not a verdict on the input) as ``CATEGORY at WHERE: text``."""
    global _TAKEN
    if _CAUGHT is None:
        return [], []
    new = _CAUGHT[_TAKEN:]
    _TAKEN = len(_CAUGHT)
    own, notes = [], []
    for w in new:
        text = " ".join(str(w.message).split())
        out, line = (own, text) if issubclass(w.category, ArcalWarning) else (
            notes, f"{w.category.__name__} at {_where(w)}: {text}")
        if line not in out:
            out.append(line)
    return own, notes


def printable(text: str) -> str:
    """``text`` as any terminal or pipe can take it: a path's undecodable bytes (a non-UTF-8 file
    name, which Python decodes as surrogates) shown as U+FFFD."""
    return text.encode("utf-8", "surrogateescape").decode("utf-8", "replace")


def emit(result: dict, args, text: str) -> int:
    """Print ``result`` as JSON with ``--json`` (the warnings raised while the command ran added
    to its ``warnings``), else the human-readable ``text``."""
    if getattr(args, "json", False):
        own, notes = take_warnings()
        if own:
            result = {**result, "warnings": list(result.get("warnings") or []) + own}
        if notes:
            result = {**result, "library_notes": notes}
        json.dump(to_jsonable(result), sys.stdout, indent=2, allow_nan=False)
        sys.stdout.write("\n")
    else:
        print(printable(text))
    return 0
