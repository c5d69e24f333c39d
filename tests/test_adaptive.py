"""Adaptive protocols on real (tiny) points: a point ends when its answer is known, a sweep
when its plateau is; both resumable, both say why they stopped (granflow.analysis.stopping)."""

import json
import math
from pathlib import Path

import numpy as np
import pytest

import granflow.api as gf
from granflow.analysis.reduce import measured
from granflow.analysis.steadiness import PRESSURE_TOLERANCE
from granflow.analysis.stopping import MIN_ROWS
from granflow.runner.dem_point import PointRun
from granflow.runner.sweep import point_plan, warm_plan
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
    over = {**TINY, "run.adaptive": True, "run.target_error": 0.03,
            "run.adaptive_fresh_min_fraction": 0.1}
    spec, pr = _point(PG, over, 0.1)
    pr.advance()
    r = pr.result()
    assert r["stopped"]["steady"] in ("steady", "cap")
    assert r["stopped"]["average"] == "target"
    assert r["mu_wall_err"] <= over["run.target_error"]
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


def test_an_arrested_chute_stops_once_its_rest_is_confirmed():
    """A chute that comes to rest: W = 10 d in a short cell, L = 20 d, where the rough walls
    jam the flow within a few time units (docs/walls.md).  The steady phase ends "arrested"
    the first row at which E_kin has stayed below run.ekin_arrest for run.arrest_confirm_time
    (no floor, no wait for the start-up servo), and the averaging window ends "arrested" after
    the same time at rest again; the fixed protocol would run its whole windows."""
    over = {"geometry.sizes": [10.0], "geometry.length_over_d": 20.0,
            "sweep.mu_wall": [0.25], "run.adaptive": True,
            "run.steady_time": 400.0, "run.average_time": 400.0, "run.snapshots": 400,
            "run.median_filter_width": 11, "run.arrest_confirm_time": 30.0,
            "sweep.refine_bounds": False}
    spec, pr = _point(CHUTE, over, 0.25)
    pl = pr.plan
    k, every = pl["n_confirm_rows"], pl["every"]
    # the confirmation in rows: 30 sqrt(m/P_wall) of sampling intervals, rounded up
    t_row = every * pr.scene.dt / math.sqrt(math.pi / 4)       # (m = pi/4 at d = rho_s = 1)
    assert k == math.ceil(30.0 / t_row - 1e-9) and k >= 8
    pr.advance()
    r = pr.result()
    assert r["stopped"] == {"steady": "arrested", "average": "arrested"}
    assert r["ekin_filtered"] < spec.run.ekin_arrest
    ek = pr.series()["ekin"]
    quiet = ek < spec.run.ekin_arrest
    n_steady_rows = (pr.steady_end - pr.n_prelude) // every
    # the steady phase ended at the first row closing k quiet rows ...
    first = next(i for i in range(k - 1, len(ek)) if quiet[i - k + 1:i + 1].all())
    assert n_steady_rows == first + 1
    # ... and the averaging window after k more, all quiet
    assert len(ek) == n_steady_rows + k and quiet[-k:].all()
    assert r["steps"] == pr.steady_end + k * every
    assert r["steps"] < 0.25 * pr.total_steps


def test_a_chute_target_near_its_threshold_averages_for_the_fixed_window():
    """A warm-started chute target (shorter steady phase) whose <E_kin> sits near ekin_flow
    averages on past its own cap until it has been at the target as long as the fixed
    protocol's steady + averaging windows ("window"); a fast flow stops at its error target.
    (The rows are synthetic: what is tested is the protocol's decision on them.)"""

    over = {"geometry.sizes": [10.0], "geometry.length_over_d": 20.0, "sweep.mu_wall": [0.5],
            "run.adaptive": True, "run.target_error": 0.1, "run.steady_time": 100.0,
            "run.average_time": 100.0, "run.snapshots": 50, "run.median_filter_width": 11,
            "sweep.refine_bounds": False}
    spec = gf.load(CHUTE, profile="quick", overrides=over)
    scene = build_scene(spec, 0)
    base = point_plan(scene, 0.5, spec)
    rng = np.random.default_rng(1)
    for level, near in ((1.5e-2, True), (0.3, False)):
        pl = warm_plan(base, 0.5)
        pr = PointRun(scene, 0.5, pl)
        every = pl["every"]
        pr.steady_end = every * 10
        pr.startup_end = 0
        pr._windows_from_startup()       # (what ending the start-up does: the time at the
        fixed_end = base["n_steady"] + base["n_average"]    # target counts from there)
        assert pr.n_exposure_end == fixed_end > pl["n_steady"] + pl["n_average"]
        k = 10
        while not pr.finished:
            k += 1
            pr.done_steps = every * k
            ke = level * rng.lognormal(-0.045, 0.3)
            pr.rows.append([pr.done_steps * scene.dt, pr.done_steps, 0.5, 0.5, 1.0, 1.0, ke, 10.0])
            pr._adapt()
            assert k < 1000
        if near:
            assert pr.stopped["average"] == "window"
            assert pr.done_steps == fixed_end
            assert pr.n_average_rows > pl["snapshots"]
        else:
            assert pr.stopped["average"] == "target"
            assert pr.n_average_rows < pl["snapshots"]


