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

from granflow.plots.files import save_figure  # noqa: E402
from granflow.plots.labels import LabelMap  # noqa: E402
from granflow.plots.ngf import SIZE_LABEL  # noqa: E402

#: the paper's coordinate of a configuration's fields
FIELDS_X = LabelMap("x_fields")


def _positive(y):
    y = np.asarray(y, float)
    return np.where(y > 0, y, np.nan)


def _point_label(p: dict, size: bool = False) -> str:
    at = (f"$\\tilde v$ = {p['v_tilde']:.3g}" if p.get("v_tilde") is not None
          else f"$\\mu_{{\\rm wall}}$ = {p['value']:.3g}")
    return f"{p['size']:g}, {at}" if size else at


def _drawn(y) -> bool:
    """Does a curve show on a log axis (any finite positive value)?"""
    y = _positive(y)
    return bool(np.isfinite(y).any())


def plot_fluidity(config: str, fields: dict, path) -> None:
    """fields_g.png (:func:`fluidity_figure`)."""
    save_figure(fluidity_figure(config, fields), path, bbox_tight=True)


def fluidity_figure(config: str, fields: dict):
    """g~(x) per point against NGF (lines), (delta_v/d) F(phi) (x) and g_loc (dotted).

    Colour: the point (its speed, legend of the points); line style and marker: what is
    drawn (legend of the kinds, only those drawn: g_loc (4) is zero below mu_s, so on a
    slow point's log axis it often does not show).  Both legends below the panels."""
    pts = fields["points"]
    sizes = sorted({p["size"] for p in pts})
    fig, axes = plt.subplots(1, len(sizes), figsize=(4.6 * len(sizes), 4), squeeze=False)
    kinds = {"dem": False, "kin": False, "ngf": False, "loc": False}
    point_handles = []
    for ax, size in zip(axes[0], sizes):
        mine = [p for p in pts if p["size"] == size]
        handles = []
        for k, p in enumerate(mine):
            col = f"C{k % 10}"
            (h,) = ax.plot(p["x"], _positive(p["g_tilde"]), "o", ms=4, mfc="w", color=col,
                           label=_point_label(p))
            handles.append(h)
            kinds["dem"] = kinds["dem"] or _drawn(p["g_tilde"])
            if p.get("g_kin_tilde") is not None and _drawn(p["g_kin_tilde"]):
                ax.plot(p["x"], _positive(p["g_kin_tilde"]), "x", ms=4, color=col)
                kinds["kin"] = True
            if _drawn(p["g_loc_tilde"]):
                # (dotted, with small dots: g_loc is 0 below mu_s, so often only a bin or two
                # near the moving wall have one, which a line alone would not show)
                ax.plot(p["x"], _positive(p["g_loc_tilde"]), ":.", color=col, lw=1, ms=3)
                kinds["loc"] = True
            if p.get("ngf_x") is not None and _drawn(p["ngf_g_tilde"]):
                ax.plot(p["ngf_x"], _positive(p["ngf_g_tilde"]), "-", color=col, lw=1.2)
                kinds["ngf"] = True
        ax.set_yscale("log")
        ax.set_xlabel(FIELDS_X.get(config, ""))
        ax.set_ylabel(r"$\tilde g = g\sqrt{m/P_{\rm wall}}$")
        ax.set_title(f"{config}, {SIZE_LABEL.get(config, 'size')} = {size:g}", fontsize=9)
        if len(handles) > len(point_handles):
            point_handles = handles
    from matplotlib.lines import Line2D

    style = {"dem": Line2D([], [], marker="o", mfc="w", color="0.3", ls="none",
                           label=r"DEM $\dot\gamma/\mu$ (2)"),
             "kin": Line2D([], [], marker="x", color="0.3", ls="none",
                           label=r"DEM $(\delta v/d)\,F(\phi)$, fitted $F$"),
             "ngf": Line2D([], [], color="0.3", ls="-",
                           label="NGF (2)-(3), same cell and speed"),
             "loc": Line2D([], [], color="0.3", ls=":", marker=".", ms=3, lw=1,
                           label=r"$g_{\rm loc}$ (4) of the measured $\mu$, $P$ (0 below "
                                 r"$\mu_s$: not drawn)")}
    fig.tight_layout()
    shown = [h for k, h in style.items() if kinds[k]]
    fig.legend(handles=shown, loc="upper left", bbox_to_anchor=(0.0, 0.0), fontsize=7,
               frameon=False, title="symbols", title_fontsize=7)
    fig.legend(handles=point_handles, loc="upper right", bbox_to_anchor=(1.0, 0.0),
               fontsize=7, frameon=False, title="colour: the point", title_fontsize=7,
               ncol=2 if len(point_handles) > 4 else 1)
    return fig


