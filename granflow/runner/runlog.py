"""``run.log``: what a run is and how each point is doing, as LAMMPS's log does it.

The driver (:func:`granflow.runner.dem_job.run_dem`) starts the log of a run folder with
:func:`write_header` -- date, host, command line, versions, the cost estimate and the resolved
spec -- and hands its path to every task (``task["log"]``).  While a point (or stress ramp)
runs, :class:`RowObserver` appends one *thermo* line per sampling interval (each row of the
point's series, steady phase included)::

    point          step          t     v_wall  mu_wall   P_meas      E_kin       gap  rebuilds  grain-steps/s
    s0-0.03        1200        120   0.103923   0.3512   1.0071  2.134e-03   20.8812        14       3.12e+07

and comment lines (``#``) when a point starts or resumes, when its averaging begins, when a
ramp's step is held and judged, and when the point ends.  Every line is written whole, under
an exclusive ``flock`` of the log, and flushed at once: several worker processes append to
one log, so the lines of different points interleave but never mix, and the point column
tells them apart (``grep '^s0-0.03 ' run.log``; ``tail -f run.log`` follows the run).

Columns: ``step`` the engine's step and ``t`` = step dt (d sqrt(rho_s/P_wall), the engine's
time unit: 1.128 of the paper's sqrt(m/P_wall), in which a spec's durations are; a warm-started
point's clock runs on from its neighbour's), ``v_wall`` the moving wall's mean speed over the
interval (the distance it travelled / the interval; sqrt(P_wall/rho_s), the annulus's ring:
at R), ``mu_wall`` = tau_wall/P_meas of the interval, ``P_meas`` the interval mean of the
measured wall pressure (P_wall), ``E_kin`` the kinetic energy per free grain (P_wall d^2),
``gap`` the wall gap of the scene (``scene.gap``: the top wall's height, R_o, or the inclined
layer's surface), ``rebuilds`` the neighbour-list rebuilds in the interval and
``grain-steps/s`` the engine's speed over it (all grains, walls included, per wall-clock
second; the first interval includes compilation).

The observer is a writer attached to the point's run
(:class:`granflow.runner.simulation.Simulation`): it only reads the engine after each
sampling interval, so the points' trajectories are bitwise those of an unlogged run.  It also
writes the live OVITO dumps of ``output.dump_every`` (:class:`granflow.interop.live.LiveDump`).
"""

from __future__ import annotations

import math
import os
import socket
import sys
import time
from pathlib import Path

from granflow import units
from granflow.runner.simulation import Writer

try:  # (POSIX; elsewhere the lines are written unlocked, each in one write)
    import fcntl
except ImportError:  # pragma: no cover
    fcntl = None

#: the log's file name in a run folder
LOG_NAME = "run.log"

#: thermo columns: (header, width, format of the value)
COLUMNS = (("point", -14, "s"), ("step", 11, "d"), ("t", 10, ".6g"), ("v_wall", 10, ".4g"),
           ("mu_wall", 8, ".4f"), ("P_meas", 8, ".4f"), ("E_kin", 10, ".3e"),
           ("gap", 9, ".4f"), ("rebuilds", 8, "d"), ("grain-steps/s", 13, ".3g"))


def _cell(value, width: int, fmt: str) -> str:
    if isinstance(value, float) and not math.isfinite(value):
        text = "nan"
    else:
        text = format(value, fmt)
    return text.ljust(-width) if width < 0 else text.rjust(width)


def header_line() -> str:
    return " ".join(_cell(h, w, "s") for h, w, _ in COLUMNS).rstrip()


def thermo_line(values) -> str:
    return " ".join(_cell(v, w, f) for v, (_, w, f) in zip(values, COLUMNS)).rstrip()


def append(path, text: str) -> None:
    """Append ``text`` (whole lines) to the log at ``path``: one write, under an exclusive
    lock of the file, flushed."""
    if not text.endswith("\n"):
        text += "\n"
    data = text.encode()
    fd = os.open(str(path), os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o666)
    try:
        if fcntl is not None:
            fcntl.flock(fd, fcntl.LOCK_EX)
        try:
            os.write(fd, data)
        finally:
            if fcntl is not None:
                fcntl.flock(fd, fcntl.LOCK_UN)
    finally:
        os.close(fd)


