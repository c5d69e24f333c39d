"""Glued-grain walls: every wall law as a small Taichi function.

A wall grain's position is computed from its reference position x0 and the wall's state, never
integrated, so a wall does not drift:
* fixed / translate:  x = x0 + disp          (disp integrates the prescribed velocity + servo)
* rotate:             x = c + R(phi)(x0 - c) + disp, velocity V + Omega z x (x - c), spin Omega
* radial servo ring:  x = x0 + dR e_r(x0),   velocity (dR/dt) e_r

The laws that move a wall, given the force its grains felt in the last force evaluation
(summed by the engine in a fixed order, so they are deterministic):
* :func:`servo_speed` -- pressure control (section 2.2), along the wall normal or radially;
* :func:`load_acceleration` -- stress control: the wall as a rigid body pushed by an applied
  force (torque) against the grains'.
The engine's time loops (:mod:`granflow.dem.engine`, :mod:`granflow.dem.parallel`) apply them
once per step to each wall that declares them (``Effects``).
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


@ti.func
def servo_speed(fn, p_wall, length, g_sum, g_p, w_old):
    """The wall speed of the pressure servo (section 2.2): g_p w = F_n - P_wall L, where F_n
    is the grains' normal force on the wall (along its inward normal), solved semi-implicitly
    in the wall contacts' dashpots.

    F_n itself depends on the wall speed through those dashpots, F_n(w) ~ F_n(w_old) - G
    (w - w_old) with G (``g_sum``) the sum of their coefficients.  The explicit update
    w = (F_n(w_old) - P L) / g_p therefore feeds back with gain G / g_p and chatters (the
    speed flips sign every step) once G > g_p, i.e. below g_p ~ 1 sqrt(m k_n) per unit wall
    length -- the paper's g_p = 100 at L ~ 100.  Solving the linear part exactly,
    w = (F_n - P L + G w_old) / (g_p + G), keeps the law and its fixed points and removes the
    loop (tests/test_hard_cases.py)."""
    return (fn - p_wall * length + g_sum * w_old) / (g_p + g_sum)


@ti.func
def load_acceleration(load, grain_force, inertia):
    """Acceleration of a stress-controlled wall (translating: force; rotating: torque) under
    the applied ``load`` and the grains' ``grain_force`` along the drive, of inertia
    ``inertia`` (mass or moment of inertia).  The engine advances the wall by leapfrog with
    the grains' force of the last evaluation -- the velocity at the half step, the same
    scheme as the grains' kick-drift-kick."""
    return (load + grain_force) / inertia
