"""Display optics (arcal.optics), dense correspondence maps (calibration.display_maps) and the display
models fitted to them (calibration.display_optics, calibration.display_models; issue #23).

Synthetic worlds: a flat monitor of known size and a North-Star-like reflector (data/headsets/
northstar.toml), seen by a simulated camera whose maps carry a decoder's seeded Gaussian noise
(0.3 display px per axis); every bound below follows from that noise or states the physics it checks.
"""

import json
import math

import numpy as np
import pytest

from arcal.cli.main import main
from arcal.display import VirtualScreen
from arcal.profiles import load_headset

R_FWD = np.diag([1.0, -1.0, -1.0])


def _pinhole(path, K, size):
    import mrcal

    mrcal.cameramodel(intrinsics=("LENSMODEL_PINHOLE", np.array([K[0, 0], K[1, 1], K[0, 2], K[1, 2]])),
                      imagersize=size).write(str(path))


def _angle_arcmin(a, b):
    return np.degrees(np.arctan2(np.linalg.norm(np.cross(a, b), axis=-1), (a * b).sum(-1))) * 60


# -- the optics model -----------------------------------------------------------------------------

def test_seen_pixel_inverts_seen_point_through_strong_optics():
    h = load_headset("northstar")
    rng = np.random.default_rng(23)
    for i, scr in enumerate(h.true_display().screens):
        E = h.design_eye_points_m()[i] + rng.normal(0, 0.003, 3)
        q_true = rng.uniform([50, 50], [scr.width_px - 50, scr.height_px - 50], (200, 2))
        X = E + (scr.seen_point(q_true, E) - E) * rng.uniform(0.5, 3.0, (200, 1))  # any point on the ray
        q = scr.seen_pixel(E, X)
        # Newton's iteration to 1e-9 px: the pixel, and the ray to within float64 rounding
        assert np.abs(q - q_true).max() < 1e-6
        assert _angle_arcmin(scr.seen_point(q, E) - E, X - E).max() < 1e-6


def test_right_eye_optics_mirror_the_left():
    h = load_headset("northstar")
    d = h.true_display()
    L, R = d.left, d.right
    q = np.array([[100.0, 200.0], [1500.0, 1300.0], [799.5, 719.5]])
    qm = q.copy()
    qm[:, 0] = (L.width_px - 1) - q[:, 0]
    eL, eR = h.design_eye_points_m()
    off_l = L.optics.offset_px(L, q, eL + [0.002, 0.003, 0.001])
    off_r = R.optics.offset_px(R, qm, eR + [-0.002, 0.003, 0.001])
    assert np.allclose(off_r * [-1, 1], off_l, atol=1e-9)


def test_northstar_optics_have_the_measured_magnitudes():
    """The profile's header: 68-69 arcmin RMS after the best homography (the public capture: about
    70-90), and a change of about 16 arcmin RMS between eye heights 22.7 mm apart (about 20)."""
    import cv2

    h = load_headset("northstar")
    scr = h.true_display().left
    E0 = h.design_eye_points_m()[0]
    g = np.linspace(0, 1, 41)
    q = np.stack(np.meshgrid(g * (scr.width_px - 1), g * (scr.height_px - 1)), -1).reshape(-1, 2)
    rms = []
    for dy in (-0.01135, 0.01135):
        E = E0 + [0, dy, 0]
        d = scr.seen_point(q, E) - E
        t = d[:, :2] / -d[:, 2:]
        P = scr.pixel_to_point(q) - E
        tp = P[:, :2] / -P[:, 2:]
        Hm, _ = cv2.findHomography(tp, t, 0)
        r = np.linalg.norm(cv2.perspectiveTransform(tp[None], Hm)[0] - t, axis=1) * 180 / math.pi * 60
        rms.append(np.sqrt(np.mean(r ** 2)))
    assert 60 < min(rms) and max(rms) < 100
    E1, E2 = E0 + [0, -0.01135, 0], E0 + [0, 0.01135, 0]
    change = _angle_arcmin(scr.seen_point(q, E1) - E1, scr.seen_point(q, E2) - E1)
    assert 10 < np.sqrt(np.mean(change ** 2)) < 30


