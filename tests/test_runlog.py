"""run.log (granflow.runner.runlog) and the live OVITO dumps (output.dump_every,
granflow.interop.live): written as the points run, whole lines from several processes,
bitwise-neutral for the trajectory, continued exactly by a resume."""

import json
import multiprocessing as mp
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from granflow.runner.runlog import COLUMNS, append, header_line, thermo_line

ROOT = Path(__file__).resolve().parents[1]
SHEAR = ROOT / "experiments" / "planar_shear.toml"

#: a tiny planar shear point (as tests/test_runner_dem.py's)
TINY = {"geometry.sizes": [10.0], "geometry.length_over_d": 10.0, "sweep.v_tilde": [0.1],
        "run.dt_over_tau_c": 0.05, "run.steady_displacement_over_d": 20.0,
        "run.average_displacement_over_d": 20.0, "run.snapshots": 20}


def _tiny_spec(tmp_path):
    spec = tmp_path / "tiny.toml"
    spec.write_text((ROOT / "experiments" / "planar_gravity.toml").read_text() + """
[profiles.tiny]
"geometry.sizes" = [11.75]
"geometry.length_over_d" = 12.0
"geometry.height_over_d" = 12.0
"sweep.v_tilde" = [0.03, 0.1]
"run.dt_over_tau_c" = 0.1
"run.steady_displacement_over_d" = 5.0
"run.average_displacement_over_d" = 5.0
"run.snapshots" = 5
"output.figures" = false
""")
    return spec


def _thermo(log_text: str, pid: str) -> list[list[str]]:
    return [ln.split() for ln in log_text.splitlines() if ln.startswith(pid + " ")]


@pytest.fixture(scope="module")
def logged_run(tmp_path_factory):
    """`granflow run` of two tiny points with a live dump every 3 rows, watched while it
    runs.  GRANFLOW_LONG_RUN_SECONDS=0 makes it "long": without a terminal it says so and
    goes on (as a batch job must)."""
    tmp = tmp_path_factory.mktemp("runlog")
    out = tmp / "run"
    env = dict(os.environ, GRANFLOW_LONG_RUN_SECONDS="0")
    p = subprocess.Popen([sys.executable, "-m", "granflow.cli", "run", str(_tiny_spec(tmp)),
                          "--profile", "tiny", "--out", str(out), "--workers", "1",
                          "--set", "output.dump_every=3"],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, stdin=subprocess.DEVNULL,
                         text=True, env=env)
    seen_running = None            # run.log's thermo lines seen before the run had ended
    deadline = time.monotonic() + 600
    while p.poll() is None and time.monotonic() < deadline:
        log = out / "run.log"
        if seen_running is None and log.exists() and not (out / "results.json").exists():
            text = log.read_text()
            if _thermo(text, "s0-0.03"):
                seen_running = text
        time.sleep(0.02)
    stdout, stderr = p.communicate(timeout=60)
    return p.returncode, stdout, stderr, out, seen_running


