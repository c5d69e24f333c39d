#!/usr/bin/env python
"""What accuracy costs in time on the NGF side (thresholds and steady flow curves).

Usage:
    python tools/ngf_accuracy.py [--quick] [--repeats N] [--out FILE.md] [--dir DIR]

Tables (markdown on stdout, and in --out; one CSV per table and PNG plots in --dir):

1. numerical threshold (finite-difference eigenproblem, granflow.ngf.stability) vs grid
   spacing h, with and without Richardson extrapolation: error against the analytic root;
2. the same vs the far-field truncation criterion ``decay`` (semi-infinite domains only);
3. the mpmath working precision of the planar (12) and annular (16) conditions: root error
   against a dps = 60 root, at a paper size and at the largest size mpmath is used for;
4. the steady solver (granflow.ngf.steady) vs grid spacing: error in v_tilde at two mu_wall
   against a Richardson extrapolation of the two finest grids, and time;
5. the steady solver vs its tolerance ``tol`` on the default grid.

Then recommended settings (quick / standard / publication), chosen from these tables as the
cheapest setting whose error meets each tier's target in every configuration measured.
Every time is the median of ``--repeats`` runs with time.perf_counter, in this process.
"""

from __future__ import annotations

import argparse
import contextlib
import csv
import datetime as _dt
import math
import os
import platform
import statistics
import sys
import time
from pathlib import Path

import mpmath as mp
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from granflow.ngf import stability, steady, thresholds  # noqa: E402
from granflow.ngf.fields import cell_problem, threshold_problem  # noqa: E402
from granflow.ngf.shooting import shooting_threshold  # noqa: E402

MU_S = thresholds.MU_S
A = thresholds.A_NL

#: one size per configuration (paper cells of sections 4.1-4.3; H = 20 d for the inclined plane)
THRESHOLD_CASES = [("inclined", 20.0), ("planar_gravity", 23.5), ("annular", 26.0),
                   ("chute", 20.0)]
FLOW_CASES = [("planar_gravity", 23.5), ("annular", 26.0), ("chute", 20.0)]
FLOW_MU_HIGH = 0.45
FLOW_MU_OFFSET = 0.01  # mu_wall = mu_c + 0.01 is the near-threshold point

#: accuracy targets of the recommended tiers: |error| in mu_wall, relative error in v_tilde
TIERS = [("quick", 1e-4, 1e-2), ("standard", 1e-8, 1e-4), ("publication", 1e-10, 1e-6)]


# --------------------------------------------------------------------------- helpers
def timed(fn, repeats):
    """(result of the last call, median, min, max) of ``repeats`` calls (perf_counter)."""
    times = []
    out = None
    for _ in range(max(1, repeats)):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return out, statistics.median(times), min(times), max(times)


def fmt(x, spec=".2e"):
    if x is None:
        return "-"
    if isinstance(x, str):
        return x
    if isinstance(x, float) and not math.isfinite(x):
        return str(x)
    return format(x, spec)


def fmt_t(t):
    return "-" if t is None else (f"{t:.4f}" if t < 10 else f"{t:.2f}")


def md_table(headers, rows):
    lines = ["| " + " | ".join(headers) + " |", "|" + "---|" * len(headers)]
    for r in rows:
        lines.append("| " + " | ".join(str(c) for c in r) + " |")
    return "\n".join(lines)


@contextlib.contextmanager
def no_richardson():
    """Make numerical_threshold use the plain O(h^2) growth rate (richardson=False).

    numerical_threshold calls the module-level ``stability.growth_rate``; wrapping it keeps the
    real bracketing / Brent logic of the library while switching the extrapolation off.
    """
    original = stability.growth_rate

    def plain(*args, **kwargs):
        kwargs["richardson"] = False
        return original(*args, **kwargs)

    stability.growth_rate = plain
    try:
        yield
    finally:
        stability.growth_rate = original


