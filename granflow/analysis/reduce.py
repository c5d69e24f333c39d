"""A sweep's points reduced to its answers: results.json's DEM part (sections 4.1-4.3).

:func:`reduce_results` turns the points' results (and the ramps') into mu(I) (planar shear,
Fig. 1b), flow curves per size (Figs. 2b, 3b), thresholds (:mod:`granflow.analysis.thresholds`),
steady profiles (Figs. 2d, 3d), the NGF model in each cell as simulated
(:mod:`granflow.analysis.ngf_cell`), the fields (:mod:`granflow.analysis.fields`), the cost
and the stress-ramp summary.  Pure functions of result dicts: the runner calls
:func:`reduce_results` once, at the end of a run (:func:`granflow.runner.dem_job.run_dem`).
"""

from __future__ import annotations

import numpy as np

from granflow.analysis.fields import run_fields
from granflow.analysis.ngf_cell import attach_cell, cell_predictions
from granflow.analysis.thresholds import boundary_thresholds, chute_bounds
from granflow.scenes import configuration


def measured(results: list[dict]) -> list[dict]:
    """The results that enter thresholds, profiles and fits (the superseded ones left out)."""
    return [r for r in results if not r.get("superseded_by")]


def reduce_results(spec, results: list[dict], listed: list[dict],
                   ramps: list[dict] | None = None) -> dict:
    """mu(I), flow curves, thresholds and profiles from the points' results; the NGF model
    in each cell as simulated (:mod:`granflow.analysis.ngf_cell`), the fields
    (:mod:`granflow.analysis.fields`), the cost against ``listed`` (the plan's points with
    their estimates, :func:`run_costs`) and, with ``ramps``, the stress-controlled ramps and
    their summary (:func:`stress_summary`).  (results.json's DEM part, in its key order.)"""

    cfg = spec.experiment.config
    conf = configuration(cfg)
    out: dict = {"points": [{k: v for k, v in r.items() if k not in ("profiles", "fields")}
                            for r in results]}
    # what the answer cost (the points' own engine time; a resumed point counts its
    # checkpointed time too)
    out["cost"] = run_costs(results, listed)
    results = measured(results)        # (a superseded run counts in the cost only)
    if conf.mu_I:
        out["mu_I"] = [{"I": r["I"], "mu": r["mu"], "mu_err": r["mu_err"], "I_err": r["I_err"],
                        "v_wall": r["v_wall"], "v_tilde": r["v_tilde"], "size": r["size"],
                        "mu_bulk": r["mu_bulk"], "P": r["P_meas"]} for r in results]
    if not conf.gravity_driven:
        curves = []
        for i, size in enumerate(spec.geometry.sizes):
            pts = sorted((r for r in results if r["index"] == i), key=lambda r: r["v_tilde"])
            curves.append({"size": float(size), "v_tilde": [r["v_tilde"] for r in pts],
                           "mu_wall": [r["mu_wall"] for r in pts],
                           "mu_wall_err": [r["mu_wall_err"] for r in pts]})
        out["flow_curves"] = curves
        if conf.thresholds == "plateau":
            out["thresholds"] = boundary_thresholds(curves)
            for t, i in zip(out["thresholds"], range(len(spec.geometry.sizes))):
                stops = {r.get("sweep_stopped") for r in results if r["index"] == i} - {None}
                if stops:
                    t["sweep_stopped"] = stops.pop()
    else:
        out["thresholds"] = chute_bounds(spec, results)
    if conf.thresholds is not None:
        out["profiles"] = steady_profiles(cfg, spec, results)
    attach_cell(out, cell_predictions(spec, results))

    out["fields"] = run_fields(spec, results)
    if ramps:
        out["ramps"] = ramps
        out["stress"] = stress_summary(spec, ramps, out)
    return out


