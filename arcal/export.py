"""Export a calibration to engines: per eye a pose and four field-of-view angles (OpenXR's
``XrPosef`` + ``XrFovf``), Unity's view and projection matrices, and a per-frame stream for a gaze log.

Frames (docs/conventions.md): everything is in the headset frame, x right, y up, view direction
-z, metres. Each eye's 3x4 ``P`` (OpenCV pixels: x right, y down, integer coordinates at pixel
centres) is split as ``P ~ K R [I | -C]`` (:func:`arcal.projection.decompose_projection_3x4` with
rows counting downwards: fx, fy > 0, the overall sign of P free): ``C`` is the centre of projection,
``K = [[fx, s, cx], [0, fy, cy], [0, 0, 1]]``.

Pose
    ``position_m = C``. ``orientation_xyzw`` is the rotation ``R(q)`` whose columns are the view
    frame's axes in the headset frame, ``R(q) = R^T diag(1, -1, -1)``: x right, y up (the image's
    rows counted upwards) and z backwards (the camera looks down -z). That is OpenXR's view space
    (and OpenGL's eye space): a headset point X has view coordinates ``R(q)^T (X - position) =
    (x, y, z)``, in front when ``z < 0``. When the application's reference space is the headset
    frame (OpenXR's VIEW space centred between the no-parallax points), the pose is used as is; in
    any other space, compose it with the headset's pose in that space.
Field of view (radians, ``XrFovf``)
    ``angle_left = atan(-(cx + 0.5) / fx)``, ``angle_right = atan((W - 0.5 - cx) / fx)``,
    ``angle_up = atan((cy + 0.5) / fy)``, ``angle_down = atan(-(H - 0.5 - cy) / fy)``: the outer
    pixel edges (-0.5 and W - 0.5, conventions page). Left and down are negative for a principal
    point inside the image. The pixel of X is then ``u = (x/-z - tan left) / (tan right - tan left) W
    - 0.5``, ``v = (tan up - y/-z) / (tan up - tan down) H - 0.5``, exactly ``P``'s pixel when
    ``s = 0``.
Skew
    A pose and four angles cannot hold ``s``: the export says ``representable: false`` and gives the
    largest pixel difference over the image, ``|s| max(|-0.5 - cy|, |H - 0.5 - cy|) / fy``.
Gaze-contingent use
    The no-parallax offset ``N(0) - C_rot = R(-alpha) (0, 0, -nc)`` and the centre of rotation
    ``C_rot`` (where the calibration has them) give the eye point for a tracked gaze,
    ``N(theta) = C_rot + R(-theta_v, -theta_h, 0) offset`` (Eq. 2); :func:`stream` does that per frame
    and recomputes each eye's off-axis field of view onto the calibrated screen.
"""

from __future__ import annotations

import math

import numpy as np

from arcal.calfile import load_calibration
from arcal.conventions import EYES, T_GL_CV
from arcal.display import Display, VirtualScreen
from arcal.errors import InputError
from arcal.eye import EyeModel
from arcal.projection import decompose_projection_3x4

__all__ = ["pose_fov_from_projection", "openxr_export", "unity_export", "pose_fov_for_eye_points",
           "stream_records", "load_for_export", "gl_frustum_from_fov", "view_matrix_from_pose",
           "REPRESENTABLE_PX"]

#: Skew below this many pixels over the image counts as representable by a pose and four angles.
REPRESENTABLE_PX = 1e-6
#: Unity's world is left-handed (x right, y up, z forward): Unity point = S @ headset point.
S_UNITY_HEAD = np.diag([1.0, 1.0, -1.0])


def _fov_from_K(K, width_px, height_px):
    fx, s, cx = K[0]
    fy, cy = K[1, 1], K[1, 2]
    W, H = float(width_px), float(height_px)
    tl, tr = -(cx + 0.5) / fx, (W - 0.5 - cx) / fx
    tu, td = (cy + 0.5) / fy, -(H - 0.5 - cy) / fy
    fov = {"angle_left": math.atan(tl), "angle_right": math.atan(tr), "angle_up": math.atan(tu),
           "angle_down": math.atan(td)}
    residual = abs(s) * max(abs(-0.5 - cy), abs(H - 0.5 - cy)) / fy
    return fov, float(s), float(residual)


