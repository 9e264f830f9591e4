"""Pinhole projection, written once: 3x4 matrices ``K [R | t]``, pixels and rays, plane homographies.

Every function broadcasts over leading axes. Pixels follow OpenCV / mrcal (x right, y down, integer
coordinates at pixel centres); camera axes are OpenCV's (x right, y down, z forward). A camera's
orientation is given as ``R_head_cam``: its axes as columns in the headset (or world) frame, so a
headset point X has camera coordinates ``R_head_cam^T (X - position)``. Frames:
:mod:`arcal.conventions`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from arcal.errors import ArcalValueError, DegenerateError

__all__ = [
    "homogeneous",
    "project",
    "krt",
    "depth",
    "decompose_projection_3x4",
    "ROWS_CONVENTIONS",
    "rays_from_pixels",
    "PinholeCamera",
    "plane_to_pixels_homography",
    "apply_homography",
]


def homogeneous(X) -> np.ndarray:
    """Append a 1 to the last axis: (..., n) -> (..., n + 1)."""
    X = np.asarray(X, float)
    return np.concatenate([X, np.ones(X.shape[:-1] + (1,))], axis=-1)


def project(P, X) -> np.ndarray:
    """Pixels of headset points ``X`` (..., 3) under 3x4 projections ``P`` (..., 3, 4) -> (..., 2).

    ``P`` and ``X`` broadcast (one matrix for many points, or one matrix per point). A point on
    the camera's principal plane (third coordinate 0) gives inf or nan; callers that can meet one
    check :func:`depth` first.
    """
    P = np.asarray(P, float)
    X = np.asarray(X, float)
    h = np.einsum("...ij,...j->...i", P[..., :, :3], X) + P[..., :, 3]
    return h[..., :2] / h[..., 2:3]


def depth(P, X) -> np.ndarray:
    """Third homogeneous coordinate of ``X`` (..., 3) under ``P`` (..., 3, 4): positive in front
    of the camera when ``P`` is normalised with ``det(P[:, :3]) > 0``."""
    P = np.asarray(P, float)
    X = np.asarray(X, float)
    return np.einsum("...j,...j->...", P[..., 2, :3], X) + P[..., 2, 3]


def krt(K, R_cam_head, t_m) -> np.ndarray:
    """``K [R | t]`` (..., 3, 4) from intrinsics K (..., 3, 3), the rotation head -> camera
    (..., 3, 3) and the translation t = -R C (..., 3)."""
    K = np.asarray(K, float)
    Rt = np.concatenate([np.asarray(R_cam_head, float), np.asarray(t_m, float)[..., None]], axis=-1)
    return K @ Rt


#: what :func:`decompose_projection_3x4` may be told about a 3x4's pixel rows
ROWS_CONVENTIONS = ("down", "up", "from-depth")


def decompose_projection_3x4(P, *, rows: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``P ~ K R [I | -C]`` for a 3x4 ``P``: returns ``K`` (3, 3, upper triangular, ``K[2, 2] = 1``),
    ``R`` (3, 3, a proper rotation, det +1: rows the camera's x, y, z axes in the headset frame, z
    the view direction) and ``C`` (3,), the centre of projection.

    A 3x4 is known up to scale and sign, and its pixel rows may count down (OpenCV) or up; ``R``
    and ``K``'s signs follow from one of the two, which ``rows`` states (the precondition):

    ``"down"``
        the pixel rows count downwards: ``fx, fy > 0``, the overall sign of ``P`` is free (a DLT's
        is). A ``P`` whose rows really count upwards then comes out looking backwards (``R[2]`` is
        minus the true view direction), which a caller that knows where the view points can refuse.
    ``"up"``
        the pixel rows count upwards: ``fx > 0``, ``fy < 0``, the overall sign of ``P`` is free.
    ``"from-depth"``
        the overall sign of ``P`` is meaningful: points in front have positive depth ``P[2] . X~``
        (:func:`depth`), as a DLT normalised so gives. ``fx > 0``, ``R[2]`` points towards positive
        depth, and the sign of ``fy`` tells how the rows count: positive down, negative up.

    For a rows-down ``P`` of positive depth all three agree (``"down"`` and ``"from-depth"``
    exactly), and ``"up"`` on the same ``P`` with its rows flipped gives the same ``R`` and ``C``.
    Raises :class:`~arcal.errors.ArcalValueError` for anything but a finite 3x4 and
    :class:`~arcal.errors.DegenerateError` for a singular left 3x3 (centre at infinity).
    """
    if rows not in ROWS_CONVENTIONS:
        raise ArcalValueError(f"rows must be one of {', '.join(ROWS_CONVENTIONS)}, got {rows!r}")
    P = np.asarray(P, float)
    if P.shape != (3, 4) or not np.all(np.isfinite(P)):
        raise ArcalValueError("P must be a finite 3x4 matrix")
    M = P[:, :3]
    scale = np.linalg.norm(M)
    if scale == 0 or abs(np.linalg.det(M)) < 1e-14 * scale ** 3:
        raise DegenerateError("P is singular: its centre of projection is at infinity")
    # RQ through numpy's QR of the row-reversed transpose: M = K R, K upper triangular
    F = np.eye(3)[::-1]
    Q, U = np.linalg.qr((F @ M).T)
    K, R = F @ U.T @ F, F @ Q.T
    D = np.diag(np.sign(np.diag(K)))  # positive diagonal; M = K R still holds exactly
    K, R = K @ D, D @ R
    S = np.diag([1.0, -1.0, 1.0])
    if rows == "up":
        K, R = K @ S, S @ R
    if np.linalg.det(R) < 0:
        if rows == "from-depth":  # keep P's sign: the row axis flips instead (fy < 0)
            K, R = K @ S, S @ R
        else:  # P's overall sign was negative: -P = K (-R) [I | -C]
            R = -R
    C = -np.linalg.solve(M, P[:, 3])
    return K / K[2, 2], R, C