def rel_delta_err(mu, ref):
    """Error relative to the distance from mu_s (the quantity that sets the size effect)."""
    return abs(mu - ref) / (ref - MU_S)


def machine_line():
    cpu = "unknown CPU"
    try:
        for line in open("/proc/cpuinfo", encoding="utf-8"):
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    load = "/".join(f"{x:.2f}" for x in os.getloadavg())
    return (f"{_dt.date.today().isoformat()}, nproc = {os.cpu_count()}, {cpu}, "
            f"load average at start {load} (1/5/15 min), "
            f"Python {platform.python_version()}, numpy {np.__version__}, "
            f"mpmath {mp.__version__}")


# --------------------------------------------------------------------------- 1-2 thresholds
def analytic_roots(cases):
    return {(c, s): thresholds.threshold(c, s) for c, s in cases}


def table_threshold_h(cases, hs, repeats, ref):
    rows = []
    for config, size in cases:
        prob = threshold_problem(config, size)
        for rich in (False, True):
            for h in hs:
                def run():
                    if rich:
                        return stability.numerical_threshold(prob, mu_s=MU_S, A=A, h=h)
                    with no_richardson():
                        return stability.numerical_threshold(prob, mu_s=MU_S, A=A, h=h)
                mu, t, _, _ = timed(run, repeats)
                r = ref[(config, size)]
                rows.append(dict(config=config, size=size, h=h, richardson=rich, mu_wall=mu,
                                 abs_err=abs(mu - r), rel_delta_err=rel_delta_err(mu, r),
                                 time_s=t))
    return rows


def table_threshold_decay(cases, decays, h, repeats, ref):
    rows = []
    for config, size in cases:
        prob = threshold_problem(config, size)
        if not prob.semi_infinite:
            continue
        for decay in decays:
            mu, t, _, _ = timed(lambda: stability.numerical_threshold(
                prob, mu_s=MU_S, A=A, h=h, decay=decay), repeats)
            end = stability.far_end(prob, mu, MU_S, A, decay)
            r = ref[(config, size)]
            rows.append(dict(config=config, size=size, h=h, decay=decay,
                             domain_end=end, mu_wall=mu, abs_err=abs(mu - r),
                             rel_delta_err=rel_delta_err(mu, r), time_s=t))
    return rows


# --------------------------------------------------------------------------- 3 mpmath dps
CONDITIONS = {"planar_gravity": thresholds.planar_gravity_condition,
              "annular": thresholds.annular_condition}


def mp_root(config, size, dps, start):
    """Root of the special-function condition at precision ``dps``, in mpf arithmetic.

    Bracketed around the float64 shooting root ``start`` (relative widths 1e-8 .. 1e-3 in
    mu_wall - mu_s), then Illinois iterations on the mpf values (the condition's magnitude
    can be far outside the float64 range, e.g. ~1e-330 for annular R = 800, so no float()).
    Returns (mu_wall, condition evaluations).
    """
    cond = CONDITIONS[config]
    d0 = start - MU_S
    evals = 0

    def f(delta):
        nonlocal evals
        evals += 1
        return cond(MU_S + delta, size, MU_S, A, dps=dps)

    for eps in (1e-8, 1e-6, 1e-4, 1e-3):
        lo, hi = d0 * (1 - eps), d0 * (1 + eps)
        f_lo, f_hi = f(lo), f(hi)
        if mp.sign(f_lo) * mp.sign(f_hi) < 0:
            break
    else:
        raise RuntimeError("no sign change next to the shooting root")
    side = 0
    c = 0.5 * (lo + hi)
    for _ in range(100):
        with mp.workdps(max(dps, 20)):
            c = float(mp.mpf(hi) - f_hi * (mp.mpf(hi) - lo) / (f_hi - f_lo))
        if not lo < c < hi:
            c = 0.5 * (lo + hi)
        f_c = f(c)
        if f_c == 0:
            return MU_S + c, evals
        if mp.sign(f_c) == mp.sign(f_lo):
            lo, f_lo = c, f_c
            if side == 1:
                f_hi = f_hi / 2
            side = 1
        else:
            hi, f_hi = c, f_c
            if side == -1:
                f_lo = f_lo / 2
            side = -1
        if hi - lo <= 4e-16 * hi:
            break
    return MU_S + (lo if abs(f_lo) < abs(f_hi) else hi), evals


