"""Reading SPAAM alignments: arcal's CSV, or a session folder of the Itoh & Klinker dataset.

CSV columns ``eye,u_px,v_px,x_m,y_m,z_m`` (eye ``left`` or ``right``; OpenCV pixels; points in the
headset frame, metres), optionally ``fx_m,fy_m,fz_m``: the point fixated during that alignment
(defaults to the aligned point).

Itoh format (``--format itoh``): a folder with ``MarkerSPAAM_DataSPAAM2D.txt`` (``u v`` a line),
``MarkerSPAAM_DataSPAAM3D.txt`` (``x y z`` in metres, tracker frame, the view direction -z) and
optionally ``P_WE.txt`` (Ubitrack's 3x4 result, one header line). One eye, reported as ``left``.
The dataset's pixel rows count upwards (the full model then reports fy < 0); ``rows_up=True``
(``--rows-up``) flips them to OpenCV's rows-down, ``v -> H - 1 - v`` with H the screen height
(1024: the dataset's display is 1280 x 1024, ``display_param_*.mat``).

Every reader applies the same checks to the points: finite, no farther than 100 m (metres, not
millimetres), in front of the viewer (z < 0) and no nearer than 5 cm.
"""

from __future__ import annotations

import re
import warnings
from pathlib import Path

import numpy as np

from arcal.errors import InputError
from arcal.tabular import read_csv, require_file
from calibration.spaam import Alignments

__all__ = ["read_alignments_csv", "read_itoh_session", "read_session", "check_points", "flip_rows",
           "ITOH_2D", "ITOH_3D", "ITOH_P", "ITOH_SCREEN_PX", "MAX_POINT_DISTANCE_M", "MIN_POINT_DISTANCE_M"]

ITOH_2D = "MarkerSPAAM_DataSPAAM2D.txt"
ITOH_3D = "MarkerSPAAM_DataSPAAM3D.txt"
ITOH_P = "P_WE.txt"
#: the Itoh dataset's display, width x height in pixels (``w``, ``h`` of its display_param_*.mat)
ITOH_SCREEN_PX = (1280, 1024)
MAX_POINT_DISTANCE_M = 100.0
MIN_POINT_DISTANCE_M = 0.05


def check_points(X, *, source: str, eye: str, fields=("x_m", "y_m", "z_m")) -> None:
    """Refuse aligned points no one can align: farther than 100 m (millimetres given for metres?),
    behind the viewer (z >= 0; the view direction is -z), or nearer than 5 cm. ``fields`` name the
    file's x, y and z fields in the message."""
    X = np.asarray(X, float)
    dist = np.linalg.norm(X, axis=1)
    if np.any(dist > MAX_POINT_DISTANCE_M):
        i = int(np.argmax(dist))
        raise InputError(f"point {i + 1} of the {eye} eye is {dist[i]:g} m away: implausible (did you give mm?)",
                         source=source, field=fields[0])
    if np.any(X[:, 2] >= 0):
        i = int(np.nonzero(X[:, 2] >= 0)[0][0])
        raise InputError(f"point {i + 1} of the {eye} eye lies behind the viewer (z = {X[i, 2]:g} m >= 0; the view "
                         "direction is -z)", source=source, field=fields[2])
    if np.any(dist < MIN_POINT_DISTANCE_M):
        i = int(np.argmin(dist))
        raise InputError(f"point {i + 1} of the {eye} eye lies at the eye (nearer than 5 cm)", source=source,
                         field=fields[0])


def flip_rows(al: Alignments, height_px: int) -> Alignments:
    """Pixel rows counted upwards -> OpenCV's rows-down: ``v -> height_px - 1 - v``."""
    q = al.q_px.copy()
    q[:, 1] = (height_px - 1) - q[:, 1]
    return Alignments(q, al.X_m, al.F_m)


def read_alignments_csv(path) -> dict[str, Alignments]:
    """Per eye present in the file, its :class:`Alignments`."""
    cols = {"eye": ("left", "right"), "u_px": float, "v_px": float, "x_m": float, "y_m": float, "z_m": float}
    opt = {"fx_m": float, "fy_m": float, "fz_m": float}
    rows = read_csv(path, cols, optional=opt)
    out = {}
    for eye in ("left", "right"):
        rs = [r for r in rows if r["eye"] == eye]
        if not rs:
            continue
        q = np.array([[r["u_px"], r["v_px"]] for r in rs])
        X = np.array([[r["x_m"], r["y_m"], r["z_m"]] for r in rs])
        F = X.copy()
        for i, r in enumerate(rs):
            f = [r.get(k) for k in ("fx_m", "fy_m", "fz_m")]
            if any(v is not None for v in f):
                if any(v is None for v in f):
                    raise InputError("give all of fx_m, fy_m, fz_m or none", source=str(path), field="fx_m")
                F[i] = f
        check_points(X, source=str(path), eye=eye)
        if not np.array_equal(F, X):
            check_points(F, source=str(path), eye=eye, fields=("fx_m", "fy_m", "fz_m"))
        out[eye] = Alignments(q, X, F)
    return out


