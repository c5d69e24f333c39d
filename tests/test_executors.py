"""granflow.runner.executors / progress: serial, local processes, a real Dask cluster.

The sweep points are tests/_executor_tasks.py (a checkpointing RK4 pendulum), importable by
worker processes: spawned pool workers inherit sys.path, Dask workers get PYTHONPATH.
"""

from __future__ import annotations

import io
import json
import multiprocessing as mp
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

import _executor_tasks as T
from granflow.runner.executors import SchedulerUnreachable, TaskError, run_tasks
from granflow.runner.progress import Progress, format_duration, format_table, report, reporting

TESTS = Path(__file__).resolve().parent


def _tasks(d: Path, n=4, steps=600, **extra):
    return [dict(id=f"p{i}", cost=steps, steps=steps, every=50, theta0=0.3 + 0.2 * i,
                 dir=str(d), **extra) for i in range(n)]


def _reference(tmp_path: Path, tasks):
    """The uninterrupted results, computed in-process in a fresh folder."""
    ref = [dict(t, dir=str(tmp_path / "ref")) for t in tasks]
    for t in ref:
        for k in ("die", "sleep", "after"):
            t.pop(k, None)
    return run_tasks(T.pendulum, ref)


def _no_children():
    deadline = time.monotonic() + 5
    while mp.active_children() and time.monotonic() < deadline:
        time.sleep(0.05)
    return mp.active_children() == []


# ----------------------------------------------------------------------------- serial / pool
def test_serial_and_two_processes_agree_in_task_order(tmp_path):
    serial = run_tasks(T.pendulum, _tasks(tmp_path / "s"))
    assert [r["id"] for r in serial] == ["p0", "p1", "p2", "p3"]
    assert all(r["steps"] == 600 and r["resumed_from"] == 0 for r in serial)
    assert len({r["theta"] for r in serial}) == 4

    tasks = _tasks(tmp_path / "p")
    tasks[0]["after"] = "p3"     # the first point finishes last
    order = []
    pooled = run_tasks(T.pendulum, tasks, workers=2,
                       on_result=lambda task, res: order.append(task["id"]))
    assert [r["id"] for r in pooled] == ["p0", "p1", "p2", "p3"]
    assert [(r["theta"], r["omega"]) for r in pooled] == [(r["theta"], r["omega"]) for r in serial]
    assert order[-1] == "p0" and sorted(order) == ["p0", "p1", "p2", "p3"]
    assert {r["pid"] for r in pooled} != {os.getpid()}
    assert _no_children()


def test_pool_sets_thread_variables():
    res = run_tasks(T.environment, [dict(id="a"), dict(id="b")], workers=2,
                    threads_per_worker=3)
    assert all(r["env"] == {"GRANFLOW_THREADS": "3", "OMP_NUM_THREADS": "3",
                            "OPENBLAS_NUM_THREADS": "3"} for r in res)
    assert "GRANFLOW_THREADS" not in os.environ or os.environ["GRANFLOW_THREADS"] != "3"


def test_local_worker_that_dies_is_retried_and_resumes(tmp_path):
    tasks = _tasks(tmp_path / "run")
    tasks[1].update(die="exit", die_at=300, sleep=0.3)
    res = run_tasks(T.pendulum, tasks, workers=2)
    ref = _reference(tmp_path, tasks)
    assert [(r["theta"], r["omega"]) for r in res] == [(r["theta"], r["omega"]) for r in ref]
    assert (tmp_path / "run" / "p1.died").exists()
    assert res[1]["resumed_from"] == 300           # second attempt started at the checkpoint
    attempts = (tmp_path / "run" / "p1.attempts").read_text().split("\n")[:-1]
    assert [a.split()[1] for a in attempts] == ["0", "300"]
    assert _no_children()


