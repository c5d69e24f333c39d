"""``granflow fit``: the NGF parameters mu_s, b and A fitted to DEM run folders.

The paper chose its parameters by eye: mu_s = 0.272, b = 1.168 from the Bingham form
mu = mu_s + b I (eq. 1) against planar-shear DEM data (Fig. 1b), and A = 0.90 "for the best
collective description" of the size-dependent flow thresholds (sections 4.1-4.3).  Here they
are fitted to the ``results.json`` of ``granflow run`` folders:

* mu_s, b -- weighted linear least squares of mu on I over all planar-shear points, weights
  1 / (mu_err^2 + b^2 I_err^2) (effective variance, iterated to convergence in b), covariance
  (X^T W X)^-1 with the errors taken as known, 95% intervals +-1.96 sigma.  >= 2 points.
* A -- ``scipy.optimize.least_squares`` of the pulls (mu_wall_i - T_c(size_i; mu_s, A)) / err_i
  over all thresholds of all configurations at once, T_c the NGF threshold of the cell as
  simulated where the run recorded it (``ngf_cell``: the eigenproblem of eq. 6 on the finite
  cell, :mod:`granflow.analysis.ngf_cell`), else the paper's analytic root
  (:func:`granflow.ngf.thresholds.threshold_locus`), A in (0.05, 5).  The 95% interval is the
  Jacobian's (+-1.96 / sqrt(J^T J)); with mu_s fixed it is checked against the profile
  likelihood, the two roots of chi^2(A) = chi^2_min + 3.84.  When chi^2/dof > 1 (the thresholds
  disagree with one A by more than their errors) the interval with the errors scaled by the
  Birge ratio sqrt(chi^2/dof) and Student's t quantile is given too (``A_scaled``): the
  errors-as-known interval then understates the uncertainty.  Optionally mu_s is fitted jointly
  (``fit_mu_s_with_A``).  With mu_s fixed, its uncertainty (from the planar-shear fit) is
  propagated through dA/dmu_s = -(J_A . J_mu) / (J_A . J_A) and reported separately.

mu_s used by the threshold fit: ``mu_s`` if given, else the planar-shear fit of the same call,
else the runs' spec (ngf.mu_s), else the paper's 0.272.

Points with missing, NaN, infinite or non-positive errors are skipped with a note; chute widths
with only one bound (``mu_wall_lower`` or ``mu_wall_upper`` null) are skipped too (and shown as
bounds in the figure); a chute point's value and error are the bracket's midpoint and
half-width, as written by :func:`granflow.analysis.thresholds.chute_bounds`.

    result = fit_runs(["runs/planar_shear-quick", "runs/annular-quick"])
    print(format_fit(result)); write_fit(result, "runs/fit")   # fit.json, fit.png
"""

from __future__ import annotations

import json
import math
import os
import tempfile
from pathlib import Path

import numpy as np

from granflow.ngf.fields import CONFIGS as THRESHOLD_CONFIGS
from granflow.ngf.thresholds import A_NL, B, MU_S, threshold_locus
from granflow.analysis.ngf_cell import cell_problem_as_simulated, cell_threshold
from granflow.scenes import configuration

#: grid spacing (d) of the cell eigenproblems of the fit (the spec's default ngf.grid_spacing)
CELL_GRID = 0.02

PAPER = {"mu_s": MU_S, "b": B, "A": A_NL}
#: two-sided 95% quantile of the normal distribution; chi^2_1 95% quantile = Z95^2 = 3.84
Z95 = 1.959963984540054
DCHI2_95 = Z95**2
A_BOUNDS = (0.05, 5.0)
MU_S_BOUNDS = (0.01, 2.0)
MIN_MU_I_POINTS = 2


# --------------------------------------------------------------------------- helpers
def _num(v):
    """float(v) if v is a finite number, else None."""
    if v is None or isinstance(v, bool):
        return None
    try:
        f = float(v)
    except (TypeError, ValueError):
        return None
    return f if math.isfinite(f) else None


def _interval(value: float, err: float) -> dict:
    return {"value": float(value), "err": float(err),
            "ci95": [float(value - Z95 * err), float(value + Z95 * err)]}


def _scaled_interval(value: float, err: float, chi2: float, dof: int) -> dict | None:
    """The interval when the points scatter more than their errors say (chi2/dof > 1).

    The errors are scaled by the Birge ratio sqrt(chi2/dof) (as ``scipy.optimize.curve_fit``
    does with ``absolute_sigma=False``) and, since that scale is itself estimated from
    ``dof`` residuals, the 95 % quantile is Student's t with ``dof`` degrees of freedom
    instead of 1.96.  None when chi2/dof <= 1 (the errors cover the scatter)."""
    if dof <= 0 or not chi2 > dof:
        return None
    from scipy.stats import t as student_t

    ratio = math.sqrt(chi2 / dof)
    q = float(student_t.ppf(0.975, dof))
    return {"value": float(value), "err": float(ratio * err), "birge_ratio": ratio,
            "t95": q, "ci95": [float(value - q * ratio * err), float(value + q * ratio * err)]}


