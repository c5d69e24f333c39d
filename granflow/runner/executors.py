"""Run a sweep's independent points: in-process, on local worker processes, or on Dask.

:func:`run_tasks` runs ``fn(task)`` for every task and returns the results in task order.
A task is a small picklable dict with at least ``"id"`` (unique) and ``"cost"`` (an estimate
in grain-steps, used for the ETA).  ``fn`` must be a picklable top-level function, and
idempotent: it resumes from its own checkpoint, so running a task again after a crash is
correct and loses at most the work since the last checkpoint.  ``fn`` may call
:func:`granflow.runner.progress.report` to report its fraction done.

Modes (``scheduler`` / ``workers``):

* ``scheduler=None, workers=1`` (default): serial, in this process, no pool.
* ``scheduler=None, workers=k>1``: ``k`` local worker processes
  (``ProcessPoolExecutor``, "spawn" start method: Taichi does not survive ``fork``).  Each
  worker gets ``GRANFLOW_THREADS`` (and ``OMP/MKL/OPENBLAS/NUMEXPR_NUM_THREADS``) =
  ``threads_per_worker``, by default ``max(1, os.cpu_count() // k)``, set before the worker
  imports anything else.  At most ``k`` tasks are in flight, submitted in task order.
  Workers ignore SIGINT (the parent handles Ctrl-C); SIGTERM raises KeyboardInterrupt in a
  running ``fn`` (so a point can checkpoint) and makes an idle worker exit.  If a worker
  process dies (segfault, OOM kill, ``os._exit``), the pool is rebuilt and the unfinished
  tasks resubmitted; the task that started and never ended is charged one crash (if none
  can be identified, every task then in flight is); more than ``retries`` crashes of one
  task -> :class:`TaskError` naming it.  An exception raised by ``fn`` is not retried.
* ``scheduler="tcp://HOST:PORT"`` (any Dask address): a ``distributed.Client`` on an
  existing cluster; one Dask task per point (``pure=False``, ``retries=retries``, key
  ``granflow-<id>-<random>``).  Dask's ``retries`` re-runs a task whose ``fn`` raised; a
  worker that dies mid-task makes the scheduler reschedule the task on another worker, up to
  ``distributed.scheduler.allowed-failures`` times (default 3) before ``KilledWorker`` ->
  :class:`TaskError`.  Because ``fn`` resumes from its checkpoint, no finished work is lost.
  An unreachable scheduler raises :class:`SchedulerUnreachable` after ``connect_timeout``.
  ``threads_per_worker``, when given, sets ``GRANFLOW_THREADS`` in the worker before ``fn``.
* ``scheduler="local:N"``: a temporary ``distributed.LocalCluster`` of ``N`` worker
  processes, one thread each (``GRANFLOW_THREADS`` = ``threads_per_worker`` or
  ``max(1, os.cpu_count() // N)``), closed at the end.  A script that uses it (or
  ``workers>1``) must guard its entry point with ``if __name__ == "__main__":``.

Stopping from outside.  :func:`stop_on_signals` (``granflow run`` uses it) turns SIGTERM and
SIGHUP to the parent -- as ``kill``, ``timeout``, a batch scheduler or a closed terminal send
them, to the parent only -- into :class:`Stopped`, a KeyboardInterrupt, so they stop the
sweep exactly as Ctrl-C does (below).  Local pool workers ignore SIGINT and SIGHUP (the
parent stops them), and watch their parent: a worker whose parent died (SIGKILL, an
out-of-memory kill) notices within ORPHAN_POLL seconds and exits at once, without writing
(``os._exit``), so it never writes into a store that a later ``--resume`` also writes into.

Ctrl-C (KeyboardInterrupt) in the parent: outstanding work is cancelled; local pool
workers running a task get SIGTERM (see above), idle ones exit, whatever is alive after
``STOP_GRACE`` (30 s) is killed, and all of them (with the progress manager, or the
LocalCluster) are joined before the KeyboardInterrupt is re-raised.  On an external Dask
cluster the futures are cancelled; a point already running keeps its worker busy until
``fn`` returns (Dask cannot stop a running task), and the workers stay up.  The same
clean-up happens when a task fails for good.

``progress`` (a :class:`granflow.runner.progress.Progress`) gets ``update`` (from
``report``; see that module for what each mode forwards) and ``done(id, summary)`` where
``summary`` is ``result["summary"]`` when the result is a dict with that key, else "".
``on_result(task, result)`` is called in the parent as each task completes.
"""

