"""Steady NGF solutions (granflow.ngf.steady): eqs. (2)-(6), (9), (13), (17)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import quad

from granflow.ngf import steady as st
from granflow.ngf.fields import Problem, cell_problem, threshold_problem

MU_S, B, A = st.MU_S, st.B, st.A_NL


def _ones(x):
    return np.ones_like(np.asarray(x, dtype=float))


def homogeneous(geometry="cartesian", L=10.0, x0=0.0):
    return Problem("homogeneous", L, x0, x0 + L, geometry, "neumann", "neumann", _ones, _ones)


def mu_threshold(problem, grid_spacing=0.02):
    """Bisection on the discrete growth rate lambda_cell (monotone in mu_wall)."""
    lo, hi = MU_S * 0.5, 1.5
    assert st.lambda_cell(problem, lo, grid_spacing=grid_spacing) < 0
    assert st.lambda_cell(problem, hi, grid_spacing=grid_spacing) > 0
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if st.lambda_cell(problem, mid, grid_spacing=grid_spacing) > 0:
            hi = mid
        else:
            lo = mid
    return hi


CELLS = [("planar_gravity", 11.75), ("planar_gravity", 93.5), ("annular", 11.0),
         ("annular", 26.0), ("annular", 101.0), ("chute", 10.0), ("chute", 60.0)]


# ------------------------------------------------------------------ local limit, eqs. (1)-(4)

@pytest.mark.parametrize("geometry,x0", [("cartesian", 0.0), ("polar", 5.0)])
@pytest.mark.parametrize("mu", [0.3, 0.4, 0.5])
def test_homogeneous_limit_recovers_local_rheology(geometry, x0, mu):
    r = st.solve_steady(homogeneous(geometry, x0=x0), mu)
    assert r.flowing
    g_loc = (mu - MU_S) / (B * mu)  # eq. (4) with P = P_wall
    np.testing.assert_allclose(r.g, g_loc, rtol=1e-10, atol=0)  # round-off: cond(J) eps
    # eq. (2) + (4) -> local rheology (1): I = gamma_dot sqrt(m/P) = (mu - mu_s)/b
    np.testing.assert_allclose(r.gamma_dot, (mu - MU_S) / B, rtol=1e-10, atol=0)
    np.testing.assert_allclose(r.lambda_cell, mu - MU_S, rtol=1e-9)


def test_homogeneous_below_mu_s_does_not_flow():
    r = st.solve_steady(homogeneous(), 0.25)
    assert not r.flowing and r.v_tilde is None and np.all(r.g == 0)


# ------------------------------------------------------------------ residual, discretisation

@pytest.mark.parametrize("config,size,mu_wall", [("planar_gravity", 23.5, 0.4),
                                                 ("annular", 26.0, 0.4),
                                                 ("chute", 60.0, 0.4)])
def test_residual_at_tolerance_and_discrete_equation_holds(config, size, mu_wall):
    pb = cell_problem(config, size)
    tol = 1e-10
    r = st.solve_steady(pb, mu_wall, tol=tol)
    assert r.flowing and r.residual <= tol
    assert np.all(r.g > 0)
    # independent check of eq. (3) on interior nodes with a plain 3-point stencil
    x, g, h = r.x, r.g, r.h
    assert np.all(np.diff(x) <= 0.02 + 1e-12)
    p = pb.pressure(x)
    if pb.geometry == "polar":
        rp, rm = x[1:-1] + h / 2, x[1:-1] - h / 2
        lap = (rp * (g[2:] - g[1:-1]) - rm * (g[1:-1] - g[:-2])) / (h * h * x[1:-1])
    else:
        lap = (g[2:] - 2 * g[1:-1] + g[:-2]) / (h * h)
    mu = r.mu[1:-1]
    F = A**2 * lap - (MU_S - mu) * g[1:-1] - B * mu * g[1:-1] ** 2 / np.sqrt(p[1:-1])
    scale = 4 * A**2 / h**2 * np.max(g)
    assert np.max(np.abs(F)) < 1e-11 * scale
    # Neumann ends (natural BC): the one-sided flux balance of the end control volume
    F0 = (A**2 * 2 * (g[1] - g[0]) / h**2 - (MU_S - r.mu[0]) * g[0]
          - B * r.mu[0] * g[0] ** 2 / np.sqrt(p[0]))
    if pb.geometry == "cartesian":
        assert abs(F0) < 1e-11 * scale


@pytest.mark.parametrize("config,size,mu_wall", [("planar_gravity", 23.5, 0.4),
                                                 ("annular", 26.0, 0.4),
                                                 ("chute", 60.0, 0.4)])
def test_grid_convergence_second_order(config, size, mu_wall):
    pb = cell_problem(config, size)
    v = [st.solve_steady(pb, mu_wall, grid_spacing=h).v_tilde for h in (0.04, 0.02, 0.01)]
    order = math.log2((v[0] - v[1]) / (v[1] - v[2]))
    assert order > 1.8 and order < 2.2, (v, order)
    assert abs(v[2] - v[1]) < 1e-5 * v[2]


# ------------------------------------------------------------------ flow threshold, eq. (6)

def test_lambda_cell_matches_inclined_plane_eigenvalue():
    """Dirichlet/Neumann layer, constant mu: lambda = mu - mu_s - A^2 (pi / 2H)^2 (eq. 7, 8)."""
    H = 10.0
    pb = threshold_problem("inclined", H)
    for mu in (0.3, 0.4):
        lam = st.lambda_cell(pb, mu)
        exact = mu - MU_S - A**2 * (math.pi / (2 * H)) ** 2
        assert abs(lam - exact) < 1e-5
    mc = mu_threshold(pb)
    assert abs(mc - (MU_S + (math.pi * A / (2 * H)) ** 2)) < 1e-5  # eq. (8)


@pytest.mark.parametrize("W", [10.0, 60.0])
def test_chute_threshold_matches_airy_eq19(W):
    """Discrete threshold of the full-width chute cell vs the Airy root of eq. (19)."""
    from scipy.optimize import brentq
    from scipy.special import airy

    def det(mw):  # Neumann at x = 0 and x = W/2 of eq. (18), divided by Bi'(a) > 0
        c = (2 * A * mw / W) ** (2 / 3)
        a, b = MU_S / c, (MU_S - mw) / c
        _, aip_a, _, bip_a = airy(a)
        _, aip_b, _, bip_b = airy(b)
        return (aip_b * bip_a - aip_a * bip_b) / bip_a

    grid = np.linspace(MU_S + 1e-3, 1.0, 400)
    vals = np.array([det(m) for m in grid])
    k = int(np.nonzero(np.sign(vals[:-1]) != np.sign(vals[1:]))[0][0])
    root = brentq(det, grid[k], grid[k + 1], xtol=1e-14)
    mc = mu_threshold(cell_problem("chute", W))
    assert abs(mc - root) < 1e-5, (mc, root)


@pytest.mark.parametrize("config,size", [("planar_gravity", 11.75), ("annular", 26.0),
                                         ("chute", 10.0)])
def test_threshold_below_and_just_above(config, size):
    pb = cell_problem(config, size)
    mc = mu_threshold(pb)
    assert mc > MU_S  # size-dependent strengthening
    for mw in (mc * (1 - 1e-6), mc - 1e-4, mc - 0.02):
        r = st.solve_steady(pb, mw)
        assert not r.flowing and r.v_tilde is None
        assert r.lambda_cell <= 0
        assert np.all(r.g == 0) and np.all(r.v == 0)
    r1 = st.solve_steady(pb, mc * (1 + 1e-6))
    r2 = st.solve_steady(pb, mc + 1e-4)
    for r in (r1, r2):
        assert r.flowing and r.residual <= 1e-10
        assert 0 < r.v_tilde < 1e-3
        assert np.all(r.g >= 0)
    assert r1.v_tilde < 1e-6
    # linear onset: v_tilde ~ s (mu_wall - mu_c)
    ratio = r2.v_tilde / r1.v_tilde
    expected = 1e-4 / (mc * 1e-6)
    assert abs(ratio / expected - 1) < 0.02, (ratio, expected)


def test_solution_independent_of_start():
    pb = cell_problem("planar_gravity", 11.75)
    mc = mu_threshold(pb)
    for mw in (mc * (1 + 1e-5), mc + 0.01, 0.45):
        ref = st.solve_steady(pb, mw)
        fast = st.solve_steady(pb, 0.6)
        warm = st.solve_steady(pb, mw, initial_guess=fast.g)
        sup = st.solve_steady(pb, mw, initial_guess=np.full_like(fast.g, 1.0))
        for r in (warm, sup):
            assert abs(r.v_tilde / ref.v_tilde - 1) < 1e-7


def test_raises_when_it_cannot_converge():
    pb = cell_problem("annular", 26.0)
    with pytest.raises(RuntimeError, match="did not converge"):
        st.solve_steady(pb, 0.4, max_iter=0)


# ------------------------------------------------------------------ fast flow: local limit

def _local_v_tilde_planar(mw, ell, H=60.0):
    zc = min(ell * (mw / MU_S - 1.0), H)
    f = lambda z: math.sqrt(1 + z / ell) * (mw / (1 + z / ell) - MU_S) / B  # g_loc mu
    return quad(f, 0.0, zc, epsabs=1e-13, epsrel=1e-12)[0] / ell


def test_fast_flow_approaches_local_rheology():
    ell = 23.5
    pb = cell_problem("planar_gravity", ell)
    gaps = []
    for mw in (0.45, 0.5, 0.6, 0.8):
        v = st.solve_steady(pb, mw).v_tilde
        gaps.append(v / _local_v_tilde_planar(mw, ell) - 1)
    assert all(gp > 0 for gp in gaps)  # nonlocal creep beyond the local cutoff adds flow
    assert all(a > b for a, b in zip(gaps, gaps[1:]))  # approaches the local value
    assert gaps[1] < 0.08  # mu_wall = 0.5: within ~6 %
    assert gaps[-1] < 0.02
    # size-independent regime: larger ell, closer to local
    pb2 = cell_problem("planar_gravity", 93.5)
    v = st.solve_steady(pb2, 0.5).v_tilde
    assert abs(v / _local_v_tilde_planar(0.5, 93.5) - 1) < 0.01


# ------------------------------------------------------------------ flow curves

@pytest.mark.parametrize("config,size", CELLS)
def test_flow_curve_monotone(config, size):
    pb = cell_problem(config, size)
    mc = mu_threshold(pb)
    mws = np.linspace(mc - 0.02, 0.5, 30)
    rng = np.random.default_rng(0)
    perm = rng.permutation(len(mws))
    rs = st.flow_curve(pb, mws[perm])
    back = [None] * len(mws)
    for k, i in enumerate(perm):
        assert rs[k].mu_wall == mws[i]  # input order kept
        back[i] = rs[k]
    flowing = np.array([r.flowing for r in back])
    assert np.all(flowing == (mws > mc))
    vt = np.array([r.v_tilde for r in back if r.flowing])
    assert np.all(vt > 0) and np.all(np.diff(vt) > 0)
    for r in back:
        if r.flowing:
            assert r.residual <= 1e-10
    # warm-started points agree with cold solves
    for i in (len(mws) - 1, int(np.argmax(flowing))):
        cold = st.solve_steady(pb, mws[i])
        assert abs(cold.v_tilde / back[i].v_tilde - 1) < 1e-7


# ------------------------------------------------------------------ velocity profiles

@pytest.mark.parametrize("W", [10.0, 60.0])
def test_chute_symmetric(W):
    pb = cell_problem("chute", W)
    r = st.solve_steady(pb, 0.5)
    assert r.flowing
    np.testing.assert_allclose(r.x, -r.x[::-1], atol=1e-12)
    np.testing.assert_allclose(r.g, r.g[::-1], rtol=1e-9, atol=1e-14 * r.g.max())
    np.testing.assert_allclose(r.v, r.v[::-1], rtol=1e-9, atol=1e-14 * r.v.max())
    mid = len(r.x) // 2
    assert r.x[mid] == pytest.approx(0.0, abs=1e-12)
    assert r.v_wall == pytest.approx(r.v[mid], rel=1e-12)
    assert r.v_wall == pytest.approx(r.v.max(), rel=1e-12)
    assert r.v_tilde == pytest.approx(r.v_wall / (W / 2), rel=1e-12)


@pytest.mark.parametrize("config,size", [("planar_gravity", 23.5), ("annular", 26.0),
                                         ("annular", 11.0), ("chute", 60.0)])
def test_velocity_boundary_values(config, size):
    pb = cell_problem(config, size)
    r = st.solve_steady(pb, 0.45)
    assert r.flowing
    assert r.x[0] == pb.x0 and r.x[-1] == pb.x1
    assert r.v[-1] == 0.0  # fixed wall
    if config == "chute":
        assert r.v[0] == 0.0  # both walls fixed
        return
    assert r.v[0] == pytest.approx(r.v_wall, rel=1e-14)  # moving wall
    assert np.all(np.diff(r.v) <= 0)
    if config == "annular":
        omega = r.v / r.x
        assert r.v_tilde == pytest.approx(omega[0], rel=1e-12)  # v_wall / R = omega(R)
        # gamma_dot = -r d omega / dr
        dom = np.gradient(omega, r.x)
        np.testing.assert_allclose(-r.x[1:-1] * dom[1:-1], r.gamma_dot[1:-1],
                                   atol=1e-4 * r.gamma_dot.max())
    else:
        assert r.v_tilde == pytest.approx(r.v_wall / size, rel=1e-12)
        np.testing.assert_allclose(-np.gradient(r.v, r.x)[1:-1], r.gamma_dot[1:-1],
                                   atol=1e-4 * r.gamma_dot.max())


# ------------------------------------------------------------------ fallbacks

def test_supersolution_newton_is_monotone_and_agrees():
    """Undamped Newton from the constant supersolution max g_loc decreases monotonically."""
    pb = cell_problem("annular", 26.0)
    mw = 0.36
    ref = st.solve_steady(pb, mw)
    ops = st._Ops(pb, mw, MU_S, B, A, 0.02)
    g = np.full(ops.M.size, ops.g_loc().max())
    prev = g
    for _ in range(60):
        r = ops.residual(g)
        assert np.all(r <= 1e-13 * np.max(ops.A2 * ops.absKg(g)))  # a supersolution (to round-off)
        dg = ops.newton_step(g, r)
        if np.max(np.abs(dg)) < 1e-10 * np.max(g):
            break  # converged; below this the steps are round-off
        g = g + dg
        assert np.all(g <= prev) and np.all(g > 0)
        prev = g
    else:
        pytest.fail("no convergence in 60 steps")
    np.testing.assert_allclose(ops.full(g), ref.g, rtol=1e-8, atol=1e-12 * ref.g.max())


def test_continuation_fallback(monkeypatch):
    pb = cell_problem("chute", 60.0)
    mw = 0.33
    ref = st.solve_steady(pb, mw)
    orig = st._solve_flowing
    calls = []

    def flaky(ops, *args, **kw):
        calls.append(ops.mu_wall)
        if ops.mu_wall == mw and calls.count(mw) == 1:
            return None, math.inf, 0  # direct solve "fails" once
        return orig(ops, *args, **kw)

    monkeypatch.setattr(st, "_solve_flowing", flaky)
    r = st.solve_steady(pb, mw)
    assert len(calls) > 3 and max(calls) > mw  # went through faster flows
    assert r.flowing and r.mu_wall == mw
    assert abs(r.v_tilde / ref.v_tilde - 1) < 1e-8
