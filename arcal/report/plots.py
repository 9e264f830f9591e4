"""The report's figures (matplotlib, Agg), as PNG bytes: titled, legended, with units and plain ticks.

Every function takes plain arrays and dicts (no arcal objects), so the report can be drawn from
report.json and the calibration files alone. Sizes are chosen for a 1280 px window: 1200 px wide
at most at 100 dpi.
"""

from __future__ import annotations

import math

import numpy as np

from arcal.modes import MODES, mode_colour, mode_label

__all__ = ["MODE_COLORS", "warm_up", "results_png", "camera_residuals_png", "camera_uncertainty_png", "display_fit_png",
           "spaam_residuals_png", "simulation_check_png"]

#: each mode's plot colour, from its definition (arcal.modes.MODES)
MODE_COLORS = {name: spec.colour for name, spec in MODES.items()}
EYE_STYLE = {"left": ("-", "o"), "right": ("--", "s")}


def _plt():
    import matplotlib.pyplot as plt

    plt.rcParams.update({"font.size": 10, "axes.titlesize": 11, "axes.titleweight": "bold",
                         "legend.fontsize": 8, "figure.dpi": 100})
    return plt


def _png(fig) -> bytes:
    from arcal.figures import figure_png

    return figure_png(fig, dpi=100, tight=False)


def _plain_log_axis(ax, axis: str = "y") -> None:
    """Log scale with ticks at 1, 2, 5 x 10^k written as plain numbers (0.05, 0.1, 0.2 ... 20), no
    minor ticks (unlabelled; the results plot took 0.80 s with them, 0.63 without)."""
    from matplotlib.ticker import FuncFormatter, LogLocator, NullFormatter, NullLocator

    a = ax.yaxis if axis == "y" else ax.xaxis
    (ax.set_yscale if axis == "y" else ax.set_xscale)("log")
    a.set_major_locator(LogLocator(base=10, subs=(1.0, 2.0, 5.0)))
    a.set_major_formatter(FuncFormatter(lambda v, _: f"{v:.10g}"))
    a.set_minor_locator(NullLocator())
    a.set_minor_formatter(NullFormatter())


def _bars(ax, pos, lengths, width: float, color, label: str | None = None, *, horizontal: bool = False):
    """Bars from 0 to ``lengths`` centred at ``pos`` as one collection (``ax.bar`` makes a patch
    per bar: 120 of them were most of a figure's time); ``color`` one colour or one per bar."""
    from matplotlib.collections import PolyCollection

    pos, lengths = np.asarray(pos, float), np.asarray(lengths, float)
    lo, hi = pos - width / 2, pos + width / 2
    z = np.zeros_like(lengths)
    if horizontal:
        verts = np.stack([np.c_[z, lo], np.c_[lengths, lo], np.c_[lengths, hi], np.c_[z, hi]], axis=1)
    else:
        verts = np.stack([np.c_[lo, z], np.c_[lo, lengths], np.c_[hi, lengths], np.c_[hi, z]], axis=1)
    coll = PolyCollection(verts, facecolors=color, edgecolors="none", label=label)
    ax.add_collection(coll)
    ax.autoscale_view()
    return coll


def _depth_axis(ax, depths):
    ax.set_xticks(depths)
    ax.set_xticklabels([f"{d:g}" for d in depths])
    ax.set_xlabel("target depth (m)")


