"""The three channel scenes: a periodic strip between two rough walls (sections 2.2, 4.1, 4.3).

Planar shear, planar shear with gravity and the vertical chute are the same cell -- free
grains in a strip periodic along x between a bottom wall of glued grains (fixed) and a top
wall (pressure-controlled to P_wall by the servo of section 2.2) -- and differ only in the
drive:

=================  ======================  ===========================  ====================
config             size (spec)             drive                        gravity
=================  ======================  ===========================  ====================
planar_shear       H/d (L/d from spec)     top wall at v_wall along x   none
planar_gravity     ell/d (H/d from spec)   top wall at v_wall along x   (0, -G), towards the
                                                                        fixed bottom wall
chute              W/d (L/d from spec)     gravity along x (periodic)   (-G, 0)
=================  ======================  ===========================  ====================

Coordinates: x along the walls (periodic), y across (the paper's z for the planar cells, its x
for the chute, there measured from the centreline).  Each scene declares only its effects: no
gravity field is compiled into planar shear, the chute's top wall has zero tangential speed.

Grain counts follow the paper's density, 3806 flowing grains in the 60 d x 60 d cell:
n = round(3806 / 3600 L H), i.e. 634, 1269, 1903, 2538, 3806 for the chutes W/d = 10..60
(paper: 633, 1270, 1900, 2539, 3806).  The packing (sedimented, then compressed by the servo
to P_wall: :mod:`granflow.scenes.packing`) is cached, so a sweep builds it once per size.

The sweep values become drives as the paper defines them:
* planar shear:  v_wall = v_tilde H sqrt(P_wall / m)       (v_tilde = nominal I, spec note)
* with gravity:  v_wall = v_tilde ell sqrt(P_wall / m),     G = P_wall / (phi rho_s ell),
  phi the packing's measured bulk fraction (paper-notes: phi is an output);
* chute:         G = 2 L P_wall mu_wall / M with M the free grains' total mass, i.e. the
  weight that the two walls carry in steady state is exactly 2 mu_wall P_wall L (eq. (17):
  mu_wall = phi rho_s G W / (2 P_wall) with phi W = M / (rho_s L)).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from granflow import units
from granflow.scenes.packing import Packing, planar_packing
from granflow.scenes.prepared import SceneGrains

#: flowing grains per unit area of the paper's 60 d x 60 d planar cell (section 2.2)
PAPER_DENSITY = 3806.0 / 3600.0

CHANNEL_CONFIGS = ("planar_shear", "planar_gravity", "chute")

#: peak speed (in sqrt(P_wall / rho_s)) of the chute's initial flowing profile
CHUTE_START_SPEED = 1.0


def channel_grains(L: float, H: float) -> int:
    """Number of flowing grains of an L x H channel at the paper's density."""
    return int(round(PAPER_DENSITY * L * H))


