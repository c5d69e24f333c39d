"""NGF flow thresholds: granflow.ngf.thresholds, .shooting and .stability.

The flow threshold is the smallest mu_wall > mu_s at which the g = 0 state of eq. (6) loses
stability (lambda = 0): eq. (8) inclined plane, (12) planar shear with gravity (corrected alpha,
docs/ngf.md), (16) annular shear, (19) vertical chute.  Two independent routes
are compared throughout: the analytic one (closed form / special functions / phase shooting)
and the finite-volume eigenproblem of eq. (6) (``method="numerical"``).

Sections follow the brief: 1 agreement at the paper's sizes, 2 the printed conditions and the
right (smallest) root, 3 independent physics limits, 4 convergence of the numerical method,
5 hard / extreme inputs, 6 shooting vs numerical beyond the paper's sizes.
"""

from __future__ import annotations

import math

import mpmath as mp
import numpy as np
import pytest
from scipy.optimize import brentq
from scipy.special import airy

from granflow.ngf import thresholds as th
from granflow.ngf.fields import threshold_problem
from granflow.ngf.shooting import AIP_ZERO, phase_mismatch, shooting_threshold
from granflow.ngf.stability import DEFAULT_DECAY, growth_rate, numerical_threshold

MU_S, A = th.MU_S, th.A_NL

#: the sizes of the paper: H/d (section 3, ref. 24), ell/d (Fig. 2), R/d (Fig. 3), W/d (Fig. 4)
PAPER = {
    "inclined": [5.0, 10.0, 20.0, 40.0],
    "planar_gravity": [11.75, 23.5, 47.0, 93.5],
    "annular": [11.0, 26.0, 51.0, 101.0],
    "chute": [10.0, 20.0, 30.0, 40.0, 60.0],
}
PAPER_CASES = [(c, s) for c, sizes in PAPER.items() for s in sizes]

CONDITIONS = {
    "planar_gravity": th.planar_gravity_condition,
    "annular": th.annular_condition,
    "chute": th.chute_condition,
}
#: length over which mu falls linearly at the wall: mu ~ mu_wall (1 - x / L_eff), eqs. (9), (13), (17)
L_EFF = {"planar_gravity": lambda s: s, "annular": lambda s: 0.5 * s, "chute": lambda s: 0.5 * s}

#: log-spaced sizes for the robustness sweep (section 5)
SWEEP = [1.0, 3.0, 10.0, 30.0, 100.0, 300.0, 1e3, 3e3, 1e4, 3e4, 1e5]


def sgn(v) -> int:
    """Sign of an mpf (which may lie far outside float64's range) or of a float / 0-d array."""
    return int(mp.sign(v if isinstance(v, mp.mpf) else mp.mpf(float(v))))


def delta_rel(a: float, b: float, mu_s: float = MU_S) -> float:
    """|a - b| relative to the size effect b - mu_s (stricter than relative to b)."""
    return abs(a - b) / (b - mu_s)


def cond_of(config, mu_s=MU_S, A_=A):
    c = CONDITIONS[config]
    return lambda mw, s: c(mw, s, mu_s, A_)


def airy_asymptote(config: str, size: float, mu_s: float = MU_S, A_: float = A) -> float:
    """Large-size limit of mu_wall - mu_s: a linear mu-field at a Neumann wall.

    A^2 g'' + (delta - mu_s x / L) g = 0 with x = (A^2 L / mu_s)^(1/3) t is Airy's equation in
    t - delta (L / (A mu_s))^(2/3); g'(0) = 0 at the ground state gives
    delta = |a'_1| (A mu_s / L_eff)^(2/3), with Ai'(-|a'_1|) = 0.
    """
    return AIP_ZERO * (A_ * mu_s / L_EFF[config](size)) ** (2.0 / 3.0)


