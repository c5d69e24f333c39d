"""The chute's size effect at reduced size: the thinner chute's band lies above the wider's.

Section 4.3's chute (vertical, L = 20 d here) at W/d = 6 and 20, one target G (mu_wall =
0.445) between the two cells' NGF thresholds (0.493 and 0.371, eq. 6 on the finite cell,
A = 0.90), from the flowing start, 100 + 100 sqrt(m/P_wall) windows, dt = 0.09 tau_c
(below the arrest bound of docs/accuracy.md); two targets, ~2e8 grain-steps, about a minute
on two cores.

At one G the thin chute arrests (median-filtered <E_kin> below 1e-7 P_wall d^2: its lower
bound is at least G) and the wide one flows (<E_kin> above 1e-2 P_wall d^2: its upper bound
is at most G), so the thin chute's band [lower, upper] lies above the wide one's -- ordered,
the paper's "thinner is stronger" (Fig. 4b).  Without a size effect both would arrest or
both flow and :func:`ordered` says no (tested on the doctored results).  Measured when
written: E_kin 3e-26 (W/d = 6) and 0.125 (W/d = 20), far from both criteria; G is 0.048
and 0.074 from the cells' NGF thresholds, above the 0.015 the W/d = 10 lower bound moved
between two packings (the bounds' seed spread).
"""

from __future__ import annotations

import copy

import pytest

import granflow.api as gf

SIZES = [6.0, 20.0]
G = 0.445
OVERRIDES = {"geometry.sizes": SIZES, "geometry.length_over_d": 20.0, "sweep.mu_wall": [G],
             "sweep.refine_bounds": False, "run.dt_over_tau_c": 0.09, "run.steady_time": 100.0,
             "run.average_time": 100.0, "run.snapshots": 100, "run.median_filter_width": 11,
             "output.figures": False}


def ordered(thresholds: list[dict]) -> bool:
    """Whether the thinner chute's band lies above the wider one's, as the targets show:
    the thin chute's lower bound (largest arrested target) at least the wide one's upper
    bound (smallest flowing target), both known."""
    thin, wide = sorted(thresholds, key=lambda t: t["size"])
    lo, up = thin["mu_wall_lower"], wide["mu_wall_upper"]
    return lo is not None and up is not None and lo >= up


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    spec = gf.load("experiments/chute.toml", overrides=OVERRIDES)
    return gf.run(spec, tmp_path_factory.mktemp("chute_size") / "run", workers=2).results


def test_g_lies_between_the_cells_ngf_thresholds(run):
    thin, wide = run["thresholds"]
    assert (thin["size"], wide["size"]) == tuple(SIZES)
    assert thin["ngf_mu_wall_cell"] - G > 0.04 and G - wide["ngf_mu_wall_cell"] > 0.04


def test_the_thin_chute_arrests_and_the_wide_one_flows(run):
    spec = run["spec"]["run"]
    thin, wide = run["thresholds"]
    assert thin["states"] == ["arrested"], thin["target_runs"]
    assert thin["ekin_filtered"][0] < spec["ekin_arrest"]
    assert wide["states"] == ["flowing"], wide["target_runs"]
    assert wide["ekin"][0] > spec["ekin_flow"]
    assert thin["mu_wall_lower"] == G and wide["mu_wall_upper"] == G


def test_the_bands_are_ordered_and_a_zero_gap_is_not(run):
    assert ordered(run["thresholds"])
    thin, wide = run["thresholds"]
    # no size effect: both widths arrest at G, or both flow
    both_arrest = [thin, dict(copy.deepcopy(wide), mu_wall_upper=None, mu_wall_lower=G)]
    both_flow = [dict(copy.deepcopy(thin), mu_wall_lower=None, mu_wall_upper=G), wide]
    reversed_ = [dict(copy.deepcopy(thin), mu_wall_lower=None, mu_wall_upper=G),
                 dict(copy.deepcopy(wide), mu_wall_upper=None, mu_wall_lower=G)]
    assert not any(ordered(t) for t in (both_arrest, both_flow, reversed_))