@dataclass
class ChannelScene(SceneGrains):
    """One size of a channel configuration: its packing, material and drive conversions."""

    config: str
    size: float                       # H/d, ell/d or W/d (the spec's geometry.sizes entry)
    packing: Packing
    material: object                  # granflow.dem.Material of the runs
    dt: float
    p_wall: float = 1.0
    g_p: float = 0.0                  # servo damping (absolute); 0 -> 100 sqrt(m k_n)
    engine_kw: dict = field(default_factory=dict)

    def __post_init__(self):
        if self.config not in CHANNEL_CONFIGS:
            raise ValueError(f"not a channel configuration: {self.config!r}")
        if not self.g_p:
            self.g_p = units.g_p(self.material.kn)

    # ------------------------------------------------------------------ geometry
    @property
    def L(self) -> float:
        return float(self.packing.L)

    @property
    def H(self) -> float:
        """Gap between the two rows' centre lines of the prepared packing."""
        return float(self.packing.H)

    @property
    def surfaces(self) -> tuple[float, float]:
        """Heights of the bottom and top walls' surfaces in the prepared packing
        (:attr:`granflow.scenes.packing.Packing.surfaces`)."""
        return self.packing.surfaces

    @property
    def flow_gap(self) -> float:
        """Distance between the two wall surfaces: the flowing layer's H or W."""
        return self.packing.flow_gap

    def top_surface(self, gap: float) -> float:
        """Height of the top wall's surface when its row's centre line is at ``gap``."""
        return float(gap - self.packing.top_depth)

    @property
    def gravity(self) -> bool:
        return self.config in ("planar_gravity", "chute")

    def effects(self, load: bool = False):
        """The scene's effects; ``load``: the top wall stress-controlled along x instead of
        moving at a prescribed speed (granflow.runner.ramp)."""
        from granflow.dem.effects import with_load_drive

        eff = self.packing.effects(friction=self.material.mu_surf > 0, gravity=self.gravity)
        if load:
            if self.config == "chute":
                raise ValueError("the chute is gravity-driven: no wall to load")
            eff = with_load_drive(eff, 1, (1.0, 0.0))
        return eff

    # ------------------------------------------------------------------ drive
    def drive(self, value: float) -> dict:
        """Wall speed and gravity vector for a sweep value (v_tilde, or the chute's mu_wall)."""
        rate = math.sqrt(self.p_wall / units.GRAIN_MASS)
        if self.config == "planar_shear":
            return {"v_wall": value * self.size * rate, "gravity": (0.0, 0.0)}
        if self.config == "planar_gravity":
            # phi of the packing G was chosen for (before it settled under that G)
            G = self.p_wall / (self.packing.info.get("phi_unloaded", self.phi) * self.size)
            return {"v_wall": value * self.size * rate, "gravity": (0.0, -G)}
        G = 2.0 * self.L * self.p_wall * value / self.free_mass
        return {"v_wall": 0.0, "gravity": (-G, 0.0)}

    def v_tilde(self, v_wall: float) -> float:
        """The paper's dimensionless wall speed for this configuration."""
        return v_wall / self.size * math.sqrt(units.GRAIN_MASS / self.p_wall)

    def wall_speed(self, value: float) -> float:
        return self.drive(value)["v_wall"]

    # ------------------------------------------------------------------ engine
    def engine(self, value: float, *, linear_profile: bool = True, load: dict | None = None):
        """A (pooled) engine with the packing loaded and the drive for ``value`` applied.

        ``load = {"mu": mu_applied, "inertia_factor": f}``: the top wall is stress-controlled
        (:meth:`set_load`) and ``value`` only sets its starting speed (and the gravity)."""
        from granflow.dem import Engine

        pk = self.packing
        drv = self.drive(value)
        kw = dict(self.engine_kw)
        kw.setdefault("max_radius", max(0.5, float(pk.radius.max())))
        margin = max(4.0, 0.25 * pk.H)
        eng = Engine.acquire(self.effects(load is not None), self.material, pk.n_total, dt=self.dt,
                             bounds=pk.bounds(margin), **kw)
        v = np.array(pk.v, dtype=float)
        free = pk.kind == 0
        vw = drv["v_wall"]
        lo, hi = pk.surfaces
        if linear_profile and vw and self.config == "planar_shear":
            v[free, 0] += vw * np.clip((pk.x[free, 1] - lo) / (hi - lo), 0.0, 1.0)
        if linear_profile and self.config == "chute":
            # start flowing (section 4.3 starts each chute from a flowing state): a parabolic
            # profile along gravity, peak CHUTE_START_SPEED sqrt(P/rho_s), which dilates the
            # packing so that it flows on above the threshold or arrests below it
            s = np.clip((pk.x[free, 1] - lo) / (hi - lo), 0.0, 1.0)
            v[free, 0] -= CHUTE_START_SPEED * math.sqrt(self.p_wall) * 4.0 * s * (1.0 - s)
        v[~free] = 0.0
        om = np.where(free, pk.omega, 0.0)
        eng.set_state(pk.x, pk.radius, pk.kind, v=v, omega=om)
        eng.set_servo(1, self.p_wall, self.L, self.g_p)
        eng.set_wall_velocity(1, (vw, 0.0))
        if self.gravity:
            eng.set_gravity(drv["gravity"])
        if load is not None:
            self.set_load(eng, load["mu"], load.get("inertia_factor", 1.0))
        return eng

    # ------------------------------------------------------------------ stress control
    def set_load(self, eng, mu_applied: float, inertia_factor: float = 1.0) -> None:
        """Applied shear force mu_applied P_wall L along +x on the top wall, whose mass is
        ``inertia_factor`` times that of its glued grains."""
        r = self.packing.radius[self.packing.kind == 2]
        eng.set_wall_load(1, float(mu_applied) * self.p_wall * self.L,
                          float(inertia_factor) * float(np.sum(np.pi * r * r)))

    def wall_travel(self, eng) -> float:
        """Distance the top wall has moved along the drive (x) since the engine's state was set."""
        return float(eng.w_disp.to_numpy()[1, 0])

    def set_value(self, eng, value: float) -> None:
        """Change the drive of a running engine (a warm start or the chute's lowering of G)."""
        drv = self.drive(value)
        eng.set_wall_velocity(1, (drv["v_wall"], 0.0))
        if self.gravity:
            eng.set_gravity(drv["gravity"])

    def set_servo_damping(self, eng, g_p: float) -> None:
        """Servo damping of the top wall (the runner lightens it during start-up)."""
        eng.set_servo(1, self.p_wall, self.L, g_p)

    # ------------------------------------------------------------------ measurement
    def lines(self, spacing: float = 0.5) -> tuple[float, float, int]:
        """(z0, dz, n): measurement lines across the gap, from the bottom wall's surface to
        the top wall's surface of the prepared packing."""
        lo, hi = self.surfaces
        n = max(1, int(math.floor((hi - lo) / spacing)))
        dz = (hi - lo) / n
        return lo + 0.5 * dz, dz, n

    def gap(self, eng) -> float:
        """Current height of the top wall's grain centre line (its servo moves it)."""
        return float(self.packing.y_top + eng.w_disp.to_numpy()[1, 1])

    def slip(self, prof: dict, out: dict, layer: float = 1.0) -> dict:
        """How much the flowing grains next to each wall slide along it (section 2.2: "very
        little wall slip").  The first layer is the measurement lines within ``layer`` d of
        a wall's surface; its mean velocity along x is compared with the moving wall's
        speed (planar cells: ``v_first_top_over_v_wall``; 1 = no slip) and, at the fixed
        wall, ``v_first_bottom_over_v_wall`` (0 = no slip).  The chute's walls are both
        fixed: each first layer's speed over the speed at the centreline
        (``v_first_over_v_centre``; 0 = no slip).  ``slip`` is the moving wall's 1 -
        v_first / v_wall (the chute: the mean over both walls of v_first / v_centre).  A
        layer next to a wall moves slower than the wall even without slip where the shear
        is steep (planar shear with gravity localises it at the moving wall), so compare
        with the NGF solution's first layer at the same speed (no slip by construction,
        :mod:`granflow.runner.ngf_cell`), or with ``v_surface_top_over_v_wall``, the
        profile extrapolated to the wall's surface."""
        z = np.asarray(prof["coord"], float)
        vx = np.asarray(prof["v_x"], float)
        lo = self.surfaces[0]
        hi = self.top_surface(out["gap"])

        def mean_in(a, b):
            m = (z >= a) & (z <= b) & np.isfinite(vx)
            return float(np.mean(vx[m])) if m.any() else math.nan

        v_bot = mean_in(lo, lo + layer)
        v_top = mean_in(hi - layer, hi)
        res = {"wall_surfaces": [float(lo), float(hi)], "flow_gap": float(hi - lo),
               "wall_fraction": float(self.packing.wall_fraction()),
               "wall": str(getattr(self.packing.params, "wall", "row")),
               "first_layer_d": layer}
        if self.config == "chute":
            mid = 0.5 * (lo + hi)
            v_c = mean_in(mid - layer, mid + layer)
            res["v_first_over_v_centre"] = [v_bot / v_c, v_top / v_c] if v_c else [math.nan] * 2
            res["slip"] = float(np.mean(res["v_first_over_v_centre"]))
            return res
        vw = float(out["v_wall"])
        res["v_first_top_over_v_wall"] = v_top / vw if vw else math.nan
        res["v_first_bottom_over_v_wall"] = v_bot / vw if vw else math.nan
        # the profile's speed at the moving wall's surface: a straight line through the
        # lines within 2 layers of it, evaluated there (1 = no slip)
        m = (z >= hi - 2.0 * layer) & (z <= hi) & np.isfinite(vx)
        at_wall = float(np.polyval(np.polyfit(z[m], vx[m], 1), hi)) if m.sum() >= 3 else math.nan
        res["v_surface_top_over_v_wall"] = at_wall / vw if vw else math.nan
        res["slip"] = 1.0 - res["v_first_top_over_v_wall"]
        return res

    def wall_observables(self, sums: dict) -> dict:
        """Mean wall tractions over an interval from :meth:`Engine.wall_sums` output.

        ``tau_wall``: shear traction the grains exert on the walls (planar: the top wall's
        |F_x| / L; chute: the mean of both walls' |F_x| / L); ``P_meas``: the top wall's normal
        traction F_y / L (the servo keeps it at P_wall on average); ``mu_wall`` = tau_wall /
        P_meas (paper-notes: report the measured P).
        """
        n = max(1, int(sums["steps"]))
        F = np.asarray(sums["force"], dtype=float) / n
        if self.config == "chute":
            tau = 0.5 * (abs(F[0, 0]) + abs(F[1, 0])) / self.L
        else:
            tau = abs(F[1, 0]) / self.L
        P = F[1, 1] / self.L
        return {"tau_wall": float(tau), "P_meas": float(P),
                "mu_wall": float(tau / P) if P > 0 else math.nan,
                "P_bottom": float(-F[0, 1] / self.L)}