def write_header(path, *, spec_text: str, provenance: dict, cost: str, tasks: list[dict],
                 workers, scheduler, resume: bool) -> Path:
    """Start the log of a run (a fresh run replaces an old log; a resume appends)."""
    path = Path(path)
    stamp = time.strftime("%Y-%m-%d %H:%M:%S %z")
    points = [t for t in tasks if t.get("kind") != "ramp"]
    ramps = [t for t in tasks if t.get("kind") == "ramp"]
    where = (f"on the Dask cluster at {scheduler}" if scheduler else
             f"{workers} worker process{'es' if workers and workers > 1 else ''}")
    lines = [f"granflow run.log ({'resumed' if resume else 'started'} {stamp} on "
             f"{socket.gethostname()}, pid {os.getpid()})",
             "command: " + " ".join([Path(sys.argv[0]).name] + sys.argv[1:]),
             "versions: " + ", ".join(f"{k} {v}" for k, v in provenance["versions"].items() if v)
             + (f", git {provenance['git_revision']}" if provenance.get("git_revision") else ""),
             f"tasks: {len(points)} point task(s), {len(ramps)} stress ramp(s), {where}",
             f"cost: {cost}",
             "", "# ---- the resolved spec (spec.resolved.toml) ----", spec_text.rstrip(),
             "# ---- end of the spec ----", "",
             f"# units: lengths d, stresses P_wall, energies P_wall d^2, times t in "
             f"{units.ENGINE_TIME_UNIT} (= {1 / units.spec_time(1.0):.4f} {units.SPEC_TIME_UNIT}; "
             f"the spec's durations are in {units.SPEC_TIME_UNIT})",
             "# thermo: one line per sampling interval of each point, after its header "
             "(columns: granflow/runner/runlog.py)"]
    text = "\n".join(lines) + "\n"
    if resume and path.exists():
        append(path, "\n" + text)
    else:
        tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
        tmp.write_text(text)
        os.replace(tmp, path)
    return path