def results_png(records, *, jnd_level: float = 1.0, tolerance_arcmin: float | None = None) -> bytes:
    """Four panels over depth, one line per mode (scored rows only): disparity error (arcmin),
    disparity error (JND), misalignment per eye (arcmin), depth error (mm)."""
    plt = _plt()
    rows = [r for r in records if r.get("disparity_error_arcmin") is not None]
    modes = list(dict.fromkeys(r["mode"] for r in records))
    depths = sorted({r["depth_m"] for r in records})
    fig, axes = plt.subplots(2, 2, figsize=(11, 7.6))
    panels = [("disparity_error_arcmin", "Disparity error", "|disparity error| (arcmin)"),
              ("jnd", "Disparity error in JND", "|disparity error| (JND)"),
              (("misalignment_left_arcmin", "misalignment_right_arcmin"), "Misalignment per eye",
               "|misalignment| (arcmin)"),
              ("depth_error_mm", "Depth error", "|depth error| (mm)")]
    for ax, (key, title, ylabel) in zip(axes.ravel(), panels):
        ys = []
        for m in modes:
            rs = sorted((r for r in rows if r["mode"] == m), key=lambda r: r["depth_m"])
            if not rs:
                continue
            d = [r["depth_m"] for r in rs]
            c, label = mode_colour(m), mode_label(m)
            if isinstance(key, tuple):
                for k, eye in zip(key, ("left", "right")):
                    ls, mk = EYE_STYLE[eye]
                    y = [max(r[k], 1e-4) for r in rs]
                    ys += y
                    ax.plot(d, y, ls=ls, marker=mk, color=c, ms=5 if eye == "left" else 4, label=f"{label}, {eye} eye")
            else:
                y = [max(r[key], 1e-4) for r in rs]
                ys += y
                ax.plot(d, y, "-o", color=c, label=label)
        if key == "jnd":
            ax.axhline(jnd_level, color="k", ls=":", lw=1.2, label=f"{jnd_level:g} JND (tolerance)")
        if isinstance(key, tuple) and tolerance_arcmin:
            ax.axhline(tolerance_arcmin, color="k", ls=":", lw=1.2, label=f"{tolerance_arcmin:g} arcmin (tolerance)")
        _plain_log_axis(ax)
        if ys:  # headroom above the data for the legend (log scale: a factor)
            lo, hi = min(ys), max(ys + [jnd_level if key == "jnd" else 0.0])
            ax.set_ylim(lo / 1.6, hi * (12 if isinstance(key, tuple) else 6))
        _depth_axis(ax, depths)
        ax.set_ylabel(ylabel)
        ax.set_title(title)
        ax.grid(True, which="major", alpha=0.35)
        ax.legend(ncol=2, loc="upper center", framealpha=0.9, fontsize=7.5)
    fig.suptitle("Alignment error against target depth, per rendering mode (lower is better; log scale)", fontsize=12)
    fig.tight_layout()
    return _png(fig)


def camera_residuals_png(points_px, residuals_px, outliers_px, size_px, *, per_axis_rms_px: float,
                         title: str = "Camera: reprojection residuals over the image", what: str = "corners") -> bytes:
    """The camera calibration's reprojection residuals: a vector field over the image (arrows
    magnified, colour = magnitude) and their distribution (histogram of |residual|)."""
    plt = _plt()
    pts, res = np.asarray(points_px, float), np.asarray(residuals_px, float)
    mag = np.linalg.norm(res, axis=1)
    W, H = size_px
    fig, (a, b) = plt.subplots(1, 2, figsize=(12, 4.6), gridspec_kw={"width_ratios": [1.45, 1]})
    scale = 0.035 * W / max(float(np.percentile(mag, 99)) if mag.size else 1.0, 1e-9) if mag.size else 1.0
    q = a.quiver(pts[:, 0], pts[:, 1], res[:, 0] * scale, res[:, 1] * scale, mag, angles="xy", scale_units="xy",
                 scale=1.0, cmap="viridis", width=0.0025)
    if len(outliers_px):
        o = np.asarray(outliers_px, float)
        a.plot(o[:, 0], o[:, 1], "x", color="tab:red", ms=6, label=f"outliers set aside ({len(o)})")
        a.legend(loc="lower right")
    ref = float(np.percentile(mag, 90)) if mag.size else 0.1
    a.quiverkey(q, 0.12, 1.03, ref * scale, f"{ref:.2g} px (arrows x{scale:.0f})", labelpos="E", coordinates="axes")
    a.set_xlim(0, W)
    a.set_ylim(H, 0)
    a.set_aspect("equal")
    a.set_xlabel("camera x (px)")
    a.set_ylabel("camera y (px)")
    a.set_title(title, pad=22)
    fig.colorbar(q, ax=a, label="|residual| (px)", fraction=0.035)
    bins = np.linspace(0, max(float(mag.max()) if mag.size else 0.1, 1e-6) * 1.05, 30)
    b.hist(mag, bins=bins, color="tab:blue", alpha=0.8, label=f"{len(mag)} {what}", histtype="stepfilled")
    b.axvline(float(np.sqrt(np.mean(mag ** 2))) if mag.size else 0, color="k", ls="--",
              label=f"RMS |residual| {np.sqrt(np.mean(mag ** 2)) if mag.size else 0:.3f} px")
    b.set_xlabel("|residual| (px)")
    b.set_ylabel(what)
    b.set_title(f"Distribution (RMS {per_axis_rms_px:.3f} px per axis)")
    b.legend()
    b.grid(True, alpha=0.3)
    fig.tight_layout()
    return _png(fig)