def test_an_adaptive_flowing_chute_waits_for_its_wall_pressure():
    """A flowing chute (W = 10 d, L = 40 d, mu_wall = 0.6 after the flowing start) keeps
    compacting for hundreds of time units: log E_kin looks stationary within tens, while the
    servo, following the compaction at g_p w = F_n - P_wall L (section 2.2), holds the
    pressure 2-10 % low -- and the chute's effective mu_wall (its weight is fixed) that much
    high.  The light start-up servo must last until the pressure the spec's servo would hold,
    g_p <w> / (P_wall L) from the gap's change over the last rows, is within half the pressure
    tolerance, and the steady phase wait for the pressure too; the point then averages at its
    wall pressure within the error of its window."""
    over = {"geometry.sizes": [10.0], "geometry.length_over_d": 40.0,
            "sweep.mu_wall": [0.6], "run.adaptive": True, "run.target_error": 0.0,
            "run.steady_time": 400.0, "run.average_time": 100.0, "run.snapshots": 100,
            "run.median_filter_width": 11, "sweep.refine_bounds": False}
    spec, pr = _point(CHUTE, over, 0.6)
    pr.advance()
    r = pr.result()
    assert r["ekin"] > spec.run.ekin_flow
    assert r["stopped"]["steady"] == "steady"
    s = pr.series()
    (servo,) = pr.scene.servo(pr.scene.g_p).servo.values()

    def held(end_row, g_factor):        # over the MIN_ROWS rows up to end_row
        a, b = end_row - MIN_ROWS, end_row - 1
        w = (s["gap"][b] - s["gap"][a]) / (s["t"][b] - s["t"][a])
        return g_factor * servo.g_p * w / (servo.P * servo.L)

    every = pr.plan["every"]
    start_row = (pr.startup_end - pr.n_prelude) // every
    steady_row = (pr.steady_end - pr.n_prelude) // every
    assert start_row > pr.plan["n_startup"] // every         # the start-up servo lasted
    assert abs(held(start_row, 1.0)) <= 0.5 * PRESSURE_TOLERANCE
    P = s["P_meas"][steady_row - MIN_ROWS:steady_row]     # what the steady phase waited for
    assert abs(P.mean() / servo.P - 1.0) <= 0.5 * PRESSURE_TOLERANCE
    # (the averaging window's own mean: 32 rows of a flowing chute scatter by ~5 %)
    assert abs(r["P_meas"] / servo.P - 1.0) <= 2.0 * r["P_meas_err"], (r["P_meas"],
                                                                       r["P_meas_err"])


