"""SPAAM hard cases (issue 12): repeated alignments, nearly coplanar points, points behind the eye,
an unobservable nc. Each gives a right answer with an honest uncertainty, a warning, or a one-line
refusal; none gives a confident wrong answer.

Real data: Itoh & Klinker's sessions (tests/test_itoh.py says where they live)."""

import json
import os
from pathlib import Path

import numpy as np
import pytest

from arcal.cli.main import main
from arcal.errors import DegenerateError
from arcal.eye import EyeModel
from arcal.profiles import load_headset, load_user
from calibration.alignments import ITOH_2D, ITOH_3D, read_itoh_session
from simulation.users import simulate_alignments, spread_points
from calibration.spaam import (
    FULL_MAX_CONDITION,
    Alignments,
    dlt,
    fit_auto,
    fit_eye,
    fit_full,
    fit_gc_eye_nc,
    merge_duplicates,
    screen_from_projection,
)
from conftest import SHARED

ITOH = Path(os.environ.get("ARCAL_ITOH_DATA", SHARED / "data" / "itoh-hmd-calibration"))
HEADSET = load_headset("hololens1")
DISPLAY = HEADSET.true_display()
USER = load_user("atypical")
VIEWER = USER.viewer()


def _itoh(session="1", **kw):
    if not ITOH.is_dir():
        pytest.fail(f"the Itoh SPAAM dataset is not on this machine: expected it at {ITOH} (or set ARCAL_ITOH_DATA)")
    return read_itoh_session(ITOH / session, **kw)


def _write_itoh(folder: Path, q, X):
    folder.mkdir()
    np.savetxt(folder / ITOH_2D, q)
    np.savetxt(folder / ITOH_3D, X)
    return folder


def _run(capsys, argv):
    rc = main(argv)
    cap = capsys.readouterr()
    return rc, cap.out, cap.err


# -- repeated alignments ---------------------------------------------------------------------------


def test_six_alignments_repeated_four_times_give_no_confident_answer(capsys):
    """Repeated rows must not pass for data (unmerged they gave a confident wrong eye, -189 mm in z
    against the 20-alignment fit's +157.5 mm): merged to their 6 unique rows, which the full model
    refuses, as it refuses the 6 rows alone; a 7th unique alignment gives a fit with a warning and no leave-one-out."""
    al, _ = _itoh("1")
    rep = al.subset(np.tile(np.arange(6), 4))
    with pytest.raises(DegenerateError, match=r"exactly 6 alignments unique \(24 given"):
        fit_full(rep)
    with pytest.raises(DegenerateError, match="exactly 6 alignments: the full model is barely determined"):
        fit_full(al.subset(np.arange(6)))
    with pytest.raises(DegenerateError, match="no SPAAM model can be fitted"):
        fit_auto(rep)
    seven = fit_full(al.subset(np.r_[np.tile(np.arange(6), 4), 6]))
    assert seven.n == 7 and seven.n_given == 25 and seven.loo_rms_px is None
    assert any("merged into 7 unique" in w for w in seven.warnings)
    np.testing.assert_allclose(seven.eye_position_m, fit_full(al.subset(np.arange(7))).eye_position_m, atol=1e-9)
    # through the CLI: exit 2, one line
    q, X = al.q_px[np.tile(np.arange(6), 4)], al.X_m[np.tile(np.arange(6), 4)]
    import tempfile

    with tempfile.TemporaryDirectory() as td:
        d = _write_itoh(Path(td) / "rep", q, X)
        rc, out, err = _run(capsys, ["calibrate", "spaam", str(d), "--format", "itoh"])
    assert rc == 2 and out == "" and len(err.strip().splitlines()) == 1 and "24 given" in err


def test_tripled_session_equals_the_session():
    al, _ = _itoh("1")
    f1 = fit_full(al)
    f3 = fit_full(al.subset(np.tile(np.arange(len(al)), 3)))
    # before: LOO 3.59 -> 2.30 px and the sd halved
    assert f3.loo_rms_px == pytest.approx(f1.loo_rms_px, rel=1e-6)
    np.testing.assert_allclose(f3.eye_position_sd_m, f1.eye_position_sd_m, rtol=1e-6)
    assert f1.loo_rms_px == pytest.approx(3.595, abs=5e-3)


