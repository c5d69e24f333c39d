"""One point per variant of a spec: each suspect of a DEM-NGF difference varied on its own.

A variant is a name and spec overrides; the reference is the spec (profile) as it is.  One
process per variant, ``--workers`` at a time.  Prints per variant mu_wall with its block
error, the difference from the reference in combined error bars, the first layer's speed at
the driving wall over the wall's (docs/walls.md), the NGF mu_wall of the same cell at the same
speed (like for like), and the wall time; writes the rows as JSON.

    python tools/suspects.py --spec experiments/annular.toml --profile paper1 --v-tilde 3e-3 \\
        --variant "reference" \\
        --variant "run length x4: run.steady_displacement_over_d=96 run.average_displacement_over_d=96" \\
        --variant "dt 0.02 tau_c: run.dt_over_tau_c=0.02" \\
        --json runs/suspects/annulus-R11.json
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path


def _value(text: str):
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        return text


def parse_variant(text: str) -> tuple[str, dict]:
    name, _, sets = text.partition(":")
    over = {}
    for item in sets.split():
        k, _, v = item.partition("=")
        over[k.strip()] = _value(v.strip())
    return name.strip(), over


def _one(job: dict) -> dict:
    os.environ.setdefault("GRANFLOW_THREADS", "1")
    import granflow.api as gf
    from granflow.analysis.ngf_cell import cell_predictions

    over = {**job["base"], **job["overrides"]}
    spec = gf.load(job["spec"], profile=job["profile"], overrides=over)
    t0 = time.perf_counter()
    pt = gf.run_point(spec, size=0, value=job["value"])
    r = dict(pt.result, id="p", index=0)
    cell = cell_predictions(spec, [r])
    ngf = cell.get("points", {}).get("p", {}) if cell else {}
    w = r.get("walls", {})
    return {"name": job["name"], "overrides": job["overrides"], "value": r["value"],
            "mu_wall": r["mu_wall"], "mu_wall_err": r["mu_wall_err"], "P_meas": r["P_meas"],
            "steady": r["steady"], "first_layer": w.get("v_first_top_over_v_wall",
                                                         w.get("v_first_over_v_wall")),
            "ngf_cell_mu_wall": ngf.get("ngf_cell_mu_wall"),
            "ngf_first_layer": ngf.get("ngf_cell_v_first_over_v_wall"),
            "ngf_measured_field": ngf.get("ngf_measured_field"),
            "steps": r["steps"], "seconds": time.perf_counter() - t0}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--spec", required=True)
    ap.add_argument("--profile", default=None)
    ap.add_argument("--v-tilde", type=float, required=True, help="the sweep value of the point")
    ap.add_argument("--size", type=float, default=None, help="the size (default: the first)")
    ap.add_argument("--variant", action="append", required=True,
                    metavar='"NAME: KEY=VALUE KEY=VALUE"')
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--json", default=None)
    a = ap.parse_args(argv)
    base = {}
    if a.size is not None:
        base["geometry.sizes"] = [a.size]
    jobs = []
    for text in a.variant:
        name, over = parse_variant(text)
        jobs.append({"spec": a.spec, "profile": a.profile, "base": base, "overrides": over,
                     "name": name, "value": a.v_tilde})
    rows = []
    with ProcessPoolExecutor(max_workers=max(1, a.workers)) as ex:
        for r in ex.map(_one, jobs):
            rows.append(r)
            ref = rows[0]
            d = r["mu_wall"] - ref["mu_wall"]
            n = abs(d) / math.hypot(r["mu_wall_err"], ref["mu_wall_err"]) if r is not ref else 0.0
            print(f"{r['name']:>28s}  mu_wall {r['mu_wall']:.4f} +- {r['mu_wall_err']:.4f}  "
                  f"vs first {d:+.4f} ({n:.1f} sigma)  NGF same cell {r['ngf_cell_mu_wall']}  "
                  f"first layer {r['first_layer']:.3f} (NGF {r['ngf_first_layer']})  "
                  f"steady {r['steady']}  {r['seconds']:.0f} s", flush=True)
            if a.json:
                Path(a.json).parent.mkdir(parents=True, exist_ok=True)
                Path(a.json).write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
