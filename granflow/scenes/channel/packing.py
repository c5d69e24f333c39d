"""Dense polydisperse packings between two rough walls (section 2.2, Fig. 1a).

:func:`planar_packing` builds, reproducibly from a seed, ``n_grains`` free disks (diameters
uniform in ``1 +- polydispersity``) in a channel periodic along x, between two rough walls of
touching glued grains of diameter 1 (bottom wall centres on y = 0, top wall centres on
y = ``y_top``), with L ~ H (``aspect`` = L/H).  As in the paper, the grains sediment under
gravity onto the bottom wall; then gravity is switched off, the top wall is laid on the pile
and pressure-controlled to ``P_wall`` (the servo of section 2.2), and the packing relaxes.

Preparation (all in units d = rho_s = P_wall = 1):

1. **Lattice start.** A staggered lattice with spacing just above the largest diameter (so
   nothing overlaps), radii shuffled over the sites, small random velocities.
2. **Sedimentation** under gravity ``G`` chosen so that the weight per unit length is
   ``sediment_pressure`` (a few P_wall: it only speeds up the fall), until the mean kinetic
   energy per grain is below ``ke_sediment`` (P d^2).
3. **Top wall.** The top wall is placed at the lowest height where it touches no grain (it
   touches the highest one) and its servo pushes it down towards ``P_wall`` while gravity is
   ramped linearly to zero over ``ramp_time`` (switching it off at once releases the pile's
   elastic energy and throws it off the floor).  The servo first uses a damping ``g_p``
   lighter than the paper's (with the paper's value the wall creeps at P L / g_p ~ 0.01 d per
   time unit), kept above the explicit-update stability bound ``2 dt k_n L``, until the mean
   kinetic energy per grain is below ``10 ke_relax`` and the wall pressure within ``p_tol``;
   then the paper's ``g_p = 100 sqrt(m k_n)``, until the kinetic energy is below
   ``ke_relax`` and the pressure within ``p_tol`` of ``P_wall``.

The time step of the preparation is ``dt_over_tauc`` tau_c (default 0.1, the paper's largest;
the packing is a starting state, not a measurement).  The preparation uses the friction
``mu_prep`` (default 0.2, which gives phi ~ 0.82; with the runs' mu_surf = 0.4 it would be
~0.81); :meth:`Packing.material` returns the runs' material (``mu_surf``, default 0.4).  The
preparation always runs on the CPU in float64, serially, so it is deterministic; set
``GRANFLOW_PACKING_DEBUG=1`` to see its progress chunk by chunk.  Prepared packings are
cached (:mod:`granflow.scenes.cache`), keyed by every parameter, :data:`PACKING_VERSION` and
the bytes of :data:`PACKING_SOURCES` (this module and the engine).

The result is a :class:`Packing`: free grains first, then the bottom wall (kind 1), then the top
wall (kind 2) -- the order :meth:`granflow.dem.Engine.set_state` wants -- with the bounds and
the wall definitions (walls ``"bottom"``, fixed, and ``"top"``, translating under the servo).
The scenes of the three channel configurations (:mod:`granflow.scenes.channel.scene`) drive it.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import sys
import time
from dataclasses import asdict, dataclass, field
from functools import cached_property
from pathlib import Path

import numpy as np

from granflow import units
from granflow.dem import new_engine, wall_sum
from granflow.dem.effects import Effects, Wall, WallMode
from granflow.dem.material import Material
from granflow.scenes.cache import ENGINE_SOURCES, cache_dir, cached_packing, source_hash
from granflow.scenes.prepared import PreparedGrains
from granflow.scenes.preparation import (light_servo_damping, preparation_steps,
                                         preparation_threads)

#: bump when the preparation changes, so that cached packings are not reused (the cache keys
#: also hash the preparation's source, :data:`PACKING_SOURCES`, so an edit needs no bump)
PACKING_VERSION = 3   # 2: polydisperse wall rows; 3: prepared under the semi-implicit servo

#: the code that makes a planar packing: its cache key hashes these files' bytes
PACKING_SOURCES = ("scenes/channel/packing.py", "scenes/preparation.py") + ENGINE_SOURCES

#: wall constructions of the channel cells (``PackingParams.wall``).
#:
#: * ``"row"``: each wall is one straight row of touching glued grains.  Nearly smooth at the
#:   grain scale: the first layer of flowing grains slides along it (measured in the paper's
#:   60 d cell at ell/d = 11.75: ~0.5 v_wall, docs/walls.md), which caps the traction the wall
#:   transmits.
#: * ``"layer"``: the row plus the grains of the prepared packing that lie within
#:   ``wall_layer`` d of it, frozen into the wall after the preparation (as da Cruz et al. 2005
#:   and Koval et al. 2009 build rough walls from the packing itself): a disordered surface
#:   as rough as the packing, interlocked with the flowing grains next to it.  The packing is
#:   prepared with the frozen grains' number added, so the flowing grains keep their count.
WALL_KINDS = ("row", "layer")


@dataclass(frozen=True)
class PackingParams:
    """Everything that determines a prepared packing (the cache key)."""

    n_grains: int
    seed: int = 0
    polydispersity: float = 0.2
    aspect: float = 1.0            # L / H
    phi_guess: float = 0.82        # sets the box size only; the packing finds its own phi
    kn: float = 1e4                # k_n / P_wall
    kt_over_kn: float = 0.5
    e: float = 0.1
    mu_surf: float = 0.4            # the packing's material for later runs
    mu_prep: float = 0.2            # friction while preparing (sets phi: ~0.82 at 0.2)
    p_wall: float = 1.0
    dt_over_tauc: float = 0.1
    sediment_pressure: float = 4.0  # weight per unit length during sedimentation, in P_wall
    ke_sediment: float = 1e-4       # mean KE per grain (P d^2) ending sedimentation
    ke_relax: float = 1e-6          # ... ending the relaxation under the servo
    p_tol: float = 0.02             # |wall pressure / P_wall - 1| ending the relaxation
    g_p_factor: float = 100.0       # paper's g_p = 100 sqrt(m k_n)
    ramp_time: float = 20.0         # gravity switched off linearly over this time
    max_time: float = 400.0         # cap on each phase, in sqrt(m / P) (error if reached)
    length: int | None = None       # periodic length L/d (an integer); None: L ~ aspect H
    wall_polydisperse: bool = True  # wall rows drawn from the grains' diameter distribution
    wall: str = "row"               # "row": a row of touching grains; "layer": row + frozen layer
    wall_layer: float = 1.5         # "layer": thickness (d) of the frozen layer, see WALL_KINDS

    def __post_init__(self):
        if self.n_grains < 10:
            raise ValueError(f"n_grains must be >= 10, got {self.n_grains}")
        if not 0.0 <= self.polydispersity < 0.5:
            raise ValueError("polydispersity must be in [0, 0.5)")
        if not (0.1 <= self.aspect <= 10.0):
            raise ValueError("aspect (L/H) must be in [0.1, 10]")
        if self.length is not None and int(self.length) < 6:
            raise ValueError(f"length (L/d) must be an integer >= 6, got {self.length}")
        if self.wall not in WALL_KINDS:
            raise ValueError(f"wall must be one of {', '.join(WALL_KINDS)}, got {self.wall!r}")
        if self.wall == "layer" and not 0.0 < self.wall_layer <= 10.0:
            raise ValueError(f"wall_layer must be in (0, 10] d, got {self.wall_layer}")
        if self.wall == "layer" and self.length is None:
            raise ValueError("wall = 'layer' needs the periodic length (length = L/d)")

    def key(self) -> str:
        fields = asdict(self)
        blob = json.dumps({"version": PACKING_VERSION, "source": source_hash(*PACKING_SOURCES),
                           **fields}, sort_keys=True)
        return hashlib.sha256(blob.encode()).hexdigest()[:16]


@dataclass
class Packing(PreparedGrains):
    """A prepared packing: arrays in the engine's order (free grains, bottom wall, top wall)."""

    x: np.ndarray          # (n, 2) positions, x wrapped into [0, L)
    radius: np.ndarray     # (n,)
    kind: np.ndarray       # (n,) 0 free, 1 bottom wall, 2 top wall
    v: np.ndarray          # (n, 2) velocities at the end of the relaxation (tiny)
    omega: np.ndarray      # (n,)
    L: float               # periodic length along x (an integer: touching wall grains)
    y_top: float           # height of the top wall's grain centres (bottom wall: y = 0)
    params: PackingParams
    info: dict = field(default_factory=dict)

    SCALARS = ("L", "y_top")
    PARAMS = PackingParams
    VERSION = PACKING_VERSION

    @property
    def H(self) -> float:
        """Gap between the walls' grain centre lines (the paper's H up to the wall roughness)."""
        return float(self.y_top)

    @property
    def phi(self) -> float:
        """Packing fraction of the bulk (the central part, 3 d away from each wall's surface)."""
        return bulk_packing_fraction(self)

    @cached_property
    def surfaces(self) -> tuple[float, float]:
        """(bottom, top): heights of the two wall surfaces that bound the flowing grains.

        A surface is the mean, along x, of the top (bottom) points of the wall grains that
        form the wall's envelope facing the flow (:func:`wall_surface`): for a row of equal
        grains their tops, y = +-0.5 d from the centre line; for a frozen layer its
        outermost grains, weighted by the length of wall each one bounds."""
        lo = wall_surface(self.x[self.kind == 1], self.radius[self.kind == 1], self.L, +1)
        if np.any(self.kind == 2):
            hi = wall_surface(self.x[self.kind == 2], self.radius[self.kind == 2], self.L, -1)
        else:   # no top wall (the inclined plane): y_top is the free surface
            hi = float(self.y_top) - 0.5
        return (lo, hi)

    @property
    def top_depth(self) -> float:
        """Distance from the top wall's row centre line (``y_top``) down to its surface."""
        return float(self.y_top - self.surfaces[1])

    @property
    def flow_gap(self) -> float:
        """Distance between the two wall surfaces (the flowing layer's thickness)."""
        lo, hi = self.surfaces
        return float(hi - lo)

    def wall_fraction(self) -> float:
        """Fraction of the distance between the two rows' centre lines that the wall layers
        (row to surface, both walls) take."""
        lo, hi = self.surfaces
        return float((lo + (self.y_top - hi)) / self.y_top)

    def bounds(self, margin: float | None = None):
        """Engine bounds: x = [0, L) periodic, y with room above the top wall to dilate."""
        if margin is None:
            margin = max(4.0, 0.25 * self.H)
        return ((0.0, float(self.L)), (-1.0, float(self.y_top + margin)))

    @staticmethod
    def walls():
        """The planar shear cell's walls: bottom fixed; top translating with a y-servo."""
        return (Wall("bottom", mode=WallMode.FIXED),
                Wall("top", mode=WallMode.TRANSLATE, servo="translate", servo_dir=(0.0, 1.0)))

    def effects(self, friction: bool = True, gravity: bool = False):
        return Effects(friction=friction, gravity=gravity, periodic=(True, False),
                       walls=self.walls())

    def shear_velocity(self, inertial: float) -> float:
        """v_wall giving a nominal inertial number I = (v_wall / H) sqrt(m / P_wall)."""
        return inertial * self.H / math.sqrt(units.GRAIN_MASS / self.params.p_wall)

    def tiled_x(self, copies: int) -> "Packing":
        """``copies`` side-by-side periodic images along x (L -> copies L): a wider cell
        with the same H, exact because the packing and its walls are periodic along x."""
        copies = int(copies)
        if copies < 1:
            raise ValueError("copies must be >= 1")
        if copies == 1:
            return self
        parts = {k: [] for k in ("x", "radius", "kind", "v", "omega")}
        for kind in (0, 1, 2):  # free grains first, then each wall
            sel = self.kind == kind
            for c in range(copies):
                xs = self.x[sel].copy()
                xs[:, 0] += c * self.L
                parts["x"].append(xs)
                parts["radius"].append(self.radius[sel])
                parts["kind"].append(self.kind[sel])
                parts["v"].append(self.v[sel])
                parts["omega"].append(self.omega[sel])
        out = {k: np.concatenate(v) for k, v in parts.items()}
        return Packing(L=self.L * copies, y_top=self.y_top, params=self.params,
                       info={**self.info, "tiled_x": copies}, **out)


