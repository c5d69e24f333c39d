"""The annular shear scene (section 4.2) with the runner's scene interface.

The packing and engine set-up are in :mod:`granflow.scenes.annulus`; this adapter gives them
the methods the runner uses for every scene (``drive``, ``engine``, ``set_value``, ``lines``,
``gap``, ``wall_observables``; see :class:`granflow.scenes.channel.ChannelScene`):

* v_wall = v_tilde R sqrt(P_wall / m), the speed of the inner ring's outermost points;
* tau_wall = |T| / (2 pi R^2) from the torque of the grains on the inner ring, P_meas from the
  outer ring's servo normal force over 2 pi R_o, mu_wall = tau_wall / P_meas;
* the profiles are circle averages (Appendix A, Koval et al. Appendix B) on circles from R to
  R_o about the centre, components (phi, v_r, v_theta, s_rr, s_rtheta, s_thetatheta).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from granflow import units
from granflow.scenes.annulus import AnnularPacking, annular_engine, annular_packing
from granflow.scenes.prepared import SceneGrains


@dataclass
class AnnularScene(SceneGrains):
    config: str
    size: float                        # R/d
    packing: AnnularPacking
    material: object
    dt: float
    p_wall: float = 1.0
    g_p: float = 0.0
    engine_kw: dict = field(default_factory=dict)
    circles: bool = True
    centre: tuple = (0.0, 0.0)

    def __post_init__(self):
        if not self.g_p:
            self.g_p = units.g_p(self.material.kn)

    @property
    def R(self) -> float:
        return float(self.packing.R)

    @property
    def R_o(self) -> float:
        return float(self.packing.R_o)

    def drive(self, value: float) -> dict:
        return {"v_wall": value * self.R * math.sqrt(self.p_wall / units.GRAIN_MASS),
                "gravity": (0.0, 0.0)}

    def wall_speed(self, value: float) -> float:
        return self.drive(value)["v_wall"]

    def v_tilde(self, v_wall: float) -> float:
        return units.v_tilde_annular(v_wall, self.R, self.p_wall)

    def engine(self, value: float, *, load: dict | None = None):
        """The annulus engine at wall speed ``value``; with ``load = {"mu": mu_applied,
        "inertia_factor": f}`` the inner ring is torque-controlled (:meth:`set_load`) and
        ``value`` only sets its starting speed."""
        eng = annular_engine(self.packing, self.wall_speed(value),
                             dt_over_tauc=self.dt / self.material.tau_c(),
                             material=self.material, p_wall=self.p_wall, g_p=self.g_p,
                             load_drive=load is not None, **self.engine_kw)
        if load is not None:
            self.set_load(eng, load["mu"], load.get("inertia_factor", 1.0))
        return eng

    def set_load(self, eng, mu_applied: float, inertia_factor: float = 1.0) -> None:
        """Applied torque mu_applied P_wall 2 pi R^2 (counter-clockwise) on the inner ring, whose
        moment of inertia is ``inertia_factor`` times that of its glued grains."""
        pk = self.packing
        ring = pk.kind == 1
        m = np.pi * pk.radius[ring] ** 2
        I = float(np.sum(m * (np.sum(pk.x[ring] ** 2, axis=1) + 0.5 * pk.radius[ring] ** 2)))
        eng.set_wall_load(0, float(mu_applied) * self.p_wall * 2.0 * math.pi * self.R**2,
                          float(inertia_factor) * I)

    def wall_travel(self, eng) -> float:
        """Arc length at R the inner ring has turned since the engine's state was set."""
        return float(eng.w_phi.to_numpy()[0]) * self.R

    def set_value(self, eng, value: float) -> None:
        eng.set_wall_omega(0, self.wall_speed(value) / self.R)

    def set_servo_damping(self, eng, g_p: float) -> None:
        """Servo damping of the outer ring (the runner lightens it during start-up)."""
        eng.set_servo(1, self.p_wall, 2.0 * math.pi * self.R_o, g_p)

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
        (:mod:`granflow.runner.ngf_cell`): the shear is steep at the ring."""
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
        return float(self.R_o + eng.w_dR.to_numpy()[1])

    def wall_observables(self, sums: dict) -> dict:
        n = max(1, int(sums["steps"]))
        T = float(np.asarray(sums["torque"], float)[0]) / n
        tau = abs(T) / (2.0 * math.pi * self.R**2)
        P = float(np.asarray(sums["normal"], float)[1]) / n / (2.0 * math.pi * self.R_o)
        return {"tau_wall": tau, "P_meas": P, "mu_wall": tau / P if P > 0 else math.nan,
                "P_bottom": P}


def annular_scene(R: float, outer_ratio: float, *, seed: int = 0, material=None,
                  dt_over_tauc: float = 0.01, p_wall: float = 1.0, g_p_factor: float = 100.0,
                  polydispersity: float = 0.2, wall_grain_diameter: float = 2.0, progress=None,
                  cache: bool = True, engine_kw: dict | None = None, inner_wall: str = "ring",
                  wall_layer: float = 1.5) -> AnnularScene:
    """Build (or load from the cache) the annulus of inner radius R and R_o = ratio R."""
    from granflow.dem import Material

    mat = material or Material()
    pk = annular_packing(R, outer_ratio, seed, cache=cache, progress=progress,
                         polydispersity=polydispersity, wall_grain_diameter=wall_grain_diameter,
                         inner_wall=inner_wall, wall_layer=wall_layer,
                         kn=mat.kn, kt_over_kn=mat.kt_over_kn, e=mat.e, mu_surf=mat.mu_surf,
                         p_wall=p_wall, g_p_factor=g_p_factor)
    return AnnularScene("annular", float(R), pk, mat, dt_over_tauc * mat.tau_c(), p_wall,
                        units.g_p(mat.kn, factor=g_p_factor), dict(engine_kw or {}))
