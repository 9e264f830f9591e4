"""File-format hard cases: the calibration file has one writer and one reader that agree,
provenance is checked against the inputs given, camera models make physical sense, and every
plausibility range refuses what lies outside it, naming the file and field."""

import json
import math
import warnings

import numpy as np
import pytest

from arcal import limits
from arcal.calfile import (CALIBRATION_VERSION, calibration_record, check_provenance, display_record,
                           load_calibration, load_display, tool_version, write_calibration, write_display)
from arcal.display import Display, VirtualScreen
from arcal.errors import ArcalWarning, InputError
from arcal.eye import EyeModel


def _display(distance_m=1.8, sep_m=0.063):
    return Display(*(VirtualScreen.facing([sx * sep_m / 2, 0.01, -distance_m], width_px=1268, height_px=720,
                                          pitch_m=0.0013 * distance_m / 2) for sx in (-1, 1)))


def _result(centers):
    return {"model": "eye", "warnings": [], "ipd_mm": 63.0,
            "eyes": {e: {"model": "eye", "rotation_center_m": c, "eye_position_m": c - [0, 0, 0.007]}
                     for e, c in zip(("left", "right"), centers)}}


CENTERS = np.array([[-0.0315, 0.002, 0.0071], [0.0318, 0.001, 0.0075]])


def test_the_writer_and_the_reader_agree(tmp_path):
    (tmp_path / "al.csv").write_text("eye,u_px,v_px,x_m,y_m,z_m\n")
    disp = _display()
    model = EyeModel(nc_m=6.5e-3, alpha_nasal_rad=math.radians(4.0), alpha_inferior_rad=math.radians(2.0))
    rec = calibration_record(_result(CENTERS), display=disp, eye_model=model, inputs={"alignments": tmp_path / "al.csv"})
    write_calibration(tmp_path / "cal.json", rec)
    raw = json.loads((tmp_path / "cal.json").read_text())
    assert raw["arcal"] == "calibration" and raw["version"] == CALIBRATION_VERSION == 2
    assert raw["model"] == ["eye"]  # always a list, even for one model
    assert raw["eye_model"]["alpha_deg"] == pytest.approx([4.0, 2.0])  # the fits' alpha, not a constant
    with warnings.catch_warnings(record=True) as record:
        warnings.simplefilter("always")
        cal = load_calibration(tmp_path / "cal.json")
    assert [str(w.message) for w in record if issubclass(w.category, ArcalWarning)] == []  # same version, inputs unchanged
    np.testing.assert_allclose(cal["centers_m"], CENTERS, rtol=0, atol=1e-15)
    assert cal["nc_m"] == pytest.approx(6.5e-3) and cal["alpha_rad"] == pytest.approx((math.radians(4), math.radians(2)))
    for e in ("left", "right"):
        np.testing.assert_allclose(cal["display"].screen(e).center_m, disp.screen(e).center_m, atol=1e-15)
        assert cal["display"].screen(e).pitch_m == pytest.approx(disp.screen(e).pitch_m, rel=1e-15)
    assert raw["inputs"]["alignments"]["path"] == str(tmp_path / "al.csv")


def test_a_given_input_must_hash_as_recorded(tmp_path):
    (tmp_path / "a.csv").write_text("1\n")
    (tmp_path / "b.csv").write_text("2\n")
    rec = calibration_record(_result(CENTERS), display=_display(), eye_model=EyeModel(), inputs={"alignments": tmp_path / "a.csv"})
    write_calibration(tmp_path / "cal.json", rec)
    with pytest.raises(InputError, match=r"cal\.json: inputs\.alignments\.sha256: recorded alignments .* made from other"):
        load_calibration(tmp_path / "cal.json", given={"alignments": tmp_path / "b.csv"})
    load_calibration(tmp_path / "cal.json", given={"alignments": tmp_path / "a.csv"})  # the same file: accepted
    # changed on disk since: accepted with a warning that says which input and how
    (tmp_path / "a.csv").write_text("changed\n")
    with pytest.warns(ArcalWarning, match=r"inputs\.alignments: .*a\.csv changed since"):
        load_calibration(tmp_path / "cal.json")


