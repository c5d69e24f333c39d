"""Where the DEM engine stops being trustworthy: time step, float precision, servo damping.

Pure Python (numpy / scipy, no Taichi kernels), so the engine, the scenes and the spec loader
can call these before anything is compiled.  Each ``check_*`` returns a list of warning
strings (emit them with :func:`emit`, category :class:`GranflowWarning`) and raises
``ValueError`` where the run would be garbage.  Every number below was measured with this
engine; tests/test_hard_cases.py repeats the measurements (units d = rho_s = P = 1, m = pi/4).

Time step (:func:`stable_dt_bound`, :func:`check_dt`)
    The engine integrates with velocity Verlet, and its normal dashpot uses the *predicted*
    velocity v(t) + dt F(t)/m (granflow/dem/serial.py, parallel.py).  For one contact of stiffness k,
    dashpot g and reduced mass m_eff, that scheme is stable when

        k dt^2 / m_eff + 4 g dt / m_eff < 4                  (normal spring + dashpot)

    (the amplification matrix of the scheme; with g = 0 this is the usual omega dt < 2).
    The tangential spring (g_t = 0) of two disks acts on 3 / m_eff (translation and
    rotation), omega_t^2 = 3 k_t / m_eff = 1.5 k_n / m_eff at k_t = k_n / 2: it needs
    omega_t dt < 2, which is *less* restrictive here because the dashpot term dominates:
    for e = 0.1 (g_n = 1.18 sqrt(m_eff k_n)) the lightest pair of a +-20 % polydisperse
    packing (d = 0.8, m_eff = 0.32 m) is stable up to dt = 0.213 tau_c (tangential: 0.474).
    A dense packing is stiffer than one pair: its largest eigenvalue of M^-1 C (the
    dashpots; M^-1 K alike) is ``network`` times the lightest pair's.  Measured on the cached
    packings of 106 ... 16000 grains: 1.98 (106 grains) growing to 2.28 - 2.32 (4000, 16000
    grains, the paper's size).  With that factor the same criterion predicts the onset of
    the linear instability of the whole contact network (checked against the exact
    amplification matrix of the packings: 106 grains 0.115 - 0.12 tau_c, 423 and 1269 grains
    0.100 - 0.105, 4000 grains 0.095 - 0.100).  In the engine the unstable modes saturate
    non-linearly (contacts open) instead of diverging: a static packing does not come to rest
    (KE per grain ~1e-6 .. 1e-5 P d^2 instead of decaying; at 4000 grains a few grains rattle
    with KE up to 3e-4 at 0.1 tau_c), and runs fail outright (overlap errors) from
    0.21 - 0.23 tau_c, i.e. at the lightest pair's bound.
    ``check_dt`` raises above the dense bound with ``network = DENSE_NETWORK`` (2.0: every
    dense packing measured is unstable above it, 0.1135 tau_c at e = 0.1, d_min = 0.8), warns
    above the bound for paper-size packings (``LARGE_NETWORK`` = 2.35, 0.0976 tau_c) and above
    the paper's largest step 0.1 tau_c.

Precision (:func:`check_precision`)
    In float32 a coordinate of magnitude X is stored to ~6e-8 X (half its spacing
    ``np.spacing(float32(X))`` ~ 1.2e-7 X); a typical overlap is delta = P d / k_n.  With
    delta resolved by n = delta / spacing(X) units, the force quantum k_n spacing(X) is 1/n of
    a typical contact force, and position increments v dt below half a spacing are lost.
    Measured on a static 40-grain pile (floor pressure P, float64 reference KE ~6e-13):
    n = 2.6 (k_n/P = 1e5, |x| ~ 60): KE floor 1.3e-5 P d^2, creep 4e-4 d, floor force off by
    up to 7.7 %; n = 5: KE 3.5e-7; n = 10.5 (k_n/P = 1e5, |x| < 12): KE 7e-8;
    n = 26 (1e4, |x| ~ 60): 2.4e-7; n = 105 (1e4, |x| < 12): 1.6e-8.  The chute's arrest
    criterion is 1e-7 P d^2 at k_n/P = 1e4 (scaled with the elastic energy P^2 d^2 / k_n),
    so below ~100 units static states cannot be told from creeping ones (warning), and below
    ``HARD_ULPS`` = 10 the contact forces themselves are wrong by >~10 % (error).

Servo (:func:`servo_g_min`, :func:`check_servo`)
    The explicit servo dH/dt = (F_n - P L) / g_p uses the force of the previous step, and
    that force contains the dashpots of the wall's own contacts, -G_w dH/dt with
    G_w = sum g_n (n . e)^2 ~ 0.6 L c(e) sqrt(m k_n).  With frozen grains the update is stable
    for g_p > G_w + dt K_w / 2 (K_w the wall's contact stiffness); the dashpot term dominates
    (the "2 dt k_n L" rule of the packing preparation misses it).  Measured onset of the wall
    chatter (the wall velocity flips sign every step, amplitude ~0.02 - 0.3 d per time unit,
    growing from 1e-8 in a few time units; the packing's mean KE rises and static states
    never arrest), in units of sqrt(m k_n) per unit wall length: 1.0 - 1.3 at dt = 0.1 tau_c
    and 0.5 - 0.8 at 0.02 tau_c, for planar walls of L = 10 ... 60 and the annulus' outer
    ring (L = 76).  :func:`servo_g_min` = L (0.59 c(e) sqrt(m k_n) + 3.15 dt k_n) lies on the
    upper edge of those measurements (1.31 L at 0.1 tau_c, 0.82 L at 0.02, 0.76 L at 0.01;
    the annulus' L = 76 ring at the paper's g_p = 100 and 0.1 tau_c is right at it: chatter
    at 80, none at 100).
    This is the paper's "under-damped" regime of section 4.3 (wall oscillations prevent flow
    from ceasing): in the W = 10 d chute at mu_wall = 0.15, g_p = 1 and 5 sqrt(m k_n) keep KE
    at 2e-7 .. 1e-5 P d^2 (grains creeping 0.1 d) for hundreds of time units, g_p = 100 sqrt(m k_n) arrests to
    round-off.  Over-damped (g_p > 1e4 sqrt(m k_n)): after a step of the target pressure by
    30 %, a 10 d wall is still 22 % off after 30 time units (the paper's g_p: 2 % after 8).
"""

