"""Progress of a sweep: points done / total, the running points' fractions, elapsed, ETA.

:class:`Progress` is pure bookkeeping plus printing to a stream; the clock is injectable so
the arithmetic is testable.  The ETA weights points by their ``"cost"`` (an estimate in
grain-steps)::

    work done  = sum(cost of finished points) + sum(fraction * cost of running points)
    fresh work = work done - sum(first fraction reported * cost)   (work of this process)
    rate       = fresh work / elapsed
    ETA        = (total cost - work done) / rate          (unknown until some work is done)

A point resumed from its checkpoint first reports the fraction it resumed at: that share was
done by an earlier process, so it counts as done but not toward the rate (otherwise the ETA
after a ``--resume`` is the checkpoint's share too optimistic: "ETA 20s" for 15 minutes).
A fresh point's first report comes one sampling interval in, a negligible share.

Reporting from inside a point
-----------------------------
The function that runs a point calls :func:`report` (``report(fraction, message="")``);
:func:`granflow.runner.executors.run_tasks` routes it to the parent's ``Progress``:

* in-process (serial): directly, every call;
* local worker processes: through a ``multiprocessing`` manager queue, at most one message
  every 0.5 s per point (the parent drains it four times a second);
* Dask: not forwarded -- ``report`` is a no-op there and progress is completion-only
  (points done / total, elapsed, ETA from the finished points' costs).

Outside :func:`~granflow.runner.executors.run_tasks` (or without a ``Progress``),
:func:`report` does nothing, so point functions can call it unconditionally.

Output: on a TTY the status is one line rewritten with a carriage return (at most every
0.1 s); otherwise plain lines, at most one every ``min_interval`` seconds.  Each finished
point always prints one line of its own (``[3/10] p07 done: <summary> | elapsed .. | ETA ..``).
"""

from __future__ import annotations

import contextlib
import math
import os
import sys
import threading
import time
from typing import Callable, Iterable, Sequence

__all__ = ["Progress", "format_table", "format_duration", "report", "reporting"]

TTY_INTERVAL = 0.1  # seconds between redraws of the status line on a terminal

_local = threading.local()


def report(fraction: float, message: str = "") -> None:
    """Report the running point's progress (0..1) from inside the point's function.

    A no-op when nobody listens (no Progress, Dask workers, or outside ``run_tasks``);
    never raises.
    """
    sink = getattr(_local, "sink", None)
    if sink is None:
        return
    try:
        sink(float(fraction), str(message))
    except Exception:  # progress must never break a point
        pass


@contextlib.contextmanager
def reporting(sink: Callable[[float, str], None] | None):
    """Route :func:`report` calls made by this thread inside the block to ``sink``."""
    old = getattr(_local, "sink", None)
    _local.sink = sink
    try:
        yield
    finally:
        _local.sink = old


#: share of a sweep's cost that must be done before an ETA is shown
ETA_MIN_WORK = 0.03

#: set to "1" (``granflow run --quiet``): no progress lines
QUIET_ENV = "GRANFLOW_QUIET"


def format_duration(seconds: float | None) -> str:
    """``42s``, ``3m05s``, ``2h03m``, ``1d02h``; ``--`` when unknown."""
    if seconds is None or not math.isfinite(seconds) or seconds < 0:
        return "--"
    s = int(round(seconds))
    if s < 60:
        return f"{s}s"
    if s < 3600:
        return f"{s // 60}m{s % 60:02d}s"
    if s < 86400:
        return f"{s // 3600}h{(s % 3600) // 60:02d}m"
    return f"{s // 86400}d{(s % 86400) // 3600:02d}h"