def table_dps(cases, dps_list, repeats, ref_dps=60):
    rows = []
    for config, size in cases:
        start = float(shooting_threshold(config, [size], mu_s=MU_S, A=A)[0])
        ref, _ = mp_root(config, size, ref_dps, start)
        lib = thresholds.threshold(config, size)
        rows.append(dict(config=config, size=size, dps=f"library ({thresholds.MPMATH_DPS})",
                         mu_wall=lib, abs_err=abs(lib - ref), evals=None,
                         time_s=timed(lambda: thresholds.threshold(config, size),
                                      repeats)[1]))
        for dps in dps_list:
            try:
                (mu, evals), t, _, _ = timed(lambda: mp_root(config, size, dps, start), repeats)
                err = abs(mu - ref)
            except (RuntimeError, mp.libmp.NoConvergence) as exc:
                mu, evals, t, err = None, None, None, f"failed ({type(exc).__name__})"
            one, t_eval, _, _ = timed(lambda: CONDITIONS[config](start, size, MU_S, A, dps=dps),
                                      repeats)
            rows.append(dict(config=config, size=size, dps=dps, mu_wall=mu, abs_err=err,
                             evals=evals, time_s=t, eval_time_s=t_eval))
    return rows


# --------------------------------------------------------------------------- 4-5 flow curves
def cell_threshold(problem, h=0.02):
    """mu_wall where the discrete lambda_cell crosses 0 (bisection; for reference only)."""
    lo, hi = MU_S, 2.0
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if steady.lambda_cell(problem, mid, mu_s=MU_S, A=A, grid_spacing=h) > 0:
            hi = mid
        else:
            lo = mid
    return hi


def table_flow_h(cases, spacings, repeats, mu_c):
    """Rows per grid spacing, and rows for Richardson extrapolations of coarser pairs."""
    rows = []
    rich_rows = []
    for config, size in cases:
        prob = cell_problem(config, size)
        for mw in (mu_c[(config, size)] + FLOW_MU_OFFSET, FLOW_MU_HIGH):
            results = []
            for gs in spacings:
                res, t, _, _ = timed(lambda: steady.solve_steady(prob, mw, grid_spacing=gs),
                                     repeats)
                results.append((gs, res, t))
            # Richardson reference from the two finest grids (second-order scheme)
            (_, r1, _), (_, r2, _) = sorted(results, key=lambda x: x[1].h)[:2][::-1]
            if r1.flowing and r2.flowing:
                ratio2 = (r1.h / r2.h) ** 2
                ref = r2.v_tilde + (r2.v_tilde - r1.v_tilde) / (ratio2 - 1.0)
            else:
                ref = None
            # Richardson extrapolation of each coarser pair (cost: both solves)
            ordered = sorted(results, key=lambda x: -x[1].h)
            for (ga, ra, ta), (gb, rb, tb) in zip(ordered[:-2], ordered[1:-1]):
                if ref is None or not (ra.flowing and rb.flowing):
                    continue
                ext = rb.v_tilde + (rb.v_tilde - ra.v_tilde) / ((ra.h / rb.h) ** 2 - 1.0)
                rich_rows.append(dict(config=config, size=size, mu_wall=mw,
                                      grid_spacing=f"R({ga}, {gb})", h=rb.h,
                                      nodes=ra.x.size + rb.x.size, flowing=True,
                                      v_tilde=ext, v_ref=ref,
                                      rel_err=abs(ext - ref) / abs(ref), order=None,
                                      iterations=ra.iterations + rb.iterations,
                                      time_s=ta + tb))
            prev = None
            for gs, res, t in results:
                err = (abs(res.v_tilde - ref) / abs(ref)
                       if (ref is not None and res.flowing) else None)
                order = (math.log(prev[0] / err) / math.log(prev[1] / res.h)
                         if (prev is not None and err and prev[0]) else None)
                rows.append(dict(config=config, size=size, mu_wall=mw, grid_spacing=gs,
                                 h=res.h, nodes=res.x.size, flowing=res.flowing,
                                 v_tilde=res.v_tilde, v_ref=ref, rel_err=err, order=order,
                                 iterations=res.iterations, time_s=t))
                if err:
                    prev = (err, res.h)
    return rows, rich_rows