def wall_surface(x: np.ndarray, radius: np.ndarray, L: float, side: int,
                 samples_per_d: int = 16) -> float:
    """Height of a wall's surface facing the flow: ``side`` +1 for a bottom wall (flow above),
    -1 for a top wall (flow below).

    The wall's envelope h(x) = max_i (y_i + sqrt(r_i^2 - (x - x_i)^2)) (bottom; min of the
    lower half-circles for a top wall) is sampled along the periodic length; each sample is
    bounded by one grain, and the surface is the mean over the samples of that grain's
    outermost point y_i + side r_i (for a row of equal touching grains: exactly the grains'
    tops, for a rough layer: its exposed grains' tops, weighted by the length they bound)."""
    x = np.asarray(x, float)
    r = np.asarray(radius, float)
    if x.size == 0:
        return math.nan
    n = max(16, int(samples_per_d * L))
    xs = (np.arange(n) + 0.5) * (L / n)
    dx = xs[:, None] - x[None, :, 0]
    dx -= L * np.round(dx / L)
    cover = r[None, :] ** 2 - dx**2
    h = np.where(cover >= 0.0, side * x[None, :, 1] + np.sqrt(np.maximum(cover, 0.0)), -np.inf)
    owner = np.argmax(h, axis=1)
    ok = np.isfinite(h[np.arange(n), owner])
    tops = x[owner, 1] + side * r[owner]
    return float(np.mean(tops[ok])) if ok.any() else math.nan


