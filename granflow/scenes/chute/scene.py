"""The vertical chute (section 4.3, Fig. 4): the channel cell with gravity along the walls.

The walls are at rest (the top one under the servo); gravity (-G, 0) points along the
periodic axis with G = 2 L P_wall mu_wall / M, M the free grains' total mass, so the weight the
two walls carry in steady state is exactly 2 mu_wall P_wall L (eq. (17): mu_wall = phi rho_s G W
/ (2 P_wall) with phi W = M / (rho_s L)).  The sweep value is that target mu_wall.  Each point
starts flowing (:data:`CHUTE_START_MU` for :data:`CHUTE_START_TIME`, from a parabolic velocity
profile), then G is lowered to the target; a target flows or arrests by its kinetic energy,
and the threshold is bracketed by the flowing and the arrested targets.
"""

from __future__ import annotations

import math

import numpy as np

from granflow.measure.profiles import coarse
from granflow.ngf.fields import NEUMANN, Problem, cell_problem
from granflow.scenes.base import GRAVITY_KEYS, wall_surfaces
from granflow.scenes.channel.scene import (CHANNEL_KEYS, CHANNEL_WALLS, GAP_RULE, ChannelScene,
                                           mean_between)
from granflow.scenes.protocol import Labels, SpecTraits

#: the chute's flowing start (section 4.3): a flowing state at this mu_wall, then G is lowered
CHUTE_START_MU = 0.7
CHUTE_START_TIME = 200.0
#: peak speed (in sqrt(P_wall / rho_s)) of the chute's initial flowing profile
CHUTE_START_SPEED = 1.0


