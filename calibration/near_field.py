"""The wearer's near-field step: a short perceptual alignment at arm's reach that closes the last
millimetre of the eyes' position, folded into the posterior of both centres of rotation.

Why: SPAAM fits each eye's centre C from visual-axis rays over 0.5-2 m. Its lateral sd is a few
tenths of a millimetre and its depth sd one to two millimetres; at 0.5 m an IPD error costs 5.1
arcmin of disparity per millimetre and C's depth 0.65. The 2 m alignment of the calibrated mode
(:func:`arcal.modes.refine_ipd`) is blind on a display whose image is at 2 m: there the IPD has no
effect. Settings made near the eye are where the eye position shows.

The procedure (:class:`NearFieldProcedure`, a station profile's ``[near_field]``): a physical
target straight ahead of the head at each of two depths (default 0.35 and 0.7 m), and per depth

- a **vernier** per eye and axis (monocular): the wearer moves a virtual line until it continues a
  physical edge of the target; the setting is the display pixel coordinate of the line (``axis``
  x: a vertical line's column; y: a horizontal line's row);
- a **nonius** (binocular): the wearer moves the two eyes' virtual markers apart or together until
  the fused marker sits at the physical target's depth; the setting is the separation of the two
  markers' columns, left minus right (display px).

Each is repeated ``repeats`` times. The settings are display pixels, so they do not depend on any
calibration: the capture carries them (``near_field.csv``) and ``arcal calibrate spaam`` reads them.
The wearer's precision (1 sd per setting, recorded per row as ``sd_arcmin``):

- nonius: 0.5 arcmin. Stereoacuity for a fused target is 20-30 arcsec in young adults (Howard &
  Rogers, "Perceiving in Depth" vol. 2, ch. 18); on a display whose image is at 2 m, a target at
  0.35-0.7 m puts 1-2.4 D of vergence-accommodation conflict on the task, which slows fusion and
  raises thresholds (Hoffman, Girshick, Akeley & Banks 2008, J. Vision 8(3):33). The doubling is
  ASSUMED (no threshold under this conflict was found in print).
- vernier: 1.0 arcmin. Vernier acuity is a few arcsec for sharp lines (Westheimer 1979) but the
  virtual line (focused at 2 m) and the physical edge (at 0.35-0.7 m) are not both in focus; blur of
  1-2 D raises vernier thresholds several-fold (Williams, Enoch & Essock 1984, Invest. Ophthalmol.
  Vis. Sci. 25:1232). 1 arcmin is ASSUMED.

The posterior. The calibration's centres are ``C_true = C + J e_d + eps`` (``J``: their response
to the 14 screen parameters ``e_d`` of the display measurement's covariance; ``eps``: the rest,
the eye prior's posterior noise, plus the headset's re-wear slip since SPAAM, ``slip_sd_m`` per
axis common to both eyes, when the step is made at use). A setting is ``y = h(C_true, screens_true) +
n``, ``h`` the pixel the eye's no-parallax point (the mean eye gazing at the target) sees the
target at through the measured display (with its optics). Linearised about the calibration,
``y - h0 = B z + n`` with ``z = (eps, e_d)`` and ``B = [H_C, H_C J + H_d]``: one Gaussian update
(iterated three times, relinearising), closed form:

    z_hat = S_z B^T (B S_z B^T + R)^-1 (y - h0),   C_new = C + [I, J] z_hat

and the new error ``C_true - C_new = A (I - L B) z - A L n`` (``A = [I, J]``, ``L`` the gain) is
again "a response to the screens plus independent noise", the form ``arcal predict alignment``
draws: its Jacobian (6, 14) and noise covariance (6, 6) replace the eye prior's. The IPD is the
no-parallax separation of the new centres (the renderer's own), its sd the gradient of that norm
through the new covariance.

The innovations' normalised sum of squares is reported; settings that contradict SPAAM and the
display by more than chance (p < 0.001) are kept but warned of.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from arcal.conventions import EYES, RAD_TO_ARCMIN
from arcal.errors import InputError

__all__ = ["NearFieldProcedure", "NEAR_FIELD_CSV", "simulate_settings", "write_settings_csv", "read_settings_csv",
           "near_field_update", "NearFieldResult", "procedure_cost"]

NEAR_FIELD_CSV = "near_field.csv"
_COLUMNS = ("kind", "eye", "axis", "depth_m", "x_m", "y_m", "z_m", "setting_px", "sd_arcmin")
#: seconds a person takes per setting (method of adjustment, then a confirming press): ASSUMED (no
#: timing of such settings was found in print)
SECONDS_PER_SETTING = 15.0


@dataclass(frozen=True)
class NearFieldProcedure:
    """The near-field step (see the module notes): target depths (m), the wearer's 1-sd precision
    per nonius and per vernier setting (rad), how many times each setting is made, and the re-wear
    slip since SPAAM it must absorb (1 sd per axis, m; 0 when made in the SPAAM session)."""

    depths_m: tuple = (0.35, 0.7)
    nonius_sd_rad: float = math.radians(0.5 / 60)
    vernier_sd_rad: float = math.radians(1.0 / 60)
    repeats: int = 2
    #: the nonius's and each vernier's own repeats per depth (None: ``repeats``): the nonius carries
    #: the IPD and the eye points' depth, the disparity; the verniers each eye's lateral position
    nonius_repeats: int | None = None
    vernier_repeats: int | None = None

    @property
    def n_nonius(self) -> int:
        return self.repeats if self.nonius_repeats is None else self.nonius_repeats

    @property
    def n_vernier(self) -> int:
        return self.repeats if self.vernier_repeats is None else self.vernier_repeats

    @property
    def n_settings(self) -> int:
        return len(self.depths_m) * (self.n_nonius + 4 * self.n_vernier)  # per depth: 2 eyes x 2 axes of vernier


def procedure_cost(proc: NearFieldProcedure) -> dict:
    """What the step costs a person: settings and seconds (:data:`SECONDS_PER_SETTING` each)."""
    n = proc.n_settings
    return {"settings": n, "seconds": n * SECONDS_PER_SETTING, "redo": "at every re-wear (each time the headset is "
            "put on: the eyes' position in it changes by the slip)"}


def _targets(depth_m: float) -> np.ndarray:
    return np.array([0.0, 0.0, -float(depth_m)])


def _rotated(N, X, angle_rad, axis):
    """X turned about the eye point N by ``angle_rad``: about head y (axis 0: the direction moves in
    x, positive to the right) or head x (axis 1: the direction moves down in the image, + y down)."""
    from scipy.spatial.transform import Rotation

    v = np.asarray(X, float) - N
    rv = np.array([0.0, -angle_rad, 0.0]) if axis == 0 else np.array([-angle_rad, 0.0, 0.0])
    return N + Rotation.from_rotvec(rv).apply(v)


def _px_per_rad(screen, N, X, axis, h=1e-4):
    """How many display px a direction from N moves per radian along ``axis`` at X (numerical)."""
    a = screen.seen_pixel(N, _rotated(N, X, h, axis))[axis]
    b = screen.seen_pixel(N, _rotated(N, X, -h, axis))[axis]
    return (a - b) / (2 * h)


def _predict(screens, centers_m, eye_model, rows):
    """The settings (n,) a wearer whose centres are ``centers_m`` (2, 3), with ``eye_model``, makes
    through ``screens`` (left, right): :func:`simulate_settings`'s geometry without noise."""
    from arcal.viewer import StereoViewer

    viewer = StereoViewer(np.asarray(centers_m, float), (eye_model, eye_model))
    cache = {}
    out = np.empty(len(rows))
    for k, r in enumerate(rows):
        X = np.array([r["x_m"], r["y_m"], r["z_m"]])
        key = tuple(X)
        if key not in cache:
            _, N = viewer.gaze(X)
            cache[key] = [screens[i].seen_pixel(N[i], X) for i in range(2)]
        q = cache[key]
        if r["kind"] == "nonius":
            out[k] = q[0][0] - q[1][0]
        else:
            out[k] = q[EYES.index(r["eye"])][0 if r["axis"] == "x" else 1]
    return out