def bulk_packing_fraction(p: Packing, clearance: float = 3.0) -> float:
    """Area fraction of the free grains in the strip from 3 d above the bottom wall's surface
    to 3 d below the top wall's (exact disk-strip intersection areas)."""
    s_lo, s_hi = p.surfaces
    lo = s_lo + clearance
    hi = s_hi - clearance
    if hi <= lo:
        lo, hi = s_lo, s_hi
    free = p.kind == 0
    y = p.x[free, 1]
    r = p.radius[free]
    area = _cap_below(hi - y, r) - _cap_below(lo - y, r)
    return float(area.sum() / (p.L * (hi - lo)))


def _cap_below(h, r):
    """Area of a disk of radius r (centre at 0) below the line at height h."""
    h = np.clip(h, -r, r)
    return r * r * (np.arccos(-h / r)) + h * np.sqrt(np.maximum(r * r - h * h, 0.0))


def planar_packing(n_grains: int, seed: int = 0, *, cache: bool = True, progress=None,
                   **params) -> Packing:
    """The prepared packing for these parameters (see :class:`PackingParams`), from the cache
    when there is one.  ``progress``: a callable taking a message string (or None)."""
    p = PackingParams(n_grains=int(n_grains), seed=int(seed), **params)

    def load(path):
        pk = Packing.load(path)
        return pk if pk.params == p else None

    return cached_packing(planar_cache_path(p), load,
                          lambda: prepare_planar_packing(p, progress=progress), cache=cache,
                          progress=progress)