def table_flow_curve_time(cases, spacings, repeats, mu_c, n=30):
    rows = []
    for config, size in cases:
        prob = cell_problem(config, size)
        mws = np.linspace(mu_c[(config, size)] - 0.005, 0.5, n)
        for gs in spacings:
            res, t, tmin, tmax = timed(lambda: steady.flow_curve(prob, mws, grid_spacing=gs),
                                       repeats)
            rows.append(dict(config=config, size=size, points=n, grid_spacing=gs,
                             flowing=sum(r.flowing for r in res), time_s=t, min_s=tmin,
                             max_s=tmax))
    return rows


def table_flow_tol(cases, tols, gs, repeats, mu_c, ref_tol=1e-13):
    rows = []
    for config, size in cases:
        prob = cell_problem(config, size)
        for mw in (mu_c[(config, size)] + FLOW_MU_OFFSET, FLOW_MU_HIGH):
            ref = steady.solve_steady(prob, mw, grid_spacing=gs, tol=ref_tol).v_tilde
            for tol in tols:
                res, t, _, _ = timed(lambda: steady.solve_steady(prob, mw, grid_spacing=gs,
                                                                 tol=tol), repeats)
                rows.append(dict(config=config, size=size, mu_wall=mw, grid_spacing=gs,
                                 tol=tol, v_tilde=res.v_tilde,
                                 rel_err=abs(res.v_tilde - ref) / abs(ref),
                                 residual=res.residual, iterations=res.iterations, time_s=t))
    return rows


# --------------------------------------------------------------------------- recommendations
def cheapest(rows, key_fields, target, err_field, time_field="time_s"):
    """Setting (tuple of key_fields) whose max error over configs <= target, cheapest first."""
    groups = {}
    for r in rows:
        k = tuple(r[f] for f in key_fields)
        groups.setdefault(k, []).append(r)
    ok = []
    for k, rs in groups.items():
        errs = [r[err_field] for r in rs]
        if any(not isinstance(e, float) for e in errs):
            continue
        if max(errs) <= target:
            ok.append((max(r[time_field] for r in rs), max(errs), k))
    if not ok:
        return None
    ok.sort(key=lambda x: (x[0], x[1]))
    return ok[0]


def recommendations(th_h, th_decay, dps_rows, fl_h, fl_tol):
    out = []
    rows = []
    for tier, t_mu, t_v in TIERS:
        h = cheapest(th_h, ("h", "richardson"), t_mu, "abs_err")
        dc = cheapest(th_decay, ("decay",), t_mu, "abs_err") if th_decay else None
        numeric_dps = [r for r in dps_rows if isinstance(r["dps"], int)]
        dp = cheapest(numeric_dps, ("dps",), t_mu, "abs_err") if numeric_dps else None
        fl = [r for r in fl_h if r["rel_err"] is not None]
        gs = cheapest(fl, ("grid_spacing",), t_v, "rel_err")
        tl = cheapest(fl_tol, ("tol",), t_v, "rel_err")
        tol_txt = (f"{tl[2][0]:.0e} (max rel err {tl[1]:.1e})" if tl else "none in table")
        if fl_tol and all(r["rel_err"] == 0.0 for r in fl_tol):
            tol_txt = "any in the table (identical v_tilde for every tol)"
        rows.append([
            tier, f"{t_mu:.0e}", f"{t_v:.0e}",
            (f"h = {h[2][0]}, Richardson {'on' if h[2][1] else 'off'} "
             f"(max err {h[1]:.1e}, {h[0]:.3f} s)") if h else "none in table",
            f"{dc[2][0]:g} (max err {dc[1]:.1e})" if dc else "none in table",
            f"{dp[2][0]} (max err {dp[1]:.1e})" if dp else "none in table",
            (f"{gs[2][0]} (max rel err {gs[1]:.1e}, {gs[0]:.4f} s/solve)") if gs
            else "none in table",
            tol_txt,
        ])
    out.append(md_table(["tier", "target abs err mu_c", "target rel err v_tilde",
                         "numerical threshold h", "decay", "mpmath dps",
                         "steady grid_spacing", "steady tol"], rows))
    return "\n".join(out)


