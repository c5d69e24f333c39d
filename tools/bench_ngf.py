#!/usr/bin/env python
"""Wall-clock benchmark of the NGF side: threshold roots, loci and steady flow curves.

Usage:
    python tools/bench_ngf.py [--repeats N] [--out FILE.md] [--no-sweep]

Everything runs in this one process with time.perf_counter; each entry is called
``--repeats`` times (>= 5 by default) and the median, min and max are reported (the first call
of an entry is included, so max shows any cold-start cost such as mpmath's caches).

Entries (default settings of the library unless stated):

* one analytic root at size 10 and 1e5 for each configuration;
* one numerical root (finite differences, h = 0.02 + Richardson) at a paper size;
* the float64 shooting root alone (the bracketing step of the planar / annular routes), for
  one size and for the 100-point loci;
* a 100-point locus, log-spaced sizes 1 .. 1e5, and separately 5 .. 200, per configuration;
* a 30-point flow curve per configuration on the paper cells (ell = 23.5, R = 26, W = 20),
  mu_wall from 0.005 below the cell's threshold to 0.5;
* (sweep) one analytic root at 13 sizes 1 .. 1e5 plus the mpmath / shooting switch-over sizes,
  to find the slowest single root at any size.

The goals of the NGF issue are checked against the medians: any root (any size up to 1e5)
in well under a second, a locus in under a second, a flow curve in a few seconds (taken
here as <= 3 s).
"""

from __future__ import annotations

import argparse
import datetime as _dt
import os
import platform
import statistics
import sys
import time
from pathlib import Path

import mpmath as mp
import numpy as np
import scipy

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from granflow.ngf import steady, thresholds  # noqa: E402
from granflow.ngf.fields import CONFIGS, cell_problem  # noqa: E402
from granflow.ngf.shooting import shooting_threshold  # noqa: E402

MU_S = thresholds.MU_S
PAPER_SIZE = {"inclined": 20.0, "planar_gravity": 23.5, "annular": 26.0, "chute": 20.0}
FLOW_CONFIGS = ("planar_gravity", "annular", "chute")

GOAL_ROOT_S = 1.0
GOAL_LOCUS_S = 1.0
GOAL_CURVE_S = 3.0


def timed(fn, repeats):
    times = []
    out = None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return out, statistics.median(times), min(times), max(times)


def fmt_t(t):
    return f"{t:.4f}" if t < 10 else f"{t:.2f}"


def md_table(headers, rows):
    lines = ["| " + " | ".join(headers) + " |", "|" + "---|" * len(headers)]
    lines += ["| " + " | ".join(str(c) for c in r) + " |" for r in rows]
    return "\n".join(lines)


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
            f"scipy {scipy.__version__}, mpmath {mp.__version__}")


def cell_threshold(problem, h=steady.GRID_SPACING):
    """mu_wall where the discrete lambda_cell of the cell crosses 0 (bisection, not timed)."""
    lo, hi = MU_S, 2.0
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if steady.lambda_cell(problem, mid, grid_spacing=h) > 0:
            hi = mid
        else:
            lo = mid
    return hi


