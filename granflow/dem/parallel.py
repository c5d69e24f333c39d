"""The parallel time loop of the DEM engine: every loop over grains runs in parallel (GPU design).

The serial loop (:mod:`granflow.dem.serial`) is the CPU design: one kernel launch for many
steps on one thread, which beats per-step launches on a CPU core (docs/performance.md) but
would run on a single GPU thread.  This loop is the same physics (section 2.1: the contact law
of :func:`granflow.dem.contacts.hooke_history`, velocity Verlet, the glued-grain walls and
their servo / load laws, applied by :meth:`granflow.dem.loop.TimeLoop._wall_bodies`) with the
loops laid out for many threads:

* Full neighbour rows of fixed capacity (``2 max_pairs_per_grain`` per grain: a row holds
  both directions of its pairs), sorted by partner index.  Each grain computes the force of
  every contact in its own row and sums them itself -- a gather, no floating-point atomics --
  so a trajectory is bitwise identical whatever the thread count.  A pair's force is computed
  twice (once from each side), both times oriented from the lower to the higher index, so the
  two tangential histories stay bitwise equal and f_ij = -f_ji exactly (momentum is conserved
  to round-off).
* Because a row is sorted and only touching pairs add, the forces do not depend on when the
  list was built: a restart rebuilds its rows and continues bitwise.
* The build is parallel too: cells of fixed capacity filled with integer atomics (their order
  is then arbitrary, which the sorted rows make irrelevant).
* A wall's force, torque and servo sums (which feed back through the servo and the load-driven
  walls) are gathered per wall grain in parallel, summed per chunk of wall grains by one
  thread each, then over the chunks in order: a fixed order, deterministic.
* Each step is two kernel launches (kick-drift, then forces; the second half-kick is
  deferred to the next step's drift loop, or to the end of a run) and the host reads the
  status (steps done, a rebuild pending, an error) once per batch of steps: a step whose drift
  took a grain past skin/2 sets ``pending`` and the rest of the batch does nothing; the host
  rebuilds and finishes that step -- the serial loop's rule, so the list is never stale.

On a CPU the serial loop is faster per point: each contact is computed twice here, a step
is two launches, and each parallel loop costs tens of microseconds to hand to the thread
pool (on the 2-core development machine this loop is 2.6-3.9x slower and a second thread
does not help; whether many cores do is unmeasured).  ``loop = "auto"`` picks this loop on a
GPU only (docs/performance.md).
"""

import numpy as np
import taichi as ti

from granflow.dem.contacts import hooke_history, pair_damping
from granflow.dem.errors import (ERR_CELL_FULL, ERR_CELLS, ERR_LOST, ERR_NONFINITE,
                                 ERR_OVERFLOW, ERR_OVERLAP)
from granflow.dem.loop import TimeLoop
from granflow.dem.walls import radial_unit

#: most steps launched before the host reads the status
MAX_BATCH = 64
#: wall grains summed by one thread (the walls' sums, in a fixed order)
WALL_CHUNK = 64
#: grains a neighbour-list cell holds (a cell is ~1.4 d wide: ~4 grains in a dense packing;
#: glued wall grains may overlap)
CELL_CAPACITY = 32


