"""Stress-controlled (load-driven) walls: a translating lid pushed by an applied force and a
ring turned by an applied torque, each a rigid body M dV/dt = F_applied + F_grains (issue 7).

Checked against closed forms: uniform acceleration of an untouched wall (the leapfrog sums),
the impulse balance M dV = sum (F_applied + F_grains) dt over a sheared packing, arrest below
and flow above the Coulomb-like yield of a packing, and a bitwise restart from a checkpoint.
Units d = rho_s = 1, P = 1, k_n = 1e4.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from dem_helpers import MASS, channel_packing, shared_engine
from granflow.dem import Effects, Engine, Material, Wall, WallMode

GP = 100 * math.sqrt(MASS * 1e4)


def load_channel_engine(pk, *, dt_frac=0.05):
    """The channel scene of dem_helpers with a load-driven lid (x force) under the y servo."""

    def make():
        mat = Material(kn=1e4, e=0.1, mu_surf=0.4)
        eff = Effects(friction=True, periodic=(True, False),
                      walls=(Wall("floor"), Wall("lid", mode=WallMode.TRANSLATE, servo="translate",
                                                 servo_dir=(0.0, 1.0), drive="load")))
        return Engine(eff, mat, len(pk["x"]), dt=dt_frac * mat.tau_c(),
                      bounds=((0, pk["Lx"]), (-1, pk["top"] + 3)))

    eng = shared_engine(("load-channel", len(pk["x"]), pk["Lx"], pk["top"]), make)
    eng.set_state(pk["x"], pk["r"], pk["kind"])
    eng.set_wall_velocity(1, (0.0, 0.0))
    eng.set_servo(1, 1.0, pk["Lx"], GP)
    eng.wall_sums(reset=True)
    return eng


def test_untouched_wall_accelerates_uniformly():
    """No contact: V_n = n a dt and X_n = a dt^2 n (n + 1) / 2 (leapfrog, a = F / M)."""
    eff = Effects(friction=False, walls=(Wall("slab", mode=WallMode.TRANSLATE, drive="load",
                                              drive_dir=(0.6, 0.8)),))
    x = np.array([[0.0, 0.0], [10.0, 0.0], [11.0, 0.0]])
    eng = Engine(eff, Material(), 3, dt=1e-3, bounds=((-20, 60), (-20, 60)))
    eng.set_state(x, np.full(3, 0.5), np.array([0, 1, 1]))
    F, M, n = 3.0, 1.5, 2000
    eng.set_wall_load(0, F, M)
    eng.run(n)
    a = F / M
    mo = eng.wall_motion()
    np.testing.assert_allclose(mo["velocity"][0], n * a * 1e-3 * np.array([0.6, 0.8]), rtol=1e-12)
    np.testing.assert_allclose(mo["displacement"][0],
                               a * 1e-6 * n * (n + 1) / 2 * np.array([0.6, 0.8]), rtol=1e-10)
    np.testing.assert_allclose(eng.s.x.to_numpy()[1], x[1] + mo["displacement"][0], rtol=1e-12)
    # the free grain is untouched
    assert np.array_equal(eng.s.x.to_numpy()[0], x[0])


def test_untouched_ring_spins_up_under_a_torque():
    eff = Effects(friction=False, walls=(Wall("ring", mode=WallMode.ROTATE, drive="load"),))
    a = 2 * math.pi * np.arange(12) / 12
    ring = np.stack([3 * np.cos(a), 3 * np.sin(a)], 1)
    x = np.vstack([[[20.0, 20.0]], ring])
    eng = Engine(eff, Material(), 13, dt=1e-3, bounds=((-30, 30), (-30, 30)))
    eng.set_state(x, np.full(13, 0.5), np.array([0] + [1] * 12))
    T, I, n = 2.0, 4.0, 1500
    eng.set_wall_load(0, T, I)
    eng.run(n)
    om = eng.wall_motion()["omega"][0]
    assert om == pytest.approx(n * T / I * 1e-3, rel=1e-12)
    r = np.hypot(*eng.s.x.to_numpy()[1:].T)
    np.testing.assert_allclose(r, 3.0, rtol=1e-12)
    assert eng.wall_motion()["angle"][0] == pytest.approx(T / I * 1e-6 * n * (n + 1) / 2,
                                                          rel=1e-10)


@pytest.fixture(scope="module")
def packing():
    return channel_packing()


def lid_mass(pk):
    return float(np.sum(MASS * 4 * pk["r"][pk["kind"] == 2] ** 2))


def test_impulse_balance_of_a_sheared_lid(packing):
    """M (V_end - V_start) = sum over steps of (F_applied + F_grains,x) dt: the wall's
    momentum changes only by the applied load and the contact forces."""
    eng = load_channel_engine(packing)
    M = lid_mass(packing)
    F = 0.5 * packing["Lx"]        # applied shear stress 0.5 P, above the yield stress
    eng.set_wall_load(1, F, M)
    eng.run(200)
    v0 = eng.wall_motion()["velocity"][1, 0]
    f_last = eng.wall_forces()[0][1, 0]
    eng.wall_sums(reset=True)
    n = 3000
    eng.run(n)
    s = eng.wall_sums(reset=True)
    v1 = eng.wall_motion()["velocity"][1, 0]
    # the update of step k uses the grains' force of step k - 1: shift the sum by one step
    f_end = eng.wall_forces()[0][1, 0]
    impulse = (n * F + s["force"][1, 0] - f_end + f_last) * eng.dt_value
    assert M * (v1 - v0) == pytest.approx(impulse, rel=1e-9, abs=1e-9)
    assert v0 > 0 and v1 > 0       # driven above yield: it moves forward


def test_lid_sticks_below_and_slides_above_the_yield_stress(packing):
    """A packing carries an applied shear stress of 0.1 P (mu well below mu_s ~ 0.27): the lid
    creeps to rest and the grains hold it, <F_grains,x> = -F_applied; at 0.8 P it slides.
    (A light servo: flow needs the packing to dilate, which the paper's g_p allows only at
    ~P L / g_p ~ 1e-3 d per time unit, so at g_p = 100 sqrt(m k_n) this cell only creeps.)"""
    eng = load_channel_engine(packing)
    M = lid_mass(packing)
    L = packing["Lx"]
    eng.set_servo(1, 1.0, L, GP / 100)
    eng.set_wall_load(1, 0.1 * L, M)
    eng.run(20000)
    x0 = eng.wall_motion()["displacement"][1, 0]
    eng.wall_sums(reset=True)
    eng.run(20000)
    s = eng.wall_sums(reset=True)
    moved = eng.wall_motion()["displacement"][1, 0] - x0
    assert abs(moved) < 1e-3
    assert s["force"][1, 0] / s["steps"] == pytest.approx(-0.1 * L, rel=0.02)
    eng.set_wall_load(1, 0.8 * L, M)
    eng.run(10000)
    assert eng.wall_motion()["displacement"][1, 0] - x0 > 2.0
    assert eng.wall_motion()["velocity"][1, 0] > 0.5


def test_load_driven_lid_restarts_bitwise(packing):
    eng = load_channel_engine(packing)
    M = lid_mass(packing)
    eng.set_wall_load(1, 0.6 * packing["Lx"], M)
    eng.run(1500)
    st = eng.state()
    eng.run(1000)
    ref = eng.state()
    eng2 = load_channel_engine(packing)
    eng2.set_wall_load(1, 0.6 * packing["Lx"], M)
    eng2.restore(st)
    eng2.run(1000)
    out = eng2.state()
    for k in ("x", "v", "w_vel", "w_disp"):
        assert np.array_equal(out[k], ref[k]), k


def test_load_drive_needs_a_moving_wall_and_a_positive_inertia():
    with pytest.raises(ValueError, match="must translate or rotate"):
        Wall("w", drive="load")
    with pytest.raises(ValueError, match="kinematic or load"):
        Wall("w", mode=WallMode.TRANSLATE, drive="force")
    eff = Effects(friction=False, walls=(Wall("slab", mode=WallMode.TRANSLATE, drive="load"),
                                         Wall("fixed")))
    eng = Engine(eff, Material(), 3, dt=1e-3, bounds=((-20, 60), (-20, 60)))
    eng.set_state(np.array([[0.0, 0.0], [10.0, 0.0], [20.0, 0.0]]), np.full(3, 0.5),
                  np.array([0, 1, 2]))
    with pytest.raises(ValueError, match="inertia > 0"):
        eng.set_wall_load(0, 1.0, 0.0)
    with pytest.raises(ValueError, match="kinematically"):
        eng.set_wall_load(1, 1.0, 1.0)


def test_reused_engine_repeats_a_gravity_run_bitwise():
    """An engine reused for a second run of the same state and gravity gives the same
    trajectory as its first run (pooled engines: results must not depend on what a worker
    process ran before)."""
    eff = Effects(friction=True, gravity=True, walls=(Wall("floor"),))
    floor = np.stack([np.arange(12) * 1.0, np.zeros(12)], 1)
    # touching (slightly overlapping) grains: the first forces have contact terms
    gx, gy = np.meshgrid(0.7 + 0.99 * np.arange(8), 0.99 + 0.99 * np.arange(3))
    free = np.stack([gx.ravel(), gy.ravel()], 1)
    x = np.vstack([free, floor])
    kind = np.array([0] * len(free) + [1] * 12)
    eng = Engine(eff, Material(), len(x), dt=1e-3, bounds=((-5, 20), (-5, 20)))
    runs = []
    for g in ((0.0, -1.0), (0.0, -0.3), (0.0, -1.0)):
        eng.set_state(x, np.full(len(x), 0.5), kind)
        eng.set_gravity(g)
        eng.run(3000)
        runs.append(eng.state()["x"])
    assert np.array_equal(runs[0], runs[2])
    assert not np.array_equal(runs[0], runs[1])
