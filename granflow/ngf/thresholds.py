"""Analytic NGF flow thresholds, eqs. (8), (12), (16), (19), and the numerical cross-check.

Each function returns the smallest mu_wall > mu_s at which the g = 0 state of eq. (6) loses
stability (lambda = 0), for any size (grain diameters d = 1):

* inclined plane, eq. (8), closed form:   tan(theta) = mu_s + (pi A / (2 H))^2
* planar shear with gravity, eq. (12), corrected (docs/ngf.md, errata):
      (sqrt(mu_s) ell/A - alpha) W_{alpha,1/2}(z0) - W_{alpha+1,1/2}(z0) = 0,
      z0 = 2 sqrt(mu_s) ell / A,  alpha = mu_wall ell / (2 sqrt(mu_s) A)
  (the printed alpha drops ell); this form is entire in mu_wall, so it has no poles.
* annular shear, eq. (16):   K'_{i alpha}(sqrt(mu_s) R / A) = 0,  alpha = sqrt(mu_wall) R / A,
  with K'_{i a}(x) = -Re K_{1 + i a}(x) (both K_{ia -+ 1} are complex conjugates).
* vertical chute, eq. (19), divided by Bi'(a) > 0 (no pole next to the root):
      [Ai'(a)/Bi'(a)] Bi'(b) - Ai'(b) = 0,  a = mu_s / s, b = (mu_s - mu_wall) / s,
      s = (2 A mu_wall / W)^(2/3); Ai'(a)/Bi'(a) = exp(-2 zeta) Aie'(a)/Bie'(a) with the
  scaled Airy functions, so nothing overflows at any W.

Robustness ("the right root"):
* Planar and annular: the conditions are bracketed on the ground-state branch by the float64
  phase shooting of :mod:`granflow.ngf.shooting` (a unique, sign-changing bracket), then the
  special-function condition is solved with mpmath inside that bracket.  Where mpmath's
  series stop converging or turn slow (ell/d, R/d above ``MPMATH_LIMIT``) the shooting root
  itself is returned: it is the root of the same ODE (11) / (15) to ~1e-12.
* Chute: float64 Airy functions are enough everywhere (scaled at a, asymptotic forms for
  b < -1e4 where scipy's airy turns NaN); the first sign change of the
  entire condition above mu_s is found by a geometric scan in mu_wall - mu_s (mode thresholds
  differ by factors > 3, the scan step is 1.15) and refined by Brent's method.

The independent numerical route (``method="numerical"``) is the finite-difference
eigenproblem of :mod:`granflow.ngf.stability`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import mpmath as mp
import numpy as np
from scipy.optimize import brentq
from scipy.special import airy, airye, hyperu

from granflow.ngf.fields import CONFIGS, check_config, check_size, threshold_problem
from granflow.ngf.shooting import shooting_threshold
from granflow.ngf.stability import numerical_threshold

MU_S = 0.272
B = 1.168
A_NL = 0.90

METHODS = ("analytic", "numerical")

#: largest size for which the mpmath special functions are used (beyond: shooting root)
MPMATH_LIMIT = {"planar_gravity": 400.0, "annular": 800.0}
#: working precision (decimal digits) of the mpmath evaluations
MPMATH_DPS = 30


@dataclass(frozen=True)
class Threshold:
    config: str
    size: float
    mu_wall: float
    method: str
    route: str       # closed-form | mpmath | scipy | shooting | finite-difference


def _check_params(mu_s: float, A: float) -> None:
    if not (math.isfinite(mu_s) and mu_s > 0):
        raise ValueError(f"mu_s must be a finite number > 0, got {mu_s}")
    if not (math.isfinite(A) and A > 0):
        raise ValueError(f"A must be a finite number > 0, got {A}")


# --------------------------------------------------------------------------- conditions
def inclined_threshold(H: float, mu_s: float = MU_S, A: float = A_NL) -> float:
    """Eq. (8) solved for tan(theta): H/d = (pi/2) A / sqrt(tan(theta) - mu_s)."""
    return mu_s + (0.5 * math.pi * A / H) ** 2


def planar_gravity_condition(mu_wall, ell, mu_s=MU_S, A=A_NL, dps: int = MPMATH_DPS):
    """Left side of the corrected eq. (12) (an mpf; its sign is what matters)."""
    with mp.workdps(dps):
        mu_wall, ell, mu_s, A = (mp.mpf(v) for v in (mu_wall, ell, mu_s, A))
        z0 = 2 * mp.sqrt(mu_s) * ell / A
        alpha = mu_wall * ell / (2 * mp.sqrt(mu_s) * A)
        return (z0 / 2 - alpha) * mp.whitw(alpha, 0.5, z0) - mp.whitw(alpha + 1, 0.5, z0)


#: below this ell/d scipy's float64 confluent U is accurate (~1e-13) near the threshold and
#: ~20x faster than mpmath; above it hyperu loses accuracy and returns NaN from ell/d ~ 40
SCIPY_WHITTAKER_LIMIT = 20.0


def planar_gravity_condition_f64(mu_wall, ell, mu_s=MU_S, A=A_NL):
    """Eq. (12) in float64 through W_{k,1/2}(z) = e^{-z/2} z U(1 - k, 2, z) (scipy ``hyperu``).

    Valid for small ell/d only (see SCIPY_WHITTAKER_LIMIT); returns NaN where scipy fails.
    """
    z0 = 2.0 * math.sqrt(mu_s) * ell / A
    alpha = np.asarray(mu_wall, dtype=float) * ell / (2.0 * math.sqrt(mu_s) * A)
    pref = math.exp(-0.5 * z0) * z0
    w0 = pref * hyperu(1.0 - alpha, 2.0, z0)
    w1 = pref * hyperu(-alpha, 2.0, z0)
    return (0.5 * z0 - alpha) * w0 - w1


def annular_condition(mu_wall, R, mu_s=MU_S, A=A_NL, dps: int = MPMATH_DPS):
    """K'_{i alpha}(x) of eq. (16) = -Re K_{1 + i alpha}(x), x = sqrt(mu_s) R/A."""
    with mp.workdps(dps):
        mu_wall, R, mu_s, A = (mp.mpf(v) for v in (mu_wall, R, mu_s, A))
        x = mp.sqrt(mu_s) * R / A
        alpha = mp.sqrt(mu_wall) * R / A
        return -mp.re(mp.besselk(1 + 1j * alpha, x))


