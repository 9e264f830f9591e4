"""`arcal export`: pose + field of view per eye reproduce each eye's P; pyrender cameras built
from them match the internal renderer's matrices; Unity matrices; the per-frame gaze stream.

The pixel mapping is the issue's, written out here: R(q)^T (X - position) = (x, y, z), z < 0;
u = (x/-z - tan left)/(tan right - tan left) W - 0.5, v = (tan up - y/-z)/(tan up - tan down) H - 0.5.
"""

import json
import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from arcal.calfile import display_to_dict
from arcal.cli.main import main
from arcal.eye import solve_gaze
from arcal.gaze.trace import GazeTrace, write_trace
from arcal.io import to_jsonable
from arcal.profiles import load_headset, load_user

PX = 1e-6  # the target for every model without skew
MAT = 1e-9  # pyrender camera vs the internal renderer's float64 matrices


def fov_pixels(pose, fov, W, H, X):
    R = Rotation.from_quat(pose["orientation_xyzw"]).as_matrix()
    v = (np.asarray(X) - np.asarray(pose["position_m"])) @ R  # R^T (X - p), row-wise
    x, y, z = v[:, 0], v[:, 1], v[:, 2]
    assert np.all(z < 0)
    tl, tr, tu, td = (math.tan(fov[k]) for k in ("angle_left", "angle_right", "angle_up", "angle_down"))
    u = (x / -z - tl) / (tr - tl) * W - 0.5
    vv = (tu - y / -z) / (tu - td) * H - 0.5
    return np.stack([u, vv], -1)


def p_pixels(P, X):
    h = np.c_[X, np.ones(len(X))] @ np.asarray(P).T
    return h[:, :2] / h[:, 2:3]


def points_in_view(P, W, H, rng, n=1000):
    """Points in front of P's camera that land on (or near) its image, 0.2-8 m deep."""
    P = np.asarray(P, float)
    M, p4 = P[:, :3], P[:, 3]
    C = -np.linalg.solve(M, p4)
    q = np.c_[rng.uniform(-0.2 * W, 1.2 * W, n), rng.uniform(-0.2 * H, 1.2 * H, n), np.ones(n)]
    d = np.linalg.solve(M, q.T).T  # ray directions (up to sign)
    # depth = sign(det M) * (P X)_3: a P of either overall sign (fx, fy > 0: det M has the sign of the scale cubed)
    s = np.sign(np.linalg.det(M)) * np.sign(d @ M[2])
    d *= s[:, None]
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    return C + d * rng.uniform(0.2, 8.0, n)[:, None]


def write_cal(path, eyes, display, **extra):
    d = {"arcal": "calibration", "version": 1, "model": "gc-eye", "eyes": eyes,
         "display": display_to_dict(display) if display is not None else None,
         "eye_model": {"nc_mm": 7.29, "alpha_deg": [5.0, 3.0]}, **extra}
    path.write_text(json.dumps(to_jsonable(d)))
    return path


@pytest.fixture(scope="module")
def rig():
    headset, user = load_headset("hololens1"), load_user("average")
    return headset.true_display(), user.viewer()


@pytest.fixture()
def eye_model_cal(tmp_path, rig):
    """Each eye's P is its true screen seen from its static no-parallax point (an eye-model fit)."""
    display, viewer = rig
    E = viewer.static_points_m()
    eyes = {e: {"P": display.screen(e).projection_3x4(E[i]) * (-3.7 if e == "left" else 0.01),  # any scale, any sign
                "rotation_center_m": viewer.centers_m[i], "eye_position_m": E[i]}
            for i, e in enumerate(("left", "right"))}
    return write_cal(tmp_path / "cal.json", eyes, display), E


def run(args, capsys):
    rc = main(args)
    out = capsys.readouterr()
    return rc, out.out, out.err


