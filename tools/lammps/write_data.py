"""Write granflow's benchmark scene as a LAMMPS data file + the matching -var settings.

    python tools/lammps/write_data.py --grains 4000 --out /tmp/shear.data [--inertial 0.02]

prints the ``-var NAME VALUE`` arguments for ``tools/lammps/in.shear`` on one line.  The scene
is exactly the one ``granflow bench`` runs (:func:`granflow.scenes.planar_packing`, same seed,
same initial linear velocity profile, same v_wall, dt, k_n, k_t, e, mu_surf, g_p, P_wall).

Atom types: 1 free grains, 2 bottom wall, 3 top wall.  Diameters go in the data file; masses
are set in the deck with ``set ... density/disc`` (2D area density; read_data alone would use
the 3D volume, 4/3 pi r^3).

Damping: granflow gives each pair g_n = c sqrt(m_eff k_n) with c from e (so every pair has
restitution e); LAMMPS's gran/hooke/history uses m_eff gamma_n with one gamma_n per unit mass.
They agree for the paper's mean pair (m_eff = m/2, m = pi/4): gamma_n = g_n(paper) / (m/2)
= c sqrt(k_n / (m/2)).  Pairs of other masses differ by sqrt(m/2 / m_eff) in damping (a few
per cent in restitution); this does not change the cost.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import numpy as np


def lammps_vars(pk, inertial: float, dt_over_tauc: float) -> dict:
    from granflow import units
    from granflow.dem.contacts import damping_ratio

    mat = pk.material()
    m = units.GRAIN_MASS
    return {
        "kn": mat.kn,
        "kt": mat.kt,
        "gamman": damping_ratio(mat.e) * math.sqrt(mat.kn / (m / 2.0)),
        "mu": mat.mu_surf,
        "dt": dt_over_tauc * mat.tau_c(),
        "vwall": pk.shear_velocity(inertial),
        "P": pk.params.p_wall,
        "L": pk.L,
        "gp": units.g_p(mat.kn),
        "skin": 0.2,
    }


def write_data(pk, path, v_wall: float, linear_profile: bool = True) -> None:
    """Write ``pk`` (a granflow Packing) as a LAMMPS ``atom_style sphere`` data file."""
    (xlo, xhi), (ylo, yhi) = pk.bounds()
    v = np.array(pk.v, dtype=float)
    free = pk.kind == 0
    if linear_profile and v_wall:
        v[free, 0] += v_wall * np.clip(pk.x[free, 1] / pk.H, 0.0, 1.0)
    v[~free] = 0.0
    om = np.where(free, pk.omega, 0.0)
    n = pk.n_total
    lines = [f"granflow planar shear packing N={pk.n_free} seed={pk.params.seed} "
             f"(tools/lammps/write_data.py)", "",
             f"{n} atoms", "3 atom types", "",
             f"{xlo:.17g} {xhi:.17g} xlo xhi", f"{ylo:.17g} {yhi:.17g} ylo yhi",
             "-0.5 0.5 zlo zhi", "", "Atoms # sphere", ""]
    # density column is a placeholder: the deck sets masses with density/disc
    for i in range(n):
        lines.append(f"{i + 1} {int(pk.kind[i]) + 1} {2.0 * pk.radius[i]:.17g} 1 "
                     f"{pk.x[i, 0]:.17g} {pk.x[i, 1]:.17g} 0")
    lines += ["", "Velocities", ""]
    for i in range(n):
        lines.append(f"{i + 1} {v[i, 0]:.17g} {v[i, 1]:.17g} 0 0 0 {om[i]:.17g}")
    Path(path).write_text("\n".join(lines) + "\n")


def write_state(path, x, radius, kind, v, omega, bounds, title: str = "granflow state") -> None:
    """Write an arbitrary granflow state (positions, radii, kinds 0/1/2, velocities, spins)
    as a LAMMPS ``atom_style sphere`` data file, atom type = kind + 1, with the ``bounds``
    ((xlo, xhi), (ylo, yhi)) of the engine.  Velocities and spins are written as given
    (wall grains should carry their prescribed ones, normally zero).  Added for
    tools/lammps/in.chute (tools/lammps_crosscheck.py); :func:`write_data` is unchanged.
    """
    x = np.asarray(x, dtype=float)
    radius = np.asarray(radius, dtype=float)
    kind = np.asarray(kind, dtype=int)
    v = np.asarray(v, dtype=float)
    om = np.asarray(omega, dtype=float)
    (xlo, xhi), (ylo, yhi) = bounds
    n = len(radius)
    ntypes = max(3, int(kind.max()) + 1)
    lines = [f"{title} (tools/lammps/write_data.py write_state)", "",
             f"{n} atoms", f"{ntypes} atom types", "",
             f"{xlo:.17g} {xhi:.17g} xlo xhi", f"{ylo:.17g} {yhi:.17g} ylo yhi",
             "-0.5 0.5 zlo zhi", "", "Atoms # sphere", ""]
    for i in range(n):
        lines.append(f"{i + 1} {int(kind[i]) + 1} {2.0 * radius[i]:.17g} 1 "
                     f"{x[i, 0]:.17g} {x[i, 1]:.17g} 0")
    lines += ["", "Velocities", ""]
    for i in range(n):
        lines.append(f"{i + 1} {v[i, 0]:.17g} {v[i, 1]:.17g} 0 0 0 {om[i]:.17g}")
    Path(path).write_text("\n".join(lines) + "\n")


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
