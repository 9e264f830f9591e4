"""SPAAM (Tuceryan & Navab 2000) and its smaller models: from alignments to eye positions.

An alignment is a screen pixel ``q_px`` (OpenCV convention) and a physical point ``X_m`` (headset
frame) that the user saw on top of each other, made while fixating ``F_m`` (by default X itself).
Models, from most parameters to fewest (DESIGN.md "The calibration pipeline"):

``full`` (11)
    Hartley-normalised DLT, then Levenberg-Marquardt on reprojection error over K (5), R (3) and
    the centre of projection (3); RQ decomposition with sign rules gives K, R and the eye centre.
``eye`` (3)
    the display is measured: each alignment is a line through its screen point and X; the eye
    point is their least-squares intersection (closed form).
``gc-eye`` (3)
    the centre of rotation C, with the no-parallax point N(theta_i) moving with each fixation (eye
    model: nc, alpha); Levenberg-Marquardt on pixel residuals.
``gc-eye-nc`` (4)
    also the user's own nc. When the user fixates the point being aligned, N lies almost on the line
    C -> X and every alignment ray passes within about nc sin(alpha) of C: nc is practically
    unobservable, and the fit says so instead of answering. Alignments made while the gaze is held on
    another point (``F != X``) make it observable.

Frames and units: :mod:`arcal.conventions`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np
from scipy.linalg import rq
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from arcal.display import VirtualScreen
from arcal.errors import ArcalValueError, DegenerateError
from arcal.eye import EyeModel, solve_gaze

__all__ = [
    "MODELS",
    "Alignments",
    "SpaamFit",
    "dlt",
    "decompose_projection",
    "fit_full",
    "fit_eye",
    "fit_gc_eye",
    "fit_gc_eye_nc",
    "fit_model",
    "fit_auto",
    "geometry_warnings",
    "refine_projection",
    "eye_point_linear",
    "rotation_center_estimate",
    "ipd_from_fits",
    "reprojection_rms_px",
]

MODELS = ("full", "eye", "gc-eye", "gc-eye-nc")
MIN_ALIGNMENTS = {"full": 6, "eye": 3, "gc-eye": 3, "gc-eye-nc": 4}
#: nc counts as constrained only if its 95 % interval is narrower than this (metres).
NC_MAX_CI_HALF_WIDTH_M = 2.0e-3


@dataclass(frozen=True)
class Alignments:
    """One eye's alignments: pixels (n, 2), points (n, 3) and fixations (n, 3), metres."""

    q_px: np.ndarray
    X_m: np.ndarray
    F_m: np.ndarray | None = None

    def __post_init__(self):
        q = np.asarray(self.q_px, float).reshape(-1, 2)
        X = np.asarray(self.X_m, float).reshape(-1, 3)
        F = X.copy() if self.F_m is None else np.asarray(self.F_m, float).reshape(-1, 3)
        if not (len(q) == len(X) == len(F)):
            raise ArcalValueError(f"pixels ({len(q)}), points ({len(X)}) and fixations ({len(F)}) differ in number")
        if not (np.isfinite(q).all() and np.isfinite(X).all() and np.isfinite(F).all()):
            raise ArcalValueError("alignments must be finite")
        object.__setattr__(self, "q_px", q)
        object.__setattr__(self, "X_m", X)
        object.__setattr__(self, "F_m", F)

    def __len__(self):
        return len(self.q_px)

    def subset(self, idx) -> "Alignments":
        return Alignments(self.q_px[idx], self.X_m[idx], self.F_m[idx])

    @property
    def gaze_held(self) -> bool:
        """True when some alignment was made fixating another point than the aligned one."""
        return bool(np.any(np.linalg.norm(self.F_m - self.X_m, axis=1) > 1e-9))


