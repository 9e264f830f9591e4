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

Every fit first merges duplicated alignments (:func:`merge_duplicates`: the same physical point
and fixation within 0.25 mm, pixels averaged), so that repeated rows can neither lower the
leave-one-out error nor shrink the uncertainty; counts, degrees of freedom and leave-one-out are
then by unique alignment. Every fit refuses points behind the eye it found. ``rms_px`` is per
alignment: the root mean square of the length of the 2-D pixel error (as OpenCV reports a camera's).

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
    "SPAAM_MODELS",
    "SpaamModel",
    "spaam_model",
    "model_names",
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
    "reprojection_residuals_jacobian",
    "eye_point_linear",
    "rotation_center_estimate",
    "ipd_from_fits",
    "reprojection_rms_px",
    "merge_duplicates",
    "screen_from_projection",
    "predict_px",
    "DUPLICATE_TOL_M",
    "FULL_MAX_CONDITION",
    "FULL_MIN_PLANARITY",
    "NC_BOUNDS_M",
]


@dataclass(frozen=True)
class SpaamModel:
    """One SPAAM model of the registry :data:`SPAAM_MODELS`: its name (the CLI's ``--model``, the
    calibration file's ``model``), parameter count, the fewest unique alignments it takes, whether
    it needs the measured display, whether it predicts through the centre of rotation and the eye
    model (gaze-contingent: N moves with each fixation) rather than through its 3x4 P, whether it
    fits the user's own nc (the fit's ``nc_m``, the file's ``nc_mm``), and its fit
    ``fit(al, screen, eye, eye_model, loo) -> SpaamFit``."""

    name: str
    n_params: int
    min_alignments: int
    needs_display: bool
    gaze_contingent: bool
    fit: object = field(repr=False, compare=False)
    fits_nc: bool = False


#: Every SPAAM model, from the one that needs least (no display) to the most parameters given the
#: display; ``fit_auto``, the CLI's ``--model`` and :mod:`calibration.spaam_validation` read this. The full
#: model's 7 alignments: 6 would leave its 11 parameters 1 degree of freedom, residuals near zero and
#: an sd from one number (Itoh session 1's first 6: the eye 35 cm from the 20-alignment fit, 14 of its
#: sd).
SPAAM_MODELS = (  # the fits are defined below: each lambda finds its function when called
    SpaamModel("full", 11, 7, needs_display=False, gaze_contingent=False,
               fit=lambda al, screen, eye, eye_model, loo: fit_full(al, loo=loo)),
    SpaamModel("eye", 3, 3, needs_display=True, gaze_contingent=False,
               fit=lambda al, screen, eye, eye_model, loo: fit_eye(al, screen, loo=loo)),
    SpaamModel("gc-eye", 3, 3, needs_display=True, gaze_contingent=True,
               fit=lambda al, screen, eye, eye_model, loo: fit_gc_eye(al, screen, eye, eye_model, loo=loo)),
    SpaamModel("gc-eye-nc", 4, 4, needs_display=True, gaze_contingent=True, fits_nc=True,
               fit=lambda al, screen, eye, eye_model, loo: fit_gc_eye_nc(al, screen, eye, eye_model, loo=loo)),
)
MODELS = tuple(m.name for m in SPAAM_MODELS)
MIN_ALIGNMENTS = {m.name: m.min_alignments for m in SPAAM_MODELS}
_BY_NAME = {m.name: m for m in SPAAM_MODELS}
#: names a fit may carry for a registered model: ``full-dlt`` is the full model's DLT unrefined
#: (``fit_full(refine=False)``)
_VARIANTS = {"full-dlt": "full"}


def spaam_model(name: str) -> SpaamModel:
    """The registry's record of ``name`` (ArcalValueError naming the choices otherwise)."""
    try:
        return _BY_NAME[_VARIANTS.get(name, name)]
    except (KeyError, TypeError):
        raise ArcalValueError(f"unknown SPAAM model {name!r}; choose from {', '.join(MODELS + ('auto',))}") from None


def model_names(*, display: bool = True, needs_display: bool | None = None, gaze_contingent: bool | None = None) -> tuple:
    """Names of the registered models, in registry order: those usable with (``display``) or
    without the display, optionally only those that need it or not, or are gaze-contingent or not."""
    return tuple(m.name for m in SPAAM_MODELS
                 if (display or not m.needs_display)
                 and (needs_display is None or m.needs_display == needs_display)
                 and (gaze_contingent is None or m.gaze_contingent == gaze_contingent))

#: nc counts as constrained only if its 95 % interval is narrower than this (metres).
NC_MAX_CI_HALF_WIDTH_M = 2.0e-3
#: the range nc is kept in during the gc-eye-nc fit (metres): an eye's nc is a few millimetres.
NC_BOUNDS_M = (0.1e-3, 20.0e-3)
#: alignments whose physical points and fixations agree within this (metres, each coordinate) are one.
DUPLICATE_TOL_M = 0.25e-3
#: the full model is refused above this condition number of its normalised DLT (20 points spread over
#: 0.5-2 m: 5 to 15; the Itoh sessions: 4 to 6; 6 well-spread points: up to about 300).
FULL_MAX_CONDITION = 1.0e3
#: ... and below this thickness/extent of its points (RMS thickness over RMS extent, from their SVD):
#: simulated planes 1 to 2 cm thick at 1 m (0.02-0.04) put the eye in a wrong basin, near the
#: points, with an sd 10 to 4500 times too small; at 0.03 and above the sd covers the error.
FULL_MIN_PLANARITY = 0.025
#: no one aligns a point nearer than this to the eye (metres; the readers refuse them too).
MIN_POINT_DEPTH_M = 0.05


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