def run_costs(results: list[dict], listed: list[dict]) -> dict:
    """What the answer cost: the points' grain-steps and engine seconds (a resumed point
    counts its checkpointed time too), and ``fixed_grain_steps``, what the fixed protocol --
    the same cells, windows, targets and packings with the adaptive stops off -- spends on
    them: each run point's own (its cap, :attr:`PointRun.total_steps`) plus the plan's
    estimate (``listed``: the plan's points, :func:`granflow.runner.sweep.listed_points`)
    for every listed point an adaptive sweep or an arrested chain did not run
    (``points_not_run``)."""

    def gs(r):
        return float(r.get("grain_steps") or r.get("steps", 0) * r.get("n_total", 0))

    ran = {r.get("id") for r in results}
    skipped = [t for t in listed if t["id"] not in ran]
    fixed = sum(float(r.get("fixed_grain_steps", gs(r))) for r in results) \
        + sum(float(t["cost"]) for t in skipped)
    done = sum(gs(r) for r in results)
    return {"grain_steps": done, "fixed_grain_steps": float(fixed),
            "fixed_over_actual": float(fixed / done) if done > 0 else None,
            "wall_s": float(sum(r.get("seconds", 0.0) for r in results)),
            "points": len(results), "points_not_run": [t["id"] for t in skipped]}


def steady_profiles(cfg: str, spec, results: list[dict]) -> list[dict]:
    """Per size, the normalised steady profile of its slowest point (a gravity-driven cell:
    the slowest still-flowing target) for Figs. 2d, 3d: v/v_wall and mu/mu_wall against the
    coordinate of the NGF solution, with the anticipated mu-field (9), (13) or (17): the
    configuration's :meth:`steady_profile`."""
    conf = configuration(cfg)
    out = []
    for i, size in enumerate(spec.geometry.sizes):
        pts = [r for r in results if r["index"] == i and "profiles" in r]
        if conf.gravity_driven:
            pts = [r for r in pts if r["ekin"] >= float(spec.run.ekin_flow)]
        if not pts:
            continue
        r = min(pts, key=lambda r: r["value"])
        prof = conf.steady_profile(r, float(size))
        if prof is None:
            continue
        mw = r["mu_wall"]
        out.append({"size": float(size), "value": r["value"], "point": r.get("id"),
                    "v_tilde": r.get("v_tilde"), "x": np.asarray(prof["x"]).tolist(),
                    "v": np.asarray(prof["v"]).tolist(),
                    "mu_ratio": (np.asarray(prof["mu"]) / mw).tolist(),
                    "mu_anticipated": np.asarray(prof["anticipated"]).tolist()})
    return out


def stress_summary(spec, ramps: list[dict], reduced: dict) -> list[dict]:
    """Per size: cessation (down) and start-up (up) bounds, their hysteresis and the
    rate-controlled plateau of the same size (thresholds; planar shear: the mu_s of a
    straight-line fit of mu(I), eq. (1))."""
    plateau = {}
    for t in reduced.get("thresholds", []) or []:
        if t.get("mu_wall") is not None:
            plateau[float(t["size"])] = (t["mu_wall"], t.get("mu_wall_err"))
    if reduced.get("mu_I") and len(reduced["mu_I"]) >= 2:
        I = np.array([p["I"] for p in reduced["mu_I"]])
        mu = np.array([p["mu"] for p in reduced["mu_I"]])
        err = None
        if len(I) > 3:
            fit, cov = np.polyfit(I, mu, 1, cov=True)
            err = float(np.sqrt(cov[1, 1]))
        else:
            fit = np.polyfit(I, mu, 1)
        for p in reduced["mu_I"]:
            plateau.setdefault(float(p["size"]), (float(fit[1]), err))
    out = []
    for i, size in enumerate(spec.geometry.sizes):
        row = {"size": float(size)}
        for r in ramps:
            if r["index"] != i:
                continue
            key = "cessation" if r["direction"] == "down" else "startup"
            row[key] = [r["bound_lo"], r["bound_hi"]]
            row["mu_" + ("stop" if key == "cessation" else "start")] = r["mu_threshold"]
        if row.get("mu_stop") is not None and row.get("mu_start") is not None:
            row["hysteresis"] = row["mu_start"] - row["mu_stop"]
            # the two brackets' half widths, added
            row["hysteresis_err"] = 0.5 * (row["cessation"][1] - row["cessation"][0]
                                           + row["startup"][1] - row["startup"][0])
        p = plateau.get(float(size))
        if p is not None:
            row["rate_plateau"], row["rate_plateau_err"] = p
        out.append(row)
    return out