def test_warm_chute_bisection_plans_each_target_from_the_nearest_flowing_one():
    """With run.warm_start a bisection target continues from the nearest flowing target above
    it (its final state kept for the next round); without, every target starts afresh."""
    from granflow.runner import dem_job
    from granflow.analysis.thresholds import refine_targets

    def result(v, ek):
        return {"id": f"s0-{v:g}", "index": 0, "value": v, "ekin": ek, "ekin_filtered": ek,
                "mu_wall": v}

    listed = [result(0.30, 1e-25), result(0.45, 0.02), result(0.60, 0.3)]
    base = [{"id": r["id"], "index": 0, "value": r["value"]} for r in listed]
    for warm in (True, False):
        spec = gf.load(CHUTE, profile="quick", overrides={
            "geometry.sizes": [10.0], "sweep.mu_wall": [0.30, 0.45, 0.60],
            "run.warm_start": warm})
        planned = []

        def run_tasks(fn, tasks, **kw):
            planned.extend(tasks)
            return [result(t["value"], 0.02) for t in tasks]     # every new target flows

        dem_job._refine_chute(spec, {}, "store", base, list(listed), run_tasks, None, 1,
                              lambda m: None, refine_targets, None, rounds=2)
        first, second = planned[0], planned[1]
        assert first["value"] == 0.375 and second["value"] == 0.3375
        if warm:
            assert first["warm_from"] == "s0-0.45" and first["keep_final"]
            assert second["warm_from"] == "s0-0.375"     # the first round's target flowed
        else:
            assert "warm_from" not in first and "warm_from" not in second


def test_a_warm_chain_confirms_an_arrest_from_the_flowing_start(monkeypatch):
    """A warm-started chute target that arrests is run again from the flowing start (no warm
    state): where that run flows, the chain goes on from it; where it arrests too, the chain
    stops.  The first target (itself from the flowing start) is not run twice.  Only the
    confirmations enter the bounds; both runs stay in the results (their cost)."""
    from granflow.runner import sweep
    from granflow.runner.dem_job import point_flags
    from granflow.analysis.thresholds import chute_bounds

    arrest, flow = 1e-7, 1e-2
    # E_kin of each run: 0.46 arrests warm but flows from the flowing start; 0.40 arrests both
    ekin = {"s0-0.52": 0.05, "s0-0.46": 1e-12, "s0-0.46-flowing-start": 0.02,
            "s0-0.4": 1e-12, "s0-0.4-flowing-start": 1e-11, "s0-0.34": 1e-12}
    calls = []

    def fake(task, warm=None, keep_final=False):
        calls.append((task["id"], None if warm is None else warm["from"]))
        assert keep_final
        return {"id": task["id"], "index": 0, "value": task["value"], "size": 10.0,
                "ekin": ekin[task["id"]], "ekin_filtered": ekin[task["id"]],
                "mu_wall": task["value"], "grain_steps": 1.0,
                "warm_start": warm is not None, "_final_engine": {"from": task["id"]}}

    monkeypatch.setattr(sweep, "run_task", fake)
    pts = [{"id": sweep.point_id(0, v), "index": 0, "value": v, "grains": 1, "steps": 1,
            "cost": 1.0} for v in (0.34, 0.40, 0.46, 0.52)]
    (chain,) = sweep.chain_tasks(pts, arrest=arrest)
    assert chain["cost"] == 7.0         # the most it can cost: 4 targets, 3 of them twice
    res = sweep.run_chain(chain)["results"]
    assert calls == [("s0-0.52", None), ("s0-0.46", "s0-0.52"), ("s0-0.46-flowing-start", None),
                     ("s0-0.4", "s0-0.46-flowing-start"), ("s0-0.4-flowing-start", None)]
    by = {r["id"]: r for r in res}
    assert by["s0-0.46"]["superseded_by"] == "s0-0.46-flowing-start"
    assert by["s0-0.46-flowing-start"]["confirms"] == "s0-0.46"
    assert "0.34 were not run" in by["s0-0.4-flowing-start"]["chain_stopped"]
    assert not any("_final_engine" in r for r in res)
    used = measured(res)
    assert sorted(r["id"] for r in used) == ["s0-0.4-flowing-start", "s0-0.46-flowing-start",
                                             "s0-0.52"]

    class Run:           # what chute_bounds reads of a spec
        ekin_flow, ekin_arrest = flow, arrest

    class Spec:
        run = Run

        class geometry:
            sizes = [10.0]

    (b,) = chute_bounds(Spec, used)
    assert b["mu_wall_lower"] == 0.40 and 0.40 < b["mu_wall_upper"] <= 0.46 and b["consistent"]
    (b_all,) = chute_bounds(Spec, res)       # the superseded warm arrest would raise it
    assert b_all["mu_wall_lower"] == 0.46
    assert any("run again from the flowing start" in line and "0.46" in line
               for line in point_flags({"points": res}))


