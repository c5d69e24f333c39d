"""The DEM engine on another backend (CUDA), checked against the CPU in the same run.

For a session that is lent a GPU (issue 3: "run the same benchmark and the physics tests with
--arch cuda once and record the result"), one short script for the device tool (the whole
call, with the Taichi wheel and the parallel-loop tests on CUDA, is tools/device_run.sh):

    python tools/device_check.py --arch cuda --json $OUT/device_check.json

On a GPU the engine runs its parallel time loop (``loop = "auto"``, granflow/dem/parallel.py);
the CPU reference runs the serial loop, and the CPU also benchmarks the parallel loop on all
its cores (``--cpu-threads``), the figure for one large system on a many-core node.

Per backend (``cpu`` always, then ``--arch``): the measured restitution of head-on binary
collisions for e = 0.1, 0.5, 0.9 (within 1 % of e, as tests/test_dem_contacts.py asks), the
largest relative energy drift of an elastic frictionless gas over many collisions, a short
planar-shear trajectory compared with the CPU one (same steps; float64 on both), and
``granflow bench`` throughput at the given grain counts.  Each backend runs in its own
process (Taichi fixes the architecture per process).
"""

from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def restitution(arch: str, e: float) -> float:
    import numpy as np

    from granflow.dem import Effects, Engine, Material

    mat = Material(kn=1e4, e=e, mu_surf=0.0)
    # dt = 0.002 tau_c: the restitution error is O(dt) (tests/test_dem_contacts.py)
    eng = Engine(Effects(friction=False), mat, 2, dt=0.002 * mat.tau_c(),
                 bounds=((-10, 10), (-10, 10)), arch=arch)
    eng.set_state(np.array([[-0.6, 0.0], [0.6, 0.0]]), np.full(2, 0.5), np.zeros(2, int),
                  v=np.array([[1.0, 0.0], [-1.0, 0.0]]))
    eng.run(int(3 * 0.2 / eng.dt_value) + 2000)
    v = eng.s.v.to_numpy()
    return float((v[1, 0] - v[0, 0]) / 2.0)


def energy_drift(arch: str) -> float:
    import numpy as np

    from granflow.dem import Effects, Engine, Material

    rng = np.random.default_rng(1)
    g = np.arange(8) * 2.5 + 1.25
    x = np.stack(np.meshgrid(g, g), -1).reshape(-1, 2)
    v = rng.normal(0, 1, x.shape)
    mat = Material(kn=1e4, e=1.0, mu_surf=0.0)
    eng = Engine(Effects(friction=False, periodic=(True, True)), mat, len(x),
                 dt=0.01 * mat.tau_c(), bounds=((0, 20), (0, 20)), arch=arch)
    r = np.full(len(x), 0.5)
    eng.set_state(x, r, np.zeros(len(x), int), v=v)

    def total():
        # kinetic + the springs' elastic energy 0.5 k_n delta^2 of the touching pairs
        p = eng.contacts()["pairs"]
        xs = eng.s.x.to_numpy()
        d = xs[p[:, 1]] - xs[p[:, 0]]
        d -= 20.0 * np.round(d / 20.0)
        delta = np.clip(1.0 - np.hypot(d[:, 0], d[:, 1]), 0.0, None)
        return float(eng.kinetic_energy().sum() + 0.5 * mat.kn * np.sum(delta**2))

    e0 = total()
    worst = 0.0
    for _ in range(20):
        eng.run(2000)
        worst = max(worst, abs(total() / e0 - 1.0))
    return worst


def shear_trajectory(arch: str, steps: int = 4000) -> list:
    from granflow.bench import shear_engine
    from granflow.scenes import planar_packing

    pk = planar_packing(1000, 0)
    eng = shear_engine(pk, pk.shear_velocity(0.05), dt_over_tauc=0.05, arch=arch)
    eng.run(steps)
    return eng.state()["x"][: pk.n_free].tolist()


def tile_for(n: int) -> int:
    """Large benchmarks tile a 16000-grain packing (cheap to prepare, cached)."""
    return n // 16000 if n > 16000 and n % 16000 == 0 else 1


def one_backend(arch: str, grains: list[int], threads: int = 1) -> dict:
    from granflow.bench import run_bench

    out = {"arch": arch, "threads": threads,
           "restitution": {str(e): restitution(arch, e) for e in (0.1, 0.5, 0.9)},
           "energy_drift": energy_drift(arch), "shear_x": shear_trajectory(arch), "bench": []}
    loops = ("serial", "parallel") if arch == "cpu" else ("parallel",)
    for loop in loops:
        if loop == "parallel" and arch == "cpu" and threads == 1:
            continue
        for n in grains:
            b = run_bench(n, 1000, arch=arch, repeats=3, warmup=500, tile=tile_for(n),
                          loop=loop, threads=threads if loop == "parallel" else 1)
            out["bench"].append({k: b[k] for k in ("grains", "steps", "seconds", "loop",
                                                     "threads", "grain_steps_per_s",
                                                     "compile_seconds") if k in b})
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--arch", default="cuda", choices=("cpu", "cuda", "vulkan"))
    ap.add_argument("--grains", type=int, nargs="+", default=[4000, 16000])
    ap.add_argument("--json", default=None)
    ap.add_argument("--cpu-threads", type=int, default=0,
                    help="threads of the CPU's parallel-loop benchmark (default: all cores; "
                         "1 skips it)")
    ap.add_argument("--worker", default=None, help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.worker:
        sys.path.insert(0, str(ROOT))
        json.dump(one_backend(a.worker, a.grains, a.cpu_threads or 1), sys.stdout)
        return 0
    res = {}
    import os

    cpu_threads = a.cpu_threads or os.cpu_count() or 1
    for arch in dict.fromkeys(("cpu", a.arch)):
        p = subprocess.run([sys.executable, __file__, "--worker", arch, "--grains",
                            *map(str, a.grains), "--cpu-threads", str(cpu_threads)],
                           capture_output=True, text=True)
        if p.returncode != 0:
            res[arch] = {"error": p.stderr[-3000:]}
            continue
        res[arch] = json.loads(p.stdout.strip().splitlines()[-1])
    import numpy as np

    ref = res.get("cpu", {})
    for arch, r in res.items():
        if "error" in r:
            print(f"{arch}: FAILED\n{r['error']}")
            continue
        rest = ", ".join(f"e={e}: {v:.4f} ({abs(v / float(e) - 1):.2%})"
                         for e, v in r["restitution"].items())
        dx = float(np.max(np.abs(np.array(r["shear_x"]) - np.array(ref["shear_x"]))))
        print(f"{arch}: restitution {rest}; elastic energy drift {r['energy_drift']:.2e}; "
              f"shear trajectory vs cpu after 4000 steps: max |dx| = {dx:.3g} d")
        for b in r["bench"]:
            print(f"  bench N = {b['grains']}, {b.get('loop', '?')} loop, "
                  f"{b.get('threads', 1)} thread(s): {b['grain_steps_per_s']:.3g} grain-steps/s "
                  f"(compile {b.get('compile_seconds', math.nan):.1f} s)")
        r["shear_max_dx_vs_cpu"] = dx
        r.pop("shear_x")
    if a.json:
        Path(a.json).write_text(json.dumps(res, indent=1))
    return 0 if all("error" not in r for r in res.values()) else 1


if __name__ == "__main__":
    sys.exit(main())
