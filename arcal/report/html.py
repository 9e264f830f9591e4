"""The evaluation report page: ``report.html``, self-contained (figures and pictures as embedded
PNG), laid out for a 1280 px window and for printing to PDF (A4).

Order: the verdict, a summary, the set-up, the calibration's quality, the results, the plots, the
eye camera's pictures, the timings, and the provenance at the foot.
"""

from __future__ import annotations

import base64
import html
import io
import math

from arcal.report.plots import MODE_COLORS, results_png

__all__ = ["plots_png", "render_html", "annotate_picture", "PICTURE_TILE_PX"]

PICTURE_TILE_PX = 110  # arcal.pipeline.mode_scoring._picture: tiles of 110 px, 4 px apart (view, zoom per eye)
_TILE_STEP_PX = PICTURE_TILE_PX + 4

plots_png = results_png  # the former name


def _b64(png: bytes) -> str:
    return "data:image/png;base64," + base64.b64encode(png).decode("ascii")


def _e(x) -> str:
    return html.escape(str(x))


def _num(v, digits: int = 3) -> str:
    """A number for a person: significant digits, no float noise, '-' for missing."""
    if v is None:
        return "–"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if not math.isfinite(v):
            return "–"
        if v == 0:
            return "0"
        if abs(v) >= 10 ** digits:
            return f"{v:.0f}"
        return f"{v:.{digits}g}"
    if isinstance(v, (list, tuple)):
        return ", ".join(_num(x, digits) for x in v)
    return str(v)


def _table(rows, headers, *, cls: str = "", raw_cols=()) -> str:
    h = "".join(f"<th>{_e(x)}</th>" for x in headers)
    body = ""
    for r in rows:
        cells = ""
        for i, c in enumerate(r):
            cells += f"<td>{c}</td>" if i in raw_cols else f"<td>{_e(_num(c))}</td>"
        body += f"<tr>{cells}</tr>"
    return f"<table class='{cls}'><thead><tr>{h}</tr></thead><tbody>{body}</tbody></table>"


def _fig(png: bytes | None, alt: str, caption: str = "") -> str:
    if not png:
        return ""
    cap = f"<figcaption>{caption}</figcaption>" if caption else ""
    return f"<figure><img alt='{_e(alt)}' src='{_b64(png)}'>{cap}</figure>"


# -- the pictures ------------------------------------------------------------------------------------


def _nice_bar(arcmin_across: float) -> float:
    """A round scale-bar length (arcmin) of about a quarter of a tile."""
    target = arcmin_across / 4
    for v in (0.5, 1, 2, 5, 10, 20, 50, 100):
        if v >= target:
            return float(v)
    return 100.0


def annotate_picture(png: bytes, zoom_arcmin: float | None) -> tuple[bytes, float | None]:
    """Draw a scale bar on each zoom tile (tiles 2 and 4) of an evaluation picture; returns the new
    PNG and the bar's length in arcmin (None when the zoom's scale is unknown)."""
    if not zoom_arcmin:
        return png, None
    import numpy as np
    from PIL import Image, ImageDraw

    im = Image.open(io.BytesIO(png)).convert("RGB")
    bar = _nice_bar(zoom_arcmin)
    px = bar / zoom_arcmin * PICTURE_TILE_PX
    draw = ImageDraw.Draw(im)
    for tile in (1, 3):
        x0 = tile * _TILE_STEP_PX + 6
        if x0 + px > im.width:
            continue
        y = PICTURE_TILE_PX - 8
        draw.rectangle([x0 - 2, y - 3, x0 + px + 2, y + 3], fill=(255, 255, 255))
        draw.rectangle([x0, y - 1, x0 + px, y + 1], fill=(0, 0, 0))
    buf = io.BytesIO()
    im.save(buf, format="PNG")  # zlib level 6: optimize=True costs several times the time for a few % smaller
    del np
    return buf.getvalue(), bar