def simulate_settings(viewer, display, proc: NearFieldProcedure, rng) -> list[dict]:
    """The settings a wearer (``viewer``: their true eyes, at the moment of the step) makes through
    the true ``display``, with Gaussian noise of the procedure's sd (angles, converted to px at
    each setting's place). Rows as :func:`write_settings_csv` writes them."""
    screens = display.screens
    rows = []
    for z in proc.depths_m:
        X = _targets(z)
        _, N = viewer.gaze(X)
        q = [screens[i].seen_pixel(N[i], X) for i in range(2)]
        k_x = [_px_per_rad(screens[i], N[i], X, 0) for i in range(2)]
        k_y = [_px_per_rad(screens[i], N[i], X, 1) for i in range(2)]
        # in turn, one nonius and one round of verniers a repeat, while both have repeats left
        for rep in range(max(proc.n_nonius, proc.n_vernier)):
            if rep < proc.n_nonius:
                n = rng.normal(0.0, proc.nonius_sd_rad)  # the disparity the wearer leaves, split between the eyes
                rows.append({"kind": "nonius", "eye": "both", "axis": "x", "depth_m": z, "x_m": X[0], "y_m": X[1],
                             "z_m": X[2], "setting_px": q[0][0] - q[1][0] + 0.5 * n * (k_x[0] + k_x[1]),
                             "sd_arcmin": proc.nonius_sd_rad * RAD_TO_ARCMIN})
            if rep >= proc.n_vernier:
                continue
            for i, e in enumerate(EYES):
                for a, ax, kk in ((0, "x", k_x), (1, "y", k_y)):
                    rows.append({"kind": "vernier", "eye": e, "axis": ax, "depth_m": z, "x_m": X[0], "y_m": X[1],
                                 "z_m": X[2], "setting_px": q[i][a] + rng.normal(0.0, proc.vernier_sd_rad) * kk[i],
                                 "sd_arcmin": proc.vernier_sd_rad * RAD_TO_ARCMIN})
    return rows