def test_unit_draws_scale_the_optics_and_truth_rebuilds_them():
    from arcal.profiles import headset_from_dict

    h = load_headset("northstar")
    u = h.draw_unit(5, 2)
    assert u.optics_scales != h.optics_scales
    back = headset_from_dict(json.loads(json.dumps(u.as_dict())))
    q = np.array([[10.0, 20.0], [1590.0, 1430.0]])
    for a, b in zip(u.true_display().screens, back.true_display().screens):
        assert np.allclose(a.optics.offset_px(a, q, a.optics.eye_reference_m),
                           b.optics.offset_px(b, q, b.optics.eye_reference_m), atol=1e-9)


# -- maps ---------------------------------------------------------------------------------------------

@pytest.mark.parametrize("axis", ["up", "down"])
def test_map_pngs_round_trip_within_their_quantum(tmp_path, axis):
    from calibration.display_maps import map_to_display_px, read_map_pair, write_map_pair

    rng = np.random.default_rng(3)
    W, H = 1600, 1440
    q = rng.uniform([-0.5, -0.5], [W - 0.5, H - 0.5], (40, 50, 2))
    q[3, 4] = np.nan
    write_map_pair(tmp_path / "x.png", tmp_path / "y.png", q, (W, H), axis)
    mx, my = read_map_pair(tmp_path / "x.png", tmp_path / "y.png")
    back = map_to_display_px(mx, my, (W, H), axis)
    ok = np.isfinite(q[..., 0])
    # 16 bits over the display: half a quantum, W / 65535 / 2 = 0.012 px
    assert np.nanmax(np.abs(back[ok] - q[ok]) / [W, H]) <= 0.5 / 65535 + 1e-12
    assert np.isnan(back[3, 4]).all()


def test_simulated_maps_interpolate_the_exact_rays():
    from arcal.profiles import load_station
    from simulation.maps import _exact_map, _rays_at, simulate_map

    h = load_headset("northstar")
    scr = h.true_display().left
    st = load_station("eyebox-grid")
    E = h.design_eye_points_m()[0] + [0.004, -0.004, 0.0]
    size = (320, 240)
    K = np.array([[140.0, 0, 160.3], [0, 140.0, 119.6], [0, 0, 1]])
    m = simulate_map(scr, K, st.distortion, size, R_FWD, E)
    pix = np.stack(np.meshgrid(np.arange(2, 320, 13.0), np.arange(3, 240, 11.0)), -1).reshape(-1, 2)
    exact = _exact_map(scr, _rays_at(K, st.distortion, pix, R_FWD), E)
    got = m[pix[:, 1].astype(int), pix[:, 0].astype(int)]
    ok = np.isfinite(got[:, 0]) & np.isfinite(exact[:, 0])
    assert ok.mean() > 0.3  # a camera wider than the display: its edges see beyond it
    assert np.abs(got[ok] - exact[ok]).max() < 1e-3  # bicubic between exact rays 8 px apart


# -- a capture of maps ---------------------------------------------------------------------------------

def _map_capture(folder, screens_views, display_size, cam_size, K, *, size_m=None, noise=0.3, seed=0,
                 y_axis="down"):
    """A version-2 capture of map views: ``screens_views`` = [(eye, screen, R_head_cam, position, pose_given)]."""
    from calibration.display_maps import write_map_pair
    from simulation.maps import simulate_map

    rng = np.random.default_rng(seed)
    (folder / "display").mkdir(parents=True)
    views = []
    for k, (eye, scr, R, pos, given) in enumerate(screens_views):
        q = simulate_map(scr, K, None, cam_size, R, pos, noise_display_px=noise, rng=rng)
        write_map_pair(folder / "display" / f"{k:02d}_x.png", folder / "display" / f"{k:02d}_y.png", q,
                       display_size, y_axis)
        v = {"map_x": f"display/{k:02d}_x.png", "map_y": f"display/{k:02d}_y.png", "map_y_axis": y_axis, "eye": eye}
        if given:
            v.update(camera_position_m=list(map(float, pos)), camera_R_head_cam=R.tolist())
        views.append(v)
    disp = {"width_px": display_size[0], "height_px": display_size[1]}
    if size_m is not None:
        disp.update(width_m=size_m[0], height_m=size_m[1])
    m = {"arcal": "station-capture", "version": 2, "camera": {"width_px": cam_size[0], "height_px": cam_size[1]},
         "display": disp, "display_views": views}
    (folder / "manifest.json").write_text(json.dumps(m))


