"""The inclined plane: a layer of thickness H on a rough base, free surface, gravity tilted by
theta (section 3; NGF threshold eq. 8).

Cell: free grains in a strip periodic along x (the slope, length L) resting on a fixed base of
touching glued grains (the bottom wall row of :mod:`granflow.scenes.packing`: diameters drawn
from the grains' polydispersity, centres on y = 0).  There is no top wall: the engine's upper
bound is far enough above the surface that no grain reaches it.  y is the height above the base
(the paper's depth z of eqs. (7)-(8) is measured down from the free surface).

Units.  Stresses are in P_wall, which for this cell is the pressure at the base: the normal
component of gravity is set from the free grains' mass M,

    G cos(theta) = P_wall L / M,   i.e.  phi rho_s G cos(theta) H = P_wall,

so the base carries exactly P_wall whatever the tilt (the sweep changes only the tangential
component G sin(theta) = G cos(theta) tan(theta)), and the paper's stiffness criterion
k_n / P = 1e4 (section 2.1, footnote ††) holds where the pressure is largest.  The gravity
vector is G cos(theta) (tan(theta), -1): the layer flows towards +x.  Times stay in
sqrt(m / P_wall) and energies in P_wall d^2, so the chute's kinetic-energy criteria
(section 4.3) keep their meaning.

Preparation: the planar packing of the channel of gap H (the same cached packing, n = round(3806
/ 3600 L H) grains) loses its top wall and settles under the normal gravity (0, -G cos(theta))
until the mean kinetic energy per grain is below ``ke_stop``; the settled layer is cached too
(keyed by the parameters and the bytes of this module, the packing's and the engine's code).

Protocol (as the chute's, section 4.3, and the h_stop measurements of Silbert et al. and
Weinhart et al.): start flowing at a larger tilt (:data:`START_TAN` for :data:`START_TIME`, from
the Bagnold profile of the local rheology (1) at that tilt), lower the tilt to the target, wait
``run.steady_time``, sample E_kin over ``run.average_time``; flowing while <E_kin> >
``run.ekin_flow`` (upper bound), arrested when the median-filtered <E_kin> < ``run.ekin_arrest``
(lower bound).

Steady uniform flow (and rest) obeys the exact balance
    sigma_xy(y) / sigma_yy(y) = tan(theta),  -sigma_yy(y) = G cos(theta) rho_s int_y^inf phi dy'
at every height, and the base traction ratio equals tan(theta): the checks of
:func:`granflow.runner.dem_point.inclined_summary`.
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import dataclass, field

import numpy as np

from granflow import units
from granflow.scenes.channel import channel_grains
from granflow.scenes.packing import (Packing, bulk_packing_fraction, cache_dir, cached_packing,
                                     planar_packing, source_hash)
from granflow.scenes.prepared import SceneGrains

#: bump when the layer preparation changes, so that cached layers are not reused
LAYER_VERSION = 1
#: the code that settles a layer: its cache key hashes this file's bytes (beside the packing's
#: key, which hashes the packing's and the engine's sources)
LAYER_SOURCES = ("scenes/inclined.py",)

#: the flowing start (prelude): tilt and duration in sqrt(m / P_wall)
START_TAN = 0.45
START_TIME = 200.0

#: the local rheology (1) used for the Bagnold start profile (section 2.2 fit)
BAGNOLD_MU_S = 0.272
BAGNOLD_B = 1.168

#: height of the engine's upper bound above the settled surface: max(this, H/2) d
SURFACE_MARGIN = 10.0


def layer_grains(L: float, H: float) -> int:
    """Free grains of a layer of nominal thickness H on a base of length L (paper's density)."""
    return channel_grains(L, H)


def surface_height(x: np.ndarray, radius: np.ndarray, L: float, width: float = 1.0) -> float:
    """Free-surface height: the mean over columns of ``width`` d of the highest grain top."""
    ncol = max(1, int(L // width))
    col = np.floor(np.mod(x[:, 0], L) / L * ncol).astype(int) % ncol
    top = np.full(ncol, -np.inf)
    np.maximum.at(top, col, x[:, 1] + radius)
    return float(np.mean(top[np.isfinite(top)]))


def layer_effects(friction: bool = True):
    """Periodic along x, gravity, one fixed wall (the base); no top wall."""
    from granflow.dem import Effects, Wall, WallMode

    return Effects(friction=friction, gravity=True, periodic=(True, False),
                   walls=(Wall("base", mode=WallMode.FIXED),))


def normal_gravity(L: float, free_mass: float, p_wall: float = 1.0) -> float:
    """G cos(theta) = P_wall L / M: the base pressure is P_wall (module docstring)."""
    return p_wall * L / free_mass


def bagnold_velocity(y, surface: float, tan_theta: float, G_n: float, phi: float,
                     mu_s: float = BAGNOLD_MU_S, b: float = BAGNOLD_B) -> np.ndarray:
    """v_x(y) of steady flow under the local rheology (1): I = (tan(theta) - mu_s) / b at every
    depth D = surface - y, P = phi G_n D, gamma_dot = I sqrt(P / m), so
    v(y) = (2/3) I sqrt(phi G_n / m) (D_base^1.5 - D^1.5), zero at the base tops y = 0.5."""
    I = max(0.0, (tan_theta - mu_s) / b)
    D = np.clip(surface - np.asarray(y, float), 0.0, None)
    D_base = max(surface - 0.5, 0.0)
    D = np.minimum(D, D_base)
    return (2.0 / 3.0) * I * math.sqrt(phi * G_n / units.GRAIN_MASS) * (D_base**1.5 - D**1.5)


@dataclass
class InclinedScene(SceneGrains):
    """One thickness of the inclined plane: its settled layer, material and tilt conversions."""

    size: float                       # nominal H/d (the spec's geometry.sizes entry)
    packing: Packing                  # free grains (kind 0), base (kind 1); y_top = surface
    material: object                  # granflow.dem.Material of the runs
    dt: float
    p_wall: float = 1.0
    engine_kw: dict = field(default_factory=dict)
    config: str = "inclined"
    g_p: float = 0.0                  # no servo (PointRun's start-up servo phase is a no-op)

    # ------------------------------------------------------------------ geometry
    @property
    def L(self) -> float:
        return float(self.packing.L)

    @property
    def surface(self) -> float:
        """Free-surface height of the settled layer (:func:`surface_height`)."""
        return float(self.packing.y_top)

    @property
    def H(self) -> float:
        """Settled thickness: from the base grains' tops (y = 0.5) to the free surface."""
        return self.surface - 0.5

    @property
    def top(self) -> float:
        """Height of the highest grain top of the settled layer."""
        free = self.packing.kind == 0
        return float(np.max(self.packing.x[free, 1] + self.packing.radius[free]))

    @property
    def G_n(self) -> float:
        return normal_gravity(self.L, self.free_mass, self.p_wall)

    def effects(self):
        return layer_effects(friction=self.material.mu_surf > 0)

    def bounds(self):
        return ((0.0, self.L), (-1.0, self.surface + max(SURFACE_MARGIN, 0.5 * self.size)))

    # ------------------------------------------------------------------ drive
    def drive(self, value: float) -> dict:
        """Gravity for a tilt tan(theta) = ``value``: G cos(theta) (tan(theta), -1)."""
        G_n = self.G_n
        return {"v_wall": 0.0, "gravity": (G_n * float(value), -G_n)}

    def tilt_angle(self, value: float) -> float:
        """theta in degrees."""
        return math.degrees(math.atan(float(value)))

    # ------------------------------------------------------------------ engine
    def engine(self, value: float, *, linear_profile: bool = True):
        """A (pooled) engine with the layer loaded and gravity tilted to tan(theta) = ``value``;
        with ``linear_profile`` the grains start on the Bagnold profile of that tilt."""
        from granflow.dem import Engine

        pk = self.packing
        kw = dict(self.engine_kw)
        kw.setdefault("max_radius", max(0.5, float(pk.radius.max())))
        eng = Engine.acquire(self.effects(), self.material, pk.n_total, dt=self.dt,
                             bounds=self.bounds(), **kw)
        free = pk.kind == 0
        v = np.where(free[:, None], pk.v, 0.0)
        if linear_profile:
            v[free, 0] += bagnold_velocity(pk.x[free, 1], self.surface, value, self.G_n,
                                           self.phi)
        eng.set_state(pk.x, pk.radius, pk.kind, v=v, omega=np.where(free, pk.omega, 0.0))
        eng.set_gravity(self.drive(value)["gravity"])
        return eng

    def set_value(self, eng, value: float) -> None:
        """Change the tilt of a running engine (the lowering after the flowing start)."""
        eng.set_gravity(self.drive(value)["gravity"])

    def set_servo_damping(self, eng, g_p: float) -> None:
        """No servo in this cell (the runner calls this for every scene)."""

    # ------------------------------------------------------------------ measurement
    def lines(self, spacing: float = 0.5) -> tuple[float, float, int]:
        """(z0, dz, n): measurement lines from the base grains' tops to the top of the highest
        grain of the settled layer (at rest every line crosses grains; a flowing layer dilates
        past it, which the weight check of the summary does not need: it integrates phi up
        from the base, where the pressure is the known P_wall)."""
        lo, hi = 0.5, self.top
        n = max(1, int(math.floor((hi - lo) / spacing)))
        dz = (hi - lo) / n
        return lo + 0.5 * dz, dz, n

    def gap(self, eng) -> float:
        """Current free-surface height (:func:`surface_height`)."""
        nf = self.n_free
        return surface_height(eng.x.to_numpy()[:nf].astype(float),
                              self.packing.radius[:nf], self.L)

    def wall_observables(self, sums: dict) -> dict:
        """Mean base tractions over an interval (from :meth:`Engine.wall_sums`).

        ``tau_wall`` = F_x / L and ``P_meas`` = -F_y / L of the grains on the base; ``mu_wall``
        = tau_wall / P_meas is tan(theta) in steady flow and at rest (the layer's weight is
        carried by the base alone).  ``P_bottom`` = ``P_meas`` (the only wall).
        """
        n = max(1, int(sums["steps"]))
        F = np.asarray(sums["force"], dtype=float) / n
        tau = F[0, 0] / self.L
        P = -F[0, 1] / self.L
        return {"tau_wall": float(tau), "P_meas": float(P),
                "mu_wall": float(tau / P) if P > 0 else math.nan, "P_bottom": float(P)}


def _layer_path(pk: Packing, G_n: float, material, dt_over_tauc: float, ke_stop: float) -> str:
    """The cache file name of a settled layer: keyed by the packing's key (which hashes the
    packing's and the engine's sources), the settling's arguments and :data:`LAYER_SOURCES`."""
    key = hashlib.sha256(json.dumps([LAYER_VERSION, pk.params.key(), float(G_n), dt_over_tauc,
                                     ke_stop, material.kn, material.e, material.mu_surf,
                                     material.kt_over_kn, source_hash(*LAYER_SOURCES)],
                                    sort_keys=True).encode()).hexdigest()
    return f"inclined-N{pk.n_free}-{key[:16]}.npz"


def settle_layer(pk: Packing, material, *, p_wall: float = 1.0, dt_over_tauc: float = 0.1,
                 ke_stop: float = 1e-7, max_time: float = 1000.0, cache: bool = True,
                 progress=None) -> Packing:
    """The channel packing ``pk`` without its top wall, settled under the normal gravity
    (0, -P_wall L / M) to a mean kinetic energy per grain below ``ke_stop`` (P_wall d^2).

    Cached next to the packings (prepared by one process at a time).  The result's ``y_top``
    is the free-surface height.
    """
    keep = pk.kind != 2
    radius = pk.radius[keep]
    M = float(np.sum(np.pi * radius[pk.kind[keep] == 0] ** 2))
    G_n = normal_gravity(pk.L, M, p_wall)
    path = cache_dir() / "packings" / _layer_path(pk, G_n, material, dt_over_tauc, ke_stop)
    return cached_packing(path, Packing.load,
                          lambda: _settle_layer(pk, material, G_n, dt_over_tauc=dt_over_tauc,
                                                ke_stop=ke_stop, max_time=max_time,
                                                progress=progress),
                          cache=cache, progress=progress)


def _settle_layer(pk: Packing, material, G_n: float, *, dt_over_tauc: float, ke_stop: float,
                  max_time: float, progress=None) -> Packing:
    """The settling of :func:`settle_layer` (no cache)."""
    from granflow.dem import Engine

    keep = pk.kind != 2
    x, radius, kind = pk.x[keep], pk.radius[keep], pk.kind[keep]
    free = kind == 0
    say = progress or (lambda msg: None)
    dt = dt_over_tauc * material.tau_c()
    top = float(x[free, 1].max() + radius.max())
    eng = Engine.acquire(layer_effects(material.mu_surf > 0), material, int(kind.size), dt=dt,
                         bounds=((0.0, float(pk.L)), (-1.0, top + SURFACE_MARGIN)),
                         max_radius=max(0.5, float(radius.max())))
    eng.set_state(x, radius, kind, v=np.where(free[:, None], pk.v[keep], 0.0),
                  omega=np.where(free, pk.omega[keep], 0.0))
    eng.set_gravity((0.0, -G_n))
    chunk = max(1, int(round(2.0 / dt)))
    t, n = 0.0, 0
    while True:
        eng.run(chunk)
        n += 1
        t += chunk * dt
        ke = float(eng.kinetic_energy().mean())
        if n >= 3 and ke < ke_stop:
            break
        if t > max_time:
            raise RuntimeError(f"layer N={pk.n_free}: did not settle under the normal gravity "
                               f"{G_n:.4g} in {max_time} time units (KE/grain {ke:.3g})")
    st = eng.state()
    xs = np.ascontiguousarray(st["x"])
    surf = surface_height(xs[free], radius[free], pk.L)
    out = Packing(x=xs, radius=radius, kind=kind, v=st["v"], omega=st["om"], L=pk.L,
                  y_top=surf, params=pk.params,
                  info={**pk.info, "layer_version": LAYER_VERSION, "gravity_normal": G_n,
                        "settle_time": t, "ke_per_grain": ke, "surface": surf})
    out.info["phi_bulk"] = bulk_packing_fraction(out)
    say(f"layer N={pk.n_free}: settled under G cos(theta) = {G_n:.4g} in {t:.0f} time units, "
        f"surface at {surf:.2f} d, phi = {out.info['phi_bulk']:.4f}")
    return out


def inclined_scene(size: float, *, length: float = 40.0, seed: int = 0, material=None,
                   dt_over_tauc: float = 0.01, p_wall: float = 1.0, polydispersity: float = 0.2,
                   progress=None, cache: bool = True,
                   engine_kw: dict | None = None) -> InclinedScene:
    """Build (or load from the cache) the settled layer of nominal thickness ``size`` = H/d on
    a base of periodic length ``length`` = L/d (rounded to an integer: touching base grains)."""
    from granflow.dem import Material

    L = int(round(length))
    if size < 4 or L < 6:
        raise ValueError(f"inclined layer too small: H = {size} d (>= 4), L = {L} d (>= 6)")
    mat = material or Material()
    pk = planar_packing(layer_grains(L, size), seed, cache=cache, progress=progress, length=L,
                        polydispersity=polydispersity, kn=mat.kn, kt_over_kn=mat.kt_over_kn,
                        e=mat.e, mu_surf=mat.mu_surf, p_wall=p_wall)
    layer = settle_layer(pk, mat, p_wall=p_wall, dt_over_tauc=max(dt_over_tauc, 0.05),
                         cache=cache, progress=progress)
    return InclinedScene(float(size), layer, mat, dt_over_tauc * mat.tau_c(), p_wall,
                         dict(engine_kw or {}))
