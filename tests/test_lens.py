"""The simulated station lens: the warp from the pinhole render sends every camera pixel to the
pinhole pixel that OpenCV's distortion model maps onto it (cv2.projectPoints as the oracle)."""

import cv2
import numpy as np

from arcal.profiles import load_station
from simulation.lens import StationLens


def test_warp_map_is_opencvs_model():
    st = load_station("default")
    lens = StationLens(st.K, st.distortion, (st.camera_width_px, st.camera_height_px))
    assert 10 < lens.max_displacement_px < 30  # the mild barrel the profile states (15 px at the corners)
    rng = np.random.default_rng(2)
    W, H = st.camera_width_px, st.camera_height_px
    iu, iv = rng.integers(0, W, 400), rng.integers(0, H, 400)
    iu[:4], iv[:4] = [0, W - 1, 0, W - 1], [0, 0, H - 1, H - 1]  # the corners, where the lens bends most
    mx, my = lens.maps[0][iv, iu].astype(float), lens.maps[1][iv, iu].astype(float)
    Kr = lens.K_render
    pts = np.stack([(mx - Kr[0, 2]) / Kr[0, 0], (my - Kr[1, 2]) / Kr[1, 1], np.ones_like(mx)], -1)
    q, _ = cv2.projectPoints(pts, np.zeros(3), np.zeros(3), st.K, np.asarray(st.distortion, float))
    err = np.abs(q.reshape(-1, 2) - np.stack([iu, iv], -1)).max()
    assert err < 1e-3  # float32 maps: a few 1e-5 px of rounding, the spline below 1e-4 px


def test_pinhole_lens_is_the_identity():
    st = load_station("default")
    lens = StationLens(st.K, (0, 0, 0, 0, 0), (64, 48))
    img = np.arange(64 * 48, dtype=np.uint8).reshape(48, 64)
    assert lens.pinhole and lens.size_render == (64, 48) and lens.distort(img) is img
