"""NGF figures in the style of the paper: loci (Figs. 2c, 3c, 4b, 5), flow curves (2b, 3b),
normalised velocity profiles with mu-field insets (2d, 3d).  Inputs are the plain dicts of
results.json, so a figure can be redrawn from a run folder without recomputing anything."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from granflow.plots.files import save_figure  # noqa: E402
from granflow.plots.labels import LabelMap, is_gravity_driven  # noqa: E402
from granflow.scenes import configuration  # noqa: E402

#: by configuration name: the size, the swept or measured stress ratio, the threshold
#: equation and the NGF profiles' coordinate, as the scene table labels them
SIZE_LABEL = LabelMap("size")
MU_LABEL = LabelMap("mu")
EQ = LabelMap("eq")
X_LABEL = LabelMap("x_ngf")


def set_locus_axes(ax, xs, ys) -> None:
    """The axes of a threshold locus (the NGF run's and the DEM run's draw theirs alike, so
    the two figures of one run read on one scale): a log size axis when the sizes cover more
    than a factor 8 (the model's locus over decades), the mu_wall axis spanning every drawn
    value with a margin."""
    xs = [x for x in xs if x is not None and np.isfinite(x)]
    ys = [y for y in ys if y is not None and np.isfinite(y) and y > 0]
    if ys:
        lo, hi = min(ys), max(ys)
        if hi / lo > 8:
            ax.set_yscale("log")
            ax.set_ylim(lo / 1.25, hi * 1.25)
        else:
            pad = 0.1 * (hi - lo) or 0.2 * hi
            ax.set_ylim(max(0.0, lo - pad), hi + pad)
    if xs:
        pad = 0.06 * (max(xs) - min(xs)) or 0.02
        ax.set_xlim(min(xs) - pad, max(xs) + pad)


def plot_locus(ngf: dict, path) -> None:
    """Flow-threshold locus: size against mu_wall, flowing to the right (Figs. 2c, 3c, 4b)."""
    save_figure(ngf_locus_figure(ngf), path)


def ngf_locus_figure(ngf: dict):
    """The figure of :func:`plot_locus`."""
    c = ngf["config"]
    fig, ax = plt.subplots(figsize=(4.5, 4))
    loc = ngf["locus"]
    ax.plot([p["mu_wall"] for p in loc], [p["size"] for p in loc], "k-",
            label=f"NGF analytic {EQ[c]}")
    th = ngf["thresholds"]
    ax.plot([p["mu_wall"] for p in th], [p["size"] for p in th], "o", mfc="w", mec="C3",
            label="spec sizes")
    ax.axvline(ngf["mu_s"], color="0.6", ls=":", label=r"$\mu_s$")
    set_locus_axes(ax, [p["mu_wall"] for p in loc + th] + [ngf["mu_s"]],
                   [p["size"] for p in loc + th])
    ax.set_xlabel(MU_LABEL[c])
    ax.set_ylabel(SIZE_LABEL[c])
    ax.set_title(f"flow threshold locus, {c}")
    ax.text(0.97, 0.5, "flow", transform=ax.transAxes, ha="right", color="0.4")
    ax.text(0.03, 0.03, "no flow", transform=ax.transAxes, ha="left", va="bottom", color="0.4")
    ax.legend(loc="upper right", fontsize=8)
    return fig


def plot_flowcurves(ngf: dict, path) -> None:
    """mu_wall against v_tilde per size, with the threshold as a dashed plateau (Figs. 2b, 3b)."""
    c = ngf["config"]
    fig, ax = plt.subplots(figsize=(5, 4))
    thr = {p["size"]: p["mu_wall"] for p in ngf["thresholds"]}
    for k, cur in enumerate(ngf["flow_curves"]):
        pts = [p for p in cur["points"] if p["v_tilde"]]
        col = f"C{k}"
        ax.semilogx([p["v_tilde"] for p in pts], [p["mu_wall"] for p in pts], "-", color=col,
                    label=f"{SIZE_LABEL[c]} = {cur['size']:g}: NGF in the paper's cell")
        ax.axhline(thr[cur["size"]], color=col, ls="--", lw=0.8)
        cell = cur.get("mu_wall_cell_threshold")
        if cell is not None:
            ax.axhline(cell, color=col, ls=":", lw=0.8)
    # (the line styles, once: each size's colour as above)
    ax.plot([], [], "k--", lw=0.8, label=f"analytic root {EQ[c]} (semi-infinite system)")
    if any(cur.get("mu_wall_cell_threshold") is not None for cur in ngf["flow_curves"]):
        ax.plot([], [], "k:", lw=0.8, label="threshold of the cell (where its curve ends)")
    ax.set_xlabel(r"$\tilde v_{\rm wall}$")
    ax.set_ylabel(r"$\mu_{\rm wall}$")
    ax.set_title(f"NGF flow curves (2)+(3), {c}: the cell's curves level off at the cell's "
                 f"threshold,\nnot at the semi-infinite root {EQ[c]}", fontsize=8)
    ax.legend(fontsize=7)
    save_figure(fig, path)


def plot_profiles(ngf: dict, path) -> None:
    """Normalised steady velocity v/v_wall with inset mu/mu_wall (Figs. 2d, 3d)."""
    c = ngf["config"]
    fig, ax = plt.subplots(figsize=(5, 4))
    ins = ax.inset_axes([0.55, 0.45, 0.4, 0.45])
    for k, pr in enumerate(ngf["profiles"]):
        x = np.asarray(pr["x"], dtype=float)
        x = configuration(c).ngf_profile(x, pr["v_over_v_wall"], 1.0)[0]
        ax.plot(x, pr["v_over_v_wall"], color=f"C{k}", label=f"{SIZE_LABEL[c]} = {pr['size']:g}")
        ins.plot(x, pr["mu_over_mu_wall"], color=f"C{k}")
    ax.set_xlabel(X_LABEL[c])
    ax.set_ylabel(r"$v/v_{\rm wall}$" if not is_gravity_driven(c) else r"$v/v(0)$")
    ins.set_ylabel(r"$\mu/\mu_{\rm wall}$", fontsize=7)
    ins.tick_params(labelsize=7)
    ax.set_title(rf"NGF steady profiles at $\tilde v_{{\rm wall}}$ = {ngf['profile_v_tilde']:g}, {c}",
                 fontsize=9)
    ax.legend(fontsize=8, loc="lower left")
    save_figure(fig, path)


def plot_mu_I(ngf: dict, path) -> None:
    """Local rheology (1), mu = mu_s + b I, as in Fig. 1b."""
    fig, ax = plt.subplots(figsize=(4.5, 4))
    I = np.linspace(0, 0.25, 50)
    ax.plot(I, ngf["mu_s"] + ngf["b"] * I, "k-",
            label=rf"$\mu_s + bI$, $\mu_s$={ngf['mu_s']}, $b$={ngf['b']}")
    ax.plot([p["I"] for p in ngf["mu_I"]], [p["mu"] for p in ngf["mu_I"]], "o", mfc="w",
            label="sweep points")
    ax.set_xlabel(r"$I$")
    ax.set_ylabel(r"$\mu$")
    ax.legend(fontsize=8)
    save_figure(fig, path)


def plot_fig5(loci: dict, path) -> None:
    """Fig. 5: the four analytic loci, size against the largest mu of each configuration."""
    fig, ax = plt.subplots(figsize=(5, 4.2))
    for k, (c, pts) in enumerate(loci.items()):
        ax.plot([p["mu_wall"] for p in pts], [p["size"] for p in pts], color=f"C{k}",
                label=f"{c} {EQ[c]}: {SIZE_LABEL[c]}")
    ax.set_xlabel(r"max $\mu$  ($\tan\theta$ or $\mu_{\rm wall}$)")
    ax.set_ylabel("size / d")
    ax.set_xlim(left=0.25, right=0.6)
    ax.set_ylim(0, 100)
    ax.set_title("NGF flow thresholds (Fig. 5)", fontsize=10)
    ax.legend(fontsize=8)
    save_figure(fig, path)


def ngf_figures(ngf: dict) -> list:
    """(filename, draw(path)) pairs for a run's NGF results."""
    if "mu_I" in ngf:               # a homogeneous cell: the local rheology only
        return [("ngf_mu_I.png", lambda p: plot_mu_I(ngf, p))]
    figs = [("ngf_locus.png", lambda p: plot_locus(ngf, p))]
    if ngf.get("flow_curves"):
        figs.append(("ngf_flowcurves.png", lambda p: plot_flowcurves(ngf, p)))
    if ngf.get("profiles"):
        figs.append(("ngf_profiles.png", lambda p: plot_profiles(ngf, p)))
    return figs
