"""The hot spots made fast for sweeps keep their output: box filter, composite, colour-only
readback, framebuffers kept per size, the physical view reused across modes."""

from __future__ import annotations

import numpy as np
import pytest

from rendering.composite import _floor_lut, composite
from rendering.eyecam import box_filter


def _block_mean(img, s):
    """The reference: float64 mean of each s x s block, rounded half to even (numpy)."""
    h, w = img.shape[0] // s, img.shape[1] // s
    return np.clip(np.rint(img.astype(np.float64).reshape(h, s, w, s, -1).mean(axis=(1, 3))), 0, 255).astype(np.uint8)


@pytest.mark.parametrize("s", [1, 2, 3, 4, 5, 8])
def test_box_filter_is_the_block_mean(s):
    rng = np.random.default_rng(s)
    img = rng.integers(0, 256, (23 * s, 31 * s, 3), dtype=np.uint8)
    if s == 4:  # force exact halves (block sums = 16 k + 8) where rounding conventions differ
        blk = img.reshape(23, 4, 31, 4, 3).astype(int)
        adj = (8 - blk.sum(axis=(1, 3)) % 16) % 16
        first = blk[:, 0, :, 0, :] + adj
        blk[:, 0, :, 0, :] = np.where(first <= 255, first, blk[:, 0, :, 0, :])
        img = blk.reshape(img.shape).astype(np.uint8)
        assert (img.reshape(23, 4, 31, 4, 3).astype(int).sum(axis=(1, 3)) % 16 == 8).mean() > 0.9
    np.testing.assert_array_equal(box_filter(img, s), _block_mean(img, s))


@pytest.mark.parametrize("t", [0.6, 0.5, 0.37, 1.0, 0.0])
def test_composite_equals_the_float_formula(t):
    rng = np.random.default_rng(7)
    phys = rng.integers(0, 256, (64, 80, 3), dtype=np.uint8)
    over = rng.integers(0, 256, (64, 80, 3), dtype=np.uint8)
    over[::3] = 0  # display off over part of the view
    ref = np.clip(t * phys.astype(np.float64) + over, 0, 255).astype(np.uint8)
    assert _floor_lut(t) is not None  # the fast path is the one tested
    np.testing.assert_array_equal(composite(phys, over, transmittance=t), ref)


def test_composite_outside_unit_transmittance_takes_the_float_path():
    phys = np.full((4, 4, 3), 200, np.uint8)
    over = np.full((4, 4, 3), 10, np.uint8)
    assert _floor_lut(1.5) is None
    np.testing.assert_array_equal(composite(phys, over, transmittance=1.5), np.full((4, 4, 3), 255, np.uint8))


@pytest.fixture(scope="module")
def card_views():
    from arcal.profiles import load_headset, load_user
    from rendering.eyecam import CardScene, eye_cameras
    from targets.card import CardTarget

    h, u = load_headset("hololens1"), load_user("atypical")
    card = CardTarget()
    out = []
    for z in (0.5, 1.0):
        T = np.eye(4)
        T[:3, 3] = [0, 0, -z]
        _, cams = eye_cameras(u.viewer(), T[:3, 3], h.true_display(), target_radius_m=card.bounding_radius_m(),
                              px_per_display_px=3.0)
        out.append((CardScene(card, T), cams))
    return out


def _pyrender_colour(scene, cam):
    """pyrender's own readback (colour and depth), the path the fast one replaces."""
    from rendering.cameras import MatrixCamera, gl_projection_from_K
    from rendering.context import get_renderer, pose_gl_from_cv

    W, H = cam.size_px
    pc = MatrixCamera(gl_projection_from_K(cam.K, W, H, znear_m=0.02, zfar_m=50.0), znear_m=0.02, zfar_m=50.0)
    node = scene.scene.add(pc, pose=pose_gl_from_cv(cam.R_head_cam, cam.position_m))
    try:
        color, depth = get_renderer().render_with_depth(scene.scene, node, (W, H))
    finally:
        scene.scene.remove_node(node)
    return color, depth