class Progress:
    """Points done / total, running fractions, elapsed and ETA of a sweep.

    ``tasks``: the sweep's tasks (dicts with ``"id"`` and optionally ``"cost"``, default 1).
    ``stream``: where to print (default: ``sys.stderr`` at construction time).
    ``clock``: a monotonic clock in seconds (injectable for tests).  ``tty``: force terminal
    (carriage-return) or plain-line output; by default ``stream.isatty()``.
    """

    def __init__(self, tasks: Iterable[dict], stream=None, min_interval: float = 2.0, *,
                 clock: Callable[[], float] = time.monotonic, tty: bool | None = None):
        stream = sys.stderr if stream is None else stream
        self.costs: dict = {}
        for t in tasks:
            c = t.get("cost", 1.0)
            c = float(c) if c is not None else 1.0
            self.costs[t["id"]] = c if math.isfinite(c) and c > 0 else 0.0
        self.total_cost = sum(self.costs.values())
        self.stream = stream
        self.min_interval = float(min_interval)
        self.clock = clock
        if tty is None:
            try:
                tty = bool(stream.isatty())
            except (AttributeError, ValueError):
                tty = False
        self.tty = tty
        self.t0 = clock()
        self.fraction: dict = {}   # running points: id -> fraction
        self.message: dict = {}    # running points: id -> message
        self.summaries: dict = {}  # finished points: id -> summary
        self.first: dict = {}      # points seen running: id -> first fraction reported
        self._last_print = -math.inf
        self._line_len = 0         # length of the status line on the terminal (0: none)

    # ------------------------------------------------------------------ arithmetic
    @property
    def total(self) -> int:
        return len(self.costs)

    @property
    def n_done(self) -> int:
        return len(self.summaries)

    def elapsed(self) -> float:
        return max(0.0, self.clock() - self.t0)

    def work_done(self) -> float:
        """Finished cost plus the running points' fraction x cost."""
        w = sum(self.costs[i] for i in self.summaries)
        w += sum(f * self.costs[i] for i, f in self.fraction.items())
        return w

    def fresh_work(self) -> float:
        """Work done by this process: the work done less each point's first reported share
        (what a resumed point had done before it resumed)."""
        return self.work_done() - sum(f * self.costs[i] for i, f in self.first.items())

    def rate(self) -> float | None:
        """Measured cost per second of this process's work, or None before any."""
        el = self.elapsed()
        w = self.fresh_work()
        return w / el if el > 0 and w > 0 else None

    def eta(self) -> float | None:
        """Seconds left: remaining cost / measured rate (0 when all done, None unknown).

        Unknown until ``ETA_MIN_WORK`` of the cost is done: the first seconds of a sweep go
        to packings and compilation, which would make an early rate (and the ETA) several
        times too pessimistic."""
        if self.n_done >= self.total:
            return 0.0
        r = self.rate()
        if r is None or self.fresh_work() < ETA_MIN_WORK * self.total_cost:
            return None
        return max(0.0, self.total_cost - self.work_done()) / r

    # ------------------------------------------------------------------ events
    def update(self, task_id, fraction: float, message: str = "") -> None:
        """The running point ``task_id`` is ``fraction`` (0..1) done."""
        if task_id not in self.costs or task_id in self.summaries:
            return
        f = float(fraction)
        self.fraction[task_id] = min(1.0, max(0.0, f)) if math.isfinite(f) else 0.0
        self.first.setdefault(task_id, self.fraction[task_id])
        self.message[task_id] = str(message)
        now = self.clock()
        interval = TTY_INTERVAL if self.tty else self.min_interval
        if now - self._last_print >= interval:
            self._emit(self.status_line(), status=True)
            self._last_print = now

    def done(self, task_id, summary: str = "") -> None:
        """The point ``task_id`` finished; prints one line with ``summary``."""
        if task_id not in self.costs or task_id in self.summaries:
            return
        self.fraction.pop(task_id, None)
        self.message.pop(task_id, None)
        self.summaries[task_id] = str(summary)
        self._emit(self.done_line(task_id), status=False)
        if self.tty and self.fraction:
            self._emit(self.status_line(), status=True)
        self._last_print = self.clock()

    def close(self) -> None:
        """End a pending terminal status line (idempotent)."""
        if self._line_len:
            self._write("\n")
            self._line_len = 0

    # ------------------------------------------------------------------ lines
    def _counts(self) -> str:
        return f"[{self.n_done}/{self.total}]"

    def _times(self) -> str:
        return f"elapsed {format_duration(self.elapsed())} | ETA {format_duration(self.eta())}"

    def status_line(self) -> str:
        running = [f"{i} {100 * f:.0f}%" + (f" {self.message[i]}" if self.message.get(i) else "")
                   for i, f in self.fraction.items()]
        shown = "; ".join(running[:3]) + (f"; +{len(running) - 3} more" if len(running) > 3
                                           else "")
        parts = [self._counts() + (" " + shown if shown else "")]
        return " | ".join(parts + [self._times()])

    def done_line(self, task_id) -> str:
        s = self.summaries.get(task_id, "")
        return f"{self._counts()} {task_id} done" + (f": {s}" if s else "") + f" | {self._times()}"

    # ------------------------------------------------------------------ output
    def _write(self, text: str) -> None:
        # A reader that went away (``granflow run 2>&1 | head``): the first such write raises
        # BrokenPipeError, so the run stops as on SIGTERM (its workers checkpoint and end)
        # instead of computing on for nobody; later writes (close()) are dropped.
        if getattr(self, "_broken", False):
            return
        try:
            self.stream.write(text)
            self.stream.flush()
        except BrokenPipeError:
            self._broken = True
            raise
        except (OSError, ValueError):
            pass

    def _emit(self, line: str, status: bool) -> None:
        if os.environ.get(QUIET_ENV) == "1":
            return
        if not self.tty:
            self._write(line + "\n")
            return
        pad = " " * max(0, self._line_len - len(line))
        if status:
            self._write("\r" + line + pad)
            self._line_len = len(line)
        else:
            self._write("\r" + line + pad + "\n")
            self._line_len = 0

    # ------------------------------------------------------------------ summary
    @staticmethod
    def table(rows: Sequence, columns: Sequence) -> str:
        """See :func:`format_table`."""
        return format_table(rows, columns)


