"""The DEM engine (section 2.1): Taichi kernels for 2D frictional disks, composed per scene.

* :mod:`~granflow.dem.backend`  -- one ``ti.init`` per process (arch, precision, threads)
* :mod:`~granflow.dem.effects`  -- what a scene calls for (friction, gravity, periodic axes, walls)
* :mod:`~granflow.dem.contacts` -- the Hookean spring-dashpot law with Coulomb-capped history
* :mod:`~granflow.dem.walls`    -- glued-grain walls: fixed, translating, rotating, servo
* :mod:`~granflow.dem.engine`   -- state, neighbour lists and the time loop
"""

from granflow.dem.effects import Effects, Wall, WallMode
from granflow.dem.engine import Engine, EngineError, Material

__all__ = ["Effects", "Wall", "WallMode", "Engine", "EngineError", "Material"]