from __future__ import annotations

import contextlib
import logging
import multiprocessing as mp
import os
import queue as queue_mod
import signal
import threading
import time
import uuid
from collections import deque
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from typing import Callable, Sequence

from granflow.runner import progress as _progress

__all__ = ["run_tasks", "TaskError", "SchedulerUnreachable", "Stopped", "THREAD_ENV_VARS",
           "default_threads", "stop_on_signals"]

log = logging.getLogger("granflow.runner")

#: environment variables set to the per-worker thread count in local worker processes
THREAD_ENV_VARS = ("GRANFLOW_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS",
                   "OPENBLAS_NUM_THREADS", "NUMEXPR_NUM_THREADS")

CONNECT_TIMEOUT = 10.0   # seconds to reach a Dask scheduler
POLL = 0.25              # seconds between progress drains in the local pool
REPORT_INTERVAL = 0.5    # seconds between progress messages from one worker task


class TaskError(RuntimeError):
    """A task failed for good (raised, or its worker died too often); ``.task_id`` names it."""

    def __init__(self, task_id, message: str):
        super().__init__(message)
        self.task_id = task_id


class SchedulerUnreachable(ConnectionError):
    """The Dask scheduler did not answer within the connect timeout."""


class Stopped(KeyboardInterrupt):
    """A stop signal (SIGTERM, SIGHUP) in the parent, raised like Ctrl-C's KeyboardInterrupt;
    ``.signum`` is the signal."""

    def __init__(self, signum: int, message: str | None = None):
        self.signum = int(signum)
        super().__init__(message or f"stopped by {signal.Signals(self.signum).name}")


#: the signals :func:`stop_on_signals` turns into :class:`Stopped`
STOP_SIGNALS = tuple(getattr(signal, n) for n in ("SIGTERM", "SIGHUP") if hasattr(signal, n))


_stopping: list = []   # the signal being handled: a second one does not cut the clean-up short


def _raise_stopped(signum, frame):
    if _stopping:
        return
    _stopping.append(signum)
    raise Stopped(signum)


_raise_stopped.granflow_stops = True   # the Simulation keeps it (it checkpoints through it)