def _pictures_html(recs, pictures, zoom_arcmin, arcmin_per_display_px) -> str:
    if not pictures:
        return ""
    modes = list(dict.fromkeys(r["mode"] for r in recs))
    depths = sorted({r["depth_m"] for r in recs})
    by = {(r["mode"], r["depth_m"]): r for r in recs}
    out = ""
    for d in depths:
        cells = ""
        for m in modes:
            r = by.get((m, d))
            p = pictures.get((m, d))
            if p is None:
                why = (r or {}).get("unscored_reason") or "no picture: no feature was found in the eye camera's images"
                cells += (f"<div class='pic'><div class='pichead'>{_e(m)}</div><div class='nopic'>{_e(why)}</div></div>")
                continue
            za = (zoom_arcmin or {}).get(float(d))
            png, bar = annotate_picture(p, za)
            mis = {e: r.get(f"misalignment_{e}_arcmin") if r else None for e in ("left", "right")}
            scale = f"bar {bar:g}′, tile {za:.0f}′ across" if bar else "scale unknown"
            caps = (f"<span>left eye</span><span>left zoom: <b>{_num(mis['left'], 2)}′</b><br>{scale}</span>"
                    f"<span>right eye</span><span>right zoom: <b>{_num(mis['right'], 2)}′</b><br>{scale}</span>")
            cells += (f"<div class='pic'><div class='pichead' style='border-color:{_css_color(m)}'>{_e(m)} · "
                      f"|disparity error| {_num(r.get('disparity_error_arcmin') if r else None, 2)}′</div>"
                      f"<img alt='{_e(m)} at {d:g} m: eye camera views and zooms' src='{_b64(png)}'>"
                      f"<div class='piccap'>{caps}</div></div>")
        out += f"<h3>Target at {d:g} m</h3><div class='picgrid'>{cells}</div>"
    return (f"<h2 id='pictures'>What the eye camera sees</h2><p>Per mode: each eye's view of the card, and a zoom on "
            f"its top-left dot with a scale bar (′ = arcmin; one display pixel is {_num(arcmin_per_display_px, 3)}′) "
            f"and that eye's mean misalignment over the card's features. The physical card is seen through the "
            f"display (times its transmittance) plus the display's light: a perfect overlay sits exactly on the "
            f"card's dot; a misaligned one shows beside it.</p>{out}")


def _css_color(mode: str) -> str:
    """The mode's plot colour (:data:`arcal.modes.MODES`) as CSS, grey for a mode it does not know."""
    from matplotlib.colors import to_hex

    colour = MODE_COLORS.get(mode)
    return to_hex(colour) if colour else "#888"


# -- sections ----------------------------------------------------------------------------------------


def _interval(v, iv, digits=2) -> str:
    if not iv or iv[0] == iv[1]:
        return _e(_num(v, digits))
    return f"{_e(_num(v, digits))} <span class='iv'>[{_e(_num(iv[0], digits))}, {_e(_num(iv[1], digits))}]</span>"


def _st(status: str) -> str:
    return f"<span class='st {_e(status.replace(' ', ''))}'>{_e(status)}</span>"