@dataclass(frozen=True)
class SpaamFit:
    """One model's result for one eye."""

    model: str
    P: np.ndarray  # (3, 4) headset -> OpenCV pixels (for gc models: the projection at straight-ahead gaze)
    eye_position_m: np.ndarray  # (3,) the model's centre (centre of projection, or C for gc models)
    rms_px: float
    condition_number: float
    n: int
    loo_rms_px: float | None = None
    eye_position_sd_m: np.ndarray | None = None
    nc_m: float | None = None
    nc_ci_m: tuple[float, float] | None = None
    K: np.ndarray | None = None
    R: np.ndarray | None = None
    warnings: tuple[str, ...] = ()
    n_params: int = 0
    residuals_px: np.ndarray = field(default=None, repr=False)
    # what the gaze-contingent models predict with (None for the full and eye models)
    eye_model: EyeModel | None = field(default=None, repr=False)
    eye: str | None = None
    screen: VirtualScreen | None = field(default=None, repr=False)

    def as_dict(self) -> dict:
        d = {
            "model": self.model,
            "P": self.P,
            "eye_position_m": self.eye_position_m,
            "rms_px": self.rms_px,
            "loo_rms_px": self.loo_rms_px,
            "condition_number": self.condition_number,
            "n_alignments": self.n,
            "n_params": self.n_params,
            "warnings": list(self.warnings),
        }
        if self.eye_position_sd_m is not None:
            d["eye_position_sd_m"] = self.eye_position_sd_m
        if self.K is not None:
            d["K"] = self.K
            d["R"] = self.R
        if self.nc_m is not None:
            d["nc_mm"] = self.nc_m * 1e3
            d["nc_ci_mm"] = [self.nc_ci_m[0] * 1e3, self.nc_ci_m[1] * 1e3]
        return d


# -- the full model -------------------------------------------------------------------------------


def dlt(q_px, X_m):
    """Hartley-normalised DLT. Returns ``(P, condition_number)``; P (3, 4), unit Frobenius norm,
    with points in front (positive depth). The condition number is sigma_1 / sigma_11 of the
    normalised design matrix (from the eigenvalues of A^T A, 12 x 12)."""
    q = np.asarray(q_px, float)
    X = np.asarray(X_m, float)
    n = len(q)
    if n < 6:
        raise DegenerateError(f"the full model needs at least 6 alignments, got {n}")
    cq, cX = q.sum(0) / n, X.sum(0) / n
    dq, dX = q - cq, X - cX
    sq = math.sqrt(2.0) * n / max(float(np.sqrt(np.einsum("ij,ij->i", dq, dq)).sum()), 1e-300)
    sX = math.sqrt(3.0) * n / max(float(np.sqrt(np.einsum("ij,ij->i", dX, dX)).sum()), 1e-300)
    qn = dq * sq
    Xn = np.empty((n, 4))
    Xn[:, :3] = dX * sX
    Xn[:, 3] = 1.0
    A = np.zeros((2 * n, 12))
    A[0::2, 0:4] = Xn
    A[0::2, 8:12] = -qn[:, :1] * Xn
    A[1::2, 4:8] = Xn
    A[1::2, 8:12] = -qn[:, 1:2] * Xn
    w, V = np.linalg.eigh(A.T @ A)
    cond = float(math.sqrt(w[-1] / w[1])) if w[1] > 0 else math.inf
    Pn = V[:, 0].reshape(3, 4)
    T2inv = np.array([[1 / sq, 0, cq[0]], [0, 1 / sq, cq[1]], [0, 0, 1.0]])
    T3 = np.eye(4)
    T3[:3, :3] *= sX
    T3[:3, 3] = -sX * cX
    P = T2inv @ Pn @ T3
    if (X @ P[2, :3] + P[2, 3]).sum() < 0:
        P = -P
    return P / np.linalg.norm(P), cond