class Chute(ChannelScene):
    name = "chute"
    spec = SpecTraits(
        size="nominal chute width W/d (section 4.3)", sweep="mu_wall", mode="gravity",
        keys=CHANNEL_KEYS | GRAVITY_KEYS | {"sweep.mu_wall"},
        defaults={"geometry.wall": "layer", "run.snapshots": 5000},
        walls=CHANNEL_WALLS, rules=(GAP_RULE,))
    labels = Labels(name=name, title="vertical chute", size=r"$W/d$", size_name="W/d",
                    eq="(19)", x=r"$x/d$ (from the centreline)", x_ngf=r"$x/d$",
                    x_fields=r"$x/d$ (from the centreline)",
                    symbol=r"W", color="C2")
    thresholds = "bounds"
    gravity_driven = True
    ngf_config = "chute"
    ngf_match = "mu_wall"
    #: its NGF cell is symmetric about the centreline (a measured field is folded onto |x|)
    ngf_symmetric = True
    ngf_profile_v_tilde = 1e-3
    prelude_value = CHUTE_START_MU
    prelude_time = CHUTE_START_TIME
    has_gravity = True
    loadable = False

    # ------------------------------------------------------------------ from a spec
    @classmethod
    def ngf_cell(cls, spec, index: int):
        return cell_problem(cls.ngf_config, float(spec.geometry.sizes[index]))

    @classmethod
    def cell_dimensions(cls, size: float, points: list[dict]) -> dict:
        """The width as simulated: the mean distance between the wall surfaces."""
        return {"W": super().cell_dimensions(size, points)["H"]}

    @classmethod
    def ngf_cell_as_simulated(cls, size: float, dims: dict):
        """-W/2 <= x <= W/2, W the measured distance between the wall surfaces."""
        W = float(dims["W"])
        return Problem(cls.ngf_config, W, -0.5 * W, 0.5 * W, "cartesian", NEUMANN, NEUMANN,
                       lambda x: np.abs(np.asarray(x, float)) / (0.5 * W),
                       lambda x: np.ones_like(np.asarray(x, float)))

    @classmethod
    def paper_coordinate(cls, coord, result: dict):
        """x from the centreline."""
        bottom, top = wall_surfaces(result)
        return np.asarray(coord, float) - 0.5 * (top + bottom)

    @classmethod
    def steady_profile(cls, result: dict, size: float) -> dict:
        """v / v_max and mu against x from the centreline, with the field (17)."""
        p = result["profiles"]
        c = np.asarray(p["coord"], float)
        bottom, top = wall_surfaces(result)
        vx = np.asarray(p["v_x"], float)
        mu = np.abs(np.asarray(p["s_xy"], float)) / -np.asarray(p["s_yy"], float)
        x = c - 0.5 * (top + bottom)
        v = vx / np.nanmin(vx) if np.nanmin(vx) < 0 else vx / np.nanmax(vx)
        return {"x": x, "v": v, "mu": mu, "anticipated": np.abs(x) / (0.5 * (top - bottom))}

    @classmethod
    def ngf_profile(cls, x, v, v_wall: float):
        v = np.asarray(v, float)
        return np.asarray(x, float), v / np.max(v)

    # ------------------------------------------------------------------ scene
    def drive(self, value: float):
        """Gravity (-G, 0) with G = 2 L P_wall mu_wall / M; the top wall at rest."""
        G = 2.0 * self.L * self.p_wall * value / self.free_mass
        return self.top_drive(0.0, (-G, 0.0))

    def start_velocity(self, v, free, v_wall):
        """Start flowing (section 4.3 starts each chute from a flowing state): a parabolic
        profile along gravity, peak CHUTE_START_SPEED sqrt(P/rho_s), which dilates the
        packing so that it flows on above the threshold or arrests below it."""
        lo, hi = self.packing.surfaces
        s = np.clip((self.packing.x[free, 1] - lo) / (hi - lo), 0.0, 1.0)
        v[free, 0] -= CHUTE_START_SPEED * math.sqrt(self.p_wall) * 4.0 * s * (1.0 - s)
        return v

    def slip(self, prof: dict, out: dict, layer: float = 1.0) -> dict:
        """Both walls are fixed: each first layer's speed over the speed at the centreline
        (``v_first_over_v_centre``; 0 = no slip); ``slip`` their mean."""
        z, vx, lo, hi, res = self._first_layers(prof, out, layer)
        v_bot = mean_between(z, vx, lo, lo + layer)
        v_top = mean_between(z, vx, hi - layer, hi)
        mid = 0.5 * (lo + hi)
        v_c = mean_between(z, vx, mid - layer, mid + layer)
        res["v_first_over_v_centre"] = [v_bot / v_c, v_top / v_c] if v_c else [math.nan] * 2
        res["slip"] = float(np.mean(res["v_first_over_v_centre"]))
        return res

    def shear_traction(self, F: np.ndarray, names) -> float:
        """The mean of both walls' |F_x| / L (the weight they carry together)."""
        names = list(names)
        return 0.5 * (abs(F[names.index("bottom"), 0]) + abs(F[names.index("top"), 0])) / self.L

    def summary(self, prof: dict, out: dict, frames) -> dict:
        """The target mu_wall and the measured one (total weight over both walls), the
        anticipated mu-field (17), mu(x) = mu_wall |x| / (W/2), x from the centreline, and
        sigma_zz ~ sigma_xx (here s_xx ~ s_yy), both on 2 d bins away from the walls; the
        kinetic-energy criteria are applied by the sweep."""
        z = np.asarray(prof["coord"])
        bottom = self.surfaces[0]
        top = self.top_surface(out["gap"])
        half = 0.5 * (top - bottom)
        keep = (z > bottom + 1.0) & (z < top - 1.5)
        zc, tau = coarse(z[keep], np.abs(np.asarray(prof["s_xy"]))[keep])
        _, P = coarse(z[keep], -np.asarray(prof["s_yy"])[keep])
        _, sxx = coarse(z[keep], -np.asarray(prof["s_xx"])[keep])
        x = zc - 0.5 * (top + bottom)
        mu_ant = out["mu_wall"] * np.abs(x) / half
        return {"mu_wall_target": out["value"], "W": self.size,
                "mu_field_mean_abs_dev": float(np.nanmean(np.abs(tau / P - mu_ant))),
                "s_xx_over_s_yy": float(np.nanmean(sxx / P))}