# =========================================================================== 1. agreement
@pytest.mark.parametrize("config,size", PAPER_CASES)
def test_analytic_matches_numerical_at_paper_sizes(config, size):
    ana = th.threshold_locus(config, [size])[0]
    num = th.threshold_locus(config, [size], method="numerical")[0]
    expected_route = {"inclined": "closed-form", "chute": "scipy"}.get(config, "mpmath")
    if config == "planar_gravity" and size <= th.SCIPY_WHITTAKER_LIMIT:
        expected_route = "scipy"                # float64 U(1 - alpha, 2, z), checked below
    assert ana.route == expected_route          # the special-function path is what is tested
    assert num.route == "finite-difference"
    assert (ana.config, ana.size, ana.method) == (config, size, "analytic")
    assert MU_S < ana.mu_wall < 1.0
    assert abs(ana.mu_wall - num.mu_wall) / ana.mu_wall < 1e-6
    # stronger: relative to the size effect mu_wall - mu_s itself
    assert delta_rel(num.mu_wall, ana.mu_wall) < 1e-6


@pytest.mark.parametrize("mu_s,A_", [(0.35, 0.6), (0.5, 1.5)])
@pytest.mark.parametrize("config", list(PAPER))
def test_analytic_matches_numerical_other_parameters(config, mu_s, A_):
    sizes = PAPER[config] if (mu_s, A_) == (0.35, 0.6) else PAPER[config][::3]
    ana = th.threshold_locus(config, sizes, mu_s=mu_s, A=A_)
    num = th.threshold_locus(config, sizes, mu_s=mu_s, A=A_, method="numerical")
    for a, n in zip(ana, num):
        assert a.mu_wall > mu_s
        assert abs(a.mu_wall - n.mu_wall) / a.mu_wall < 1e-6
        assert delta_rel(n.mu_wall, a.mu_wall, mu_s) < 1e-6


@pytest.mark.parametrize("config", list(PAPER))
def test_only_size_over_A_matters(config):
    """A^2 g'' + (mu - mu_s) g = 0: rescaling x by A leaves mu_wall a function of size/A only."""
    for size in (3.0, PAPER[config][1]):
        a = th.threshold(config, size, A=0.45)
        b = th.threshold(config, 2.0 * size, A=0.90)
        assert delta_rel(a, b) < 1e-9


@pytest.mark.parametrize("config", ["planar_gravity", "annular", "chute"])
def test_locus_vectorised_equals_one_by_one(config):
    sizes = [11.0, 2.0, 500.0, 60.0, 1e4]            # unsorted, across the MPMATH_LIMIT switch
    loc = th.threshold_locus(config, sizes)
    assert [t.size for t in loc] == sizes
    for t in loc:
        assert delta_rel(t.mu_wall, th.threshold(config, t.size)) < 1e-8


# =========================================================================== 2. conditions
@pytest.mark.parametrize("config,size", [c for c in PAPER_CASES if c[0] != "inclined"])
def test_roots_satisfy_printed_conditions(config, size):
    cond = cond_of(config)
    r = th.threshold(config, size)
    below, above = cond(r * (1 - 1e-8), size), cond(r * (1 + 1e-8), size)
    assert sgn(below) * sgn(above) == -1


SCAN_CASES = [("planar_gravity", 1.0), ("planar_gravity", 11.75), ("planar_gravity", 93.5),
              ("planar_gravity", 300.0), ("annular", 1.0), ("annular", 11.0),
              ("annular", 101.0), ("annular", 800.0), ("chute", 1.0), ("chute", 10.0),
              ("chute", 60.0), ("chute", 1e3), ("chute", 1e5)]