def refine_projection(P0, q_px, X_m, *, iterations: int = 20):
    """Levenberg-Marquardt on the reprojection error over the 12 entries of P (the scale gauge is
    fixed by renormalising; the damping takes care of its null direction), analytic Jacobian.
    Returns the refined P (unit norm, points in front)."""
    q = np.asarray(q_px, float)
    X = np.asarray(X_m, float)
    n = len(q)
    Xh = np.empty((n, 4))
    Xh[:, :3] = X
    Xh[:, 3] = 1.0
    P = np.asarray(P0, float) / np.linalg.norm(P0)

    def resid_jac(P):
        h = Xh @ P.T
        w = h[:, 2]
        u, v = h[:, 0] / w, h[:, 1] / w
        r = np.empty(2 * n)
        r[0::2], r[1::2] = u - q[:, 0], v - q[:, 1]
        J = np.zeros((2 * n, 12))
        Xw = Xh / w[:, None]
        J[0::2, 0:4] = Xw
        J[0::2, 8:12] = -u[:, None] * Xw
        J[1::2, 4:8] = Xw
        J[1::2, 8:12] = -v[:, None] * Xw
        return r, J

    r, J = resid_jac(P)
    cost = r @ r
    lam = 1e-3
    for _ in range(iterations):
        JtJ = J.T @ J
        g = J.T @ r
        D = np.diag(np.diag(JtJ))
        improved = False
        while lam < 1e12:
            try:
                delta = np.linalg.solve(JtJ + lam * D + 1e-12 * np.trace(JtJ) * np.eye(12), -g)
            except np.linalg.LinAlgError:
                lam *= 10
                continue
            Pn = P + delta.reshape(3, 4)
            Pn /= np.linalg.norm(Pn)
            rn, Jn = resid_jac(Pn)
            cn = rn @ rn
            if cn < cost:
                rel = (cost - cn) / max(cost, 1e-300)
                P, r, J, cost = Pn, rn, Jn, cn
                lam = max(lam / 10, 1e-12)
                improved = True
                break
            lam *= 10
        if not improved or rel < 1e-14:
            break
    return P


def decompose_projection(P):
    """RQ decomposition with sign rules: ``P ~ K R [I | -C]``.

    K upper-triangular with ``K[2, 2] = 1`` and positive fx; R a rotation (det +1). When the pixel
    axes form a left-handed frame with the view direction (e.g. rows counted upwards), fy comes out
    negative rather than R being a reflection. The overall sign of P is taken so that points with
    positive depth project; pass P with that sign (:func:`dlt` does).

    Returns ``K (3, 3), R (3, 3), C (3,)`` (C in the frame of the 3D points, metres).
    """
    P = np.asarray(P, float)
    M = P[:, :3]
    if abs(np.linalg.det(M)) < 1e-14 * np.linalg.norm(M) ** 3:
        raise DegenerateError("projection matrix is singular: the centre of projection is at infinity")
    K, R = rq(M)
    D = np.diag(np.sign(np.diag(K)))
    K, R = K @ D, D @ R
    if np.linalg.det(R) < 0:
        S = np.diag([1.0, -1.0, 1.0])
        K, R = K @ S, S @ R
    C = -np.linalg.solve(M, P[:, 3])
    return K / K[2, 2], R, C


def _compose(K, R, C):
    return K @ np.hstack([R, (-R @ C)[:, None]])


def _project(P, X):
    h = np.c_[X, np.ones(len(X))] @ P.T
    return h[:, :2] / h[:, 2:3]


def reprojection_rms_px(P, q_px, X_m) -> float:
    """Root mean square of the 2D reprojection distance (pixels)."""
    r = _project(np.asarray(P, float), np.asarray(X_m, float)) - np.asarray(q_px, float)
    return float(np.sqrt(np.mean(np.sum(r * r, axis=1))))


def _full_params(K, R, C):
    return np.r_[K[0, 0], K[1, 1], K[0, 1], K[0, 2], K[1, 2], Rotation.from_matrix(R).as_rotvec(), C]


