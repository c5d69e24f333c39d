"""Time to a threshold: the fixed protocol against the adaptive one, side by side in one call.

Runs one experiment profile twice in this process's machine, one after the other, into
OUT/fixed and OUT/adaptive: once as the profile says (fixed windows, every listed point),
once with ``run.adaptive`` (steady phase until stationary, averaging to ``--target`` on
mu_wall, or on E_kin's relative error for the chute) and, boundary-driven, ``sweep.adaptive``
(walk down the speeds, stop at a resolved plateau) or, gravity-driven, ``run.warm_start``
(targets from the most fluid down, each warm arrest run again from the flowing start, stop
at the first confirmed arrest, bisect from the nearest flowing target; a target near its
threshold runs the fixed protocol's time at the target).  Prints per size both thresholds with
their errors and whether they agree within the combined error bars, the wall time of each
run (the whole ``granflow run``: packings cached first, so neither pays for them) and their
ratio, and writes OUT/comparison.json.

    python tools/adaptive_vs_fixed.py experiments/planar_gravity.toml --profile quick \\
        --target 0.01 --out runs/adaptive-pg-quick

``--concurrent`` starts both at once (with a cached packing), for sweeps too long to run one
after the other; each has its ``--workers`` of the machine's cores.  ``--cold`` (chute,
inclined plane) leaves the warm starts out: every target starts from the paper's flowing
start as in the fixed run, and only the point's own stopping rules differ.
"""

from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
import time
from pathlib import Path


def _start(spec, profile, out, sets, workers):
    cmd = [sys.executable, "-m", "granflow.cli", "run", str(spec), "--profile", profile,
           "--out", str(out), "--workers", str(workers), "--quiet"]
    for s in sets:
        cmd += ["--set", s]
    with open(Path(out).with_suffix(".stderr"), "w") as err:    # (the child keeps its copy)
        p = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=err)
    return cmd, p, time.perf_counter()


def _wait(started, out):
    cmd, p, t0 = started
    p.wait()
    wall = time.perf_counter() - t0
    if p.returncode != 0:
        tail = Path(out).with_suffix(".stderr").read_text()[-3000:]
        raise SystemExit(f"{' '.join(cmd)} failed:\n{tail}")
    return wall, json.loads((Path(out) / "results.json").read_text())


def _run(spec, profile, out, sets, workers):
    return _wait(_start(spec, profile, out, sets, workers), out)


def _threshold(t):
    if t.get("mu_wall_lower") is not None or t.get("mu_wall_upper") is not None:
        return t.get("mu_wall"), t.get("mu_wall_err"), (t.get("mu_wall_lower"),
                                                        t.get("mu_wall_upper"))
    return t.get("mu_wall"), t.get("mu_wall_err"), None


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("spec")
    ap.add_argument("--profile", default="quick")
    ap.add_argument("--target", type=float, default=0.01,
                    help="run.target_error and sweep.target_error of the adaptive run")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", required=True)
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="applied to both runs")
    ap.add_argument("--concurrent", action="store_true",
                    help="run the two at the same time (each with --workers), for sweeps too "
                         "long to run one after the other; the packings must be cached")
    ap.add_argument("--cold", action="store_true",
                    help="chute, inclined plane: no run.warm_start in the adaptive run (each "
                         "target from the flowing start; the listed targets all run)")
    a = ap.parse_args(argv)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    from granflow.spec import load_spec

    from granflow.scenes import configuration

    cfg = load_spec(a.spec, profile=a.profile).experiment.config
    adaptive = ["run.adaptive=true", f"run.target_error={a.target}"]
    if configuration(cfg).thresholds == "bounds":
        # chute, inclined plane: targets from the most fluid down, each from its neighbour's
        # state, stopping at the first arrest; bisection from the nearest flowing target
        if not a.cold:
            adaptive += ["run.warm_start=true"]
    else:
        adaptive += ["sweep.adaptive=true", f"sweep.target_error={a.target}"]
    # the fixed run goes first and prepares the packings; the adaptive run reuses them from
    # the cache, so it does not pay for them (run the pair twice to see the fixed run without)
    if a.concurrent:
        # side by side on the machine's cores: each run has one worker's share of it
        sf = _start(a.spec, a.profile, out / "fixed", a.set, a.workers)
        sa = _start(a.spec, a.profile, out / "adaptive", a.set + adaptive, a.workers)
        wa, ra = _wait(sa, out / "adaptive")
        wf, rf = _wait(sf, out / "fixed")
    else:
        wf, rf = _run(a.spec, a.profile, out / "fixed", a.set, a.workers)
        wa, ra = _run(a.spec, a.profile, out / "adaptive", a.set + adaptive, a.workers)
    rows = []
    for tf, ta in zip(rf.get("thresholds", []), ra.get("thresholds", [])):
        mf, ef, bf = _threshold(tf)
        ma, ea, ba = _threshold(ta)
        agree = None
        if mf is not None and ma is not None and ef and ea:
            agree = abs(mf - ma) <= math.hypot(ef, ea) * 2.0
        rows.append({"size": tf["size"], "fixed": mf, "fixed_err": ef, "fixed_bounds": bf,
                     "adaptive": ma, "adaptive_err": ea, "adaptive_bounds": ba,
                     "agree_2sigma": agree, "adaptive_stopped": ta.get("sweep_stopped")})
    res = {"spec": a.spec, "profile": a.profile, "target": a.target, "config": cfg,
           "fixed": {"wall_s": wf, "cost": rf.get("cost")},
           "adaptive": {"wall_s": wa, "cost": ra.get("cost"), "sets": adaptive},
           "speed_up": wf / wa, "thresholds": rows}
    (out / "comparison.json").write_text(json.dumps(res, indent=1))
    for r in rows:
        print(f"size {r['size']:g}: fixed {r['fixed']} +- {r['fixed_err']} {r['fixed_bounds'] or ''}"
              f" | adaptive {r['adaptive']} +- {r['adaptive_err']} {r['adaptive_bounds'] or ''}"
              f" | agree (2 sigma): {r['agree_2sigma']}")
    print(f"wall time: fixed {wf:.0f} s, adaptive {wa:.0f} s, ratio {wf / wa:.2f}; grain-steps "
          f"{(rf.get('cost') or {}).get('grain_steps', float('nan')):.3g} vs "
          f"{(ra.get('cost') or {}).get('grain_steps', float('nan')):.3g}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
