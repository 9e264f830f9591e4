"""Calibration files, written and read here only: ``display.json`` (the measured display, ``arcal
calibrate display``) and ``calibration.json`` (display + the user's eyes, ``arcal calibrate spaam
--out`` and ``arcal demo``), with provenance.

Both are JSON with a type tag and a format version: ``{"arcal": "display" | "calibration",
"version": N, "arcal_version": ..., "inputs": {name: {"path", "sha256"}}, ...}``.

Readers validate every field for physical sense (finite; the screen in front of the viewer and
facing them; distances, pixel sizes, focal lengths, eye positions within :mod:`arcal.limits`) and
name the file and field in errors (:class:`~arcal.errors.InputError`). Provenance is checked: an
input the user gives again must hash as recorded (else refused); a recorded input that changed on
disk, a file without inputs, or one written by another arcal version is an
:class:`~arcal.errors.ArcalWarning` saying which and why; a newer format version is refused.
Recorded paths are the final ones (:func:`arcal.io.final_path`), never a temporary build folder.
"""

from __future__ import annotations

import json
import math
import os
import re
import time
import warnings
from importlib import metadata
from pathlib import Path

import numpy as np

from arcal import limits
from arcal.display import Display, VirtualScreen
from arcal.errors import ArcalValueError, ArcalWarning, InputError
from arcal.io import atomic_write_json, current_path, final_path, open_input, read_input_text, require_input_file

__all__ = ["sha256_file", "tool_version", "provenance", "load_display", "display_to_dict", "load_calibration",
           "read_calibration_result", "read_json",
           "calibration_record", "write_calibration", "display_record", "write_display", "check_provenance",
           "CALIBRATION_VERSION", "DISPLAY_VERSION"]

#: format versions written (and the newest read). Calibration v2: ``model`` is always a list and
#: ``eye_model.alpha_deg`` the alpha the fits used; v1 files (``model`` a string or a list) are read.
CALIBRATION_VERSION = 2
DISPLAY_VERSION = 1
_READ_VERSIONS = {"calibration": (1, 2), "display": (1,)}


def tool_version() -> str:
    try:
        return metadata.version("arcal")
    except metadata.PackageNotFoundError:
        return "unknown"


# -- provenance -------------------------------------------------------------------------------------


def provenance(**inputs) -> dict:
    """``{"arcal_version": ..., "inputs": {name: {"path", "sha256"}}}`` for the given input files
    (or folders). Paths inside a folder being written atomically are recorded as their final path."""
    out = {}
    for name, path in inputs.items():
        if path is None:
            continue
        p = Path(path)
        out[name] = {"path": str(final_path(p)), "sha256": _dir_sha256(p) if p.is_dir() else _sha256(p)}
    return {"arcal_version": tool_version(), "inputs": out}


def _inputs_relative_to(record: dict, out_path) -> dict:
    """``record`` with its relative input paths made relative to the folder of the file being
    written (``out_path``): a recorded path names the input from beside the file, wherever the
    command was run (:func:`recorded_path` reads them so). Absolute paths stay as given."""
    import os

    inputs = record.get("inputs")
    if not isinstance(inputs, dict):
        return record
    base = Path(os.path.abspath(final_path(Path(out_path)))).parent
    out = {}
    for name, rec in inputs.items():
        if isinstance(rec, dict) and isinstance(rec.get("path"), str) and not Path(rec["path"]).is_absolute():
            rec = {**rec, "path": os.path.relpath(os.path.abspath(rec["path"]), base)}
        out[name] = rec
    return {**record, "inputs": out}


def recorded_path(path: str, file_path) -> Path:
    """The input a display or calibration file records at ``path``, as found now: a relative path
    from the file's own folder (as arcal writes them), else from the working folder (files of
    arcal before that); inside a folder still being written, where it lies now."""
    p = Path(path)
    if not p.is_absolute() and file_path is not None:
        beside = Path(file_path).parent / p
        if current_path(beside).exists() or not current_path(p).exists():
            return current_path(beside)
    return current_path(p)


