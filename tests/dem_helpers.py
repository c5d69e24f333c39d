"""Small shared helpers for the DEM engine tests (tests/test_dem_*.py).

Everything here is plain numpy on top of the public engine API (and its public Taichi
fields), so the tests check the engine against an independent evaluation of the physics of
section 2.1 rather than against itself.

Units: d = rho_s = 1, grain mass pi r^2, P = 1 where a pressure scale is needed.
"""

from __future__ import annotations

import functools
import hashlib
import math

import numpy as np

from granflow.dem import Effects, Engine, Material, Wall, WallMode

MASS = math.pi / 4  # the characteristic grain mass m = rho_s pi d^2 / 4


def damping_c(e: float) -> float:
    """g_n / sqrt(m_eff k_n) for restitution e (the convention promised in contacts.py)."""
    le = math.log(e)
    return -2.0 * le / math.sqrt(math.pi**2 + le * le)


def contact_time(e: float, kn: float, meff: float) -> float:
    """Duration of a binary contact of the linear spring-dashpot (unclipped force):
    half a period of the damped oscillator, pi / sqrt(k/m_eff - (g / 2 m_eff)^2)."""
    g = damping_c(e) * math.sqrt(meff * kn)
    return math.pi / math.sqrt(kn / meff - (g / (2 * meff)) ** 2)


# ----------------------------------------------------------------------- geometry in numpy
def min_image(d: np.ndarray, box, periodic) -> np.ndarray:
    d = np.array(d, dtype=float, copy=True)
    for a in range(2):
        if periodic[a]:
            d[..., a] -= box[a] * np.round(d[..., a] / box[a])
    return d


def overlaps(x, r, pairs, box=(0, 0), periodic=(False, False)):
    """(overlap, unit normal i -> j, distance) of each listed pair."""
    i, j = pairs[:, 0], pairs[:, 1]
    d = min_image(x[j] - x[i], box, periodic)
    dist = np.linalg.norm(d, axis=1)
    return r[i] + r[j] - dist, d / dist[:, None], dist


def engine_geometry(eng: Engine):
    (xlo, xhi), (ylo, yhi) = eng.bounds
    return (xhi - xlo, yhi - ylo), eng.effects.periodic


def elastic_energy(eng: Engine, tangential: bool = True) -> float:
    """0.5 k_n delta^2 (+ 0.5 k_t h^2) summed over the touching pairs of the engine's list."""
    box, per = engine_geometry(eng)
    c = eng.contacts()
    pairs = c["pairs"]
    if len(pairs) == 0:
        return 0.0
    ov, _, _ = overlaps(eng.s.x.to_numpy(), eng.s.rad.to_numpy(), pairs, box, per)
    touch = ov > 0
    E = 0.5 * eng.material.kn * np.sum(ov[touch] ** 2)
    if tangential and "hist" in c:
        E += 0.5 * eng.material.kt * np.sum(c["hist"][touch] ** 2)
    return float(E)


def total_energy(eng: Engine, gravity=None) -> float:
    E = float(eng.kinetic_energy().sum()) + elastic_energy(eng)
    if gravity is not None:
        nf = int(eng.s.n_free[None])
        m = np.pi * eng.s.rad.to_numpy()[:nf] ** 2
        E -= float(np.sum(m * (eng.s.x.to_numpy()[:nf] @ np.asarray(gravity, float))))
    return E


def momentum(eng: Engine) -> np.ndarray:
    nf = int(eng.s.n_free[None])
    m = np.pi * eng.s.rad.to_numpy()[:nf] ** 2
    return np.sum(m[:, None] * eng.s.v.to_numpy()[:nf], axis=0)


def state_hash(eng: Engine) -> str:
    """Hash of the dynamic state arrays (bitwise: any last-bit difference changes it)."""
    st = eng.state()
    h = hashlib.sha256()
    for k in ("x", "v", "om", "f", "tq", "pairs", "hist", "w_disp", "w_fn"):
        if k in st:
            h.update(np.ascontiguousarray(st[k]).tobytes())
    return h.hexdigest()


