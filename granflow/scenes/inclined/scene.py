"""The inclined plane: a layer of thickness H on a rough base, free surface, gravity tilted by
theta (section 3; NGF threshold eq. 8; docs/inclined.md).

Cell: free grains in a strip periodic along x (the slope, length L) resting on a fixed base of
touching glued grains (wall ``"base"``: the bottom row of the channel packing, diameters drawn
from the grains' polydispersity, centres on y = 0; :mod:`.packing` settles the layer).  There
is no top wall: the engine's upper bound is far enough above the surface that no grain reaches
it.  y is the height above the base (the paper's depth z of eqs. (7)-(8) is measured down from
the free surface).

Units.  Stresses are in P_wall, which for this cell is the pressure at the base: the normal
component of gravity is set from the free grains' mass M,

    G cos(theta) = P_wall L / M,   i.e.  phi rho_s G cos(theta) H = P_wall,

so the base carries exactly P_wall whatever the tilt (the sweep changes only the tangential
component G sin(theta) = G cos(theta) tan(theta)), and the paper's stiffness criterion
k_n / P = 1e4 (section 2.1, footnote ††) holds where the pressure is largest.  The gravity
vector is G cos(theta) (tan(theta), -1): the layer flows towards +x.  Times stay in
sqrt(m / P_wall) and energies in P_wall d^2, so the chute's kinetic-energy criteria
(section 4.3) keep their meaning.

Protocol (as the chute's, section 4.3, and the h_stop measurements of Silbert et al. and
Weinhart et al.): start flowing at a larger tilt (:data:`START_TAN` for :data:`START_TIME`, from
the Bagnold profile of the local rheology (1) at that tilt), lower the tilt to the target, wait
``run.steady_time``, sample E_kin over ``run.average_time``; flowing while <E_kin> >
``run.ekin_flow`` (upper bound), arrested when the median-filtered <E_kin> < ``run.ekin_arrest``
(lower bound).

Steady uniform flow (and rest) obeys the exact balance
    sigma_xy(y) / sigma_yy(y) = tan(theta),  -sigma_yy(y) = G cos(theta) rho_s int_y^inf phi dy'
at every height, and the base traction ratio equals tan(theta): the checks of
:meth:`Inclined.summary`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from granflow import units
from granflow.dem import Drive, Material, acquire_engine
from granflow.measure import block_error
from granflow.measure.profiles import coarse
from granflow.measure.sampler import CART_COMPONENTS
from granflow.scenes.base import GRAVITY_KEYS, SceneBase, wall_surfaces
from granflow.scenes.channel.packing import planar_packing
from granflow.scenes.inclined.packing import (SURFACE_MARGIN, layer_effects, layer_grains,
                                              normal_gravity, settle_layer, surface_height)
from granflow.scenes.options import scene_options
from granflow.scenes.protocol import Labels, SpecTraits

#: the flowing start (prelude): tilt and duration in sqrt(m / P_wall)
START_TAN = 0.45
START_TIME = 200.0

#: the local rheology (1) used for the Bagnold start profile (section 2.2 fit)
BAGNOLD_MU_S = 0.272
BAGNOLD_B = 1.168

#: thinnest layer and shortest base of the inclined plane (a few grain layers; the engine's
#: periodic cell needs >= 3 neighbour cells and the base >= 6 touching grains)
INCLINED_MIN_H = 4.0
INCLINED_MIN_L = 6.0


def check_layer(values, fmt) -> list:
    g = values["geometry"]
    out = [("geometry.sizes", f"geometry.sizes entry H/d = {fmt(h)} is too thin a layer: allowed "
            f"H/d >= {fmt(INCLINED_MIN_H)} for the inclined plane")
           for h in g["sizes"] if h < INCLINED_MIN_H]
    if g["length_over_d"] < INCLINED_MIN_L:
        out.append(("geometry.length_over_d", f"geometry.length_over_d = {fmt(g['length_over_d'])} "
                    f"is too short a base: allowed L/d >= {fmt(INCLINED_MIN_L)} for the inclined "
                    f"plane"))
    return out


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
class Inclined(SceneBase):
    """One thickness of the inclined plane: its settled layer, material and tilt conversions."""

    size: float                       # nominal H/d (the spec's geometry.sizes entry)
    packing: object                   # the settled layer: free grains (kind 0), base (kind 1)
    material: object                  # granflow.dem.Material of the runs
    dt: float
    p_wall: float = 1.0
    engine_kw: dict = field(default_factory=dict)
    g_p: float = 0.0                  # no servo (a point's start-up servo phase does nothing)

    name = "inclined"
    spec = SpecTraits(
        size="nominal layer thickness H/d on the rough base (section 3, eq. 8)",
        sweep="tan_theta", mode="gravity",
        keys=GRAVITY_KEYS | {"sweep.tan_theta", "geometry.length_over_d"},
        defaults={"run.snapshots": 5000},
        rules=(("inclined: every layer thickness H/d >= 4 and the base length L/d >= 6.",
                check_layer),))
    labels = Labels(name=name, title="inclined plane", size=r"$H/d$", size_name="H/d",
                    mu=r"$\tan\theta$", mu_name="tan(theta)", eq="(8)",
                    x=r"$y/d$ (above the base)", x_fields=r"$y/d$ (above the base)",
                    symbol=r"H", color="C4")
    thresholds = "bounds"
    gravity_driven = True
    servo_wall = False
    ngf_config = "inclined"
    prelude_value = START_TAN
    prelude_time = START_TIME

    # ------------------------------------------------------------------ from a spec
    @classmethod
    def build(cls, spec, index: int, *, progress=None, cache: bool = True):
        kw = scene_options(spec)
        kw.pop("g_p_factor")      # no servo: a free surface
        return cls.make(float(spec.geometry.sizes[index]),
                        length=float(spec.geometry.length_over_d), progress=progress,
                        cache=cache, **kw)

    @classmethod
    def make(cls, size: float, *, length: float = 40.0, seed: int = 0, material=None,
             dt_over_tauc: float = 0.01, p_wall: float = 1.0, polydispersity: float = 0.2,
             progress=None, cache: bool = True, engine_kw: dict | None = None):
        """Build (or load from the cache) the settled layer of nominal thickness ``size`` = H/d
        on a base of periodic length ``length`` = L/d (rounded to an integer: touching base
        grains)."""
        L = int(round(length))
        if size < 4 or L < 6:
            raise ValueError(f"inclined layer too small: H = {size} d (>= 4), L = {L} d (>= 6)")
        mat = material or Material()
        pk = planar_packing(layer_grains(L, size), seed, cache=cache, progress=progress,
                            length=L, polydispersity=polydispersity, kn=mat.kn,
                            kt_over_kn=mat.kt_over_kn, e=mat.e, mu_surf=mat.mu_surf,
                            p_wall=p_wall)
        layer = settle_layer(pk, mat, p_wall=p_wall, dt_over_tauc=max(dt_over_tauc, 0.05),
                             cache=cache, progress=progress)
        return cls(float(size), layer, mat, mat.dt(dt_over_tauc), p_wall,
                   dict(engine_kw or {}))

    @classmethod
    def estimate_grains(cls, spec, index: int) -> int:
        """The layer and its base."""
        L = float(spec.geometry.length_over_d)
        return layer_grains(L, float(spec.geometry.sizes[index])) + int(round(L))

    @classmethod
    def domain_lengths(cls, spec) -> tuple[float, float]:
        g = spec.geometry
        return (float(g.length_over_d or 60.0), float(max(g.sizes)) + 8.0)

    @classmethod
    def steady_profile(cls, result: dict, size: float) -> dict:
        """v / v_max against the height above the base grains' tops; mu = tan(theta)
        everywhere (section 3)."""
        p = result["profiles"]
        c = np.asarray(p["coord"], float)
        bottom, _ = wall_surfaces(result)
        vx = np.asarray(p["v_x"], float)
        return {"x": c - bottom, "v": vx / np.nanmax(vx),
                "mu": np.abs(np.asarray(p["s_xy"], float)) / -np.asarray(p["s_yy"], float),
                "anticipated": np.ones_like(c)}

    @classmethod
    def report_lines(cls, spec, dem: dict) -> list[str]:
        """The bounds per H against eq. (8), and each point's balance checks."""
        lines = ["Bounds of the threshold tan(theta) per layer thickness (lower: arrested, "
                 f"median-filtered E_kin < {spec.run.ekin_arrest:g}; upper: E_kin crosses "
                 f"{spec.run.ekin_flow:g}; P_wall d^2 per grain), NGF eq. (8): tan(theta) = "
                 "mu_s + (pi A / (2 H/d))^2.", "",
                 "| H/d | lower | upper | NGF (8) |", "|---|---|---|---|"]

        def fmt(x):
            return "n/a" if x is None else f"{x:.4f}"

        for t in dem["thresholds"]:
            lines.append(f"| {t['size']:g} | {fmt(t.get('mu_wall_lower'))} | "
                         f"{fmt(t.get('mu_wall_upper'))} | {fmt(t.get('ngf_mu_wall'))} |")
        lines += ["", "| H/d | tan(theta) | E_kin | E_kin filtered | base tau/P | bulk "
                  "s_xy/-s_yy | max dev. of P from the weight above |",
                  "|---|---|---|---|---|---|---|"]
        for p in sorted((p for p in dem["points"] if not p.get("superseded_by")),
                        key=lambda p: (p["size"], p["value"])):
            lines.append(f"| {p['size']:g} | {p['value']:.4g} | {p['ekin']:.3g} | "
                         f"{p['ekin_filtered']:.3g} | {p['mu_wall']:.4f} | {p['mu_bulk']:.4f} | "
                         f"{p['P_weight_max_rel_dev']:.3f} |")
        return lines + ["", f"![E_kin]({cls.name}_ekin.png)", ""]

    # ------------------------------------------------------------------ geometry
    @property
    def L(self) -> float:
        return float(self.packing.L)

    @property
    def surface(self) -> float:
        """Free-surface height of the settled layer (:func:`.packing.surface_height`)."""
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

    def effects(self, load: bool = False):
        if load:
            raise ValueError(f"{self.name}: no wall to load (the layer is driven by gravity)")
        return layer_effects(friction=self.material.mu_surf > 0)

    def bounds(self):
        return ((0.0, self.L), (-1.0, self.surface + max(SURFACE_MARGIN, 0.5 * self.size)))

    # ------------------------------------------------------------------ drive
    def drive(self, value: float) -> Drive:
        """Gravity for a tilt tan(theta) = ``value``: G cos(theta) (tan(theta), -1)."""
        G_n = self.G_n
        return Drive(gravity=(G_n * float(value), -G_n), v_wall=0.0)

    # ------------------------------------------------------------------ engine
    def engine(self, value: float, *, linear_profile: bool = True, load: dict | None = None):
        """A (pooled) engine with the layer loaded and gravity tilted to tan(theta) = ``value``;
        with ``linear_profile`` the grains start on the Bagnold profile of that tilt."""
        pk = self.packing
        kw = dict(self.engine_kw)
        kw.setdefault("max_radius", max(0.5, float(pk.radius.max())))
        eng = acquire_engine(self.effects(load is not None), self.material, pk.n_total,
                             dt=self.dt, bounds=self.bounds(), **kw)
        free = pk.kind == 0
        v = np.where(free[:, None], pk.v, 0.0)
        if linear_profile:
            v[free, 0] += bagnold_velocity(pk.x[free, 1], self.surface, value, self.G_n,
                                           self.phi)
        eng.set_state(pk.x, pk.radius, pk.kind, v=v, omega=np.where(free, pk.omega, 0.0))
        eng.apply(self.drive(value))
        return eng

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
        """Current free-surface height (:func:`.packing.surface_height`)."""
        nf = self.n_free
        return surface_height(eng.snapshot(("x",))["x"][:nf], self.packing.radius[:nf], self.L)

    def wall_observables(self, sums: dict) -> dict:
        """Mean base tractions over an interval (from :meth:`Engine.wall_sums`).

        ``tau_wall`` = F_x / L and ``P_meas`` = -F_y / L of the grains on the base; ``mu_wall``
        = tau_wall / P_meas is tan(theta) in steady flow and at rest (the layer's weight is
        carried by the base alone).  ``P_bottom`` = ``P_meas`` (the only wall).
        """
        n = max(1, int(sums["steps"]))
        F = np.asarray(sums["force"], dtype=float) / n
        base = list(sums["names"]).index("base")
        tau = F[base, 0] / self.L
        P = -F[base, 1] / self.L
        return {"tau_wall": float(tau), "P_meas": float(P),
                "mu_wall": float(tau / P) if P > 0 else math.nan, "P_bottom": float(P)}

    def summary(self, prof: dict, out: dict, frames) -> dict:
        """The exact balance of a uniform layer, steady or at rest.

        At every height mu = s_xy / (-s_yy) = tan(theta) (``mu_bulk``: ratio of the bulk sums; the
        base traction ratio ``mu_wall`` is tan(theta) too) and -s_yy(y) = G cos(theta) rho_s
        int_y^inf phi dy', the weight above (``P_weight_*``), which for a uniform phi is the
        lithostatic phi rho_s G cos(theta) (depth) (``P_lithostatic_*``, depth below the equivalent
        surface of a layer of the bulk phi with the same mass).  The weight above is integrated up
        from the first line, where it is P_wall (the whole weight, docs/inclined.md) less the
        grains below: the lines need not reach the grains of a dilated surface.  Bulk: 3 d clear
        of the base grains' tops and of the mean free surface, on 2 d bins.  The stresses are the
        contact stresses of Appendix A (no kinetic part); snapshots of a flowing layer scatter by a
        factor ~10 (collisions of stiff grains), hence ``mu_bulk_err``, the block error of the
        per-snapshot bulk sums.
        ``I_bulk``: the median inertial number of the bins; ``v_monotone``: v_x increases bin by
        bin towards the surface."""
        z = np.asarray(prof["coord"], float)
        dz = float(z[1] - z[0]) if z.size > 1 else 1.0
        phi = np.nan_to_num(np.asarray(prof["phi"], float))
        G_n = -out["gravity"][1]
        below = np.cumsum(phi) * dz - 0.5 * phi * dz             # int_{z0 - dz/2}^y phi (midpoint)
        above = self.p_wall / G_n - below                         # M / L - below
        surface = out["gap"]
        keep = (z > 3.5) & (z < surface - 3.0)
        if keep.sum() < 2:
            keep = (z > 0.5) & (z < surface)
        zc, P = coarse(z[keep], -np.asarray(prof["s_yy"])[keep])
        _, Pw = coarse(z[keep], G_n * above[keep])
        _, vx = coarse(z[keep], np.asarray(prof["v_x"])[keep])
        phi_b = float(np.mean(phi[keep]))
        h_eq = z[0] + above[0] / phi_b
        P_lith = phi_b * G_n * (h_eq - zc)
        gd = np.gradient(vx, zc) if zc.size > 1 else np.zeros_like(vx)
        I = np.abs(gd) * np.sqrt(units.GRAIN_MASS / np.where(P > 0, P, np.nan))
        mu_b = float(abs(np.sum(np.asarray(prof["s_xy"])[keep])) / -np.sum(np.asarray(prof["s_yy"])[keep]))
        if frames.shape[0] > 1:
            comp = list(CART_COMPONENTS)
            fxy = np.abs(frames[:, keep, comp.index("s_xy")].sum(axis=1))
            fyy = -frames[:, keep, comp.index("s_yy")].sum(axis=1)
            mu_err = float(block_error((fxy - mu_b * fyy) / np.mean(fyy)))
        else:
            mu_err = math.inf
        return {"tan_theta": out["value"], "theta_deg": float(math.degrees(math.atan(out["value"]))),
                "H": self.size, "H_settled": float(self.H), "G_normal": float(G_n),
                "mu_bulk": mu_b, "mu_bulk_err": mu_err, "phi_bulk": phi_b,
                "surface": float(surface), "surface_equivalent": float(h_eq),
                "P_weight_max_rel_dev": float(np.nanmax(np.abs(P / Pw - 1.0))),
                "P_lithostatic_max_rel_dev": float(np.nanmax(np.abs(P / P_lith - 1.0))),
                "I_bulk": float(np.nanmedian(I)) if I.size else math.nan,
                "v_surface": float(vx[-1]) if vx.size else math.nan,
                "v_monotone": bool(vx.size > 1 and np.all(np.diff(vx) > 0))}