def sha256_file(path) -> str:
    """The SHA-256 that :func:`provenance` records for an input file."""
    return _sha256(Path(path))


def _sha256(p: Path) -> str:
    import hashlib

    h = hashlib.sha256()
    with open_input(p, max_bytes=1 << 40) as f:  # a regular file, checked as opened: never a FIFO that blocks
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def _is_calibration_output(f: Path) -> bool:
    """Whether ``f`` is a calibration output arcal writes beside a capture's files (a camera model,
    a display or calibration file): a station engineer's rig folder holds them after the first step."""
    if f.suffix == ".cameramodel":
        return True
    if f.suffix != ".json" or f.stat().st_size > (64 << 20):
        return False
    try:
        with open(f, "rb") as fh:
            head = fh.read(200).decode("utf-8", "replace")
    except OSError:
        return False
    return re.match(r'\s*\{\s*"arcal"\s*:\s*"(display|calibration)"', head) is not None


def _dir_sha256(p: Path) -> str:
    """Hash of a folder's regular files (names and contents), skipping simulation truth, arcal's
    output marker and the calibration outputs written beside a capture (:func:`_is_calibration_output`:
    ``calibrate display --out RIG/display.json`` does not change the capture it was made from)."""
    import hashlib

    from arcal.io import OUTPUT_MARKER

    h = hashlib.sha256()
    for f in sorted(x for x in p.rglob("*") if x.is_file() and not x.is_symlink()
                    and x.name not in ("truth.json", OUTPUT_MARKER) and not _is_calibration_output(x)):
        h.update(os.fsencode(f.relative_to(p)))  # the name's own bytes (a non-UTF-8 name hashes too)
        h.update(_sha256(f).encode())
    return h.hexdigest()


def _hash_of(p: Path) -> str:
    return _dir_sha256(p) if p.is_dir() else _sha256(p)


def check_provenance(d: dict, *, source: str, given: dict | None = None) -> list[str]:
    """Check a file's recorded provenance. ``given``: name -> path of inputs the user gives now
    (e.g. ``{"display": "display.json"}``); each must hash as recorded, else :class:`InputError`.
    Returns (and raises as :class:`ArcalWarning`) the warnings: a recorded input that changed or
    is gone, no recorded inputs, another arcal version."""
    notes = []
    ver = d.get("arcal_version")
    mine = tool_version()
    if not isinstance(ver, str) or not ver:
        notes.append(f"{source}: arcal_version: not recorded; which arcal wrote it is unknown")
    elif ver != mine:
        notes.append(f"{source}: arcal_version: written by arcal {ver}, this is arcal {mine}; the format is the "
                     "same but estimates may differ: recalibrate to be sure")
    inputs = d.get("inputs")
    if inputs is None:
        notes.append(f"{source}: inputs: no inputs recorded; where its values came from cannot be checked")
        inputs = {}
    if not isinstance(inputs, dict):
        raise InputError("must be an object of {name: {path, sha256}}", source=source, field="inputs")
    for name, rec in inputs.items():
        if not isinstance(rec, dict) or not isinstance(rec.get("path"), str) or not isinstance(rec.get("sha256"), str):
            raise InputError("must be {\"path\": ..., \"sha256\": ...}", source=source, field=f"inputs.{name}")
        if not re.fullmatch(r"[0-9a-f]{64}", rec["sha256"]):
            raise InputError(f"{rec['sha256'][:80]!r} is not a sha256 (64 hex digits)", source=source,
                             field=f"inputs.{name}.sha256")
    for name, path in (given or {}).items():
        if path is None or name not in inputs:
            continue
        now = _hash_of(Path(path))
        if now != inputs[name]["sha256"]:
            raise InputError(f"recorded {name} {inputs[name]['path']} with sha256 {inputs[name]['sha256'][:12]}..., but "
                             f"the {name} given ({path}) hashes {now[:12]}...: this file was made from other inputs",
                             source=source, field=f"inputs.{name}.sha256")
    for name, rec in inputs.items():
        if given and given.get(name) is not None:
            continue
        p = recorded_path(rec["path"], source)  # beside the file (inside a folder being written: there now)
        if not p.exists():
            notes.append(f"{source}: inputs.{name}: {rec['path']} no longer exists; its hash cannot be checked")
            continue
        try:
            now = _hash_of(p)
        except (InputError, OSError):
            notes.append(f"{source}: inputs.{name}: {rec['path']} cannot be read; its hash cannot be checked")
            continue
        if now != rec["sha256"]:
            notes.append(f"{source}: inputs.{name}: {rec['path']} changed since this file was written (sha256 "
                         f"{rec['sha256'][:12]}... recorded, {now[:12]}... now)")
    for n in notes:
        warnings.warn(ArcalWarning(n), stacklevel=2)
    return notes