@pytest.mark.parametrize("config,size", SCAN_CASES)
def test_root_is_the_smallest_above_mu_s(config, size):
    """On [mu_s, root (1 + 1e-8)] the condition changes sign exactly once: at the root.

    The grid is geometric in mu_wall - mu_s from 1e-8 of the size effect (the region next to
    mu_s) and linear up to 1e-6 below the root; the chute's float64 condition gets a much finer
    grid.  The forms used are entire in mu_wall (no poles), so every sign change is a root.
    """
    cond = cond_of(config)
    r = th.threshold(config, size)
    d = r - MU_S
    n = 20000 if config == "chute" else 45
    frac = np.concatenate([np.geomspace(1e-8, 0.9, n), np.linspace(0.9, 1 - 1e-6, n)[1:],
                           [1 + 1e-8]])
    grid = MU_S + d * frac
    if config == "chute":
        signs = np.sign(cond(grid, size))
    else:
        signs = np.array([sgn(cond(m, size)) for m in grid])
    assert np.all(signs != 0)
    changes = np.nonzero(signs[1:] != signs[:-1])[0]
    assert changes.tolist() == [grid.size - 2]


def _printed_eq12(mu_wall, ell, mu_s=MU_S, A_=A):
    """Eq. (12) exactly as printed: alpha = mu_wall / (2 sqrt(mu_s) A d), no ell (the typo)."""
    z0 = 2 * mp.sqrt(mu_s) * ell / A_
    alpha = mp.mpf(mu_wall) / (2 * mp.sqrt(mu_s) * A_)
    return (z0 / 2 - alpha) * mp.whitw(alpha, 0.5, z0) - mp.whitw(alpha + 1, 0.5, z0)


def test_printed_eq12_alpha_is_wrong():
    """Errata: the printed alpha gives no root near the physical threshold, only nonsense ones.

    The first "root" of the printed form lies at mu_wall ~ 4 (ell/d = 11.75) to ~27
    (ell/d = 93.5): far above the numerical threshold (0.29-0.35), and growing with ell, the
    opposite of the size effect.  The corrected alpha = mu_wall ell / (2 sqrt(mu_s) A d)
    reproduces the numerical threshold (test_analytic_matches_numerical_at_paper_sizes).
    """
    first = []
    for ell in (11.75, 93.5):
        num = th.threshold("planar_gravity", ell, method="numerical")
        fine = np.linspace(MU_S * (1 + 1e-9), 2.0, 120)
        s_fine = [sgn(_printed_eq12(m, ell)) for m in fine]
        assert len(set(s_fine)) == 1                  # no printed root anywhere in (mu_s, 2]
        coarse = np.arange(2.0, 60.0, 0.25)
        s_c = [sgn(_printed_eq12(m, ell)) for m in coarse]
        i = next(k for k in range(len(coarse) - 1) if s_c[k] != s_c[k + 1])
        root = brentq(lambda m: float(mp.sign(_printed_eq12(m, ell))), coarse[i], coarse[i + 1],
                      xtol=1e-6)
        assert root > 10 * num
        first.append(root)
    assert first[1] > first[0]                        # grows with ell: unphysical


# =========================================================================== 3. physics
@pytest.mark.parametrize("mu_s,A_", [(MU_S, A), (0.35, 0.6)])
def test_inclined_closed_form_vs_numerical(mu_s, A_):
    """Eq. (8): H/d = (pi/2) A / sqrt(tan(theta) - mu_s), Neumann at the surface, g = 0 at the base."""
    for H in (0.5, 1.0, 5.0, 10.0, 20.0, 40.0, 100.0):
        closed = th.inclined_threshold(H, mu_s, A_)
        assert math.isclose(0.5 * math.pi * A_ / math.sqrt(closed - mu_s), H, rel_tol=1e-12)
        num = th.threshold("inclined", H, mu_s=mu_s, A=A_, method="numerical")
        assert delta_rel(num, closed, mu_s) < 1e-7


GROWTH_CASES = [("inclined", 10.0), ("inclined", 40.0), ("planar_gravity", 11.75),
                ("planar_gravity", 93.5), ("annular", 11.0), ("annular", 101.0),
                ("chute", 10.0), ("chute", 60.0)]


