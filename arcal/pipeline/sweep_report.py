"""The sweep's outputs beside its results table: ``summary.json`` and ``report.html`` (self-contained,
plots as embedded PNG): the summary with intervals, the yield table, the distributions of the JND per
mode and depth and of the drawn parameters, and the sensitivity ranking when it was run."""

from __future__ import annotations

import base64
import html
import json
import math
from pathlib import Path

import numpy as np

from arcal.io import atomic_write_bytes, atomic_write_text, to_jsonable

__all__ = ["write_sweep_outputs", "jnd_distribution_png", "parameters_png"]


def _png(fig) -> bytes:
    from arcal.figures import figure_png

    return figure_png(fig, dpi=110)


def jnd_distribution_png(table, modes, depths) -> bytes:
    """Per depth: the empirical CDF of the JND over (unit, user), one line per mode, 1 JND marked."""
    import matplotlib.pyplot as plt

    from arcal.report.plots import MODE_COLORS

    d = table.to_pydict()
    mode, depth, jnd = np.array(d["mode"]), np.array(d["depth_m"]), np.array(d["jnd"], float)
    fig, axes = plt.subplots(1, len(depths), figsize=(3.6 * len(depths) + 1.6, 3.2), squeeze=False, sharey=True,
                             layout="constrained")
    for ax, z in zip(axes[0], depths):
        for m in modes:
            j = np.sort(jnd[(mode == m) & (depth == z) & np.isfinite(jnd)])
            if j.size:
                ax.step(np.r_[0, j], np.r_[0, np.arange(1, j.size + 1) / j.size], where="post", label=m,
                        color=MODE_COLORS.get(m))
        ax.axvline(1.0, color="k", lw=0.8, ls="--")
        ax.set_xscale("symlog", linthresh=0.1)
        ax.set_xlim(left=0.0)
        ax.set_title(f"target at {z:g} m")
        ax.set_xlabel("disparity error (JND)")
    axes[0][0].set_ylabel("share of (unit, user) at or below")
    handles, labels = axes[0][0].get_legend_handles_labels()
    # beside the panels, not over them: the far depths' curves rise where a corner legend sits
    fig.legend(handles, labels, fontsize=8, loc="outside right center", title="mode")
    return _png(fig)


PARAMETERS = (("user_ipd_mm", "user IPD (mm)"), ("user_nc_mm", "user nc (mm)"),
              ("user_alpha_nasal_deg", "alpha nasal (deg)"), ("user_eye_relief_mm", "eye relief departure (mm)"),
              ("unit_distance_scale", "unit distance scale"), ("unit_separation_offset_mm", "screen separation offset (mm)"),
              ("ipd_setting_error_mm", "IPD setting error (mm)"), ("measured_ipd_mm", "SPAAM IPD (mm)"))


def parameters_png(table) -> bytes:
    """Histograms of the drawn (and measured) parameters, one value per (unit, user) task."""
    import matplotlib.pyplot as plt

    d = table.to_pydict()
    first = np.array([m == d["mode"][0] and z == d["depth_m"][0] for m, z in zip(d["mode"], d["depth_m"])])
    fig, axes = plt.subplots(2, 4, figsize=(13, 5.6), layout="constrained")
    for ax, (k, label) in zip(axes.ravel(), PARAMETERS):
        x = np.array(d[k], float)[first]
        x = x[np.isfinite(x)]
        ax.hist(x, bins=max(5, min(40, int(math.sqrt(max(x.size, 1))) * 2)), color="#4477aa")
        ax.set_title(label.split(" (")[0], fontsize=9)
        ax.set_xlabel(label)
        ax.set_ylabel("tasks")
    fig.suptitle(f"drawn and measured parameters, one value per (unit, user) task ({int(first.sum())} tasks)",
                 fontsize=10)
    return _png(fig)


def _e(x) -> str:
    return html.escape(str(x))


def _n(v, digits=3) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "–"
    if isinstance(v, float):
        return f"{v:.{digits}g}"
    return str(v)


def _ci(v, iv) -> str:
    if v is None:
        return "–"
    if not iv or iv[0] is None:
        return _n(v)
    return f"{_n(v)} [{_n(iv[0])}, {_n(iv[1])}]"


def _pct(v) -> str:
    return "–" if v is None or (isinstance(v, float) and not math.isfinite(v)) else f"{100 * v:.0f} %"


#: each tolerance field as a person reads it: label, factor from SI, unit
_TOLERANCE_TEXT = {"distance_scale_sd": ("virtual image distance", 100.0, "%"),
                   "pitch_scale_sd": ("pixel pitch", 100.0, "%"),
                   "separation_sd_m": ("screen separation", 1e3, "mm"),
                   "offset_sd_m": ("screen offset", 1e3, "mm"),
                   "rotation_sd_rad": ("screen rotation", 180 / math.pi, "°"),
                   "ipd_setting_sd_m": ("IPD setting", 1e3, "mm"),
                   "tracker_noise_rad": ("tracker noise", 180 * 60 / math.pi, "arcmin"),
                   "optics_scale_sd": ("optics terms' scale", 100.0, "%")}