def write_settings_csv(path, rows) -> Path:
    """``near_field.csv``: one setting a line (columns of :data:`_COLUMNS`, 10 significant digits)."""
    import csv
    import io

    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(_COLUMNS)
    for r in rows:
        w.writerow([r["kind"], r["eye"], r["axis"]] + [f"{float(r[k]):.10g}" for k in _COLUMNS[3:]])
    p = Path(path)
    p.write_text(buf.getvalue())
    return p


def read_settings_csv(path) -> list[dict]:
    """The settings of a ``near_field.csv``, checked: a vernier names one eye and an axis, a nonius
    is ``both``/``x``; the target lies 0.2-1.5 m ahead (an arm's reach, in front: z < 0), its
    ``depth_m`` is its distance ahead; every sd is positive and plausible (0.01-30 arcmin)."""
    from arcal.tabular import read_csv

    cols = {"kind": ("vernier", "nonius"), "eye": ("left", "right", "both"), "axis": ("x", "y"), "depth_m": float,
            "x_m": float, "y_m": float, "z_m": float, "setting_px": float, "sd_arcmin": float}
    rows = read_csv(path, cols)
    src = str(path)
    for i, r in enumerate(rows):
        where = f"row {i + 2}"
        if r["kind"] == "nonius" and (r["eye"] != "both" or r["axis"] != "x"):
            raise InputError(f"{where}: a nonius setting is binocular and horizontal (eye both, axis x)", source=src,
                             field="eye")
        if r["kind"] == "vernier" and r["eye"] == "both":
            raise InputError(f"{where}: a vernier setting is one eye's (left or right)", source=src, field="eye")
        if not (-1.5 <= r["z_m"] <= -0.2):
            raise InputError(f"{where}: the target is {-r['z_m']:g} m ahead; the near-field step is at arm's reach "
                             "(0.2 to 1.5 m, z < 0)", source=src, field="z_m")
        if abs(r["depth_m"] + r["z_m"]) > 1e-6:
            raise InputError(f"{where}: depth_m {r['depth_m']:g} contradicts the target's z_m {r['z_m']:g}",
                             source=src, field="depth_m")
        if not (0.01 <= r["sd_arcmin"] <= 30):
            raise InputError(f"{where}: {r['sd_arcmin']:g} arcmin is not a plausible precision (0.01 to 30)",
                             source=src, field="sd_arcmin")
        if abs(r["setting_px"]) > 1e5:
            raise InputError(f"{where}: {r['setting_px']:g} px is off any display", source=src, field="setting_px")
    return rows