def test_openxr_pose_and_fov_reproduce_P(eye_model_cal, rig, capsys):
    cal, E = eye_model_cal
    display, viewer = rig
    rc, out, err = run(["export", "openxr", str(cal), "--json"], capsys)
    assert rc == 0, err
    d = json.loads(out)
    rng = np.random.default_rng(0)
    for i, e in enumerate(("left", "right")):
        r = d["eyes"][e]
        scr = display.screen(e)
        assert (r["width_px"], r["height_px"]) == (scr.width_px, scr.height_px)
        assert r["pose"]["position_m"] == pytest.approx(E[i], abs=1e-12)
        f = r["fov"]
        assert f["angle_left"] < 0 < f["angle_right"] and f["angle_down"] < 0 < f["angle_up"]
        assert r["representable"] and r["skew_residual_px"] < 1e-9
        X = points_in_view(r["P"], scr.width_px, scr.height_px, rng)
        diff = fov_pixels(r["pose"], f, scr.width_px, scr.height_px, X) - p_pixels(r["P"], X)
        assert np.abs(diff).max() < PX
        # the orientation is the screen's (the off-axis camera is not turned): columns x, -y, -z of R_head_screen
        R = Rotation.from_quat(r["pose"]["orientation_xyzw"]).as_matrix()
        assert R == pytest.approx(scr.R_head_screen * np.array([1.0, -1.0, -1.0]), abs=1e-12)
        assert r["no_parallax_offset_m"] == pytest.approx(E[i] - viewer.centers_m[i], abs=1e-15)
        assert np.abs(np.array(r["P"]) - json.loads(cal.read_text())["eyes"][e]["P"]).max() == 0


def test_general_projection_with_rotation_and_unequal_focal_lengths(tmp_path, rig, capsys):
    display, viewer = rig
    rng = np.random.default_rng(1)
    eyes, truth = {}, {}
    for i, e in enumerate(("left", "right")):
        R = Rotation.from_euler("xyz", rng.uniform(-0.15, 0.15, 3)).as_matrix() @ np.diag([1.0, -1.0, -1.0])
        K = np.array([[1400.0 + 50 * i, 0.0, 610.0 + 30 * i], [0.0, 1385.0, 371.0 - 20 * i], [0.0, 0.0, 1.0]])
        C = viewer.centers_m[i] + rng.normal(0, 0.002, 3)
        P = K @ np.c_[R, -R @ C]  # R: rows are the camera axes, a small turn of a screen facing the viewer
        eyes[e] = {"P": -P / np.linalg.norm(P), "rotation_center_m": viewer.centers_m[i]}
        truth[e] = C
    cal = write_cal(tmp_path / "full.json", eyes, None, model="full")
    rc, _, err = run(["export", "openxr", str(cal), "--json"], capsys)
    assert rc == 2 and "--resolution" in err
    rc, out, err = run(["export", "openxr", str(cal), "--resolution", "1280x720", "--json"], capsys)
    assert rc == 0, err
    d = json.loads(out)
    for e in ("left", "right"):
        r = d["eyes"][e]
        assert r["pose"]["position_m"] == pytest.approx(truth[e], abs=1e-9)
        X = points_in_view(r["P"], 1280, 720, rng)
        assert np.abs(fov_pixels(r["pose"], r["fov"], 1280, 720, X) - p_pixels(r["P"], X)).max() < PX
        assert r["intrinsics_px"]["fx"] != pytest.approx(r["intrinsics_px"]["fy"], rel=1e-3)