def _quat_xyzw(R_head_view) -> list:
    from scipy.spatial.transform import Rotation

    q = Rotation.from_matrix(R_head_view).as_quat()  # scalar last: x, y, z, w
    return (q if q[3] >= 0 else -q).tolist()


def pose_fov_from_projection(P, width_px: int, height_px: int) -> dict:
    """Pose (headset frame), field of view and skew residual of one eye's 3x4 ``P`` (module docstring)."""
    K, R, C = decompose_projection_3x4(P, rows="down")  # OpenXR's field of view counts rows downwards
    if R[2, 2] > 0:
        # P up to sign: the sign that puts a point 1 m ahead of its centre (headset -z) in front; a 3x3
        # part of negative determinant then is a mirror image (one pixel axis reversed)
        P = np.asarray(P, float)
        w = float(P[2] @ np.r_[C + np.array([0.0, 0.0, -1.0]), 1.0])
        if np.sign(w) * np.linalg.det(P[:, :3]) < 0:
            raise ValueError("P is mirrored: one of its pixel axes runs the other way (rows counted upwards, or "
                             "columns right to left; flip it: v -> H - 1 - v or u -> W - 1 - u)")
        raise ValueError("P looks backwards (+z): its points lie behind the viewer")
    R_head_view = R.T @ T_GL_CV
    fov, skew, residual = _fov_from_K(K, width_px, height_px)
    return {"pose": {"position_m": C.tolist(), "orientation_xyzw": _quat_xyzw(R_head_view)},
            "fov": fov, "width_px": int(width_px), "height_px": int(height_px),
            "intrinsics_px": {"fx": float(K[0, 0]), "fy": float(K[1, 1]), "cx": float(K[0, 2]), "cy": float(K[1, 2]),
                              "skew": skew},
            "skew_residual_px": residual, "representable": bool(residual <= REPRESENTABLE_PX),
            "R_head_view": R_head_view}


def gl_frustum_from_fov(fov: dict, *, znear_m: float = 0.05, zfar_m: float = 100.0) -> np.ndarray:
    """OpenGL projection (4, 4) of four field-of-view angles: glFrustum with l, r, b, t =
    ``znear tan(angle)``; NDC x = -1 / +1 on the outer pixel edges, y = +1 on the top edge."""
    if not (0 < znear_m < zfar_m):
        raise ValueError("need 0 < znear < zfar")
    l, r = math.tan(fov["angle_left"]), math.tan(fov["angle_right"])
    t, b = math.tan(fov["angle_up"]), math.tan(fov["angle_down"])
    n, f = znear_m, zfar_m
    return np.array([[2 / (r - l), 0.0, (r + l) / (r - l), 0.0],
                     [0.0, 2 / (t - b), (t + b) / (t - b), 0.0],
                     [0.0, 0.0, -(f + n) / (f - n), -2 * f * n / (f - n)],
                     [0.0, 0.0, -1.0, 0.0]])


def view_matrix_from_pose(position_m, orientation_xyzw) -> np.ndarray:
    """The 4x4 view matrix (headset -> view space) of a pose: ``[R(q)^T | -R(q)^T position]``."""
    from scipy.spatial.transform import Rotation

    R = Rotation.from_quat(orientation_xyzw).as_matrix()
    V = np.eye(4)
    V[:3, :3] = R.T
    V[:3, 3] = -R.T @ np.asarray(position_m, float)
    return V


# -- calibration files --------------------------------------------------------------------------


#: P's centre may sit this far from the no-parallax point the file records (the SPAAM fit's
#: centre and the eye model's point differ by the fit's noise, a few mm at most)
P_CENTRE_TOLERANCE_M = 0.02
#: the largest pixel aspect (fx / fy) a display's P may have
P_ASPECT_MAX = 1.1


