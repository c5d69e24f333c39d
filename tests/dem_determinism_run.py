"""Run a small frictional DEM scene with a given CPU thread count and print a hash of the state.

Used by tests/test_dem_engine.py and tests/test_dem_parallel.py (Taichi fixes the thread count
once per process, so the 1-thread and 2-thread runs are separate processes):
python dem_determinism_run.py THREADS [serial|parallel]
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from dem_helpers import random_gas, rough_row, state_hash  # noqa: E402
from granflow.dem import Effects, Engine, Material, Wall, WallMode  # noqa: E402


def main(threads: int, loop: str = "serial") -> None:
    out = []
    # 1. a dense frictional periodic gas: many contacts, rebuilds, sliding
    rng = np.random.default_rng(11)
    L, n = 9.0, 40
    x, r = random_gas(n, L, rng)
    mat = Material(kn=1e4, e=0.1, mu_surf=0.4)
    eng = Engine(Effects(friction=True, periodic=(True, True)), mat, n, dt=0.05 * mat.tau_c(),
                 bounds=((0, L), (0, L)), threads=threads, loop=loop)
    eng.set_state(x, r, np.zeros(n, int), v=rng.normal(0, 2.0, (n, 2)),
                  omega=rng.normal(0, 2.0, n))
    eng.run(3000)
    out.append(state_hash(eng))
    # 2. grains squeezed by a servo lid that also shears them, under gravity, rough floor
    Lx = 6.0
    floor, rf = rough_row(0, Lx, 0.0)
    lid, rl = rough_row(0, Lx, 7.0)
    gx, gy = np.meshgrid(np.arange(6) + 0.5, 1.3 + 1.2 * np.arange(4))
    xf = np.stack([gx.ravel(), gy.ravel()], 1)
    rfree = 0.5 * (1 + 0.2 * rng.uniform(-1, 1, len(xf)))
    xx = np.vstack([xf, floor, lid])
    rr = np.concatenate([rfree, rf, rl])
    kind = np.concatenate([np.zeros(len(xf), int), np.ones(len(floor), int),
                           np.full(len(lid), 2)])
    eff = Effects(friction=True, gravity=True, periodic=(True, False),
                  walls=(Wall("floor"), Wall("lid", mode=WallMode.TRANSLATE, servo="translate",
                                             servo_dir=(0.0, 1.0))))
    eng = Engine(eff, mat, len(xx), dt=0.05 * mat.tau_c(), bounds=((0, Lx), (-1, 10)),
                 threads=threads, loop=loop)
    eng.set_state(xx, rr, kind)
    eng.set_gravity((0.0, -0.2))
    eng.set_servo(1, 1.0, Lx, float(np.sqrt(np.pi / 4 * mat.kn)))
    eng.set_wall_velocity(1, (0.5, 0.0))
    eng.run(6000)
    out.append(state_hash(eng))
    sums = eng.wall_sums()
    out.append(np.asarray(sums["normal"]).tobytes().hex())
    if loop == "parallel":
        # 3. loops long enough to be split between threads (Taichi's CPU backend runs a loop
        # of a few hundred iterations on one thread): ~2000 colliding frictional grains
        nx, ny = 48, 44
        gx, gy = np.meshgrid(np.arange(nx) * 1.02, np.arange(ny) * 1.02 * np.sqrt(0.75))
        gx = gx + 0.51 * (np.arange(ny)[:, None] % 2)
        xb = np.stack([gx.ravel(), gy.ravel()], 1) + 0.3
        nb = len(xb)
        rb = rng.uniform(0.45, 0.5, nb)
        box = ((0, nx * 1.02), (0, ny * 1.02 * np.sqrt(0.75)))
        eng = Engine(Effects(friction=True, periodic=(True, True)), mat, nb,
                     dt=0.05 * mat.tau_c(), bounds=box, threads=threads, loop=loop)
        eng.set_state(xb, rb, np.zeros(nb, int), v=rng.normal(0, 1.0, (nb, 2)),
                      omega=rng.normal(0, 1.0, nb))
        eng.run(600)
        out.append(state_hash(eng))
    print(" ".join(out))


if __name__ == "__main__":
    main(int(sys.argv[1]), *sys.argv[2:3])
