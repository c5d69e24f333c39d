"""DEM figures in the style of the paper, drawn from results.json dicts only (never re-runs).

* Fig. 1b  -- mu against I from planar shear, with the paper's fit mu = mu_s + b I
* Figs. 2b, 3b -- mu_wall against v_tilde per size, NGF flow curves overlaid
* Figs. 2c, 3c, 4b -- flow-threshold locus (DEM points with error bars, NGF analytic curve)
* Figs. 2d, 3d -- normalised velocity profiles, measured mu/mu_wall in the inset, against
  the NGF profile and the anticipated mu-field
* the chute's kinetic energy per grain against mu_wall with the two criteria
"""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from granflow.plots.labels import LabelMap, is_gravity_driven, labels  # noqa: E402
from granflow.plots.files import save_figure  # noqa: E402
from granflow.plots.ngf import EQ, MU_LABEL, SIZE_LABEL, set_locus_axes  # noqa: E402


def plot_fig1b(mu_I: list, path, mu_s: float = 0.272, b: float = 1.168) -> None:
    """Fig. 1b: measured mu(I) with error bars, the paper's fit and its +-0.02 band."""
    fig, ax = plt.subplots(figsize=(4.5, 4))
    I = np.linspace(0.0, max(0.25, max((p["I"] for p in mu_I), default=0.2) * 1.1), 50)
    ax.plot(I, mu_s + b * I, "k-", label=rf"fit (1): $\mu_s$={mu_s}, $b$={b}")
    ax.fill_between(I, mu_s + b * I - 0.02, mu_s + b * I + 0.02, color="0.85",
                    label=r"$\pm 0.02$")
    ax.errorbar([p["I"] for p in mu_I], [p["mu"] for p in mu_I],
                xerr=[p.get("I_err", 0.0) for p in mu_I],
                yerr=[p["mu_err"] for p in mu_I], fmt="o", mfc="w", mec="C3", ecolor="C3",
                capsize=2, label="granflow DEM")
    ax.set_xlabel(r"$I = \dot\gamma\sqrt{m/P}$")
    ax.set_ylabel(r"$\mu = \tau/P$")
    ax.set_xlim(0, I[-1])
    ax.set_title("planar shear, steady state (Fig. 1b)", fontsize=10)
    ax.legend(fontsize=8, loc="upper left")
    save_figure(fig, path)


def plot_dem_flowcurves(config: str, curves: list, ngf: dict | None, path,
                        cell: list | None = None) -> None:
    """mu_wall(v_tilde) per size: DEM symbols with error bars, NGF lines (Figs. 2b, 3b) --
    in the cell as simulated (``cell``: results "ngf_cell") where given, else the spec's."""
    fig, ax = plt.subplots(figsize=(5, 4))
    ngf_by_size = {c["size"]: c for c in (ngf or {}).get("flow_curves", [])}
    cell_by_size = {c["size"]: c for c in (cell or [])}
    for k, cur in enumerate(curves):
        col = f"C{k}"
        ax.errorbar(cur["v_tilde"], cur["mu_wall"], yerr=cur["mu_wall_err"], fmt="o",
                    color=col, mfc="w", capsize=2,
                    label=f"{SIZE_LABEL.get(config, 'size')} = {cur['size']:g}")
        n = cell_by_size.get(cur["size"]) or ngf_by_size.get(cur["size"])
        if n:
            pts = [p for p in n.get("flow_curve", n.get("points", [])) if p.get("v_tilde")]
            ax.plot([p["v_tilde"] for p in pts], [p["mu_wall"] for p in pts], "-", color=col)
    ax.set_xscale("log")
    ax.set_xlabel(r"$\tilde v_{\rm wall}$")
    ax.set_ylabel(r"$\mu_{\rm wall}$")
    ax.set_title(f"{config}: DEM (symbols), NGF (2)+(3) in the same cell (lines)", fontsize=9)
    ax.legend(fontsize=8)
    save_figure(fig, path)


