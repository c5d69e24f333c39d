"""Flow thresholds from DEM points (sections 4.1-4.3).

Boundary-driven (planar shear with gravity, annulus): the rate-independent plateau of
mu_wall as v_tilde -> 0 (:func:`plateau`).  Near the threshold the flow curve is linear,
v_tilde ~ s (mu_wall - mu_c), so mu_c is the intercept of a weighted straight line through the
slowest points (those within a decade of the slowest).  The plateau counts as *reached* only
when the data show it: the two slowest points agree within their errors (or, with three or
more points, a line describes them at p >= 0.05: the linear branch), the slowest lies within
``max(2 sigma, tol)`` of the intercept and not above it beyond its error bar, and a line
describes the slow points (chi^2 test).  Otherwise the sweep has not gone slow enough: no threshold is reported, only the
bound mu_c <= mu_wall(slowest) and a message.

Gravity-driven (chute) and the inclined plane: per size, from each target's mean kinetic
energy per grain <E_kin> and its median-filtered mean (section 4.3, :func:`ekin_measures`):
the upper bound is where <E_kin> crosses ``ekin_flow`` (interpolated in log E between the
bracketing targets), the lower bound the largest target whose filtered <E_kin> is below
``ekin_arrest`` (:func:`bounds`).  :func:`refine_targets` proposes the bisection points.

Stress-controlled ramps (docs/stress.md): a ramp's threshold lies between its highest
non-flowing and its lowest flowing held step (:func:`ramp_bounds`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

#: chi^2 p-value below which a straight line does not describe the slow points
LINE_P_MIN = 1e-4
#: ... and above which it describes them well enough to extrapolate a linear branch whose
#: slowest points still differ (an ordinary significance level: block errors are rough)
LINEAR_P_MIN = 0.05


@dataclass(frozen=True)
class Plateau:
    """The outcome of :func:`plateau`: ``mu_c`` is None unless ``reached``."""

    mu_c: float | None
    err: float | None
    reached: bool
    method: str              # "line" (intercept), "flat" (no rate dependence resolved), "none"
    message: str
    n_points: int            # points in the fit
    mu_upper: float | None   # mu_wall of the slowest point: the threshold is at most this
    slope: float | None      # d mu_wall / d v_tilde of the fit

def _line(v, m, e):
    """Weighted least squares m = a + s v: (a, s, cov, chi2)."""
    w = 1.0 / e**2
    X = np.stack([np.ones_like(v), v], axis=1)
    cov = np.linalg.inv(X.T @ (w[:, None] * X))
    coef = cov @ (X.T @ (w * m))
    chi2 = float(np.sum(w * (m - X @ coef) ** 2))
    return float(coef[0]), float(coef[1]), cov, chi2


def plateau(v_tilde, mu_wall, mu_err, decade: float = 10.0, tol: float = 0.0) -> Plateau:
    """The rate-independent plateau of one flow curve, or why it cannot be given.

    Points need a finite, positive error bar (a point without one is not used, and the
    message says how many were left out).  Of the slow points (v_tilde <= ``decade`` times
    the slowest), a weighted line gives the intercept, fitted with the constraint slope >= 0
    that every flow curve obeys: a negative fitted slope within 3 sigma of zero gives the
    weighted mean of the slow points ("flat").  The plateau is reached when the two slowest
    points agree within max(3 sigma, ``tol``), the slowest point is within max(2 sigma,
    ``tol``) of the intercept (sigma combining the error bars) and, with three or more
    points, the fit describes them (chi^2 p-value >= 1e-4: block-averaged error bars are
    rough).  A significantly negative slope (mu_wall falling as the wall slows) is not a
    flow curve's plateau and is reported as such.
    """
    v = np.asarray(v_tilde, float)
    m = np.asarray(mu_wall, float)
    e = np.asarray(mu_err, float)
    finite = np.isfinite(v) & np.isfinite(m)
    good = finite & np.isfinite(e) & (e > 0)
    dropped = int(np.sum(finite & ~good))
    note = (f"; {dropped} point(s) without a positive finite error bar left out"
            if dropped else "")
    v, m, e = v[good], m[good], e[good]
    if v.size == 0:
        return Plateau(None, None, False, "none", "no point with a finite mu_wall and error bar"
                       + note, 0, None, None)
    k0 = int(np.argmin(v))
    upper = float(m[k0])
    slow = v <= decade * v[k0]
    v, m, e = v[slow], m[slow], e[slow]
    if v.size < 2:
        return Plateau(None, None, False, "none",
                       f"one point within a decade of the slowest (v_tilde = {v[0]:.3g}): a "
                       "plateau cannot be told from the rate-dependent branch; add slower "
                       "wall speeds" + note, 1, upper, None)
    fit = _slow_fit(v, m, e)
    why, reached = _plateau_checks(v, m, e, fit, upper, tol)
    if why is not None:
        return Plateau(None, None, False, fit.method, why + note, int(v.size), upper, fit.slope)
    return Plateau(float(fit.mu_c), float(fit.err), True, fit.method, reached + note,
                   int(v.size), upper, float(fit.slope) if fit.method == "line" else 0.0)


@dataclass(frozen=True)
class _SlowFit:
    """The fit of the slow points of :func:`plateau`."""

    mu_c: float
    err: float
    chi2: float
    dof: int
    method: str              # "line" or "flat"
    slope: float             # the line's slope (also reported for "flat")
    slope_err: float


def _slow_fit(v, m, e) -> _SlowFit:
    """A weighted line through the slow points, or their weighted mean where the line's
    slope is negative within 3 sigma of zero (a flow curve does not fall as the wall slows,
    slope >= 0: a slope below zero within its error is noise, and the least-squares fit with
    slope >= 0 is the flat one)."""
    a, s, cov, chi2 = _line(v, m, e)
    s_err = math.sqrt(cov[1, 1])
    if -3.0 * s_err < s < 0.0:
        w = 1.0 / e**2
        mu_c = float(np.sum(w * m) / np.sum(w))
        err = float(1.0 / math.sqrt(np.sum(w)))
        chi2 = float(np.sum(w * (m - mu_c) ** 2))
        return _SlowFit(mu_c, err, chi2, v.size - 1, "flat", s, s_err)
    return _SlowFit(a, math.sqrt(cov[0, 0]), chi2, v.size - 2, "line", s, s_err)


def _plateau_checks(v, m, e, fit: _SlowFit, upper: float, tol: float):
    """(why not, None) when the slow points do not show a plateau, else (None, the message
    of a plateau reached); the checks of :func:`plateau` in turn."""
    from scipy.stats import chi2 as chi2_dist

    method, s, chi2, dof, mu_c = fit.method, fit.slope, fit.chi2, fit.dof, fit.mu_c
    if method == "line" and s < 0:
        return (f"mu_wall rises as the wall slows (slope d mu_wall / d v_tilde = "
                f"{s:.3g} +- {fit.slope_err:.2g}): not the plateau of a flow curve (a transient "
                "the windows have not left, or points out of order)"), None
    if dof > 0 and chi2_dist.sf(chi2, dof) < LINE_P_MIN:
        return (f"the slow points do not lie on a line (chi^2 = {chi2:.1f} for {dof} "
                "degrees of freedom): the sweep is on the curved, rate-dependent branch; "
                "add slower wall speeds"), None
    # the plateau shows in the data: the two slowest points agree within their errors -- or,
    # with three or more points, they lie on a line that describes them at an ordinary
    # significance (p >= LINEAR_P_MIN): the linear branch v_tilde ~ s (mu_wall - mu_c) that
    # NGF's flow curves follow near the threshold (in the paper's annuli mu_wall - mu_c
    # triples from v_tilde 1e-3 to 3e-3), whose intercept is the threshold even where the
    # slowest points still differ.  (Points on the curved, rate-dependent branch fail that
    # test: test_thresholds.)
    o = np.argsort(v)
    step = abs(float(m[o[1]] - m[o[0]]))
    allowed2 = max(3.0 * math.hypot(float(e[o[0]]), float(e[o[1]])), tol)
    linear = (method == "line" and dof > 0 and chi2_dist.sf(chi2, dof) >= LINEAR_P_MIN)
    if step > allowed2 and not linear:
        return (f"the two slowest points (v_tilde = {v[o[0]]:.3g}, {v[o[1]]:.3g}) differ "
                f"by {step:.3f} (more than {allowed2:.3f}): mu_wall still changes with "
                "the wall speed, the sweep is on the rate-dependent branch; add slower "
                "wall speeds"), None
    rise = upper - mu_c
    allowed = max(2.0 * math.hypot(fit.err, float(e[np.argmin(v)])), tol)
    if method == "line" and rise > allowed:
        return (f"the slowest point (v_tilde = {v.min():.3g}) is {rise:.3f} above the "
                f"extrapolated plateau {mu_c:.3f} (more than {allowed:.3f}): still on the "
                "rate-dependent branch; add slower wall speeds"), None
    above = max(float(e[np.argmin(v)]), tol)
    if method == "line" and -rise > above:
        # a concave flow curve (falling faster at the slowest speeds) fitted by a line puts
        # the plateau above a point it cannot lie above (mu_c <= mu_wall(slowest) on every
        # flow curve): beyond that point's own error bar, the line is the wrong model
        return (f"the extrapolated plateau {mu_c:.3f} lies {-rise:.3f} above the slowest "
                f"point's mu_wall {upper:.3f} (more than that point's error bar, {above:.3f}): the flow curve "
                "bends down at its slowest speeds (a start-up transient the windows have "
                "not left, or a branch a line does not describe); the threshold is at "
                "most the slowest point's mu_wall"), None
    return None, (f"plateau reached: the intercept of the linear branch through {v.size} "
                  f"points (the two slowest still differ by {step:.3f})"
                  if method == "line" and step > allowed2 else
                  "plateau reached" if method == "line" else
                  "plateau reached: no rate dependence resolved among the slow points")


def boundary_thresholds(curves: list[dict], tol: float = 0.0) -> list[dict]:
    """One threshold per size from its flow curve (results.json "thresholds")."""
    out = []
    for c in curves:
        p = plateau(c["v_tilde"], c["mu_wall"], c["mu_wall_err"], tol=tol)
        out.append({"size": c["size"], "mu_wall": p.mu_c, "mu_wall_err": p.err,
                    "plateau_reached": p.reached, "plateau_method": p.method,
                    "message": p.message, "mu_wall_upper_bound": p.mu_upper,
                    "points": len(c["v_tilde"]), "points_fitted": p.n_points})
    return out


# ---------------------------------------------------------------------- gravity-driven
def median_filter(x, width: int) -> np.ndarray:
    """Running median of odd ``width``, section 4.3's filter.  At the ends the window shrinks
    to the samples there are (padding with the end value instead would let a burst at the
    start or end of the window count ``width / 2`` times)."""
    x = np.asarray(x, dtype=float)
    w = max(1, int(width) | 1)
    if x.size == 0 or w == 1:
        return x.copy()
    h = w // 2
    padded = np.pad(x, h, constant_values=np.nan)
    return np.nanmedian(np.lib.stride_tricks.sliding_window_view(padded, w), axis=1)


def ekin_measures(ekin_series, width: int) -> tuple[float, float]:
    """(<E_kin>, <median-filtered E_kin>) of the averaging window's samples (section 4.3:
    the filter removes isolated rearrangements that are not steady flow)."""
    ek = np.asarray(ekin_series, float)
    if ek.size == 0:
        return math.nan, math.nan
    return float(np.mean(ek)), float(np.mean(median_filter(ek, width)))


def target_state(ekin: float, ekin_filtered: float, flow: float, arrest: float) -> str:
    """One target's regime: "flowing" (<E_kin> >= flow), "arrested" (filtered < arrest),
    "intermittent" (neither), or "contradictory" (both: bursts of flow on a static packing
    that the filter removes -- the window is too short to tell)."""
    f, a = ekin >= flow, ekin_filtered < arrest
    if f and a:
        return "contradictory"
    return "flowing" if f else "arrested" if a else "intermittent"


def bounds(targets, ekin, ekin_filtered, flow: float, arrest: float) -> dict:
    """Upper and lower bounds of one size's threshold from its targets (sorted or not).

    ``mu_wall_upper``: where <E_kin> falls below ``flow`` coming down from the flowing
    targets (the highest crossing), log-interpolated between the bracketing targets (the
    paper's <E_kin> = 1e-2 P d^2); the smallest target if
    every target flows (the bound is then at most that: ``upper_open``).  ``mu_wall_lower``:
    the largest target whose filtered <E_kin> is below ``arrest``.  ``consistent`` is false
    (with a message) when an arrested target lies above the flow crossing: the outcome of one
    run near the bounds is random (arrest is a waiting-time process), so more seeds or longer
    windows are needed; the bounds are then reported as measured, not reordered."""
    order = np.argsort(np.asarray(targets, float))
    mu = np.asarray(targets, float)[order]
    ek = np.maximum(np.asarray(ekin, float)[order], 1e-300)
    ekf = np.maximum(np.asarray(ekin_filtered, float)[order], 1e-300)
    upper, upper_open, upper_bracket = None, False, None
    for k in range(len(mu) - 1):
        if ek[k] < flow <= ek[k + 1]:
            a, b = math.log(ek[k]), math.log(ek[k + 1])
            upper = float(mu[k] + (math.log(flow) - a) / (b - a) * (mu[k + 1] - mu[k]))
            upper_bracket = [float(mu[k]), float(mu[k + 1])]
    if upper is None and len(mu) and ek[0] >= flow:
        upper, upper_open = float(mu[0]), True
    arrested = mu[ekf < arrest]
    lower = float(arrested.max()) if arrested.size else None
    # the targets that place the lower bound: it and the next one up (None: none above)
    lower_bracket = None if lower is None else [lower, next(
        (float(m) for m in mu if m > lower), None)]
    states = [target_state(float(a), float(b), flow, arrest) for a, b in zip(ek, ekf)]
    consistent, message = True, "bounds bracket the threshold"
    flowing_below = [float(m) for m, st in zip(mu, states) if st == "flowing"
                     and lower is not None and m < lower]
    if (lower is not None and upper is not None and lower > upper) or flowing_below:
        consistent = False
        message = (f"a target arrested at mu_wall = {lower:g}, above a flowing one "
                   f"({', '.join(f'{m:g}' for m in flowing_below) or f'crossing {upper:.4g}'}):"
                   " one run per target cannot place the bounds here (arrest is random near "
                   "the threshold); add seeds or lengthen the windows")
    elif upper is None:
        message = "no target flows: the upper bound lies above the largest target"
    elif lower is None:
        message = "no target arrests: the lower bound lies below the smallest target"
    mid = err = None
    if consistent and lower is not None and upper is not None:
        mid, err = 0.5 * (lower + upper), 0.5 * (upper - lower)
    return {"mu_wall_lower": lower, "mu_wall_upper": upper, "upper_open": upper_open,
            "lower_bracket": lower_bracket, "upper_bracket": upper_bracket,
            "mu_wall": mid, "mu_wall_err": err, "consistent": consistent, "message": message,
            "states": states, "targets": mu.tolist(), "ekin": ek.tolist(),
            "ekin_filtered": ekf.tolist()}


def packing_of(result: dict) -> int:
    """The packing a chute (inclined-plane) target ran from: 0 for the spec's seed, k for a
    rerun from ``experiment.seed + k`` (``sweep.bound_packings``)."""
    return int(result.get("packing", 0) or 0)


def deciding_targets(bound: dict) -> list[float]:
    """The targets of one size (its packing-0 :func:`bounds`) whose outcomes decide the
    bounds: the largest arrested target and the next one up (the lower bound), and the two
    targets around the highest crossing of ``ekin_flow`` (the upper bound's interpolation)."""
    brackets = (bound.get("lower_bracket") or []) + (bound.get("upper_bracket") or [])
    return sorted({m for m in brackets if m is not None})


def _resolution(bracket) -> float:
    """Half the spacing of the two targets that place a bound (NaN without both)."""
    if not bracket or None in bracket:
        return math.nan
    return 0.5 * (bracket[1] - bracket[0])


def _pooled(values: list, resolution: float) -> tuple[float | None, float | None, float | None]:
    """(mean, error, spread) of one bound over packings: the error combines the bisection's
    resolution and the standard deviation between packings in quadrature (the spread is 0 with
    one packing).  A packing that does not place the bound (no target arrests, or none flows)
    leaves it open: (None, None, None), as one packing's open bound is reported."""
    if not values or any(x is None for x in values):
        return None, None, None
    v = [float(x) for x in values]
    sd = float(np.std(v, ddof=1)) if len(v) > 1 else 0.0
    res = resolution if math.isfinite(resolution) else 0.0
    return float(np.mean(v)), float(math.hypot(res, sd)), sd


#: what each target of a size's bounds records in results.json (``target_runs``)
TARGET_KEYS = ("id", "value", "packing", "ekin", "ekin_filtered", "stopped", "steps",
               "grain_steps", "fixed_grain_steps", "seconds", "warm_start")


def chute_bounds(spec, results: list[dict]) -> list[dict]:
    """Upper and lower bounds of the chute's (inclined plane's) threshold per size (section
    4.3, :func:`bounds`).

    With ``sweep.bound_packings`` > 1 the deciding targets (:func:`deciding_targets`) ran
    again from further packings.  The bounds of packing k are those of the spec's packing with
    the deciding targets' outcomes of packing k; each reported bound is the mean over the
    packings, its error (``mu_wall_lower_err``, ``mu_wall_upper_err``) half the spacing of
    the targets that place it and the standard deviation between packings in quadrature
    (``*_spread``).  ``mu_wall`` and ``mu_wall_err`` are the middle and half-width of the
    mean bounds; ``target_runs`` holds every run's outcome (``states`` are packing 0's),
    stop reason and cost."""
    flow = float(spec.run.ekin_flow)
    arrest = float(spec.run.ekin_arrest)
    out = []
    for i, W in enumerate(spec.geometry.sizes):
        pts = sorted((r for r in results if r["index"] == i), key=lambda r: r["value"])
        base = [r for r in pts if packing_of(r) == 0]

        def of(rows):
            return bounds([r["value"] for r in rows], [r["ekin"] for r in rows],
                          [r.get("ekin_filtered", r["ekin"]) for r in rows], flow, arrest)

        b = of(base)
        per = [{"packing": 0, "mu_wall_lower": b["mu_wall_lower"],
                "mu_wall_upper": b["mu_wall_upper"], "consistent": b["consistent"],
                "message": b["message"]}]
        for k in sorted({packing_of(r) for r in pts} - {0}):
            mine = {r["value"]: r for r in pts if packing_of(r) == k}
            bk = of([mine.get(r["value"], r) for r in base])
            per.append({"packing": k, "targets": sorted(mine), "mu_wall_lower": bk["mu_wall_lower"],
                        "mu_wall_upper": bk["mu_wall_upper"], "consistent": bk["consistent"],
                        "message": bk["message"]})
        row = {"size": float(W), **b, "measured_mu_wall": [r["mu_wall"] for r in base]}
        lo, lo_err, lo_sd = _pooled([p["mu_wall_lower"] for p in per],
                                    _resolution(b["lower_bracket"]))
        hi, hi_err, hi_sd = _pooled([p["mu_wall_upper"] for p in per],
                                    _resolution(b["upper_bracket"]))
        row.update(mu_wall_lower=lo, mu_wall_lower_err=lo_err, mu_wall_lower_spread=lo_sd,
                   mu_wall_upper=hi, mu_wall_upper_err=hi_err, mu_wall_upper_spread=hi_sd,
                   packings=per)
        row["consistent"] = all(p["consistent"] for p in per)
        if row["consistent"] and lo is not None and hi is not None:
            row["mu_wall"], row["mu_wall_err"] = 0.5 * (lo + hi), 0.5 * abs(hi - lo)
        else:
            row["mu_wall"] = row["mu_wall_err"] = None
        open_ = [f"packing {p['packing']} ({p['message']})" for p in per[1:]
                 if not p["consistent"] or (p["mu_wall_lower"] is None) != (b["mu_wall_lower"] is None)
                 or (p["mu_wall_upper"] is None) != (b["mu_wall_upper"] is None)]
        if open_:
            row["message"] = f"{b['message']}; the packings disagree: " + "; ".join(open_)
        row["target_runs"] = [
            {k: r.get(k) for k in TARGET_KEYS}
            | {"packing": packing_of(r),
               "state": target_state(float(r["ekin"]), float(r.get("ekin_filtered", r["ekin"])),
                                     flow, arrest)} for r in pts]
        out.append(row)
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


# ---------------------------------------------------------------------- stress ramps
def ramp_bounds(direction: str, records: list[dict]):
    """(lo, hi) of a ramp's threshold: lo the highest non-flowing value, hi the lowest flowing
    one (None where the ramp saw no such step)."""
    flow = [r["mu_applied"] for r in records if r["flowing"]]
    still = [r["mu_applied"] for r in records if not r["flowing"]]
    # (monotone by construction: a ramp stops at its first change of state)
    return (max(still) if still else None), (min(flow) if flow else None)