def test_skew_is_reported_with_its_residual(tmp_path, rig, capsys):
    display, viewer = rig
    eyes = {}
    s = 2.5
    for i, e in enumerate(("left", "right")):
        K = np.array([[1400.0, s, 640.0], [0.0, 1400.0, 300.0], [0.0, 0.0, 1.0]])
        C = viewer.centers_m[i]
        R = np.diag([1.0, -1.0, -1.0])
        eyes[e] = {"P": K @ np.c_[R, -R @ C], "rotation_center_m": C}
    cal = write_cal(tmp_path / "skew.json", eyes, None, model="full")
    rc, out, err = run(["export", "openxr", str(cal), "--resolution", "1280x720", "--json"], capsys)
    assert rc == 0, err
    r = json.loads(out)["eyes"]["left"]
    assert not r["representable"]
    expect = s * max(abs(-0.5 - 300.0), abs(719.5 - 300.0)) / 1400.0
    assert r["skew_residual_px"] == pytest.approx(expect, rel=1e-9)
    rng = np.random.default_rng(2)
    X = points_in_view(r["P"], 1280, 720, rng, 4000)
    q = p_pixels(r["P"], X)
    inside = (q[:, 1] >= -0.5) & (q[:, 1] <= 719.5)
    diff = np.abs(fov_pixels(r["pose"], r["fov"], 1280, 720, X) - q)[inside]
    assert diff.max() <= expect * (1 + 1e-9) and diff.max() > 0.9 * expect
    rc, out, _ = run(["export", "openxr", str(cal), "--resolution", "1280x720"], capsys)
    assert "skew 2.5 px" in out


def test_rows_counted_upwards_is_refused(tmp_path, rig, capsys):
    display, viewer = rig
    eyes = {}
    for i, e in enumerate(("left", "right")):
        K = np.array([[1400.0, 0.0, 640.0], [0.0, -1400.0, 360.0], [0.0, 0.0, 1.0]])
        C = viewer.centers_m[i]
        R = np.diag([1.0, -1.0, -1.0])
        eyes[e] = {"P": K @ np.c_[R, -R @ C], "rotation_center_m": C}
    cal = write_cal(tmp_path / "up.json", eyes, None)
    rc, _, err = run(["export", "openxr", str(cal), "--resolution", "1280x720"], capsys)
    assert rc == 2 and "eyes.left.P" in err and "mirrored" in err and "rows counted upwards" in err


def test_missing_P_names_file_and_field(tmp_path, rig, capsys):
    display, viewer = rig
    eyes = {e: {"rotation_center_m": viewer.centers_m[i]} for i, e in enumerate(("left", "right"))}
    cal = write_cal(tmp_path / "noP.json", eyes, display)
    rc, out, err = run(["export", "openxr", str(cal), "--json"], capsys)
    assert rc == 2 and out == "" and f"{cal}: eyes.left.P: missing" in err
    rc, _, err = run(["export", "openxr", str(cal), "--resolution", "12x"], capsys)
    assert rc == 2 and "--resolution" in err


def test_pyrender_camera_from_the_export_matches_the_renderer(eye_model_cal, rig, capsys):
    """IntrinsicsCamera + pose built from the exported pose and fov against VirtualScreen's
    gl_view / gl_projection (float64, 1e-9); rendered images agree to the float32 bound."""
    import pyrender

    from rendering.cameras import MatrixCamera, camera_from_pose_fov
    from rendering.context import get_renderer
    from rendering.scene import textured_quad

    cal, E = eye_model_cal
    display, _ = rig
    rc, out, err = run(["export", "openxr", str(cal), "--json"], capsys)
    assert rc == 0, err
    d = json.loads(out)
    zn, zf = 0.05, 100.0
    rng = np.random.default_rng(3)
    img = rng.integers(0, 256, (48, 64, 3), dtype=np.uint8).repeat(8, 0).repeat(8, 1)
    for i, e in enumerate(("left", "right")):
        r = d["eyes"][e]
        scr = display.screen(e)
        cam, pose = camera_from_pose_fov(r["pose"]["position_m"], r["pose"]["orientation_xyzw"], r["fov"],
                                         r["width_px"], r["height_px"], znear_m=zn, zfar_m=zf)
        Pp = cam.get_projection_matrix(r["width_px"], r["height_px"])
        assert np.abs(Pp - scr.gl_projection(E[i], znear_m=zn, zfar_m=zf)).max() < MAT
        assert np.abs(np.linalg.inv(pose) - scr.gl_view(E[i])).max() < MAT
        # images: a textured card 1.2 m ahead, through both cameras
        scene = pyrender.Scene(bg_color=[0, 0, 0, 1.0])
        T = np.eye(4)
        T[:3, 3] = [-0.4, -0.3, -1.2]
        scene.add(textured_quad(img, 0.8, 0.6), pose=T)
        W, H = 320, 180  # a quarter-size screen keeps the render quick: scale the fov's image, not the angles
        cam_s, _ = camera_from_pose_fov(r["pose"]["position_m"], r["pose"]["orientation_xyzw"], r["fov"], W, H,
                                        znear_m=zn, zfar_m=zf)
        a = get_renderer().render(scene, scene.add(cam_s, pose=pose), (W, H))
        b = get_renderer().render(scene, scene.add(MatrixCamera(scr.gl_projection(E[i], znear_m=zn, zfar_m=zf),
                                                                znear_m=zn, zfar_m=zf),
                                                   pose=np.linalg.inv(scr.gl_view(E[i]))), (W, H))
        assert a.std() > 20  # the card is in view
        differ = np.any(a != b, axis=-1)
        assert differ.mean() < 1e-3  # float32 rounding can flip a few edge pixels, no more