def planar_cache_path(p: PackingParams) -> Path:
    """Where the planar packing of parameters ``p`` is cached."""
    return cache_dir() / "packings" / f"planar-N{p.n_grains}-s{p.seed}-{p.key()}.npz"


def _box(p: PackingParams, radius: np.ndarray):
    area = float(np.sum(np.pi * radius**2))
    if p.length is not None:
        L = int(p.length)
        return L, area / (p.phi_guess * L)
    L = max(6, int(round(math.sqrt(p.aspect * area / p.phi_guess))))
    return L, area / (p.phi_guess * L)


def layer_grains(p: PackingParams, L: int) -> int:
    """Grains frozen into each wall by the ``"layer"`` construction: those a band of
    ``wall_layer`` d along the length L holds at the packing's density (phi_guess)."""
    if p.wall != "layer":
        return 0
    mean_area = 0.25 * math.pi * (1.0 + p.polydispersity**2 / 3.0)   # <pi d^2 / 4>
    return int(round(p.phi_guess * p.wall_layer * L / mean_area))


def _lattice(p: PackingParams, rng, n_grains: int | None = None):
    n_grains = p.n_grains if n_grains is None else int(n_grains)
    d = rng.uniform(1.0 - p.polydispersity, 1.0 + p.polydispersity, n_grains)
    radius = 0.5 * d
    L, H_est = _box(p, radius)
    a = (1.0 + p.polydispersity) * 1.02
    nx = max(1, int(math.floor(L / a)))
    ax = L / nx
    ay = ax * math.sqrt(3.0) / 2.0
    k = np.arange(n_grains)
    row, col = k // nx, k % nx
    y0 = 0.5 * (1.0 + p.polydispersity) + 0.5 * a + 0.02   # above the largest wall grain
    x = np.stack([(col + 0.5 * (row % 2) + 0.25) * ax, y0 + row * ay], axis=1)
    x[:, 0] %= L
    radius = radius[rng.permutation(n_grains)]
    return x, radius, L, H_est


