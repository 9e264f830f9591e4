"""Virtual screens: the plane where a see-through display's image appears, with its pixel grid.

Rendering a point X for an assumed eye point E puts it at the pixel where the line E->X meets the
screen plane: a pinhole camera at E whose image plane is the screen. This module gives that camera
as a 3x4 pixel projection ``K [R | t]`` (OpenCV pixels, for SPAAM and scoring) and as OpenGL view
and off-axis projection matrices (Kooima 2008, for pyrender). Frames: :mod:`arcal.conventions`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from arcal.conventions import T_GL_CV
from arcal.errors import ArcalValueError, DegenerateError

__all__ = ["VirtualScreen", "Display", "pitch_from_diagonal_fov"]


def pitch_from_diagonal_fov(width_px: int, height_px: int, diagonal_fov_rad: float, distance_m: float) -> float:
    """Pixel pitch (metres, on the virtual image) of a centred screen with a diagonal field of view."""
    diag_m = 2.0 * distance_m * math.tan(diagonal_fov_rad / 2.0)
    return diag_m / math.hypot(width_px, height_px)


@dataclass(frozen=True)
class VirtualScreen:
    """One eye's virtual screen.

    Parameters
    ----------
    center_m : (3,) float, metres, headset frame
        Centre of the pixel grid (pixel ``((W - 1) / 2, (H - 1) / 2)``).
    R_head_screen : (3, 3) float
        Columns: the screen's x (increasing column), y (increasing row) and z (away from the viewer)
        axes in the headset frame. ``diag(1, -1, -1)`` for a screen facing the viewer.
    width_px, height_px : int
    pitch_m : float, metres
        Size of one pixel on the virtual image.
    optics : :class:`arcal.optics.ImageOptics` or None
        How the real image departs from this plane (distortion, field curvature, pupil swim); None:
        a perfect plane. The plane's pinhole (``projection_3x4``, ``gl_*``) ignores it; the
        ``seen_*`` methods include it.
    """

    center_m: np.ndarray
    R_head_screen: np.ndarray = field(default_factory=lambda: np.diag([1.0, -1.0, -1.0]))
    width_px: int = 1280
    height_px: int = 720
    pitch_m: float = 1e-3
    optics: object = None

    def __post_init__(self):
        c = np.asarray(self.center_m, float).reshape(3)
        R = np.asarray(self.R_head_screen, float).reshape(3, 3)
        if not (np.all(np.isfinite(c)) and np.all(np.isfinite(R))):
            raise ArcalValueError("screen centre and orientation must be finite")
        if np.abs(R.T @ R - np.eye(3)).max() > 1e-6 or np.linalg.det(R) < 0:
            raise ArcalValueError("R_head_screen must be a rotation matrix")
        if not (self.pitch_m > 0 and math.isfinite(self.pitch_m)):
            raise ArcalValueError(f"pitch_m must be positive, got {self.pitch_m!r}")
        if int(self.width_px) < 1 or int(self.height_px) < 1:
            raise ArcalValueError("screen resolution must be at least 1 x 1 px")
        object.__setattr__(self, "center_m", c)
        object.__setattr__(self, "R_head_screen", R)
        object.__setattr__(self, "width_px", int(self.width_px))
        object.__setattr__(self, "height_px", int(self.height_px))
        if self.optics is not None and self.optics.is_plane:
            object.__setattr__(self, "optics", None)

    # -- construction -------------------------------------------------------------------------
    @classmethod
    def facing(cls, center_m, *, width_px: int, height_px: int, pitch_m: float) -> "VirtualScreen":
        """A screen perpendicular to -z, facing the viewer, centred at ``center_m``."""
        return cls(np.asarray(center_m, float), np.diag([1.0, -1.0, -1.0]), width_px, height_px, pitch_m)

    # -- geometry -----------------------------------------------------------------------------
    @property
    def normal_m(self) -> np.ndarray:
        """Unit normal pointing away from the viewer (the screen's z axis), headset frame."""
        return self.R_head_screen[:, 2]

    @property
    def principal_px(self) -> np.ndarray:
        """Pixel coordinates of the screen centre, ``((W - 1) / 2, (H - 1) / 2)`` (OpenCV)."""
        return np.array([(self.width_px - 1) / 2.0, (self.height_px - 1) / 2.0])

    @property
    def size_m(self) -> np.ndarray:
        """Width and height of the pixel grid's outer edges, metres."""
        return np.array([self.width_px, self.height_px], float) * self.pitch_m

    def distance_from(self, point_m) -> np.ndarray:
        """Signed distance (metres) from ``point_m`` (..., 3) to the plane, positive in front."""
        return (self.center_m - np.asarray(point_m, float)) @ self.normal_m

    def pixel_to_point(self, q_px) -> np.ndarray:
        """Pixels (..., 2), OpenCV convention -> points on the screen (..., 3), headset frame."""
        d = (np.asarray(q_px, float) - self.principal_px) * self.pitch_m
        return self.center_m + d[..., :1] * self.R_head_screen[:, 0] + d[..., 1:2] * self.R_head_screen[:, 1]

    def point_to_pixel(self, p_m) -> np.ndarray:
        """Points on (or projected orthogonally onto) the screen (..., 3) -> pixels (..., 2)."""
        d = (np.asarray(p_m, float) - self.center_m) @ self.R_head_screen[:, :2]
        return d / self.pitch_m + self.principal_px

    def seen_point(self, q_px, eye_m) -> np.ndarray:
        """Where an eye at ``eye_m`` sees display pixel ``q_px`` (..., 3), headset frame: on the plane
        without optics, else the optics' ``V(q, E)`` (:mod:`arcal.optics`)."""
        if self.optics is None:
            return self.pixel_to_point(q_px)
        return self.optics.seen_point(self, q_px, eye_m)

    def seen_pixel(self, eye_m, point_m, *, unconverged: str = "raise") -> np.ndarray:
        """The display pixel (..., 2) an eye at ``eye_m`` sees in the direction of ``point_m``: the
        plane's intersection without optics, else its inverse through them (``unconverged``: as
        :meth:`arcal.optics.ImageOptics.seen_pixel`)."""
        if self.optics is None:
            return self.point_to_pixel(self.intersect(eye_m, point_m))
        return self.optics.seen_pixel(self, eye_m, point_m, unconverged=unconverged)

    def without_optics(self) -> "VirtualScreen":
        """The plane alone."""
        return VirtualScreen(self.center_m, self.R_head_screen, self.width_px, self.height_px, self.pitch_m)

    def intersect(self, eye_m, point_m) -> np.ndarray:
        """Where the line from ``eye_m`` through ``point_m`` meets the plane: (..., 3) metres.

        Raises :class:`DegenerateError` for a line parallel to the plane.
        """
        E = np.asarray(eye_m, float)
        X = np.asarray(point_m, float)
        w = X - E
        den = w @ self.normal_m
        if np.any(np.abs(den) < 1e-15):
            raise DegenerateError("a ray runs parallel to the screen plane")
        t = ((self.center_m - E) @ self.normal_m) / den
        return E + t[..., None] * w

    # -- the pinhole camera at an eye point (every method broadcasts over eye points (..., 3)) --
    def _eye_frame(self, eye_m):
        """Per eye point: distance to the plane and the foot of the perpendicular (pixels)."""
        E = np.asarray(eye_m, float)
        if E.shape[-1:] != (3,):
            raise ArcalValueError(f"eye points must have shape (..., 3), got {E.shape}")
        w = self.center_m - E
        dist = w @ self.R_head_screen[:, 2]
        if np.any(~(dist > 0)):
            bad = float(np.min(np.where(np.isnan(dist), -np.inf, dist)))
            raise DegenerateError(f"eye point is not in front of the screen (distance {bad:.6g} m)")
        foot = self.principal_px - (w @ self.R_head_screen[:, :2]) / self.pitch_m
        return E, dist, foot

    def intrinsics(self, eye_m) -> np.ndarray:
        """K (..., 3, 3) of the pinhole at ``eye_m`` (..., 3) whose image plane is this screen (pixels).

        Focal length = distance(E, plane) / pitch; principal point = the foot of the
        perpendicular from E, in pixels.
        """
        _, dist, foot = self._eye_frame(eye_m)
        K = np.zeros(dist.shape + (3, 3))
        K[..., 0, 0] = K[..., 1, 1] = dist / self.pitch_m
        K[..., 0, 2], K[..., 1, 2] = foot[..., 0], foot[..., 1]
        K[..., 2, 2] = 1.0
        return K

    def projection_3x4(self, eye_m) -> np.ndarray:
        """``K [R | t]`` (..., 3, 4): headset points (homogeneous) -> pixels (OpenCV), for eye points
        E (..., 3). ``R = R_head_screen^T`` (camera axes = screen axes), ``t = -R E``."""
        from arcal.projection import krt

        E, _, _ = self._eye_frame(eye_m)
        R = self.R_head_screen.T
        return krt(self.intrinsics(E), np.broadcast_to(R, E.shape[:-1] + (3, 3)), -E @ R.T)

    def gl_view(self, eye_m, *, out=None) -> np.ndarray:
        """OpenGL view matrices (..., 4, 4): headset -> GL eye space (x right, y up, looking down -z).

        The camera sits at E with the screen's orientation (off-axis, not turned with the gaze):
        its axes are the screen's OpenCV axes through :data:`arcal.conventions.T_GL_CV`. Its
        inverse is the camera pose pyrender takes. ``out``: an array of that shape (any float
        dtype) to fill instead of a new float64 one.
        """
        E = np.asarray(eye_m, float)
        M = self.R_head_screen @ T_GL_CV  # columns: right, up, towards the viewer
        V = np.empty(E.shape[:-1] + (4, 4)) if out is None else out
        V[..., :3, :3] = M.T
        V[..., :3, 3] = -E @ M
        V[..., 3, :3] = 0.0
        V[..., 3, 3] = 1.0
        return V

    def gl_projection(self, eye_m, *, znear_m: float = 0.05, zfar_m: float = 100.0, out=None) -> np.ndarray:
        """Kooima's off-axis projections (..., 4, 4) for eye points E (..., 3) onto this screen.

        NDC x = -1 and +1 fall on the left and right outer pixel edges (pixel columns -0.5 and
        W - 0.5); NDC y = +1 on the top edge (row -0.5). The last two rows are glFrustum's, so
        depth decodes with ``znear_m``, ``zfar_m``. With the frustum's extents measured from the
        foot of the perpendicular (half sizes hw, hh in metres, foot offset (fx, fy) from the
        screen centre, y down), ``P00 = d / hw``, ``P11 = d / hh``, ``P02 = -fx / hw``,
        ``P12 = fy / hh``. ``out``: an array of that shape (any float dtype) to fill.
        """
        if not (0 < znear_m < zfar_m):
            raise ArcalValueError("need 0 < znear < zfar")
        _, dist, foot = self._eye_frame(eye_m)
        hw, hh = self.width_px * self.pitch_m / 2.0, self.height_px * self.pitch_m / 2.0
        off = (foot - self.principal_px) * self.pitch_m  # foot of the perpendicular from the centre, m
        n, f = znear_m, zfar_m
        if out is None:
            P = np.zeros(dist.shape + (4, 4))
        else:
            P = out
            P[...] = 0.0
        P[..., 0, 0] = dist / hw
        P[..., 1, 1] = dist / hh
        P[..., 0, 2] = -off[..., 0] / hw
        P[..., 1, 2] = off[..., 1] / hh
        P[..., 2, 2] = -(f + n) / (f - n)
        P[..., 2, 3] = -2 * f * n / (f - n)
        P[..., 3, 2] = -1.0
        return P

    def perturbed(self, dp) -> "VirtualScreen":
        """The screen moved by a parameter step ``dp`` (7,): centre (3, m), a rotation vector applied
        before ``R_head_screen`` (3, rad), log pitch (1): the parametrisation of the display
        measurement's covariance (``calibration.display``)."""
        from scipy.spatial.transform import Rotation

        dp = np.asarray(dp, float).reshape(7)
        R = Rotation.from_rotvec(dp[3:6]).as_matrix() @ self.R_head_screen
        return VirtualScreen(self.center_m + dp[:3], R, self.width_px, self.height_px, self.pitch_m * math.exp(dp[6]),
                             self.optics)

    def ndc_to_pixel(self, ndc_xy) -> np.ndarray:
        """GL normalised device coordinates (..., 2) -> OpenCV pixels (..., 2)."""
        ndc = np.asarray(ndc_xy, float)
        u = (ndc[..., 0] + 1.0) / 2.0 * self.width_px - 0.5
        v = (1.0 - ndc[..., 1]) / 2.0 * self.height_px - 0.5
        return np.stack([u, v], -1)


@dataclass(frozen=True)
class Display:
    """A binocular see-through display: one virtual screen per eye (index 0 left, 1 right)."""

    left: VirtualScreen
    right: VirtualScreen

    def screen(self, eye: str) -> VirtualScreen:
        if eye == "left":
            return self.left
        if eye == "right":
            return self.right
        raise ArcalValueError(f"eye must be 'left' or 'right', got {eye!r}")

    @property
    def screens(self) -> tuple[VirtualScreen, VirtualScreen]:
        return (self.left, self.right)

    @classmethod
    def symmetric(
        cls,
        *,
        distance_m: float,
        separation_m: float,
        width_px: int,
        height_px: int,
        diagonal_fov_rad: float,
    ) -> "Display":
        """Two screens facing the viewer at ``z = -distance_m``, centred at ``x = +-separation/2``."""
        if not (distance_m > 0 and math.isfinite(distance_m)):
            raise ArcalValueError(f"display distance must be positive and finite, got {distance_m!r}")
        pitch = pitch_from_diagonal_fov(width_px, height_px, diagonal_fov_rad, distance_m)
        mk = lambda sx: VirtualScreen.facing(  # noqa: E731
            (sx * separation_m / 2.0, 0.0, -distance_m), width_px=width_px, height_px=height_px, pitch_m=pitch
        )
        return cls(mk(-1.0), mk(1.0))

    @property
    def center_separation_m(self) -> float:
        """Distance between the two screens' centres, metres."""
        return float(np.linalg.norm(self.right.center_m - self.left.center_m))
