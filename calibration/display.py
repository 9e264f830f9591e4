"""Camera-through-display measurement: each eye's virtual screen (plane, pose, pixel pitch) and the
display distance d, from a calibrated camera at two or more positions in the eyebox.

1. Detect the displayed ChArUco pattern in each view; every corner has a known display pixel.
2. Seed: unproject the detections (mrcal), intersect each corner's rays from the different camera
   positions (least squares), and fit an affine grid ``X = c + A (q - q0)`` to those points.
3. Refine the screen as a whole: centre (3), orientation (3) and pitch (1) by Levenberg-Marquardt
   on the pixel residuals of all views at once. Rays from nearby camera positions are close to
   parallel, which biases point-by-point triangulation; the bundle fit does not have that bias
   (DESIGN.md).
4. The rig's poses are not exact: where the capture states their uncertainty, each view's pose is a
   parameter too (a rotation and a translation about the reported pose), held to the report by a
   prior of that sd. With a 20 mm baseline at 2 m a point's disparity is only ~10 px, so a view
   turned by 20 microradians (0.02 px) moves d by ~0.1 %: the poses' uncertainty is the largest term
   of d's, and it enters through the prior.
5. Uncertainty: the whitened problem's covariance ``(J^T J)^-1`` (pixel residuals over their
   measured sd, which includes the detector's per-corner bias; pose priors over their sd), scaled
   by the reduced chi-square where that exceeds 1, propagated to d.
6. The station camera's intrinsics are uncertain too (:func:`calibration.camera.intrinsics_covariance`:
   mrcal's covariance of the model's parameters, noise of the intrinsics images propagated). It is
   a systematic term, shared by every view and by both eyes: a principal point off by 0.4 px turns
   every ray by 0.02 deg, which moves a screen 2 m away ~0.7 mm sideways whatever the number of
   views. It is carried linearly: the fit's sensitivity to the intrinsics
   ``S = -(J^T J)^-1 J^T dr/dintrinsics`` (whitened, at the solution, along the covariance's
   principal directions, one sd each) gives ``S S^T`` per eye and ``S_left S_right^T`` between the
   eyes (``DisplayMeasurement.cross_covariance``), which the display distance's sd and SPAAM's IPD
   use.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares

from arcal.conventions import EYES
from arcal.display import Display, VirtualScreen
from arcal.errors import ArcalValueError, DegenerateError

__all__ = ["ScreenFit", "fit_screen", "DisplayMeasurement", "measure_display", "detect_display_views", "intrinsics_directions"]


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
    #: (7, 7) covariance of the screen: centre (3, m), a rotation vector applied before R_head_screen
    #: (3, rad), log pitch (1); total (noise and the rig's pose uncertainty)
    covariance: np.ndarray | None = None
    #: (7, m) move of those 7 parameters per one-sd step along each principal direction of the
    #: camera intrinsics' covariance (:func:`intrinsics_directions`; None: not propagated); the
    #: intrinsics' share of ``covariance`` is ``S S^T``
    intrinsics_sensitivity: np.ndarray | None = None
    #: (7,) sd of the 7 parameters due to the intrinsics alone (the error budget's line)
    intrinsics_sd: np.ndarray | None = None
    intrinsics_distance_sd_m: float | None = None
    #: d(distance)/d(7 parameters), for the distance's covariance between the eyes
    distance_gradient: np.ndarray | None = None
    #: per view: RMS residual (camera px) and the camera's position as fitted (the rig's, refined
    #: within its stated sd), in the views' order
    view_rms_px: tuple = ()
    view_positions_m: tuple = ()
    view_names: tuple = ()
    #: per view "refined" (fitted within the rig's stated sd) or "given" (held as reported)
    view_poses: tuple = ()

    def as_dict(self) -> dict:
        s = self.screen
        out = {"center_m": s.center_m, "R_head_screen": s.R_head_screen, "width_px": s.width_px,
               "height_px": s.height_px, "pitch_m": s.pitch_m, "pitch_sd_m": self.pitch_sd_m,
               "distance_m": self.distance_m, "distance_sd_m": self.distance_sd_m, "center_sd_m": self.center_sd_m,
               "rms_px": self.rms_px, "n_views": self.n_views, "n_points": self.n_points,
               "condition_number": self.condition_number}
        if self.covariance is not None:
            out["screen_covariance"] = self.covariance
        w, h = self.screen.size_m
        out.update({"width_m": float(w), "height_m": float(h), "optics": "plane",
                    "views": [{"name": n, "rms_px": r, "camera_position_m": p, "pose": how}
                              for n, r, p, how in zip(self.view_names or [f"view {k}" for k in range(len(self.view_rms_px))],
                                                      self.view_rms_px, self.view_positions_m,
                                                      self.view_poses or ["given"] * len(self.view_rms_px))]})
        if self.intrinsics_sd is not None:
            out["intrinsics_share"] = {"center_sd_m": self.intrinsics_sd[:3], "rotation_sd_rad": self.intrinsics_sd[3:6],
                                       "log_pitch_sd": self.intrinsics_sd[6], "distance_sd_m": self.intrinsics_distance_sd_m}
        return out


def intrinsics_directions(cov) -> np.ndarray:
    """(n, m) one-sd steps along the principal directions of an intrinsics covariance (n, n): the
    columns ``v_k sqrt(lambda_k)`` of its eigen-decomposition, negligible directions (below 1e-12
    of the largest) dropped and rounding's negative eigenvalues clipped. Deterministic, so both
    eyes' sensitivities are along the same directions."""
    w, V = np.linalg.eigh(0.5 * (np.asarray(cov, float) + np.asarray(cov, float).T))
    keep = w > max(w.max(), 0.0) * 1e-12
    return V[:, keep] * np.sqrt(w[keep])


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


