"""A point as a simulation with writers attached (HOOMD-blue's ``Simulation`` is the model).

A *run* (:class:`Run`: a DEM point, :class:`granflow.runner.dem_point.PointRun`, or a stress
ramp, :class:`granflow.runner.ramp.RampRun`) advances its engine and measures; *writers*
(:class:`Writer`) are attached to it and record what it measured: the run store's group of
the point (:class:`granflow.runner.store_writer.StoreWriter`: snapshots, series, fields,
checkpoints, the done mark) and run.log's rows (:class:`granflow.runner.runlog.RowObserver`).
:class:`Simulation` is the one loop: it restores the run from its newest usable checkpoint,
advances it one sampling interval at a time calling the writers after each, checkpoints
every ``checkpoint_seconds`` of wall time and on a stop, and hands the result to the writers
at the end.  What a run measures never depends on its writers: they only read it.
"""

from __future__ import annotations

import os
import signal
import time
from typing import Protocol

from granflow.runner import progress
from granflow.runner.task import CHECKPOINT_SECONDS, Superseded, check_lock, process_name


class Run(Protocol):
    """What the loop needs of a run (:class:`~granflow.runner.dem_point.PointRun`,
    :class:`~granflow.runner.ramp.RampRun`).

    * ``advance(max_chunks=None, deadline=None)`` -- run *chunks* (one sampling interval
      each, which appends one row to ``rows``; a chute's prelude chunks append none) until
      ``finished``, ``max_chunks`` of them, or ``deadline`` (a ``time.monotonic()`` value)
      passed.  Between two chunks the run can be checkpointed.
    * ``finished`` -- the run has done what it was run for (its windows, its adaptive stop,
      a ramp's first change of state); ``advance`` then does nothing.  ``fraction``: how far
      it is, 0 to 1 (the progress line).
    * checkpoint -- ``state()``: a dict of arrays (engine state with contact history, series,
      counters) taken between two chunks; ``restore(state)`` continues from it bitwise as the
      uninterrupted run would.
    * ``result()`` -- once finished, the run's answers: a dict of numbers (time averages with
      error bars, checks, how it stopped) that the store and results.json keep.
      ``series()``: its rows by column (``series_names``), what the store keeps as "series".
    * ``on_snapshot`` -- set by the loop: a run that takes snapshots calls
      ``on_snapshot(run, snapshot)`` for each.
    * what writers read: ``eng`` (the engine), ``scene``, ``rows``, ``wall_seconds``,
      ``is_ramp``.
    """

    eng: object
    scene: object
    rows: list
    wall_seconds: float
    is_ramp: bool
    series_names: tuple
    on_snapshot: object

    @property
    def finished(self) -> bool: ...

    @property
    def fraction(self) -> float: ...

    def advance(self, max_chunks: int | None = None, deadline: float | None = None) -> None: ...

    def state(self) -> dict: ...

    def restore(self, state: dict) -> None: ...

    def result(self) -> dict: ...

    def series(self) -> dict: ...


class Writer:
    """Something attached to a :class:`Simulation` that records what its run measures.  Every
    hook is optional (these do nothing); the loop calls them in this order:

    * ``restore(sim)`` -- before anything runs: restore ``sim.run`` from the newest usable
      checkpoint and return that checkpoint's extra record (None: none; the first writer that
      returns one is the one resumed from);
    * ``start(sim)`` -- once restored (``sim.resumed``: that record, None for a fresh start);
    * ``snapshot(sim, snap)`` -- each snapshot the run takes; ``chunk(sim)`` -- after each
      chunk (sampling interval) advanced;
    * ``checkpoint(sim)`` -- every ``checkpoint_seconds`` of wall time, and on a stop, after
      which ``interrupted(sim)``; ``failed(sim, exc)`` -- the run raised ``exc``;
    * ``finish(sim, result)`` -- once, with the run's result (its identity and start record
      added); a writer may add what it recorded of it (the store: ``profile_frames``).
    """

    def restore(self, sim) -> dict | None:
        return None

    def start(self, sim) -> None:
        pass

    def snapshot(self, sim, snap: dict) -> None:
        pass

    def chunk(self, sim) -> None:
        pass

    def checkpoint(self, sim) -> None:
        pass

    def interrupted(self, sim) -> None:
        pass

    def failed(self, sim, exc: BaseException) -> None:
        pass

    def finish(self, sim, result: dict) -> None:
        pass


