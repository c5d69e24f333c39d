"""Stress-controlled ramps: cessation and start-up thresholds with their hysteresis.

Beyond the paper (which prescribes the wall speed and finds the threshold as the plateau of
mu_wall at vanishing speed, sections 4.1 and 4.2): here the moving wall -- the planar top wall,
the annulus's inner ring -- is a rigid body pushed by an applied shear stress
tau_applied = mu_applied P_wall (a torque mu_applied P_wall 2 pi R^2 on the ring,
:meth:`Engine.set_wall_load`), while the other wall's servo keeps P_wall.  Flow or arrest is
then observed directly:

* **down ramp** (cessation): start flowing (grains and wall set moving at ``start_v_tilde``),
  then hold each ``stress.mu_applied`` from the largest down, ``hold_time`` each; the ramp stops
  at the first step that no longer flows.  Cessation threshold: between the highest arrested
  and the lowest flowing step.
* **up ramp** (start-up): from the prepared packing at rest, hold each value from the smallest
  up until a step flows.  Start-up threshold: between the highest static and the lowest
  flowing step.

A step *flows* when the wall travels more than ``flow_displacement_over_d`` in the second half
of its hold (the measurement window); its speed there gives the step's v_tilde, and mu_meas =
<tau_wall> / <P_meas> checks that the applied stress is what the grains carry.  As in the
rate-controlled points the servo is STARTUP_GP_FACTOR lighter in the first half of each hold,
and ``stress.servo_factor`` (default 0.1) times the spec's g_p in the second: starting and
stopping a flow needs the packing to dilate or compact, which the paper's g_p allows only at
~P L / g_p ~ 1e-3 d per time unit, so with it a ramp measures the servo's lag rather than the
grains (a dilated packing keeps flowing, a static one only creeps; docs/stress.md).

A :class:`RampRun` is a :class:`granflow.runner.simulation.Run` as
:class:`granflow.runner.dem_point.PointRun` is (advance, finished, fraction, state, restore,
result, series), so a ramp is checkpointed and resumed bitwise like any point.
"""

from __future__ import annotations

import math
import time

import numpy as np

from granflow import units

from granflow.analysis.thresholds import ramp_bounds
from granflow.measure import block_error
from granflow.runner.dem_point import STARTUP_GP_FACTOR
from granflow.runner.runlog import RowObserver
from granflow.runner.simulation import Simulation
from granflow.runner.store_writer import StoreWriter, open_point
from granflow.runner.task import load_task_spec
from granflow.scenes import build_scene, configuration
from granflow.scenes.base import spec_dt


#: samples (rows of the series) per held step
SAMPLES_PER_HOLD = 20

SERIES = ("t", "step", "mu_applied", "tau_wall", "P_meas", "travel", "ekin")
RECORD = ("mu_applied", "flowing", "travel", "v_tilde", "mu_meas", "mu_meas_err", "P_meas",
          "ekin")


def hold_plan(scene, stress) -> dict:
    """Steps per held value: a whole number of sampling intervals."""
    hold = units.spec_time(stress.hold_time, scene.p_wall)     # (given in sqrt(m/P_wall))
    every = max(1, int(round(hold / scene.dt / SAMPLES_PER_HOLD)))
    return {"every": every, "hold_steps": every * SAMPLES_PER_HOLD}