# ----------------------------------------------------------------------- random packings
def random_gas(n, L, rng, rmin=0.4, rmax=0.6, gap=0.02):
    """n non-overlapping disks in a periodic L x L box by random sequential addition
    (keep the area fraction below ~0.45, or this takes long)."""
    xs, rs = [], []
    while len(xs) < n:
        r = rng.uniform(rmin, rmax)
        p = rng.uniform(0, L, 2)
        ok = True
        for q, s in zip(xs, rs):
            d = p - q
            d -= L * np.round(d / L)
            if d @ d < (r + s + gap) ** 2:
                ok = False
                break
        if ok:
            xs.append(p)
            rs.append(r)
    return np.array(xs), np.array(rs)


def rough_row(x0, x1, y, r=0.5, spacing=1.0):
    """Glued grains of radius r along y = const from x0 (inclusive) to x1 (exclusive)."""
    xs = np.arange(x0, x1 - 1e-9, spacing) + 0.5 * spacing
    return np.stack([xs, np.full_like(xs, y)], axis=1), np.full(len(xs), r)


# Every Engine instance compiles its own kernels (Taichi specialises a data-oriented class's
# kernels per instance), a few seconds each on a cold cache: the tests share engines of the
# same scene and reset them with set_state.
_ENGINES: dict = {}

FREEZE = 1e300  # a servo damping so large that the wall does not move


def shared_engine(key, factory):
    if key not in _ENGINES:
        _ENGINES[key] = factory()
    return _ENGINES[key]


def gas_engine(n=36, L=9.0, *, friction=False, dt_frac=0.05):
    """A periodic L x L box of n grains, no walls (shared per friction setting): frictionless
    with e = 1 (energy tests), or frictional with e = 0.5, mu_surf = 0.4 and a thin skin of
    0.05 d (frequent rebuilds)."""
    def make():
        mat = Material(kn=1e4, e=0.5 if friction else 1.0, mu_surf=0.4)
        return Engine(Effects(friction=friction, periodic=(True, True)), mat, n,
                      dt=dt_frac * mat.tau_c(), bounds=((0, L), (0, L)),
                      skin=0.05 if friction else 0.2)

    eng = shared_engine(("gas", n, L, friction), make)
    eng.set_dt(dt_frac * eng.material.tau_c())
    return eng


def _channel_layout(ncols, nrows, seed):
    rng = np.random.default_rng(seed)
    Lx = float(ncols)
    floor, rf = rough_row(0.0, Lx, 0.0)
    rf = rf * (1 + 0.1 * rng.uniform(-1, 1, len(rf)))  # bumpy floor
    # free grains on a loose 1.0 x 1.25 lattice, radii within +-20% of d/2
    xs = (np.arange(ncols) + 0.5) * Lx / ncols
    ys = 1.3 + 1.25 * np.arange(nrows)
    gx, gy = np.meshgrid(xs, ys)
    xf = np.stack([gx.ravel() + 0.05 * rng.uniform(-1, 1, gx.size), gy.ravel()], axis=1)
    r = 0.5 * (1 + 0.2 * rng.uniform(-1, 1, len(xf)))
    lid_y = ys[-1] + 1.3
    lid, rl = rough_row(0.0, Lx, lid_y)
    rl = rl * (1 + 0.1 * rng.uniform(-1, 1, len(rl)))
    x = np.vstack([xf, floor, lid])
    rad = np.concatenate([r, rf, rl])
    kind = np.concatenate([np.zeros(len(xf), int), np.ones(len(floor), int),
                           np.full(len(lid), 2)])
    return dict(x=x, r=rad, kind=kind, Lx=Lx, nfree=len(xf), top=float(lid_y))


