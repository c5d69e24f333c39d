"""The NGF part of a run: thresholds, locus, flow curves and profiles for a spec's sizes.

Pure computation (no files): returns the results dict and the CSV tables; the figures are
drawn from those results by :mod:`granflow.plots.ngf`.
"""

from __future__ import annotations

import time

import numpy as np
from scipy.optimize import brentq

from granflow.analysis.ngf_cell import MU_MAX, auto_mu_walls, cell_threshold
from granflow.ngf.steady import flow_curve, solve_steady
from granflow.ngf.thresholds import threshold_locus
from granflow.scenes import configuration


def _profile(problem, target: float, mu_c: float, kw: dict):
    """Steady solution whose v_tilde equals ``target`` (Figs. 2d, 3d), or None."""
    hi = max(MU_MAX, mu_c + 0.05)
    top = solve_steady(problem, hi, **kw)
    if not top.flowing or top.v_tilde < target:
        return None
    lo = mu_c * (1 + 1e-9)

    def f(mw):
        r = solve_steady(problem, mw, **kw)
        return (r.v_tilde if r.flowing else 0.0) - target

    mw = brentq(f, lo, hi, xtol=1e-12, rtol=1e-10)
    return solve_steady(problem, mw, **kw)


def run_ngf(spec, progress=None) -> tuple[dict, dict]:
    """Compute the NGF results of ``spec``; returns (results["ngf"], csv tables)."""
    say = progress or (lambda msg: None)
    ngf = spec.ngf
    sizes = [float(s) for s in spec.geometry.sizes]
    conf = configuration(spec.experiment.config)
    config = conf.ngf_config
    params = {"mu_s": ngf.mu_s, "b": ngf.b, "A": ngf.A}
    # (a configuration without an NGF cell of its own, planar shear: its own name)
    out: dict = {"config": config or spec.experiment.config, **params}
    tables: dict[str, list[dict]] = {}
    t0 = time.perf_counter()

    if config is None:
        # Homogeneous planar shear: g = g_loc, mu = mu_s + b I (eqs. 1, 4); size-independent.
        out["thresholds"] = [{"size": s, "mu_wall": ngf.mu_s} for s in sizes]
        I = list(spec.sweep.v_tilde or np.geomspace(1e-3, 0.2, 20))
        out["mu_I"] = [{"I": float(i), "mu": ngf.mu_s + ngf.b * float(i)} for i in I]
        tables["ngf_thresholds"] = out["thresholds"]
        tables["ngf_mu_I"] = out["mu_I"]
        out["seconds"] = time.perf_counter() - t0
        return out, tables

    say(f"NGF thresholds ({config}) at sizes {sizes}")
    ana = threshold_locus(config, sizes, mu_s=ngf.mu_s, A=ngf.A, method="analytic")
    num = threshold_locus(config, sizes, mu_s=ngf.mu_s, A=ngf.A, method="numerical")
    out["thresholds"] = [{"size": t.size, "mu_wall": t.mu_wall} for t in ana]
    out["thresholds_detail"] = [
        {"size": a.size, "mu_wall": a.mu_wall, "route": a.route, "mu_wall_numerical": n.mu_wall,
         "relative_difference": abs(a.mu_wall - n.mu_wall) / n.mu_wall}
        for a, n in zip(ana, num)]
    tables["ngf_thresholds"] = out["thresholds_detail"]

    lo, hi = ngf.locus_size_min, ngf.locus_size_max
    say(f"NGF locus: {ngf.locus_points} sizes in [{lo}, {hi}]")
    locus = threshold_locus(config, np.geomspace(lo, hi, ngf.locus_points), mu_s=ngf.mu_s,
                            A=ngf.A)
    out["locus"] = [{"size": t.size, "mu_wall": t.mu_wall} for t in locus]
    tables["ngf_locus"] = out["locus"]
    if conf.ngf_match is None:
        # (the inclined plane) its threshold equation is the whole NGF result here: no wall
        # speed, so no flow curves (the steady solver of granflow.ngf.steady is written for
        # wall-driven cells)
        out["flow_curves"], out["profiles"] = [], []
        out["seconds"] = time.perf_counter() - t0
        return out, tables

    kw = dict(mu_s=ngf.mu_s, b=ngf.b, A=ngf.A, grid_spacing=ngf.grid_spacing)
    curves, profiles, rows = [], [], []
    for i, s in enumerate(sizes):
        problem = conf.ngf_cell(spec, i)
        mu_c = cell_threshold(problem, ngf.mu_s, ngf.A, ngf.grid_spacing)
        mws = list(ngf.flowcurve_mu_wall) or auto_mu_walls(mu_c)
        say(f"NGF flow curve size {s:g}: {len(mws)} points (cell threshold {mu_c:.6f})")
        res = flow_curve(problem, mws, **kw)
        pts = [{"mu_wall": r.mu_wall, "v_tilde": r.v_tilde} for r in res]
        curves.append({"size": s, "cell": [problem.x0, problem.x1], "mu_wall_cell_threshold": mu_c,
                       "points": pts})
        rows += [{"size": s, **p} for p in pts]
        target = conf.ngf_profile_v_tilde
        prof = _profile(problem, target, mu_c, kw)
        if prof is not None:
            n = prof.x.size
            idx = np.unique(np.r_[np.arange(0, n, max(1, n // 400)), n - 1])
            profiles.append({"size": s, "v_tilde": prof.v_tilde, "mu_wall": prof.mu_wall,
                             "x": prof.x[idx], "v_over_v_wall": (prof.v / prof.v_wall)[idx],
                             "mu_over_mu_wall": (prof.mu / prof.mu_wall)[idx]})
    out["flow_curves"] = curves
    out["profiles"] = profiles
    out["profile_v_tilde"] = conf.ngf_profile_v_tilde
    tables["ngf_flowcurves"] = rows
    out["seconds"] = time.perf_counter() - t0
    return out, tables