from __future__ import annotations

import math
import warnings

import numpy as np

from granflow.units import GRAIN_MASS, damping_ratio

#: the paper's largest time step (section 2.1, footnote), in tau_c
PAPER_MAX_DT_OVER_TAUC = 0.1
#: network factor below which every dense packing measured is still stable (106 grains: 1.98)
DENSE_NETWORK = 2.0
#: network factor of paper-size packings (4000 grains: 2.32; 16000: 2.28)
LARGE_NETWORK = 2.35
#: smallest number of float spacings per typical overlap accepted at all / without warning
HARD_ULPS = 10.0
SOFT_ULPS = 100.0
#: servo damping regimes of section 4.3, in sqrt(m k_n)
UNDER_DAMPED = 1.0
OVER_DAMPED = 1e4
#: fit of the measured servo chatter onset, g_min = L (A c(e) sqrt(m k_n) + B dt k_n)
SERVO_A = 0.59
SERVO_B = 3.15


class GranflowWarning(UserWarning):
    """A run that will go on but whose results are doubtful (time step, precision, servo)."""


def emit(messages, stacklevel: int = 3) -> None:
    """Issue each message as a :class:`GranflowWarning`."""
    for msg in messages:
        warnings.warn(msg, GranflowWarning, stacklevel=stacklevel)


# ----------------------------------------------------------------------- time step
def scheme_limit(stiffness: float, damping: float, mass: float) -> float:
    """Largest dt of the engine's scheme for one mode: k dt^2/m + 4 g dt/m < 4 (see above)."""
    w2 = stiffness / mass
    c = damping / mass
    # positive root of w2 dt^2 + 4 c dt - 4 = 0
    return 2.0 * (math.sqrt(c * c + w2) - c) / w2


