"""Station camera intrinsics with mrcal, from ChArUco corners found by OpenCV; OpenCV's
``calibrateCamera`` on the same corners, side by side.

mrcal's pipeline follows its own ``mrcal-calibrate-cameras``: a stereographic seed
(``seed_stereographic``), geometry-only and core-only pre-solves, then the full solve in the chosen
lens model (default ``LENSMODEL_OPENCV8``) with outlier rejection and regularisation. The result is
an ``mrcal.cameramodel`` carrying its optimisation inputs, so mrcal's projection uncertainty is
available.
"""

from __future__ import annotations

import io
import time
from dataclasses import dataclass

import numpy as np

from arcal.errors import DegenerateError, InputError
from targets.charuco import CharucoBoard, CharucoDetection

__all__ = ["CameraCalibration", "calibrate_camera", "LENSMODELS", "load_cameramodel", "captured_c_stderr"]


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

LENSMODELS = ("LENSMODEL_OPENCV8", "LENSMODEL_OPENCV5", "LENSMODEL_OPENCV4", "LENSMODEL_PINHOLE",
              "LENSMODEL_STEREOGRAPHIC")


@dataclass
class CameraCalibration:
    model: object  # mrcal.cameramodel
    lensmodel: str
    rms_px: float
    worst_px: float
    n_observations: int
    n_points: int
    n_outliers: int
    uncertainty_px: dict
    seconds: float
    opencv: dict
    solver_log: object = None

    def as_dict(self) -> dict:
        lens, intr = self.model.intrinsics()
        return {
            "lensmodel": lens,
            "intrinsics": intr,
            "imagersize_px": self.model.imagersize(),
            "rms_px": self.rms_px,
            "worst_px": self.worst_px,
            "n_images": self.n_observations,
            "n_points": self.n_points,
            "n_outliers": self.n_outliers,
            "projection_uncertainty_px": self.uncertainty_px,
            "seconds": self.seconds,
            "opencv": self.opencv,
            "solver_log": getattr(self.solver_log, "text", "") or "",
        }

    def cameramodel_text(self) -> str:
        buf = io.StringIO()
        self.model.write(buf)
        return buf.getvalue()


def _object_points(board: CharucoBoard, det: CharucoDetection):
    return board.corner_points()[det.ids].astype(np.float32)


def _opencv_calibrate(board, detections, size_px, lensmodel):
    import cv2

    obj = [_object_points(board, d) for d in detections]
    img = [d.corners_px.astype(np.float32) for d in detections]
    flags = {"LENSMODEL_OPENCV8": cv2.CALIB_RATIONAL_MODEL, "LENSMODEL_OPENCV5": 0,
             "LENSMODEL_OPENCV4": cv2.CALIB_FIX_K3, "LENSMODEL_PINHOLE": cv2.CALIB_FIX_K1 | cv2.CALIB_FIX_K2 |
             cv2.CALIB_FIX_K3 | cv2.CALIB_ZERO_TANGENT_DIST}.get(lensmodel, 0)
    t0 = time.perf_counter()
    rms, K, dist, _, _ = cv2.calibrateCamera(obj, img, tuple(int(x) for x in size_px), None, None, flags=flags)
    dt = time.perf_counter() - t0
    return {"rms_px": float(rms), "seconds": dt, "fx": float(K[0, 0]), "fy": float(K[1, 1]), "cx": float(K[0, 2]),
            "cy": float(K[1, 2]), "distortion": dist.ravel()}


def calibrate_camera(detections: list[CharucoDetection], board: CharucoBoard, size_px, *,
                     lensmodel: str = "LENSMODEL_OPENCV8", focal_px: float | None = None,
                     uncertainty_distance_m: float = 2.0) -> CameraCalibration:
    """Calibrate one camera from ChArUco detections (one per image)."""
    import cv2

    if lensmodel not in LENSMODELS:
        raise InputError(f"unknown lens model {lensmodel!r}; choose from {', '.join(LENSMODELS)}", field="--lensmodel")
    dets = [d for d in detections if len(d) >= 6]
    if len(dets) < 4:
        raise DegenerateError(f"camera calibration needs at least 4 images with a detected board, got {len(dets)}")
    W, H = (int(x) for x in size_px)
    rows, cols = board.corners_shape
    obs = np.stack([d.as_grid(board) for d in dets])  # (N, rows, cols, 3)
    if focal_px is None:
        obj = [_object_points(board, d) for d in dets]
        img = [d.corners_px.astype(np.float32) for d in dets]
        K0 = cv2.initCameraMatrix2D(obj, img, (W, H))
        focal_px = float((K0[0, 0] + K0[1, 1]) / 2)
    log = captured_c_stderr()
    with log:
        return _solve(dets, board, (W, H), lensmodel, focal_px, uncertainty_distance_m, obs, log)


