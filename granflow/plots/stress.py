"""Stress-controlled ramps (granflow.runner.ramp), drawn from results.json dicts only.

One panel per size: the wall speed v_tilde each held step reached (in the second half of its
hold) against the applied mu_applied.  What a step is decides how it is drawn:

* **flowing** (the ramp's criterion: the wall still travels ``stress.flow_displacement_over_d``
  per half hold at the end of the hold): filled markers, the steps of one ramp joined by a line;
* **creeping**: not flowing by that criterion, yet the wall moved more than
  :data:`CREEP_TRAVEL_D` in the measurement window (e.g. v_tilde ~ 7e-4 on a quick annulus):
  open markers at the speed it had, not joined -- a step that creeps is not arrested;
* **arrested**: the wall moved less than :data:`CREEP_TRAVEL_D` (elastic motion only): a
  speed bound, drawn as an open marker with a downward arrow in a strip of its own under the
  panel ("arrested"), never at a made-up speed on the speed axis.

The rate-controlled flow curve mu_wall(v_tilde) of the same size (axes swapped), its plateau
and the two threshold brackets (shaded) are drawn with them; one legend for all panels, below
them, with the brackets in it.
"""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.patches import Patch  # noqa: E402

from granflow.plots.ngf import SIZE_LABEL  # noqa: E402

STYLE = {"down": ("v", "C0", "ramp down (cessation)"), "up": ("^", "C3", "ramp up (start-up)")}

#: wall travel (d) in a step's measurement window (the second half of its hold) below which a
#: step that does not flow is drawn as arrested: a static packing's wall moves only
#: elastically, by ~P/k_n ~ 1e-4 d; more than 0.01 d is creep
CREEP_TRAVEL_D = 0.01

#: heights (in the strip below each panel) of the arrested-step markers of the two ramps
BOUND_Y = {"down": 0.45, "up": 0.8}


def step_kind(h: dict) -> str:
    """"flowing", "creeping" or "arrested" (see the module doc)."""
    if h["flowing"]:
        return "flowing"
    travel = h.get("travel")
    if travel is not None and np.isfinite(travel) and abs(travel) > CREEP_TRAVEL_D \
            and h.get("v_tilde", 0.0) > 0:
        return "creeping"
    return "arrested"


def plot_stress_ramps(cfg: str, ramps: list, summary: list, flow_curves, path) -> None:
    fig = stress_ramps_figure(cfg, ramps, summary, flow_curves)
    fig.savefig(path, dpi=130, bbox_inches="tight")
    plt.close(fig)


def _plot_ramp(ax, strip, r: dict, keep) -> None:
    """One ramp's held steps: flowing and creeping ones on ``ax`` (mu_applied, v_tilde), the
    arrested ones as bounds in ``strip``; ``keep(label, handle)`` collects the legend."""
    mk, c, lab = STYLE[r["direction"]]
    steps = r["steps_held"]
    kinds = [step_kind(h) for h in steps]
    mu = np.array([h["mu_applied"] for h in steps], float)
    v = np.array([h["v_tilde"] for h in steps], float)
    fl = np.array([k == "flowing" for k in kinds])
    cr = np.array([k == "creeping" for k in kinds])
    ar = np.array([k == "arrested" for k in kinds])
    if fl.any():
        (h,) = ax.plot(mu[fl], v[fl], mk + "-", color=c, ms=6, lw=0.9, label=f"{lab}: flowing")
        keep(h.get_label(), h)
    if cr.any():
        (h,) = ax.plot(mu[cr], v[cr], mk, color=c, mfc="w", ms=6, ls="none",
                       label=f"{r['direction']}: creeping (not flowing by the criterion)")
        keep(h.get_label(), h)
    if ar.any():
        y0 = BOUND_Y[r["direction"]]
        (h,) = strip.plot(mu[ar], np.full(ar.sum(), y0), mk, color=c, mfc="w", ms=6,
                          ls="none", label=f"{r['direction']}: arrested (a bound: "
                                           "the wall at rest)")
        for m in mu[ar]:
            strip.annotate("", xy=(m, 0.0), xytext=(m, y0 - 0.12),
                           arrowprops=dict(arrowstyle="-|>", color=c, lw=0.9,
                                           mutation_scale=8))
        keep(h.get_label(), h)


