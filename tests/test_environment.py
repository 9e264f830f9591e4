"""The environment the Makefile builds: exactly one OpenCV (contrib), mrcal, pyrender-maintained."""

import importlib.metadata as md

import numpy as np


def test_charuco_detector_imports():
    import cv2

    assert hasattr(cv2.aruco, "CharucoDetector")
    board = cv2.aruco.CharucoBoard((5, 4), 0.04, 0.03, cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50))
    cv2.aruco.CharucoDetector(board)


def test_opencv_is_the_contrib_build_and_only_one():
    import cv2

    # A contrib-only function must run (stubs of xfeatures2d can survive an overwrite).
    img = (np.arange(64 * 64, dtype=np.uint8).reshape(64, 64) % 7) * 30
    out = cv2.ximgproc.thinning(img)
    assert out.shape == img.shape
    installed = {d.metadata["Name"].lower(): d.version for d in md.distributions()}
    assert "opencv-contrib-python-headless" in installed
    for other in ("opencv-python", "opencv-contrib-python"):
        assert other not in installed, f"{other} would overwrite cv2"
    # mrcal's declared opencv-python-headless is satisfied by the metadata-only stand-in.
    assert installed["opencv-python-headless"].endswith("+arcal.stub")
    files = md.distribution("opencv-python-headless").files or []
    assert not [f for f in files if str(f).startswith("cv2")]


def test_mrcal_and_pyrender_import():
    import mrcal
    import pyrender

    assert md.version("mrcal").startswith("2.5")
    assert md.version("pyrender-maintained") == "1.0.1"
    assert "pyrender" not in {d.metadata["Name"].lower() for d in md.distributions()}
    m = mrcal.cameramodel(intrinsics=("LENSMODEL_PINHOLE", np.array([1000.0, 1000.0, 319.5, 239.5])), imagersize=(640, 480))
    q = mrcal.project(np.array([0.1, -0.05, 1.0]), *m.intrinsics())
    np.testing.assert_allclose(q, [419.5, 189.5])
    assert pyrender.OffscreenRenderer is not None