def _wall_radii(p: PackingParams, L: int) -> tuple[np.ndarray, np.ndarray]:
    """Radii of the bottom and top wall rows: L touching grains each along the periodic length.

    A row of equal unit disks is nearly smooth (bumps of 0.13 d): flowing grains slip along it
    (measured: the layer next to the wall moved at ~0.6 of the centre speed in a chute at
    mu_wall = 0.35, which then never arrested).  The paper's walls, after da Cruz et al., are
    touching glued grains of the flowing grains' polydispersity, so the rows draw their
    diameters from the same distribution (rescaled so that L of them fill the length L), from
    a stream of their own so the free grains do not change with this choice.
    """
    if not p.wall_polydisperse or p.polydispersity == 0:
        return np.full(L, 0.5), np.full(L, 0.5)
    rng = np.random.default_rng([p.seed, 7])
    rows = []
    for _ in range(2):
        d = rng.uniform(1.0 - p.polydispersity, 1.0 + p.polydispersity, L)
        rows.append(0.5 * d * (L / d.sum()))
    return rows[0], rows[1]


def _row_x(r: np.ndarray) -> np.ndarray:
    """Centres of touching disks of radii r laid along x from 0."""
    return np.cumsum(2.0 * r) - r


def _wall_rows(L: int, y_top: float, r_bottom=None, r_top=None):
    r_bottom = np.full(L, 0.5) if r_bottom is None else r_bottom
    r_top = np.full(L, 0.5) if r_top is None else r_top
    bottom = np.stack([_row_x(r_bottom), np.zeros(L)], axis=1)
    top = np.stack([_row_x(r_top), np.full(L, y_top)], axis=1)
    return bottom, top


def _touching_height(x, radius, L, r_top=None):
    """Lowest height of the top wall's centre line at which no wall grain overlaps a grain."""
    r_top = np.full(L, 0.5) if r_top is None else r_top
    xs = _row_x(r_top)
    top = x[:, 1] + radius > (x[:, 1] + radius).max() - 2.0
    x, radius = x[top], radius[top]
    dx = x[None, :, 0] - xs[:, None]
    dx -= L * np.round(dx / L)
    reach = radius[None, :] + r_top[:, None]
    ok = np.abs(dx) < reach
    h = np.where(ok, x[None, :, 1] + np.sqrt(np.maximum(reach**2 - dx**2, 0.0)), -np.inf)
    return float(h.max())


def freeze_layers(x, radius, kind, v, omega, n_layer: int):
    """The ``"layer"`` wall construction on a prepared packing (free grains first, then the
    bottom row (kind 1), then the top row (kind 2)): the ``n_layer`` free grains with the
    lowest centres join the bottom wall, the ``n_layer`` highest the top wall.  Returns the
    arrays in the engine's order (free grains, bottom wall, top wall), wall grains at rest.

    Cutting by count keeps the number of flowing grains exact.  The packing is static when
    this is done, so freezing changes no force: each flowing grain still touches the grains
    it touched, only some of them no longer move."""
    free = np.flatnonzero(kind == 0)
    order = free[np.argsort(x[free, 1], kind="stable")]
    low, high = order[:n_layer], order[len(order) - n_layer:]
    keep = np.setdiff1d(free, np.concatenate([low, high]))      # original order kept
    idx = np.concatenate([keep, np.flatnonzero(kind == 1), np.sort(low),
                          np.flatnonzero(kind == 2), np.sort(high)])
    new_kind = np.concatenate([np.zeros(keep.size, np.int32),
                               np.ones(int(np.sum(kind == 1)) + n_layer, np.int32),
                               np.full(int(np.sum(kind == 2)) + n_layer, 2, np.int32)])
    v_out = np.array(v[idx], dtype=float)
    om_out = np.array(omega[idx], dtype=float)
    v_out[new_kind > 0] = 0.0
    om_out[new_kind > 0] = 0.0
    return (np.ascontiguousarray(x[idx]), np.asarray(radius)[idx], new_kind, v_out, om_out)