def test_colour_only_readback_and_kept_framebuffers_give_pyrenders_image(card_views):
    from rendering.context import FRAMEBUFFER_CACHE, get_renderer
    from rendering.eyecam import render_physical

    (s0, c0), (s1, c1) = card_views
    assert c0[0].size_px != c1[0].size_px  # two sizes: the second render swaps framebuffers
    ref0, depth0 = _pyrender_colour(s0, c0[0])
    assert depth0.max() > 0.4  # the card is there, ~0.5 m away
    a = render_physical(s0, c0[0])
    b = render_physical(s1, c1[0])
    a2 = render_physical(s0, c0[0])  # back to the first size: its kept framebuffer
    ref1, _ = _pyrender_colour(s1, c1[0])
    np.testing.assert_array_equal(a, ref0)
    np.testing.assert_array_equal(a2, ref0)
    np.testing.assert_array_equal(b, ref1)
    assert 0 < len(get_renderer()._fb_cache) <= FRAMEBUFFER_CACHE
    # the red channel read alone (the station's grey scenes) is the same bytes as pyrender's
    from rendering.cameras import MatrixCamera, gl_projection_from_K
    from rendering.context import pose_gl_from_cv

    W, H = c0[0].size_px
    pc = MatrixCamera(gl_projection_from_K(c0[0].K, W, H, znear_m=0.02, zfar_m=50.0), znear_m=0.02, zfar_m=50.0)
    node = s0.scene.add(pc, pose=pose_gl_from_cv(c0[0].R_head_cam, c0[0].position_m))
    try:
        red = get_renderer().render_red(s0.scene, node, (W, H))
    finally:
        s0.scene.remove_node(node)
    assert red.shape == (H, W) and red.flags.c_contiguous
    np.testing.assert_array_equal(red, ref0[..., 0])
    assert a.flags.c_contiguous and not np.shares_memory(a, a2)  # fresh arrays, not the kept readback


def test_physical_view_reused_across_modes_scores_as_rendered_per_mode(card_views):
    """Scoring with the depth's physical view shared gives the rows of rendering it per mode."""
    from arcal.modes import TrackerSettings, build_render_configs
    from arcal.profiles import load_headset, load_user
    from arcal.scoring import analytic_pixels
    from rendering.eyecam import physical_views, render_eye_views

    h, u = load_headset("hololens1"), load_user("atypical")
    cfgs = build_render_configs(["conventional", "gaze-contingent"], nominal=h.nominal_display(), true_viewer=u.viewer(),
                                true_display=h.true_display(), ipd_setting_m=u.ipd_setting_m,
                                tracker=TrackerSettings(0.0))
    scene, cams = card_views[1]
    P = np.array([0, 0, -1.0])
    gaze, _ = u.viewer().gaze(P)
    X = scene.features_m()
    shared = None
    for cfg in cfgs.values():
        E = cfg.points_m(gaze, P)
        phys, _, over, _ = analytic_pixels(cfg, E, cams, h.true_display(), X)
        shared = shared or physical_views(scene, cams, expected_px=phys)
        fresh = render_eye_views(scene, cfg, E, cams, h.true_display(), expected=(phys, over))
        reused = render_eye_views(scene, cfg, E, cams, h.true_display(), expected=(phys, over), physical=shared)
        np.testing.assert_array_equal(fresh.phys_px, reused.phys_px)
        np.testing.assert_array_equal(fresh.overlay_px, reused.overlay_px)
        for a, b in zip(fresh.composite, reused.composite):
            np.testing.assert_array_equal(a, b)
        # and the detected physical dots are where the features project (within a small fraction of a px)
        assert np.abs(fresh.phys_px - phys).max() < 0.2


def test_red_only_texture_renders_the_grey_textures_red_channel():
    """A grey texture uploaded as one channel (the station's boards) reads back, red channel alone,
    as the same bytes as the grey image in all three channels."""
    from rendering.cameras import MatrixCamera, gl_projection_from_K
    from rendering.context import get_renderer, pose_gl_from_cv
    from rendering.scene import new_scene, textured_quad
    from targets.charuco import CharucoBoard

    board = CharucoBoard(6, 4, 0.03, 0.022, "DICT_5X5_100")
    img = board.image(90)
    W, H = 320, 240
    K = np.array([[300.0, 0, 159.5], [0, 300.0, 119.5], [0, 0, 1]])
    out = []
    for red_only in (False, True):
        scene = new_scene((0.5, 0.5, 0.5))
        T = np.eye(4)
        T[:3, :3] = np.array([[0.97, 0.0, 0.26], [0.0, 1.0, 0.0], [-0.26, 0.0, 0.97]])  # turned: minified, filtered
        T[:3, 3] = [-0.09, -0.06, 0.35]
        scene.add(textured_quad(img, *board.size_m, red_only=red_only), pose=T)
        node = scene.add(MatrixCamera(gl_projection_from_K(K, W, H, znear_m=0.01, zfar_m=10.0)),
                         pose=pose_gl_from_cv(np.eye(3), np.zeros(3)))
        out.append(get_renderer().render_red(scene, node, (W, H)))
    assert out[0].std() > 20  # the board is in view
    np.testing.assert_array_equal(out[0], out[1])
    from arcal.errors import ArcalValueError

    with pytest.raises(ArcalValueError, match="grey"):
        textured_quad(np.zeros((4, 4, 3), np.uint8), 0.1, 0.1, red_only=True)