def tolerance_html(tol) -> str:
    """The unit tolerances the sweep drew from, 1 sd each, in the units a datasheet uses."""
    cells = []
    for k, v in tol.as_dict().items():
        label, f, unit = _TOLERANCE_TEXT.get(k, (k, 1.0, ""))
        cells.append(f"<tr><td>{_e(label)}</td><td>{_n(float(v) * f)} {_e(unit)}</td></tr>")
    return "<table><tr><th>tolerance (1 sd)</th><th>value</th></tr>" + "".join(cells) + "</table>"


def _img(png: bytes, alt: str) -> str:
    return f'<img alt="{_e(alt)}" src="data:image/png;base64,{base64.b64encode(png).decode()}">'


def render_sweep_html(result: dict, table, spec) -> str:
    s = result["summary"]
    rows = "".join(f"<tr><td>{_e(r['mode'])}</td><td>{_n(r['depth_m'])}</td><td>{r['n']}</td>"
                   f"<td>{_ci(r['mean_jnd'], r['mean_jnd_ci95'])}</td><td>{_ci(r['p95_jnd'], r['p95_jnd_ci95'])}</td>"
                   f"<td>{_ci(r['share_over_1jnd'], r['share_over_1jnd_ci95'])}</td>"
                   f"<td>{_n(r['mean_disparity_error_arcmin'])}</td></tr>" for r in s)
    modes, depths = list(spec.modes), list(spec.depths_m)
    by = {(r["mode"], r["depth_m"]): r for r in s}
    def _yield(m, z):
        r = by.get((m, z)) or {}
        share = None if r.get("share_over_1jnd") is None else 1 - r["share_over_1jnd"]
        return f"<td>{_pct(share)}</td><td>{_pct(r.get('yield_units'))}</td>"

    yrows = "".join("<tr><td>" + _e(m) + "</td>" + "".join(_yield(m, z) for z in depths) + "</tr>" for m in modes)
    sens = ""
    if result.get("sensitivity"):
        sens = ("<h2>Sensitivity: what removing each tolerance buys</h2><p>Share over 1 JND over all depths, "
                "with the tolerance and with it set to zero (the same seeds), per mode; ranked by the largest drop."
                "</p><table><tr><th>rank</th><th>tolerance</th>" + "".join(f"<th>{_e(m)}</th>" for m in modes) + "</tr>"
                + "".join(f"<tr><td>{r['rank']}</td><td>{_e(r['tolerance'])}</td>" + "".join(
                    f"<td>{_n(v['share_over_1jnd'])} → {_n(v['share_over_1jnd_without'])}</td>"
                    for v in r["modes"].values()) + "</tr>" for r in result["sensitivity"]) + "</table>")
    tol = spec.tol()
    return f"""<!doctype html><html><head><meta charset="utf-8"><title>arcal sweep: {_e(spec.headset.name)}</title>
<style>body{{font-family:sans-serif;max-width:1240px;margin:1em auto}} table{{border-collapse:collapse}}
td,th{{border:1px solid #bbb;padding:2px 6px;text-align:right}} td:first-child{{text-align:left}} img{{max-width:100%}}</style>
</head><body><h1>Sweep: {_e(spec.headset.name)}, {spec.n_units} units × {spec.n_users} users</h1>
<p>Seed {spec.seed}; {'rendered' if spec.rendered else 'analytic'} scorer; engine {_e(result['engine'])};
{result['n_tasks']} tasks in {result['seconds']['total']:.1f} s. Users from arcal/population.py (Dodgson 2004 IPD,
Krajancich et al. 2020 nc), units from the profile's [tolerance] (below).
Intervals: 95 % bootstrap over tasks (mean, p95), Wilson (share); tasks share users across units, so they
are not fully independent.</p>
<h2>Summary</h2><table><tr><th>mode</th><th>depth (m)</th><th>n</th><th>mean JND</th><th>p95 JND</th>
<th>share over 1 JND</th><th>mean |disparity| (arcmin)</th></tr>{rows}</table>
<h2>Yield</h2><p>Per mode and depth: <b>tasks</b>, the share of (unit, user) at or under 1 JND; <b>units</b>, the share
of units whose users stay at or under 1 JND in at least 90 % of cases.</p>
<table><tr><th rowspan="2">mode</th>{''.join(f'<th colspan="2">{z:g} m</th>' for z in depths)}</tr>
<tr>{'<th>tasks</th><th>units</th>' * len(depths)}</tr>{yrows}</table>
<h2>Unit tolerances</h2>{tolerance_html(tol)}
{sens}<h2>Distributions</h2>{_img(jnd_distribution_png(table, modes, depths), 'JND CDF per depth')}
{_img(parameters_png(table), 'drawn parameters')}</body></html>
"""


def write_sweep_outputs(folder: Path, result: dict, table, spec) -> None:
    atomic_write_text(folder / "summary.json", json.dumps(to_jsonable(result), indent=1, allow_nan=False) + "\n",
                      force=True)
    atomic_write_bytes(folder / "report.html", render_sweep_html(result, table, spec).encode("utf-8", "replace"),
                       force=True)