def _check_projection(P, eye, N_m, screen, src):
    """Refuse a P that contradicts the rest of its file: its centre (P's null space) far from the
    eye's no-parallax point (another eye's P, another calibration's), a screen not in front of
    it, or pixels far from square (an edited P: the frustum's angles lose their order)."""
    field = f"eyes.{eye}.P"
    _, _, Vt = np.linalg.svd(P)
    h = Vt[-1]
    if abs(h[3]) < 1e-12 * np.linalg.norm(h[:3]):
        raise InputError("has its centre at infinity (an affine P): not an eye's projection", source=src, field=field)
    C = h[:3] / h[3]
    off = float(np.linalg.norm(C - N_m))
    if not off <= P_CENTRE_TOLERANCE_M:
        other = "the other eye's" if abs(C[0] + N_m[0]) < P_CENTRE_TOLERANCE_M and abs(C[0]) > 0.01 else "another"
        raise InputError(f"has its centre at {np.round(C * 1e3, 1).tolist()} mm, {off * 1e3:.1f} mm from this eye's "
                         f"no-parallax point {np.round(N_m * 1e3, 1).tolist()} mm that the file records: it is "
                         f"{other} projection (left and right swapped, or edited)", source=src, field=field)
    if screen is not None and not screen.distance_from(C) > 0:
        raise InputError("puts the eye beyond its screen (the screen is not in front of P's centre)", source=src,
                         field=field)
    M = P[:, :3]
    fy_over_fx = float(np.linalg.norm(np.cross(M[1], M[2])) / max(np.linalg.norm(np.cross(M[0], M[2])), 1e-300))
    aspect = max(fy_over_fx, 1 / fy_over_fx) if fy_over_fx > 0 else math.inf
    if not aspect <= P_ASPECT_MAX:
        raise InputError(f"has pixels {aspect:.3g} times as tall as wide (or wide as tall): a display's P has square "
                         f"pixels to within {P_ASPECT_MAX:g}", source=src, field=field)


def load_for_export(path, *, resolution=None) -> dict:
    """Read a calibration file for export: per eye ``P`` (3, 4), ``width_px``, ``height_px``, the
    screen (or None), the centre of rotation and the no-parallax offset (or None)."""
    cal = load_calibration(path)
    raw = cal["raw"]
    src = str(path)
    display: Display | None = cal["display"]
    model = raw.get("eye_model") or {}
    if not isinstance(model, dict):
        raise InputError("must be an object", source=src, field="eye_model")
    nc = cal["nc_m"]
    alpha = cal["alpha_rad"]
    eyes = {}
    for i, e in enumerate(EYES):
        d = raw["eyes"][e]
        if "P" not in d:
            raise InputError("missing (the eye's 3x4 projection)", source=src, field=f"eyes.{e}.P")
        rows_ = d["P"]
        if not (isinstance(rows_, list) and all(isinstance(r, list) for r in rows_) and
                all(isinstance(v, (int, float)) and not isinstance(v, bool) for r in rows_ for v in r)):
            raise InputError("must be a 3x4 matrix of numbers (a list of 3 rows of 4; no strings)", source=src,
                             field=f"eyes.{e}.P")
        P = np.asarray(rows_, float)
        if P.shape != (3, 4) or not np.all(np.isfinite(P)):
            raise InputError("must be a finite 3x4 matrix", source=src, field=f"eyes.{e}.P")
        big = float(np.abs(P).max())
        if big == 0.0:
            raise InputError("is all zeros: not a projection", source=src, field=f"eyes.{e}.P")
        if not 1e-8 <= big <= 1e8:
            # P means the same at any scale; one far from 1 is brought back by a power of two (exact),
            # before the products of its entries under- or overflow
            P = np.ldexp(P, -math.frexp(big)[1])
        if display is not None:
            W, H = display.screen(e).width_px, display.screen(e).height_px
        elif resolution is not None:
            W, H = resolution
        else:
            raise InputError("has no display, so no image size: give --resolution WxH", source=src, field="display")
        nc_e = nc
        if isinstance(d.get("nc_mm"), (int, float)) and 0 <= d["nc_mm"] <= 20:  # a per-eye nc fit (gc-eye-nc)
            nc_e = float(d["nc_mm"]) * 1e-3
        model_e = EyeModel(nc_m=nc_e, alpha_nasal_rad=alpha[0], alpha_inferior_rad=alpha[1])
        _check_projection(P, e, cal["centers_m"][i] + np.array(model_e.offset_straight_m(e)),
                          display.screen(e) if display is not None else None, src)
        eyes[e] = {"P": P, "width_px": int(W), "height_px": int(H),
                   "screen": display.screen(e) if display is not None else None, "model": model_e,
                   "rotation_center_m": cal["centers_m"][i],
                   "no_parallax_offset_m": np.array(model_e.offset_straight_m(e))}  # R(-alpha) (0, 0, -nc)
    return {"eyes": eyes, "nc_m": nc, "alpha_rad": alpha, "source": src, "has_eye_model": bool(model),
            "warnings": list(cal.get("warnings") or [])}