MON_PX = (1920, 1080)
MON_M = (0.5313, 0.2989)  # a 24-inch 16:9 monitor's active area
CAM = (480, 360)
K_CAM = np.array([[420.0, 0, 240.4], [0, 420.0, 179.7], [0, 0, 1]])


def _monitor(distance=0.6):
    pitch = MON_M[0] / MON_PX[0]
    R = np.diag([1.0, -1.0, -1.0])
    from scipy.spatial.transform import Rotation

    R = Rotation.from_euler("xyz", [2.0, -3.0, 0.5], degrees=True).as_matrix() @ R
    return VirtualScreen(np.array([0.01, -0.005, -distance]), R, MON_PX[0], MON_PX[1], pitch)


POSITIONS = [(0, 0, 0), (-0.03, 0, 0), (0.03, 0, 0), (0, -0.02, 0), (0, 0.02, 0.01)]


def _run_json(args, capsys):
    rc = main(args + ["--json"])
    out = capsys.readouterr()
    return rc, (json.loads(out.out) if rc == 0 else None), out.err


def test_monitor_with_poses_gives_its_size_and_distance(tmp_path, capsys):
    scr = _monitor()
    _map_capture(tmp_path / "c", [("left", scr, R_FWD, np.array(p, float), True) for p in POSITIONS], MON_PX, CAM,
                 K_CAM)
    _pinhole(tmp_path / "cam.cameramodel", K_CAM, CAM)
    rc, out, err = _run_json(["calibrate", "display", str(tmp_path / "c"), "--camera", str(tmp_path / "cam.cameramodel"),
                              "--out", str(tmp_path / "d.json"), "--optics", "auto"], capsys)
    assert rc == 0, err
    e = out["eyes"]["left"]
    assert out["measured_eyes"] == ["left"]
    assert e["optics"] == "plane"  # a flat monitor: the held-out views choose the plane
    # the bounds are 3 % and 5 %; the decoder's noise allows far less (0.3 display px over
    # 2,400 correspondences a view): 0.5 %
    assert abs(e["width_m"] / MON_M[0] - 1) < 0.005 and abs(e["height_m"] / MON_M[1] - 1) < 0.005
    true_d = float(scr.distance_from(np.zeros(3)))
    assert abs(e["distance_m"] / true_d - 1) < 0.005
    assert abs(e["distance_m"] - true_d) < 4 * e["distance_sd_m"] + 1e-4
    assert {v["name"] for v in e["views"]} == {f"{k:02d}_x.png" for k in range(len(POSITIONS))}
    assert all(v["rms_px"] < 0.2 for v in e["views"])
    assert not out.get("warnings")
    # a one-eye display.json is written, and refused where both eyes are needed
    from arcal.calfile import load_display
    from arcal.errors import InputError

    with pytest.raises(InputError, match="left eye only"):
        load_display(tmp_path / "d.json")


def test_monitor_without_poses_gives_the_cameras_motion(tmp_path, capsys):
    scr = _monitor(0.55)
    _map_capture(tmp_path / "c", [("left", scr, R_FWD, np.array(p, float), False) for p in POSITIONS], MON_PX, CAM,
                 K_CAM, size_m=MON_M, seed=1)
    _pinhole(tmp_path / "cam.cameramodel", K_CAM, CAM)
    rc, out, err = _run_json(["calibrate", "display", str(tmp_path / "c"), "--camera", str(tmp_path / "cam.cameramodel"),
                              "--out", str(tmp_path / "d.json")], capsys)
    assert rc == 0, err
    views = out["eyes"]["left"]["views"]
    assert [v["pose"] for v in views] == ["estimated"] * len(POSITIONS)
    est = np.array([v["camera_position_m"] for v in views])
    true = np.array(POSITIONS, float)
    # the frame is the first view's camera; its true orientation is the headset's, so the motion
    # between views compares directly: within 0.5 mm over 30-60 mm of travel
    assert np.abs((est - est[0]) - (true - true[0])).max() < 0.5e-3
    e = out["eyes"]["left"]
    assert abs(e["distance_m"] / float(scr.distance_from(np.zeros(3))) - 1) < 0.01