def test_warm_bisection_targets_that_arrest_are_run_again_from_the_flowing_start():
    """A bisection target warm-started from a flowing neighbour that arrests is run again
    without the warm start; the bounds then use that run, and the next round continues from it
    where it flowed."""
    from granflow.runner import dem_job
    from granflow.analysis.thresholds import refine_targets

    def result(pid, v, ek, warm_from=None):
        r = {"id": pid, "index": 0, "value": v, "ekin": ek, "ekin_filtered": ek, "mu_wall": v}
        if warm_from:
            r["warm_from"] = warm_from
        return r

    listed = [result("s0-0.3", 0.30, 1e-25), result("s0-0.45", 0.45, 0.02),
              result("s0-0.6", 0.60, 0.3)]
    base = [{"id": r["id"], "index": 0, "value": r["value"]} for r in listed]
    spec = gf.load(CHUTE, profile="quick", overrides={
        "geometry.sizes": [10.0], "sweep.mu_wall": [0.30, 0.45, 0.60], "run.warm_start": True})
    batches = []

    def run_tasks(fn, tasks, **kw):
        batches.append(tasks)
        # warm-started: arrested; from the flowing start: flowing
        return [result(t["id"], t["value"], 1e-12 if t.get("warm_from") else 0.02,
                       t.get("warm_from")) for t in tasks]

    out = dem_job._refine_chute(spec, {}, "store", base, list(listed), run_tasks, None, 1,
                                lambda m: None, refine_targets, None, rounds=2)
    assert [t["id"] for t in batches[0]] == ["s0-0.375"]
    assert batches[0][0]["warm_from"] == "s0-0.45"
    (again,) = batches[1]
    assert again["id"] == "s0-0.375-flowing-start" and "warm_from" not in again
    assert again["keep_final"]
    # the second round bisects below the confirmed flowing 0.375, warm from its run
    assert batches[2][0]["value"] == 0.3375
    assert batches[2][0]["warm_from"] == "s0-0.375-flowing-start"
    warm = next(r for r in out if r["id"] == "s0-0.375")
    assert warm["superseded_by"] == "s0-0.375-flowing-start"


def test_warm_chute_chain_stops_at_arrest_and_a_target_continues_from_a_kept_state(tmp_path):
    """A W = 10 d chute in a 20 d cell jams even at mu_wall = 0.6 (docs/walls.md): with
    run.warm_start its chain stops there, the lower listed target is not run.  A task that
    continues from that point's kept final state starts without the flowing start: fewer
    steps, and it says where it started."""
    from granflow.runner.sweep import plan, run_task

    over = {"geometry.sizes": [10.0], "geometry.length_over_d": 20.0,
            "sweep.mu_wall": [0.5, 0.6], "sweep.refine_bounds": True,
            "run.warm_start": True, "run.warm_steady_fraction": 0.5,
            "run.steady_time": 50.0, "run.average_time": 50.0, "run.snapshots": 50,
            "run.median_filter_width": 11, "output.figures": False}
    spec = gf.load(CHUTE, profile="quick", overrides=over)
    res = gf.run(spec, tmp_path / "run", workers=1).results
    (p6,) = res["points"]
    assert p6["value"] == 0.6 and p6["ekin_filtered"] < spec.run.ekin_arrest
    assert "the lower targets 0.5 were not run" in p6["chain_stopped"]
    ref = {"path": str(CHUTE), "profile": "quick", "overrides": over}
    (task,) = [t for t in plan(spec, ref, str(tmp_path / "run" / "store.zarr"))
               if t["value"] == 0.5]
    r = run_task(dict(task, warm_from=p6["id"]))
    assert r["warm_start"] and r["warm_from"] == p6["id"]
    assert r["steps"] < 0.5 * p6["steps"]      # no 200-unit flowing start, half the steady
    assert r["ekin_filtered"] < spec.run.ekin_arrest          # a jammed state stays jammed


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