def _full_unpack(p):
    K = np.array([[p[0], p[2], p[3]], [0.0, p[1], p[4]], [0.0, 0.0, 1.0]])
    return K, Rotation.from_rotvec(p[5:8]).as_matrix(), p[8:11]


def _centre_sd(K, R, C, al: Alignments):
    """1-sd of the centre of projection from the numerical Jacobian of the reprojection residuals in
    (fx, fy, skew, cx, cy, rotation vector, C), scaled by the residual variance."""
    p0 = _full_params(K, R, C)

    def resid(p):
        Kp, Rp, Cp = _full_unpack(p)
        return (_project(_compose(Kp, Rp, Cp), al.X_m) - al.q_px).ravel()

    r0 = resid(p0)
    steps = np.r_[np.abs(p0[:5]) * 1e-7 + 1e-6, np.full(3, 1e-7), np.full(3, 1e-8)]
    J = np.column_stack([(resid(p0 + e) - resid(p0 - e)) / (2 * e.max()) for e in np.diag(steps)])
    dof = len(r0) - 11
    if dof <= 0:
        return None
    try:
        cov = float(r0 @ r0) / dof * np.linalg.inv(J.T @ J)
    except np.linalg.LinAlgError:
        return None
    return np.sqrt(np.clip(np.diag(cov)[8:11], 0, None))


def _covariance(sol, n_obs: int):
    """Parameter covariance sigma^2 (J^T J)^-1 with sigma^2 from the residuals (None if singular)."""
    J = sol.jac
    dof = n_obs - J.shape[1]
    if dof <= 0:
        return None
    s2 = float(sol.fun @ sol.fun) / dof
    try:
        return s2 * np.linalg.inv(J.T @ J)
    except np.linalg.LinAlgError:
        return None


def fit_full(al: Alignments, *, refine: bool = True, loo: bool = True) -> SpaamFit:
    """The full 3x4 model: normalised DLT, then Levenberg-Marquardt over K, R, centre."""
    warns = list(geometry_warnings(al, "full"))
    P, cond = dlt(al.q_px, al.X_m)
    if not refine:
        K, R, C = decompose_projection(P)
        P = _compose(K, R, C)
        return SpaamFit("full-dlt", P, C, reprojection_rms_px(P, al.q_px, al.X_m), cond, len(al), K=K, R=R,
                        warnings=tuple(warns), n_params=11)
    P = refine_projection(P, al.q_px, al.X_m)
    K, R, C = decompose_projection(P)
    P = _compose(K, R, C)
    # uncertainty of the centre: Gauss-Newton covariance in the physical parameters (K, R, C)
    sd = _centre_sd(K, R, C, al)
    res = (_project(P, al.X_m) - al.q_px)
    fit = SpaamFit("full", P, C, reprojection_rms_px(P, al.q_px, al.X_m), cond, len(al), eye_position_sd_m=sd,
                   K=K, R=R, warnings=tuple(warns), n_params=11, residuals_px=res)
    if loo:
        fit = replace(fit, loo_rms_px=_loo(al, lambda a: fit_full(a, loo=False), MIN_ALIGNMENTS["full"] + 1,
                                           warns), warnings=tuple(warns))
    return fit


def _loo(al: Alignments, fitter, min_n: int, warns: list) -> float | None:
    """Leave-one-out RMS: refit without alignment i, predict it."""
    n = len(al)
    if n - 1 < min_n:
        warns.append(f"too few alignments ({n}) for a leave-one-out estimate")
        return None
    errs = []
    for i in range(n):
        keep = np.r_[0:i, i + 1:n]
        try:
            f = fitter(al.subset(keep))
        except (DegenerateError, np.linalg.LinAlgError):
            return None
        errs.append(_predict(f, al.subset([i]))[0] - al.q_px[i])
    e = np.array(errs)
    return float(np.sqrt(np.mean(np.sum(e * e, axis=1))))


# -- models given the display ---------------------------------------------------------------------