def plot_dem_locus(config: str, thresholds: list, ngf: dict | None, path) -> None:
    """Flow-threshold locus: DEM thresholds (or the chute's bounds), NGF analytic curve."""
    fig = dem_locus_figure(config, thresholds, ngf)
    fig.savefig(path, dpi=130, bbox_inches="tight")
    plt.close(fig)


def dem_locus_figure(config: str, thresholds: list, ngf: dict | None):
    """The figure of :func:`plot_dem_locus`; its axes span the data and the model curve (a
    log size axis when the sizes cover more than a decade)."""
    fig, ax = plt.subplots(figsize=(4.5, 4))
    xs, ys = [], []          # every drawn point, data and model: the axes span them all
    if ngf and ngf.get("locus"):
        loc = ngf["locus"]
        ax.plot([p["mu_wall"] for p in loc], [p["size"] for p in loc], "k-",
                label=f"NGF analytic {EQ.get(config, '')}")
        xs += [p["mu_wall"] for p in loc]
        ys += [p["size"] for p in loc]
    sizes = [t["size"] for t in thresholds]
    ys += sizes
    for t in thresholds:
        for k in ("mu_wall_lower", "mu_wall_upper", "mu_wall_upper_bound", "ngf_mu_wall_cell"):
            if t.get(k) is not None:
                xs.append(t[k])
        if t.get("mu_wall") is not None:
            e = t.get("mu_wall_err") or 0.0
            xs += [t["mu_wall"] - e, t["mu_wall"] + e]
    if is_gravity_driven(config):
        for k, t in enumerate(thresholds):
            lo, hi = t.get("mu_wall_lower"), t.get("mu_wall_upper")
            if lo is not None and hi is not None:
                ax.plot([lo, hi], [t["size"]] * 2, "k:", lw=1)
            for m, key, mark, name in ((lo, "mu_wall_lower_err", ">", "DEM lower bound"),
                                       (hi, "mu_wall_upper_err", "<", "DEM upper bound")):
                if m is not None:
                    # (pooled over packings: the bisection's resolution and their spread)
                    e = t.get(key) or 0.0
                    ax.errorbar([m], [t["size"]], xerr=[e] if e else None, fmt=mark,
                                color="C3", capsize=2, label=name if k == 0 else None)
                    xs += [m - e, m + e]
    else:
        ok = [t for t in thresholds if t.get("mu_wall") is not None]
        if ok:
            ax.errorbar([t["mu_wall"] for t in ok], [t["size"] for t in ok],
                        xerr=[t["mu_wall_err"] for t in ok], fmt="o", mfc="w", mec="C3",
                        ecolor="C3", capsize=2, label="DEM plateau")
        # a plateau not reached: only the bound mu_c <= mu_wall(slowest point)
        ub = [t for t in thresholds if t.get("mu_wall") is None
              and t.get("mu_wall_upper_bound") is not None]
        if ub:
            ax.plot([t["mu_wall_upper_bound"] for t in ub], [t["size"] for t in ub], "<",
                    color="C3", label="DEM: plateau not reached (upper bound)")
    cells = [t for t in thresholds if t.get("ngf_mu_wall_cell") is not None]
    if cells:
        ax.plot([t["ngf_mu_wall_cell"] for t in cells], [t["size"] for t in cells], "s",
                mfc="none", mec="k", ms=7, label="NGF, the cell as simulated")
    if ngf:
        ax.axvline(ngf["mu_s"], color="0.6", ls=":", label=r"$\mu_s$")
        xs.append(ngf["mu_s"])
    ax.set_xlabel(MU_LABEL.get(config, r"$\mu_{\rm wall}$"))
    ax.set_ylabel(SIZE_LABEL.get(config, "size"))
    set_locus_axes(ax, xs, ys)
    ax.set_title(f"flow threshold locus, {config}", fontsize=10)
    ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.02, 1.0), frameon=False)
    return fig