# -- reading ------------------------------------------------------------------------------------------


_WRITTEN_BY = {"display": "arcal calibrate display --out display.json", "calibration": "arcal calibrate spaam --out calibration.json"}


def _other_kind(text: str, p, kind: str) -> str | None:
    """What a file that is not JSON looks like (a camera model, a profile, a CSV), said plainly."""
    head = text.lstrip()[:4096]
    want = f"not an arcal {kind} file ({_WRITTEN_BY.get(kind, 'arcal')} writes one)"
    if p.suffix == ".cameramodel" or re.search(r"""['"]lensmodel['"]\s*:""", head):
        return f"this is a camera model (mrcal .cameramodel; it goes to --camera), {want}"
    if p.suffix == ".toml" or re.match(r"(#[^\n]*\n|\s)*(\w+\s*=|\[[\w.]+\])", head):
        return f"this is a TOML file (a headset, user or station profile?), {want}"
    if p.suffix == ".csv":
        return f"this is a CSV file, {want}"
    return None


def read_json(path, *, kind: str, field: str | None = None) -> dict:
    """A JSON file of the given ``kind`` (type tag ``"arcal"``) in a format version this arcal reads."""
    p = require_input_file(path, field=field)
    text = read_input_text(p, field=field)
    try:
        d = json.loads(text, parse_constant=_no_constant)
    except InputError as exc:
        raise InputError(exc.detail, source=str(p)) from None
    except json.JSONDecodeError as exc:
        raise InputError(_other_kind(text, p, kind) or f"not valid JSON ({exc.__class__.__name__}: {exc})",
                         source=str(p)) from None
    except RecursionError:
        raise InputError("not valid JSON (nested too deeply)", source=str(p)) from None
    if isinstance(d, dict) and d.get("arcal") in _WRITTEN_BY and d.get("arcal") != kind:
        raise InputError(f"this is an arcal {d['arcal']} file, not an arcal {kind} file ({_WRITTEN_BY[kind]} "
                         "writes one)", source=str(p), field="arcal")
    if not isinstance(d, dict) or d.get("arcal") != kind:
        raise InputError(f"not an arcal {kind} file (expected \"arcal\": \"{kind}\")", source=str(p), field="arcal")
    v = d.get("version")
    ok = _READ_VERSIONS.get(kind, (1,))
    if isinstance(v, bool) or not isinstance(v, int):
        raise InputError(f"unsupported version {v!r} (expected a whole number)", source=str(p), field="version")
    if v > max(ok):
        raise InputError(f"format version {v} was written by a newer arcal ({d.get('arcal_version', 'unknown')}); this "
                         f"arcal ({tool_version()}) reads {kind} versions up to {max(ok)}: upgrade arcal",
                         source=str(p), field="version")
    if v not in ok:
        raise InputError(f"unsupported version {v!r} (this arcal reads {', '.join(map(str, ok))})", source=str(p),
                         field="version")
    return d


def _no_constant(name):
    raise InputError(f"{name} is not JSON (numbers must be finite)")


def _arr(d, key, shape, src, prefix):
    if not isinstance(d, dict):
        raise InputError("must be an object", source=src, field=prefix.rstrip("."))
    if key not in d:
        raise InputError("missing", source=src, field=prefix + key)
    v = d[key]
    if _has_non_number(v):
        raise InputError("not numeric (numbers only: no strings, booleans or nulls)", source=src, field=prefix + key)
    try:
        a = np.asarray(v, float)
    except (TypeError, ValueError):
        raise InputError("not numeric", source=src, field=prefix + key) from None
    if a.shape != shape or not np.all(np.isfinite(a)):
        raise InputError(f"must be finite with shape {shape}", source=src, field=prefix + key)
    return a


