"""The DEM engine (section 2.1): Taichi kernels for 2D frictional disks, composed per scene.

* :mod:`~granflow.dem.effects`  -- what a scene calls for (friction, gravity, periodic axes,
  named walls), as hashable data compiled into the kernels
* :mod:`~granflow.dem.material` -- the contact parameters; :mod:`~granflow.dem.errors` --
  what stops a run; :mod:`~granflow.dem.drive` -- a scene's drive and the walls' read-out, as
  records
* :mod:`~granflow.dem.contacts` -- the Hookean spring-dashpot law with Coulomb-capped history
* :mod:`~granflow.dem.walls`    -- glued-grain walls: fixed, translating, rotating, servo, load
* :mod:`~granflow.dem.engine`   -- the state (fields, host API, checkpoints, read-out), pooled
  by shape, holding a time loop:
* :mod:`~granflow.dem.serial`   -- the serial time loop (the CPU design), and
  :mod:`~granflow.dem.parallel` -- the parallel one (the GPU design), side by side on
  :mod:`~granflow.dem.loop`, the kinematics they share (the walls' motion among them)
* :mod:`~granflow.dem.limits`   -- what a scene's numbers allow (dt, servo, precision)
* :mod:`~granflow.dem.backend`  -- one ``ti.init`` per process (arch, precision, threads)

The records (effects, material, drive, errors) import no Taichi; the engine does, and it is
loaded on first use (:func:`__getattr__`): importing Taichi takes about a second and prints
its banner on stdout, which the spec, the NGF model and ``granflow check`` -- all of which
read the scene table, whose scenes name effects and materials -- must not pay.
"""

from granflow.dem.drive import Drive, Load, Servo, WallDrive, WallState, wall_sum
from granflow.dem.effects import Effects, Wall, WallMode
from granflow.dem.errors import EngineError
from granflow.dem.material import Material

__all__ = ["Drive", "Effects", "Engine", "EngineError", "Load", "Material", "Servo", "Wall",
           "WallDrive", "WallMode", "WallState", "acquire_engine", "new_engine", "wall_sum"]


def _engine_class():
    """The Engine class (late: it imports Taichi, see the module docstring)."""
    from granflow.dem.engine import Engine

    return Engine


def new_engine(effects: Effects, material: Material, n_grains: int, **kw):
    """A new engine (:class:`granflow.dem.engine.Engine`; keywords as there)."""
    return _engine_class()(effects, material, n_grains, **kw)


def acquire_engine(effects: Effects, material: Material, n_grains: int, **kw):
    """An engine of this shape from the pool, or a new one (:meth:`Engine.acquire`)."""
    return _engine_class().acquire(effects, material, n_grains, **kw)


def __getattr__(name):
    if name == "Engine":
        return _engine_class()
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