def test_task_that_always_kills_its_worker_gives_a_clear_error(tmp_path, caplog):
    tasks = _tasks(tmp_path, n=2, steps=200)
    tasks[0]["sleep"] = 1.0                      # still running when p1's worker dies
    tasks[1].update(die="always", die_at=100)
    with pytest.raises(TaskError, match=r"task 'p1'.*died 2 times.*exit code 4.*1 retries") as ei:
        run_tasks(T.pendulum, tasks, workers=2, retries=1)
    assert ei.value.task_id == "p1"
    assert len((tmp_path / "p1.attempts").read_text().splitlines()) == 2
    # only the task whose worker died is charged; p0 was merely resubmitted
    retried = [r.getMessage() for r in caplog.records if "retrying" in r.getMessage()]
    assert len(retried) == 1 and "'p1'" in retried[0] and "exit code 4" in retried[0]
    assert _no_children()


def test_exception_in_a_task_names_it(tmp_path):
    tasks = [dict(id="ok", dir=str(tmp_path), sleep=0), dict(id="bad")]
    with pytest.raises(TaskError, match=r"task 'bad' failed: ValueError: bad parameter in bad"):
        run_tasks(_first_ok_then_fail, tasks)
    with pytest.raises(TaskError, match="task 'bad' failed: ValueError"):
        run_tasks(T.fail, [dict(id="bad")], workers=2)
    assert _no_children()


def _first_ok_then_fail(task):
    return T.sleeper(task) if task["id"] == "ok" else T.fail(task)


def test_interrupt_stops_the_pool_without_orphans(tmp_path):
    tasks = [dict(id="quick", dir=str(tmp_path), sleep=0.0),
             dict(id="slow", dir=str(tmp_path), sleep=30.0)]

    def on_result(task, result):
        # wait until the slow point runs, then interrupt as Ctrl-C would
        deadline = time.monotonic() + 20
        while not (tmp_path / "slow.pid").exists() and time.monotonic() < deadline:
            time.sleep(0.05)
        raise KeyboardInterrupt

    t0 = time.monotonic()
    with pytest.raises(KeyboardInterrupt):
        run_tasks(T.sleeper, tasks, workers=2, on_result=on_result, progress=Progress(
            tasks, stream=io.StringIO()))
    assert time.monotonic() - t0 < 20
    slow_pid = int((tmp_path / "slow.pid").read_text())
    # the worker was stopped with SIGTERM -> KeyboardInterrupt inside the task, which could
    # checkpoint (a DEM point does) before its process exited
    assert (tmp_path / "slow.interrupted").read_text() == "checkpointed"
    with pytest.raises(ProcessLookupError):
        os.kill(slow_pid, 0)
    assert _no_children()


_CTRL_C_SCRIPT = """
import signal, sys
signal.signal(signal.SIGINT, signal.default_int_handler)  # even if launched with it ignored
sys.path.insert(0, sys.argv[1])
import _executor_tasks as T
from granflow.runner.executors import run_tasks
if __name__ == "__main__":
    tasks = [dict(id=f"s{i}", dir=sys.argv[2], sleep=60) for i in range(4)]
    try:
        run_tasks(T.sleeper, tasks, workers=2)
    except KeyboardInterrupt:
        print("re-raised", flush=True)
        raise
"""


def test_ctrl_c_to_the_process_group_leaves_no_processes(tmp_path):
    script = tmp_path / "sweep.py"
    script.write_text(_CTRL_C_SCRIPT)
    p = subprocess.Popen([sys.executable, str(script), str(TESTS), str(tmp_path)],
                         start_new_session=True, stdout=subprocess.PIPE,
                         stderr=subprocess.STDOUT, text=True)
    try:
        deadline = time.monotonic() + 30
        while len(list(tmp_path.glob("*.pid"))) < 2 and time.monotonic() < deadline:
            time.sleep(0.05)
        assert len(list(tmp_path.glob("*.pid"))) == 2, "the two workers never started"
        os.killpg(p.pid, signal.SIGINT)      # what a terminal's Ctrl-C does
        out, _ = p.communicate(timeout=30)
    finally:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait()
    assert p.returncode != 0 and "re-raised" in out and "KeyboardInterrupt" in out
    assert sorted(f.name for f in tmp_path.glob("*.interrupted")) == ["s0.interrupted",
                                                                      "s1.interrupted"]
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline:
        try:
            os.killpg(p.pid, 0)
        except ProcessLookupError:
            break
        time.sleep(0.1)
    else:
        pytest.fail("processes of the interrupted sweep are still alive")


