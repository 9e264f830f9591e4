"""The real SPAAM data of Itoh & Klinker (../shared/data/itoh-hmd-calibration, MIT licence).

The data are read from the shared folder beside the checkout (CI has it), or from the folder that
ARCAL_ITOH_DATA names. Where it is absent these tests fail with a message that says so and where
to put it: no skip, so that a missing dataset can never pass unnoticed.
"""

import json
import os
from pathlib import Path

import numpy as np
import pytest

from arcal.cli.main import main
from calibration.alignments import read_itoh_session
from calibration.spaam import fit_full, reprojection_rms_px
from conftest import SHARED

ITOH = Path(os.environ.get("ARCAL_ITOH_DATA", SHARED / "data" / "itoh-hmd-calibration"))
SESSIONS = ["Base"] + [str(i) for i in range(1, 11)]


def _need_data():
    if not ITOH.is_dir():
        pytest.fail(f"the Itoh SPAAM dataset is not on this machine: expected it at {ITOH} "
                    "(../shared/data/itoh-hmd-calibration beside the checkout, or set ARCAL_ITOH_DATA)")


@pytest.mark.parametrize("session", SESSIONS)
def test_full_model_fits_at_least_as_well_as_ubitrack(session):
    _need_data()
    al, P_ub = read_itoh_session(ITOH / session)
    f = fit_full(al)
    ub = reprojection_rms_px(P_ub, al.q_px, al.X_m)
    assert f.rms_px <= ub + 1e-9
    assert 1.5 < f.rms_px < 5.0  # a real user's alignments: a few pixels
    # the dataset's pixel rows count upwards: fy < 0 with a proper rotation
    assert f.K[1, 1] < 0 < f.K[0, 0] and np.linalg.det(f.R) == pytest.approx(1.0)


def test_cli_itoh_json(capsys):
    _need_data()
    rc = main(["calibrate", "spaam", str(ITOH / "1"), "--format", "itoh", "--model", "full", "--json"])
    out = json.loads(capsys.readouterr().out)
    assert rc == 0
    e = out["eyes"]["left"]
    assert set(e) >= {"P", "eye_position_m", "rms_px", "loo_rms_px", "condition_number"}
    assert e["rms_px"] <= e["ubitrack_rms_px"]
    assert np.array(e["P"]).shape == (3, 4)
    assert "ipd_mm" not in out  # one eye only
