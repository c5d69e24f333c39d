"""Time averages with honest error bars, and where a transient ends.

A DEM time series is correlated, so the naive standard error is too small.  Block averaging
(Flyvbjerg & Petersen 1989): split the series into B blocks of equal length, take the standard
error of the block means, and double the block length until it plateaus; the plateau value is
the error bar.  Steady state: the start of the stationary part is chosen by the MSER rule
(White 1997): the truncation point that minimises the standard error of the remaining mean.
"""

from __future__ import annotations

import math

import numpy as np


def block_error(series, min_blocks: int = 8) -> float:
    """Standard error of the mean of a correlated series (block averaging, plateau estimate)."""
    x = np.asarray(series, dtype=float)
    x = x[np.isfinite(x)]
    n = x.size
    if n < 2:
        return math.inf
    errs = []
    size = 1
    while n // size >= min_blocks:
        nb = n // size
        blocks = x[: nb * size].reshape(nb, size).mean(axis=1)
        errs.append(blocks.std(ddof=1) / math.sqrt(nb))
        size *= 2
    if not errs:
        return float(x.std(ddof=1) / math.sqrt(n))
    # the estimate grows with the block size until the blocks decorrelate; take the largest
    # of the last estimates (conservative once the plateau is reached)
    return float(max(errs[-3:]) if len(errs) >= 3 else max(errs))


def steady_start(series, batch: int = 5) -> int:
    """Index where the stationary part of ``series`` begins (MSER-5 truncation rule).

    The candidate truncations are limited to the first half of the series, as the rule
    requires, so a trend that never ends returns a late start rather than the last point.
    """
    x = np.asarray(series, dtype=float)
    nb = x.size // batch
    if nb < 4:
        return 0
    b = x[: nb * batch].reshape(nb, batch).mean(axis=1)
    best, best_d = math.inf, 0
    for d in range(0, nb // 2 + 1):
        tail = b[d:]
        m = tail.size
        val = tail.var() / m if m > 1 else math.inf
        if val < best:
            best, best_d = val, d
    return best_d * batch


def time_average(series, discard_transient: bool = True) -> dict:
    """Mean, block error bar, and the number of samples used (after the transient)."""
    x = np.asarray(series, dtype=float)
    start = steady_start(x) if discard_transient else 0
    tail = x[start:]
    return {"mean": float(tail.mean()) if tail.size else math.nan,
            "err": block_error(tail), "start": int(start), "samples": int(tail.size)}