def settle_under_gravity(pk: Packing, G: float, material, *, dt_over_tauc: float = 0.1,
                         p_wall: float = 1.0, g_p_factor: float = 100.0, cache: bool = True,
                         ke_stop: float = 1e-6, p_tol: float = 0.02, max_time: float = 600.0,
                         progress=None) -> Packing:
    """The packing re-equilibrated under gravity (0, -G) with the top wall at P_wall.

    A packing prepared without gravity compacts when gravity is switched on, and the paper's
    servo (g_p = 100 sqrt(m k_n)) follows at only P_wall L / g_p ~ 1e-3 d per time unit, so a
    planar-with-gravity run would start with a top wall that has lost contact.  As in the
    packing preparation, a lighter servo first (above the explicit stability bound 2 dt k_n L),
    then the paper's, until static at P_wall within ``p_tol``.  Cached next to the packing
    (:func:`gravity_cache_path`), prepared by one process at a time.
    """
    from granflow.scenes.packing import cached_packing

    kw = dict(dt_over_tauc=dt_over_tauc, p_wall=p_wall, g_p_factor=g_p_factor,
              ke_stop=ke_stop, p_tol=p_tol)
    return cached_packing(gravity_cache_path(pk, G, material, **kw), Packing.load,
                          lambda: _settle_under_gravity(pk, G, material, max_time=max_time,
                                                        progress=progress, **kw),
                          cache=cache, progress=progress)