#: beyond this a, Ai'(a)/Bi'(a) < exp(-2 (2/3) 1000^1.5) underflows to 0 in float64
_AIRY_RATIO_MAX = 1.0e3
#: below b = -this, Ai'(b), Bi'(b) from their asymptotic expansions (DLMF section 9.7(ii))
_AIRY_ASYM_MIN = 1.0e4


def _airy_prime_negative(x):
    """Ai'(-x), Bi'(-x) for x >= 1e4 to two terms (omitted term ~ 1e-12 relative).

    zeta = (2/3) x^1.5, v_1 = -7/72:
      Ai'(-x) ~ x^(1/4)/sqrt(pi) [sin(zeta - pi/4) - cos(zeta - pi/4) v_1/zeta]
      Bi'(-x) ~ x^(1/4)/sqrt(pi) [cos(zeta - pi/4) + sin(zeta - pi/4) v_1/zeta]
    (the phase of float64 zeta is only good to ~1e-16 zeta: that limit is the argument's own).
    """
    zeta = (2.0 / 3.0) * x**1.5
    ph = zeta - 0.25 * math.pi
    sn, cs = np.sin(ph), np.cos(ph)
    v1 = -7.0 / 72.0
    pre = x**0.25 / math.sqrt(math.pi)
    return pre * (sn - cs * v1 / zeta), pre * (cs + sn * v1 / zeta)


def chute_condition(mu_wall, W, mu_s=MU_S, A=A_NL):
    """Eq. (19) divided by Bi'(a) > 0, in float64 (vectorised over mu_wall and W).

    Finite for every mu_wall > 0 and W/d > 0: scaled Airy functions at a, asymptotic Ai', Bi'
    where b < -1e4 (checked against scipy in tests/test_ngf_thresholds.py).
    """
    mu_wall = np.asarray(mu_wall, dtype=float)
    W = np.asarray(W, dtype=float)
    s = (2.0 * A * mu_wall / W) ** (2.0 / 3.0)
    a = mu_s / s
    b = (mu_s - mu_wall) / s
    # Ai'(a)/Bi'(a) = exp(-2 zeta) Aie'(a)/Bie'(a) underflows harmlessly to 0 from a ~ 70 on;
    # scipy's airye itself returns NaN above a ~ 1.5e6 (W/d ~ 1e10), so it is only called
    # where the ratio is representable (a <= _AIRY_RATIO_MAX) and the ratio is 0 beyond.
    big = a > _AIRY_RATIO_MAX
    a_c = np.where(big, 1.0, a)
    _, eaip, _, ebip = airye(a_c)
    zeta = (2.0 / 3.0) * a_c**1.5
    ratio = np.where(big, 0.0, np.exp(-2.0 * zeta) * (eaip / ebip))
    # b < 0 above mu_s: oscillatory, O(|b|^1/4).  scipy's airy returns NaN below b ~ -1e6
    # (high modes, or any mu_wall once W/d >~ 1e10): use the asymptotic forms there.
    far = b < -_AIRY_ASYM_MIN
    _, aip_b, _, bip_b = airy(np.where(far, -1.0, b))
    if np.any(far):
        aip_f, bip_f = _airy_prime_negative(-b[far])
        aip_b = np.asarray(aip_b).copy()
        bip_b = np.asarray(bip_b).copy()
        aip_b[far], bip_b[far] = aip_f, bip_f
    return ratio * bip_b - aip_b