@pytest.mark.parametrize("config,size", GROWTH_CASES)
def test_growth_rate_changes_sign_at_threshold(config, size):
    """lambda(mu_wall) of eq. (6): < 0 below the threshold (no flow), > 0 above, increasing."""
    p = threshold_problem(config, size)
    r = th.threshold(config, size)
    d = r - MU_S
    fracs = [1e-6, 0.3, 0.9, 0.999, 1.001, 1.1, 3.0]
    lam = [growth_rate(p, MU_S + d * f) for f in fracs]
    assert all(v < 0 for v in lam[:4]) and all(v > 0 for v in lam[4:])
    assert np.all(np.diff(lam) > 0)
    assert abs(growth_rate(p, r)) < 1e-3 * min(abs(lam[3]), abs(lam[4]))


@pytest.mark.parametrize("config", ["planar_gravity", "annular", "chute"])
def test_large_size_airy_asymptote(config):
    """mu_wall -> mu_s as |a'_1| (A mu_s / L_eff)^(2/3), relative error -> 0 like L^(-2/3).

    Note: the asymptote has A^(2/3), not (A^2)^(2/3); with A^2 the ratio would tend to
    A^(-2/3) = 1.073 (A = 0.9), which the last assertion rules out.
    """
    sizes = [1e3, 1e4, 1e5, 1e7, 1e9]
    errs = []
    for s in sizes:
        r = th.threshold(config, s)
        assert r > MU_S
        errs.append((r - MU_S) / airy_asymptote(config, s) - 1.0)
    errs = np.abs(errs)
    assert np.all(np.diff(errs) < 0)                   # strictly improving with size
    assert errs[2] < 2e-3 and errs[-1] < 1e-5
    # the first correction is O((A/L)^(2/3)): a decade in L shrinks it by ~10^(-2/3) = 0.215
    rates = errs[1:3] / errs[0:2]
    assert np.all((rates > 0.15) & (rates < 0.3))
    # with a different A the same limit holds (fixes the exponent of A in the asymptote)
    r = th.threshold(config, 1e5, A=0.6)
    assert abs((r - MU_S) / airy_asymptote(config, 1e5, A_=0.6) - 1.0) < 2e-3
    wrong = AIP_ZERO * (A * A * MU_S / L_EFF[config](1e9)) ** (2.0 / 3.0)
    assert abs((th.threshold(config, 1e9) - MU_S) / wrong - A ** (-2.0 / 3.0)) < 1e-4


@pytest.mark.parametrize("config", list(PAPER))
def test_small_size_limit(config):
    """Shrinking the system strengthens it: finite and strictly increasing down to size 0.01."""
    sizes = [1.0, 0.3, 0.1, 0.03, 0.01]
    roots = [th.threshold(config, s) for s in sizes]
    assert all(math.isfinite(r) and r > MU_S for r in roots)
    assert np.all(np.diff(roots) > 0)
    for s, r in zip(sizes[:2], roots[:2]):     # small-size end checked against eq. (6) itself
        assert delta_rel(th.threshold(config, s, method="numerical"), r) < 1e-6
    if config == "inclined":
        assert math.isclose(roots[-1] - MU_S, (0.5 * math.pi * A / 0.01) ** 2, rel_tol=1e-12)
    if config == "chute":
        # Neumann at both ends: as W -> 0 the ground state is flat and the mean of
        # mu - mu_s over the chute vanishes: mu_wall / 2 = mu_s, approached as W^2
        gap = [2 * MU_S - r for r in roots]
        assert all(g > 0 for g in gap) and gap[-1] < 1e-6
        assert 80 < gap[2] / gap[4] < 120


# =========================================================================== 4. convergence
CONV_CASES = [("inclined", 10.0), ("planar_gravity", 23.5), ("annular", 26.0), ("chute", 20.0)]


