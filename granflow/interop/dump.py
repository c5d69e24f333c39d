"""Snapshots as a LAMMPS text dump (``*.lammpstrj``), which OVITO and VMD read.

One frame::

    ITEM: TIME
    <t>
    ITEM: TIMESTEP
    <step>
    ITEM: NUMBER OF ATOMS
    <N>
    ITEM: BOX BOUNDS pp ff pp
    xlo xhi
    ylo yhi
    -0.5 0.5
    ITEM: ATOMS id type x y z radius mass vx vy vz [omegaz] [c_sxx c_sxy c_syy]
    ...

frames simply follow each other in one file.  Ids 1..N in granflow's order, type = kind + 1
(1 free grains, 2.. the walls), z = 0 (2D, the box is one diameter thick), mass rho_s pi r^2
(wall grains: their own area, though granflow treats them as infinitely heavy); the spin
column only where the state has spins, the per-grain Appendix A stress where the snapshots
stored it (``output.snapshot_stresses``).
"""

from __future__ import annotations

import numpy as np

from granflow.interop.state import GrainState


def _g(x) -> str:
    return f"{float(x):.17g}"


def write_dump_frame(fh, state: GrainState, step: int = 0) -> None:
    """Append one frame of ``state`` to the text stream ``fh`` (``step``: its TIMESTEP when
    the state carries none)."""
    (xlo, xhi), (ylo, yhi) = state.box
    flags = " ".join("pp" if p else "ff" for p in state.periodic) + " pp"
    cols = ["id", "type", "x", "y", "z", "radius", "mass", "vx", "vy", "vz"]
    per = [np.arange(1, state.n + 1), state.kind + 1, state.x[:, 0], state.x[:, 1],
           np.zeros(state.n), state.radius, np.pi * state.radius**2, state.v[:, 0],
           state.v[:, 1], np.zeros(state.n)]
    if state.omega is not None:
        cols.append("omegaz")
        per.append(state.omega)
    s = state.extra.get("stress")
    if s is not None:
        s = np.asarray(s, dtype=float).reshape(state.n, 2, 2)
        cols += ["c_sxx", "c_sxy", "c_syy"]
        per += [s[:, 0, 0], s[:, 0, 1], s[:, 1, 1]]
    fh.write(f"ITEM: TIME\n{_g(state.time)}\nITEM: TIMESTEP\n"
             f"{state.step if state.step is not None else int(step)}\n"
             f"ITEM: NUMBER OF ATOMS\n{state.n}\nITEM: BOX BOUNDS {flags}\n"
             f"{_g(xlo)} {_g(xhi)}\n{_g(ylo)} {_g(yhi)}\n-0.5 0.5\n"
             f"ITEM: ATOMS {' '.join(cols)}\n")
    for i in range(state.n):
        fh.write(f"{int(per[0][i])} {int(per[1][i])} "
                 + " ".join(_g(c[i]) for c in per[2:]) + "\n")