class RampRun:
    """One ramp (``direction`` "down" or "up") of one size: a
    :class:`granflow.runner.simulation.Run`, each chunk one sampling interval of a hold."""

    #: what run.log reads of a run: its kind, its series' columns, a held step's record
    is_ramp = True
    series_names = SERIES
    record_names = RECORD
    #: (a ramp takes no snapshots: the loop's callback is never called)
    on_snapshot = None

    def __init__(self, scene, values, direction: str, *, hold: dict, flow_displacement: float,
                 inertia_factor: float = 1.0, start_value: float = 0.0,
                 servo_factor: float = 1.0):
        if direction not in ("down", "up"):
            raise ValueError(f"ramp direction must be down or up, got {direction!r}")
        if not len(values):
            raise ValueError("a ramp needs at least one stress.mu_applied value")
        self.scene = scene
        self.direction = direction
        self.values = sorted(map(float, values), reverse=direction == "down")
        self.every = int(hold["every"])
        self.hold_steps = int(hold["hold_steps"])
        self.flow_displacement = float(flow_displacement)
        self.inertia_factor = float(inertia_factor)
        self.servo_factor = float(servo_factor)
        start = float(start_value) if direction == "down" else 0.0
        self.eng = scene.engine(start, load={"mu": self.values[0],
                                             "inertia_factor": self.inertia_factor})
        self.eng.wall_sums(reset=True)
        self.k = 0               # index of the held value
        self.in_hold = 0         # steps done in the current hold
        self.stopped = False
        self.rows: list[list[float]] = []
        self.records: list[list[float]] = []
        self.wall_seconds = 0.0
        self._phase = None
        self._set_phase()

    # ----------------------------------------------------------------- running
    def _set_phase(self) -> None:
        phase = "startup" if self.in_hold < self.hold_steps // 2 else "spec"
        if phase != self._phase:
            g = self.scene.g_p * (STARTUP_GP_FACTOR if phase == "startup" else self.servo_factor)
            self.scene.set_servo_damping(self.eng, g)
            self._phase = phase

    @property
    def finished(self) -> bool:
        return self.stopped or self.k >= len(self.values)

    @property
    def fraction(self) -> float:
        if self.finished:
            return 1.0
        return (self.k + self.in_hold / self.hold_steps) / len(self.values)

    def advance(self, max_chunks: int | None = None, deadline: float | None = None) -> None:
        n = 0
        while not self.finished:
            t0 = time.perf_counter()
            self.eng.run(self.every)
            self.in_hold += self.every
            self._sample()
            if self.in_hold >= self.hold_steps:
                self._close_hold()
            self._set_phase()
            self.wall_seconds += time.perf_counter() - t0
            n += 1
            if max_chunks is not None and n >= max_chunks:
                return
            if deadline is not None and time.monotonic() >= deadline:
                return

    def _sample(self) -> None:
        eng = self.eng
        obs = self.scene.wall_observables(eng.wall_sums(reset=True))
        ke = eng.kinetic_energy()
        self.rows.append([eng.step * eng.dt_value, float(eng.step), self.values[self.k],
                          obs["tau_wall"], obs["P_meas"], self.scene.wall_travel(eng),
                          float(ke.mean()) if ke.size else 0.0])

    def _close_hold(self) -> None:
        a = np.asarray(self.rows[-SAMPLES_PER_HOLD:], dtype=float)
        half = a[SAMPLES_PER_HOLD // 2 - 1:]          # from the sample at mid-hold on
        travel = float(half[-1, 5] - half[0, 5])
        window = float(half[-1, 0] - half[0, 0])
        v_wall = travel / window if window > 0 else 0.0
        meas = half[1:]
        tau, P = meas[:, 3], meas[:, 4]
        mu = float(np.mean(tau) / np.mean(P)) if np.mean(P) > 0 else math.nan
        err = float(block_error((tau - mu * P) / np.mean(P))) if np.mean(P) > 0 else math.nan
        # judged on the last quarter (same speed threshold): a flow that stops inside the
        # measurement window did not sustain itself, one that started late in it does flow
        last = a[-(SAMPLES_PER_HOLD // 4) - 1:]
        flowing = float(last[-1, 5] - last[0, 5]) > 0.5 * self.flow_displacement
        self.records.append([self.values[self.k], float(flowing), travel,
                             float(self.scene.v_tilde(v_wall)), mu, err, float(np.mean(P)),
                             float(np.mean(meas[:, 6]))])
        # a ramp down stops at the first arrest, a ramp up at the first flow: beyond them the
        # state does not change (an arrested packing stays at rest under less stress)
        if (self.direction == "down") != flowing:
            self.stopped = True
        self.k += 1
        self.in_hold = 0
        if not self.finished:
            self.scene.set_load(self.eng, self.values[self.k], self.inertia_factor)

    # ----------------------------------------------------------------- checkpoints
    def state(self) -> dict:
        return {"engine": self.eng.state(), "rows": np.asarray(self.rows, dtype=float),
                "records": np.asarray(self.records, dtype=float), "k": np.int64(self.k),
                "in_hold": np.int64(self.in_hold), "stopped": np.int64(self.stopped),
                "wall_seconds": self.wall_seconds}

    def restore(self, st: dict) -> None:
        self.eng.restore(st["engine"])
        self.rows = [list(r) for r in np.asarray(st["rows"], float).reshape(-1, len(SERIES))]
        self.records = [list(r) for r in
                        np.asarray(st["records"], float).reshape(-1, len(RECORD))]
        self.k = int(st["k"])
        self.in_hold = int(st["in_hold"])
        self.stopped = bool(int(st["stopped"]))
        self.wall_seconds = float(st.get("wall_seconds", 0.0))
        if not self.finished:
            self.scene.set_load(self.eng, self.values[self.k], self.inertia_factor)
        self._phase = None
        self._set_phase()

    # ----------------------------------------------------------------- results
    def series(self) -> dict:
        a = np.asarray(self.rows, dtype=float).reshape(-1, len(SERIES))
        return {name: a[:, i] for i, name in enumerate(SERIES)}

    def result(self) -> dict:
        recs = [dict(zip(RECORD, r)) for r in self.records]
        for r in recs:
            r["flowing"] = bool(r["flowing"])
        lo, hi = ramp_bounds(self.direction, recs)
        mid = None if lo is None or hi is None else 0.5 * (lo + hi)
        return {"kind": "ramp", "config": self.scene.config, "size": self.scene.size,
                "direction": self.direction, "steps_held": recs, "bound_lo": lo, "bound_hi": hi,
                "mu_threshold": mid, "mu_threshold_err": None if mid is None else 0.5 * (hi - lo),
                "n_grains": int(self.scene.n_free), "hold_steps": self.hold_steps,
                "steps": self.hold_steps * len(recs), "dt": float(self.scene.dt),
                "seconds": round(self.wall_seconds, 3)}


# ---------------------------------------------------------------------- planning
def ramp_directions(spec) -> tuple[str, ...]:
    r = spec.stress.ramps
    return ("down", "up") if r == "both" else (r,)


def start_value(spec) -> float:
    return float(spec.stress.start_v_tilde) or max(float(v) for v in spec.sweep.v_tilde)


def plan_ramps(spec, spec_ref: dict, store_path: str | None) -> list[dict]:
    """One task per size and ramp direction (none without stress.mu_applied)."""

    if spec.stress.mu_applied is None or not len(spec.stress.mu_applied):
        return []
    dt = spec_dt(spec)
    hold = units.spec_time(spec.stress.hold_time, float(spec.loading.P_wall))
    steps = int(hold / dt) * len(spec.stress.mu_applied)
    tasks = []
    for i, _ in enumerate(spec.geometry.sizes):
        n = configuration(spec.experiment.config).estimate_grains(spec, i)
        for d in ramp_directions(spec):
            tasks.append({"id": f"ramp-s{i}-{d}", "kind": "ramp", "index": i, "direction": d,
                          "value": math.nan, "spec_ref": spec_ref, "store": store_path,
                          "grains": n, "steps": steps, "cost": float(n) * steps})
    return tasks


def ramp_for(scene, spec, direction: str, values=None) -> RampRun:
    """The ramp of a scene with the spec's [stress] settings (``values``: its mu_applied)."""
    st = spec.stress
    return RampRun(scene, st.mu_applied if values is None else values, direction,
                   hold=hold_plan(scene, st), flow_displacement=float(st.flow_displacement_over_d),
                   inertia_factor=float(st.wall_inertia_factor), start_value=start_value(spec),
                   servo_factor=float(st.servo_factor))


def run_ramp_task(task: dict) -> dict:
    """Run (or resume, or read back) one ramp; returns its result dict."""

    spec = load_task_spec(task["spec_ref"])
    point = open_point(task, spec, {"index": task["index"], "direction": task["direction"]})
    if point is not None and point.is_done:
        return point.result
    rr = ramp_for(build_scene(spec, task["index"]), spec, task["direction"])
    writers = [RowObserver(task), StoreWriter(point, task) if point is not None else None]
    return Simulation(rr, task, writers,
                      identity={"id": task["id"], "index": task["index"]}).run_to_end()