@dataclass(frozen=True)
class NearFieldResult:
    """:func:`near_field_update`'s answer: both centres (6,), their covariance (6, 6), the joint
    response to the screens (6, 14) and the noise covariance (6, 6) predictions draw, the IPD and
    its sd (mm), and the summary recorded in calibration.json."""

    centers_m: np.ndarray
    cov_m2: np.ndarray
    joint_jacobian: np.ndarray
    joint_noise_cov_m2: np.ndarray
    ipd_mm: float
    ipd_sd_mm: float
    summary: dict
    warning: str | None = None


def _ipd_and_gradient(centers6, eye_model):
    """The no-parallax separation at straight-ahead gaze of centres (6,) with ``eye_model`` (m) and
    its gradient (6,) with respect to them (N = C + n0: the gradient of |N_R - N_L|)."""
    n0 = [eye_model.offset_straight_m(e) for e in EYES]
    NL, NR = centers6[:3] + n0[0], centers6[3:] + n0[1]
    d = NR - NL
    u = d / np.linalg.norm(d)
    return float(np.linalg.norm(d)), np.concatenate([-u, u])


def near_field_update(rows, *, screens, eye_model, centers_m, joint_jacobian, joint_noise_cov_m2, display_cov14,
                      slip_sd_m: float = 0.0, iterations: int = 3) -> NearFieldResult:
    """The posterior of both centres after the near-field settings ``rows`` (:func:`read_settings_csv`),
    see the module notes. ``screens``: the measured (left, right) screens, with their optics;
    ``centers_m`` (6,): the calibration's centres; ``joint_jacobian`` (6, 14) and
    ``joint_noise_cov_m2`` (6, 6): its error model; ``display_cov14``: the screens' joint
    covariance; ``slip_sd_m``: the re-wear slip since SPAAM the step absorbs."""
    rows = list(rows)
    if not rows:
        raise InputError("no near-field settings", field="near_field")
    C0 = np.asarray(centers_m, float).reshape(6)
    J = np.asarray(joint_jacobian, float).reshape(6, 14)
    N6 = np.asarray(joint_noise_cov_m2, float).reshape(6, 6)
    if slip_sd_m > 0:
        s = np.eye(3) * slip_sd_m ** 2
        N6 = N6 + np.block([[s, s], [s, s]])
    Sd = np.asarray(display_cov14, float).reshape(14, 14)
    Sz = np.zeros((20, 20))
    Sz[:6, :6], Sz[6:, 6:] = N6, Sd
    A = np.hstack([np.eye(6), J])
    y = np.array([r["setting_px"] for r in rows])

    def h(z):
        C = C0 + A @ z
        scr = [screens[i].perturbed(z[6 + 7 * i:13 + 7 * i]) for i in range(2)]
        return _predict(scr, C.reshape(2, 3), eye_model, rows)

    # each setting's sd in px: its angle over the measured display's local scale
    from arcal.viewer import StereoViewer

    viewer = StereoViewer(C0.reshape(2, 3), (eye_model, eye_model))
    R = np.empty(len(rows))
    for k, r in enumerate(rows):
        X = np.array([r["x_m"], r["y_m"], r["z_m"]])
        _, N = viewer.gaze(X)
        sd = math.radians(r["sd_arcmin"] / 60)
        if r["kind"] == "nonius":
            kx = 0.5 * (_px_per_rad(screens[0], N[0], X, 0) + _px_per_rad(screens[1], N[1], X, 0))
        else:
            i = EYES.index(r["eye"])
            kx = _px_per_rad(screens[i], N[i], X, 0 if r["axis"] == "x" else 1)
        R[k] = (sd * kx) ** 2
    steps = np.r_[np.full(6, 1e-5), np.tile(np.r_[np.full(3, 1e-5), np.full(3, 1e-5), 1e-5], 2)]
    z = np.zeros(20)
    r0 = y - h(z)
    for _ in range(int(iterations)):
        hz = h(z)
        B = np.empty((len(rows), 20))
        for j in range(20):
            dz = np.zeros(20)
            dz[j] = steps[j]
            B[:, j] = (h(z + dz) - h(z - dz)) / (2 * steps[j])
        S = B @ Sz @ B.T + np.diag(R)
        Lg = Sz @ B.T @ np.linalg.inv(S)
        z = Lg @ (y - hz + B @ z)
    innov = r0
    S0 = S  # the last linearisation's innovation covariance
    nis = float(innov @ np.linalg.solve(S0, innov))
    M = A @ (np.eye(20) - Lg @ B)
    J_new = M[:, 6:]
    N_new = M[:, :6] @ N6 @ M[:, :6].T + (A @ Lg) @ np.diag(R) @ (A @ Lg).T
    N_new = 0.5 * (N_new + N_new.T)
    cov = J_new @ Sd @ J_new.T + N_new
    cov = 0.5 * (cov + cov.T)
    C_new = C0 + A @ z
    ipd, g = _ipd_and_gradient(C_new, eye_model)
    ipd_sd = float(math.sqrt(max(g @ cov @ g, 0.0)))
    ipd_before, g0 = _ipd_and_gradient(C0, eye_model)
    cov_before = J @ Sd @ J.T + N6
    resid_after = y - h(z)
    k_px = np.sqrt(R) / np.array([r["sd_arcmin"] for r in rows])  # px per arcmin of each setting
    from scipy.special import chdtrc  # chi-square survival (scipy.special: no scipy.stats import)

    p = float(chdtrc(len(rows), nis))
    warning = None
    if p < 1e-3:
        warning = (f"the near-field settings disagree with SPAAM and the display beyond their stated precision "
                   f"(normalised innovation {nis:.1f} over {len(rows)} settings, p = {p:.1e}): check the targets' "
                   "positions and the wearer's settings")
    summary = {
        "settings": len(rows), "depths_m": sorted({float(r["depth_m"]) for r in rows}),
        "kinds": {k: sum(1 for r in rows if r["kind"] == k) for k in ("nonius", "vernier")},
        "slip_sd_m": float(slip_sd_m),
        "innovation_rms_arcmin": float(np.sqrt(np.mean((innov / k_px) ** 2))),
        "residual_rms_arcmin": float(np.sqrt(np.mean((resid_after / k_px) ** 2))),
        "normalised_innovation": nis, "innovation_p": p,
        "ipd_before_mm": ipd_before * 1e3, "ipd_before_sd_mm": float(math.sqrt(max(g0 @ cov_before @ g0, 0.0))) * 1e3,
        "ipd_mm": ipd * 1e3, "ipd_sd_mm": ipd_sd * 1e3,
        "moved_mm": ((C_new - C0) * 1e3).reshape(2, 3).tolist(),
        "center_sd_before_mm": (np.sqrt(np.diag(cov_before)) * 1e3).reshape(2, 3).tolist(),
        "center_sd_mm": (np.sqrt(np.diag(cov)) * 1e3).reshape(2, 3).tolist(),
        "condition_number": float(np.linalg.cond(S0)),
        "source": "calibration.near_field",
    }
    return NearFieldResult(C_new, cov, J_new, N_new, ipd * 1e3, ipd_sd * 1e3, summary, warning)