def _solve3(A, b):
    """3x3 linear solve by Cramer's rule in plain floats (the numpy call costs more than the arithmetic)."""
    (a, b_, c), (d, e, f), (g, h, i) = A.tolist()
    x, y, z = b.tolist()
    det = a * (e * i - f * h) - b_ * (d * i - f * g) + c * (d * h - e * g)
    if det == 0 or not math.isfinite(det):
        raise DegenerateError("the alignment rays do not meet in a point (singular system)")
    return np.array([
        (x * (e * i - f * h) - b_ * (y * i - f * z) + c * (y * h - e * z)) / det,
        (a * (y * i - f * z) - x * (d * i - f * g) + c * (d * z - y * g)) / det,
        (a * (e * z - y * h) - b_ * (d * z - y * g) + x * (d * h - e * g)) / det,
    ])


def eye_point_linear(q_px, X_m, screen: VirtualScreen, *, passes: int = 2):
    """The eye point whose rays through the physical points ``X_m`` (n, 3) meet the screen at the
    aligned pixels ``q_px`` (n, 2): weighted linear least squares in screen pixels, closed form.

    Collinearity of E, X and the screen point S is ``r(E) = (S - X) n.(X - E) - (X - E) h = 0``
    (n the screen normal, ``h = n.(c - X)``), linear in E, and ``r / n.(X - E)`` is exactly the
    on-screen error. The weights ``1 / n.(X - E)`` are taken at the headset origin on the first pass
    and at the previous solution after. Returns ``(E (3,), A (2n, 3), b (2n,))``, the last weighted
    system, for diagnostics.
    """
    R = screen.R_head_screen
    nrm = R[:, 2]
    q = np.asarray(q_px, float)
    X = np.asarray(X_m, float)
    # screen points S = c + (q - q0) pitch [x_s y_s]; D = S - X, in screen axes (n, 2) and along n
    Rxy = R[:, :2]
    c = screen.center_m
    XU = X @ Rxy
    DU = (q - screen.principal_px) * screen.pitch_m + (c @ Rxy) - XU
    Xn = X @ nrm
    h = (c @ nrm) - Xn
    inv_p = 1.0 / screen.pitch_m
    # rows (n, 2, 3): h x_k - (D.x_k) n ; right-hand sides (n, 2): (X.x_k) h - (D.x_k) (X.n)
    A = (h[:, None, None] * Rxy.T[None] - DU[:, :, None] * nrm) * inv_p
    b = (XU * h[:, None] - DU * Xn[:, None]) * inv_p
    A = A.reshape(-1, 3)
    b = b.reshape(-1)
    E = np.zeros(3)
    for _ in range(passes):
        depth = Xn - E @ nrm
        if depth.min() <= 0:
            raise DegenerateError("an aligned point lies behind the eye")
        w = np.repeat(1.0 / depth, 2)
        Aw = A * w[:, None]
        bw = b * w
        E = _solve3(Aw.T @ Aw, Aw.T @ bw)
    return E, Aw, bw


def fit_eye(al: Alignments, screen: VirtualScreen, *, loo: bool = True) -> SpaamFit:
    """Eye point only, given the measured screen: each alignment is a line through its screen point
    and its physical point, and the eye lies on all of them (:func:`eye_point_linear`, closed form;
    three passes here, so that the weights are those of the solution even far from the origin)."""
    warns = list(geometry_warnings(al, "eye"))
    if len(al) < MIN_ALIGNMENTS["eye"]:
        raise DegenerateError(f"the eye model needs at least 3 alignments, got {len(al)}")
    E, A, b = eye_point_linear(al.q_px, al.X_m, screen, passes=3)
    sv = np.linalg.svd(A, compute_uv=False)
    cond = float(sv[0] / sv[-1]) if sv[-1] > 0 else math.inf
    if not math.isfinite(cond) or cond > 1e10:
        raise DegenerateError(f"the alignment rays do not meet in a point: condition number {cond:.3g}")
    P = screen.projection_3x4(E)
    res = _project(P, al.X_m) - al.q_px
    rms = float(np.sqrt(np.mean(np.sum(res * res, axis=1))))
    dof = 2 * len(al) - 3
    sd = None
    if dof > 0:
        r = A @ E - b
        sd = np.sqrt(np.diag(np.linalg.inv(A.T @ A)) * float(r @ r) / dof)
    fit = SpaamFit("eye", P, E, rms, cond, len(al), eye_position_sd_m=sd, warnings=tuple(warns), n_params=3,
                   residuals_px=res, screen=screen)
    if loo:
        fit = replace(fit, loo_rms_px=_loo(al, lambda a: fit_eye(a, screen, loo=False), 3, warns),
                      warnings=tuple(warns))
    return fit