def test_progress_reports_from_workers_and_in_process(tmp_path):
    class Rec:
        def __init__(self):
            self.updates, self.dones, self.closed = [], [], 0

        def update(self, tid, f, m=""):
            self.updates.append((tid, f, m))

        def done(self, tid, summary):
            self.dones.append((tid, summary))

        def close(self):
            self.closed += 1

    for workers in (1, 2):
        rec = Rec()
        res = run_tasks(T.pendulum, _tasks(tmp_path / str(workers), n=2, steps=200),
                        workers=workers, progress=rec)
        assert sorted(rec.dones) == [(r["id"], r["summary"]) for r in res]
        # the first report of each point (step 50 of 200) always gets through
        assert {("p0", 0.25, "step 50"), ("p1", 0.25, "step 50")} <= set(rec.updates)
        assert rec.closed == 1
    report(0.5, "nobody listens")        # a no-op outside run_tasks
    got = []
    with reporting(lambda f, m: got.append((f, m))):
        report(0.25, "x")
    assert got == [(0.25, "x")]


# ----------------------------------------------------------------------------- Dask
def _dask_exe():
    exe = Path(sys.executable).parent / "dask"
    return str(exe) if exe.exists() else "dask"


class _DaskCluster:
    """``dask scheduler`` + two ``dask worker`` subprocesses on localhost, each in its own
    process group (a worker's nanny and worker process die together)."""

    def __init__(self, tmp: Path, n_workers=2):
        pytest.importorskip("distributed")
        self.procs = []
        self.tmp = tmp
        sched_file = tmp / "scheduler.json"
        env = dict(os.environ)
        env["PYTHONPATH"] = os.pathsep.join([str(TESTS)] + [p for p in (
            env.get("PYTHONPATH", "")).split(os.pathsep) if p])
        try:
            self._start([_dask_exe(), "scheduler", "--host", "127.0.0.1", "--port", "0",
                         "--no-dashboard", "--scheduler-file", str(sched_file)], env, "sched")
            deadline = time.monotonic() + 30
            while not sched_file.exists() and time.monotonic() < deadline:
                self._check_alive()
                time.sleep(0.1)
            time.sleep(0.1)
            self.address = json.loads(sched_file.read_text())["address"]
            for k in range(n_workers):
                self._start([_dask_exe(), "worker", self.address, "--nworkers", "1",
                             "--nthreads", "1", "--no-dashboard", "--host", "127.0.0.1",
                             "--local-directory", str(tmp / f"w{k}")], env, f"worker{k}")
            from distributed import Client

            with Client(self.address, timeout=20, set_as_default=False) as c:
                c.wait_for_workers(n_workers, timeout=30)
        except BaseException:
            self.close()
            raise

    def _start(self, cmd, env, name):
        log = open(self.tmp / f"{name}.log", "w")
        self.procs.append(subprocess.Popen(cmd, env=env, stdout=log, stderr=subprocess.STDOUT,
                                           start_new_session=True))
        log.close()

    def _check_alive(self):
        for p in self.procs:
            if p.poll() is not None:
                raise RuntimeError(f"{p.args} exited: " + "".join(
                    f.read_text() for f in self.tmp.glob("*.log")))

    def close(self):
        # workers first (their nannies close them fast while the scheduler is up), then the
        # scheduler; whatever is left after that is killed, process group and all
        for batch in (self.procs[1:], self.procs[:1]):
            for p in batch:
                if p.poll() is None:
                    p.terminate()
            for p in batch:
                try:
                    p.wait(10)
                except subprocess.TimeoutExpired:
                    pass
        for p in self.procs:   # the whole group: a nanny's worker process included
            try:
                os.killpg(p.pid, signal.SIGKILL)
            except (ProcessLookupError, PermissionError):
                pass
            p.wait()

    def groups_gone(self) -> bool:
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline:
            alive = 0
            for p in self.procs:
                try:
                    os.killpg(p.pid, 0)
                    alive += 1
                except ProcessLookupError:
                    pass
            if not alive:
                return True
            time.sleep(0.1)
        return False


