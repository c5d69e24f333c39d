"""The figure of ``granflow fit`` (fit.png), drawn from the fit dict only (never refits).

Left: planar-shear mu(I) with error bars, the fitted line mu_s + b I (solid, 95% band) and the
paper's (dashed).  Right: the flow thresholds of each configuration, size against mu_wall with
error bars (chute widths with only one bound as triangles), the NGF locus for the fitted A
(solid) and for the paper's mu_s = 0.272, A = 0.90 (dashed).
"""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.ticker import NullFormatter, ScalarFormatter  # noqa: E402

from granflow.plots.files import save_figure  # noqa: E402
from granflow.plots.labels import LabelMap  # noqa: E402

#: by configuration name: its colour and its size's symbol (the scene table's labels)
COLORS = LabelMap("color")
SIZE_NAME = LabelMap("symbol")


def _panel_mu_I(ax, fit: dict) -> None:
    P = fit["paper"]
    m = fit.get("mu_I")
    ax.set_xlabel(r"$I$")
    ax.set_ylabel(r"$\mu$")
    ax.set_title("local rheology (planar shear)", fontsize=9)
    if not m:
        ax.text(0.5, 0.5, "no planar-shear data", ha="center", va="center",
                transform=ax.transAxes, color="0.4")
        return
    pts = m["points"]
    I_max = max(0.25, 1.1 * max(p["I"] for p in pts))
    I = np.linspace(0.0, I_max, 60)
    ms, b = m["mu_s"]["value"], m["b"]["value"]
    cov = np.asarray(m["cov"], float)
    X = np.stack([np.ones_like(I), I], axis=1)
    band = 1.959963984540054 * np.sqrt(np.einsum("ij,jk,ik->i", X, cov, X))
    ax.fill_between(I, ms + b * I - band, ms + b * I + band, color="0.85", lw=0)
    ax.plot(I, ms + b * I, "k-", label=rf"fit: $\mu_s$={ms:.3f}, $b$={b:.3f}")
    ax.plot(I, P["mu_s"] + P["b"] * I, "k--",
            label=rf"paper: $\mu_s$={P['mu_s']}, $b$={P['b']}")
    ax.errorbar([p["I"] for p in pts], [p["mu"] for p in pts],
                xerr=[p["I_err"] for p in pts], yerr=[p["mu_err"] for p in pts], fmt="o",
                mfc="w", mec="C3", ecolor="C3", capsize=2, label=f"DEM (n={m['n']})")
    ax.set_xlim(0, I_max)
    ax.legend(fontsize=7, loc="upper left")


def _panel_thresholds(ax, fit: dict) -> None:
    P = fit["paper"]
    t = fit.get("thresholds")
    curves = fit.get("curves") or {}
    ax.set_xlabel("size / d  (" + ", ".join(
        rf"${SIZE_NAME.get(c, 's')}$: {c}" for c in sorted(curves)) + ")", fontsize=7)
    ax.set_ylabel(r"$\mu_{\rm wall}$ at the flow threshold")
    if t:
        ax.set_title(rf"thresholds: NGF fit $A$={t['A']['value']:.3f}, $\mu_s$="
                     rf"{t['mu_s']['value']:.3f} (solid); paper $A$={P['A']:.2f} (dashed)",
                     fontsize=8)
    else:
        ax.set_title(rf"thresholds: paper $A$={P['A']:.2f} (dashed), no fit", fontsize=8)
    pts = t["points"] if t else []
    bounds = fit.get("bounds_only") or []
    configs = sorted({p["config"] for p in pts} | {p["config"] for p in bounds} | set(curves))
    if not configs:
        ax.text(0.5, 0.5, "no threshold data", ha="center", va="center",
                transform=ax.transAxes, color="0.4")
        return
    for c in configs:
        col = COLORS.get(c, "C5")
        cur = curves.get(c)
        if cur and "fit" in cur:
            ax.plot(cur["size"], cur["fit"], "-", color=col)
        if cur and "paper" in cur:
            ax.plot(cur["size"], cur["paper"], "--", color=col)
        mine = [p for p in pts if p["config"] == c]
        if mine:
            ax.errorbar([p["size"] for p in mine], [p["mu_wall"] for p in mine],
                        yerr=[p["err"] for p in mine], fmt="o", color=col, mfc="w", capsize=2,
                        label=f"{c} (n={len(mine)})")
        bnd = [p for p in bounds if p["config"] == c]
        up = [p for p in bnd if p.get("upper") is not None]
        lo = [p for p in bnd if p.get("lower") is not None]
        if up:
            ax.plot([p["size"] for p in up], [p["upper"] for p in up], "v", color=col, mfc="w",
                    label=f"{c}: upper bound only")
        if lo:
            ax.plot([p["size"] for p in lo], [p["lower"] for p in lo], "^", color=col, mfc="w",
                    label=f"{c}: lower bound only")
    if t:
        ax.axhline(t["mu_s"]["value"], color="0.5", ls=":", lw=1, label=r"$\mu_s$ (fit)")
    ax.set_xscale("log")
    ax.xaxis.set_major_formatter(ScalarFormatter())
    ax.xaxis.set_minor_formatter(NullFormatter())
    lo, hi = ax.get_xlim()
    ticks = [v for v in (1, 2, 5, 10, 20, 50, 100, 200, 500, 1000, 2000) if lo <= v <= hi]
    if len(ticks) >= 2:
        ax.set_xticks(ticks)
    ax.legend(fontsize=7)


def plot_fit(fit: dict, path) -> None:
    """Two panels: mu(I) with the fitted and the paper's lines; thresholds with NGF loci."""
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(10, 4.2))
    _panel_mu_I(a1, fit)
    _panel_thresholds(a2, fit)
    save_figure(fig, path)


__all__ = ["plot_fit"]
