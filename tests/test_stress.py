"""Stress-controlled ramps and warm-start continuation through the runner (issue 7).

Ramps: a planar shear cell under an applied shear stress mu_applied P_wall stays at rest
well below the yield stress ratio (mu_s ~ 0.27) -- the grains then carry exactly the applied
stress -- and flows well above it, where the time-averaged traction equals the applied one;
ramps resume bitwise from a checkpoint.  Warm starts: a chain of points gives the same
mu_wall as cold starts within error bars, with fewer steps, and a chain interrupted between
points continues exactly.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from granflow.analysis.reduce import stress_summary
from granflow.analysis.thresholds import ramp_bounds
from granflow.runner.ramp import RampRun, hold_plan
from granflow.spec import SpecError, load_spec

ROOT = Path(__file__).resolve().parents[1]
SHEAR = ROOT / "experiments" / "planar_shear.toml"

#: H = L = 20 d planar shear (463 grains), dt 0.05 tau_c: about 1e5 steps per 100 time units
QUICK = "quick"


def scene_and_spec(**over):
    from granflow.scenes import build_scene

    spec = load_spec(SHEAR, profile=QUICK, overrides=over)
    return build_scene(spec, 0), spec


def run_ramp(direction, values, hold=100.0, start=0.25):
    scene, spec = scene_and_spec(**{"stress.mu_applied": values, "stress.hold_time": hold})
    rr = RampRun(scene, spec.stress.mu_applied, direction, hold=hold_plan(scene, spec.stress),
                 flow_displacement=1.0, start_value=start, servo_factor=spec.stress.servo_factor)
    while not rr.finished:
        rr.advance(max_chunks=50)
    return rr


def test_spec_rejects_bad_stress_keys():
    with pytest.raises(SpecError, match="stress.mu_applied"):
        load_spec(SHEAR, overrides={"stress.mu_applied": [0.4, 0.2]})
    with pytest.raises(SpecError, match="stress.ramps"):
        load_spec(SHEAR, overrides={"stress.ramps": "sideways"})
    with pytest.raises(SpecError, match="stress.mu_applied"):
        load_spec(ROOT / "experiments" / "chute.toml", overrides={"stress.mu_applied": [0.3]})
    with pytest.raises(SpecError, match="run.warm_steady_fraction"):
        load_spec(SHEAR, overrides={"run.warm_steady_fraction": 0.0})


def test_ramp_down_flows_above_and_arrests_below_the_yield_stress():
    """From a slow flowing start (v_tilde 0.04; a fast flow at L = H = 20 d carries so much
    momentum that a stress deficit of ~0.15 P needs hundreds of time units to stop it)."""
    rr = run_ramp("down", [0.12, 0.35], hold=150.0, start=0.04)
    res = rr.result()
    hi, lo = res["steps_held"]
    assert (hi["mu_applied"], lo["mu_applied"]) == (0.35, 0.12)
    assert hi["flowing"] and not lo["flowing"]
    # flowing: the grains carry the applied stress on average (mu_meas uses the measured P)
    assert abs(hi["mu_meas"] * hi["P_meas"] - 0.35) < 4 * hi["mu_meas_err"] + 0.02
    assert hi["v_tilde"] > 0.02 and hi["ekin"] > 1e-2
    # arrested: at rest at the end of the hold, where the grains carry exactly the applied
    # traction (static force balance of the wall)
    tail = {k: v[-5:] for k, v in rr.series().items()}
    assert np.ptp(tail["travel"]) < 1e-3
    assert tail["tau_wall"].mean() == pytest.approx(0.12, rel=1e-3)
    assert tail["ekin"][-1] < 1e-6
    assert (res["bound_lo"], res["bound_hi"]) == (0.12, 0.35)


def test_ramp_up_starts_only_above_the_yield_stress():
    rr = run_ramp("up", [0.12, 0.5])
    a, b = rr.result()["steps_held"]
    assert not a["flowing"] and b["flowing"]
    assert abs(a["travel"]) < 1e-2
    assert b["travel"] > 5.0


def test_ramp_resumes_bitwise_from_a_checkpoint():
    ref = run_ramp("down", [0.12, 0.45], hold=40.0)
    scene, spec = scene_and_spec(**{"stress.mu_applied": [0.12, 0.45], "stress.hold_time": 40.0})
    hp = hold_plan(scene, spec.stress)
    rr = RampRun(scene, [0.12, 0.45], "down", hold=hp, flow_displacement=1.0, start_value=0.25,
                 servo_factor=0.1)
    rr.advance(max_chunks=27)         # past the first hold, inside the second
    st = rr.state()
    scene2, _ = scene_and_spec(**{"stress.mu_applied": [0.12, 0.45], "stress.hold_time": 40.0})
    rr2 = RampRun(scene2, [0.12, 0.45], "down", hold=hp, flow_displacement=1.0, start_value=0.25,
                  servo_factor=0.1)
    rr2.restore(st)
    while not rr2.finished:
        rr2.advance(max_chunks=50)
    assert rr2.result()["steps_held"] == ref.result()["steps_held"]
    assert np.array_equal(rr2.eng.state()["x"], ref.eng.state()["x"])


def test_ramp_bounds_and_summary_from_records():
    rec = [{"mu_applied": m, "flowing": f} for m, f in ((0.4, True), (0.3, True), (0.2, False))]
    assert ramp_bounds("down", rec) == (0.2, 0.3)
    assert ramp_bounds("up", [{"mu_applied": 0.2, "flowing": False}]) == (0.2, None)
    spec = load_spec(SHEAR, profile=QUICK)
    ramps = [{"index": 0, "direction": "down", "bound_lo": 0.2, "bound_hi": 0.24,
              "mu_threshold": 0.22},
             {"index": 0, "direction": "up", "bound_lo": 0.28, "bound_hi": 0.32,
              "mu_threshold": 0.30}]
    mu_I = [{"I": I, "mu": 0.27 + 1.2 * I, "size": 20.0} for I in (0.02, 0.06, 0.12)]
    (row,) = stress_summary(spec, ramps, {"mu_I": mu_I})
    assert row["hysteresis"] == pytest.approx(0.08)
    assert row["hysteresis_err"] == pytest.approx(0.04)
    assert row["rate_plateau"] == pytest.approx(0.27)


# ---------------------------------------------------------------------- warm starts
WARM = {"sweep.v_tilde": [0.1, 0.25], "run.warm_steady_fraction": 0.5}


def test_warm_start_agrees_with_cold_start_with_fewer_steps(tmp_path):
    """Two wall speeds at H = 20 d, cold (each from the packing) and warm (0.1 from 0.25's
    steady state, half the steady phase): same mu_wall within error bars."""
    from granflow.runner.dem_job import run_dem

    out = {}
    for warm in (False, True):
        ov = dict(WARM, **{"run.warm_start": warm})
        spec = load_spec(SHEAR, profile=QUICK, overrides=ov)
        ref = {"path": str(SHEAR), "profile": QUICK, "overrides": ov}
        red, res = run_dem(spec, ref, tmp_path / f"w{int(warm)}", workers=1, say=lambda m: None)
        out[warm] = {r["value"]: r for r in res}
    cold, warm = out[False], out[True]
    assert not warm[0.25]["warm_start"] and warm[0.1]["warm_start"]
    c, w = cold[0.1], warm[0.1]
    assert abs(c["mu_wall"] - w["mu_wall"]) < 3 * np.hypot(c["mu_wall_err"], w["mu_wall_err"])
    assert w["steps"] < c["steps"]


def test_interrupted_chain_continues_exactly(tmp_path):
    """A chain whose first point finished before an interruption continues from that point's
    kept final state: the same results as an uninterrupted chain."""
    from granflow.runner.sweep import chain_tasks, plan, run_chain, run_task
    from granflow.store import RunStore

    ov = {"geometry.sizes": [10.0], "geometry.length_over_d": 10.0, "sweep.v_tilde": [0.1, 0.2],
          "run.dt_over_tau_c": 0.05, "run.steady_displacement_over_d": 40.0,
          "run.average_displacement_over_d": 20.0, "run.snapshots": 10, "run.warm_start": True}
    spec = load_spec(SHEAR, overrides=ov)
    ref = {"path": str(SHEAR), "profile": None, "overrides": ov}
    results = {}
    for name in ("whole", "split"):
        store = tmp_path / f"{name}.zarr"
        RunStore.create(str(store), spec.to_dict(), {})
        (chain,) = chain_tasks(plan(spec, ref, str(store)))
        if name == "split":
            run_task(chain["chain"][0], keep_final=True)     # then "interrupted"
        results[name] = run_chain(chain)["results"]
    for a, b in zip(results["whole"], results["split"]):
        assert a["mu_wall"] == b["mu_wall"] and a["steps"] == b["steps"]
    assert [r["value"] for r in results["whole"]] == [0.2, 0.1]


def test_run_with_ramps_writes_the_stress_table(tmp_path):
    """`granflow run` with stress.mu_applied: ramps next to the rate-controlled points, the
    summary in results.json, a table, the figure and the report section."""
    from granflow.cli import main

    spec_path = tmp_path / "ramps.toml"
    spec_path.write_text(SHEAR.read_text() + """