#: the code that settles a packing under gravity (in the cache key, beside the packing's key)
GRAVITY_SOURCES = ("scenes/channel.py::settle_under_gravity",
                   "scenes/channel.py::_settle_under_gravity")


def gravity_cache_path(pk: Packing, G: float, material, *, dt_over_tauc: float = 0.1,
                       p_wall: float = 1.0, g_p_factor: float = 100.0, ke_stop: float = 1e-6,
                       p_tol: float = 0.02):
    """Where :func:`settle_under_gravity` caches its packing: keyed by the packing's key (which
    hashes the packing's and the engine's sources), the arguments, and the source of the
    settling (:data:`GRAVITY_SOURCES`)."""
    import hashlib
    import json as _json

    from granflow.scenes.packing import cache_dir, source_hash

    key = hashlib.sha256(_json.dumps([pk.params.key(), float(G), dt_over_tauc, p_wall,
                                      g_p_factor, ke_stop, p_tol, material.kn, material.e,
                                      material.mu_surf, material.kt_over_kn,
                                      source_hash(*GRAVITY_SOURCES)],
                                     sort_keys=True).encode()).hexdigest()[:16]
    return cache_dir() / "packings" / f"gravity-N{pk.n_free}-{key}.npz"


def _settle_under_gravity(pk: Packing, G: float, material, *, dt_over_tauc: float,
                          p_wall: float, g_p_factor: float, ke_stop: float, p_tol: float,
                          max_time: float, progress=None) -> Packing:
    """The settling of :func:`settle_under_gravity` (no cache)."""
    from granflow.dem import Engine

    say = progress or (lambda msg: None)
    dt = dt_over_tauc * material.tau_c()
    eff = pk.effects(friction=material.mu_surf > 0, gravity=True)
    eng = Engine.acquire(eff, material, pk.n_total, dt=dt, bounds=pk.bounds(),
                         max_radius=max(0.5, float(pk.radius.max())))
    v = np.where((pk.kind == 0)[:, None], pk.v, 0.0)
    eng.set_state(pk.x, pk.radius, pk.kind, v=v, omega=np.where(pk.kind == 0, pk.omega, 0.0))
    eng.set_wall_velocity(1, (0.0, 0.0))
    eng.set_gravity((0.0, -float(G)))
    gp_paper = units.g_p(material.kn, factor=g_p_factor)
    gp_fast = min(gp_paper, max(gp_paper / 8.0, 2.0 * dt * material.kn * pk.L))
    chunk = max(1, int(round(2.0 / dt)))
    t = 0.0
    for gp, stop in ((gp_fast, 10.0 * ke_stop), (gp_paper, ke_stop)):
        eng.set_servo(1, p_wall, pk.L, gp)
        n = 0
        while True:
            eng.wall_sums(reset=True)
            eng.run(chunk)
            n += 1
            t += chunk * dt
            sums = eng.wall_sums(reset=True)
            P = float(sums["normal"][1]) / sums["steps"] / pk.L
            ke = float(eng.kinetic_energy().mean())
            if n >= 3 and ke < stop and abs(P / p_wall - 1.0) < p_tol:
                break
            if t > max_time:
                raise RuntimeError(f"packing N={pk.n_free}: did not settle under gravity "
                                   f"G = {G:.4g} in {max_time} time units (KE/grain {ke:.3g}, "
                                   f"wall pressure {P:.4g})")
    st = eng.state()
    y_top = float(pk.y_top + st["w_disp"][1][1])
    out = Packing(x=np.ascontiguousarray(st["x"]), radius=pk.radius, kind=pk.kind, v=st["v"],
                  omega=st["om"], L=pk.L, y_top=y_top, params=pk.params,
                  info={**pk.info, "gravity_settled": float(G), "settle_time": t,
                        "wall_pressure": P, "ke_per_grain": ke})
    say(f"packing N={pk.n_free}: settled under gravity G = {G:.4g} in {t:.0f} time units, "
        f"wall pressure {P:.4f}")
    return out