def display_cov14(unc) -> np.ndarray | None:
    """Both screens' joint covariance (14, 14) of a :class:`calibration.station.TotalUncertainty`,
    or None where it lacks the display's covariance."""
    dc = getattr(unc, "display_covariance", None) if unc is not None else None
    if not dc or any(e not in dc for e in EYES):
        return None
    S = np.zeros((14, 14))
    S[:7, :7], S[7:, 7:] = (np.asarray(dc[e], float).reshape(7, 7) for e in EYES)
    if unc.display_cross_covariance is not None:
        S[:7, 7:] = np.asarray(unc.display_cross_covariance, float).reshape(7, 7)
        S[7:, :7] = S[:7, 7:].T
    return S


def with_near_field(cal, rows, display, eye_model, *, slip_sd_m: float = 0.0, source: str = ""):
    """A new :class:`calibration.station.EyeCalibration`: ``cal`` (both eyes, the total uncertainty
    and the display's covariance) with the near-field settings ``rows`` folded into its centres
    (:func:`near_field_update` from the eye prior's posterior, else from SPAAM's measurement with
    its total uncertainty). The posterior's centres, covariances, joint Jacobian and noise, and the
    IPD are the new ones; ``near_field`` records the summary. An :class:`InputError` (naming
    ``source``) where the calibration lacks what the update needs."""
    from calibration.station import EyePosterior, EyePosteriorEye, frozen_map, replace

    unc, post = cal.uncertainty, cal.prior
    Sd = display_cov14(unc)
    if display is None or Sd is None or any(e not in cal.eyes for e in EYES):
        raise InputError("the near-field step needs both eyes, the measured display and its covariance (a "
                         "display.json of this arcal)", source=source or None, field="near_field")
    if post is not None and post.joint_jacobian is not None:
        C = np.concatenate([post.eyes[e].rotation_center_m for e in EYES])
        J, N6 = np.asarray(post.joint_jacobian, float), np.asarray(post.joint_noise_cov_m2, float)
    else:
        ue = [unc.eyes[e] for e in EYES]
        # a SPAAM model that does not use the display (a DLT) fits centres that do not respond to it
        free = unc.display_propagated is False
        if any(u.display_jacobian is None for u in ue) and not free:
            raise InputError("the near-field step needs the centres' response to the display (recalibrate the "
                             "display with this arcal)", source=source or None, field="near_field")
        C = np.concatenate([cal.eyes[e].rotation_center_m for e in EYES])
        J = np.zeros((6, 14))
        J[:3, :7], J[3:, 7:] = (np.zeros((3, 7)) if u.display_jacobian is None else
                                np.asarray(u.display_jacobian, float).reshape(3, 7) for u in ue)
        N6 = np.zeros((6, 6))
        N6[:3, :3], N6[3:, 3:] = (np.asarray(u.noise_cov_m2, float).reshape(3, 3) for u in ue)
    screens = [display.screens[e] for e in EYES]
    res = near_field_update(rows, screens=screens, eye_model=eye_model, centers_m=C, joint_jacobian=J,
                            joint_noise_cov_m2=N6, display_cov14=Sd, slip_sd_m=slip_sd_m)
    # the settings see the no-parallax points (N = C + n0 of the assumed eye): the centres' reported
    # covariance carries the assumed eye's lateral error again (calibration.posterior's term), which
    # no setting reduces; predictions draw that term themselves (another eye, the same rays), so
    # the joint noise they take stays without it, and so does the IPD (a separation of N)
    from calibration.posterior import eye_model_cov

    cov_c = res.cov_m2 + eye_model_cov()
    eyes = {}
    for i, e in enumerate(EYES):
        sl = slice(3 * i, 3 * i + 3)
        old = post.eyes[e] if post is not None else None
        meas = cal.eyes[e].rotation_center_m
        eyes[e] = EyePosteriorEye(
            rotation_center_m=res.centers_m[sl], sd_m=np.sqrt(np.diag(cov_c[sl, sl])), cov_m2=cov_c[sl, sl],
            measured_m=old.measured_m if old is not None else meas,
            measured_sd_m=old.measured_sd_m if old is not None else np.asarray(unc.eyes[e].sd_m, float),
            measured_cov_m2=old.measured_cov_m2 if old is not None else np.asarray(unc.eyes[e].cov_m2, float),
            eye_model_sd_m=old.eye_model_sd_m if old is not None else np.zeros(3),
            prior_m=old.prior_m if old is not None else meas,
            prior_sd_m=old.prior_sd_m if old is not None else np.zeros(3),
            prior_weight=old.prior_weight if old is not None else np.zeros(3))
    used = dict(post.used) if post is not None else {"source": "none (--eye-prior off): the measurement alone"}
    new_post = EyePosterior(frozen_map(eyes), cov_c[:3, 3:], res.joint_jacobian, res.joint_noise_cov_m2,
                            res.ipd_mm, res.ipd_sd_mm,
                            post.ipd_measured_mm if post is not None else cal.ipd_mm,
                            post.ipd_measured_sd_mm if post is not None else unc.ipd_sd_mm,
                            frozen_map(used), post.warning if post is not None else None)
    warnings = tuple(cal.warnings) + ((res.warning,) if res.warning else ())
    return replace(cal, prior=new_post, near_field=frozen_map(res.summary), warnings=warnings)


def capture_near_field(cap):
    """``(settings, slip_sd_m)`` of a capture (:class:`calibration.capture.Capture`) that has
    near-field settings, else None."""
    if cap is None or getattr(cap, "near_field", None) is None:
        return None
    return read_settings_csv(cap.near_field), float(cap.near_field_slip_sd_m)
