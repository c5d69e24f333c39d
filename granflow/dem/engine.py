"""DEM engine: the state of a system of disks and the time loop that advances it (section 2.1).

An :class:`Engine` holds the state -- its Taichi fields (grains, walls, globals), the host API
that sets them (a state, a scene's drive record, dt), checkpoints and the read-out
(``snapshot()``, ``walls()``, ``wall_sums()``...; no code outside granflow/dem/ touches a
field) -- and a time loop, a strategy chosen by name when it is built (:func:`resolve_loop`,
:data:`TIME_LOOPS`):

* ``serial`` (:mod:`granflow.dem.serial`, the CPU design): one kernel launch for many steps on
  one thread, a half neighbour list, forces in a fixed pair order;
* ``parallel`` (:mod:`granflow.dem.parallel`, the GPU design): every loop over grains in
  parallel, full sorted neighbour rows gathered per grain, a few launches per step.

Both compute the contact law of :mod:`granflow.dem.contacts` and the wall laws of
:mod:`granflow.dem.walls` with the kinematics they share (:mod:`granflow.dem.loop`), so both
are bitwise deterministic whatever the thread count, and a restart from a checkpoint continues
exactly.  The measurements behind the two designs: docs/performance.md.

* Effects (friction, gravity, periodic axes, each wall's motion and servo) are compile-time
  constants: an absent effect is not in the kernels, and a frictionless scene allocates no
  history.
* Engines are pooled by shape (:meth:`Engine.acquire`): Taichi compiles a data-oriented
  kernel per instance.
* Errors (neighbour-list overflow, non-finite values, lost grains, absurd overlaps) are
  raised through a flag checked after every launch, naming the grain and the step.

Units: d = rho_s = 1 (grain mass pi r^2, moment of inertia m r^2 / 2 for a disk).
"""


import math

import numpy as np
import taichi as ti

from granflow.dem import backend, limits
from granflow.dem.contacts import stored_contact_force
from granflow.dem.drive import Drive, WallState
from granflow.dem.effects import Effects, WallMode
from granflow.dem.errors import ERR_NONE, ERR_TEXT, EngineError
from granflow.dem.material import Material
from granflow.dem.parallel import ParallelLoop
from granflow.dem.serial import SerialLoop
from granflow.dem.state import State, cell_count
from granflow.units import damping_ratio

#: compiled engines by shape, for :meth:`Engine.acquire`
_POOL: dict = {}

#: the time loops by name: the strategy an engine holds
TIME_LOOPS = {"serial": SerialLoop, "parallel": ParallelLoop}


def _float_bounds(bounds) -> tuple:
    (xlo, xhi), (ylo, yhi) = bounds
    return ((float(xlo), float(xhi)), (float(ylo), float(yhi)))


def _check_periodic(effects: Effects, bounds, cell_size: float) -> None:
    """A periodic side must span 3 cells at least (the cell grid's neighbourhood)."""
    for axis, (lo, hi) in enumerate(bounds):
        if effects.periodic[axis] and math.floor((hi - lo) / cell_size) < 3:
            raise ValueError(f"periodic length {hi - lo} along axis {axis} is shorter than "
                             f"3 cells of {cell_size} (2 max radius + skin)")


LOOPS = ("auto", "serial", "parallel")


def resolve_loop(loop: str, arch: str = "cpu") -> str:
    """The time loop an engine runs: ``serial`` (one kernel launch for many steps, one thread:
    the CPU design) or ``parallel`` (a few launches per step, every loop over grains in
    parallel: the GPU design, and many CPU cores for one large system); ``auto`` is serial on
    the CPU and parallel on a GPU."""
    if loop not in LOOPS:
        raise ValueError(f"unknown time loop {loop!r}; allowed: {', '.join(LOOPS)}")
    if loop == "auto":
        return "serial" if arch == "cpu" else "parallel"
    return loop