def openxr_export(cal: dict) -> dict:
    """``{"eyes": {eye: {pose, fov, width_px, height_px, P, no_parallax_offset_m, ...}}, ...}``."""
    eyes = {}
    for e, d in cal["eyes"].items():
        try:
            rec = pose_fov_from_projection(d["P"], d["width_px"], d["height_px"])
        except ValueError as exc:
            raise InputError(str(exc), source=cal["source"], field=f"eyes.{e}.P") from None
        rec.pop("R_head_view")
        rec["P"] = d["P"]
        rec["rotation_center_m"] = d["rotation_center_m"]
        rec["no_parallax_offset_m"] = d["no_parallax_offset_m"]
        rec["optics"] = optics_export(d.get("screen"))
        eyes[e] = rec
    return {"eyes": eyes, "frame": "headset (docs/conventions.md): x right, y up, -z forward, metres",
            "view_space": "OpenXR view space: x right, y up, looking down -z; R(q)^T (X - position_m) = (x, y, z), "
                          "z < 0 in front",
            "eye_model": {"nc_m": cal["nc_m"], "alpha_nasal_deg": math.degrees(cal["alpha_rad"][0]),
                          "alpha_inferior_deg": math.degrees(cal["alpha_rad"][1])},
            "gaze_contingent": "N(theta) = rotation_center_m + R(-theta_v, -theta_h, 0) @ no_parallax_offset_m",
            "calibration": cal["source"], "warnings": cal.get("warnings", [])}


def unity_export(cal: dict, *, znear_m: float = 0.05, zfar_m: float = 100.0) -> dict:
    """Per eye the 4x4 view and projection matrices (row-major, OpenGL conventions as Unity's
    ``Camera.worldToCameraMatrix`` / ``projectionMatrix`` take them) for a Unity world that is the
    headset frame with z flipped (Unity is left-handed: z forward), plus the camera transform."""
    xr = openxr_export(cal)
    eyes = {}
    for e, rec in xr["eyes"].items():
        V = view_matrix_from_pose(rec["pose"]["position_m"], rec["pose"]["orientation_xyzw"])
        S4 = np.diag([1.0, 1.0, -1.0, 1.0])
        from scipy.spatial.transform import Rotation

        R = Rotation.from_quat(rec["pose"]["orientation_xyzw"]).as_matrix()
        # Unity camera axes (right, up, forward) in Unity's world: S x_view, S y_view, -S z_view
        Ru = np.stack([S_UNITY_HEAD @ R[:, 0], S_UNITY_HEAD @ R[:, 1], -(S_UNITY_HEAD @ R[:, 2])], 1)
        eyes[e] = {"view_head": V, "world_to_camera": V @ S4,
                   "projection": gl_frustum_from_fov(rec["fov"], znear_m=znear_m, zfar_m=zfar_m),
                   "transform_position_m": S_UNITY_HEAD @ np.asarray(rec["pose"]["position_m"]),
                   "transform_rotation_xyzw": _quat_xyzw(Ru),
                   # the same matrices as 16 numbers each, row by row: what Unity's JsonUtility reads
                   # (it reads float[] fields, not nested lists); docs/export.md's script
                   "world_to_camera_rowmajor": (V @ S4).reshape(-1),
                   "projection_rowmajor": np.asarray(gl_frustum_from_fov(rec["fov"], znear_m=znear_m,
                                                                         zfar_m=zfar_m)).reshape(-1),
                   "width_px": rec["width_px"], "height_px": rec["height_px"],
                   "skew_residual_px": rec["skew_residual_px"], "representable": rec["representable"],
                   "optics": rec["optics"]}
    return {"eyes": eyes, "znear_m": znear_m, "zfar_m": zfar_m, "matrix_layout": "row-major: m[row][column]",
            "world": "Unity world = headset frame with z flipped (x right, y up, z forward)",
            "calibration": cal["source"], "warnings": xr["warnings"]}


