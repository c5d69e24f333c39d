"""Figures of the NGF fields measured in the DEM, drawn from results.json "fields" only.

* fields_g.png    -- measured fluidity g~(x) = g sqrt(m/P_wall) (eq. 2: gamma_dot / mu) per
  point, against the steady NGF solution at the same wall speed (lines, eqs. 2-3), the
  kinematic estimate (delta_v / d) F(phi) with the run's fitted F (crosses, section 3) and
  the local fluidity g_loc (eq. 4) of the measured mu and P (dotted); one panel per size
* fields_F_phi.png -- F = g d / delta_v against phi, all points, with the linear fit
* fields_mu_I.png  -- local mu against local I over all bins of all points, with eq. (1)
"""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from granflow.plots.dem import pr_label  # noqa: E402
from granflow.plots.ngf import SIZE_LABEL, _save  # noqa: E402


def _positive(y):
    y = np.asarray(y, float)
    return np.where(y > 0, y, np.nan)


def plot_fluidity(config: str, fields: dict, path) -> None:
    """g~(x) per point against NGF (lines), (delta_v/d) F(phi) (x) and g_loc (dotted)."""
    pts = fields["points"]
    sizes = sorted({p["size"] for p in pts})
    fig, axes = plt.subplots(1, len(sizes), figsize=(4.6 * len(sizes), 4), squeeze=False)
    for ax, size in zip(axes[0], sizes):
        mine = [p for p in pts if p["size"] == size]
        for k, p in enumerate(mine):
            col = f"C{k % 10}"
            lab = (f"$\\tilde v$={p['v_tilde']:.3g}" if p.get("v_tilde") is not None
                   else f"$\\mu_{{\\rm wall}}$={p['value']:.3g}")
            ax.plot(p["x"], _positive(p["g_tilde"]), "o", ms=4, mfc="w", color=col, label=lab)
            if p.get("g_kin_tilde") is not None:
                ax.plot(p["x"], _positive(p["g_kin_tilde"]), "x", ms=4, color=col)
            ax.plot(p["x"], _positive(p["g_loc_tilde"]), ":", color=col, lw=1)
            if p.get("ngf_x") is not None:
                ax.plot(p["ngf_x"], _positive(p["ngf_g_tilde"]), "-", color=col, lw=1.2)
        ax.set_yscale("log")
        ax.set_xlabel(pr_label(config) if config != "annular" else r"$r/d$")
        ax.set_ylabel(r"$g\sqrt{m/P_{\rm wall}}$")
        ax.set_title(f"{config}, {SIZE_LABEL.get(config, 'size')} = {size:g}: "
                     "o DEM $\\dot\\gamma/\\mu$, x $(\\delta v/d)F(\\phi)$,\n"
                     "- NGF (2)-(3), : $g_{\\rm loc}$ (4)", fontsize=8)
        ax.legend(fontsize=7)
    _save(fig, path)


def plot_F_phi(fields: dict, path) -> None:
    """F = g d / delta_v against phi (all bins but the wall bins), with the linear fit."""
    fig, ax = plt.subplots(figsize=(4.5, 4))
    for k, p in enumerate(fields["points"]):
        phi = np.asarray(p["phi"], float)[1:-1]
        F = np.asarray(p["F"], float)[1:-1]
        lab = (f"{p['size']:g}, $\\tilde v$={p['v_tilde']:.3g}" if p.get("v_tilde") is not None
               else f"{p['size']:g}, $\\mu_{{\\rm wall}}$={p['value']:.3g}")
        ax.plot(phi, _positive(F), "o", ms=3, mfc="w", color=f"C{k % 10}", label=lab)
    fit = fields.get("F_phi") or {}
    if fit.get("phi_range"):
        ph = np.linspace(*fit["phi_range"], 20)
        ax.plot(ph, fit["F0"] + fit["F1"] * ph, "k-",
                label=f"fit F = {fit['F0']:.3g} {fit['F1']:+.3g} $\\phi$")
    ax.set_xlabel(r"$\phi$")
    ax.set_ylabel(r"$F = g d/\delta v$")
    ax.set_title(r"kinematic fluidity ratio (section 3: $g = (\delta v/d) F(\phi)$)",
                 fontsize=9)
    ax.legend(fontsize=6)
    _save(fig, path)


def plot_local_mu_I(fields: dict, path, mu_s: float, b: float) -> None:
    """Local mu against local I, every bin of every point (wall bins open), with eq. (1)."""
    fig, ax = plt.subplots(figsize=(4.5, 4))
    Imax = 0.0
    for k, p in enumerate(fields["points"]):
        I = np.asarray(p["I"], float)
        mu = np.asarray(p["mu"], float)
        wall = np.zeros(I.size, bool)
        wall[[0, -1]] = True
        col = f"C{k % 10}"
        ax.plot(I[~wall], mu[~wall], "o", ms=3, color=col)
        ax.plot(I[wall], mu[wall], "o", ms=3, mfc="w", color=col)
        if np.isfinite(I).any():
            Imax = max(Imax, float(np.nanmax(I)))
    x = np.linspace(0.0, max(Imax, 0.05) * 1.1, 50)
    ax.plot(x, mu_s + b * x, "k-", label=rf"(1): $\mu_s$={mu_s}, $b$={b}")
    ax.set_xlabel(r"local $I = \dot\gamma\sqrt{m/P}$")
    ax.set_ylabel(r"local $\mu = |\tau|/P$")
    ax.set_xlim(left=min(0.0, ax.get_xlim()[0]))
    ax.set_title("local rheology, 2 d bins (open: next to a wall)", fontsize=9)
    ax.legend(fontsize=8, loc="lower right")
    _save(fig, path)
