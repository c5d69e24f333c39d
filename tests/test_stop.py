"""A stopped run stops: signals to the driver only, a driver that dies, two drivers on one
store -- with real processes.

* SIGTERM, SIGHUP or SIGINT to the driver alone (as `kill`, `timeout` or a batch scheduler
  send it): the running points checkpoint, every worker process ends, the driver exits with
  128 + the signal.
* A driver killed with SIGKILL (or one whose output pipe closed): its workers notice within
  a second or two and end without writing.
* Two drivers never write into one store: the second stops with a message naming the first;
  the stale lock of a killed driver is taken over, and that is said.

The toy sweeps use tests/_executor_tasks.py (no DEM); the `granflow run` cases a reduced
planar-shear spec (two 10 d x 10 d points, --workers 2) whose points run far longer than the
test waits.
"""

from __future__ import annotations

import json
import os
import signal
import re
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from granflow.store import RunStore

TESTS = Path(__file__).resolve().parent
ROOT = TESTS.parent
SHEAR = ROOT / "experiments" / "planar_shear.toml"

pytestmark = pytest.mark.skipif(not Path("/proc/self/stat").exists(),
                                reason="process sessions are read from /proc (Linux)")


def session(sid: int) -> list[int]:
    """Pids of the processes of session ``sid`` (the driver was started as its leader)."""
    out = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                fields = (d / "stat").read_text().rsplit(")", 1)[1].split()
            except OSError:
                continue
            if int(fields[3]) == sid and fields[0] != "Z":
                out.append(int(d.name))
    return out


def wait_for(cond, timeout: float, what: str):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        v = cond()
        if v:
            return v
        time.sleep(0.1)
    pytest.fail(f"timed out after {timeout} s waiting for {what}")


