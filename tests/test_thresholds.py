"""Threshold extraction (granflow.analysis.thresholds) on synthetic data whose answer is known.

Boundary-driven plateaus: flow curves made with the NGF steady solver in the paper's planar
cell (ell/d = 11.75, H = 60 d) and in the annulus (R/d = 11, R_o = 4R), plus Gaussian noise of
the DEM's error bars (0.004-0.01, docs/walls.md); the truth is the cell's own threshold (the
eigenproblem of eq. 6).  Chute and inclined-plane bounds: kinetic-energy series of flowing,
arrested and intermittent states built by hand, through the same filter the runner applies.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from granflow.analysis.ngf_cell import cell_threshold
from granflow.analysis.thresholds import (boundary_thresholds, bounds, ekin_measures, plateau,
                                          target_state)
from granflow.ngf.fields import cell_problem
from granflow.ngf.steady import flow_curve

MU_S, B, A = 0.272, 1.168, 0.90


def _ngf_curve(config, size, **cell):
    """(mu_c, mu_of_v): the cell's threshold and its flow curve mu_wall(v_tilde)."""
    pb = cell_problem(config, size, **cell)
    mu_c = cell_threshold(pb, MU_S, A, 0.02)
    mws = mu_c + np.geomspace(1e-5, 0.35, 60)
    res = flow_curve(pb, mws, mu_s=MU_S, b=B, A=A, grid_spacing=0.02)
    v = np.array([r.v_tilde for r in res])
    assert np.all(np.diff(v) > 0)        # a flow curve: faster with more stress

    def mu_of_v(vt):
        return np.interp(np.log(vt), np.log(v), mws)

    return mu_c, mu_of_v


@pytest.fixture(scope="module")
def planar():
    return _ngf_curve("planar_gravity", 11.75, height=60.0)


@pytest.fixture(scope="module")
def annulus():
    return _ngf_curve("annular", 11.0, outer_ratio=4.0)


def test_plateau_recovers_the_threshold_when_the_sweep_reaches_it(planar):
    """Over 40 noise realisations: the plateau is found (the tests are at 2-3 sigma, so a few
    realisations are flagged: a bound and a message instead of a number), and where it is,
    the truth is within 3 error bars but for the odd one."""
    mu_c, mu_of_v = planar
    v = np.array([1e-4, 3e-4, 1e-3, 3e-3])
    sig = np.full(v.size, 0.004)
    found = within = 0
    for seed in range(40):
        mu = mu_of_v(v) + np.random.default_rng(seed).normal(0.0, sig)
        p = plateau(v, mu, sig)
        if p.reached:
            found += 1
            within += abs(p.mu_c - mu_c) < 3.0 * p.err
            assert p.err < 0.01
        else:
            assert p.mu_c is None and p.mu_upper == mu[0] and "add slower" in p.message
    assert found >= 34 and within >= found - 1, (found, within)


@pytest.mark.parametrize("seed", range(4))
def test_plateau_in_the_annulus(annulus, seed):
    mu_c, mu_of_v = annulus
    v = np.array([1e-4, 3e-4, 1e-3, 3e-3, 1e-2])
    sig = np.full(v.size, 0.006)
    mu = mu_of_v(v) + np.random.default_rng(100 + seed).normal(0.0, sig)
    p = plateau(v, mu, sig)
    assert p.reached, p.message
    assert abs(p.mu_c - mu_c) < 3.0 * p.err


@pytest.mark.parametrize("seed", range(4))
def test_rate_dependent_branch_gives_no_number(planar, seed):
    """Only fast points (the size-independent branch of Fig. 2b): a bound and a message,
    never an extrapolated threshold."""
    mu_c, mu_of_v = planar
    v = np.array([3e-2, 1e-1, 2e-1])
    sig = np.full(v.size, 0.004)
    mu = mu_of_v(v) + np.random.default_rng(seed).normal(0.0, sig)
    p = plateau(v, mu, sig)
    assert not p.reached
    assert p.mu_c is None and p.err is None
    assert "rate-dependent" in p.message
    assert p.mu_upper == pytest.approx(mu[0])
    assert p.mu_upper > mu_c                  # a true bound


def test_a_line_that_is_still_rising_is_not_a_plateau(planar):
    """Noise-free points from 1e-2 up: the line fits, but the slowest point sits far above
    its intercept -- the fit would extrapolate over the curved part."""
    mu_c, mu_of_v = planar
    v = np.array([1e-2, 3e-2, 1e-1])
    p = plateau(v, mu_of_v(v), np.full(3, 1e-3))
    assert not p.reached and p.mu_c is None


def test_flat_noise_is_a_plateau_not_a_negative_slope():
    v = np.array([1e-3, 3e-3, 1e-2])
    mu = np.array([0.352, 0.350, 0.349])      # slope < 0 but within the errors
    sig = np.full(3, 0.004)
    p = plateau(v, mu, sig)
    assert p.reached and p.method == "flat"
    w = 1 / sig**2
    assert p.mu_c == pytest.approx(np.sum(w * mu) / np.sum(w))
    assert p.err == pytest.approx(1 / math.sqrt(np.sum(w)))


