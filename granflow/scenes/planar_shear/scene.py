"""Planar shear (section 2.2, Fig. 1b): the channel cell sheared by its top wall, no gravity.

The sweep value is v_tilde = (v_wall / H) sqrt(m / P_wall), the nominal inertial number of a
slip-free linear profile, so v_wall = v_tilde H sqrt(P_wall / m).  The cell is homogeneous:
it has no size threshold (the NGF model reduces to the local rheology (1), threshold mu_s),
and each point measures mu(I) -- I from the central half of the measured velocity profile
(the walls slip) and the measured wall pressure, mu from the wall traction.
"""

from __future__ import annotations

import math

import numpy as np

from granflow import units
from granflow.measure import block_error
from granflow.measure.profiles import inertial_fit
from granflow.scenes.base import WALL_SPEED_KEYS
from granflow.scenes.channel.scene import CHANNEL_KEYS, CHANNEL_WALLS, GAP_RULE, ChannelScene
from granflow.scenes.protocol import Labels, SpecTraits


class PlanarShear(ChannelScene):
    name = "planar_shear"
    spec = SpecTraits(
        size="wall gap H/d (section 2.2)", sweep="v_tilde", mode="wall_speed",
        keys=CHANNEL_KEYS | WALL_SPEED_KEYS | {"sweep.v_tilde"},
        defaults={"geometry.wall": "layer", "run.steady_displacement_over_d": 24000.0,
                  "run.average_displacement_over_d": 15000.0, "run.snapshots": 1000},
        walls=CHANNEL_WALLS, rules=(GAP_RULE,))
    labels = Labels(name=name, title="planar shear", size=r"$H/d$", size_name="H/d",
                    x=r"$z/d$", x_fields=r"$z/d$")
    mu_I = True
    ngf_match = "homogeneous"

    def drive(self, value: float):
        """The top wall at v_wall = v_tilde H sqrt(P_wall / m)."""
        return self.top_drive(units.wall_speed(value, self.size, self.p_wall))

    def start_velocity(self, v, free, v_wall):
        """The linear profile of the wall speed between the wall surfaces (shortens the
        start-up)."""
        if v_wall:
            lo, hi = self.packing.surfaces
            v[free, 0] += v_wall * np.clip((self.packing.x[free, 1] - lo) / (hi - lo), 0.0, 1.0)
        return v

    def central_bins(self, coord, lo: float, hi: float):
        """The central half of the gap, as :meth:`summary`'s I."""
        c = np.asarray(coord)
        return (c >= lo + 0.25 * (hi - lo)) & (c <= lo + 0.75 * (hi - lo))

    def summary(self, prof: dict, out: dict, frames) -> dict:
        """mu(I) (Fig. 1b): I from the central half of the velocity profile and the measured
        wall pressure; mu from the wall traction (the total stress, kinetic part included)
        and, for comparison, the bulk contact-stress ratio in the same central half."""
        z = prof["coord"]
        s_lo, s_hi = self.surfaces
        lo, hi = s_lo + 0.25 * (s_hi - s_lo), s_lo + 0.75 * (s_hi - s_lo)
        gd = inertial_fit(z, prof["v_x"], lo, hi)
        per_frame = np.array([inertial_fit(z, f[:, 1], lo, hi) for f in frames])
        gd_err = block_error(per_frame) if per_frame.size > 1 else math.inf
        P = out["P_meas"]
        I = units.inertial_number(gd, P)
        mid = (z >= lo) & (z <= hi)
        tau_b = -np.nanmean(prof["s_xy"][mid])
        P_b = -np.nanmean(prof["s_yy"][mid])
        return {"gamma_dot": gd, "I": I, "I_err": units.inertial_number(gd_err, P), "mu": out["mu_wall"],
                "mu_err": out["mu_wall_err"], "mu_bulk": float(abs(tau_b) / P_b),
                "P_bulk": float(P_b), "s_xx_over_s_yy": float(np.nanmean(prof["s_xx"][mid])
                                                             / np.nanmean(prof["s_yy"][mid]))}