def _has_non_number(v) -> bool:
    if isinstance(v, bool) or v is None or isinstance(v, (str, dict)):
        return True
    if isinstance(v, list):
        return any(_has_non_number(x) for x in v)
    return not isinstance(v, (int, float))


def _count(d, key, src, prefix) -> int:
    v = d.get(key)
    if v is None:
        raise InputError("missing", source=src, field=prefix + key)
    if isinstance(v, bool) or not isinstance(v, int):
        raise InputError(f"{v!r} is not a whole number of pixels", source=src, field=prefix + key)
    return int(limits.SCREEN_SIZE_PX.check(v, source=src, field=prefix + key))


def screen_from_dict(d: dict, *, source: str, prefix: str) -> VirtualScreen:
    """One virtual screen, checked for physical sense: in front of the viewer (centre at z < 0),
    facing them (normal within 60 deg of the view direction -z), at a plausible distance, with a
    plausible pixel pitch and pixel angle."""
    c = _arr(d, "center_m", (3,), source, prefix)
    R = _arr(d, "R_head_screen", (3, 3), source, prefix)
    pitch = limits.PIXEL_PITCH_M.check(float(_arr(d, "pitch_m", (), source, prefix)), source=source,
                                       field=prefix + "pitch_m")
    w, h = _count(d, "width_px", source, prefix), _count(d, "height_px", source, prefix)
    try:
        s = VirtualScreen(c, R, w, h, pitch)
    except ArcalValueError as exc:
        raise InputError(str(exc), source=source, field=prefix + "R_head_screen") from None
    om = d.get("optics_model")
    if om is not None:
        s = VirtualScreen(c, R, w, h, pitch, _optics_from_dict(om, s, source, prefix + "optics_model"))
    if c[2] >= 0:
        raise InputError(f"the screen centre is at z = {c[2]:+.4g} m, behind the viewer (in front is z < 0; the view "
                         "direction is -z)", source=source, field=prefix + "center_m")
    if s.normal_m[2] > -0.5:
        raise InputError("the screen does not face the viewer (its z axis must point along -z, within 60 deg)",
                         source=source, field=prefix + "R_head_screen")
    dist = float(s.distance_from(np.zeros(3)))
    limits.DISPLAY_DISTANCE_M.check(dist, source=source, field=prefix + "center_m")
    limits.PIXEL_ANGLE_RAD.check(pitch / dist, source=source, field=prefix + "pitch_m")
    return s


def _optics_from_dict(om, screen, source, field):
    """A screen's ``optics_model`` record (:meth:`arcal.optics.ImageOptics.as_dict`), checked."""
    from arcal.optics import ImageOptics, check_plausible

    if not isinstance(om, dict):
        raise InputError("must be an object or null", source=source, field=field)
    try:
        o = ImageOptics.from_dict(om)
    except (KeyError, TypeError, ValueError, ArcalValueError) as exc:
        raise InputError(f"is not a valid optics model ({exc})", source=source, field=field) from None
    check_plausible(o, screen, source=source, field=field)
    return o


def display_to_dict(display: Display) -> dict:
    out = {}
    for eye, s in (("left", display.left), ("right", display.right)):
        out[eye] = {"center_m": s.center_m, "R_head_screen": s.R_head_screen, "width_px": s.width_px,
                    "height_px": s.height_px, "pitch_m": s.pitch_m}
        if s.optics is not None:
            out[eye]["optics_model"] = s.optics.as_dict()
    return out