def test_views_without_poses_or_size_are_refused(tmp_path, capsys):
    scr = _monitor()
    _map_capture(tmp_path / "c", [("left", scr, R_FWD, np.array(p, float), False) for p in POSITIONS[:3]], MON_PX,
                 CAM, K_CAM)
    _pinhole(tmp_path / "cam.cameramodel", K_CAM, CAM)
    rc = main(["calibrate", "display", str(tmp_path / "c"), "--camera", str(tmp_path / "cam.cameramodel"),
               "--out", str(tmp_path / "d.json")])
    err = capsys.readouterr().err
    assert rc == 2 and "width_m" in err and err.count("\n") == 1
    assert not (tmp_path / "d.json").exists()


@pytest.mark.parametrize("edit, field", [
    (lambda v: v.update(map_y_axis="sideways"), "map_y_axis"),
    (lambda v: v.update(image="display/x.png"), "image"),
    (lambda v: v.pop("map_y"), "map_y"),
])
def test_bad_map_views(tmp_path, capsys, edit, field):
    scr = _monitor()
    _map_capture(tmp_path / "c", [("left", scr, R_FWD, np.array(p, float), True) for p in POSITIONS[:2]], MON_PX, CAM,
                 K_CAM)
    m = json.loads((tmp_path / "c" / "manifest.json").read_text())
    edit(m["display_views"][1])
    (tmp_path / "c" / "manifest.json").write_text(json.dumps(m))
    _pinhole(tmp_path / "cam.cameramodel", K_CAM, CAM)
    rc = main(["calibrate", "display", str(tmp_path / "c"), "--camera", str(tmp_path / "cam.cameramodel"),
               "--out", str(tmp_path / "d.json")])
    err = capsys.readouterr().err
    assert rc == 2 and f"display_views[1].{field}" in err and err.count("\n") == 1
    assert not (tmp_path / "d.json").exists()


def test_an_8_bit_map_and_a_half_size_are_refused(tmp_path, capsys):
    from PIL import Image

    scr = _monitor()
    _map_capture(tmp_path / "c", [("left", scr, R_FWD, np.array(p, float), True) for p in POSITIONS[:2]], MON_PX, CAM,
                 K_CAM)
    _pinhole(tmp_path / "cam.cameramodel", K_CAM, CAM)
    Image.fromarray(np.full((CAM[1], CAM[0]), 100, np.uint8)).save(tmp_path / "c" / "display" / "01_x.png")
    rc = main(["calibrate", "display", str(tmp_path / "c"), "--camera", str(tmp_path / "cam.cameramodel"),
               "--out", str(tmp_path / "d.json")])
    err = capsys.readouterr().err
    assert rc == 2 and "01_x.png" in err and "16-bit" in err
    m = json.loads((tmp_path / "c" / "manifest.json").read_text())
    m["display"]["width_m"] = 0.5
    (tmp_path / "c" / "manifest.json").write_text(json.dumps(m))
    rc = main(["calibrate", "display", str(tmp_path / "c"), "--camera", str(tmp_path / "cam.cameramodel"),
               "--out", str(tmp_path / "d.json")])
    err = capsys.readouterr().err
    assert rc == 2 and "display.height_m" in err


