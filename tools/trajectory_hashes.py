"""Trajectory hashes of scene points, for checking that a change to the engine keeps every
trajectory bitwise: run it in the tree before and the tree after and compare the lines.

    cd TREE && python tools/trajectory_hashes.py [case ...]

Each case builds a small point through the scene table (its prepared packing, its engine, its
drive), hashes every array of ``Engine.state()`` and hashes again after 1, 500 and 3000 more
steps; a line is the case, its time loop, the list rebuilds and the four hashes.
"""

import hashlib
import os
import sys

sys.path.insert(0, os.getcwd())     # (the tree this is run in, not an installed granflow)

import numpy as np  # noqa: E402

import granflow.api as gf  # noqa: E402
from granflow.scenes import build_scene  # noqa: E402

def state_hash(eng) -> str:
    """Of every array of the engine's checkpoint state, names included (any last bit counts)."""
    st = eng.state()
    m = hashlib.sha256()
    for k in sorted(st):
        m.update(k.encode())
        m.update(np.ascontiguousarray(st[k]).tobytes())
    return m.hexdigest()[:16]


SMALL_CELL = {"geometry.sizes": [11.75], "geometry.length_over_d": 12.0,
              "geometry.height_over_d": 12.0, "run.dt_over_tau_c": 0.1}
#: name: (spec, overrides of its quick profile, sweep value)
CASES = {
    "planar_gravity": ("experiments/planar_gravity.toml", SMALL_CELL, 0.01),
    "planar_gravity_parallel": ("experiments/planar_gravity.toml",
                                {**SMALL_CELL, "run.loop": "parallel"}, 0.01),
    "chute": ("experiments/chute.toml", {"geometry.sizes": [10.0],
                                         "geometry.length_over_d": 40.0}, 0.5),
    "annular": ("experiments/annular.toml", {"geometry.sizes": [6.0],
                                             "geometry.outer_radius_over_R": [2.0],
                                             "stress.mu_applied": []}, 0.01),
}


def main(names) -> int:
    for name in names or list(CASES):
        path, over, value = CASES[name]
        scene = build_scene(gf.load(path, profile="quick", overrides=over), 0)
        eng = scene.engine(value)
        out = [state_hash(eng)]
        for n in (1, 500, 3000):
            eng.run(n)
            out.append(state_hash(eng))
        print(name, eng.loop, eng.n_rebuilds, " ".join(out), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