# --------------------------------------------------------------------------- output
def write_csv(path, rows):
    if not rows:
        return
    keys = list(rows[0].keys())
    for r in rows:
        for k in r:
            if k not in keys:
                keys.append(k)
    with open(path, "w", newline="", encoding="utf-8") as fh:
        w = csv.DictWriter(fh, fieldnames=keys)
        w.writeheader()
        w.writerows(rows)


def plots(directory, th_h, fl_h):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 2, figsize=(11, 4.2))
    for (config, rich), marker in zip(sorted({(r["config"], r["richardson"]) for r in th_h}),
                                      "os^vD<>p"):
        rs = [r for r in th_h if r["config"] == config and r["richardson"] == rich]
        ax[0].loglog([r["time_s"] for r in rs], [max(r["abs_err"], 1e-17) for r in rs],
                     marker=marker, ls="-" if rich else "--",
                     label=f"{config}{' +R' if rich else ''}")
    ax[0].set_xlabel("time per root [s]")
    ax[0].set_ylabel("|mu_c(numerical) - mu_c(analytic)|")
    ax[0].set_title("numerical threshold, h = 0.2 ... 0.01 (+R: Richardson)")
    ax[0].legend(fontsize=7)
    for (config, mw) in sorted({(r["config"], r["mu_wall"]) for r in fl_h}):
        rs = [r for r in fl_h if r["config"] == config and r["mu_wall"] == mw and r["rel_err"]]
        ax[1].loglog([r["time_s"] for r in rs], [r["rel_err"] for r in rs], marker="o",
                     label=f"{config} mu_wall={mw:.3f}")
    ax[1].set_xlabel("time per steady solve [s]")
    ax[1].set_ylabel("relative error in v_tilde")
    ax[1].set_title("steady solver vs grid spacing")
    ax[1].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(Path(directory) / "ngf_accuracy.png", dpi=120)
    plt.close(fig)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fast subset (coarser sweeps, 1 repeat)")
    ap.add_argument("--repeats", type=int, default=None,
                    help="timing repeats per entry (median reported); default 3, 1 with --quick")
    ap.add_argument("--out", type=Path, help="also write the markdown to this file")
    ap.add_argument("--dir", type=Path, help="write CSV tables and a PNG plot here")
    args = ap.parse_args(argv)
    repeats = args.repeats if args.repeats is not None else (1 if args.quick else 3)
    if args.quick:
        hs, decays, dps_list = [0.2, 0.05, 0.02], [12.0, 36.0], [15, 30]
        dps_cases = [("planar_gravity", 23.5), ("annular", 26.0)]
        spacings, tols = [0.1, 0.02, 0.01, 0.005], [1e-4, 1e-10]
        curve_spacings = [0.02]
    else:
        hs, decays, dps_list = [0.2, 0.1, 0.05, 0.02, 0.01], [12.0, 18.0, 24.0, 36.0], \
            [10, 15, 20, 30, 50]
        dps_cases = [("planar_gravity", 23.5),
                     ("planar_gravity", thresholds.MPMATH_LIMIT["planar_gravity"]),
                     ("annular", 26.0), ("annular", thresholds.MPMATH_LIMIT["annular"])]
        spacings, tols = [0.2, 0.1, 0.05, 0.02, 0.01, 0.005], [1e-2, 1e-4, 1e-6, 1e-8, 1e-10]
        curve_spacings = [0.1, 0.02, 0.005]

    t_start = time.perf_counter()
    cmd = "python tools/ngf_accuracy.py " + " ".join(argv if argv is not None else sys.argv[1:])
    parts = [f"<!-- {cmd.strip()} -->", f"Machine/date: {machine_line()}; timing repeats "
             f"(median): {repeats}.", ""]

    ref = analytic_roots(THRESHOLD_CASES)
    th_h = table_threshold_h(THRESHOLD_CASES, hs, repeats, ref)
    parts += ["### Numerical threshold vs grid spacing h (decay = "
              f"{stability.DEFAULT_DECAY:g})", "",
              "Error against the analytic root (closed form for the inclined plane, mpmath "
              "for planar/annular, scipy Airy for the chute); rel. err is relative to "
              "mu_c - mu_s.", "",
              md_table(["config", "size", "h", "Richardson", "mu_c", "abs err", "rel err",
                        "time [s]"],
                       [[r["config"], f"{r['size']:g}", r["h"], "on" if r["richardson"] else
                         "off", f"{r['mu_wall']:.12f}", fmt(r["abs_err"]),
                         fmt(r["rel_delta_err"]), fmt_t(r["time_s"])] for r in th_h]), ""]
    h_dec = 0.02
    th_decay = table_threshold_decay(THRESHOLD_CASES, decays, h_dec, repeats, ref)
    parts += [f"### Numerical threshold vs truncation criterion decay (h = {h_dec}, "
              "Richardson on)", "",
              "The semi-infinite domain is cut where the decaying far field has fallen by "
              "exp(-decay) from the turning point (inclined and chute are finite: not "
              "affected).", "",
              md_table(["config", "size", "decay", "domain end [d]", "abs err", "rel err",
                        "time [s]"],
                       [[r["config"], f"{r['size']:g}", f"{r['decay']:g}",
                         f"{r['domain_end']:.1f}", fmt(r["abs_err"]), fmt(r["rel_delta_err"]),
                         fmt_t(r["time_s"])] for r in th_decay]), ""]
    dps_rows = table_dps(dps_cases, dps_list, repeats)
    parts += ["### mpmath precision of the planar (12) and annular (16) conditions", "",
              "Root of the condition at working precision dps (Illinois iterations on mpf "
              "values, bracketed by the shooting root) vs the dps = 60 root; 'library' is "
              "`thresholds.threshold` (shooting + mpmath polish). time = one root; "
              "eval = one condition evaluation.", "",
              md_table(["config", "size", "dps", "abs err vs dps 60", "evaluations",
                        "time [s]", "eval [s]"],
                       [[r["config"], f"{r['size']:g}", r["dps"], fmt(r["abs_err"]),
                         fmt(r["evals"], "d"), fmt_t(r["time_s"]),
                         fmt_t(r.get("eval_time_s"))] for r in dps_rows]), ""]

    mu_c = {k: thresholds.threshold(*k) for k in FLOW_CASES}
    cell_c = {k: cell_threshold(cell_problem(*k)) for k in FLOW_CASES}
    fl_h, fl_rich = table_flow_h(FLOW_CASES, spacings, repeats, mu_c)
    fine = sorted(spacings)[:2]
    parts += ["### Steady solver vs grid spacing (tol = 1e-10)", "",
              "Paper cells (planar: H = 60 d; annular: R_o = 2R; chute: full width). "
              "mu_c is the analytic threshold (" + ", ".join(
                  f"{c} {s:g}: {mu_c[(c, s)]:.8f}, cell (h = 0.02) {cell_c[(c, s)]:.8f}"
                  for c, s in FLOW_CASES) + "); the near-threshold point is mu_c + "
              f"{FLOW_MU_OFFSET}. Reference: Richardson extrapolation (order 2) of the two "
              f"finest grids ({fine[1]}, {fine[0]}), so the finest rows measure only the "
              "distance to that extrapolation. order = observed order from the previous row.",
              "",
              md_table(["config", "size", "mu_wall", "grid_spacing", "nodes", "v_tilde",
                        "rel err", "order", "Newton its", "time [s]"],
                       [[r["config"], f"{r['size']:g}", f"{r['mu_wall']:.4f}",
                         r["grid_spacing"], r["nodes"],
                         fmt(r["v_tilde"], ".10e") if r["flowing"] else "no flow",
                         fmt(r["rel_err"]), fmt(r["order"], ".2f"), r["iterations"],
                         fmt_t(r["time_s"])] for r in fl_h]), "",
              "Richardson extrapolation of a pair of coarser grids, v = v2 + (v2 - v1) / "
              "((h1/h2)^2 - 1), against the same reference (time = both solves):", "",
              md_table(["config", "size", "mu_wall", "grids", "v_tilde", "rel err",
                        "time [s]"],
                       [[r["config"], f"{r['size']:g}", f"{r['mu_wall']:.4f}",
                         r["grid_spacing"], fmt(r["v_tilde"], ".10e"), fmt(r["rel_err"]),
                         fmt_t(r["time_s"])] for r in fl_rich]), ""]
    fc_rows = table_flow_curve_time(FLOW_CASES, curve_spacings, repeats, mu_c)
    parts += ["### Cost of a 30-point flow curve vs grid spacing", "",
              "mu_wall = linspace(mu_c - 0.005, 0.5, 30), `steady.flow_curve` (warm starts).",
              "",
              md_table(["config", "size", "grid_spacing", "flowing points", "median [s]",
                        "min [s]", "max [s]"],
                       [[r["config"], f"{r['size']:g}", r["grid_spacing"], r["flowing"],
                         fmt_t(r["time_s"]), fmt_t(r["min_s"]), fmt_t(r["max_s"])]
                        for r in fc_rows]), ""]
    gs_tol = steady.GRID_SPACING
    fl_tol = table_flow_tol(FLOW_CASES, tols, gs_tol, repeats, mu_c)
    parts += [f"### Steady solver vs tol (grid_spacing = {gs_tol})", "",
              "Error against the same grid solved with tol = 1e-13 (isolates the solver "
              "error from the discretisation error).", "",
              md_table(["config", "size", "mu_wall", "tol", "rel err", "backward error",
                        "Newton its", "time [s]"],
                       [[r["config"], f"{r['size']:g}", f"{r['mu_wall']:.4f}",
                         f"{r['tol']:.0e}", fmt(r["rel_err"]), fmt(r["residual"]),
                         r["iterations"], fmt_t(r["time_s"])] for r in fl_tol]), ""]
    parts += ["### Recommended settings derived from these tables", "",
              "Cheapest setting in the tables above whose largest error over all configurations "
              "measured meets the tier's target (time = the slowest configuration at that "
              "setting).", "",
              recommendations(th_h, th_decay, dps_rows, fl_h + fl_rich, fl_tol), "",
              f"Total run time of this script: {time.perf_counter() - t_start:.1f} s; load average "
              f"at the end {'/'.join(f'{x:.2f}' for x in os.getloadavg())}.", ""]
    text = "\n".join(parts)
    print(text)
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(text, encoding="utf-8")
    if args.dir:
        args.dir.mkdir(parents=True, exist_ok=True)
        for name, rows in [("threshold_h", th_h), ("threshold_decay", th_decay),
                           ("mpmath_dps", dps_rows), ("flow_grid", fl_h + fl_rich),
                           ("flow_curve_time", fc_rows), ("flow_tol", fl_tol)]:
            write_csv(args.dir / f"{name}.csv", rows)
        plots(args.dir, th_h, fl_h)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