def stable_dt_bound(material, radius_min: float = 0.4, *, network: float = 1.0,
                    density: float = 1.0) -> float:
    """Largest stable time step of the explicit scheme for the lightest pair.

    Two free grains of radius ``radius_min`` (m_eff = pi r^2 density / 2): the normal
    spring-dashpot mode (the binding one for e < ~0.9) and the tangential spring-rotation
    mode, omega_t^2 = 3 k_t / m_eff.  ``network`` > 1 scales both eigenvalues (stiffness and
    dashpot) for a dense packing, whose stiffest cluster is ``network`` times the lightest
    pair (:data:`DENSE_NETWORK`, :data:`LARGE_NETWORK`, or :func:`network_factor` of a
    given packing).  Returns dt in the engine's time unit.
    """
    if radius_min <= 0 or network < 1.0:
        raise ValueError("radius_min must be > 0 and network >= 1")
    meff = 0.5 * math.pi * radius_min**2 * density
    g = damping_ratio(material.e) * math.sqrt(meff * material.kn)
    dt_n = scheme_limit(network * material.kn, network * g, meff)
    dt_t = 2.0 / math.sqrt(network * 3.0 * material.kt / meff) if material.kt > 0 else math.inf
    return min(dt_n, dt_t)


def check_dt(dt: float, material, radius_min: float = 0.4, *,
             network: float = DENSE_NETWORK) -> list[str]:
    """Warnings for a time step; ``ValueError`` above the dense-packing stability bound."""
    tc = material.tau_c()
    c = dt / tc
    if not (dt > 0 and math.isfinite(dt)):
        raise ValueError(f"time step must be positive and finite, got dt = {dt}")
    hard = stable_dt_bound(material, radius_min, network=network) / tc
    pair = stable_dt_bound(material, radius_min, network=1.0) / tc
    if c > hard:
        raise ValueError(
            f"dt = {c:.4g} tau_c is above the stable step {hard:.4g} tau_c of the explicit "
            f"scheme in a dense packing (e = {material.e:g}, lightest pair d = "
            f"{2 * radius_min:.3g}, network factor {network:g}; a single pair: {pair:.4g} "
            f"tau_c): static packings rattle instead of coming to rest from ~0.12 tau_c and "
            f"runs fail with overlap errors from ~0.21 tau_c.  Use dt <= "
            f"{PAPER_MAX_DT_OVER_TAUC:g} tau_c (the paper's largest; 0.01 tau_c is its "
            f"standard), see granflow/dem/limits.py")
    out = []
    large = stable_dt_bound(material, radius_min, network=LARGE_NETWORK) / tc
    if c > large:
        out.append(f"dt = {c:.4g} tau_c is above the stable step {large:.4g} tau_c of "
                   f"paper-size dense packings (network factor {LARGE_NETWORK:g}): a few "
                   f"grains of a packing of thousands rattle (KE up to ~1e-4 P d^2) instead "
                   f"of coming to rest; keep dt below it for arrest / creep measurements")
    if c > PAPER_MAX_DT_OVER_TAUC * (1 + 1e-9):
        out.append(f"dt = {c:.4g} tau_c is beyond the paper's largest step "
                   f"({PAPER_MAX_DT_OVER_TAUC:g} tau_c, section 2.1), see docs/accuracy.md")
    return out


def network_factor(x, radius, kind, material, bounds=None, periodic=(False, False)) -> float:
    """Largest eigenvalue of M^-1 C (the normal dashpots of the touching pairs of a packing)
    over the lightest free pair's c(e) sqrt(k_n / m_eff): the ``network`` of
    :func:`stable_dt_bound` for this packing.  Wall grains (kind > 0) are fixed."""
    import scipy.sparse as sp
    import scipy.sparse.linalg as sla

    x = np.asarray(x, float)
    radius = np.asarray(radius, float)
    kind = np.asarray(kind)
    i, j, d, dist = _touching(x, radius, kind, bounds, periodic)
    free = kind == 0
    nf = int(free.sum())
    idx = -np.ones(len(radius), int)
    idx[free] = np.arange(nf)
    m = np.pi * radius**2
    inv_m = np.where(free, 1.0 / m, 0.0)
    cd = damping_ratio(material.e)
    n = d / dist[:, None]
    g = cd * np.sqrt(material.kn / (inv_m[i] + inv_m[j]))
    rows, cols, vals = [], [], []
    for a_grain, b_grain, sa, sb in ((i, i, 1, 1), (j, j, 1, 1), (i, j, 1, -1), (j, i, -1, 1)):
        ok = free[a_grain] & free[b_grain]
        for p in range(2):
            for q in range(2):
                rows.append(2 * idx[a_grain[ok]] + p)
                cols.append(2 * idx[b_grain[ok]] + q)
                vals.append(sa * sb * g[ok] * n[ok, p] * n[ok, q])
    D = 2 * nf
    C = sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                      shape=(D, D))
    s = sp.diags(np.repeat(1.0 / np.sqrt(m[free]), 2))
    lam = float(sla.eigsh(s @ C @ s, k=1, which="LA", return_eigenvectors=False)[0])
    rmin = float(radius[free].min())
    pair = cd * math.sqrt(material.kn / (0.5 * math.pi * rmin**2))
    return lam / pair


