"""Camera intrinsics with mrcal from board observations (chessboard, ChArUco, circle grids, or a
mrcal corners file), with OpenCV's ``calibrateCamera`` on the same corners beside it.

The solve is ``mrcal-calibrate-cameras``'s: mrcal's stereographic seed (``seed_stereographic``),
geometry-only and core-only pre-solves, the full solve in the chosen lens model with outlier
rejection and regularisation, then (by default) the final solve with the board-warp term
(``calobject_warp``: the board's flex in x and y). The result is an ``mrcal.cameramodel`` carrying
its optimisation inputs, so mrcal's projection uncertainty is available.

One RMS definition everywhere (OpenCV's): ``rms_per_point_px`` is the root mean square of the
length of each point's 2-D reprojection error, over the points the solve kept (its inliers).
mrcal's own ``rms_reproj_error__pixels`` is per axis and counts rejected points as zeros; it is
not reported. On the same inliers:

* ``rms_per_point_px``: the reported solve (warp on unless ``warp=False``). For the lens models
  OpenCV also has, its final pass drops mrcal's regularisation (``mrcal-calibrate-cameras
  --skip-regularization``), so that it solves calibrateCamera's problem plus the warp term and is
  never above it; splined and other models keep it (``regularize``);
* ``rms_per_point_nowarp_px``: mrcal's solve without the warp term and without regularisation:
  the least-squares problem ``calibrateCamera`` solves. It is started from the reported solve's
  no-warp stage and from OpenCV's result (mrcal's solver either way); the lower is kept, since the
  rational models have flat valleys where two solvers stop at different points;
* ``opencv.rms_per_point_px``: ``calibrateCamera`` on those inliers (its own returned RMS, checked
  against the residuals of ``projectPoints``), and ``opencv.rms_per_point_all_points_px`` on
  every detected point (what OpenCV alone would report).

Cross-validation (mrcal's): the images are split into two interleaved halves, each calibrated
alone; their projections' difference over the image is compared with the sum of the two halves'
projection uncertainties (they should be about equal; a difference well above it means the lens
model does not fit). Pixels: OpenCV's convention (:mod:`arcal.conventions`).
"""

from __future__ import annotations

import io
import math
import time
from dataclasses import dataclass, field

import numpy as np

from arcal.errors import DegenerateError, InputError

__all__ = ["CameraCalibration", "calibrate_camera", "intrinsics_covariance", "calibrate_observations", "check_lensmodel", "LENSMODELS",
           "load_cameramodel", "captured_c_stderr", "calibration_png", "projection_uncertainty_grid",
           "UNCERTAINTY_GRID"]


class captured_c_stderr:
    """Capture what C code (mrcal's solver) writes to file descriptor 2, so that stderr carries only
    arcal's own messages; the text is kept in ``.text`` (and reported as the solver log)."""

    def __enter__(self):
        import os
        import sys
        import tempfile

        sys.stderr.flush()
        self._tmp = tempfile.TemporaryFile(mode="w+b")
        self._saved = os.dup(2)
        os.dup2(self._tmp.fileno(), 2)
        self.text = ""
        return self

    def __exit__(self, *exc):
        import os

        os.dup2(self._saved, 2)
        os.close(self._saved)
        self._tmp.seek(0)
        self.text = self._tmp.read().decode("utf-8", "replace")
        self._tmp.close()
        return False


#: Lens models with a named shortcut; any model mrcal supports is accepted (splined included).
LENSMODELS = ("LENSMODEL_OPENCV8", "LENSMODEL_OPENCV5", "LENSMODEL_OPENCV4", "LENSMODEL_OPENCV12",
              "LENSMODEL_PINHOLE", "LENSMODEL_STEREOGRAPHIC",
              "LENSMODEL_SPLINED_STEREOGRAPHIC_order=3_Nx=16_Ny=12_fov_x_deg=100")


def _opencv_flags():
    """mrcal lens model -> calibrateCamera flags for the same model (mrcal's OPENCVn distortion vector
    is OpenCV's k1, k2, p1, p2, k3, k4, k5, k6, s1..s4, in that order)."""
    import cv2

    return {"LENSMODEL_OPENCV4": cv2.CALIB_FIX_K3,
            "LENSMODEL_OPENCV5": 0,
            "LENSMODEL_OPENCV8": cv2.CALIB_RATIONAL_MODEL,
            "LENSMODEL_OPENCV12": cv2.CALIB_RATIONAL_MODEL | cv2.CALIB_THIN_PRISM_MODEL,
            "LENSMODEL_PINHOLE": cv2.CALIB_FIX_K1 | cv2.CALIB_FIX_K2 | cv2.CALIB_FIX_K3 | cv2.CALIB_ZERO_TANGENT_DIST}


#: calibrateCamera's stopping rule here: run to convergence (its default stops after 30 iterations).
OPENCV_CRITERIA = (3, 1000, 1e-15)