def display_from_dict(eyes: dict, *, source: str, prefix: str = "eyes.", one_eye: bool = False) -> Display | dict:
    """Both eyes' screens as a :class:`Display`; with ``one_eye``, the screens present (eye -> screen:
    a display.json of a one-eye capture)."""
    if not isinstance(eyes, dict):
        raise InputError("must be an object", source=source, field=prefix.rstrip("."))
    if one_eye:
        present = [e for e in ("left", "right") if e in eyes]
        if not present:
            raise InputError("holds neither eye", source=source, field=prefix.rstrip("."))
        return {e: screen_from_dict(eyes[e], source=source, prefix=f"{prefix}{e}.") for e in present}
    screens = []
    for eye in ("left", "right"):
        if eye not in eyes or not isinstance(eyes[eye], dict):
            if isinstance(eyes, dict) and any(e in eyes for e in ("left", "right")):
                only = next(e for e in ("left", "right") if e in eyes)
                raise InputError(f"measured the {only} eye only (a one-eye capture); SPAAM, rendering and scoring "
                                 "need both eyes' display", source=source, field=prefix + eye)
            raise InputError("missing", source=source, field=prefix + eye)
        screens.append(screen_from_dict(eyes[eye], source=source, prefix=f"{prefix}{eye}."))
    if screens[0].center_m[0] >= screens[1].center_m[0]:
        raise InputError("the left screen is not left of the right one (x_left < x_right)", source=source,
                         field=f"{prefix}left.center_m")
    return Display(*screens)


def load_display(path, *, given: dict | None = None) -> Display:
    """Read ``display.json`` (``arcal calibrate display``); provenance checked (:func:`check_provenance`)."""
    d = read_json(path, kind="display", field="--display")
    display = display_from_dict(d.get("eyes"), source=str(path))
    check_provenance(d, source=str(path), given=given)
    return display


def load_calibration(path, *, given: dict | None = None) -> dict:
    """Read a calibration file (``arcal calibrate spaam --out``): returns a dict with ``display``
    (:class:`Display` or None), ``centers_m`` ((2, 3) centres of rotation, left and right: each eye's
    ``rotation_center_m``, or its ``eye_position_m`` in files without it), ``nc_m``,
    ``alpha_rad``, ``models`` (the SPAAM model names), ``warnings`` (provenance) and the raw JSON.
    ``given``: inputs the user gives now (name -> path), checked against the recorded hashes."""
    d = read_json(path, kind="calibration", field="--calibration")
    src = str(path)
    disp = d.get("display")
    if disp is not None and not isinstance(disp, dict):
        raise InputError("must be an object or null", source=src, field="display")
    display = display_from_dict(disp, source=src, prefix="display.") if disp else None
    eyes = d.get("eyes")
    if not isinstance(eyes, dict) or not all(isinstance(eyes.get(e), dict) for e in ("left", "right")):
        raise InputError("needs both eyes (left and right)", source=src, field="eyes")
    rows = []
    for e in ("left", "right"):
        key = "rotation_center_m" if "rotation_center_m" in eyes[e] else "eye_position_m"
        c = _arr(eyes[e], key, (3,), src, f"eyes.{e}.")
        limits.EYE_OFFSET_M.check_all(c, source=src, field=f"eyes.{e}.{key}")
        if display is not None and display.screen(e).distance_from(c) <= 0:
            raise InputError("the screen is behind this eye", source=src,
                             field=f"eyes.{e}.{key}")
        rows.append(c)
    centers = np.stack(rows)
    sep = float(np.linalg.norm(centers[1] - centers[0]))
    if not (0.5 * limits.IPD_M.lo <= sep <= 1.5 * limits.IPD_M.hi) or centers[0, 0] >= centers[1, 0]:
        raise InputError(f"the eyes are {sep * 1e3:.1f} mm apart with the left at x = {centers[0, 0] * 1e3:.1f} mm, the "
                         f"right at {centers[1, 0] * 1e3:.1f} mm: expected the left eye left of the right, "
                         f"{0.5 * limits.IPD_M.lo * 1e3:g} to {1.5 * limits.IPD_M.hi * 1e3:g} mm apart",
                         source=src, field="eyes.right")
    model = d.get("eye_model", {})
    if not isinstance(model, dict):
        raise InputError("must be an object", source=src, field="eye_model")
    nc_mm = model.get("nc_mm", 7.29)
    if isinstance(nc_mm, bool) or not isinstance(nc_mm, (int, float)):
        raise InputError(f"{nc_mm!r} is not a number", source=src, field="eye_model.nc_mm")
    nc = limits.NC_M.check(nc_mm * 1e-3, source=src, field="eye_model.nc_mm")
    alpha = model.get("alpha_deg", [5.0, 3.0])
    if (not isinstance(alpha, list) or len(alpha) != 2
            or any(isinstance(a, bool) or not isinstance(a, (int, float)) for a in alpha)):
        raise InputError(f"{alpha!r} is not [nasal, inferior] in degrees", source=src, field="eye_model.alpha_deg")
    a_rad = [limits.ALPHA_RAD.check(math.radians(a), source=src, field="eye_model.alpha_deg") for a in alpha]
    models = d.get("model", [])
    models = [models] if isinstance(models, str) else models
    if not isinstance(models, list) or not all(isinstance(m, str) for m in models):
        raise InputError(f"{d.get('model')!r} is not a list of SPAAM model names", source=src, field="model")
    notes = check_provenance(d, source=src, given=given)
    return {"display": display, "centers_m": centers, "nc_m": nc, "alpha_rad": (a_rad[0], a_rad[1]),
            "models": models, "warnings": notes, "raw": d, "path": src}


