"""Dimensionless groups of the paper (sections 1, 2.1 and 4).

Inside granflow lengths are in grain diameters d, densities in rho_s and stresses in P_wall
(d = rho_s = P_wall = 1), so the engine's times are in d sqrt(rho_s / P_wall)
(:data:`ENGINE_TIME_UNIT`).  The paper writes times in sqrt(m / P_wall), with the
characteristic grain mass m = rho_s pi d^2 / 4 (section 2.1): sqrt(m / P_wall) is sqrt(pi) / 2
= 0.886 engine time units.  A spec's durations (``run.steady_time``, ``run.average_time``,
``stress.hold_time``) are the paper's, converted once at load by :func:`spec_time`.  The
helpers below convert once, at the edges.

This module is the one home of those groups -- the grain mass m, the collision time tau_c,
the dashpot's damping ratio, the servo damping, the wall speed of v_tilde and back -- and
imports nothing of granflow, so the engine (granflow/dem/) uses it as the scenes, the runner
and the export do.  (A spec's time step, ``run.dt_over_tau_c`` tau_c, is
:meth:`granflow.dem.material.Material.dt` of its material:
:func:`granflow.scenes.base.spec_dt`.)
"""

from __future__ import annotations

import math

#: characteristic grain mass m = rho_s pi d^2 / 4 with d = rho_s = 1 (section 2.1)
GRAIN_MASS = math.pi / 4.0


#: the unit of the engine's times (the store's, run.log's and results.json's ``t``)
ENGINE_TIME_UNIT = "d sqrt(rho_s/P_wall)"
#: the unit of a spec's durations (the paper's)
SPEC_TIME_UNIT = "sqrt(m/P_wall)"


def spec_time(t: float, P_wall: float = 1.0, m: float = GRAIN_MASS) -> float:
    """A duration given in the paper's sqrt(m / P_wall) (a spec's times) in engine time units
    d sqrt(rho_s / P_wall): ``t`` sqrt(m / P_wall)."""
    return float(t) * math.sqrt(m / P_wall)


def tau_c(k_n: float, e: float, m: float = GRAIN_MASS) -> float:
    """Binary collision time as printed in section 2.1: tau_c = sqrt(m (pi^2 + ln^2 e) / (4 k_n)).

    (It is sqrt(2) shorter than the real contact time of two grains of mass m; granflow keeps
    it as the paper's unit of the time step; docs/ngf.md, errata.)
    """
    if k_n <= 0:
        raise ValueError(f"k_n must be > 0, got {k_n}")
    if not 0.0 < e <= 1.0:
        raise ValueError(f"e must be in (0, 1], got {e}")
    return math.sqrt(m * (math.pi**2 + math.log(e) ** 2) / (4.0 * k_n))


def damping_ratio(e: float) -> float:
    """c(e) = sqrt(2) (-2 ln e) / sqrt(2 (pi^2 + ln^2 e)): the contact law's dashpot of a pair of
    reduced mass m_eff is g_n = c(e) sqrt(m_eff k_n), which gives every pair restitution e
    (granflow/dem/contacts.py); for the paper's mean pair, m_eff = m / 2, it is the g_n of
    section 2.1 (:func:`g_n`)."""
    if not 0.0 < e <= 1.0:
        raise ValueError(f"restitution e must be in (0, 1], got {e}")
    le = math.log(e)
    return math.sqrt(2.0) * (-2.0 * le) / math.sqrt(2.0 * (math.pi**2 + le * le))


def g_n(k_n: float, e: float, m: float = GRAIN_MASS) -> float:
    """Normal damping g_n = sqrt(m k_n) (-2 ln e) / sqrt(2 (pi^2 + ln^2 e)) (section 2.1): the
    pair law's dashpot (:func:`damping_ratio`) at m_eff = m / 2."""
    return damping_ratio(e) * math.sqrt(0.5 * m * k_n)


def g_p(k_n: float, factor: float = 100.0, m: float = GRAIN_MASS) -> float:
    """Wall servo damping g_p = factor sqrt(m k_n) (section 2.2, factor 100)."""
    return factor * math.sqrt(m * k_n)


def inertial_number(gamma_dot: float, P: float, m: float = GRAIN_MASS) -> float:
    """I = gamma_dot sqrt(m / P) (section 1)."""
    return gamma_dot * math.sqrt(m / P)


def wall_speed(v_tilde: float, ell: float, P_wall: float = 1.0, m: float = GRAIN_MASS) -> float:
    """v_wall = v_tilde ell sqrt(P_wall / m): the wall speed of the dimensionless
    v_tilde = (v_wall / ell) sqrt(m / P_wall) (sections 2.2, 4.1, 4.2; ell is the cell's size,
    H or R)."""
    return v_tilde * ell * math.sqrt(P_wall / m)


def v_tilde(v_wall: float, ell: float, P_wall: float = 1.0, m: float = GRAIN_MASS) -> float:
    """v_tilde = (v_wall / ell) sqrt(m / P_wall) (sections 2.2, 4.1, 4.2): the inverse of
    :func:`wall_speed`."""
    return v_wall / ell * math.sqrt(m / P_wall)
