"""What a scene calls for, as data: the engine compiles exactly these effects.

An :class:`Effects` record is hashable; the engine turns it into ``ti.static`` branches, so an
effect that is absent is not in the compiled kernel at all (and, for friction, its tangential
history is not even allocated).
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field, replace


class WallMode(enum.Enum):
    FIXED = "fixed"            # glued grains at rest
    TRANSLATE = "translate"    # prescribed velocity (vx, vy)
    ROTATE = "rotate"          # prescribed angular velocity about a centre (grains co-rotate)


@dataclass(frozen=True)
class Wall:
    """A rigid group of glued grains.

    ``mode`` sets the prescribed motion; ``servo`` adds pressure control:
    ``"none"``, ``"translate"`` (along the unit vector ``servo_dir``, outward from the grains)
    or ``"radial"`` (a ring about ``centre``: its radius follows the servo).  The servo law
    (section 2.2; the wall gives way, dH/dt > 0, when the grains push harder than P_wall):
        dH/dt = (F_n / L - P_wall) L / g_p,
    with F_n the force of the grains on the wall along the outward normal and L the wall's
    length (the periodic length, or 2 pi R_o for a ring).

    ``drive`` says what sets the prescribed motion of a translating or rotating wall:
    ``"kinematic"`` (the velocity or angular velocity given by the scene) or ``"load"``
    (stress control: the wall is a rigid body of inertia M driven by an applied force along
    ``drive_dir``, or an applied torque about ``centre``, against the grains' force on it,
    M dV/dt = F_applied + F_grains . drive_dir, I dOmega/dt = T_applied + T_grains).
    """

    name: str
    mode: WallMode = WallMode.FIXED
    servo: str = "none"
    servo_dir: tuple[float, float] = (0.0, 1.0)
    centre: tuple[float, float] = (0.0, 0.0)
    drive: str = "kinematic"
    drive_dir: tuple[float, float] = (1.0, 0.0)

    def __post_init__(self):
        if self.servo not in ("none", "translate", "radial"):
            raise ValueError(f"wall {self.name!r}: servo must be none, translate or radial")
        if self.servo == "radial" and self.mode == WallMode.TRANSLATE:
            raise ValueError(f"wall {self.name!r}: a radial servo ring cannot also translate")
        if self.drive not in ("kinematic", "load"):
            raise ValueError(f"wall {self.name!r}: drive must be kinematic or load")
        if self.drive == "load" and self.mode == WallMode.FIXED:
            raise ValueError(f"wall {self.name!r}: a load-driven wall must translate or rotate")


@dataclass(frozen=True)
class Effects:
    """The effects of a scene.  ``periodic`` = (x, y); ``walls`` in the order of their grains'
    kinds 1..n (kind w + 1 is wall ``walls[w]``).  Walls are addressed by name
    (:meth:`wall_index`)."""

    friction: bool = True
    gravity: bool = False
    periodic: tuple[bool, bool] = (False, False)
    walls: tuple[Wall, ...] = field(default_factory=tuple)

    @property
    def n_walls(self) -> int:
        return len(self.walls)

    @property
    def wall_names(self) -> tuple[str, ...]:
        return tuple(w.name for w in self.walls)

    def wall_index(self, wall) -> int:
        """The index of a wall given by name (or already by index)."""
        if isinstance(wall, str):
            for k, w in enumerate(self.walls):
                if w.name == wall:
                    return k
            raise KeyError(f"no wall {wall!r}; the walls are {', '.join(self.wall_names) or '(none)'}")
        k = int(wall)
        if not 0 <= k < len(self.walls):
            raise IndexError(f"wall index {k} out of range ({len(self.walls)} walls)")
        return k

    @property
    def any_servo(self) -> bool:
        return any(w.servo != "none" for w in self.walls)


def with_load_drive(effects: Effects, wall, drive_dir=(1.0, 0.0)) -> Effects:
    """The same effects with wall ``wall`` (a name) stress-controlled (``drive = "load"``)."""
    walls = list(effects.walls)
    k = effects.wall_index(wall)
    walls[k] = replace(walls[k], drive="load", drive_dir=tuple(map(float, drive_dir)))
    return replace(effects, walls=tuple(walls))
