"""``arcal export``: a calibration for engines (OpenXR pose + field of view, Unity matrices, and a
per-frame stream for a gaze log). Conventions: :mod:`arcal.export`, docs/export.md."""

from __future__ import annotations

import argparse
import io
import json
import math
import re

from arcal.cli.common import emit, format_table
from arcal.errors import InputError, UnitError, reason_of
from arcal.units import parse_length_m

__all__ = ["register"]


def register(sub):
    x = sub.add_parser("export", help="a calibration for engines: OpenXR pose and fov, Unity matrices, a gaze stream")
    xs = x.add_subparsers(dest="what", metavar="WHAT", parser_class=type(x))
    xs.required = True

    o = xs.add_parser("openxr", help="per eye: pose (position, orientation) and XrFovf angles, P, no-parallax offset")
    _common(o)
    o.set_defaults(func=cmd_openxr)

    u = xs.add_parser("unity", help="per eye: 4x4 view and projection matrices and the camera transform for Unity")
    _common(u)
    u.add_argument("--znear", default="5cm", help="near clip plane (default 5cm)")
    u.add_argument("--zfar", default="100m", help="far clip plane (default 100m)")
    u.set_defaults(func=cmd_unity)

    s = xs.add_parser("stream", help="per frame of a gaze log: each eye's pose and fov (JSON lines)")
    s.add_argument("calibration", metavar="CAL.json", help="calibration file (arcal calibrate spaam --out)")
    s.add_argument("gaze", metavar="GAZE.csv", help="gaze log in the trace layout: t_s,fx_m,fy_m,fz_m[,event]")
    s.add_argument("--out", metavar="FILE", help="write the JSON lines to FILE instead of stdout")
    s.add_argument("--force", action="store_true", help="overwrite an existing --out file")
    s.add_argument("--json", action="store_true", help="with --out: print a JSON summary on stdout")
    s.set_defaults(func=cmd_stream)

    for p in (o, u, s):
        p.add_argument("--debug", action="store_true", help=argparse.SUPPRESS)


def _common(p):
    p.add_argument("calibration", metavar="CAL.json", help="calibration file (arcal calibrate spaam --out)")
    p.add_argument("--resolution", help="image size WxH in pixels, for calibrations without a display (e.g. 1280x720)")
    p.add_argument("--out", metavar="FILE", help="also write the JSON to FILE")
    p.add_argument("--force", action="store_true", help="overwrite an existing --out file")
    p.add_argument("--json", action="store_true", help="print the JSON on stdout")


def _resolution(text):
    if text is None:
        return None
    m = re.match(r"^\s*(\d+)\s*[xX]\s*(\d+)\s*$", str(text))
    if not m or int(m.group(1)) < 1 or int(m.group(2)) < 1 or int(m.group(1)) > 100000 or int(m.group(2)) > 100000:
        raise InputError(f"cannot read {text!r} as WxH pixels (e.g. 1280x720)", field="--resolution")
    return int(m.group(1)), int(m.group(2))


def _length(text, flag):
    try:
        return parse_length_m(text, name=flag)
    except UnitError as exc:
        raise InputError(reason_of(exc, flag), field=flag) from None


def _load(args):
    from arcal.export import load_for_export
    from arcal.io import check_can_write

    if args.out:
        check_can_write(args.out, force=args.force)
    return load_for_export(args.calibration, resolution=_resolution(getattr(args, "resolution", None)))


def _write(args, out):
    from arcal.io import atomic_write_json

    if args.out:
        atomic_write_json(args.out, out, force=args.force)
        out["out"] = args.out


def cmd_openxr(args) -> int:
    from arcal.export import openxr_export

    out = openxr_export(_load(args))
    _write(args, out)
    rows = []
    for e, r in out["eyes"].items():
        f = r["fov"]
        rows.append([e, tuple(round(v * 1e3, 4) for v in r["pose"]["position_m"]),
                     tuple(round(v, 6) for v in r["pose"]["orientation_xyzw"]),
                     tuple(round(math.degrees(f[k]), 4) for k in ("angle_left", "angle_right", "angle_up", "angle_down")),
                     f"{r['width_px']}x{r['height_px']}", f"{r['skew_residual_px']:.3g}"])
    text = format_table(rows, ["eye", "position (mm)", "orientation (x, y, z, w)", "fov l, r, u, d (deg)", "size",
                               "skew residual (px)"])
    for e, r in out["eyes"].items():
        if not r["representable"]:
            text += (f"\n{e}: P has skew {r['intrinsics_px']['skew']:.4g} px; a pose and four angles reproduce it to "
                     f"{r['skew_residual_px']:.3g} px at worst")
    if args.out:
        text += f"\nwrote {args.out}"
    return emit(out, args, text)


def cmd_unity(args) -> int:
    from arcal.export import unity_export

    zn, zf = _length(args.znear, "--znear"), _length(args.zfar, "--zfar")
    if not (0 < zn < zf <= 1e5):
        raise InputError("need 0 < znear < zfar <= 100 km", field="--znear")
    out = unity_export(_load(args), znear_m=zn, zfar_m=zf)
    _write(args, out)
    lines = []
    for e, r in out["eyes"].items():
        lines.append(f"{e}: worldToCameraMatrix (row-major)")
        lines += ["  " + "  ".join(f"{v: .6f}" for v in row) for row in r["world_to_camera"]]
        lines.append(f"{e}: projectionMatrix (row-major)")
        lines += ["  " + "  ".join(f"{v: .6f}" for v in row) for row in r["projection"]]
    if args.out:
        lines.append(f"wrote {args.out}")
    return emit(out, args, "\n".join(lines))


def cmd_stream(args) -> int:
    import sys

    from arcal.export import load_for_export, stream_records
    from arcal.gaze.trace import read_trace
    from arcal.io import atomic_write_text, check_can_write, to_jsonable
    from arcal.viewer import StereoViewer

    if args.out:
        check_can_write(args.out, force=args.force)
    cal = load_for_export(args.calibration)
    eyes = [cal["eyes"][e] for e in ("left", "right")]
    viewer = StereoViewer([d["rotation_center_m"] for d in eyes], tuple(d["model"] for d in eyes))
    trace = read_trace(args.gaze, viewer=viewer)
    buf = io.StringIO()
    n = 0
    for rec in stream_records(cal, trace):
        buf.write(json.dumps(to_jsonable(rec), allow_nan=False) + "\n")
        n += 1
    if not args.out:
        sys.stdout.write(buf.getvalue())
        return 0
    atomic_write_text(args.out, buf.getvalue(), force=args.force)
    return emit({"out": args.out, "n_frames": n, "calibration": args.calibration, "gaze": args.gaze}, args,
                f"wrote {args.out}: {n} frames x 2 eyes (pose and fov per line)")