def merge_duplicates(al: Alignments, *, tol_m: float = DUPLICATE_TOL_M) -> tuple[Alignments, str | None]:
    """Merge alignments of the same physical point made with the same fixation (each coordinate of X
    and F within ``tol_m``, chained): one alignment each, at the mean pixel, point and fixation.

    Returns ``(unique alignments in order of first appearance, warning or None)``. Repeated rows are
    not independent evidence: kept, they would let leave-one-out predict a row from its own copy and
    shrink every uncertainty by the square root of the repeat count. O(n log n) (k-d tree).
    """
    n = len(al)
    if n < 2:
        return al, None
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components
    from scipy.spatial import cKDTree

    pairs = cKDTree(np.c_[al.X_m, al.F_m]).query_pairs(tol_m, p=np.inf, output_type="ndarray")
    if len(pairs) == 0:
        return al, None
    g = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(n, n))
    k, lab = connected_components(g, directed=False)
    first = np.full(k, n)
    np.minimum.at(first, lab, np.arange(n))
    rank = np.empty(k, int)
    rank[np.argsort(first)] = np.arange(k)
    lab = rank[lab]
    cnt = np.bincount(lab, minlength=k).astype(float)[:, None]

    def mean(a):
        out = np.zeros((k, a.shape[1]))
        np.add.at(out, lab, a)
        return out / cnt

    q, X, F = mean(al.q_px), mean(al.X_m), mean(al.F_m)
    spread = float(np.linalg.norm(al.q_px - q[lab], axis=1).max())
    msg = (f"{n - k} of {n} alignments repeat the point and fixation of another (within {tol_m * 1e3:g} mm): merged "
           f"into {k} unique alignments (pixels of a merged point up to {spread:.3g} px from their mean); fit, degrees "
           "of freedom and leave-one-out count unique alignments")
    return Alignments(q, X, F), msg


def _unique(al: Alignments, warns: list) -> Alignments:
    u, msg = merge_duplicates(al)
    if msg:
        warns.append(msg)
    return u


def _depths(P, X):
    """Depth of each point under an oriented P (``P[2]`` . X~ for ``P = K R [I | -C]``, K[2,2] = 1)."""
    from arcal.projection import depth

    return depth(P, X)


def _require_in_front(P, X, what: str = "the fitted eye"):
    """Refuse points behind the eye: at negative depth under P, or not beyond the eye along the view
    direction -z of the headset frame (:mod:`arcal.conventions`). Points mirrored through the eye
    project exactly like the real ones, and a nearly degenerate geometry lets the fit put the eye
    among the points looking back at them; the residuals see neither."""
    d = _depths(P, X)
    bad = np.nonzero(~(d > 0))[0]
    if len(bad):
        raise DegenerateError(
            f"{len(bad)} of {len(d)} aligned points lie behind {what} (first: alignment {bad[0] + 1}, depth "
            f"{d[bad[0]]:.3g} m): points mirrored through the eye, or a degenerate geometry, fit as well as real ones"
        )
    K, R, C = decompose_projection(P)
    ahead = C[2] - np.asarray(X, float)[:, 2]
    bad = np.nonzero(~(ahead > MIN_POINT_DEPTH_M))[0]
    if len(bad):
        raise DegenerateError(
            f"{len(bad)} of {len(d)} aligned points are not at least {MIN_POINT_DEPTH_M * 1e2:g} cm in front of {what} "
            f"along the view direction -z (first: alignment {bad[0] + 1}, {ahead[bad[0]]:.3g} m; the eye found at "
            f"z = {C[2]:.3g} m): a degenerate geometry (the fit put the eye among the points) or points mirrored "
            "through the eye"
        )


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
    n_given: int | None = None  # alignments before duplicates were merged
    eye_position_sd_linear_m: np.ndarray | None = None  # the Gauss-Newton sd alone
    eye_position_sd_jackknife_m: np.ndarray | None = None  # the spread of the leave-one-out fits
    loo_method: str | None = None  # "refits" or "one-step" (LOO_REFIT_MAX_N)
    residuals_px: np.ndarray = field(default=None, repr=False)
    #: (n, 2) each unique alignment's leave-one-out prediction error (prediction - observation)
    loo_errors_px: np.ndarray | None = field(default=None, repr=False)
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
            "n_alignments_given": self.n if self.n_given is None else self.n_given,
            "n_params": self.n_params,
            "warnings": list(self.warnings),
        }
        if self.eye_position_sd_m is not None:
            d["eye_position_sd_m"] = self.eye_position_sd_m
        if self.eye_position_sd_linear_m is not None:
            d["eye_position_sd_linear_m"] = self.eye_position_sd_linear_m
        if self.eye_position_sd_jackknife_m is not None:
            d["eye_position_sd_jackknife_m"] = self.eye_position_sd_jackknife_m
        if self.loo_method is not None:
            d["loo_method"] = self.loo_method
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


