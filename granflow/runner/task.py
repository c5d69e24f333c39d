"""One task of a run, whichever kind (a point, a ramp): its spec, its state, its lock.

The task's run advances in :class:`granflow.runner.simulation.Simulation`;
:func:`check_lock` stops a task whose driver no longer holds the store.
"""

from __future__ import annotations

import os
import socket

import numpy as np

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


def process_name() -> str:
    """``host:pid`` of this process (who wrote a checkpoint, who resumed from it)."""
    return f"{socket.gethostname()}:{os.getpid()}"