def test_dask_cluster_worker_killed_mid_task_resumes_from_checkpoint(tmp_path):
    cluster = _DaskCluster(tmp_path)
    try:
        tasks = _tasks(tmp_path / "run")
        tasks[2].update(die="sigkill", die_at=300, sleep=0.5)
        done = []
        prog = Progress(tasks, stream=io.StringIO(), min_interval=0.0)
        res = run_tasks(T.pendulum, tasks, scheduler=cluster.address, progress=prog,
                        on_result=lambda t, r: done.append(t["id"]))
        with pytest.raises(TaskError) as ei:      # fn raises: Dask retries, then the error
            run_tasks(T.fail, [dict(id="bad", dir=str(tmp_path / "fail"))],
                      scheduler=cluster.address, retries=1)
        failure = ei.value
    finally:
        cluster.close()
    assert cluster.groups_gone()
    ref = _reference(tmp_path, tasks)
    assert [r["id"] for r in res] == ["p0", "p1", "p2", "p3"]
    assert [(r["theta"], r["omega"]) for r in res] == [(r["theta"], r["omega"]) for r in ref]
    assert sorted(done) == ["p0", "p1", "p2", "p3"]
    run = tmp_path / "run"
    killed_pid = int((run / "p2.died").read_text())
    attempts = [a.split() for a in (run / "p2.attempts").read_text().splitlines()]
    assert attempts[0] == [str(killed_pid), "0"]
    assert [a[1] for a in attempts] == ["0", "300"]     # the retry resumed from the checkpoint
    assert res[2]["resumed_from"] == 300 and res[2]["pid"] != killed_pid
    assert prog.n_done == 4 and "p2 done: theta=" in prog.stream.getvalue()
    assert failure.task_id == "bad" and "failed after 1 retries: ValueError" in str(failure)
    assert len((tmp_path / "fail" / "bad.calls").read_text().splitlines()) == 2


def test_local_dask_cluster(tmp_path):
    pytest.importorskip("distributed")
    tasks = _tasks(tmp_path / "run", n=3, steps=200)
    res = run_tasks(T.pendulum, tasks, scheduler="local:2", threads_per_worker=2)
    ref = _reference(tmp_path, tasks)
    assert [(r["theta"], r["omega"]) for r in res] == [(r["theta"], r["omega"]) for r in ref]
    env = run_tasks(T.environment, [dict(id="e")], scheduler="local:1", threads_per_worker=3)
    assert env[0]["env"]["GRANFLOW_THREADS"] == "3" and env[0]["pid"] != os.getpid()
    assert _no_children()


def test_unreachable_scheduler_fails_fast_with_instructions():
    pytest.importorskip("distributed")
    import socket

    with socket.socket() as s:           # a port nobody listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    addr = f"tcp://127.0.0.1:{port}"
    t0 = time.monotonic()
    with pytest.raises(SchedulerUnreachable, match=r"tcp://127\.0\.0\.1:%d.*dask scheduler"
                       % port):
        run_tasks(T.pendulum, [dict(id="a", steps=1, dir="/nonexistent")], scheduler=addr,
                  connect_timeout=1.0)
    assert time.monotonic() - t0 < 10


def test_arguments_are_checked(tmp_path):
    with pytest.raises(ValueError, match="duplicate task id 'a'"):
        run_tasks(T.pendulum, [dict(id="a"), dict(id="a")])
    with pytest.raises(ValueError, match="workers= is for local processes"):
        run_tasks(T.pendulum, [dict(id="a")], scheduler="tcp://127.0.0.1:1", workers=4)
    with pytest.raises(ValueError, match="local:N"):
        run_tasks(T.pendulum, [dict(id="a")], scheduler="local:zero")
    assert run_tasks(T.pendulum, []) == []


# ----------------------------------------------------------------------------- Progress
class Clock:
    def __init__(self):
        self.t = 100.0

    def __call__(self):
        return self.t