# --------------------------------------------------------------------------- roots
def _polish(cond, root: float, mu_s: float) -> float:
    """Root of ``cond`` near the shooting root, in delta = mu_wall - mu_s; sign change checked."""
    delta = root - mu_s
    for eps in (1e-7, 1e-5, 1e-3):
        lo, hi = delta * (1 - eps), delta * (1 + eps)
        f_lo, f_hi = cond(mu_s + lo), cond(mu_s + hi)
        if f_lo * f_hi < 0:
            # the bracket is tiny: the secant through its ends is the root to O(eps^2)
            c = lo - f_lo * (hi - lo) / (f_hi - f_lo)
            if eps <= 1e-7:
                return float(mu_s + c)
            # the mpf condition can be far outside float64's range (K_{i alpha} ~
            # exp(-pi alpha / 2) is ~1e-329 at R/d = 800; W_{alpha,1/2} ~ 1e190 at ell/d = 400):
            # scale it by |f_lo| before converting, or brentq sees 0 or inf, not a sign
            scale = abs(f_lo)
            return float(mu_s + brentq(lambda d: float(cond(mu_s + d) / scale), lo, hi,
                                       xtol=1e-300, rtol=1e-14))
    raise RuntimeError("special-function condition has no root next to the ground-state root")


def _chute_roots(W: np.ndarray, mu_s: float, A: float) -> np.ndarray:
    factor = 1.15
    deltas = mu_s * 1e-14 * factor ** np.arange(0, 400)   # 1e-14 mu_s ... ~2e10 mu_s
    out = np.empty(W.size)
    for j, w in enumerate(W):
        f = chute_condition(mu_s + deltas, w, mu_s, A)
        sign_change = np.nonzero(np.sign(f[:-1]) * np.sign(f[1:]) < 0)[0]
        if sign_change.size == 0:
            raise RuntimeError(f"no chute threshold found for W/d = {w}")
        i = sign_change[0]
        d = brentq(lambda x: float(chute_condition(mu_s + x, w, mu_s, A)), deltas[i],
                   deltas[i + 1], xtol=1e-300, rtol=1e-15)
        out[j] = mu_s + d
    return out


def threshold_locus(config: str, sizes, *, mu_s: float = MU_S, A: float = A_NL,
                    method: str = "analytic") -> list[Threshold]:
    """Flow thresholds for many sizes (vectorised where the method allows)."""
    check_config(config)
    _check_params(mu_s, A)
    if method not in METHODS:
        raise ValueError(f"unknown method {method!r}; allowed: {', '.join(METHODS)}")
    sizes = [check_size(config, s) for s in np.atleast_1d(sizes)]
    arr = np.asarray(sizes, dtype=float)
    if method == "numerical":
        return [Threshold(config, s, numerical_threshold(threshold_problem(config, s), mu_s=mu_s,
                                                         A=A), method, "finite-difference")
                for s in sizes]
    if config == "inclined":
        return [Threshold(config, s, inclined_threshold(s, mu_s, A), method, "closed-form")
                for s in sizes]
    if config == "chute":
        roots = _chute_roots(arr, mu_s, A)
        return [Threshold(config, s, float(r), method, "scipy") for s, r in zip(sizes, roots)]
    # sizes the special functions will polish need only a bracket-grade shooting root
    # (relative 1e-9 in mu_wall - mu_s: the polish window is 1e-7); the others are final
    polish = arr <= MPMATH_LIMIT[config]
    roots = np.empty_like(arr)
    if polish.any():
        roots[polish] = shooting_threshold(config, arr[polish], mu_s=mu_s, A=A, rtol=1e-10,
                                           ode_rtol=1e-9)
    if (~polish).any():
        roots[~polish] = shooting_threshold(config, arr[~polish], mu_s=mu_s, A=A)
    cond = planar_gravity_condition if config == "planar_gravity" else annular_condition
    out = []
    for s, r in zip(sizes, roots):
        if config == "planar_gravity" and s <= SCIPY_WHITTAKER_LIMIT:
            try:
                m = _polish(lambda mw, s=s: planar_gravity_condition_f64(mw, s, mu_s, A),
                            float(r), mu_s)
                if math.isfinite(m):
                    out.append(Threshold(config, s, m, method, "scipy"))
                    continue
            except RuntimeError:
                pass  # no clean float64 sign change: use mpmath below
        if s <= MPMATH_LIMIT[config]:
            try:
                m = _polish(lambda mw, s=s: cond(mw, s, mu_s, A), float(r), mu_s)
            except mp.libmp.NoConvergence:
                # mpmath's hypergeometric series gave up: the shooting root solves the same ODE
                out.append(Threshold(config, s, float(r), method, "shooting"))
                continue
            out.append(Threshold(config, s, m, method, "mpmath"))
        else:
            out.append(Threshold(config, s, float(r), method, "shooting"))
    return out


def threshold(config: str, size: float, *, mu_s: float = MU_S, A: float = A_NL,
              method: str = "analytic") -> float:
    """Smallest mu_wall > mu_s at the flow threshold of ``config`` at ``size`` (H, ell, R or W / d)."""
    return threshold_locus(config, [size], mu_s=mu_s, A=A, method=method)[0].mu_wall


__all__ = ["CONFIGS", "METHODS", "Threshold", "threshold", "threshold_locus",
           "inclined_threshold", "planar_gravity_condition", "annular_condition",
           "chute_condition", "MU_S", "B", "A_NL"]