def _session_names(d: Path) -> list[str]:
    names = [p.name for p in d.iterdir() if p.is_dir() and (p / ITOH_2D).is_file()]
    num = sorted(int(n) for n in names if re.fullmatch(r"\d+", n))
    other = sorted(n for n in names if not re.fullmatch(r"\d+", n))
    parts = other[:]
    i = 0
    while i < len(num):  # contiguous runs as a-b
        j = i
        while j + 1 < len(num) and num[j + 1] == num[j] + 1:
            j += 1
        parts.append(f"{num[i]}-{num[j]}" if j > i + 1 else ", ".join(str(x) for x in num[i:j + 1]))
        i = j + 1
    return parts


def read_itoh_session(folder, *, rows_up: bool = False, height_px: int = ITOH_SCREEN_PX[1]):
    """``(Alignments, P_ubitrack or None)`` of one session folder of the Itoh dataset. With
    ``rows_up`` the pixel rows are flipped to rows-down (:func:`flip_rows`); Ubitrack's P is then
    flipped the same way, so that it still predicts the pixels it was fitted to."""
    d = Path(folder)
    if not d.is_dir():
        raise InputError("not a folder (the Itoh format reads a session folder)", source=str(d))
    if not (d / ITOH_2D).exists():
        names = _session_names(d)
        if names:
            raise InputError(f"the root of the Itoh dataset: choose a session ({', '.join(names)})", source=str(d))
        raise InputError(f"not an Itoh session folder (no {ITOH_2D})", source=str(d))
    q = _txt(d / ITOH_2D, 2)
    X = _txt(d / ITOH_3D, 3)
    if len(q) != len(X):
        raise InputError(f"{len(q)} pixels but {len(X)} points ({ITOH_3D})", source=str(d / ITOH_2D))
    check_points(X, source=str(d / ITOH_3D), eye="left", fields=("x (column 1)", "y (column 2)", "z (column 3)"))
    P = None
    if (d / ITOH_P).exists():
        require_file(d / ITOH_P)
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("error")
                P = np.loadtxt(d / ITOH_P, skiprows=1)
        except (ValueError, UserWarning) as exc:
            raise InputError(f"not a 3x4 matrix after one header line ({exc})", source=str(d / ITOH_P)) from None
        if P.shape != (3, 4) or not np.all(np.isfinite(P)):
            raise InputError("not a 3x4 matrix after one header line", source=str(d / ITOH_P))
    al = Alignments(q, X)
    if rows_up:
        al = flip_rows(al, height_px)
        if P is not None:
            P = np.array([[1.0, 0, 0], [0, -1.0, height_px - 1.0], [0, 0, 1.0]]) @ P
    return al, P


def read_session(path, *, fmt: str = "csv", rows_up: bool = False, height_px: int | None = None):
    """One session's alignments per eye, whatever the format: ``({eye: Alignments}, P_ubitrack or
    None, the file or folder read)``. A CSV path may be a capture folder (its alignments.csv).
    ``rows_up`` flips pixel rows to rows-down with the screen height ``height_px`` (the Itoh format
    defaults to its 1024)."""
    src = Path(path)
    if fmt == "itoh":
        al, P = read_itoh_session(src, rows_up=rows_up, height_px=height_px or ITOH_SCREEN_PX[1])
        return {"left": al}, P, src
    if fmt != "csv":
        raise InputError(f"unknown format {fmt!r} (csv or itoh)", field="--format")
    if src.is_dir():
        from calibration.capture import capture_alignments_path

        if not ((src / "manifest.json").exists() or (src / "manifest.toml").exists()):
            if (src / ITOH_2D).exists() or _session_names(src):
                raise InputError("an Itoh dataset folder: add --format itoh", source=str(src))
            raise InputError("a folder without manifest.toml or manifest.json (a station capture: arcal station "
                             "init; for the Itoh dataset add --format itoh)", source=str(src))
        src = capture_alignments_path(src)
    sets = read_alignments_csv(src)
    if rows_up:
        if height_px is None:
            raise InputError("--rows-up needs the screen height: give --display", field="--rows-up")
        sets = {e: flip_rows(a, height_px) for e, a in sets.items()}
    return sets, None, src


def _txt(path: Path, ncol: int) -> np.ndarray:
    require_file(path)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            a = np.loadtxt(path, ndmin=2)
    except (ValueError, UserWarning) as exc:
        msg = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise InputError(f"not a whitespace-separated table of numbers ({msg})", source=str(path)) from None
    if a.size == 0:
        raise InputError("empty: no alignments", source=str(path))
    if a.shape[1] != ncol:
        raise InputError(f"expected {ncol} columns, got {a.shape[1]}", source=str(path))
    if not np.all(np.isfinite(a)):
        raise InputError("contains NaN or inf", source=str(path))
    return a


def write_alignments_csv(path, rows) -> Path:
    """Write alignments as :func:`read_alignments_csv` reads them: rows ``(eye, u_px, v_px, x_m, y_m, z_m)``
    (9 significant digits)."""
    import csv
    import io

    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["eye", "u_px", "v_px", "x_m", "y_m", "z_m"])
    for r in rows:
        w.writerow([r[0]] + [f"{x:.9g}" for x in r[1:]])
    p = Path(path)
    p.write_text(buf.getvalue())
    return p
