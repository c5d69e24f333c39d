"""Spec durations are in the paper's sqrt(m/P_wall) and are converted once, at load, into the
engine's d sqrt(rho_s/P_wall) (granflow.units.spec_time): a chute target of the paper's
protocol averages for 19470 sqrt(m/P_wall) of simulated time (section 4.3), a held stress
ratio of a ramp for stress.hold_time sqrt(m/P_wall), and what a run writes says which unit its
times are in."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from granflow import units
from granflow.runner.dem_point import plan_steps
from granflow.runner.ramp import hold_plan, plan_ramps
from granflow.scenes import build_scene, configuration
from granflow.spec import load_spec

ROOT = Path(__file__).resolve().parents[1]


def test_the_papers_time_unit_in_engine_units():
    # m = rho_s pi d^2 / 4 with d = rho_s = P_wall = 1: sqrt(m/P_wall) = sqrt(pi)/2
    assert units.spec_time(1.0) == pytest.approx(math.sqrt(math.pi) / 2, rel=1e-15)
    assert units.spec_time(19470.0) == pytest.approx(17254.9, abs=0.1)
    # t sqrt(m / P_wall) at another wall pressure
    assert units.spec_time(2.0, P_wall=4.0) == pytest.approx(math.sqrt(math.pi) / 2)


def test_the_unit_groups_have_one_definition_each():
    """tau_c, the time step in tau_c, the dashpot's damping and the wall speed of v_tilde
    (section 2.1, 4.1) as granflow.units defines them, for the engine's material as for the
    scenes' (granflow.dem.material.Material delegates to them)."""
    from granflow.dem.material import Material
    from granflow.scenes.base import spec_dt

    mat = Material(kn=2e4, e=0.3)
    tc = math.sqrt(units.GRAIN_MASS * (math.pi**2 + math.log(0.3) ** 2) / (4.0 * 2e4))
    assert mat.tau_c() == units.tau_c(2e4, 0.3) == pytest.approx(tc, rel=1e-15)
    assert mat.dt(0.05) == 0.05 * mat.tau_c()
    spec = load_spec(ROOT / "experiments" / "annular.toml", overrides={"run.dt_over_tau_c": 0.02})
    assert spec_dt(spec) == 0.02 * units.tau_c(float(spec.material.kn_over_P)
                                               * float(spec.loading.P_wall), spec.material.e)
    # the paper's g_n is the pair law's dashpot c(e) sqrt(m_eff k_n) at m_eff = m / 2
    le = math.log(0.3)
    assert units.g_n(2e4, 0.3) == pytest.approx(
        math.sqrt(units.GRAIN_MASS * 2e4) * -2.0 * le / math.sqrt(2.0 * (math.pi**2 + le**2)),
        rel=1e-14)
    v = units.wall_speed(0.02, 12.0, 2.0)
    assert v == pytest.approx(0.02 * 12.0 * math.sqrt(2.0 / units.GRAIN_MASS), rel=1e-15)
    assert units.v_tilde(v, 12.0, 2.0) == pytest.approx(0.02, rel=1e-15)
    # the annulus' step is the one conversion of its spec's dt_over_tau_c
    scene = build_scene(load_spec(ROOT / "experiments" / "annular.toml",
                                  overrides={"geometry.sizes": [6.0],
                                             "geometry.outer_radius_over_R": [2.0]}), 0)
    assert scene.dt == spec_dt(load_spec(ROOT / "experiments" / "annular.toml"))
    assert scene.wall_speed(0.01) == units.wall_speed(0.01, scene.R, scene.p_wall)


def test_a_chute_target_averages_19470_paper_time_units():
    spec = load_spec(ROOT / "experiments" / "chute.toml",
                     overrides={"geometry.sizes": [10.0]})
    assert spec.run.average_time == spec.run.steady_time == 19470.0     # section 4.3
    scene = build_scene(spec, 0)
    pl = plan_steps(scene, 0.45, spec.run)
    m = units.GRAIN_MASS
    # (windows are whole sampling intervals)
    tol = pl["every"] * scene.dt
    assert pl["n_average"] * scene.dt == pytest.approx(19470.0 * math.sqrt(m), abs=tol)
    assert pl["n_steady"] * scene.dt == pytest.approx(19470.0 * math.sqrt(m), abs=tol)
    # the flowing start (the prelude) too, and the estimate from the spec alone agrees
    _, prelude = scene.prelude(0.45)
    assert prelude == pytest.approx(200.0 * math.sqrt(m))
    est = configuration("chute").estimate_steps(spec, 0, 0.45)
    # (+ the light start-up servo, half the steady window, before the windows)
    assert est * scene.dt == pytest.approx((200 + 2.5 * 19470.0) * math.sqrt(m), rel=1e-3)
    # 13 % shorter than reading the spec's numbers in engine units would make it
    assert pl["n_average"] * scene.dt < 0.9 * 19470.0