def test_near_duplicates_are_merged_and_averaged():
    rng = np.random.default_rng(0)
    al, _ = _itoh("2")
    idx = np.tile(np.arange(len(al)), 2)
    X = al.X_m[idx] + rng.uniform(-1e-4, 1e-4, size=(len(idx), 3))  # within 0.25 mm of each other
    q = al.q_px[idx] + rng.normal(0, 0.5, size=(len(idx), 2))
    u, msg = merge_duplicates(Alignments(q, X))
    assert len(u) == len(al) and msg and f"{len(al)} of {2 * len(al)}" in msg
    # the merged pixel is the mean of its two copies
    np.testing.assert_allclose(u.q_px, (q[: len(al)] + q[len(al):]) / 2, atol=1e-12)
    # points 1 mm apart are different alignments
    far = Alignments(al.q_px[idx], al.X_m[idx] + np.r_[np.zeros((len(al), 3)), np.full((len(al), 3), 1e-3)])
    assert len(merge_duplicates(far)[0]) == 2 * len(al)


def test_repeated_rows_with_display_do_not_make_auto_pick_full():
    """Issue 12: 6 unique rows x 3 with a display made auto pick full (eye 38.5 mm off) over eye."""
    al, _ = _itoh("1", rows_up=True)
    base, _ = _itoh("Base", rows_up=True)
    scr = screen_from_projection(fit_full(base, loo=False).P, width_px=1280, height_px=1024, distance_m=2.0)
    rep = al.subset(np.tile(np.arange(6), 3))
    best, fits, why = fit_auto(rep, screen=scr, eye="left", model=EyeModel())
    assert best.model != "full"
    assert "barely determined" in why["full"]


# -- nearly coplanar points ------------------------------------------------------------------------


def _plane(seed, thickness_m, noise_px=2.0):
    rng = np.random.default_rng(seed)
    X = spread_points(VIEWER, DISPLAY, "left", 20, [1.0], rng)
    X[:, 2] += rng.uniform(-thickness_m / 2, thickness_m / 2, len(X))
    return simulate_alignments(VIEWER, DISPLAY, "left", X, rng, noise_px=noise_px)


def test_plane_1e5_m_thick_is_refused_by_the_full_model():
    """A 10 um thick plane cannot give a full model (accepted, it put fx at 8 px and the eye 1.2 m off,
    with an sd 480 times too small)."""
    for seed in range(5):
        al = _plane(seed, 1e-5)
        with pytest.raises(DegenerateError, match="ill-conditioned"):
            fit_full(al)
        # the eye model (display known) still answers, with the lateral position right
        f = fit_eye(al, DISPLAY.left, loo=False)
        n0 = USER.model.offset_straight_m("left")
        assert np.abs(f.eye_position_m[:2] - n0[:2] - VIEWER.centers_m[0][:2]).max() < 3e-3


def test_condition_number_grows_as_the_points_flatten():
    conds = []
    for t in (0.3, 0.1, 0.03, 1e-2, 1e-3, 1e-5):
        al = _plane(1, t)
        conds.append(dlt(al.q_px, al.X_m)[1])
    assert all(b > a for a, b in zip(conds, conds[1:])), conds
    assert conds[0] < 10 and conds[-1] > FULL_MAX_CONDITION


def test_thin_but_accepted_planes_have_an_sd_that_covers_the_error():
    """3 cm thick at 1 m: the fits accepted have |error| within 3.5 sd on every axis (measured max
    2.65 sd over 20 seeds); the sd of z is centimetres, as the geometry allows."""
    z = []
    for seed in range(12):
        f = fit_full(_plane(seed, 0.03))
        z.append(np.abs(f.eye_position_m - VIEWER.centers_m[0]) / f.eye_position_sd_m)
    z = np.array(z)
    assert z.max() < 3.5, z.max(0)
    assert f.eye_position_sd_m[2] > 5e-3


# -- points behind the eye -------------------------------------------------------------------------


def test_itoh_points_reflected_through_the_eye_are_refused_by_the_reader(tmp_path, capsys):
    al, _ = _itoh("1")
    eye = fit_full(al, loo=False).eye_position_m
    X = al.X_m.copy()
    X[::2] = 2 * eye - X[::2]  # half reflected through the eye: they project to the same pixels
    d = _write_itoh(tmp_path / "half", al.q_px, X)
    rc, out, err = _run(capsys, ["calibrate", "spaam", str(d), "--format", "itoh"])
    assert rc == 2 and out == "" and len(err.strip().splitlines()) == 1
    assert ITOH_3D in err and "behind the viewer" in err and "z (column 3)" in err


