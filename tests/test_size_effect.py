"""The paper's main result at reduced size: thinner is stronger, by as much as NGF predicts.

Planar shear with gravity (section 4.1) in a 20 d x 20 d cell at ell/d = 11.75 and 47: the
quick profile as it is (v_tilde = 1e-3, 3e-3, 1e-2, 100 d + 100 d of wall travel, dt = 0.1
tau_c), six points, ~8e9 grain-steps, a few minutes on two cores -- the one test of the suite
far above the ~1e8 grain-steps of the others, because a size gap resolved to ~0.01 needs it.

Checked against the NGF model of the cell as simulated (eq. 6 on the finite cell, A = 0.90,
:mod:`granflow.analysis.ngf_cell`):

* each size's plateau (granflow.analysis.thresholds.plateau) is reached and agrees with the
  cell's NGF threshold within max(0.025, 3 error bars): the block error bar (~0.006 here)
  is one trajectory's, and the quick plateau at ell/d = 11.75 moved by 0.018 between two runs
  of the same protocol (0.346 +- 0.006 on 2026-12-17, 0.364 +- 0.006 on 2026-12-25, both
  sizes 0.016-0.017 above NGF that day: the 20 d cell's own offset, common to both);
* the size effect's size: the DEM gap between the two plateaus equals NGF's gap in the same
  cells within 3 combined error bars (the common offset cancels in the gap; measured
  +0.044 +- 0.009 against NGF's +0.046), a check that fails on a zero gap (NGF's gap is 5
  of those error bars; tested on the doctored gap too);
* the thinner system is the stronger one: its plateau is the higher, and at each common
  speed its mu_wall is higher, by more than 1.5 error bars pooled over the speeds (in this
  20 d cell the measured difference is about half of NGF's; the plateaus, linear
  extrapolations with ~0.012 errors, cannot resolve it at this run length);
* the first layer of grains at the moving wall keeps up with the wall: its speed is at
  least 0.6 of the NGF solution's first layer at the same speed.  Walls of a single row of
  touching grains fail this (0.44-0.53 of NGF's in this cell, 0.47-0.58 v_wall;
  docs/walls.md), and with them the plateaus fall 0.05-0.07 below NGF.
"""

from __future__ import annotations

import math

import pytest

import granflow.api as gf

SIZES = [11.75, 47.0]
V_TILDE = [1e-3, 3e-3, 1e-2]


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    spec = gf.load("experiments/planar_gravity.toml", profile="quick",
                   overrides={"output.figures": False})
    assert list(spec.geometry.sizes) == SIZES and list(spec.sweep.v_tilde) == V_TILDE
    return gf.run(spec, tmp_path_factory.mktemp("size_effect") / "run", workers=2).results


def test_walls_are_the_rough_layer(run):
    for p in run["points"]:
        assert p["walls"]["wall"] == "layer"
        assert 0.05 < p["walls"]["wall_fraction"] < 0.3


@pytest.mark.parametrize("k", range(len(SIZES)))
def test_plateau_agrees_with_the_cell_ngf_threshold(run, k):
    t = run["thresholds"][k]
    assert t["size"] == SIZES[k]
    assert t["plateau_reached"], t["message"]
    tol = max(0.025, 3.0 * t["mu_wall_err"])
    assert abs(t["mu_wall"] - t["ngf_mu_wall_cell"]) < tol, (t["mu_wall"], t["mu_wall_err"],
                                                             t["ngf_mu_wall_cell"])


def test_thinner_is_stronger(run):
    a, b = run["thresholds"]
    assert a["ngf_mu_wall_cell"] > b["ngf_mu_wall_cell"]
    assert a["mu_wall"] > b["mu_wall"], (a["mu_wall"], b["mu_wall"])
    pts = {(p["size"], p["value"]): p for p in run["points"]}
    diff = [pts[SIZES[0], v]["mu_wall"] - pts[SIZES[1], v]["mu_wall"] for v in V_TILDE]
    err = [math.hypot(pts[SIZES[0], v]["mu_wall_err"], pts[SIZES[1], v]["mu_wall_err"])
           for v in V_TILDE]
    mean = sum(diff) / len(diff)
    mean_err = math.sqrt(sum(e * e for e in err)) / len(err)
    assert all(d > 0 for d in diff), diff
    assert mean > 1.5 * mean_err, (diff, err)


def test_the_moving_wall_grips(run):
    for p in run["points"]:
        first = p["walls"]["v_first_top_over_v_wall"]
        ngf = p["ngf_cell_v_first_over_v_wall"]
        assert 0.85 < ngf < 1.0                      # NGF: no slip, a steep profile
        assert first >= 0.6 * ngf, (p["id"], first, ngf)
        assert abs(p["walls"]["v_first_bottom_over_v_wall"]) < 0.05   # the fixed wall


def gap_agrees(a: dict, b: dict) -> tuple[bool, float, float]:
    """(agrees, DEM gap - NGF gap, tolerance) of two sizes' thresholds (a the thinner):
    within 3 combined error bars."""
    gap = a["mu_wall"] - b["mu_wall"]
    ngf = a["ngf_mu_wall_cell"] - b["ngf_mu_wall_cell"]
    tol = 3.0 * math.hypot(a["mu_wall_err"], b["mu_wall_err"])
    return abs(gap - ngf) <= tol, gap - ngf, tol


def test_the_size_gap_is_ngfs_and_the_check_fails_on_a_zero_gap(run):
    a, b = run["thresholds"]
    ok, diff, tol = gap_agrees(a, b)
    assert ok, (a["mu_wall"], b["mu_wall"], diff, tol)
    ngf_gap = a["ngf_mu_wall_cell"] - b["ngf_mu_wall_cell"]
    assert ngf_gap > tol + 0.01, (ngf_gap, tol)      # the check has the power to see none
    flat = dict(b, mu_wall=a["mu_wall"])               # doctored: no size effect
    assert not gap_agrees(a, flat)[0]
    half = dict(b, mu_wall=a["mu_wall"] - 0.3 * ngf_gap)   # doctored: a third of NGF's
    assert not gap_agrees(a, half)[0]
