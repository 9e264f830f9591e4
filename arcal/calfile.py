"""Calibration files: ``display.json`` (the measured display) and the calibration file that
``arcal calibrate spaam --out`` writes (display + the user's eyes), with provenance.

Both are JSON: ``{"arcal": KIND, "version": 1, "arcal_version": ..., "inputs": {name: {"path",
"sha256"}}, ...}``. Readers validate every field and name the file and field in errors.
"""

from __future__ import annotations

import json
import math
from importlib import metadata
from pathlib import Path

import numpy as np

from arcal.display import Display, VirtualScreen
from arcal.errors import ArcalValueError, InputError
from arcal.tabular import require_file

__all__ = ["tool_version", "provenance", "load_display", "display_to_dict", "load_calibration", "read_json"]


def tool_version() -> str:
    try:
        return metadata.version("arcal")
    except metadata.PackageNotFoundError:
        return "unknown"


def provenance(**inputs) -> dict:
    """``{"arcal_version": ..., "inputs": {name: {"path", "sha256"}}}`` for the given input files."""
    out = {}
    for name, path in inputs.items():
        if path is None:
            continue
        p = Path(path)
        if p.is_dir():
            out[name] = {"path": str(p), "sha256": _dir_sha256(p)}
        else:
            out[name] = {"path": str(p), "sha256": _sha256(p)}
    return {"arcal_version": tool_version(), "inputs": out}


def _sha256(p: Path) -> str:
    import hashlib

    h = hashlib.sha256()
    with open(p, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def _dir_sha256(p: Path) -> str:
    """Hash of a folder's files (names and contents), skipping simulation truth."""
    import hashlib

    h = hashlib.sha256()
    for f in sorted(x for x in p.rglob("*") if x.is_file() and x.name != "truth.json"):
        h.update(str(f.relative_to(p)).encode())
        h.update(_sha256(f).encode())
    return h.hexdigest()


def read_json(path, *, kind: str, field: str | None = None) -> dict:
    p = require_file(path, field=field)
    try:
        d = json.loads(p.read_text(encoding="utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise InputError(f"not valid JSON ({exc.__class__.__name__}: {exc})", source=str(p)) from None
    if not isinstance(d, dict) or d.get("arcal") != kind:
        raise InputError(f"not an arcal {kind} file (expected \"arcal\": \"{kind}\")", source=str(p), field="arcal")
    if d.get("version") != 1:
        raise InputError(f"unsupported version {d.get('version')!r}", source=str(p), field="version")
    return d


def _arr(d, key, shape, src, prefix):
    try:
        a = np.asarray(d[key], float)
    except KeyError:
        raise InputError("missing", source=src, field=prefix + key) from None
    except (TypeError, ValueError):
        raise InputError("not numeric", source=src, field=prefix + key) from None
    if a.shape != shape or not np.all(np.isfinite(a)):
        raise InputError(f"must be finite with shape {shape}", source=src, field=prefix + key)
    return a


def screen_from_dict(d: dict, *, source: str, prefix: str) -> VirtualScreen:
    c = _arr(d, "center_m", (3,), source, prefix)
    R = _arr(d, "R_head_screen", (3, 3), source, prefix)
    pitch = float(_arr(d, "pitch_m", (), source, prefix))
    if not (0 < pitch < 0.1):
        raise InputError(f"{pitch:g} m is implausible for a pixel pitch", source=source, field=prefix + "pitch_m")
    try:
        w, h = int(d["width_px"]), int(d["height_px"])
    except (KeyError, TypeError, ValueError):
        raise InputError("needs width_px and height_px", source=source, field=prefix + "width_px") from None
    if np.linalg.norm(c) > 1000:
        raise InputError("screen centre farther than 1 km", source=source, field=prefix + "center_m")
    try:
        return VirtualScreen(c, R, w, h, pitch)
    except ArcalValueError as exc:
        raise InputError(str(exc), source=source, field=prefix + "R_head_screen") from None


def display_to_dict(display: Display) -> dict:
    return {eye: {"center_m": s.center_m, "R_head_screen": s.R_head_screen, "width_px": s.width_px,
                  "height_px": s.height_px, "pitch_m": s.pitch_m}
            for eye, s in (("left", display.left), ("right", display.right))}


def display_from_dict(eyes: dict, *, source: str, prefix: str = "eyes.") -> Display:
    if not isinstance(eyes, dict):
        raise InputError("must be an object", source=source, field=prefix.rstrip("."))
    screens = []
    for eye in ("left", "right"):
        if eye not in eyes or not isinstance(eyes[eye], dict):
            raise InputError("missing", source=source, field=prefix + eye)
        screens.append(screen_from_dict(eyes[eye], source=source, prefix=f"{prefix}{eye}."))
    for eye, s in zip(("left", "right"), screens):
        if s.distance_from(np.zeros(3)) <= 0:
            raise InputError("the screen is behind the viewer", source=source, field=f"{prefix}{eye}.center_m")
    return Display(*screens)


def load_display(path) -> Display:
    """Read ``display.json`` (``arcal calibrate display``)."""
    d = read_json(path, kind="display", field="--display")
    return display_from_dict(d.get("eyes"), source=str(path))


def load_calibration(path) -> dict:
    """Read a calibration file (``arcal calibrate spaam --out``): returns a dict with ``display``
    (:class:`Display` or None), ``centers_m`` ((2, 3) centres of rotation, left and right: each eye's
    ``rotation_center_m``, or its ``eye_position_m`` in files without it), ``nc_m``,
    ``alpha_rad`` and the raw JSON."""
    d = read_json(path, kind="calibration", field="--calibration")
    src = str(path)
    display = display_from_dict(d["display"], source=src, prefix="display.") if d.get("display") else None
    eyes = d.get("eyes")
    if not isinstance(eyes, dict) or not all(e in eyes for e in ("left", "right")):
        raise InputError("needs both eyes (left and right)", source=src, field="eyes")
    key = "rotation_center_m"
    centers = np.stack([_arr(eyes[e], key if key in eyes[e] else "eye_position_m", (3,), src, f"eyes.{e}.")
                        for e in ("left", "right")])
    model = d.get("eye_model", {})
    nc = float(model.get("nc_mm", 7.29)) * 1e-3
    alpha = model.get("alpha_deg", [5.0, 3.0])
    if not (0 <= nc <= 0.02) or not math.isfinite(nc):
        raise InputError("implausible nc", source=src, field="eye_model.nc_mm")
    return {"display": display, "centers_m": centers, "nc_m": nc,
            "alpha_rad": (math.radians(float(alpha[0])), math.radians(float(alpha[1]))), "raw": d}