def _gc_predict(C, al: Alignments, screen: VirtualScreen, model: EyeModel, eye: str):
    _, _, N = solve_gaze(C, al.F_m, model, eye)
    S = screen.intersect(N, al.X_m)
    return screen.point_to_pixel(S)


def _predict(fit: SpaamFit, al: Alignments):
    if fit.model in ("gc-eye", "gc-eye-nc"):
        m = replace(fit.eye_model, nc_m=fit.nc_m) if fit.nc_m is not None else fit.eye_model
        return _gc_predict(fit.eye_position_m, al, fit.screen, m, fit.eye)
    return _project(fit.P, al.X_m)


def fit_gc_eye(al: Alignments, screen: VirtualScreen, eye: str, model: EyeModel | None = None, *,
               loo: bool = True, start_m=None) -> SpaamFit:
    """Centre of rotation C with N(theta_i) of each alignment's fixation (the given eye model)."""
    model = model or EyeModel()
    warns = list(geometry_warnings(al, "gc-eye"))
    if len(al) < MIN_ALIGNMENTS["gc-eye"]:
        raise DegenerateError(f"the gc-eye model needs at least 3 alignments, got {len(al)}")
    C0 = fit_eye(al, screen, loo=False).eye_position_m if start_m is None else np.asarray(start_m, float)

    def resid(C):
        return (_gc_predict(C, al, screen, model, eye) - al.q_px).ravel()

    sol = least_squares(resid, C0, method="lm", xtol=1e-14, ftol=1e-14)
    C = sol.x
    cov = _covariance(sol, 2 * len(al))
    JtJ = sol.jac.T @ sol.jac
    cond = float(np.linalg.cond(JtJ))
    res = sol.fun.reshape(-1, 2)
    N0 = C + model.offset_straight_m(eye)
    fit = SpaamFit("gc-eye", screen.projection_3x4(N0), C, float(np.sqrt(np.mean(np.sum(res * res, 1)))), cond,
                   len(al), eye_position_sd_m=None if cov is None else np.sqrt(np.diag(cov)), warnings=tuple(warns),
                   n_params=3, residuals_px=res, eye_model=model, eye=eye, screen=screen)
    if loo:
        fit = replace(fit, loo_rms_px=_loo(al, lambda a: fit_gc_eye(a, screen, eye, model, loo=False, start_m=C), 3,
                                           warns), warnings=tuple(warns))
    return fit