def _residual_stats(res: np.ndarray, err: np.ndarray) -> dict:
    pull = res / err
    return {"n": int(res.size), "mean": float(res.mean()), "rms": float(np.sqrt(np.mean(res**2))),
            "mean_sigma": float(pull.mean()), "rms_sigma": float(np.sqrt(np.mean(pull**2)))}


def _chi2_dof(chi2: float, dof: int):
    return float(chi2 / dof) if dof > 0 else None


def _clean_json(obj):
    if isinstance(obj, dict):
        return {str(k): _clean_json(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_clean_json(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _clean_json(obj.tolist())
    if isinstance(obj, (np.floating, float)):
        f = float(obj)
        return f if math.isfinite(f) else None
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, np.bool_):
        return bool(obj)
    return obj


# --------------------------------------------------------------------------- loading
def load_run(run_dir) -> dict:
    """results.json of one run folder (or the file itself); ValueError naming what is wrong."""
    p = Path(run_dir)
    f = p if p.is_file() else p / "results.json"
    if not p.exists():
        raise ValueError(f"{run_dir}: no such run folder")
    if not f.is_file():
        raise ValueError(f"{run_dir}: no results.json (not a finished `granflow run` folder)")
    try:
        with open(f) as fh:
            res = json.load(fh)
    except (OSError, json.JSONDecodeError) as e:
        raise ValueError(f"{f}: cannot read results.json: {e}") from None
    if not isinstance(res, dict):
        raise ValueError(f"{f}: results.json is not a JSON object")
    if not res.get("config"):
        raise ValueError(f"{f}: results.json has no \"config\"")
    return res


def _configuration(cfg):
    """The registered configuration of a run's results (None: not registered)."""
    try:
        return configuration(cfg)
    except ValueError:
        return None


def _collect(run_dirs) -> tuple[list, list, list, list, list]:
    """(mu_I points, threshold points, chute bound-only points, runs summary, notes)."""
    mu_pts, th_pts, bounds, runs, notes = [], [], [], [], []
    for d in run_dirs:
        res = load_run(d)
        name = str(d)
        cfg = res["config"]
        info = {"dir": name, "config": cfg, "n_mu_I": 0, "n_thresholds": 0, "n_skipped": 0}
        spec_ngf = (res.get("spec") or {}).get("ngf") or {}
        info["spec_ngf"] = {k: spec_ngf.get(k) for k in ("mu_s", "b", "A")}
        conf = _configuration(cfg)
        if conf is not None and conf.mu_I:
            pts = res.get("mu_I")
            if not pts:
                notes.append(f"{name}: {cfg} run without DEM \"mu_I\" points (NGF-only run?)")
            no_ierr = False
            for k, p in enumerate(pts or []):
                I, mu, e = _num(p.get("I")), _num(p.get("mu")), _num(p.get("mu_err"))
                if "I_err" in p:
                    ie = _num(p.get("I_err"))
                else:
                    ie, no_ierr = 0.0, True
                if I is None or mu is None:
                    notes.append(f"{name}: mu_I point {k}: I or mu missing/not finite: skipped")
                elif e is None or e <= 0 or ie is None or ie < 0:
                    notes.append(f"{name}: mu_I point {k} (I = {I:.4g}): mu_err = "
                                 f"{p.get('mu_err')}, I_err = {p.get('I_err')} missing/not "
                                 f"finite: skipped")
                else:
                    mu_pts.append({"run": name, "I": I, "mu": mu, "mu_err": e, "I_err": ie})
                    info["n_mu_I"] += 1
                    continue
                info["n_skipped"] += 1
            if no_ierr:
                notes.append(f"{name}: mu_I points without I_err: taken as 0")
        elif cfg in THRESHOLD_CONFIGS:
            ths = res.get("thresholds")
            if not ths:
                notes.append(f"{name}: {cfg} run without DEM \"thresholds\" (NGF-only run?)")
            for t in ths or []:
                size = _num(t.get("size"))
                if size is None or size <= 0:
                    notes.append(f"{name}: {cfg} threshold with size {t.get('size')!r}: skipped")
                    info["n_skipped"] += 1
                    continue
                lab = f"{name}: {cfg} size {size:g}"
                if conf.gravity_driven:     # upper and lower bounds (section 4.3)
                    lo, hi = _num(t.get("mu_wall_lower")), _num(t.get("mu_wall_upper"))
                    if lo is None or hi is None:
                        have = ("mu_wall <= %.4g" % hi if hi is not None else
                                "mu_wall >= %.4g" % lo if lo is not None else "no bound")
                        notes.append(f"{lab}: only one bound ({have}): skipped")
                        info["n_skipped"] += 1
                        if lo is not None or hi is not None:
                            bounds.append({"run": name, "config": cfg, "size": size,
                                           "lower": lo, "upper": hi})
                        continue
                    mu = _num(t.get("mu_wall"))
                    e = _num(t.get("mu_wall_err"))
                    mu = 0.5 * (lo + hi) if mu is None else mu
                    e = 0.5 * (hi - lo) if e is None else e
                else:
                    mu, e = _num(t.get("mu_wall")), _num(t.get("mu_wall_err"))
                if mu is None:
                    notes.append(f"{lab}: mu_wall = {t.get('mu_wall')!r}: skipped")
                elif e is None or e <= 0:
                    notes.append(f"{lab}: mu_wall_err = {t.get('mu_wall_err')!r} (missing, "
                                 f"not finite or zero): skipped")
                else:
                    pt = {"run": name, "config": cfg, "size": size, "mu_wall": mu, "err": e}
                    if isinstance(t.get("ngf_cell"), dict):
                        pt["cell"] = dict(t["ngf_cell"])   # the cell as simulated
                    th_pts.append(pt)
                    info["n_thresholds"] += 1
                    continue
                info["n_skipped"] += 1
        else:
            notes.append(f"{name}: config {cfg!r} has nothing to fit: ignored")
        runs.append(info)
    return mu_pts, th_pts, bounds, runs, notes


# --------------------------------------------------------------------------- mu(I)
def fit_mu_I(points: list[dict], *, tol: float = 1e-12, max_iter: int = 100) -> dict:
    """Effective-variance weighted least squares of mu = mu_s + b I.

    ``points``: dicts with I, mu, mu_err (> 0) and I_err (>= 0).  Weights 1 / (mu_err^2 +
    b^2 I_err^2), b iterated to convergence (the York / Deming effective-variance estimate).
    """
    if len(points) < MIN_MU_I_POINTS:
        raise ValueError(f"mu(I) fit needs >= {MIN_MU_I_POINTS} points, got {len(points)}")
    x = np.array([p["I"] for p in points], float)
    y = np.array([p["mu"] for p in points], float)
    sy = np.array([p["mu_err"] for p in points], float)
    sx = np.array([p.get("I_err", 0.0) for p in points], float)
    if np.unique(x).size < 2:
        raise ValueError("mu(I) fit needs >= 2 distinct I values")
    X = np.stack([np.ones_like(x), x], axis=1)
    b = 0.0
    for it in range(1, max_iter + 1):
        w = 1.0 / (sy**2 + b**2 * sx**2)
        cov = np.linalg.inv(X.T @ (w[:, None] * X))
        coef = cov @ (X.T @ (w * y))
        done = abs(coef[1] - b) <= tol * max(1.0, abs(coef[1]))
        b = float(coef[1])
        if done:
            break
    w = 1.0 / (sy**2 + b**2 * sx**2)
    cov = np.linalg.inv(X.T @ (w[:, None] * X))
    coef = cov @ (X.T @ (w * y))
    eff = 1.0 / np.sqrt(w)
    res = y - X @ coef
    chi2 = float(np.sum(w * res**2))
    dof = x.size - 2
    err = np.sqrt(np.diag(cov))
    out = {"n": int(x.size), "iterations": it,
           "mu_s": _interval(coef[0], err[0]), "b": _interval(coef[1], err[1]),
           "cov": cov.tolist(), "corr": float(cov[0, 1] / (err[0] * err[1])),
           "chi2": chi2, "dof": dof, "chi2_dof": _chi2_dof(chi2, dof),
           "residuals": _residual_stats(res, eff)}
    # the interval if the errors were underestimated (Birge ratio > 1), for reference
    sc = _scaled_interval(coef[0], err[0], chi2, dof)
    if sc is not None:
        out["ci95_scaled"] = {"mu_s": sc["ci95"],
                              "b": _scaled_interval(coef[1], err[1], chi2, dof)["ci95"]}
    res_p = y - (PAPER["mu_s"] + PAPER["b"] * x)
    eff_p = np.sqrt(sy**2 + PAPER["b"] ** 2 * sx**2)
    out["chi2_paper"] = float(np.sum((res_p / eff_p) ** 2))
    out["residuals_paper"] = _residual_stats(res_p, eff_p)
    out["points"] = [dict(p, mu_err_eff=float(e), model=float(m))
                     for p, e, m in zip(points, eff, X @ coef)]
    return out


# --------------------------------------------------------------------------- thresholds
#: relative step in A of the forward-difference Jacobian (threshold roots are good to ~1e-12)
DIFF_STEP = 1e-6


class _Model:
    """Pulls of the threshold points for (A, mu_s), memoised.

    Every NGF threshold depends on size and A only through size / A (the cooperativity length
    is A d / sqrt|mu - mu_s|; eqs. 8, 12, 16, 19 are functions of H/A, ell/A, R/A, W/A), so
    T_c(s; mu_s, A) = T_c(s / A; mu_s, 1).  :meth:`predict_many` uses this to evaluate many A
    at once with one :func:`threshold_locus` call per configuration (its cost is mostly a
    per-call shooting overhead, not a per-size one).
    """

    def __init__(self, points: list[dict]):
        self.points = points
        self.configs = sorted({p["config"] for p in points})
        self.cell_idx = [i for i, p in enumerate(points) if p.get("cell")]
        self.idx = {c: np.array([i for i, p in enumerate(points) if p["config"] == c
                                 and not p.get("cell")], dtype=int) for c in self.configs}
        self.y = np.array([p["mu_wall"] for p in points], float)
        self.e = np.array([p["err"] for p in points], float)
        self.sizes = np.array([p["size"] for p in points], float)
        self.cache: dict = {}
        self.ncalls = 0

    def predict_many(self, As, mu_s: float) -> np.ndarray:
        """T at every point for each A in ``As`` (rows), mu_s fixed.  A point that carries its
        simulated cell (``cell``: results.json "ngf_cell", written by
        :mod:`granflow.analysis.ngf_cell`) is compared with that cell's threshold (the
        eigenproblem of eq. 6 on the finite cell), the others with the paper's root."""
        As = [float(a) for a in np.atleast_1d(As)]
        mu_s = float(mu_s)
        todo = sorted({a for a in As if (a, mu_s) not in self.cache})
        if todo:
            self.ncalls += 1
            vals = np.empty((len(todo), self.y.size))
            for k in self.cell_idx:
                p = self.points[k]
                pb = cell_problem_as_simulated(p["config"], p["size"], p["cell"])
                for j, a in enumerate(todo):
                    vals[j, k] = cell_threshold(pb, mu_s, a, CELL_GRID)
            for c, ix in self.idx.items():
                if ix.size == 0:
                    continue
                x = np.concatenate([self.sizes[ix] / a for a in todo])
                try:
                    loc = threshold_locus(c, x, mu_s=mu_s, A=1.0)
                except (RuntimeError, ValueError) as err:
                    raise ValueError(f"NGF threshold of {c} failed for A in [{min(todo):.6g}, "
                                     f"{max(todo):.6g}], mu_s = {mu_s:.6g}: {err}") from None
                vals[:, ix] = np.array([t.mu_wall for t in loc]).reshape(len(todo), ix.size)
            for a, v in zip(todo, vals):
                self.cache[(a, mu_s)] = v
        return np.array([self.cache[(a, mu_s)] for a in As])

    def predict(self, A: float, mu_s: float) -> np.ndarray:
        return self.predict_many([A], mu_s)[0]

    def pulls(self, A: float, mu_s: float) -> np.ndarray:
        return (self.y - self.predict(A, mu_s)) / self.e

    def chi2(self, A: float, mu_s: float) -> float:
        return float(np.sum(self.pulls(A, mu_s) ** 2))

    def chi2_many(self, As, mu_s: float) -> np.ndarray:
        return np.sum(((self.y - self.predict_many(As, mu_s)) / self.e) ** 2, axis=1)

    def per_config(self, A: float, mu_s: float) -> dict:
        res = self.y - self.predict(A, mu_s)
        out = {}
        for c in self.configs:
            ix = np.array([i for i, p in enumerate(self.points) if p["config"] == c], dtype=int)
            out[c] = _residual_stats(res[ix], self.e[ix])
        return out


def _crossings(As: np.ndarray, g: np.ndarray, A_hat: float) -> tuple:
    """Brackets [A_k, A_k+1] of the sign change of g nearest below and above A_hat."""
    below = [k for k in range(len(As) - 1) if As[k + 1] <= A_hat and g[k] > 0 >= g[k + 1]]
    above = [k for k in range(len(As) - 1) if As[k] >= A_hat and g[k] <= 0 < g[k + 1]]
    return (below[-1] if below else None), (above[0] if above else None)


def _profile_interval(model: _Model, A_hat: float, sigma: float, mu_s: float,
                      chi2_min: float, n_grid: int = 17, n_refine: int = 7) -> dict:
    """Roots of chi^2(A) = chi^2_min + 3.84 on each side of A_hat (mu_s fixed).

    A coarse batched scan over A_hat +- 2.5 x the Jacobian's 95% half-width (widened to the
    bounds where no root is inside), then a fine batched scan inside each bracket; the root is
    interpolated linearly on the fine scan (spacing ~0.1 sigma: error ~1e-3 sigma).
    """
    target = chi2_min + DCHI2_95
    half = 2.5 * Z95 * sigma
    lo, hi = max(A_BOUNDS[0], A_hat - half), min(A_BOUNDS[1], A_hat + half)
    grid = np.unique(np.concatenate([np.linspace(lo, hi, n_grid), [A_hat]]))
    g = model.chi2_many(grid, mu_s) - target
    kb, ka = _crossings(grid, g, A_hat)
    wide = []
    if kb is None and lo > A_BOUNDS[0]:
        wide += list(np.geomspace(A_BOUNDS[0], lo, 9)[:-1])
    if ka is None and hi < A_BOUNDS[1]:
        wide += list(np.geomspace(hi, A_BOUNDS[1], 9)[1:])
    if wide:
        grid = np.unique(np.concatenate([grid, wide]))
        g = model.chi2_many(grid, mu_s) - target
        kb, ka = _crossings(grid, g, A_hat)
    fine = [np.linspace(grid[k], grid[k + 1], n_refine + 2)[1:-1] for k in (kb, ka)
            if k is not None]
    if fine:
        grid = np.unique(np.concatenate([grid] + fine))
        g = model.chi2_many(grid, mu_s) - target
        kb, ka = _crossings(grid, g, A_hat)
    out, open_ = [], []
    for k, bound in ((kb, A_BOUNDS[0]), (ka, A_BOUNDS[1])):
        if k is None:
            out.append(float(bound))
            open_.append(True)
        else:
            a0, a1, g0, g1 = grid[k], grid[k + 1], g[k], g[k + 1]
            out.append(float(a0 - g0 * (a1 - a0) / (g1 - g0)))
            open_.append(False)
    return {"ci95": out, "open": open_, "n_eval": int(grid.size)}


#: step in mu_s of the Jacobian's mu_s column (and of dA/dmu_s)
H_MU = 1e-6


def _least_squares(model: "_Model", mu_s: float, fit_mu_s: bool, A0: float):
    """(solution, its Jacobian function) of the bounded least squares of the pulls in A (and
    mu_s when ``fit_mu_s``, started from ``mu_s``)."""
    from scipy.optimize import least_squares

    A0 = float(np.clip(A0, A_BOUNDS[0] * 1.01, A_BOUNDS[1] / 1.01))
    if fit_mu_s:
        lo, hi = [A_BOUNDS[0], MU_S_BOUNDS[0]], [A_BOUNDS[1], MU_S_BOUNDS[1]]
        x0 = [A0, float(np.clip(mu_s, MU_S_BOUNDS[0] * 1.01, MU_S_BOUNDS[1] / 1.01))]
    else:
        lo, hi, x0 = [A_BOUNDS[0]], [A_BOUNDS[1]], [A0]
    mu_of = (lambda p: p[1]) if fit_mu_s else (lambda p: mu_s)  # noqa: E731

    def fun(p):
        # the A-step of the Jacobian comes in the same batched call, for free
        model.predict_many([p[0], p[0] * (1 + DIFF_STEP)], mu_of(p))
        return model.pulls(p[0], mu_of(p))

    def jac(p, f=None):
        A, m = p[0], mu_of(p)
        f = model.pulls(A, m) if f is None else f
        cols = [(model.pulls(A * (1 + DIFF_STEP), m) - f) / (A * DIFF_STEP)]
        if fit_mu_s:
            cols.append((model.pulls(A, m + H_MU) - f) / H_MU)
        return np.stack(cols, axis=1)

    sol = least_squares(fun, x0, jac=jac, bounds=(lo, hi), method="trf",
                        xtol=1e-8, ftol=1e-10, gtol=1e-10, max_nfev=100)
    return sol, jac


def fit_A(points: list[dict], *, mu_s: float, mu_s_err: float | None = None,
          fit_mu_s: bool = False, A0: float = A_NL, profile: bool = True) -> dict:
    """Least-squares fit of A (and mu_s when ``fit_mu_s``) to threshold points.

    ``points``: dicts with config, size, mu_wall, err (> 0).  ``mu_s`` is the fixed value (or the
    start of the joint fit); ``mu_s_err`` its standard error, propagated into A when fixed.
    """
    npar = 2 if fit_mu_s else 1
    if len(points) < npar:
        raise ValueError(f"threshold fit of {'A and mu_s' if fit_mu_s else 'A'} needs >= {npar} "
                         f"points, got {len(points)}")
    model = _Model(points)
    sol, jac = _least_squares(model, mu_s, fit_mu_s, A0)
    A_hat = float(sol.x[0])
    mu_hat = float(sol.x[1]) if fit_mu_s else float(mu_s)
    J = jac(sol.x)
    # dpull/dp = -dT/dp / err; the covariance (J^T J)^-1 (errors taken as known)
    try:
        cov = np.linalg.inv(J.T @ J)
    except np.linalg.LinAlgError:
        cov = np.full((npar, npar), np.inf)
    chi2 = model.chi2(A_hat, mu_hat)
    dof = len(points) - npar
    at_bound = bool(np.isclose(A_hat, A_BOUNDS, rtol=1e-6).any())
    out = {"n": len(points), "fit_mu_s": bool(fit_mu_s),
           "A": _interval(A_hat, math.sqrt(cov[0, 0])), "chi2": chi2, "dof": dof,
           "chi2_dof": _chi2_dof(chi2, dof), "at_bound": at_bound,
           # chi2/dof > 1: the thresholds disagree with one A by more than their errors (a
           # model or systematic error they do not include); this interval allows for it
           "A_scaled": _scaled_interval(A_hat, math.sqrt(cov[0, 0]), chi2, dof),
           "n_per_config": {c: int(ix.size) for c, ix in model.idx.items()},
           "residuals": model.per_config(A_hat, mu_hat)}
    if fit_mu_s:
        out["mu_s"] = dict(_interval(mu_hat, math.sqrt(cov[1, 1])), source="joint fit with A")
        out["corr_A_mu_s"] = float(cov[0, 1] / math.sqrt(cov[0, 0] * cov[1, 1]))
        out["cov"] = cov.tolist()
        out["profile"] = None   # would need mu_s re-minimised at each A: not done
    else:
        out.update(_mu_s_fixed(model, J[:, 0], A_hat, mu_hat, mu_s_err, out["A"]["err"], chi2,
                               profile and not at_bound))
    out["nfev"] = int(sol.nfev)
    out["chi2_paper"] = model.chi2(PAPER["A"], PAPER["mu_s"])
    out["chi2_dof_paper"] = _chi2_dof(out["chi2_paper"], len(points))
    out["residuals_paper"] = model.per_config(PAPER["A"], PAPER["mu_s"])
    model_vals = model.predict(A_hat, mu_hat)
    out["points"] = [dict(p, model=float(m), pull=float((p["mu_wall"] - m) / p["err"]))
                     for p, m in zip(points, model_vals)]
    out["threshold_calls"] = model.ncalls
    return out


def _mu_s_fixed(model: "_Model", JA, A_hat: float, mu_hat: float, mu_s_err: float | None,
                sigma: float, chi2: float, profile: bool) -> dict:
    """What a fit of A alone adds: mu_s as given, the profile-likelihood interval (with
    ``profile``), and A's sensitivity to mu_s, dA/dmu_s = -(J_A . J_mu) / (J_A . J_A), with
    the error of mu_s propagated into A."""
    out: dict = {"mu_s": {"value": mu_hat, "err": mu_s_err}}
    if profile and math.isfinite(sigma) and sigma > 0:
        out["profile"] = _profile_interval(model, A_hat, sigma, mu_hat, chi2)
    else:
        out["profile"] = None
    J_mu = (model.pulls(A_hat, mu_hat + H_MU) - model.pulls(A_hat, mu_hat)) / H_MU
    dA = float(-(JA @ J_mu) / (JA @ JA)) if JA @ JA > 0 else math.nan
    out["dA_dmu_s"] = dA
    if mu_s_err is not None and math.isfinite(dA):
        s_sys = abs(dA) * mu_s_err
        s_tot = math.hypot(sigma, s_sys)
        out["A_err_from_mu_s"] = s_sys
        out["A_total"] = _interval(A_hat, s_tot)
    return out


# --------------------------------------------------------------------------- public
def fit_runs(run_dirs, *, fit_mu_s_with_A: bool = False, mu_s: float | None = None,
             profile: bool = True, A0: float = A_NL) -> dict:
    """Fit mu_s, b (planar shear) and A (thresholds) to ``granflow run`` folders.

    ``mu_s``: fix mu_s of the threshold fit (overrides the planar-shear fit);
    ``fit_mu_s_with_A``: fit mu_s jointly with A on the thresholds (exclusive with ``mu_s``);
    ``profile``: check A's interval with the profile likelihood (mu_s fixed only).
    Raises ValueError for unreadable folders or when nothing can be fitted.
    """
    run_dirs = [run_dirs] if isinstance(run_dirs, (str, os.PathLike)) else list(run_dirs)
    if not run_dirs:
        raise ValueError("no run folders given")
    if mu_s is not None:
        if fit_mu_s_with_A:
            raise ValueError("mu_s fixed (--mu-s) and fit_mu_s_with_A are mutually exclusive")
        if not (math.isfinite(mu_s) and mu_s > 0):
            raise ValueError(f"mu_s must be a finite number > 0, got {mu_s}")
    mu_pts, th_pts, bounds, runs, notes = _collect(run_dirs)
    result: dict = {"runs": runs, "paper": dict(PAPER), "notes": notes, "bounds_only": bounds,
                    "mu_I": None, "thresholds": None}
    if len(mu_pts) >= MIN_MU_I_POINTS:
        result["mu_I"] = fit_mu_I(mu_pts)
    elif mu_pts:
        notes.append(f"only {len(mu_pts)} usable mu(I) point(s) (need {MIN_MU_I_POINTS}): "
                     f"mu_s, b not fitted")
    need = 2 if fit_mu_s_with_A else 1
    if len(th_pts) >= need:
        err = None
        if mu_s is not None:
            mu0, source = float(mu_s), "given (--mu-s)"
        elif result["mu_I"] is not None:
            mu0, source = result["mu_I"]["mu_s"]["value"], "planar-shear fit"
            err = result["mu_I"]["mu_s"]["err"]
        else:
            specs = sorted({r["spec_ngf"]["mu_s"] for r in runs
                            if r["n_thresholds"] and _num(r["spec_ngf"].get("mu_s"))})
            if specs:
                mu0, source = float(specs[0]), "run spec (ngf.mu_s)"
                if len(specs) > 1:
                    notes.append(f"runs have different spec ngf.mu_s {specs}: using {mu0}")
            else:
                mu0, source = PAPER["mu_s"], "paper"
        th = fit_A(th_pts, mu_s=mu0, mu_s_err=err, fit_mu_s=fit_mu_s_with_A, A0=A0,
                   profile=profile)
        if not fit_mu_s_with_A:
            th["mu_s"]["source"] = source
        else:
            th["mu_s"]["start"] = mu0
        result["thresholds"] = th
    elif th_pts:
        notes.append(f"only {len(th_pts)} usable threshold point(s): A and mu_s not fitted "
                     f"jointly (need 2)")
    if result["mu_I"] is None and result["thresholds"] is None:
        why = "; ".join(f"{r['dir']} ({r['config']}: {r['n_mu_I']} mu(I) points, "
                        f"{r['n_thresholds']} thresholds, {r['n_skipped']} skipped)"
                        for r in runs)
        raise ValueError(f"no usable data for any parameter in {why}"
                         + (" -- " + "; ".join(notes) if notes else ""))
    return result


def _fmt_iv(iv: dict, nd: int) -> str:
    lo, hi = iv["ci95"]
    return f"{iv['value']:.{nd}f} +- {iv['err']:.{nd}f} (95% CI {lo:.{nd}f} .. {hi:.{nd}f})"


def _fmt_chi2(chi2: float, dof: int) -> str:
    return f"{chi2:.3g}/{dof} = {chi2 / dof:.3g}" if dof > 0 else f"{chi2:.3g}/0 (no dof)"


def format_fit(result: dict) -> str:
    """Plain-text report of :func:`fit_runs`' result."""
    P = result["paper"]
    counts: dict = {}
    for r in result["runs"]:
        counts[r["config"]] = counts.get(r["config"], 0) + 1
    lines = [f"granflow fit: {len(result['runs'])} run folder(s) ("
             + ", ".join(f"{c} {n}" for c, n in counts.items()) + ")"]
    rows = []
    m = result["mu_I"]
    # (the configurations whose runs gave the mu(I) points)
    mu_cfgs = ", ".join(sorted({r["config"] for r in result["runs"] if r["n_mu_I"]}))
    if m:
        lines += [f"local rheology mu = mu_s + b I: {mu_cfgs}, n = {m['n']} "
                  f"(effective-variance WLS, {m['iterations']} iterations)",
                  f"  mu_s = {_fmt_iv(m['mu_s'], 4)}   paper {P['mu_s']}",
                  f"  b    = {_fmt_iv(m['b'], 3)}   paper {P['b']}",
                  f"  corr(mu_s, b) = {m['corr']:+.2f}   chi2/dof = {_fmt_chi2(m['chi2'], m['dof'])}"
                  f"   paper values: chi2 = {m['chi2_paper']:.3g}"]
        rows.append((mu_cfgs, m["residuals"], m["residuals_paper"]))
    t = result["thresholds"]
    if t:
        ms = t["mu_s"]
        if t["fit_mu_s"]:
            lines.append(f"nonlocal amplitude A, mu_s jointly: n = {t['n']} thresholds")
        else:
            lines.append(f"nonlocal amplitude A: n = {t['n']} thresholds, mu_s = "
                         f"{ms['value']:.4f} fixed ({ms['source']})")
        lines.append(f"  A    = {_fmt_iv(t['A'], 3)}   paper {P['A']:.2f}"
                     + ("   AT BOUND" if t["at_bound"] else ""))
        if t.get("A_scaled"):
            sc = t["A_scaled"]
            lo, hi = sc["ci95"]
            lines.append(f"         chi2/dof > 1, the thresholds scatter {sc['birge_ratio']:.2g}x "
                         f"their errors: scaled, Student t ({t['dof']} dof): 95% CI "
                         f"{lo:.3f} .. {hi:.3f}")
        if t.get("profile"):
            lo, hi = t["profile"]["ci95"]
            o = t["profile"]["open"]
            lines.append(f"         profile chi2_min + 3.84: {'<=' if o[0] else ''}{lo:.3f} .. "
                         f"{'>=' if o[1] else ''}{hi:.3f}")
        if t["fit_mu_s"]:
            lines.append(f"  mu_s = {_fmt_iv(ms, 4)}   corr(A, mu_s) = {t['corr_A_mu_s']:+.2f}")
        elif "A_total" in t:
            lo, hi = t["A_total"]["ci95"]
            lines.append(f"         dA/dmu_s = {t['dA_dmu_s']:+.3g}: +-{t['A_err_from_mu_s']:.3f} "
                         f"from mu_s; with it 95% CI {lo:.3f} .. {hi:.3f}")
        lines.append(f"  chi2/dof = {_fmt_chi2(t['chi2'], t['dof'])}   paper (mu_s {P['mu_s']}, "
                     f"A {P['A']:.2f}): chi2/n = {_fmt_chi2(t['chi2_paper'], t['n'])}")
        for c in sorted(t["residuals"]):
            rows.append((c, t["residuals"][c], t["residuals_paper"][c]))
    if rows:
        lines.append(f"  {'residual data - fit':<20}{'n':>3}{'mean':>9}{'rms':>8}{'mean/s':>8}"
                     f"{'rms/s':>7}  | paper: mean/s rms/s")
        for c, r, rp in rows:
            lines.append(f"  {c:<20}{r['n']:>3}{r['mean']:>+9.4f}{r['rms']:>8.4f}"
                         f"{r['mean_sigma']:>+8.2f}{r['rms_sigma']:>7.2f}  |"
                         f"{rp['mean_sigma']:>+13.2f}{rp['rms_sigma']:>6.2f}")
    if result["notes"]:
        lines.append("notes:")
        lines += [f"  {n}" for n in result["notes"]]
    return "\n".join(lines) + "\n"


def threshold_curves(result: dict, n: int = 40) -> dict:
    """NGF loci over each configuration's size range for the fitted and the paper's parameters."""
    t = result.get("thresholds")
    pts = (t["points"] if t else []) + result.get("bounds_only", [])
    out = {}
    for c in sorted({p["config"] for p in pts}):
        s = [p["size"] for p in pts if p["config"] == c]
        grid = np.geomspace(min(s) / 1.3, max(s) * 1.3, n)
        cur = {"size": grid.tolist()}
        pars = {"paper": (PAPER["mu_s"], PAPER["A"])}
        if t:
            pars["fit"] = (t["mu_s"]["value"], t["A"]["value"])
        for k, (ms, A) in pars.items():
            try:
                cur[k] = [x.mu_wall for x in threshold_locus(c, grid, mu_s=ms, A=A)]
            except (RuntimeError, ValueError) as e:
                result.setdefault("notes", []).append(f"{c} locus ({k}) not drawn: {e}")
        out[c] = cur
    return out


def _atomic_write_text(path: Path, text: str) -> None:
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    try:
        with os.fdopen(fd, "w") as fh:
            fh.write(text)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def write_fit(result: dict, out_dir, *, figure: bool = True) -> Path:
    """Write ``fit.json`` (the result plus the drawn loci) and ``fit.png`` into ``out_dir``."""
    from granflow.plots.fit import plot_fit

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    res = dict(result)
    res["notes"] = list(result.get("notes", []))
    res["curves"] = threshold_curves(res) if figure else {}
    if figure:
        plot_fit(res, out / "fit.png")
    _atomic_write_text(out / "fit.json", json.dumps(_clean_json(res), indent=1) + "\n")
    return out


__all__ = ["fit_runs", "format_fit", "write_fit", "fit_mu_I", "fit_A", "load_run",
           "threshold_curves", "PAPER"]