def reprojection_residuals_jacobian(P, q_px, Xh):
    """Reprojection residuals ``r`` (2n,), interleaved u, v, pixels, of the 3x4 ``P`` on homogeneous
    points ``Xh`` (n, 4) against pixels ``q_px`` (n, 2), and their analytic Jacobian (2n, 12) in the
    row-major entries of P: ``du/dP0 = X~/w``, ``du/dP2 = -u X~/w`` (and likewise v with row 1)."""
    q = np.asarray(q_px, float)
    n = len(q)
    h = Xh @ np.asarray(P, float).T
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
        return reprojection_residuals_jacobian(P, q, Xh)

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

    Returns ``K (3, 3), R (3, 3), C (3,)`` (C in the frame of the 3D points, metres):
    :func:`arcal.projection.decompose_projection_3x4` with ``rows="from-depth"``.
    """
    from arcal.projection import decompose_projection_3x4

    return decompose_projection_3x4(P, rows="from-depth")


def _compose(K, R, C):
    from arcal.projection import krt

    return krt(K, R, -R @ C)


def _project(P, X):
    from arcal.projection import project

    return project(P, X)


def reprojection_rms_px(P, q_px, X_m) -> float:
    """Root mean square of the 2D reprojection distance (pixels)."""
    r = _project(np.asarray(P, float), np.asarray(X_m, float)) - np.asarray(q_px, float)
    return float(np.sqrt(np.mean(np.sum(r * r, axis=1))))


def _full_params(K, R, C):
    return np.r_[K[0, 0], K[1, 1], K[0, 1], K[0, 2], K[1, 2], Rotation.from_matrix(R).as_rotvec(), C]


def _full_unpack(p):
    import cv2

    K = np.array([[p[0], p[2], p[3]], [0.0, p[1], p[4]], [0.0, 0.0, 1.0]])
    return K, cv2.Rodrigues(np.asarray(p[5:8], np.float64))[0], p[8:11]


def _centre_sd(K, R, C, al: Alignments):
    """1-sd of the centre of projection from the numerical Jacobian of the reprojection residuals in
    (fx, fy, skew, cx, cy, rotation vector, C), scaled by the residual variance. Returns
    ``(sd or None, J (2n, 11), r (2n))``: the Jacobian and residuals also serve the closed-form
    leave-one-out (:func:`_loo_one_step`)."""
    p0 = _full_params(K, R, C)

    def resid(p):
        Kp, Rp, Cp = _full_unpack(p)
        return (_project(_compose(Kp, Rp, Cp), al.X_m) - al.q_px).ravel()

    r0 = resid(p0)
    steps = np.r_[np.abs(p0[:5]) * 1e-7 + 1e-6, np.full(3, 1e-7), np.full(3, 1e-8)]
    J = np.column_stack([(resid(p0 + e) - resid(p0 - e)) / (2 * e.max()) for e in np.diag(steps)])
    cov = _scaled_inverse(J, r0)
    return (None if cov is None else np.sqrt(np.clip(np.diag(cov)[8:11], 0, None))), J, r0


def _scaled_inverse(J, r, n_obs: int | None = None):
    """Parameter covariance ``s^2 (J^T J)^-1``, ``s^2 = r.r / (n - p)`` from the residuals ``r`` (the
    one place SPAAM's fits compute it); None when there are no degrees of freedom or J^T J is singular."""
    J = np.asarray(J, float)
    dof = (len(r) if n_obs is None else n_obs) - J.shape[1]
    if dof <= 0:
        return None
    try:
        return float(r @ r) / dof * np.linalg.inv(J.T @ J)
    except np.linalg.LinAlgError:
        return None


def _covariance(sol, n_obs: int):
    """Parameter covariance sigma^2 (J^T J)^-1 of a least-squares solution (None if singular)."""
    return _scaled_inverse(sol.jac, sol.fun, n_obs)


def fit_full(al: Alignments, *, refine: bool = True, loo: bool = True, uncertainty: bool = True) -> SpaamFit:
    """The full 3x4 model: normalised DLT, then Levenberg-Marquardt over K, R, centre.
    ``uncertainty=False`` (the leave-one-out refits) skips the centre's Gauss-Newton sd.

    Refuses (DegenerateError) a normalised-DLT condition number above :data:`FULL_MAX_CONDITION`
    (nearly coplanar points: K and the pose trade off, the centre can slide a metre at no cost in
    RMS) and any point behind the centre it finds."""
    warns = []
    n_given = len(al)
    al = _unique(al, warns)
    warns += geometry_warnings(al, "full", n_given=n_given)
    P, cond = dlt(al.q_px, al.X_m)
    flat = _planarity(al.X_m)
    if not (cond <= FULL_MAX_CONDITION) or flat < FULL_MIN_PLANARITY:
        raise DegenerateError(
            f"the full model is ill-conditioned on these points (normalised DLT condition number {cond:.3g}, limit "
            f"{FULL_MAX_CONDITION:g}; thickness/extent of the points {flat:.2g}, limit {FULL_MIN_PLANARITY:g}): they "
            "are nearly coplanar and K trades off against the pose; spread the points in depth, or give the display "
            "and use an eye model"
        )
    if not refine:
        K, R, C = decompose_projection(P)
        P = _compose(K, R, C)
        _require_in_front(P, al.X_m)
        return SpaamFit("full-dlt", P, C, reprojection_rms_px(P, al.q_px, al.X_m), cond, len(al), K=K, R=R,
                        warnings=tuple(warns), n_params=11, n_given=n_given)
    P = refine_projection(P, al.q_px, al.X_m)
    K, R, C = decompose_projection(P)
    P = _compose(K, R, C)
    _require_in_front(P, al.X_m)
    # uncertainty of the centre: Gauss-Newton covariance in the physical parameters (K, R, C)
    sd, J, r = _centre_sd(K, R, C, al) if uncertainty or loo else (None, None, None)
    res = (_project(P, al.X_m) - al.q_px)
    fit = SpaamFit("full", P, C, reprojection_rms_px(P, al.q_px, al.X_m), cond, len(al), eye_position_sd_m=sd,
                   K=K, R=R, warnings=tuple(warns), n_params=11, residuals_px=res, n_given=n_given,
                   eye_position_sd_linear_m=sd)
    if loo:
        fit = _with_loo(fit, al, lambda a: fit_full(a, loo=False, uncertainty=False), MIN_ALIGNMENTS["full"], warns,
                        one_step=lambda: _loo_one_step(J, r, slice(8, 11)))
    return fit


def _planarity(X) -> float:
    s = np.linalg.svd(np.asarray(X, float) - np.mean(X, 0), compute_uv=False)
    return float(s[2] / s[0]) if s[0] > 0 else 0.0


#: Leave-one-out validation refits the model without each unique alignment while there are fewer
#: than LOO_REFIT_PER_PARAMETER alignments per parameter and at most LOO_REFIT_MAX_N of them (exact;
#: O(n^2) in all: 0.5 s for the four models at 100). Beyond, each left-out fit is one Gauss-Newton
#: step from the full solution in closed form (:func:`_loo_one_step`; O(n): 10,000 alignments in a
#: fraction of a second), exact for linear least squares and first order in the alignment's
#: influence otherwise, an influence that shrinks as p/n. Measured against the refits: on the 11
#: real Itoh sessions (20-29 alignments, every model) the leave-one-out RMS within 0.9 % and the
#: jackknife sd within 5.3 %; on simulated fixating SPAAM at 50-100 alignments within 0.01 % and
#: 0.2 %; but 32 % apart for the full model's 11 parameters on 8 alignments, where the refits are
#: kept (tests/test_spaam_loo.py).
LOO_REFIT_MAX_N = 100
LOO_REFIT_PER_PARAMETER = 10
_LOO_WORDS = {"refits": "refitted without each alignment", "one-step": "closed-form left-out fits"}


def _loo_one_step(J, r, centre_cols, predict=None):
    """Closed-form leave-one-out at a least-squares solution: J (2n, p) and r (2n) are the Jacobian
    and residuals (prediction - observation) there, two rows per alignment. Without alignment i the
    normal equations move the parameters by ``A^-1 J_i^T (I - H_ii)^-1 r_i`` (Sherman-Morrison-
    Woodbury; A = J^T J, H_ii = J_i A^-1 J_i^T, the 2 x 2 leverage), and its prediction error is
    ``(I - H_ii)^-1 r_i``, or ``predict(shifts)`` (n, 2) where the model can re-predict exactly from
    the n shifted parameter vectors. Returns ``(errors (n, 2), centres' shifts (n, 3))``; raises
    LinAlgError for a singular J^T J or an alignment with leverage 1 (nothing else constrains it)."""
    J = np.asarray(J, float)
    r = np.asarray(r, float)
    n, p = len(r) // 2, J.shape[1]
    Jb = J.reshape(n, 2, p)
    A_inv = np.linalg.inv(J.T @ J)
    H = np.einsum("nip,pq,njq->nij", Jb, A_inv, Jb)
    M = np.eye(2) - H
    det = M[:, 0, 0] * M[:, 1, 1] - M[:, 0, 1] * M[:, 1, 0]
    if not np.all(det > 1e-12):
        raise np.linalg.LinAlgError("an alignment has leverage 1 (no other alignment constrains its direction)")
    rb = r.reshape(n, 2)
    e = np.stack([M[:, 1, 1] * rb[:, 0] - M[:, 0, 1] * rb[:, 1],
                  M[:, 0, 0] * rb[:, 1] - M[:, 1, 0] * rb[:, 0]], -1) / det[:, None]  # (I - H)^-1 r_i
    shifts = np.einsum("pq,niq,ni->np", A_inv, Jb, e)
    if predict is not None:
        e = predict(shifts)
    return e, shifts[:, centre_cols]


def _loo(al: Alignments, fitter, min_n: int, warns: list, one_step=None, n_params: int = 0):
    """Leave-one-out by unique alignment (``al`` is merged already): refit without alignment i,
    predict it; with :data:`LOO_REFIT_PER_PARAMETER` alignments per parameter or more than
    :data:`LOO_REFIT_MAX_N`, ``one_step()`` gives the closed form instead (errors, centre shifts:
    :func:`_loo_one_step`). Returns ``(RMS of the 2-D prediction errors, (n, 3) centres of the n
    left-out fits (or their shifts), method, (n, 2) errors)``, or ``(None, None, None, None)`` when
    there are too few alignments or a refit fails (with a warning)."""
    n = len(al)
    if n - 1 < min_n:
        warns.append(f"too few unique alignments ({n}) for a leave-one-out estimate")
        return None, None, None, None
    if one_step is not None and (n > LOO_REFIT_MAX_N or n >= LOO_REFIT_PER_PARAMETER * n_params):
        try:
            e, cs = one_step()
        except (DegenerateError, np.linalg.LinAlgError) as exc:
            warns.append(f"no leave-one-out estimate: the closed form failed ({exc})")
            return None, None, None, None
        return float(np.sqrt(np.mean(np.sum(e * e, axis=1)))), cs, "one-step", np.asarray(e, float)
    errs, centres = [], []
    for i in range(n):
        keep = np.r_[0:i, i + 1:n]
        try:
            f = fitter(al.subset(keep))
            errs.append(_predict(f, al.subset([i]))[0] - al.q_px[i])
        except (DegenerateError, np.linalg.LinAlgError) as exc:
            warns.append(f"no leave-one-out estimate: without alignment {i + 1} the model cannot be fitted ({exc})")
            return None, None, None, None
        centres.append(f.eye_position_m)
    e = np.array(errs)
    return float(np.sqrt(np.mean(np.sum(e * e, axis=1)))), np.array(centres), "refits", e


def _with_loo(fit: SpaamFit, al: Alignments, fitter, min_n: int, warns: list, one_step=None) -> SpaamFit:
    """``fit`` with its leave-one-out RMS and an honest sd of the centre: the larger, per axis, of
    the Gauss-Newton sd and the jackknife sd of the leave-one-out centres,
    ``sqrt((n - 1) / n * sum (C_i - mean C)^2)``. Near a degeneracy the linearisation at the
    solution is overconfident; the refits are not."""
    rms, cs, method, errors = _loo(al, fitter, min_n, warns, one_step, fit.n_params)
    sd_lin = fit.eye_position_sd_linear_m
    sd_jk = None
    if cs is not None:
        n = len(cs)
        sd_jk = np.sqrt((n - 1) / n * np.sum((cs - cs.mean(0)) ** 2, axis=0))
    if sd_jk is None:
        sd = sd_lin
    elif sd_lin is None:
        sd = sd_jk
    else:
        sd = np.maximum(sd_lin, sd_jk)
    return replace(fit, loo_rms_px=rms, eye_position_sd_m=sd, eye_position_sd_jackknife_m=sd_jk, warnings=tuple(warns),
                   loo_method=method, loo_errors_px=errors)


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
    warns = []
    n_given = len(al)
    al = _unique(al, warns)
    warns += geometry_warnings(al, "eye", n_given=n_given)
    if len(al) < MIN_ALIGNMENTS["eye"]:
        raise DegenerateError(f"the eye model needs at least 3 alignments, got {len(al)}")
    E, A, b = eye_point_linear(al.q_px, al.X_m, screen, passes=3)
    sv = np.linalg.svd(A, compute_uv=False)
    cond = float(sv[0] / sv[-1]) if sv[-1] > 0 else math.inf
    if not math.isfinite(cond) or cond > 1e10:
        raise DegenerateError(f"the alignment rays do not meet in a point: condition number {cond:.3g}")
    P = screen.projection_3x4(E)
    _require_in_front(P, al.X_m)
    if screen.distance_from(E) <= 0:
        raise DegenerateError(f"the eye found lies beyond the display's virtual screen ({E.round(4)} m)")
    res = _project(P, al.X_m) - al.q_px
    rms = float(np.sqrt(np.mean(np.sum(res * res, axis=1))))
    cov = _scaled_inverse(A, A @ E - b, 2 * len(al))
    sd = None if cov is None else np.sqrt(np.diag(cov))
    fit = SpaamFit("eye", P, E, rms, cond, len(al), eye_position_sd_m=sd, warnings=tuple(warns), n_params=3,
                   residuals_px=res, screen=screen, n_given=n_given, eye_position_sd_linear_m=sd)
    if loo:
        def predict(shifts):  # exact: the left-out eye points' rays through the screen
            return screen.point_to_pixel(screen.intersect(E + shifts, al.X_m)) - al.q_px

        fit = _with_loo(fit, al, lambda a: fit_eye(a, screen, loo=False), 3, warns,
                        one_step=lambda: _loo_one_step(A, A @ E - b, slice(0, 3), predict))
    return fit


def _gc_predict(C, al: Alignments, screen: VirtualScreen, model: EyeModel, eye: str):
    _, _, N = solve_gaze(C, al.F_m, model, eye)
    S = screen.intersect(N, al.X_m)
    return screen.point_to_pixel(S)


def predict_px(fit: SpaamFit, al: Alignments) -> np.ndarray:
    """Where ``fit`` puts each alignment's point on the screen (n, 2) OpenCV pixels: through its P
    for the full and eye models; through C, the eye model and the fixation for the gc models."""
    if spaam_model(fit.model).gaze_contingent:
        m = replace(fit.eye_model, nc_m=fit.nc_m) if fit.nc_m is not None else fit.eye_model
        return _gc_predict(fit.eye_position_m, al, fit.screen, m, fit.eye)
    return _project(fit.P, al.X_m)


_predict = predict_px


def fit_gc_eye(al: Alignments, screen: VirtualScreen, eye: str, model: EyeModel | None = None, *,
               loo: bool = True, start_m=None) -> SpaamFit:
    """Centre of rotation C with N(theta_i) of each alignment's fixation (the given eye model)."""
    model = model or EyeModel()
    warns = []
    n_given = len(al)
    al = _unique(al, warns)
    warns += geometry_warnings(al, "gc-eye", n_given=n_given)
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
    P = screen.projection_3x4(N0)
    _require_in_front(P, al.X_m)
    sd = None if cov is None else np.sqrt(np.diag(cov))
    fit = SpaamFit("gc-eye", P, C, float(np.sqrt(np.mean(np.sum(res * res, 1)))), cond,
                   len(al), eye_position_sd_m=sd, warnings=tuple(warns), n_params=3, residuals_px=res, eye_model=model,
                   eye=eye, screen=screen, n_given=n_given, eye_position_sd_linear_m=sd)
    if loo:
        fit = _with_loo(fit, al, lambda a: fit_gc_eye(a, screen, eye, model, loo=False, start_m=C), 3, warns,
                        one_step=lambda: _loo_one_step(sol.jac, sol.fun, slice(0, 3)))
    return fit


#: :func:`fit_gc_eye_nc` skips its fit where nc's 95 % half-width, predicted at the gc-eye
#: solution, exceeds this many times :data:`NC_MAX_CI_HALF_WIDTH_M` (the fit would be refused; the
#: margin covers the linearisation's error between that start and the fit's own solution).
NC_PRECHECK_FACTOR = 2.0


def _refuse_unconstrained_nc(resid, x0, n: int, why: str) -> None:
    """Refuse, before any fit, alignments that leave nc unconstrained by far: the Gauss-Newton
    half-width of nc at ``x0`` (the gc-eye centre, the model's nc) from a central-difference
    Jacobian (8 residual evaluations; the bounded fit takes tens, and is then refused anyway)."""
    try:
        r0 = resid(x0)
        steps = np.diag(np.full(4, 1e-6))  # metres: 1 um in C and nc, far above rounding, far below the geometry
        J = np.column_stack([(resid(x0 + h) - resid(x0 - h)) / 2e-6 for h in steps])
    except DegenerateError:
        return  # the fit itself says what is wrong
    cov = _scaled_inverse(J, r0)
    half = math.inf if cov is None else 1.96 * math.sqrt(max(cov[3, 3], 0.0))
    if half > NC_PRECHECK_FACTOR * NC_MAX_CI_HALF_WIDTH_M:
        raise DegenerateError(
            f"these alignments cannot constrain nc (95 % half-width {half * 1e3:.3g} mm at the gc-eye solution, "
            f"more than {NC_MAX_CI_HALF_WIDTH_M * 1e3:g} mm): " + why)


def fit_gc_eye_nc(al: Alignments, screen: VirtualScreen, eye: str, model: EyeModel | None = None, *,
                  loo: bool = True, refuse: bool = True, start_m=None) -> SpaamFit:
    """C and the user's own nc, nc kept within :data:`NC_BOUNDS_M` (0.1 to 20 mm) during the fit.

    Refuses (DegenerateError) when nc runs to a bound of that range, or when its 95 % interval is
    wider than +-2 mm or reaches below 0: the alignments cannot constrain nc (e.g. classic fixating
    SPAAM, where every ray passes near the centre of rotation whatever nc is)."""
    model = model or EyeModel()
    warns = []
    n_given = len(al)
    al = _unique(al, warns)
    warns += geometry_warnings(al, "gc-eye-nc", n_given=n_given)
    if len(al) < MIN_ALIGNMENTS["gc-eye-nc"]:
        raise DegenerateError(f"the gc-eye-nc model needs at least 4 alignments, got {len(al)}")
    start = fit_gc_eye(al, screen, eye, model, loo=False).eye_position_m if start_m is None else start_m
    lo, hi = NC_BOUNDS_M
    x0 = np.r_[start, min(max(model.nc_m, 1.01 * lo), 0.99 * hi)]

    def resid(x):
        return (_gc_predict(x[:3], al, screen, replace(model, nc_m=float(x[3])), eye) - al.q_px).ravel()

    why = ("with the gaze on each aligned point every ray passes near the centre of rotation whatever nc is; add "
           "alignments made while fixating another point (columns fx_m, fy_m, fz_m)") if not al.gaze_held else (
           "the gaze-held alignments move the no-parallax point too little against the pixel noise; hold the gaze "
           "farther off (20 to 30 deg) or add alignments")
    if refuse:
        _refuse_unconstrained_nc(resid, x0, len(al), why)
    try:
        sol = least_squares(resid, x0, method="trf", bounds=([-np.inf] * 3 + [lo], [np.inf] * 3 + [hi]),
                            x_scale=np.full(4, 1e-3), xtol=1e-12, ftol=1e-12, gtol=1e-12)
    except DegenerateError as exc:
        raise DegenerateError(f"these alignments cannot constrain nc: the fit left the plausible geometry ({exc}); "
                              + why) from None
    cov = _covariance(sol, 2 * len(al))
    nc = float(sol.x[3])
    nc_sd = math.inf if cov is None else math.sqrt(max(cov[3, 3], 0.0))
    half = 1.96 * nc_sd
    at_bound = nc <= lo * 1.001 or nc >= hi * 0.999
    if refuse and at_bound:
        raise DegenerateError(
            f"these alignments cannot constrain nc: the fit ran to the {'upper' if nc > lo * 2 else 'lower'} bound of "
            f"its range ({nc * 1e3:.3g} mm; nc is kept within {lo * 1e3:g} to {hi * 1e3:g} mm); " + why)
    if refuse and (not math.isfinite(half) or half > NC_MAX_CI_HALF_WIDTH_M or nc - half <= 0):
        raise DegenerateError(
            f"these alignments cannot constrain nc (estimate {nc * 1e3:.3g} mm, 95 % half-width {half * 1e3:.3g} mm, "
            f"more than {NC_MAX_CI_HALF_WIDTH_M * 1e3:g} mm): " + why)
    C = sol.x[:3]
    m = replace(model, nc_m=nc)
    res = sol.fun.reshape(-1, 2)
    P = screen.projection_3x4(C + m.offset_straight_m(eye))
    _require_in_front(P, al.X_m)
    sd = None if cov is None else np.sqrt(np.diag(cov)[:3])
    fit = SpaamFit("gc-eye-nc", P, C, float(np.sqrt(np.mean(np.sum(res * res, 1)))),
                   float(np.linalg.cond(sol.jac.T @ sol.jac)), len(al), eye_position_sd_m=sd, nc_m=nc,
                   nc_ci_m=(nc - half, nc + half), warnings=tuple(warns), n_params=4, residuals_px=res,
                   eye_model=model, eye=eye, screen=screen, n_given=n_given, eye_position_sd_linear_m=sd)
    if loo:
        fit = _with_loo(fit, al, lambda a: fit_gc_eye_nc(a, screen, eye, model, loo=False, refuse=False, start_m=C),
                        4, warns, one_step=lambda: _loo_one_step(sol.jac, sol.fun, slice(0, 3)))
    return fit


def screen_from_projection(P, *, width_px: int, height_px: int, distance_m: float) -> VirtualScreen:
    """The virtual screen a 3x4 projection implies (e.g. the full DLT of a reference session, for the
    eye models when the display was never measured): its image plane ``distance_m`` along the
    optical axis, square pixels of pitch ``distance_m / sqrt(fx fy)``, the principal point at the
    foot of the centre's perpendicular, skew dropped. A projection cannot tell how far its image
    plane is: the eye models' parallax depends on ``distance_m`` (weakly, when it exceeds the
    points' depths). Needs pixel rows counting downwards (fy > 0)."""
    K, R, C = decompose_projection(P)
    if K[1, 1] < 0:
        raise DegenerateError("its pixel rows count upwards (fy < 0): flip them to OpenCV's rows-down (--rows-up)")
    if not (distance_m > 0 and math.isfinite(distance_m)):
        raise ArcalValueError(f"the screen distance must be positive and finite, got {distance_m!r}")
    pitch = distance_m / math.sqrt(K[0, 0] * K[1, 1])
    Rs = R.T  # columns: camera x, y, z = screen x (columns), y (rows), z (away from the viewer)
    foot = C + distance_m * Rs[:, 2]
    centre_px = np.array([(width_px - 1) / 2, (height_px - 1) / 2])
    centre = foot + (centre_px[0] - K[0, 2]) * pitch * Rs[:, 0] + (centre_px[1] - K[1, 2]) * pitch * Rs[:, 1]
    return VirtualScreen(centre, Rs, width_px, height_px, pitch)


def rotation_center_estimate(fit: SpaamFit, model: EyeModel, eye: str) -> np.ndarray:
    """The centre of rotation C a fit implies, (3,) metres.

    The gaze-contingent models fit C itself. The full and eye models find the centre of projection
    of the alignment rays; in fixating SPAAM each ray leaves its N(theta) along the visual axis, so
    every ray passes C at about the lateral part of ``N - C = R(-alpha)(0, 0, -nc)`` (0.63 mm
    temporal, 0.38 mm up for the average eye): the rays meet near ``C + (n0x, n0y, 0)``. Through the
    eye model, ``C = E - (n0x, n0y, 0)``; the IPD then follows from ``N(0) = C + n0``. (Without this
    the IPD comes out about ``2 nc sin(alpha)`` = 1.3 mm too wide: DESIGN.md.)
    """
    if spaam_model(fit.model).gaze_contingent:
        return np.array(fit.eye_position_m)
    n0 = model.offset_straight_m(eye)
    return fit.eye_position_m - np.array([n0[0], n0[1], 0.0])


def ipd_from_fits(fits: dict, model: EyeModel) -> float:
    """No-parallax separation at straight-ahead gaze (metres) of two eyes' fits, through the eye model."""
    n0 = [rotation_center_estimate(fits[e], model, e) + model.offset_straight_m(e) for e in ("left", "right")]
    return float(np.linalg.norm(n0[1] - n0[0]))


def fit_model(name: str, al: Alignments, *, screen: VirtualScreen | None = None, eye: str = "left",
              model: EyeModel | None = None, loo: bool = True) -> SpaamFit:
    spec = spaam_model(name)
    if spec.needs_display and screen is None:
        raise ArcalValueError(f"the {name} model needs the display (--display: a display.json or a reference session)")
    return spec.fit(al, screen, eye, model, loo)


def fit_auto(al: Alignments, *, screen: VirtualScreen | None = None, eye: str = "left",
             model: EyeModel | None = None):
    """Fit every model the data allow; choose the lowest leave-one-out RMS by unique alignment
    (more parameters must lower it by more than 2 %). Returns ``(chosen, all_fits, reasons)``:
    ``reasons`` has one line per model (chosen, compared, or why not compared) and under
    ``"compared"`` one sentence naming the models that were compared and on what."""
    names = model_names(display=screen is not None)
    fits, reasons = {}, {}
    if screen is None:
        for nm in model_names(needs_display=True):
            reasons[nm] = "not compared: needs the display (--display: a display.json or a reference session)"
    for nm in names:
        try:
            if nm == "gc-eye-nc" and "gc-eye" in fits:  # from the gc-eye fit's centre, as it would start anyway
                fits[nm] = fit_gc_eye_nc(al, screen, eye, model, start_m=fits["gc-eye"].eye_position_m)
            else:
                fits[nm] = fit_model(nm, al, screen=screen, eye=eye, model=model)
        except DegenerateError as exc:
            reasons[nm] = f"not compared: cannot be fitted: {exc}"
    scored = {k: f for k, f in fits.items() if f.loo_rms_px is not None and math.isfinite(f.loo_rms_px)}
    if not scored:
        if not fits:
            failed = "; ".join(f"{k}: {v.removeprefix('not compared: cannot be fitted: ')}" for k, v in reasons.items()
                               if "needs the display" not in v)
            raise DegenerateError("no SPAAM model can be fitted to these alignments: " + failed
                                  + (f"; {', '.join(model_names(needs_display=True))} need the display (--display)"
                                     if screen is None else ""))
        best = min(fits, key=lambda k: (fits[k].rms_px, fits[k].n_params))
        reasons[best] = "chosen by training RMS only (too few unique alignments for leave-one-out): not a comparison"
        for k in fits:
            if k != best:
                reasons[k] = f"training RMS {fits[k].rms_px:.3f} px ({fits[k].n_params} parameters)"
        reasons["compared"] = (f"no leave-one-out comparison was possible; {', '.join(fits)} fitted, {best} has the "
                               "lowest training RMS")
        return fits[best], fits, reasons
    # prefer fewer parameters unless more parameters lower the LOO error by more than 2 %
    order = sorted(scored, key=lambda k: scored[k].n_params)
    best = order[0]
    for k in order[1:]:
        same = scored[k].n_params == scored[best].n_params
        if scored[k].loo_rms_px < (1.0 if same else 0.98) * scored[best].loo_rms_px:
            best = k
    for k, f in fits.items():
        if k not in scored:
            reasons[k] = "not compared: no leave-one-out estimate (" + "; ".join(
                w for w in f.warnings if "leave-one-out" in w) + ")"
        elif k == best:
            reasons[k] = (f"chosen: leave-one-out RMS {f.loo_rms_px:.3f} px with {f.n_params} parameters (more "
                          f"parameters must lower it by more than 2 %; {_LOO_WORDS[f.loo_method]})")
        else:
            reasons[k] = f"leave-one-out RMS {f.loo_rms_px:.3f} px ({f.n_params} parameters; {_LOO_WORDS[f.loo_method]})"
    listing = ", ".join(f"{k} {scored[k].loo_rms_px:.3f} px" for k in order)
    left_out = [k for k in MODELS if k not in scored]
    n_unique = next(iter(scored.values())).n
    reasons["compared"] = (f"compared {len(scored)} model{'s' if len(scored) > 1 else ''} by leave-one-out RMS over "
                           f"{n_unique} unique alignments: {listing}; chose {best}"
                           + (f"; not compared: {', '.join(left_out)}" if left_out else ""))
    return fits[best], fits, reasons


def geometry_warnings(al: Alignments, model: str, *, n_given: int | None = None):
    """Warnings for weak geometry; raises for geometry no model of that kind can use. ``n_given``:
    the count before duplicates were merged (named in the refusal)."""
    n = len(al)
    out = []
    need = MIN_ALIGNMENTS[model]
    given = f" unique ({n_given} given; the others repeat their points)" if n_given and n_given > n else ""
    if model == "full" and n == 6:
        raise DegenerateError(f"exactly 6 alignments{given}: the full model is barely determined (1 degree of freedom: "
                              "its residuals and its uncertainty say nothing); align at least 7, 20 is usual")
    if n < need:
        raise DegenerateError(f"the {model} model needs at least {need} alignments, got {n}{given}")
    if n < 6:
        out.append(f"only {n} alignments (fewer than 6): the result rests on very little data")
    elif n < 10 and model == "full":
        out.append(f"only {n} alignments for the full model's 11 parameters: its uncertainty rests on {2 * n - 11} "
                   "degrees of freedom")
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
