"""Adaptive stopping rules on synthetic series whose answer is known (granflow.analysis.stopping)."""

import numpy as np
import pytest

from granflow.analysis.stopping import (below_level, error_reached, is_steady, near_level,
                                        plateau_found)


def _ar1(rng, n, tau=5.0, sigma=0.01, mean=0.35):
    """A correlated stationary series (AR(1), correlation time tau samples)."""
    a = np.exp(-1.0 / tau)
    x = np.empty(n)
    x[0] = 0.0
    e = rng.normal(0.0, sigma * np.sqrt(1 - a * a), n)
    for i in range(1, n):
        x[i] = a * x[i - 1] + e[i]
    return mean + x


SEEDS = range(20)


def test_a_stationary_series_is_steady():
    """A test at 2 sigma: most stationary series pass (a point that fails is checked again
    one sampling interval later, so a false alarm costs time, not accuracy)."""
    ok = [is_steady(_ar1(np.random.default_rng(s), 200)) for s in SEEDS]
    assert sum(ok) >= 0.8 * len(ok)
    both = [is_steady(_ar1(np.random.default_rng(s), 200),
                      _ar1(np.random.default_rng(100 + s), 200, mean=1e-3, sigma=2e-4))
            for s in SEEDS]
    assert sum(both) >= 0.7 * len(both)


def test_a_relaxing_series_is_not_steady_until_it_has_relaxed():
    """A transient of 20 noise amplitudes (a fresh packing sheared: mu_wall overshoots by
    ~0.1-0.2) is still seen after 1.3 relaxation times; what is left of it once the rule
    says steady is within the block error of the window (the averaging window's own check,
    granflow.analysis.steadiness.steady_window, covers the rest)."""
    t = np.arange(1500)
    early, late, drift = [], [], []
    for s in SEEDS:
        rng = np.random.default_rng(s)
        x = _ar1(rng, 1500) + 0.2 * np.exp(-t / 150.0)      # a slow transient
        early.append(is_steady(x[:200]))
        late.append(is_steady(x))                            # relaxed after ~5 times 150
        drift.append(is_steady(_ar1(rng, 300) + np.linspace(0.0, 0.05, 300)))
    assert sum(early) <= 0.1 * len(early)
    assert sum(late) >= 0.8 * len(late)
    assert sum(drift) <= 0.2 * len(drift)


def test_too_short_is_never_steady():
    rng = np.random.default_rng(0)
    assert not is_steady(_ar1(rng, 20))


@pytest.mark.parametrize("seed", range(5))
def test_error_target(seed):
    rng = np.random.default_rng(seed)
    x = _ar1(rng, 2000, tau=5.0, sigma=0.01)
    # the block error of n correlated samples ~ sigma sqrt(2 tau / n)
    assert not error_reached(x[:100], 0.001)
    assert error_reached(x, 0.001)
    assert error_reached(1e-3 * (1 + 0.1 * rng.normal(size=200)), 0.05, relative=True)


def test_plateau_found_only_once_resolved():
    v = [1e-1, 3e-2, 1e-2, 3e-3, 1e-3]
    mu = [0.50, 0.41, 0.365, 0.350, 0.346]        # a flow curve onto a plateau ~0.344
    err = [0.004] * 5
    done, p = plateau_found(v[:3], mu[:3], err[:3], 0.01)
    assert not done                                 # still on the rate-dependent branch
    done, p = plateau_found(v, mu, err, 0.01)
    assert done and abs(p.mu_c - 0.344) < 3 * p.err


def _bursts(rng, n, base, burst, rate):
    """A creeping target's E_kin: a small base level with rare bursts of rearrangement (a
    burst every 1 / rate samples on average, lasting a few samples)."""
    x = base * rng.lognormal(0.0, 1.0, n)
    for k in np.flatnonzero(rng.random(n) < rate):
        x[k:k + 3] += burst * rng.lognormal(0.0, 0.5)
    return x


@pytest.mark.parametrize("seed", range(10))
def test_a_creeping_target_is_found_below_the_flow_level(seed):
    """E_kin ~1e-5 with bursts to ~1e-3 (its relative error stays large: a relative target
    would average it to the cap) is below ekin_flow = 1e-2 by far more than its error bar; a
    flowing one at 2e-2 with 30 % scatter is not, nor one whose mean sits at the level, nor
    a series shorter than the floor."""
    rng = np.random.default_rng(seed)
    creep = _bursts(rng, 64, 1e-5, 1e-3, 0.05)
    assert not error_reached(creep, 0.1, relative=True)
    assert below_level(creep, 1e-2)
    assert not below_level(2e-2 * rng.lognormal(0.0, 0.3, 64), 1e-2)
    assert not below_level(1e-2 * rng.lognormal(-0.045, 0.3, 64), 1e-2)   # mean ~ 1e-2
    assert not below_level(creep[:20], 1e-2)


@pytest.mark.parametrize("seed", range(10))
def test_a_target_near_the_flow_level_is_held_for_the_full_window(seed):
    """near_level: an intermittent flow at the paper's upper-bound level (<E_kin> ~1.5e-2
    with bursts, the W = 10 d chute's) is near ekin_flow = 1e-2, so is one that flows and then
    stops in the window, and one at 5e-3; a fast flow (0.2) and a creeping packing (~1e-5,
    bursts to 1e-3) are not; a series shorter than the floor is near (nothing known yet)."""
    rng = np.random.default_rng(seed)
    flow = 1e-2
    intermittent = 1.5e-2 * rng.lognormal(-0.18, 0.6, 64)
    stops = np.r_[intermittent[:40], np.full(24, 1e-25)]
    assert near_level(intermittent, flow)
    assert near_level(stops, flow)
    assert near_level(5e-3 * rng.lognormal(-0.045, 0.3, 64), flow)
    assert not near_level(0.2 * rng.lognormal(-0.045, 0.3, 64), flow)
    assert not near_level(_bursts(rng, 64, 1e-5, 1e-3, 0.05), flow)
    assert near_level(0.2 * rng.lognormal(-0.045, 0.3, 20), flow)