def test_unity_matrices(eye_model_cal, rig, capsys):
    cal, E = eye_model_cal
    display, _ = rig
    rc, out, err = run(["export", "unity", str(cal), "--znear", "10cm", "--zfar", "50m", "--json"], capsys)
    assert rc == 0, err
    d = json.loads(out)
    rng = np.random.default_rng(4)
    for i, e in enumerate(("left", "right")):
        r = d["eyes"][e]
        scr = display.screen(e)
        V, P = np.array(r["world_to_camera"]), np.array(r["projection"])
        assert np.abs(P - scr.gl_projection(E[i], znear_m=0.1, zfar_m=50.0)).max() < MAT
        X = points_in_view(scr.projection_3x4(E[i]), scr.width_px, scr.height_px, rng, 200)
        Xu = X * np.array([1.0, 1.0, -1.0])  # Unity's world: z flipped
        clip = (P @ V @ np.c_[Xu, np.ones(len(X))].T).T
        ndc = clip[:, :2] / clip[:, 3:4]
        q = np.stack([(ndc[:, 0] + 1) / 2 * scr.width_px - 0.5, (1 - ndc[:, 1]) / 2 * scr.height_px - 0.5], -1)
        assert np.abs(q - p_pixels(scr.projection_3x4(E[i]), X)).max() < PX
        # the transform: Unity camera at the eye point, looking along +z of its rotation
        Ru = Rotation.from_quat(r["transform_rotation_xyzw"]).as_matrix()
        assert r["transform_position_m"] == pytest.approx(E[i] * [1, 1, -1], abs=1e-12)
        fwd_head = Ru[:, 2] * np.array([1.0, 1.0, -1.0])  # back in the headset frame
        assert fwd_head == pytest.approx(scr.R_head_screen[:, 2], abs=1e-12)  # towards the screen


def _read_like_json_utility(text: str, eye: str) -> dict:
    """What docs/export.md's Unity script gets from ``JsonUtility.FromJson<ArcalExport>``: only its
    declared fields, each a flat ``float[]`` (JsonUtility reads no nested lists) or an int."""
    d = json.loads(text)["eyes"][eye]
    out = {}
    for name, n in (("world_to_camera_rowmajor", 16), ("projection_rowmajor", 16), ("transform_position_m", 3),
                    ("transform_rotation_xyzw", 4)):
        v = d[name]
        assert isinstance(v, list) and len(v) == n and all(isinstance(x, (int, float)) for x in v), name
        out[name] = [float(x) for x in v]
    for name in ("width_px", "height_px"):
        assert isinstance(d[name], int)
        out[name] = d[name]
    return out


