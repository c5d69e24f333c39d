"""Planar shear with gravity (section 4.1, Fig. 2): the channel cell sheared by its top wall,
with gravity (0, -G) towards the fixed bottom wall.

The size is the loading length ell/d = P_wall / (phi rho_s G d) (the wall gap is
``geometry.height_over_d``): G = P_wall / (phi rho_s ell), phi the packing's measured bulk
fraction before it settled under G.  The sweep value is v_tilde = (v_wall / ell)
sqrt(m / P_wall).  The anticipated mu-field is (9), mu(z) = mu_wall / (1 + z / ell) with z
measured down from the moving wall; the threshold is the plateau of mu_wall(v_tilde), against
the NGF threshold (12).
"""

from __future__ import annotations

import numpy as np

from granflow import units
from granflow.measure.profiles import coarse
from granflow.ngf.fields import NEUMANN, Problem, cell_problem
from granflow.scenes.base import WALL_SPEED_KEYS, wall_surfaces
from granflow.scenes.channel.packing import Packing
from granflow.scenes.channel.scene import CHANNEL_KEYS, CHANNEL_WALLS, GAP_RULE, ChannelScene
from granflow.scenes.planar_gravity.packing import settle_under_gravity
from granflow.scenes.protocol import Labels, SpecTraits


class PlanarGravity(ChannelScene):
    name = "planar_gravity"
    spec = SpecTraits(
        size="loading length ell/d = P_wall / (phi rho_s G d) (section 4.1)", sweep="v_tilde",
        mode="wall_speed",
        keys=CHANNEL_KEYS | WALL_SPEED_KEYS | {"sweep.v_tilde", "geometry.height_over_d"},
        defaults={"geometry.wall": "layer", "run.steady_displacement_over_d": 5500.0,
                  "run.average_displacement_over_d": 5500.0, "run.snapshots": 2000},
        walls=CHANNEL_WALLS, rules=(GAP_RULE,))
    labels = Labels(name=name, title="planar shear with gravity", size=r"$\ell/d$",
                    size_name="ell/d", eq="(12)", x=r"$z/d$ (from the moving wall)",
                    x_ngf=r"$z/d$", x_fields=r"$z/d$ (from the moving wall)",
                    symbol=r"\ell", color="C0")
    thresholds = "plateau"
    ngf_config = "planar_gravity"
    ngf_match = "v_tilde"
    ngf_profile_v_tilde = 1e-3
    has_gravity = True

    # ------------------------------------------------------------------ from a spec
    @classmethod
    def gap_of(cls, size: float, height: float) -> float:
        """The wall gap is ``geometry.height_over_d`` (the size is ell/d)."""
        return float(height)

    @classmethod
    def prepare(cls, pk: Packing, size: float, material, *, dt_over_tauc: float,
                p_wall: float, g_p_factor: float, cache: bool, progress) -> Packing:
        """The packing settled under G = P_wall / (phi ell) with the top wall at P_wall."""
        G = p_wall / (pk.phi * float(size))
        phi0 = pk.phi
        pk = settle_under_gravity(pk, G, material, dt_over_tauc=max(dt_over_tauc, 0.05),
                                  p_wall=p_wall, g_p_factor=g_p_factor, cache=cache,
                                  progress=progress)
        pk.info["phi_unloaded"] = phi0      # G was set from this phi (ell = P / (phi G))
        return pk

    @classmethod
    def ngf_cell(cls, spec, index: int):
        return cell_problem(cls.ngf_config, float(spec.geometry.sizes[index]),
                            height=spec.geometry.height_over_d or 60.0)

    @classmethod
    def ngf_cell_as_simulated(cls, size: float, dims: dict):
        """0 <= z <= H, H the measured distance between the wall surfaces (z from the moving
        wall), Neumann at both walls."""
        s = float(size)
        return Problem(cls.ngf_config, s, 0.0, float(dims["H"]), "cartesian", NEUMANN, NEUMANN,
                       lambda z: 1.0 / (1.0 + np.asarray(z, float) / s),
                       lambda z: 1.0 + np.asarray(z, float) / s)

    @classmethod
    def paper_coordinate(cls, coord, result: dict):
        """z from the moving (top) wall's surface."""
        _, top = wall_surfaces(result)
        return top - np.asarray(coord, float)

    @classmethod
    def steady_profile(cls, result: dict, size: float) -> dict:
        """v / v_wall and mu against z from the moving wall, with the field (9)."""
        p = result["profiles"]
        c = np.asarray(p["coord"], float)
        _, top = wall_surfaces(result)
        mu = np.abs(np.asarray(p["s_xy"], float)) / -np.asarray(p["s_yy"], float)
        x = top - c
        return {"x": x, "v": np.asarray(p["v_x"], float) / result["v_wall"], "mu": mu,
                "anticipated": 1.0 / (1.0 + x / float(size))}

    # ------------------------------------------------------------------ scene
    def drive(self, value: float):
        """The top wall at v_wall = v_tilde ell sqrt(P_wall / m); gravity (0, -G)."""
        # phi of the packing G was chosen for (before it settled under that G)
        G = self.p_wall / (self.packing.info.get("phi_unloaded", self.phi) * self.size)
        return self.top_drive(units.wall_speed(value, self.size, self.p_wall), (0.0, -G))

    def summary(self, prof: dict, out: dict, frames) -> dict:
        """P(z) against P_wall + phi rho_s G z, with z measured down from the moving top wall
        (its mean position); the shear stress should be uniform and mu(z) follow the
        anticipated field (9).  Compared on 2 d bins."""
        z = np.asarray(prof["coord"])
        top = self.top_surface(out["gap"])         # the moving top wall's surface
        keep = (z > self.surfaces[0] + 0.5) & (z < top - 1.0)
        zc, P = coarse(z[keep], -np.asarray(prof["s_yy"])[keep])
        _, tau = coarse(z[keep], np.abs(np.asarray(prof["s_xy"]))[keep])
        G = -out["gravity"][1]
        depth = top - zc
        P_expected = out["P_meas"] + self.phi * G * depth       # the paper's P(z), section 4.1
        rel = np.abs(P / P_expected - 1.0)
        mu_ant = out["mu_wall"] / (1.0 + depth / self.size)
        return {"ell": self.size, "G": G, "P_profile_max_rel_dev": float(np.nanmax(rel)),
                "P_profile_mean_rel_dev": float(np.nanmean(rel)),
                "tau_profile_rel_std": float(np.nanstd(tau) / np.nanmean(tau)),
                "mu_field_mean_abs_dev": float(np.nanmean(np.abs(tau / P - mu_ant)))}
