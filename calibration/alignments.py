"""Reading SPAAM alignments: arcal's CSV, or a session folder of the Itoh & Klinker dataset.

CSV columns ``eye,u_px,v_px,x_m,y_m,z_m`` (eye ``left`` or ``right``; OpenCV pixels; points in the
headset frame, metres), optionally ``fx_m,fy_m,fz_m``: the point fixated during that alignment
(defaults to the aligned point).

Itoh format (``--format itoh``): a folder with ``MarkerSPAAM_DataSPAAM2D.txt`` (``u v`` a line),
``MarkerSPAAM_DataSPAAM3D.txt`` (``x y z`` in metres, tracker frame) and optionally ``P_WE.txt``
(Ubitrack's 3x4 result, one header line). One eye, reported as ``left``. The pixels are taken as
the dataset gives them (its rows count upwards: the full model then reports fy < 0).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from arcal.errors import InputError
from arcal.tabular import read_csv, require_file
from calibration.spaam import Alignments

__all__ = ["read_alignments_csv", "read_itoh_session", "ITOH_2D", "ITOH_3D", "ITOH_P"]

ITOH_2D = "MarkerSPAAM_DataSPAAM2D.txt"
ITOH_3D = "MarkerSPAAM_DataSPAAM3D.txt"
ITOH_P = "P_WE.txt"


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
        dist = np.linalg.norm(X, axis=1)
        if np.any(dist > 100):
            raise InputError(f"a point {dist.max():g} m away is implausible (did you give mm?)", source=str(path),
                             field="x_m")
        if np.any(X[:, 2] >= 0):
            i = int(np.nonzero(X[:, 2] >= 0)[0][0])
            raise InputError(f"point {i + 1} of the {eye} eye lies behind the viewer (z >= 0; the view direction is -z)",
                             source=str(path), field="z_m")
        if np.any(np.linalg.norm(X, axis=1) < 0.05):
            raise InputError("a point lies at the eye (nearer than 5 cm)", source=str(path), field="x_m")
        out[eye] = Alignments(q, X, F)
    return out


def read_itoh_session(folder):
    """``(Alignments, P_ubitrack or None)`` of one session folder of the Itoh dataset."""
    d = Path(folder)
    if not d.is_dir():
        raise InputError("not a folder (the Itoh format reads a session folder)", source=str(d))
    q = _txt(d / ITOH_2D, 2)
    X = _txt(d / ITOH_3D, 3)
    if len(q) != len(X):
        raise InputError(f"{len(q)} pixels but {len(X)} points ({ITOH_3D})", source=str(d / ITOH_2D))
    P = None
    if (d / ITOH_P).exists():
        try:
            P = np.loadtxt(d / ITOH_P, skiprows=1)
        except ValueError as exc:
            raise InputError(f"not a 3x4 matrix after one header line ({exc})", source=str(d / ITOH_P)) from None
        if P.shape != (3, 4) or not np.all(np.isfinite(P)):
            raise InputError("not a 3x4 matrix after one header line", source=str(d / ITOH_P))
    return Alignments(q, X), P


def _txt(path: Path, ncol: int) -> np.ndarray:
    require_file(path)
    try:
        a = np.loadtxt(path, ndmin=2)
    except ValueError as exc:
        raise InputError(f"not a whitespace-separated table of numbers ({exc})", source=str(path)) from None
    if a.shape[1] != ncol:
        raise InputError(f"expected {ncol} columns, got {a.shape[1]}", source=str(path))
    if not np.all(np.isfinite(a)):
        raise InputError("contains NaN or inf", source=str(path))
    return a