@pytest.mark.parametrize("config,size", CONV_CASES)
def test_numerical_convergence_order(config, size):
    """At the analytic root lambda = 0 exactly, so lambda(h) is the discretisation error."""
    p = threshold_problem(config, size)
    r = th.threshold(config, size)
    hs = (0.2, 0.1, 0.05)
    plain = [growth_rate(p, r, h=h, richardson=False) for h in hs]
    order = math.log2((plain[0] - plain[1]) / (plain[1] - plain[2]))
    assert order > 1.9 and order < 2.1
    ratio_order = math.log2(plain[1] / plain[2])
    assert ratio_order > 1.9 and ratio_order < 2.1
    rich = [growth_rate(p, r, h=h) for h in hs[:2]]
    for h_, pl, ri in zip(hs, plain, rich):
        assert abs(ri) < 1e-2 * abs(pl)                # Richardson removes the h^2 term
    assert math.log2(abs(rich[0] / rich[1])) > 3.5     # and leaves O(h^4)
    assert delta_rel(numerical_threshold(p, h=0.2), r) < 1e-6


@pytest.mark.parametrize("config,size", [("planar_gravity", 11.75), ("planar_gravity", 93.5),
                                         ("annular", 11.0), ("annular", 101.0)])
def test_truncation_of_semi_infinite_domains(config, size):
    p = threshold_problem(config, size)
    base = numerical_threshold(p, h=0.1)
    doubled = numerical_threshold(p, h=0.1, decay=2 * DEFAULT_DECAY)
    assert abs(doubled - base) / base < 1e-10
    # the criterion is live: cutting the far field short (exp(-2)) does move the root
    short = numerical_threshold(p, h=0.1, decay=2.0)
    assert abs(short - base) / base > 1e-8
    # the shooting's far-field start obeys the same criterion
    r = th.threshold(config, size)
    f1 = phase_mismatch(config, [size], r, decay=DEFAULT_DECAY)[0]
    f2 = phase_mismatch(config, [size], r, decay=2 * DEFAULT_DECAY)[0]
    assert abs(f1) < 1e-9 and abs(f2 - f1) < 1e-9


# =========================================================================== 5. hard cases
@pytest.mark.parametrize("config", list(PAPER))
def test_sweep_sizes_1_to_1e5(config):
    roots = []
    for s in SWEEP:
        t = th.threshold_locus(config, [s])[0]
        assert math.isfinite(t.mu_wall) and t.mu_wall > MU_S
        roots.append(t.mu_wall)
    assert np.all(np.diff(roots) < 0)
    if config != "inclined":
        # the Airy limit is approached monotonically from above the asymptote's shape
        ratios = [(r - MU_S) / airy_asymptote(config, s) for s, r in zip(SWEEP, roots)]
        assert abs(ratios[-1] - 1) < 2e-3
    vec = th.threshold_locus(config, SWEEP)             # all at once (vectorised routes)
    assert all(delta_rel(v.mu_wall, r) < 1e-8 for v, r in zip(vec, roots))


def test_inclined_near_mu_s():
    """H/d = 1e5: mu_wall = mu_s + 2e-10; the size effect is right to float64 resolution."""
    H = 1e5
    r = th.threshold("inclined", H)
    exact = (0.5 * math.pi * A / H) ** 2
    assert 0 < r - MU_S < 1e-6
    assert abs((r - MU_S) - exact) <= math.ulp(MU_S)
    assert abs((r - MU_S) / exact - 1) < 1e-6


@pytest.mark.parametrize("config", ["planar_gravity", "annular", "chute"])
def test_within_1e_6_of_mu_s(config):
    """Sizes 1e9 - 1e12: the size effect is < 1e-6 and still matches the Airy limit."""
    for s in (1e9, 1e12):
        r = th.threshold(config, s)
        assert 0 < r - MU_S < 1e-6
        assert abs((r - MU_S) / airy_asymptote(config, s) - 1) < 1e-5