def camera_uncertainty_png(grid_u_px, grid_v_px, sd_px, size_px, *, distance_m: float) -> bytes:
    """mrcal's projection uncertainty over the image (worst direction, 1 sd) at ``distance_m``."""
    plt = _plt()
    W, H = size_px
    sd = np.asarray(sd_px, float)
    fig, ax = plt.subplots(figsize=(7.0, 4.6))
    sd = np.ma.masked_invalid(sd)
    cs = ax.contourf(grid_u_px, grid_v_px, sd, levels=12, cmap="magma_r")
    cl = ax.contour(grid_u_px, grid_v_px, sd, levels=cs.levels[::3], colors="k", linewidths=0.6)
    ax.clabel(cl, fmt=lambda v: f"{v:.3g}", fontsize=8)
    ax.set_xlim(0, W)
    ax.set_ylim(H, 0)
    ax.set_aspect("equal")
    ax.set_xlabel("camera x (px)")
    ax.set_ylabel("camera y (px)")
    dist = "infinity" if not math.isfinite(distance_m) else f"{distance_m:g} m"
    ax.set_title(f"Camera: projection uncertainty at {dist} (1 sd, worst direction)")
    fig.colorbar(cs, ax=ax, label="projection uncertainty (px)")
    fig.tight_layout()
    return _png(fig)


def display_fit_png(eyes: dict) -> bytes:
    """Per eye: the display fit's RMS residual (camera px) and the measured distance with its sd.
    ``eyes`` maps eye -> {rms_px, distance_m, distance_sd_m, n_points, n_views} (display.json)."""
    plt = _plt()
    names = [e for e in ("left", "right") if e in eyes]
    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 3.4))
    rms = [eyes[e]["rms_px"] for e in names]
    bars = a.bar(names, rms, color=["tab:purple", "tab:cyan"][:len(names)], label="RMS residual")
    for bar, e in zip(bars, names):
        a.annotate(f"{eyes[e]['rms_px']:.3f} px\n{eyes[e].get('n_points', '?')} corners, {eyes[e].get('n_views', '?')} views",
                   (bar.get_x() + bar.get_width() / 2, bar.get_height()), ha="center", va="bottom", fontsize=8)
    a.set_ylim(0, max(rms) * 1.6 if rms else 1)
    a.set_ylabel("RMS residual (camera px)")
    a.set_title("Display fit: residual per eye")
    a.legend(loc="upper left")
    d = [eyes[e]["distance_m"] for e in names]
    sd = [2 * eyes[e]["distance_sd_m"] for e in names]
    b.errorbar(names, d, yerr=sd, fmt="o", capsize=6, color="tab:purple", label="measured d, 95 % interval")
    b.set_ylabel("virtual image distance d (m)")
    b.set_title("Display fit: measured distance per eye")
    b.ticklabel_format(axis="y", useOffset=False, style="plain")
    b.margins(x=0.6)
    b.grid(True, alpha=0.3)
    b.legend(loc="center")
    fig.tight_layout()
    return _png(fig)


