"""Steady solutions of the nonlocal granular fluidity (NGF) model on a finite 1D cell.

The NGF model (section 3 of Liu & Henann 2018) couples the strain rate to the granular
fluidity ``g`` through eq. (2),

    gamma_dot = g mu,                                                           (2)

and evolves ``g`` by the dynamical relation eq. (3).  With lengths in grain diameters d and
times in sqrt(m/P_wall) (so g is in units of sqrt(P_wall/m)), the steady state of eq. (3) is

    A^2 Lap(g) - (mu_s - mu(x)) g - b mu(x) g^2 / sqrt(p(x)) = 0,   p = P / P_wall,   (3)

with Lap = g'' (cartesian) or (1/r)(r g')' (polar).  In a homogeneous field it reduces to the
local fluidity eq. (4), g_loc = sqrt(p) (mu - mu_s) / (b mu) for mu > mu_s (else 0), and with
eq. (2) to the local inertial rheology (1).  The mu-fields are those of
:mod:`granflow.ngf.fields`: eq. (9) (planar shear with gravity), eq. (13) (annular shear) and
eq. (17) (vertical chute).

Discretisation
--------------
Vertex-centred finite volumes on a uniform grid x_0 = x0 < ... < x_n = x1 with spacing
h = (x1 - x0)/n <= ``grid_spacing``.  Node i owns the control volume [x_{i-1/2}, x_{i+1/2}]
clipped to the domain, with mass M_i = integral of w over it (w = 1 cartesian, w = r polar,
so M = h/2 (R + h/4) at a polar end node).  The flux w g' is taken at the faces,
w_{i+1/2} (g_{i+1} - g_i)/h, and a homogeneous Neumann condition is the natural condition of
the scheme (no flux through the wall face).  A homogeneous Dirichlet condition removes that
node from the unknowns.  Writing K for the (symmetric, positive semi-definite, tridiagonal)
stiffness matrix, the discrete Laplacian is -M^{-1} K, and the weighted residual

    R(g) = -A^2 K g + M [(mu - mu_s) g - b mu g^2 / sqrt(p)]

has a symmetric tridiagonal Jacobian.  The scheme is second order in h.

Flow threshold
--------------
Linearising eq. (3) about g = 0 gives the growth-rate problem eq. (6),
A^2 Lap g + (mu - mu_s) g = lambda g.  On the grid this is the generalised symmetric
problem (-A^2 K + M diag(mu - mu_s)) phi = lambda M phi, solved as the symmetric tridiagonal
matrix M^{-1/2}(...)M^{-1/2} with :func:`scipy.linalg.eigh_tridiagonal`.  Steady flow exists
iff its largest eigenvalue ``lambda_cell`` is > 0; below that :func:`solve_steady` returns
``flowing=False`` and g = 0 without iterating.

Nonlinear solve
---------------
Newton's method on R(g) = 0 with a damped (Armijo) line search that keeps g >= 0.  The
initial guess is the best (smallest residual) of: the steady-state approximation eq. (5),
g = g_loc + xi^2 Lap g with xi = A/sqrt|mu - mu_s| (solved as the SPD problem
|mu - mu_s| g - A^2 Lap g = |mu - mu_s| g_loc); the weakly nonlinear amplitude eps phi0 of the
top eigenvector, eps = lambda <phi0^2 w> / <b mu phi0^3 w / sqrt(p)> (projection of eq. (3)
on phi0, exact to O(lambda^2) near the threshold, where eq. (5) is poor); and a warm start,
if one is given.  Should that fail, undamped Newton from the constant supersolution
g = max g_loc is tried (for this concave problem its iterates decrease monotonically to the
unique positive solution), then continuation in mu_wall from a faster flow down to the
target.  If nothing converges a :class:`RuntimeError` is raised.

Convergence is measured by the normwise backward error
``residual = ||R(g)||_inf / ||A^2 |K| g + M (|mu - mu_s| g + b mu g^2/sqrt p)||_inf``
(the size of the residual relative to the terms that make it, which rounding errors can
reach), and a converged solution must also have a Newton correction below 1e-9 ||g||_inf
(or have stagnated at round-off level).  The trivial root g = 0 never satisfies the
backward-error test for lambda_cell > 0.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.linalg import LinAlgError, eigh_tridiagonal, solve_banded, solveh_banded

from .fields import DIRICHLET, NEUMANN, Problem

MU_S = 0.272
B = 1.168
A_NL = 0.90
GRID_SPACING = 0.02

__all__ = ["SteadyResult", "solve_steady", "flow_curve", "lambda_cell", "MU_S", "B", "A_NL"]


@dataclass(frozen=True)
class SteadyResult:
    """Steady NGF solution on a finite cell.

    x : grid nodes (d).  g : fluidity, sqrt(P_wall/m).  gamma_dot = g mu (eq. 2).
    v : velocity profile (see :func:`solve_steady` for each geometry's convention).
    mu : the mu-field on the nodes.  flowing : lambda_cell > 0 and a positive solution found.
    v_wall : the driving-wall speed (chute: centre-line speed).  v_tilde : dimensionless wall
    speed, None when not flowing.  iterations : Newton iterations used (all attempts).
    residual : final normwise backward error of the discrete system (0 when not flowing).
    lambda_cell : largest growth rate of eq. (6) on the same grid.
    """

    x: np.ndarray
    g: np.ndarray
    gamma_dot: np.ndarray
    v: np.ndarray
    mu: np.ndarray
    flowing: bool
    v_wall: float
    v_tilde: float | None
    iterations: int
    residual: float
    lambda_cell: float
    mu_wall: float
    h: float


# ----------------------------------------------------------------------------- grid / operators


class _Ops:
    """Discrete operators on the unknown nodes of a problem (see module docstring)."""

    def __init__(self, problem: Problem, mu_wall: float, mu_s: float, b: float, A: float,
                 grid_spacing: float, need_pressure: bool = True):
        if not (math.isfinite(problem.x0) and math.isfinite(problem.x1)):
            raise ValueError("solve_steady needs a finite domain; use fields.cell_problem")
        if not problem.x1 > problem.x0:
            raise ValueError(f"empty domain [{problem.x0}, {problem.x1}]")
        if not (grid_spacing > 0 and math.isfinite(grid_spacing)):
            raise ValueError(f"grid_spacing must be a finite number > 0, got {grid_spacing}")
        for bc in (problem.bc0, problem.bc1):
            if bc not in (NEUMANN, DIRICHLET):
                raise ValueError(f"unknown boundary condition {bc!r}")
        if problem.geometry not in ("cartesian", "polar"):
            raise ValueError(f"unknown geometry {problem.geometry!r}")
        polar = problem.geometry == "polar"
        if polar and problem.x0 <= 0:
            raise ValueError("polar geometry needs r > 0 on the whole domain")
        L = problem.x1 - problem.x0
        n = max(2, int(math.ceil(L / grid_spacing - 1e-9)))
        if problem.config == "chute" and n % 2:
            n += 1  # a node on the centre line x = 0
        h = L / n
        x = problem.x0 + h * np.arange(n + 1)
        x[-1] = problem.x1
        xf = 0.5 * (x[:-1] + x[1:])  # faces
        wf = xf.copy() if polar else np.ones(n)
        # control-volume masses: integral of w over the clipped cell
        mass = np.empty(n + 1)
        if polar:
            mass[1:-1] = x[1:-1] * h
            mass[0] = 0.5 * h * (x[0] + 0.25 * h)
            mass[-1] = 0.5 * h * (x[-1] - 0.25 * h)
        else:
            mass[:] = h
            mass[0] = mass[-1] = 0.5 * h
        kdiag = np.zeros(n + 1)
        kdiag[:-1] += wf / h
        kdiag[1:] += wf / h
        koff = -wf / h
        i0 = 1 if problem.bc0 == DIRICHLET else 0
        i1 = n if problem.bc1 == DIRICHLET else n + 1
        self.problem = problem
        self.n_nodes = n + 1
        self.i0, self.i1 = i0, i1
        self.x, self.h, self.polar = x, h, polar
        sl = slice(i0, i1)
        self.M = mass[sl].copy()
        self.kd = kdiag[sl].copy()
        self.ko = koff[i0:i1 - 1].copy()
        self.mu_s, self.b, self.A = mu_s, b, A
        self.A2 = A * A
        self.shape = np.asarray(problem.shape(x), dtype=float)
        p = np.asarray(problem.pressure(x), dtype=float)
        if np.any(self.shape < 0) or not np.all(np.isfinite(self.shape)):
            raise ValueError("mu-field shape must be finite and >= 0")
        if need_pressure and (np.any(p <= 0) or not np.all(np.isfinite(p))):
            raise ValueError("pressure field must be finite and > 0 (g^2 term of eq. 3)")
        self.p = p
        with np.errstate(divide="ignore", invalid="ignore"):
            self.sqrtp_u = np.sqrt(np.maximum(p[sl], 0.0))
        self.set_mu_wall(mu_wall)

    def set_mu_wall(self, mu_wall: float):
        self.mu_wall = float(mu_wall)
        self.mu = self.mu_wall * self.shape
        mu_u = self.mu[self.i0:self.i1]
        self.c = mu_u - self.mu_s  # mu - mu_s on the unknowns
        with np.errstate(divide="ignore", invalid="ignore"):
            self.q = self.b * mu_u / self.sqrtp_u  # coefficient of g^2
        self.Mc = self.M * self.c
        self.Mq = self.M * self.q

    # -- linear algebra helpers
    def Kg(self, g):
        out = self.kd * g
        out[:-1] += self.ko * g[1:]
        out[1:] += self.ko * g[:-1]
        return out

    def absKg(self, g):
        ag = np.abs(g)
        out = self.kd * ag
        out[:-1] -= self.ko * ag[1:]
        out[1:] -= self.ko * ag[:-1]
        return out

    def residual(self, g):
        """Weighted residual R(g) = M F(g) of eq. (3) and its backward-error scale."""
        r = -self.A2 * self.Kg(g) + self.Mc * g - self.Mq * g * g
        return r

    def backward_error(self, g, r):
        scale = self.A2 * self.absKg(g) + self.M * np.abs(self.c) * np.abs(g) + self.Mq * g * g
        s = float(np.max(scale))
        if s == 0.0:
            return math.inf
        return float(np.max(np.abs(r))) / s

    def newton_step(self, g, r):
        """Solve J dg = -r with the tridiagonal Jacobian (scipy.linalg.solve_banded)."""
        m = g.size
        ab = np.zeros((3, m))
        ab[0, 1:] = -self.A2 * self.ko
        ab[1, :] = -self.A2 * self.kd + self.Mc - 2.0 * self.Mq * g
        ab[2, :-1] = -self.A2 * self.ko
        return solve_banded((1, 1), ab, -r, check_finite=False)

    def merit(self, r):
        return float(np.sum(r * r / self.M))

    # -- eq. (6)
    def top_eigen(self):
        """Largest eigenvalue of A^2 Lap + (mu - mu_s) and its (M-normalised, positive) mode."""
        sM = np.sqrt(self.M)
        d = -self.A2 * self.kd / self.M + self.c
        e = -self.A2 * self.ko / (sM[:-1] * sM[1:])
        m = d.size
        if m == 1:
            return float(d[0]), np.array([1.0 / sM[0]]), float(abs(d[0]))
        w, v = eigh_tridiagonal(d, e, select="i", select_range=(m - 1, m - 1),
                                check_finite=False)
        y = v[:, 0]
        if np.sum(y) < 0:
            y = -y
        norm = float(np.max(np.abs(d)) + 2.0 * np.max(np.abs(e)))
        return float(w[0]), y / sM, norm

    # -- eq. (4), eq. (5)
    def g_loc(self):
        mu_u = self.mu[self.i0:self.i1]
        out = np.zeros_like(mu_u)
        pos = self.c > 0
        out[pos] = self.sqrtp_u[pos] * self.c[pos] / (self.b * mu_u[pos])
        return out

    def eq5_guess(self):
        """g = g_loc + xi^2 Lap g (eq. 5) as (M|mu - mu_s| + A^2 K) g = M|mu - mu_s| g_loc."""
        ac = self.M * np.abs(self.c)
        rhs = ac * self.g_loc()
        m = rhs.size
        ab = np.zeros((2, m))
        ab[0, 1:] = self.A2 * self.ko
        ab[1, :] = self.A2 * self.kd + ac
        try:
            return solveh_banded(ab, rhs, check_finite=False)
        except (LinAlgError, ValueError):
            return None

    def full(self, gu):
        g = np.zeros(self.n_nodes)
        g[self.i0:self.i1] = gu
        return g


def _lambda_tol(norm: float) -> float:
    """Eigenvalues below this are indistinguishable from 0 (eigh_tridiagonal round-off)."""
    return max(1e-12, 16.0 * np.finfo(float).eps * norm)


# ----------------------------------------------------------------------------- Newton


def _newton(ops: _Ops, g0: np.ndarray, tol: float, max_iter: int, damped: bool = True):
    """Newton's method on R(g) = 0 from g0 > 0.  Returns (g, residual, iterations, ok)."""
    g = np.maximum(np.asarray(g0, dtype=float), 0.0).copy()
    r = ops.residual(g)
    res = ops.backward_error(g, r)
    phi = ops.merit(r)
    step_prev = math.inf
    for it in range(1, max_iter + 1):
        if not np.all(np.isfinite(g)):
            return g, math.inf, it, False
        try:
            dg = ops.newton_step(g, r)
        except (LinAlgError, ValueError):
            return g, res, it, False
        if not np.all(np.isfinite(dg)):
            return g, res, it, False
        gmax = float(np.max(g))
        step = float(np.max(np.abs(dg)))
        if res <= tol and (step <= 1e-9 * gmax or step >= 0.5 * step_prev):
            # converged: correction below 1e-9 ||g|| or no longer contracting (round-off);
            # apply this last correction too if it does not increase the residual
            gt = g + dg
            if np.all(gt >= 0):
                rt = ops.residual(gt)
                rest = ops.backward_error(gt, rt)
                if rest <= res:
                    return gt, rest, it, gmax > 0
            return g, res, it - 1, gmax > 0
        alpha = 1.0
        accepted = False
        while alpha >= 1e-10:
            gt = g + alpha * dg
            neg = gt < 0
            if np.any(neg):
                gt[neg] = 0.1 * g[neg]  # keep g >= 0 (and > 0 where it was)
            rt = ops.residual(gt)
            phit = ops.merit(rt)
            if not damped or phit <= (1.0 - 2e-4 * alpha) * phi or (res <= tol and phit <= phi):
                accepted = True
                break
            alpha *= 0.5
        if not accepted:
            return g, res, it, False
        g, r, phi = gt, rt, phit
        res = ops.backward_error(g, r)
        step_prev = alpha * step
    return g, res, max_iter, False


def _amplitude_guess(ops: _Ops, lam: float, phi0: np.ndarray) -> np.ndarray | None:
    """eps phi0 with eps = lambda <phi0^2 w> / <b mu phi0^3 w / sqrt p> (projection on phi0)."""
    den = float(np.sum(ops.Mq * phi0 ** 3))
    if not den > 0:
        return None
    eps = lam * float(np.sum(ops.M * phi0 ** 2)) / den
    return eps * phi0


def _solve_flowing(ops: _Ops, lam: float, phi0: np.ndarray, tol: float, max_iter: int,
                   warm: np.ndarray | None):
    """Positive steady solution for lam > 0: candidates, Newton, fallbacks."""
    cands = []
    if warm is not None:
        cands.append(np.maximum(warm, 0.0))
    amp = _amplitude_guess(ops, lam, phi0)
    if amp is not None:
        cands.append(amp)
    eq5 = ops.eq5_guess()
    if eq5 is not None and np.all(np.isfinite(eq5)):
        cands.append(np.maximum(eq5, 0.0))
    scored = []
    for c in cands:
        if np.max(c) > 0:
            scored.append((ops.backward_error(c, ops.residual(c)), c))
    scored.sort(key=lambda t: t[0])
    total = 0
    # 1. damped Newton from the best candidate (then the second best)
    for _, c in scored[:2]:
        g, res, it, ok = _newton(ops, c, tol, max_iter)
        total += it
        if ok:
            return g, res, total
    # 2. undamped Newton from the constant supersolution max(g_loc): monotone convergence
    gl = ops.g_loc()
    G = float(np.max(gl))
    if warm is not None:
        G = max(G, float(np.max(warm)))
    if G > 0:
        g, res, it, ok = _newton(ops, np.full(gl.size, G), tol, 4 * max_iter, damped=False)
        total += it
        if ok:
            return g, res, total
    return None, math.inf, total


# ----------------------------------------------------------------------------- velocities


def _cumtrapz_from_end(f, h):
    """I_i = integral from x_i to x_n of f (trapezoid), I_n = 0."""
    seg = 0.5 * h * (f[1:] + f[:-1])
    out = np.zeros_like(f)
    out[:-1] = np.cumsum(seg[::-1])[::-1]
    return out


def _velocity(problem: Problem, x, gd, h):
    """Velocity profile, wall speed and v_tilde for a problem (see solve_steady)."""
    if problem.config == "chute":
        n = x.size - 1
        mid = n // 2
        v = np.zeros_like(gd)
        # right half: integral from x to W/2; left half: integral from -W/2 to x
        v[mid:] = _cumtrapz_from_end(gd[mid:], h)
        v[:mid + 1] = _cumtrapz_from_end(gd[:mid + 1][::-1], h)[::-1]
        vc = 0.5 * (_cumtrapz_from_end(gd[mid:], h)[0]
                    + _cumtrapz_from_end(gd[:mid + 1][::-1], h)[0])
        v[mid] = vc
        half = 0.5 * (problem.x1 - problem.x0)
        return v, float(vc), float(vc) / half
    if problem.geometry == "polar":
        omega = _cumtrapz_from_end(gd / x, h)  # gamma_dot = -r d omega/dr, omega(R_o) = 0
        v = x * omega
        vw = float(v[0])
        return v, vw, vw / float(x[0])
    v = _cumtrapz_from_end(gd, h)  # fixed wall at x1, driving wall at x0
    vw = float(v[0])
    return v, vw, vw / float(problem.size)


# ----------------------------------------------------------------------------- public API


def lambda_cell(problem: Problem, mu_wall: float, *, mu_s: float = MU_S, A: float = A_NL,
                grid_spacing: float = GRID_SPACING) -> float:
    """Largest growth rate lambda of eq. (6) on the discrete cell (flow iff > 0)."""
    ops = _Ops(problem, mu_wall, mu_s, B, A, grid_spacing, need_pressure=False)
    return ops.top_eigen()[0]


def _result(ops, g_u, flowing, iterations, residual, lam):
    problem = ops.problem
    x = ops.x
    g = ops.full(g_u) if g_u is not None else np.zeros_like(x)
    gd = g * ops.mu
    if flowing:
        v, vw, vt = _velocity(problem, x, gd, ops.h)
    else:
        v, vw, vt = np.zeros_like(x), 0.0, None
    return SteadyResult(x=x, g=g, gamma_dot=gd, v=v, mu=ops.mu.copy(), flowing=flowing,
                        v_wall=vw, v_tilde=vt, iterations=int(iterations),
                        residual=float(residual), lambda_cell=float(lam),
                        mu_wall=ops.mu_wall, h=ops.h)


def _solve_ops(ops: _Ops, tol: float, max_iter: int, warm: np.ndarray | None,
               allow_continuation: bool = True) -> SteadyResult:
    lam, phi0, norm = ops.top_eigen()
    if not lam > _lambda_tol(norm):
        return _result(ops, None, False, 0, 0.0, lam)
    g, res, its = _solve_flowing(ops, lam, phi0, tol, max_iter, warm)
    if g is None and allow_continuation:
        g, res, its2 = _continuation(ops, tol, max_iter)
        its += its2
    if g is None or not np.all(np.isfinite(g)) or not np.max(g) > 0:
        raise RuntimeError(
            f"NGF steady solve did not converge for {ops.problem.config} "
            f"(size {ops.problem.size}) at mu_wall = {ops.mu_wall!r} "
            f"(lambda_cell = {lam:.3e}, backward error {res:.2e}, tol {tol:.1e})")
    return _result(ops, g, True, its, res, lam)


def _continuation(ops: _Ops, tol: float, max_iter: int):
    """Continuation in mu_wall from a faster flow down to the target (last fallback)."""
    target = ops.mu_wall
    delta = max(0.1, 0.25 * target)
    warm = None
    total = 0
    levels = [target + delta * 0.5 ** k for k in range(40)] + [target]
    try:
        for mw in levels:
            ops.set_mu_wall(mw)
            lam, phi0, norm = ops.top_eigen()
            if not lam > _lambda_tol(norm):
                break
            g, res, its = _solve_flowing(ops, lam, phi0, tol, max_iter, warm)
            total += its
            if g is None:
                return None, math.inf, total
            warm = g
            if mw == target:
                return g, res, total
        return None, math.inf, total
    finally:
        ops.set_mu_wall(target)


def solve_steady(problem: Problem, mu_wall: float, *, mu_s: float = MU_S, b: float = B,
                 A: float = A_NL, grid_spacing: float = GRID_SPACING, tol: float = 1e-10,
                 max_iter: int = 100, initial_guess: np.ndarray | None = None) -> SteadyResult:
    """Steady solution of the NGF model, eqs. (2)-(3), on the finite cell ``problem``.

    mu(x) = mu_wall * problem.shape(x) (eqs. 9, 13, 17), p(x) = problem.pressure(x).  The
    discretisation, threshold test (eq. 6) and Newton solver are described in the module
    docstring.  If lambda_cell <= ~1e-12 (round-off level of the eigenvalue) no steady flow
    exists: the result has flowing=False, g = 0, v = 0 and v_tilde None.

    Velocities (gamma_dot = g mu, eq. 2, integrated with the trapezoid rule on the grid):

    * cartesian (planar_gravity, and any hand-built cartesian problem other than the chute):
      the wall at x1 is fixed, v(x) = integral_x^{x1} gamma_dot dx', v_wall = v(x0) and
      v_tilde = v_wall / problem.size (for planar_gravity the paper's
      (v_wall/ell) sqrt(m/P_wall), section 4.1).
    * polar (annular): angular velocity omega(r) = integral_r^{R_o} gamma_dot / r' dr'
      (gamma_dot = -r d omega/dr, outer wall fixed), v(r) = r omega(r), v_wall = R omega(R),
      v_tilde = v_wall / R (section 4.2).
    * chute: both walls fixed; v(x) = integral_{|x|}^{W/2} gamma_dot dx' is the speed relative
      to the walls (each half integrated from its own wall), v_wall := v(0) is the centre-line
      speed, and v_tilde := v(0) / (W/2).  The paper defines no v_tilde for the chute: this is
      the mean shear rate across a half width, in units of sqrt(P_wall/m).

    ``initial_guess`` (values on ``x``) is an optional warm start, e.g. a neighbouring solution.
    Raises RuntimeError if no positive solution can be converged (never returns garbage).
    """
    if not (math.isfinite(mu_wall) and mu_wall >= 0):
        raise ValueError(f"mu_wall must be a finite number >= 0, got {mu_wall}")
    if not tol > 0:
        raise ValueError(f"tol must be > 0, got {tol}")
    ops = _Ops(problem, mu_wall, mu_s, b, A, grid_spacing)
    warm = None
    if initial_guess is not None:
        ig = np.asarray(initial_guess, dtype=float)
        if ig.shape == (ops.n_nodes,) and np.all(np.isfinite(ig)) and np.max(ig) > 0:
            warm = ig[ops.i0:ops.i1]
    return _solve_ops(ops, tol, int(max_iter), warm)


def flow_curve(problem: Problem, mu_walls, *, mu_s: float = MU_S, b: float = B,
               A: float = A_NL, grid_spacing: float = GRID_SPACING, tol: float = 1e-10,
               max_iter: int = 100) -> list[SteadyResult]:
    """Steady solutions (:func:`solve_steady`) along a flow curve mu_wall -> v_tilde.

    The points are solved from the largest mu_wall down, each warm-started from the previous
    flowing solution (a supersolution of the next one); the list is in input order.
    """
    mws = [float(m) for m in np.atleast_1d(np.asarray(mu_walls, dtype=float))]
    order = sorted(range(len(mws)), key=lambda i: -mws[i])
    out: list[SteadyResult | None] = [None] * len(mws)
    ops = None
    warm = None
    for i in order:
        mw = mws[i]
        if not (math.isfinite(mw) and mw >= 0):
            raise ValueError(f"mu_wall must be a finite number >= 0, got {mw}")
        if ops is None:
            ops = _Ops(problem, mw, mu_s, b, A, grid_spacing)
        else:
            ops.set_mu_wall(mw)
        res = _solve_ops(ops, tol, int(max_iter), warm)
        if res.flowing:
            warm = res.g[ops.i0:ops.i1]
        out[i] = res
    return out  # type: ignore[return-value]