def _solve(dets, board, size_px, lensmodel, focal_px, uncertainty_distance_m, obs, log):
    import mrcal

    W, H = size_px
    rows, cols = board.corners_shape
    t0 = time.perf_counter()
    idx = np.column_stack([np.arange(len(dets)), np.zeros(len(dets), int)]).astype(np.int32)
    imagersizes = np.array([[W, H]], dtype=np.int32)
    spacing = board.square_m
    intr, rt_cam_ref, rt_ref_frame = mrcal.seed_stereographic(
        imagersizes=imagersizes, focal_estimate=focal_px, indices_frame_camera=idx, observations=obs,
        object_spacing=spacing)
    idx3 = np.column_stack([idx, idx[:, 1] - 1]).astype(np.int32)
    common = dict(observations_board=obs, indices_frame_camintrinsics_camextrinsics=idx3, imagersizes=imagersizes,
                  calibration_object_spacing=spacing, do_optimize_calobject_warp=False, verbose=False)
    for core in (False, True):
        mrcal.optimize(intrinsics=intr, rt_cam_ref=rt_cam_ref, rt_ref_frame=rt_ref_frame,
                       lensmodel="LENSMODEL_STEREOGRAPHIC", do_optimize_intrinsics_core=core,
                       do_optimize_intrinsics_distortions=False, do_apply_outlier_rejection=False,
                       do_apply_regularization=False, **common)
    n_new = mrcal.lensmodel_num_params(lensmodel) - intr.shape[-1]
    if n_new < 0:
        intr = intr[:, :mrcal.lensmodel_num_params(lensmodel)]
    else:
        intr = np.concatenate([intr, np.zeros((1, n_new))], axis=-1)
    inputs = dict(intrinsics=intr, rt_cam_ref=rt_cam_ref, rt_ref_frame=rt_ref_frame, points=None,
                  observations_point=None, indices_point_camintrinsics_camextrinsics=None, lensmodel=lensmodel,
                  calobject_warp=None, do_optimize_intrinsics_core=True,
                  do_optimize_intrinsics_distortions=lensmodel not in ("LENSMODEL_PINHOLE",),
                  do_optimize_extrinsics=False, do_optimize_frames=True, do_apply_outlier_rejection=True,
                  do_apply_regularization=True, **common)
    stats = mrcal.optimize(**inputs)
    seconds = time.perf_counter() - t0
    model = mrcal.cameramodel(optimization_inputs=inputs, icam_intrinsics=0)
    resid = stats["x"][: obs.shape[0] * rows * cols * 2].reshape(-1, 2)
    used = obs[..., 2].ravel() > 0
    r = np.linalg.norm(resid[used], axis=1)
    # mrcal's projection uncertainty over the image, at the display distance
    gu, gv = np.meshgrid(np.linspace(0.05, 0.95, 7) * (W - 1), np.linspace(0.05, 0.95, 5) * (H - 1))
    q = np.stack([gu.ravel(), gv.ravel()], -1)
    p = mrcal.unproject(q, *model.intrinsics(), normalize=True) * uncertainty_distance_m
    sd = mrcal.projection_uncertainty(p, model=model, what="worstdirection-stdev")
    unc = {"distance_m": uncertainty_distance_m, "median_px": float(np.median(sd)), "max_px": float(np.max(sd)),
           "center_px": float(sd[len(sd) // 2])}
    ocv = _opencv_calibrate(board, dets, (W, H), lensmodel)
    cal = CameraCalibration(model, lensmodel, float(stats["rms_reproj_error__pixels"]), float(r.max()),
                            len(dets), int(used.sum()), int(stats.get("Noutliers_board", stats.get("Noutliers", 0))),
                            unc, seconds, ocv)
    cal.solver_log = log  # filled when the capture closes
    return cal


def load_cameramodel(path):
    """Read a ``.cameramodel`` (mrcal's format), with a one-line error naming the file."""
    import mrcal

    from arcal.tabular import require_file

    p = require_file(path, field="--camera")
    try:
        return mrcal.cameramodel(str(p))
    except Exception as exc:  # mrcal raises several kinds for a malformed file
        raise InputError(f"not a readable mrcal .cameramodel ({type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''})",
                         source=str(p)) from None
