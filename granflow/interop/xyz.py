"""Snapshots as extended XYZ (``*.xyz``), which OVITO and ASE read.

One frame::

    <N>
    Lattice="Lx 0 0 0 Ly 0 0 0 1" Origin="xlo ylo -0.5" Properties=species:S:1:pos:R:3:velo:R:3:radius:R:1:id:I:1:mass:R:1[:omegaz:R:1] Time=<t> Step=<step> pbc="T F T"
    <species> x y 0 vx vy 0 r id m [omega]
    ...

frames follow each other in one file.  ``species`` is ``free`` for free grains and the wall's
name (``bottom``, ``top``, ``inner``, ``outer``) or ``wall<k>`` for kind k; the cell is the
engine's box, one diameter thick, periodic along z (2D) and along the scene's periodic axes.
"""

from __future__ import annotations

import numpy as np

from granflow.interop.state import GrainState


def _g(x) -> str:
    return f"{float(x):.17g}"


def species_names(kind, wall_names=()) -> list[str]:
    """Species of each grain: ``free``, else the name of wall kind - 1 or ``wall<kind>``."""
    names = ["free"] + [str(n) for n in wall_names]
    return [names[k] if k < len(names) else f"wall{k}" for k in np.asarray(kind, dtype=int)]


def write_xyz_frame(fh, state: GrainState, step: int = 0, wall_names=()) -> None:
    """Append one frame of ``state`` to the text stream ``fh``."""
    (xlo, xhi), (ylo, yhi) = state.box
    props = "species:S:1:pos:R:3:velo:R:3:radius:R:1:id:I:1:mass:R:1"
    if state.omega is not None:
        props += ":omegaz:R:1"
    pbc = " ".join("T" if p else "F" for p in state.periodic) + " T"
    st = state.step if state.step is not None else int(step)
    fh.write(f"{state.n}\nLattice=\"{_g(xhi - xlo)} 0 0 0 {_g(yhi - ylo)} 0 0 0 1\" "
             f"Origin=\"{_g(xlo)} {_g(ylo)} -0.5\" Properties={props} Time={_g(state.time)} "
             f"Step={st} pbc=\"{pbc}\"\n")
    sp = species_names(state.kind, wall_names)
    m = np.pi * state.radius**2
    for i in range(state.n):
        row = (f"{sp[i]} {_g(state.x[i, 0])} {_g(state.x[i, 1])} 0 {_g(state.v[i, 0])} "
               f"{_g(state.v[i, 1])} 0 {_g(state.radius[i])} {i + 1} {_g(m[i])}")
        if state.omega is not None:
            row += f" {_g(state.omega[i])}"
        fh.write(row + "\n")
