"""One task of a run, whichever kind (a point, a ramp): its spec, its checkpoints, its lock.

:func:`drive_task` advances a point-like run (:class:`granflow.runner.dem_point.PointRun`,
:class:`granflow.runner.ramp.RampRun`) to its end, restoring its newest usable checkpoint from
the run store and writing one every ``checkpoint_seconds`` of wall time and on a stop;
:func:`check_lock` stops a task whose driver no longer holds the store.
"""

from __future__ import annotations

import os
import signal
import socket
import sys
import time

import numpy as np

from granflow.runner import progress
from granflow.runner.runlog import RowObserver
from granflow.spec import load_spec
from granflow.store.lock import holder, holds

#: wall-time interval between checkpoints of a running point (seconds); the environment
#: variable GRANFLOW_CHECKPOINT_SECONDS overrides it
CHECKPOINT_SECONDS = 60.0


def load_task_spec(ref: dict):
    """The spec of a task (its file, profile and overrides, as the driver loaded it)."""
    return load_spec(ref["path"], profile=ref.get("profile"), overrides=ref.get("overrides"))


def flatten_state(d: dict, prefix: str = "") -> dict:
    out = {}
    for k, v in d.items():
        if isinstance(v, dict):
            out.update(flatten_state(v, f"{prefix}{k}--"))
        else:
            out[prefix + k] = np.asarray(v)
    return out


def unflatten_state(flat: dict) -> dict:
    out: dict = {}
    for k, v in flat.items():
        parts = k.split("--")
        d = out
        for p in parts[:-1]:
            d = d.setdefault(p, {})
        d[parts[-1]] = v
    return out


class _Stop(Exception):
    """SIGTERM: checkpoint and leave (the point resumes later)."""


class Superseded(RuntimeError):
    """The driver that gave this task no longer holds the run store's lock (it ended, or died
    and another driver took the store over): the task stops without writing."""


def check_lock(task: dict) -> None:
    """Raise Superseded unless the store lock still holds the token the task was given
    (``task["lock"]``; tasks without one -- a direct call, a test -- are not checked)."""
    token = task.get("lock")
    if not token or not task.get("store"):
        return
    if not holds(task["store"], token):
        h = holder(task["store"])
        who = "no granflow run holds it" if h is None else \
            f"pid {h.get('pid')} on host {h.get('host')} holds it"
        raise Superseded(f"task {task['id']!r}: the driver that started it no longer holds "
                         f"the lock of {task['store']} ({who}); stopping without writing")


def _say_skip(task):
    def on_skip(name, where, reason):
        print(f"granflow: {task['id']}: checkpoint {name} is damaged ({where}: {reason}); "
              f"trying the one before it", file=sys.stderr, flush=True)
    return on_skip


def _process_name() -> str:
    """``host:pid`` of this process (who wrote a checkpoint, who resumed from it)."""
    return f"{socket.gethostname()}:{os.getpid()}"