@functools.lru_cache(maxsize=None)
def channel_packing(ncols=10, nrows=8, seed=3, P=1.0):
    """A dense polydisperse (+-20%) packing of ncols x nrows free grains between a rough
    floor (wall 0, fixed) and a rough lid (wall 1, translating, servo along +y), periodic in
    x, compressed to P by the lid's servo (fast, g_p = sqrt(m k_n), for the preparation,
    then the paper's g_p = 100 sqrt(m k_n) to come to rest), k_n = 1e4.

    Returns a dict of numpy arrays (x, r, kind; Lx, nfree, top = initial lid height, which
    sets the engines' bounds) describing the packing at rest; see :func:`channel_engine`.
    """
    pk = _channel_layout(ncols, nrows, seed)
    eng = channel_engine(pk)
    g_fast = math.sqrt(MASS * eng.material.kn)
    eng.set_servo(1, P, pk["Lx"], g_fast)
    eng.run(40000)
    eng.set_servo(1, P, pk["Lx"], 100 * g_fast)
    eng.run(20000)
    out = dict(pk, x=eng.state()["x"].copy(), ke=float(eng.kinetic_energy().mean()),
               lid_force=float(eng.wall_forces()[0][1][1]))
    return out


def channel_engine(pk, *, kn=1e4, dt_frac=0.05, gravity=False, copy=0):
    """The (shared) engine of the channel scene, reset to the packing ``pk``: friction
    (e = 0.1, mu_surf = 0.4), periodic x, a fixed rough floor (wall 0) and a rough lid
    (wall 1) that translates (velocity reset to 0) under a servo along +y (reset to frozen:
    call set_servo to use it).  ``copy`` > 0 gives another instance of the same scene."""

    def make():
        mat = Material(kn=kn, e=0.1, mu_surf=0.4)
        eff = Effects(friction=True, gravity=gravity, periodic=(True, False),
                      walls=(Wall("floor"), Wall("lid", mode=WallMode.TRANSLATE,
                                                 servo="translate", servo_dir=(0.0, 1.0))))
        return Engine(eff, mat, len(pk["x"]), dt=dt_frac * mat.tau_c(),
                      bounds=((0, pk["Lx"]), (-1, pk["top"] + 3)))

    eng = shared_engine(("channel", len(pk["x"]), pk["Lx"], pk["top"], kn, gravity, copy), make)
    eng.set_dt(dt_frac * eng.material.tau_c())
    eng.set_state(pk["x"], pk["r"], pk["kind"])
    eng.set_wall_velocity(1, (0.0, 0.0))
    eng.set_servo(1, 0.0, pk["Lx"], FREEZE)
    eng.wall_sums(reset=True)
    return eng


# ----------------------------------------------------------------------- one step, in numpy
def snapshot(eng: Engine) -> dict:
    """The engine's state plus what a numpy re-evaluation of the next step needs."""
    st = eng.state()
    c = eng.contacts()
    st["hist"] = c.get("hist")
    st["pairs"] = c["pairs"]
    return st


