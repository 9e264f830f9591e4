"""The station capture format: a folder with ``manifest.json``, images and alignments.

::

    manifest.json       what was captured (below)
    intrinsics/*.png    the station camera looking at a ChArUco board in many poses
    display/*.png       the station camera, at known positions in the eyebox, looking through the
                        display while it shows a ChArUco pattern
    alignments.csv      SPAAM alignments: eye,u_px,v_px,x_m,y_m,z_m[,fx_m,fy_m,fz_m]
    truth.json          only in simulation: the ground truth; measurement code never reads it

manifest.json::

    {"arcal": "station-capture", "version": 1,
     "camera": {"width_px": W, "height_px": H},
     "display": {"width_px": w, "height_px": h},
     "targets": {"intrinsics_board": {ChArUco, metres},
                 "display_pattern": {ChArUco in display pixels: square_px, marker_px, origin_px}},
     "intrinsics": [{"image": "intrinsics/000.png"}, ...],
     "display_views": [{"image": "display/left_00.png", "eye": "left",
                        "camera_position_m": [x, y, z], "camera_R_head_cam": [[...], [...], [...]]}, ...],
     "alignments": "alignments.csv"}

``camera_R_head_cam`` has the OpenCV camera axes (x right, y down, z forward) as columns in the
headset frame. Every path stays inside the folder: no absolute paths, no ``..``.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from arcal.errors import InputError
from arcal.tabular import require_file
from targets.charuco import CharucoBoard, DisplayPattern

__all__ = ["DisplayView", "Capture", "load_capture", "read_image", "MAX_IMAGE_PIXELS",
           "safe_relpath"]

MAX_IMAGE_PIXELS = 64 * 1024 * 1024
MANIFEST = "manifest.json"


@dataclass(frozen=True)
class DisplayView:
    image: Path
    eye: str
    camera_position_m: np.ndarray
    R_head_cam: np.ndarray


@dataclass(frozen=True)
class Capture:
    folder: Path
    camera_size_px: tuple[int, int]
    display_size_px: tuple[int, int] | None
    intrinsics_board: CharucoBoard | None
    display_pattern: DisplayPattern | None
    intrinsics_images: list[Path]
    display_views: list[DisplayView]
    alignments: Path | None
    manifest: dict


def safe_relpath(folder: Path, rel, *, source: str, field: str) -> Path:
    """A path from a manifest, confined to its folder (no absolute paths, no ``..``)."""
    if not isinstance(rel, str) or not rel:
        raise InputError("must be a relative path (a non-empty string)", source=source, field=field)
    p = Path(rel)
    if p.is_absolute() or ".." in p.parts:
        raise InputError(f"{rel!r} leaves the capture folder (absolute paths and '..' are refused)", source=source,
                         field=field)
    full = (folder / p).resolve()
    if folder.resolve() not in full.parents and full != folder.resolve():
        raise InputError(f"{rel!r} leaves the capture folder (through a link)", source=source, field=field)
    return folder / p


def read_image(path: Path, *, expect_size_px: tuple[int, int] | None = None, source: str | None = None):
    """An image file as a uint8 array (grey or RGB), with its size checked before decoding."""
    from PIL import Image

    src = source or str(path)
    require_file(path)
    try:
        with Image.open(path) as im:
            w, h = im.size
            if w * h > MAX_IMAGE_PIXELS:
                raise InputError(f"image of {w} x {h} px is larger than the limit of {MAX_IMAGE_PIXELS} px", source=src)
            if expect_size_px is not None and (w, h) != tuple(expect_size_px):
                raise InputError(f"image is {w} x {h} px, the manifest says {expect_size_px[0]} x {expect_size_px[1]}",
                                 source=src)
            arr = np.asarray(im.convert("L") if im.mode not in ("L", "RGB") else im)
    except InputError:
        raise
    except Exception as exc:  # PIL raises many kinds for a broken file
        raise InputError(f"not a readable image ({type(exc).__name__}: {exc})", source=src) from None
    return arr


def _size(d, source, field):
    try:
        w, h = int(d["width_px"]), int(d["height_px"])
    except (KeyError, TypeError, ValueError):
        raise InputError("needs width_px and height_px (whole numbers)", source=source, field=field) from None
    if not (0 < w <= 20000 and 0 < h <= 20000):
        raise InputError(f"implausible size {w} x {h} px", source=source, field=field)
    return (w, h)


def _matrix(v, shape, source, field):
    try:
        a = np.asarray(v, float)
    except (TypeError, ValueError):
        raise InputError("not a numeric array", source=source, field=field) from None
    if a.shape != shape or not np.all(np.isfinite(a)):
        raise InputError(f"must be a finite array of shape {shape}", source=source, field=field)
    return a


def load_capture(folder) -> Capture:
    """Read and check a capture folder's manifest (not the images: those are read when used)."""
    folder = Path(folder)
    if not folder.is_dir():
        raise InputError("no such capture folder", source=str(folder))
    mpath = folder / MANIFEST
    src = str(mpath)
    require_file(mpath)
    try:
        m = json.loads(mpath.read_text(encoding="utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise InputError(f"not valid JSON ({exc})", source=src) from None
    if not isinstance(m, dict) or m.get("arcal") != "station-capture":
        raise InputError("not an arcal station capture (expected \"arcal\": \"station-capture\")", source=src,
                         field="arcal")
    if m.get("version") != 1:
        raise InputError(f"unsupported version {m.get('version')!r} (this arcal reads 1)", source=src, field="version")
    cam = _size(m.get("camera", {}), src, "camera")
    disp = _size(m["display"], src, "display") if "display" in m else None
    targets = m.get("targets", {})
    if not isinstance(targets, dict):
        raise InputError("must be an object", source=src, field="targets")
    board = CharucoBoard.from_dict(targets["intrinsics_board"], source=src, field="targets.intrinsics_board") \
        if "intrinsics_board" in targets else None
    pattern = None
    if "display_pattern" in targets:
        t = targets["display_pattern"]
        try:
            pattern = DisplayPattern(int(t["squares_x"]), int(t["squares_y"]), int(t["square_px"]), int(t["marker_px"]),
                                     tuple(int(x) for x in t.get("origin_px", (0, 0))),
                                     str(t.get("dictionary", "DICT_5X5_100")))
            pattern.board  # validates
        except (KeyError, TypeError, ValueError) as exc:
            raise InputError(f"bad pattern definition ({exc})", source=src, field="targets.display_pattern") from None
    intr = []
    for i, rec in enumerate(m.get("intrinsics", [])):
        if not isinstance(rec, dict):
            raise InputError("must be an object", source=src, field=f"intrinsics[{i}]")
        intr.append(safe_relpath(folder, rec.get("image"), source=src, field=f"intrinsics[{i}].image"))
    views = []
    for i, rec in enumerate(m.get("display_views", [])):
        f = f"display_views[{i}]"
        if not isinstance(rec, dict):
            raise InputError("must be an object", source=src, field=f)
        eye = rec.get("eye")
        if eye not in ("left", "right"):
            raise InputError(f"eye must be 'left' or 'right', got {eye!r}", source=src, field=f + ".eye")
        pos = _matrix(rec.get("camera_position_m"), (3,), src, f + ".camera_position_m")
        if np.linalg.norm(pos) > 1.0:
            raise InputError(f"{np.linalg.norm(pos):.3g} m from the headset origin is implausible for the eyebox "
                             "(did you give mm?)", source=src, field=f + ".camera_position_m")
        R = _matrix(rec.get("camera_R_head_cam"), (3, 3), src, f + ".camera_R_head_cam")
        if np.abs(R.T @ R - np.eye(3)).max() > 1e-6 or np.linalg.det(R) < 0:
            raise InputError("is not a rotation matrix", source=src, field=f + ".camera_R_head_cam")
        views.append(DisplayView(safe_relpath(folder, rec.get("image"), source=src, field=f + ".image"), eye, pos, R))
    al = None
    if "alignments" in m:
        al = safe_relpath(folder, m["alignments"], source=src, field="alignments")
    if views and (pattern is None or disp is None):
        raise InputError("display views need targets.display_pattern and display", source=src, field="targets")
    if intr and board is None:
        raise InputError("intrinsics images need targets.intrinsics_board", source=src, field="targets")
    return Capture(folder, cam, disp, board, pattern, intr, views, al, m)