def stress_ramps_figure(cfg: str, ramps: list, summary: list, flow_curves):
    """The figure of :func:`plot_stress_ramps` (a pyplot Figure: close it when done)."""
    sizes = [s["size"] for s in summary]
    fig = plt.figure(figsize=(4.6 * len(sizes), 4.3))
    grid = fig.add_gridspec(2, len(sizes), height_ratios=(5, 1), hspace=0.05, wspace=0.38)
    shown = [h["v_tilde"] for r in ramps for h in r["steps_held"]
             if step_kind(h) != "arrested" and h["v_tilde"] > 0]
    for fc in flow_curves or []:
        shown += [v for v in fc["v_tilde"] if v and v > 0]
    lo = 0.3 * min(shown) if shown else 1e-6
    hi = 3.0 * max(shown) if shown else 1.0
    handles: dict = {}

    def keep(label, h):
        handles.setdefault(label, h)

    for col, row in enumerate(summary):
        ax = fig.add_subplot(grid[0, col])
        # the arrested steps: bounds (speed below anything measured), in a strip of their own
        strip = fig.add_subplot(grid[1, col], sharex=ax)
        size = row["size"]
        for r in (r for r in ramps if float(r["size"]) == float(size)):
            _plot_ramp(ax, strip, r, keep)
        for key, c, lab in (("cessation", "C0", "cessation bracket (down)"),
                            ("startup", "C3", "start-up bracket (up)")):
            b = row.get(key)
            if b and b[0] is not None and b[1] is not None:
                for a in (ax, strip):
                    a.axvspan(b[0], b[1], color=c, alpha=0.12, lw=0)
                keep(lab, Patch(color=c, alpha=0.25, lw=0, label=lab))
        for fc in flow_curves or []:
            if float(fc["size"]) == float(size):
                h = ax.errorbar(fc["mu_wall"], fc["v_tilde"], xerr=fc["mu_wall_err"], fmt="s-",
                                color="0.3", ms=3, capsize=2,
                                label=r"rate-controlled $\mu_{\rm wall}(\tilde v)$")
                keep(h.get_label(), h)
        if row.get("rate_plateau") is not None:
            for a in (ax, strip):
                h = a.axvline(row["rate_plateau"], color="0.3", ls=":", lw=1,
                              label="rate-controlled plateau")
            keep(h.get_label(), h)
        ax.set_yscale("log")
        ax.set_ylim(lo, hi)
        ax.tick_params(labelbottom=False)
        ax.set_ylabel(r"wall speed $\tilde v_{\rm wall}$ (2nd half of a hold)", fontsize=9)
        ax.set_title(f"{SIZE_LABEL.get(cfg, 'size')} = {size:g}", fontsize=10)
        strip.set_ylim(0.0, 1.0)
        strip.set_yticks([])
        strip.set_ylabel("arrested", fontsize=7, rotation=0, ha="right", va="center")
        strip.set_xlabel(r"$\mu_{\rm applied} = \tau_{\rm applied}/P_{\rm wall}$")
    fig.suptitle(f"{cfg}: stress-controlled ramps", fontsize=10)
    order = sorted(handles, key=lambda k: (0 if k.startswith(("ramp down", "down")) else
                                           1 if k.startswith(("ramp up", "up")) else 2))
    fig.legend([handles[k] for k in order], order, loc="upper center",
               bbox_to_anchor=(0.5, 0.0), ncol=2 if len(sizes) > 1 else 1, fontsize=7,
               frameon=False)
    return fig
