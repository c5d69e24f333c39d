"""Glued-grain walls: pressure control (servo), rest under gravity on a rough floor, and the
prescribed motions (translation, rotation of a ring, radial servo of a ring), with the wall
forces and torques the engine reports.

Units d = rho_s = 1, P = 1, k_n = 1e4 (k_n / P = 1e4 as in the paper).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from dem_helpers import MASS, channel_engine, channel_packing, min_image
from granflow.dem import Effects, Engine, Material, Wall, WallMode

GP = 100 * math.sqrt(MASS * 1e4)  # the paper's servo damping g_p = 100 sqrt(m k_n)


def wall_grain_sums(eng, w, centre=(0.0, 0.0)):
    """Force and torque (about centre) on wall w's grains, summed from the per-grain forces."""
    kind = eng.s.kind.to_numpy()
    sel = kind == w + 1
    f = eng.s.f.to_numpy()[sel]
    box = (eng.bounds[0][1] - eng.bounds[0][0], eng.bounds[1][1] - eng.bounds[1][0])
    rel = min_image(eng.s.x.to_numpy()[sel] - np.asarray(centre), box, eng.effects.periodic)
    T = np.sum(rel[:, 0] * f[:, 1] - rel[:, 1] * f[:, 0]) + np.sum(eng.s.tq.to_numpy()[sel])
    return f.sum(axis=0), T


# ----------------------------------------------------------------------- servo
def test_servo_lid_reaches_target_pressure():
    """A lid under the servo dH/dt = (F_n / L - P_wall) L / g_p (g_p = 100 sqrt(m k_n)),
    on a packing prepared at P = 1, asked for P_wall = 1.5: it moves in, and the time-averaged
    normal force of the grains on it, over L, is P_wall within 1%.  The law itself holds step
    by step."""
    pk = channel_packing()
    L = pk["Lx"]
    eng = channel_engine(pk)
    P = 1.5
    eng.set_servo(1, P, L, GP)
    eng.run(1)  # the sums hold exactly the steps run since set_state
    s = eng.wall_sums()
    assert s["steps"] == 1 and np.array_equal(s["force"], eng.wall_forces()[0])
    eng.run(40000)
    st0 = eng.state()
    eng.run(1)
    st1 = eng.state()
    # one step of the law, semi-implicit in the wall contacts' dashpots (engine._move_walls):
    # the force of the previous step, linearised in the wall speed with slope -G
    G = st0["w_G"][1]
    assert G > 0
    sv = (st0["w_fn"][1] - P * L + G * st0["w_sv"][1]) / (GP + G)
    assert st1["w_sv"][1] == pytest.approx(sv, rel=1e-12)
    assert st1["w_disp"][1] - st0["w_disp"][1] == pytest.approx(
        [0.0, sv * eng.dt_value], rel=1e-9, abs=1e-18)
    eng.wall_sums(reset=True)
    eng.run(4000)
    s = eng.wall_sums()
    mean_p = s["normal"][1] / s["steps"] / L
    assert mean_p == pytest.approx(P, rel=0.01)
    assert st1["w_disp"][1][1] < -1e-4  # it compressed the packing
    # the reported force is the sum of the forces on the lid's grains
    F, _ = wall_grain_sums(eng, 1)
    np.testing.assert_allclose(eng.wall_forces()[0][1], F, rtol=1e-10, atol=1e-10)
    assert eng.wall_forces()[0][1][1] == pytest.approx(P * L, rel=0.01)


def test_packing_settles_at_rest_under_gravity_on_rough_floor():
    """The packing (lid removed) under gravity on its rough floor, weight / L = P = 1:
    it comes to rest, mean kinetic energy per grain < 1e-7 P d^2, and the floor carries the
    weight (force / L = 1 within 0.1%)."""
    pk = channel_packing()
    keep = pk["kind"] < 2
    x, r, kind = pk["x"][keep], pk["r"][keep], pk["kind"][keep]
    nf = pk["nfree"]
    L = pk["Lx"]
    g = L * 1.0 / np.sum(np.pi * r[:nf] ** 2)
    mat = Material(kn=1e4, e=0.1, mu_surf=0.4)
    eng = Engine(Effects(friction=True, gravity=True, periodic=(True, False),
                         walls=(Wall("floor"),)), mat, len(x), dt=0.1 * mat.tau_c(),
                 bounds=((0, L), (-1, pk["top"] + 3)))
    eng.set_state(x, r, kind)
    eng.set_gravity((0.0, -g))
    eng.run(int(2.0 / eng.dt_value))
    assert eng.kinetic_energy().mean() > 1e-6  # it did have to settle
    eng.run(int(14.0 / eng.dt_value))
    ke = eng.kinetic_energy()
    assert ke.mean() < 1e-7, ke.mean()
    # the floor force averaged over 2 time units (the instantaneous force still carries the
    # pile's faint elastic breathing, ~0.5% at KE ~ 1e-8)
    eng.wall_sums(reset=True)
    eng.run(int(2.0 / eng.dt_value))
    s = eng.wall_sums()
    assert -s["force"][0][1] / s["steps"] / L == pytest.approx(1.0, rel=1e-3)