def drive_task(pr, task: dict, point, *, extra=lambda: {}, on_restore=None, on_fresh=None):
    """Advance a point-like run ``pr`` to its end: restore its newest usable checkpoint from
    the store if there is one (a damaged one is skipped for the one before it), checkpoint
    every ``checkpoint_seconds`` of wall time and on Ctrl-C/SIGTERM (then raise
    KeyboardInterrupt), report progress.  With ``task["lock"]``, stop without writing
    (:class:`Superseded`) as soon as the driver no longer holds the store.

    Returns the record of where this run started: ``{"resumed_from": step}`` -- the engine
    step of the checkpoint it continued from, 0 for a fresh start -- and, when resumed,
    ``"resumed_fraction"`` (the fraction of the run the checkpoint held),
    ``"resumed_by"`` (``host:pid`` of this process) and ``"resumed_checkpoint_by"`` (that of
    the process that wrote the checkpoint; every checkpoint's extra records it as ``"by"``).
    The point's result carries it (:func:`run_task`), so a test or a user can tell a point
    that continued from one that silently started over."""
    start = {"resumed_from": 0}
    if point is not None:
        ck = point.latest_good_checkpoint(_say_skip(task))
        if ck is not None:
            state, ex = ck
            pr.restore(unflatten_state(state))
            start = {"resumed_from": int(ex.get("step", pr.eng.step)),
                     "resumed_fraction": float(pr.fraction),
                     "resumed_checkpoint_by": ex.get("by"), "resumed_by": _process_name()}
            if on_restore is not None:
                on_restore(ex)
        elif on_fresh is not None:
            on_fresh()

    def checkpoint():
        if point is not None:
            check_lock(task)
            point.write_checkpoint(flatten_state(pr.state()), {**extra(), "step": int(pr.eng.step),
                                                          "by": _process_name()})

    span = task.get("progress_span", (0.0, 1.0))
    old = None
    if hasattr(signal, "SIGTERM") and not getattr(signal.getsignal(signal.SIGTERM),
                                                  "granflow_stops", False):
        # (granflow run's own handler, executors.stop_on_signals, raises Stopped: kept)
        try:
            def _term(signum, frame):
                raise _Stop()
            old = signal.signal(signal.SIGTERM, _term)
        except ValueError:  # not the main thread (a Dask worker thread): no handler
            old = None
    interval = float(task.get("checkpoint_seconds")
                     or os.environ.get("GRANFLOW_CHECKPOINT_SECONDS") or CHECKPOINT_SECONDS)
    slice_s = min(interval, float(task.get("slice_seconds", 2.0)))
    # A stop signal (Ctrl-C, SIGTERM, SIGHUP) waits for the end of the sampling interval
    # being run: raised inside the engine's run it left the engine some steps past the
    # point's own count of its intervals, so the checkpoint resumed onto a shifted sample
    # grid (not bitwise the uninterrupted run).  The handler in place is called then.
    pending: list = []
    deferred = _defer_stops(pending)
    watch = None
    try:
        # run.log's thermo lines and the live dump (task["log"], task["dump_every"]): they
        # only read the engine after each row, so the trajectory is that of an unobserved
        # run.  (Inside the try: a stop while it starts still checkpoints.)
        watch = RowObserver(pr, task, resumed_step=int(pr.eng.step) if start["resumed_from"]
                            else None).attach()
        last = time.monotonic()
        while not pr.finished:
            # short slices for the progress display, a checkpoint every ``interval`` seconds;
            # one sampling interval at a time, a stop acted on between two
            end = time.monotonic() + slice_s
            while True:
                pr.advance(max_chunks=1)
                if pending or pr.finished or time.monotonic() >= end:
                    break
            _act_on_stop(pending, deferred)
            check_lock(task)
            progress.report(span[0] + span[1] * pr.fraction, f"step {pr.eng.step}")
            if not pr.finished and time.monotonic() - last >= interval:
                checkpoint()
                last = time.monotonic()
            _act_on_stop(pending, deferred)
    except (KeyboardInterrupt, _Stop) as exc:
        _restore(deferred)
        checkpoint()
        if watch is not None:
            watch.interrupted()
        msg = (f"point {task['id']} interrupted at step {pr.eng.step}; checkpoint written, "
               f"rerun with --resume")
        if getattr(exc, "signum", None):      # executors.Stopped: keep which signal it was
            exc.args = (msg,)
            raise
        raise KeyboardInterrupt(msg) from None
    except Superseded:
        raise
    except Exception as exc:      # (an EngineError, say: the run stops with it)
        if watch is not None:
            watch.say(f"failed at step {pr.eng.step}: {type(exc).__name__}: {exc}")
        raise
    finally:
        _restore(deferred)
        if old is not None:
            signal.signal(signal.SIGTERM, old)
    watch.finished()
    return start


def _defer_stops(pending: list) -> dict:
    """Replace the Python handlers of SIGINT, SIGTERM and SIGHUP by one that notes the signal
    in ``pending`` (main thread only; ignored or default-handled signals are left as they
    are); returns ``{signum: the handler replaced}``."""
    def note(signum, frame):
        pending.append(signum)

    replaced = {}
    for name in ("SIGINT", "SIGTERM", "SIGHUP"):
        s = getattr(signal, name, None)
        if s is None:
            continue
        try:
            h = signal.getsignal(s)
            if callable(h):
                signal.signal(s, note)
                replaced[s] = h
        except ValueError:     # not the main thread (a Dask worker thread): nothing deferred
            break
    return replaced


def _restore(replaced: dict) -> None:
    while replaced:
        s, h = replaced.popitem()
        signal.signal(s, h)


def _act_on_stop(pending: list, replaced: dict) -> None:
    """A stop noted meanwhile: the handlers back, and the first signal's handler called (it
    raises: KeyboardInterrupt, executors.Stopped, _Stop)."""
    if not pending:
        return
    signum = pending[0]
    handler = replaced.get(signum)
    _restore(replaced)
    if callable(handler):
        handler(signum, None)
    raise KeyboardInterrupt(f"stopped by signal {signum}")