def _signoff_html(report: dict) -> str:
    """The sign-off: the unit's verdicts (within tolerance; registration by the station camera) and
    the wearer's, apart (report.json ``verdicts``)."""
    v = report.get("verdicts")
    if not v:
        return ""
    u, w = v["unit"], v["wearer"]
    t, r = u["tolerance"], u["registration"]
    serial = report.get("unit_serial")
    parts = [f"<section class='verdictbox'><h2 id='signoff'>Sign-off{' of unit ' + _e(serial) if serial else ''}</h2>"]
    # the unit: within tolerance
    parts.append(f"<h3>The unit: within tolerance {_st(t['verdict'])}</h3>")
    if t.get("reason"):
        parts.append(f"<p>{_e(t['reason'])}</p>")
    if t.get("parameters"):
        rows = [[_e(p["name"]), f"{_num(p['departure'], 3)} {_e(p['unit'])}",
                 f"[{_num(p['ci95'][0], 3)}, {_num(p['ci95'][1], 3)}]", f"{_num(p['limit'], 3)}", _st(p["verdict"])]
                for p in t["parameters"]]
        parts.append(_table(rows, ["parameter", "departure from the datasheet", "95 % interval", "limit (±)", "verdict"],
                            raw_cols=(4,)))
        j = t["joint"]
        parts.append(f"<p>Jointly: chi-square {j['statistic']:.1f} on {j['dof']} parameters (limit {j['threshold']:.1f}). "
                     f"{_e(t['criterion'])}.</p>")
    # the unit: registration
    parts.append(f"<h3>The unit: registration {_st(r['verdict'])}</h3>")
    if r.get("reason"):
        parts.append(f"<p>{_e(r['reason'])}</p>")
    if r.get("records"):
        rows = [[_num(x["depth_m"]), _interval(x["misalignment_arcmin"], x["misalignment_ci95_arcmin"]),
                 _num(x["p95_arcmin"]), f"{x['n_targets']} / {x['n_positions']}", _st(x["status"])] for x in r["records"]]
        parts.append(_table(rows, ["depth (m)", "RMS misalignment (arcmin)", "p95 (arcmin)", "targets / positions",
                                   "verdict"], raw_cols=(1, 4)))
        parts.append(f"<p>Display file: {_e(r.get('display', ''))}. {_e(r['criterion'])}.</p>")
    # the wearer
    parts.append(f"<h3>The wearer {_st(w['verdict'])}</h3>")
    if w.get("reason"):
        parts.append(f"<p>{_e(w['reason'])}</p>")
    if w.get("records"):
        rows = [[_num(x["depth_m"]), _interval(x["disparity_error_arcmin"], x["disparity_error_ci95_arcmin"]),
                 _num(x["jnd"]), _interval(x["misalignment_left_arcmin"], x["misalignment_left_ci95_arcmin"]),
                 _interval(x["misalignment_right_arcmin"], x["misalignment_right_ci95_arcmin"]), _st(x["status"])]
                for x in w["records"]]
        parts.append(_table(rows, ["depth (m)", "predicted |disparity error| (arcmin)", "JND",
                                   "misalignment left (arcmin)", "misalignment right (arcmin)", "verdict"],
                            raw_cols=(1, 3, 4, 5)))
        parts.append(f"<p>{_e(w['criterion'])}" + (" The near-field step was made." if w.get("near_field") else
                                                   " No near-field step was made.") + "</p>")
    redo = [(what, x["redo"]) for what, x in (("unit tolerance", t), ("registration", r), ("wearer", w)) if x.get("redo")]
    if redo:
        parts.append("<p><b>What to redo:</b></p><ul>" + "".join(f"<li><b>{_e(a)}</b>: {_e(b)}</li>" for a, b in redo)
                     + "</ul>")
    parts.append("</section>")
    return "".join(parts)


