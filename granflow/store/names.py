"""What the arrays of a run store are: ``long_name`` and ``units`` attributes, by name.

granflow's units are the paper's reduced ones (docs/spec.md, granflow/units.py): lengths in
the grain diameter d, densities in rho_s and stresses (2D: force per length) in P_wall, so
d = rho_s = P_wall = 1.  A time is then in d sqrt(rho_s/P_wall) and a speed in
sqrt(P_wall/rho_s); the paper's time unit sqrt(m/P_wall), m = rho_s pi d^2 / 4, is
sqrt(pi)/2 = 0.886 of it.  The DEM step is set in tau_c (``run.dt_over_tau_c``), but
every stored time is in d sqrt(rho_s/P_wall).  ``units`` "1" means dimensionless (a ratio, a
count, a flag, a category); "unknown" an array granflow's runner does not write (a test's,
a script's), whose meaning the store cannot know.

The store itself knows nothing physical but these names (the attributes its writers,
:mod:`granflow.store.series` and its siblings, give an array) and the name of the profile
coordinate (z across a channel, r in the annulus: the writer names it).
"""

from __future__ import annotations

from typing import Any

__all__ = ["TIME", "SPEED", "array_attrs"]

LENGTH = "d"
TIME = "d sqrt(rho_s/P_wall)"
SPEED = "sqrt(P_wall/rho_s)"
STRESS = "P_wall"
ENERGY = "P_wall d^2"
FORCE = "P_wall d"
ONE = "1"

_COMPONENT = {"x": "x", "y": "y", "r": "radial", "t": "tangential"}

#: exact names -> (long_name, units)
_NAMES: dict[str, tuple[str, str]] = {
    # time series of a point (granflow.runner.dem_point.SERIES, granflow.runner.ramp.SERIES)
    "t": ("time", TIME),
    "step": ("DEM time step number", ONE),
    "mu_wall": ("wall stress ratio tau_wall / P_meas", ONE),
    "mu_applied": ("applied wall stress ratio", ONE),
    "tau_wall": ("shear traction on the moving wall", STRESS),
    "P_meas": ("measured normal pressure on the moving wall", STRESS),
    "P_bottom": ("normal pressure on the fixed wall", STRESS),
    "ekin": ("kinetic energy per free grain", ENERGY),
    "gap": ("wall gap (top wall height, outer radius, or the inclined layer's surface)", LENGTH),
    "travel": ("distance travelled by the moving wall", LENGTH),
    # contacts (granflow.store.contacts)
    "i": ("index of the first grain of the contact", ONE),
    "j": ("index of the second grain of the contact", ONE),
    "f_n": ("normal contact force on i from j (> 0 repulsive)", FORCE),
    "f_t": ("tangential contact force on i from j", FORCE),
    # snapshots
    "x": ("grain centre position", LENGTH),
    "v": ("grain velocity", SPEED),
    "omega": ("grain angular velocity", "sqrt(P_wall/rho_s)/d"),
    "stress": ("per-grain contact stress (Appendix A)", STRESS),
    "contacts_end": ("number of stored contact rows after this frame", ONE),
    "radius": ("grain radius", LENGTH),
    "kind": ("grain kind (0 free, 1 bottom or inner wall, 2 top or outer wall)", ONE),
    "frame": ("snapshot frame", ONE),
    # fields (profiles of granflow.measure.sampler) and the cell
    "z": ("height of the averaging line", LENGTH),
    "r": ("radius of the averaging circle", LENGTH),
    "line": ("position of the averaging line or circle", LENGTH),
    "phi": ("packing fraction", ONE),
    "zeta": ("mean grain offset from the averaging line <zeta>", LENGTH),
    "zeta2": ("mean squared grain offset from the averaging line <zeta^2>", "d^2"),
    "Z": ("contacts per grain", ONE),
    "Z_slide": ("sliding contacts per grain", ONE),
    "box": ("cell bounds (axis x, y; bound low, high)", LENGTH),
    "periodic": ("periodic axes (1 periodic)", ONE),
}


def _pattern(name: str) -> tuple[str, str] | None:
    """Component names: v_x, s_xy, vv_rt, zeta_v_t."""
    head, _, comp = name.rpartition("_")
    if head == "v" and comp in _COMPONENT:
        return f"{_COMPONENT[comp]} velocity", SPEED
    if head == "s" and len(comp) == 2 and all(c in _COMPONENT for c in comp):
        return f"stress component sigma_{comp}", STRESS
    if head == "vv" and len(comp) == 2 and all(c in _COMPONENT for c in comp):
        return f"velocity second moment <v_{comp[0]} v_{comp[1]}>", "P_wall/rho_s"
    if head == "zeta_v" and comp in _COMPONENT:
        return f"offset-velocity moment <zeta v_{comp}>", f"d {SPEED}"
    return None


def _describe(name: str) -> tuple[str, str] | None:
    if name in _NAMES:
        return _NAMES[name]
    if name.endswith("_err"):
        base = _describe(name[: -len("_err")])
        if base is not None:
            return f"standard error (blocks) of the {base[0]}", base[1]
    return _pattern(name)


def array_attrs(name: str, where: str = "") -> dict[str, Any]:
    """``{"long_name", "units"}`` for the array ``name``; ``where`` ("checkpoint") prefixes
    the long name of an array that is not data (a checkpoint's engine state)."""
    leaf = name.rsplit("--", 1)[-1]                 # checkpoint keys: engine--x
    known = _describe(leaf)
    long_name, units = known if known is not None else (name, "unknown")
    if where == "checkpoint":
        long_name = f"checkpointed state {name}" + (f" ({long_name})" if known else "")
    return {"long_name": long_name, "units": units}


