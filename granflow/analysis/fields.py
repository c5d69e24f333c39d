"""The NGF fields of the DEM points: per point (PointRun.result) and per run (results.json
"fields"); their figures are the runner's (:func:`granflow.runner.dem_job.fields_figures`).

* :func:`point_fields` -- a point's coarse-binned fields (:func:`granflow.measure.fields.
  local_fields`) and its scalars: coordination number, sliding fraction, delta_v, local I and
  mu over the point's central region, and its own linear fit of F(phi);
* :func:`run_fields` -- every point's fields in the paper's coordinate (the NGF solution's:
  z from the moving wall, r, x from the chute's centreline), the dimensionless fluidity
  g~ = g sqrt(m/P_wall) against the steady NGF solution, eqs. (2)-(3), at the same wall speed
  (the chute: at the measured mu_wall; planar shear: the homogeneous solution g = g_loc, eq. 4,
  at I = v_tilde), the local fluidity (4) of the measured mu and P, and one linear F(phi)
  fitted over the run with its kinematic estimate (delta_v / d) F(phi) (section 3).
"""

from __future__ import annotations

import math

import numpy as np
from scipy.optimize import brentq

from granflow import units
from granflow.measure.fields import F_of_phi, fit_F, g_local, local_fields
from granflow.ngf.steady import solve_steady
from granflow.analysis.ngf_cell import cell_threshold
from granflow.scenes import configuration

#: width (d) of the coarse bins of the fields
BIN_WIDTH = 2.0

#: the most mu_wall tried when matching an NGF solution to a DEM wall speed
MU_WALL_MAX = 5.0


def point_fields(scene, prof: dict, out: dict) -> dict:
    """The ``fields`` of a point and its scalar summaries (added to PointRun.result)."""
    lo, hi = scene.fields_region(out)
    f = local_fields(prof, lo, hi, BIN_WIDTH)
    mid = scene.central_bins(f["coord"], lo, hi)
    mean = lambda k: float(np.nanmean(f[k][mid])) if mid.any() else math.nan  # noqa: E731
    fit = fit_F(f["phi"][mid], f["F"][mid])
    return {"fields": {k: np.asarray(v).tolist() for k, v in f.items()},
            "coordination": mean("Z"),
            "sliding_fraction": float(np.nansum(f["chi"][mid] * f["Z"][mid])
                                      / np.nansum(f["Z"][mid])) if mid.any() else math.nan,
            "delta_v": mean("delta_v"), "I_local": mean("I"), "mu_local": mean("mu"),
            "F_fit": fit}


# ---------------------------------------------------------------------- the run
def paper_coordinate(config: str, coord, r: dict) -> np.ndarray:
    """The NGF solution's coordinate of DEM lines (the configuration's
    :meth:`paper_coordinate`: planar shear with gravity z from the moving (top) wall, the
    annulus r, the chute x from the centreline, planar shear z)."""
    return np.asarray(configuration(config).paper_coordinate(coord, r), float)


def ngf_fluidity(spec, r: dict, x) -> tuple[np.ndarray, np.ndarray, float] | None:
    """(x, g~, mu_wall) of the steady NGF solution for DEM point ``r`` (None if it does not
    flow); mu_wall is the NGF wall stress ratio at that speed.

    g~ = g sqrt(m/P_wall) (the solver's unit).  Same wall speed: v_tilde of the solution
    equals the point's (planar shear with gravity, annulus); the chute at the point's
    measured mu_wall; planar shear without gravity is homogeneous, g = g_loc (eq. 4) with
    mu = mu_s + b I (eq. 1) at I = v_tilde (no slip), constant over ``x``.
    """
    ngf = spec.ngf
    conf = configuration(spec.experiment.config)
    x = np.asarray(x, float)
    if conf.ngf_match is None:
        # (the inclined plane) the steady solver is written for wall-bounded cells, not a
        # free surface (docs/inclined.md): no NGF overlay
        return None
    if conf.ngf_match == "homogeneous":
        I = float(r["v_tilde"])
        mu = ngf.mu_s + ngf.b * I
        return x, np.full(x.shape, I / mu), mu
    problem = conf.ngf_cell(spec, int(r["index"]))
    kw = dict(mu_s=ngf.mu_s, b=ngf.b, A=ngf.A, grid_spacing=ngf.grid_spacing)
    mu_c = cell_threshold(problem, ngf.mu_s, ngf.A, ngf.grid_spacing)
    if conf.ngf_match == "mu_wall":
        mw = r.get("mu_wall")
        if mw is None or not math.isfinite(mw) or mw <= mu_c:
            return None
    else:
        target = float(r["v_tilde"])

        def speed(mw):
            s = solve_steady(problem, mw, **kw)
            return (s.v_tilde if s.flowing else 0.0) - target

        hi = max(0.5, mu_c + 0.05)
        while speed(hi) < 0:
            if hi >= MU_WALL_MAX:
                return None
            hi = min(MU_WALL_MAX, 1.5 * hi)
        mw = brentq(speed, mu_c * (1 + 1e-9), hi, xtol=1e-12, rtol=1e-10)
    s = solve_steady(problem, mw, **kw)
    if not s.flowing:
        return None
    return np.asarray(s.x, float), np.asarray(s.g, float), float(mw)


def run_fields(spec, results: list[dict]) -> dict:
    """results.json "fields": per point the fields against NGF; the run's F(phi) fit."""
    cfg = spec.experiment.config
    scale = math.sqrt(units.GRAIN_MASS / float(spec.loading.P_wall))   # g -> g~
    pts = [r for r in results if "fields" in r]
    inner = []
    for r in pts:
        f = r["fields"]
        n = len(f["coord"])
        keep = np.zeros(n, bool)
        keep[1:-1] = True                                  # not the wall bins
        inner.append((np.asarray(f["phi"], float)[keep], np.asarray(f["F"], float)[keep]))
    fit = fit_F(np.concatenate([p for p, _ in inner]) if inner else [],
                np.concatenate([F for _, F in inner]) if inner else [])
    out_pts = []
    for r in sorted(pts, key=lambda r: (r["index"], r["value"])):
        f = {k: np.asarray(v, float) for k, v in r["fields"].items()}
        x = paper_coordinate(cfg, f["coord"], r)
        row = {"id": r.get("id"), "index": r["index"], "size": r["size"], "value": r["value"],
               "v_tilde": r.get("v_tilde"), "mu_wall": r.get("mu_wall"), "x": x.tolist(),
               **{k: v.tolist() for k, v in f.items()},
               "g_tilde": (f["g"] * scale).tolist(),
               "g_loc_tilde": (g_local(f["mu"], f["P"], spec.ngf.mu_s, spec.ngf.b)
                               * scale).tolist()}
        if math.isfinite(fit["F0"]):
            row["g_kin_tilde"] = (f["delta_v"] * F_of_phi(fit, f["phi"]) * scale).tolist()
        ngf = ngf_fluidity(spec, r, x)
        if ngf is not None:
            xs, gs, row["ngf_mu_wall"] = ngf
            idx = np.unique(np.r_[np.arange(0, xs.size, max(1, xs.size // 200)), xs.size - 1])
            row["ngf_x"], row["ngf_g_tilde"] = xs[idx].tolist(), gs[idx].tolist()
        out_pts.append(row)
    return {"points": out_pts, "F_phi": fit, "bin_width": BIN_WIDTH,
            "g_unit": "sqrt(P_wall/m)"}