def test_the_log_grows_while_the_points_run(logged_run):
    rc, stdout, stderr, out, seen = logged_run
    assert rc == 0, stderr[-2000:]
    assert seen is not None, "no thermo line in run.log before the run ended"
    assert "results.json" not in seen and "end of run" not in seen
    text = (out / "run.log").read_text()
    assert text.startswith(seen[: len(seen) // 2])         # appended to, never rewritten
    # the header: command, versions, cost, the resolved spec
    head = text.split("# ---- end of the spec ----")[0]
    for s in ("command: ", "versions: granflow ", "taichi", "cost: 2 points",
              "[experiment]", 'name = "tiny"', "dump_every = 3", 'profile: "tiny"'):
        assert s in head, s
    # per point: its start line, the column header, one thermo line per row, the result
    res = json.loads((out / "results.json").read_text())
    for pt in res["points"]:
        pid = pt["id"]
        assert f"# {pid}: start: planar_gravity, size 11.75" in text
        assert f"# {pid}: averaging from step " in text
        assert f"# {pid}: finished at step {pt['steps']}" in text
        assert f"# {pid}: result: mu_wall = {pt['mu_wall']:.4f}" in text
        rows = _thermo(text, pid)
        assert len(rows) == 10                 # 5 steady + 5 averaging sampling intervals
        assert all(len(r) == len(COLUMNS) for r in rows)
        steps = [int(r[1]) for r in rows]
        assert steps == sorted(steps) and steps[-1] == pt["steps"]
        # v_wall is the wall's measured speed: the prescribed drive
        assert float(rows[-1][3]) == pytest.approx(pt["v_wall"], rel=1e-3)
        assert all(float(r[9]) > 0 for r in rows)          # grain-steps/s
    assert text.count(header_line()) == 2
    # the end of the run closes it, and the terminal names it
    assert "# ---- end of run ----" in text and "flow thresholds (mu_wall" in text
    assert f"log:     {out}/run.log" in stdout
    # the long-run notice, without a terminal: said, no question, and the run went on
    assert "warning: this run is long" in stderr and "Start it?" not in stderr


def test_live_dump_every_third_row(logged_run):
    from granflow.interop.live import frame_offsets

    rc, _, stderr, out, _ = logged_run
    assert rc == 0, stderr[-2000:]
    res = json.loads((out / "results.json").read_text())
    text = (out / "run.log").read_text()
    for pt in res["points"]:
        path = out / "dumps" / f"{pt['id']}.lammpstrj"
        rows = [int(r[1]) for r in _thermo(text, pt["id"])]
        assert [s for _, s in frame_offsets(path)] == rows[2::3]        # rows 3, 6, 9
        body = path.read_text()
        assert body.count("ITEM: NUMBER OF ATOMS\n") == 3
        n = int(body.split("ITEM: NUMBER OF ATOMS\n")[1].split("\n")[0])
        assert n == pt["n_total"]                     # every grain, wall grains included
        assert "ITEM: ATOMS id type x y z radius mass vx vy vz omegaz" in body


def _appender(args):
    path, who, n = args
    for k in range(n):
        append(path, thermo_line([who, k, 0.1 * k, 1.0, 0.3, 1.0, 1e-3, 20.0, 3, 3e7])
               + "\n" + f"# {who}: comment {k} " + "x" * 3000)
    return who


def test_lines_of_several_processes_never_mix(tmp_path):
    """Four processes append to one log at once: every line arrives whole (each point's
    lines are written in one piece, under a lock)."""
    path = tmp_path / "run.log"
    with mp.get_context("spawn").Pool(4) as pool:
        pool.map(_appender, [(str(path), f"p{i}", 150) for i in range(4)])
    lines = path.read_text().splitlines()
    assert len(lines) == 4 * 150 * 2
    for ln in lines:
        if ln.startswith("#"):
            assert ln.endswith("x" * 3000) and ln.count("#") == 1
        else:
            assert len(ln.split()) == len(COLUMNS), ln


def test_truncating_a_dump_at_a_step(tmp_path):
    from granflow.interop.dump import write_dump_frame
    from granflow.interop.live import frame_offsets, truncate_after
    from granflow.interop.state import GrainState

    path = tmp_path / "p.lammpstrj"
    with open(path, "w") as fh:
        for step in (10, 20, 30, 40):
            write_dump_frame(fh, GrainState(x=np.zeros((2, 2)) + step, v=np.zeros((2, 2)),
                                            radius=np.full(2, 0.5), kind=np.array([0, 1]),
                                            box=((0, 5), (0, 5)), periodic=(True, False),
                                            time=0.1 * step, step=step))
        fh.write("ITEM: TIME\n4.5\nITEM: TIME")                     # a frame cut short
    assert [s for _, s in frame_offsets(path)][:4] == [10, 20, 30, 40]
    assert truncate_after(path, 25) == 2
    assert [s for _, s in frame_offsets(path)] == [10, 20]
    assert path.read_text().endswith("0 0\n")
    assert truncate_after(path, None) == 0 and not path.exists()


def run_interrupted(task, monkeypatch, at_report: int) -> None:
    """Run ``task`` and Ctrl-C it at its ``at_report``-th progress report (it checkpoints)."""
    import granflow.runner.progress as progress
    from granflow.runner.sweep import run_task

    calls = {"n": 0}
    real = progress.report

    def interrupt(fraction, message=""):
        calls["n"] += 1
        if calls["n"] == at_report:
            raise KeyboardInterrupt
        real(fraction, message)

    monkeypatch.setattr(progress, "report", interrupt)
    with pytest.raises(KeyboardInterrupt):
        run_task(task)
    monkeypatch.setattr(progress, "report", real)


def test_observed_point_is_bitwise_and_a_resume_continues_log_and_dump(tmp_path, monkeypatch,
                                                                       tiny_shear_point):
    """A point with run.log lines and a dump of every row computes bitwise what an unobserved
    point does (the session's tiny_shear_point, tests/conftest.py); interrupted and resumed,
    its dump is byte for byte the uninterrupted one's (the frames after the checkpoint cut off
    and computed again), and its log says where it resumed."""
    from granflow.runner.sweep import plan, run_task
    from granflow.spec import load_spec
    from granflow.store import RunStore

    assert tiny_shear_point["overrides"] == TINY       # the unobserved twin of this point

    def task_in(name):          # the point, observed: a run.log and a dump of every row
        ref = {"path": str(SHEAR), "profile": None, "overrides": TINY}
        spec = load_spec(SHEAR, overrides=TINY)
        folder = tmp_path / name
        folder.mkdir()
        store = folder / "store.zarr"
        RunStore.create(str(store), spec.to_dict(), {})
        (task,) = plan(spec, ref, str(store))
        task["log"] = str(folder / "run.log")
        task["dump_every"] = 1
        return task, folder

    plain, r0 = tiny_shear_point["task"], tiny_shear_point["result"]
    pf = tiny_shear_point["folder"]
    seen, sf = task_in("seen")
    r1 = run_task(seen)
    cut, cf = task_in("cut")
    cut["slice_seconds"] = 0.05
    run_interrupted(cut, monkeypatch, at_report=3)
    r2 = run_task(cut)
    for r in (r1, r2):
        assert r["mu_wall"] == r0["mu_wall"] and r["steps"] == r0["steps"]
    a = RunStore.open(str(pf / "store.zarr")).point(plain["id"]).read_series("series")
    for f in (sf, cf):
        b = RunStore.open(str(f / "store.zarr")).point(plain["id"]).read_series("series")
        for k in a:
            np.testing.assert_array_equal(a[k], b[k], err_msg=k)
    assert not (pf / "dumps").exists() and not (pf / "run.log").exists()
    d1 = (sf / "dumps" / f"{plain['id']}.lammpstrj").read_bytes()
    d2 = (cf / "dumps" / f"{plain['id']}.lammpstrj").read_bytes()
    assert d1.count(b"ITEM: TIMESTEP") == len(a["t"]) and d2 == d1
    log = (cf / "run.log").read_text()
    assert "interrupted at step" in log and "resumed from the checkpoint at step" in log
    assert log.count(f"# {plain['id']}: result:") == 1


def test_results_and_report_say_when_the_pressure_is_off(logged_run):
    """The tiny 12 d cell's servo holds the lid far above P_wall in so short a run: each
    point says so (results.json, report.md's point table, the end of the run)."""
    rc, stdout, stderr, out, _ = logged_run
    assert rc == 0, stderr[-2000:]
    res = json.loads((out / "results.json").read_text())
    for pt in res["points"]:
        assert set(pt["steady_checks"]) == {"mu_wall", "P_meas", "gap"}
        assert pt["steady"] == all(pt["steady_checks"].values())
        assert pt["P_meas_rel_dev"] == pytest.approx(pt["P_meas"] - 1.0)
        assert pt["pressure_off"] == (abs(pt["P_meas_rel_dev"]) > 0.05)
    off = [pt for pt in res["points"] if pt["pressure_off"]]
    assert off, [pt["P_meas"] for pt in res["points"]]
    report = (out / "report.md").read_text()
    assert "| steady | P_meas (off P_wall by) |" in report
    for pt in off:
        row = next(ln for ln in report.splitlines() if ln.startswith(f"| {pt['id']} |"))
        assert row.endswith(f"{pt['P_meas']:.3f} ({100 * pt['P_meas_rel_dev']:+.1f} %) **off** |")
    assert "more than 5% off P_wall: " + off[0]["id"] in stdout


def test_a_ramp_logs_each_held_step_and_its_verdict(tmp_path):
    """A stress ramp's log: which mu_applied it holds, a thermo line per row, and after each
    hold the verdict (flows / does not flow) before the next hold begins."""
    from granflow.runner.ramp import plan_ramps, run_ramp_task
    from granflow.spec import load_spec
    from granflow.store import RunStore

    over = dict(TINY, **{"stress.mu_applied": [0.3, 0.6], "stress.hold_time": 10.0,
                         "stress.ramps": "down"})
    spec = load_spec(SHEAR, overrides=over)
    store = tmp_path / "store.zarr"
    RunStore.create(str(store), spec.to_dict(), {})
    (task,) = plan_ramps(spec, {"path": str(SHEAR), "profile": None, "overrides": over},
                         str(store))
    task["log"] = str(tmp_path / "run.log")
    res = run_ramp_task(task)
    text = (tmp_path / "run.log").read_text()
    mine = [ln for ln in text.splitlines() if ln.startswith(("ramp-s0-down ", "# ramp-s0-down:"))]
    assert mine[0].startswith("# ramp-s0-down: start: planar_shear, size 10, stress ramp down")
    assert mine[-1].startswith("# ramp-s0-down: finished at step")
    held = [i for i, ln in enumerate(mine) if ": holding mu_applied = " in ln]
    said = [i for i, ln in enumerate(mine) if "flow (wall v_tilde" in ln or "flows (wall" in ln]
    assert len(held) == len(said) == len(res["steps_held"])
    for k, step in enumerate(res["steps_held"]):
        verdict = mine[said[k]]
        assert f"mu_applied = {step['mu_applied']:g} " in verdict
        assert ("flows" in verdict) == step["flowing"]
        assert held[k] < said[k] < (held[k + 1] if k + 1 < len(held) else len(mine) - 1)
    rows = [ln for ln in mine if ln.startswith("ramp-s0-down ")]
    assert len(rows) == 20 * len(res["steps_held"])           # SAMPLES_PER_HOLD each
