"""Toy sweep points for tests/test_executors.py, importable by worker processes.

:func:`pendulum` integrates a damped, driven pendulum with RK4, step by step, and writes a
checkpoint (step, state) every ``every`` steps to ``<dir>/<id>.ckpt.json``; a rerun resumes
from it, as a real point does from its zarr store.  The state is stored as JSON floats
(exact round trip), so a resumed run reproduces an uninterrupted one bit for bit.

Fault injection (``task["die"]``): at step ``die_at``, right after writing the checkpoint,
on the first attempt only (a marker file ``<dir>/<id>.died`` records that it happened):
``"exit"`` -> ``os._exit(3)``; ``"sigkill"`` -> SIGKILL to its own process.  ``"always"``:
``os._exit(4)`` on every attempt, at its first checkpoint at or after ``die_at``.  Every
attempt appends ``pid resumed_from`` to ``<dir>/<id>.attempts``.

``task["after"] = other_id``: wait (<= 30 s) until ``other_id`` has written
``<dir>/<other_id>.done`` (which every finished point does).
"""

from __future__ import annotations

import json
import math
import os
import signal
import time
from pathlib import Path

from granflow.runner.progress import report


def _rhs(t, th, om):
    return om, -0.2 * om - math.sin(th) + 1.1 * math.cos(0.7 * t)


def _rk4(t, th, om, h):
    k1 = _rhs(t, th, om)
    k2 = _rhs(t + h / 2, th + h / 2 * k1[0], om + h / 2 * k1[1])
    k3 = _rhs(t + h / 2, th + h / 2 * k2[0], om + h / 2 * k2[1])
    k4 = _rhs(t + h, th + h * k3[0], om + h * k3[1])
    return (th + h / 6 * (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0]),
            om + h / 6 * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1]))


def pendulum(task: dict) -> dict:
    d = Path(task["dir"])
    d.mkdir(parents=True, exist_ok=True)
    tid = task["id"]
    ckpt = d / f"{tid}.ckpt.json"
    steps, every, h = int(task["steps"]), int(task.get("every", 50)), float(task.get("h", 0.01))
    step, th, om = 0, float(task.get("theta0", 0.1)), 0.0
    if ckpt.exists():
        c = json.loads(ckpt.read_text())
        step, th, om = c["step"], c["theta"], c["omega"]
    resumed_from = step
    with open(d / f"{tid}.attempts", "a") as f:
        f.write(f"{os.getpid()} {resumed_from}\n")
    if task.get("after"):  # start only once the point ``after`` has finished
        deadline = time.monotonic() + 30
        while not (d / f"{task['after']}.done").exists() and time.monotonic() < deadline:
            time.sleep(0.01)
        time.sleep(0.2)
    die, die_at = task.get("die"), int(task.get("die_at", -1))
    sleep = float(task.get("sleep", 0.0))
    marker = d / f"{tid}.died"
    while step < steps:
        th, om = _rk4(step * h, th, om, h)
        step += 1
        if step % every == 0 or step == steps:
            tmp = ckpt.with_suffix(".tmp")
            tmp.write_text(json.dumps({"step": step, "theta": th, "omega": om}))
            os.replace(tmp, ckpt)
            report(step / steps, f"step {step}")
            if sleep:
                time.sleep(sleep * every / steps)
            if die == "always" and step >= die_at:
                os._exit(4)
            if die and step == die_at:
                if not marker.exists():
                    marker.write_text(str(os.getpid()))
                    if die == "exit":
                        os._exit(3)
                    if die == "sigkill":
                        os.kill(os.getpid(), signal.SIGKILL)
                        time.sleep(10)
    (d / f"{tid}.done").write_text(str(step))
    return {"id": tid, "theta": th, "omega": om, "steps": step, "resumed_from": resumed_from,
            "pid": os.getpid(), "summary": f"theta={th:.6f}"}


def environment(task: dict) -> dict:
    """The thread variables the worker sees."""
    return {"id": task["id"], "pid": os.getpid(),
            "env": {k: os.environ.get(k) for k in ("GRANFLOW_THREADS", "OMP_NUM_THREADS",
                                                   "OPENBLAS_NUM_THREADS")},
            "summary": "env"}


def fail(task: dict) -> dict:
    """Always raises; with a ``dir``, appends its pid to ``<dir>/<id>.calls`` first."""
    if task.get("dir"):
        Path(task["dir"]).mkdir(parents=True, exist_ok=True)
        with open(Path(task["dir"]) / f"{task['id']}.calls", "a") as f:
            f.write(f"{os.getpid()}\n")
    raise ValueError(f"bad parameter in {task['id']}")


def sleeper(task: dict) -> dict:
    """Writes its pid to ``<dir>/<id>.pid`` then sleeps ``sleep`` seconds; interrupted
    (KeyboardInterrupt), it writes ``<dir>/<id>.interrupted`` first, as a point checkpoints."""
    d = Path(task["dir"])
    # (atomically: a reader that sees the file must see the pid -- write_text creates the
    # file before it writes, and a test under load once read it empty)
    tmp = d / f".{task['id']}.pid.tmp"
    tmp.write_text(str(os.getpid()))
    os.replace(tmp, d / f"{task['id']}.pid")
    try:
        time.sleep(float(task.get("sleep", 0.0)))
    except KeyboardInterrupt:
        (d / f"{task['id']}.interrupted").write_text("checkpointed")
        raise
    return {"id": task["id"], "pid": os.getpid()}