@ti.data_oriented
class Engine:
    """A DEM system of ``n_grains`` disks (free grains first, then wall grains), advanced by
    the time loop ``loop`` (``time_loop``: a :class:`~granflow.dem.serial.SerialLoop` or a
    :class:`~granflow.dem.parallel.ParallelLoop`)."""

    def __init__(self, effects: Effects, material: Material, n_grains: int, *, dt: float,
                 bounds, skin: float = 0.2, max_pairs_per_grain: int = 12,
                 precision: str = "float64", arch: str = "cpu", threads: int = 1,
                 max_radius: float = 0.6, loop: str = "auto"):
        # before Taichi is (re)initialised: a refused float32 must not reset other engines
        limits.emit(limits.check_precision(precision, material, bounds))
        self.gen = backend.ensure(arch, precision, threads)
        self.precision = precision
        self.loop = resolve_loop(loop, arch)
        self.max_radius = float(max_radius)
        self.bounds = _float_bounds(bounds)
        _check_periodic(effects, self.bounds, 2.0 * self.max_radius + float(skin))
        #: the fields and sizes the engine and its time loop share (granflow.dem.state)
        self.s = State(effects, n_grains, real=ti.f64 if precision == "float64" else ti.f32,
                       bounds=self.bounds, skin=skin, max_radius=self.max_radius,
                       max_pairs_per_grain=max_pairs_per_grain, arch=arch,
                       threads=int(backend.current()[2]))   # (0 asked for: all the cores)
        # the time loop, with its neighbour list and cells (before any field is touched: one
        # tree for all of an engine's fields)
        self.time_loop = TIME_LOOPS[self.loop](self.s)
        # host-side bookkeeping
        self.step = 0
        self.sum_steps = 0
        self._have_state = False
        self._set_material(material)
        self.dt_value = float(dt)
        self.s.dt[None] = self.dt_value
        self.s.set_bounds(self.bounds)
        for w, wall in enumerate(effects.walls):
            self.s.w_dir[w] = list(wall.servo_dir)
            self.s.w_centre[w] = list(wall.centre)
            self.s.w_ddir[w] = list(wall.drive_dir)
            self.s.w_inertia[w] = 1.0

    @property
    def effects(self) -> Effects:
        """What the scene calls for (compiled into the kernels)."""
        return self.s.effects

    @property
    def threads(self) -> int:
        """The threads the engine's Taichi runtime runs on."""
        return self.s.threads

    def _set_material(self, material: Material) -> None:
        """The contact law's coefficients as the kernels take them (:meth:`_law`)."""
        self.material = material
        self._kn = material.kn
        self._kt = material.kt
        self._cdamp = damping_ratio(material.e)
        self._mu = material.mu_surf

    # ------------------------------------------------------------------ reuse
    @classmethod
    def acquire(cls, effects: Effects, material: Material, n_grains: int, *, dt: float, bounds,
                skin: float = 0.2, max_pairs_per_grain: int = 12, precision: str = "float64",
                arch: str = "cpu", threads: int = 1, max_radius: float = 0.6,
                loop: str = "auto", pool: str = "runs") -> "Engine":
        """An engine for this scene, reusing an already compiled one of the same shape.

        Taichi compiles a data-oriented kernel per instance (2-5 s here), so a sweep that
        builds a new Engine per point would recompile every time.  Engines are pooled by
        everything that is baked into their kernels or allocations (effects, grain count,
        pair capacity, skin, maximum radius, precision, backend); material, dt and domain
        bounds are runtime values, reset here (the time loop, ``loop``, is part of the
        shape).  The caller then calls ``set_state``; the
        reused engine's trajectory is bitwise that of a fresh one (tests/test_dem_engine.py).
        ``pool`` names a pool of its own (a packing's preparation keeps its engines apart from
        the runs', so that it never overwrites the state of an engine a caller holds).
        """
        limits.emit(limits.check_precision(precision, material, bounds))
        gen = backend.ensure(arch, precision, threads)
        loop = resolve_loop(loop, arch)
        key = (pool, effects, int(n_grains), int(max_pairs_per_grain), float(skin),
               float(max_radius), precision, arch, int(threads), loop)
        eng = _POOL.get(key)
        if eng is not None and eng.gen == gen and eng._cells_for(bounds) <= eng.s.max_cells:
            eng.reconfigure(material, dt=dt, bounds=bounds)
            return eng
        eng = cls(effects, material, n_grains, dt=dt, bounds=bounds, skin=skin,
                  max_pairs_per_grain=max_pairs_per_grain, precision=precision, arch=arch,
                  threads=threads, max_radius=max_radius, loop=loop)
        _POOL[key] = eng
        return eng

    def _cells_for(self, bounds) -> int:
        return cell_count(bounds, self.s.cell_size)

    def reconfigure(self, material: Material, *, dt: float, bounds):
        """New material, time step and bounds for a pooled engine (before ``set_state``)."""
        b = _float_bounds(bounds)
        _check_periodic(self.effects, b, self.s.cell_size)
        if self._cells_for(b) > self.s.max_cells:
            raise ValueError("bounds need more cells than this engine allocated")
        limits.emit(limits.check_precision(self.precision, material, b))
        self._set_material(material)
        self._have_state = False
        self.set_dt(dt)
        self.bounds = b
        self.s.set_bounds(b)
        self.step = 0
        self.time_loop.n_rebuilds = 0
        self.sum_steps = 0

    # ------------------------------------------------------------------ host API
    def set_state(self, x, radius, kind, v=None, omega=None):
        """Positions, radii and kinds (0 free, w + 1 for grains of wall w); free grains first.
        Gravity is reset to zero: set it after the state."""
        x = np.asarray(x, dtype=float)
        radius = np.asarray(radius, dtype=float)
        kind = np.asarray(kind, dtype=np.int32)
        N = self.s.N
        if x.shape != (N, 2) or radius.shape != (N,) or kind.shape != (N,):
            raise ValueError(f"state arrays must have shapes ({N}, 2), ({N},), ({N},)")
        n_free = int(np.sum(kind == 0))
        if np.any(kind[:n_free] != 0):
            raise ValueError("free grains (kind 0) must come before wall grains")
        if np.any(kind > self.effects.n_walls) or np.any(kind < 0):
            raise ValueError(f"kind must be in 0..{self.effects.n_walls}")
        if np.any(radius <= 0) or radius.max() > self.max_radius:
            raise ValueError(f"radii must be in (0, max_radius = {self.max_radius}]")
        self._rmin = float(radius[kind == 0].min() if n_free else radius.min())
        limits.emit(limits.check_dt(self.dt_value, self.material, self._rmin))
        m = np.pi * radius**2
        inv_m = np.where(kind == 0, 1.0 / m, 0.0)
        inv_I = np.where(kind == 0, 2.0 / (m * radius**2), 0.0)
        self.s.x.from_numpy(self._wrap(x))
        self.s.x0.from_numpy(x)
        self.s.rad.from_numpy(radius)
        self.s.kind.from_numpy(kind)
        self.s.inv_m.from_numpy(inv_m)
        self.s.inv_I.from_numpy(inv_I)
        self.s.v.from_numpy(np.zeros((N, 2)) if v is None else np.asarray(v, dtype=float))
        self.s.om.from_numpy(np.zeros(N) if omega is None else np.asarray(omega, dtype=float))
        self.s.vp.copy_from(self.s.v)
        # A new state starts its walls afresh: displacement, angle, radius change, servo speed
        # and forces of an earlier run of a reused (pooled) engine must not carry over.
        self._reset_walls()
        self.sum_steps = 0
        self.s.n_free[None] = n_free
        self.time_loop.clear_contacts()
        self._have_state = True
        # A new state starts without gravity (call set_gravity after set_state, which adds it
        # to these forces): a pooled engine used to keep the previous run's gravity in the
        # kernel sum where a fresh one had none, and the different rounding made a point's
        # (chaotic) trajectory depend on which point its worker process had run before.
        self.s.gravity[None] = [0.0, 0.0]
        self._rebuild_and_forces()

    def _wrap(self, x):
        x = np.array(x, dtype=float)
        for a in range(2):
            if self.effects.periodic[a]:
                lo, hi = self.bounds[a]
                x[:, a] = lo + np.mod(x[:, a] - lo, hi - lo)
        return x

    def set_gravity(self, g):
        if not self.effects.gravity:
            raise ValueError("this scene was built without gravity (Effects.gravity = False)")
        g = np.array(list(map(float, g)))
        if self._have_state:
            # The stored forces F(t) feed the next step's first half-kick, so they must carry
            # the new gravity too (else x is off by g dt t / 2): add the change to the free
            # grains' forces.
            dg = g - self.s.gravity.to_numpy()
            if np.any(dg != 0):
                nf = int(self.s.n_free[None])
                f = self.s.f.to_numpy()
                f[:nf] += (np.pi * self.s.rad.to_numpy()[:nf] ** 2)[:, None] * dg
                self.s.f.from_numpy(f)
        self.s.gravity[None] = list(g)

    def set_wall_velocity(self, wall, vel):
        """Prescribed velocity of a translating wall (by name, or index)."""
        w = self._wall(wall, (WallMode.TRANSLATE,))
        self.s.w_vel[w] = list(map(float, vel))

    def set_wall_omega(self, wall, omega: float):
        """Prescribed angular velocity of a rotating wall (by name, or index)."""
        w = self._wall(wall, (WallMode.ROTATE,))
        self.s.w_omega[w] = float(omega)

    def set_wall_load(self, wall, load: float, inertia: float):
        """Stress control of a wall (by name, or index): applied force along its
        ``drive_dir`` (translating wall) or torque about its centre (rotating wall), and its
        mass or moment of inertia."""
        w = self.effects.wall_index(wall)
        spec = self.effects.walls[w]
        if spec.drive != "load":
            raise ValueError(f"wall {spec.name!r} is driven kinematically, not by a load")
        if not (inertia > 0 and math.isfinite(inertia) and math.isfinite(load)):
            raise ValueError("a load-driven wall needs a finite load and an inertia > 0")
        self.s.w_load[w], self.s.w_inertia[w] = float(load), float(inertia)

    def set_servo(self, wall, P: float, L: float, g_p: float):
        """Target pressure P_wall, wall length L and damping g_p of a wall's servo (by name,
        or index)."""
        w = self.effects.wall_index(wall)
        spec = self.effects.walls[w]
        if spec.servo == "none":
            raise ValueError(f"wall {spec.name!r} has no servo")
        if not (g_p > 0 and L > 0):
            raise ValueError("servo needs g_p > 0 and L > 0")
        if P > 0:
            limits.emit(limits.check_servo(float(g_p), self.dt_value, self.material.kn, float(L),
                                           e=self.material.e, strict=False))
        self.s.w_P[w], self.s.w_L[w], self.s.w_gp[w] = float(P), float(L), float(g_p)

    def wall_motion(self) -> dict:
        """Each wall's current velocity, angular velocity, displacement and angle (arrays in
        the order of the walls)."""
        W = self.effects.n_walls
        return {"velocity": self.s.w_vel.to_numpy()[:W], "omega": self.s.w_omega.to_numpy()[:W],
                "displacement": self.s.w_disp.to_numpy()[:W], "angle": self.s.w_phi.to_numpy()[:W]}

    def apply(self, drive: Drive) -> None:
        """Apply a scene's drive record: each named wall's servo, prescribed motion and load,
        then gravity (None: left as it is).  The settings are independent of each other, so
        the order does not matter to a trajectory."""
        for name, servo in drive.servo.items():
            self.set_servo(name, servo.P, servo.L, servo.g_p)
        for name, wd in drive.walls.items():
            if wd.velocity is not None:
                self.set_wall_velocity(name, wd.velocity)
            if wd.omega is not None:
                self.set_wall_omega(name, wd.omega)
        for name, load in drive.load.items():
            self.set_wall_load(name, load.value, load.inertia)
        if drive.gravity is not None:
            self.set_gravity(drive.gravity)

    def _wall(self, wall, modes) -> int:
        w = self.effects.wall_index(wall)
        spec = self.effects.walls[w]
        if spec.mode not in modes:
            raise ValueError(f"wall {spec.name!r} is {spec.mode.value}, not {modes[0].value}")
        return w

    def set_dt(self, dt: float):
        if self._have_state:
            limits.emit(limits.check_dt(float(dt), self.material, self._rmin))
        self.dt_value = float(dt)
        self.s.dt[None] = self.dt_value

    def run(self, nsteps: int, callback=None, every: int = 0):
        """Advance ``nsteps`` steps (rebuilding neighbour lists as needed)."""
        if not self._have_state:
            raise RuntimeError("set_state() first")
        if backend.generation() != self.gen:
            raise RuntimeError("Taichi was re-initialised; this engine's fields are gone")
        left = int(nsteps)
        while left > 0:
            chunk = left if not every else min(left, every - self.step % every)
            k = self.time_loop.steps(chunk, self.step, *self._law())
            self.step += k
            self.sum_steps += k
            left -= k
            self._check()
            # (k == 0: a step stopped for a rebuild right at a multiple already called back)
            if callback is not None and every and k > 0 and self.step % every == 0:
                callback(self)

    def _law(self):
        """The contact law's coefficients, as the kernels take them: kn, kt, cdamp, mu."""
        return self._kn, self._kt, self._cdamp, self._mu

    def _rebuild_and_forces(self):
        self.time_loop.rebuild(self.step, self._kn, self._cdamp)
        self._check()
        self.time_loop.forces(*self._law())
        self._check()

    @property
    def n_rebuilds(self) -> int:
        """Neighbour-list builds since the state was set (or the engine reconfigured)."""
        return self.time_loop.n_rebuilds

    def _check(self):
        code = int(self.s.err[None])
        if code == ERR_NONE:
            return
        grain = int(self.s.err_grain[None])
        step = int(self.s.err_step[None])
        self.s.err[None] = 0
        msg = ERR_TEXT[code].format(grain=grain, cap=self.time_loop.cap)
        # step -1 is the force evaluation of set_state (before the next step)
        where = f"step {step}" if step >= 0 else f"step {self.step} (initial state)"
        raise EngineError(f"{where}: {msg}")

    # ------------------------------------------------------------------ readout
    def state(self) -> dict:
        """Copies of the dynamic state (numpy), enough to restart bitwise (checkpoint)."""
        out = {k: getattr(self.s, k).to_numpy() for k in
               ("x", "v", "om", "f", "tq", "dsp", "w_disp", "w_phi", "w_dR", "w_sv", "w_fn",
                "w_G", "w_force", "w_torque", "w_vel", "w_omega")}
        out.update(self.time_loop.pair_state())
        out["step"] = np.int64(self.step)
        return out

    def restore(self, st: dict):
        """Continue from :meth:`state` output of an engine of the same scene."""
        # (a non-finite checkpoint is refused: it would run on silently)
        for k in ("x", "v", "om"):
            a = np.asarray(st[k], dtype=float).reshape(self.s.N, -1)
            bad = np.flatnonzero(~np.all(np.isfinite(a), axis=1))
            if bad.size:
                raise EngineError(f"step {int(st['step'])}: checkpoint has a non-finite "
                                  f"{k} for grain {bad[0]}")
        problem = limits.checkpoint_problem(st["x"], self.s.rad.to_numpy(), self.s.kind.to_numpy(),
                                            st["pairs"], self.bounds, self.effects.periodic,
                                            step=int(st["step"]))
        if problem:
            raise EngineError(problem)
        for k in ("x", "v", "om", "f", "tq", "dsp", "w_disp", "w_phi", "w_dR", "w_sv", "w_fn",
                  "w_force", "w_torque"):
            getattr(self.s, k).from_numpy(np.asarray(st[k]))
        # (checkpoints written before the semi-implicit servo have no w_G)
        self.s.w_G.from_numpy(np.asarray(st.get("w_G", np.zeros(self.s.W)),
                                         dtype=self.s.w_fn.to_numpy().dtype))
        # (a load-driven wall's speed is dynamic state; older checkpoints keep the scene's)
        for k in ("w_vel", "w_omega"):
            if k in st:
                getattr(self.s, k).from_numpy(np.asarray(st[k]))
        self.time_loop.restore_contacts(st, self._kn, self._cdamp)
        self._check()
        self.step = int(st["step"])

    def kinetic_energy(self) -> np.ndarray:
        """Translational + rotational kinetic energy of each free grain."""
        nf = int(self.s.n_free[None])
        v = self.s.v.to_numpy()[:nf]
        om = self.s.om.to_numpy()[:nf]
        r = self.s.rad.to_numpy()[:nf]
        m = np.pi * r**2
        return 0.5 * m * np.sum(v * v, axis=1) + 0.25 * m * r * r * om * om

    def wall_forces(self) -> tuple[np.ndarray, np.ndarray]:
        """Force (vector) and torque about each wall's centre from the grains, last step."""
        W = self.effects.n_walls
        return self.s.w_force.to_numpy()[:W], self.s.w_torque.to_numpy()[:W]

    def wall_sums(self, reset: bool = True) -> dict:
        """Sums over steps of each wall's force, torque and servo normal force since the last
        reset: arrays in the order of ``names`` (the walls' names)."""
        W = self.effects.n_walls
        out = {"force": self.s.w_fsum.to_numpy()[:W], "torque": self.s.w_tsum.to_numpy()[:W],
               "normal": self.s.w_fnsum.to_numpy()[:W], "steps": self.sum_steps,
               "names": self.effects.wall_names}
        if reset:
            self.s.w_fsum.fill(0)
            self.s.w_tsum.fill(0)
            self.s.w_fnsum.fill(0)
            self.sum_steps = 0
        return out

    def n_contacts(self) -> int:
        return self.time_loop.count_contacts()

    def snapshot(self, what=("x", "v", "omega", "radius", "kind"), *,
                 float64: bool = True) -> dict:
        """Copies (numpy) of every grain's state, wall grains included, in the engine's order
        (free grains first): any of ``x``, ``v``, ``omega``, ``radius``, ``kind``; with
        ``n_free``, ``step`` and ``t`` = step dt.  ``float64``: the real arrays as float64
        (else in the engine's precision, as the fields hold them)."""
        fields = {"x": self.s.x, "v": self.s.v, "omega": self.s.om, "radius": self.s.rad,
                  "kind": self.s.kind}
        out = {}
        for k in what:
            a = fields[k].to_numpy()
            out[k] = a if k == "kind" or not float64 else a.astype(float)
        out.update(n_free=int(self.s.n_free[None]), step=int(self.step),
                   t=float(self.step * self.dt_value))
        return out

    def walls(self) -> dict:
        """Each wall's state by name (:class:`granflow.dem.drive.WallState`, copies)."""
        W = self.effects.n_walls
        if not W:
            return {}
        a = {k: getattr(self.s, k).to_numpy()[:W].astype(float) for k in
             ("w_vel", "w_omega", "w_disp", "w_phi", "w_dR", "w_sv", "w_P", "w_L", "w_gp",
              "w_load", "w_inertia", "w_force", "w_torque")}
        return {wall.name: WallState(
            name=wall.name, velocity=tuple(a["w_vel"][w]), omega=float(a["w_omega"][w]),
            displacement=tuple(a["w_disp"][w]), angle=float(a["w_phi"][w]),
            radius_change=float(a["w_dR"][w]), servo_speed=float(a["w_sv"][w]),
            P=float(a["w_P"][w]), L=float(a["w_L"][w]), g_p=float(a["w_gp"][w]),
            load=float(a["w_load"][w]), inertia=float(a["w_inertia"][w]),
            force=tuple(a["w_force"][w]), torque=float(a["w_torque"][w]))
            for w, wall in enumerate(self.effects.walls)}

    def wall(self, name) -> WallState:
        """One wall's state (by name, or index)."""
        return self.walls()[self.effects.walls[self.effects.wall_index(name)].name]

    def wall_displacement(self, name) -> np.ndarray:
        """The translation (2-vector) of a wall since the state was set."""
        return self.s.w_disp.to_numpy()[self.effects.wall_index(name)]

    def wall_angle(self, name):
        """The angle a rotating wall has turned since the state was set."""
        return self.s.w_phi.to_numpy()[self.effects.wall_index(name)]

    def wall_radius_change(self, name):
        """The change of a servo ring's radius since the state was set."""
        return self.s.w_dR.to_numpy()[self.effects.wall_index(name)]

    def gravity_vector(self) -> tuple[float, float]:
        """The gravity vector the free grains feel ((0, 0) without gravity compiled in)."""
        if not self.effects.gravity:
            return (0.0, 0.0)
        return tuple(map(float, self.s.gravity.to_numpy()))

    def contacts(self) -> dict:
        """Current pair list (i, j) with overlap > 0 and their tangential histories."""
        pairs, hist = self.time_loop.pair_list()
        out = {"pairs": pairs}
        if hist is not None:
            out["hist"] = hist
        return out

    def pair_forces(self) -> dict:
        """The contact forces of the last force evaluation, pair by pair (numpy readout).

        Returns ``pairs`` (n, 2) and ``force`` (n, 2) = f_ij, the force on i from j, for the
        pairs in contact -- what the per-grain stress of Appendix A
        (:func:`granflow.measure.grain_stress`) needs.  The force is recomputed from the
        state the last step used (positions, the predicted velocities of the dashpot, the
        capped tangential history), so it equals the
        force of :func:`~granflow.dem.contacts.hooke_history` to round-off
        (tests/test_scenes_channel.py compares the sums per grain with the engine's forces).
        """
        pairs, hist = self.time_loop.pair_list()
        pi, pj = pairs[:, 0], pairs[:, 1]
        x = self.s.x.to_numpy().astype(float)
        vp = self.s.vp.to_numpy().astype(float)
        rad = self.s.rad.to_numpy().astype(float)
        inv_m = self.s.inv_m.to_numpy().astype(float)
        d = x[pj] - x[pi]
        for a in range(2):
            if self.effects.periodic[a]:
                L = self.bounds[a][1] - self.bounds[a][0]
                d[:, a] -= L * np.round(d[:, a] / L)
        r = np.sqrt(np.sum(d * d, axis=1))
        rsum = rad[pi] + rad[pj]
        touch = r < rsum
        pi, pj, d, r, rsum = pi[touch], pj[touch], d[touch], r[touch], rsum[touch]
        nrm = d / r[:, None]
        meff = 1.0 / (inv_m[pi] + inv_m[pj])
        vn = np.sum((vp[pi] - vp[pj]) * nrm, axis=1)
        f = stored_contact_force(nrm, vn, rsum - r, meff, self._kn, self._cdamp, self._kt,
                                 hist[touch] if hist is not None else None)
        return {"pairs": np.stack([pi, pj], axis=1), "force": f}

    # ------------------------------------------------------------------ kernel
    @ti.kernel
    def _reset_walls(self):
        for _ in range(1):
            for w in range(self.s.W):
                z = ti.Vector([0.0, 0.0], dt=self.s.real)
                self.s.w_disp[w] = z
                self.s.w_force[w] = z
                self.s.w_phi[w] = 0.0
                self.s.w_dR[w] = 0.0
                self.s.w_sv[w] = 0.0
                self.s.w_fn[w] = 0.0
                self.s.w_G[w] = 0.0
                self.s.w_torque[w] = 0.0
                self.s.w_fsum[w] = ti.Vector([0.0, 0.0], dt=ti.f64)
                self.s.w_tsum[w] = 0.0
                self.s.w_fnsum[w] = 0.0
