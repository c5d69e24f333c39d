"""The NGF model of each DEM cell as simulated: like-for-like overlays (sections 3, 4).

The paper's analytic thresholds (eqs. 12, 16, 19) are roots on idealised domains: the planar
cell and the annulus extend to infinity, the chute's width is the nominal W.  A DEM cell is
finite and its walls sit where the packing put them, so each DEM threshold and flow curve is
also compared with the NGF model solved numerically (eq. 6 for the threshold, eqs. 2-3 for
flow; :mod:`granflow.ngf.stability`, :mod:`granflow.ngf.steady`) on the cell as simulated:

* planar shear with gravity: 0 <= z <= H with H the measured distance between the wall
  surfaces (z from the moving wall), Neumann at both walls;
* annulus: R <= r <= R_o with R_o the outer ring's measured mean radius, Neumann at both;
* chute: -W/2 <= x <= W/2 with W the measured distance between the wall surfaces.

Per size: ``ngf_mu_wall_cell`` (the cell's threshold) beside the paper's ``ngf_mu_wall``, and
the cell's flow curve.  Per point, two more predictions:

* ``ngf_cell_mu_wall``: the cell's NGF mu_wall at the point's v_tilde (boundary-driven);
* ``ngf_measured_field``: the NGF model with the point's *measured* mu-field and pressure
  field as input (2 d bins of |sigma_xz| / -sigma_zz, interpolated, constant beyond the
  outermost bins) instead of eqs. (9), (13), (17): its threshold (the mu_wall at which
  eq. (6) has a zero growth rate for that shape of mu) and, at the point's measured mu_wall,
  the NGF v_tilde (the chute: whether it flows).  This separates what the model does from
  how far the DEM's stress field is from the anticipated one.
"""

from __future__ import annotations

import math

import numpy as np

from scipy.optimize import brentq

from granflow.ngf.fields import Problem
from granflow.ngf.steady import flow_curve, lambda_cell, solve_steady
from granflow.scenes import by_ngf_config, configuration

#: width (d) of the bins of the measured mu-field
BIN = 2.0
#: bins with a smaller packing fraction than this are not used (wall layers, dilute edges)
PHI_MIN = 0.5
#: the Bingham form (1) is used up to mu = 0.5 (section 3, comment 1)
MU_MAX = 0.5


def cell_threshold(problem, mu_s: float, A: float, grid_spacing: float) -> float:
    """mu_wall at which the top eigenvalue of the discrete cell operator crosses zero."""
    f = lambda mw: lambda_cell(problem, mw, mu_s=mu_s, A=A, grid_spacing=grid_spacing)
    hi = mu_s * 1.01
    while f(hi) <= 0:
        hi = mu_s + 2.0 * (hi - mu_s)
        if hi > 1e6:
            raise RuntimeError("no finite-cell threshold")
    return brentq(f, mu_s, hi, xtol=1e-14, rtol=1e-13)


def auto_mu_walls(mu_c: float, n: int = 24) -> list[float]:
    """Two points below the cell threshold, then mu_c + geometric steps up to MU_MAX."""
    top = max(MU_MAX, mu_c + 0.05)
    deltas = np.geomspace(1e-5, top - mu_c, n)
    below = [mu_c * (1 - 0.02), mu_c * (1 - 1e-4)]
    return below + [float(mu_c + d) for d in deltas]


def cell_dimensions(config: str, size: float, points: list[dict]) -> dict:
    """The simulated cell of one size from its points (the configuration's
    :meth:`cell_dimensions`: planar H between the wall surfaces, annular R_o the outer
    ring's mean radius, chute W between the wall surfaces)."""
    return configuration(config).cell_dimensions(size, points)


def cell_problem_as_simulated(config: str, size: float, dims: dict) -> Problem:
    """The NGF problem of the cell with these dimensions (Neumann fluidity at every wall)."""
    problem = configuration(config).ngf_cell_as_simulated(size, dims)
    if problem is None:
        raise ValueError(f"no NGF cell for {config!r}")
    return problem


