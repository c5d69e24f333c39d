"""The time loops of the DEM engine, and what they share (section 2.1).

An :class:`~granflow.dem.engine.Engine` is a state -- its Taichi fields and sizes (a
:class:`granflow.dem.state.State`), the host API, checkpoints and the read-out -- and a time
loop that advances it, held as a strategy and chosen by name when the engine is built
(:func:`granflow.dem.engine.resolve_loop`, :data:`granflow.dem.engine.TIME_LOOPS`): the serial
loop (:mod:`granflow.dem.serial`, the CPU design) or the parallel one
(:mod:`granflow.dem.parallel`, the GPU design).  Both are this class's subclasses, side by
side.  A loop owns its neighbour list (its layout is the loop's design), the cells of its build
and its kernels; it is built with the engine's state and holds it by reference (``self.s``:
the loop reads and writes the engine's fields there, nothing is copied), and it shares with the
other loop the kinematics below: the minimum image, the periodic wrap, the walls' motion (the
laws of :mod:`granflow.dem.walls`, applied to each wall that declares them by
:meth:`TimeLoop._wall_bodies`), the placement of wall grains, the error flag and the cell grid.
The contact law itself is written once (:func:`granflow.dem.contacts.hooke_history`); the dozen
lines around its call that take a listed pair's geometry and velocities stay in each loop's
force pass: taken into a shared function they compile to other roundings in the serial loop
(its trajectories then differ in the last bits from those of before, measured), and the split
into loops keeps every trajectory bitwise.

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


@ti.data_oriented
class TimeLoop:
    """What the serial and the parallel time loop share (see the module docstring)."""

    def __init__(self, state):
        #: the engine's fields and sizes (:class:`granflow.dem.state.State`), by reference
        self.s = state
        eff = state.effects
        # each wall's motion, servo and load, as compile-time codes (granflow.dem.walls)
        self._mode = tuple(MODE_CODE[w.mode] for w in eff.walls)
        self._servo = tuple(SERVO_CODE[w.servo] for w in eff.walls)
        self._load = tuple(w.drive == "load" for w in eff.walls)
        self._walls_move = eff.any_servo or any(m != 0 for m in self._mode)
        # the loop's own state: whether a step waits for a rebuild, the largest squared
        # displacement since the build, steps done by the last launch
        self.steps_done = ti.field(ti.i32, ())
        self.maxd2 = ti.field(self.s.real, ())
        self.pending = ti.field(ti.i32, ())
        self.n_rebuilds = 0
        # the build's cells (each loop adds its own neighbour list)
        self.cell_count = ti.field(ti.i32, self.s.max_cells)
        self.grain_cell = ti.field(ti.i32, self.s.N)

    # ------------------------------------------------------------------ shared kernels
    @ti.func
    def _min_image(self, d):
        # (times 1/L, not / L: a division costs as much as the rest of a pair's distance;
        # the rounded quotient differs only where d is within round-off of L/2)
        if ti.static(self.s.effects.periodic[0]):
            L = self.s.box[None][0]
            d[0] -= L * ti.round(d[0] * self.s.ibox[None][0])
        if ti.static(self.s.effects.periodic[1]):
            L = self.s.box[None][1]
            d[1] -= L * ti.round(d[1] * self.s.ibox[None][1])
        return d

    @ti.func
    def _wrap_pos(self, p):
        # (the division only for a grain outside the box, i.e. one that just crossed a
        # periodic side: it costs more than the rest of a grain's drift)
        for a in ti.static(range(2)):
            if ti.static(self.s.effects.periodic[a]):
                L = self.s.box[None][a]
                lo = self.s.lo[None][a]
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
        old = self.s.x[i]
        p, vel, spin = self._wall_grain(i, self.s.kind[i] - 1)
        self.s.x[i] = self._wrap_pos(p)
        self.s.v[i] = vel
        self.s.om[i] = spin
        self.s.vp[i] = vel
        self.s.dsp[i] += self._min_image(self.s.x[i] - old)
        return self.s.dsp[i].dot(self.s.dsp[i])

    @ti.func
    def _wall_bodies(self, dt):
        """Each wall's servo, rigid-body (load) and kinematic state, advanced by dt."""
        if ti.static(self.s.effects.n_walls > 0):
            for w in ti.static(range(self.s.effects.n_walls)):
                # the wall laws of granflow.dem.walls: the pressure servo (translating wall
                # or radial ring), then stress control (translating or rotating)
                if ti.static(self._servo[w] == 1):
                    self.s.w_sv[w] = servo_speed(self.s.w_fn[w], self.s.w_P[w], self.s.w_L[w],
                                                 self.s.w_G[w], self.s.w_gp[w], self.s.w_sv[w])
                    self.s.w_disp[w] += self.s.w_sv[w] * dt * self.s.w_dir[w]
                if ti.static(self._servo[w] == 2):
                    self.s.w_sv[w] = servo_speed(self.s.w_fn[w], self.s.w_P[w], self.s.w_L[w],
                                                 self.s.w_G[w], self.s.w_gp[w], self.s.w_sv[w])
                    self.s.w_dR[w] += self.s.w_sv[w] * dt
                if ti.static(self._load[w] and self._mode[w] == 1):
                    a = load_acceleration(self.s.w_load[w],
                                          self.s.w_force[w].dot(self.s.w_ddir[w]),
                                          self.s.w_inertia[w])
                    self.s.w_vel[w] += a * dt * self.s.w_ddir[w]
                if ti.static(self._load[w] and self._mode[w] == 2):
                    self.s.w_omega[w] += load_acceleration(self.s.w_load[w], self.s.w_torque[w],
                                                           self.s.w_inertia[w]) * dt
                if ti.static(self._mode[w] == 1):
                    self.s.w_disp[w] += self.s.w_vel[w] * dt
                if ti.static(self._mode[w] == 2):
                    self.s.w_phi[w] += self.s.w_omega[w] * dt

    @ti.func
    def _wall_grain(self, i, w):
        p = self.s.x0[i]
        vel = ti.Vector([0.0, 0.0], dt=self.s.real)
        spin = ti.cast(0.0, self.s.real)
        for k in ti.static(range(self.s.effects.n_walls)):
            if w == k:
                if ti.static(self._mode[k] == 2):
                    rel, vr = rotating_grain(self.s.x0[i], self.s.w_centre[k], self.s.w_phi[k],
                                             self.s.w_omega[k])
                    p = self.s.w_centre[k] + rel
                    vel += vr
                    spin = self.s.w_omega[k]
                if ti.static(self._mode[k] == 1):
                    vel += self.s.w_vel[k]
                if ti.static(self._servo[k] == 1):
                    vel += self.s.w_sv[k] * self.s.w_dir[k]
                if ti.static(self._servo[k] == 2):
                    er = radial_unit(self.s.x0[i], self.s.w_centre[k])
                    p += self.s.w_dR[k] * er
                    vel += self.s.w_sv[k] * er
                p += self.s.w_disp[k]
        return p, vel, spin

    @ti.func
    def _fail(self, code, grain, step):
        if self.s.err[None] == 0:
            self.s.err[None] = code
            self.s.err_grain[None] = grain
            self.s.err_step[None] = step

    @ti.func
    def _cell_grid(self):
        """The cell grid over the bounds (periodic axes: exactly the box): the number of
        cells along each axis and their sizes."""
        cs = ti.cast(self.s.cell_size, self.s.real)
        lo = self.s.lo[None]
        hi = self.s.hi[None]
        nc = ti.Vector([0, 0])
        for a in ti.static(range(2)):
            if ti.static(self.s.effects.periodic[a]):
                nc[a] = ti.cast(ti.floor((hi[a] - lo[a]) / cs), ti.i32)
            else:
                nc[a] = ti.cast(ti.floor((hi[a] - lo[a]) / cs), ti.i32) + 1
        csz = (hi - lo) / ti.cast(nc, self.s.real)
        for a in ti.static(range(2)):
            if ti.static(not self.s.effects.periodic[a]):
                csz[a] = cs
        return nc, csz
