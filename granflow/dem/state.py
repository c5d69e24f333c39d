"""The state of an engine's system of disks (section 2.1): its Taichi fields and the values
compiled into its kernels, in one object that the engine and its time loop share by reference.

An :class:`~granflow.dem.engine.Engine` builds one :class:`State` and hands it to its time
loop (:mod:`granflow.dem.loop`); both read and write the same fields through it (``s.x``,
``s.w_force``...), so no field or size is copied from one to the other.  The sizes and flags
here (``N``, ``effects``, ``skin_value``...) are read by the kernels at compile time: they are
fixed for the life of the state (a pooled engine keeps its state; what changes between runs,
dt and the box, lives in fields).

Units: d = rho_s = 1 (grain mass pi r^2, moment of inertia m r^2 / 2 for a disk).
"""

import math

import taichi as ti


def cell_count(bounds, cell_size: float) -> int:
    """Cells of the neighbour grid over ``bounds`` (with a cell of margin on each side)."""
    (xlo, xhi), (ylo, yhi) = bounds
    return ((int(math.floor((xhi - xlo) / cell_size)) + 2)
            * (int(math.floor((yhi - ylo) / cell_size)) + 2))


@ti.data_oriented
class State:
    """The fields of ``n_grains`` disks (free grains first, then wall grains), of the walls of
    ``effects`` and the globals, in precision ``real`` (``ti.f64`` or ``ti.f32``); the grid of
    cells of 2 ``max_radius`` + ``skin`` over ``bounds``; ``arch``, ``threads`` and
    ``max_pairs_per_grain`` as the time loops lay out their lists by them."""

    def __init__(self, effects, n_grains: int, *, real, bounds, skin: float, max_radius: float,
                 max_pairs_per_grain: int, arch: str, threads: int):
        self.effects = effects
        self.real = real
        self.N = N = int(n_grains)
        self.W = W = max(1, effects.n_walls)
        self.arch = arch
        self.threads = int(threads)
        self.max_pairs_per_grain = float(max_pairs_per_grain)
        self.skin_value = float(skin)
        self.cell_size = 2.0 * float(max_radius) + self.skin_value
        self.max_cells = cell_count(bounds, self.cell_size)
        R = real
        # grains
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

    def set_bounds(self, bounds) -> None:
        """The box (periodic axes), its inverse and the bounds of the cell grid."""
        (xlo, xhi), (ylo, yhi) = bounds
        self.box[None] = [xhi - xlo, yhi - ylo]
        self.ibox[None] = [_inverse(xhi - xlo), _inverse(yhi - ylo)]
        self.lo[None] = [xlo, ylo]
        self.hi[None] = [xhi, yhi]


def _inverse(length: float) -> float:
    """1 / length of a box side (0 for an empty side, which no periodic axis has)."""
    return 1.0 / length if length else 0.0