def test_a_significantly_falling_curve_is_reported():
    v = np.array([1e-3, 3e-3, 1e-2])
    mu = np.array([0.40, 0.37, 0.33])
    p = plateau(v, mu, np.full(3, 0.002))
    assert not p.reached and p.mu_c is None
    assert "rises as the wall slows" in p.message     # slope < 0: mu_wall up as v goes down


def test_a_plateau_above_its_slowest_point_is_flagged():
    """A concave flow curve (the demo's old R/d = 6 annulus: 0.452, 0.449, 0.421 at v_tilde
    1e-2, 3e-3, 1e-3, error 0.007) fitted by a line puts the intercept 0.43 above the slowest
    point 0.421 with a chi^2 a line accepts: flagged, a bound and the reason, never a
    'plateau reached' above its own slowest point."""
    v = np.array([1e-3, 3e-3, 1e-2])
    mu = np.array([0.421, 0.449, 0.452])
    sig = np.full(3, 0.007)
    p = plateau(v, mu, sig)
    assert not p.reached and p.mu_c is None and p.err is None
    assert p.mu_upper == pytest.approx(0.421)
    assert "bends down at its slowest speeds" in p.message and "at most" in p.message
    # the same points a little flatter (intercept within the slowest point's error): reached
    ok = plateau(v, np.array([0.428, 0.431, 0.452]), sig)
    assert ok.reached and ok.mu_c <= 0.428 + 0.007


@pytest.mark.parametrize("seed", range(20))
def test_no_reached_plateau_lies_above_its_slowest_point_beyond_the_errors(seed):
    """Random concave and convex curves: whenever a plateau is reported, it is not above the
    slowest point by more than that point's error bar."""
    rng = np.random.default_rng(seed)
    v = np.array([1e-3, 3e-3, 1e-2])
    mu = 0.4 + rng.normal(0.0, 0.02, 3)
    sig = np.full(3, 0.006)
    p = plateau(v, mu, sig)
    if p.reached:
        assert p.mu_c - mu[0] <= 0.006 + 1e-12


def test_points_without_error_bars_are_left_out_and_said():
    v = np.array([1e-3, 3e-3, 1e-2])
    mu = np.array([0.35, 0.352, 0.36])
    p = plateau(v, mu, np.array([0.004, 0.0, math.nan]))
    assert p.n_points == 0 or not p.reached
    assert "2 point(s) without" in p.message
    p = plateau(v, mu, np.array([math.nan] * 3))
    assert p.mu_c is None and "no point" in p.message


def test_one_slow_point_is_not_enough():
    p = plateau([1e-3, 1e-1], [0.35, 0.45], [0.004, 0.004])
    assert not p.reached and p.mu_c is None and "one point" in p.message
    assert p.mu_upper == 0.35


def test_boundary_thresholds_rows():
    rows = boundary_thresholds([
        {"size": 11.75, "v_tilde": [1e-3, 3e-3, 1e-2], "mu_wall": [0.35, 0.356, 0.372],
         "mu_wall_err": [0.004] * 3},
        {"size": 47.0, "v_tilde": [3e-2, 1e-1], "mu_wall": [0.40, 0.45],
         "mu_wall_err": [0.004] * 2}])
    assert rows[0]["plateau_reached"] and rows[0]["mu_wall"] == pytest.approx(0.3475, abs=0.004)
    assert not rows[1]["plateau_reached"] and rows[1]["mu_wall"] is None
    assert rows[1]["mu_wall_upper_bound"] == 0.40 and rows[1]["message"]


# ------------------------------------------------------------------ chute / inclined bounds
FLOW, ARREST, WIDTH = 1e-2, 1e-7, 11


def _flowing(rng, n, level):
    return level * np.exp(rng.normal(0.0, 0.3, n))


def _arrested(n):
    return 1e-25 * np.ones(n)


