"""Annular shear (section 4.2, Fig. 3): the scene of the annular cell (:mod:`.packing`).

* the inner ring (wall ``"inner"``) turns at Omega = v_wall / R, v_wall = v_tilde R
  sqrt(P_wall / m) the speed of its outermost points; the outer ring (``"outer"``) follows
  the radial servo to P_wall;
* tau_wall = |T| / (2 pi R^2) from the torque of the grains on the inner ring, P_meas from the
  outer ring's servo normal force over 2 pi R_o, mu_wall = tau_wall / P_meas;
* the profiles are circle averages (Appendix A, Koval et al. Appendix B) on circles from R to
  R_o about the centre, components (phi, v_r, v_theta, s_rr, s_rtheta, s_thetatheta);
* the anticipated mu-field is (13), mu(r) = mu_wall (R / r)^2; the threshold is the plateau
  of mu_wall(v_tilde), against the NGF threshold (16).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from granflow import units
from granflow.dem import Drive, Load, Material, Servo, WallDrive, acquire_engine, wall_sum
from granflow.dem.effects import with_load_drive
from granflow.ngf.fields import NEUMANN, Problem, cell_problem
from granflow.scenes.annular.packing import AnnularPacking, AnnularParams, annular_packing
from granflow.scenes.base import WALL_SPEED_KEYS, SceneBase
from granflow.scenes.options import scene_options
from granflow.scenes.protocol import Labels, SpecTraits


def check_gap(values, fmt) -> list:
    """Every R/d exceeds the wall grains' diameter, and the gap R_o - R is at least two."""
    g = values["geometry"]
    if g["outer_radius_over_R"] is None:
        return []
    ratios = g["outer_radius_over_R"]
    if not isinstance(ratios, tuple):
        ratios = (ratios,) * len(g["sizes"])
    out = []
    for R, q in zip(g["sizes"], ratios):
        if R <= g["wall_grain_diameter"]:
            out.append(("geometry.sizes", f"geometry.sizes entry R/d = {fmt(R)} is not larger than "
                        f"geometry.wall_grain_diameter = {fmt(g['wall_grain_diameter'])}: the inner "
                        f"ring needs R > wall grain diameter"))
        elif (q - 1.0) * R < 2.0 * g["wall_grain_diameter"]:
            out.append(("geometry.outer_radius_over_R", f"annular gap (R_o - R)/d = {fmt((q - 1.0) * R)} "
                        f"for R/d = {fmt(R)} (outer_radius_over_R = {fmt(q)}): allowed at least "
                        f"2 wall grain diameters ({fmt(2.0 * g['wall_grain_diameter'])} d)"))
    return out


def annular_engine(pk: AnnularPacking, v_wall: float = 0.0, *, dt_over_tauc: float = 0.05,
                   dt: float | None = None, material=None, p_wall: float | None = None, g_p: float | None = None,
                   initial_profile: bool = True, profile_length: float = 3.0,
                   friction: bool = True, margin: float | None = None, load_drive: bool = False,
                   **engine_kw):
    """An engine set up as the annular shear cell, state loaded.

    The inner ring turns at Omega = ``v_wall`` / R, so its outermost points (radius R, section
    4.2) move at ``v_wall`` (counter-clockwise for v_wall > 0); the outer ring is
    servo-controlled to ``p_wall`` (default: the packing's) with L = 2 pi R_o and damping
    ``g_p`` (default: the paper's 100 sqrt(m k_n)).  With ``initial_profile`` the free grains
    start with v_theta = v_wall exp(-(r - R) / profile_length), a rough guess at the steady
    profile that shortens the start-up transient.  The engine comes from the pool
    (:func:`granflow.dem.acquire_engine`: a sweep reuses the compiled kernels).
    ``engine_kw`` go to the engine (precision, arch, threads, skin, max_pairs_per_grain...).
    ``load_drive``: the inner ring is torque-controlled, ``v_wall`` its starting speed.
    ``dt``: the time step in engine time units (a scene's), else ``dt_over_tauc`` tau_c.
    """
    mat = material or pk.material()
    if dt is None:
        dt = mat.dt(dt_over_tauc)
    engine_kw.setdefault("max_radius", max(pk.wall_radius, float(pk.radius.max())))
    eff = pk.effects(friction=friction)
    if load_drive:
        eff = with_load_drive(eff, "inner")
    eng = acquire_engine(eff, mat, pk.n_total, dt=dt, bounds=pk.bounds(margin), **engine_kw)
    Omega = float(v_wall) / pk.R
    x = pk.x
    v = np.array(pk.v, dtype=float)
    om = np.array(pk.omega, dtype=float)
    free, inner, outer = pk.kind == 0, pk.kind == 1, pk.kind == 2
    if initial_profile and v_wall:
        r = np.hypot(x[free, 0], x[free, 1])
        e_theta = np.stack([-x[free, 1], x[free, 0]], axis=1) / r[:, None]
        prof = np.exp(-np.clip(r - pk.R, 0.0, None) / float(profile_length))
        v[free] += (v_wall * prof)[:, None] * e_theta
    # wall grains as the engine will move them (the first force evaluation uses these)
    v[inner] = Omega * np.stack([-x[inner, 1], x[inner, 0]], axis=1)
    om[inner] = Omega
    v[outer] = 0.0
    om[outer] = 0.0
    eng.set_state(x, pk.radius, pk.kind, v=v, omega=om)
    P = pk.params.p_wall if p_wall is None else float(p_wall)
    eng.apply(Drive(walls={"inner": WallDrive(omega=Omega)},
                    servo={"outer": Servo(P, 2.0 * math.pi * pk.R_o,
                                          units.g_p(mat.kn) if g_p is None else g_p)}))
    return eng


