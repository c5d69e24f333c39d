"""Where a step of the parallel time loop spends its time, kernel by kernel.

    python tools/profile_loop.py --grains 16000 [--threads 2] [--arch cuda] [--repeats 100]

Builds the ``granflow bench`` scene (planar shear, N free grains) with the parallel loop,
runs 300 steps, then times each kernel of a step on its own (``ti.sync()`` around a batch of
calls; microseconds per call, median of 5 batches): the drift (with the previous step's second half-kick), the forces kernel,
the forces alone, the status read, and the neighbour-list build (which runs every ~40-80
steps).  The figures of docs/performance.md, "The parallel time loop", come from it.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--grains", type=int, default=16000)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--arch", default="cpu", choices=("cpu", "cuda", "vulkan"))
    ap.add_argument("--repeats", type=int, default=100, help="calls per timed batch")
    ap.add_argument("--max-pairs-per-grain", type=float, default=12,
                    help="engine option (a row holds twice that)")
    ap.add_argument("--no-compact", action="store_true",
                    help="one-pass force loop with the branch (the GPU's) on the CPU too")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)

    import taichi as ti

    from granflow.units import damping_ratio
    from granflow.dem.parallel import ParallelLoop
    from granflow.bench import shear_engine
    from granflow.scenes import planar_packing

    if a.no_compact:
        # (before the engine exists: the choice is compiled into its kernels)
        alloc = ParallelLoop._alloc_contacts

        def alloc_no_compact(self):
            alloc(self)
            self._compact = False

        ParallelLoop._alloc_contacts = alloc_no_compact

    pk = planar_packing(a.grains, 0)
    eng = shear_engine(pk, pk.shear_velocity(0.02), dt_over_tauc=0.05, arch=a.arch,
                       threads=a.threads, loop="parallel",
                       max_pairs_per_grain=a.max_pairs_per_grain)
    eng.run(300)
    loop = eng.time_loop            # the parallel loop's kernels, timed one by one
    kn, kt, cd, mu = eng.material.kn, eng.material.kt, damping_ratio(eng.material.e), \
        eng.material.mu_surf

    def timed(f, n):
        out = []
        for _ in range(5):
            ti.sync()
            t0 = time.perf_counter()
            for _ in range(n):
                f()
            ti.sync()
            out.append((time.perf_counter() - t0) / n * 1e6)
        return statistics.median(out)

    n = a.repeats
    res = {"grains": pk.n_free, "threads": eng.threads, "arch": a.arch,
           "row_capacity": loop.M, "compact": loop._compact,
           "row_entries_per_grain": float(loop.cnt.to_numpy().mean()),
           "longest_row": int(loop.cnt.to_numpy().max()),
           "contacts_per_grain": eng.n_contacts() / pk.n_free}
    res["drift_us"] = timed(loop._p_drift, n)
    loop.pending[None] = 0   # (the drifts above may have asked for a rebuild)
    res["finish_us"] = timed(lambda: loop._p_finish(eng.step, kn, kt, cd, mu), n)
    res["forces_us"] = timed(lambda: loop._forces_kernel(kn, kt, cd, mu), n)
    res["status_us"] = timed(loop._p_status, n)
    res["build_us"] = timed(lambda: loop._p_build(eng.step, kn, cd), max(1, n // 5))
    print(json.dumps(res) if a.json else "\n".join(f"{k:24s} {v:.4g}" if isinstance(v, float)
                                                     else f"{k:24s} {v}" for k, v in res.items()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