def verdict(t, goal):
    return f"yes ({t / goal:.2f} of goal)" if t <= goal else f"NO ({t / goal:.2f}x goal)"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5, help="calls per entry (>= 5 advised)")
    ap.add_argument("--out", type=Path, help="also write the markdown to this file")
    ap.add_argument("--no-sweep", action="store_true", help="skip the single-root size sweep")
    args = ap.parse_args(argv)
    reps = max(1, args.repeats)
    t_start = time.perf_counter()
    rows = []

    def add(task, config, size, n, fn, goal=None, note=""):
        res, med, tmin, tmax = timed(fn, reps)
        rows.append([task, config, size, n, fmt_t(med), fmt_t(tmin), fmt_t(tmax),
                     verdict(med, goal) if goal else "-", note])
        return res, med

    worst_root = (0.0, "")
    for config in CONFIGS:
        for size in (10.0, 1e5):
            res, med = add("root (analytic)", config, f"{size:g}", 1,
                           lambda: thresholds.threshold_locus(config, [size]), GOAL_ROOT_S)
            rows[-1][-1] = f"route {res[0].route}"
            if med > worst_root[0]:
                worst_root = (med, f"{config} {size:g}")
    for config in CONFIGS:
        size = PAPER_SIZE[config]
        add("root (numerical, h=0.02, Richardson)", config, f"{size:g}", 1,
            lambda: thresholds.threshold(config, size, method="numerical"), GOAL_ROOT_S)
    for config in ("planar_gravity", "annular"):
        size = PAPER_SIZE[config]
        add("shooting root only (float64 bracket)", config, f"{size:g}", 1,
            lambda: shooting_threshold(config, [size]), None,
            "part of the analytic route's time")
    worst_locus = (0.0, "")
    for config in CONFIGS:
        for lo, hi in ((1.0, 1e5), (5.0, 200.0)):
            sizes = np.logspace(np.log10(lo), np.log10(hi), 100)
            res, med = add("locus (analytic)", config, f"{lo:g}..{hi:g}", 100,
                           lambda: thresholds.threshold_locus(config, sizes), GOAL_LOCUS_S)
            routes = {}
            for r in res:
                routes[r.route] = routes.get(r.route, 0) + 1
            rows[-1][-1] = ", ".join(f"{k} {v}" for k, v in routes.items())
            if med > worst_locus[0]:
                worst_locus = (med, f"{config} {lo:g}..{hi:g}")
    for config in ("planar_gravity", "annular"):
        for lo, hi in ((1.0, 1e5), (5.0, 200.0)):
            sizes = np.logspace(np.log10(lo), np.log10(hi), 100)
            add("locus, shooting step only", config, f"{lo:g}..{hi:g}", 100,
                lambda: shooting_threshold(config, sizes), None,
                "part of the locus time above (rest: mpmath polish)")
    worst_curve = (0.0, "")
    for config in FLOW_CONFIGS:
        size = PAPER_SIZE[config]
        prob = cell_problem(config, size)
        mc = cell_threshold(prob)
        mws = np.linspace(mc - 0.005, 0.5, 30)
        res, med = add("flow curve (grid 0.02, tol 1e-10)", config, f"{size:g}", 30,
                       lambda: steady.flow_curve(prob, mws), GOAL_CURVE_S)
        rows[-1][-1] = (f"mu_wall {mws[0]:.4f}..0.5, {sum(r.flowing for r in res)} flowing, "
                        f"{sum(r.iterations for r in res)} Newton its")
        if med > worst_curve[0]:
            worst_curve = (med, config)

    sweep_rows = []
    if not args.no_sweep:
        base = list(np.logspace(0, 5, 11))
        for config in CONFIGS:
            sizes = list(base)
            if config in thresholds.MPMATH_LIMIT:
                lim = thresholds.MPMATH_LIMIT[config]
                sizes += [lim, lim * 1.001]
            for size in sorted(sizes):
                res, med, tmin, tmax = timed(lambda: thresholds.threshold_locus(config, [size]),
                                             reps)
                sweep_rows.append([config, f"{size:.6g}", res[0].route, fmt_t(med),
                                   fmt_t(tmin), fmt_t(tmax)])
                if med > worst_root[0]:
                    worst_root = (med, f"{config} {size:.6g}")

    cmd = "python tools/bench_ngf.py " + " ".join(argv if argv is not None else sys.argv[1:])
    parts = [f"<!-- {cmd.strip()} -->",
             f"Machine/date: {machine_line()}; {reps} calls per entry (median, min, max in s).",
             "", md_table(["task", "config", "size(s)", "points", "median [s]", "min [s]",
                           "max [s]", "goal met (median)", "notes"], rows), ""]
    if sweep_rows:
        parts += ["Single analytic root across sizes (1 .. 1e5, 11 log-spaced, plus the "
                  "mpmath limit and just above it):", "",
                  md_table(["config", "size", "route", "median [s]", "min [s]", "max [s]"],
                           sweep_rows), ""]
    parts += ["Goals (medians):", "",
              f"* any root, any size up to 1e5, well under {GOAL_ROOT_S:g} s: slowest "
              f"{worst_root[0]:.3f} s ({worst_root[1]}) -> "
              f"{verdict(worst_root[0], GOAL_ROOT_S)}",
              f"* a 100-point locus under {GOAL_LOCUS_S:g} s: slowest {worst_locus[0]:.3f} s "
              f"({worst_locus[1]}) -> {verdict(worst_locus[0], GOAL_LOCUS_S)}",
              f"* a 30-point flow curve in a few seconds (<= {GOAL_CURVE_S:g} s): slowest "
              f"{worst_curve[0]:.3f} s ({worst_curve[1]}) -> "
              f"{verdict(worst_curve[0], GOAL_CURVE_S)}", "",
              f"Total run time of this script: {time.perf_counter() - t_start:.1f} s; load average "
              f"at the end {'/'.join(f'{x:.2f}' for x in os.getloadavg())}.", ""]
    text = "\n".join(parts)
    print(text)
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(text, encoding="utf-8")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
