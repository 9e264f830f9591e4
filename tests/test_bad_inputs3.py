"""Bad inputs, third round (docs/bad-inputs.md counts them): seeds out of numpy's range, headsets
that put a screen behind the eye, rig folders that name no alignments. Each: exit code 2, one line
on stderr naming the file or flag and the field, no traceback, nothing written."""

from __future__ import annotations

import pytest

from arcal.cli.main import main

def _listing(d):
    return sorted(str(p.relative_to(d)) for p in d.rglob("*"))


def _one_bad(args, capsys, tmp_path, *, names):
    before = _listing(tmp_path)
    rc = main(args)
    err = capsys.readouterr().err
    assert rc == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in err, err
    for n in names:
        assert n in err, (n, err)
    assert _listing(tmp_path) == before
    return err


@pytest.mark.parametrize("args", [
    ["station", "simulate", "--out", "OUT", "--seed", "-1"],
    ["station", "simulate", "--out", "OUT", "--unit-seed", "-3"],
    ["gaze", "simulate", "--out", "OUT.csv", "--seed", "-5"],
    ["sweep", "--units", "2", "--users", "2", "--out", "OUT", "--seed", "-1"],
    ["noparallax", "simulate", "--out", "OUT.csv", "--seed", "2e3"],
    ["score", "--calibration", "cal.json", "--out", "OUT", "--seed", "99999999999999999999"],
])
def test_seeds_outside_numpys_range_are_refused(args, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    _one_bad(args, capsys, tmp_path, names=["--seed" if "--seed" in args else "--unit-seed"])


@pytest.mark.parametrize("edit, field", [
    ((('distance = "2m"', 'distance = "0.1m"'), ('left_offset = "0.4mm,-0.6mm,0mm"', 'left_offset = "0.4mm,-0.6mm,300mm"')),
     "display.actual.left_offset"),
    ((('distance = "2m"', 'distance = "0.02m"'),), "display.distance"),
    ((('distance = "2m"', 'distance = "500m"'),), "display.distance"),
])
def test_impossible_headsets_are_refused_before_a_capture(edit, field, capsys, tmp_path, monkeypatch):
    from tests.conftest import REPO

    t = (REPO / "data" / "headsets" / "hololens1.toml").read_text()
    for old, new in edit:
        assert old in t
        t = t.replace(old, new)
    (tmp_path / "h.toml").write_text(t)
    monkeypatch.chdir(tmp_path)
    _one_bad(["station", "simulate", "--headset", "h.toml", "--out", "cap"], capsys, tmp_path,
             names=["h.toml", field])


def test_a_photo_given_twice_is_refused(tmp_path, capsys, monkeypatch):
    """OpenCV's sample photos with one copied under another name (identical bytes), and with one
    re-saved losslessly as PNG (other bytes, the same corners): each refused, naming both; the 13
    copies of one photo of the issue are the first case twelve times."""
    import shutil

    from PIL import Image

    from tests.test_camera_photos import SAMPLES

    paths = sorted(SAMPLES.glob("left[0-9][0-9].jpg"))
    assert len(paths) == 13, f"OpenCV's sample photos not in {SAMPLES}: install opencv-doc (make env)"
    (tmp_path / "board.toml").write_text('kind = "chessboard"\ncorners = [9, 6]\nsquare = "25mm"\n')
    for name, copy in (("bytes", lambda src, d: shutil.copy(src, d / "left99.jpg")),
                       ("pose", lambda src, d: Image.open(src).save(d / "left99.png"))):
        d = tmp_path / name
        d.mkdir()
        for p in paths:
            shutil.copy(p, d / p.name)
        copy(paths[0], d)
        monkeypatch.chdir(tmp_path)
        err = _one_bad(["calibrate", "camera", "--images", f"{name}/left*", "--board", "board.toml",
                        "--out", "cam.cameramodel"], capsys, tmp_path, names=["left01", "left99"])
        assert ("identical bytes" if name == "bytes" else "same photo") in err


@pytest.mark.parametrize("key", ["intrinsics", "display_views"])
def test_a_capture_listing_an_image_twice_is_refused(station_capture, station_calibrated, tmp_path, capsys, monkeypatch,
                                                    key):
    import json
    import shutil

    cap = tmp_path / "cap"
    shutil.copytree(station_capture, cap)
    m = json.loads((cap / "manifest.json").read_text())
    m[key].append(dict(m[key][0]))
    (cap / "manifest.json").write_text(json.dumps(m))
    monkeypatch.chdir(tmp_path)
    cmd = (["calibrate", "camera", "cap", "--out", "cam.cameramodel"] if key == "intrinsics" else
           ["calibrate", "display", "cap", "--camera", str(station_calibrated / "cam.cameramodel"), "--out", "d.json"])
    err = _one_bad(cmd, capsys, tmp_path, names=["manifest.json", key])
    assert "identical bytes" in err


def _moved(P, t):
    """P of the same eye moved by t (m): its centre at C + t."""
    import numpy as np

    T = np.eye(4)
    T[:3, 3] = -np.asarray(t, float)
    return (np.asarray(P) @ T).tolist()


@pytest.mark.parametrize("case", ["behind", "swapped", "anisotropic", "string"])
def test_export_refuses_a_p_that_contradicts_its_file(case, station_capture, station_calibrated, tmp_path, capsys,
                                                       monkeypatch):
    import json

    import numpy as np

    monkeypatch.chdir(tmp_path)
    assert main(["calibrate", "spaam", str(station_capture), "--display", str(station_calibrated / "display.json"),
                 "--out", "good.json"]) == 0
    assert main(["export", "openxr", "good.json"]) == 0  # the control: the file as written exports
    capsys.readouterr()
    d = json.loads((tmp_path / "good.json").read_text())
    L, R = d["eyes"]["left"], d["eyes"]["right"]
    if case == "behind":
        L["P"] = _moved(L["P"], [0.0, 0.0, 10.0])
    elif case == "swapped":
        L["P"], R["P"] = R["P"], L["P"]
    elif case == "anisotropic":
        L["P"] = (np.diag([1.0, 1.3, 1.0]) @ np.asarray(L["P"])).tolist()
    else:
        L["P"][0][0] = str(L["P"][0][0])
    (tmp_path / "bad.json").write_text(json.dumps(d))
    _one_bad(["export", "openxr", "bad.json", "--out", "x.json"], capsys, tmp_path, names=["bad.json", "eyes.left.P"])


@pytest.mark.parametrize("rows, extra, field", [
    ("0,0,0,-0.5\n1,0,0,-0.5\n36001,0,0,-0.5\n36002,0,0,-0.5\n", [], "t_s"),   # a 10-hour pause
    ("0,0,0,-0.5\n1,0,0,-0.5\n2,0,0,-0.5\n5,0,0,-0.5\n", ["--latency", "6s"], "--latency"),  # latency > trace
])
def test_gaze_replay_refuses_times_it_cannot_mean(rows, extra, field, tmp_path, capsys, monkeypatch):
    (tmp_path / "t.csv").write_text("t_s,fx_m,fy_m,fz_m\n" + rows)
    monkeypatch.chdir(tmp_path)
    _one_bad(["gaze", "replay", "t.csv", "--frames-out", "f.csv", *extra], capsys, tmp_path, names=[field])


def test_a_csv_naming_a_column_twice_is_refused(tmp_path, capsys, monkeypatch):
    (tmp_path / "al.csv").write_text("eye,u_px,v_px,x_m,y_m,z_m,x_m\nleft,1,2,0,0,-1,0.5\n")
    from arcal.errors import InputError
    from arcal.tabular import read_csv

    with pytest.raises(InputError) as exc:
        read_csv(tmp_path / "al.csv", {"eye": str, "x_m": float})
    assert exc.value.field == "x_m" and "al.csv" in str(exc.value)


def test_a_16_bit_photo_reads_as_its_8_bit_original(tmp_path):
    """A full-range 16-bit grey photo (a machine-vision camera's) is scaled to 8 bits, not clipped:
    OpenCV's sample photo stored x257 in 16 bits reads back as the original's levels exactly."""
    import numpy as np
    from PIL import Image

    from calibration.capture import read_image
    from tests.test_camera_photos import SAMPLES

    orig = np.asarray(Image.open(SAMPLES / "left01.jpg").convert("L"))
    Image.fromarray(orig.astype(np.uint16) * 257).save(tmp_path / "p16.png")
    assert Image.open(tmp_path / "p16.png").mode == "I;16"
    assert np.array_equal(read_image(tmp_path / "p16.png"), orig)


def test_a_mistyped_flag_and_an_unquoted_glob_get_a_hint(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    err = _one_bad(["station", "simulate", "--out", "x", "--unitseed", "3"], capsys, tmp_path, names=["--unitseed"])
    assert "did you mean --unit-seed" in err
    for n in ("a.jpg", "b.jpg", "c.jpg"):
        (tmp_path / n).write_bytes(b"")
    # what a shell passes for an unquoted --images *.jpg
    err = _one_bad(["calibrate", "camera", "--images", "a.jpg", "b.jpg", "c.jpg", "--board", "b.toml", "--out", "m"],
                   capsys, tmp_path, names=["unrecognized"])
    assert "quote it" in err


def test_an_output_name_of_250_characters_is_written(tmp_path, monkeypatch):
    """Linux allows 255 bytes a name; arcal's own lock and temporary beside a 250-character output
    (``.NAME.partial-PID`` would be 264) carry a hash of the name instead, and paths recorded while
    the folder is built name its final place."""
    from arcal.io import atomic_output_dir, atomic_write_text, final_path

    monkeypatch.chdir(tmp_path)
    name = "o" * 250
    with atomic_output_dir(name) as tmp:
        assert len(tmp.name) < 255
        inner = tmp / "a.json"
        inner.write_text("{}")
        assert final_path(inner) == (tmp_path / name / "a.json")
    assert (tmp_path / name / "a.json").read_text() == "{}"
    with atomic_output_dir(name, force=True) as tmp:  # replacing it sets the old one aside, also by hash
        (tmp / "b.json").write_text("{}")
    assert sorted(p.name for p in (tmp_path / name).iterdir() if not p.name.startswith(".")) == ["b.json"]
    atomic_write_text("f" * 250, "text")
    assert (tmp_path / ("f" * 250)).read_text() == "text"
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted([name, "f" * 250])


@pytest.mark.slow
def test_a_report_into_a_folder_whose_name_is_not_utf8(station_capture, station_calibrated, tmp_path, monkeypatch,
                                                       capsys):
    """A folder name's undecodable bytes (Python decodes them as surrogates) reach the report's text:
    report.html shows them as '?', the JSON escapes them, and nothing is a traceback."""
    import json
    import os

    monkeypatch.chdir(tmp_path)
    cal = tmp_path / "cal.json"
    assert main(["calibrate", "spaam", str(station_capture), "--display", str(station_calibrated / "display.json"),
                 "--out", str(cal)]) == 0
    os.mkdir(os.fsencode(tmp_path) + b"/bad\xff")
    out = os.fsdecode(b"bad\xff/rep")
    capsys.readouterr()
    args = ["score", "--calibration", str(cal), "--analytic-only", "--depths", "0.5,1m", "--out", out]
    monkeypatch.setattr("sys.argv", ["arcal", *args])  # the provenance's command line names the folder
    assert main(args) == 0
    assert "wrote" in capsys.readouterr().out
    page = (tmp_path / out / "report.html").read_bytes().decode("utf-8")  # valid UTF-8
    assert "bad?/rep" in page  # the command line in its provenance
    assert json.loads((tmp_path / out / "report.json").read_text(errors="surrogateescape"))["results"]


def test_an_exported_p_at_any_scale_exports_the_same(station_capture, station_calibrated, tmp_path, capsys,
                                                     monkeypatch):
    """P means the same at any scale: times 1e-300 or 1e300 (whose products under- or overflow) it
    gives the pose and field of view the file as written gives."""
    import json

    monkeypatch.chdir(tmp_path)
    assert main(["calibrate", "spaam", str(station_capture), "--display", str(station_calibrated / "display.json"),
                 "--out", "good.json"]) == 0
    capsys.readouterr()
    assert main(["export", "openxr", "good.json", "--json"]) == 0
    base = json.loads(capsys.readouterr().out)["eyes"]["left"]
    for f in (1e-300, 1e300):
        d = json.loads((tmp_path / "good.json").read_text())
        d["eyes"]["left"]["P"] = [[v * f for v in r] for r in d["eyes"]["left"]["P"]]
        (tmp_path / "scaled.json").write_text(json.dumps(d))
        assert main(["export", "openxr", "scaled.json", "--json"]) == 0, capsys.readouterr().err
        got = json.loads(capsys.readouterr().out)["eyes"]["left"]
        # a power-of-two rescale is exact; the decomposition's rounding of a rescaled input: ~1e-15
        assert got["pose"]["position_m"] == pytest.approx(base["pose"]["position_m"], abs=1e-12)
        for k, v in base["fov"].items():
            assert got["fov"][k] == pytest.approx(v, abs=1e-12), k


@pytest.mark.parametrize("args, needles", [
    (["predict", "disparity", "--display-distance", "70", "--fixation", "0,0,-0.5m", "--render", "conventional"],
     ["--display-distance", "70mm, 70cm or 70m"]),
    (["predict", "eyes", "--fixation=0,0,-0.5"], ["--fixation", "'0,0,-0.5' has no unit", "0,0,-0.5m"]),
])
def test_a_bare_number_gets_a_hint_that_does_not_guess(args, needles, tmp_path, capsys, monkeypatch):
    """'70' for a distance is shown with every unit (70 m was once the one suggestion), and a list of
    bare numbers is hinted as a whole (not its first number: '0mm')."""
    monkeypatch.chdir(tmp_path)
    import re

    err = _one_bad(args, capsys, tmp_path, names=needles)
    assert not re.search(r"[ (]0mm", err), err


def test_a_folder_given_for_a_file_names_the_file_inside(tmp_path, capsys, monkeypatch):
    (tmp_path / "run").mkdir()
    (tmp_path / "run" / "calibration.json").write_text("{}")
    monkeypatch.chdir(tmp_path)
    _one_bad(["predict", "alignment", "--calibration", "run"], capsys, tmp_path,
             names=["--calibration", "is a folder", "did you mean run/calibration.json"])


def test_an_evaluation_listing_thousands_of_views_is_refused_at_once(tmp_path, capsys, monkeypatch):
    """3000 photos (750 views) would run for minutes: refused on reading the manifest."""
    import json

    shot = {"camera": "c.cameramodel", "display_off": "off.png", "display_on": "on.png"}
    view = {"mode": "conventional", "depth_m": 0.5, "fixation_m": [0, 0, -0.5],
            "T_head_target": [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, -0.5], [0, 0, 0, 1]],
            "eyes": {"left": shot, "right": shot}}
    (tmp_path / "ev").mkdir()
    (tmp_path / "ev" / "evaluation.json").write_text(json.dumps(
        {"arcal": "evaluation-capture", "version": 1, "target": {"kind": "card", "height_m": 0.08},
         "views": [view] * 750}))
    monkeypatch.chdir(tmp_path)
    _one_bad(["score", "--images", "ev", "--out", "rep"], capsys, tmp_path,
             names=["evaluation.json", "views", "750 views"])


def test_a_too_long_output_name_is_refused_before_any_work(tmp_path, capsys, monkeypatch):
    """A --png of 256 bytes is refused before the camera is calibrated (its model was once written
    and the figure then failed)."""
    from tests.test_camera_photos import SAMPLES

    (tmp_path / "board.toml").write_text('kind = "chessboard"\ncorners = [9, 6]\nsquare = "25mm"\n')
    monkeypatch.chdir(tmp_path)
    _one_bad(["calibrate", "camera", "--images", str(SAMPLES / "left0*.jpg"), "--board", "board.toml",
              "--out", "cam.cameramodel", "--png", "p" * 252 + ".png"], capsys, tmp_path,
             names=["--png", "256 bytes", "at most 255"])


@pytest.mark.parametrize("row", [0, 1])
def test_a_mirrored_p_is_called_mirrored(row, station_capture, station_calibrated, tmp_path, capsys, monkeypatch):
    """One pixel axis of P reversed (columns or rows): a mirror image, said so (it was once read as
    'rows counted upwards' whichever axis it was); P negated whole is the same projection."""
    import json

    monkeypatch.chdir(tmp_path)
    assert main(["calibrate", "spaam", str(station_capture), "--display", str(station_calibrated / "display.json"),
                 "--out", "good.json"]) == 0
    d = json.loads((tmp_path / "good.json").read_text())
    d["eyes"]["left"]["P"][row] = [-v for v in d["eyes"]["left"]["P"][row]]
    (tmp_path / "bad.json").write_text(json.dumps(d))
    capsys.readouterr()
    _one_bad(["export", "openxr", "bad.json", "--out", "x.json"], capsys, tmp_path,
             names=["bad.json", "eyes.left.P", "mirrored"])
    d["eyes"]["left"]["P"] = [[-v for v in r] for r in json.loads((tmp_path / "good.json").read_text())["eyes"]["left"]["P"]]
    (tmp_path / "neg.json").write_text(json.dumps(d))
    assert main(["export", "openxr", "neg.json", "--out", "y.json"]) == 0


@pytest.mark.parametrize("squares", ["2x2", "10001x10001"])
def test_a_chessboard_of_impossible_squares_is_said_in_squares(squares, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    err = _one_bad(["station", "board", "--kind", "chessboard", "--squares", squares, "--out", "b.png"], capsys,
                   tmp_path, names=["--squares", f"{squares.replace('x', ' x ')} squares", "4 to 1001 squares"])
    assert "error: --squares: 1 x 1 " not in err and "10000 x 10000" not in err