def measured_fields(config: str, r: dict):
    """(x, mu / mu_wall, P / P_meas) of a point's steady profile on BIN-wide bins, in the NGF
    coordinate (planar: depth from the moving wall; annulus: r; chute: x from the centre);
    None if fewer than three usable bins."""
    p = r.get("profiles")
    if not p:
        return None
    c = np.asarray(p["coord"], float)
    phi = np.asarray(p["phi"], float)
    conf = configuration(config)
    if conf.polar:
        tau, P = np.abs(np.asarray(p["s_rt"], float)), -np.asarray(p["s_rr"], float)
        x = c
    else:
        tau, P = np.abs(np.asarray(p["s_xy"], float)), -np.asarray(p["s_yy"], float)
        x = np.asarray(conf.paper_coordinate(c, r), float)
    ok = np.isfinite(tau) & np.isfinite(P) & (P > 0) & np.isfinite(phi) & (phi >= PHI_MIN)
    if ok.sum() < 3:
        return None
    x, tau, P = x[ok], tau[ok], P[ok]
    edges = np.arange(x.min(), x.max() + BIN, BIN)
    k = np.digitize(x, edges)
    xs, mus, ps = [], [], []
    for i in np.unique(k):
        m = k == i
        xs.append(x[m].mean())
        # ratio of the bin's sums (a ratio of means, as mu_wall is)
        mus.append(tau[m].sum() / P[m].sum())
        ps.append(P[m].mean())
    xs, mus, ps = np.array(xs), np.array(mus), np.array(ps)
    order = np.argsort(xs)
    xs, mus, ps = xs[order], mus[order], ps[order]
    if xs.size < 3 or not (r.get("mu_wall") and r.get("P_meas")):
        return None
    return xs, mus / float(r["mu_wall"]), ps / float(r["P_meas"])


def measured_field_problem(base: Problem, fields, symmetric: bool | None = None) -> Problem:
    """``base`` with the measured shape of mu and the measured pressure field.
    ``symmetric``: the cell is symmetric about x = 0 (the chute); None: as the configuration
    of ``base``'s NGF model says."""
    xs, shape, press = fields
    if symmetric is None:
        symmetric = bool(by_ngf_config(base.config).ngf_symmetric)
    if symmetric:
        # the field is symmetric about the centre: fold it onto |x| (both halves average)
        ax = np.abs(xs)
        order = np.argsort(ax)
        ax, shape, press = ax[order], shape[order], press[order]

        def f_shape(x):
            return np.interp(np.abs(np.asarray(x, float)), ax, shape)

        def f_press(x):
            return np.interp(np.abs(np.asarray(x, float)), ax, press)
    else:
        def f_shape(x):
            return np.interp(np.asarray(x, float), xs, shape)

        def f_press(x):
            return np.interp(np.asarray(x, float), xs, press)
    return Problem(base.config, base.size, base.x0, base.x1, base.geometry, base.bc0,
                   base.bc1, f_shape, f_press)


def first_layer_speed(sol, layer: float = 1.0, polar: bool = False) -> float:
    """Mean speed (planar) or angular velocity (annulus) of a steady NGF solution within
    ``layer`` d of the moving wall, over the wall's: what the DEM's first layer is compared
    with (:meth:`granflow.scenes.channel.ChannelScene.slip`)."""
    x = np.asarray(sol.x, float)
    v = np.asarray(sol.v, float)
    x0 = float(x[0])
    m = (x >= x0) & (x <= x0 + layer)
    if polar:
        return float(np.mean(v[m] / x[m]) / (sol.v_wall / x0))
    return float(np.mean(v[m]) / sol.v_wall)


def field_threshold(problem: Problem, mu_s: float, A: float, grid_spacing: float) -> float:
    """The mu_wall at which eq. (6) has a zero top growth rate for ``problem``'s mu shape,
    which (measured) may exceed 1 away from the wall: bracketed from mu_s / max(shape),
    where mu <= mu_s everywhere and the growth rate is negative."""
    x = np.linspace(problem.x0, problem.x1, 2001)
    s_max = float(np.max(problem.shape(x)))
    if not s_max > 0:
        raise ValueError("the mu-field is zero everywhere")

    def f(mw):
        return lambda_cell(problem, mw, mu_s=mu_s, A=A, grid_spacing=grid_spacing)

    lo = mu_s / s_max
    hi = lo * 1.01
    while f(hi) <= 0:
        hi = lo + 2.0 * (hi - lo)
        if hi > 1e6:
            raise RuntimeError("no threshold for this mu-field")
    return float(brentq(f, lo * (1 - 1e-6), hi, xtol=1e-12, rtol=1e-12))


def _mu_wall_at_speed(problem: Problem, v_target: float, mu_c: float, kw: dict) -> float | None:
    """The NGF mu_wall whose steady v_tilde equals ``v_target`` in ``problem``."""
    def speed(mw):
        s = solve_steady(problem, mw, **kw)
        return (s.v_tilde if s.flowing else 0.0) - v_target

    hi = max(0.5, mu_c + 0.05)
    while speed(hi) < 0:
        if hi >= 5.0:
            return None
        hi = min(5.0, 1.5 * hi)
    return float(brentq(speed, mu_c * (1 + 1e-9), hi, xtol=1e-10, rtol=1e-9))


