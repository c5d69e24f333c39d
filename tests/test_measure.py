"""Appendix A averaging and the statistics of time averages, against closed forms."""

import math

import numpy as np
import pytest

from granflow.measure import (
    block_error,
    circle_weights,
    grain_stress,
    line_average,
    line_weights,
    polar_components,
    steady_start,
)


def test_line_weight_is_the_chord_and_integrates_to_the_area():
    r = 0.55
    z = np.linspace(-0.7, 0.7, 20001)
    L = line_weights(z, [0.0], [r])[:, 0]
    assert L[np.argmin(abs(z))] == pytest.approx(2 * r)
    assert np.trapezoid(L, z) == pytest.approx(math.pi * r * r, rel=1e-6)
    assert np.all(L[np.abs(z) > r] == 0)


@pytest.mark.parametrize("D", [0.0, 0.3, 0.55, 3.0, 40.0])
def test_circle_weight_integrates_to_the_area(D):
    """int L(rho) d rho over all circles is the grain's area, wherever the grain is."""
    r = 0.55
    rho = np.linspace(1e-9, D + r + 0.1, 200001)
    L = circle_weights(rho, [[D, 0.0]], [r])[:, 0]
    assert np.trapezoid(L, rho) == pytest.approx(math.pi * r * r, rel=1e-5)


def test_circle_weight_matches_brute_force_arc_length():
    rng = np.random.default_rng(3)
    for _ in range(20):
        c = rng.uniform(-3, 3, 2)
        r = rng.uniform(0.4, 0.6)
        rho = rng.uniform(0.2, 5)
        th = np.linspace(0, 2 * np.pi, 400001)
        pts = rho * np.stack([np.cos(th), np.sin(th)], 1)
        inside = np.linalg.norm(pts - c, axis=1) < r
        brute = inside.mean() * 2 * np.pi * rho
        assert circle_weights([rho], [c], [r])[0, 0] == pytest.approx(brute, abs=1e-4)


def _square_lattice(n, a, r):
    xs = (np.arange(n) + 0.5) * a
    X, Y = np.meshgrid(xs, xs)
    return np.stack([X.ravel(), Y.ravel()], 1), np.full(n * n, r)


def test_packing_fraction_and_velocity_on_lines():
    n, a, r = 10, 1.0, 0.45
    x, rad = _square_lattice(n, a, r)
    z = np.linspace(0, n * a, 40001)
    W = line_weights(z, x[:, 1], rad)
    phi = line_average(W, np.ones(x.shape[0]), length=n * a)
    assert np.trapezoid(phi, z) / (n * a) == pytest.approx(math.pi * r * r / a**2, rel=1e-4)
    # a linear shear field v_x = z is recovered exactly where a single row is cut
    v = np.stack([x[:, 1], np.zeros(len(x))], 1)
    vz = line_average(W, v)
    ok = np.isfinite(vz[:, 0])
    rows = np.round(x[:, 1] / a - 0.5)
    # each line cuts one row of the lattice (r < a/2), whose speed is the row's height
    assert np.allclose(vz[ok, 0], (np.floor(z[ok] / a) + 0.5) * a)
    assert rows.max() == n - 1


def test_grain_stress_of_a_compressed_lattice_is_the_virial_pressure():
    """Square lattice (periodic) of spacing a, overlap delta: every contact carries F; the
    mean stress is -F/a on both axes, and line averages integrate to the same value."""
    n, r, delta, kn = 6, 0.5, 1e-3, 1e4
    a = 2 * r - delta
    x, rad = _square_lattice(n, a, r)
    idx = np.arange(n * n).reshape(n, n)
    pairs = np.concatenate([np.stack([idx.ravel(), np.roll(idx, -1, 1).ravel()], 1),
                            np.stack([idx.ravel(), np.roll(idx, -1, 0).ravel()], 1)])
    L = n * a
    d = x[pairs[:, 1]] - x[pairs[:, 0]]
    d -= L * np.round(d / L)
    nvec = d / np.linalg.norm(d, axis=1)[:, None]
    F = kn * delta
    forces = -F * nvec                        # repulsive force on i
    s = grain_stress(n * n, pairs, forces, x, rad, box=(L, L))
    area = np.pi * r * r
    mean = (s * area).sum(0) / (L * L)
    assert mean[0, 0] == pytest.approx(-F / a, rel=1e-12)
    assert mean[1, 1] == pytest.approx(-F / a, rel=1e-12)
    assert abs(mean[0, 1]) < 1e-12 * F
    z = np.linspace(0, L, 20001)
    Wz = line_weights(z, x[:, 1], rad)
    szz = line_average(Wz, s[:, 1, 1], length=L)
    assert np.trapezoid(szz, z) / L == pytest.approx(-F / a, rel=1e-4)


def test_polar_components_of_a_rigid_rotation_and_isotropic_stress():
    rng = np.random.default_rng(0)
    x = rng.uniform(-10, 10, (50, 2))
    om = 0.3
    v = om * np.stack([-x[:, 1], x[:, 0]], 1)
    sig = np.tile(-2.0 * np.eye(2), (50, 1, 1))
    vp, sp = polar_components(x, v, sig)
    assert np.allclose(vp[:, 0], 0, atol=1e-13)
    assert np.allclose(vp[:, 1], om * np.linalg.norm(x, axis=1))
    assert np.allclose(sp, [-2.0, 0.0, -2.0])


def test_block_error_of_an_ar1_series():
    """AR(1) with coefficient rho: var(mean) -> sigma^2 (1 + rho) / ((1 - rho) n)."""
    rng = np.random.default_rng(7)
    rho, n = 0.9, 2**17
    e = rng.normal(size=n)
    x = np.empty(n)
    x[0] = e[0] / math.sqrt(1 - rho**2)
    for k in range(1, n):
        x[k] = rho * x[k - 1] + e[k]
    sigma2 = 1 / (1 - rho**2)
    exact = math.sqrt(sigma2 * (1 + rho) / (1 - rho) / n)
    naive = x.std() / math.sqrt(n)
    est = block_error(x)
    assert est == pytest.approx(exact, rel=0.25)
    assert est > 3 * naive          # the naive error would be ~4x too small here


def test_steady_start_skips_a_transient_only():
    rng = np.random.default_rng(1)
    t = np.arange(4000)
    x = 5 * np.exp(-t / 200) + rng.normal(0, 0.1, t.size)
    s = steady_start(x)
    assert 500 < s < 2000
    assert steady_start(rng.normal(0, 1, 4000)) < 400


def test_steady_window_tells_a_transient_from_a_spike():
    """The averaging window is unsteady only when MSER's cut into it changes its mean."""
    from granflow.analysis.steadiness import steady_window

    rng = np.random.default_rng(7)
    flat = rng.normal(0.3, 0.05, 90)
    flat[36] = 0.75                      # one burst: MSER may cut there, the mean barely moves
    s = steady_start(flat)
    assert steady_window(flat, 40, 60) and steady_window(flat, s, 60)
    trend = 0.3 + 0.4 * np.exp(-np.arange(90) / 40.0) + rng.normal(0, 0.01, 90)
    assert not steady_window(trend, steady_start(trend), 60)
    assert steady_window(trend, 10, 60)
