"""The channel cell: a periodic strip between two rough walls (sections 2.2, 4.1, 4.3).

Planar shear (:mod:`granflow.scenes.planar_shear`), planar shear with gravity
(:mod:`granflow.scenes.planar_gravity`) and the vertical chute (:mod:`granflow.scenes.chute`)
are this cell -- free grains in a strip periodic along x between a bottom wall of glued grains
(``"bottom"``, fixed) and a top wall (``"top"``, pressure-controlled to P_wall by the servo of
section 2.2) -- and differ only in the drive, which each one defines:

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
to P_wall: :mod:`granflow.scenes.channel.packing`) is cached, so a sweep builds it once per
size.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from granflow import units
from granflow.dem import Drive, Load, Servo, WallDrive, acquire_engine
from granflow.dem.effects import with_load_drive
from granflow.dem.material import Material
from granflow.scenes.base import SceneBase, wall_surfaces
from granflow.scenes.channel.packing import Packing, planar_packing
from granflow.scenes.options import scene_options

#: flowing grains per unit area of the paper's 60 d x 60 d planar cell (section 2.2)
PAPER_DENSITY = 3806.0 / 3600.0

#: the spec keys of the channel cell (beside those of its sweep mode)
CHANNEL_KEYS = frozenset({"geometry.length_over_d", "geometry.wall",
                          "geometry.wall_layer_over_d"})
#: its wall constructions (the first is the default; docs/walls.md)
CHANNEL_WALLS = ("layer", "row")


def channel_grains(L: float, H: float) -> int:
    """Number of flowing grains of an L x H channel at the paper's density."""
    return int(round(PAPER_DENSITY * L * H))


def check_gap(values, fmt) -> list:
    """The wall gap (``geometry.sizes``, or ``height_over_d`` where the configuration takes
    it) is at least 2 wall grain diameters."""
    g = values["geometry"]
    name = "geometry.height_over_d" if g.get("height_over_d") is not None else "geometry.sizes"
    gaps = [g["height_over_d"]] if name == "geometry.height_over_d" else list(g["sizes"])
    return [(name, f"{name} value {fmt(h)} leaves no room between the walls: allowed at "
             f"least 2 wall grain diameters ({fmt(2.0 * g['wall_grain_diameter'])} d)")
            for h in gaps if h < 2.0 * g["wall_grain_diameter"]]


GAP_RULE = ("planar and chute cells: the wall gap (sizes, or height_over_d for planar_gravity) "
            "is at least 2 wall grain diameters.", check_gap)


