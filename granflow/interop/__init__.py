"""Interop: granflow states and parameters in the formats of other tools.

* :mod:`granflow.interop.lammps` -- a LAMMPS data file and the input deck that continues the
  state with ``pair_style gran/hooke/history`` (the paper's engine) and granflow's parameters;
* :mod:`granflow.interop.dump` -- LAMMPS text dump, :mod:`granflow.interop.xyz` -- extended
  XYZ: snapshots for OVITO;
* :mod:`granflow.interop.state` -- the state and parameters being exported, from a live
  engine or scene; :mod:`granflow.interop.export` -- from a run-store point, written
  atomically (``granflow export``, ``granflow.api.export_point``).
"""

from granflow.interop.export import ExportError, export_engine, export_point
from granflow.interop.state import (DemParams, GrainState, WallMotion, params_from_engine,
                                    params_from_scene, state_from_engine)

__all__ = ["DemParams", "ExportError", "GrainState", "WallMotion", "export_engine",
           "export_point", "params_from_engine", "params_from_scene", "state_from_engine"]