def test_another_arcal_version_is_named(tmp_path):
    d = {"arcal_version": "9.9.9", "inputs": {}}
    with pytest.warns(ArcalWarning, match=rf"written by arcal 9\.9\.9, this is arcal {tool_version()}"):
        notes = check_provenance(d, source="x.json")
    assert len(notes) == 1


@pytest.mark.parametrize("version, match", [(3, "newer arcal"), (True, "whole number"), (0, "unsupported version")])
def test_format_versions_this_arcal_cannot_read(tmp_path, version, match):
    rec = calibration_record(_result(CENTERS), display=_display(), eye_model=EyeModel(), inputs={})
    rec["version"] = version
    (tmp_path / "cal.json").write_text(json.dumps(json.loads(json.dumps(rec, default=lambda o: o.tolist()))))
    with pytest.raises(InputError, match=rf"cal\.json: version: .*{match}"):
        load_calibration(tmp_path / "cal.json")


def test_a_deeply_nested_json_is_one_error(tmp_path):
    (tmp_path / "deep.json").write_text("[" * 200_000 + "]" * 200_000)
    with pytest.raises(InputError, match=r"deep\.json: not valid JSON"):
        load_display(tmp_path / "deep.json")


def test_the_display_writer_refuses_what_the_reader_would(tmp_path):
    rec = display_record({"eyes": {"left": {"center_m": [-0.03, 0, 1.8], "R_head_screen": np.diag([1.0, -1, -1]),
                                            "width_px": 1268, "height_px": 720, "pitch_m": 0.0012},
                                   "right": {"center_m": [0.03, 0, -1.8], "R_head_screen": np.diag([1.0, -1, -1]),
                                             "width_px": 1268, "height_px": 720, "pitch_m": 0.0012}}}, inputs={})
    with pytest.raises(InputError, match=r"d\.json: eyes\.left\.center_m: .*behind the viewer"):
        write_display(tmp_path / "d.json", rec)
    assert list(tmp_path.iterdir()) == []


def test_camera_models_are_checked_for_physical_sense(tmp_path):
    import mrcal

    from calibration.camera import load_cameramodel

    good = mrcal.cameramodel(intrinsics=("LENSMODEL_OPENCV4", np.array([1210.0, 1208.0, 639.5, 479.5, -0.1, 0.02, 0, 0])),
                             imagersize=(1280, 960))
    good.write(str(tmp_path / "good.cameramodel"))
    m = load_cameramodel(tmp_path / "good.cameramodel")
    np.testing.assert_array_equal(m.intrinsics()[1], good.intrinsics()[1])
    bad = mrcal.cameramodel(intrinsics=("LENSMODEL_OPENCV4", np.array([-1210.0, -1208.0, 639.5, 479.5, 0, 0, 0, 0])),
                            imagersize=(1280, 960))
    bad.write(str(tmp_path / "neg.cameramodel"))
    with pytest.raises(InputError, match=r"neg\.cameramodel: intrinsics\[0\]: fx = -1210 px: a focal length must be positive"):
        load_cameramodel(tmp_path / "neg.cameramodel")


@pytest.mark.parametrize("name", sorted(limits.ALL))
def test_every_plausibility_range_refuses_what_lies_outside(name):
    r = limits.ALL[name]
    assert r.lo < r.hi
    assert r.check(r.lo, source="f", field="k") == r.lo and r.check(r.hi, source="f", field="k") == r.hi
    span = r.hi - r.lo
    for bad in (r.lo - 1e-6 * span - 1e-12, r.hi + 1e-6 * span + 1e-12, math.nan, math.inf, -math.inf, True, "1", None):
        with pytest.raises(InputError, match=r"^f: k: "):
            r.check(bad, source="f", field="k")