def test_itoh_points_in_mm_are_refused(tmp_path, capsys):
    al, _ = _itoh("1")
    d = _write_itoh(tmp_path / "mm", al.q_px, al.X_m * 1e3)
    rc, _, err = _run(capsys, ["calibrate", "spaam", str(d), "--format", "itoh"])
    assert rc == 2 and "did you give mm" in err and len(err.strip().splitlines()) == 1


@pytest.mark.parametrize("which", ["half", "all"])
def test_fit_refuses_points_behind_the_eye_it_finds(which):
    """Past the readers (the library API): mirrored points fit with rms ~ 0; the fit refuses them."""
    al, _ = _itoh("1")
    eye = fit_full(al, loo=False).eye_position_m
    X = al.X_m.copy()
    sl = slice(None, None, 2) if which == "half" else slice(None)
    X[sl] = 2 * eye - X[sl]
    with pytest.raises(DegenerateError, match="behind the fitted eye|not at least 5 cm in front"):
        fit_full(Alignments(al.q_px, X))


# -- nc that the data cannot constrain --------------------------------------------------------------


def test_gc_eye_nc_is_bounded_and_says_what_cannot_be_constrained(capsys):
    """nc stays within its range, and the refusal says what the alignments cannot constrain (not a
    fixation point at the eye with nc of a metre)."""
    rc, out, err = _run(capsys, ["calibrate", "spaam", str(ITOH / "1"), "--format", "itoh", "--rows-up",
                                 "--display", str(ITOH / "Base"), "--model", "gc-eye-nc"])
    assert rc == 2 and len(err.strip().splitlines()) == 1
    # refused before the fit (nc's half-width at the gc-eye solution) or by it (nc at a bound of its range)
    assert "cannot constrain nc" in err and ("bound" in err or "half-width" in err) and "fixating another point" in err
    assert "fixation point at the eye" not in err
    al, _ = _itoh("1", rows_up=True)
    base, _ = _itoh("Base", rows_up=True)
    scr = screen_from_projection(fit_full(base, loo=False).P, width_px=1280, height_px=1024, distance_m=2.0)
    f = fit_gc_eye_nc(al, scr, "left", EyeModel(), refuse=False, loo=False)
    assert 0.1e-3 <= f.nc_m <= 20e-3  # kept in its range
    # the fit itself, where the check before it is skipped, refuses these alignments too
    lo, hi = f.nc_ci_m
    assert f.nc_m <= 0.1e-3 * 1.001 or f.nc_m >= 20e-3 * 0.999 or (hi - lo) / 2 > 2e-3 or lo <= 0


def test_one_line_errors_for_degenerate_spaam_input(tmp_path, capsys):
    """A plane through the CLI: exit 2, one line naming the file, nothing written."""
    al = _plane(0, 1e-5)
    rows = ["eye,u_px,v_px,x_m,y_m,z_m"] + [f"left,{q[0]},{q[1]},{x[0]},{x[1]},{x[2]}" for q, x in zip(al.q_px, al.X_m)]
    p = tmp_path / "plane.csv"
    p.write_text("\n".join(rows) + "\n")
    out = tmp_path / "cal.json"
    rc, so, err = _run(capsys, ["calibrate", "spaam", str(p), "--model", "full", "--out", str(out)])
    assert rc == 2 and so == "" and len(err.strip().splitlines()) == 1
    assert str(p) in err and "ill-conditioned" in err
    assert not out.exists()
    # the JSON of a good run states the counts before and after merging
    rep = tmp_path / "rep.csv"
    al1, _ = _itoh("1")
    idx = np.tile(np.arange(len(al1)), 2)
    rep.write_text("eye,u_px,v_px,x_m,y_m,z_m\n" + "".join(
        f"left,{q[0]},{q[1]},{x[0]},{x[1]},{x[2]}\n" for q, x in zip(al1.q_px[idx], al1.X_m[idx])))
    rc, so, _ = _run(capsys, ["calibrate", "spaam", str(rep), "--model", "full", "--json"])
    e = json.loads(so)["eyes"]["left"]
    assert rc == 0 and e["n_alignments"] == len(al1) and e["n_alignments_given"] == 2 * len(al1)
