"""The accuracy study figure: error against wall time, one point per setting (Pareto front)."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from granflow.plots.files import save_figure  # noqa: E402


def plot_accuracy(res: dict, path) -> None:
    rows = res["rows"]
    fig, ax = plt.subplots(figsize=(6, 4.5))
    knobs = sorted({r["knob"] for r in rows if r["knob"]})
    for k, kn in enumerate(knobs):
        pts = [r for r in rows if r["knob"] == kn]
        ax.errorbar([r["seconds"] for r in pts], [max(r["error"], 1e-5) for r in pts],
                    yerr=[2 * r["sigma"] for r in pts], fmt="o", color=f"C{k}", mfc="w",
                    capsize=2, label=kn)
        for r in pts:
            ax.annotate(str(r["knob_value"]), (r["seconds"], max(r["error"], 1e-5)),
                        fontsize=6, xytext=(3, 3), textcoords="offset points")
    ref = rows[0]
    ax.axhline(2 * ref["err"], color="0.5", ls=":", lw=0.8,
               label="2 x reference error bar (noise floor)")
    front = sorted((r for r in rows if r["pareto"]), key=lambda r: r["seconds"])
    ax.plot([r["seconds"] for r in front], [max(r["error"], 1e-5) for r in front], "k--",
            lw=0.8, label="Pareto front")
    ax.plot(ref["seconds"], 1e-5, "k*", ms=10, label="reference")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("wall time per point (s, this machine)")
    ax.set_ylabel(f"|{res['metric']} - reference|")
    ax.set_title("DEM: what accuracy costs in time", fontsize=10)
    ax.legend(fontsize=7)
    save_figure(fig, path)