def screen_residuals_jacobian(p, poses, obs, R0, pitch0: float, q0, display_px_by_id, lens: str, intr, *,
                              jacobian: bool = True):
    """The screen fit's pixel residuals (n,) and their Jacobian (n, 7 [+ 6 per view]) in closed form
    (``jacobian=False``: ``(residuals, None)``, the one residual function of the fit).

    ``p``: the screen's centre (3, m), a rotation vector applied before ``R0`` (3) and the log of its
    pitch over ``pitch0`` (1); ``poses``: per view a rotation vector applied before the reported
    R_head_cam and a translation (6 each), or None; ``obs``: per view (corner ids, detected camera
    pixels (m, 2), R_head_cam, position_m); ``q0``: the display's centre pixel. mrcal's projection
    gradient, OpenCV's Rodrigues derivative (3 x 9, row k = dR/dw_k); tests hold it to central
    differences."""
    import cv2
    import mrcal

    c = np.asarray(p[:3], float)
    Rw, dRw = cv2.Rodrigues(np.asarray(p[3:6], np.float64))
    pitch = pitch0 * math.exp(p[6])
    nv = len(obs)
    rs, blocks = [], []
    for k, (ids, q, Rc, pos) in enumerate(obs):
        Rck, posk, dRd = Rc, pos, None
        if poses is not None:
            Rd, dRd = cv2.Rodrigues(np.asarray(poses[6 * k:6 * k + 3], np.float64))
            Rck, posk = Rd @ Rc, pos + poses[6 * k + 3:6 * k + 6]
        d = (display_px_by_id[ids] - q0) * pitch
        v = d[:, :1] * R0[:, 0] + d[:, 1:2] * R0[:, 1]  # the corner about c, before the screen's rotation
        Xc = v @ Rw.T  # X - c
        diff = c + Xc - posk
        pc = np.ascontiguousarray(diff @ Rck)  # into the camera frame: R_cam_head = R_head_cam^T
        if not jacobian:
            rs.append((mrcal.project(pc, lens, intr) - q).ravel())
            continue
        qh, dq_dpc, _ = mrcal.project(pc, lens, intr, get_gradients=True)
        rs.append((qh - q).ravel())
        G = dq_dpc @ Rck.T  # (m, 2, 3): d pixel / d X (pc = Rck^T (X - pos))
        Jk = np.zeros((len(ids), 2, 7 + (0 if poses is None else 6 * nv)))
        Jk[:, :, 0:3] = G
        for j in range(3):
            Jk[:, :, 3 + j] = np.einsum("mij,mj->mi", G, v @ dRw[j].reshape(3, 3).T)
        Jk[:, :, 6] = np.einsum("mij,mj->mi", G, Xc)  # pitch = pitch0 exp(s): dX/ds = X - c
        if poses is not None:
            for j in range(3):  # Rck = Rd(delta) Rc: d pc / d delta_j = Rc^T dRd_j^T (X - pos)
                Jk[:, :, 7 + 6 * k + j] = np.einsum("mij,mj->mi", dq_dpc, diff @ dRd[j].reshape(3, 3) @ Rc)
            Jk[:, :, 7 + 6 * k + 3:7 + 6 * k + 6] = -G
        blocks.append(Jk.reshape(-1, Jk.shape[2]))
    return np.concatenate(rs), (np.concatenate(blocks) if jacobian else None)


