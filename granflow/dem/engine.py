"""DEM engine: state, neighbour lists and the time loop (section 2.1).

Design (the measurements behind it: docs/performance.md):

* One kernel launch advances many steps: every step until the Verlet list must be rebuilt
  (largest displacement since the build > skin/2) or the requested count is reached.  Per-step
  launches cost 70-100 us each on this CPU backend, more than the work of a small system.
* Two time loops.  This class is the serial one (below); ``loop="parallel"`` (the default on a
  GPU) gives :class:`granflow.dem.parallel.ParallelEngine`, the same physics with every loop
  over grains parallel (full sorted neighbour rows, per-grain gathers, a few launches per
  step), for a GPU or one large system on many CPU cores.
* The serial time loop runs on one worker thread: the kernel's top level is a ``while`` over
  steps and every loop inside is ``ti.loop_config(serialize=True)``.  (Wrapping the loop in
  ``for _ in range(1):`` instead made every nested loop 10-20x slower in Taichi 1.7.4 on the
  CPU: 59 ns per grain-step for integration alone; see docs/performance.md.)  Forces are accumulated in a fixed pair
  order, so a trajectory is bitwise identical whatever the thread count, no floating-point
  atomics feed back into the dynamics, and a restart from a checkpoint continues exactly.
  Sweeps use the cores by running one engine per sweep point.
* Half neighbour list (j > i), built by a counting sort into cells; the tangential history
  is carried across rebuilds by looking the partner up in the old row.
* The serial step is written for a CPU core's branch predictor: forces in two passes (a
  branch-free pass that finds the listed pairs in contact, then their forces in list order),
  per-pair constants (the dashpot) stored at the build, selects instead of branches where
  the outcome is close to random (docs/performance.md, "Where the time went").
* Effects (friction, gravity, periodic axes, each wall's motion and servo) are compile-time
  constants: an absent effect is not in the kernel, and a frictionless scene allocates no
  history.
* Integration: velocity Verlet (kick-drift-kick).  The dashpot uses the predicted velocity
  v(t + dt) = v(t) + dt F(t)/m (more accurate restitution than LAMMPS's half-step velocity);
  the tangential increment uses the half-step velocities, i.e. the drift's own displacement,
  as LAMMPS's ``fix nve/sphere`` + ``gran/hooke/history`` do (so g_t = 0 is really zero).
* Errors (neighbour-list overflow, non-finite values, lost grains, absurd overlaps) are
  raised through a flag checked after every launch, naming the grain and the step.

Units: d = rho_s = 1 (grain mass pi r^2, moment of inertia m r^2 / 2 for a disk).
"""


import math

import numpy as np
import taichi as ti

from granflow.dem import backend, limits
from granflow.dem.errors import (ERR_CELLS, ERR_LOST, ERR_NONE, ERR_NONFINITE, ERR_OVERFLOW,
                                 ERR_OVERLAP, ERR_TEXT, EngineError)
from granflow.dem.material import Material
from granflow.dem.contacts import (damping_ratio, hooke_history, pair_damping,
                                   stored_contact_force)
from granflow.dem.drive import Drive, WallState
from granflow.dem.effects import Effects, WallMode
from granflow.dem.walls import (MODE_CODE, SERVO_CODE, load_acceleration, radial_unit,
                                rotating_grain, servo_speed)

#: compiled engines by shape, for :meth:`Engine.acquire`
_POOL: dict = {}


def _inverse(length: float) -> float:
    """1 / length of a box side (0 for an empty side, which no periodic axis has)."""
    return 1.0 / length if length else 0.0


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


#: the engine class of each time loop by name (:func:`resolve_loop`): this module's serial
#: Engine, and granflow.dem.parallel's ParallelEngine once that module is imported
TIME_LOOPS: dict[str, type] = {}