def check_lensmodel(name: str, *, field: str = "--lensmodel") -> str:
    """``name`` if mrcal knows it (any configuration of a splined model), else a one-line error."""
    import mrcal

    try:
        mrcal.lensmodel_num_params(str(name))
    except Exception:  # mrcal raises RuntimeError (or ValueError) for an unknown name
        known = ", ".join(m for m in mrcal.supported_lensmodels())
        raise InputError(f"unknown lens model {name!r}; mrcal knows {known}", field=field) from None
    return str(name)


@dataclass
class CameraCalibration:
    """A camera calibration: the mrcal model and the figures that judge it."""

    model: object  # mrcal.cameramodel
    lensmodel: str
    rms_per_point_px: float
    rms_per_point_nowarp_px: float | None
    worst_px: float
    n_images: int
    n_points: int
    n_outliers: int
    calobject_warp_m: list | None
    per_image: list
    uncertainty_px: dict
    seconds: float
    opencv: dict | None
    cross_validation: dict | None = None
    residuals_px: np.ndarray | None = None  # (N, rows, cols, 2), reported solve
    inliers: np.ndarray | None = None  # (N, rows, cols) bool
    observations: np.ndarray | None = None  # (N, rows, cols, 3) as given
    image_names: list = field(default_factory=list)
    nowarp_started_from: str | None = None
    solve_started_from: str = "mrcal seed"
    regularized: bool = True
    solver_log: object = None

    # names the rest of arcal used before the RMS became per point everywhere
    @property
    def rms_px(self) -> float:
        return self.rms_per_point_px

    def as_dict(self) -> dict:
        lens, intr = self.model.intrinsics()
        return {
            "lensmodel": lens,
            "intrinsics": intr,
            "imagersize_px": self.model.imagersize(),
            "rms_per_point_px": self.rms_per_point_px,
            "rms_per_point_nowarp_px": self.rms_per_point_nowarp_px,
            "nowarp_started_from": self.nowarp_started_from,
            "solve_started_from": self.solve_started_from,
            "regularized": self.regularized,
            "worst_px": self.worst_px,
            "n_images": self.n_images,
            "n_points": self.n_points,
            "n_outliers": self.n_outliers,
            "calobject_warp_m": self.calobject_warp_m,
            "per_image": self.per_image,
            "projection_uncertainty_px": self.uncertainty_px,
            "cross_validation": self.cross_validation,
            "opencv": self.opencv,
            "seconds": self.seconds,
            "solver_log": getattr(self.solver_log, "text", "") or "",
        }

    def cameramodel_text(self) -> str:
        buf = io.StringIO()
        self.model.write(buf)
        return buf.getvalue()


# -- the solve ------------------------------------------------------------------------------------


def _indices(n: int):
    idx = np.column_stack([np.arange(n), np.zeros(n, int)]).astype(np.int32)
    return idx, np.column_stack([idx, idx[:, 1] - 1]).astype(np.int32)


def regularized_by_default(lensmodel: str) -> bool:
    """Whether the final solve keeps mrcal's regularisation: not for the models OpenCV also has
    (their final solve is the least-squares problem calibrateCamera solves, plus the warp term), yes
    for the others (splined models need it)."""
    return lensmodel not in _OPENCV_MODELS


_OPENCV_MODELS = ("LENSMODEL_OPENCV4", "LENSMODEL_OPENCV5", "LENSMODEL_OPENCV8", "LENSMODEL_OPENCV12",
                  "LENSMODEL_PINHOLE")


def _mrcal_solve(obs, spacing_m, size_px, lensmodel, focal_px, warp: bool, *, regularize: bool = True,
                 seed: int = 0):
    """``mrcal-calibrate-cameras``'s sequence (with ``--skip-regularization`` when not
    ``regularize``: a regularised final solve, then the same without regularisation). Returns
    (final inputs, final stats, no-warp inputs). ``obs`` is modified (outliers get weight -1), as
    mrcal does."""
    import mrcal

    W, H = size_px
    n = obs.shape[0]
    idx, idx3 = _indices(n)
    imagersizes = np.array([[W, H]], dtype=np.int32)
    intr, rt_cam_ref, rt_ref_frame = mrcal.seed_stereographic(
        imagersizes=imagersizes, focal_estimate=focal_px, indices_frame_camera=idx, observations=obs,
        object_spacing=spacing_m)
    common = dict(observations_board=obs, indices_frame_camintrinsics_camextrinsics=idx3, imagersizes=imagersizes,
                  calibration_object_spacing=spacing_m, verbose=False)
    for core in (False, True):  # geometry only, then the stereographic core
        mrcal.optimize(intrinsics=intr, rt_cam_ref=rt_cam_ref, rt_ref_frame=rt_ref_frame,
                       lensmodel="LENSMODEL_STEREOGRAPHIC", do_optimize_intrinsics_core=core,
                       do_optimize_intrinsics_distortions=False, do_optimize_calobject_warp=False,
                       do_apply_outlier_rejection=False, do_apply_regularization=False, **common)
    n_params = mrcal.lensmodel_num_params(lensmodel)
    if n_params <= intr.shape[-1]:
        intr = intr[:, :n_params]
    else:  # as mrcal-calibrate-cameras: tiny random new distortions, the rational terms pushed down
        rng = np.random.default_rng(seed)
        new = (rng.random((1, n_params - intr.shape[-1])) - 0.5) * 2e-6
        if lensmodel in ("LENSMODEL_OPENCV8", "LENSMODEL_OPENCV12"):
            new[:, 5:8] *= 1e-3
        intr = np.concatenate([intr, new], axis=-1)
    splined = lensmodel.startswith("LENSMODEL_SPLINED_STEREOGRAPHIC_")
    inputs = dict(intrinsics=intr, rt_cam_ref=rt_cam_ref, rt_ref_frame=rt_ref_frame, points=None,
                  observations_point=None, indices_point_camintrinsics_camextrinsics=None, lensmodel=lensmodel,
                  calobject_warp=None, do_optimize_intrinsics_core=not splined,
                  do_optimize_intrinsics_distortions=lensmodel not in ("LENSMODEL_PINHOLE", "LENSMODEL_STEREOGRAPHIC"),
                  do_optimize_extrinsics=False, do_optimize_frames=True, do_optimize_calobject_warp=False,
                  do_apply_outlier_rejection=True, do_apply_regularization=True, **common)
    stats = mrcal.optimize(**inputs)
    nowarp = {k: (v.copy() if isinstance(v, np.ndarray) else v) for k, v in inputs.items()}
    if warp:
        inputs["calobject_warp"] = np.zeros(2)
        inputs["do_optimize_calobject_warp"] = True
        stats = mrcal.optimize(**inputs)
    if not regularize:
        inputs["do_apply_regularization"] = False
        stats = mrcal.optimize(**inputs)
    return inputs, stats, nowarp