def _verdict_html(v: dict, *, signed_off: bool = False) -> str:
    if not v:
        return ""
    overall = v["overall"]
    rows = []
    for x in v["depths"]:
        if x["status"] == "not scored":
            rows.append([_num(x["depth_m"]), f"<i>not scored: {_e(x.get('reason', ''))}</i>", "", "", "",
                         "<span class='st notscored'>not scored</span>"])
            continue
        rows.append([_num(x["depth_m"]),
                     _interval(x["disparity_error_arcmin"], x["disparity_interval_arcmin"]),
                     _interval(x["jnd"], x["jnd_interval"]),
                     _interval(x["misalignment_left_arcmin"], x["misalignment_left_interval_arcmin"]),
                     _interval(x["misalignment_right_arcmin"], x["misalignment_right_interval_arcmin"]),
                     f"<span class='st {x['status']}'>{_e(x['status'])}</span>"
                     + (f"<br><small>{_e(x['reason'])}</small>" if x.get("reason") else "")])
    table = _table(rows, ["depth (m)", "|disparity error| (arcmin)", "disparity error (JND)",
                          "misalignment left (arcmin)", "misalignment right (arcmin)", "verdict"],
                   cls="verdict", raw_cols=(1, 2, 3, 4, 5))
    modes = {m: {float(d): st for d, st in by_d.items()} for m, by_d in v.get("modes", {}).items()}
    depths = sorted({d for m in modes.values() for d in m})
    mrows = [[f"<b>{_e(m)}</b>"] + [f"<span class='st {modes[m].get(d, '')}'>{_e(modes[m].get(d, '–'))}</span>"
                                     for d in depths] for m in modes]
    matrix = _table(mrows, ["mode"] + [f"{d:g} m" for d in depths], cls="matrix", raw_cols=tuple(range(len(depths) + 1)))
    scorer = v.get("scorer")
    scorer_txt = ("the analytic scorer (projection through the true display; no rendering: this report was made with "
                  "--analytic-only)" if scorer == "analytic" else
                  "the rendered scorer (pyrender images of the eye camera, OpenCV dot detection)")
    title = "Scored in this simulated world (point values)" if signed_off else "Verdict"
    versus = v.get("versus_signoff") or []
    versus_html = ("<p><b>Where the table and the sign-off disagree:</b></p><ul>" +
                   "".join(f"<li>{_e(x)}</li>" for x in versus) + "</ul>") if versus else ""
    return (f"<section class='verdictbox {overall.replace(' ', '')}'><h2 id='verdict'>{title}: "
            f"<span class='st {overall.replace(' ', '')}'>{_e(overall.upper())}</span></h2>{versus_html}"
            f"<p><b>Judged:</b> the <b>{_e(v['mode'])}</b> mode ({_e(v['mode_reason'])}). "
            f"<b>Tolerance:</b> {_e(v['criterion'])}. <b>Interval:</b> {_e(v['interval_source'])}. "
            f"<b>Measured by</b> {_e(scorer_txt)}.</p>{table}"
            f"<details open><summary>Every mode on its point values (for comparison)</summary>{matrix}</details></section>")


_SETUP_LABELS = {
    "headset": ("headset profile", ""), "user": ("user profile", ""), "user_ipd_mm": ("user IPD", "mm"),
    "user_nc_mm": ("user no-parallax distance nc", "mm"), "user_alpha_deg": ("user visual-axis angles α (nasal, inferior)", "deg"),
    "device_ipd_setting_mm": ("device IPD setting", "mm"), "datasheet_display_distance_m": ("datasheet display distance", "m"),
    "true_display_distance_m": ("simulated unit's true display distance (left, right)", "m"),
    "tracker_noise_deg": ("eye-tracker noise (1 sd per axis)", "deg"), "tracker_latency_ms": ("eye-tracker latency", "ms"),
    "scene": ("scene", ""),
}


def _setup_html(setup: dict) -> str:
    rows = []
    for k, val in setup.items():
        label, unit = _SETUP_LABELS.get(k, (k.replace("_", " "), ""))
        rows.append([label, _num(val, 4) + (f" {unit}" if unit else "")])
    return f"<h2 id='setup'>Set-up</h2>{_table(rows, ['item', 'value'], cls='kv')}"