@pytest.mark.parametrize("config", ["planar_gravity", "annular"])
def test_continuity_across_mpmath_limit(config):
    """Below MPMATH_LIMIT the special function is solved, above it the shooting root is kept."""
    lim = th.MPMATH_LIMIT[config]
    cond = cond_of(config)
    lo_s, hi_s = lim * (1 - 1e-3), lim * (1 + 1e-3)
    below, above = th.threshold_locus(config, [lo_s, hi_s])
    assert (below.route, above.route) == ("mpmath", "shooting")
    shoot = shooting_threshold(config, [lo_s, hi_s])
    for s, t, sh in zip((lo_s, hi_s), (below, above), shoot):
        special = th._polish(lambda mw, s=s: cond(mw, s), float(sh), MU_S)
        assert delta_rel(sh, special) < 1e-8
        assert delta_rel(t.mu_wall, special) < 1e-8
    assert below.mu_wall > above.mu_wall
    # the step across the switch is the size effect's own slope, not a jump between routes
    slope = (th.threshold(config, lim * 0.99) - th.threshold(config, lim * 1.01)) / (0.02 * lim)
    assert math.isclose(below.mu_wall - above.mu_wall, slope * 2e-3 * lim, rel_tol=1e-3)


@pytest.mark.parametrize("config,size", [("planar_gravity", 400.0), ("annular", 800.0),
                                         ("planar_gravity", 11.75), ("annular", 26.0)])
def test_special_function_polish_far_outside_float_range(config, size):
    """Large Whittaker / Bessel orders: the mpf conditions are ~1e190 / ~1e-329 at these sizes.

    Started from a guess 1e-4 (relative to mu_wall - mu_s) off, the polish has to fall back to
    Brent's method on the condition, which must not see 0 or inf after conversion to float.
    """
    cond = cond_of(config)
    r = th.threshold(config, size)
    val = cond(r * (1 - 1e-8), size)
    assert mp.isfinite(val) and val != 0
    for off in (1 + 1e-4, 1 - 1e-4, 1 + 3e-4):
        guess = MU_S + (r - MU_S) * off
        polished = th._polish(lambda mw: cond(mw, size), guess, MU_S)
        assert delta_rel(polished, r) < 1e-11


@pytest.mark.parametrize("W", [1e4, 1e5])
def test_chute_airy_overflow(W):
    r = th.threshold("chute", W)
    s = (2 * A * r / W) ** (2 / 3)
    a = MU_S / s
    assert a > 105                                      # beyond plain float64 Airy
    assert not np.all(np.isfinite(airy(a)))             # scipy.special.airy: Bi, Bi' are NaN
    vals = th.chute_condition([MU_S + 1e-6, r * (1 - 1e-9), r * (1 + 1e-9), 2 * r], W)
    assert np.all(np.isfinite(vals))
    assert np.sign(vals[1]) * np.sign(vals[2]) == -1
    assert abs((r - MU_S) / airy_asymptote("chute", W) - 1) < 1e-2


def test_chute_condition_finite_everywhere_reasonable():
    """No NaN from scipy's scaled Airy functions, even where a ~ 1e6 (W/d ~ 1e10)."""
    for W in (1e-3, 1.0, 1e3, 1e6, 1e10, 1e14):
        mu = MU_S * (1 + np.geomspace(1e-12, 10.0, 200))
        assert np.all(np.isfinite(th.chute_condition(mu, W)))
    # the asymptotic Ai'(-x), Bi'(-x) used below b = -1e4 agree with scipy where both work
    x = np.geomspace(1e4, 1e5, 9)
    _, aip, _, bip = airy(-x)
    aip2, bip2 = th._airy_prime_negative(x)
    amp = np.hypot(aip, bip)
    assert np.max(np.abs(aip2 - aip) / amp) < 1e-8 and np.max(np.abs(bip2 - bip) / amp) < 1e-8


COND_SIZES = {"planar_gravity": [0.5, 11.75, 93.5, 400.0],
              "annular": [0.5, 11.0, 101.0, 800.0],
              "chute": [0.5, 10.0, 60.0, 1e4, 1e5]}


