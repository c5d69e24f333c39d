"""The time loops of the DEM engine, and what they share (section 2.1).

An :class:`~granflow.dem.engine.Engine` is a state -- its Taichi fields, the host API,
checkpoints and the read-out -- and a time loop that advances it, held as a strategy and
chosen by name when the engine is built (:func:`granflow.dem.engine.resolve_loop`,
:data:`granflow.dem.engine.TIME_LOOPS`): the serial loop (:mod:`granflow.dem.serial`, the CPU
design) or the parallel one (:mod:`granflow.dem.parallel`, the GPU design).  Both are this
class's subclasses, side by side.  A loop owns its neighbour list (its layout is the loop's
design), the cells of its build and its kernels; it reads and writes the engine's fields, which
it holds by reference (:data:`SHARED`), and it shares with the other loop the kinematics below:
the minimum image, the periodic wrap, the walls' motion (the laws of :mod:`granflow.dem.walls`,
applied to each wall that declares them by :meth:`TimeLoop._wall_bodies`), the placement of
wall grains, the error flag and the cell grid.  The contact law itself is written once
(:func:`granflow.dem.contacts.hooke_history`); the dozen lines around its call that take a
listed pair's geometry and velocities stay in each loop's force pass: taken into a shared
function they compile to other roundings in the serial loop (its trajectories then differ in
the last bits from those of before, measured), and the split into loops keeps every
trajectory bitwise.

What an engine calls (host side; ``kn, kt, cdamp, mu`` the contact law's coefficients):

* ``clear_contacts()`` -- a new state: no pairs, no history, no step pending
* ``rebuild(step, kn, cdamp)`` -- a new neighbour list from the positions (histories carried)
* ``forces(kn, kt, cdamp, mu)`` -- the force evaluation of a new state (step -1)
* ``steps(n, step, kn, kt, cdamp, mu)`` -- up to ``n`` steps from ``step``, rebuilding the list
  as needed; returns the steps done (fewer when an error stopped them: the flag tells)
* ``pair_list()``, ``pair_state()``, ``restore_contacts(st, kn, cdamp)``, ``count_contacts()``
* ``cap`` (what an overflow message names), ``n_rebuilds``, ``hist`` (None without friction)
"""

import taichi as ti

from granflow.dem.walls import (MODE_CODE, SERVO_CODE, load_acceleration, radial_unit,
                                rotating_grain, servo_speed)

#: the engine's fields and compile-time values a loop's kernels use, held by reference (a loop
#: is built with its engine, before any field is touched, so all of them live in one tree)
SHARED = ("N", "W", "real", "effects", "skin_value", "max_cells", "cell_size", "arch",
          "threads", "max_pairs_per_grain",
          "x", "v", "om", "vp", "f", "tq", "rad", "inv_m", "inv_I", "kind", "x0", "dsp",
          "w_disp", "w_vel", "w_phi", "w_omega", "w_centre", "w_dR", "w_sv", "w_P", "w_L",
          "w_gp", "w_dir", "w_force", "w_torque", "w_fn", "w_G", "w_load", "w_inertia",
          "w_ddir", "w_fsum", "w_tsum", "w_fnsum",
          "gravity", "dt", "box", "ibox", "lo", "hi", "err", "err_grain", "err_step", "n_free")


@ti.data_oriented
class TimeLoop:
    """What the serial and the parallel time loop share (see the module docstring)."""

    def __init__(self, engine):
        for k in SHARED:
            setattr(self, k, getattr(engine, k))
        eff = self.effects
        # each wall's motion, servo and load, as compile-time codes (granflow.dem.walls)
        self._mode = tuple(MODE_CODE[w.mode] for w in eff.walls)
        self._servo = tuple(SERVO_CODE[w.servo] for w in eff.walls)
        self._load = tuple(w.drive == "load" for w in eff.walls)
        self._walls_move = eff.any_servo or any(m != 0 for m in self._mode)
        # the loop's own state: whether a step waits for a rebuild, the largest squared
        # displacement since the build, steps done by the last launch
        self.steps_done = ti.field(ti.i32, ())
        self.maxd2 = ti.field(self.real, ())
        self.pending = ti.field(ti.i32, ())
        self.n_rebuilds = 0
        # the build's cells (each loop adds its own neighbour list)
        self.cell_count = ti.field(ti.i32, self.max_cells)
        self.grain_cell = ti.field(ti.i32, self.N)

    # ------------------------------------------------------------------ shared kernels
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
    def _fail(self, code, grain, step):
        if self.err[None] == 0:
            self.err[None] = code
            self.err_grain[None] = grain
            self.err_step[None] = step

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