def cell_predictions(spec, results: list[dict]) -> dict:
    """Per size the simulated cell, its NGF threshold and flow curve; per point its
    like-for-like NGF numbers (keyed by point id).  Empty for configurations without an NGF
    cell (planar shear, inclined plane)."""
    config = spec.experiment.config
    conf = configuration(config)
    if conf.ngf_match not in ("v_tilde", "mu_wall"):
        return {}
    ngf = spec.ngf
    kw = dict(mu_s=ngf.mu_s, b=ngf.b, A=ngf.A, grid_spacing=ngf.grid_spacing)
    sizes, points = [], {}
    for i, size in enumerate(spec.geometry.sizes):
        pts = [r for r in results if r["index"] == i]
        if not pts:
            continue
        dims = cell_dimensions(config, float(size), pts)
        if not all(math.isfinite(v) for v in dims.values()):
            continue
        problem = cell_problem_as_simulated(config, float(size), dims)
        mu_c = cell_threshold(problem, ngf.mu_s, ngf.A, ngf.grid_spacing)
        mws = list(ngf.flowcurve_mu_wall) or auto_mu_walls(mu_c)
        curve = [{"mu_wall": s.mu_wall, "v_tilde": s.v_tilde}
                 for s in flow_curve(problem, mws, **kw)]
        sizes.append({"size": float(size), "cell": dims, "mu_wall_cell": float(mu_c),
                      "flow_curve": curve})
        for r in pts:
            row: dict = {}
            if conf.ngf_match == "v_tilde" and r.get("v_tilde"):
                mw_cell = _mu_wall_at_speed(problem, float(r["v_tilde"]), mu_c, kw)
                row["ngf_cell_mu_wall"] = mw_cell
                if mw_cell is not None:
                    layer = float((r.get("walls") or {}).get("first_layer_d", 1.0))
                    row["ngf_cell_v_first_over_v_wall"] = first_layer_speed(
                        solve_steady(problem, mw_cell, **kw), layer, conf.polar)
            fields = measured_fields(config, r)
            if fields is not None:
                mp = measured_field_problem(problem, fields, conf.ngf_symmetric)
                mf: dict = {"mu_wall_threshold": field_threshold(mp, ngf.mu_s, ngf.A,
                                                                 ngf.grid_spacing)}
                mw = r.get("mu_wall")
                if mw is not None and math.isfinite(mw) and mw > 0:
                    s = solve_steady(mp, float(mw), **kw)
                    mf["flowing"] = bool(s.flowing)
                    mf["v_tilde"] = float(s.v_tilde) if s.flowing else 0.0
                row["ngf_measured_field"] = mf
            points[r.get("id", f"{i}-{r['value']}")] = row
        sizes[-1]["profile"] = _profile_at(config, spec, pts, problem, mu_c, points, kw)
    return {"sizes": sizes, "points": points}


def _profile_at(config: str, spec, pts: list[dict], problem: Problem, mu_c: float,
                points: dict, kw: dict) -> dict | None:
    """The cell's NGF velocity profile at the speed (chute: the mu_wall) of the point whose
    DEM profile the profiles figure shows (the slowest flowing one, as
    :func:`granflow.analysis.reduce.steady_profiles` picks it), in that figure's coordinate and
    normalisation: v / v_wall (chute: v / v_max)."""
    conf = configuration(config)
    if conf.gravity_driven:
        pts = [r for r in pts if r["ekin"] >= float(spec.run.ekin_flow)]
    pts = [r for r in pts if "profiles" in r]
    if not pts:
        return None
    r = min(pts, key=lambda r: r["value"])
    if conf.ngf_match == "mu_wall":
        mw = r.get("mu_wall")
        if mw is None or not math.isfinite(mw) or mw <= mu_c:
            return None
    else:
        mw = points.get(r.get("id"), {}).get("ngf_cell_mu_wall")
        if mw is None:
            return None
    sol = solve_steady(problem, float(mw), **kw)
    if not sol.flowing:
        return None
    x = np.asarray(sol.x, float)
    v = np.asarray(sol.v, float)
    n = x.size
    idx = np.unique(np.r_[np.arange(0, n, max(1, n // 300)), n - 1])
    xs, vs = conf.ngf_profile(x, v, sol.v_wall)
    return {"point": r.get("id"), "value": float(r["value"]), "mu_wall": float(mw),
            "v_tilde": float(sol.v_tilde) if sol.v_tilde is not None else None,
            "x": xs[idx].tolist(), "v": vs[idx].tolist()}


def attach_cell(dem: dict, cell: dict) -> None:
    """Write the cell predictions into the reduced DEM results (thresholds and points)."""
    if not cell:
        return
    by_size = {s["size"]: s for s in cell["sizes"]}
    for t in dem.get("thresholds", []):
        s = by_size.get(float(t["size"]))
        if s is not None:
            t["ngf_mu_wall_cell"] = s["mu_wall_cell"]
            t["ngf_cell"] = s["cell"]
    for p in dem.get("points", []):
        p.update(cell["points"].get(p.get("id"), {}))
    dem["ngf_cell"] = cell["sizes"]
