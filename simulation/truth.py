"""The simulated world of a capture, read back: ``truth.json`` -> the headset unit and the user (at
use) that ``arcal station simulate`` drew, for scoring a calibration against its own truth
(``arcal score --capture``). Truth is read here for scoring only; no measurement or prediction
reads it (tests perturb it and check that they do not move).
"""

from __future__ import annotations

import json
from pathlib import Path

from arcal.errors import InputError

__all__ = ["load_capture_truth", "check_calibration_from_capture"]


def load_capture_truth(folder):
    """``(headset, user, truth)`` of a simulated capture folder: the unit
    (:class:`arcal.profiles.HeadsetProfile`, ``truth.json`` ``headset_profile``), the user as scored
    (``user_profile``: after the headset's slip) and the truth dict."""
    from arcal.io import read_input_text, require_input_file
    from arcal.profiles import headset_from_dict, user_from_dict

    p = Path(folder) / "truth.json"
    if not Path(folder).is_dir():
        raise InputError("no such capture folder", source=str(folder), field="--capture")
    if not p.exists():
        raise InputError("has no truth.json: not a simulated capture (photos through a real headset are scored "
                         "with --images)", source=str(folder), field="--capture")
    require_input_file(p, field="--capture")
    try:
        truth = json.loads(read_input_text(p, field="--capture"))
    except json.JSONDecodeError as exc:
        raise InputError(f"not valid JSON ({exc})", source=str(p)) from None
    if not isinstance(truth, dict):
        raise InputError("must be a JSON object", source=str(p))
    for k in ("headset_profile", "user_profile"):
        if not isinstance(truth.get(k), dict):
            raise InputError("is missing (a capture from an arcal before the error budget: simulate it again)",
                             source=str(p), field=k)
    return (headset_from_dict(truth["headset_profile"], source=str(p)),
            user_from_dict(truth["user_profile"], source=str(p)), truth)


def check_calibration_from_capture(calibration: dict, folder, *, source: str) -> None:
    """Refuse a calibration (calibration.json's content) that was not made from this capture: its recorded alignments input
    (path and SHA-256, :func:`arcal.calfile.provenance`) must be the capture's alignments file."""
    from arcal.calfile import sha256_file
    from calibration.capture import load_capture

    cap = load_capture(folder, allow_missing_poses=True)
    if cap.alignments is None:
        raise InputError("has no alignments file to match the calibration against", source=str(folder),
                         field="--capture")
    inputs = calibration.get("inputs") or {}
    recorded = [v for k, v in inputs.items() if k.startswith("alignments") and isinstance(v, dict)]
    if not recorded:
        raise InputError("records no alignments input, so it cannot be matched to the capture", source=source,
                         field="inputs.alignments")
    want = sha256_file(cap.alignments)
    if not any(v.get("sha256") == want for v in recorded):
        raise InputError(f"was made from another capture: its alignments ({recorded[0].get('path')}) are not "
                         f"{cap.alignments}", source=source, field="inputs.alignments.sha256")
