"""Adaptive protocols on real (tiny) points: a point ends when its answer is known, a sweep
when its plateau is; both resumable, both say why they stopped (granflow.runner.stopping)."""

import json
from pathlib import Path

import numpy as np
import pytest

import granflow.api as gf
from granflow.runner.dem_point import PointRun
from granflow.runner.sweep import point_plan
from granflow.scenes import build_scene

ROOT = Path(__file__).resolve().parents[1]
PG = ROOT / "experiments" / "planar_gravity.toml"
CHUTE = ROOT / "experiments" / "chute.toml"

#: planar shear with gravity in a 12 d cell, ~4e7 grain-steps a point at the cap
TINY = {"geometry.sizes": [11.75], "geometry.length_over_d": 12.0,
        "geometry.height_over_d": 12.0, "run.dt_over_tau_c": 0.1,
        "run.steady_displacement_over_d": 40.0, "run.average_displacement_over_d": 40.0,
        "run.snapshots": 200, "output.figures": False}


def _point(path, over, value):
    spec = gf.load(path, profile="quick", overrides=over)
    scene = build_scene(spec, 0)
    pr = PointRun(scene, value, point_plan(scene, value, spec))
    return spec, pr


def test_fixed_protocol_is_unchanged_by_the_adaptive_code():
    spec, pr = _point(PG, {**TINY, "run.steady_displacement_over_d": 4.0,
                           "run.average_displacement_over_d": 4.0, "run.snapshots": 10}, 0.1)
    pr.advance()
    r = pr.result()
    assert r["stopped"] == {"steady": "fixed", "average": "fixed"}
    assert r["steps"] == pr.total_steps and r["average_rows"] == 10


def test_an_adaptive_point_stops_at_its_error_target():
    over = {**TINY, "run.adaptive": True, "run.target_error": 0.03}
    spec, pr = _point(PG, over, 0.1)
    pr.advance()
    r = pr.result()
    assert r["stopped"]["steady"] in ("steady", "cap")
    assert r["stopped"]["average"] == "target"
    assert r["mu_wall_err"] <= 0.03
    assert r["steps"] < pr.total_steps                    # it stopped before the cap
    assert r["average_rows"] >= pr.plan["rows_average_min"]
    assert r["steady_steps"] >= pr.plan["n_steady_min"]


def test_an_adaptive_point_resumes_bitwise():
    over = {**TINY, "run.adaptive": True, "run.target_error": 0.03}
    _, ref = _point(PG, over, 0.1)
    ref.advance()
    _, a = _point(PG, over, 0.1)
    a.advance(max_chunks=len(ref.rows) - 20)             # past the steady decision
    assert a.steady_end is not None
    st = a.state()
    _, b = _point(PG, over, 0.1)
    b.restore(st)
    b.advance()
    ra, rb = ref.result(), b.result()
    assert rb["steps"] == ra["steps"] and rb["stopped"] == ra["stopped"]
    assert rb["mu_wall"] == ra["mu_wall"]


def test_an_arrested_chute_stops_early():
    """A chute that comes to rest: W = 10 d in a short cell, L = 20 d, where the rough walls
    jam the flow within a few time units (docs/walls.md).  The steady phase ends "arrested"
    at its floor and the averaging floor confirms it; the fixed protocol would run 4x longer."""
    over = {"geometry.sizes": [10.0], "geometry.length_over_d": 20.0,
            "sweep.mu_wall": [0.25], "run.adaptive": True,
            "run.steady_time": 200.0, "run.average_time": 200.0, "run.snapshots": 200,
            "run.median_filter_width": 11, "sweep.refine_bounds": False}
    spec, pr = _point(CHUTE, over, 0.25)
    pr.advance()
    r = pr.result()
    assert r["stopped"] == {"steady": "arrested", "average": "arrested"}
    assert r["ekin_filtered"] < spec.run.ekin_arrest
    assert r["steps"] < 0.5 * pr.total_steps


def test_an_adaptive_sweep_stops_once_its_plateau_is_resolved(tmp_path):
    """Planar shear on its rate-dependent branch (mu rises by ~0.1 per doubling of I) with a
    lax target (0.5): the "plateau" is resolved by the first three speeds, so the fourth,
    slowest (and dearest) one is never run, and the run says so."""
    over = {"geometry.sizes": [10.0], "geometry.length_over_d": 10.0, "run.dt_over_tau_c": 0.1,
            "run.steady_displacement_over_d": 10.0, "run.average_displacement_over_d": 10.0,
            "run.snapshots": 20, "output.figures": False,
            "sweep.v_tilde": [0.05, 0.1, 0.2, 0.4], "sweep.adaptive": True,
            "sweep.target_error": 0.5}
    spec = gf.load(ROOT / "experiments" / "planar_shear.toml", profile="quick", overrides=over)
    res = gf.run(spec, tmp_path / "run", workers=1).results
    assert sorted(p["value"] for p in res["points"]) == [0.1, 0.2, 0.4]
    assert all(p["sweep_stopped"] == "plateau" for p in res["points"])
    assert res["cost"]["points"] == 3
    assert res["cost"]["grain_steps"] == pytest.approx(sum(p["grain_steps"] for p in res["points"]))