def channel_scene(config: str, size: float, *, length: float = 60.0, height: float = 60.0,
                  seed: int = 0, material=None, dt_over_tauc: float = 0.01, p_wall: float = 1.0,
                  g_p_factor: float = 100.0, polydispersity: float = 0.2, progress=None,
                  cache: bool = True, engine_kw: dict | None = None, wall: str = "layer",
                  wall_layer: float = 1.5) -> ChannelScene:
    """Build (or load from the cache) the packing of one channel scene.

    ``size`` is H/d (planar shear), ell/d (planar with gravity; the gap is ``height``) or W/d
    (chute): the distance between the wall surfaces, filled with flowing grains at the
    paper's density.  ``length`` is the periodic length L/d, rounded to an integer (the walls'
    rows are touching grains).  ``wall``: the wall construction,
    :data:`granflow.scenes.packing.WALL_KINDS` (``wall_layer``: the frozen layer's thickness).
    """
    from granflow.dem import Material

    if config not in CHANNEL_CONFIGS:
        raise ValueError(f"config must be one of {', '.join(CHANNEL_CONFIGS)}, got {config!r}")
    L = int(round(length))
    gap = height if config == "planar_gravity" else size
    if gap < 4 or L < 6:
        raise ValueError(f"channel too small: gap {gap} d (>= 4), length {L} d (>= 6)")
    mat = material or Material()
    pk = planar_packing(channel_grains(L, gap), seed, cache=cache, progress=progress,
                        length=L, polydispersity=polydispersity, kn=mat.kn,
                        kt_over_kn=mat.kt_over_kn, e=mat.e, mu_surf=mat.mu_surf, p_wall=p_wall,
                        wall=wall, wall_layer=wall_layer)
    if config == "planar_gravity":
        G = p_wall / (pk.phi * float(size))
        phi0 = pk.phi
        pk = settle_under_gravity(pk, G, mat, dt_over_tauc=max(dt_over_tauc, 0.05),
                                  p_wall=p_wall, g_p_factor=g_p_factor, cache=cache,
                                  progress=progress)
        pk.info["phi_unloaded"] = phi0      # G was set from this phi (ell = P / (phi G))
    return ChannelScene(config, float(size), pk, mat, dt_over_tauc * mat.tau_c(), p_wall,
                        units.g_p(mat.kn, factor=g_p_factor), dict(engine_kw or {}))
