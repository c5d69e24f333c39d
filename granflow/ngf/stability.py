"""Linear stability of the g = 0 state, eq. (6), solved numerically for any mu-field.

Eq. (6):  A^2 d^2 Lap(g) + (mu(x) - mu_s) g = lambda g,  with the configuration's homogeneous
boundary conditions.  Flow is possible iff the largest growth rate lambda > 0; the flow
threshold is the mu_wall at which lambda = 0 (section 3).

Discretisation: vertex-centred finite volumes on a uniform grid (linear elements with a lumped
mass), weight w = 1 (Cartesian) or w = r (polar Laplacian (1/r)(r g')').  Neumann conditions
are natural (half cell at the wall), Dirichlet nodes are removed.  The matrix is symmetrised
by the mass, so the top eigenvalue of a symmetric tridiagonal matrix is lambda(h) with error
c h^2 + O(h^4); Richardson extrapolation over h and h/2 gives O(h^4).  A semi-infinite domain
is truncated (Dirichlet) where the decaying far-field solution has fallen by exp(-decay) from
the turning point; the convergence in both h and truncation is tested.

This module is independent of the special functions in :mod:`granflow.ngf.thresholds`,
which is the point: the two must agree (tests/test_ngf_thresholds.py).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.linalg import eigh_tridiagonal
from scipy.optimize import brentq

from granflow.ngf.fields import DIRICHLET, NEUMANN, Problem

DEFAULT_H = 0.02
DEFAULT_DECAY = 36.0


def turning_point(problem: Problem, mu_wall: float, mu_s: float) -> float:
    """Largest x where mu(x) >= mu_s on a semi-infinite domain (mu decreases away from the wall)."""
    if problem.config == "planar_gravity":
        return problem.x0 + max(0.0, problem.size * (mu_wall / mu_s - 1.0))
    if problem.config == "annular":
        return max(problem.x0, problem.size * math.sqrt(mu_wall / mu_s))
    raise ValueError(f"{problem.config} has no far field")


def far_end(problem: Problem, mu_wall: float, mu_s: float, A: float,
            decay: float = DEFAULT_DECAY) -> float:
    """Where to truncate a semi-infinite domain: integral of sqrt(-q) from the turning point = decay.

    q(x) = (mu(x) - mu_s) / A^2 is negative beyond the turning point and tends to -mu_s/A^2.
    """
    xt = turning_point(problem, mu_wall, mu_s)
    kinf = math.sqrt(mu_s) / A
    length = 2.0 * decay / kinf + 1.0
    for _ in range(60):
        x = np.linspace(xt, xt + length, 4001)
        minus_q = np.maximum(mu_s - problem.mu(x, mu_wall), 0.0) / A**2
        s = np.sqrt(minus_q)
        integral = float(np.sum(0.5 * (s[1:] + s[:-1]) * np.diff(x)))
        if integral >= decay:
            # locate the crossing on this grid
            cum = np.concatenate([[0.0], np.cumsum(0.5 * (s[1:] + s[:-1]) * np.diff(x))])
            return float(np.interp(decay, cum, x))
        length *= 2.0
    raise RuntimeError("far field does not decay; is mu_s > 0?")


@dataclass(frozen=True)
class Grid:
    x: np.ndarray          # all nodes x0 .. x1
    h: float
    keep: np.ndarray       # boolean mask of unknown nodes (Dirichlet nodes removed)


def _cells(x0: float, x1: float, h_target: float) -> int:
    """Number of cells of a uniform grid on [x0, x1] with spacing <= h_target."""
    return max(4, int(math.ceil((x1 - x0) / h_target)))


def _grid(x0: float, x1: float, h_target: float, bc0: str, bc1: str,
          n: int | None = None) -> Grid:
    n = _cells(x0, x1, h_target) if n is None else int(n)
    x = np.linspace(x0, x1, n + 1)
    keep = np.ones(n + 1, dtype=bool)
    if bc0 == DIRICHLET:
        keep[0] = False
    if bc1 == DIRICHLET:
        keep[-1] = False
    return Grid(x, (x1 - x0) / n, keep)


def operator(problem: Problem, mu_wall: float, mu_s: float, A: float, x1: float, bc1: str,
             h: float, *, n: int | None = None):
    """Diagonal and off-diagonal of the symmetrised discrete operator of eq. (6), and the grid.

    S = M^{-1/2} (-K + M diag(mu - mu_s)) M^{-1/2}, K the stiffness of A^2 (w g')', M the
    lumped mass (integral of w over each node's dual cell).  ``n`` (optional) fixes the number
    of cells; by default it is the smallest giving a spacing <= h.
    """
    grid = _grid(problem.x0, x1, h, problem.bc0, bc1, n)
    x, hh = grid.x, grid.h
    polar = problem.geometry == "polar"
    xm = 0.5 * (x[1:] + x[:-1])
    wface = xm if polar else np.ones_like(xm)
    # mass: integral of w over [x_i - h/2, x_i + h/2] within the domain
    left = np.concatenate([[x[0]], xm])
    right = np.concatenate([xm, [x[-1]]])
    if polar:
        mass = 0.5 * (right**2 - left**2)
    else:
        mass = right - left
    kface = A * A * wface / hh
    kdiag = np.zeros_like(x)
    kdiag[:-1] += kface
    kdiag[1:] += kface
    q = problem.mu(x, mu_wall) - mu_s
    diag = -kdiag / mass + q
    off = kface / np.sqrt(mass[:-1] * mass[1:])
    k = grid.keep
    d = diag[k]
    keep_pair = k[:-1] & k[1:]
    e = off[keep_pair]
    return d, e, grid


def top_eigenvalue(d: np.ndarray, e: np.ndarray) -> float:
    n = d.size
    w = eigh_tridiagonal(d, e, eigvals_only=True, select="i", select_range=(n - 1, n - 1),
                         lapack_driver="stebz")
    return float(w[0])


def growth_rate(problem: Problem, mu_wall: float, *, mu_s: float = 0.272, A: float = 0.90,
                h: float = DEFAULT_H, x1: float | None = None, richardson: bool = True,
                decay: float = DEFAULT_DECAY) -> float:
    """Largest growth rate lambda(mu_wall) of eq. (6) on ``problem``'s domain.

    On a semi-infinite domain the far end ``x1`` defaults to :func:`far_end`.  With
    ``richardson`` the O(h^2) error is removed using h and h/2.
    """
    if problem.semi_infinite:
        end = far_end(problem, mu_wall, mu_s, A, decay) if x1 is None else x1
        bc1 = DIRICHLET
        # Extend the truncated domain to a whole number of cells of exactly h (this only moves
        # the Dirichlet end further out): the grid spacing then does not depend on where the
        # far field was cut, so the truncation error can be tested on its own.
        n = _cells(problem.x0, end, h)
        end = problem.x0 + n * h
    else:
        end, bc1 = problem.x1, problem.bc1
        n = _cells(problem.x0, end, h)
    lam_h = top_eigenvalue(*operator(problem, mu_wall, mu_s, A, end, bc1, h, n=n)[:2])
    if not richardson:
        return lam_h
    # Richardson needs the spacing halved exactly: 2n cells (ceil(2L/h) may be 2n - 1, which
    # leaves an O(h^2 / n) residual of the leading error term).
    lam_h2 = top_eigenvalue(*operator(problem, mu_wall, mu_s, A, end, bc1, 0.5 * h,
                                      n=2 * n)[:2])
    return (4.0 * lam_h2 - lam_h) / 3.0


def numerical_threshold(problem: Problem, *, mu_s: float = 0.272, A: float = 0.90,
                        h: float = DEFAULT_H, decay: float = DEFAULT_DECAY,
                        rtol: float = 1e-12) -> float:
    """mu_wall at which lambda = 0, by Brent's method on the monotone lambda(mu_wall).

    lambda increases strictly with mu_wall (mu = mu_wall * shape, shape >= 0), and
    lambda(mu_s) < 0, so the bracket [mu_s, mu_hi] holds exactly one root: no spurious roots.
    The truncation of a semi-infinite domain is fixed once from the upper bracket, so that
    lambda(mu_wall) is a smooth function during the search.
    """
    def lam(mw, end=None):
        return growth_rate(problem, mw, mu_s=mu_s, A=A, h=h, x1=end, decay=decay)

    delta = mu_s
    for _ in range(200):
        if lam(mu_s + delta) > 0:
            break
        delta *= 2.0
    else:
        raise RuntimeError("no flow threshold found below mu_wall = 2^200")
    hi = mu_s + delta
    # shrink the bracket from below geometrically (cheap, keeps the relative accuracy of
    # mu_wall - mu_s at large sizes where the root approaches mu_s)
    lo = mu_s
    d = delta
    for _ in range(200):
        d *= 0.25
        if lam(mu_s + d) < 0:
            lo = mu_s + d
            break
        hi = mu_s + d
    # The truncation comes from the *final* upper bracket: the turning point grows with
    # mu_wall, so this end is conservative for every mu_wall in [lo, hi], and it is no longer
    # than ``decay`` asks for (an end from a wide first bracket, mu_wall >= 2 mu_s, would make
    # the domain up to ~3x longer than needed and the decay criterion moot).
    end = far_end(problem, hi, mu_s, A, decay) if problem.semi_infinite else None
    f_lo = lam(lo, end)
    if f_lo >= 0:
        raise RuntimeError("lambda(mu_s) >= 0: degenerate mu-field")
    return brentq(lambda mw: lam(mw, end), lo, hi, xtol=1e-15, rtol=max(rtol, 4.5e-16),
                  maxiter=200)