@dataclass
class Annular(SceneBase):
    """One size R/d of the annulus (its packing, material and drive conversions)."""

    size: float                        # R/d
    packing: AnnularPacking
    material: object
    dt: float
    p_wall: float = 1.0
    g_p: float = 0.0
    engine_kw: dict = field(default_factory=dict)
    centre: tuple = (0.0, 0.0)

    name = "annular"
    spec = SpecTraits(
        size="inner radius R/d, to the outermost points of the inner-wall grains (section 4.2)",
        sweep="v_tilde", mode="wall_speed",
        keys=WALL_SPEED_KEYS | {"sweep.v_tilde", "geometry.outer_radius_over_R", "geometry.wall",
                                "geometry.wall_layer_over_d"},
        defaults={"geometry.wall": "ring", "run.steady_displacement_over_d": 48.0,
                  "run.average_displacement_over_d": 48.0, "run.snapshots": 1000},
        walls=("ring", "layer"),
        rules=(("annular: every R/d exceeds geometry.wall_grain_diameter, and the gap "
                "(R_o - R)/d is at least 2 wall grain diameters.", check_gap),))
    labels = Labels(name=name, title="annular shear", size=r"$R/d$", size_name="R/d", eq="(16)",
                    x=r"$(r-R)/d$", x_ngf=r"$(r-R)/d$", x_fields=r"$r/d$",
                    symbol=r"R", color="C1")
    thresholds = "plateau"
    polar = True
    ngf_config = "annular"
    ngf_match = "v_tilde"
    ngf_profile_v_tilde = 1e-4

    def __post_init__(self):
        if not self.g_p:
            self.g_p = units.g_p(self.material.kn)

    # ------------------------------------------------------------------ from a spec
    @classmethod
    def build(cls, spec, index: int, *, progress=None, cache: bool = True):
        g = spec.geometry
        return cls.make(float(g.sizes[index]), g.outer_radius_ratios()[index],
                        wall_grain_diameter=g.wall_grain_diameter, inner_wall=g.wall or "ring",
                        wall_layer=float(g.wall_layer_over_d or 1.5), progress=progress,
                        cache=cache, **scene_options(spec))

    @classmethod
    def make(cls, R: float, outer_ratio: float, *, seed: int = 0, material=None,
             dt_over_tauc: float = 0.01, p_wall: float = 1.0, g_p_factor: float = 100.0,
             polydispersity: float = 0.2, wall_grain_diameter: float = 2.0, progress=None,
             cache: bool = True, engine_kw: dict | None = None, inner_wall: str = "ring",
             wall_layer: float = 1.5):
        """Build (or load from the cache) the annulus of inner radius R and R_o = ratio R."""
        mat = material or Material()
        pk = annular_packing(R, outer_ratio, seed, cache=cache, progress=progress,
                             polydispersity=polydispersity,
                             wall_grain_diameter=wall_grain_diameter, inner_wall=inner_wall,
                             wall_layer=wall_layer, kn=mat.kn, kt_over_kn=mat.kt_over_kn,
                             e=mat.e, mu_surf=mat.mu_surf, p_wall=p_wall, g_p_factor=g_p_factor)
        return cls(float(R), pk, mat, mat.dt(dt_over_tauc), p_wall,
                   units.g_p(mat.kn, factor=g_p_factor), dict(engine_kw or {}))

    @classmethod
    def estimate_grains(cls, spec, index: int) -> int:
        """Free grains at the nominal R_o (:meth:`AnnularParams.free_grain_count`) and the two
        rings."""
        size = float(spec.geometry.sizes[index])
        ratio = spec.geometry.outer_radius_ratios()[index]
        free = AnnularParams(R=size, outer_ratio=ratio,
                             polydispersity=float(spec.material.polydispersity)).free_grain_count()
        return int(free + math.pi * (2.0 * size + ratio * size + 2.0))

    @classmethod
    def domain_lengths(cls, spec) -> tuple[float, float]:
        g = spec.geometry
        R = max(g.sizes)
        return (2.0 * R * max(g.outer_radius_ratios()) + 8.0,) * 2

    @classmethod
    def ngf_cell(cls, spec, index: int):
        return cell_problem(cls.ngf_config, float(spec.geometry.sizes[index]),
                            outer_ratio=spec.geometry.outer_radius_ratios()[index])

    @classmethod
    def cell_dimensions(cls, size: float, points: list[dict]) -> dict:
        """R (the inner wall's surface) and R_o (the outer ring's mean radius) as simulated."""
        R = _mean(p.get("R") for p in points)
        return {"R": R if math.isfinite(R) else float(size),
                "R_o": _mean(p.get("gap") for p in points)}

    @classmethod
    def ngf_cell_as_simulated(cls, size: float, dims: dict):
        """R <= r <= R_o, R_o the outer ring's measured mean radius, Neumann at both."""
        R = float(dims.get("R", size))
        return Problem(cls.ngf_config, R, R, float(dims["R_o"]), "polar", NEUMANN, NEUMANN,
                       lambda r: (R / np.asarray(r, float)) ** 2,
                       lambda r: np.ones_like(np.asarray(r, float)))

    @classmethod
    def steady_profile(cls, result: dict, size: float) -> dict:
        """v_theta / v_wall and mu against r - R, with the field (13)."""
        p = result["profiles"]
        c = np.asarray(p["coord"], float)
        return {"x": c - result["R"], "v": np.asarray(p["v_t"], float) / result["v_wall"],
                "mu": np.abs(np.asarray(p["s_rt"], float)) / -np.asarray(p["s_rr"], float),
                "anticipated": (result["R"] / c) ** 2}

    @classmethod
    def ngf_profile(cls, x, v, v_wall: float):
        x = np.asarray(x, float)
        return x - x[0], np.asarray(v, float) / v_wall

    # ------------------------------------------------------------------ scene
    @property
    def R(self) -> float:
        return float(self.packing.R)

    @property
    def R_o(self) -> float:
        return float(self.packing.R_o)

    def effects(self, load: bool = False):
        eff = self.packing.effects(friction=self.material.mu_surf > 0)
        return with_load_drive(eff, "inner") if load else eff

    def drive(self, value: float) -> Drive:
        """The inner ring at Omega = v_wall / R, v_wall = v_tilde R sqrt(P_wall / m)."""
        v_wall = units.wall_speed(value, self.R, self.p_wall)
        return Drive(walls={"inner": WallDrive(omega=v_wall / self.R)}, v_wall=v_wall)

    def servo(self, g_p: float) -> Drive:
        return Drive(servo={"outer": Servo(self.p_wall, 2.0 * math.pi * self.R_o, g_p)})

    def load(self, mu_applied: float, inertia_factor: float = 1.0) -> Drive:
        """Applied torque mu_applied P_wall 2 pi R^2 (counter-clockwise) on the inner ring,
        whose moment of inertia is ``inertia_factor`` times that of its glued grains."""
        pk = self.packing
        ring = pk.kind == 1
        m = np.pi * pk.radius[ring] ** 2
        I = float(np.sum(m * (np.sum(pk.x[ring] ** 2, axis=1) + 0.5 * pk.radius[ring] ** 2)))
        return Drive(load={"inner": Load(float(mu_applied) * self.p_wall * 2.0 * math.pi
                                         * self.R**2, float(inertia_factor) * I)})

    def v_tilde(self, v_wall: float) -> float:
        return units.v_tilde(v_wall, self.R, self.p_wall)

    def engine(self, value: float, *, load: dict | None = None):
        """The annulus engine at wall speed ``value``; with ``load = {"mu": mu_applied,
        "inertia_factor": f}`` the inner ring is torque-controlled (:meth:`load`) and
        ``value`` only sets its starting speed."""
        eng = annular_engine(self.packing, self.wall_speed(value),
                             dt=self.dt,
                             material=self.material, p_wall=self.p_wall, g_p=self.g_p,
                             load_drive=load is not None, **self.engine_kw)
        if load is not None:
            eng.apply(self.load(load["mu"], load.get("inertia_factor", 1.0)))
        return eng

    def wall_travel(self, eng) -> float:
        """Arc length at R the inner ring has turned since the engine's state was set."""
        return float(eng.wall_angle("inner")) * self.R

    def lines(self, spacing: float = 0.5) -> tuple[float, float, int]:
        """Circles from the inner ring's outer edge R to the outer ring's inner edge R_o."""
        lo, hi = self.R, self.R_o
        n = max(1, int(math.floor((hi - lo) / spacing)))
        dz = (hi - lo) / n
        return lo + 0.5 * dz, dz, n

    def slip(self, prof: dict, out: dict, layer: float = 1.0) -> dict:
        """How much the first layer of grains slides along the inner ring: its angular
        velocity over the ring's, from the circles within ``layer`` d of R
        (``v_first_over_v_wall``, 1 = no slip), and the angular-velocity profile of the
        circles within 2 layers extrapolated to R (``v_surface_over_v_wall``).  Compare
        with the NGF solution's first layer at the same speed
        (:mod:`granflow.analysis.ngf_cell`): the shear is steep at the ring."""
        r = np.asarray(prof["coord"], float)
        om = np.asarray(prof["v_t"], float) / r
        om_wall = float(out["v_wall"]) / self.R
        m = (r >= self.R) & (r <= self.R + layer) & np.isfinite(om)
        first = float(np.mean(om[m])) / om_wall if m.any() and om_wall else math.nan
        m2 = (r >= self.R) & (r <= self.R + 2.0 * layer) & np.isfinite(om)
        at = (float(np.polyval(np.polyfit(r[m2], om[m2], 1), self.R)) / om_wall
              if m2.sum() >= 3 and om_wall else math.nan)
        return {"wall": self.packing.params.inner_wall, "first_layer_d": layer,
                "v_first_over_v_wall": first,
                "v_surface_over_v_wall": at, "slip": 1.0 - first,
                "ring_grain_diameter": 2.0 * float(self.packing.wall_radius)}

    def gap(self, eng) -> float:
        """Current R_o (the outer ring follows its servo)."""
        return float(self.R_o + eng.wall_radius_change("outer"))

    def wall_observables(self, sums: dict) -> dict:
        n = max(1, int(sums["steps"]))
        T = float(np.asarray(wall_sum(sums, "torque", "inner"), float)) / n
        tau = abs(T) / (2.0 * math.pi * self.R**2)
        P = float(np.asarray(wall_sum(sums, "normal", "outer"), float)) / n / (2.0 * math.pi
                                                                              * self.R_o)
        return {"tau_wall": tau, "P_meas": P, "mu_wall": tau / P if P > 0 else math.nan,
                "P_bottom": P}

    def summary(self, prof: dict, out: dict, frames) -> dict:
        """Measured mu(r) against the anticipated field (13), mu_wall (R/r)^2, and
        sigma_tt / sigma_rr (the paper assumes ~1)."""
        r = np.asarray(prof["coord"])
        P = -np.asarray(prof["s_rr"])
        mu = np.abs(np.asarray(prof["s_rt"])) / P
        mu_ant = out["mu_wall"] * (self.R / r) ** 2
        inner = (r > self.R + 1.5) & (r < self.R_o - 1.5)
        return {"R": self.R, "R_o": self.R_o,
                "mu_field_mean_abs_dev": float(np.nanmean(np.abs(mu - mu_ant)[inner])),
                "s_tt_over_s_rr": float(np.nanmean(np.asarray(prof["s_tt"])[inner] /
                                                   np.asarray(prof["s_rr"])[inner]))}

    def fields_region(self, out: dict) -> tuple[float, float]:
        """R to R_o (its mean over the point)."""
        return float(self.R), float(out["gap"])


def _mean(values) -> float:
    vals = [float(v) for v in values if v is not None and math.isfinite(float(v))]
    return float(np.mean(vals)) if vals else math.nan