def test_progress_eta_from_cost_weights():
    clock = Clock()
    out = io.StringIO()
    tasks = [dict(id="a", cost=100), dict(id="b", cost=300), dict(id="c", cost=600)]
    p = Progress(tasks, stream=out, min_interval=2.0, clock=clock, tty=False)
    assert p.eta() is None and p.total == 3 and p.total_cost == 1000
    p.update("b", 0.0)                   # b starts (its first report: nothing inherited)
    clock.t += 10
    p.done("a", "ok")                    # 100 cost in 10 s -> 10 / s, 900 left
    assert p.work_done() == 100 and p.rate() == pytest.approx(10.0)
    assert p.eta() == pytest.approx(90.0)
    clock.t += 10
    p.update("b", 0.5, "half")           # 250 in 20 s -> 12.5 / s, 750 left
    assert p.eta() == pytest.approx(60.0)
    clock.t += 1
    p.update("b", 0.6)                   # printed at most every 2 s: this one is not
    clock.t += 1
    p.update("b", 2.0)                   # clamped to 1
    assert p.work_done() == pytest.approx(400.0)
    p.update("zzz", 0.5)                 # unknown ids are ignored
    lines = out.getvalue().splitlines()[1:]
    assert lines == ["[1/3] a done: ok | elapsed 10s | ETA 1m30s",
                     "[1/3] b 50% half | elapsed 20s | ETA 1m00s",
                     "[1/3] b 100% | elapsed 22s | ETA 33s"]
    p.done("b", "")
    p.done("c", "last")
    assert p.eta() == 0.0 and p.n_done == 3
    p.update("c", 0.1)                   # after done: ignored
    assert out.getvalue().splitlines()[-1] == "[3/3] c done: last | elapsed 22s | ETA 0s"


def test_progress_eta_of_a_resumed_point_counts_only_fresh_work():
    """A point resumed at 77 % first reports 77 %: that share counts as done, not as this
    process's rate.  Then 4 % in 10 s leaves 19 % at 0.4 %/s: 47.5 s (counting the inherited
    share as fresh work would give 0.19 / (0.81 / 10 s) = 2.3 s)."""
    clock = Clock()
    p = Progress([dict(id="a", cost=100)], stream=io.StringIO(), clock=clock, tty=False)
    clock.t += 1
    p.update("a", 0.77)
    assert p.work_done() == pytest.approx(77.0) and p.fresh_work() == pytest.approx(0.0)
    assert p.eta() is None               # no fresh work yet: unknown, not "0s"
    clock.t += 9
    p.update("a", 0.81)
    assert p.eta() == pytest.approx(0.19 / (0.04 / 10.0))
    p.done("a")
    assert p.eta() == 0.0


def test_progress_tty_rewrites_one_line():
    clock = Clock()
    out = io.StringIO()
    p = Progress([dict(id="a", cost=1), dict(id="b", cost=1)], stream=out, clock=clock, tty=True)
    p.update("a", 0.5, "long message here")
    clock.t += 1
    p.update("a", 0.75)
    clock.t += 1
    p.done("a", "fine")
    clock.t += 1
    p.update("b", 0.1)
    p.close()
    p.close()
    s = out.getvalue()
    assert s.startswith("\r[0/2] a 50% long message here | elapsed 0s | ETA --")
    # a was first seen at 50 %: that half counts as done, not toward the rate
    second = "\r[0/2] a 75% | elapsed 1s | ETA 5s"
    assert second + " " * (len("long message here") + 1) + "\r" in s   # padded over line 1
    assert "\r[1/2] a done: fine | elapsed 2s | ETA 4s" in s
    assert s.endswith("\n") and s.count("\n") == 2


def test_format_duration():
    assert [format_duration(x) for x in (None, -1, 0, 42.4, 185, 7380, 93600)] == \
        ["--", "--", "0s", "42s", "3m05s", "2h03m", "1d02h"]


def test_table_formatting():
    rows = [dict(id="p0", size=10, mu=0.41234567, note="ok"),
            dict(id="p12", size=5, mu=None, note="resumed")]
    t = format_table(rows, ["id", ("size", "L/d"), ("mu", "mu_c", ".3f"), "note"])
    assert t.splitlines() == ["id   L/d   mu_c  note",
                              "---  ---  -----  -------",
                              "p0    10  0.412  ok",
                              "p12    5         resumed"]
    assert Progress.table([("a", 1.5e-7)], ["name", "value"]).splitlines() == \
        ["name    value", "----  -------", "a     1.5e-07"]
