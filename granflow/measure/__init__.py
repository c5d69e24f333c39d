"""Continuum fields from grains (Appendix A) and the statistics of time averages.

* :mod:`~granflow.measure.averaging` -- line (Cartesian) and circle (annular) averages with the
  exact intersection-length weights L_i, per-grain stresses
* :mod:`~granflow.measure.sampler`   -- in-situ profiles from a running engine
* :mod:`~granflow.measure.stats`     -- block-averaged error bars and steady-state detection
* :mod:`~granflow.measure.contacts`  -- normal/tangential contact forces, coordination, sliding
* :mod:`~granflow.measure.fields`    -- the NGF model's fields (gamma_dot, delta_v, mu, I,
  g = gamma_dot / mu, F(phi) = g d / delta_v) from time-averaged profiles (docs/fields.md)
"""

from granflow.measure.averaging import (
    circle_weights,
    grain_stress,
    line_average,
    line_weights,
    circle_average,
    polar_components,
)
from granflow.measure.sampler import ProfileSampler
from granflow.measure.stats import block_error, steady_start, time_average

__all__ = ["circle_weights", "grain_stress", "line_average", "line_weights", "circle_average",
           "polar_components", "ProfileSampler", "block_error", "steady_start", "time_average"]