def _point_residuals(inputs, stats, shape):
    """(N, rows, cols, 2) reprojection errors in px (mrcal's measurements divided by their weights)."""
    n, rows, cols = shape
    x = np.asarray(stats["x"][: n * rows * cols * 2]).reshape(n, rows, cols, 2)
    w = inputs["observations_board"][..., 2]
    return x / np.where(w > 0, w, 1.0)[..., None]


def _rms(res, mask) -> float:
    return float(np.sqrt(np.mean(np.sum(res[mask] ** 2, axis=-1)))) if mask.any() else math.nan


def _opencv(obs, board_xyz, mask, size_px, lensmodel):
    """calibrateCamera on the points in ``mask``; its returned RMS (per point) and the check of it."""
    import cv2

    flags = _opencv_flags().get(lensmodel)
    if flags is None:
        return None
    keep = [i for i in range(obs.shape[0]) if mask[i].sum() >= 6]
    objp = [board_xyz[mask[i]].astype(np.float32) for i in keep]
    imgp = [obs[i][mask[i]][:, :2].astype(np.float32) for i in keep]
    t0 = time.perf_counter()
    rms, K, dist, rvecs, tvecs = cv2.calibrateCamera(objp, imgp, tuple(int(x) for x in size_px), None, None,
                                                     flags=flags, criteria=OPENCV_CRITERIA)
    dt = time.perf_counter() - t0
    sq = []
    for o, q, rv, tv in zip(objp, imgp, rvecs, tvecs):
        p, _ = cv2.projectPoints(o.astype(np.float64), rv, tv, K, dist)
        sq.append(np.sum((p.reshape(-1, 2) - q) ** 2, axis=1))
    rms_check = float(np.sqrt(np.mean(np.concatenate(sq))))
    n_dist = {"LENSMODEL_OPENCV4": 4, "LENSMODEL_OPENCV5": 5, "LENSMODEL_OPENCV8": 8, "LENSMODEL_OPENCV12": 12,
              "LENSMODEL_PINHOLE": 0}[lensmodel]
    d = dist.ravel()
    d = np.concatenate([d, np.zeros(max(0, 12 - len(d)))])[:n_dist]
    return {"rms_per_point_px": float(rms), "rms_per_point_from_residuals_px": rms_check, "seconds": dt,
            "n_images": len(keep), "n_points": int(sum(len(o) for o in objp)),
            "fx": float(K[0, 0]), "fy": float(K[1, 1]), "cx": float(K[0, 2]), "cy": float(K[1, 2]),
            "distortion": d, "intrinsics": np.concatenate([[K[0, 0], K[1, 1], K[0, 2], K[1, 2]], d]),
            "flags": int(flags), "_rvecs": rvecs, "_tvecs": tvecs, "_images": keep}


def _nowarp_from(start, obs_inliers):
    """mrcal's plain least squares (no warp, no regularisation, outliers fixed) from ``start``."""
    import mrcal

    inp = {k: (v.copy() if isinstance(v, np.ndarray) else v) for k, v in start.items()}
    inp.update(observations_board=obs_inliers.copy(), calobject_warp=None, do_optimize_calobject_warp=False,
               do_apply_outlier_rejection=False, do_apply_regularization=False)
    stats = mrcal.optimize(**inp)
    return inp, stats