# -- the reflector --------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def reflector_capture(tmp_path_factory):
    """A North-Star-like unit's maps at six eyebox positions per eye (a 640 x 480 camera of about
    12 arcmin per pixel, as the public capture's T265)."""
    tmp = tmp_path_factory.mktemp("reflector")
    st = tmp / "station.toml"
    st.write_text("""name = "test-grid"
[camera]
width_px = 640
height_px = 480
focal_px = 280.0
principal_px = [320.6, 239.1]
[intrinsics]
images = 1
[display_measurement]
positions = ["-4mm,-4mm,0mm", "4mm,-4mm,0mm", "0mm,0mm,0mm", "-4mm,4mm,0mm", "4mm,4mm,0mm", "0mm,0mm,4mm"]
views = "maps"
map_noise_px = 0.3
camera_roll = "3deg"
[spaam]
alignments_per_eye = 8
depths = ["0.3m", "0.5m"]
""")
    cap = tmp / "cap"
    assert main(["station", "simulate", "--headset", "northstar", "--station", str(st), "--out", str(cap),
                 "--seed", "4"]) == 0
    t = json.loads((cap / "truth.json").read_text())
    _pinhole(tmp / "cam.cameramodel", np.array(t["camera_K"]), (640, 480))
    return cap, tmp / "cam.cameramodel", t


def test_reflector_plane_misfits_with_a_warning_and_the_eye_dependent_model_fits(reflector_capture, tmp_path, capsys):
    cap, cam, truth = reflector_capture
    capsys.readouterr()
    rc, plane, err = _run_json(["calibrate", "display", str(cap), "--camera", str(cam), "--out",
                                str(tmp_path / "p.json"), "--optics", "plane"], capsys)
    assert rc == 0
    for e in ("left", "right"):
        assert plane["eyes"][e]["rms_px"] >= 1.3
    assert any("not a plane" in w for w in plane["warnings"])
    rc, ed, err = _run_json(["calibrate", "display", str(cap), "--camera", str(cam), "--out",
                             str(tmp_path / "e.json"), "--optics", "eye-dependent"], capsys)
    assert rc == 0
    for e in ("left", "right"):
        assert ed["eyes"][e]["optics"] == "eye-dependent"
        assert max(v["rms_px"] for v in ed["eyes"][e]["views"]) <= 0.6
    # the correction it gives, against the true optics, over the seen field and a 3 x 3 eyebox of
    # +-4 mm: the target is 1 arcmin median, 3 arcmin p95
    from arcal.calfile import display_from_dict
    from arcal.profiles import headset_from_dict

    fitted = display_from_dict(json.loads((tmp_path / "e.json").read_text())["eyes"], source="e.json")
    h = headset_from_dict(truth["headset_profile"])
    true = h.true_display()
    errs = []
    for i, eye in enumerate(("left", "right")):
        f = fitted.screen(eye)
        g = np.stack(np.meshgrid(np.linspace(200, 1400, 13), np.linspace(200, 1240, 11)), -1).reshape(-1, 2)
        g = g[f.optics.covers(g)]
        for dx in (-0.004, 0, 0.004):
            for dy in (-0.004, 0, 0.004):
                E = h.design_eye_points_m()[i] + [dx, dy, 0]
                errs.append(_angle_arcmin(true.screen(eye).seen_point(g, E) - E, f.seen_point(g, E) - E))
    errs = np.concatenate(errs)
    assert np.median(errs) <= 1.0 and np.percentile(errs, 95) <= 3.0


def test_auto_chooses_by_held_out_views_and_says_why(reflector_capture, tmp_path, capsys):
    cap, cam, _ = reflector_capture
    capsys.readouterr()
    rc, out, err = _run_json(["calibrate", "display", str(cap), "--camera", str(cam), "--out",
                              str(tmp_path / "a.json"), "--optics", "auto"], capsys)
    assert rc == 0
    for e in ("left", "right"):
        c = out["optics_choice"][e]
        assert c["method"] == "held-out" and c["chosen"] != "plane"
        assert "simplest within" in c["reason"]
        assert c["models"]["plane"]["heldout_rms_px"] > 3 * c["models"][c["chosen"]]["heldout_rms_px"]


# -- rendering, scoring and the GC update through the optics ------------------------------------------