def _value_colours(pts: list):
    """Colour by the point's control value (v_tilde, log scale; the chute's mu_wall):
    (colormap, norm, value of each point, colourbar label)."""
    from matplotlib.colors import LogNorm, Normalize

    vt = [p.get("v_tilde") for p in pts]
    if all(v is not None and v > 0 for v in vt):
        vals = np.array(vt, float)
        lo, hi = vals.min(), vals.max()
        norm = LogNorm(lo / 1.5, hi * 1.5) if hi > lo else LogNorm(lo / 2, lo * 2)
        label = r"$\tilde v_{\rm wall}$ of the point"
    else:
        vals = np.array([p["value"] for p in pts], float)
        lo, hi = vals.min(), vals.max()
        norm = Normalize(lo - 0.01, hi + 0.01) if hi > lo else Normalize(lo - 0.05, lo + 0.05)
        label = r"$\mu_{\rm wall}$ (target) of the point"
    return plt.get_cmap("viridis"), norm, vals, label


MARKERS = "osD^v<>ph"


def plot_F_phi(fields: dict, path, config: str | None = None) -> None:
    """F = g d / delta_v against phi (all bins but the wall bins), with the linear fit;
    colour the point's speed (colourbar), marker its size."""
    fig, ax = plt.subplots(figsize=(5.2, 4))
    pts = fields["points"]
    cmap, norm, vals, clabel = _value_colours(pts) if pts else (None, None, [], "")
    sizes = sorted({p["size"] for p in pts})
    for p, val in zip(pts, vals):
        phi = np.asarray(p["phi"], float)[1:-1]
        F = _positive(np.asarray(p["F"], float)[1:-1])
        ax.plot(phi, F, MARKERS[sizes.index(p["size"]) % len(MARKERS)], ms=3.5, mfc="w",
                color=cmap(norm(val)))
    _size_legend(ax, sizes, config)
    fit = fields.get("F_phi") or {}
    if fit.get("phi_range"):
        ph = np.linspace(*fit["phi_range"], 20)
        ax.plot(ph, fit["F0"] + fit["F1"] * ph, "k-",
                label=f"fit F = {fit['F0']:.3g} {fit['F1']:+.3g} $\\phi$")
    ax.set_xlabel(r"$\phi$")
    ax.set_ylabel(r"$F = g d/\delta v$")
    ax.set_title(r"kinematic fluidity ratio (section 3: $g = (\delta v/d) F(\phi)$)",
                 fontsize=9)
    if pts:
        fig.colorbar(plt.cm.ScalarMappable(norm=norm, cmap=cmap), ax=ax, label=clabel)
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(0.0, -0.15), frameon=False,
              ncol=2)
    save_figure(fig, path, bbox_tight=True)


def _size_legend(ax, sizes, config) -> None:
    """Proxy entries for the markers of the sizes (the colours are the colourbar's)."""
    if len(sizes) < 2:
        return
    cfg_label = SIZE_LABEL.get(config, "size")
    for k, s in enumerate(sizes):
        ax.plot([], [], MARKERS[k % len(MARKERS)], mfc="w", color="0.3", ls="none",
                label=f"{cfg_label} = {s:g}")


def plot_local_mu_I(fields: dict, path, mu_s: float, b: float,
                    config: str | None = None) -> None:
    """fields_mu_I.png (:func:`local_mu_I_figure`)."""
    save_figure(local_mu_I_figure(fields, mu_s, b, config), path, bbox_tight=True)


def local_mu_I_figure(fields: dict, mu_s: float, b: float, config: str | None = None):
    """Local mu against local I, every bin of every point (wall bins open), with eq. (1);
    colour: the point's speed (colourbar), marker: its size."""
    fig, ax = plt.subplots(figsize=(5.2, 4))
    Imax = 0.0
    pts = fields["points"]
    cmap, norm, vals, clabel = _value_colours(pts) if pts else (None, None, [], "")
    sizes = sorted({p["size"] for p in pts})
    for p, val in zip(pts, vals):
        I = np.asarray(p["I"], float)
        mu = np.asarray(p["mu"], float)
        wall = np.zeros(I.size, bool)
        wall[[0, -1]] = True
        col = cmap(norm(val))
        mk = MARKERS[sizes.index(p["size"]) % len(MARKERS)]
        ax.plot(I[~wall], mu[~wall], mk, ms=3.5, color=col)
        ax.plot(I[wall], mu[wall], mk, ms=3.5, mfc="w", color=col)
        if np.isfinite(I).any():
            Imax = max(Imax, float(np.nanmax(I)))
    x = np.linspace(0.0, max(Imax, 0.05) * 1.1, 50)
    ax.plot(x, mu_s + b * x, "k-", label=rf"(1): $\mu_s$={mu_s}, $b$={b}")
    ax.plot([], [], "o", ms=3.5, color="0.3", ls="none", label="bulk bin")
    ax.plot([], [], "o", ms=3.5, mfc="w", color="0.3", ls="none", label="bin next to a wall")
    _size_legend(ax, sizes, config)
    ax.set_xlabel(r"local $I = \dot\gamma\sqrt{m/P}$")
    ax.set_ylabel(r"local $\mu = |\tau|/P$")
    ax.set_xlim(left=min(0.0, ax.get_xlim()[0]))
    ax.set_title("local rheology, 2 d bins", fontsize=9)
    if pts:
        fig.colorbar(plt.cm.ScalarMappable(norm=norm, cmap=cmap), ax=ax, label=clabel)
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(0.0, -0.15), frameon=False,
              ncol=2)
    return fig