# ----------------------------------------------------------------------- prescribed motion
def test_translating_wall_moves_exactly_at_prescribed_velocity():
    """Lid grains: x(t) = x0 + V t (modulo the periodic axis), velocity V, no spin; it
    shears the packing (the lid feels a tangential force)."""
    pk = channel_packing()
    eng = channel_engine(pk)  # servo frozen
    V = np.array([0.7, 0.002])
    eng.set_wall_velocity(1, V)
    lid = pk["kind"] == 2
    x0 = eng.s.x.to_numpy()[lid]
    n = 3000
    eng.run(n)
    t = n * eng.dt_value
    x = eng.s.x.to_numpy()[lid]
    d = min_image(x - (x0 + V * t), (pk["Lx"], 0.0), (True, False))
    assert np.abs(d).max() < 1e-12
    assert np.all(x[:, 0] >= 0) and np.all(x[:, 0] < pk["Lx"])
    assert np.all(eng.s.v.to_numpy()[lid] == V)
    assert np.all(eng.s.om.to_numpy()[lid] == 0)
    assert eng.wall_forces()[0][1][0] < -0.1  # the grains resist: shear stress on the lid
    F, _ = wall_grain_sums(eng, 1)
    np.testing.assert_allclose(eng.wall_forces()[0][1], F, rtol=1e-10, atol=1e-10)
    # a new state starts the wall afresh: with V = 0 the lid stays where set_state put it
    # (the old displacement used to carry over into the next run of the same engine)
    eng = channel_engine(pk)
    eng.run(10)
    assert np.array_equal(eng.s.x.to_numpy()[lid], pk["x"][lid])


def ring(R, spacing=0.95, r=0.5, centre=(0.0, 0.0)):
    n = int(round(2 * math.pi * R / spacing))
    a = 2 * math.pi * np.arange(n) / n
    return np.stack([centre[0] + R * np.cos(a), centre[1] + R * np.sin(a)], 1), np.full(n, r)


def disk_lattice(Rmax, rng, spacing=1.05, centre=(0.0, 0.0)):
    g = np.arange(-Rmax, Rmax + 1e-9, spacing)
    gx, gy = np.meshgrid(g, g)
    p = np.stack([gx.ravel(), gy.ravel()], 1)
    p = p[np.hypot(p[:, 0], p[:, 1]) <= Rmax] + np.asarray(centre)
    return p, 0.5 * (1 + 0.1 * rng.uniform(-1, 1, len(p)))