def _quality_html(q: dict, report: dict) -> str:
    if not q:
        return ""
    parts = ["<h2 id='quality'>Calibration quality</h2>"]
    if q.get("missing"):
        parts.append(f"<p class='note'>Not found beside this report (so not shown): {_e(', '.join(q['missing']))}.</p>")
    for n in q.get("notes") or []:
        parts.append(f"<p class='note'>{_e(n)}</p>")
    cam = q.get("camera")
    if cam and cam.get("note"):
        parts.append(f"<h3>Camera</h3><p>{_e(cam['note'])}</p>")
    elif cam:
        rows = [["lens model", cam["lensmodel"]], ["corners used", cam["n_corners"]],
                ["outliers set aside", cam["n_outliers"]], ["board corners not detected", cam.get("n_not_detected")], ["RMS residual per point (2-D length)", f"{_num(cam.get('rms_px_per_point'))} px "
                 f"({_num(cam['rms_px_per_axis'])} px per axis)"],
                ["worst residual", f"{_num(cam['worst_residual_px'])} px"],
                ["fx, fy, cx, cy", f"{_num(cam['intrinsics'][:4], 6)} px"],
                [f"projection uncertainty at {_num(cam['uncertainty_distance_m'])} m",
                 f"median {_num(cam['uncertainty_median_px'])} px, worst {_num(cam['uncertainty_worst_px'])} px (1 sd)"]]
        parts.append("<h3>Camera (mrcal)</h3>" + _table(rows, ["quantity", "value"], cls="kv")
                     + _fig(cam.get("_png_residuals"), "camera residual vector field and histogram",
                            "Reprojection residuals of every board corner: arrows magnified, colour the magnitude; "
                            "their distribution beside. Structure in the arrows would mean a lens model that does not fit.")
                     + _fig(cam.get("_png_uncertainty"), "camera projection uncertainty map",
                            "mrcal's projection uncertainty over the image: how far a projection could move given the "
                            "calibration's noise. It grows where the boards did not reach."
                            + (f" {cam['uncertainty_grid_blanked']} grid point(s) where mrcal returned no value or an "
                               "isolated spike (several times all eight neighbours) are left blank."
                               if cam.get("uncertainty_grid_blanked") else "")))
    disp = q.get("display")
    if disp:
        rows = [[e, _num(x.get("distance_m"), 5), _num(x.get("distance_sd_m", 0) * 1e3), _num(x.get("pitch_m", 0) * 1e3, 5),
                 _num(x.get("rms_px")), x.get("n_points"), x.get("n_views")] for e, x in disp["eyes"].items()]
        parts.append("<h3>Display</h3>" + _table(rows, ["eye", "d (m)", "sd (mm)", "pitch (mm)", "RMS (camera px)",
                                                       "corners", "views"])
                     + f"<p>Display distance {_num(disp.get('distance_m'), 5)} m ± {_num((disp.get('distance_sd_m') or 0) * 1e3)} mm "
                       f"(1 sd); screen centres {_num(disp.get('center_separation_mm'), 4)} mm apart.</p>"
                     + _fig(disp.get("_png"), "display fit residual and distance per eye",
                            "The display fit: RMS residual of the displayed pattern's corners per eye, and the measured "
                            "distance with its 95 % interval.")
                     + "".join(_fig(png, f"display fit residual vector field, {e} eye",
                                    f"Each corner of the pattern shown to the {e} eye, detected in the station camera's "
                                    f"views, minus where the fitted screen puts it (through the calibrated camera at the "
                                    f"rig's reported pose): RMS {_num(disp['residuals'][e]['rms_px'])} px per corner over "
                                    f"{disp['residuals'][e]['n']} corners.")
                               for e, png in (disp.get("_png_residuals") or {}).items()))
    sp = q.get("spaam")
    if sp and sp.get("eyes"):
        rows = []
        for e, x in sp["eyes"].items():
            rows.append([e, x["model"], x["n"], _num(x["rms_px"]), _num(x["loo_rms_px"]),
                         _num(x.get("eye_position_sd_mm"), 2)])
        reasons = "".join(f"<li><b>{_e(e)}</b>: " + _e("; ".join(f"{k}: {v}" for k, v in r.items())) + "</li>"
                          for e, r in (sp.get("reasons") or {}).items())
        parts.append("<h3>SPAAM</h3>" + _table(rows, ["eye", "model", "alignments", "RMS (display px)",
                                                     "leave-one-out RMS (display px)", "eye position sd x, y, z (mm)"])
                     + f"<p>IPD {_num(sp.get('ipd_mm'), 4)} mm.</p>"
                     + _fig(sp.get("_png"), "SPAAM per-alignment residuals and leave-one-out errors",
                            "Each alignment's residual under the fitted model, and its leave-one-out error (the model "
                            "fitted without it predicts it). A single tall pair is a bad alignment; leave-one-out "
                            "well above the fit is over-fitting.")
                     + (f"<details><summary>Model choice</summary><ul>{reasons}</ul></details>" if reasons else ""))
    sim = q.get("simulation")
    if sim:
        rows = [[r["label"], _num(r["estimate"], 6), _num(r["sd"]), _num(r["truth"], 6), _num(r["error"]),
                 _num(r["error"] / r["sd"], 2) if r.get("sd") else "–", r["unit"]] for r in sim["rows"]]
        parts.append("<section class='simcheck'><h3>Simulation check (not available for a real unit)</h3>"
                     "<p>This capture was simulated: its <code>truth.json</code> holds the true camera, display and "
                     "eyes. Every estimate above against that truth, with its error in units of the sd the estimate "
                     "reported. Truth feeds nothing else in this report.</p>"
                     + _table(rows, ["estimate", "value", "reported sd", "truth", "error", "error / sd", "unit"])
                     + _fig(sim.get("_png"), "simulation check: estimate error over reported sd") + "</section>")
    return "".join(parts)


