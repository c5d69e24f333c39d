"""Two `granflow run` processes started at the same moment on one --out: exactly one runs,
the other stops at once (exit 2) naming the one that holds the folder's store lock, and the
folder holds the one run's files -- 20 times over, and once with DEM points and a store.

The starts are made simultaneous by a launcher (_LAUNCHER) that imports granflow once
(Taichi's import is seconds, and would spread the starts), then forks the two processes of a
round; each waits on one multiprocessing Barrier and calls granflow.cli.main the moment the
other has arrived too.  The two runs differ in one --set value, so that the folder's files
tell whose they are.
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import pytest

from granflow.store import RunStore

ROOT = Path(__file__).resolve().parents[1]
SHEAR = ROOT / "experiments" / "planar_shear.toml"

pytestmark = pytest.mark.skipif(sys.platform != "linux",
                                reason="the launcher forks after importing (Linux)")

_LAUNCHER = r"""
import json, multiprocessing as mp, os, sys
from granflow.cli import main
import granflow.runner.run          # (the slow imports, Taichi's included, before the fork)


def child(barrier, argv, log):
    fd = os.open(log, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
    os.dup2(fd, 1)
    os.dup2(fd, 2)
    barrier.wait()
    try:
        rc = main(argv)
    except SystemExit as exc:
        rc = exc.code if isinstance(exc.code, int) else 1
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(rc)


if __name__ == "__main__":
    rounds = json.loads(open(sys.argv[1]).read())
    ctx = mp.get_context("fork")
    done = []
    for r in rounds:
        barrier = ctx.Barrier(2)
        procs = [ctx.Process(target=child, args=(barrier, argv, log))
                 for argv, log in zip(r["argv"], r["logs"])]
        for p in procs:
            p.start()
        for p in procs:
            p.join(600)
        done.append({"pids": [p.pid for p in procs], "rcs": [p.exitcode for p in procs]})
    print(json.dumps(done))
"""


def _launch(tmp_path: Path, rounds: list[dict], timeout: float) -> list[dict]:
    """Run the launcher over ``rounds`` (each: the two argv and their log files); returns
    per round the two pids, exit codes and logs."""
    script = tmp_path / "launcher.py"
    script.write_text(_LAUNCHER)
    plan = tmp_path / "rounds.json"
    plan.write_text(json.dumps(rounds))
    p = subprocess.run([sys.executable, str(script), str(plan)], cwd=ROOT, capture_output=True,
                       text=True, timeout=timeout)
    assert p.returncode == 0, p.stderr[-3000:]
    done = json.loads(p.stdout.strip().splitlines()[-1])
    for r, d in zip(rounds, done):
        d["logs"] = [Path(f).read_text() for f in r["logs"]]
    return done


def _check_round(r: dict, out: Path, what: str) -> int:
    """Exactly one of the two ran (exit 0, its run said done); the other exited 2 at once
    with one line naming the winner as the holder of the store lock, having started
    nothing.  Returns the index of the winner."""
    rcs = r["rcs"]
    assert sorted(rcs) == [0, 2], (what, rcs, r["logs"])
    win = rcs.index(0)
    lose = 1 - win
    pid = r["pids"][win]
    assert "] done in " in r["logs"][win], (what, r["logs"][win][-2000:])
    err = [ln for ln in r["logs"][lose].splitlines() if ln.strip()]
    assert len(err) == 1 and "Traceback" not in r["logs"][lose], (what, r["logs"][lose])
    assert err[0].startswith(f"granflow: error: --out {out}: its run store is in use by "
                             f"another granflow run (pid {pid} on host "), (what, err)
    assert f"(kill {pid})" in err[0], (what, err)
    assert not (out / "store.zarr.lock").exists()              # released by the winner
    assert not list(out.parent.glob(f".{out.name}.*"))          # no half-written results
    return win


def test_two_ngf_only_runs_started_together_20_times(tmp_path):
    """--ngf-only takes the store lock as every run does (granflow.runner.run.run_spec) and
    holds it for a fraction of a second: 20 rounds, each into a fresh --out."""
    rounds = []
    for i in range(20):
        out = tmp_path / f"run{i}"
        rounds.append({
            "out": str(out),
            "argv": [["run", str(SHEAR), "--ngf-only", "--out", str(out),
                      "--set", "output.figures=false", "--set", f"ngf.A={a}"]
                     for a in (0.5, 0.7)],
            "logs": [str(tmp_path / f"r{i}-{k}.log") for k in range(2)]})
    t0 = time.monotonic()
    done = _launch(tmp_path, rounds, timeout=600)
    assert len(done) == 20
    for i, (r, d) in enumerate(zip(rounds, done)):
        out = Path(r["out"])
        win = _check_round(d, out, f"round {i}")
        # the folder is the winner's run: its --set value, and nothing else written
        res = json.loads((out / "results.json").read_text())
        assert res["spec"]["ngf"]["A"] == (0.5, 0.7)[win], (i, win)
        assert res["overrides"] == {"output.figures": False, "ngf.A": (0.5, 0.7)[win]}
        assert sorted(p.name for p in out.iterdir()) == sorted(res["files"] +
                                                               ["spec.resolved.toml"])
    print(f"20 rounds in {time.monotonic() - t0:.1f} s")


def test_two_dem_runs_started_together(tmp_path):
    """One round with a DEM point each (different sweep values): the store holds the
    winner's spec and its point alone, finished."""
    spec = tmp_path / "tiny.toml"
    spec.write_text(SHEAR.read_text() + """
[profiles.tiny]
"geometry.sizes" = [10.0]
"geometry.length_over_d" = 10.0
"run.dt_over_tau_c" = 0.05
"run.steady_displacement_over_d" = 10.0
"run.average_displacement_over_d" = 10.0
"run.snapshots" = 10
"output.figures" = false
""")
    out = tmp_path / "run"
    values = (0.1, 0.2)
    rounds = [{"argv": [["run", str(spec), "--profile", "tiny", "--out", str(out), "--workers",
                         "1", "--set", f"sweep.v_tilde=[{v}]"] for v in values],
               "logs": [str(tmp_path / f"dem-{k}.log") for k in range(2)]}]
    (d,) = _launch(tmp_path, rounds, timeout=600)
    win = _check_round(d, out, "dem")
    st = RunStore.open(out / "store.zarr")
    assert st.points() == [f"s0-{values[win]}"]
    assert st.point(f"s0-{values[win]}").is_done
    assert st.spec["sweep"]["v_tilde"] == [values[win]]
    res = json.loads((out / "results.json").read_text())
    assert [p["id"] for p in res["points"]] == [f"s0-{values[win]}"]
    # run.log: the winner's alone
    log = (out / "run.log").read_text()
    assert f"pid {d['pids'][win]})" in log.splitlines()[0]
    assert str(d["pids"][1 - win]) not in log


def test_a_run_that_ended_between_the_check_and_the_lock_is_not_written_over(tmp_path,
                                                                             monkeypatch,
                                                                             capsys):
    """The folder is checked before the lock is taken; a run that took the lock, ran and
    ended in between (here, one run inside the other's take_lock) left its run there: the
    later one refuses once it holds the lock (an --ngf-only run, which has no store for the
    DEM sweep to find, used to write over it)."""
    import hashlib

    import granflow.runner.run as run_mod
    from granflow.cli import main

    out = tmp_path / "run"

    def argv(a):
        return ["run", str(SHEAR), "--ngf-only", "--out", str(out), "--set",
                "output.figures=false", "--set", f"ngf.A={a}"]

    real = run_mod.take_lock
    left = {}

    def another_run_first(out_dir, say):
        monkeypatch.setattr(run_mod, "take_lock", real)
        assert main(argv(0.5)) == 0
        left.update({p.name: hashlib.sha256(p.read_bytes()).hexdigest()
                     for p in out.iterdir()})
        return real(out_dir, say)

    monkeypatch.setattr(run_mod, "take_lock", another_run_first)
    capsys.readouterr()
    assert main(argv(0.7)) == 2
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.startswith("granflow:")]
    assert err == [err[-1]] and err[0].startswith(f"granflow: error: the run folder {out} "
                                                  f"holds results of a run ("), err
    assert "nothing was changed" in err[0]
    assert left and {p.name: hashlib.sha256(p.read_bytes()).hexdigest()
                     for p in out.iterdir()} == left
    assert json.loads((out / "results.json").read_text())["spec"]["ngf"]["A"] == 0.5
