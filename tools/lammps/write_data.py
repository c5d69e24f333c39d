"""Write granflow's benchmark scene as a LAMMPS data file + the matching -var settings.

    python tools/lammps/write_data.py --grains 4000 --out /tmp/shear.data [--inertial 0.02]

prints the ``-var NAME VALUE`` arguments for ``tools/lammps/in.shear`` on one line.  The scene
is exactly the one ``granflow bench`` runs (:func:`granflow.scenes.planar_packing`, same seed,
same initial linear velocity profile, same v_wall, dt, k_n, k_t, e, mu_surf, g_p, P_wall).

The data file and the damping gamma_n come from :mod:`granflow.interop.lammps` (atom types
1 free grains, 2 bottom wall, 3 top wall; the deck also sets the masses with ``set ...
density/disc``, to the same values).  gamma_n is that of the paper's mean pair (m_eff = m/2);
pairs of reduced mass m_eff are damped sqrt(m_eff / (m/2)) times granflow's, which does not
change the cost.
"""

from __future__ import annotations

import argparse
import sys

import numpy as np


def lammps_vars(pk, inertial: float, dt_over_tauc: float) -> dict:
    from granflow import units
    from granflow.interop.lammps import pair_coefficients

    mat = pk.material()
    return {
        "kn": mat.kn,
        "kt": mat.kt,
        "gamman": pair_coefficients(mat.kn, mat.kt, mat.e, mat.mu_surf)["gamma_n"],
        "mu": mat.mu_surf,
        "dt": dt_over_tauc * mat.tau_c(),
        "vwall": pk.shear_velocity(inertial),
        "P": pk.params.p_wall,
        "L": pk.L,
        "gp": units.g_p(mat.kn),
        "skin": 0.2,
    }


def write_data(pk, path, v_wall: float, linear_profile: bool = True) -> None:
    """Write ``pk`` (a granflow Packing) as a LAMMPS ``atom_style sphere`` data file, the free
    grains given the linear shear profile up to ``v_wall``, the wall grains at rest."""
    free = pk.kind == 0
    v = np.where(free[:, None], np.array(pk.v, dtype=float), 0.0)
    if linear_profile and v_wall:
        v[free, 0] += v_wall * np.clip(pk.x[free, 1] / pk.H, 0.0, 1.0)
    write_state(path, pk.x, pk.radius, pk.kind, v, np.where(free, pk.omega, 0.0), pk.bounds(),
                f"granflow planar shear packing N={pk.n_free} seed={pk.params.seed}")


def write_state(path, x, radius, kind, v, omega, bounds, title: str = "granflow state") -> None:
    """Write a granflow state (positions, radii, kinds 0/1/2, velocities, spins, as given) as
    a LAMMPS ``atom_style sphere`` data file (:func:`granflow.interop.lammps.write_data`:
    type = kind + 1, masses rho_s pi r^2)."""
    from granflow.interop.lammps import write_data as _write
    from granflow.interop.state import GrainState

    st = GrainState(x=x, v=v, radius=radius, kind=kind, box=bounds, periodic=(True, False),
                    omega=omega, title=title)
    with open(path, "w") as fh:
        _write(fh, st)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--grains", type=int, required=True)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--inertial", type=float, default=0.02)
    ap.add_argument("--dt", type=float, default=0.05, help="time step in tau_c")
    ap.add_argument("--out", required=True)
    a = ap.parse_args(argv)
    from granflow.scenes import planar_packing

    pk = planar_packing(a.grains, a.seed, progress=lambda s: print(s, file=sys.stderr))
    var = lammps_vars(pk, a.inertial, a.dt)
    write_data(pk, a.out, var["vwall"])
    print(" ".join(f"-var {k} {v:.17g}" for k, v in var.items()) + f" -var data {a.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
