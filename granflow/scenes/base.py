"""What most configurations share: the defaults of the scene protocol (:mod:`.protocol`).

:class:`SceneBase` is the base class of the registered configurations.  Its class methods
answer from the spec alone (sweep values, the cost of a point, and defaults that say "nothing
of that kind" -- no NGF cell, no extra figures); its instances are scenes and get the
bookkeeping every scene has (grain counts, the drive applied through the engine's
:meth:`~granflow.dem.Engine.apply`, the run windows of a point).
"""

from __future__ import annotations

import math

import numpy as np

from granflow import units
from granflow.dem.drive import Drive
from granflow.scenes.options import material_from_spec
from granflow.scenes.prepared import SceneGrains


#: the spec keys of a configuration swept in the wall speed (sections 2.2, 4.1, 4.2): its
#: displacement windows, the adaptive sweep and the stress-controlled ramps
WALL_SPEED_KEYS = frozenset({
    "sweep.adaptive", "sweep.target_error", "run.steady_displacement_over_d",
    "run.average_displacement_over_d", "stress.mu_applied", "stress.ramps", "stress.hold_time",
    "stress.flow_displacement_over_d", "stress.start_v_tilde", "stress.wall_inertia_factor",
    "stress.servo_factor"})
#: ... of a gravity-driven one (section 4.3): time windows, the kinetic-energy criteria of
#: flow and arrest, the bisection of the bounds
GRAVITY_KEYS = frozenset({"sweep.refine_bounds", "sweep.bound_packings", "run.steady_time", "run.average_time",
                          "run.ekin_flow", "run.ekin_arrest", "run.median_filter_width",
                          "run.arrest_confirm_time"})


def wall_surfaces(result: dict) -> tuple[float, float]:
    """(bottom, top) wall surfaces of a channel point's result (the moving top wall's at its
    mean position; the scenes' ``slip``); results without them (the inclined plane's base,
    or stores written before walls were measured): the grain tops of rows of unit grains,
    0.5 d from the centre lines."""
    w = result.get("walls") or {}
    if "wall_surfaces" in w:
        lo, hi = w["wall_surfaces"]
        return float(lo), float(hi)
    return 0.5, float(result["gap"]) - 0.5


def sampling(scene, run, value: float) -> tuple[int, int, int]:
    """(steady steps, averaging steps, steps per sampling interval) of a point of ``scene`` at
    ``value`` under the spec's [run]: the windows of :meth:`SceneBase.windows` in whole
    sampling intervals, ``run.snapshots`` of them averaged (at least 2).  The runner plans a
    point with it, a LAMMPS deck takes its averaging run from it."""
    dt = scene.dt
    n_snap = max(2, int(run.snapshots))
    t_steady, t_avg = scene.windows(run, value)
    every = max(1, int(round(t_avg / dt / n_snap)))
    return every * max(1, int(math.ceil(t_steady / dt / every))), every * n_snap, every


def spec_dt(spec) -> float:
    """The time step of a spec's runs (``run.dt_over_tau_c`` tau_c of its material)."""
    return material_from_spec(spec).dt(spec.run.dt_over_tau_c)