@contextlib.contextmanager
def stop_on_signals():
    """While the block runs (in the main thread; elsewhere a no-op), SIGTERM and SIGHUP
    raise :class:`Stopped` -- the sweep then stops as on Ctrl-C: points checkpoint, workers
    end, the parent exits -- instead of killing the parent alone."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    old = {}
    _stopping.clear()
    try:
        for s in STOP_SIGNALS:
            old[s] = signal.signal(s, _raise_stopped)
        yield
    finally:
        for s, h in old.items():
            signal.signal(s, h)
        _stopping.clear()


#: seconds between a worker's checks that its parent is alive
ORPHAN_POLL = 1.0
#: exit status of a worker that found its parent gone
ORPHAN_EXIT = 75


def _watch_parent(ppid: int, poll: float = ORPHAN_POLL) -> None:
    """In a worker process: a daemon thread that ends the process at once (``os._exit``, no
    clean-up, nothing written) when its parent ``ppid`` is gone -- the worker is then
    re-parented, so ``os.getppid()`` changes."""
    def watch():
        while True:
            if os.getppid() != ppid:
                os._exit(ORPHAN_EXIT)
            time.sleep(poll)

    threading.Thread(target=watch, name="granflow-parent-watch", daemon=True).start()


def default_threads(workers: int) -> int:
    """Threads per worker so that ``workers`` processes do not oversubscribe the cores."""
    return max(1, (os.cpu_count() or 1) // max(1, int(workers)))


# ----------------------------------------------------------------------------- entry point
def run_tasks(fn: Callable[[dict], dict], tasks: Sequence[dict], *, scheduler: str | None = None,
              workers: int | None = None, threads_per_worker: int | None = None,
              retries: int = 2, progress=None,
              on_result: Callable[[dict, object], None] | None = None,
              connect_timeout: float = CONNECT_TIMEOUT) -> list:
    """Run ``fn(task)`` for every task; the results in task order (see the module doc)."""
    tasks = list(tasks)
    _check_tasks(tasks)
    retries = int(retries)
    if retries < 0:
        raise ValueError(f"retries must be >= 0, got {retries}")
    if threads_per_worker is not None and int(threads_per_worker) < 1:
        raise ValueError(f"threads_per_worker must be >= 1, got {threads_per_worker}")
    if workers is not None and int(workers) < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    if scheduler is not None and workers not in (None, 1):
        raise ValueError("workers= is for local processes (scheduler=None); with a scheduler "
                         "the cluster's workers run the tasks")
    results: list = [None] * len(tasks)
    rec = _Recorder(tasks, results, progress, on_result)
    try:
        if not tasks:
            return results
        if scheduler is None:
            k = int(workers or 1)
            if k == 1:
                _run_serial(fn, tasks, threads_per_worker, rec)
            else:
                threads = int(threads_per_worker or default_threads(k))
                _run_pool(fn, tasks, k, threads, retries, rec)
        else:
            _run_dask(fn, tasks, str(scheduler), threads_per_worker, retries, rec,
                      float(connect_timeout))
        return results
    finally:
        if progress is not None:
            progress.close()


def _check_tasks(tasks) -> None:
    seen = set()
    for t in tasks:
        if not isinstance(t, dict) or "id" not in t:
            raise ValueError(f"each task must be a dict with an 'id', got {t!r}")
        if t["id"] in seen:
            raise ValueError(f"duplicate task id {t['id']!r}")
        seen.add(t["id"])


class _Recorder:
    """Stores a result and tells progress / on_result (in the parent)."""

    def __init__(self, tasks, results, progress, on_result):
        self.tasks, self.results = tasks, results
        self.progress, self.on_result = progress, on_result

    def __call__(self, i: int, result) -> None:
        self.results[i] = result
        task = self.tasks[i]
        if self.progress is not None:
            summary = result.get("summary", "") if isinstance(result, dict) else ""
            self.progress.done(task["id"], "" if summary is None else str(summary))
        if self.on_result is not None:
            self.on_result(task, result)

    def update(self, task_id, fraction, message) -> None:
        if self.progress is not None:
            self.progress.update(task_id, fraction, message)


# ----------------------------------------------------------------------------- serial
def _run_serial(fn, tasks, threads, rec: _Recorder) -> None:
    old = os.environ.get("GRANFLOW_THREADS")
    if threads is not None:
        os.environ["GRANFLOW_THREADS"] = str(int(threads))
    try:
        for i, task in enumerate(tasks):
            tid = task["id"]
            sink = (lambda f, m, tid=tid: rec.update(tid, f, m)) if rec.progress else None
            try:
                with _progress.reporting(sink):
                    result = fn(task)
            except Exception as exc:
                raise TaskError(tid, f"task {tid!r} failed: {type(exc).__name__}: {exc}") \
                    from exc
            rec(i, result)
    finally:
        if threads is not None:
            if old is None:
                os.environ.pop("GRANFLOW_THREADS", None)
            else:
                os.environ["GRANFLOW_THREADS"] = old


# ----------------------------------------------------------------------------- local pool
# The worker initializer is builtins.exec on this source, so that the thread variables are
# in the environment before the worker imports numpy (granflow.runner imports it).
# SIGINT and SIGHUP reach the workers too when a terminal signals the process group (Ctrl-C,
# hang-up): they ignore both, the parent stops them with SIGTERM (a running point
# checkpoints).  The parent watch ends a worker whose parent died.
_WORKER_INIT = """
import os, signal
os.environ.update(ENV)
signal.signal(signal.SIGINT, signal.SIG_IGN)
if hasattr(signal, "SIGHUP"):
    signal.signal(signal.SIGHUP, signal.SIG_IGN)