def _intermittent(rng, n, burst_every, burst_len, level):
    """A static packing with bursts of rearrangement (shorter than half the filter width)."""
    x = np.full(n, 1e-12)
    for s in range(burst_every // 2, n, burst_every):   # (none at the ends of the window)
        x[s:s + burst_len] = level * np.exp(rng.normal(0.0, 0.3, min(burst_len, n - s)))
    return x


def test_filter_removes_isolated_rearrangements():
    rng = np.random.default_rng(0)
    ek = _intermittent(rng, 500, 50, 3, 1e-3)
    mean, filt = ekin_measures(ek, WIDTH)
    assert mean > 1e-5 and filt < ARREST
    assert target_state(mean, filt, FLOW, ARREST) == "arrested"


def _series_for(targets, truth_lo, truth_hi, rng, n=300):
    """Below truth_lo arrested, above truth_hi flowing, between intermittent."""
    out = []
    for mu in targets:
        if mu < truth_lo:
            ek = _arrested(n)
        elif mu > truth_hi:
            ek = _flowing(rng, n, 0.05 * (mu - truth_hi + 0.05) / 0.05)
        else:
            ek = _intermittent(rng, n, 20, 12, 1e-3)    # bursts the filter keeps
        out.append(ekin_measures(ek, WIDTH))
    return np.array(out)


def test_bounds_bracket_a_known_threshold():
    rng = np.random.default_rng(1)
    targets = np.array([0.30, 0.34, 0.38, 0.42, 0.46, 0.50])
    m = _series_for(targets, 0.36, 0.40, rng)
    b = bounds(targets, m[:, 0], m[:, 1], FLOW, ARREST)
    assert b["consistent"]
    assert b["mu_wall_lower"] == 0.34                   # the last arrested target
    assert 0.38 <= b["mu_wall_upper"] <= 0.42           # the crossing of E_kin = 1e-2
    assert b["states"] == ["arrested", "arrested", "intermittent", "flowing", "flowing",
                           "flowing"]
    assert b["mu_wall"] == pytest.approx(0.5 * (b["mu_wall_lower"] + b["mu_wall_upper"]))


def test_bounds_do_not_depend_on_the_order_of_the_targets():
    rng = np.random.default_rng(2)
    targets = np.array([0.30, 0.34, 0.38, 0.42, 0.46])
    m = _series_for(targets, 0.36, 0.40, rng)
    perm = np.array([3, 0, 4, 1, 2])
    a = bounds(targets, m[:, 0], m[:, 1], FLOW, ARREST)
    b = bounds(targets[perm], m[perm, 0], m[perm, 1], FLOW, ARREST)
    assert a["mu_wall_lower"] == b["mu_wall_lower"]
    assert a["mu_wall_upper"] == pytest.approx(b["mu_wall_upper"])


def test_open_bounds_say_so():
    rng = np.random.default_rng(3)
    targets = np.array([0.40, 0.45])
    m = np.array([ekin_measures(_flowing(rng, 200, 0.05), WIDTH) for _ in targets])
    b = bounds(targets, m[:, 0], m[:, 1], FLOW, ARREST)
    assert b["upper_open"] and b["mu_wall_upper"] == 0.40 and b["mu_wall_lower"] is None
    assert b["mu_wall"] is None and "lower bound lies below" in b["message"]
    m = np.array([ekin_measures(_arrested(200), WIDTH) for _ in targets])
    b = bounds(targets, m[:, 0], m[:, 1], FLOW, ARREST)
    assert b["mu_wall_upper"] is None and b["mu_wall_lower"] == 0.45
    assert "upper bound lies above" in b["message"]


def test_an_arrest_above_the_flow_crossing_is_flagged_not_reordered():
    """Arrest is random near the threshold: a target that happened to arrest above a
    flowing one must not be silently moved under the upper bound."""
    rng = np.random.default_rng(4)
    targets = np.array([0.30, 0.34, 0.38, 0.42])
    ek = [_arrested(200), _flowing(rng, 200, 0.05), _arrested(200), _flowing(rng, 200, 0.05)]
    m = np.array([ekin_measures(e, WIDTH) for e in ek])
    b = bounds(targets, m[:, 0], m[:, 1], FLOW, ARREST)
    assert not b["consistent"] and "random" in b["message"]
    assert b["mu_wall_lower"] == 0.38 and b["mu_wall_upper"] > 0.38
    assert b["mu_wall"] is None
    assert "0.34" in b["message"]


@pytest.fixture(scope="module")
def annulus51():
    return _ngf_curve("annular", 51.0, outer_ratio=2.0)


def test_the_linear_branch_gives_the_threshold_where_the_slowest_points_differ(annulus51):
    """The paper's R/d = 51 annulus: NGF's own flow curve at v_tilde 1e-3 and 3e-3 differs by
    0.017 (mu_wall - mu_c triples: the linear branch), more than 3 combined DEM error bars of
    0.0035.  Over 40 noise realisations of the demo's error bars, the intercept of the line is
    reported (the linear branch) and lies within 3 of its error bars of the cell's threshold
    but for the odd one."""
    mu_c, mu_of_v = annulus51
    v = np.array([1e-3, 3e-3, 1e-2])
    assert mu_of_v(3e-3) - mu_of_v(1e-3) > 3 * math.hypot(0.0035, 0.0035)
    sig = np.array([0.0035, 0.0035, 0.012])
    found = within = 0
    for seed in range(40):
        mu = mu_of_v(v) + np.random.default_rng(200 + seed).normal(0.0, sig)
        p = plateau(v, mu, sig)
        if p.reached:
            found += 1
            within += abs(p.mu_c - mu_c) < 3.0 * p.err
    assert found >= 30 and within >= found - 2, (found, within)


def test_three_points_on_the_curved_branch_are_not_a_linear_branch():
    """A flow curve 0.50, 0.41, 0.365 at v_tilde 0.1, 0.03, 0.01 onto a plateau at 0.344: a line
    through them (p = 0.004) would extrapolate to 0.358, 4 of its error bars above the truth."""
    p = plateau([1e-1, 3e-2, 1e-2], [0.50, 0.41, 0.365], [0.004] * 3)
    assert not p.reached and p.mu_c is None and "add slower" in p.message
