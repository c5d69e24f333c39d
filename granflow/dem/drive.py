"""What a scene asks of the walls and gravity, and what the walls are doing: plain records.

A scene never sets engine fields: it describes its drive as a :class:`Drive` -- per named wall
a prescribed velocity or angular velocity (:class:`WallDrive`), a servo target
(:class:`Servo`), an applied load (:class:`Load`), and the gravity vector -- and the engine
applies the whole record in one call (:meth:`granflow.dem.Engine.apply`).  Read-out goes the
other way: :meth:`granflow.dem.Engine.walls` returns one :class:`WallState` per named wall.
No Taichi here: the scenes, the spec and the interop formats use these records without
starting the engine's runtime.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Mapping


@dataclass(frozen=True)
class WallDrive:
    """The prescribed motion of one wall: ``velocity`` (a translating wall) or ``omega``
    (a rotating one); None leaves it as it is."""

    velocity: tuple[float, float] | None = None
    omega: float | None = None


@dataclass(frozen=True)
class Servo:
    """Pressure control of one wall (section 2.2): target pressure ``P``, wall length ``L``
    (the periodic length, or 2 pi R_o for a ring) and damping ``g_p``."""

    P: float
    L: float
    g_p: float


@dataclass(frozen=True)
class Load:
    """Stress control of one load-driven wall: the applied force along its drive direction
    (or torque about its centre) and its mass (or moment of inertia)."""

    value: float
    inertia: float


@dataclass(frozen=True)
class Drive:
    """Everything a scene sets on a running engine, by wall name.

    ``v_wall`` is not applied: it is the speed the configuration reports as its wall speed
    (the moving wall's, the annulus's ring at R; 0 for a gravity-driven cell).  ``gravity``
    None leaves the engine's gravity as it is (a scene without gravity compiled in)."""

    walls: Mapping[str, WallDrive] = field(default_factory=dict)
    servo: Mapping[str, Servo] = field(default_factory=dict)
    load: Mapping[str, Load] = field(default_factory=dict)
    gravity: tuple[float, float] | None = None
    v_wall: float = 0.0

    @property
    def gravity_vector(self) -> tuple[float, float]:
        return (0.0, 0.0) if self.gravity is None else tuple(map(float, self.gravity))


@dataclass(frozen=True)
class WallState:
    """One wall as the engine holds it now (read-out: copies, not views of the fields).

    ``displacement`` is the translation since the state was set (servo and prescribed
    motion), ``angle`` the rotation of a rotating wall, ``radius_change`` the servo's change
    of a ring's radius, ``servo_speed`` the servo's current speed; ``P``, ``L``, ``g_p`` its
    servo settings, ``load`` and ``inertia`` those of a load-driven wall; ``force`` and
    ``torque`` the grains' force on it (and torque about its centre) in the last force
    evaluation."""

    name: str
    velocity: tuple[float, float]
    omega: float
    displacement: tuple[float, float]
    angle: float
    radius_change: float
    servo_speed: float
    P: float
    L: float
    g_p: float
    load: float
    inertia: float
    force: tuple[float, float]
    torque: float


def wall_sum(sums: dict, key: str, name: str):
    """One wall's entry of :meth:`granflow.dem.Engine.wall_sums` output: ``key`` is
    ``"force"`` (a 2-vector), ``"torque"`` or ``"normal"`` (the servo's normal force)."""
    return sums[key][list(sums["names"]).index(name)]
