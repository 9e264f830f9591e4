"""The stereo viewer: two model eyes, and the eye points each rendering mode renders from.

Modes (DESIGN.md "Rendering modes"; paper Sec. 5-6):

``rotation-center``
    the centres of rotation C (what a conventional SDK assumes, at the device's IPD).
``static``
    the no-parallax points at straight-ahead gaze, N(0).
``fine-tuned``
    ``static`` with the horizontal separation tuned so that a straight-ahead target at the
    calibration distance (default 2 m) is rendered exactly for the true eyes fixating it.
``gaze-contingent``
    N(theta) of the current fixation (visual axis, Eq. 2).
``optical-axis``
    gaze-contingent with the optical-axis eye (Konrad et al. 2020): N on the line C -> P.

Arrays of both eyes put the eye on axis -2: ``(..., 2, 3)``, index 0 left, 1 right.
Frames and units: :mod:`arcal.conventions`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from arcal.conventions import DEFAULT_IPD_M, EYES
from arcal.display import Display
from arcal.errors import ArcalValueError
from arcal.eye import EyeModel, no_parallax_point, rotation_center_for_ipd, solve_gaze

__all__ = ["MODES", "StereoViewer", "DEFAULT_CALIBRATION_DISTANCE_M"]

MODES = ("rotation-center", "static", "fine-tuned", "gaze-contingent", "optical-axis")
#: The paper's fine-tuning distance (Sec. 6): 2 m.
DEFAULT_CALIBRATION_DISTANCE_M = 2.0


@dataclass(frozen=True)
class StereoViewer:
    """Two eyes: their centres of rotation (headset frame, metres) and eye models.

    Build one from an IPD with :meth:`from_ipd`, or from measured centres (SPAAM) directly.
    """

    centers_m: np.ndarray  # (2, 3): left, right
    models: tuple[EyeModel, EyeModel] = field(default=(EyeModel(), EyeModel()))

    def __post_init__(self):
        c = np.asarray(self.centers_m, float).reshape(2, 3)
        if not np.all(np.isfinite(c)):
            raise ArcalValueError("centres of rotation must be finite")
        object.__setattr__(self, "centers_m", c)
        object.__setattr__(self, "models", tuple(self.models))

    @classmethod
    def from_ipd(cls, ipd_m: float = DEFAULT_IPD_M, model: EyeModel | None = None, *, right: EyeModel | None = None):
        """Eyes whose no-parallax points sit at ``(+-ipd/2, 0, 0)`` at straight-ahead gaze.

        ``model`` is the left eye's (and the right's unless ``right`` is given).
        """
        if not (math.isfinite(ipd_m) and ipd_m > 0):
            raise ArcalValueError(f"IPD must be positive, got {ipd_m!r} m")
        left = model or EyeModel()
        right = right or left
        centers = np.stack([rotation_center_for_ipd(ipd_m, e, m) for e, m in zip(EYES, (left, right))])
        return cls(centers, (left, right))

    def with_gaze_axis(self, gaze_axis: str) -> "StereoViewer":
        """The same IPD (N separation at straight-ahead gaze) with another gaze-vector model."""
        models = tuple(replace(m, gaze_axis=gaze_axis) for m in self.models)
        n0 = self.static_points_m()
        centers = np.stack([n0[i] - models[i].offset_straight_m(e) for i, e in enumerate(EYES)])
        return StereoViewer(centers, models)

    # -- eye points -----------------------------------------------------------------------------
    def static_points_m(self) -> np.ndarray:
        """N at straight-ahead gaze, (2, 3) metres."""
        return np.stack([self.centers_m[i] + m.offset_straight_m(e) for i, (e, m) in enumerate(zip(EYES, self.models))])

    @property
    def ipd_m(self) -> float:
        """Separation of the no-parallax points at straight-ahead gaze (the conventions' IPD)."""
        n0 = self.static_points_m()
        return float(np.linalg.norm(n0[1] - n0[0]))

    def gaze(self, fixation_m):
        """Gaze of both eyes fixating ``fixation_m`` (..., 3).

        Returns ``gaze_rad`` (..., 2, 2) as ``[theta_h, theta_v]`` per eye and the no-parallax
        points (..., 2, 3).
        """
        P = np.asarray(fixation_m, float)
        angles, points = [], []
        for i, e in enumerate(EYES):
            th, tv, N = solve_gaze(self.centers_m[i], P, self.models[i], e)
            angles.append(np.stack([th, tv], -1))
            points.append(N)
        return np.stack(angles, -2), np.stack(points, -2)

    def no_parallax_points_for_gaze_m(self, gaze_rad) -> np.ndarray:
        """Eq. 2 for given gaze angles (..., 2, 2) ``[theta_h, theta_v]`` per eye -> (..., 2, 3).

        For an eye tracker's (noisy, late) gaze rather than the exact fixation.
        """
        g = np.asarray(gaze_rad, float)
        return np.stack(
            [
                no_parallax_point(self.centers_m[i], g[..., i, 0], g[..., i, 1], self.models[i], e)
                for i, e in enumerate(EYES)
            ],
            -2,
        )

    def no_parallax_points_m(self, fixation_m) -> np.ndarray:
        """N(theta) of both eyes fixating ``fixation_m`` (..., 3) -> (..., 2, 3)."""
        return self.gaze(fixation_m)[1]

    def eye_points_m(
        self,
        mode: str,
        fixation_m=None,
        *,
        screen_distance_m: float | None = None,
        calibration_distance_m: float = DEFAULT_CALIBRATION_DISTANCE_M,
        display: Display | None = None,
    ) -> np.ndarray:
        """The eye points ``mode`` renders from, (..., 2, 3) metres.

        ``fixation_m`` (..., 3) is needed by the gaze-contingent modes. ``fine-tuned`` needs the
        screen: ``display`` or a ``screen_distance_m`` (plane ``z = -d``; ``inf`` allowed).
        """
        if mode not in MODES:
            raise ArcalValueError(f"unknown rendering mode {mode!r}; choose from {', '.join(MODES)}")
        if mode == "rotation-center":
            pts = self.centers_m
        elif mode == "static":
            pts = self.static_points_m()
        elif mode == "fine-tuned":
            sep = self.fine_tuned_separation_m(
                screen_distance_m=screen_distance_m, display=display, calibration_distance_m=calibration_distance_m
            )
            pts = self.static_points_m().copy()
            mid = pts[:, 0].mean()
            pts[0, 0], pts[1, 0] = mid - sep / 2.0, mid + sep / 2.0
        else:
            if fixation_m is None:
                raise ArcalValueError(f"mode {mode!r} needs a fixation point")
            axis = "visual" if mode == "gaze-contingent" else "optical"
            viewer = self if all(m.gaze_axis == axis for m in self.models) else self.with_gaze_axis(axis)
            return viewer.no_parallax_points_m(fixation_m)
        if fixation_m is not None:
            shape = np.shape(fixation_m)[:-1]
            pts = np.broadcast_to(pts, shape + (2, 3))
        return np.array(pts)

    def fine_tuned_separation_m(
        self,
        *,
        screen_distance_m: float | None = None,
        display: Display | None = None,
        calibration_distance_m: float = DEFAULT_CALIBRATION_DISTANCE_M,
    ) -> float:
        """Horizontal separation of the static eye points that renders a straight-ahead target at
        the calibration distance exactly, for the true eyes fixating it.

        Closed form: each eye's true screen point S (where the ray from its true N(theta) to the
        target P meets the screen) must lie on the rendered ray from the tuned eye point through P;
        extending S -> P back to the static eye point's depth gives that point's x. Where the screen
        passes through P (d equal to the calibration distance) every separation is exact, and the
        static separation is kept.
        """
        if not (calibration_distance_m > 0 and math.isfinite(calibration_distance_m)):
            raise ArcalValueError("calibration distance must be positive and finite")
        P = np.array([0.0, 0.0, -calibration_distance_m])
        static = self.static_points_m()
        _, N = self.gaze(P)
        xs = []
        for i, e in enumerate(EYES):
            if display is not None:
                S = display.screen(e).intersect(N[i], P)
                direction = P - S
            else:
                if screen_distance_m is None:
                    raise ArcalValueError("fine-tuned mode needs the screen distance or the display")
                if math.isinf(screen_distance_m):
                    direction = P - N[i]  # screen at infinity: the rendered ray is parallel to the true one
                else:
                    t = (-screen_distance_m - N[i][2]) / (P[2] - N[i][2])
                    S = N[i] + t * (P - N[i])
                    direction = P - S
            if np.linalg.norm(direction) < 1e-12 or abs(direction[2]) < 1e-15:
                return float(static[1, 0] - static[0, 0])
            t = (static[i][2] - P[2]) / direction[2]
            xs.append(P[0] + t * direction[0])
        return float(xs[1] - xs[0])