def replay_contacts(eng: Engine, prev: dict, cur: dict, gravity=(0.0, 0.0)) -> dict:
    """Re-evaluate, in numpy, the contact law of the step prev -> cur (section 2.1 with the
    conventions documented in granflow/dem/contacts.py), independently of the engine:

    * the normal force k_n delta + g_n d(delta)/dt with g_n = c(e) sqrt(m_eff k_n) and the
      predicted velocity v(t + dt) = v(t) + dt F(t) / m for d(delta)/dt;
    * the tangential history h(t + dt) = h(t) + (relative tangential velocity of the contact
      points at the half step) dt, with h(t) looked up by the pair's ids (so a history carried
      across a neighbour-list rebuild or a periodic wrap is checked too), capped at
      mu_surf |F_n| (F_t = -k_t h);
    * the total force and torque on every grain.

    The touching pairs are found by brute force, not taken from the engine's neighbour list
    (``unlisted``: touching pairs the engine's list lacks).  Returns the per-contact normal and
    tangential forces and the worst mismatches with what the engine computed (forces, torques,
    histories), relative to the largest force / history.
    """
    mat = eng.material
    kn, kt, mu, dt = mat.kn, mat.kt, mat.mu_surf, eng.dt_value
    cd = damping_c(mat.e) if mat.e < 1 else 0.0
    box, per = engine_geometry(eng)
    r = eng.s.rad.to_numpy()
    kind = eng.s.kind.to_numpy()
    free = kind == 0
    m = np.pi * r**2
    inv_m = np.where(free, 1.0 / m, 0.0)
    inv_I = np.where(free, 2.0 / (m * r**2), 0.0)
    # velocities the engine used in the step: predicted (dashpot) and half-step (tangential)
    vp = np.where(free[:, None], prev["v"] + dt * inv_m[:, None] * prev["f"], cur["v"])
    vh = np.where(free[:, None], prev["v"] + 0.5 * dt * inv_m[:, None] * prev["f"], cur["v"])
    omh = np.where(free, prev["om"] + 0.5 * dt * inv_I * prev["tq"], cur["om"])
    # every touching pair, found by brute force (not from the engine's neighbour list)
    N = len(r)
    i, j = np.triu_indices(N, 1)
    keep = ~((kind[i] > 0) & (kind[j] > 0))
    pairs = np.stack([i[keep], j[keep]], axis=1)
    ov, n, _ = overlaps(cur["x"], r, pairs, box, per)
    touch = ov > 0
    pairs, ov, n = pairs[touch], ov[touch], n[touch]
    i, j = pairs[:, 0], pairs[:, 1]
    listed = {(a, b): k for k, (a, b) in enumerate(map(tuple, cur["pairs"]))}
    out_missing = [(a, b) for a, b in map(tuple, pairs) if (a, b) not in listed]
    meff = 1.0 / (inv_m[i] + inv_m[j])
    vn = np.einsum("kd,kd->k", vp[i] - vp[j], n)
    fn = kn * ov + cd * np.sqrt(meff * kn) * vn
    f = np.zeros_like(cur["f"])
    tq = np.zeros_like(cur["tq"])
    fvec = -fn[:, None] * n
    out = {"pairs": pairs, "fn": fn, "ft": np.zeros_like(fn), "h_err": 0.0, "capped": 0,
           "unlisted": out_missing}
    if eng.effects.friction:
        old = {}
        if prev.get("hist") is not None:
            for (a, b), h in zip(map(tuple, prev["pairs"]), prev["hist"]):
                old[(a, b)] = h
        h0 = np.array([old.get((a, b), 0.0) for a, b in map(tuple, pairs)])
        t = np.stack([-n[:, 1], n[:, 0]], axis=1)
        vt = np.einsum("kd,kd->k", vh[i] - vh[j], t) + r[i] * omh[i] + r[j] * omh[j]
        h = h0 + vt * dt
        ft = -kt * h
        cap = mu * np.abs(fn)
        over = np.abs(ft) > cap
        ft[over] = np.sign(ft[over]) * cap[over]
        h[over] = -ft[over] / kt
        fvec += ft[:, None] * t
        np.add.at(tq, i, r[i] * ft)
        np.add.at(tq, j, r[j] * ft)
        eng_h = np.array([cur["hist"][listed[(a, b)]] if (a, b) in listed else np.nan
                          for a, b in map(tuple, pairs)])
        scale = max(np.abs(h).max(initial=0.0), 1e-300)
        out.update(ft=ft, h=h, eng_h=eng_h, capped=int(over.sum()),
                   h_err=float(np.max(np.abs(eng_h - h) / scale, initial=0.0)))
        if np.isnan(eng_h).any():
            out["h_err"] = np.inf
    np.add.at(f, i, fvec)
    np.add.at(f, j, -fvec)
    f[free] += m[free, None] * np.asarray(gravity, float)
    fscale = max(np.abs(f).max(initial=0.0), 1e-300)
    out["f_err"] = float(np.abs(f - cur["f"]).max() / fscale)
    out["tq_err"] = float(np.abs(tq - cur["tq"]).max() / (fscale * r.max()))
    return out