def read_calibration_result(path, result_type, *, given: dict | None = None):
    """A calibration file read back as the result type that was written (:func:`calibration_record`
    takes it): ``result_type.from_dict`` of the content, after :func:`load_calibration`'s checks.
    ``result_type``: the station's ``calibration.station.EyeCalibration`` (named by the caller: this
    module imports no estimation code)."""
    return result_type.from_dict(load_calibration(path, given=given)["raw"])


# -- writing ------------------------------------------------------------------------------------------


def display_record(measurement: dict, *, inputs: dict) -> dict:
    """The ``display.json`` content: a display measurement's ``as_dict()`` with type tag, version
    and provenance of ``inputs`` (name -> path)."""
    return {"arcal": "display", "version": DISPLAY_VERSION, **measurement, **provenance(**inputs)}


def write_display(path, record: dict, *, force: bool = False, flag: str = "--out") -> Path:
    """Write ``display.json`` atomically; the record is checked by the reader's rules first."""
    display_from_dict(json.loads(json.dumps(_plain(record))).get("eyes"), source=str(path), one_eye=True)
    return atomic_write_json(path, _inputs_relative_to(record, path), force=force, flag=flag)


def calibration_record(result, *, display: Display | None, eye_model, inputs: dict) -> dict:
    """The calibration file content from a SPAAM result, the measured display, the eye model the
    fits used and the inputs (name -> path). ``result``: the station's eye stage result
    (``calibration.station.EyeCalibration``, written through its ``as_dict()``), or that JSON shape
    as a dict (``model``, ``eyes``, ``warnings``, optional ``reasons`` and ``ipd_mm``). ``model`` is
    always a list of the SPAAM models used."""
    if not isinstance(result, dict):
        result = result.as_dict()
    m = result.get("model", [])
    models = sorted({m} if isinstance(m, str) else set(m))
    rec = {"arcal": "calibration", "version": CALIBRATION_VERSION,
           "created": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
           **{k: v for k, v in result.items() if k not in ("model", "out")}, "model": models,
           "display": display_to_dict(display) if display is not None else None,
           "eye_model": {"nc_mm": eye_model.nc_m * 1e3,
                         "alpha_deg": [math.degrees(eye_model.alpha_nasal_rad),
                                       math.degrees(eye_model.alpha_inferior_rad)]},
           **provenance(**inputs)}
    return rec


def write_calibration(path, record: dict, *, force: bool = False, flag: str = "--out") -> Path:
    """Write a calibration file atomically (the one writer of ``calibration.json``)."""
    if record.get("arcal") != "calibration" or record.get("version") != CALIBRATION_VERSION:
        raise ArcalValueError("write_calibration takes a calibration_record()")
    return atomic_write_json(path, _inputs_relative_to(record, path), force=force, flag=flag)


def _plain(obj):
    from arcal.io import to_jsonable

    return to_jsonable(obj)
