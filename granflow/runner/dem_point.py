"""One DEM sweep point: run to steady state, then average (sections 2.2, 4.1-4.3, Appendix A).

A point is a scene (one size of one configuration) at one sweep value (v_tilde, or the chute's
mu_wall).  :class:`PointRun` advances the engine in chunks of one sampling interval:

* **steady phase** -- ``n_steady`` steps (the wall displacement or time of the spec), with the
  wall observables sampled at the same interval as the averaging phase, so that the steady
  state can be checked (MSER truncation, :func:`granflow.measure.steady_start`);
* **averaging phase** -- ``n_average`` steps with ``snapshots`` evenly spaced snapshots, each
  giving a profile (:class:`granflow.measure.ProfileSampler`) and a row of the series.

Series rows hold the interval means of the wall tractions (every step of the interval counts,
so tau_wall is not a snapshot estimate), the mean kinetic energy per free grain at the sample,
and the wall gap.  Every time average comes with a block-averaged error bar.

The whole point state (engine state with contact history, series, profiles, counters) is
returned by :meth:`PointRun.state` and restored by :meth:`PointRun.restore`, between any two
chunks, so that an interrupted point resumes bitwise (:mod:`granflow.runner.sweep` stores it).
"""

from __future__ import annotations

import math
import time

import numpy as np

from granflow import units
from granflow.analysis.fields import point_fields
from granflow.analysis.steadiness import PRESSURE_TOLERANCE, steadiness
from granflow.analysis.stopping import (MIN_ROWS, below_level, error_reached, is_steady,
                                        near_level)
from granflow.analysis.thresholds import ekin_measures
from granflow.measure import ProfileSampler, block_error, steady_start
from granflow.scenes.base import sampling


#: servo damping during the start-up (first half of the steady phase), times the spec's g_p
STARTUP_GP_FACTOR = 0.1

#: why a phase of a point ended: "fixed" (the spec's window), "steady" (stationary),
#: "arrested" (the chute's packing at rest), "target" (the error target), "cap" (the spec's
#: window reached before the adaptive criterion), "below_flow" (a gravity-driven target's
#: <E_kin> below ekin_flow beyond 2 block errors: not flowing), "window" (a gravity-driven
#: target near its threshold, run for the fixed protocol's time at the target)
STOP_REASONS = ("fixed", "steady", "cap", "arrested", "target", "below_flow", "window")

SERIES = ("t", "step", "mu_wall", "tau_wall", "P_meas", "P_bottom", "ekin", "gap")

#: engine cost used for the up-front estimate (float64, 1 thread, this machine's bench:
#: 29-36 ns per grain-step, docs/performance.md)
SECONDS_PER_GRAIN_STEP = 33e-9


def plan_steps(scene, value: float, run) -> dict:
    """Step counts of a point from the spec's [run] table (displacements or times)."""
    n_steady, n_avg, every = sampling(scene, run, value)
    n_snap = n_avg // every
    n_total = int(scene.packing.n_total)
    cost = (n_steady + n_avg) * n_total
    out = {"n_steady": n_steady, "n_average": n_avg, "every": every, "snapshots": n_snap,
           "grain_steps": float(cost), "seconds_estimate": cost * SECONDS_PER_GRAIN_STEP}
    if getattr(run, "adaptive", False):
        # the spec's windows are the caps; the floors are fractions of them (whole intervals)
        fs = float(getattr(run, "adaptive_min_fraction", 0.1))

        def floor(f):
            return every * max(2, int(round(f * n_steady / every)))

        # a boundary-driven point from the prepared packing: the start-up relaxation can be
        # slower than the stationarity test sees (run.adaptive_fresh_min_fraction); a
        # warm-started one (granflow.runner.sweep.warm_plan) takes the warm floor
        ff = fs if scene.gravity_driven else max(fs, float(getattr(
            run, "adaptive_fresh_min_fraction", 1.0)))
        out.update(adaptive=True, target_error=float(getattr(run, "target_error", 0.0) or 0.0),
                   n_steady_min=floor(ff), n_steady_min_warm=floor(fs),
                   rows_average_min=max(MIN_ROWS, int(round(fs * n_snap))),
                   arrest=float(getattr(run, "ekin_arrest", 0.0) or 0.0),
                   flow=float(getattr(run, "ekin_flow", 0.0) or 0.0),
                   # the fixed protocol's time at the target (a warm start shortens
                   # n_steady, not this): what a target near its threshold runs
                   n_exposure=n_steady + n_avg)
        out["n_startup"] = every * (out["n_steady_min"] // every // 2)
        confirm = getattr(run, "arrest_confirm_time", None)
        if scene.gravity_driven and confirm:
            # rows of E_kin below ekin_arrest that confirm an arrest (at least MIN_ROWS / 4)
            t_row = every * float(scene.dt)
            out["n_confirm_rows"] = max(MIN_ROWS // 4, math.ceil(
                units.spec_time(confirm, float(scene.p_wall)) / t_row - 1e-9))
    return out


