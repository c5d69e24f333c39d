"""What warm-start continuation saves, and whether it changes the answer.

Runs the DEM sweep of a spec twice -- cold (every point from the prepared packing) and warm
(``run.warm_start = true``: per size one chain from the most fluid value down, each point from
its neighbour's final state with ``run.warm_steady_fraction`` of the steady phase) -- and
prints, per point, mu_wall of both with error bars, their difference in sigmas, the steps and
wall seconds of both, and the MSER steady-state start (how long the transient lasted).

    python tools/warm_start_saving.py experiments/planar_gravity.toml --profile quick \\
        [--fraction 0.25] [--workers 2] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import tempfile
import time
from pathlib import Path


def run(spec_path: str, profile: str | None, overrides: dict, out: Path, workers: int):
    from granflow.runner.dem_job import run_dem
    from granflow.spec import load_spec

    spec = load_spec(spec_path, profile=profile, overrides=overrides)
    ref = {"path": str(Path(spec_path).resolve()), "profile": profile, "overrides": overrides}
    t0 = time.perf_counter()
    _, results = run_dem(spec, ref, out, workers=workers, say=lambda m: None)
    return {(r["index"], r["value"]): r for r in results}, time.perf_counter() - t0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("spec")
    ap.add_argument("--profile", default=None)
    ap.add_argument("--fraction", type=float, default=0.25, help="run.warm_steady_fraction")
    ap.add_argument("--workers", type=int, default=0, help="0 = one per core")
    ap.add_argument("--json", default=None, help="also write the table here")
    a = ap.parse_args(argv)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        cold, t_cold = run(a.spec, a.profile, {"run.warm_start": False}, Path(tmp) / "cold",
                           a.workers)
        warm, t_warm = run(a.spec, a.profile, {"run.warm_start": True,
                                               "run.warm_steady_fraction": a.fraction},
                           Path(tmp) / "warm", a.workers)
    print(f"{'size':>6} {'value':>8} {'cold mu_wall':>16} {'warm mu_wall':>16} {'diff/sig':>8} "
          f"{'steps c/w':>15} {'s c/w':>11} {'MSER start c/w':>15} warm?")
    for key in sorted(cold, key=lambda k: (k[0], -k[1])):
        c, w = cold[key], warm[key]
        sig = math.hypot(c["mu_wall_err"], w["mu_wall_err"])
        d = (w["mu_wall"] - c["mu_wall"]) / sig if sig > 0 else math.inf
        rows.append({"size": c["size"], "value": key[1], "cold": c["mu_wall"],
                     "cold_err": c["mu_wall_err"], "warm": w["mu_wall"], "warm_err": w["mu_wall_err"],
                     "diff_sigma": d, "steps_cold": c["steps"], "steps_warm": w["steps"],
                     "seconds_cold": c["seconds"], "seconds_warm": w["seconds"],
                     "steady_start_cold": c["steady_start_t"],
                     "steady_start_warm": w["steady_start_t"], "warm_started": w["warm_start"]})
        print(f"{c['size']:>6g} {key[1]:>8.4g} {c['mu_wall']:>9.4f}+-{c['mu_wall_err']:.4f} "
              f"{w['mu_wall']:>9.4f}+-{w['mu_wall_err']:.4f} {d:>8.2f} "
              f"{c['steps']:>7d}/{w['steps']:<7d} {c['seconds']:>5.0f}/{w['seconds']:<5.0f} "
              f"{c['steady_start_t']:>7.0f}/{w['steady_start_t']:<7.0f} {w['warm_start']}")
    sc = sum(r["steps_cold"] for r in rows)
    sw = sum(r["steps_warm"] for r in rows)
    print(f"total steps cold/warm = {sc}/{sw} = {sc / sw:.2f}x; wall time cold {t_cold:.0f} s, "
          f"warm {t_warm:.0f} s; max |diff| = {max(abs(r['diff_sigma']) for r in rows):.2f} sigma")
    if a.json:
        Path(a.json).write_text(json.dumps({"rows": rows, "wall_cold": t_cold,
                                            "wall_warm": t_warm}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