def fit_gc_eye_nc(al: Alignments, screen: VirtualScreen, eye: str, model: EyeModel | None = None, *,
                  loo: bool = True, refuse: bool = True, start_m=None) -> SpaamFit:
    """C and the user's own nc. Refuses (DegenerateError) when the 95 % interval of nc is wider than
    +-2 mm or reaches below 0: the alignments cannot constrain nc (e.g. classic fixating SPAAM)."""
    model = model or EyeModel()
    warns = list(geometry_warnings(al, "gc-eye-nc"))
    if len(al) < MIN_ALIGNMENTS["gc-eye-nc"]:
        raise DegenerateError(f"the gc-eye-nc model needs at least 4 alignments, got {len(al)}")
    start = fit_gc_eye(al, screen, eye, model, loo=False).eye_position_m if start_m is None else start_m
    x0 = np.r_[start, model.nc_m]

    def resid(x):
        if x[3] <= 0:
            x = np.r_[x[:3], 1e-9]
        return (_gc_predict(x[:3], al, screen, replace(model, nc_m=float(x[3])), eye) - al.q_px).ravel()

    sol = least_squares(resid, x0, method="lm", x_scale=np.array([1e-3, 1e-3, 1e-3, 1e-3]), xtol=1e-14, ftol=1e-14)
    cov = _covariance(sol, 2 * len(al))
    nc = float(sol.x[3])
    nc_sd = math.inf if cov is None else math.sqrt(max(cov[3, 3], 0.0))
    half = 1.96 * nc_sd
    if refuse and (not math.isfinite(half) or half > NC_MAX_CI_HALF_WIDTH_M or nc - half <= 0):
        raise DegenerateError(
            f"these alignments cannot constrain nc (estimate {nc * 1e3:.2g} mm, 95 % half-width "
            f"{half * 1e3:.3g} mm): with the gaze on the aligned point every ray passes near the centre of "
            "rotation; add alignments made while fixating another point (columns fx_m, fy_m, fz_m)"
        )
    C = sol.x[:3]
    m = replace(model, nc_m=max(nc, 0.0))
    res = sol.fun.reshape(-1, 2)
    fit = SpaamFit("gc-eye-nc", screen.projection_3x4(C + m.offset_straight_m(eye)), C,
                   float(np.sqrt(np.mean(np.sum(res * res, 1)))), float(np.linalg.cond(sol.jac.T @ sol.jac)),
                   len(al), eye_position_sd_m=None if cov is None else np.sqrt(np.diag(cov)[:3]), nc_m=nc,
                   nc_ci_m=(nc - half, nc + half), warnings=tuple(warns), n_params=4, residuals_px=res,
                   eye_model=model, eye=eye, screen=screen)
    if loo:
        fit = replace(fit, loo_rms_px=_loo(
            al, lambda a: fit_gc_eye_nc(a, screen, eye, model, loo=False, refuse=False, start_m=C), 4, warns),
            warnings=tuple(warns))
    return fit


def rotation_center_estimate(fit: SpaamFit, model: EyeModel, eye: str) -> np.ndarray:
    """The centre of rotation C a fit implies, (3,) metres.

    The gaze-contingent models fit C itself. The full and eye models find the centre of projection
    of the alignment rays; in fixating SPAAM each ray leaves its N(theta) along the visual axis, so
    every ray passes C at about the lateral part of ``N - C = R(-alpha)(0, 0, -nc)`` (0.63 mm
    temporal, 0.38 mm up for the average eye): the rays meet near ``C + (n0x, n0y, 0)``. Through the
    eye model, ``C = E - (n0x, n0y, 0)``; the IPD then follows from ``N(0) = C + n0``. (Without this
    the IPD comes out about ``2 nc sin(alpha)`` = 1.3 mm too wide: DESIGN.md.)
    """
    if fit.model in ("gc-eye", "gc-eye-nc"):
        return np.array(fit.eye_position_m)
    n0 = model.offset_straight_m(eye)
    return fit.eye_position_m - np.array([n0[0], n0[1], 0.0])


def ipd_from_fits(fits: dict, model: EyeModel) -> float:
    """No-parallax separation at straight-ahead gaze (metres) of two eyes' fits, through the eye model."""
    n0 = [rotation_center_estimate(fits[e], model, e) + model.offset_straight_m(e) for e in ("left", "right")]
    return float(np.linalg.norm(n0[1] - n0[0]))