class Simulation:
    """One run of a task (``task``: its id, lock, ``checkpoint_seconds``, ``slice_seconds``,
    ``progress_span``) with its writers; ``identity``: what the result says of the task
    (id, index, ...), before the start record."""

    def __init__(self, run: Run, task: dict, writers=(), *, identity: dict | None = None):
        self.run = run
        self.task = task
        self.writers = [w for w in writers if w is not None]
        self.identity = dict(identity or {})
        self.resumed: dict | None = None
        self.start = {"resumed_from": 0}

    def _each(self, hook: str, *args) -> None:
        for w in self.writers:
            getattr(w, hook)(self, *args)

    def run_to_end(self) -> dict:
        """Advance the run to its end (resuming from its newest usable checkpoint); return its
        result.  Ctrl-C or SIGTERM checkpoints and raises KeyboardInterrupt (``executors``'
        Stopped is re-raised as it is); a driver that no longer holds the store stops the
        run without writing (:class:`Superseded`).

        The result carries the record of where the run started: ``resumed_from`` (the engine
        step of the checkpoint it continued from, 0 for a fresh start) and, when resumed,
        ``resumed_fraction`` (the fraction of the run the checkpoint held), ``resumed_by``
        (``host:pid`` of this process) and ``resumed_checkpoint_by`` (that of the process that
        wrote the checkpoint), so a test or a user can tell a point that continued from one
        that silently started over."""
        run = self.run
        run.on_snapshot = lambda _run, snap: self._each("snapshot", snap)
        self._restore()
        with _Stops() as stops:
            try:
                # (inside the try: a stop while the writers start still checkpoints)
                self._each("start")
                self._loop(stops)
            except (KeyboardInterrupt, _Stop) as exc:
                stops.release()
                self.checkpoint()
                self._each("interrupted")
                msg = (f"point {self.task['id']} interrupted at step {run.eng.step}; "
                       f"checkpoint written, rerun with --resume")
                if getattr(exc, "signum", None):      # executors.Stopped: keep which signal
                    exc.args = (msg,)
                    raise
                raise KeyboardInterrupt(msg) from None
            except Superseded:
                raise
            except Exception as exc:      # (an EngineError, say: the run stops with it)
                self._each("failed", exc)
                raise
        result = run.result()
        result.update(self.identity)
        result.update(self.start)
        self._each("finish", result)
        return result

    def _restore(self) -> None:
        for w in self.writers:
            self.resumed = w.restore(self)
            if self.resumed is not None:
                break
        ex = self.resumed
        if ex is not None:
            self.start = {"resumed_from": int(ex.get("step", self.run.eng.step)),
                          "resumed_fraction": float(self.run.fraction),
                          "resumed_checkpoint_by": ex.get("by"), "resumed_by": process_name()}

    def checkpoint(self) -> None:
        self._each("checkpoint")

    def _loop(self, stops: "_Stops") -> None:
        """Short slices for the progress display, a checkpoint every ``checkpoint_seconds``;
        one sampling interval at a time, a stop acted on between two."""
        run, task = self.run, self.task
        interval = float(task.get("checkpoint_seconds")
                         or os.environ.get("GRANFLOW_CHECKPOINT_SECONDS") or CHECKPOINT_SECONDS)
        slice_s = min(interval, float(task.get("slice_seconds", 2.0)))
        span = task.get("progress_span", (0.0, 1.0))
        last = time.monotonic()
        while not run.finished:
            end = time.monotonic() + slice_s
            while True:
                run.advance(max_chunks=1)
                self._each("chunk")
                if stops.pending or run.finished or time.monotonic() >= end:
                    break
            stops.act()
            check_lock(task)
            progress.report(span[0] + span[1] * run.fraction, f"step {run.eng.step}")
            if not run.finished and time.monotonic() - last >= interval:
                self.checkpoint()
                last = time.monotonic()
            stops.act()


# ---------------------------------------------------------------------- stop signals
class _Stop(Exception):
    """SIGTERM: checkpoint and leave (the point resumes later)."""


def _raise_stop(signum, frame):
    raise _Stop()


class _Stops:
    """The stop signals while a run advances.  SIGTERM raises :class:`_Stop` unless
    ``granflow run``'s own handler (executors.stop_on_signals, which raises Stopped) is in
    place.  Ctrl-C, SIGTERM and SIGHUP then wait for the end of the sampling interval being
    run (:meth:`act`): raised inside the engine's run they left the engine some steps past the
    point's own count of its intervals, so the checkpoint resumed onto a shifted sample grid
    (not bitwise the uninterrupted run).  Main thread only: a Dask worker thread has none."""

    def __enter__(self) -> "_Stops":
        self.old = None
        if hasattr(signal, "SIGTERM") and not getattr(signal.getsignal(signal.SIGTERM),
                                                      "granflow_stops", False):
            try:
                self.old = signal.signal(signal.SIGTERM, _raise_stop)
            except ValueError:  # not the main thread (a Dask worker thread): no handler
                self.old = None
        self.pending: list = []
        self.deferred = _defer_stops(self.pending)
        return self

    def act(self) -> None:
        _act_on_stop(self.pending, self.deferred)

    def release(self) -> None:
        """The handlers back (a stop is being acted on)."""
        _restore(self.deferred)

    def __exit__(self, *exc) -> bool:
        _restore(self.deferred)
        if self.old is not None:
            signal.signal(signal.SIGTERM, self.old)
        return False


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