from granflow.runner import advice, executors
advice.apply_in_worker()
executors._watch_parent(PPID)
executors._WORKER.update(started=STARTED, ended=ENDED, busy=False)
signal.signal(signal.SIGTERM, executors._on_sigterm)
"""
_MANAGER_INIT = """
import signal
signal.signal(signal.SIGINT, signal.SIG_IGN)
if hasattr(signal, "SIGHUP"):
    signal.signal(signal.SIGHUP, signal.SIG_IGN)
from granflow.runner import executors
executors._watch_parent(PPID)
"""

# In a worker process: "started" (shared array: task index -> pid of the process that
# started it), "ended" (task index -> 1 once fn returned or raised), "busy".
_WORKER: dict = {}

STOP_GRACE = 30.0  # seconds a terminated worker gets to checkpoint before SIGKILL


def _on_sigterm(signum, frame):
    """SIGTERM in a worker: interrupt the running task (KeyboardInterrupt, so a point can
    checkpoint and the worker exits cleanly afterwards); an idle worker just exits."""
    if _WORKER.get("busy"):
        raise KeyboardInterrupt("worker process received SIGTERM")
    os._exit(128 + signal.SIGTERM)


class _QueueSink:
    """``report`` inside a worker process: throttled puts on the manager queue."""

    def __init__(self, q, task_id):
        self.q, self.task_id, self.last = q, task_id, -float("inf")

    def __call__(self, fraction, message):
        now = time.monotonic()
        if now - self.last < REPORT_INTERVAL:
            return
        self.last = now
        try:
            self.q.put((self.task_id, fraction, message))
        except Exception:
            pass


def _worker_call(fn, task, index, q):
    """Runs in a local worker process: note which process runs the task, then run it."""
    started, ended = _WORKER.get("started"), _WORKER.get("ended")
    if started is not None:
        started[index] = os.getpid()
    sink = _QueueSink(q, task["id"]) if q is not None else None
    _WORKER["busy"] = True
    try:
        with _progress.reporting(sink):
            return fn(task)
    finally:
        _WORKER["busy"] = False
        if ended is not None:
            ended[index] = 1


def _describe_exit(code) -> str:
    if code is None:
        return "exit code unknown"
    if code < 0:
        try:
            name = signal.Signals(-code).name
        except ValueError:
            name = f"signal {-code}"
        extra = " (out of memory?)" if -code == signal.SIGKILL else ""
        return f"killed by {name}{extra}"
    return f"exit code {code}"


def _pool_processes(pool) -> dict:
    # ProcessPoolExecutor keeps its worker processes in ``_processes`` (pid -> Process);
    # there is no public API to stop running workers.
    return dict(getattr(pool, "_processes", None) or {})


def _stop_pool(pool, running) -> None:
    """Stop a pool whose tasks are abandoned (error, Ctrl-C): SIGTERM the workers running
    tasks (``running()`` -> pids; a point checkpoints on it), let the idle ones exit through
    the normal shutdown, SIGKILL whatever is left after STOP_GRACE, join everything."""
    procs = _pool_processes(pool)
    thread = getattr(pool, "_executor_manager_thread", None)
    pool.shutdown(wait=False)
    signalled: set = set()
    deadline = time.monotonic() + STOP_GRACE
    while any(p.is_alive() for p in procs.values()) and time.monotonic() < deadline:
        for pid in running():    # also a task a worker picks up after the first round
            p = procs.get(pid)
            if p is not None and pid not in signalled and p.is_alive():
                p.terminate()
                signalled.add(pid)
        time.sleep(0.02)
    for p in procs.values():
        if p.is_alive():
            p.kill()
        p.join(5)
    if thread is not None:
        thread.join(10)


def _start_manager(ctx):
    """The manager process that carries the workers' progress queue (a process interrupted
    while it starts is ended)."""
    from multiprocessing.managers import SyncManager

    starting = SyncManager(ctx=ctx)
    try:
        starting.start(exec, (_MANAGER_INIT, {"PPID": os.getpid()}))
    except BaseException:        # interrupted while it starts: end its process
        proc = getattr(starting, "_process", None)
        if proc is not None and proc.is_alive():
            proc.terminate()
            proc.join(5)
        raise
    return starting


def _drain(q, rec: _Recorder) -> None:
    """Hand the workers' progress reports waiting in ``q`` to ``rec``."""
    if q is None:
        return
    while True:
        try:
            tid, f, m = q.get_nowait()
        except queue_mod.Empty:
            return
        except (OSError, EOFError):  # manager gone: progress is best-effort
            return
        rec.update(tid, f, m)


