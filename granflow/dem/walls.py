"""Glued-grain walls: kinematics of each motion mode as small Taichi functions.

A wall grain's position is computed from its reference position x0 and the wall's state, never
integrated, so a wall does not drift:
* fixed / translate:  x = x0 + disp          (disp integrates the prescribed velocity + servo)
* rotate:             x = c + R(phi)(x0 - c) + disp, velocity V + Omega z x (x - c), spin Omega
* radial servo ring:  x = x0 + dR e_r(x0),   velocity (dR/dt) e_r
The servo law itself (section 2.2) is in :meth:`granflow.dem.engine.Engine` (it needs the
wall's summed force, which the engine accumulates serially, so it is deterministic).
"""


import taichi as ti

from granflow.dem.effects import WallMode

MODE_CODE = {WallMode.FIXED: 0, WallMode.TRANSLATE: 1, WallMode.ROTATE: 2}
SERVO_CODE = {"none": 0, "translate": 1, "radial": 2}


@ti.func
def rot(v, phi):
    c = ti.cos(phi)
    s = ti.sin(phi)
    return ti.Vector([c * v[0] - s * v[1], s * v[0] + c * v[1]])


@ti.func
def rotating_grain(x0, centre, phi, omega):
    """Offset from the centre and velocity of a grain of a ring rotating by phi at omega."""
    rel = rot(x0 - centre, phi)
    return rel, omega * ti.Vector([-rel[1], rel[0]])


@ti.func
def radial_unit(x0, centre):
    return (x0 - centre).normalized()