def _cell(value, fmt) -> str:
    if value is None:
        return ""
    if fmt is not None:
        return fmt(value) if callable(fmt) else format(value, fmt)
    if isinstance(value, bool):
        return str(value)
    if isinstance(value, float):
        return f"{value:.4g}"
    return str(value)


def _is_number(value) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def format_table(rows: Sequence, columns: Sequence) -> str:
    """A fixed-width text table (no trailing newline).

    ``rows``: dicts (looked up by key) or sequences (by column position).  ``columns``: each
    a key (also the header), ``(key, header)`` or ``(key, header, fmt)`` where ``fmt`` is a
    format spec (``".3f"``) or a callable value -> str.  Defaults: floats ``.4g``, missing
    or None empty.  Numbers are right-aligned, everything else left-aligned; two spaces
    between columns; a dashed rule under the header.
    """
    specs = []
    for c in columns:
        if isinstance(c, (tuple, list)):
            key, header, fmt = (list(c) + [None, None])[:3]
            header = key if header is None else header
        else:
            key, header, fmt = c, c, None
        specs.append((key, str(header), fmt))
    body = []
    for row in rows:
        cells = []
        for pos, (key, _, fmt) in enumerate(specs):
            if isinstance(row, dict):
                v = row.get(key)
            else:
                v = row[pos] if pos < len(row) else None
            cells.append((_cell(v, fmt), _is_number(v)))
        body.append(cells)
    widths = [max([len(h)] + [len(r[k][0]) for r in body]) for k, (_, h, _) in enumerate(specs)]
    # a column is right-aligned when all its non-empty values are numbers
    right = [all(r[k][1] for r in body if r[k][0]) and any(r[k][0] for r in body)
             for k in range(len(specs))]

    def line(texts):
        out = [t.rjust(w) if rj else t.ljust(w) for t, w, rj in zip(texts, widths, right)]
        return "  ".join(out).rstrip()

    lines = [line([h for _, h, _ in specs]), "  ".join("-" * w for w in widths)]
    lines += [line([c[0] for c in r]) for r in body]
    return "\n".join(lines)