[profiles.ramps]
"geometry.sizes" = [20.0]
"geometry.length_over_d" = 20.0
"sweep.v_tilde" = [0.04, 0.1]
"run.dt_over_tau_c" = 0.05
"run.steady_displacement_over_d" = 50.0
"run.average_displacement_over_d" = 50.0
"run.snapshots" = 20
"stress.mu_applied" = [0.12, 0.5]
"stress.hold_time" = 100.0
""")
    out = tmp_path / "run"
    assert main(["run", str(spec_path), "--profile", "ramps", "--out", str(out),
                 "--workers", "1"]) == 0
    res = json.loads((out / "results.json").read_text())
    (row,) = res["stress"]
    ramps = {r["direction"]: r for r in res["ramps"]}
    assert set(ramps) == {"down", "up"}
    # up: static at 0.12, flows at 0.5; down: starts flowing at 0.5 (whether 100 time units
    # stop the flow at 0.12 depends on its momentum: the bracket says what was seen)
    assert row["startup"] == [0.12, 0.5]
    first = ramps["down"]["steps_held"][0]
    assert first["mu_applied"] == 0.5 and first["flowing"]
    assert row["cessation"] == [ramps["down"]["bound_lo"], ramps["down"]["bound_hi"]]
    assert row["rate_plateau"] == pytest.approx(
        np.polyfit([p["I"] for p in res["mu_I"]], [p["mu"] for p in res["mu_I"]], 1)[1])
    assert (out / "stress.csv").exists() and (out / "stress_ramps.png").stat().st_size > 10_000
    assert "Stress-controlled ramps" in (out / "report.md").read_text()