def optics_export(screen) -> dict | None:
    """A calibrated screen's optics for an engine, or None for a plane: the model
    (:meth:`arcal.optics.ImageOptics.as_dict`) and its warp mesh at the optics' reference eye point
    with the mesh's derivative by the eye's position (:class:`arcal.optics.WarpMesh`): render the
    eye's image with the pose and field of view above, then draw it through the mesh, each vertex at
    display pixel ``vertices_px`` sampling the render at ``sample_px + d_sample_px_per_m @ (N -
    eye_reference_m)`` (pixels of the render; N the frame's eye point). OpenXR and Unity take the
    pose and field of view as they are; the mesh needs an engine's post-process pass (Unity: a
    full-screen mesh in a command buffer; OpenXR: the application's own pass before it submits the
    swapchain image), or a runtime that takes a distortion mesh."""
    if screen is None or getattr(screen, "optics", None) is None:
        return None
    from arcal.optics import WarpMesh

    mesh = WarpMesh.from_screen(screen)
    return {"model": screen.optics.as_dict(), "warp_mesh": mesh.as_dict(),
            "use": "per frame: sample_px + d_sample_px_per_m @ (N - eye_reference_m), bilinear between vertices"}


def pose_fov_for_eye_points(screen: VirtualScreen, E) -> dict:
    """Pose and field of view of the off-axis pinhole at eye points ``E`` (n, 3) onto ``screen``
    (the camera keeps the screen's orientation): arrays over n, radians."""
    E = np.asarray(E, float)
    R = screen.R_head_screen.T  # OpenCV camera axes = the screen's axes
    dist = (screen.center_m - E) @ screen.normal_m
    if np.any(dist <= 0):
        raise ValueError("an eye point is not in front of the screen")
    f = dist / screen.pitch_m
    foot = screen.point_to_pixel(E)
    W, H = screen.width_px, screen.height_px
    fov = {"angle_left": np.arctan(-(foot[:, 0] + 0.5) / f), "angle_right": np.arctan((W - 0.5 - foot[:, 0]) / f),
           "angle_up": np.arctan((foot[:, 1] + 0.5) / f), "angle_down": np.arctan(-(H - 0.5 - foot[:, 1]) / f)}
    return {"orientation_xyzw": _quat_xyzw(R.T @ T_GL_CV), "fov": fov}


def stream_records(cal: dict, trace):
    """Per frame of a gaze trace, both eyes' pose and field of view for the fixated point's gaze.

    Eye points ``N(theta)`` from the calibration's centres of rotation and eye model (closed-form
    gaze, :func:`arcal.eye.solve_gaze`), onto the calibration's screens. Rows without gaze (blinks,
    dropouts) keep the last eye points (the first rows before any gaze: straight-ahead gaze) and
    say ``"gaze": false``. Yields one dict per frame.
    """
    from arcal.eye import solve_gaze

    n = len(trace)
    ok = trace.valid
    per_eye = {}
    for i, e in enumerate(EYES):
        d = cal["eyes"][e]
        if d["screen"] is None:
            raise InputError("has no display: the stream needs the calibrated screens", source=cal["source"],
                             field="display")
        C = d["rotation_center_m"]
        N = np.broadcast_to(C + d["no_parallax_offset_m"], (n, 3)).copy()
        if ok.any():
            _, _, Nv = solve_gaze(C, trace.fixation_m[ok], d["model"], e)
            N[ok] = Nv
            idx = np.maximum.accumulate(np.where(ok, np.arange(n), -1))
            fill = idx >= 0
            N[fill] = N[idx[fill]]
        per_eye[e] = (N, pose_fov_for_eye_points(d["screen"], N))
    names = trace.event
    for k in range(n):
        rec = {"t_s": float(trace.t_s[k]), "event": str(names[k]), "gaze": bool(ok[k]), "eyes": {}}
        for e in EYES:
            N, pf = per_eye[e]
            rec["eyes"][e] = {"pose": {"position_m": N[k].tolist(), "orientation_xyzw": pf["orientation_xyzw"]},
                              "fov": {a: float(v[k]) for a, v in pf["fov"].items()}}
        yield rec