def _results_html(recs: list, report: dict) -> str:
    scorer = (recs[0].get("scorer") if recs else None) or "rendered"
    rendered = scorer == "rendered"
    n_feat = recs[0].get("n_features", 0) if recs else 0
    rows = []
    for r in recs:
        if r.get("disparity_error_arcmin") is None:
            rows.append([_e(r["mode"]), _e(_num(r["depth_m"])),
                         f"<td colspan='{7 if rendered else 5}' class='unscored'>not scored: "
                         f"{_e(r.get('unscored_reason', 'no feature could be scored'))}</td>"])
            continue
        cells = [r["misalignment_left_arcmin"], r["misalignment_right_arcmin"], r["disparity_error_arcmin"],
                 r.get("disparity_error_signed_arcmin"), r["jnd"]]
        if rendered:
            cells += [r.get("scorer_disagreement_px"), r.get("scorer_disagreement_mean_px")]
        tds = "".join(f"<td>{_e(_num(c))}</td>" for c in cells)
        note = (f"<br><small>{_e(r['unscored_reason'])}</small>" if r.get("unscored_reason") else "")
        rows.append([_e(r["mode"]), _e(_num(r["depth_m"])) + note, tds])
    heads = ["mode", "depth (m)", "misalignment L (arcmin)", "misalignment R (arcmin)", "|disparity error| (arcmin)",
             "signed disparity error (arcmin)", "JND"]
    if rendered:
        heads += ["scorers differ, max (display px)", "scorers differ, mean (display px)"]
    body = "".join(f"<tr><td>{a}</td><td>{b}</td>{c}</tr>" for a, b, c in rows)
    table = f"<table><thead><tr>{''.join(f'<th>{_e(h)}</th>' for h in heads)}</tr></thead><tbody>{body}</tbody></table>"
    how = (f"from the rendered scorer (pyrender images of the eye camera, OpenCV dot detection); the analytic scorer's "
           f"values are in report.json under <code>analytic</code>, and the two scorers' disagreement (the same "
           f"feature's misalignment, in display pixels) is in the last columns" if rendered else
           "from the analytic scorer alone (projection through the true display, no rendering: the report was made "
           "with --analytic-only, so there are no pictures and no scorer comparison)")
    return (f"<h2 id='results'>Results</h2><p>Means of absolute values over the card's {n_feat} features, {how}. "
            f"A row that could not be scored says why where it stands.</p>{table}")


def _choice_html(choice: dict | None) -> str:
    if not choice:
        return ""
    return (f"<h2 id='choice'>Model only what the scene needs</h2><p>{_e(choice['reason'])}</p>"
            "<p>Predicted, not measured: each mode's error for the calibration's own eyes and display (a model "
            "of this user), not the simulated user the results above were scored against; the two differ where "
            "the calibration does.</p>"
            + _table([[c["mode"], c["worst_jnd"], c["cost_rank"]] for c in choice["candidates"]],
                     ["mode", "predicted worst disparity error over the scene (JND)", "cost rank (1 cheapest)"]))