def plot_dem_profiles(config: str, profiles: list, path) -> None:
    """Normalised steady velocity (and mu/mu_wall inset) per size, DEM against NGF."""
    fig, ax = plt.subplots(figsize=(5, 4))
    ins = ax.inset_axes([0.55, 0.45, 0.4, 0.45])
    for k, pr in enumerate(profiles):
        col = f"C{k}"
        x = np.asarray(pr["x"], float)
        at = (rf", $\tilde v$ = {pr['v_tilde']:.2g}" if pr.get("v_tilde") else
              rf", $\mu_{{\rm wall}}$ = {pr['value']:.3g}")
        first = ""
        if pr.get("v_first") is not None and np.isfinite(pr["v_first"]):
            first = f"; first layer {pr['v_first']:.2f}"
            if pr.get("ngf_v_first") is not None:
                first += f" (NGF {pr['ngf_v_first']:.2f})"
        ax.plot(x, pr["v"], "o", ms=3, mfc="w", color=col,
                label=f"{SIZE_LABEL.get(config, 'size')} = {pr['size']:g}{at}{first}")
        if pr.get("ngf_x") is not None:
            ax.plot(pr["ngf_x"], pr["ngf_v"], "-", color=col)
        ins.plot(x, pr["mu_ratio"], ".", ms=2, color=col)
        if pr.get("mu_anticipated") is not None:
            ins.plot(x, pr["mu_anticipated"], "-", color=col, lw=0.8)
    ax.set_xlabel(pr_label(config))
    ax.set_ylabel(r"$v/v_{\max}$" if is_gravity_driven(config) else r"$v/v_{\rm wall}$")
    ins.set_ylabel(r"$\mu/\mu_{\rm wall}$", fontsize=7)
    ins.tick_params(labelsize=7)
    lines = ("NGF in the same cell at the same speed (lines)"
             if any(pr.get("ngf_x") is not None for pr in profiles) else
             "no NGF solution for this cell")
    ax.set_title(f"{config}: steady profiles, DEM (symbols),\n{lines}", fontsize=9)
    ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.15), frameon=False)
    save_figure(fig, path)


#: the coordinate of a configuration's steady profiles
PROFILE_X = LabelMap("x")


def pr_label(config: str) -> str:
    return PROFILE_X.get(config, "")


def plot_chute_energy(points: list, path, ekin_flow: float, ekin_arrest: float,
                      config: str = "chute") -> None:
    """Chute (inclined plane): <E_kin> and the median-filtered <E_kin> per grain against the
    target mu_wall (tan(theta)), per width (layer thickness)."""
    fig, ax = plt.subplots(figsize=(5, 4))
    # (a warm target's run replaced by its run from the flowing start is not drawn)
    points = [p for p in points if not p.get("superseded_by")]
    widths = sorted({p["size"] for p in points})
    for k, W in enumerate(widths):
        pts = sorted((p for p in points if p["size"] == W), key=lambda p: p["value"])
        mw = [p["value"] for p in pts]
        ax.semilogy(mw, [max(p["ekin"], 1e-16) for p in pts], "o-", color=f"C{k}", mfc="w",
                    label=f"{SIZE_LABEL[config]} = {W:g}")
        ax.semilogy(mw, [max(p.get("ekin_filtered", p["ekin"]), 1e-16) for p in pts], "x:",
                    color=f"C{k}")
    ax.axhline(ekin_flow, color="0.4", ls="--", lw=0.8, label="flow (upper bound)")
    ax.axhline(ekin_arrest, color="0.4", ls=":", lw=0.8, label="arrest (lower bound)")
    ax.set_xlabel(MU_LABEL[config])
    ax.set_ylabel(r"$\langle E_{\rm kin}\rangle / (P_{\rm wall} d^2)$ per grain")
    name = labels(config).title
    ax.set_title(f"{name}: kinetic energy (o: raw, x: median-filtered)", fontsize=9)
    ax.legend(fontsize=7)
    save_figure(fig, path)