class SceneBase(SceneGrains):
    """Defaults of a configuration (class level) and of its scenes (instances)."""

    # ------------------------------------------------------------------ configuration
    thresholds: str | None = None
    gravity_driven = False
    #: a wall held at P_wall by the servo (section 2.2); the inclined plane's free surface has none
    servo_wall = True
    mu_I = False
    polar = False
    ngf_config: str | None = None
    ngf_match: str | None = None
    ngf_profile_v_tilde: float | None = None
    ngf_symmetric = False
    #: the flowing start (section 4.3): the sweep value it starts at and for how long
    prelude_value: float | None = None
    prelude_time = 0.0          # the flowing start's duration, in sqrt(m/P_wall)

    @property
    def config(self) -> str:
        return self.name

    @classmethod
    def sweep_values(cls, spec) -> list[float]:
        return [float(v) for v in getattr(spec.sweep, cls.spec.sweep)]

    @classmethod
    def wall_speed_for(cls, size: float, value: float, p_wall: float) -> float:
        """The wall speed of sweep value v_tilde at a size: v_tilde size sqrt(P_wall / m)
        (section 4.1, with ell -> H or R)."""
        return units.wall_speed(value, size, p_wall)

    @classmethod
    def estimate_steps(cls, spec, index: int, value: float) -> int:
        """Steps of a point from the spec alone (the rules of :meth:`windows`, nominal size)."""
        dt = spec_dt(spec)
        if cls.gravity_driven:
            # (a servo wall's light start-up, half the steady window, comes before the windows:
            # granflow.runner.dem_point.PointRun.light_first)
            light = 0.5 * spec.run.steady_time if cls.servo_wall else 0.0
            total = cls.prelude_time + light + spec.run.steady_time + spec.run.average_time
            return int(units.spec_time(total, float(spec.loading.P_wall)) / dt)
        v = cls.wall_speed_for(float(spec.geometry.sizes[index]), value,
                               float(spec.loading.P_wall))
        disp = spec.run.steady_displacement_over_d + spec.run.average_displacement_over_d
        return int(disp / v / dt)

    @classmethod
    def ngf_cell(cls, spec, index: int):
        """The NGF problem of the paper's cell for size ``index`` (None: no NGF cell)."""
        return None

    @classmethod
    def cell_dimensions(cls, size: float, points: list[dict]) -> dict:
        """The cell as simulated, from its points' results (for the NGF model in it)."""
        return {}

    @classmethod
    def ngf_cell_as_simulated(cls, size: float, dims: dict):
        """The NGF problem of the cell with the measured dimensions ``dims`` (None: none)."""
        return None

    @classmethod
    def paper_coordinate(cls, coord, result: dict) -> np.ndarray:
        """The NGF solution's coordinate of a point's measurement lines."""
        return np.asarray(coord, float)

    @classmethod
    def steady_profile(cls, result: dict, size: float) -> dict | None:
        """A point's steady profile normalised as the paper's Figs. 2d, 3d show it:
        ``{"x", "v", "mu", "anticipated"}`` (arrays), or None."""
        return None

    @classmethod
    def ngf_profile(cls, x, v, v_wall: float):
        """An NGF steady profile in the coordinate and normalisation of :meth:`steady_profile`."""
        return np.asarray(x, float), np.asarray(v, float) / v_wall

    @classmethod
    def figures(cls, spec, dem: dict) -> list:
        """Figures of this configuration's own beyond the common ones of a run:
        (file name, draw(path)) pairs."""
        return []

    @classmethod
    def report_lines(cls, spec, dem: dict) -> list[str]:
        """Lines of report.md of this configuration's own (markdown)."""
        return []

    # ------------------------------------------------------------------ scene
    def servo(self, g_p: float) -> Drive:
        """The servo settings at damping ``g_p`` (a cell without a servo: nothing)."""
        return Drive()

    def load(self, mu_applied: float, inertia_factor: float = 1.0) -> Drive:
        raise ValueError(f"{self.name}: no wall to load (the cell is not driven by a wall)")

    def set_value(self, eng, value: float) -> None:
        """Change the drive of a running engine (a warm start, the end of a flowing start)."""
        eng.apply(self.drive(value))

    def set_servo_damping(self, eng, g_p: float) -> None:
        """Servo damping of the servo wall (the runner lightens it during start-up)."""
        eng.apply(self.servo(g_p))

    def set_load(self, eng, mu_applied: float, inertia_factor: float = 1.0) -> None:
        eng.apply(self.load(mu_applied, inertia_factor))

    def wall_speed(self, value: float) -> float:
        return self.drive(value).v_wall

    def v_tilde(self, v_wall: float) -> float | None:
        """The paper's dimensionless wall speed (None for a gravity-driven cell)."""
        if self.gravity_driven:
            return None
        return units.v_tilde(v_wall, self.size, self.p_wall)

    def windows(self, run, value: float) -> tuple[float, float]:
        """(steady, averaging) durations of a point from the spec's [run], in engine time
        units: a gravity-driven cell's times (given in sqrt(m/P_wall), :func:`units.spec_time`),
        else wall displacements over the wall speed."""
        if self.gravity_driven:
            return (units.spec_time(run.steady_time, self.p_wall),
                    units.spec_time(run.average_time, self.p_wall))
        v = abs(self.wall_speed(value))
        if v <= 0:
            raise ValueError(f"sweep value {value}: the wall speed must be > 0")
        return float(run.steady_displacement_over_d) / v, float(run.average_displacement_over_d) / v

    def prelude(self, value: float) -> tuple[float, float] | None:
        """The flowing start of a point at ``value``: (its sweep value, its duration), or None."""
        if self.prelude_value is None:
            return None
        return max(self.prelude_value, value), units.spec_time(self.prelude_time, self.p_wall)

    def wall_travel(self, eng) -> float | None:
        """Distance the driving wall has moved since the engine's state was set; None for a
        cell that no wall drives (the inclined plane).  Wall-driven configurations define
        their own."""
        return None

    def slip(self, prof: dict, out: dict, layer: float = 1.0) -> dict | None:
        """How the first layer of grains slides along the walls (None: not measured)."""
        return None

    def summary(self, prof: dict, out: dict, frames) -> dict:
        """The configuration's own numbers of a point (added to its result)."""
        return {}

    def fields_region(self, out: dict) -> tuple[float, float]:
        """Where a point's fields are binned: between the walls' surfaces."""
        return wall_surfaces(out)

    def central_bins(self, coord, lo: float, hi: float) -> np.ndarray:
        """The bins of a point's fields its scalar summaries average over: every bin but the
        two next to the walls."""
        mid = np.zeros(np.asarray(coord).size, bool)
        mid[1:-1] = True
        return mid
