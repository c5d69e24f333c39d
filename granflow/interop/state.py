"""What an export needs, as plain data: one DEM state and the parameters of its scene.

:class:`GrainState` is one frame (every grain, wall grains included, in the engine's order:
free grains first, then the grains of wall 1, 2, ...), from a live engine
(:func:`state_from_engine`) or a stored snapshot (:func:`granflow.interop.source`).
:class:`DemParams` is everything a LAMMPS deck needs to continue that state as granflow
would: the contact law of section 2.1, the time step, gravity and each wall's motion
(:class:`WallMotion`: fixed, prescribed velocity or rotation, servo to P_wall, section 2.2).
It is read from a live engine (:func:`params_from_engine`) or from a scene and its sweep
value (:func:`params_from_scene`), which asks the scene to apply its drive to a recorder, so
the drive is the scene's own and not restated here.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class GrainState:
    """One frame: per-grain arrays (N rows), the simulation box and its periodic axes.

    ``kind`` is 0 for free grains and w + 1 for the grains of wall w (the engine's code);
    ``omega`` is None where the source did not record spins (stored snapshots hold x and v
    only).  ``extra`` holds further per-grain arrays (e.g. the Appendix A ``stress``).
    """

    x: np.ndarray
    v: np.ndarray
    radius: np.ndarray
    kind: np.ndarray
    box: tuple
    periodic: tuple
    time: float = 0.0
    step: int | None = None
    omega: np.ndarray | None = None
    extra: dict = field(default_factory=dict)
    title: str = "granflow state"

    def __post_init__(self):
        self.x = np.asarray(self.x, dtype=float).reshape(-1, 2)
        n = self.x.shape[0]
        self.v = np.asarray(self.v, dtype=float).reshape(n, 2)
        self.radius = np.asarray(self.radius, dtype=float).reshape(n)
        self.kind = np.asarray(self.kind, dtype=int).reshape(n)
        if self.omega is not None:
            self.omega = np.asarray(self.omega, dtype=float).reshape(n)
        (xlo, xhi), (ylo, yhi) = self.box
        self.box = ((float(xlo), float(xhi)), (float(ylo), float(yhi)))
        self.periodic = tuple(bool(p) for p in self.periodic)
        if not (xhi > xlo and yhi > ylo):
            raise ValueError(f"empty box {self.box}")
        if np.any(self.radius <= 0) or np.any(self.kind < 0):
            raise ValueError("radii must be > 0 and kinds >= 0")
        for k, a in self.extra.items():
            if np.shape(a)[:1] != (n,):
                raise ValueError(f"per-grain array {k!r} has {np.shape(a)[:1]} rows, not {n}")

    @property
    def n(self) -> int:
        return int(self.x.shape[0])

    @property
    def n_free(self) -> int:
        return int(np.sum(self.kind == 0))

    @property
    def n_kinds(self) -> int:
        return int(self.kind.max()) + 1 if self.n else 1


@dataclass(frozen=True)
class WallMotion:
    """One rigid wall (the grains of kind ``kind``) and how it moves (section 2.2).

    mode "fixed", "translate" (at ``velocity``) or "rotate" (at ``omega`` about ``centre``);
    servo "none", "translate" (along the outward unit ``servo_dir``) or "radial" (a ring about
    ``centre``) with dH/dt = (F_n - P L) / g_p.
    """

    name: str
    kind: int
    mode: str = "fixed"
    velocity: tuple = (0.0, 0.0)
    omega: float = 0.0
    centre: tuple = (0.0, 0.0)
    servo: str = "none"
    servo_dir: tuple = (0.0, 1.0)
    P: float = 0.0
    L: float = 0.0
    g_p: float = 0.0


@dataclass(frozen=True)
class DemParams:
    """Contact law (section 2.1), time step, gravity, walls: what a LAMMPS deck needs."""

    kn: float
    kt: float
    e: float
    mu_surf: float
    dt: float
    gravity: tuple = (0.0, 0.0)
    walls: tuple = ()
    periodic: tuple = (False, False)
    friction: bool = True
    skin: float = 0.2
    label: str = ""


def _walls(effects, vel, omega, P, L, gp) -> tuple:
    out = []
    for w, wall in enumerate(effects.walls):
        servo = wall.servo != "none"
        out.append(WallMotion(
            name=wall.name, kind=w + 1, mode=wall.mode.value,
            velocity=tuple(map(float, vel[w])) if wall.mode.value == "translate" else (0.0, 0.0),
            omega=float(omega[w]) if wall.mode.value == "rotate" else 0.0,
            centre=tuple(map(float, wall.centre)), servo=wall.servo,
            servo_dir=tuple(map(float, wall.servo_dir)),
            P=float(P[w]) if servo else 0.0, L=float(L[w]) if servo else 0.0,
            g_p=float(gp[w]) if servo else 0.0))
    return tuple(out)


def params_from_engine(eng, label: str = "") -> DemParams:
    """The parameters a live :class:`granflow.dem.Engine` runs with right now."""
    mat = eng.material
    walls = [eng.walls()[w.name] for w in eng.effects.walls]
    return DemParams(kn=mat.kn, kt=mat.kt, e=mat.e, mu_surf=mat.mu_surf, dt=eng.dt_value,
                     gravity=eng.gravity_vector(),
                     walls=_walls(eng.effects, [w.velocity for w in walls],
                                  [w.omega for w in walls], [w.P for w in walls],
                                  [w.L for w in walls], [w.g_p for w in walls]),
                     periodic=tuple(eng.effects.periodic), friction=eng.effects.friction,
                     skin=eng.s.skin_value, label=label)


def _drive_settings(eff, *drives):
    """Each wall's (velocity, omega, P, L, g_p) after the drive records ``drives`` (in order)
    are applied to walls at rest without a servo."""
    n = eff.n_walls
    vel, omega, P, L, gp = np.zeros((n, 2)), np.zeros(n), np.zeros(n), np.zeros(n), np.zeros(n)
    gravity = (0.0, 0.0)
    for drv in drives:
        for name, s in drv.servo.items():
            w = eff.wall_index(name)
            P[w], L[w], gp[w] = s.P, s.L, s.g_p
        for name, wd in drv.walls.items():
            w = eff.wall_index(name)
            if wd.velocity is not None:
                vel[w] = wd.velocity
            if wd.omega is not None:
                omega[w] = wd.omega
        if drv.gravity is not None:
            gravity = tuple(map(float, drv.gravity))
    return vel, omega, P, L, gp, gravity


def params_from_scene(scene, value: float, label: str = "") -> DemParams:
    """The parameters of ``scene`` at sweep ``value`` in steady state: its drive, and the
    servo at the spec's g_p (the runner lightens it only during the start-up)."""
    eff = scene.effects()
    drives = [scene.drive(value)] + ([scene.servo(scene.g_p)] if eff.any_servo else [])
    vel, omega, P, L, gp, gravity = _drive_settings(eff, *drives)
    mat = scene.material
    skin = float(getattr(scene, "engine_kw", {}).get("skin", 0.2))
    return DemParams(kn=mat.kn, kt=mat.kt, e=mat.e, mu_surf=mat.mu_surf, dt=float(scene.dt),
                     gravity=gravity if eff.gravity else (0.0, 0.0),
                     walls=_walls(eff, vel, omega, P, L, gp),
                     periodic=tuple(eff.periodic), friction=eff.friction, skin=skin,
                     label=label)


def state_from_engine(eng, title: str = "granflow state") -> GrainState:
    """The current state of a live engine, spins included."""
    snap = eng.snapshot(float64=False)
    return GrainState(x=snap["x"], v=snap["v"], radius=snap["radius"], kind=snap["kind"],
                      box=eng.bounds, periodic=eng.effects.periodic,
                      time=eng.step * eng.dt_value, step=int(eng.step), omega=snap["omega"],
                      title=title)