def _timings_html(t: dict) -> str:
    rows = [[k.replace("_", " "), _num(v, 3)] for k, v in t.items()]
    return f"<h2 id='timings'>Timings</h2>{_table(rows, ['stage', 'seconds'], cls='kv')}"


def _provenance_html(p: dict | None) -> str:
    if not p:
        return ""
    rows = [[k, _e(v.get("path", "")), f"<code>{_e(v.get('sha256') or '–')}</code>"] for k, v in p.get("inputs", {}).items()]
    inputs = _table(rows, ["input", "path", "sha256"], cls="prov", raw_cols=(1, 2)) if rows else ""
    return (f"<footer id='provenance'><h2>Provenance</h2><p>arcal {_e(p.get('arcal_version'))} · "
            f"{_e(p.get('date_utc'))} · Python {_e(p.get('python', ''))}<br>command line: "
            f"<code>{_e(p.get('command_line'))}</code></p>{inputs}"
            "<p class='signoff'>Signed off by ______________________ &nbsp; date ____________ &nbsp; "
            "unit serial ____________</p></footer>")


_CSS = """
:root { --w: 1180px; }
* { box-sizing: border-box; }
body { font-family: system-ui, -apple-system, "Segoe UI", sans-serif; margin: 0 auto; padding: 16px 24px; color: #222;
       max-width: var(--w); line-height: 1.4; }
h1 { margin: 0.2em 0; font-size: 26px; } h2 { margin-top: 1.4em; border-bottom: 2px solid #ddd; padding-bottom: 3px; }
h3 { margin: 1em 0 0.3em; }
table { border-collapse: collapse; margin: 0.6em 0; max-width: 100%; }
td, th { border: 1px solid #ccc; padding: 3px 7px; text-align: right; font-size: 13px; vertical-align: top; }
th { background: #f3f3f3; } td:first-child, th:first-child { text-align: left; }
table.kv td:last-child { text-align: left; }
table.prov td { text-align: left; font-size: 11px; word-break: break-all; }
td.unscored { text-align: left; color: #8a4b00; font-style: italic; }
figure { margin: 0.8em 0; } figure img { max-width: 100%; height: auto; display: block; }
figcaption { font-size: 12px; color: #555; max-width: 900px; }
.iv { color: #555; font-size: 12px; white-space: nowrap; }
.st { font-weight: 700; padding: 1px 6px; border-radius: 3px; white-space: nowrap; }
.st.pass { background: #d8f3dc; color: #1b5e20; } .st.fail { background: #ffd6d6; color: #a00; }
.st.marginal { background: #fff1c2; color: #7a5b00; } .st.notscored, .st.not { background: #eee; color: #555; }
.verdictbox { border: 3px solid #999; border-radius: 6px; padding: 4px 16px 10px; margin: 10px 0 18px; }
.verdictbox.pass { border-color: #2e7d32; } .verdictbox.fail { border-color: #c62828; } .verdictbox.marginal { border-color: #c9a100; }
.verdictbox h2 { border: 0; margin-top: 0.5em; font-size: 24px; }
.simcheck { background: #f6f7fb; border-left: 4px solid #7a7fbf; padding: 2px 12px 8px; }
.note { color: #8a4b00; }
.picgrid { display: grid; grid-template-columns: repeat(auto-fill, minmax(min(100%, 420px), 570px)); gap: 12px 24px; }
.pic { width: 100%; } .pic img { display: block; width: 100%; height: auto; }
.pichead { font-size: 13px; font-weight: 600; border-left: 6px solid #888; padding-left: 6px; margin-bottom: 3px; }
.piccap { display: grid; grid-template-columns: repeat(4, 25%); font-size: 11px; color: #333; line-height: 1.25; }
.nopic { font-size: 12px; color: #8a4b00; font-style: italic; width: 100%; height: 137px; border: 1px dashed #ccc; padding: 8px; }
code { font-size: 12px; }
footer { margin-top: 2em; border-top: 2px solid #ddd; font-size: 13px; color: #444; }
.signoff { margin-top: 2.2em; font-size: 14px; color: #222; }
nav { font-size: 13px; margin-bottom: 8px; } nav a { margin-right: 10px; }
@media print {
  @page { size: A4; margin: 12mm; }
  body { max-width: none; padding: 0; font-size: 11px; }
  .picgrid { grid-template-columns: repeat(2, 1fr); } .pic, .pic img { width: 100%; }
  .piccap { grid-template-columns: repeat(4, 25%); }
  figure, table, .pic { break-inside: avoid; }
  h2, h3, h2 + p, h3 + p { break-after: avoid; }  /* a heading and its lead-in stay with what follows */
  nav { display: none; } details > summary { list-style: none; }
}
"""