def _submit(pool, todo: deque, inflight: dict, k: int, fn, tasks, q, started, ended) -> None:
    """Submit tasks from ``todo`` until ``k`` are in flight (or the pool broke)."""
    while todo and len(inflight) < k:
        i = todo[0]
        started[i], ended[i] = 0, 0
        try:
            fut = pool.submit(_worker_call, fn, tasks[i], i, q)
        except BrokenProcessPool:
            return
        todo.popleft()
        inflight[fut] = i


def _collect(done, inflight: dict, tasks, rec: _Recorder) -> list:
    """Record the finished futures ``done`` (in task order); a task that raised raises
    TaskError.  Returns the task indices whose futures broke with the pool."""
    lost = []
    for fut in sorted(done, key=lambda f: inflight[f]):
        i = inflight.pop(fut)
        exc = fut.exception()
        if isinstance(exc, BrokenProcessPool):
            lost.append(i)
        elif exc is not None:
            tid = tasks[i]["id"]
            raise TaskError(tid, f"task {tid!r} failed: {type(exc).__name__}: "
                                 f"{exc}") from exc
        else:
            rec(i, fut.result())
    return lost


def _charge(procs: dict, lost: list, started, ended, crashes: list, last_exit: list, tasks,
            retries: int) -> None:
    """The pool broke.  The culprit: a task that started and never ended (the others were
    stopped by the pool with SIGTERM and ended); charge it, or give up on it (TaskError)
    past ``retries``."""
    culprits = [i for i in lost if started[i] and not ended[i]] or lost
    for i in culprits:
        crashes[i] += 1
        p = procs.get(started[i])
        last_exit[i] = p.exitcode if p is not None else None
    for i in culprits:
        if crashes[i] > retries:
            tid = tasks[i]["id"]
            raise TaskError(tid, f"task {tid!r}: its worker process died {crashes[i]} "
                                 f"times (last: {_describe_exit(last_exit[i])}); gave "
                                 f"up after {retries} retries")
    for i in culprits:
        log.warning("worker process died running task %r (%s); retrying (%d/%d)",
                    tasks[i]["id"], _describe_exit(last_exit[i]), crashes[i], retries)


def _run_pool(fn, tasks, k: int, threads: int, retries: int, rec: _Recorder) -> None:
    ctx = mp.get_context("spawn")
    n = len(tasks)
    env = {v: str(threads) for v in THREAD_ENV_VARS}
    started = ctx.RawArray("q", n)   # task index -> pid of the worker that started it
    ended = ctx.RawArray("b", n)     # task index -> 1 once fn returned or raised
    crashes = [0] * n
    last_exit: list = [None] * n
    todo = deque(range(n))
    inflight: dict = {}              # future -> task index
    manager = q = pool = None
    idle_breaks = 0                  # pool breaks before any task was submitted, in a row

    def running():
        return {started[i] for i in inflight.values() if started[i] and not ended[i]}

    try:
        if rec.progress is not None:
            manager = _start_manager(ctx)
            q = manager.Queue()
        while todo:
            pool = ProcessPoolExecutor(
                max_workers=k, mp_context=ctx, initializer=exec,
                initargs=(_WORKER_INIT, {"ENV": env, "STARTED": started, "ENDED": ended,
                                         "PPID": os.getpid()}))
            inflight = {}
            lost: list = []  # task indices whose futures broke with the pool
            while (todo or inflight) and not lost:
                _submit(pool, todo, inflight, k, fn, tasks, q, started, ended)
                if not inflight:       # the pool broke before anything could be submitted
                    idle_breaks += 1
                    if idle_breaks > retries + 1:
                        raise RuntimeError("the local worker pool keeps breaking before any "
                                           "task runs (do worker processes start at all?)")
                    break
                idle_breaks = 0
                done, _ = wait(list(inflight), timeout=POLL, return_when=FIRST_COMPLETED)
                _drain(q, rec)
                if any(isinstance(f.exception(), BrokenProcessPool) for f in done):
                    done, _ = wait(list(inflight))  # the rest fail at once with the pool
                    _drain(q, rec)
                lost += _collect(done, inflight, tasks, rec)
            if not lost and not inflight and not todo:
                pool.shutdown(wait=True)
                pool = None
                break
            procs = _pool_processes(pool)
            pool.shutdown(wait=True)
            pool = None
            _charge(procs, lost, started, ended, crashes, last_exit, tasks, retries)
            todo = deque(sorted(set(lost) | set(todo)))
    finally:
        if pool is not None:
            _stop_pool(pool, running)
        if manager is not None:
            manager.shutdown()


