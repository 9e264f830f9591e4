"""The real-rig flow a station engineer follows: ``arcal station init`` writes the template, the rig's
photos and alignments are put beside it (here the simulated station's, without its truth), and the
three calibration commands run on the folder, from anywhere."""

from __future__ import annotations

import json
import shutil

import pytest

from arcal.cli.main import main


def _toml_value(v) -> str:
    return json.dumps(v)


def _fill_template(rig, capture):
    """Fill ``arcal station init``'s template in ``rig`` with ``capture``'s photos and alignments (the
    alignments put in a sub-folder, named in the manifest)."""
    m = json.loads((capture / "manifest.json").read_text())
    for sub in ("intrinsics", "display"):
        for f in (capture / sub).iterdir():
            shutil.copy(f, rig / sub / f.name)
    (rig / "session2").mkdir()
    shutil.copy(capture / "alignments.csv", rig / "session2" / "al.csv")
    t = (rig / "manifest.toml").read_text()
    for old, new in (("intrinsics = []", 'intrinsics = "intrinsics/*.png"'),
                     ('# alignments = "alignments.csv"', 'alignments = "session2/al.csv"'),
                     ("[camera]\nwidth_px = 0\nheight_px = 0",
                      f"[camera]\nwidth_px = {m['camera']['width_px']}\nheight_px = {m['camera']['height_px']}"),
                     ("[display]\nwidth_px = 0\nheight_px = 0",
                      f"[display]\nwidth_px = {m['display']['width_px']}\nheight_px = {m['display']['height_px']}")):
        assert old in t, old
        t = t.replace(old, new)
    t += "\n[targets.display_pattern]\n" + "".join(f"{k} = {_toml_value(v)}\n"
                                                  for k, v in m["targets"]["display_pattern"].items())
    for v in m["display_views"]:
        t += "\n[[display_views]]\n" + "".join(f"{k} = {_toml_value(x)}\n" for k, x in v.items())
    (rig / "manifest.toml").write_text(t)


def test_a_filled_template_calibrates_end_to_end_from_anywhere(station_capture, tmp_path, monkeypatch, capsys):
    rig = tmp_path / "RIG"
    assert main(["station", "init", str(rig)]) == 0
    _fill_template(rig, station_capture)
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)
    capsys.readouterr()
    # the template's three commands, outputs written into the rig's folder, run from another folder
    assert main(["calibrate", "camera", "../RIG", "--out", "../RIG/station.cameramodel"]) == 0
    assert main(["calibrate", "display", "../RIG", "--camera", "../RIG/station.cameramodel",
                 "--out", "../RIG/display.json"]) == 0
    err0 = capsys.readouterr().err
    assert main(["calibrate", "spaam", "../RIG", "--display", "../RIG/display.json",
                 "--out", "../RIG/calibration.json", "--json"]) == 0
    out, err = capsys.readouterr()
    err = err0 + err
    # no provenance warning: the outputs written beside the capture do not change it, and the
    # recorded paths are found from the files' own folder
    assert "changed since" not in err and "no longer exists" not in err, err
    res = json.loads(out)
    truth = json.loads((station_capture / "truth.json").read_text())
    assert res["ipd_mm"] == pytest.approx(truth["user"]["ipd_m"] * 1e3, abs=1.0)
    cal = json.loads((rig / "calibration.json").read_text())
    assert cal["inputs"]["alignments"]["path"] == "session2/al.csv"  # the file the manifest names
    assert cal["inputs"]["display"]["path"] == "display.json"        # recorded from beside the file
    disp = json.loads((rig / "display.json").read_text())
    assert disp["inputs"]["captures"]["path"] == "." and disp["inputs"]["camera"]["path"] == "station.cameramodel"
    # read from a third folder: the recorded inputs are found and hash as recorded
    from arcal.calfile import load_calibration

    monkeypatch.chdir(tmp_path)
    assert load_calibration(rig / "calibration.json")["warnings"] == []


def test_a_manifest_naming_no_alignments_is_refused_naming_it(tmp_path, capsys):
    rig = tmp_path / "RIG"
    assert main(["station", "init", str(rig)]) == 0
    capsys.readouterr()
    assert main(["calibrate", "spaam", str(rig), "--out", str(tmp_path / "cal.json")]) == 2
    err = capsys.readouterr().err
    assert "manifest.toml" in err and "alignments" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "cal.json").exists()