def kill_session(p: subprocess.Popen) -> None:
    try:
        os.killpg(p.pid, signal.SIGKILL)
    except (ProcessLookupError, PermissionError):
        pass
    for pid in session(p.pid):
        try:
            os.kill(pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
    if p.poll() is None:
        p.wait(10)


# ----------------------------------------------------------------------------- toy sweeps
_DRIVER = """
import signal, sys
# (a suite started as a background job inherits SIGINT ignored, as the shell sets it for
# jobs run with &; this driver is sent SIGINT on purpose, so it takes Python's default)
signal.signal(signal.SIGINT, signal.default_int_handler)
sys.path.insert(0, sys.argv[1])
import _executor_tasks as T
from granflow.runner.executors import run_tasks, stop_on_signals
from granflow.runner.progress import Progress
if __name__ == "__main__":
    d, kind = sys.argv[2], sys.argv[3]
    if kind == "pendulum":   # reports progress all the time
        tasks = [dict(id=f"p{i}", cost=1, steps=10**7, every=2000, dir=d) for i in range(2)]
        fn = T.pendulum
    else:
        tasks = [dict(id=f"s{i}", cost=1, dir=d, sleep=120) for i in range(4)]
        fn = T.sleeper
    try:
        with stop_on_signals():
            run_tasks(fn, tasks, workers=2, progress=Progress(tasks, stream=sys.stderr,
                                                             min_interval=0.0))
    except KeyboardInterrupt as exc:
        print("stopped", getattr(exc, "signum", 2), flush=True)
        sys.exit(128 + getattr(exc, "signum", 2))
"""


def _env(**more) -> dict:
    # progress lines on: these tests read them (and a closed pipe needs writes to fail)
    env = {k: v for k, v in os.environ.items() if k != "GRANFLOW_QUIET"}
    env.update(more)
    return env


class Lines:
    """A process's stderr read by a thread, so that waiting for a line can time out."""

    def __init__(self, stream):
        self.lines: list[str] = []
        self._t = threading.Thread(target=self._read, args=(stream,), daemon=True)
        self._t.start()

    def _read(self, stream):
        for line in stream:
            self.lines.append(line)

    def find(self, pattern: str):
        rx = re.compile(pattern)
        return next((ln for ln in list(self.lines) if rx.search(ln)), None)

    def text(self, timeout: float = 10) -> str:
        self._t.join(timeout)
        return "".join(self.lines)


def _start_driver(tmp_path, kind="sleeper", **kw) -> subprocess.Popen:
    script = tmp_path / "driver.py"
    script.write_text(_DRIVER)
    return subprocess.Popen([sys.executable, str(script), str(TESTS), str(tmp_path), kind],
                            start_new_session=True, text=True, env=_env(), **kw)


@pytest.mark.parametrize("sig", ["SIGTERM", "SIGHUP", "SIGINT"])
def test_a_signal_to_the_driver_alone_stops_every_worker(tmp_path, sig):
    p = _start_driver(tmp_path, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL)
    try:
        wait_for(lambda: len(list(tmp_path.glob("*.pid"))) == 2, 90, "two running workers")
        workers = [int(f.read_text()) for f in tmp_path.glob("*.pid")]
        assert set(workers) <= set(session(p.pid)) and p.pid not in workers
        os.kill(p.pid, getattr(signal, sig))               # the driver only, not its group
        out, _ = p.communicate(timeout=40)
    finally:
        kill_session(p)
    signum = int(getattr(signal, sig))
    assert p.returncode == 128 + signum and out.split() == ["stopped", str(signum)]
    # the two running points were interrupted inside the task (where a point checkpoints)
    assert sorted(f.name for f in tmp_path.glob("*.interrupted")) == ["s0.interrupted",
                                                                      "s1.interrupted"]
    assert session(p.pid) == [], "processes of the stopped sweep are still alive"


def test_workers_of_a_killed_driver_end_without_writing(tmp_path):
    p = _start_driver(tmp_path, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        wait_for(lambda: len(list(tmp_path.glob("*.pid"))) == 2, 90, "two running workers")
        before = session(p.pid)
        assert len(before) >= 3                      # driver, 2 workers (+ progress manager)
        os.kill(p.pid, signal.SIGKILL)
        p.wait(10)
        t0 = time.monotonic()
        wait_for(lambda: session(p.pid) == [], 60, "the orphaned workers to end")
        noticed = time.monotonic() - t0
    finally:
        kill_session(p)
    assert noticed < 10
    # they ended at once (os._exit), not through KeyboardInterrupt: nothing written
    assert list(tmp_path.glob("*.interrupted")) == []


def test_a_closed_output_pipe_stops_the_run_and_its_workers(tmp_path):
    """`granflow run 2>&1 | head`: once the reader is gone, the driver's next progress line
    fails; the run stops as on SIGTERM instead of computing on for nobody."""
    p = _start_driver(tmp_path, "pendulum", stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        # both workers running (their checkpoint files); the driver prints progress lines
        # all the time, so once the read end is closed its next line fails (EPIPE)
        wait_for(lambda: len(list(tmp_path.glob("p*.attempts"))) == 2, 90, "two running workers")
        p.stderr.close()                              # the reader goes away
        p.wait(90)
        wait_for(lambda: session(p.pid) == [], 60, "the workers to end")
    finally:
        kill_session(p)
    assert p.returncode != 0


# ----------------------------------------------------------------------------- granflow run
TWO_LONG_POINTS = """
[profiles.long]
"geometry.sizes" = [10.0]
"geometry.length_over_d" = 10.0
"sweep.v_tilde" = [0.1, 0.2]
"run.dt_over_tau_c" = 0.05
"run.steady_displacement_over_d" = 5000.0
"run.average_displacement_over_d" = 5000.0
"run.snapshots" = 2000
"output.figures" = false
"""
POINTS = ("s0-0.1", "s0-0.2")


def _run(tmp_path, out, *more, **kw) -> subprocess.Popen:
    spec = tmp_path / "long.toml"
    if not spec.exists():
        spec.write_text(SHEAR.read_text() + TWO_LONG_POINTS)
    # no periodic checkpoints: every checkpoint below is written by a stop
    env = _env(GRANFLOW_CHECKPOINT_SECONDS="100000")
    return subprocess.Popen([sys.executable, "-m", "granflow.cli", "run", str(spec), "--profile",
                             "long", "--out", str(out), "--workers", "2", *more], cwd=ROOT,
                            env=env, start_new_session=True, text=True, stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, **kw)


def _both_points_stepping(lines: Lines, since: int = 0) -> bool:
    """Both points reported a step from inside their time loop (a progress line
    ``s0-0.1 3% step 1234``) in the lines after the first ``since``: a stop from now on is
    handled by the loop, which checkpoints.  (A stop while a point still sets up -- packing,
    store writes -- ends it without a checkpoint; a resume then starts it afresh.)"""
    seen = "".join(lines.lines[since:])
    return all(re.search(re.escape(p) + r" \d+% step \d+", seen) for p in POINTS)


def _checkpoint_steps(out: Path) -> dict:
    st = RunStore.open(out / "store.zarr")
    return {p: (st.point(p).checkpoint_info() or {}).get("step") for p in POINTS}


def test_sigterm_to_granflow_run_checkpoints_its_points_and_ends_every_worker(tmp_path):
    out = tmp_path / "run"
    a = _run(tmp_path, out)
    err = Lines(a.stderr)
    try:
        wait_for(lambda: _both_points_stepping(err), 120, "both points to step")
        assert len(session(a.pid)) >= 3
        lock = json.loads((out / "store.zarr.lock").read_text())
        assert lock["pid"] == a.pid
        # a second driver on the same store stops at once, naming the first
        b = subprocess.run([sys.executable, "-m", "granflow.cli", "run", str(tmp_path / "long.toml"),
                            "--profile", "long", "--out", str(out), "--resume"], cwd=ROOT,
                           capture_output=True, text=True, timeout=60, env=_env())
        assert b.returncode == 2 and "Traceback" not in b.stderr
        (line,) = b.stderr.strip().splitlines()
        assert f"--out {out}: its run store is in use by another granflow run (pid {a.pid} " \
            f"on host {lock['host']}" in line and f"kill {a.pid}" in line
        assert a.poll() is None
        os.kill(a.pid, signal.SIGTERM)                      # the driver alone
        a.wait(45)
    finally:
        kill_session(a)
    text = err.text()
    assert a.returncode == 128 + signal.SIGTERM, text[-3000:]
    assert text.strip().splitlines()[-1] == ("granflow: stopped by SIGTERM (the running points "
                                             "were checkpointed: continue with --resume)")
    steps = _checkpoint_steps(out)
    assert all(s is not None and s > 0 for s in steps.values()), steps   # written by the stop
    assert session(a.pid) == []
    assert not (out / "store.zarr.lock").exists() and not (out / "results.json").exists()


def test_killed_driver_leaves_no_worker_and_its_stale_lock_is_taken_over(tmp_path):
    out = tmp_path / "run"
    a = _run(tmp_path, out)
    err_a = Lines(a.stderr)
    try:
        wait_for(lambda: _both_points_stepping(err_a), 120, "both points to step")
        assert len(session(a.pid)) >= 3
        os.kill(a.pid, signal.SIGKILL)                      # kill -9 of the driver
        a.wait(10)
        wait_for(lambda: session(a.pid) == [], 60, "the orphaned workers to end")
    finally:
        kill_session(a)
    assert _checkpoint_steps(out) == {p: None for p in POINTS}    # they wrote nothing
    assert json.loads((out / "store.zarr.lock").read_text())["pid"] == a.pid   # stale
    b = _run(tmp_path, out, "--resume")
    err = Lines(b.stderr)
    try:
        line = wait_for(lambda: err.find("store lock"), 60, "the take-over message")
        assert f"took over the store lock {out / 'store.zarr.lock'}: its holder (pid {a.pid}" \
            in line and "no longer runs" in line
        assert json.loads((out / "store.zarr.lock").read_text())["pid"] == b.pid
        wait_for(lambda: _both_points_stepping(err), 120, "B's points to step")
        os.kill(b.pid, signal.SIGHUP)                       # a closed terminal, to the driver
        b.wait(60)
    finally:
        kill_session(b)
    assert b.returncode == 128 + signal.SIGHUP, err.text()[-3000:]
    # B's stop wrote them, at the step each point had reached
    steps = _checkpoint_steps(out)
    assert all(s is not None and s > 0 for s in steps.values()), steps
    assert session(b.pid) == [] and not (out / "store.zarr.lock").exists()


def test_a_task_whose_driver_lost_the_store_stops_without_writing(tmp_path, monkeypatch):
    """What a Dask task (which no signal reaches) does when its driver is gone and another
    driver took the store over: it stops at its next slice, and writes nothing."""
    import granflow.runner.progress as progress
    from granflow.runner.sweep import Superseded, plan, run_task
    from granflow.spec import load_spec
    from granflow.store import lock as store_lock

    ov = {"geometry.sizes": [10.0], "geometry.length_over_d": 10.0, "sweep.v_tilde": [0.1],
          "run.dt_over_tau_c": 0.05, "run.steady_displacement_over_d": 200.0,
          "run.average_displacement_over_d": 200.0, "run.snapshots": 20}
    spec = load_spec(SHEAR, overrides=ov)
    store = tmp_path / "store.zarr"
    RunStore.create(str(store), spec.to_dict(), {})
    (task,) = plan(spec, {"path": str(SHEAR), "profile": None, "overrides": ov}, str(store))
    mine = store_lock.acquire(store)
    task.update(lock=mine.token, slice_seconds=0.05, checkpoint_seconds=0.2)
    calls = {"n": 0}
    real = progress.report
    files = {}

    def another_driver_takes_over(fraction, message=""):
        calls["n"] += 1
        if calls["n"] == 4:
            store_lock.lock_path(store).write_text(json.dumps(
                {"pid": 1, "host": "elsewhere", "token": "another driver's"}))
            files.update(_tree(store))
        real(fraction, message)

    monkeypatch.setattr(progress, "report", another_driver_takes_over)
    with pytest.raises(Superseded, match=r"no longer holds the lock .*pid 1 on host elsewhere"
                                         r".*stopping without writing"):
        run_task(task)
    assert files and _tree(store) == files       # nothing written after the take-over
    assert not RunStore.open(store).point(task["id"]).is_done


def _tree(folder: Path) -> dict:
    return {str(p): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}
