"""Flow thresholds from DEM points (sections 4.1-4.3).

Boundary-driven (planar shear with gravity, annulus): the rate-independent plateau of
mu_wall as v_tilde -> 0.  Near the threshold the flow curve is linear, v_tilde ~ s (mu_wall -
mu_c) (paper-notes), so mu_c is the intercept of a weighted straight line mu_wall(v_tilde)
through the slowest points (those within a decade of the slowest); with a single slow point it
is that point.  The error bar is the fit's standard error (or the point's block error).

Gravity-driven (chute): for each width, the upper bound is where the mean kinetic energy per
grain <E_kin> crosses ``ekin_flow`` (interpolated in log E between the bracketing targets),
the lower bound the largest target whose median-filtered <E_kin> is below ``ekin_arrest``.
:func:`refine_targets` proposes the bisection points between the brackets.
"""

from __future__ import annotations

import math

import numpy as np


def plateau(v_tilde, mu_wall, mu_err, decade: float = 10.0) -> tuple[float, float]:
    """(mu_c, err): intercept at v_tilde = 0 of a weighted line through the slow points."""
    v = np.asarray(v_tilde, float)
    m = np.asarray(mu_wall, float)
    e = np.asarray(mu_err, float)
    ok = np.isfinite(v) & np.isfinite(m)
    v, m, e = v[ok], m[ok], e[ok]
    if v.size == 0:
        return math.nan, math.nan
    slow = v <= decade * v.min()
    v, m, e = v[slow], m[slow], e[slow]
    e = np.where(np.isfinite(e) & (e > 0), e, np.nanmax(np.where(np.isfinite(e), e, 0)) or 1e-3)
    if v.size < 2:
        return float(m[0]), float(e[0])
    w = 1.0 / e**2
    A = np.stack([np.ones_like(v), v], axis=1)
    cov = np.linalg.inv(A.T @ (w[:, None] * A))
    coef = cov @ (A.T @ (w * m))
    mu_c = float(coef[0])
    err = float(math.sqrt(cov[0, 0]))
    if coef[1] < 0:  # noise: no rate dependence resolved, use the weighted mean
        mu_c = float(np.sum(w * m) / np.sum(w))
        err = float(1.0 / math.sqrt(np.sum(w)))
    return mu_c, err


def boundary_thresholds(curves: list[dict]) -> list[dict]:
    """One threshold per size from its flow curve."""
    out = []
    for c in curves:
        mu_c, err = plateau(c["v_tilde"], c["mu_wall"], c["mu_wall_err"])
        out.append({"size": c["size"], "mu_wall": mu_c, "mu_wall_err": err,
                    "points": len(c["v_tilde"])})
    return out


def chute_bounds(spec, results: list[dict]) -> list[dict]:
    """Upper and lower bounds of the chute's threshold per width (section 4.3)."""
    flow = float(spec.run.ekin_flow)
    arrest = float(spec.run.ekin_arrest)
    out = []
    for i, W in enumerate(spec.geometry.sizes):
        pts = sorted((r for r in results if r["index"] == i), key=lambda r: r["value"])
        mu = np.array([r["value"] for r in pts])
        ek = np.array([max(r["ekin"], 1e-300) for r in pts])
        ekf = np.array([max(r.get("ekin_filtered", r["ekin"]), 1e-300) for r in pts])
        upper = None
        for k in range(len(pts) - 1):
            if ek[k] < flow <= ek[k + 1]:
                a, b = math.log(ek[k]), math.log(ek[k + 1])
                upper = float(mu[k] + (math.log(flow) - a) / (b - a) * (mu[k + 1] - mu[k]))
        if upper is None and len(pts) and ek[0] >= flow:
            upper = float(mu[0])          # flowing everywhere: the bound is at most this
        arrested = mu[ekf < arrest]
        lower = float(arrested.max()) if arrested.size else None
        if lower is not None and upper is not None and lower > upper:
            lower = upper
        mid = None if lower is None or upper is None else 0.5 * (lower + upper)
        err = None if mid is None else 0.5 * (upper - lower)
        out.append({"size": float(W), "mu_wall_lower": lower, "mu_wall_upper": upper,
                    "mu_wall": mid, "mu_wall_err": err,
                    "measured_mu_wall": [r["mu_wall"] for r in pts],
                    "targets": mu.tolist(), "ekin": ek.tolist(), "ekin_filtered": ekf.tolist()})
    return out


def refine_targets(bound: dict, flow: float, arrest: float, tol: float = 0.005) -> list[float]:
    """Bisection targets for one width: the midpoints of the brackets of both criteria."""
    mu = bound["targets"]
    ek = bound["ekin"]
    ekf = bound["ekin_filtered"]
    new = []
    for k in range(len(mu) - 1):
        gap = mu[k + 1] - mu[k]
        if gap <= tol:
            continue
        if (ek[k] < flow <= ek[k + 1]) or (ekf[k] < arrest <= ekf[k + 1]):
            new.append(round(0.5 * (mu[k] + mu[k + 1]), 6))
    return sorted(set(new))
