"""The chute's bounds over several packings (``sweep.bound_packings``) and the cost of the fixed
protocol beside the actual one (``fixed_grain_steps``).

Near a bound, whether a target arrests within its window is a waiting-time draw, so the
targets that decide the bounds run again from further prepared packings and each bound is
the mean over packings with their spread in its error bar."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

import granflow.api as gf
from granflow.runner import dem_job
from granflow.analysis.reduce import run_costs
from granflow.analysis.thresholds import bounds, chute_bounds, deciding_targets
from granflow.runner.sweep import listed_points, packing_task, task_spec

ROOT = Path(__file__).resolve().parents[1]
CHUTE = ROOT / "experiments" / "chute.toml"
FLOW, ARREST = 1e-2, 1e-7


def _spec(**over):
    return gf.load(CHUTE, profile="quick", overrides={"geometry.sizes": [10.0], **over})


def _res(v, ek, packing=0, ekf=None):
    r = {"id": f"s0-{v:g}" + (f"-p{packing}" if packing else ""), "index": 0, "value": v,
         "ekin": ek, "ekin_filtered": ek if ekf is None else ekf, "mu_wall": v,
         "grain_steps": 10.0, "fixed_grain_steps": 10.0}
    if packing:
        r["packing"] = packing
    return r


#: one size's packing-0 targets: arrested up to 0.44, intermittent at 0.46, flowing above
BASE = [_res(0.40, 1e-12), _res(0.44, 1e-9), _res(0.46, 3e-3), _res(0.48, 2e-2), _res(0.52, 0.2)]


def test_deciding_targets_are_the_two_around_each_bound():
    b = bounds([r["value"] for r in BASE], [r["ekin"] for r in BASE],
               [r["ekin_filtered"] for r in BASE], FLOW, ARREST)
    assert b["mu_wall_lower"] == 0.44
    assert 0.46 < b["mu_wall_upper"] < 0.48
    assert deciding_targets(b) == [0.44, 0.46, 0.48]
    # every target flows: the upper bound is open, only the smallest target decides nothing
    allflow = bounds([0.4, 0.5], [0.1, 0.2], [0.1, 0.2], FLOW, ARREST)
    assert deciding_targets(allflow) == []


def test_one_packing_gives_the_bounds_of_its_targets_with_the_bisection_resolution():
    (row,) = chute_bounds(_spec(), BASE)
    b = bounds([r["value"] for r in BASE], [r["ekin"] for r in BASE],
               [r["ekin_filtered"] for r in BASE], FLOW, ARREST)
    assert row["mu_wall_lower"] == b["mu_wall_lower"] and row["mu_wall_upper"] == b["mu_wall_upper"]
    assert row["mu_wall_lower_spread"] == 0.0
    # lower: half the spacing to the next target up; upper: half its bracket's spacing
    assert row["mu_wall_lower_err"] == pytest.approx(0.01)
    assert row["mu_wall_upper_err"] == pytest.approx(0.01)
    assert row["mu_wall"] == pytest.approx(0.5 * (b["mu_wall_lower"] + b["mu_wall_upper"]))
    assert [t["state"] for t in row["target_runs"]] == ["arrested", "arrested", "intermittent",
                                                         "flowing", "flowing"]


def test_the_bounds_pool_the_packings_with_their_spread_in_the_error():
    # packing 1 arrests at 0.46 too (lower 0.46); packing 2 does not arrest at 0.44 (lower 0.40)
    more = [_res(0.44, 1e-9, 1), _res(0.46, 1e-9, 1), _res(0.48, 2e-2, 1),
            _res(0.44, 1e-4, 2), _res(0.46, 3e-3, 2), _res(0.48, 5e-2, 2)]
    (row,) = chute_bounds(_spec(), BASE + more)
    lowers = [p["mu_wall_lower"] for p in row["packings"]]
    assert lowers == [0.44, 0.46, 0.40]
    sd = float(np.std(lowers, ddof=1))
    assert row["mu_wall_lower"] == pytest.approx(np.mean(lowers))
    assert row["mu_wall_lower_spread"] == pytest.approx(sd)
    assert row["mu_wall_lower_err"] == pytest.approx(math.hypot(0.01, sd))
    uppers = [p["mu_wall_upper"] for p in row["packings"]]
    assert len(set(uppers)) == 3              # 0.48's E_kin differs between packings
    assert row["mu_wall_upper"] == pytest.approx(np.mean(uppers))
    assert row["mu_wall_upper_err"] > row["mu_wall_upper_spread"] > 0
    assert len(row["target_runs"]) == len(BASE) + len(more)
    # the packing-0 description of the targets is unchanged by the reruns
    assert row["targets"] == [r["value"] for r in BASE]


def test_a_packing_that_leaves_a_bound_open_leaves_the_pooled_bound_open():
    more = [_res(0.44, 1e-4, 1), _res(0.46, 1e-3, 1), _res(0.48, 5e-2, 1)]
    base = [_res(0.44, 1e-9), _res(0.46, 3e-3), _res(0.48, 2e-2)]
    (row,) = chute_bounds(_spec(), base + more)
    assert row["packings"][1]["mu_wall_lower"] is None
    assert row["mu_wall_lower"] is None and row["mu_wall"] is None
    assert "packing 1" in row["message"]


def test_a_packing_task_runs_the_next_seeds_from_the_flowing_start():
    spec = _spec()
    ref = {"path": str(CHUTE), "profile": "quick", "overrides": {"geometry.sizes": [10.0]}}
    t = {"id": "s0-0.46", "index": 0, "value": 0.46, "spec_ref": ref, "warm_from": "s0-0.5",
         "keep_final": True}
    p2 = packing_task(t, 2)
    assert p2["id"] == "s0-0.46-p2" and p2["packing"] == 2
    assert "warm_from" not in p2 and "keep_final" not in p2
    assert task_spec(p2).experiment.seed == spec.experiment.seed + 2
    assert task_spec(t).experiment.seed == spec.experiment.seed


def test_more_packings_plans_the_deciding_targets_of_every_size():
    spec = _spec(**{"sweep.bound_packings": 3})
    planned = []

    def run_tasks(fn, tasks, **kw):
        planned.extend(tasks)
        return [dict(_res(t["value"], 1e-9, t["packing"])) for t in tasks]

    tasks = [{"id": r["id"], "index": 0, "value": r["value"]} for r in BASE]
    out = dem_job._more_packings(spec, tasks, list(BASE), run_tasks, None, 1, lambda m: None, None)
    assert sorted(t["id"] for t in planned) == sorted(
        f"s0-{v:g}-p{k}" for v in (0.44, 0.46, 0.48) for k in (1, 2))
    assert len(out) == len(BASE) + 6


def test_fixed_grain_steps_counts_the_listed_points_an_adaptive_run_skipped():
    spec = gf.load(ROOT / "experiments" / "planar_gravity.toml", profile="quick")
    listed = dem_job.plan_tasks(spec, {}, None)
    ids = sorted(t["id"] for t in dem_job.stored_tasks(listed))
    ran = [{"id": ids[0], "grain_steps": 100.0, "fixed_grain_steps": 400.0, "seconds": 1.0}]
    cost = run_costs(ran, listed_points(spec))
    skipped = [t for t in dem_job.stored_tasks(listed) if t["id"] != ids[0]]
    assert cost["points_not_run"] == [t["id"] for t in skipped]
    assert cost["fixed_grain_steps"] == pytest.approx(400.0 + sum(t["cost"] for t in skipped))
    assert cost["fixed_over_actual"] == pytest.approx(cost["fixed_grain_steps"] / 100.0)


def test_a_run_with_two_packings_records_each_targets_seed_and_outcome(tmp_path):
    """A real tiny chute (W = 10 d, L = 20 d, 60 + 60 time units): the deciding targets run
    again from the packing of seed + 1, which is another packing (another E_kin series), and
    results.json gives the pooled bounds, each packing's and every run's outcome and cost."""
    over = {"geometry.sizes": [10.0], "geometry.length_over_d": 20.0,
            "sweep.mu_wall": [0.3, 0.45, 0.6], "run.steady_time": 60.0, "run.average_time": 60.0,
            "run.snapshots": 30, "sweep.bound_packings": 2, "sweep.refine_bounds": False,
            "output.figures": False}
    out = tmp_path / "run"
    gf.run(gf.load(CHUTE, profile="quick", overrides=over), out, workers=1)
    res = json.loads((out / "results.json").read_text())
    (t,) = res["thresholds"]
    runs = t["target_runs"]
    again = [r for r in runs if r["packing"] == 1]
    assert again, runs
    first = {r["value"]: r for r in runs if r["packing"] == 0}
    b0 = bounds(list(first), [r["ekin"] for r in first.values()],
                [r["ekin_filtered"] for r in first.values()], FLOW, ARREST)
    assert sorted(r["value"] for r in again) == deciding_targets(b0)
    assert all(r["ekin"] != first[r["value"]]["ekin"] for r in again)
    assert [p["packing"] for p in t["packings"]] == [0, 1]
    for r in runs:
        assert r["grain_steps"] > 0 and r["fixed_grain_steps"] == r["grain_steps"]   # fixed
        assert r["stopped"] == {"steady": "fixed", "average": "fixed"}
    pts = {p["id"]: p for p in res["points"]}
    assert all(pts[r["id"]]["seed"] == 1 for r in again)
    assert res["cost"]["fixed_grain_steps"] == pytest.approx(res["cost"]["grain_steps"])