@ti.data_oriented
class Engine:
    """A DEM system of ``n_grains`` disks (free grains first, then wall grains)."""

    def __new__(cls, *args, loop: str = "auto", arch: str = "cpu", **kw):
        # ``loop`` picks the time loop: the serial one below, or another registered in
        # TIME_LOOPS (granflow.dem.parallel's subclass registers itself when imported, and
        # granflow.dem imports it with this module), so every caller of Engine(...) can ask
        # for either
        if cls is Engine:
            name = resolve_loop(loop, arch)
            if name not in TIME_LOOPS:
                raise RuntimeError(f"the {name} time loop is not loaded: build engines through "
                                   f"granflow.dem (granflow.dem.Engine, new_engine, "
                                   f"acquire_engine), which loads granflow.dem.parallel")
            cls = TIME_LOOPS[name]
        return super().__new__(cls)

    def __init__(self, effects: Effects, material: Material, n_grains: int, *, dt: float,
                 bounds, skin: float = 0.2, max_pairs_per_grain: int = 12,
                 precision: str = "float64", arch: str = "cpu", threads: int = 1,
                 max_radius: float = 0.6, loop: str = "auto"):
        # before Taichi is (re)initialised: a refused float32 must not reset other engines
        limits.emit(limits.check_precision(precision, material, bounds))
        self.gen = backend.ensure(arch, precision, threads)
        self.threads = int(backend.current()[2])   # (0 asked for: all the cores)
        self.effects = effects
        self.material = material
        self.precision = precision
        self.real = ti.f64 if precision == "float64" else ti.f32
        self.N = int(n_grains)
        self.arch = arch
        self.loop = resolve_loop(loop, arch)
        self.max_pairs_per_grain = float(max_pairs_per_grain)
        self.W = max(1, effects.n_walls)
        self.dt_value = float(dt)
        self.skin_value = float(skin)
        self.cap = int(max_pairs_per_grain * self.N)
        (xlo, xhi), (ylo, yhi) = bounds
        self.bounds = ((float(xlo), float(xhi)), (float(ylo), float(yhi)))
        self.max_radius = float(max_radius)
        cs = 2.0 * self.max_radius + self.skin_value
        self.cell_size = cs
        nx = int(math.floor((xhi - xlo) / cs)) + 2
        ny = int(math.floor((yhi - ylo) / cs)) + 2
        for axis, (lo, hi) in enumerate(self.bounds):
            if effects.periodic[axis] and math.floor((hi - lo) / cs) < 3:
                raise ValueError(f"periodic length {hi - lo} along axis {axis} is shorter than "
                                 f"3 cells of {cs} (2 max radius + skin)")
        self.max_cells = nx * ny
        R = self.real
        N, W = self.N, self.W
        self.x = ti.Vector.field(2, R, N)
        self.v = ti.Vector.field(2, R, N)
        self.om = ti.field(R, N)
        self.vp = ti.Vector.field(2, R, N)    # predicted v(t + dt) for the dashpot
        self.f = ti.Vector.field(2, R, N)
        self.tq = ti.field(R, N)
        self.rad = ti.field(R, N)
        self.inv_m = ti.field(R, N)
        self.inv_I = ti.field(R, N)
        self.kind = ti.field(ti.i32, N)
        self.x0 = ti.Vector.field(2, R, N)
        self.dsp = ti.Vector.field(2, R, N)
        # walls
        self.w_disp = ti.Vector.field(2, R, W)
        self.w_vel = ti.Vector.field(2, R, W)
        self.w_phi = ti.field(R, W)
        self.w_omega = ti.field(R, W)
        self.w_centre = ti.Vector.field(2, R, W)
        self.w_dR = ti.field(R, W)
        self.w_sv = ti.field(R, W)
        self.w_P = ti.field(R, W)
        self.w_L = ti.field(R, W)
        self.w_gp = ti.field(R, W)
        self.w_dir = ti.Vector.field(2, R, W)
        self.w_force = ti.Vector.field(2, R, W)
        self.w_torque = ti.field(R, W)
        self.w_fn = ti.field(R, W)
        self.w_G = ti.field(R, W)            # d(-F_n)/d(wall speed): the wall contacts' dashpots
        self.w_load = ti.field(R, W)         # applied force (translation) or torque (rotation)
        self.w_inertia = ti.field(R, W)      # mass or moment of inertia of a load-driven wall
        self.w_ddir = ti.Vector.field(2, R, W)
        self.w_fsum = ti.Vector.field(2, ti.f64, W)
        self.w_tsum = ti.field(ti.f64, W)
        self.w_fnsum = ti.field(ti.f64, W)
        # globals
        self.gravity = ti.Vector.field(2, R, ())
        self.dt = ti.field(R, ())
        self.box = ti.Vector.field(2, R, ())
        self.ibox = ti.Vector.field(2, R, ())   # 1 / box: the minimum image multiplies
        self.lo = ti.Vector.field(2, R, ())
        self.hi = ti.Vector.field(2, R, ())
        self.err = ti.field(ti.i32, ())
        self.err_grain = ti.field(ti.i32, ())
        self.err_step = ti.field(ti.i64, ())
        self.n_free = ti.field(ti.i32, ())
        self.steps_done = ti.field(ti.i32, ())
        self.maxd2 = ti.field(R, ())
        self.pending = ti.field(ti.i32, ())   # a step drifted, waiting for a rebuild
        self._alloc_contacts()
        # cells
        self.cell_count = ti.field(ti.i32, self.max_cells)
        self.grain_cell = ti.field(ti.i32, N)
        # host-side bookkeeping
        self.step = 0
        self.n_rebuilds = 0
        self.sum_steps = 0
        self._have_state = False
        self._kn = material.kn
        self._kt = material.kt
        self._cdamp = damping_ratio(material.e)
        self._mu = material.mu_surf
        self.dt[None] = self.dt_value
        self.box[None] = [xhi - xlo, yhi - ylo]
        self.ibox[None] = [_inverse(xhi - xlo), _inverse(yhi - ylo)]
        self.lo[None] = [xlo, ylo]
        self.hi[None] = [xhi, yhi]
        for w, wall in enumerate(effects.walls):
            self.w_dir[w] = list(wall.servo_dir)
            self.w_centre[w] = list(wall.centre)
            self.w_ddir[w] = list(wall.drive_dir)
            self.w_inertia[w] = 1.0
        self._mode = tuple(MODE_CODE[w.mode] for w in effects.walls)
        self._servo = tuple(SERVO_CODE[w.servo] for w in effects.walls)
        self._load = tuple(w.drive == "load" for w in effects.walls)
        self._walls_move = effects.any_servo or any(m != 0 for m in self._mode)

    def _alloc_contacts(self):
        """The half neighbour list of the serial loop (the parallel loop has its own rows)."""
        R, N = self.real, self.N
        self.np = ti.field(ti.i32, ())
        # (one slot more than the capacity: the build writes every candidate pair and counts
        # only those within the cut-off, so a pair past the capacity needs somewhere to go)
        self.pi = ti.field(ti.i32, self.cap + 1)
        self.pj = ti.field(ti.i32, self.cap + 1)
        self.opj = ti.field(ti.i32, self.cap)
        self.row = ti.field(ti.i32, N + 1)
        self.orow = ti.field(ti.i32, N + 1)
        # the listed pairs in contact this step (their index and separation), see _forces
        self.cl = ti.field(ti.i32, self.cap)
        self.cd = ti.Vector.field(2, R, self.cap)
        self.gn = ti.field(ti.f64, self.cap)     # each listed pair's dashpot g_n, set at build
        # the build's cells as a counting sort (the parallel loop has cells of fixed capacity)
        self.cell_start = ti.field(ti.i32, self.max_cells + 1)
        self.cell_grains = ti.field(ti.i32, N)
        if self.effects.friction:
            self.hist = ti.field(R, self.cap)
            self.ohist = ti.field(R, self.cap)
        else:
            self.hist = None
            self.ohist = None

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
        if eng is not None and eng.gen == gen and eng._cells_for(bounds) <= eng.max_cells:
            eng.reconfigure(material, dt=dt, bounds=bounds)
            return eng
        eng = cls(effects, material, n_grains, dt=dt, bounds=bounds, skin=skin,
                  max_pairs_per_grain=max_pairs_per_grain, precision=precision, arch=arch,
                  threads=threads, max_radius=max_radius, loop=loop)
        _POOL[key] = eng
        return eng

    def _cells_for(self, bounds) -> int:
        (xlo, xhi), (ylo, yhi) = bounds
        cs = self.cell_size
        return (int(math.floor((xhi - xlo) / cs)) + 2) * (int(math.floor((yhi - ylo) / cs)) + 2)

    def reconfigure(self, material: Material, *, dt: float, bounds):
        """New material, time step and bounds for a pooled engine (before ``set_state``)."""
        (xlo, xhi), (ylo, yhi) = bounds
        b = ((float(xlo), float(xhi)), (float(ylo), float(yhi)))
        for axis, (lo, hi) in enumerate(b):
            if self.effects.periodic[axis] and math.floor((hi - lo) / self.cell_size) < 3:
                raise ValueError(f"periodic length {hi - lo} along axis {axis} is shorter than "
                                 f"3 cells of {self.cell_size} (2 max radius + skin)")
        if self._cells_for(b) > self.max_cells:
            raise ValueError("bounds need more cells than this engine allocated")
        limits.emit(limits.check_precision(self.precision, material, b))
        self.material = material
        self._kn, self._kt = material.kn, material.kt
        self._cdamp = damping_ratio(material.e)
        self._mu = material.mu_surf
        self._have_state = False
        self.set_dt(dt)
        self.bounds = b
        self.box[None] = [b[0][1] - b[0][0], b[1][1] - b[1][0]]
        self.ibox[None] = [_inverse(b[0][1] - b[0][0]), _inverse(b[1][1] - b[1][0])]
        self.lo[None] = [b[0][0], b[1][0]]
        self.hi[None] = [b[0][1], b[1][1]]
        self.step = 0
        self.n_rebuilds = 0
        self.sum_steps = 0
        self._have_state = False

    # ------------------------------------------------------------------ host API
    def set_state(self, x, radius, kind, v=None, omega=None):
        """Positions, radii and kinds (0 free, w + 1 for grains of wall w); free grains first.
        Gravity is reset to zero: set it after the state."""
        x = np.asarray(x, dtype=float)
        radius = np.asarray(radius, dtype=float)
        kind = np.asarray(kind, dtype=np.int32)
        N = self.N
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
        self.x.from_numpy(self._wrap(x))
        self.x0.from_numpy(x)
        self.rad.from_numpy(radius)
        self.kind.from_numpy(kind)
        self.inv_m.from_numpy(inv_m)
        self.inv_I.from_numpy(inv_I)
        self.v.from_numpy(np.zeros((N, 2)) if v is None else np.asarray(v, dtype=float))
        self.om.from_numpy(np.zeros(N) if omega is None else np.asarray(omega, dtype=float))
        self.vp.copy_from(self.v)
        # A new state starts its walls afresh: displacement, angle, radius change, servo speed
        # and forces of an earlier run of a reused (pooled) engine must not carry over.
        self._reset_walls()
        self.sum_steps = 0
        self.n_free[None] = n_free
        self.pending[None] = 0
        self._clear_contacts()
        self._have_state = True
        # A new state starts without gravity (call set_gravity after set_state, which adds it
        # to these forces): a pooled engine used to keep the previous run's gravity in the
        # kernel sum where a fresh one had none, and the different rounding made a point's
        # (chaotic) trajectory depend on which point its worker process had run before.
        self.gravity[None] = [0.0, 0.0]
        self._rebuild_and_forces()

    def _clear_contacts(self):
        self.np[None] = 0
        self.row.fill(0)
        if self.hist is not None:
            self.hist.fill(0)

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
            dg = g - self.gravity.to_numpy()
            if np.any(dg != 0):
                nf = int(self.n_free[None])
                f = self.f.to_numpy()
                f[:nf] += (np.pi * self.rad.to_numpy()[:nf] ** 2)[:, None] * dg
                self.f.from_numpy(f)
        self.gravity[None] = list(g)

    def set_wall_velocity(self, wall, vel):
        """Prescribed velocity of a translating wall (by name, or index)."""
        w = self._wall(wall, (WallMode.TRANSLATE,))
        self.w_vel[w] = list(map(float, vel))

    def set_wall_omega(self, wall, omega: float):
        """Prescribed angular velocity of a rotating wall (by name, or index)."""
        w = self._wall(wall, (WallMode.ROTATE,))
        self.w_omega[w] = float(omega)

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
        self.w_load[w], self.w_inertia[w] = float(load), float(inertia)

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
        self.w_P[w], self.w_L[w], self.w_gp[w] = float(P), float(L), float(g_p)

    def wall_motion(self) -> dict:
        """Each wall's current velocity, angular velocity, displacement and angle (arrays in
        the order of the walls)."""
        W = self.effects.n_walls
        return {"velocity": self.w_vel.to_numpy()[:W], "omega": self.w_omega.to_numpy()[:W],
                "displacement": self.w_disp.to_numpy()[:W], "angle": self.w_phi.to_numpy()[:W]}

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
        self.dt[None] = self.dt_value

    def run(self, nsteps: int, callback=None, every: int = 0):
        """Advance ``nsteps`` steps (rebuilding neighbour lists as needed)."""
        if not self._have_state:
            raise RuntimeError("set_state() first")
        if backend.generation() != self.gen:
            raise RuntimeError("Taichi was re-initialised; this engine's fields are gone")
        left = int(nsteps)
        while left > 0:
            chunk = left if not every else min(left, every - self.step % every)
            k = self._steps(chunk)
            self.step += k
            self.sum_steps += k
            left -= k
            self._check()
            # (k == 0: a step stopped for a rebuild right at a multiple already called back)
            if callback is not None and every and k > 0 and self.step % every == 0:
                callback(self)

    def _steps(self, n: int) -> int:
        """Up to n steps in one launch (to the next list rebuild), then the rebuild if one is
        due; returns the steps done.  Errors are left in the flag for :meth:`_check`."""
        k = self._advance(n, self.step, self._kn, self._kt, self._cdamp, self._mu)
        if self.err[None] == 0 and self.maxd2[None] > (0.5 * self.skin_value) ** 2:
            self._rebuild(self.step + k)
        return k

    def _rebuild_and_forces(self):
        self._rebuild()
        self._check()
        self._forces_kernel(self._kn, self._kt, self._cdamp, self._mu)
        self._check()

    def _rebuild(self, step=None):
        self._build(self.step if step is None else step, self._kn, self._cdamp)
        self.n_rebuilds += 1

    def _check(self):
        code = int(self.err[None])
        if code == ERR_NONE:
            return
        grain = int(self.err_grain[None])
        step = int(self.err_step[None])
        self.err[None] = 0
        msg = ERR_TEXT[code].format(grain=grain, cap=self.cap)
        # step -1 is the force evaluation of set_state (before the next step)
        where = f"step {step}" if step >= 0 else f"step {self.step} (initial state)"
        raise EngineError(f"{where}: {msg}")

    # ------------------------------------------------------------------ readout
    def state(self) -> dict:
        """Copies of the dynamic state (numpy), enough to restart bitwise (checkpoint)."""
        out = {k: getattr(self, k).to_numpy() for k in
               ("x", "v", "om", "f", "tq", "dsp", "w_disp", "w_phi", "w_dR", "w_sv", "w_fn",
                "w_G", "w_force", "w_torque", "w_vel", "w_omega")}
        out.update(self._pair_state())
        out["step"] = np.int64(self.step)
        return out

    def _pair_list(self):
        """The listed pairs (i < j) as numpy (pairs (n, 2), histories (n,) or None)."""
        n = int(self.np[None])
        pairs = np.stack([self.pi.to_numpy()[:n], self.pj.to_numpy()[:n]], axis=1)
        return pairs, (self.hist.to_numpy()[:n] if self.hist is not None else None)

    def _pair_state(self) -> dict:
        pairs, hist = self._pair_list()
        out = {"pairs": pairs, "row": self.row.to_numpy()}
        if hist is not None:
            out["hist"] = hist
        return out

    def restore(self, st: dict):
        """Continue from :meth:`state` output of an engine of the same scene."""
        # (a non-finite checkpoint is refused: it would run on silently)
        for k in ("x", "v", "om"):
            a = np.asarray(st[k], dtype=float).reshape(self.N, -1)
            bad = np.flatnonzero(~np.all(np.isfinite(a), axis=1))
            if bad.size:
                raise EngineError(f"step {int(st['step'])}: checkpoint has a non-finite "
                                  f"{k} for grain {bad[0]}")
        problem = limits.checkpoint_problem(st["x"], self.rad.to_numpy(), self.kind.to_numpy(),
                                            st["pairs"], self.bounds, self.effects.periodic,
                                            step=int(st["step"]))
        if problem:
            raise EngineError(problem)
        for k in ("x", "v", "om", "f", "tq", "dsp", "w_disp", "w_phi", "w_dR", "w_sv", "w_fn",
                  "w_force", "w_torque"):
            getattr(self, k).from_numpy(np.asarray(st[k]))
        # (checkpoints written before the semi-implicit servo have no w_G)
        self.w_G.from_numpy(np.asarray(st.get("w_G", np.zeros(self.W)),
                                       dtype=self.w_fn.to_numpy().dtype))
        # (a load-driven wall's speed is dynamic state; older checkpoints keep the scene's)
        for k in ("w_vel", "w_omega"):
            if k in st:
                getattr(self, k).from_numpy(np.asarray(st[k]))
        self._restore_contacts(st)
        self.step = int(st["step"])

    def _restore_contacts(self, st: dict):
        pairs = np.asarray(st["pairs"], dtype=np.int32)
        n = pairs.shape[0]
        if n > self.cap:
            raise ValueError("checkpoint has more pairs than this engine's capacity")
        pi = np.zeros(self.cap + 1, np.int32)
        pj = np.zeros(self.cap + 1, np.int32)
        pi[:n], pj[:n] = pairs[:, 0], pairs[:, 1]
        self.pi.from_numpy(pi)
        self.pj.from_numpy(pj)
        self.np[None] = n
        self._set_pair_damping(self._kn, self._cdamp)
        self.pending[None] = 0
        self.row.from_numpy(np.asarray(st["row"], dtype=np.int32))
        if self.hist is not None:
            h = np.zeros(self.cap)
            h[:n] = st["hist"]
            self.hist.from_numpy(h.astype(self.hist.to_numpy().dtype))

    def kinetic_energy(self) -> np.ndarray:
        """Translational + rotational kinetic energy of each free grain."""
        nf = int(self.n_free[None])
        v = self.v.to_numpy()[:nf]
        om = self.om.to_numpy()[:nf]
        r = self.rad.to_numpy()[:nf]
        m = np.pi * r**2
        return 0.5 * m * np.sum(v * v, axis=1) + 0.25 * m * r * r * om * om

    def wall_forces(self) -> tuple[np.ndarray, np.ndarray]:
        """Force (vector) and torque about each wall's centre from the grains, last step."""
        W = self.effects.n_walls
        return self.w_force.to_numpy()[:W], self.w_torque.to_numpy()[:W]

    def wall_sums(self, reset: bool = True) -> dict:
        """Sums over steps of each wall's force, torque and servo normal force since the last
        reset: arrays in the order of ``names`` (the walls' names)."""
        W = self.effects.n_walls
        out = {"force": self.w_fsum.to_numpy()[:W], "torque": self.w_tsum.to_numpy()[:W],
               "normal": self.w_fnsum.to_numpy()[:W], "steps": self.sum_steps,
               "names": self.effects.wall_names}
        if reset:
            self.w_fsum.fill(0)
            self.w_tsum.fill(0)
            self.w_fnsum.fill(0)
            self.sum_steps = 0
        return out

    def n_contacts(self) -> int:
        return int(self._count_contacts())

    def snapshot(self, what=("x", "v", "omega", "radius", "kind"), *,
                 float64: bool = True) -> dict:
        """Copies (numpy) of every grain's state, wall grains included, in the engine's order
        (free grains first): any of ``x``, ``v``, ``omega``, ``radius``, ``kind``; with
        ``n_free``, ``step`` and ``t`` = step dt.  ``float64``: the real arrays as float64
        (else in the engine's precision, as the fields hold them)."""
        fields = {"x": self.x, "v": self.v, "omega": self.om, "radius": self.rad,
                  "kind": self.kind}
        out = {}
        for k in what:
            a = fields[k].to_numpy()
            out[k] = a if k == "kind" or not float64 else a.astype(float)
        out.update(n_free=int(self.n_free[None]), step=int(self.step),
                   t=float(self.step * self.dt_value))
        return out

    @property
    def free_grains(self) -> int:
        """The number of free (not glued) grains of the current state."""
        return int(self.n_free[None])

    def walls(self) -> dict:
        """Each wall's state by name (:class:`granflow.dem.drive.WallState`, copies)."""
        W = self.effects.n_walls
        if not W:
            return {}
        a = {k: getattr(self, k).to_numpy()[:W].astype(float) for k in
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

    # (the three below keep the engine's precision -- float32 for a float32 engine -- so
    # that what a scene computes from them is what it computed from the fields)
    def wall_displacement(self, name) -> np.ndarray:
        """The translation (2-vector) of a wall since the state was set."""
        return self.w_disp.to_numpy()[self.effects.wall_index(name)]

    def wall_angle(self, name):
        """The angle a rotating wall has turned since the state was set."""
        return self.w_phi.to_numpy()[self.effects.wall_index(name)]

    def wall_radius_change(self, name):
        """The change of a servo ring's radius since the state was set."""
        return self.w_dR.to_numpy()[self.effects.wall_index(name)]

    def gravity_vector(self) -> tuple[float, float]:
        """The gravity vector the free grains feel ((0, 0) without gravity compiled in)."""
        if not self.effects.gravity:
            return (0.0, 0.0)
        return tuple(map(float, self.gravity.to_numpy()))

    def contacts(self) -> dict:
        """Current pair list (i, j) with overlap > 0 and their tangential histories."""
        pairs, hist = self._pair_list()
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
        (tests/test_measure_scene.py compares the sums per grain with the engine's forces).
        """
        pairs, hist = self._pair_list()
        pi, pj = pairs[:, 0], pairs[:, 1]
        x = self.x.to_numpy().astype(float)
        vp = self.vp.to_numpy().astype(float)
        rad = self.rad.to_numpy().astype(float)
        inv_m = self.inv_m.to_numpy().astype(float)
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
                                 hist[touch] if self.hist is not None else None)
        return {"pairs": np.stack([pi, pj], axis=1), "force": f}

    # ------------------------------------------------------------------ kernels
    @ti.func
    def _min_image(self, d):
        # (times 1/L, not / L: a division costs as much as the rest of a pair's distance;
        # the rounded quotient differs only where d is within round-off of L/2)
        if ti.static(self.effects.periodic[0]):
            L = self.box[None][0]
            d[0] -= L * ti.round(d[0] * self.ibox[None][0])
        if ti.static(self.effects.periodic[1]):
            L = self.box[None][1]
            d[1] -= L * ti.round(d[1] * self.ibox[None][1])
        return d

    @ti.func
    def _wrap_pos(self, p):
        # (the division only for a grain outside the box, i.e. one that just crossed a
        # periodic side: it costs more than the rest of a grain's drift)
        for a in ti.static(range(2)):
            if ti.static(self.effects.periodic[a]):
                L = self.box[None][a]
                lo = self.lo[None][a]
                q = p[a] - lo
                k = 0.0 * q
                if q < 0.0 or q >= L:
                    k = ti.floor(q / L)
                p[a] = lo + q - L * k
        return p

    @ti.func
    def _kick_drift(self, dt):
        m2 = 0.0 * dt
        tot = 0.0 * dt
        ti.loop_config(serialize=True)
        for i in range(self.n_free[None]):
            self.v[i] += 0.5 * dt * self.inv_m[i] * self.f[i]
            self.om[i] += 0.5 * dt * self.inv_I[i] * self.tq[i]
            self.vp[i] = self.v[i] + 0.5 * dt * self.inv_m[i] * self.f[i]
            step = self.v[i] * dt
            self.x[i] = self._wrap_pos(self.x[i] + step)
            self.dsp[i] += step
            m2 = ti.max(m2, self.dsp[i].dot(self.dsp[i]))
            tot += self.dsp[i].dot(self.dsp[i])
        # ti.max drops NaN, so the maximum alone would never trigger the rebuild whose checks
        # report a non-finite grain.  The plain sum propagates NaN / inf; force the rebuild
        # then (it names the grain).
        if ti.math.isnan(tot) or ti.math.isinf(tot):
            m2 = ti.cast(1e30, self.real)
        return m2

    @ti.func
    def _kick(self, dt):
        ti.loop_config(serialize=True)
        for i in range(self.n_free[None]):
            self.v[i] += 0.5 * dt * self.inv_m[i] * self.f[i]
            self.om[i] += 0.5 * dt * self.inv_I[i] * self.tq[i]

    @ti.func
    def _move_walls(self, dt):
        m2 = 0.0 * dt
        if ti.static(self.effects.n_walls > 0):
            self._wall_bodies(dt)
            if ti.static(self._walls_move):
                ti.loop_config(serialize=True)
                for i in range(self.n_free[None], self.N):
                    m2 = ti.max(m2, self._place_wall_grain(i))
        return m2

    @ti.func
    def _place_wall_grain(self, i):
        """Put wall grain i where its wall is now; returns its squared displacement since
        the last list build."""
        old = self.x[i]
        p, vel, spin = self._wall_grain(i, self.kind[i] - 1)
        self.x[i] = self._wrap_pos(p)
        self.v[i] = vel
        self.om[i] = spin
        self.vp[i] = vel
        self.dsp[i] += self._min_image(self.x[i] - old)
        return self.dsp[i].dot(self.dsp[i])

    @ti.func
    def _wall_bodies(self, dt):
        """Each wall's servo, rigid-body (load) and kinematic state, advanced by dt."""
        if ti.static(self.effects.n_walls > 0):
            for w in ti.static(range(self.effects.n_walls)):
                # the wall laws of granflow.dem.walls: the pressure servo (translating wall
                # or radial ring), then stress control (translating or rotating)
                if ti.static(self._servo[w] == 1):
                    self.w_sv[w] = servo_speed(self.w_fn[w], self.w_P[w], self.w_L[w],
                                               self.w_G[w], self.w_gp[w], self.w_sv[w])
                    self.w_disp[w] += self.w_sv[w] * dt * self.w_dir[w]
                if ti.static(self._servo[w] == 2):
                    self.w_sv[w] = servo_speed(self.w_fn[w], self.w_P[w], self.w_L[w],
                                               self.w_G[w], self.w_gp[w], self.w_sv[w])
                    self.w_dR[w] += self.w_sv[w] * dt
                if ti.static(self._load[w] and self._mode[w] == 1):
                    a = load_acceleration(self.w_load[w], self.w_force[w].dot(self.w_ddir[w]),
                                          self.w_inertia[w])
                    self.w_vel[w] += a * dt * self.w_ddir[w]
                if ti.static(self._load[w] and self._mode[w] == 2):
                    self.w_omega[w] += load_acceleration(self.w_load[w], self.w_torque[w],
                                                         self.w_inertia[w]) * dt
                if ti.static(self._mode[w] == 1):
                    self.w_disp[w] += self.w_vel[w] * dt
                if ti.static(self._mode[w] == 2):
                    self.w_phi[w] += self.w_omega[w] * dt

    @ti.func
    def _wall_grain(self, i, w):
        p = self.x0[i]
        vel = ti.Vector([0.0, 0.0], dt=self.real)
        spin = ti.cast(0.0, self.real)
        for k in ti.static(range(self.effects.n_walls)):
            if w == k:
                if ti.static(self._mode[k] == 2):
                    rel, vr = rotating_grain(self.x0[i], self.w_centre[k], self.w_phi[k],
                                             self.w_omega[k])
                    p = self.w_centre[k] + rel
                    vel += vr
                    spin = self.w_omega[k]
                if ti.static(self._mode[k] == 1):
                    vel += self.w_vel[k]
                if ti.static(self._servo[k] == 1):
                    vel += self.w_sv[k] * self.w_dir[k]
                if ti.static(self._servo[k] == 2):
                    er = radial_unit(self.x0[i], self.w_centre[k])
                    p += self.w_dR[k] * er
                    vel += self.w_sv[k] * er
                p += self.w_disp[k]
        return p, vel, spin

    @ti.func
    def _forces(self, kn, kt, cdamp, mu, hdt, step):
        ti.loop_config(serialize=True)
        for i in range(self.N):
            self.f[i] = ti.Vector([0.0, 0.0], dt=self.real)
            if ti.static(self.effects.gravity):  # (the field is not even read without gravity)
                if self.kind[i] == 0:
                    self.f[i] = self.gravity[None] / self.inv_m[i]
            self.tq[i] = 0.0
        if ti.static(self.effects.n_walls > 0):  # (not compiled in without walls)
            ti.loop_config(serialize=True)
            for w in range(self.W):
                self.w_force[w] = ti.Vector([0.0, 0.0], dt=self.real)
                self.w_torque[w] = 0.0
                self.w_fn[w] = 0.0
                self.w_G[w] = 0.0
        # Two passes over the pairs: the first, without branches, finds the pairs in contact
        # (a listed pair is in contact or not about as often as not, and the mispredicted
        # branch on it cost more than its force), the second computes their forces in list
        # order, so the sums are bitwise those of a single loop.
        nc = 0
        ti.loop_config(serialize=True)
        for p in range(self.np[None]):
            i = self.pi[p]
            j = self.pj[p]
            d = self._min_image(self.x[j] - self.x[i])
            rsum = self.rad[i] + self.rad[j]
            touch = ti.cast(d.dot(d) < rsum * rsum, ti.i32)
            self.cl[nc] = p
            self.cd[nc] = d
            if ti.static(self.effects.friction):
                # a pair that separated forgets its history
                self.hist[p] = ti.select(touch != 0, self.hist[p], 0.0)
            nc += touch
        ti.loop_config(serialize=True)
        for k in range(nc):
            p = self.cl[k]
            i = self.pi[p]
            j = self.pj[p]
            d = self.cd[k]
            rsum = self.rad[i] + self.rad[j]
            r2 = d.dot(d)
            r = ti.sqrt(r2)
            n = d / r
            overlap = rsum - r
            if overlap > 0.5 * ti.min(self.rad[i], self.rad[j]):
                self._fail(ERR_OVERLAP, i, step)
            gn = self.gn[p]
            vrel = self.vp[i] - self.vp[j]
            # half-step velocities for the tangential increment (see contacts.py)
            vrel_t = self.v[i] - self.v[j]
            wsum = self.rad[i] * self.om[i] + self.rad[j] * self.om[j]
            h = ti.cast(0.0, self.real)
            if ti.static(self.effects.friction):
                h = self.hist[p]
            fi, ft, hnew = hooke_history(n, vrel, vrel_t, wsum, overlap, gn, kn, kt, mu, h,
                                         hdt, self.effects.friction)
            if ti.static(self.effects.friction):
                self.hist[p] = hnew
            self.f[i] += fi
            self.f[j] -= fi
            self.tq[i] += self.rad[i] * ft
            self.tq[j] += self.rad[j] * ft
            if ti.static(self.effects.n_walls > 0):
                # (j > i and wall grains come last: of a listed pair only j can be a wall's)
                if self.kind[j] > 0:
                    self._on_wall(j, -fi, self.rad[j] * ft, n, gn)
        if ti.static(self.effects.n_walls > 0):
            # (step -1 is set_state's force evaluation, not a step: the sums hold exactly the
            # terms wall_sums()["steps"] counts)
            if step >= 0:
                ti.loop_config(serialize=True)
                for w in range(self.effects.n_walls):
                    self.w_fsum[w] += ti.cast(self.w_force[w], ti.f64)
                    self.w_tsum[w] += ti.cast(self.w_torque[w], ti.f64)
                    self.w_fnsum[w] += ti.cast(self.w_fn[w], ti.f64)

    @ti.func
    def _on_wall(self, i, force, torque, n, gd):
        """Force on wall grain i; n the contact normal, gd its dashpot coefficient."""
        w = self.kind[i] - 1
        self.w_force[w] += force
        rel = self._min_image(self.x[i] - self.w_centre[w])
        self.w_torque[w] += rel[0] * force[1] - rel[1] * force[0] + torque
        for k in ti.static(range(self.effects.n_walls)):
            if w == k:
                if ti.static(self._servo[k] == 1):
                    self.w_fn[k] += force.dot(self.w_dir[k])
                    c = n.dot(self.w_dir[k])
                    self.w_G[k] += gd * c * c
                if ti.static(self._servo[k] == 2):
                    er = radial_unit(self.x0[i], self.w_centre[k])
                    self.w_fn[k] += force.dot(er)
                    c = n.dot(er)
                    self.w_G[k] += gd * c * c

    @ti.func
    def _fail(self, code, grain, step):
        if self.err[None] == 0:
            self.err[None] = code
            self.err_grain[None] = grain
            self.err_step[None] = step

    @ti.kernel
    def _advance(self, nmax: ti.i32, step0: ti.i64, kn: ti.f64, kt: ti.f64, cdamp: ti.f64,
                 mu: ti.f64) -> ti.i32:
        dt = self.dt[None]
        lim = (0.5 * self.skin_value) ** 2
        s = 0
        while s < nmax:
            # The list is rebuilt *before* the forces of a step whose drift took a grain past
            # skin/2 (after them, a pair that closed the skin in that step would miss its
            # contact force for one step).  Such a step stops after its drift with ``pending`` set; the host
            # rebuilds and the next launch finishes it (forces, kick).
            if self.pending[None] == 0:
                m1 = self._kick_drift(dt)
                m2 = self._move_walls(dt)
                self.maxd2[None] = ti.max(m1, m2)
                if self.maxd2[None] > lim:
                    self.pending[None] = 1
                    break
            self.pending[None] = 0
            self._forces(kn, kt, cdamp, mu, dt, step0 + s)
            self._kick(dt)
            s += 1
            if self.err[None] != 0:
                break
        self.steps_done[None] = s
        return self.steps_done[None]

    @ti.kernel
    def _reset_walls(self):
        for _ in range(1):
            for w in range(self.W):
                z = ti.Vector([0.0, 0.0], dt=self.real)
                self.w_disp[w] = z
                self.w_force[w] = z
                self.w_phi[w] = 0.0
                self.w_dR[w] = 0.0
                self.w_sv[w] = 0.0
                self.w_fn[w] = 0.0
                self.w_G[w] = 0.0
                self.w_torque[w] = 0.0
                self.w_fsum[w] = ti.Vector([0.0, 0.0], dt=ti.f64)
                self.w_tsum[w] = 0.0
                self.w_fnsum[w] = 0.0

    @ti.kernel
    def _forces_kernel(self, kn: ti.f64, kt: ti.f64, cdamp: ti.f64, mu: ti.f64):
        for _ in range(1):
            self._forces(kn, kt, cdamp, mu, 0.0, -1)

    @ti.func
    def _list_pair(self, p, kn, cdamp):
        """Pair p of the new list: its dashpot, and its history from the old list."""
        i = self.pi[p]
        j = self.pj[p]
        self.gn[p] = pair_damping(1.0 / (self.inv_m[i] + self.inv_m[j]), kn, cdamp)
        if ti.static(self.effects.friction):
            h = ti.cast(0.0, self.real)
            for q in range(self.orow[i], self.orow[i + 1]):
                if self.opj[q] == j:
                    h = self.ohist[q]
            self.hist[p] = h

    @ti.kernel
    def _set_pair_damping(self, kn: ti.f64, cdamp: ti.f64):
        for p in range(self.np[None]):
            self.gn[p] = pair_damping(1.0 / (self.inv_m[self.pi[p]] + self.inv_m[self.pj[p]]),
                                      kn, cdamp)

    @ti.kernel
    def _count_contacts(self) -> ti.i32:
        c = 0
        for p in range(self.np[None]):
            i = self.pi[p]
            j = self.pj[p]
            d = self._min_image(self.x[j] - self.x[i])
            rs = self.rad[i] + self.rad[j]
            if d.dot(d) < rs * rs:
                c += 1
        return c

    @ti.func
    def _cell_grid(self):
        """The cell grid over the bounds (periodic axes: exactly the box): the number of
        cells along each axis and their sizes."""
        cs = ti.cast(self.cell_size, self.real)
        lo = self.lo[None]
        hi = self.hi[None]
        nc = ti.Vector([0, 0])
        for a in ti.static(range(2)):
            if ti.static(self.effects.periodic[a]):
                nc[a] = ti.cast(ti.floor((hi[a] - lo[a]) / cs), ti.i32)
            else:
                nc[a] = ti.cast(ti.floor((hi[a] - lo[a]) / cs), ti.i32) + 1
        csz = (hi - lo) / ti.cast(nc, self.real)
        for a in ti.static(range(2)):
            if ti.static(not self.effects.periodic[a]):
                csz[a] = cs
        return nc, csz

    @ti.kernel
    def _build(self, step: ti.i64, kn: ti.f64, cdamp: ti.f64):
        for _ in range(1):
            n_old = self.np[None]
            for p in range(n_old):
                self.opj[p] = self.pj[p]
                if ti.static(self.effects.friction):
                    self.ohist[p] = self.hist[p]
            for i in range(self.N + 1):
                self.orow[i] = self.row[i]
            lo = self.lo[None]
            hi = self.hi[None]
            nc, csz = self._cell_grid()
            ncells = nc[0] * nc[1]
            ok = 1
            if ncells > self.max_cells:
                self._fail(ERR_CELLS, 0, step)
                ok = 0
            for c in range(ncells + 1):
                if c < ncells:
                    self.cell_count[c] = 0
            for i in range(self.N):
                p = self.x[i]
                if not (ti.math.isinf(p[0]) or ti.math.isnan(p[0]) or ti.math.isinf(p[1])
                        or ti.math.isnan(p[1])):
                    if p[0] < lo[0] or p[0] > hi[0] or p[1] < lo[1] or p[1] > hi[1]:
                        self._fail(ERR_LOST, i, step)
                        ok = 0
                else:
                    self._fail(ERR_NONFINITE, i, step)
                    ok = 0
                vv = self.v[i]
                w = self.om[i]   # (fix: the spin was not checked)
                if ti.math.isnan(vv[0]) or ti.math.isnan(vv[1]) or ti.math.isinf(vv[0]) \
                        or ti.math.isinf(vv[1]) or ti.math.isnan(w) or ti.math.isinf(w):
                    self._fail(ERR_NONFINITE, i, step)
                    ok = 0
            if ok == 1:
                for i in range(self.N):
                    q = (self.x[i] - lo) / csz
                    cx = ti.min(ti.max(ti.cast(ti.floor(q[0]), ti.i32), 0), nc[0] - 1)
                    cy = ti.min(ti.max(ti.cast(ti.floor(q[1]), ti.i32), 0), nc[1] - 1)
                    c = cy * nc[0] + cx
                    self.grain_cell[i] = c
                    self.cell_count[c] += 1
                acc = 0
                for c in range(ncells):
                    self.cell_start[c] = acc
                    acc += self.cell_count[c]
                    self.cell_count[c] = 0
                self.cell_start[ncells] = acc
                for i in range(self.N):
                    c = self.grain_cell[i]
                    self.cell_grains[self.cell_start[c] + self.cell_count[c]] = i
                    self.cell_count[c] += 1
                skin = ti.cast(self.skin_value, self.real)
                npairs = 0
                ovf = self.N   # first grain whose row did not fit
                for i in range(self.N):
                    self.row[i] = npairs
                    c = self.grain_cell[i]
                    cx = c % nc[0]
                    cy = c // nc[0]
                    # Wall grains come last and wall-wall pairs are not listed, so a wall
                    # grain's row (partners j > i) is empty.  The three cells of a cell row
                    # are contiguous in cell_grains (cells are numbered row by row), so they
                    # are scanned as one range -- the same grains in the same order as cell
                    # by cell -- except across a periodic x edge, where they are not.
                    if i < self.n_free[None]:
                        for dy in range(-1, 2):
                            uy = cy + dy
                            valid = 1
                            if ti.static(self.effects.periodic[1]):
                                uy = (uy + nc[1]) % nc[1]
                            else:
                                if uy < 0 or uy >= nc[1]:
                                    valid = 0
                            nseg = 1
                            if ti.static(self.effects.periodic[0]):
                                if cx == 0 or cx == nc[0] - 1:
                                    nseg = 3
                            if valid == 1:
                                for sg in range(nseg):
                                    ua = ti.max(cx - 1, 0)
                                    ub = ti.min(cx + 1, nc[0] - 1)
                                    if nseg == 3:
                                        ua = (cx + sg - 1 + nc[0]) % nc[0]
                                        ub = ua
                                    k0 = self.cell_start[uy * nc[0] + ua]
                                    k1 = self.cell_start[uy * nc[0] + ub + 1]
                                    # (no branch per candidate: about half have j < i,
                                    # and which half is close to random)
                                    for k in range(k0, k1):
                                        j = self.cell_grains[k]
                                        d = self._min_image(self.x[j] - self.x[i])
                                        rc = self.rad[i] + self.rad[j] + skin
                                        near = ti.cast(j > i and d.dot(d) < rc * rc, ti.i32)
                                        slot = ti.min(npairs, self.cap)
                                        self.pi[slot] = i
                                        self.pj[slot] = j
                                        npairs += near
                    if npairs > self.cap:
                        ovf = ti.min(ovf, i)  # fix: name the grain
                self.row[self.N] = ti.min(npairs, self.cap)
                if npairs > self.cap:
                    self._fail(ERR_OVERFLOW, ovf, step)
                    npairs = self.cap
                self.np[None] = npairs
                for p in range(npairs):
                    self._list_pair(p, kn, cdamp)
                for i in range(self.N):
                    self.dsp[i] = ti.Vector([0.0, 0.0], dt=self.real)
            self.maxd2[None] = 0.0


TIME_LOOPS["serial"] = Engine