def intrinsics_covariance(model) -> np.ndarray | None:
    """Covariance (n, n) of a camera model's intrinsics (mrcal's unpacked units: pixels for fx, fy,
    cx, cy; the lens model's own for the rest), from its calibration: mrcal's propagation of the
    observed-pixel noise through the solve (its ``projection_uncertainty`` machinery,
    ``_propagate_calibration_uncertainty``; the board poses and the warp are marginalised).

    This is what a rig-posed camera needs and mrcal's projection uncertainty leaves out: that one
    is for a point fixed in the calibration boards' frame, so a principal-point error that the
    boards' poses absorb (a rotation of the camera frame) does not show in it. Measured on the
    simulated station: projection uncertainty 0.04 px at the centre, principal point off by
    0.26-0.66 px with this covariance's sd 0.28-0.43 px. None where the model carries no
    optimisation inputs (a model written without them) or the intrinsics were not optimised."""
    import mrcal
    from mrcal.model_analysis import _propagate_calibration_uncertainty

    oi = model.optimization_inputs()
    if oi is None:
        return None
    icam = model.icam_intrinsics()
    i0 = mrcal.state_index_intrinsics(icam, **oi)
    if i0 is None or not (oi.get("do_optimize_intrinsics_core") and oi.get("do_optimize_intrinsics_distortions", True)):
        return None
    n = mrcal.lensmodel_num_params(oi["lensmodel"])
    nstate = mrcal.num_states(**oi)
    dF = np.zeros((n, nstate))
    dF[np.arange(n), i0 + np.arange(n)] = 1.0
    cov = np.asarray(_propagate_calibration_uncertainty("covariance", dF_dbunpacked=dF, optimization_inputs=oi))
    return 0.5 * (cov + cov.T)


#: the grid on which a camera's projection uncertainty is evaluated: columns x rows, evenly from
#: UNCERTAINTY_GRID_MARGIN to 1 - UNCERTAINTY_GRID_MARGIN of the image (odd counts: one point at the centre)
UNCERTAINTY_GRID = (33, 25)
UNCERTAINTY_GRID_MARGIN = 0.02