class RowObserver(Writer):
    """Watches one running point or ramp row by row: the thermo lines of the log
    (``task["log"]``) and the live dump (``task["dump_every"]``, into
    ``<run folder>/dumps/<id>.lammpstrj``).  Attached to the task's simulation, it starts
    once the run is restored (:meth:`start`) and writes a line after every row (:meth:`chunk`).
    """

    def __init__(self, task: dict):
        self.id = str(task["id"])
        self.log = task.get("log")
        self.dump = None
        self.dump_every = int(task.get("dump_every") or 0)
        self.store = task.get("store")
        self.pr = None

    def start(self, sim) -> None:
        """Start observing ``sim.run`` (a PointRun or RampRun): the start (or resume) line,
        the live dump from the step of the checkpoint it continues from."""
        pr = self.pr = sim.run
        self.resumed_step = int(pr.eng.step) if sim.start["resumed_from"] else None
        if self.dump_every > 0 and self.store:
            from granflow.interop.live import LiveDump

            folder = Path(self.store).parent / "dumps"
            self.dump = LiveDump(folder / f"{self.id}.lammpstrj", self.dump_every,
                                 resume_step=self.resumed_step)
        self.is_ramp = bool(pr.is_ramp)
        self.names = pr.series_names
        self.n_total = int(pr.scene.packing.n_total)
        self._said_average = False
        self._records = len(getattr(pr, "records", []))
        # a ramp's steps judged before the current row (the hold that ended with the
        # previous row is said before the next row's line)
        self._judged = self._records
        self._rows = len(pr.rows)
        self._holding = None
        self._mark()
        if self.active:
            self._head()

    @property
    def active(self) -> bool:
        return bool(self.log) or self.dump is not None

    def _mark(self) -> None:
        eng = self.pr.eng
        self._t = time.perf_counter()
        self._step = int(eng.step)
        self._rebuilds = int(getattr(eng, "n_rebuilds", 0))
        self._travel = self._wall_travel()

    def _wall_travel(self):
        travel = self.pr.scene.wall_travel(self.pr.eng)   # None: no wall drives the cell
        return None if travel is None else float(travel)

    def _append(self, text: str) -> None:
        """Append to the log; a log that cannot be written (a full disk, a removed folder)
        is given up, never the point."""
        if not self.log:
            return
        try:
            append(self.log, text)
        except OSError:
            self.log = None

    def say(self, text: str) -> None:
        self._append("\n".join(f"# {self.id}: {t}" for t in text.splitlines()))

    def _head(self) -> None:
        if not self.log:
            return
        pr = self.pr
        sc = pr.scene
        if self.is_ramp:
            what = (f"stress ramp {pr.direction}, mu_applied "
                    f"{', '.join(f'{v:g}' for v in pr.values)}, {pr.hold_steps} steps per "
                    f"hold")
        else:
            what = (f"value {pr.value:g}, {pr.total_steps} steps planned "
                    f"({pr.plan.get('n_prelude', 0)} prelude, {pr.plan['n_steady']} steady, "
                    f"{pr.plan['n_average']} averaging)")
        every = pr.every if self.is_ramp else pr.plan["every"]
        how = (f"resumed from the checkpoint at step {self.resumed_step} (rows after it are "
               f"computed again); " if self.resumed_step else "start: ")
        head = (f"{how}{sc.config}, size {sc.size:g}, {what}; {self.n_total} grains "
                f"({int(sc.n_free)} free), dt {float(sc.dt):.4g}, a row every {every} steps")
        if self.dump is not None:
            head += f"; dump every {self.dump.every} rows: {self.dump.path}"
        self._append(f"# {self.id}: {head}\n{header_line()}")

    # ------------------------------------------------------------------ hooks
    def chunk(self, sim) -> None:
        """After a sampling interval: a line for the row it appended (a prelude interval
        appends none)."""
        pr = self.pr
        if self.active and len(pr.rows) > self._rows:
            # (the run's averaging flag after the interval is the one its row was taken with)
            self.row(bool(getattr(pr, "averaging", False)))
        self._rows = len(pr.rows)
        self._judged = len(getattr(pr, "records", []))

    def row(self, averaging: bool = False) -> None:
        pr, eng = self.pr, self.pr.eng
        r = dict(zip(self.names, pr.rows[-1]))
        now = time.perf_counter()
        step = int(eng.step)
        travel = self._wall_travel()
        dt_wall = (step - self._step) * float(eng.dt_value)
        if travel is not None and self._travel is not None and dt_wall > 0:
            v = (travel - self._travel) / dt_wall
        else:
            v = float(pr.scene.drive(pr.value).v_wall) if not self.is_ramp else math.nan
        if "mu_wall" in r:
            mu = r["mu_wall"]
        else:
            mu = r["tau_wall"] / r["P_meas"] if r["P_meas"] > 0 else math.nan
        gap = r["gap"] if "gap" in r else float(pr.scene.gap(eng))
        reb = int(getattr(eng, "n_rebuilds", 0))
        rate = self.n_total * (step - self._step) / (now - self._t) if now > self._t else math.nan
        if self.log:
            lines = self._held_lines(self._judged)   # (the hold that ended with the previous row)
            if not self.is_ramp and averaging and not self._said_average:
                reused = getattr(pr, "reused_rows", 0)
                lines.append(f"# {self.id}: averaging from step {pr.steady_end} "
                             f"({pr.plan['snapshots']} snapshots"
                             + (f"; with the steady phase's last {reused} rows, stationary "
                                "since their MSER cut" if reused else "") + ")")
                self._said_average = True
            if self.is_ramp and self._holding != r["mu_applied"]:
                lines.append(f"# {self.id}: holding mu_applied = {r['mu_applied']:g}")
                self._holding = r["mu_applied"]
            lines.append(thermo_line([self.id, step, float(r["t"]), v, mu, r["P_meas"],
                                      r["ekin"], gap, max(0, reb - self._rebuilds), rate]))
            self._append("\n".join(lines))
        if self.dump is not None:
            try:
                self.dump.row(eng, len(pr.rows))
            except OSError as exc:          # (the point goes on without its live dump)
                self.say(f"live dump stopped: {exc}")
                self.dump = None
        self._t, self._step, self._rebuilds, self._travel = now, step, reb, travel

    def _held_lines(self, upto: int | None = None) -> list[str]:
        """A ramp's steps judged since the last look (RampRun.records, up to ``upto``), one
        line each."""
        pr = self.pr
        if not self.is_ramp:
            return []
        upto = len(pr.records) if upto is None else upto
        if upto <= self._records:
            return []
        out = []
        for rec in pr.records[self._records:upto]:
            d = dict(zip(pr.record_names, rec))
            out.append(f"# {self.id}: mu_applied = {d['mu_applied']:g} "
                       f"{'flows' if d['flowing'] else 'does not flow'} (wall v_tilde "
                       f"{d['v_tilde']:.3g}, travel {d['travel']:.3g} d in the second half, "
                       f"mu_meas {d['mu_meas']:.4f}, P_meas {d['P_meas']:.4f})")
        self._records = upto
        return out

    def interrupted(self, sim) -> None:
        if self.pr is not None:
            self.say(f"interrupted at step {self.pr.eng.step}; checkpoint written (--resume "
                     f"continues)")

    def failed(self, sim, exc: BaseException) -> None:
        if self.pr is not None:
            self.say(f"failed at step {self.pr.eng.step}: {type(exc).__name__}: {exc}")

    def finish(self, sim, result: dict) -> None:
        """The end of the run; a point's result in one line (:func:`point_done_line`)."""
        if self.log:
            held = self._held_lines()
            if held:
                self._append("\n".join(held))
        self.say(f"finished at step {self.pr.eng.step} ({self.pr.wall_seconds:.1f} s of "
                 f"wall time in this point)")
        if self.log and not self.is_ramp:
            self.say(point_done_line(result))


def point_done_line(res: dict) -> str:
    """The result of a finished point, in one line of the log."""
    parts = [f"mu_wall = {res['mu_wall']:.4f} +- {res['mu_wall_err']:.4f}"]
    if res.get("v_tilde") is not None:
        parts.append(f"v_tilde = {res['v_tilde']:.4g}")
    parts.append(f"P_meas = {res['P_meas']:.4f} +- {res['P_meas_err']:.4f} "
                 f"({100 * res.get('P_meas_rel_dev', math.nan):+.1f} % of P_wall"
                 f"{', off by more than the tolerance' if res.get('pressure_off') else ''})")
    parts.append(f"E_kin = {res['ekin']:.3g}")
    checks = res.get("steady_checks") or {}
    bad = [k for k, ok in checks.items() if not ok]
    parts.append("steady" if res.get("steady") else
                 "NOT steady" + (f" ({', '.join(bad)} still drifting)" if bad else ""))
    return "result: " + ", ".join(parts)
