"""Whether a point's averaging window was steady, and at the pressure it was meant to be.

:func:`steadiness` is the check every point's result carries (``steady``, ``steady_checks``,
``pressure_off``; :meth:`granflow.runner.dem_point.PointRun.result`): each of
:data:`STEADY_SERIES` must be stationary over the averaging window (MSER's cut does not
matter to it, :func:`steady_window`, and it has no trend of its own), and the measured wall
pressure must be within :data:`PRESSURE_TOLERANCE` of P_wall.  Pure functions of series.
"""

from __future__ import annotations

import math

import numpy as np

from granflow.analysis.stopping import trend
from granflow.measure import block_error, steady_start

#: the series whose averaging window must be steady for a point to be ``steady``: the wall
#: traction ratio, the measured wall pressure and the wall gap (a servo wall still moving
#: keeps the packing compacting or dilating even when mu_wall looks flat)
STEADY_SERIES = ("mu_wall", "P_meas", "gap")

#: a series whose averaging window rises or falls by more than this many standard deviations
#: of a stationary series' rise is not steady (3: stationary windows hardly ever exceed it --
#: none of 300 three-series white-noise points of 60 rows did -- where 2 would flag about one
#: stationary series in twenty)
STEADY_TREND_SIGMAS = 3.0

#: a point's measured wall pressure P_meas may be off its target P_wall by this fraction
#: before it is flagged ``pressure_off``: mu_wall = tau/P_meas is a ratio and comes out right
#: at any pressure, but the point is then at another pressure than the one the spec and the
#: NGF comparison assume (v_tilde and I scale with sqrt(P)), and a servo that holds the wall
#: 5 % away from its set point after the steady phase has not relaxed (the quick annulus's
#: points: within 1 % but one at +6 %; docs/run.md)
PRESSURE_TOLERANCE = 0.05


def steadiness(series: dict, n_avg: int, p_wall: float, p_meas: float) -> dict:
    """The steady-state checks of a point: ``steady`` when the averaging window (the last
    ``n_avg`` rows) of each of :data:`STEADY_SERIES` is steady, ``steady_checks`` the check of
    each.  A window is steady when (a) MSER's cut of the whole series does not matter to it
    (:func:`steady_window`) and (b) it has no trend of its own: the rise of a straight line
    fitted to it is within :data:`STEADY_TREND_SIGMAS` standard deviations of what stationary
    noise gives (sqrt(12) block errors of its mean, granflow.analysis.stopping.trend).  (b) is
    what catches a series still relaxing when the averaging window is the second half of the
    run, as in the paper's protocols: MSER looks only at the first half, so (a) alone passes
    any such window.  ``P_meas_rel_dev`` = P_meas / P_wall - 1 and ``pressure_off`` when its
    size exceeds :data:`PRESSURE_TOLERANCE`."""

    checks = {}
    for name in STEADY_SERIES:
        x = np.nan_to_num(np.asarray(series[name], dtype=float), nan=0.0)
        if not x.size:
            checks[name] = False
            continue
        ok = bool(steady_window(x, steady_start(x), n_avg))
        rise, err = trend(x[len(x) - n_avg:])
        if math.isfinite(rise) and math.isfinite(err):
            ok = ok and rise <= STEADY_TREND_SIGMAS * math.sqrt(12.0) * err \
                + 1e-12 * abs(float(np.mean(x)))
        checks[name] = ok
    dev = p_meas / p_wall - 1.0 if p_wall > 0 and math.isfinite(p_meas) else math.nan
    return {"steady": all(checks.values()), "steady_checks": checks,
            "P_meas_rel_dev": float(dev),
            "pressure_off": bool(not math.isfinite(dev) or abs(dev) > PRESSURE_TOLERANCE),
            "pressure_tolerance": PRESSURE_TOLERANCE}


def steady_window(series, start: int, n_avg: int) -> bool:
    """Is the averaging window (the last ``n_avg`` rows) steady?  Yes if the MSER transient
    ends before it; if MSER cuts into it, yes as long as the cut does not matter: the window's
    mean and the mean after the cut agree within two block errors of the (stationary) part
    after the cut (on a stationary but spiky series MSER cuts at a spike anywhere in the first
    half, which is noise, not a transient).  (Round-off is not a transient: a series at rest,
    whose block error is 0, is steady.)"""
    x = np.asarray(series, dtype=float)
    n0 = len(x) - n_avg
    if start <= n0:
        return True
    tail = x[start:]
    return bool(abs(x[n0:].mean() - tail.mean())
                <= 2.0 * block_error(tail) + 1e-12 * abs(tail.mean()))