def projection_uncertainty_grid(model, distance_m: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """mrcal's worst-direction projection uncertainty (1 sd, pixels) of ``model`` for points
    ``distance_m`` away (``inf``: at infinity) seen at the pixels of :data:`UNCERTAINTY_GRID`.
    Returns ``(u, v, sd)``, each (rows, columns): the grid's pixel coordinates and the sd there
    (nan where mrcal gives none). The one place a camera's uncertainty is computed: ``arcal
    calibrate camera``'s summary and the report's camera section both read it."""
    import mrcal

    W, H = (int(x) for x in model.imagersize())
    (gw, gh), m = UNCERTAINTY_GRID, UNCERTAINTY_GRID_MARGIN
    gu, gv = np.meshgrid(np.linspace(m, 1 - m, gw) * (W - 1), np.linspace(m, 1 - m, gh) * (H - 1))
    v = mrcal.unproject(np.stack([gu.ravel(), gv.ravel()], -1), *model.intrinsics(), normalize=True)
    atinf = not math.isfinite(distance_m)
    sd = mrcal.projection_uncertainty(v if atinf else v * distance_m, model=model, atinfinity=atinf,
                                      what="worstdirection-stdev")
    return gu, gv, np.asarray(sd, float).reshape(gu.shape)


#: mrcal's robust loss for the transform between two models' cameras: Huber on the angular residual,
#: with f_scale = (5 deg)^2 (``mrcal.implied_Rt10__from_unprojections``)
_IMPLIED_F_SCALE = (5.0 * math.pi / 180.0) ** 2


def _implied_Rt10(p0, v1, weights, atinfinity: bool, *, max_iter: int = 100):
    """The transform from camera 0 to camera 1 that two models imply: mrcal's
    ``implied_Rt10__from_unprojections`` (the same residual, weights and Huber loss), solved by
    iteratively reweighted Gauss-Newton with step halving, without scipy.optimize (0.5 s to import
    for this one fit). ``p0``: (N, 3) camera-0 points; ``v1``: (N, 3) unit camera-1 vectors of the
    same pixels; ``weights``: (N,). mrcal starts its solver from a random 1e-5 and stops at scipy's
    default tolerances; this starts from zero and runs to convergence, so it lands on the same
    minimum (its cost no higher: tested) and does not vary from run to run."""
    import mrcal

    p0 = np.array(p0, float)
    v1 = np.array(v1, float)
    w = np.array(weights, float)
    w[~np.isfinite(w)] = 0.0
    for a in (p0, v1):
        bad = ~np.isfinite(a)
        a[bad] = 0.0
        w[bad.any(axis=-1)] = 0.0
    keep = w != 0  # (a point without weight adds nothing to the cost; mrcal's zeroed points are 0/0 at rt = 0)
    if np.count_nonzero(keep) < 3:
        raise ValueError("too few points with a usable weight to fit the implied transform")
    p0, v1, w = p0[keep], v1[keep], w[keep]

    def residual(x, jac: bool):
        if atinfinity:
            rp0, drp0_dr, _ = mrcal.rotate_point_r(x, p0, get_gradients=True)
            inner = np.einsum("ij,ij->i", rp0, v1)
            f = 2.0 * (1.0 - inner) * w
            if not jac:
                return f, None
            return f, -2.0 * np.einsum("ij,ijk->ik", v1, drp0_dr) * w[:, None]
        rtp0, drtp0_drt, _ = mrcal.transform_point_rt(x, p0, get_gradients=True)
        mag = np.linalg.norm(rtp0, axis=-1)
        inner = np.einsum("ij,ij->i", rtp0, v1)
        f = 2.0 * (1.0 - inner / mag) * w
        if not jac:
            return f, None
        dmag = np.einsum("ij,ijk->ik", rtp0, drtp0_drt) / mag[:, None]
        dinner = np.einsum("ij,ijk->ik", v1, drtp0_drt)
        J = 2.0 * (inner[:, None] * dmag - mag[:, None] * dinner) / (mag * mag)[:, None] * w[:, None]
        return f, J

    fs2 = _IMPLIED_F_SCALE ** 2

    def cost(f):  # scipy's: 0.5 * sum(f_scale^2 * rho(f^2 / f_scale^2)), Huber's rho
        z = f * f / fs2
        return 0.5 * fs2 * float(np.sum(np.where(z <= 1.0, z, 2.0 * np.sqrt(z) - 1.0)))

    x = np.zeros(3 if atinfinity else 6)
    f, J = residual(x, True)
    c = cost(f)
    for _ in range(max_iter):
        z = f * f / fs2
        rw = np.where(z <= 1.0, 1.0, 1.0 / np.sqrt(np.maximum(z, 1.0)))  # Huber's IRLS weights
        JW = J * rw[:, None]
        step = np.linalg.lstsq(JW.T @ J, -(JW.T @ f), rcond=None)[0]
        for _halving in range(30):
            f_new, _ = residual(x + step, False)
            c_new = cost(f_new)
            if c_new <= c:
                break
            step = step / 2
        else:
            break  # no step lowers the cost: at the minimum
        x = x + step
        done = c - c_new <= 1e-15 * c or np.max(np.abs(step)) <= 1e-15 * max(1.0, float(np.max(np.abs(x))))
        f, J = residual(x, True)
        c = c_new
        if done:
            break
    if atinfinity:
        Rt = np.zeros((4, 3))
        Rt[:3, :] = mrcal.R_from_r(x)
        return Rt
    return mrcal.Rt_from_rt(x)


def _projection_diff(models, size_px, gw: int, gh: int, distance_m: float):
    """mrcal's ``projection_diff`` of two models with their uncertainties (its defaults: the whole
    imager, each point weighted by 1 / (sd0 sd1)^2), the implied transform fitted by
    :func:`_implied_Rt10`. Returns (difference (N,), camera-0 pixels (N, 2), sd0 (N,)): sd0 is
    model 0's worst-direction projection uncertainty on those pixels, which the caller reuses."""
    import mrcal

    W, H = size_px
    atinf = not math.isfinite(distance_m)
    d = 1.0 if atinf else distance_m
    lens = [m.intrinsics()[0] for m in models]
    intr = [m.intrinsics()[1] for m in models]
    v, q0 = mrcal.sample_imager_unproject(gw, gh, W, H, lens, intr, normalize=True)
    unc = [np.asarray(mrcal.projection_uncertainty(v[i] * d, model=models[i], atinfinity=atinf,
                                                   what="worstdirection-stdev")) for i in range(2)]
    weights = 1.0 / (unc[0] * unc[1])
    weights *= weights
    p0 = (v[0] * d).reshape(-1, 3)
    Rt10 = _implied_Rt10(p0, v[1].reshape(-1, 3), weights.ravel(), atinf)
    q1 = mrcal.project(mrcal.transform_point_Rt(Rt10, p0), lens[1], intr[1])
    q0 = np.asarray(q0).reshape(-1, 2)
    return np.linalg.norm(q1 - q0, axis=-1), q0, unc[0].ravel()


def _cross_validate(obs0, spacing_m, size_px, lensmodel, focal_px, warp, distance_m, regularize):
    import mrcal

    n = obs0.shape[0]
    halves = [np.arange(0, n, 2), np.arange(1, n, 2)]
    if min(len(h) for h in halves) < 4:
        return {"skipped": f"{n} images: each half needs at least 4"}
    models = []
    for h in halves:
        obs = obs0[h].copy()
        inputs, _, _ = _mrcal_solve(obs, spacing_m, size_px, lensmodel, focal_px, warp, regularize=regularize)
        models.append(mrcal.cameramodel(optimization_inputs=inputs, icam_intrinsics=0))
    W, H = size_px
    gw = 16
    gh = max(2, int(round(gw * H / W)))
    difflen, q0, sd0 = _projection_diff(models, (W, H), gw, gh, distance_m)
    # each half's uncertainty on camera 0's rays of the grid (model 0's is the diff's own weight)
    v = mrcal.unproject(q0, *models[0].intrinsics(), normalize=True)
    atinf = not math.isfinite(distance_m)
    sd1 = np.asarray(mrcal.projection_uncertainty(v if atinf else v * distance_m, model=models[1], atinfinity=atinf,
                                                  what="worstdirection-stdev")).ravel()
    s = sd0 + sd1
    ok = np.isfinite(difflen) & np.isfinite(s)
    return {"images": [h.tolist() for h in halves], "distance_m": distance_m,
            "difference_median_px": float(np.median(difflen[ok])), "difference_max_px": float(np.max(difflen[ok])),
            "uncertainty_sum_median_px": float(np.median(s[ok])),
            "ratio_median": float(np.median(difflen[ok] / s[ok])),
            "grid_px": q0, "difference_px": difflen, "uncertainty_sum_px": s}


def calibrate_observations(observations, spacing_m: float, size_px, *, lensmodel: str = "LENSMODEL_OPENCV8",
                           focal_px: float | None = None, warp: bool = True, cross_validate: bool = True,
                           compare_opencv: bool = True, uncertainty_distance_m: float = 2.0,
                           image_names=None, board_xyz=None, regularize: bool | None = None) -> CameraCalibration:
    """Calibrate one camera from board observations in mrcal's layout.

    ``observations``: (N, rows, cols, 3) pixel x, y and weight (-1: not seen) of the board's grid
    points, which sit at ``(col * spacing_m, row * spacing_m, 0)`` (or ``board_xyz``, (rows, cols, 3),
    for OpenCV's side of the comparison). ``size_px``: (width, height).
    """
    import mrcal

    check_lensmodel(lensmodel)
    if regularize is None:
        regularize = regularized_by_default(lensmodel)
    obs0 = np.array(observations, dtype=float)
    if obs0.ndim != 4 or obs0.shape[-1] != 3:
        raise InputError(f"observations must be (N, rows, cols, 3), got {obs0.shape}", field="observations")
    n, rows, cols, _ = obs0.shape
    seen = obs0[..., 2] > 0
    good = seen.reshape(n, -1).sum(axis=1) >= 6
    if good.sum() < 4:
        raise DegenerateError(f"camera calibration needs at least 4 images with the board found, got {int(good.sum())}")
    W, H = (int(x) for x in size_px)
    if board_xyz is None:
        board_xyz = np.zeros((rows, cols, 3))
        board_xyz[..., 0] = np.arange(cols)[None, :] * spacing_m
        board_xyz[..., 1] = np.arange(rows)[:, None] * spacing_m
    names = list(image_names) if image_names is not None else [f"image {i}" for i in range(n)]
    if focal_px is None:
        import cv2

        keep = [i for i in range(n) if seen[i].sum() >= 6]
        K0 = cv2.initCameraMatrix2D([board_xyz[seen[i]].astype(np.float32) for i in keep],
                                    [obs0[i][seen[i]][:, :2].astype(np.float32) for i in keep], (W, H))
        focal_px = float((K0[0, 0] + K0[1, 1]) / 2)
    log = captured_c_stderr()
    with log:
        t0 = time.perf_counter()
        obs = obs0.copy()
        inputs, stats, nowarp_start = _mrcal_solve(obs, spacing_m, (W, H), lensmodel, focal_px, warp,
                                                   regularize=regularize)
        seconds = time.perf_counter() - t0
        model = mrcal.cameramodel(optimization_inputs=inputs, icam_intrinsics=0)
        inl = inputs["observations_board"][..., 2] > 0
        res = _point_residuals(inputs, stats, (n, rows, cols))
        rms = _rms(res, inl)
        err = np.linalg.norm(res, axis=-1)
        ocv = _opencv(obs0, board_xyz, inl, (W, H), lensmodel) if compare_opencv else None
        solve_from = "mrcal seed"
        # no-warp comparison on the same inliers, mrcal's solver from two starts
        obs_in = obs0.copy()
        obs_in[..., 2] = np.where(inl, obs0[..., 2], -1.0)
        nw_rms, nw_from = None, None
        if warp or ocv is not None:
            cands = [("mrcal seed", *_nowarp_from(nowarp_start, obs_in))]
            if ocv is not None and lensmodel != "LENSMODEL_PINHOLE":
                start = dict(nowarp_start)
                rt = start["rt_ref_frame"].copy()
                for j, i in enumerate(ocv["_images"]):
                    rt[i, :3] = np.ravel(ocv["_rvecs"][j])
                    rt[i, 3:] = np.ravel(ocv["_tvecs"][j])
                start["intrinsics"] = np.asarray(ocv["intrinsics"], float)[None, :]
                start["rt_ref_frame"] = rt
                cands.append(("OpenCV's result", *_nowarp_from(start, obs_in)))
            scored = [(_rms(_point_residuals(i, s, (n, rows, cols)), inl), name) for name, i, s in cands]
            nw_rms, nw_from = min(scored)
            if nw_from == "OpenCV's result" and scored[0][0] - nw_rms > 1e-6:  # lower by more than noise
                # OpenCV stopped in a lower part of the valley: the reported solve from there too (same
                # inliers, regularised, with the warp term if asked); kept if it is lower
                best = next(i for name, i, _ in cands if name == nw_from)
                alt = {k: (v.copy() if isinstance(v, np.ndarray) else v) for k, v in best.items()}
                alt.update(observations_board=obs_in.copy(), calobject_warp=np.zeros(2) if warp else None,
                           do_optimize_calobject_warp=warp, do_apply_outlier_rejection=False,
                           do_apply_regularization=regularize)
                st_alt = mrcal.optimize(**alt)
                res_alt = _point_residuals(alt, st_alt, (n, rows, cols))
                if _rms(res_alt, inl) < rms - 1e-6:  # lower by more than the solver's noise
                    inputs, stats, res = alt, st_alt, res_alt
                    rms, err = _rms(res, inl), np.linalg.norm(res, axis=-1)
                    model = mrcal.cameramodel(optimization_inputs=inputs, icam_intrinsics=0)
                    solve_from = "OpenCV's result"
        if ocv is not None:
            # on every detected point: the same call as on the inliers where no point is an outlier
            m_all = ocv if np.array_equal(inl, seen) else _opencv(obs0, board_xyz, seen, (W, H), lensmodel)
            ocv["rms_per_point_all_points_px"] = m_all["rms_per_point_px"]
            ocv["n_points_all"] = m_all["n_points"]
            ocv["rms_px"] = ocv["rms_per_point_px"]
            for k in ("_rvecs", "_tvecs", "_images"):
                ocv.pop(k)
        gu, gv, sd = projection_uncertainty_grid(model, uncertainty_distance_m)
        gh, gw = sd.shape
        unc = {"distance_m": uncertainty_distance_m, "median_px": float(np.nanmedian(sd)),
               "max_px": float(np.nanmax(sd)), "center_px": float(sd[gh // 2, gw // 2]),
               "grid_px": np.stack([gu.ravel(), gv.ravel()], -1), "stdev_px": sd.ravel(),
               "what": "worst-direction standard deviation of the projection (1 sd)"}
        cv = None
        if cross_validate:
            try:
                cv = _cross_validate(obs0, spacing_m, (W, H), lensmodel, focal_px, warp, uncertainty_distance_m,
                                     regularize)
            except (RuntimeError, ValueError, np.linalg.LinAlgError) as exc:  # a half mrcal cannot solve
                cv = {"skipped": f"a half could not be calibrated alone ({type(exc).__name__}: "
                                 f"{(str(exc).splitlines() or [''])[0]})"}
    per_image = []
    for i in range(n):
        m = inl[i]
        per_image.append({"image": names[i], "n_points": int(m.sum()), "n_outliers": int((seen[i] & ~m).sum()),
                          "rms_per_point_px": _rms(res[i], m),
                          "worst_px": float(err[i][m].max()) if m.any() else None})
    warp_m = None if inputs.get("calobject_warp") is None else [float(x) for x in inputs["calobject_warp"]]
    cal = CameraCalibration(
        model, lensmodel, rms, nw_rms, float(err[inl].max()), n, int(inl.sum()), int((seen & ~inl).sum()), warp_m,
        per_image, unc, seconds, ocv, cv, res, inl, obs0, names)
    cal.nowarp_started_from = nw_from
    cal.solve_started_from = solve_from
    cal.regularized = bool(regularize)
    cal.solver_log = log
    return cal


def calibrate_camera(detections, board, size_px, *, lensmodel: str = "LENSMODEL_OPENCV8",
                     focal_px: float | None = None, uncertainty_distance_m: float = 2.0, warp: bool = True,
                     cross_validate: bool = False, image_names=None) -> CameraCalibration:
    """Calibrate one camera from ChArUco detections (:class:`targets.charuco.CharucoDetection`, one
    per image) of ``board`` (:class:`targets.charuco.CharucoBoard`)."""
    dets = list(detections)
    obs = np.stack([d.as_grid(board) for d in dets]) if dets else np.zeros((0, *board.corners_shape, 3))
    xyz = board.corner_points().reshape(*board.corners_shape, 3)
    return calibrate_observations(obs, board.square_m, size_px, lensmodel=lensmodel, focal_px=focal_px, warp=warp,
                                  cross_validate=cross_validate, uncertainty_distance_m=uncertainty_distance_m,
                                  image_names=image_names, board_xyz=xyz)


# -- the figure -----------------------------------------------------------------------------------


def calibration_png(cal: CameraCalibration, *, title: str = "") -> bytes:
    """Residual vectors over the image, per-image RMS, and the projection uncertainty (and the
    cross-validation difference) over the image: PNG bytes."""
    import matplotlib.colors
    import matplotlib.pyplot as plt

    W, H = (int(x) for x in cal.model.imagersize())
    ncol = 4 if cal.cross_validation and "grid_px" in cal.cross_validation else 3
    fig, axes = plt.subplots(1, ncol, figsize=(5.0 * ncol, 4.2), layout="constrained")  # room for colour bars
    ax = axes[0]
    obs, res, inl = cal.observations, cal.residuals_px, cal.inliers
    q = obs[..., :2][inl]
    r = res[inl]
    scale = 0.1 * W / max(float(np.percentile(np.linalg.norm(r, axis=1), 95)), 1e-9)
    ax.quiver(q[:, 0], q[:, 1], r[:, 0], r[:, 1], np.linalg.norm(r, axis=1), angles="xy", scale_units="xy",
              scale=1.0 / scale, cmap="viridis", width=0.003)
    out = obs[..., :2][(obs[..., 2] > 0) & ~inl]
    if len(out):
        ax.plot(out[:, 0], out[:, 1], "rx", ms=5, label=f"{len(out)} outliers")
        ax.legend(loc="lower right", fontsize=8)
    ax.set_xlim(0, W)
    ax.set_ylim(H, 0)
    ax.set_aspect("equal")
    ax.set_title(f"residuals (x{scale:.0f}); RMS per point {cal.rms_per_point_px:.4f} px", fontsize=9)
    ax = axes[1]
    vals = [p["rms_per_point_px"] for p in cal.per_image]
    ax.bar(range(len(vals)), vals, color="tab:blue")
    ax.axhline(cal.rms_per_point_px, color="k", lw=1, label="all images")
    if cal.opencv:
        ax.axhline(cal.opencv["rms_per_point_px"], color="tab:orange", lw=1, ls="--", label="OpenCV")
    ax.set_xticks(range(len(vals)))
    ax.set_xticklabels([str(p["image"]).rsplit("/", 1)[-1] for p in cal.per_image], rotation=70, fontsize=6)
    ax.set_ylabel("RMS per point (px)")
    ax.legend(fontsize=8)
    ax.set_title("per image", fontsize=9)
    u = cal.uncertainty_px
    ax = axes[2]
    g = np.asarray(u["grid_px"])
    sdv = np.asarray(u["stdev_px"])
    sc = ax.scatter(g[:, 0], g[:, 1], c=sdv, cmap="magma_r", s=10,
                    norm=matplotlib.colors.LogNorm(vmin=max(np.nanmin(sdv), 1e-6),
                                                   vmax=max(np.nanmax(sdv), 2 * np.nanmin(sdv))))
    fig.colorbar(sc, ax=ax, label="px (1 sd, log scale)")
    ax.set_xlim(0, W)
    ax.set_ylim(H, 0)
    ax.set_aspect("equal")
    ax.set_title(f"projection uncertainty at {u['distance_m']:g} m", fontsize=9)
    if ncol == 4:
        c = cal.cross_validation
        ax = axes[3]
        g = np.asarray(c["grid_px"])
        ratio = np.asarray(c["difference_px"]) / np.asarray(c["uncertainty_sum_px"])
        sc = ax.scatter(g[:, 0], g[:, 1], c=ratio, cmap="coolwarm", vmin=0, vmax=2, s=25)
        fig.colorbar(sc, ax=ax, label="difference / (sd1 + sd2)")
        ax.set_xlim(0, W)
        ax.set_ylim(H, 0)
        ax.set_aspect("equal")
        ax.set_title(f"cross-validation: halves differ {c['difference_median_px']:.3f} px (median),\n"
                     f"the sum of their sd {c['uncertainty_sum_median_px']:.3f} px", fontsize=9)
    if title:
        fig.suptitle(title, fontsize=10)
    from arcal.figures import figure_png

    return figure_png(fig, dpi=110, tight=True)


def load_cameramodel(path, *, field: str = "--camera"):
    """Read a ``.cameramodel`` (mrcal's format), with a one-line error naming the file and field.

    The file is read as a bounded regular file (:func:`arcal.io.read_input_text`), then checked for
    physical sense: finite intrinsics, positive focal lengths within :data:`arcal.limits.FOCAL_PX`
    (a negative one mirrors the image and puts measured screens behind the viewer), square-ish
    pixels, the principal point near the image and a plausible image size."""
    import io as _io

    import mrcal

    from arcal import limits
    from arcal.io import read_input_text

    text = read_input_text(path, field=field)
    src = str(path)
    try:
        m = mrcal.cameramodel(_io.StringIO(text))
        lens, intr = m.intrinsics()
        W, H = (int(x) for x in m.imagersize())
    except Exception as exc:  # mrcal raises several kinds for a malformed file
        raise InputError(f"not a readable mrcal .cameramodel ({type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''})",
                         source=src) from None
    intr = np.asarray(intr, float)
    if not np.all(np.isfinite(intr)):
        raise InputError("has non-finite values", source=src, field="intrinsics")
    limits.CAMERA_SIZE_PX.check(W, source=src, field="imagersize[0]")
    limits.CAMERA_SIZE_PX.check(H, source=src, field="imagersize[1]")
    if intr.size >= 4:
        fx, fy, cx, cy = intr[:4]
        for i, (name, f) in enumerate((("fx", fx), ("fy", fy))):
            if f <= 0:
                raise InputError(f"{name} = {f:g} px: a focal length must be positive (a negative one mirrors the "
                                 "image and would put the measured screens behind the viewer)", source=src,
                                 field=f"intrinsics[{i}]")
            limits.FOCAL_PX.check(f, source=src, field=f"intrinsics[{i}]")
        if not (0.5 <= fx / fy <= 2.0):
            raise InputError(f"fx/fy = {fx / fy:.3g}: pixels that far from square are implausible", source=src,
                             field="intrinsics[1]")
        if not (-W <= cx <= 2 * W and -H <= cy <= 2 * H):
            raise InputError(f"principal point ({cx:g}, {cy:g}) px lies far outside the {W} x {H} px image", source=src,
                             field="intrinsics[2]")
    return m
