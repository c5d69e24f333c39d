"""The serial time loop of the DEM engine: the CPU design (section 2.1).

* One kernel launch advances many steps: every step until the Verlet list must be rebuilt
  (largest displacement since the build > skin/2) or the requested count is reached.  Per-step
  launches cost 70-100 us each on this CPU backend, more than the work of a small system.
* The loop runs on one worker thread: the kernel's top level is a ``while`` over steps and
  every loop inside is ``ti.loop_config(serialize=True)``.  (Wrapping the loop in
  ``for _ in range(1):`` instead made every nested loop 10-20x slower in Taichi 1.7.4 on the
  CPU: 59 ns per grain-step for integration alone; docs/performance.md.)  Forces are
  accumulated in a fixed pair order, so a trajectory is bitwise identical whatever the thread
  count, no floating-point atomics feed back into the dynamics, and a restart from a
  checkpoint continues exactly.  Sweeps use the cores by running one engine per sweep point.
* Half neighbour list (j > i), built by a counting sort into cells; the tangential history
  is carried across rebuilds by looking the partner up in the old row.
* The step is written for a CPU core's branch predictor: forces in two passes (a branch-free
  pass that finds the listed pairs in contact, then their forces in list order), per-pair
  constants (the dashpot) stored at the build, selects instead of branches where the outcome
  is close to random.
* Integration: velocity Verlet (kick-drift-kick).  The dashpot uses the predicted velocity
  v(t + dt) = v(t) + dt F(t)/m (more accurate restitution than LAMMPS's half-step velocity);
  the tangential increment uses the half-step velocities, i.e. the drift's own displacement,
  as LAMMPS's ``fix nve/sphere`` + ``gran/hooke/history`` do (so g_t = 0 is really zero).
"""

import numpy as np
import taichi as ti

from granflow.dem.contacts import hooke_history, pair_damping
from granflow.dem.errors import ERR_CELLS, ERR_LOST, ERR_NONFINITE, ERR_OVERFLOW, ERR_OVERLAP
from granflow.dem.loop import TimeLoop
from granflow.dem.walls import radial_unit


