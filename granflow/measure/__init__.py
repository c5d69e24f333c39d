"""Continuum fields from grains (Appendix A) and the statistics of time averages.

* :mod:`~granflow.measure.averaging` -- line (Cartesian) and circle (annular) averages with the
  exact intersection-length weights L_i, per-grain stresses
* :mod:`~granflow.measure.sampler`   -- in-situ profiles from a running engine
* :mod:`~granflow.measure.stats`     -- block-averaged error bars and steady-state detection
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