def _northstar_configs():
    from arcal.modes import RenderConfig
    from arcal.profiles import load_user

    h, u = load_headset("northstar"), load_user("average")
    true, viewer = h.true_display(), u.viewer()
    plane = type(true)(true.left.without_optics(), true.right.without_optics())
    return h, true, viewer, {"optics": RenderConfig("calibrated", true, viewer, "gaze-contingent"),
                             "plane": RenderConfig("calibrated", plane, viewer, "gaze-contingent")}


def test_rendered_and_analytic_scorers_agree_through_strong_optics():
    """A renderer that knows the true optics and eyes: both scorers find it aligned, and agree to the
    issue's 0.1 px max, 0.02 px mean; the planes alone leave a misalignment both see alike."""
    from arcal.pipeline.mode_scoring import evaluate

    _, true, viewer, cfgs = _northstar_configs()
    ev = evaluate(cfgs, true_viewer=viewer, true_display=true, depths_m=[0.5], rendered=True, quiet=True,
                  pictures=False, draws=1)
    by = {r["mode"]: r for r in ev.records}
    for r in by.values():
        assert r["scorer_disagreement_px"] <= 0.1 and r["scorer_disagreement_mean_px"] <= 0.02
    assert by["optics"]["misalignment_left_arcmin"] < 1e-6
    assert by["optics"]["rendered"]["misalignment_left_arcmin"] < 0.1
    assert by["plane"]["misalignment_left_arcmin"] > 0.3


def test_field_table_sees_the_optics_off_centre():
    from arcal.pipeline.field_scoring import field_eyebox_rows

    _, true, viewer, cfgs = _northstar_configs()
    rows = {(r["mode"], r["correction"]): r for r in
            field_eyebox_rows({"calibrated": cfgs["optics"]}, true_viewer=viewer, true_display=true, depths_m=[0.5],
                              grid=(3, 3))}
    assert rows[("calibrated", "optics")]["max_arcmin"] < 1e-6  # the true optics, the eye points moved with the eye
    assert rows[("calibrated", "plane")]["median_arcmin"] > 20  # the reflector's distortion off the centre


def test_gc_batch_writes_the_eye_offsets_and_the_mesh_follows_the_optics():
    from arcal.eye import no_parallax_point
    from arcal.gc_update import GCUpdater
    from arcal.optics import WarpMesh, arcmin_per_px

    h, true, viewer, _ = _northstar_configs()
    g = GCUpdater(viewer, true)
    rng = np.random.default_rng(11)
    G = rng.uniform(-0.5, 0.5, (3000, 2, 2))
    ref = h.design_eye_points_m()
    for engine in ("compiled", "numpy"):
        off = np.empty((3000, 2, 3))
        V, _ = g.update_batch(G, dtype=np.float64, eye_offsets_out=off, eye_reference_m=ref, engine=engine)
        idx = range(0, 3000, 101)
        N = np.array([[no_parallax_point(viewer.centers_m[k], G[i, k, 0], G[i, k, 1], viewer.models[k], e)
                       for k, e in enumerate(("left", "right"))] for i in idx])
        assert np.abs(off[list(idx)] + ref - N).max() < 1e-15
        assert np.abs(g.eye_offsets(V, ref) - off).max() < 1e-15
    mesh = WarpMesh.from_screen(true.left, ref[0])
    q = rng.uniform([0, 0], [true.left.width_px - 1, true.left.height_px - 1], (400, 2))
    o = off[7, 0]
    exact = true.left.optics.apparent_px(true.left.without_optics(), q, ref[0] + o)
    err = np.linalg.norm(mesh.sample(q, o) - exact, axis=1) * arcmin_per_px(true.left)
    assert err.max() < 1.0  # a 65-vertex mesh, bilinear: the bench reports its exact figures


def test_export_carries_the_optics(tmp_path):
    from arcal.export import optics_export

    _, true, _, _ = _northstar_configs()
    rec = optics_export(true.left)
    assert rec["model"]["model"] == "eye-dependent"
    mesh = rec["warp_mesh"]
    assert np.asarray(mesh["sample_px"]).shape[-1] == 2 and np.asarray(mesh["d_sample_px_per_m"]).shape[-1] == 3
    assert optics_export(true.left.without_optics()) is None