@ti.data_oriented
class SerialLoop(TimeLoop):
    """The serial time loop (see the module docstring)."""

    def __init__(self, state):
        super().__init__(state)
        #: pairs the half list holds (what an overflow names)
        self.cap = int(self.s.max_pairs_per_grain * self.s.N)
        self._alloc_contacts()

    def _alloc_contacts(self):
        """The half neighbour list."""
        R, N = self.s.real, self.s.N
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
        # the build's cells as a counting sort
        self.cell_start = ti.field(ti.i32, self.s.max_cells + 1)
        self.cell_grains = ti.field(ti.i32, N)
        if self.s.effects.friction:
            self.hist = ti.field(R, self.cap)
            self.ohist = ti.field(R, self.cap)
        else:
            self.hist = None
            self.ohist = None

    # ------------------------------------------------------------------ host side
    def clear_contacts(self):
        self.pending[None] = 0
        self.np[None] = 0
        self.row.fill(0)
        if self.hist is not None:
            self.hist.fill(0)

    def rebuild(self, step, kn, cdamp):
        self._build(step, kn, cdamp)
        self.n_rebuilds += 1

    def forces(self, kn, kt, cdamp, mu):
        self._forces_kernel(kn, kt, cdamp, mu)

    def steps(self, n, step, kn, kt, cdamp, mu) -> int:
        """Up to n steps in one launch (to the next list rebuild), then the rebuild if one is
        due; returns the steps done.  Errors are left in the flag for the engine to raise."""
        k = self._advance(n, step, kn, kt, cdamp, mu)
        if self.s.err[None] == 0 and self.maxd2[None] > (0.5 * self.s.skin_value) ** 2:
            self.rebuild(step + k, kn, cdamp)
        return k

    def pair_list(self):
        """The listed pairs (i < j) as numpy (pairs (n, 2), histories (n,) or None)."""
        n = int(self.np[None])
        pairs = np.stack([self.pi.to_numpy()[:n], self.pj.to_numpy()[:n]], axis=1)
        return pairs, (self.hist.to_numpy()[:n] if self.hist is not None else None)

    def pair_state(self) -> dict:
        pairs, hist = self.pair_list()
        out = {"pairs": pairs, "row": self.row.to_numpy()}
        if hist is not None:
            out["hist"] = hist
        return out

    def restore_contacts(self, st: dict, kn, cdamp):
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
        self._set_pair_damping(kn, cdamp)
        self.pending[None] = 0
        self.row.from_numpy(np.asarray(st["row"], dtype=np.int32))
        if self.hist is not None:
            h = np.zeros(self.cap)
            h[:n] = st["hist"]
            self.hist.from_numpy(h.astype(self.hist.to_numpy().dtype))

    def count_contacts(self) -> int:
        return int(self._count_contacts())

    # ------------------------------------------------------------------ kernels
    @ti.func
    def _kick_drift(self, dt):
        m2 = 0.0 * dt
        tot = 0.0 * dt
        ti.loop_config(serialize=True)
        for i in range(self.s.n_free[None]):
            self.s.v[i] += 0.5 * dt * self.s.inv_m[i] * self.s.f[i]
            self.s.om[i] += 0.5 * dt * self.s.inv_I[i] * self.s.tq[i]
            self.s.vp[i] = self.s.v[i] + 0.5 * dt * self.s.inv_m[i] * self.s.f[i]
            step = self.s.v[i] * dt
            self.s.x[i] = self._wrap_pos(self.s.x[i] + step)
            self.s.dsp[i] += step
            m2 = ti.max(m2, self.s.dsp[i].dot(self.s.dsp[i]))
            tot += self.s.dsp[i].dot(self.s.dsp[i])
        # ti.max drops NaN, so the maximum alone would never trigger the rebuild whose checks
        # report a non-finite grain.  The plain sum propagates NaN / inf; force the rebuild
        # then (it names the grain).
        if ti.math.isnan(tot) or ti.math.isinf(tot):
            m2 = ti.cast(1e30, self.s.real)
        return m2

    @ti.func
    def _kick(self, dt):
        ti.loop_config(serialize=True)
        for i in range(self.s.n_free[None]):
            self.s.v[i] += 0.5 * dt * self.s.inv_m[i] * self.s.f[i]
            self.s.om[i] += 0.5 * dt * self.s.inv_I[i] * self.s.tq[i]

    @ti.func
    def _move_walls(self, dt):
        m2 = 0.0 * dt
        if ti.static(self.s.effects.n_walls > 0):
            self._wall_bodies(dt)
            if ti.static(self._walls_move):
                ti.loop_config(serialize=True)
                for i in range(self.s.n_free[None], self.s.N):
                    m2 = ti.max(m2, self._place_wall_grain(i))
        return m2

    @ti.func
    def _forces(self, kn, kt, cdamp, mu, hdt, step):
        ti.loop_config(serialize=True)
        for i in range(self.s.N):
            self.s.f[i] = ti.Vector([0.0, 0.0], dt=self.s.real)
            if ti.static(self.s.effects.gravity):  # (the field is not even read without gravity)
                if self.s.kind[i] == 0:
                    self.s.f[i] = self.s.gravity[None] / self.s.inv_m[i]
            self.s.tq[i] = 0.0
        if ti.static(self.s.effects.n_walls > 0):  # (not compiled in without walls)
            ti.loop_config(serialize=True)
            for w in range(self.s.W):
                self.s.w_force[w] = ti.Vector([0.0, 0.0], dt=self.s.real)
                self.s.w_torque[w] = 0.0
                self.s.w_fn[w] = 0.0
                self.s.w_G[w] = 0.0
        # Two passes over the pairs: the first, without branches, finds the pairs in contact
        # (a listed pair is in contact or not about as often as not, and the mispredicted
        # branch on it cost more than its force), the second computes their forces in list
        # order, so the sums are bitwise those of a single loop.
        nc = 0
        ti.loop_config(serialize=True)
        for p in range(self.np[None]):
            i = self.pi[p]
            j = self.pj[p]
            d = self._min_image(self.s.x[j] - self.s.x[i])
            rsum = self.s.rad[i] + self.s.rad[j]
            touch = ti.cast(d.dot(d) < rsum * rsum, ti.i32)
            self.cl[nc] = p
            self.cd[nc] = d
            if ti.static(self.s.effects.friction):
                # a pair that separated forgets its history
                self.hist[p] = ti.select(touch != 0, self.hist[p], 0.0)
            nc += touch
        ti.loop_config(serialize=True)
        for k in range(nc):
            p = self.cl[k]
            i = self.pi[p]
            j = self.pj[p]
            d = self.cd[k]
            rsum = self.s.rad[i] + self.s.rad[j]
            r2 = d.dot(d)
            r = ti.sqrt(r2)
            n = d / r
            overlap = rsum - r
            if overlap > 0.5 * ti.min(self.s.rad[i], self.s.rad[j]):
                self._fail(ERR_OVERLAP, i, step)
            gn = self.gn[p]
            vrel = self.s.vp[i] - self.s.vp[j]
            # half-step velocities for the tangential increment (see contacts.py)
            vrel_t = self.s.v[i] - self.s.v[j]
            wsum = self.s.rad[i] * self.s.om[i] + self.s.rad[j] * self.s.om[j]
            h = ti.cast(0.0, self.s.real)
            if ti.static(self.s.effects.friction):
                h = self.hist[p]
            fi, ft, hnew = hooke_history(n, vrel, vrel_t, wsum, overlap, gn, kn, kt, mu, h,
                                         hdt, self.s.effects.friction)
            if ti.static(self.s.effects.friction):
                self.hist[p] = hnew
            self.s.f[i] += fi
            self.s.f[j] -= fi
            self.s.tq[i] += self.s.rad[i] * ft
            self.s.tq[j] += self.s.rad[j] * ft
            if ti.static(self.s.effects.n_walls > 0):
                # (j > i and wall grains come last: of a listed pair only j can be a wall's)
                if self.s.kind[j] > 0:
                    self._on_wall(j, -fi, self.s.rad[j] * ft, n, gn)
        if ti.static(self.s.effects.n_walls > 0):
            # (step -1 is set_state's force evaluation, not a step: the sums hold exactly the
            # terms wall_sums()["steps"] counts)
            if step >= 0:
                ti.loop_config(serialize=True)
                for w in range(self.s.effects.n_walls):
                    self.s.w_fsum[w] += ti.cast(self.s.w_force[w], ti.f64)
                    self.s.w_tsum[w] += ti.cast(self.s.w_torque[w], ti.f64)
                    self.s.w_fnsum[w] += ti.cast(self.s.w_fn[w], ti.f64)

    @ti.func
    def _on_wall(self, i, force, torque, n, gd):
        """Force on wall grain i; n the contact normal, gd its dashpot coefficient."""
        w = self.s.kind[i] - 1
        self.s.w_force[w] += force
        rel = self._min_image(self.s.x[i] - self.s.w_centre[w])
        self.s.w_torque[w] += rel[0] * force[1] - rel[1] * force[0] + torque
        for k in ti.static(range(self.s.effects.n_walls)):
            if w == k:
                if ti.static(self._servo[k] == 1):
                    self.s.w_fn[k] += force.dot(self.s.w_dir[k])
                    c = n.dot(self.s.w_dir[k])
                    self.s.w_G[k] += gd * c * c
                if ti.static(self._servo[k] == 2):
                    er = radial_unit(self.s.x0[i], self.s.w_centre[k])
                    self.s.w_fn[k] += force.dot(er)
                    c = n.dot(er)
                    self.s.w_G[k] += gd * c * c

    @ti.kernel
    def _advance(self, nmax: ti.i32, step0: ti.i64, kn: ti.f64, kt: ti.f64, cdamp: ti.f64,
                 mu: ti.f64) -> ti.i32:
        dt = self.s.dt[None]
        lim = (0.5 * self.s.skin_value) ** 2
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
            if self.s.err[None] != 0:
                break
        self.steps_done[None] = s
        return self.steps_done[None]

    @ti.kernel
    def _forces_kernel(self, kn: ti.f64, kt: ti.f64, cdamp: ti.f64, mu: ti.f64):
        for _ in range(1):
            self._forces(kn, kt, cdamp, mu, 0.0, -1)

    @ti.func
    def _list_pair(self, p, kn, cdamp):
        """Pair p of the new list: its dashpot, and its history from the old list."""
        i = self.pi[p]
        j = self.pj[p]
        self.gn[p] = pair_damping(1.0 / (self.s.inv_m[i] + self.s.inv_m[j]), kn, cdamp)
        if ti.static(self.s.effects.friction):
            h = ti.cast(0.0, self.s.real)
            for q in range(self.orow[i], self.orow[i + 1]):
                if self.opj[q] == j:
                    h = self.ohist[q]
            self.hist[p] = h

    @ti.kernel
    def _set_pair_damping(self, kn: ti.f64, cdamp: ti.f64):
        for p in range(self.np[None]):
            self.gn[p] = pair_damping(1.0 / (self.s.inv_m[self.pi[p]] + self.s.inv_m[self.pj[p]]),
                                      kn, cdamp)

    @ti.kernel
    def _count_contacts(self) -> ti.i32:
        c = 0
        for p in range(self.np[None]):
            i = self.pi[p]
            j = self.pj[p]
            d = self._min_image(self.s.x[j] - self.s.x[i])
            rs = self.s.rad[i] + self.s.rad[j]
            if d.dot(d) < rs * rs:
                c += 1
        return c

    # The build, in the steps of its one serial kernel (_build).
    @ti.func
    def _keep_old_list(self):
        """The list being replaced: its partners and histories by row (carried over)."""
        n_old = self.np[None]
        for p in range(n_old):
            self.opj[p] = self.pj[p]
            if ti.static(self.s.effects.friction):
                self.ohist[p] = self.hist[p]
        for i in range(self.s.N + 1):
            self.orow[i] = self.row[i]

    @ti.func
    def _grains_ok(self, step):
        """1 when every grain is finite and inside the bounds, else 0 (the flag names the
        grain)."""
        lo = self.s.lo[None]
        hi = self.s.hi[None]
        ok = 1
        for i in range(self.s.N):
            p = self.s.x[i]
            if not (ti.math.isinf(p[0]) or ti.math.isnan(p[0]) or ti.math.isinf(p[1])
                    or ti.math.isnan(p[1])):
                if p[0] < lo[0] or p[0] > hi[0] or p[1] < lo[1] or p[1] > hi[1]:
                    self._fail(ERR_LOST, i, step)
                    ok = 0
            else:
                self._fail(ERR_NONFINITE, i, step)
                ok = 0
            vv = self.s.v[i]
            w = self.s.om[i]
            if ti.math.isnan(vv[0]) or ti.math.isnan(vv[1]) or ti.math.isinf(vv[0]) \
                    or ti.math.isinf(vv[1]) or ti.math.isnan(w) or ti.math.isinf(w):
                self._fail(ERR_NONFINITE, i, step)
                ok = 0
        return ok

    @ti.func
    def _sort_into_cells(self, nc, csz, ncells):
        """The grains by cell (a counting sort: cell_start, cell_grains)."""
        lo = self.s.lo[None]
        for i in range(self.s.N):
            q = (self.s.x[i] - lo) / csz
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
        for i in range(self.s.N):
            c = self.grain_cell[i]
            self.cell_grains[self.cell_start[c] + self.cell_count[c]] = i
            self.cell_count[c] += 1

    @ti.func
    def _list_rows(self, nc):
        """Each grain's row of partners j > i within the cut-off (pi, pj, row); returns the
        pairs found (more than the capacity: an overflow) and the first grain whose row did
        not fit."""
        skin = ti.cast(self.s.skin_value, self.s.real)
        npairs = 0
        ovf = self.s.N   # first grain whose row did not fit
        for i in range(self.s.N):
            self.row[i] = npairs
            c = self.grain_cell[i]
            cx = c % nc[0]
            cy = c // nc[0]
            # Wall grains come last and wall-wall pairs are not listed, so a wall grain's row
            # (partners j > i) is empty.  The three cells of a cell row are contiguous in
            # cell_grains (cells are numbered row by row), so they are scanned as one range --
            # the same grains in the same order as cell by cell -- except across a periodic x
            # edge, where they are not.
            if i < self.s.n_free[None]:
                for dy in range(-1, 2):
                    uy = cy + dy
                    valid = 1
                    if ti.static(self.s.effects.periodic[1]):
                        uy = (uy + nc[1]) % nc[1]
                    else:
                        if uy < 0 or uy >= nc[1]:
                            valid = 0
                    nseg = 1
                    if ti.static(self.s.effects.periodic[0]):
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
                            # (no branch per candidate: about half have j < i, and which half
                            # is close to random)
                            for k in range(k0, k1):
                                j = self.cell_grains[k]
                                d = self._min_image(self.s.x[j] - self.s.x[i])
                                rc = self.s.rad[i] + self.s.rad[j] + skin
                                near = ti.cast(j > i and d.dot(d) < rc * rc, ti.i32)
                                slot = ti.min(npairs, self.cap)
                                self.pi[slot] = i
                                self.pj[slot] = j
                                npairs += near
            if npairs > self.cap:
                ovf = ti.min(ovf, i)  # (the first grain past the capacity)
        return npairs, ovf

    @ti.kernel
    def _build(self, step: ti.i64, kn: ti.f64, cdamp: ti.f64):
        for _ in range(1):
            self._keep_old_list()
            nc, csz = self._cell_grid()
            ncells = nc[0] * nc[1]
            ok = 1
            if ncells > self.s.max_cells:
                self._fail(ERR_CELLS, 0, step)
                ok = 0
            for c in range(ncells + 1):
                if c < ncells:
                    self.cell_count[c] = 0
            ok = ok * self._grains_ok(step)
            if ok == 1:
                self._sort_into_cells(nc, csz, ncells)
                npairs, ovf = self._list_rows(nc)
                self.row[self.s.N] = ti.min(npairs, self.cap)
                if npairs > self.cap:
                    self._fail(ERR_OVERFLOW, ovf, step)
                    npairs = self.cap
                self.np[None] = npairs
                for p in range(npairs):
                    self._list_pair(p, kn, cdamp)
                for i in range(self.s.N):
                    self.s.dsp[i] = ti.Vector([0.0, 0.0], dt=self.s.real)
            self.maxd2[None] = 0.0