def test_station_photos_checked_in_a_worker_keep_their_order_and_retakes(tmp_path, monkeypatch):
    """The station's intrinsics photos are warped, checked and written in a worker thread while the
    next one renders. With the board check failing on photos 3 and 7's first takes, those two are
    retaken (new poses) and every other photo is the same bytes as without the failures."""
    import hashlib

    from PIL import Image

    import simulation.station as S
    from arcal.profiles import load_headset, load_station, load_user

    real = S._board_detection

    def run(out, bad=frozenset()):
        seen = []

        def check(img, board):
            h = hashlib.sha1(np.ascontiguousarray(img).tobytes()).hexdigest()
            seen.append(h)
            return None if h in bad else real(img, board)

        monkeypatch.setattr(S, "_board_detection", check)
        got = []
        S.simulate_station(load_headset("hololens1"), load_user("atypical"), load_station("default"), out, seed=3,
                           quiet=True, on_intrinsics=lambda d, b, s: got.append(d))
        imgs = [np.asarray(Image.open(out / "intrinsics" / f"{i:03d}.png")) for i in range(len(got[0]))]
        return seen, imgs, got[0]

    seen, plain, _ = run(tmp_path / "a")
    seen_b, imgs, dets = run(tmp_path / "b", frozenset({seen[3], seen[7]}))
    assert len(seen_b) == len(seen) + 2
    for i, (a, b) in enumerate(zip(plain, imgs)):
        assert np.array_equal(a, b) == (i not in (3, 7)), i
    from targets.charuco import detect_charuco

    board = S.CharucoBoard.from_dict(load_station("default").board)
    for d, img in zip(dets, imgs):  # the detections handed on are those of the kept photos
        np.testing.assert_array_equal(d.corners_px, detect_charuco(img, board).corners_px)


def test_rendered_scoring_in_a_worker_thread_gives_the_serial_rows():
    """evaluate() renders on its thread and finishes each (mode, depth) in a worker thread, one
    behind: every rendered row equals render_eye_views + metrics_from_pixels done in order."""
    from arcal.modes import TrackerSettings, build_render_configs
    from arcal.pipeline.mode_scoring import evaluate
    from arcal.profiles import load_headset, load_user
    from arcal.scoring import metrics_from_pixels, summarise_metrics
    from rendering.eyecam import CardScene, eye_cameras, render_eye_views
    from targets.card import CardTarget

    h, u = load_headset("hololens1"), load_user("atypical")
    cfgs = build_render_configs(["conventional", "gaze-contingent"], nominal=h.nominal_display(), true_viewer=u.viewer(),
                                true_display=h.true_display(), ipd_setting_m=u.ipd_setting_m,
                                tracker=TrackerSettings(0.0))
    ev = evaluate(cfgs, true_viewer=u.viewer(), true_display=h.true_display(), depths_m=[0.8, 1.6], quiet=True)
    assert [(r["mode"], r["depth_m"]) for r in ev.records] == [(m, z) for z in (0.8, 1.6) for m in cfgs]
    assert len(ev.pictures) == 4
    card = CardTarget()
    for r in ev.records:
        T = np.eye(4)
        T[:3, 3] = [0.0, 0.0, -r["depth_m"]]
        P = T[:3, 3].copy()
        _, cams = eye_cameras(u.viewer(), P, h.true_display(), target_radius_m=card.bounding_radius_m(),
                              px_per_display_px=3.0)
        from arcal.scoring import analytic_pixels

        scene = CardScene(card, T)
        phys, _, over, on = analytic_pixels(cfgs[r["mode"]], r["eye_points_m"], cams, h.true_display(), scene.features_m())
        rv = render_eye_views(scene, cfgs[r["mode"]], r["eye_points_m"], cams, h.true_display(), expected=(phys, over))
        m = metrics_from_pixels(cams, rv.phys_px, rv.overlay_px, P)
        found = on.all(axis=0) & np.isfinite(m["disparity_error_signed_arcmin"])
        assert r["rendered"] == summarise_metrics(m, found)


def test_render_worker_inline_where_a_sweep_worker_says_so(monkeypatch):
    """ARCAL_RENDER_WORKER=0 (a sweep's Dask workers) runs the work inline: results and errors as
    from the thread, no thread started."""
    import threading

    from arcal.pipeline.sweep import worker_environ
    from arcal.workers import RENDER_WORKER_ENV, render_worker

    assert worker_environ(1)[RENDER_WORKER_ENV] == "0"
    for value, threaded in (("0", False), ("1", True)):
        monkeypatch.setenv(RENDER_WORKER_ENV, value)
        with render_worker("test") as w:
            ok = w.submit(sum, [1, 2, 3])
            bad = w.submit(int, "x")
            assert ok.result() == 6
            with pytest.raises(ValueError):
                bad.result()
            # its own thread, by name (other threads may come and go meanwhile)
            assert any(t.name.startswith("arcal-test") for t in threading.enumerate()) == threaded