# ----------------------------------------------------------------------------- Dask
def _dask_call(fn, task, threads):
    """Runs on a Dask worker: set the DEM thread count, then run the task."""
    os.environ["GRANFLOW_THREADS"] = str(int(threads))
    return fn(task)


def _run_dask(fn, tasks, scheduler: str, threads, retries: int, rec: _Recorder,
              connect_timeout: float) -> None:
    try:
        from distributed import Client, as_completed
        from distributed.scheduler import KilledWorker
    except ImportError as exc:  # pragma: no cover - distributed is a test dependency
        raise ImportError("a scheduler needs Dask distributed: pip install "
                          "'granflow[cluster]'") from exc
    cluster = None
    if scheduler.startswith("local:"):
        try:
            nw = int(scheduler.split(":", 1)[1])
        except ValueError:
            nw = 0
        if nw < 1:
            raise ValueError(f"scheduler {scheduler!r}: expected 'local:N' with N >= 1")
        from distributed import LocalCluster

        t = int(threads or default_threads(nw))
        cluster = LocalCluster(n_workers=nw, threads_per_worker=1, processes=True,
                               dashboard_address=None,
                               env={v: str(t) for v in THREAD_ENV_VARS})
        address, threads = cluster.scheduler_address, None
    else:
        address = scheduler
    client = None
    futures: dict = {}
    try:
        try:
            client = Client(address, timeout=connect_timeout, set_as_default=False)
        except Exception as exc:
            raise SchedulerUnreachable(
                f"cannot reach the Dask scheduler at {address} within {connect_timeout:g} s "
                f"({type(exc).__name__}: {exc}). Start one with `dask scheduler` on that host "
                f"(and workers with `dask worker {address}`), or check the address and "
                f"firewall.") from None
        if not client.scheduler_info().get("workers"):
            log.warning("no Dask workers connected to %s yet; the tasks wait for "
                        "`dask worker %s`", address, address)
        for i, task in enumerate(tasks):
            key = f"granflow-{task['id']}-{uuid.uuid4().hex[:8]}"
            if threads:
                fut = client.submit(_dask_call, fn, task, int(threads), key=key, pure=False,
                                    retries=retries)
            else:
                fut = client.submit(fn, task, key=key, pure=False, retries=retries)
            futures[fut] = i
        for fut in as_completed(list(futures), loop=client.loop):
            i = futures[fut]
            tid = tasks[i]["id"]
            if fut.status == "error":
                exc = fut.exception()
                if isinstance(exc, KilledWorker):
                    import dask

                    af = dask.config.get("distributed.scheduler.allowed-failures")
                    raise TaskError(tid, f"task {tid!r}: Dask gave up after workers died while "
                                         f"running it (distributed.scheduler.allowed-failures"
                                         f" = {af}): {exc}") from exc
                raise TaskError(tid, f"task {tid!r} failed after {retries} retries: "
                                     f"{type(exc).__name__}: {exc}") from exc
            if fut.status == "cancelled":
                raise TaskError(tid, f"task {tid!r} was cancelled on the cluster")
            rec(i, fut.result())
    finally:
        if client is not None:
            pending = [f for f in futures if not f.done()]
            if pending:
                try:
                    client.cancel(pending, force=True)
                except Exception:
                    pass
            client.close()
        if cluster is not None:
            cluster.close()
