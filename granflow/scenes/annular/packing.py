"""The annular shear cell of section 4.2 (Fig. 3a): its packing and the preparation.

Geometry (the conventions of docs/ngf.md, "Errata and conventions"):

* The **inner wall** is a ring of touching glued grains of diameter ``wall_grain_diameter``
  (2 d, footnote to section 4.2) whose centres lie on the circle of radius R - 1 about the
  origin, so that R is the radius of their *outermost* points.  Its grain count is the
  smallest with neighbouring centres no farther apart than one diameter (a chord <= 2 d: the
  grains touch or overlap very slightly, no gap).  In a run it rotates rigidly at
  Omega = v_wall / R (grains co-rotate and spin at Omega), so its outermost points move at
  v_wall; tau_wall = |T| / (2 pi R^2) (:func:`torque_to_tau_wall`) with T the torque of the
  grains on it.
* The **outer wall** is a ring of glued grains of the same diameter whose *innermost* points
  lie at R_o (centres at R_o + 1).  Its radius follows the radial servo of section 2.2, with
  the wall giving way when the grains push harder than P_wall: dR_o/dt = (F_n / L - P_wall) L / g_p, F_n the
  outward radial force of the grains on it and L = 2 pi R_o.  Its grain count is fixed at
  preparation so that at the nominal radius R_o = ``outer_ratio`` R neighbouring centres are
  ``(1 - outer_overlap)`` diameters apart: the ring stays closed (and rough) if it dilates by
  up to ``outer_overlap`` (R_o + 1) in a run.
* The free grains (diameters uniform in 1 +- ``polydispersity``) fill the gap.  With
  ``n_grains=None`` their number is ``phi_guess`` pi (R_o^2 - R^2) over the mean grain area
  (pi/4)(1 + polydispersity^2 / 3), rounded, at the nominal R_o.  Where the packing settles
  under the servo decides the final R_o (:attr:`AnnularPacking.R_o`, ``info["R_o_over_R"]``).
  The default ``phi_guess`` = 0.825 is the measured area fraction of the prepared gap (free
  grain area over pi (R_o^2 - R^2); 0.828 at R/d = 11 and 26, 0.82 at R/d = 5-6: the grains
  nestling between the rings' bumps count), so that R_o lands on the nominal radius: R_o/R
  = 3.991 for (R/d, R_o/R) = (11, 4), 1.9955 for (26, 2), within 3 % of 2 at R/d = 5-6.

Grain counts for the paper's cells (n_grains=None, defaults), against the paper's "4640,
5715, 23 900 and 97 696 flowing grains":

    R/d   R_o/R   here     paper    paper's count x mean grain area / pi (R_o^2 - R^2)
    11    4       5911     4640     0.65
    26    2       6604     5715     0.71
    51    2       25411    23900    0.78
    101   2       99661    97696    0.81

A dense packing of these grains fills ~0.82 of the gap, so the paper's smaller cells either
had a smaller R_o than the quoted 4R / 2R or did not count all grains as "flowing" (e.g. those
next to the walls); the paper does not say which.  Here the count is tied to the nominal R_o,
so that each cell has the paper's wall-to-wall gap.

Preparation (:func:`prepare_annular_packing`, units d = rho_s = P_wall = 1, no gravity):

1. **Lattice start.** Free grains on a hexagonal lattice with spacing just above the largest
   diameter (nothing overlaps), the sites nearest to the inner wall outside it, radii
   shuffled over the sites, small random velocities; the outer ring at the smallest radius at
   which it touches no grain (15-25 % wider than its final radius: its neighbouring grains
   are then a little apart, never by a free grain's diameter -- an error if they would be).
2. **Compression** by the outer ring's radial servo to P_wall, first with a damping g_p
   lighter than the paper's (which makes the ring creep in at P L / g_p), kept above the
   explicit-update stability bound 2 dt k_n L as in the planar preparation
   (:mod:`granflow.scenes.channel.packing`; from R_o ~ 40 d on, that bound exceeds the paper's g_p,
   which is then used throughout), until the mean kinetic energy per grain is below
   ``10 ke_relax`` and the ring pressure (servo normal force / (2 pi R_o)) within ``p_tol``
   of P_wall; then with the paper's g_p = 100 sqrt(m k_n), until the kinetic energy is below
   ``ke_relax`` and the pressure within ``p_tol``.  The servo length L = 2 pi R_o follows the
   ring between chunks (2 time units).  The inner ring does not move.  Free grains out of contact
   (rattlers) are stopped after each chunk: without gravity nothing damps a caged rattler's
   spin, which would hold the mean kinetic energy above ``ke_relax`` for ever.  An error is
   raised if a stage does not settle within ``max_time``.

As in the planar preparation, friction ``mu_prep`` (0.2) is used while preparing and
:meth:`AnnularPacking.material` returns the runs' material (``mu_surf`` = 0.4); the
preparation runs serially on the CPU in float64, so it is deterministic (set
``GRANFLOW_PACKING_DEBUG=1`` to see its progress).  Prepared packings are cached as ``.npz``
under :func:`~granflow.scenes.cache.cache_dir` ``/packings``, keyed by a hash of every
parameter, :data:`ANNULUS_VERSION` and the bytes of the code that makes it
(:data:`ANNULUS_SOURCES`: this module and the engine), prepared by one process at a time
(:func:`~granflow.scenes.cache.cached_packing`).

:func:`granflow.scenes.annular.scene.annular_engine` returns a (pooled) engine with the
packing loaded, the inner ring turning at v_wall / R and the outer ring under the servo.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import sys
import time
from dataclasses import asdict, dataclass, field

import numpy as np

from granflow import units
from granflow.dem import Effects, Material, Wall, WallMode, acquire_engine, wall_sum
from granflow.scenes.cache import ENGINE_SOURCES, cache_dir, cached_packing, source_hash
from granflow.scenes.prepared import PreparedGrains
from granflow.scenes.preparation import (light_servo_damping, preparation_steps,
                                         preparation_threads)

#: bump when the preparation changes, so that cached packings are not reused
ANNULUS_VERSION = 2   # 2: prepared under the semi-implicit servo
#: the code that makes an annular packing: its cache key hashes these files' bytes
ANNULUS_SOURCES = ("scenes/annular/packing.py", "scenes/preparation.py") + ENGINE_SOURCES

#: inner wall constructions (``AnnularParams.inner_wall``): "ring", the paper's ring of
#: touching 2 d grains (section 4.2, footnote); "layer", a ring set back by ``wall_layer``
#: plus the packing's grains between it and R, frozen into the ring once the packing is
#: prepared (the planar walls' "layer" construction, docs/walls.md): the first layer of
#: grains slides less along it
INNER_WALLS = ("ring", "layer")

#: smallest inner radius R (in d) accepted: below it the inner ring has < 10 grains
MIN_R = 4.0
#: smallest gap R_o - R (in d) accepted
MIN_GAP = 3.0

#: the engine pool of the preparation (apart from the runs' pool, so that a preparation never
#: overwrites the state of an engine a caller got from annular_engine)
PREP_POOL = "annular preparation"


@dataclass(frozen=True)
class AnnularParams:
    """Everything that determines a prepared annular packing (the cache key)."""

    R: float                          # inner radius: outermost points of the inner ring
    outer_ratio: float                # nominal R_o / R (innermost points of the outer ring)
    n_grains: int | None = None       # free grains; None: from phi_guess and the nominal gap
    seed: int = 0
    polydispersity: float = 0.2
    wall_grain_diameter: float = 2.0  # footnote of section 4.2
    phi_guess: float = 0.825          # sets n_grains when None (see the module docstring)
    outer_overlap: float = 0.02       # outer ring chord = (1 - this) diameters at nominal R_o
    kn: float = 1e4                   # k_n / P_wall
    kt_over_kn: float = 0.5
    e: float = 0.1
    mu_surf: float = 0.4              # the packing's material for later runs
    mu_prep: float = 0.2              # friction while preparing
    p_wall: float = 1.0
    dt_over_tauc: float = 0.1
    ke_relax: float = 1e-6            # mean KE per grain (P d^2) ending the relaxation
    p_tol: float = 0.02               # |ring pressure / P_wall - 1| ending the relaxation
    g_p_factor: float = 100.0         # paper's g_p = 100 sqrt(m k_n)
    max_time: float = 600.0           # cap on each stage, in sqrt(m / P) (error if reached)
    inner_wall: str = "ring"          # "ring": the paper's ring; "layer": ring + frozen layer
    wall_layer: float = 1.5           # "layer": thickness (d) of the frozen layer

    def __post_init__(self):
        # floats in the key: R=26 and R=26.0 are the same cell
        object.__setattr__(self, "R", float(self.R))
        object.__setattr__(self, "outer_ratio", float(self.outer_ratio))
        dw = float(self.wall_grain_diameter)
        if not dw >= 1.0:
            raise ValueError(f"wall_grain_diameter must be >= 1 d, got {dw}")
        r_min = max(MIN_R, 2.0 * dw)
        if not (math.isfinite(self.R) and self.R >= r_min):
            raise ValueError(f"R (inner radius) must be >= {r_min:g} d, got {self.R}")
        if not (math.isfinite(self.outer_ratio) and self.outer_ratio > 1.0):
            raise ValueError(f"outer_ratio (R_o / R) must be > 1, got {self.outer_ratio}")
        if (self.outer_ratio - 1.0) * self.R < MIN_GAP:
            raise ValueError(f"outer_ratio = {self.outer_ratio} leaves a gap R_o - R = "
                             f"{(self.outer_ratio - 1.0) * self.R:.3g} d < {MIN_GAP:g} d")
        if self.n_grains is not None:
            if int(self.n_grains) != self.n_grains or self.n_grains < 10:
                raise ValueError(f"n_grains must be an integer >= 10 or None, got "
                                 f"{self.n_grains}")
            object.__setattr__(self, "n_grains", int(self.n_grains))
        if not 0.0 <= self.polydispersity < 0.5:
            raise ValueError("polydispersity must be in [0, 0.5)")
        if not 0.3 <= self.phi_guess <= 0.9:
            raise ValueError(f"phi_guess must be in [0.3, 0.9], got {self.phi_guess}")
        if not 0.0 <= self.outer_overlap < 0.5:
            raise ValueError("outer_overlap must be in [0, 0.5)")
        if self.inner_wall not in INNER_WALLS:
            raise ValueError(f"inner_wall must be one of {', '.join(INNER_WALLS)}, got "
                             f"{self.inner_wall!r}")
        if self.inner_wall == "layer" and not 0.0 < self.wall_layer < self.R - 2.0 * dw:
            raise ValueError(f"wall_layer must be in (0, R - 2 wall grain diameters), got "
                             f"{self.wall_layer}")

    @property
    def ring_R(self) -> float:
        """Radius of the inner ring's outermost points: R, or with a frozen layer R minus its
        thickness (the layer then fills the ring out to ~R)."""
        return self.R - (self.wall_layer if self.inner_wall == "layer" else 0.0)

    def layer_grains(self) -> int:
        """Free grains frozen into the inner wall: those the band from ring_R to R holds at
        phi_guess."""
        if self.inner_wall != "layer":
            return 0
        mean_area = 0.25 * math.pi * (1.0 + self.polydispersity**2 / 3.0)
        return int(round(self.phi_guess * math.pi * (self.R**2 - self.ring_R**2) / mean_area))

    @property
    def R_o_nominal(self) -> float:
        return self.outer_ratio * self.R

    def free_grain_count(self) -> int:
        """n_grains, or phi_guess pi (R_o^2 - R^2) / mean grain area at the nominal R_o."""
        if self.n_grains is not None:
            return int(self.n_grains)
        mean_area = 0.25 * math.pi * (1.0 + self.polydispersity**2 / 3.0)
        area = math.pi * (self.R_o_nominal**2 - self.R**2)
        return int(round(self.phi_guess * area / mean_area))

    def key(self) -> str:
        fields = asdict(self)
        blob = json.dumps({"version": ANNULUS_VERSION, "source": source_hash(*ANNULUS_SOURCES),
                           **fields}, sort_keys=True)
        return hashlib.sha256(blob.encode()).hexdigest()[:16]


@dataclass
class AnnularPacking(PreparedGrains):
    """A prepared annular packing, arrays in the engine's order: free grains (kind 0), the
    inner ring (kind 1), the outer ring (kind 2); centre of the cell at the origin."""

    x: np.ndarray          # (n, 2) positions
    radius: np.ndarray     # (n,)
    kind: np.ndarray       # (n,) 0 free, 1 inner ring, 2 outer ring
    v: np.ndarray          # (n, 2) velocities at the end of the relaxation (tiny)
    omega: np.ndarray      # (n,)
    R: float               # radius of the inner ring's outermost points (section 4.2)
    R_o: float             # radius of the outer ring's innermost points, after relaxation
    params: AnnularParams
    info: dict = field(default_factory=dict)

    SCALARS = ("R", "R_o")
    PARAMS = AnnularParams
    VERSION = ANNULUS_VERSION

    @property
    def wall_radius(self) -> float:
        """Radius of the wall grains (1.0 d for the paper's 2 d grains)."""
        return 0.5 * float(self.params.wall_grain_diameter)

    @property
    def phi(self) -> float:
        """Area of the free grains over pi (R_o^2 - R^2) (the gap between the rings' tips)."""
        return gap_packing_fraction(self)

    @staticmethod
    def walls():
        """Inner ring rotating about the origin; outer ring fixed in angle, radial servo."""
        return (Wall("inner", mode=WallMode.ROTATE, centre=(0.0, 0.0)),
                Wall("outer", mode=WallMode.FIXED, servo="radial", centre=(0.0, 0.0)))

    def effects(self, friction: bool = True):
        return annular_effects(friction)

    def bounds(self, margin: float | None = None):
        """Square box about the origin around the outer ring, ``margin`` (default
        max(4, 0.1 R_o)) beyond its grains so that the ring can dilate."""
        if margin is None:
            margin = max(4.0, 0.1 * self.R_o)
        h = self.R_o + 2.0 * self.wall_radius + float(margin)
        return ((-h, h), (-h, h))


# --------------------------------------------------------------------- small helpers
def annular_effects(friction: bool = True):
    """The annular cell's effects: no gravity, no periodic axis, the two rings."""
    return Effects(friction=friction, gravity=False, periodic=(False, False),
                   walls=AnnularPacking.walls())


def torque_to_tau_wall(torque, R: float):
    """Inner-wall shear stress tau_wall = |T| / (2 pi R^2) (R = radius of the
    inner ring's outermost points, T the torque of the grains on the ring)."""
    return np.abs(torque) / (2.0 * math.pi * R * R)


def outer_radius(eng, pk: AnnularPacking) -> float:
    """Current R_o of an engine of this packing (the servo's radius change)."""
    return pk.R_o + float(eng.wall_radius_change("outer"))


def ring_pressure(sums: dict, R_o: float) -> float:
    """Mean radial pressure on the outer ring, servo normal force / (2 pi R_o), from
    :meth:`~granflow.dem.Engine.wall_sums` output."""
    return float(wall_sum(sums, "normal", "outer")) / max(1, sums["steps"]) / (2.0 * math.pi * R_o)


def gap_packing_fraction(pk: AnnularPacking) -> float:
    free = pk.kind == 0
    return float(np.sum(np.pi * pk.radius[free] ** 2) / (np.pi * (pk.R_o**2 - pk.R**2)))


def _ring(rc: float, n: int, r: float) -> np.ndarray:
    a = 2.0 * np.pi * np.arange(n) / n
    return np.stack([rc * np.cos(a), rc * np.sin(a)], axis=1)


def freeze_inner_layer(x, radius, kind, v, omega, n_layer: int):
    """The ``"layer"`` inner wall: the ``n_layer`` free grains nearest to the centre join the
    inner ring (kind 1); arrays back in the engine's order (free, inner, outer), wall grains
    at rest.  The packing is static, so no force changes (as for the planar walls,
    :func:`granflow.scenes.channel.packing.freeze_layers`)."""
    free = np.flatnonzero(kind == 0)
    r = np.hypot(x[free, 0], x[free, 1])
    low = np.sort(free[np.argsort(r, kind="stable")[:n_layer]])
    keep = np.setdiff1d(free, low)
    idx = np.concatenate([keep, np.flatnonzero(kind == 1), low, np.flatnonzero(kind == 2)])
    new_kind = np.concatenate([np.zeros(keep.size, np.int32),
                               np.ones(int(np.sum(kind == 1)) + n_layer, np.int32),
                               np.full(int(np.sum(kind == 2)), 2, np.int32)])
    v_out = np.array(v[idx], dtype=float)
    om_out = np.array(omega[idx], dtype=float)
    v_out[new_kind > 0] = 0.0
    om_out[new_kind > 0] = 0.0
    return np.ascontiguousarray(x[idx]), np.asarray(radius)[idx], new_kind, v_out, om_out


def ring_surface(x, radius, samples: int = 4096) -> float:
    """Radius of an inner wall's surface: along each direction, the wall grain farthest out
    bounds the flow; the mean over directions of that grain's outermost radius |x_i| + r_i
    (for a ring of equal grains on one circle: exactly its outermost points, R)."""
    x = np.asarray(x, float)
    r = np.asarray(radius, float)
    th = 2.0 * np.pi * (np.arange(samples) + 0.5) / samples
    e = np.stack([np.cos(th), np.sin(th)], axis=1)
    along = e @ x.T                                      # (samples, grains)
    across = e[:, 0:1] * x[None, :, 1] - e[:, 1:2] * x[None, :, 0]
    cover = r[None, :] ** 2 - across**2
    reach = np.where(cover >= 0.0, along + np.sqrt(np.maximum(cover, 0.0)), -np.inf)
    owner = np.argmax(reach, axis=1)
    return float(np.mean(np.hypot(x[owner, 0], x[owner, 1]) + r[owner]))


def ring_count(rc: float, chord: float) -> int:
    """Fewest grains on a circle of radius rc whose neighbouring centres are <= chord apart."""
    return int(math.ceil(math.pi / math.asin(min(1.0, 0.5 * chord / rc)) - 1e-9))


def _lattice(p: AnnularParams, n: int, rng):
    """n sites of a hexagonal lattice (spacing just above the largest diameter) nearest to
    the inner ring among those whose grains cannot touch it; shuffled radii."""
    d = rng.uniform(1.0 - p.polydispersity, 1.0 + p.polydispersity, n)
    radius = 0.5 * d[rng.permutation(n)]
    a = (1.0 + p.polydispersity) * 1.02
    r_min = p.ring_R + 0.5 * a + 0.02
    cell = a * a * math.sqrt(3.0) / 2.0
    r_max = math.sqrt(r_min**2 + 1.2 * n * cell / math.pi) + 2.0 * a
    while True:
        m = int(math.ceil(r_max / a)) + 1
        i, j = np.meshgrid(np.arange(-m, m + 1), np.arange(-m, m + 1), indexing="ij")
        pts = np.stack([(i + 0.5 * (j % 2)).ravel() * a,
                        j.ravel() * a * math.sqrt(3.0) / 2.0], axis=1)
        r = np.hypot(pts[:, 0], pts[:, 1])
        ok = (r >= r_min) & (r <= r_max)
        if ok.sum() >= n:
            break
        r_max *= 1.2
    pts, r = pts[ok], r[ok]
    order = np.lexsort((np.arctan2(pts[:, 1], pts[:, 0]), r))[:n]  # deterministic ties
    return pts[order], radius


def _stop_rattlers(eng, n_free: int, radius: np.ndarray) -> int:
    """Stop the free grains that touch nothing (returns how many moved).

    Nothing damps the spin of a grain out of contact: in the annulus (no gravity) a caged
    rattler spinning at ~0.05 / time unit keeps the mean kinetic energy at ~1e-6 for ever.
    It carries no load, so stopping it does not disturb the packing; the continuation goes
    through ``state``/``restore``, so it stays deterministic."""
    st = eng.state()
    pairs = st["pairs"]
    x = st["x"]
    d = x[pairs[:, 1]] - x[pairs[:, 0]]
    touch = np.sum(d * d, axis=1) < (radius[pairs[:, 0]] + radius[pairs[:, 1]]) ** 2
    busy = np.zeros(radius.size, bool)
    busy[pairs[touch].ravel()] = True
    idle = np.flatnonzero(~busy[:n_free])
    moving = idle[(np.abs(st["v"][idle]).sum(axis=1) + np.abs(st["om"][idle])) > 0]
    if moving.size:
        st["v"][moving] = 0.0
        st["om"][moving] = 0.0
        eng.restore(st)
    return int(moving.size)


def _prep_engine(eff, mat, n_total, dt, bounds, threads, max_radius):
    return acquire_engine(eff, mat, n_total, dt=dt, bounds=bounds, precision="float64",
                          arch="cpu", threads=threads, max_radius=max_radius, pool=PREP_POOL)


# --------------------------------------------------------------------- preparation
def annular_packing(R: float, outer_ratio: float, seed: int = 0, *, cache: bool = True,
                    progress=None, **params) -> AnnularPacking:
    """The prepared annular packing for these parameters (see :class:`AnnularParams`), from
    the cache when there is one.  ``progress``: a callable taking a message string."""
    p = AnnularParams(R=R, outer_ratio=outer_ratio, seed=int(seed), **params)

    def load(path):
        pk = AnnularPacking.load(path)
        return pk if pk.params == p else None

    return cached_packing(annular_cache_path(p), load,
                          lambda: prepare_annular_packing(p, progress=progress), cache=cache,
                          progress=progress)


def annular_cache_path(p: AnnularParams):
    """Where the annular packing of parameters ``p`` is cached."""
    n = "auto" if p.n_grains is None else p.n_grains
    return (cache_dir() / "packings"
            / f"annular-R{p.R:g}-Ro{p.outer_ratio:g}-N{n}-s{p.seed}-{p.key()}.npz")


def _compress(eng, p: AnnularParams, N: int, Rad, rc_start: float, rw: float, g_p: tuple,
              say):
    """The outer ring (its grains' centre circle starting at radius ``rc_start``, grains of
    radius ``rw``) servo-controlled onto the grains at P_wall in two stages: "compress", the
    light servo (``g_p[0]``) until nearly static, then "paper", the paper's g_p (``g_p[1]``)
    until static within p_tol; the servo's length follows the ring, rattlers are stopped after every
    chunk.  Returns ({stage: its duration}, ring pressure, KE per grain)."""
    dt = eng.dt_value
    _, chunk, max_steps = preparation_steps(dt, p.max_time)
    debug = bool(os.environ.get("GRANFLOW_PACKING_DEBUG"))
    times = {}
    for stage, gp, ke_stop in (("compress", g_p[0], 10.0 * p.ke_relax),
                               ("paper", g_p[1], p.ke_relax)):
        done = 0
        while True:
            R_o = rc_start + float(eng.wall_radius_change("outer")) - rw
            L = 2.0 * math.pi * R_o  # the servo's length follows the ring
            eng.set_servo("outer", p.p_wall, L, gp)
            eng.wall_sums(reset=True)
            eng.run(chunk)
            done += chunk
            sums = eng.wall_sums(reset=True)
            wall_p = float(wall_sum(sums, "normal", "outer")) / sums["steps"] / L
            n_stopped = _stop_rattlers(eng, N, Rad)
            ke = float(eng.kinetic_energy().mean())
            if debug:
                say(f"  {stage} t={done * dt:.1f} R_o={R_o:.3f} KE/grain={ke:.3g} "
                    f"P={wall_p:.4f} rattlers={n_stopped} rebuilds={eng.n_rebuilds}")
            if done >= 3 * chunk and ke < ke_stop and abs(wall_p / p.p_wall - 1.0) < p.p_tol:
                break
            if done >= max_steps:
                raise RuntimeError(
                    f"annular packing R={p.R:g}, R_o/R={p.outer_ratio:g}, N={N}: stage "
                    f"{stage!r} did not settle in {p.max_time} time units (KE/grain "
                    f"{ke:.3g}, ring pressure {wall_p:.4g}, R_o = {R_o:.3f})")
        times[stage] = done * dt
    return times, wall_p, ke


def prepare_annular_packing(p: AnnularParams, progress=None) -> AnnularPacking:
    """Run the preparation (no cache).  Deterministic for given parameters."""

    say = progress or (lambda msg: None)
    t_start = time.perf_counter()
    rng = np.random.default_rng(p.seed)
    n_layer = p.layer_grains()
    N = p.free_grain_count() + n_layer    # the layer's grains are prepared as free grains
    rw = 0.5 * p.wall_grain_diameter
    x, radius = _lattice(p, N, rng)
    dmin, dmax = 1.0 - p.polydispersity, 1.0 + p.polydispersity

    # rings: inner centres on ring_R - rw, touching; outer designed for the nominal R_o
    rc_in = p.ring_R - rw
    n_in = ring_count(rc_in, 2.0 * rw)
    rc_nominal = p.R_o_nominal + rw
    n_out = ring_count(rc_nominal, 2.0 * rw * (1.0 - p.outer_overlap))
    r_far = float(np.max(np.hypot(x[:, 0], x[:, 1])))
    rc_start = r_far + 0.5 * dmax + 0.02 + rw  # touches no free grain
    chord_start = 2.0 * rc_start * math.sin(math.pi / n_out)
    if chord_start - 2.0 * rw > 0.9 * dmin:
        raise ValueError(f"n_grains = {N} is too many for outer_ratio = {p.outer_ratio}: the "
                         f"outer ring would start with gaps wider than a grain")
    X = np.concatenate([x, _ring(rc_in, n_in, rw), _ring(rc_start, n_out, rw)])
    Rad = np.concatenate([radius, np.full(n_in + n_out, rw)])
    K = np.concatenate([np.zeros(N, np.int32), np.ones(n_in, np.int32),
                        np.full(n_out, 2, np.int32)])
    V = np.zeros_like(X)
    V[:N] = rng.normal(0.0, 0.01, (N, 2))

    mat = Material(kn=p.kn, kt_over_kn=p.kt_over_kn, e=p.e, mu_surf=p.mu_prep)
    dt = mat.dt(p.dt_over_tauc)
    # the effects of the runs (so the ring geometry is that of AnnularPacking.walls())
    eff = annular_effects(friction=True)
    h = rc_start + rw + max(4.0, 0.1 * rc_start)
    eng = _prep_engine(eff, mat, X.shape[0], dt, ((-h, h), (-h, h)), preparation_threads(),
                       max(rw, 0.5 * dmax))
    eng.set_state(X, Rad, K, v=V)
    eng.set_wall_omega("inner", 0.0)

    gp_paper = units.g_p(p.kn, factor=p.g_p_factor)
    gp_fast = light_servo_damping(gp_paper, dt, p.kn, 2.0 * math.pi * p.R_o_nominal)
    times, wall_p, ke = _compress(eng, p, N, Rad, rc_start, rw, (gp_fast, gp_paper), say)

    st = eng.state()
    R_o = rc_start + float(eng.wall_radius_change("outer")) - rw
    xs, Rs, Ks, vs, oms = st["x"], Rad, K, st["v"], st["om"]
    R_wall = p.R
    if n_layer:
        xs, Rs, Ks, vs, oms = freeze_inner_layer(xs, Rad, K, vs, oms, n_layer)
        R_wall = ring_surface(xs[Ks == 1], Rs[Ks == 1])
    pk = AnnularPacking(x=np.ascontiguousarray(xs), radius=Rs, kind=Ks, v=vs,
                        omega=oms, R=R_wall, R_o=R_o, params=p)
    N -= n_layer
    pk.info = {"n_grains": N, "n_inner": n_in, "n_outer": n_out, "inner_wall": p.inner_wall,
               "inner_layer_grains": n_layer,
               "R_o": R_o, "R_o_over_R": R_o / p.R, "R_o_start": rc_start - rw,
               "inner_chord": 2.0 * rc_in * math.sin(math.pi / n_in),
               "outer_chord": 2.0 * (R_o + rw) * math.sin(math.pi / n_out),
               "phi_gap": pk.phi, "compress_time": times["compress"],
               "relax_time": times["paper"], "g_p_fast": gp_fast, "g_p": gp_paper,
               "wall_pressure": wall_p, "ke_per_grain": ke,
               "seconds": time.perf_counter() - t_start, "steps": int(eng.step),
               "python": sys.version.split()[0]}
    say(f"annular packing R={p.R:g}, R_o/R={p.outer_ratio:g}: {N} free grains, R_o = "
        f"{R_o:.3f} ({R_o / p.R:.4f} R), phi = {pk.phi:.4f}, ring pressure {wall_p:.4f}, "
        f"{pk.info['seconds']:.1f} s")
    return pk
