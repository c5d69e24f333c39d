"""Float64 ground-state shooting for eq. (6) at lambda = 0 (modified Pruefer phase).

Used to bracket the analytic threshold conditions (12) and (16) on the right branch and,
at sizes where the special functions leave mpmath's reach, as the float64 route to the same
root (the conditions are exactly g'(wall) = 0 for the decaying solution of these ODEs).

With p = w g' (w = 1 or r) and q = (mu - mu_s)/A^2, eq. (6) at lambda = 0 is (w g')' = -w q g.
Writing g = rho sin(theta), p = k rho cos(theta) gives the phase equation

    theta' = (k / w) cos^2(theta) + (w q / k) sin^2(theta),

free of the poles of the Riccati variable g'/g.  Integrating inwards from the decaying far
field (or from the Neumann end of a finite domain), theta(x0) - pi/2 decreases strictly with
mu_wall (Sturm comparison) and passes zero once per mode: the first zero is the ground state,
so a bracket [mu_s, hi] with a sign change holds exactly the wanted root.

All sizes of a locus are integrated together as one vectorised ODE system on a coordinate
s in [0, 1] mapped to each domain, and the roots are found by a vectorised Illinois method.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.integrate import solve_ivp

from granflow.ngf.stability import DEFAULT_DECAY

# first zero of Ai'(x): Ai'(-1.018792971647471) = 0 (large-size asymptote of every locus)
AIP_ZERO = 1.0187929716474710890


def _decay_end(config, sizes, mu_w, mu_s, A, decay):
    """Far end X per size: integral of sqrt(-q) from the turning point to X equals ``decay``."""
    kinf = math.sqrt(mu_s) / A
    if config == "planar_gravity":
        xt = sizes * (mu_w / mu_s - 1.0)
        # -q = (mu_s - mu_w/(1+z/ell))/A^2 ; sample on a stretched grid beyond xt
        L = 2.0 * decay / kinf + 4.0 * np.cbrt(A * A * sizes / mu_w) + 1.0
    else:  # annular, x = r
        xt = sizes * np.sqrt(mu_w / mu_s)
        L = 2.0 * decay / kinf + 4.0 * np.cbrt(A * A * sizes / (2.0 * mu_w)) + 1.0
    ends = np.empty_like(sizes)
    for j in range(sizes.size):
        length = L[j]
        for _ in range(60):
            x = xt[j] + length * np.linspace(0.0, 1.0, 2001) ** 2
            if config == "planar_gravity":
                mq = (mu_s - mu_w[j] / (1.0 + x / sizes[j])) / A**2
            else:
                mq = (mu_s - mu_w[j] * (sizes[j] / x) ** 2) / A**2
            s = np.sqrt(np.maximum(mq, 0.0))
            cum = np.concatenate([[0.0], np.cumsum(0.5 * (s[1:] + s[:-1]) * np.diff(x))])
            if cum[-1] >= decay:
                ends[j] = np.interp(decay, cum, x)
                break
            length *= 2.0
        else:
            raise RuntimeError("far field does not decay")
    return ends


def phase_mismatch(config: str, sizes, mu_w, *, mu_s: float = 0.272, A: float = 0.90,
                   rtol: float = 1e-10, decay: float = DEFAULT_DECAY, ends=None) -> np.ndarray:
    """theta(x0) - pi/2 for each (size, mu_wall) pair: > 0 below the ground-state threshold."""
    sizes = np.atleast_1d(np.asarray(sizes, dtype=float))
    mu_w = np.broadcast_to(np.asarray(mu_w, dtype=float), sizes.shape).copy()
    n = sizes.size
    if config in ("planar_gravity", "annular"):
        polar = config == "annular"
        x0 = sizes.copy() if polar else np.zeros(n)
        X = _decay_end(config, sizes, mu_w, mu_s, A, decay) if ends is None else np.asarray(ends)
        k = math.sqrt(mu_s) / A * (x0 if polar else np.ones(n))
        if polar:
            wX = X
            mqX = (mu_s - mu_w * (sizes / X) ** 2) / A**2
        else:
            wX = np.ones(n)
            mqX = (mu_s - mu_w / (1.0 + X / sizes)) / A**2
        # decaying WKB start: g = 1, p = w g' = -w sqrt(-q)
        theta_end = np.arctan2(k, -wX * np.sqrt(np.maximum(mqX, 1e-300)))
    else:
        raise ValueError(f"shooting is not used for {config!r}")
    span = X - x0

    def rhs(s, th):
        x = x0 + s * span
        if polar:
            q = (mu_w * (sizes / x) ** 2 - mu_s) / A**2
            w = x
        else:
            q = (mu_w / (1.0 + x / sizes) - mu_s) / A**2
            w = 1.0
        c = np.cos(th)
        sn = np.sin(th)
        return span * ((k / w) * c * c + (w * q / k) * sn * sn)

    sol = solve_ivp(rhs, (1.0, 0.0), theta_end, method="DOP853", rtol=rtol,
                    atol=rtol * 1e-2)
    if not sol.success:
        raise RuntimeError(f"phase integration failed: {sol.message}")
    return sol.y[:, -1] - 0.5 * math.pi


def initial_delta(config: str, sizes, mu_s: float, A: float) -> np.ndarray:
    """Rough mu_wall - mu_s at the threshold (large-size Airy asymptote, any size order-right).

    Near the wall every mu-field is locally linear, mu ~ mu_wall (1 - x / L_eff), and a linear
    mu-field with a Neumann wall has its ground state at mu_wall - mu_s = |a'_1| (A mu_s/L)^(2/3)
    (x = (A^2 L / mu)^(1/3) t turns A^2 g'' + (delta - mu x / L) g = 0 into Airy's equation in
    t - delta (L / (A mu))^(2/3); Ai'(-|a'_1|) = 0 at the wall.  A, not A^2: the error would
    leave a factor A^(2/3) in the limit).  L_eff = ell (eq. 9), R/2 (eq. 13), W/2 (eq. 17).
    """
    sizes = np.asarray(sizes, dtype=float)
    leff = {"planar_gravity": sizes, "annular": 0.5 * sizes}[config]
    return AIP_ZERO * (A * mu_s / leff) ** (2.0 / 3.0)


def shooting_threshold(config: str, sizes, *, mu_s: float = 0.272, A: float = 0.90,
                       rtol: float = 1e-12, brackets: bool = False, ode_rtol: float = 1e-11):
    """Ground-state flow threshold mu_wall for each size, by the phase condition.

    Returns an array of mu_wall (and, with ``brackets``, the final (lo, hi) arrays).  The
    unknown is delta = mu_wall - mu_s, so relative accuracy holds as the root nears mu_s.
    """
    sizes = np.atleast_1d(np.asarray(sizes, dtype=float))
    tol_ode = ode_rtol

    def f(delta, ends=None):
        return phase_mismatch(config, sizes, mu_s + delta, mu_s=mu_s, A=A, rtol=tol_ode,
                              ends=ends)

    d0 = initial_delta(config, sizes, mu_s, A)
    lo = np.zeros_like(d0)
    hi = 2.0 * d0
    f_hi = f(hi)
    for _ in range(80):
        bad = f_hi >= 0
        if not bad.any():
            break
        lo = np.where(bad, hi, lo)
        hi = np.where(bad, 2.0 * hi, hi)
        f_hi = f(hi)
    else:
        raise RuntimeError("could not bracket the flow threshold")
    # tighten from below (the phase at delta = 0 is finite; a lower bracket near the root
    # speeds up the Illinois iteration)
    trial = 0.25 * hi
    f_tr = f(trial)
    below = f_tr > 0
    lo = np.where(below & (trial > lo), trial, lo)
    hi = np.where(~below, trial, hi)
    f_hi = np.where(~below, f_tr, f_hi)

    ends = _decay_end(config, sizes, mu_s + hi, mu_s, A, DEFAULT_DECAY)
    f_lo, f_hi = f(lo, ends), f(hi, ends)
    side = np.zeros(sizes.size, dtype=int)
    for _ in range(100):
        c = hi - f_hi * (hi - lo) / (f_hi - f_lo)
        c = np.where((c > lo) & (c < hi), c, 0.5 * (lo + hi))
        f_c = f(c, ends)
        pos = f_c > 0
        lo = np.where(pos, c, lo)
        f_lo = np.where(pos, f_c, f_lo)
        hi = np.where(~pos, c, hi)
        f_hi = np.where(~pos, f_c, f_hi)
        # Illinois: halve the retained end's value when the same side is kept twice
        f_hi = np.where(pos & (side == 1), 0.5 * f_hi, f_hi)
        f_lo = np.where(~pos & (side == -1), 0.5 * f_lo, f_lo)
        side = np.where(pos, 1, -1)
        if np.all(hi - lo <= rtol * hi + 1e-300) or np.all(np.abs(f_c) < 1e-13):
            break
    root = np.where(np.abs(f_lo) < np.abs(f_hi), lo, hi)
    root = mu_s + np.where(np.abs(f_c) < np.minimum(np.abs(f_lo), np.abs(f_hi)), c, root)
    if brackets:
        return root, mu_s + lo, mu_s + hi
    return root