@pytest.mark.parametrize("config", list(COND_SIZES))
def test_conditions_just_above_mu_s(config):
    """At mu_wall = mu_s + 1e-6 the conditions are finite, non-zero, on the 'no flow' side."""
    cond = cond_of(config)
    for s in COND_SIZES[config]:
        r = th.threshold(config, s)
        assert r - MU_S > 1e-6
        v = cond(MU_S + 1e-6, s)
        assert (mp.isfinite(v) if isinstance(v, mp.mpf) else np.isfinite(v)) and v != 0
        assert sgn(v) == sgn(cond(r * (1 - 1e-8), s))
        assert sgn(v) == {"chute": 1}.get(config, -1)   # same sign convention at every size


BAD = [
    (dict(config="planar_gravity", size=0.0), r"size ell/d must be a finite number > 0"),
    (dict(config="annular", size=-3.0), r"size R/d must be a finite number > 0"),
    (dict(config="chute", size=float("nan")), r"size W/d must be a finite number > 0"),
    (dict(config="inclined", size=float("inf")), r"size H/d must be a finite number > 0"),
    (dict(config="couette", size=10.0), r"unknown configuration 'couette'"),
    (dict(config="chute", size=10.0, method="exact"), r"unknown method 'exact'"),
    (dict(config="chute", size=10.0, mu_s=0.0), r"mu_s must be a finite number > 0"),
    (dict(config="annular", size=10.0, mu_s=-0.2), r"mu_s must be a finite number > 0"),
    (dict(config="planar_gravity", size=10.0, mu_s=float("nan")), r"mu_s must be"),
    (dict(config="inclined", size=10.0, A=0.0), r"A must be a finite number > 0"),
]


@pytest.mark.parametrize("method", ["analytic", "numerical"])
@pytest.mark.parametrize("kwargs,message", BAD)
def test_invalid_input(kwargs, message, method):
    kw = dict(kwargs)
    kw.setdefault("method", method)
    config, size = kw.pop("config"), kw.pop("size")
    with pytest.raises(ValueError, match=message):
        th.threshold(config, size, **kw)
    with pytest.raises(ValueError, match=message):
        th.threshold_locus(config, [20.0, size], **kw)


# =========================================================================== 6. beyond paper
@pytest.mark.parametrize("config,size", [("planar_gravity", 300.0), ("planar_gravity", 1000.0),
                                         ("annular", 300.0), ("annular", 1000.0),
                                         ("chute", 1000.0)])
def test_large_sizes_analytic_vs_numerical(config, size):
    """Beyond the paper; h = 0.05 keeps the eigenproblem fast (~0.1-0.5 s) and accurate."""
    t = th.threshold_locus(config, [size])[0]
    if config != "chute":
        assert t.route == ("shooting" if size > th.MPMATH_LIMIT[config] else "mpmath")
        sh = shooting_threshold(config, [size])[0]
        assert delta_rel(sh, t.mu_wall) < 1e-9
    num = numerical_threshold(threshold_problem(config, size), h=0.05)
    assert abs(num - t.mu_wall) / t.mu_wall < 1e-6
    assert delta_rel(num, t.mu_wall) < 1e-6


@pytest.mark.parametrize("ell", [1.0, 5.0, 11.75, 20.0])
def test_float64_whittaker_route_agrees_with_mpmath(ell):
    """The scipy hyperu form of eq. (12) used for small ell/d gives the mpmath root."""
    r64 = th.threshold("planar_gravity", ell)
    delta = r64 - MU_S
    f = lambda mw: th.planar_gravity_condition(mw, ell)
    lo, hi = MU_S + delta * (1 - 1e-9), MU_S + delta * (1 + 1e-9)
    assert mp.sign(f(lo)) * mp.sign(f(hi)) < 0     # the mpmath condition changes sign there
    g = th.planar_gravity_condition_f64(np.array([lo, hi]), ell)
    assert np.all(np.isfinite(g)) and g[0] * g[1] < 0
