"""Reading a time-averaged profile: its shear rate, and bins that remove the grain layering."""

from __future__ import annotations

import math

import numpy as np


def inertial_fit(z, vx, lo: float, hi: float) -> float:
    """Shear rate: slope of a straight line through v_x(z) for lo <= z <= hi."""
    m = (z >= lo) & (z <= hi) & np.isfinite(vx)
    if m.sum() < 3:
        return math.nan
    return float(np.polyfit(z[m], vx[m], 1)[0])


def coarse(z, y, width: float = 2.0):
    """Bin averages of a profile over windows of ``width`` d (removes the grain-scale
    layering of line averages, which is large in a slowly sheared, nearly static packing)."""
    z = np.asarray(z, float)
    y = np.asarray(y, float)
    edges = np.arange(z.min(), z.max() + width, width)
    k = np.digitize(z, edges)
    keys = np.unique(k)
    return (np.array([z[k == i].mean() for i in keys]),
            np.array([np.nanmean(y[k == i]) for i in keys]))