def _row_major(a):
    """The script's ``RowMajor``: m[r, c] = a[4 r + c]."""
    m = np.empty((4, 4))
    for r in range(4):
        for c in range(4):
            m[r, c] = a[4 * r + c]
    return m


def test_unity_export_reads_as_the_documented_script_reads_it(eye_model_cal, rig, tmp_path, capsys):
    cal, E = eye_model_cal
    display, _ = rig
    out = tmp_path / "unity.json"
    rc, _, err = run(["export", "unity", str(cal), "--out", str(out)], capsys)
    assert rc == 0, err
    rng = np.random.default_rng(5)
    for i, e in enumerate(("left", "right")):
        eye = _read_like_json_utility(out.read_text(), e)
        V, P = _row_major(eye["world_to_camera_rowmajor"]), _row_major(eye["projection_rowmajor"])
        scr = display.screen(e)
        X = points_in_view(scr.projection_3x4(E[i]), scr.width_px, scr.height_px, rng, 100)
        clip = (P @ V @ np.c_[X * np.array([1.0, 1.0, -1.0]), np.ones(len(X))].T).T
        ndc = clip[:, :2] / clip[:, 3:4]
        q = np.stack([(ndc[:, 0] + 1) / 2 * eye["width_px"] - 0.5, (1 - ndc[:, 1]) / 2 * eye["height_px"] - 0.5], -1)
        assert np.abs(q - p_pixels(scr.projection_3x4(E[i]), X)).max() < PX


def test_stream_follows_the_gaze(eye_model_cal, rig, tmp_path, capsys):
    cal, _ = eye_model_cal
    display, viewer = rig
    F = np.array([[0.0, 0.0, -0.5], [0.1, -0.05, -0.6], [np.nan] * 3, [-0.2, 0.1, -2.0]])
    gaze = tmp_path / "gaze.csv"
    write_trace(gaze, GazeTrace([0.0, 0.011, 0.022, 0.033], F, ["fixation", "saccade", "blink", "fixation"]))
    rc, out, err = run(["export", "stream", str(cal), str(gaze)], capsys)
    assert rc == 0, err
    lines = [json.loads(x) for x in out.splitlines()]
    assert len(lines) == 4 and [x["gaze"] for x in lines] == [True, True, False, True]
    rng = np.random.default_rng(5)
    for k, rec in enumerate(lines):
        for i, e in enumerate(("left", "right")):
            src = k if k != 2 else 1  # a blink keeps the last eye points
            _, _, N = solve_gaze(viewer.centers_m[i], F[src], viewer.models[i], e)
            r = rec["eyes"][e]
            assert r["pose"]["position_m"] == pytest.approx(N, abs=1e-12)
            scr = display.screen(e)
            Pn = scr.projection_3x4(N)
            X = points_in_view(Pn, scr.width_px, scr.height_px, rng, 200)
            assert np.abs(fov_pixels(r["pose"], r["fov"], scr.width_px, scr.height_px, X) - p_pixels(Pn, X)).max() < PX
    out_file = tmp_path / "s.jsonl"
    rc, out, err = run(["export", "stream", str(cal), str(gaze), "--out", str(out_file), "--json"], capsys)
    assert rc == 0 and json.loads(out)["n_frames"] == 4 and len(out_file.read_text().splitlines()) == 4


def test_stream_needs_the_display(tmp_path, rig, capsys):
    display, viewer = rig
    E = viewer.static_points_m()
    eyes = {e: {"P": display.screen(e).projection_3x4(E[i]), "rotation_center_m": viewer.centers_m[i]}
            for i, e in enumerate(("left", "right"))}
    cal = write_cal(tmp_path / "nodisp.json", eyes, None)
    gaze = tmp_path / "g.csv"
    gaze.write_text("t_s,fx_m,fy_m,fz_m\n0,0,0,-1\n0.01,0,0,-1\n")
    rc, _, err = run(["export", "stream", str(cal), str(gaze)], capsys)
    assert rc == 2 and "nodisp.json: display: has no display" in err