def test_only_time_at_the_specs_servo_gain_counts_toward_a_chute_window():
    """The light start-up servo (granflow.runner.dem_point.STARTUP_GP_FACTOR) comes before a
    gravity-driven target's windows: the steady and averaging windows are each as long as the
    spec says at the spec's g_p, and the light phase is extra (fixed protocol and adaptive)."""
    from granflow.runner.sweep import point_plan
    from granflow.runner.dem_point import PointRun

    over = {"geometry.sizes": [10.0], "geometry.length_over_d": 20.0, "sweep.mu_wall": [0.6],
            "run.steady_time": 40.0, "run.average_time": 40.0, "run.snapshots": 20,
            "run.median_filter_width": 5, "sweep.refine_bounds": False}
    spec = load_spec(ROOT / "experiments" / "chute.toml", profile="quick", overrides=over)
    scene = build_scene(spec, 0)
    pl = point_plan(scene, 0.6, spec)
    pr = PointRun(scene, 0.6, pl)
    assert pr.light_first and pr.n_light > 0
    phases = []
    while not pr.finished:
        pr.advance(max_chunks=1)
        phases.append((pr.done_steps, pr._servo_phase))
    start = pr.n_prelude
    spec_steps = [k for k, ph in phases if ph == "spec"]
    light_end = min(spec_steps)
    # the phase recorded after an interval is the next interval's gain
    assert light_end - start == pr.n_light
    assert pr.steady_end - light_end == pl["n_steady"]
    assert pr.done_steps - pr.steady_end == pl["n_average"]
    assert all(ph == "spec" for k, ph in phases if k >= light_end)
    assert pr.result()["fixed_grain_steps"] == pr.result()["grain_steps"]

    # adaptive: the start-up ends when the pressure is held; the steady cap counts from there
    spec = load_spec(ROOT / "experiments" / "chute.toml", profile="quick",
                     overrides={**over, "run.adaptive": True})
    pl = point_plan(scene, 0.6, spec)
    pr = PointRun(scene, 0.6, pl)
    every = pl["every"]
    pr.startup_end = pr.n_prelude + 3 * every
    pr._windows_from_startup()
    assert pr.n_exposure_end == pr.startup_end + pl["n_steady"] + pl["n_average"]
    k = 3
    while pr.steady_end is None:
        k += 1
        pr.done_steps = pr.n_prelude + every * k
        # rows that never look stationary (a rising E_kin): the steady phase runs to its cap
        pr.rows.append([pr.done_steps * scene.dt, pr.done_steps, 0.6, 0.6, 1.0, 1.0, 1e-3 * k, 10.0])
        pr._adapt()
        assert k < 10000
    assert pr.steady_end - pr.startup_end == pl["n_steady"]
    assert pr.stopped["steady"] == "cap"


def test_a_ramps_hold_is_in_paper_time_units():
    spec = load_spec(ROOT / "experiments" / "annular.toml", profile="ramps")
    scene = build_scene(spec, 0)
    hp = hold_plan(scene, spec.stress)
    hold = float(spec.stress.hold_time) * math.sqrt(units.GRAIN_MASS)
    assert hp["hold_steps"] * scene.dt == pytest.approx(hold, rel=0.05)
    (task, *_) = plan_ramps(spec, {}, None)
    n = len(spec.stress.mu_applied)
    assert task["steps"] * scene.dt == pytest.approx(n * hold, rel=0.01)


def test_what_a_run_writes_names_its_time_unit(tmp_path):
    """results.json's "units" and run.log's header (a tiny --ngf-only run writes no log; the
    header is written as a run would write it)."""
    from granflow.provenance import provenance
    from granflow.runner.run import RESULT_UNITS
    from granflow.runner.runlog import write_header

    assert RESULT_UNITS["time"] == "d sqrt(rho_s/P_wall)"
    assert "1.1284 sqrt(m/P_wall)" in RESULT_UNITS["time_note"]
    log = write_header(tmp_path / "run.log", spec_text="", provenance=provenance(), cost="",
                       tasks=[], workers=1, scheduler=None, resume=False)
    text = log.read_text()
    assert "times t in d sqrt(rho_s/P_wall) (= 1.1284 sqrt(m/P_wall)" in text
    from granflow.store.names import TIME
    assert TIME == RESULT_UNITS["time"]
