"""Writing an evaluation report folder: report.json, report.html (and the plots inside it)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from arcal.io import to_jsonable
from arcal.pipeline.evaluate import Evaluation
from arcal.report.html import plots_png, render_html

__all__ = ["write_report", "summary_sentence"]


def summary_sentence(records) -> str:
    by = {(r["mode"], r["depth_m"]): r for r in records}
    depths = sorted({r["depth_m"] for r in records})
    parts = []
    for d in depths:
        rs = [r for r in records if r["depth_m"] == d]
        best = min(rs, key=lambda r: r["disparity_error_arcmin"])
        worst = max(rs, key=lambda r: r["disparity_error_arcmin"])
        parts.append(f"at {d:g} m {best['mode']} {best['disparity_error_arcmin']:.2f} arcmin "
                     f"({best['jnd']:.2g} JND) vs {worst['mode']} {worst['disparity_error_arcmin']:.2f}")
    extra = ""
    if ("gaze-contingent", depths[0]) in by and ("fine-tuned", depths[0]) in by:
        g, f = by[("gaze-contingent", depths[0])], by[("fine-tuned", depths[0])]
        extra = (f" Gaze-contingent rendering cuts the disparity error at {depths[0]:g} m from "
                 f"{f['disparity_error_arcmin']:.2f} to {g['disparity_error_arcmin']:.2f} arcmin.")
    return "Disparity error, best and worst mode per depth: " + "; ".join(parts) + "." + extra


def write_report(folder: Path, ev: Evaluation, *, setup: dict, timings_s: dict, mode_notes: dict,
                 extra: dict | None = None) -> dict:
    """Write report.json and report.html into ``folder`` (a folder being built atomically)."""
    results = []
    for r in ev.records:
        rec = {k: v for k, v in r.items() if k not in ("eye_points_m",)}
        rec["eye_points_m"] = np.asarray(r["eye_points_m"]).tolist()
        results.append(rec)
    report = {"arcal": "report", "version": 1, "summary": summary_sentence(ev.records), "setup": setup,
              "results": results, "timings_s": {**timings_s, **ev.timings_s}, "mode_notes": mode_notes,
              "display_arcmin_per_px": ev.display_arcmin_per_px}
    if extra:
        report.update(extra)
    (folder / "report.json").write_text(json.dumps(to_jsonable(report), indent=1, allow_nan=False) + "\n")
    plots = plots_png(ev.records)
    (folder / "plots.png").write_bytes(plots)
    (folder / "report.html").write_text(render_html(to_jsonable(report), plots=plots, pictures=ev.pictures),
                                        encoding="utf-8")
    return report
