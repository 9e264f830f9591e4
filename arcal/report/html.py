"""The evaluation report: ``report.html`` (self-contained: tables, plots and pictures as embedded
PNG) and ``report.json``."""

from __future__ import annotations

import base64
import html
import io

__all__ = ["plots_png", "render_html"]

MODE_COLORS = {"conventional": "tab:red", "fine-tuned": "tab:orange", "gaze-contingent": "tab:green",
               "calibrated": "tab:blue"}


def _b64(png: bytes) -> str:
    return "data:image/png;base64," + base64.b64encode(png).decode("ascii")


def plots_png(records, *, jnd_level: float = 1.0) -> bytes:
    """Four panels over depth, one line per mode: disparity error (arcmin), JND, misalignment per
    eye (arcmin), depth error (mm)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    modes = list(dict.fromkeys(r["mode"] for r in records))
    fig, axes = plt.subplots(2, 2, figsize=(10, 7))
    panels = [("disparity_error_arcmin", "|disparity error| (arcmin)"), ("jnd", "disparity error (JND)"),
              (("misalignment_left_arcmin", "misalignment_right_arcmin"), "misalignment (arcmin): left -, right --"),
              ("depth_error_mm", "|depth error| (mm)")]
    for ax, (key, label) in zip(axes.ravel(), panels):
        for m in modes:
            rs = sorted((r for r in records if r["mode"] == m), key=lambda r: r["depth_m"])
            d = [r["depth_m"] for r in rs]
            c = MODE_COLORS.get(m)
            if isinstance(key, tuple):
                ax.plot(d, [r[key[0]] for r in rs], "-o", color=c, label=m)
                ax.plot(d, [r[key[1]] for r in rs], "--s", color=c, ms=4)
            else:
                ax.plot(d, [r[key] for r in rs], "-o", color=c, label=m)
        if key == "jnd":
            ax.axhline(jnd_level, color="k", ls=":", lw=1)
        ax.set_yscale("log")
        ax.set_xlabel("target depth (m)")
        ax.set_ylabel(label)
        ax.grid(True, which="both", alpha=0.3)
    axes[0, 0].legend(fontsize=8)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100)
    plt.close(fig)
    return buf.getvalue()


def _table(rows, headers) -> str:
    h = "".join(f"<th>{html.escape(str(x))}</th>" for x in headers)
    body = "".join("<tr>" + "".join(f"<td>{html.escape(_fmt(c))}</td>" for c in r) + "</tr>" for r in rows)
    return f"<table><thead><tr>{h}</tr></thead><tbody>{body}</tbody></table>"


def _fmt(v):
    if v is None:
        return "-"
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)


def render_html(report: dict, *, plots: bytes, pictures: dict) -> str:
    """The report page. ``report`` is the report.json content; ``pictures`` maps (mode, depth) to PNG."""
    recs = report["results"]
    modes = list(dict.fromkeys(r["mode"] for r in recs))
    depths = sorted({r["depth_m"] for r in recs})
    rows = [[r["mode"], r["depth_m"], r["misalignment_left_arcmin"], r["misalignment_right_arcmin"],
             r["disparity_error_arcmin"], r["jnd"], r["depth_error_mm"], r.get("scorer_disagreement_px"),
             r.get("scorer_disagreement_mean_px")] for r in recs]
    table = _table(rows, ["mode", "depth (m)", "misalignment L (arcmin)", "misalignment R (arcmin)",
                          "|disparity error| (arcmin)", "JND", "|depth error| (mm)", "scorer disagreement max (px)",
                          "mean (px)"])
    pics = ""
    if pictures:
        head = "".join(f"<th>{d:g} m</th>" for d in depths)
        body = ""
        for m in modes:
            cells = ""
            for d in depths:
                p = pictures.get((m, d))
                cells += f"<td><img alt='{html.escape(m)} at {d:g} m' src='{_b64(p)}'></td>" if p else "<td>-</td>"
            body += f"<tr><th>{html.escape(m)}</th>{cells}</tr>"
        pics = (f"<h2>What the eye camera sees</h2><p>Per cell: the left eye's view, a zoom on its top-left dot, "
                f"the right eye's view, its zoom. The physical card times the display's transmittance, plus the "
                f"display's light (the overlay cannot darken it): a perfect overlay sits exactly on the card, and a "
                f"misaligned one shows its dot beside the physical one.</p><table class='pics'><thead><tr><th></th>{head}</tr></thead>"
                f"<tbody>{body}</tbody></table>")
    meta_rows = [[k, v if not isinstance(v, (list, dict)) else str(v)] for k, v in report.get("setup", {}).items()]
    timing_rows = [[k, v] for k, v in report.get("timings_s", {}).items()]
    choice = report.get("choice")
    choice_html = ""
    if choice:
        choice_html = (f"<h2>Model only what the scene needs</h2><p>{html.escape(choice['reason'])}</p>"
                       + _table([[c["mode"], c["worst_jnd"], c["cost_rank"]] for c in choice["candidates"]],
                                ["mode", "worst JND over the scene", "cost rank"]))
    notes = "".join(f"<li><b>{html.escape(m)}</b>: {html.escape('; '.join(n))}</li>"
                    for m, n in report.get("mode_notes", {}).items())
    return f"""<!doctype html>
<html lang="en"><head><meta charset="utf-8"><title>arcal alignment report</title>
<style>
body {{ font-family: system-ui, sans-serif; margin: 2em; color: #222; }}
table {{ border-collapse: collapse; margin: 1em 0; }}
td, th {{ border: 1px solid #ccc; padding: 4px 8px; text-align: right; font-size: 13px; }}
th {{ background: #f3f3f3; }}
table.pics td {{ padding: 2px; }}
img {{ display: block; }}
</style></head><body>
<h1>arcal alignment report</h1>
<p>{html.escape(report.get('summary', ''))}</p>
<h2>Set-up</h2>{_table(meta_rows, ["item", "value"])}
<ul>{notes}</ul>
<h2>Results</h2>
<p>Means of absolute values over the card's {recs[0]['n_features'] if recs else 0} features, from the rendered scorer
(pyrender images, OpenCV detection); the analytic scorer's values are in report.json, and the two scorers'
disagreement (the same feature's misalignment, in display pixels) is in the last columns.</p>
{table}
<h2>Plots</h2><img alt="error against depth per mode" src="{_b64(plots)}">
{choice_html}
{pics}
<h2>Timings</h2>{_table(timing_rows, ["stage", "seconds"])}
</body></html>
"""
