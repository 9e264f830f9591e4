"""The solve against a known camera and a known board warp: observations from mrcal's own generator
(``mrcal.synthesize_board_observations``: a distorted OPENCV8 lens, a board bent by a known
``calobject_warp``), with seeded Gaussian noise on every corner."""

import numpy as np
import pytest

W, H = 1280, 960
NOISE_PX = 0.2  # per axis
WARP_TRUE = np.array([0.002, -0.001])


def _truth():
    import mrcal

    intr = np.array([1000.0, 1002.0, 645.0, 475.0, -0.25, 0.08, 0.001, -0.0005, -0.01, 0.0, 0.0, 0.0])
    return mrcal.cameramodel(intrinsics=("LENSMODEL_OPENCV8", intr), imagersize=(W, H))


@pytest.fixture(scope="module")
def observations():
    import mrcal

    np.random.seed(3)  # mrcal's generator draws the board poses from numpy's global generator
    q, _ = mrcal.synthesize_board_observations(
        [_truth()], object_width_n=10, object_height_n=8, object_spacing=0.05, calobject_warp=WARP_TRUE,
        rt_ref_boardcenter=np.array([0, 0, 0, 0, 0, 1.5]),
        rt_ref_boardcenter__noiseradius=np.array([np.radians(30)] * 3 + [0.5, 0.4, 0.3]), Nframes=30)
    q = q[:, 0] + np.random.default_rng(5).normal(0, NOISE_PX, q[:, 0].shape)
    return np.concatenate([q, np.ones(q.shape[:-1] + (1,))], -1)


@pytest.mark.slow
def test_known_camera_and_warp_recovered(observations):
    import mrcal

    from calibration.camera import calibrate_observations

    cal = calibrate_observations(observations, 0.05, (W, H), lensmodel="LENSMODEL_OPENCV8")
    # the RMS per point is the length of the 2-D error: sqrt(2) x the per-axis noise, less the
    # fitted degrees of freedom (6 per image + 12 + 2 out of 2 x 80 per image)
    n_meas = observations[..., 0].size * 2
    dof = n_meas - (6 * len(observations) + 12 + 2)
    expect = NOISE_PX * np.sqrt(2) * np.sqrt(dof / n_meas)
    assert cal.n_outliers == 0
    assert cal.rms_per_point_px == pytest.approx(expect, rel=0.05)
    np.testing.assert_allclose(cal.calobject_warp_m, WARP_TRUE, rtol=0.15)
    # without the warp term the bent board does not fit: the no-warp RMS is well above the noise,
    # and it is calibrateCamera's optimum
    assert cal.rms_per_point_nowarp_px > 1.15 * cal.rms_per_point_px
    assert abs(cal.rms_per_point_nowarp_px - cal.opencv["rms_per_point_px"]) < 1e-3
    # projection against the true lens (the rotation that trades with the principal point fitted),
    # within what mrcal's projection uncertainty allows
    diff = mrcal.projection_diff([_truth(), cal.model], gridn_width=16, distance=2.0, use_uncertainties=False,
                                 focus_radius=300)[0]
    assert np.median(diff) < 3 * cal.uncertainty_px["median_px"]
    # the two halves agree within their uncertainties
    assert cal.cross_validation["ratio_median"] < 1.0


@pytest.mark.slow
def test_cross_validation_flags_a_lens_model_too_lean(observations):
    from calibration.camera import calibrate_observations

    cal = calibrate_observations(observations, 0.05, (W, H), lensmodel="LENSMODEL_PINHOLE")
    c = cal.cross_validation
    # a pinhole cannot describe this lens: the halves disagree by more than their uncertainties
    assert c["ratio_median"] > 2.0 and c["difference_median_px"] > 1.0  # 0.31 with the right model
    assert cal.rms_per_point_px > 2 * NOISE_PX * np.sqrt(2)


@pytest.mark.slow
def test_flat_board_warp_solve_not_above_opencv():
    """A flat board gains nothing from the warp term; the reported (warp) solve still ends at or below
    calibrateCamera on the same points (with mrcal's regulariser kept, the simulated station's capture
    ended 2e-4 px above it: docs/camera.md)."""
    import mrcal

    from calibration.camera import calibrate_observations

    np.random.seed(8)
    q, _ = mrcal.synthesize_board_observations(
        [_truth()], object_width_n=10, object_height_n=8, object_spacing=0.05, calobject_warp=None,
        rt_ref_boardcenter=np.array([0, 0, 0, 0, 0, 1.5]),
        rt_ref_boardcenter__noiseradius=np.array([np.radians(30)] * 3 + [0.5, 0.4, 0.3]), Nframes=20)
    q = q[:, 0] + np.random.default_rng(9).normal(0, 0.05, q[:, 0].shape)
    obs = np.concatenate([q, np.ones(q.shape[:-1] + (1,))], -1)
    for lens in ("LENSMODEL_OPENCV8", "LENSMODEL_OPENCV5"):
        cal = calibrate_observations(obs, 0.05, (W, H), lensmodel=lens, cross_validate=False)
        assert not cal.regularized
        assert cal.rms_per_point_px <= cal.opencv["rms_per_point_px"] + 1e-9
        assert cal.rms_per_point_px <= cal.rms_per_point_nowarp_px + 1e-9
        assert np.abs(cal.calobject_warp_m).max() < 2e-4  # metres of flex: none to find
        reg = calibrate_observations(obs, 0.05, (W, H), lensmodel=lens, cross_validate=False, regularize=True)
        assert reg.regularized and reg.rms_per_point_px >= cal.rms_per_point_px - 1e-9


def test_calibrate_camera_and_the_report_read_one_uncertainty_grid(observations, tmp_path):
    """``arcal calibrate camera``'s uncertainty summary and the report's camera section are the same
    computation (calibration.camera.projection_uncertainty_grid) on the same grid."""
    from arcal.pipeline.report import UNCERTAINTY_DISTANCE_M, camera_quality
    from calibration.camera import UNCERTAINTY_GRID, calibrate_observations, projection_uncertainty_grid

    cal = calibrate_observations(observations[:12], 0.05, (W, H), lensmodel="LENSMODEL_OPENCV8",
                                 cross_validate=False, compare_opencv=False, uncertainty_distance_m=UNCERTAINTY_DISTANCE_M)
    path = tmp_path / "c.cameramodel"
    path.write_text(cal.cameramodel_text())
    u = cal.uncertainty_px
    gu, gv, sd = projection_uncertainty_grid(cal.model, UNCERTAINTY_DISTANCE_M)
    assert sd.shape == (UNCERTAINTY_GRID[1], UNCERTAINTY_GRID[0]) and len(u["stdev_px"]) == sd.size
    np.testing.assert_allclose(u["grid_px"], np.stack([gu.ravel(), gv.ravel()], -1))
    np.testing.assert_allclose(u["stdev_px"], sd.ravel(), rtol=1e-6)
    assert u["center_px"] == pytest.approx(sd[sd.shape[0] // 2, sd.shape[1] // 2])
    q = camera_quality(path)
    assert q["uncertainty_grid_blanked"] == 0
    assert q["uncertainty_median_px"] == pytest.approx(u["median_px"], rel=1e-6)
    assert q["uncertainty_worst_px"] == pytest.approx(u["max_px"], rel=1e-6)