@ti.data_oriented
class ParallelLoop(TimeLoop):
    """The parallel time loop (see the module docstring)."""

    def __init__(self, state):
        super().__init__(state)
        self._alloc_contacts()

    def _alloc_contacts(self):
        R, N = self.s.real, self.s.N
        # row capacity: a row holds both directions of its pairs
        self.M = max(1, int(2 * self.s.max_pairs_per_grain))
        self.cap = self.M                         # (what an overflow message names)
        # slot of (grain k, row entry s): row by row on a CPU (a grain's row in one cache
        # line), entry by entry on a GPU (neighbouring threads read neighbouring words)
        self._by_entry = self.s.arch != "cpu"
        S = N * self.M
        self.nb = ti.field(ti.i32, S)
        self.gns = ti.field(ti.f64, S)      # each entry's dashpot g_n, set at the build
        self._compact = self.s.arch == "cpu"
        # one CPU thread: every loop serial (a parallel loop's hand-over to the thread pool
        # costs tens of microseconds even with one thread, more than a small system's step)
        self._one_thread = self.s.arch == "cpu" and self.s.threads == 1
        if self._compact:
            self.tsl = ti.field(ti.i32, S)  # the row's entries in contact this step
        self.onb = ti.field(ti.i32, S)
        self.cnt = ti.field(ti.i32, N)
        self.ocnt = ti.field(ti.i32, N)
        if self.s.effects.friction:
            self.hist = ti.field(R, S)
            self.ohist = ti.field(R, S)
        else:
            self.hist = None
            self.ohist = None
        if self.s.effects.n_walls > 0:
            # per wall grain: force, r F_t sum and servo dashpot sum of its contacts
            self.wg_f = ti.Vector.field(2, R, N)
            self.wg_t = ti.field(R, N)
            self.wg_G = ti.field(R, N)
            nch = (N + WALL_CHUNK - 1) // WALL_CHUNK
            W = self.s.effects.n_walls
            self.ch_f = ti.Vector.field(2, R, (nch, W))
            self.ch_t = ti.field(R, (nch, W))
            self.ch_fn = ti.field(R, (nch, W))
            self.ch_G = ti.field(R, (nch, W))
            self.n_ch = ti.field(ti.i32, ())
        self.cgr = ti.field(ti.i32, self.s.max_cells * CELL_CAPACITY)   # each cell's grains
        self.cfull = ti.field(ti.i32, ())
        self.go = ti.field(ti.i32, ())
        self.kick_due = ti.field(ti.i32, ())  # the last step's second half-kick is deferred
        self.ok = ti.field(ti.i32, ())
        self.n_go = ti.field(ti.i32, ())      # loop bounds: 0 when the step does not run
        self.w_go = ti.field(ti.i32, ())
        self.ovf = ti.field(ti.i32, ())
        self.nc = ti.Vector.field(2, ti.i32, ())
        self.csz = ti.Vector.field(2, R, ())
        self._since = 0          # steps since the last rebuild, and the last interval
        self._interval = 8

    # ------------------------------------------------------------------ host side
    def _slots(self):
        """Index arrays (N, M) of every row slot, for numpy readout."""
        k = np.arange(self.s.N)[:, None]
        s = np.arange(self.M)[None, :]
        return s * self.s.N + k if self._by_entry else k * self.M + s

    def clear_contacts(self):
        self.pending[None] = 0
        self.kick_due[None] = 0
        self.cnt.fill(0)
        if self.hist is not None:
            self.hist.fill(0)

    def pair_list(self):
        cnt = self.cnt.to_numpy()
        slots = self._slots()
        nb = self.nb.to_numpy()[slots]
        used = np.arange(self.M)[None, :] < cnt[:, None]
        k = np.broadcast_to(np.arange(self.s.N)[:, None], nb.shape)
        half = used & (nb > k)              # each pair once, i < j, by i then j
        pairs = np.stack([k[half], nb[half]], axis=1).astype(np.int32)
        hist = self.hist.to_numpy()[slots][half] if self.hist is not None else None
        return pairs, hist

    def pair_state(self) -> dict:
        pairs, hist = self.pair_list()
        row = np.searchsorted(pairs[:, 0], np.arange(self.s.N + 1)).astype(np.int32)
        out = {"pairs": pairs, "row": row}
        if hist is not None:
            out["hist"] = hist
        return out

    def restore_contacts(self, st: dict, kn, cdamp):
        # The checkpoint's half list becomes the current rows (both directions), then a
        # rebuild makes new rows from the positions, carrying the histories over.
        pairs = np.asarray(st["pairs"], dtype=np.int64).reshape(-1, 2)
        h = np.asarray(st["hist"], float) if self.hist is not None else np.zeros(len(pairs))
        a = np.concatenate([pairs[:, 0], pairs[:, 1]])
        b = np.concatenate([pairs[:, 1], pairs[:, 0]])
        hh = np.concatenate([h, h])
        order = np.lexsort((b, a))
        a, b, hh = a[order], b[order], hh[order]
        cnt = np.bincount(a, minlength=self.s.N)
        if cnt.size and cnt.max() > self.M:
            g = int(np.argmax(cnt))
            raise ValueError(f"checkpoint lists {cnt[g]} partners of grain {g}, more than this "
                             f"engine's row capacity {self.M}")
        first = np.concatenate([[0], np.cumsum(cnt)[:-1]])
        s = np.arange(a.size) - first[a]
        slots = self._slots()
        nb = np.zeros(self.s.N * self.M, np.int32)
        nb[slots[a, s]] = b
        self.nb.from_numpy(nb)
        self.cnt.from_numpy(cnt.astype(np.int32))
        if self.hist is not None:
            hist = np.zeros(self.s.N * self.M)
            hist[slots[a, s]] = hh
            self.hist.from_numpy(hist.astype(self.hist.to_numpy().dtype))
        self.pending[None] = 0
        self.kick_due[None] = 0
        self.rebuild(int(st["step"]), kn, cdamp)

    def rebuild(self, step, kn, cdamp):
        self._p_build(step, kn, cdamp)
        self.n_rebuilds += 1
        if self._since:
            self._interval = self._since
        self._since = 0

    def forces(self, kn, kt, cdamp, mu):
        self._forces_kernel(kn, kt, cdamp, mu)

    def steps(self, n, step, kn, kt, cdamp, mu) -> int:
        """Run n steps from ``step`` in batches (the host loop is
        :meth:`granflow.dem.engine.Engine.run`); returns n, or fewer when an error stopped
        them.  Ends with the last step's second half-kick, deferred until then (see
        ``_p_finish``)."""
        done = self._batches(n, step, kn, kt, cdamp, mu)
        self._p_kick()
        return done

    def count_contacts(self) -> int:
        return int(self._count_contacts())

    def _batches(self, n, step, kn, kt, cd, mu) -> int:
        done = 0
        while done < n:
            # (a batch stops at the expected rebuild: launches after it would do nothing)
            b = max(1, min(MAX_BATCH, n - done, self._interval - self._since))
            step0 = step + done
            for _ in range(b):
                self._p_drift()
                self._p_finish(step0, kn, kt, cd, mu)
            status = int(self._p_status())
            k, pending, err = status >> 2, (status >> 1) & 1, status & 1
            done += k
            self._since += k
            if err:
                return done
            if pending:
                self.rebuild(step + done, kn, cd)
                if self.s.err[None] != 0:
                    return done        # (run() counts the steps done, then raises)
                self.pending[None] = 0
                self._p_finish(step + done, kn, kt, cd, mu)
                status = int(self._p_status())
                done += status >> 2
                self._since += status >> 2
                if status & 1:
                    return done
        return done

    # ------------------------------------------------------------------ kernels
    @ti.func
    def _slot(self, k, s):
        r = 0
        if ti.static(self._by_entry):
            r = s * self.s.N + k
        else:
            r = k * self.M + s
        return r

    @ti.kernel
    def _p_status(self) -> ti.i32:
        s = self.steps_done[None] * 4 + self.pending[None] * 2 + ti.cast(self.s.err[None] != 0,
                                                                         ti.i32)
        self.steps_done[None] = 0
        return s

    @ti.kernel
    def _p_drift(self):
        """The previous step's second half-kick (when it was deferred), this step's first
        half-kick and drift of the free grains, the walls' motion (section 2.1)."""
        dt = self.s.dt[None]
        self.go[None] = ti.cast(self.pending[None] == 0 and self.s.err[None] == 0, ti.i32)
        self.n_go[None] = self.go[None] * self.s.n_free[None]
        if ti.static(self._walls_move):
            self.n_go[None] = self.go[None] * self.s.N
        if self.go[None] == 1:
            self.maxd2[None] = 0.0
            # (before the grain loop: a wall's motion uses the last force evaluation only)
            self._wall_bodies(dt)
        # one loop over free and wall grains: on a CPU each parallel loop costs a hand-over
        # to the thread pool, more than the work of a small system
        if ti.static(self._one_thread):
            ti.loop_config(serialize=True)
        for i in range(self.n_go[None]):
            m = ti.cast(0.0, self.s.real)
            if i < self.s.n_free[None]:
                if self.kick_due[None] == 1:
                    self.s.v[i] += 0.5 * dt * self.s.inv_m[i] * self.s.f[i]
                    self.s.om[i] += 0.5 * dt * self.s.inv_I[i] * self.s.tq[i]
                self.s.v[i] += 0.5 * dt * self.s.inv_m[i] * self.s.f[i]
                self.s.om[i] += 0.5 * dt * self.s.inv_I[i] * self.s.tq[i]
                self.s.vp[i] = self.s.v[i] + 0.5 * dt * self.s.inv_m[i] * self.s.f[i]
                step = self.s.v[i] * dt
                self.s.x[i] = self._wrap_pos(self.s.x[i] + step)
                self.s.dsp[i] += step
                m = self.s.dsp[i].dot(self.s.dsp[i])
                # (a non-finite grain forces the rebuild whose checks name it)
                if ti.math.isnan(m) or ti.math.isinf(m):
                    m = ti.cast(1e30, self.s.real)
            else:
                if ti.static(self.s.effects.n_walls > 0 and self._walls_move):
                    m = self._place_wall_grain(i)
            ti.atomic_max(self.maxd2[None], m)
        if self.go[None] == 1:
            self.kick_due[None] = 0
            if self.maxd2[None] > (0.5 * self.s.skin_value) ** 2:
                self.pending[None] = 1

    @ti.kernel
    def _p_finish(self, step0: ti.i64, kn: ti.f64, kt: ti.f64, cdamp: ti.f64, mu: ti.f64):
        """Forces of the drifted state; counts the step.  Its second half-kick is deferred:
        the next drift applies it in its own loop (the same arithmetic, one loop fewer per
        step), and :meth:`_p_kick` at the end of a run."""
        self.go[None] = ti.cast(self.pending[None] == 0 and self.s.err[None] == 0, ti.i32)
        self.n_go[None] = self.go[None] * self.s.N
        step = step0 + self.steps_done[None]
        self._p_forces(kn, kt, cdamp, mu, self.s.dt[None], step)
        if self.go[None] == 1:
            self.steps_done[None] += 1
            self.kick_due[None] = 1

    @ti.kernel
    def _p_kick(self):
        """The deferred second half-kick of the last step (velocities at the full step)."""
        dt = self.s.dt[None]
        self.n_go[None] = self.kick_due[None] * self.s.n_free[None]
        self.kick_due[None] = 0
        if ti.static(self._one_thread):
            ti.loop_config(serialize=True)
        for i in range(self.n_go[None]):
            self.s.v[i] += 0.5 * dt * self.s.inv_m[i] * self.s.f[i]
            self.s.om[i] += 0.5 * dt * self.s.inv_I[i] * self.s.tq[i]

    @ti.kernel
    def _forces_kernel(self, kn: ti.f64, kt: ti.f64, cdamp: ti.f64, mu: ti.f64):
        self.go[None] = 1
        self.n_go[None] = self.s.N
        self._p_forces(kn, kt, cdamp, mu, 0.0, -1)

    @ti.func
    def _p_forces(self, kn, kt, cdamp, mu, hdt, step):
        """Every grain gathers the forces of the touching pairs of its row (n_go grains)."""
        if ti.static(self._one_thread):
            ti.loop_config(serialize=True)
        for k in range(self.n_go[None]):
            fk = ti.Vector([0.0, 0.0], dt=self.s.real)
            if ti.static(self.s.effects.gravity):
                if self.s.kind[k] == 0:
                    fk = self.s.gravity[None] / self.s.inv_m[k]
            tk = ti.cast(0.0, self.s.real)
            wf = ti.Vector([0.0, 0.0], dt=self.s.real)
            wt = ti.cast(0.0, self.s.real)
            wG = ti.cast(0.0, self.s.real)
            # Two passes over k's row on a CPU, as the serial loop does over its list: a
            # branch-free one that finds the entries in contact (about half are, close to at
            # random, and the mispredicted branch cost more than a force), then their forces.
            # On a GPU one pass with the branch (a warp diverges either way; memory is dear).
            nt = self.cnt[k]
            if ti.static(self._compact):
                nt = self._touching(k)
            for c in range(nt):
                q = self._slot(k, c)
                if ti.static(self._compact):
                    q = self.tsl[q]
                p = self.nb[q]
                # The pair is evaluated as (i, j) = (lower, higher) index from both sides, by
                # the same instructions on the same numbers, so both rows' histories stay
                # bitwise equal and f_ji = -f_ij exactly.  (With k's own orientation the
                # compiler's fused multiply-adds, as in r_i w_i + r_j w_j, round differently
                # from the two sides.)
                i = ti.min(k, p)
                j = ti.max(k, p)
                d = self._min_image(self.s.x[j] - self.s.x[i])
                rsum = self.s.rad[i] + self.s.rad[j]
                r2 = d.dot(d)
                if ti.static(self._compact) or r2 < rsum * rsum:
                    r = ti.sqrt(r2)
                    n = d / r
                    overlap = rsum - r
                    if overlap > 0.5 * ti.min(self.s.rad[i], self.s.rad[j]):
                        self._fail(ERR_OVERLAP, i, step)
                    gn = self.gns[q]
                    vrel = self.s.vp[i] - self.s.vp[j]
                    vrel_t = self.s.v[i] - self.s.v[j]
                    wsum = self.s.rad[i] * self.s.om[i] + self.s.rad[j] * self.s.om[j]
                    h = ti.cast(0.0, self.s.real)
                    if ti.static(self.s.effects.friction):
                        h = self.hist[q]
                    fi, ft, hnew = hooke_history(n, vrel, vrel_t, wsum, overlap, gn, kn, kt, mu,
                                                 h, hdt, self.s.effects.friction)
                    if ti.static(self.s.effects.friction):
                        self.hist[q] = hnew
                    fown = ti.select(k == i, fi, -fi)     # the force on k
                    fk += fown
                    tk += self.s.rad[k] * ft
                    if ti.static(self.s.effects.n_walls > 0):
                        if self.s.kind[k] > 0:
                            wf += fown
                            wt += self.s.rad[k] * ft
                            wG += gn * self._servo_weight(k, n)
                else:
                    if ti.static(self.s.effects.friction):
                        self.hist[q] = 0.0   # a pair that separated forgets its history
            self.s.f[k] = fk
            self.s.tq[k] = tk
            if ti.static(self.s.effects.n_walls > 0):
                self.wg_f[k] = wf
                self.wg_t[k] = wt
                self.wg_G[k] = wG
        if ti.static(self.s.effects.n_walls > 0):
            self._wall_sums(step)

    @ti.func
    def _touching(self, k):
        """The entries of k's row in contact, listed at the front of its slots in ``tsl`` (the
        compact pass of :meth:`_p_forces`); returns their count."""
        nt = 0
        for s in range(self.cnt[k]):
            q = self._slot(k, s)
            p = self.nb[q]
            d = self._min_image(self.s.x[ti.max(k, p)] - self.s.x[ti.min(k, p)])
            rsum = self.s.rad[k] + self.s.rad[p]
            touch = ti.cast(d.dot(d) < rsum * rsum, ti.i32)
            self.tsl[self._slot(k, nt)] = q
            if ti.static(self.s.effects.friction):
                # a pair that separated forgets its history
                self.hist[q] = ti.select(touch != 0, self.hist[q], 0.0)
            nt += touch
        return nt

    @ti.func
    def _wall_sums(self, step):
        """Each wall's force, torque and servo sums from its grains' (``wg_*``), in a fixed
        order, and their sums over the steps."""
        if self.go[None] == 1:
            for w in ti.static(range(self.s.effects.n_walls)):
                self.s.w_force[w] = ti.Vector([0.0, 0.0], dt=self.s.real)
                self.s.w_torque[w] = 0.0
                self.s.w_fn[w] = 0.0
                self.s.w_G[w] = 0.0
        # The walls' sums in a fixed order: each chunk of WALL_CHUNK wall grains summed by
        # one thread, then the chunks on one thread.  (All of them on one thread costs a
        # GPU a memory latency per wall grain: ~0.5 ms a step for a few hundred.)
        self.n_ch[None] = self.go[None] * (
            (self.s.N - self.s.n_free[None] + WALL_CHUNK - 1) // WALL_CHUNK)
        if ti.static(self._one_thread):
            ti.loop_config(serialize=True)
        for c in range(self.n_ch[None]):
            self._wall_chunk(c)
        ti.loop_config(serialize=True)
        for c in range(self.n_ch[None]):
            for w in ti.static(range(self.s.effects.n_walls)):
                self.s.w_force[w] += self.ch_f[c, w]
                self.s.w_torque[w] += self.ch_t[c, w]
                self.s.w_fn[w] += self.ch_fn[c, w]
                self.s.w_G[w] += self.ch_G[c, w]
        if self.go[None] == 1 and step >= 0:
            for w in ti.static(range(self.s.effects.n_walls)):
                self.s.w_fsum[w] += ti.cast(self.s.w_force[w], ti.f64)
                self.s.w_tsum[w] += ti.cast(self.s.w_torque[w], ti.f64)
                self.s.w_fnsum[w] += ti.cast(self.s.w_fn[w], ti.f64)

    @ti.func
    def _servo_weight(self, k, n):
        """(n . e)^2 for the servo direction e of wall grain k's wall (0 for other grains)."""
        c2 = ti.cast(0.0, self.s.real)
        w = self.s.kind[k] - 1
        for m in ti.static(range(self.s.effects.n_walls)):
            if w == m:
                if ti.static(self._servo[m] == 1):
                    c = n.dot(self.s.w_dir[m])
                    c2 = c * c
                if ti.static(self._servo[m] == 2):
                    c = n.dot(radial_unit(self.s.x0[k], self.s.w_centre[m]))
                    c2 = c * c
        return c2

    @ti.func
    def _wall_chunk(self, c):
        """Sum chunk c of the wall grains into each wall's force, torque about its centre and
        servo normal force and dashpot (what the serial loop's ``_on_wall`` adds per contact)."""
        W = ti.static(self.s.effects.n_walls)
        f = ti.Matrix.zero(self.s.real, W, 2)
        t = ti.Vector.zero(self.s.real, W)
        fn = ti.Vector.zero(self.s.real, W)
        G = ti.Vector.zero(self.s.real, W)
        i0 = self.s.n_free[None] + c * WALL_CHUNK
        for i in range(i0, ti.min(i0 + WALL_CHUNK, self.s.N)):
            w = self.s.kind[i] - 1
            F = self.wg_f[i]
            for m in ti.static(range(W)):
                if w == m:
                    rel = self._min_image(self.s.x[i] - self.s.w_centre[m])
                    f[m, 0] += F[0]
                    f[m, 1] += F[1]
                    t[m] += rel[0] * F[1] - rel[1] * F[0] + self.wg_t[i]
                    if ti.static(self._servo[m] == 1):
                        fn[m] += F.dot(self.s.w_dir[m])
                        G[m] += self.wg_G[i]
                    if ti.static(self._servo[m] == 2):
                        fn[m] += F.dot(radial_unit(self.s.x0[i], self.s.w_centre[m]))
                        G[m] += self.wg_G[i]
        for m in ti.static(range(W)):
            self.ch_f[c, m] = ti.Vector([f[m, 0], f[m, 1]])
            self.ch_t[c, m] = t[m]
            self.ch_fn[c, m] = fn[m]
            self.ch_G[c, m] = G[m]

    @ti.kernel
    def _count_contacts(self) -> ti.i32:
        c = 0
        if ti.static(self._one_thread):
            ti.loop_config(serialize=True)
        for k in range(self.s.N):
            for s in range(self.cnt[k]):
                j = self.nb[self._slot(k, s)]
                d = self._min_image(self.s.x[j] - self.s.x[k])
                rs = self.s.rad[k] + self.s.rad[j]
                if j > k and d.dot(d) < rs * rs:
                    c += 1
        return c

    @ti.kernel
    def _p_build(self, step: ti.i64, kn: ti.f64, cdamp: ti.f64):
        """New sorted rows from the positions; histories carried over from the old rows."""
        N = self.s.N
        # keep the old rows (their histories)
        if ti.static(self._one_thread):
            ti.loop_config(serialize=True)
        for k in range(N):
            self.ocnt[k] = self.cnt[k]
            for s in range(self.cnt[k]):
                q = self._slot(k, s)
                self.onb[q] = self.nb[q]
                if ti.static(self.s.effects.friction):
                    self.ohist[q] = self.hist[q]
        nc, csz = self._cell_grid()
        self.nc[None] = nc
        self.csz[None] = csz
        self.ok[None] = 1
        self.ovf[None] = N
        if nc[0] * nc[1] > self.s.max_cells:
            self._fail(ERR_CELLS, 0, step)
            self.ok[None] = 0
        if ti.static(self._one_thread):
            ti.loop_config(serialize=True)
        for i in range(N):
            lo_ = self.s.lo[None]
            hi_ = self.s.hi[None]
            p = self.s.x[i]
            vv = self.s.v[i]
            w = self.s.om[i]
            if ti.math.isinf(p[0]) or ti.math.isnan(p[0]) or ti.math.isinf(p[1]) \
                    or ti.math.isnan(p[1]) or ti.math.isnan(vv[0]) or ti.math.isnan(vv[1]) \
                    or ti.math.isinf(vv[0]) or ti.math.isinf(vv[1]) or ti.math.isnan(w) \
                    or ti.math.isinf(w):
                self._fail(ERR_NONFINITE, i, step)
                self.ok[None] = 0
            elif p[0] < lo_[0] or p[0] > hi_[0] or p[1] < lo_[1] or p[1] > hi_[1]:
                self._fail(ERR_LOST, i, step)
                self.ok[None] = 0
        self.n_go[None] = self.ok[None] * N
        ncells = self.ok[None] * self.nc[None][0] * self.nc[None][1]
        self.w_go[None] = ncells
        if ti.static(self._one_thread):
            ti.loop_config(serialize=True)
        for c in range(self.w_go[None]):
            self.cell_count[c] = 0
        # cells of fixed capacity, filled with integer atomics (no prefix sum: on a GPU that
        # is a serial pass or a library scan); the order inside a cell is arbitrary, the
        # sorted rows make it irrelevant
        self.cfull[None] = N
        if ti.static(self._one_thread):
            ti.loop_config(serialize=True)
        for i in range(self.n_go[None]):
            q = (self.s.x[i] - self.s.lo[None]) / self.csz[None]
            cx = ti.min(ti.max(ti.cast(ti.floor(q[0]), ti.i32), 0), self.nc[None][0] - 1)
            cy = ti.min(ti.max(ti.cast(ti.floor(q[1]), ti.i32), 0), self.nc[None][1] - 1)
            c = cy * self.nc[None][0] + cx
            self.grain_cell[i] = c
            slot = ti.atomic_add(self.cell_count[c], 1)
            if slot < CELL_CAPACITY:
                self.cgr[c * CELL_CAPACITY + slot] = i
            else:
                ti.atomic_min(self.cfull[None], i)
        if self.cfull[None] < N:
            self._fail(ERR_CELL_FULL, self.cfull[None], step)
            self.ok[None] = 0
            self.n_go[None] = 0
        if ti.static(self._one_thread):
            ti.loop_config(serialize=True)
        for k in range(self.n_go[None]):
            self._build_row(k, step, kn, cdamp)
        if self.ok[None] == 1:
            self.maxd2[None] = 0.0
            if self.ovf[None] < N:
                self._fail(ERR_OVERFLOW, self.ovf[None], step)

    @ti.func
    def _build_row(self, k, step, kn, cdamp):
        nc = self.nc[None]
        skin = ti.cast(self.s.skin_value, self.s.real)
        c = self.grain_cell[k]
        cx = c % nc[0]
        cy = c // nc[0]
        n = 0
        for dy in ti.static(range(-1, 2)):
            for dx in ti.static(range(-1, 2)):
                ux = cx + dx
                uy = cy + dy
                valid = 1
                if ti.static(self.s.effects.periodic[0]):
                    ux = (ux + nc[0]) % nc[0]
                else:
                    if ux < 0 or ux >= nc[0]:
                        valid = 0
                if ti.static(self.s.effects.periodic[1]):
                    uy = (uy + nc[1]) % nc[1]
                else:
                    if uy < 0 or uy >= nc[1]:
                        valid = 0
                if valid == 1:
                    u = uy * nc[0] + ux
                    for m in range(ti.min(self.cell_count[u], CELL_CAPACITY)):
                        j = self.cgr[u * CELL_CAPACITY + m]
                        # (wall-wall pairs are not listed: wall grains do not move apart)
                        if j != k and (self.s.kind[k] == 0 or self.s.kind[j] == 0):
                            d = self._min_image(self.s.x[j] - self.s.x[k])
                            rc = self.s.rad[k] + self.s.rad[j] + skin
                            if d.dot(d) < rc * rc:
                                if n < self.M:
                                    self.nb[self._slot(k, n)] = j
                                n += 1
        if n > self.M:
            ti.atomic_min(self.ovf[None], k)
            n = self.M
        # sort the row by partner (insertion sort: a row has a handful of entries)
        for a in range(1, n):
            key = self.nb[self._slot(k, a)]
            b = a - 1
            while b >= 0:
                if self.nb[self._slot(k, b)] > key:
                    self.nb[self._slot(k, b + 1)] = self.nb[self._slot(k, b)]
                    b -= 1
                else:
                    break
            self.nb[self._slot(k, b + 1)] = key
        self.cnt[k] = n
        for a in range(n):
            j = self.nb[self._slot(k, a)]
            self.gns[self._slot(k, a)] = pair_damping(
                1.0 / (self.s.inv_m[ti.min(k, j)] + self.s.inv_m[ti.max(k, j)]), kn, cdamp)
        if ti.static(self.s.effects.friction):
            for a in range(n):
                j = self.nb[self._slot(k, a)]
                h = ti.cast(0.0, self.s.real)
                for b in range(self.ocnt[k]):
                    q = self._slot(k, b)
                    if self.onb[q] == j:
                        h = self.ohist[q]
                self.hist[self._slot(k, a)] = h
        self.s.dsp[k] = ti.Vector([0.0, 0.0], dt=self.s.real)