def fit_screen(eye: str, views, model, display_px_by_id: np.ndarray, size_px, *,
               intrinsics_cov: np.ndarray | None = None) -> ScreenFit:
    """Fit one eye's virtual screen.

    Parameters
    ----------
    views : list of (ids (k,), camera_px (k, 2), R_head_cam (3, 3), position_m (3,)[, position_sd_m,
        rotation_sd_rad]): the rig's pose of each view and, where it states one, its 1-sd uncertainty
    model : mrcal.cameramodel of the station camera
    display_px_by_id : (n, 2) display pixel (OpenCV) of each pattern corner id
    size_px : (width, height) of the display
    intrinsics_cov : (n, n) covariance of the model's intrinsics (:func:`calibration.camera.intrinsics_covariance`),
        propagated into the screen's covariance; None leaves that term out
    """
    if len(views) < 2:
        raise DegenerateError(f"{eye} eye: the display measurement needs at least two camera positions, got {len(views)}")
    positions = np.array([v[3] for v in views])
    if np.ptp(positions, axis=0).max() < 1e-3:
        raise DegenerateError(f"{eye} eye: the camera positions are less than 1 mm apart: no baseline to triangulate")
    # 2. seed by triangulation
    rays: dict[int, list] = {}
    for ids, q, R, pos, *_ in views:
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
    # 3. bundle refinement on pixel residuals (the rig's poses as reported)
    lens, intr = model.intrinsics()
    obs = [(np.asarray(v[0], int), np.asarray(v[1], float), v[2], np.asarray(v[3], float)) for v in views]
    nv = len(obs)

    import cv2

    def unpack(p):
        R = cv2.Rodrigues(np.asarray(p[3:6], np.float64))[0] @ R0  # OpenCV's: 1-2 us, scipy's Rotation 25 us
        return p[:3], R, pitch0 * math.exp(p[6])

    px_by_id = np.asarray(display_px_by_id, float)

    def pixel_resid(p, poses=None, intr=intr):
        return screen_residuals_jacobian(p, poses, obs, R0, pitch0, q0, px_by_id, lens, intr, jacobian=False)[0]

    def pixel_resid_jac(p, poses=None):
        return screen_residuals_jacobian(p, poses, obs, R0, pitch0, q0, px_by_id, lens, intr)

    memo: dict = {}

    def _both(p, poses):
        key = (np.asarray(p).tobytes(), None if poses is None else np.asarray(poses).tobytes())
        if memo.get("key") != key:
            memo["key"], memo["val"] = key, pixel_resid_jac(p, poses)
        return memo["val"]

    p0 = np.r_[c0, 0.0, 0.0, 0.0, 0.0]
    xs = np.r_[1e-3, 1e-3, 1e-3, 1e-4, 1e-4, 1e-4, 1e-4]
    sol = least_squares(lambda p: _both(p, None)[0], p0, jac=lambda p: _both(p, None)[1], method="lm", x_scale=xs,
                        xtol=1e-15, ftol=1e-15)
    n = len(sol.fun)
    # 4. the rig's pose uncertainty, where stated: each view's pose a parameter with that prior
    stated = [((v[4] if len(v) > 4 else None) or 0.0, (v[5] if len(v) > 5 else None) or 0.0) for v in views]
    with_poses = any(p > 0 or r > 0 for p, r in stated)
    sigma_px = float(np.sqrt(sol.fun @ sol.fun / max(n - 7, 1)))  # per axis; includes the detector bias
    if with_poses:  # (rotation, translation) sd per view; a view without a stated sd is held fixed
        sig = np.concatenate([[max(r, 1e-9)] * 3 + [max(p, 1e-9)] * 3 for p, r in stated])

        def resid(p, intr=intr):
            return np.r_[pixel_resid(p[:7], p[7:], intr) / sigma_px, p[7:] / sig]

        def whitened(p):
            r, J = _both(p[:7], p[7:])
            prior = np.zeros((len(sig), len(p)))
            prior[:, 7:] = np.diag(1.0 / sig)
            return np.r_[r / sigma_px, p[7:] / sig], np.vstack([J / sigma_px, prior])

        sol = least_squares(lambda p: whitened(p)[0], np.r_[sol.x, np.zeros(6 * nv)], jac=lambda p: whitened(p)[1],
                            method="lm", x_scale=np.r_[xs, sig], xtol=1e-15, ftol=1e-15)
        fun_px = sol.fun[:n] * sigma_px
        J = sol.jac  # whitened
        dof = max(n - 7, 1)  # the prior rows add as many equations as pose parameters
        chi2 = float(sol.fun @ sol.fun) / dof
    else:
        fun_px = sol.fun
        J = sol.jac / sigma_px
        chi2 = 1.0

        def resid(p, intr=intr):
            return pixel_resid(p, None, intr) / sigma_px
    JtJ = J.T @ J
    try:
        cov = np.linalg.inv(JtJ) * max(chi2, 1.0)
    except np.linalg.LinAlgError as exc:
        raise DegenerateError(f"{eye} eye: the screen fit is singular") from exc
    cond = float(np.linalg.cond(JtJ[:7, :7]))
    c, R, pitch = unpack(sol.x[:7])

    def dist(p):
        cc, RR, _ = unpack(p)
        return float(cc @ RR[:, 2])

    g = np.zeros(len(sol.x))
    g[:7] = [(dist(sol.x[:7] + e) - dist(sol.x[:7] - e)) / (2 * 1e-7) for e in np.eye(7) * 1e-7]
    cov7 = cov[:7, :7].copy()
    S = S_sd = d_int_sd = None
    if intrinsics_cov is not None:
        # 6. the intrinsics' systematic term, linearly: dp = -(J^T J)^-1 J^T dr/dintrinsics, taken along
        # the principal directions of their covariance (one sd each): the rational lens models'
        # parameters are strongly correlated (k1..k6 trade with each other), and per-parameter
        # derivatives through that covariance would cancel to rounding
        intr0 = np.asarray(intr, float)
        Wd = intrinsics_directions(intrinsics_cov)  # (n, m): columns are one-sd steps
        Jint = np.empty((len(sol.fun), Wd.shape[1]))
        h = 1e-3
        for j in range(Wd.shape[1]):
            Jint[:, j] = (resid(sol.x, intr0 + h * Wd[:, j]) - resid(sol.x, intr0 - h * Wd[:, j])) / (2 * h)
        S = -np.linalg.solve(JtJ, J.T @ Jint)[:7]  # (7, m): the screen's move per one-sd step
        term = S @ S.T
        cov7 = cov7 + term
        S_sd = np.sqrt(np.clip(np.diag(term), 0.0, None))
        d_int_sd = math.sqrt(max(g[:7] @ term @ g[:7], 0.0))
    d_sd = math.sqrt(max(g @ cov @ g + (d_int_sd or 0.0) ** 2, 0.0))
    screen = VirtualScreen(c, R, int(W), int(H), pitch)
    view_rms, view_pos, k = [], [], 0
    for j, (ids, *_rest) in enumerate(obs):
        m = 2 * len(ids)
        view_rms.append(float(np.sqrt(np.mean(fun_px[k:k + m] ** 2) * 2)))
        k += m
        view_pos.append(obs[j][3] + (sol.x[7 + 6 * j + 3:7 + 6 * j + 6] if with_poses else 0.0))
    # the screen's covariance about the solution: the rotation vector's perturbation applied before R
    # (for the small seed correction x[3:6], left-multiplying is its first-order equivalent)
    return ScreenFit(eye, screen, dist(sol.x[:7]), d_sd, np.sqrt(np.diag(cov7)[:3]), pitch * math.sqrt(cov7[6, 6]),
                     float(np.sqrt(np.mean(fun_px.reshape(-1, 2) ** 2) * 2)), len(views), int(n // 2), cond,
                     cov7, S, S_sd, d_int_sd, g[:7].copy(), tuple(view_rms), tuple(view_pos), (),
                     tuple("refined" if with_poses and (p > 0 or r > 0) else "given" for p, r in stated))


@dataclass(frozen=True)
class DisplayMeasurement:
    left: ScreenFit
    right: ScreenFit
    #: (7, 7) covariance between the left screen's 7 parameters (rows) and the right's (columns):
    #: the shared camera intrinsics' term (zero without it)
    intrinsics_cov: np.ndarray | None = None
    #: the pattern's detection in each display view, in the capture's order (what was fitted)
    detections: tuple = ()

    @property
    def cross_covariance(self) -> np.ndarray:
        S_l, S_r = self.left.intrinsics_sensitivity, self.right.intrinsics_sensitivity
        if self.intrinsics_cov is None or S_l is None or S_r is None or S_l.shape != S_r.shape:
            return np.zeros((7, 7))
        return S_l @ S_r.T  # both along the same directions of the one camera's intrinsics

    @property
    def display(self) -> Display:
        return Display(self.left.screen, self.right.screen)

    @property
    def distance_m(self) -> float:
        return (self.left.distance_m + self.right.distance_m) / 2

    @property
    def distance_sd_m(self) -> float:
        """sd of the mean distance; the eyes' distances covary through the shared intrinsics."""
        cov_lr = 0.0
        gl, gr = self.left.distance_gradient, self.right.distance_gradient
        if gl is not None and gr is not None:
            cov_lr = float(gl @ self.cross_covariance @ gr)
        var = self.left.distance_sd_m ** 2 + self.right.distance_sd_m ** 2 + 2 * cov_lr
        return math.sqrt(max(var, 0.0)) / 2

    def as_dict(self) -> dict:
        out = {"display_distance_m": self.distance_m, "display_distance_sd_m": self.distance_sd_m,
               "center_separation_mm": self.display.center_separation_m * 1e3,
               "eyes": {"left": self.left.as_dict(), "right": self.right.as_dict()}}
        if self.intrinsics_cov is not None:
            out["screen_cross_covariance"] = self.cross_covariance
        return out


def detect_display_views(capture, *, progress=None) -> tuple:
    """The display pattern's ChArUco detection in every display view of a capture, in its order
    (no camera model needed: ``arcal demo`` detects them while its camera is calibrated)."""
    from calibration.capture import read_image
    from targets.charuco import detect_charuco

    board = capture.display_pattern.board
    dets = []
    for k, v in enumerate(capture.display_views):
        if progress:
            progress(f"display: view {k + 1}/{len(capture.display_views)}")
        img = read_image(v.image, expect_size_px=capture.camera_size_px)
        dets.append(detect_charuco(img, board, source=str(v.image)))
    return tuple(dets)


def measure_display(capture, model, *, progress=None, propagate_intrinsics: bool = True,
                    detections=None) -> DisplayMeasurement:
    """Detect the pattern in every display view of a capture and fit both screens; the camera's
    intrinsics uncertainty is propagated where the model carries its calibration
    (``propagate_intrinsics``). ``detections``: :func:`detect_display_views` of this capture, made
    already."""
    from calibration.camera import intrinsics_covariance

    pattern = capture.display_pattern
    by_id = pattern.corner_display_px()
    dets = tuple(detections) if detections is not None else detect_display_views(capture, progress=progress)
    if len(dets) != len(capture.display_views):
        raise ArcalValueError(f"{len(dets)} detections for {len(capture.display_views)} display views")
    per_eye = {e: [] for e in EYES}
    for v, det in zip(capture.display_views, dets):
        per_eye[v.eye].append((det.ids, det.corners_px, v.R_head_cam, v.camera_position_m, v.camera_position_sd_m,
                               v.camera_rotation_sd_rad))
    Sig = intrinsics_covariance(model) if propagate_intrinsics else None
    from dataclasses import replace

    fits = [replace(fit_screen(e, per_eye[e], model, by_id, capture.display_size_px, intrinsics_cov=Sig),
                    view_names=tuple(v.name for v in capture.display_views if v.eye == e)) for e in EYES]
    return DisplayMeasurement(*fits, intrinsics_cov=Sig, detections=tuple(dets))
