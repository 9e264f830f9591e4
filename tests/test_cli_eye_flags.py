"""``--nc`` and ``--alpha``: one reader (arcal.cli.common.eye_model_from_flags) for every command
that takes them, nc and alpha both checked against arcal.limits."""

import math

import pytest

from arcal.cli.common import alpha_from_flag, eye_model_from_flags, nc_from_flag
from arcal.cli.main import main
from arcal.errors import InputError


def test_the_reader_checks_nc_and_alpha_alike():
    m = eye_model_from_flags("6.2mm", "4deg,2deg")
    assert m.nc_m == pytest.approx(6.2e-3)
    assert (m.alpha_nasal_rad, m.alpha_inferior_rad) == pytest.approx((math.radians(4), math.radians(2)))
    assert nc_from_flag("7.29mm") == pytest.approx(7.29e-3)
    assert alpha_from_flag("5deg,3deg") == pytest.approx((math.radians(5), math.radians(3)))
    for nc, alpha, flag in [("25mm", "5deg,3deg", "--nc"), ("-1mm", "5deg,3deg", "--nc"), ("7.29", "5deg,3deg", "--nc"),
                            ("7.29mm", "45deg,3deg", "--alpha"), ("7.29mm", "5deg,-30deg", "--alpha"),
                            ("7.29mm", "5deg", "--alpha"), ("7.29mm", "5,3", "--alpha")]:
        with pytest.raises(InputError) as exc:
            eye_model_from_flags(nc, alpha)
        assert exc.value.field == flag, (nc, alpha)


@pytest.mark.parametrize("args, flag", [
    (["calibrate", "spaam", "nothere.csv", "--alpha", "45deg,3deg"], "--alpha"),
    (["calibrate", "spaam", "nothere.csv", "--nc", "25mm"], "--nc"),
    (["predict", "eyes", "--fixation=0,0,-1m", "--alpha", "45deg,3deg"], "--alpha"),
    (["noparallax", "simulate", "--out", "sim.csv", "--nc", "25mm"], "--nc"),
    (["noparallax", "simulate", "--out", "sim.csv", "--nc", "0mm"], "--nc"),
])
def test_every_command_refuses_the_same_way(tmp_path, monkeypatch, capsys, args, flag):
    monkeypatch.chdir(tmp_path)
    assert main(args) == 2
    err = capsys.readouterr().err
    assert err.startswith("arcal: error:") and err.count("\n") == 1 and flag in err, err
    assert list(tmp_path.iterdir()) == []
