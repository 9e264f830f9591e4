"""Camera-through-display measurement: each eye's virtual screen (plane, pose, pixel pitch) and the
display distance d, from a calibrated camera at two or more known positions in the eyebox.

1. Detect the displayed ChArUco pattern in each view; every corner has a known display pixel.
2. Seed: unproject the detections (mrcal), intersect each corner's rays from the different camera
   positions (least squares), and fit an affine grid ``X = c + A (q - q0)`` to those points.
3. Refine the screen as a whole: centre (3), orientation (3) and pitch (1) by Levenberg-Marquardt
   on the pixel residuals of all views at once. Rays from nearby camera positions are close to
   parallel, which biases point-by-point triangulation; the bundle fit does not have that bias
   (DESIGN.md).
4. Uncertainty: the parameter covariance ``s^2 (J^T J)^-1``, propagated to d.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from arcal.conventions import EYES
from arcal.display import Display, VirtualScreen
from arcal.errors import DegenerateError

__all__ = ["ScreenFit", "fit_screen", "DisplayMeasurement", "measure_display"]


@dataclass(frozen=True)
class ScreenFit:
    eye: str
    screen: VirtualScreen
    distance_m: float  # perpendicular distance of the plane from the headset origin
    distance_sd_m: float
    center_sd_m: np.ndarray
    pitch_sd_m: float
    rms_px: float
    n_views: int
    n_points: int
    condition_number: float

    def as_dict(self) -> dict:
        s = self.screen
        return {"center_m": s.center_m, "R_head_screen": s.R_head_screen, "width_px": s.width_px,
                "height_px": s.height_px, "pitch_m": s.pitch_m, "pitch_sd_m": self.pitch_sd_m,
                "distance_m": self.distance_m, "distance_sd_m": self.distance_sd_m, "center_sd_m": self.center_sd_m,
                "rms_px": self.rms_px, "n_views": self.n_views, "n_points": self.n_points,
                "condition_number": self.condition_number}


def _rays(model, q_px, R_head_cam, pos):
    import mrcal

    v = mrcal.unproject(np.ascontiguousarray(q_px, float), *model.intrinsics(), normalize=True)
    return np.broadcast_to(pos, v.shape), v @ R_head_cam.T


def _intersect_rays(origins, dirs):
    """Least-squares point nearest to rays (each (k, 3)); returns the point."""
    Pm = np.eye(3)[None] - dirs[:, :, None] * dirs[:, None, :]
    A = Pm.sum(0)
    b = np.einsum("nij,nj->i", Pm, origins)
    return np.linalg.solve(A, b)


def fit_screen(eye: str, views, model, display_px_by_id: np.ndarray, size_px) -> ScreenFit:
    """Fit one eye's virtual screen.

    Parameters
    ----------
    views : list of (ids (k,), camera_px (k, 2), R_head_cam (3, 3), position_m (3,))
    model : mrcal.cameramodel of the station camera
    display_px_by_id : (n, 2) display pixel (OpenCV) of each pattern corner id
    size_px : (width, height) of the display
    """
    import mrcal

    if len(views) < 2:
        raise DegenerateError(f"{eye} eye: the display measurement needs at least two camera positions, got {len(views)}")
    positions = np.array([v[3] for v in views])
    if np.ptp(positions, axis=0).max() < 1e-3:
        raise DegenerateError(f"{eye} eye: the camera positions are less than 1 mm apart: no baseline to triangulate")
    # 2. seed by triangulation
    rays: dict[int, list] = {}
    for ids, q, R, pos in views:
        o, d = _rays(model, q, R, pos)
        for i, idd in enumerate(ids):
            rays.setdefault(int(idd), []).append((o[i], d[i]))
    pts, qs = [], []
    for idd, rr in rays.items():
        if len(rr) < 2:
            continue
        o = np.array([r[0] for r in rr])
        d = np.array([r[1] for r in rr])
        try:
            pts.append(_intersect_rays(o, d))
        except np.linalg.LinAlgError:
            continue
        qs.append(display_px_by_id[idd])
    if len(pts) < 6:
        raise DegenerateError(f"{eye} eye: fewer than 6 pattern corners were seen from two positions")
    pts, qs = np.array(pts), np.array(qs)
    W, H = size_px
    q0 = np.array([(W - 1) / 2.0, (H - 1) / 2.0])
    M = np.column_stack([np.ones(len(qs)), qs - q0])
    coef, *_ = np.linalg.lstsq(M, pts, rcond=None)
    c0, a1, a2 = coef[0], coef[1], coef[2]
    pitch0 = math.sqrt(np.linalg.norm(a1) * np.linalg.norm(a2))
    x = a1 / np.linalg.norm(a1)
    y = a2 - (a2 @ x) * x
    y /= np.linalg.norm(y)
    R0 = np.column_stack([x, y, np.cross(x, y)])
    # 3. bundle refinement on pixel residuals
    lens, intr = model.intrinsics()
    obs = [(np.asarray(ids, int), np.asarray(q, float), R, np.asarray(pos, float)) for ids, q, R, pos in views]

    def unpack(p):
        R = Rotation.from_rotvec(p[3:6]).as_matrix() @ R0
        return p[:3], R, pitch0 * math.exp(p[6])

    def resid(p):
        c, R, pitch = unpack(p)
        out = []
        for ids, q, Rc, pos in obs:
            d = (display_px_by_id[ids] - q0) * pitch
            X = c + d[:, :1] * R[:, 0] + d[:, 1:2] * R[:, 1]
            pc = (X - pos) @ Rc  # into the camera frame: R_cam_head = R_head_cam^T
            out.append((mrcal.project(pc, lens, intr) - q).ravel())
        return np.concatenate(out)

    p0 = np.r_[c0, 0.0, 0.0, 0.0, 0.0]
    sol = least_squares(resid, p0, method="lm", x_scale=np.r_[1e-3, 1e-3, 1e-3, 1e-4, 1e-4, 1e-4, 1e-4],
                        xtol=1e-15, ftol=1e-15)
    c, R, pitch = unpack(sol.x)
    n = len(sol.fun)
    J = sol.jac
    JtJ = J.T @ J
    s2 = float(sol.fun @ sol.fun) / max(n - 7, 1)
    try:
        cov = s2 * np.linalg.inv(JtJ)
    except np.linalg.LinAlgError as exc:
        raise DegenerateError(f"{eye} eye: the screen fit is singular") from exc
    cond = float(np.linalg.cond(JtJ))

    def dist(p):
        cc, RR, _ = unpack(p)
        return float(cc @ RR[:, 2])

    g = np.array([(dist(sol.x + e) - dist(sol.x - e)) / (2 * 1e-7) for e in np.eye(7) * 1e-7])
    d_sd = math.sqrt(max(g @ cov @ g, 0.0))
    screen = VirtualScreen(c, R, int(W), int(H), pitch)
    return ScreenFit(eye, screen, dist(sol.x), d_sd, np.sqrt(np.diag(cov)[:3]), pitch * math.sqrt(cov[6, 6]),
                     float(np.sqrt(np.mean(sol.fun.reshape(-1, 2) ** 2) * 2)), len(views), int(n // 2), cond)


@dataclass(frozen=True)
class DisplayMeasurement:
    left: ScreenFit
    right: ScreenFit

    @property
    def display(self) -> Display:
        return Display(self.left.screen, self.right.screen)

    @property
    def distance_m(self) -> float:
        return (self.left.distance_m + self.right.distance_m) / 2

    @property
    def distance_sd_m(self) -> float:
        return math.hypot(self.left.distance_sd_m, self.right.distance_sd_m) / 2

    def as_dict(self) -> dict:
        return {"display_distance_m": self.distance_m, "display_distance_sd_m": self.distance_sd_m,
                "center_separation_mm": self.display.center_separation_m * 1e3,
                "eyes": {"left": self.left.as_dict(), "right": self.right.as_dict()}}


def measure_display(capture, model, *, progress=None) -> DisplayMeasurement:
    """Detect the pattern in every display view of a capture and fit both screens."""
    from calibration.capture import read_image
    from targets.charuco import detect_charuco

    pattern = capture.display_pattern
    board = pattern.board
    by_id = pattern.corner_display_px()
    per_eye = {e: [] for e in EYES}
    for k, v in enumerate(capture.display_views):
        if progress:
            progress(f"display: view {k + 1}/{len(capture.display_views)}")
        img = read_image(v.image, expect_size_px=capture.camera_size_px)
        det = detect_charuco(img, board, source=str(v.image))
        per_eye[v.eye].append((det.ids, det.corners_px, v.R_head_cam, v.camera_position_m))
    fits = [fit_screen(e, per_eye[e], model, by_id, capture.display_size_px) for e in EYES]
    return DisplayMeasurement(*fits)