def test_rotating_ring_grains_stay_on_circle_and_co_rotate():
    """A ring of glued grains rotating at Omega about its centre: each grain stays on its
    circle (radius to round-off), its angle advances by Omega t, its velocity is
    Omega z x (x - c) and it spins at Omega.  It drags the grains inside (they pick up angular
    momentum in the sense of Omega); the torque reported is the torque on the ring's grains."""
    rng = np.random.default_rng(2)
    c = np.array([8.0, 8.0])
    xr, rr = ring(6.0, centre=c)
    xf, rf = disk_lattice(4.2, rng, centre=c)
    x = np.vstack([xf, xr])
    rad = np.concatenate([rf, rr])
    kind = np.concatenate([np.zeros(len(xf), int), np.ones(len(xr), int)])
    mat = Material(kn=1e4, e=0.1, mu_surf=0.4)
    eng = Engine(Effects(friction=True, gravity=True, walls=(Wall("ring", mode=WallMode.ROTATE,
                                                                  centre=tuple(c)),)),
                 mat, len(x), dt=0.05 * mat.tau_c(), bounds=((0, 16), (0, 16)))
    eng.set_state(x, rad, kind)
    eng.set_gravity((0.0, -0.5))  # pushes the free grains against the ring
    Om = 0.8
    eng.set_wall_omega(0, Om)
    n = 6000
    eng.run(n)
    t = n * eng.dt_value
    xs = eng.s.x.to_numpy()[kind == 1]
    rel0, rel = xr - c, xs - c
    np.testing.assert_allclose(np.hypot(*rel.T), np.hypot(*rel0.T), rtol=0, atol=1e-12)
    dang = np.angle((rel[:, 0] + 1j * rel[:, 1]) / (rel0[:, 0] + 1j * rel0[:, 1]))
    expect = (Om * t + math.pi) % (2 * math.pi) - math.pi
    np.testing.assert_allclose(dang, expect, atol=1e-11)
    vs = eng.s.v.to_numpy()[kind == 1]
    np.testing.assert_allclose(vs, Om * np.stack([-rel[:, 1], rel[:, 0]], 1), atol=1e-12)
    assert np.all(eng.s.om.to_numpy()[kind == 1] == Om)
    # free grains dragged along
    v = eng.s.v.to_numpy()[kind == 0]
    p = eng.s.x.to_numpy()[kind == 0] - c
    m = np.pi * rf**2
    Lz = np.sum(m * (p[:, 0] * v[:, 1] - p[:, 1] * v[:, 0]))
    assert Lz > 0.05 * Om * np.sum(m * np.sum(p * p, 1))
    F, T = wall_grain_sums(eng, 0, c)
    fw, tw = eng.wall_forces()
    np.testing.assert_allclose(fw[0], F, rtol=1e-10, atol=1e-10)
    assert tw[0] == pytest.approx(T, rel=1e-10, abs=1e-10)
    assert tw[0] < 0  # the grains hold the ring back


def test_radial_servo_ring_moves_toward_target_pressure():
    """A ring whose radius follows the radial servo (H = R, L = 2 pi R): around a loose
    packing it contracts until the grains push back with P_wall; asked for a lower P_wall it
    expands again.  Its grains move along their radii only."""
    rng = np.random.default_rng(3)
    c = np.array([8.0, 8.0])
    R0 = 6.0
    xr, rr = ring(R0, centre=c)
    xf, rf = disk_lattice(4.3, rng, centre=c)
    x = np.vstack([xf, xr])
    rad = np.concatenate([rf, rr])
    kind = np.concatenate([np.zeros(len(xf), int), np.ones(len(xr), int)])
    mat = Material(kn=1e4, e=0.1, mu_surf=0.4)
    eng = Engine(Effects(friction=True, walls=(Wall("ring", servo="radial", centre=tuple(c)),)),
                 mat, len(x), dt=0.05 * mat.tau_c(), bounds=((0, 16), (0, 16)))
    eng.set_state(x, rad, kind)
    L = 2 * math.pi * R0
    eng.set_servo(0, 1.0, L, math.sqrt(MASS * 1e4))  # fast servo to compress
    eng.run(20000)
    dR1 = eng.state()["w_dR"][0]
    assert dR1 < -0.3  # contracted onto the grains
    eng.set_servo(0, 1.0, L, GP)
    eng.run(5000)
    eng.wall_sums(reset=True)
    eng.run(5000)
    s = eng.wall_sums()
    assert s["normal"][0] / s["steps"] / L == pytest.approx(1.0, rel=0.02)
    xs = eng.s.x.to_numpy()[kind == 1] - c
    np.testing.assert_allclose(np.hypot(*xs.T), R0 + eng.state()["w_dR"][0], atol=1e-12)
    ang0 = np.arctan2(*(xr - c).T[::-1])
    np.testing.assert_allclose(np.arctan2(*xs.T[::-1]), ang0, atol=1e-12)
    # lower target: the ring opens, to the new pressure
    dR_p = eng.state()["w_dR"][0]
    eng.set_servo(0, 0.5, L, GP)
    eng.run(5000)
    eng.wall_sums(reset=True)
    eng.run(5000)
    s = eng.wall_sums()
    assert s["normal"][0] / s["steps"] / L == pytest.approx(0.5, rel=0.02)
    assert eng.state()["w_dR"][0] > dR_p + 1e-5