def prepare_planar_packing(p: PackingParams, progress=None) -> Packing:
    """Run the preparation (no cache).  Deterministic for given parameters."""

    say = progress or (lambda msg: None)
    t_start = time.perf_counter()
    rng = np.random.default_rng(p.seed)
    n_layer = layer_grains(p, int(p.length)) if p.wall == "layer" else 0
    N = p.n_grains + 2 * n_layer          # the layers' grains are prepared as free grains
    x, radius, L, H_est = _lattice(p, rng, N)
    y_start = x[:, 1].max() + radius.max() + 1.0
    rb, rt = _wall_radii(p, L)
    bottom, top = _wall_rows(L, y_start, rb, rt)
    X = np.concatenate([x, bottom, top])
    R = np.concatenate([radius, rb, rt])
    K = np.concatenate([np.zeros(N, np.int32), np.ones(L, np.int32), np.full(L, 2, np.int32)])
    eng = _preparation_engine(p, X.shape[0], L, y_start, float(R.max()))
    dt = eng.dt_value
    v0 = np.zeros_like(X)
    G = p.sediment_pressure * p.p_wall / (p.phi_guess * H_est)
    v0[:N] = rng.normal(0.0, 0.1 * math.sqrt(G * H_est), (N, 2))
    eng.set_state(X, R, K, v=v0)
    eng.set_gravity((0.0, -G))
    eng.set_servo("top", 0.0, float(L), 1e300)  # parked: no force on it, it does not move
    steps = preparation_steps(dt, p.max_time)
    t_sed, ke = _sediment(eng, p, N, steps, say)
    say(f"packing N={N}: sedimented in {t_sed:.1f} time units (KE/grain {ke:.2g})")

    # 3. top wall on the pile, gravity off, servo to P_wall
    st = eng.state()
    xf = st["x"][:N]
    y_top = _touching_height(xf, radius, L, rt)
    bottom, top = _wall_rows(L, y_top, rb, rt)
    X = np.concatenate([xf, bottom, top])
    V = np.concatenate([st["v"][:N], np.zeros((2 * L, 2))])
    OM = np.concatenate([st["om"][:N], np.zeros(2 * L)])
    eng.set_state(X, R, K, v=V, omega=OM)
    gp_paper = units.g_p(p.kn, factor=p.g_p_factor)
    gp_fast = light_servo_damping(gp_paper, dt, p.kn, L)
    done_relax, wall_p, ke = _relax(eng, p, N, L, G, steps, (gp_fast, gp_paper), say)
    st = eng.state()
    xw, vw, omw = st["x"], st["v"], st["om"]
    y_top_now = float(np.mean(xw[K == 2, 1]))
    if n_layer:
        xw, R, K, vw, omw = freeze_layers(xw, R, K, vw, omw, n_layer)
    pk = Packing(x=np.ascontiguousarray(xw), radius=R, kind=K, v=vw, omega=omw,
                 L=float(L), y_top=y_top_now, params=p)
    pk.info = {"sediment_time": t_sed, "relax_time": done_relax * dt,
               "gravity_sediment": G, "g_p_fast": gp_fast, "g_p": gp_paper,
               "wall_pressure": wall_p, "ke_per_grain": ke, "phi_bulk": pk.phi,
               "wall": p.wall, "wall_layer_grains": int(n_layer),
               "seconds": time.perf_counter() - t_start, "steps": int(eng.step),
               "python": sys.version.split()[0]}
    say(f"packing N={N}: relaxed in {done_relax * dt:.1f} time units, phi = {pk.phi:.4f}, "
        f"wall pressure {wall_p:.4f}, {pk.info['seconds']:.1f} s")
    return pk