def render_html(report: dict, *, plots: bytes, pictures: dict, quality: dict | None = None,
                zoom_arcmin: dict | None = None) -> str:
    """The report page. ``report`` is the report.json content; ``pictures`` maps (mode, depth) to
    PNG; ``quality`` the calibration-quality data with its figures (``_png`` keys);
    ``zoom_arcmin`` the angle across a zoom tile per depth."""
    recs = report["results"]
    setup = report.get("setup", {})
    title = f"arcal alignment report: {setup.get('headset', 'headset')}, user {setup.get('user', '?')}"
    date = (report.get("provenance") or {}).get("date_utc", "")
    summary = report.get("summary", "")
    head, _, rest = summary.partition(": ")
    items = "".join(f"<li>{_e(s.strip().rstrip('.'))}</li>" for s in rest.split(";")) if rest else ""
    tail = ""
    if ". " in (rest.split(";")[-1] if rest else ""):
        last = rest.split(";")[-1]
        main_part, _, tail = last.partition(". ")
        items = "".join(f"<li>{_e(s.strip().rstrip('.'))}</li>" for s in rest.split(";")[:-1] + [main_part])
    summary_html = (f"<p>{_e(head)}:</p><ul>{items}</ul>" + (f"<p>{_e(tail)}</p>" if tail else "")) if rest else f"<p>{_e(summary)}</p>"
    notes = "".join(f"<li><b>{_e(m)}</b>: {_e('; '.join(n))}</li>" for m, n in report.get("mode_notes", {}).items())
    nav = ("<nav>" + ("<a href='#signoff'>sign-off</a>" if report.get("verdicts") else "") + "<a href='#verdict'>verdict</a><a href='#setup'>set-up</a><a href='#quality'>calibration quality</a>"
           "<a href='#results'>results</a><a href='#plots'>plots</a>"
           + ("<a href='#pictures'>pictures</a>" if pictures else "") + "<a href='#provenance'>provenance</a></nav>")
    return f"""<!doctype html>
<html lang="en"><head><meta charset="utf-8"><meta name="viewport" content="width=device-width, initial-scale=1">
<title>{_e(title)}</title>
<style>{_CSS}</style></head><body>
<h1>{_e(title)}</h1>
<p class="sub">{_e(date)}</p>
{nav}
{_signoff_html(report)}
{_verdict_html(report.get('verdict'), signed_off=bool(report.get('verdicts')))}
<h2 id="summary">Summary</h2>{summary_html}
{_setup_html(setup)}
<h3>What each mode renders with</h3><ul>{notes}</ul>
{_quality_html(quality or {}, report)}
{_results_html(recs, report)}
<h2 id="plots">Plots</h2>{_fig(plots, "error against depth per mode: disparity error in arcmin and JND, misalignment per eye, depth error",
    "Each panel: one line per mode over the target depth; dotted: the tolerance.")}
{_choice_html(report.get('choice'))}
{_pictures_html(recs, pictures, zoom_arcmin, report.get('display_arcmin_per_px'))}
{_timings_html(report.get('timings_s', {}))}
{_provenance_html(report.get('provenance'))}
</body></html>
"""
