"""What the preparations of the packings under a servo wall share (the channel's,
granflow/scenes/channel/packing.py; the annulus', granflow/scenes/annular/packing.py; the
settling under gravity, granflow/scenes/planar_gravity/packing.py): the engine's threads, the
chunks of steps between checks, the light servo damping of the fast stages.  Their caches
hash this module's source with their own.
"""

from __future__ import annotations


def preparation_threads() -> int:
    """The threads of a packing's preparation engine.  A preparation is deterministic whatever
    the caller's settings (CPU, float64); the thread count does not change the trajectory
    (the serial loop), so keep the current one if Taichi is already on CPU / float64."""
    from granflow.dem import backend

    cur = backend.current()
    return cur[2] if cur is not None and cur[:2] == ("cpu", "float64") else 1


def preparation_steps(dt: float, max_time: float) -> tuple[int, int, int]:
    """(steps per time unit, steps of a chunk between checks: 2 time units, most steps of a
    stage: ``max_time`` time units) of a preparation at time step ``dt``."""
    per_unit = max(1, int(round(1.0 / dt)))
    return per_unit, 2 * per_unit, int(max_time * per_unit)


def light_servo_damping(g_p: float, dt: float, k_n: float, L: float) -> float:
    """The servo damping of a preparation's fast stages: g_p / 8 of the paper's ``g_p``, or
    2 dt k_n L (the explicit servo's stability on a wall of length L) if more, at most g_p."""
    return min(g_p, max(g_p / 8.0, 2.0 * dt * k_n * L))
