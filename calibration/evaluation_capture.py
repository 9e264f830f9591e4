"""The alignment-evaluation capture: photos taken by a camera behind a headset, with the overlay and
the physical target, which ``arcal score --images`` scores. This module is the one that writes and
reads the format; a real rig writes the same files.

Layout of a capture folder::

    evaluation.json     the manifest (below)
    *.cameramodel       mrcal camera models of the camera behind each eye, one per view and eye:
                        intrinsics (any mrcal lens model) and extrinsics ``rt_cam_ref`` with the
                        headset frame as the reference (docs/conventions.md)
    *.png               per view and eye, two frames: ``display_off`` (the target seen through the
                        combiner, display dark) and ``display_on`` (the same, with the overlay)

Manifest (JSON)::

    {"arcal": "evaluation-capture", "version": 1,
     "target": {"kind": "card", "height_m": 0.08},          # the card of targets.card (4 dots)
     "views": [{"mode": "conventional", "depth_m": 0.5,
                "fixation_m": [0, 0, -0.5],                 # headset frame, what the eyes fixate
                "T_head_target": [[...4x4...]],             # the target's pose, headset frame
                "eyes": {"left": {"camera": "left-0.cameramodel", "display_off": "left-0-off.png",
                                  "display_on": "left-0-on.png"},
                         "right": {...}}}, ...]}

The overlay is what the display adds: ``display_on - display_off`` (display light cannot darken
the scene). Both frames must come from the same camera pose.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from arcal.conventions import EYES
from arcal.errors import InputError
from arcal.modes import MODE_NAMES
from arcal.tabular import read_text, require_file
from calibration.capture import read_image, safe_relpath

__all__ = ["EyeShot", "EvaluationView", "EvaluationCapture", "load_evaluation_capture", "write_manifest",
           "MANIFEST", "TYPE_TAG", "VERSION"]

MANIFEST = "evaluation.json"
#: views one capture may list: every rendering mode at up to 40 depths (each view is 4 photos)
MAX_VIEWS = 256
TYPE_TAG = "evaluation-capture"
VERSION = 1


@dataclass(frozen=True)
class EyeShot:
    camera: Path
    display_off: Path
    display_on: Path

    def camera_model(self):
        """The mrcal model, checked by :func:`calibration.camera.load_cameramodel` (a bounded read,
        physical sense of the intrinsics), and its extrinsics finite."""
        from calibration.camera import load_cameramodel

        m = load_cameramodel(self.camera, field="camera")
        if not np.all(np.isfinite(m.extrinsics_rt_fromref())):
            raise InputError("extrinsics must be finite", source=str(self.camera), field="extrinsics")
        return m

    def images(self):
        off = read_image(self.display_off)
        on = read_image(self.display_on, expect_size_px=(off.shape[1], off.shape[0]), source=str(self.display_on))
        return off, on


@dataclass(frozen=True)
class EvaluationView:
    mode: str
    depth_m: float
    fixation_m: np.ndarray
    T_head_target: np.ndarray
    eyes: dict  # eye -> EyeShot


@dataclass(frozen=True)
class EvaluationCapture:
    folder: Path
    target: dict
    views: list

    def card(self):
        from targets.card import CardTarget

        return CardTarget(height_m=float(self.target.get("height_m", 0.08)))


def _vec(v, n, src, field):
    try:
        a = np.asarray(v, float)
    except (TypeError, ValueError):
        raise InputError(f"must be a list of {n} numbers", source=src, field=field) from None
    if a.shape != (n,) or not np.all(np.isfinite(a)):
        raise InputError(f"must be a list of {n} finite numbers", source=src, field=field)
    return a


def load_evaluation_capture(folder) -> EvaluationCapture:
    """Read and check a capture folder; every error names the file and the field."""
    folder = Path(folder)
    if not folder.is_dir():
        raise InputError("no such capture folder", source=str(folder))
    mp = folder / MANIFEST
    src = str(mp)
    try:
        m = json.loads(read_text(require_file(mp)))
    except json.JSONDecodeError as exc:
        raise InputError(f"not valid JSON ({exc.msg}, line {exc.lineno})", source=src) from None
    if not isinstance(m, dict) or m.get("arcal") != TYPE_TAG:
        raise InputError(f"not an evaluation capture (its \"arcal\" field must be {TYPE_TAG!r})", source=src,
                         field="arcal")
    if m.get("version") != VERSION:
        raise InputError(f"version {m.get('version')!r} is not supported (this arcal reads {VERSION})", source=src,
                         field="version")
    target = m.get("target")
    if not isinstance(target, dict) or target.get("kind") != "card":
        raise InputError("must be {\"kind\": \"card\", \"height_m\": ...} (the card target)", source=src, field="target")
    h = target.get("height_m", 0.08)
    if isinstance(h, bool) or not isinstance(h, (int, float)) or not (0.01 <= h <= 1.0):
        raise InputError("must be a number of metres between 0.01 and 1", source=src, field="target.height_m")
    views = m.get("views")
    if not isinstance(views, list) or not views:
        raise InputError("must be a non-empty list", source=src, field="views")
    if len(views) > MAX_VIEWS:
        raise InputError(f"lists {len(views)} views; an evaluation holds one per mode and depth, at most {MAX_VIEWS} "
                         "(split the set into several captures)", source=src, field="views")
    out = []
    for i, v in enumerate(views):
        f = f"views[{i}]"
        if not isinstance(v, dict):
            raise InputError("must be a table", source=src, field=f)
        mode = v.get("mode")
        if not isinstance(mode, str) or mode not in MODE_NAMES:
            raise InputError(f"{mode!r} is not a rendering mode (one of {', '.join(MODE_NAMES)})", source=src,
                             field=f"{f}.mode")
        depth = v.get("depth_m")
        if isinstance(depth, bool) or not isinstance(depth, (int, float)) or not (0.05 <= depth <= 100):
            raise InputError("must be a number of metres between 0.05 and 100", source=src, field=f"{f}.depth_m")
        fix = _vec(v.get("fixation_m"), 3, src, f"{f}.fixation_m")
        if fix[2] >= 0:
            raise InputError("must lie in front of the viewer (z < 0)", source=src, field=f"{f}.fixation_m")
        try:
            T = np.asarray(v.get("T_head_target"), float)
        except (TypeError, ValueError):
            T = np.zeros(0)
        if (T.shape != (4, 4) or not np.all(np.isfinite(T)) or abs(np.linalg.det(T[:3, :3]) - 1) > 1e-6
                or np.abs(T[:3, :3].T @ T[:3, :3] - np.eye(3)).max() > 1e-6 or np.abs(T[3] - [0, 0, 0, 1]).max() > 0):
            raise InputError("must be a 4x4 rigid transform (an orthonormal rotation, a translation, last row "
                             "0 0 0 1)", source=src, field=f"{f}.T_head_target")
        # the view's stated depth and fixation are the target's: a row must not report another depth
        tol = max(0.005, 0.01 * depth)
        if abs(-T[2, 3] - depth) > tol:
            raise InputError(f"{depth:g} m contradicts the target's pose (T_head_target puts it {-T[2, 3]:g} m "
                             "ahead)", source=src, field=f"{f}.depth_m")
        if abs(-fix[2] - depth) > tol:
            raise InputError(f"fixates {-fix[2]:g} m ahead while the target is at {depth:g} m (the eyes fixate "
                             "the target)", source=src, field=f"{f}.fixation_m")
        eyes = v.get("eyes")
        if not isinstance(eyes, dict) or set(eyes) != set(EYES):
            raise InputError("must have a \"left\" and a \"right\" entry", source=src, field=f"{f}.eyes")
        shots = {}
        for e in EYES:
            rec = eyes[e]
            if not isinstance(rec, dict):
                raise InputError("must be a table", source=src, field=f"{f}.eyes.{e}")
            paths = {k: safe_relpath(folder, rec.get(k), source=src, field=f"{f}.eyes.{e}.{k}")
                     for k in ("camera", "display_off", "display_on")}
            shots[e] = EyeShot(**paths)
        for j, w in enumerate(out):
            if any(w.eyes[e].display_on == shots[e].display_on for e in EYES):
                raise InputError(f"shows the same photos as views[{j}] ({shots['left'].display_on.name}): each view "
                                 "counts once", source=src, field=f"{f}.eyes")
        out.append(EvaluationView(mode, float(depth), fix, T, shots))
    return EvaluationCapture(folder, {"kind": "card", "height_m": float(h)}, out)


def write_manifest(folder, *, target_height_m: float, views: list[dict]) -> Path:
    """Write ``evaluation.json`` into ``folder`` (a folder being built atomically by the caller).
    ``views``: dicts with the manifest's keys (paths relative to the folder)."""
    from arcal.io import to_jsonable

    p = Path(folder) / MANIFEST
    doc = {"arcal": TYPE_TAG, "version": VERSION, "target": {"kind": "card", "height_m": float(target_height_m)},
           "views": views}
    p.write_text(json.dumps(to_jsonable(doc), indent=1, allow_nan=False) + "\n")
    return p