def _preparation_engine(p: PackingParams, n_total: int, L: int, y_start: float,
                        r_max: float):
    """A new engine of the preparation: the channel with gravity and the top wall on a servo,
    its height from below the floor to above the lattice."""
    mat = Material(kn=p.kn, kt_over_kn=p.kt_over_kn, e=p.e, mu_surf=p.mu_prep)
    eff = Effects(friction=True, gravity=True, periodic=(True, False),
                  walls=(Wall("bottom", mode=WallMode.FIXED),
                         Wall("top", mode=WallMode.TRANSLATE, servo="translate",
                              servo_dir=(0.0, 1.0))))
    return new_engine(eff, mat, n_total, dt=mat.dt(p.dt_over_tauc),
                      bounds=((0.0, float(L)), (-1.0, y_start + 2.0)), precision="float64",
                      arch="cpu", threads=preparation_threads(),
                      max_radius=max(0.5, r_max))   # (wall rows are rescaled: larger)


def _sediment(eng, p: PackingParams, N: int, steps, say) -> tuple[float, float]:
    """2. Sedimentation under gravity until the mean kinetic energy per grain is below
    ``p.ke_sediment``: (its duration, that energy)."""
    dt = eng.dt_value
    steps_per_unit, chunk, max_steps = steps
    done = 0
    while True:
        eng.run(chunk)
        done += chunk
        ke = float(eng.kinetic_energy().mean())
        if os.environ.get("GRANFLOW_PACKING_DEBUG"):
            say(f"  sediment t={done * dt:.1f} KE/grain={ke:.3g} rebuilds={eng.n_rebuilds}")
        if ke < p.ke_sediment and done >= 10 * steps_per_unit:
            return done * dt, ke
        if done >= max_steps:
            raise RuntimeError(f"packing N={N}: sedimentation did not settle in {p.max_time} "
                               f"time units (mean KE per grain {ke:.3g})")


def _relax(eng, p: PackingParams, N: int, L: int, G: float, steps, g_p: tuple, say):
    """3. The pile under the servo wall at P_wall in three stages: "ramp", gravity switched
    off linearly while the light servo (``g_p[0]``) pushes to P_wall (a sudden switch
    releases the pile's elastic energy and throws it off the floor); "fast": no gravity,
    light servo, until nearly static at P_wall; "paper": the paper's g_p (``g_p[1]``), until
    static at P_wall within p_tol.  Returns (steps done, wall pressure, KE per grain)."""
    dt = eng.dt_value
    steps_per_unit, chunk, max_steps = steps
    gp_fast, gp_paper = g_p
    debug = bool(os.environ.get("GRANFLOW_PACKING_DEBUG"))
    done_relax = 0
    n_ramp = int(round(p.ramp_time * steps_per_unit))
    sub = max(1, n_ramp // 40)
    stages = (("ramp", gp_fast, n_ramp, n_ramp, None),
              ("fast", gp_fast, 3 * chunk, max_steps, 10.0 * p.ke_relax),
              ("paper", gp_paper, 3 * chunk, max_steps, p.ke_relax))
    for stage, gp, n_min, n_max, ke_stop in stages:
        eng.set_servo("top", p.p_wall, float(L), gp)
        done = 0
        while True:
            if stage == "ramp":
                eng.set_gravity((0.0, -G * max(0.0, 1.0 - done / n_ramp)))
                n = min(sub, n_ramp - done)
            else:
                eng.set_gravity((0.0, 0.0))
                n = chunk
            eng.wall_sums(reset=True)
            eng.run(n)
            done += n
            sums = eng.wall_sums(reset=True)
            wall_p = float(wall_sum(sums, "normal", "top")) / sums["steps"] / L
            ke = float(eng.kinetic_energy().mean())
            if debug:
                say(f"  {stage} t={done * dt:.1f} KE/grain={ke:.3g} P={wall_p:.4f} "
                    f"rebuilds={eng.n_rebuilds}")
            if done >= n_min and ke_stop is not None and ke < ke_stop \
                    and abs(wall_p / p.p_wall - 1.0) < p.p_tol:
                break
            if done >= n_max:
                if ke_stop is None:
                    break
                raise RuntimeError(f"packing N={N}: relaxation under the servo did not settle "
                                   f"in {p.max_time} time units (KE/grain {ke:.3g}, wall "
                                   f"pressure {wall_p:.4g})")
        done_relax += done
    return done_relax, wall_p, ke