@dataclass
class ChannelScene(SceneBase):
    """One size of a channel configuration: its packing, material and drive conversions.

    A configuration of this cell sets ``name``, ``spec``, ``labels`` and its drive
    (:meth:`drive`), and, where they differ from the plain cell's, ``has_gravity`` (gravity
    compiled in), ``loadable`` (the top wall can be stress-controlled), :meth:`gap_of` (the
    wall gap its size means), :meth:`start_velocity` (the initial velocity profile) and
    :meth:`prepare` (a step of preparation beyond the packing's)."""

    size: float                       # the spec's geometry.sizes entry (H/d, ell/d or W/d)
    packing: Packing
    material: object                  # granflow.dem.Material of the runs
    dt: float
    p_wall: float = 1.0
    g_p: float = 0.0                  # servo damping (absolute); 0 -> 100 sqrt(m k_n)
    engine_kw: dict = field(default_factory=dict)

    has_gravity = False
    loadable = True

    def __post_init__(self):
        if not self.g_p:
            self.g_p = units.g_p(self.material.kn)

    # ------------------------------------------------------------------ from a spec
    @classmethod
    def gap_of(cls, size: float, height: float) -> float:
        """The wall gap of a size: the size itself (H/d or W/d)."""
        return float(size)

    @classmethod
    def build(cls, spec, index: int, *, progress=None, cache: bool = True):
        g = spec.geometry
        return cls.make(float(g.sizes[index]), length=float(g.length_over_d),
                        height=float(g.height_over_d or 60.0), wall=g.wall or "row",
                        wall_layer=float(g.wall_layer_over_d or 1.5), progress=progress,
                        cache=cache, **scene_options(spec))

    @classmethod
    def make(cls, size: float, *, length: float = 60.0, height: float = 60.0, seed: int = 0,
             material=None, dt_over_tauc: float = 0.01, p_wall: float = 1.0,
             g_p_factor: float = 100.0, polydispersity: float = 0.2, progress=None,
             cache: bool = True, engine_kw: dict | None = None, wall: str = "layer",
             wall_layer: float = 1.5):
        """Build (or load from the cache) the packing of one size.

        ``size`` is the configuration's size (:meth:`gap_of`: the distance between the wall
        surfaces, filled with flowing grains at the paper's density, is ``size`` or
        ``height``).  ``length`` is the periodic length L/d, rounded to an integer (the walls'
        rows are touching grains).  ``wall``: the wall construction,
        :data:`granflow.scenes.channel.packing.WALL_KINDS` (``wall_layer``: the frozen
        layer's thickness).
        """
        L = int(round(length))
        gap = cls.gap_of(size, height)
        if gap < 4 or L < 6:
            raise ValueError(f"channel too small: gap {gap} d (>= 4), length {L} d (>= 6)")
        mat = material or Material()
        pk = planar_packing(channel_grains(L, gap), seed, cache=cache, progress=progress,
                            length=L, polydispersity=polydispersity, kn=mat.kn,
                            kt_over_kn=mat.kt_over_kn, e=mat.e, mu_surf=mat.mu_surf,
                            p_wall=p_wall, wall=wall, wall_layer=wall_layer)
        pk = cls.prepare(pk, float(size), mat, dt_over_tauc=dt_over_tauc, p_wall=p_wall,
                         g_p_factor=g_p_factor, cache=cache, progress=progress)
        return cls(float(size), pk, mat, mat.dt(dt_over_tauc), p_wall,
                   units.g_p(mat.kn, factor=g_p_factor), dict(engine_kw or {}))

    @classmethod
    def prepare(cls, pk: Packing, size: float, material, **kw) -> Packing:
        """The packing a scene runs on, from the prepared one (the plain cell: as it is)."""
        return pk

    @classmethod
    def estimate_grains(cls, spec, index: int) -> int:
        """Total grains (free + the two rows) of a size, from the geometry alone."""
        L = float(spec.geometry.length_over_d)
        gap = cls.gap_of(float(spec.geometry.sizes[index]),
                         float(spec.geometry.height_over_d or 60.0))
        return channel_grains(L, gap) + 2 * int(round(L))

    @classmethod
    def domain_lengths(cls, spec) -> tuple[float, float]:
        g = spec.geometry
        height = g.height_over_d or max(g.sizes)
        return (float(g.length_over_d or 60.0), float(max(height, max(g.sizes))) + 8.0)

    @classmethod
    def cell_dimensions(cls, size: float, points: list[dict]) -> dict:
        """The flowing gap as simulated: the mean distance between the wall surfaces."""
        gaps = [hi - lo for lo, hi in (wall_surfaces(p) for p in points)]
        vals = [float(v) for v in gaps if math.isfinite(float(v))]
        return {"H": float(np.mean(vals)) if vals else math.nan}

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
        (:attr:`granflow.scenes.channel.packing.Packing.surfaces`)."""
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
        return self.has_gravity

    def effects(self, load: bool = False):
        """The scene's effects; ``load``: the top wall stress-controlled along x instead of
        moving at a prescribed speed (granflow.runner.ramp)."""
        eff = self.packing.effects(friction=self.material.mu_surf > 0, gravity=self.has_gravity)
        if load:
            if not self.loadable:
                raise ValueError(f"{self.name}: no wall to load (the cell is driven by gravity)")
            eff = with_load_drive(eff, "top", (1.0, 0.0))
        return eff

    # ------------------------------------------------------------------ drive
    def top_drive(self, v_wall: float, gravity=None) -> Drive:
        """The drive of the cell: the top wall at ``v_wall`` along x, and ``gravity``."""
        return Drive(walls={"top": WallDrive(velocity=(v_wall, 0.0))},
                     gravity=gravity if self.has_gravity else None, v_wall=v_wall)

    def servo(self, g_p: float) -> Drive:
        return Drive(servo={"top": Servo(self.p_wall, self.L, g_p)})

    def load(self, mu_applied: float, inertia_factor: float = 1.0) -> Drive:
        """Applied shear force mu_applied P_wall L along +x on the top wall, whose mass is
        ``inertia_factor`` times that of its glued grains."""
        r = self.packing.radius[self.packing.kind == 2]
        return Drive(load={"top": Load(float(mu_applied) * self.p_wall * self.L,
                                       float(inertia_factor) * float(np.sum(np.pi * r * r)))})

    def start_velocity(self, v: np.ndarray, free: np.ndarray, v_wall: float) -> np.ndarray:
        """The free grains' initial velocities (the plain cell: the packing's)."""
        return v

    # ------------------------------------------------------------------ engine
    def engine(self, value: float, *, linear_profile: bool = True, load: dict | None = None):
        """A (pooled) engine with the packing loaded and the drive for ``value`` applied.

        ``load = {"mu": mu_applied, "inertia_factor": f}``: the top wall is stress-controlled
        (:meth:`load`) and ``value`` only sets its starting speed (and the gravity)."""
        pk = self.packing
        drv = self.drive(value)
        kw = dict(self.engine_kw)
        kw.setdefault("max_radius", max(0.5, float(pk.radius.max())))
        margin = max(4.0, 0.25 * pk.H)
        eng = acquire_engine(self.effects(load is not None), self.material, pk.n_total,
                             dt=self.dt, bounds=pk.bounds(margin), **kw)
        v = np.array(pk.v, dtype=float)
        free = pk.kind == 0
        if linear_profile:
            v = self.start_velocity(v, free, drv.v_wall)
        v[~free] = 0.0
        om = np.where(free, pk.omega, 0.0)
        eng.set_state(pk.x, pk.radius, pk.kind, v=v, omega=om)
        eng.apply(self.servo(self.g_p))
        eng.apply(drv)
        if load is not None:
            eng.apply(self.load(load["mu"], load.get("inertia_factor", 1.0)))
        return eng

    def wall_travel(self, eng) -> float:
        """Distance the top wall has moved along the drive (x) since the engine's state was set."""
        return float(eng.wall_displacement("top")[0])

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
        return float(self.packing.y_top + eng.wall_displacement("top")[1])

    def slip(self, prof: dict, out: dict, layer: float = 1.0) -> dict:
        """How much the flowing grains next to each wall slide along it (section 2.2: "very
        little wall slip").  The first layer is the measurement lines within ``layer`` d of
        a wall's surface; its mean velocity along x is compared with the moving wall's
        speed (``v_first_top_over_v_wall``; 1 = no slip) and, at the fixed wall,
        ``v_first_bottom_over_v_wall`` (0 = no slip).  ``slip`` is the moving wall's 1 -
        v_first / v_wall.  A layer next to a wall moves slower than the wall even without
        slip where the shear is steep (planar shear with gravity localises it at the moving
        wall), so compare with the NGF solution's first layer at the same speed (no slip by
        construction, :mod:`granflow.analysis.ngf_cell`), or with
        ``v_surface_top_over_v_wall``, the profile extrapolated to the wall's surface."""
        z, vx, lo, hi, res = self._first_layers(prof, out, layer)
        v_bot = mean_between(z, vx, lo, lo + layer)
        v_top = mean_between(z, vx, hi - layer, hi)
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

    def _first_layers(self, prof: dict, out: dict, layer: float):
        """(z, v_x, bottom surface, top surface, the walls' record) of a point's profile."""
        z = np.asarray(prof["coord"], float)
        vx = np.asarray(prof["v_x"], float)
        lo = self.surfaces[0]
        hi = self.top_surface(out["gap"])
        res = {"wall_surfaces": [float(lo), float(hi)], "flow_gap": float(hi - lo),
               "wall_fraction": float(self.packing.wall_fraction()),
               "wall": str(getattr(self.packing.params, "wall", "row")),
               "first_layer_d": layer}
        return z, vx, lo, hi, res

    def shear_traction(self, F: np.ndarray, names) -> float:
        """The shear traction the grains exert on the walls, from the walls' mean forces
        ``F`` (rows in the order of ``names``): the moving top wall's |F_x| / L."""
        return abs(F[list(names).index("top"), 0]) / self.L

    def wall_observables(self, sums: dict) -> dict:
        """Mean wall tractions over an interval from :meth:`Engine.wall_sums` output.

        ``tau_wall``: shear traction of the grains on the walls (:meth:`shear_traction`);
        ``P_meas``: the top wall's normal traction F_y / L (the servo keeps it at P_wall on
        average); ``mu_wall`` = tau_wall / P_meas (the measured P, not the target).
        """
        n = max(1, int(sums["steps"]))
        F = np.asarray(sums["force"], dtype=float) / n
        names = list(sums["names"])
        tau = self.shear_traction(F, names)
        P = F[names.index("top"), 1] / self.L
        return {"tau_wall": float(tau), "P_meas": float(P),
                "mu_wall": float(tau / P) if P > 0 else math.nan,
                "P_bottom": float(-F[names.index("bottom"), 1] / self.L)}


def mean_between(z, vx, a: float, b: float) -> float:
    """The mean of v_x over the lines a <= z <= b (NaN where there are none)."""
    m = (z >= a) & (z <= b) & np.isfinite(vx)
    return float(np.mean(vx[m])) if m.any() else math.nan