# ----------------------------------------------------------------------- precision
def _max_coordinate(box_lengths) -> float:
    vals = np.abs(np.asarray(box_lengths, dtype=float)).ravel()
    if vals.size == 0 or not np.all(np.isfinite(vals)):
        raise ValueError(f"box_lengths must be finite numbers, got {box_lengths!r}")
    return float(vals.max())


def overlap_resolution(precision: str, material, box_lengths, p_wall: float = 1.0) -> float:
    """Typical overlap P d / k_n in units of the float spacing at the largest coordinate."""
    dtype = {"float32": np.float32, "float64": np.float64}.get(precision)
    if dtype is None:
        raise ValueError(f"unknown precision {precision!r}; allowed: float64, float32")
    X = max(_max_coordinate(box_lengths), 1.0)
    return (p_wall * 1.0 / material.kn) / float(np.spacing(dtype(X)))


def check_precision(precision: str, material, box_lengths, p_wall: float = 1.0) -> list[str]:
    """Warnings for the float precision of a box; ``ValueError`` if overlaps are unresolved.

    ``box_lengths``: the largest coordinate magnitudes the grains reach (e.g. the box
    lengths for a box starting at 0, or the bounds ((xlo, xhi), (ylo, yhi)) themselves).
    """
    n = overlap_resolution(precision, material, box_lengths, p_wall)
    X = _max_coordinate(box_lengths)
    delta = p_wall / material.kn
    res = float(np.spacing({"float32": np.float32, "float64": np.float64}[precision](max(X, 1.0))))
    what = (f"{precision} cannot resolve overlaps of {delta:.2g} d (P d / k_n at k_n/P = "
            f"{material.kn / p_wall:.3g}) at |x| up to {X:.4g} d: the coordinate spacing there is "
            f"{res:.2g} d, {n:.3g} spacings per overlap")
    if n < HARD_ULPS:
        raise ValueError(f"{what} (< {HARD_ULPS:g}: the force quantum k_n x spacing is "
                         f"~{100 / n:.0f} % of a typical contact force; measured at 2.6: a "
                         f"static pile keeps KE ~1e-5 P d^2, creeps, its floor force is off "
                         f"by up to 8 %); use float64, or a softer k_n, or a smaller box")
    if n < SOFT_ULPS:
        return [f"{what} (< {SOFT_ULPS:g}): static states keep a spurious kinetic energy "
                f"floor (~2e-7 P d^2 measured at 26 spacings) at or above the chute's arrest "
                f"criterion; use float64 for arrest, creep or threshold runs"]
    return []


# ----------------------------------------------------------------------- servo
def servo_g_min(dt: float, k_n: float, L: float, *, e: float = 0.1,
                m: float = GRAIN_MASS) -> float:
    """Smallest servo damping without wall chatter (measured fit, see the module notes)."""
    return L * (SERVO_A * damping_ratio(e) * math.sqrt(m * k_n) + SERVO_B * dt * k_n)