def _synthetic_shear(reuse: bool, seed: int = 3, checkpoints=()):
    """A boundary-driven adaptive point fed synthetic rows: mu_wall relaxes from 0.5 to 0.4
    over ~12 rows (a change of speed; beyond the start-up servo's 10 rows) in white noise of
    0.03; E_kin and the wall pressure stationary.  At each row of ``checkpoints`` the point
    is checkpointed and the rest fed to a new point restored from it.  Returns the point and
    the row where the transient's offset falls below the noise."""
    over = {**TINY, "run.adaptive": True, "run.target_error": 0.004,
            "run.steady_displacement_over_d": 40.0}
    spec = gf.load(PG, profile="quick", overrides=over)
    scene = build_scene(spec, 0)
    pl = warm_plan(point_plan(scene, 0.1, spec), 1.0)      # (the warm floors, the whole cap)
    pr = PointRun(scene, 0.1, pl)
    pr._reuse = reuse
    every, p = pl["every"], float(scene.p_wall)
    rng = np.random.default_rng(seed)
    k = 0
    while not pr.finished:
        k += 1
        if k in checkpoints:
            st = pr.state()
            pr = PointRun(scene, 0.1, pl)
            pr._reuse = reuse
            pr.restore(st)
        pr.done_steps = every * k
        mu = 0.4 + 0.1 * np.exp(-k / 12.0) + 0.03 * rng.standard_normal()
        P = p * (1.0 + 0.01 * rng.standard_normal())
        ke = 1e-3 * (1.0 + 0.1 * rng.standard_normal())
        pr.rows.append([pr.done_steps * scene.dt, pr.done_steps, mu, mu * P, P, P, ke, 12.0])
        if pr.averaging or (reuse and pr.steady_end is None and pr.startup_end is not None):
            pr.sampler.frames.append(np.zeros((pr.sampler.n, len(pr.sampler.components))))
            pr.sampler.times.append(pr.done_steps * scene.dt)
        pr._adapt()
        assert k < 10000
    return pr, int(np.ceil(12.0 * np.log(0.1 / 0.03)))


def test_an_adaptive_point_averages_from_the_mser_cut_of_its_steady_phase():
    """Once its series are stationary, a boundary-driven point's steady rows after their MSER
    cut count in its averaging window (profile frames with them): the window leaves out the
    transient, its mean agrees with the stationary value, and the point reaches its error
    target sooner than when the steady phase is discarded."""
    with_reuse, transient = _synthetic_shear(True)
    without, _ = _synthetic_shear(False)
    for pr in (with_reuse, without):
        assert pr.stopped == {"steady": "steady", "average": "target"}
    r = with_reuse
    assert r.reused_rows > 0
    n = r.n_average_rows + r.reused_rows
    first = len(r.rows) - n                 # index of the window's first row (row k = index+1)
    assert first + 1 >= transient
    assert len(r.sampler.frames) == n
    mu = np.asarray(r.rows)[first:, 2]
    err = np.std(mu) / np.sqrt(mu.size)
    assert abs(mu.mean() - 0.4) < 4 * err
    assert without.reused_rows == 0
    assert r.done_steps < without.done_steps
    # checkpointed in the steady phase (profile frames kept so far) and in the averaging
    # phase (the reused rows decided): the resumed point ends where the uninterrupted one did
    end = r.steady_end // r.plan["every"]
    resumed, _ = _synthetic_shear(True, checkpoints=(end - 5, end + 1))
    assert resumed.reused_rows == r.reused_rows and resumed.done_steps == r.done_steps
    assert len(resumed.sampler.frames) == n
    assert resumed.result()["average_rows_steady"] == r.reused_rows


def test_a_fresh_boundary_driven_point_runs_its_whole_steady_window():
    """From the prepared packing a boundary-driven adaptive point runs the fixed protocol's
    steady phase (run.adaptive_fresh_min_fraction = 1: the preparation relaxes more slowly
    than a stationarity test over part of the window sees) and says so; its averaging still
    stops at the error target.  A warm-started point's floor is run.adaptive_min_fraction."""
    over = {**TINY, "run.adaptive": True, "run.target_error": 0.05}
    spec, pr = _point(PG, over, 0.1)
    assert pr.plan["n_steady_min"] == pr.plan["n_steady"]
    assert warm_plan(pr.plan, 1.0)["n_steady_min"] == pr.plan["n_steady_min_warm"] \
        < pr.plan["n_steady"]
    pr.advance()
    r = pr.result()
    assert r["stopped"] == {"steady": "fixed", "average": "target"}
    assert r["steady_steps"] == pr.plan["n_steady"] and r["average_rows_steady"] == 0
    assert r["steps"] < pr.total_steps