def fit_model(name: str, al: Alignments, *, screen: VirtualScreen | None = None, eye: str = "left",
              model: EyeModel | None = None) -> SpaamFit:
    if name not in MODELS:
        raise ArcalValueError(f"unknown SPAAM model {name!r}; choose from {', '.join(MODELS + ('auto',))}")
    if name == "full":
        return fit_full(al)
    if screen is None:
        raise ArcalValueError(f"the {name} model needs the measured display (--display display.json)")
    if name == "eye":
        return fit_eye(al, screen)
    if name == "gc-eye":
        return fit_gc_eye(al, screen, eye, model)
    return fit_gc_eye_nc(al, screen, eye, model)


def fit_auto(al: Alignments, *, screen: VirtualScreen | None = None, eye: str = "left",
             model: EyeModel | None = None):
    """Fit every model the data allow; choose the lowest leave-one-out RMS (ties go to fewer
    parameters). Returns ``(chosen, all_fits, reasons)``: ``reasons`` says why each model was
    chosen or set aside."""
    names = ["full"] + (["eye", "gc-eye", "gc-eye-nc"] if screen is not None else [])
    fits, reasons = {}, {}
    for nm in names:
        try:
            fits[nm] = fit_model(nm, al, screen=screen, eye=eye, model=model)
        except DegenerateError as exc:
            reasons[nm] = f"not fitted: {exc}"
    scored = {k: f for k, f in fits.items() if f.loo_rms_px is not None and math.isfinite(f.loo_rms_px)}
    if not scored:
        if not fits:
            raise DegenerateError("no SPAAM model can be fitted to these alignments: " + "; ".join(reasons.values()))
        best = min(fits, key=lambda k: (fits[k].rms_px, fits[k].n_params))
        reasons[best] = "chosen by training RMS (too few alignments for leave-one-out)"
        return fits[best], fits, reasons
    # prefer fewer parameters unless more parameters lower the LOO error by more than 2 %
    order = sorted(scored, key=lambda k: scored[k].n_params)
    best = order[0]
    for k in order[1:]:
        if scored[k].loo_rms_px < 0.98 * scored[best].loo_rms_px:
            best = k
    for k, f in scored.items():
        if k == best:
            reasons[k] = f"chosen: lowest leave-one-out RMS {f.loo_rms_px:.3f} px with {f.n_params} parameters"
        else:
            reasons[k] = f"leave-one-out RMS {f.loo_rms_px:.3f} px ({f.n_params} parameters)"
    return fits[best], fits, reasons


def geometry_warnings(al: Alignments, model: str):
    """Warnings for weak geometry; raises for geometry no model of that kind can use."""
    n = len(al)
    out = []
    need = MIN_ALIGNMENTS[model]
    if n < need:
        raise DegenerateError(f"the {model} model needs at least {need} alignments, got {n}")
    if n < 6:
        out.append(f"only {n} alignments (fewer than 6): the result rests on very little data")
    elif n == 6 and model == "full":
        out.append("exactly 6 alignments: the full model is barely determined (residuals near zero say nothing)")
    X = al.X_m
    Xc = X - X.mean(0)
    s = np.linalg.svd(Xc, compute_uv=False)
    planarity = float(s[2] / s[0]) if s[0] > 0 else 0.0
    if planarity < 1e-6:
        if model == "full":
            raise DegenerateError(
                f"the aligned points are coplanar (singular values {s[0]:.3g}, {s[1]:.3g}, {s[2]:.3g} m): the full "
                "model cannot separate K from the pose; spread the points in depth, or give the display and use "
                "--model eye"
            )
        out.append("the aligned points are coplanar")
    elif planarity < 0.05:
        out.append(f"the aligned points are nearly coplanar (thickness/extent {planarity:.3g}): expect a poorly "
                   "conditioned full model")
    depth = np.linalg.norm(X, axis=1)
    spread = float(np.ptp(depth) / depth.mean()) if depth.mean() > 0 else 0.0
    if spread < 0.2:
        out.append(f"small depth spread of the aligned points ({100 * spread:.0f} % of their mean distance)")
    return tuple(out)