def _at_rest(ekin, k: int, arrest: float) -> bool:
    """Whether the rows ``ekin`` (at least ``k`` of them) all lie below ``arrest`` > 0
    (``run.ekin_arrest``: the packing at rest, section 4.3)."""
    return arrest > 0 and len(ekin) >= max(1, k) and bool(np.all(np.asarray(ekin) < arrest))


def warm_floor(pl: dict) -> dict:
    """An adaptive plan's floors for a warm-started point: the steady floor
    run.adaptive_min_fraction of the window, the start-up servo half of it."""
    out = dict(pl)
    if out.get("adaptive") and "n_steady_min_warm" in out:
        every = out["every"]
        out["n_steady_min"] = out["n_steady_min_warm"]
        out["n_startup"] = every * (out["n_steady_min"] // every // 2)
    return out


class PointRun:
    """Run one point of a scene; ``plan`` from :func:`plan_steps`.  A
    :class:`granflow.runner.simulation.Run`: each chunk is one sampling interval (or one of the
    chute's prelude); ``on_snapshot(run, snap)`` is called with each averaging snapshot (the
    simulation's writers get it)."""

    #: what run.log reads of a run: its kind and its series' columns
    is_ramp = False
    series_names = SERIES

    def __init__(self, scene, value: float, plan: dict, *, line_spacing: float = 0.5,
                 on_snapshot=None):
        self.scene = scene
        self.value = float(value)
        self.plan = dict(plan)
        self.on_snapshot = on_snapshot
        self.n_prelude = int(self.plan.get("n_prelude", 0))
        # start-up servo: the paper's g_p moves a wall at only ~P L / g_p ~ 1e-3 d per time
        # unit, so the dilation of a freshly sheared (or freshly lowered) packing keeps the
        # wall pressure far from P_wall for hundreds of time units.  For the first half of
        # the steady phase the servo is STARTUP_GP_FACTOR lighter, then the spec's g_p for
        # the rest of the steady phase and the whole averaging phase.  Adaptive points end it
        # after a floor (``n_startup``), gravity-driven ones once the spec's servo can hold
        # the pressure (:meth:`_end_startup`).
        every = self.plan["every"]
        half = every * ((self.plan["n_steady"] // 2) // every)      # whole sampling intervals
        self.n_startup_cap = self.n_prelude + half
        self.n_startup = self.n_prelude + every * (int(self.plan.get(
            "n_startup", half)) // every)
        self.eng = scene.engine(self.plan.get("prelude_value", self.value)
                                if self.n_prelude else self.value)
        # a gravity-driven cell's windows count only time at the spec's servo gain (the paper
        # ran its windows at its g_p): the light start-up comes before them, not inside the
        # steady window (boundary-driven points keep it inside: their windows are wall travel)
        self.light_first = bool(scene.gravity_driven and self.eng.effects.any_servo)
        self.n_light = half if self.light_first else 0
        self.eng.wall_sums(reset=True)
        z0, dz, n = scene.lines(line_spacing)
        if scene.polar:
            self.sampler = ProfileSampler(z0, dz, n, circles=True, centre=scene.centre)
        else:
            self.sampler = ProfileSampler(z0, dz, n, length=scene.L, periodic_x=scene.L)
        self.rows: list[list[float]] = []
        self.done_steps = 0
        self.adaptive = bool(self.plan.get("adaptive", False))
        # step at which the steady phase ended (fixed protocol: known in advance)
        self.steady_end = None if self.adaptive else \
            self.n_prelude + self.n_light + self.plan["n_steady"]
        # step at which the light start-up servo ended (adaptive: decided when it happens)
        self.startup_end = None if self.adaptive else self.n_startup
        self.stopped = {"steady": "fixed", "average": "fixed"}
        # a gravity-driven target near its threshold averages on to the fixed protocol's
        # time at the target (:meth:`_adapt`)
        self.n_exposure = int(self.plan.get("n_exposure",
                                            self.plan["n_steady"] + self.plan["n_average"]))
        self.n_exposure_end = self.n_prelude + self.n_light + self.n_exposure
        self._holding = False
        # an adaptive boundary-driven point averages from where its steady phase became
        # stationary (the MSER cut of its series), so its steady phase samples profiles too,
        # and the rows after the cut count in the averaging window (:meth:`_adapt`) -- not
        # when its floor is the whole window (a fresh point's default), which never ends so
        self._reuse = (self.adaptive and not scene.gravity_driven
                       and self.plan["n_steady_min"] < self.plan["n_steady"])
        self.reused_rows = 0
        self._servo_phase = None
        self._set_servo_phase()
        self.wall_seconds = 0.0

    def _set_servo_phase(self) -> None:
        startup = self.startup_end is None or self.done_steps < self.startup_end
        phase = "startup" if startup else "spec"
        if phase != self._servo_phase:
            g = self.scene.g_p * (STARTUP_GP_FACTOR if phase == "startup" else 1.0)
            self.scene.set_servo_damping(self.eng, g)
            self._servo_phase = phase

    def _servo_deviation(self) -> float:
        """The relative deviation of the mean wall pressure from P_wall, over the last
        MIN_ROWS rows, that the spec's servo would hold with the wall moving as it did:
        averaged, the servo law g_p w = F_n - P_wall L (section 2.2) gives <P_meas> / P_wall
        - 1 = g_p <w> / (P_wall L), <w> the gap's change over the window per unit time (NaN
        before MIN_ROWS rows).  Under the start-up servo it extrapolates the wall's speed,
        which is the packing's compaction or dilation only where that dominates the wall's
        response to force noise (a flowing chute: measured; not a small planar cell, whose
        light-servo wall follows its pressure's 20 % scatter)."""
        k = MIN_ROWS
        if len(self.rows) < k:
            return math.nan
        t0, t1 = self.rows[-k][SERIES.index("t")], self.rows[-1][SERIES.index("t")]
        g0, g1 = self.rows[-k][SERIES.index("gap")], self.rows[-1][SERIES.index("gap")]
        w = (g1 - g0) / (t1 - t0)
        return max((abs(sv.g_p * w) / (sv.P * sv.L)
                    for sv in self.scene.servo(self.scene.g_p).servo.values()), default=0.0)

    def _end_startup(self) -> None:
        """Adaptive points: end the light start-up servo.  Boundary-driven cells: at its floor
        (their mu_wall is a ratio, and the steady phase then waits for the pressure under the
        spec's servo, :meth:`_pressure_settled`).  Gravity-driven cells (chute, inclined
        plane), whose walls carry a weight fixed by G, so that a pressure deficit raises the
        effective mu_wall one for one: from the floor until the spec's servo will hold the
        pressure -- the wall's speed over the last MIN_ROWS rows would keep it within half
        the pressure tolerance of P_wall under the spec's g_p (:meth:`_servo_deviation`) --
        or at the cap (half the steady window, as in the fixed protocol).  A flowing chute
        still compacts at 1e-4 .. 2e-3 d per time unit hundreds of time units after its
        start, and the spec's g_p, 1 / STARTUP_GP_FACTOR times the start-up's, turns that
        speed into a ten times larger deficit: ended at the floor, W = 20 d chutes reached
        their steady cap 7-15 % low."""
        if (self.done_steps >= self.n_startup_cap or not self.eng.effects.any_servo
                or not self.scene.gravity_driven
                or self._servo_deviation() <= 0.5 * PRESSURE_TOLERANCE):
            self.startup_end = self.done_steps
            self._windows_from_startup()

    def _windows_from_startup(self) -> None:
        """With the light start-up before the windows (:attr:`light_first`): a target near its
        threshold is held for the fixed protocol's time at the spec's gain from the end of
        the start-up."""
        if self.light_first and self.startup_end is not None:
            self.n_exposure_end = self.startup_end + self.n_exposure

    # ----------------------------------------------------------------- running
    @property
    def total_steps(self) -> int:
        """Steps of the fixed protocol: the adaptive one's cap (a warm-started
        gravity-driven target's: its own windows, or the fixed time at the target)."""
        own = self.n_prelude + self.n_light + self.plan["n_steady"] + self.plan["n_average"]
        if self.adaptive and self.scene.gravity_driven:
            return max(own, self.n_exposure_end)
        return own

    @property
    def averaging(self) -> bool:
        return self.steady_end is not None and self.done_steps > self.steady_end

    @property
    def n_average_rows(self) -> int:
        """Rows of the averaging phase so far (each one a snapshot)."""
        if self.steady_end is None:
            return 0
        return max(0, (self.done_steps - self.steady_end) // self.plan["every"])

    @property
    def n_window_rows(self) -> int:
        """Rows of the averaging window: the averaging phase's and the reused steady ones."""
        return self.n_average_rows + self.reused_rows

    @property
    def finished(self) -> bool:
        if not self.adaptive:
            return self.done_steps >= self.total_steps
        return (self.steady_end is not None and not self._holding
                and self.n_average_rows >= self.plan["snapshots"]) or self._average_done

    _average_done = False

    @property
    def fraction(self) -> float:
        return self.done_steps / self.total_steps

    def advance(self, max_chunks: int | None = None, deadline: float | None = None) -> None:
        """Run sampling intervals until done, ``max_chunks`` intervals, or ``deadline``
        (time.monotonic() value) is passed."""
        every = self.plan["every"]
        k = 0
        while not self.finished:
            t0 = time.perf_counter()
            if self.done_steps < self.n_prelude:
                # the chute's start (section 4.3): flowing at a higher mu_wall, then lowered
                n = min(every, self.n_prelude - self.done_steps)
                self.eng.run(n)
                self.done_steps += n
                if self.done_steps == self.n_prelude:
                    self.scene.set_value(self.eng, self.value)
                    self.eng.wall_sums(reset=True)
            else:
                self.eng.run(every)
                self.done_steps += every
                self._sample(averaging=self.averaging, profile=self.averaging or (
                    self._reuse and self.steady_end is None and self.startup_end is not None))
                if self.adaptive:
                    self._adapt()
                self._set_servo_phase()     # (for the next interval; the rows decide it)
            self.wall_seconds += time.perf_counter() - t0
            k += 1
            if max_chunks is not None and k >= max_chunks:
                return
            if deadline is not None and time.monotonic() >= deadline:
                return

    def _adapt(self) -> None:
        """The adaptive protocol's decisions after a row (granflow.analysis.stopping): end the
        steady phase when the series since the start-up servo are stationary (or the chute's
        packing has arrested), end the averaging when the error target is met."""

        s = self.series()
        if self.startup_end is None and self.done_steps >= self.n_startup:
            self._end_startup()
        if self.steady_end is None:
            self._adapt_steady(s)
        else:
            self._adapt_average(s)

    def _adapt_steady(self, s: dict) -> None:
        """End the steady phase: at its cap, once arrested (gravity-driven), or once the
        series since the start-up servo are stationary and the pressure has settled."""
        pl = self.plan
        every = pl["every"]
        gravity = self.scene.gravity_driven
        arrest = pl.get("arrest", 0.0)
        done = self.done_steps - self.n_prelude
        # (the steady window at the spec's gain: from the start-up's end, if it comes first)
        at_spec = done if not self.light_first else (
            0 if self.startup_end is None else self.done_steps - self.startup_end)
        if at_spec >= pl["n_steady"]:
            # (a floor as long as the window is the fixed protocol's steady phase)
            self.steady_end = self.done_steps
            self.stopped["steady"] = "fixed" if pl["n_steady_min"] >= pl["n_steady"] else "cap"
            self.sampler.keep_last(0)       # (not known to be stationary: none reused)
            return
        # at rest for run.arrest_confirm_time: no floor, nor the start-up servo's end (a static
        # packing is the same under either servo gain); without it, MIN_ROWS / 4 rows at rest
        # after the floor
        k = pl.get("n_confirm_rows", 0)
        if not k and done < pl["n_steady_min"]:
            return
        k = k or MIN_ROWS // 4
        if gravity and _at_rest(s["ekin"][-k:], k, arrest):
            self.steady_end, self.stopped["steady"] = self.done_steps, "arrested"
            return
        if done < pl["n_steady_min"]:
            return
        # the series since the start-up servo, at least the floor's span of them
        floor = pl["n_steady_min"] - (self.n_startup - self.n_prelude)
        if self.startup_end is None or self.done_steps - self.startup_end < floor:
            return
        k0 = max(0, (self.startup_end - self.n_prelude) // every)
        mu, ke, P = s["mu_wall"][k0:], s["ekin"][k0:], s["P_meas"][k0:]
        if (is_steady(np.log10(np.maximum(ke, 1e-300))) if gravity
                else is_steady(mu, ke)) and self._pressure_settled(P):
            self.steady_end, self.stopped["steady"] = self.done_steps, "steady"
            if self._reuse:
                # MSER's cut is where each series' transient ends; the rows after the
                # latest cut are stationary (what is_steady just tested) and as good as
                # the averaging phase's: discarding them would cost their wall travel
                # again (a warm-started quick-annulus point: 30 of its 40 steady rows)
                cut = max(steady_start(np.nan_to_num(x, nan=0.0)) for x in (mu, ke, P))
                self.reused_rows = int(min(len(mu) - cut, len(self.sampler.frames)))
                self.sampler.keep_last(self.reused_rows)

    def _adapt_average(self, s: dict) -> None:
        """End the averaging: at the cap, once arrested, after the fixed time at a target
        near its threshold, at the error target, or below ekin_flow (gravity-driven)."""
        pl = self.plan
        gravity = self.scene.gravity_driven
        arrest = pl.get("arrest", 0.0)
        rows = self.n_average_rows
        if rows >= pl["snapshots"] and not gravity:
            self.stopped["average"] = "cap"
            return
        n = self.n_window_rows              # (0 reused if gravity-driven)
        k = pl.get("n_confirm_rows", 0)
        if gravity and k and _at_rest(s["ekin"][len(s["t"]) - n:], min(k, pl["snapshots"]),
                                      arrest):
            # the averaging window at rest for the confirmation time (section 4.3's filtered
            # <E_kin> is then below the criterion too)
            self._average_done, self.stopped["average"] = True, "arrested"
            return
        if n < min(pl["rows_average_min"], pl["snapshots"]):
            return
        win = slice(len(s["t"]) - n, None)
        target = pl.get("target_error", 0.0)
        if gravity:
            ke = s["ekin"][win]
            flow = pl.get("flow", 0.0)
            self._holding = False
            if _at_rest(ke, 1, arrest):
                self._average_done, self.stopped["average"] = True, "arrested"
            elif flow > 0 and near_level(ke, flow, min_rows=pl["rows_average_min"]):
                # near its threshold the flow is intermittent and arrests after a waiting
                # time: whether it flows is judged after as long at the target as the fixed
                # protocol runs it (stopping.NEAR_FLOW_FACTOR), not at an error target
                self._holding = self.done_steps < self.n_exposure_end
                if not self._holding:
                    self._average_done, self.stopped["average"] = True, "window"
            elif rows >= pl["snapshots"]:
                self.stopped["average"] = "cap"
            elif target > 0 and error_reached(ke, target, relative=True,
                                              min_rows=pl["rows_average_min"]):
                self._average_done, self.stopped["average"] = True, "target"
            elif flow > 0 and below_level(ke, flow, min_rows=pl["rows_average_min"]):
                # A creeping target (E_kin 1e-8 .. 1e-3, bursts) never reaches a relative
                # error target; what the bounds need of it is that it does not flow, and its
                # <E_kin> only enters the upper bound's log interpolation between the targets
                # around ekin_flow, where a factor of 10 moves the crossing by ~10 % of their
                # spacing.
                self._average_done, self.stopped["average"] = True, "below_flow"
        elif target > 0:
            tau, P = s["tau_wall"][win], s["P_meas"][win]
            mu = np.mean(tau) / np.mean(P)
            if error_reached((tau - mu * P) / np.mean(P), target,
                             min_rows=pl["rows_average_min"]):
                self._average_done, self.stopped["average"] = True, "target"

    def _pressure_settled(self, P) -> bool:
        """With a servo wall: the wall pressure is stationary and back within half the
        pressure tolerance of P_wall.  The series that decide steadiness (mu_wall, E_kin)
        settle within tens of time units after a start or a change of speed, while the
        paper's g_p brings the pressure back over hundreds: averaging before would measure
        the flow at the wrong confinement (P_meas 0.85-0.88 P_wall measured at the quick
        chute's flowing targets).  True without a servo."""

        if not self.eng.effects.any_servo:
            return True
        if not is_steady(P):
            return False
        p_wall = float(self.scene.p_wall)
        return abs(float(np.mean(P[-MIN_ROWS:])) / p_wall - 1.0) <= 0.5 * PRESSURE_TOLERANCE

    def _sample(self, averaging: bool, profile: bool | None = None) -> None:
        """Append a row of the series; with ``profile`` (default: ``averaging``) a profile
        frame too, and while ``averaging`` a snapshot to the store."""
        eng = self.eng
        obs = self.scene.wall_observables(eng.wall_sums(reset=True))
        ke = eng.kinetic_energy()
        t = eng.step * eng.dt_value
        row = [t, float(eng.step), obs["mu_wall"], obs["tau_wall"], obs["P_meas"],
               obs["P_bottom"], float(ke.mean()) if ke.size else 0.0, self.scene.gap(eng)]
        self.rows.append(row)
        if profile is None:
            profile = averaging
        if profile:
            snap = self.sampler.sample(eng, t)
            if averaging and self.on_snapshot is not None:
                self.on_snapshot(self, snap)

    # ----------------------------------------------------------------- checkpoints
    def state(self) -> dict:
        st = {"engine": self.eng.state(), "rows": np.asarray(self.rows, dtype=float),
              "done_steps": np.int64(self.done_steps), "wall_seconds": self.wall_seconds}
        if self.adaptive:
            st["steady_end"] = np.int64(-1 if self.steady_end is None else self.steady_end)
            st["startup_end"] = np.int64(-1 if self.startup_end is None else self.startup_end)
            st["average_done"] = np.int64(int(self._average_done))
            st["holding"] = np.int64(int(self._holding))
            st["reused_rows"] = np.int64(self.reused_rows)
            st["stopped"] = np.array([STOP_REASONS.index(self.stopped["steady"]),
                                      STOP_REASONS.index(self.stopped["average"])], np.int64)
        st.update({"sampler_" + k: v for k, v in self.sampler.state().items()})
        return st

    def restore(self, st: dict) -> None:
        self.eng.restore(st["engine"])
        rows = np.asarray(st["rows"], dtype=float)
        self.rows = [list(r) for r in rows.reshape(-1, len(SERIES))]
        self.done_steps = int(st["done_steps"])
        if self.adaptive:
            k = int(st.get("steady_end", -1))
            self.steady_end = None if k < 0 else k
            k = int(st.get("startup_end", -1))
            self.startup_end = None if k < 0 else k
            self._average_done = bool(int(st.get("average_done", 0)))
            self._holding = bool(int(st.get("holding", 0)))
            self.reused_rows = int(st.get("reused_rows", 0))
            a, b = (int(i) for i in np.asarray(st.get("stopped", [0, 0])).ravel()[:2])
            self.stopped = {"steady": STOP_REASONS[a], "average": STOP_REASONS[b]}
            self._windows_from_startup()
        self._servo_phase = None
        self._set_servo_phase()
        if self.n_prelude and self.done_steps >= self.n_prelude:
            self.scene.set_value(self.eng, self.value)  # (the drive is not engine state)
        self.wall_seconds = float(st.get("wall_seconds", 0.0))
        self.sampler.restore({"frames": st["sampler_frames"], "times": st["sampler_times"]})

    # ----------------------------------------------------------------- results
    def series(self) -> dict:
        a = np.asarray(self.rows, dtype=float).reshape(-1, len(SERIES))
        return {name: a[:, i] for i, name in enumerate(SERIES)}

    def result(self) -> dict:
        """Time averages with error bars, the steady-state check and config-specific numbers."""
        s = self.series()
        n_avg_rows = self.n_window_rows if self.adaptive else self.plan["snapshots"]
        avg = slice(len(s["t"]) - n_avg_rows, None)
        scene = self.scene
        drv = scene.drive(self.value)
        out = {"config": scene.config, "size": scene.size, "value": self.value,
               "v_wall": float(drv.v_wall), "gravity": list(drv.gravity_vector),
               "n_grains": int(scene.n_free), "n_total": int(scene.packing.n_total),
               "phi_packing": float(scene.phi), "steps": int(self.done_steps),
               "grain_steps": float(self.done_steps) * int(scene.packing.n_total),
               # what the fixed protocol (the same windows with the adaptive stops off) spends
               "fixed_grain_steps": float(self.total_steps) * int(scene.packing.n_total),
               "dt": float(scene.dt), "seconds": round(self.wall_seconds, 3),
               "stopped": dict(self.stopped), "average_rows": int(n_avg_rows)}
        if self.adaptive and self.steady_end is not None:
            out["steady_steps"] = int(self.steady_end - self.n_prelude)
            # of average_rows, those from the steady phase after its MSER cut
            out["average_rows_steady"] = int(self.reused_rows)
        if self.adaptive and self.startup_end is not None:
            out["startup_steps"] = int(self.startup_end - self.n_prelude)
        v_tilde = scene.v_tilde(drv.v_wall)
        if v_tilde is not None:
            out["v_tilde"] = float(v_tilde)
        for name in ("tau_wall", "P_meas", "P_bottom", "ekin", "gap"):
            x = s[name][avg]
            out[name] = float(np.mean(x))
            out[name + "_err"] = float(block_error(x))
        # mu_wall as a ratio of means (an interval where a wall lost contact, P <= 0, has no
        # ratio of its own); error by the delta method on tau - mu P
        tau, P = s["tau_wall"][avg], s["P_meas"][avg]
        mu = float(np.mean(tau) / np.mean(P)) if np.mean(P) > 0 else math.nan
        out["mu_wall"] = mu
        out["mu_wall_err"] = float(block_error((tau - mu * P) / np.mean(P)))
        ek = s["ekin"][avg]
        out["ekin_fluct"] = float(np.std(ek))
        _, out["ekin_filtered"] = ekin_measures(ek, self.plan.get("median_filter", 1))
        # steady state: where the stationary part of mu_wall starts (MSER) in the whole run
        mu_series = np.nan_to_num(s["mu_wall"], nan=0.0)
        start = steady_start(mu_series)
        # (time since the point's start: a warm-started or reused engine's clock runs on)
        t0 = s["t"][0] - self.plan["every"] * scene.dt if len(s["t"]) else 0.0
        out["steady_start_t"] = float(s["t"][start] - t0) if len(s["t"]) else 0.0
        out.update(steadiness(s, n_avg_rows, float(scene.p_wall), out["P_meas"]))
        prof = self.sampler.averages()
        out["profiles"] = {k: np.asarray(v).tolist() if isinstance(v, np.ndarray) else v
                           for k, v in prof.items()}
        out.update(scene.summary(prof, out, self.sampler.arrays()))
        walls = scene.slip(prof, out)
        if walls is not None:
            out["walls"] = walls

        out.update(point_fields(scene, prof, out))
        return out

