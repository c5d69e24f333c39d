"""Stress-controlled ramps (granflow.runner.ramp), drawn from results.json dicts only.

One panel per size: the wall speed v_tilde each held step reached against the applied
mu_applied, the down ramp (cessation) and the up ramp (start-up) as connected markers, arrested
steps on the bottom edge; the rate-controlled flow curve mu_wall(v_tilde) of the same size
(axes swapped) and the two threshold brackets as shaded bands.
"""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from granflow.plots.ngf import SIZE_LABEL, _save  # noqa: E402

STYLE = {"down": ("v", "C0", "ramp down (cessation)"), "up": ("^", "C3", "ramp up (start-up)")}


def plot_stress_ramps(cfg: str, ramps: list, summary: list, flow_curves, path) -> None:
    sizes = [s["size"] for s in summary]
    fig, axes = plt.subplots(1, len(sizes), figsize=(4.2 * len(sizes), 3.8), squeeze=False)
    speeds = [h["v_tilde"] for r in ramps for h in r["steps_held"] if h["v_tilde"] > 0]
    floor = 0.3 * min(speeds) if speeds else 1e-6
    for ax, row in zip(axes[0], summary):
        size = row["size"]
        for r in (r for r in ramps if float(r["size"]) == float(size)):
            mk, c, lab = STYLE[r["direction"]]
            mu = np.array([h["mu_applied"] for h in r["steps_held"]])
            v = np.array([max(h["v_tilde"], floor) for h in r["steps_held"]])
            fl = np.array([h["flowing"] for h in r["steps_held"]], bool)
            ax.plot(mu, v, "-", color=c, lw=0.8, alpha=0.6)
            ax.plot(mu[fl], v[fl], mk, color=c, label=lab)
            ax.plot(mu[~fl], v[~fl], mk, mfc="w", color=c, label=f"{r['direction']}: arrested")
        for key, c in (("cessation", "C0"), ("startup", "C3")):
            b = row.get(key)
            if b and b[0] is not None and b[1] is not None:
                ax.axvspan(b[0], b[1], color=c, alpha=0.12)
        for fc in flow_curves or []:
            if float(fc["size"]) == float(size):
                ax.errorbar(fc["mu_wall"], fc["v_tilde"], xerr=fc["mu_wall_err"], fmt="s-",
                            color="0.3", ms=3, capsize=2, label="rate-controlled")
        if row.get("rate_plateau") is not None:
            ax.axvline(row["rate_plateau"], color="0.3", ls=":", lw=1, label="rate plateau")
        ax.set_yscale("log")
        ax.set_xlabel(r"$\mu_{\rm applied} = \tau_{\rm applied}/P_{\rm wall}$")
        ax.set_ylabel(r"$\tilde v$ of the wall (second half of each hold)")
        ax.set_title(f"{SIZE_LABEL.get(cfg, 'size')} = {size:g}", fontsize=10)
        ax.legend(fontsize=7, loc="lower right")
    fig.suptitle(f"{cfg}: stress-controlled ramps", fontsize=10)
    _save(fig, path)