def rays_from_pixels(K, R_head_cam, q_px) -> np.ndarray:
    """Unit ray directions (headset frame) through pixels ``q_px`` (..., 2) of a camera with
    intrinsics ``K`` (3, 3, upper triangular, skew allowed) and axes ``R_head_cam`` (3, 3)."""
    K = np.asarray(K, float)
    q = np.asarray(q_px, float)
    y = (q[..., 1] - K[1, 2]) / K[1, 1]
    x = (q[..., 0] - K[0, 2] - K[0, 1] * y) / K[0, 0]
    R = np.asarray(R_head_cam, float)
    d = x[..., None] * R[..., :, 0] + y[..., None] * R[..., :, 1] + R[..., :, 2]
    return d / np.sqrt((d * d).sum(-1))[..., None]


@dataclass(frozen=True)
class PinholeCamera:
    """A pinhole camera: position (metres), axes ``R_head_cam`` (columns, OpenCV axes), K, size.

    The scorer's eye cameras and the station camera's ideal model are of this kind; where a camera
    has lens distortion its model is mrcal's (``calibration.camera``).
    """

    position_m: np.ndarray
    R_head_cam: np.ndarray
    K: np.ndarray
    size_px: tuple[int, int]

    def __post_init__(self):
        K = np.asarray(self.K, float).reshape(3, 3)
        R = np.asarray(self.R_head_cam, float).reshape(3, 3)
        c = np.asarray(self.position_m, float).reshape(3)
        if not (np.all(np.isfinite(K)) and np.all(np.isfinite(R)) and np.all(np.isfinite(c))):
            raise ArcalValueError("camera position, orientation and intrinsics must be finite")
        if not (K[0, 0] > 0 and K[1, 1] > 0):
            raise ArcalValueError(f"camera focal lengths must be positive, got fx={K[0, 0]!r}, fy={K[1, 1]!r}")
        object.__setattr__(self, "K", K)
        object.__setattr__(self, "R_head_cam", R)
        object.__setattr__(self, "position_m", c)
        object.__setattr__(self, "size_px", (int(self.size_px[0]), int(self.size_px[1])))

    @property
    def P(self) -> np.ndarray:
        """The 3x4 projection ``K [R^T | -R^T c]``."""
        Rc = self.R_head_cam.T
        return krt(self.K, Rc, -Rc @ self.position_m)

    def project(self, X_m) -> np.ndarray:
        """Pixels (..., 2) of headset points (..., 3)."""
        return project(self.P, X_m)

    def directions(self, q_px) -> np.ndarray:
        """Unit rays (headset frame) through pixels (..., 2)."""
        return rays_from_pixels(self.K, self.R_head_cam, q_px)


def plane_to_pixels_homography(origin_m, axis_u_m, axis_v_m, camera: PinholeCamera) -> np.ndarray:
    """3x3 H mapping plane coordinates (u, v, 1) of the plane ``X = origin + u a_u + v a_v`` to
    ``camera``'s pixels. Exact for a pinhole: ``H = K R^T [a_u  a_v  origin - c]``."""
    M = np.column_stack([np.asarray(axis_u_m, float), np.asarray(axis_v_m, float),
                         np.asarray(origin_m, float) - camera.position_m])
    H = camera.K @ camera.R_head_cam.T @ M
    if abs(np.linalg.det(H)) < 1e-300:
        raise DegenerateError("the plane passes through the camera centre: no homography")
    return H


def apply_homography(H, q) -> np.ndarray:
    """(..., 2) points through the 3x3 homography H -> (..., 2)."""
    q = np.asarray(q, float)
    g = q @ np.asarray(H, float)[:, :2].T + np.asarray(H, float)[:, 2]
    return g[..., :2] / g[..., 2:3]