def spaam_residuals_png(per_eye: dict) -> bytes:
    """Per eye: each alignment's reprojection residual (fit) and leave-one-out prediction error, in
    display pixels, by alignment. ``per_eye`` maps eye -> {residuals_px (n,2), loo_px (n,2) or None,
    model, rms_px, loo_rms_px}."""
    plt = _plt()
    names = [e for e in ("left", "right") if e in per_eye]
    fig, axes = plt.subplots(1, max(len(names), 1), figsize=(12, 3.8), squeeze=False)
    for ax, e in zip(axes[0], names):
        p = per_eye[e]
        r = np.linalg.norm(np.asarray(p["residuals_px"], float), axis=1)
        i = np.arange(1, len(r) + 1)
        _bars(ax, i - 0.2, r, 0.4, "tab:blue", f"fit residual (RMS {p['rms_px']:.2f} px)")
        top = float(r.max()) if r.size else 1.0
        if p.get("loo_px") is not None:
            lo = np.linalg.norm(np.asarray(p["loo_px"], float), axis=1)
            _bars(ax, i + 0.2, lo, 0.4, "tab:orange", f"leave-one-out error (RMS {p['loo_rms_px']:.2f} px)")
            top = max(top, float(lo.max()) if lo.size else 0.0)
        ax.set_ylim(0, top * 1.05 if top > 0 else 1.0)
        ax.set_xlabel("alignment")
        ax.set_ylabel("|error| (display px)")
        ax.set_title(f"SPAAM, {e} eye ({p['model']} model, {len(r)} alignments)")
        ax.set_xlim(0.3, len(r) + 0.7)
        step = max(1, len(r) // 10)
        ax.set_xticks(i[::step])
        ax.grid(True, axis="y", alpha=0.3)
        ax.legend(loc="upper left")
    fig.tight_layout()
    return _png(fig)


def simulation_check_png(rows) -> bytes:
    """Each estimate's error against the simulation's truth, in units of its own reported sd.
    ``rows``: dicts with label, error, sd (same unit) — rows without an sd are left out."""
    plt = _plt()
    rs = [r for r in rows if r.get("sd") and r["sd"] > 0 and r.get("error") is not None]
    fig, ax = plt.subplots(figsize=(9, 0.26 * max(len(rs), 3) + 1.3))
    z = [r["error"] / r["sd"] for r in rs]
    y = np.arange(len(rs))
    colors = ["tab:green" if abs(v) <= 2 else ("tab:orange" if abs(v) <= 3 else "tab:red") for v in z]
    _bars(ax, y, z, 0.8, colors, "error / reported sd", horizontal=True)
    ax.axvspan(-2, 2, color="tab:green", alpha=0.08, label="within 2 sd")
    ax.axvline(0, color="k", lw=0.8)
    ax.set_yticks(y)
    ax.set_yticklabels([r["label"] for r in rs])
    ax.invert_yaxis()
    ax.set_xlabel("(estimate - truth) / reported sd")
    ax.set_title("Simulation check: each estimate against the simulation's truth")
    lim = max(3.0, max((abs(v) for v in z), default=0) * 1.15)
    ax.set_xlim(-lim, lim)
    ax.grid(True, axis="x", alpha=0.3)
    ax.legend(loc="lower right")
    fig.tight_layout()
    return _png(fig)


def warm_up() -> None:
    """Draw one small figure with text and discard it: a process's first matplotlib figure loads
    its fonts and fills text caches (0.4-0.5 s of the first one, measured). ``arcal demo``'s helper
    process does this while it waits for the first calibration file."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(2.0, 1.5))
    ax.plot([0.0, 1.0], [0.0, 1.0], label="warm-up")
    ax.set_title("warm-up")
    ax.set_xlabel("x (px)")
    ax.legend()
    fig.tight_layout()
    _png(fig)
