"""Measure how each wall construction grips: one boundary-driven point per construction.

For each wall (``row``, ``layer:T`` with T the frozen layer's thickness in d) this runs one
point of a spec (by default planar shear with gravity, ell/d = 11.75, in the paper's
60 d x 60 d cell) and prints, per wall: mu_wall with its block error, the first layer's speed
over the wall's (1 = no slip), the fixed wall's first layer (0 = no slip), the fraction of the
row-to-row distance that the wall layers take, the flowing gap, and the wall time.  One
process per construction, ``--workers`` at a time.

    python tools/wall_study.py --walls row layer:1.0 layer:1.5 layer:2.0 \
        --set geometry.length_over_d=60 --set geometry.height_over_d=60 \
        --v-tilde 1e-2 --steady 100 --average 100 --json runs/walls.json

``--spec``/``--profile`` pick another experiment (the annulus ignores ``--walls``: its walls
are the paper's 2 d rings, and its slip is that of the inner ring).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _value(text: str):
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        return text


def _one(job: dict) -> dict:
    import os

    os.environ.setdefault("GRANFLOW_THREADS", "1")
    import granflow.api as gf

    over = dict(job["overrides"])
    wall = job["wall"]
    if wall != "ring":
        kind, _, thick = wall.partition(":")
        over["geometry.wall"] = kind
        if thick:
            over["geometry.wall_layer_over_d"] = float(thick)
    spec = gf.load(job["spec"], profile=job["profile"], overrides=over)
    t0 = time.perf_counter()
    pt = gf.run_point(spec, size=job["size"], value=job["value"])
    r = pt.result
    w = r.get("walls", {})
    return {"wall": wall, "config": r["config"], "size": r["size"], "value": r["value"],
            "v_tilde": r.get("v_tilde"), "mu_wall": r["mu_wall"], "mu_wall_err": r["mu_wall_err"],
            "P_meas": r["P_meas"], "steady": r["steady"], "n_grains": r["n_grains"],
            "n_total": r["n_total"], "walls": w, "seconds": time.perf_counter() - t0,
            "overrides": over}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--spec", default=str(ROOT / "experiments" / "planar_gravity.toml"))
    ap.add_argument("--profile", default="quick")
    ap.add_argument("--walls", nargs="+", default=["row", "layer:1.5"])
    ap.add_argument("--size", type=float, default=None, help="the size (default: the first)")
    ap.add_argument("--v-tilde", type=float, default=1e-2)
    ap.add_argument("--steady", type=float, default=100.0, help="wall travel before averaging, d")
    ap.add_argument("--average", type=float, default=100.0, help="wall travel averaged, d")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--json", default=None, help="write the rows here")
    a = ap.parse_args(argv)

    over = {"run.steady_displacement_over_d": a.steady, "run.average_displacement_over_d": a.average}
    for item in a.set:
        k, _, v = item.partition("=")
        over[k.strip()] = _value(v.strip())
    if a.size is not None:
        over["geometry.sizes"] = [a.size]
    over["sweep.v_tilde"] = [a.v_tilde]
    jobs = [{"spec": a.spec, "profile": a.profile, "overrides": over, "wall": w, "size": 0,
             "value": a.v_tilde} for w in a.walls]
    rows = []
    with ProcessPoolExecutor(max_workers=max(1, a.workers)) as ex:
        for r in ex.map(_one, jobs):
            rows.append(r)
            w = r["walls"]
            first = w.get("v_first_top_over_v_wall", w.get("v_first_over_v_wall", math.nan))
            fixed = w.get("v_first_bottom_over_v_wall", math.nan)
            print(f"{r['wall']:>10s}  mu_wall {r['mu_wall']:.4f} +- {r['mu_wall_err']:.4f}  "
                  f"first layer {first:.3f} v_wall (fixed wall {fixed:.3f})  "
                  f"walls {100 * w.get('wall_fraction', math.nan):.1f} % of the gap, "
                  f"flowing gap {w.get('flow_gap', math.nan):.2f} d, "
                  f"N = {r['n_grains']} + {r['n_total'] - r['n_grains']} wall grains, "
                  f"steady {r['steady']}, {r['seconds']:.0f} s", flush=True)
    if a.json:
        Path(a.json).parent.mkdir(parents=True, exist_ok=True)
        Path(a.json).write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