def check_servo(g_p: float, dt: float, k_n: float, L: float, *, e: float = 0.1,
                m: float = GRAIN_MASS, strict: bool = True) -> list[str]:
    """Warnings for a servo damping: the paper's under- and over-damped regimes (section 4.3).
    ``strict`` is accepted for compatibility; nothing is refused since the engine's servo
    update became semi-implicit (granflow.dem.walls.servo_speed)."""
    if not (g_p > 0 and L > 0 and dt > 0):
        raise ValueError("servo needs g_p > 0, L > 0 and dt > 0")
    unit = math.sqrt(m * k_n)
    out = []
    # (no lower limit from the update itself: the engine's servo is semi-implicit in the
    # wall contacts' dashpots, so the explicit-update chatter below servo_g_min is gone;
    # servo_g_min stays as the measured limit of the explicit law, for reference)
    del strict
    if g_p <= UNDER_DAMPED * unit:
        out.append(f"g_p = {g_p / unit:.3g} sqrt(m k_n) <= {UNDER_DAMPED:g}: under-damped wall "
                   f"(section 4.3: wall oscillations prevent flow from ceasing)")
    if g_p > OVER_DAMPED * unit:
        out.append(f"g_p = {g_p / unit:.3g} sqrt(m k_n) > {OVER_DAMPED:g}: over-damped wall "
                   f"(section 4.3: the target pressure is not reached in reasonable time; a "
                   f"10 d wall is still ~20 % off 30 time units after a 30 % step at 1e4)")
    return out


# ----------------------------------------------------------------------- checkpoints
def _touching(x, radius, kind, bounds, periodic, extra: float = 0.0):
    """Pairs (i < j, not both wall grains) closer than r_i + r_j + extra:
    (i, j, d = min-image x_j - x_i, |d|)."""
    from scipy.spatial import cKDTree

    x = np.asarray(x, float)
    N = len(radius)
    box = np.zeros(2)
    y = x.copy()
    size = np.zeros(2)
    for a in range(2):
        if periodic[a]:
            lo, hi = bounds[a]
            box[a] = hi - lo
            y[:, a] = np.mod(x[:, a] - lo, box[a])
            size[a] = box[a]
        else:
            y[:, a] = x[:, a] - x[:, a].min()
            size[a] = 4.0 * (y[:, a].max() + 1.0) + 10.0
    reach = 2.0 * float(np.max(radius)) + extra
    if any(periodic):
        tree = cKDTree(np.minimum(y, np.nextafter(size, 0)), boxsize=size)
    else:
        tree = cKDTree(y)
    pairs = tree.query_pairs(reach, output_type="ndarray")
    if len(pairs) == 0:
        z = np.zeros(0, int)
        return z, z, np.zeros((0, 2)), np.zeros(0)
    i, j = pairs.min(axis=1), pairs.max(axis=1)
    kind = np.asarray(kind)
    keep = ~((kind[i] > 0) & (kind[j] > 0))
    i, j = i[keep], j[keep]
    d = x[j] - x[i]
    for a in range(2):
        if periodic[a]:
            d[:, a] -= box[a] * np.round(d[:, a] / box[a])
    dist = np.sqrt(np.sum(d * d, axis=1))
    close = dist < radius[i] + radius[j] + extra
    return i[close], j[close], d[close], dist[close]


def checkpoint_problem(x, radius, kind, pairs, bounds, periodic, *, step: int) -> str | None:
    """What is wrong with a checkpoint about to be restored, or None.

    Finds, by a k-d tree (not the engine's list), every touching pair: an overlap beyond half
    the smaller radius (the engine's own limit), or a touching pair missing from the
    checkpoint's neighbour list (its forces would be silently absent until the next list
    rebuild: a doctored or mismatched checkpoint), is reported naming both grains and the
    step.  The message is meant for ``EngineError``.
    """
    x = np.asarray(x, float)
    radius = np.asarray(radius, float)
    i, j, d, dist = _touching(x, radius, kind, bounds, periodic)
    if len(i) == 0:
        return None
    ov = radius[i] + radius[j] - dist
    bad = np.flatnonzero(ov > 0.5 * np.minimum(radius[i], radius[j]))
    if bad.size:
        k = bad[np.argmax(ov[bad])]
        return (f"step {step}: overlap of grain {i[k]} with grain {j[k]} ({ov[k]:.3g} d) "
                f"exceeds half its radius in the checkpoint being restored")
    listed = set(map(tuple, np.sort(np.asarray(pairs, dtype=np.int64).reshape(-1, 2), axis=1)))
    for a, b in zip(i, j):
        if (int(a), int(b)) not in listed:
            return (f"step {step}: grains {a} and {b} touch but are not in the checkpoint's "
                    f"neighbour list (a doctored or mismatched checkpoint)")
    return None
