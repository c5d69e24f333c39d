"""When a point (or a sweep) has learned what it was run for (adaptive protocols).

The paper runs every point for fixed windows (5500 d + 5500 d of wall travel in section 4.1,
19470 + 19470 time units per chute target in 4.3).  With ``run.adaptive`` a point instead

* ends its steady phase when its series are stationary (:func:`is_steady`): the MSER
  truncation of the running series (wall traction ratio and kinetic energy) lies in the
  first half, and what follows it has no trend beyond its error bar -- between a floor and
  a cap in wall travel (or time);
* averages until the block error of its measured quantity reaches ``run.target_error``
  (:func:`error_reached`: mu_wall for the boundary-driven flows, the relative error of
  <E_kin> for the gravity-driven ones), with enough blocks for the error to mean something,
  and a cap; a point that hits a cap says so (``stopped``: "steady", "target" or "cap").
  A boundary-driven point counts the rows of its steady phase after their MSER cut in its
  averaging window (they are what :func:`is_steady` found stationary).
  A gravity-driven target near its threshold (:func:`near_level`) runs the fixed
  protocol's time at the target instead ("window").

And an adaptive sweep (:func:`plateau_found`) walks down in v_tilde from the fastest speed and
stops once the slowest points are on a resolved plateau.  Pure functions of series: tested
on synthetic data (tests/test_stopping.py).
"""

from __future__ import annotations

import math

import numpy as np

from granflow.measure.stats import block_error, steady_start
from granflow.analysis.thresholds import plateau

#: fewest rows of a window before any adaptive decision (block averaging needs 8 blocks)
MIN_ROWS = 32
#: batch of the MSER-5 rule (granflow.measure.stats.steady_start)
MSER_BATCH = 5


def trend(x) -> tuple[float, float]:
    """(rise, err): the change of a least-squares line through ``x`` over its length, and the
    block error of the mean of ``x`` (what the rise is compared with)."""
    x = np.asarray(x, float)
    x = x[np.isfinite(x)]
    if x.size < 3:
        return math.inf, math.inf
    t = np.arange(x.size, dtype=float)
    slope = np.polyfit(t, x, 1)[0]
    return float(abs(slope) * (x.size - 1)), block_error(x)


def is_steady(*series, min_rows: int = MIN_ROWS, sigmas: float = 2.0) -> bool:
    """True when every series is stationary: its MSER start is well inside the first half
    (not at the end of the rule's range) and the part
    after it rises or falls by less than ``sigmas`` standard deviations of the rise of
    stationary noise (sqrt(12) block errors of the mean): a sawtooth of bursts is
    stationary, a series still relaxing is not."""
    for x in series:
        x = np.nan_to_num(np.asarray(x, float), nan=0.0)
        if x.size < min_rows:
            return False
        k = steady_start(x)
        if k >= x.size // 2 - MSER_BATCH:
            # MSER at the end of its range: the series is still relaxing (on a stationary
            # series its truncation is early)
            return False
        rise, err = trend(x[k:])
        # the rise of a line fitted to stationary noise has a standard deviation of
        # sqrt(12) standard errors of the mean (var(slope) = 12 s^2 / n^3 over n samples)
        if not math.isfinite(err) or rise > sigmas * math.sqrt(12.0) * err:
            return False
    return True


def _mean_and_error(x, min_rows: int) -> tuple[float, float] | None:
    """(mean, block error of the mean) of the finite values of ``x``, or None with fewer
    than ``min_rows`` of them (what the decisions below share)."""
    x = np.asarray(x, float)
    x = x[np.isfinite(x)]
    if x.size < min_rows:
        return None
    return float(np.mean(x)), block_error(x)


def error_reached(x, target: float, *, relative: bool = False, min_rows: int = MIN_ROWS) -> bool:
    """True when the block error of the mean of ``x`` is at most ``target`` (relative to
    |mean| if ``relative``) and there are at least ``min_rows`` rows."""
    me = _mean_and_error(x, min_rows)
    if me is None:
        return False
    m, err = abs(me[0]), me[1]
    if relative:
        return bool(m > 0 and err <= target * m)
    return bool(err <= target)


def below_level(x, level: float, *, sigmas: float = 2.0, min_rows: int = MIN_ROWS) -> bool:
    """True when the mean of ``x`` lies below ``level`` by more than ``sigmas`` block errors
    (at least ``min_rows`` rows): a gravity-driven target whose <E_kin> is that far below
    ekin_flow is not flowing, whatever more averaging would give its mean."""
    me = _mean_and_error(x, min_rows)
    return me is not None and bool(me[0] + sigmas * me[1] < level)


#: a gravity-driven target whose <E_kin> lies within this factor of ``run.ekin_flow`` (either
#: side, beyond 2 block errors) is near its threshold: there the flow is intermittent and
#: arrests after a waiting time of hundreds to thousands of time units (the W = 10 d chute at
#: the paper's size: <E_kin> 0.013-0.017 P d^2, bursts to 0.04, in granflow and LAMMPS), so
#: whether it "flows" depends on how long it ran, and the adaptive protocol runs it as long as
#: the fixed one does (:func:`near_level`)
NEAR_FLOW_FACTOR = 3.0


def near_level(x, level: float, factor: float = NEAR_FLOW_FACTOR, *, sigmas: float = 2.0,
               min_rows: int = MIN_ROWS) -> bool:
    """True unless the mean of ``x`` lies above ``factor * level`` or below ``level /
    factor`` by more than ``sigmas`` block errors (with fewer than ``min_rows`` rows: True,
    nothing is known yet)."""
    me = _mean_and_error(x, min_rows)
    if me is None:
        return True
    m, err = me
    return not (m - sigmas * err > factor * level or m + sigmas * err < level / factor)


def plateau_found(v_tilde, mu_wall, mu_err, target_error: float, *, min_points: int = 3):
    """(done, Plateau): an adaptive sweep may stop once ``min_points`` points are in and the
    plateau of the slow points is reached (:func:`granflow.analysis.thresholds.plateau`: the two
    slowest points agree, the slowest is on the extrapolated plateau, both within
    max(2 sigma, target_error)) with an error bar within ``target_error``."""
    v = np.asarray(v_tilde, float)
    if v.size < min_points:
        return False, None
    p = plateau(v, mu_wall, mu_err, tol=target_error)
    return bool(p.reached and p.err is not None and p.err <= target_error), p
