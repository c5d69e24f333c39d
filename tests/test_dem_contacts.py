"""The contact law of section 2.1 in the DEM engine: restitution, contact time, Coulomb friction,
and a numpy re-evaluation of the forces of every step (nothing missed at list rebuilds).

Units d = rho_s = 1; tau_c is the paper's printed collision time (sqrt(2) shorter than the
true contact time of the mean pair; docs/ngf.md).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from dem_helpers import (channel_engine, channel_packing, contact_time, damping_c, gas_engine,
                         random_gas, replay_contacts, shared_engine, snapshot)
from granflow.dem import Effects, Engine, Material, Wall

# ----------------------------------------------------------------------- binary collisions
# (r1, r2, r2 glued to a wall?) -- equal grains, unequal grains, grain against a wall grain
PAIRS = {"equal": (0.5, 0.5, False), "unequal": (0.4, 0.6, False), "wall": (0.5, 0.5, True),
         "wall_small": (0.4, 0.6, True)}
V0 = 1.0  # approach speed (max overlap ~ V0 sqrt(m_eff / k_n) ~ 0.01 d)


def collision_engine(e: float, kn: float = 1e4) -> Engine:
    """Two grains and one (fixed) wall effect: kind 1 makes the second grain a glued one."""
    mat = Material(kn=kn, e=e)
    return shared_engine(("collision", e, kn), lambda: Engine(
        Effects(friction=False, walls=(Wall("w"),)), mat, 2, dt=0.01 * mat.tau_c(),
        bounds=((-5, 5), (-5, 5))))


def start_collision(eng: Engine, pair: str, phase: float = 0.0, gap: float = 0.05):
    """Place the pair ``gap`` apart (+ phase * one step's travel, to move where in a step the
    contact starts and ends) approaching at V0 in the centre-of-mass frame."""
    r1, r2, wall = PAIRS[pair]
    m1, m2 = math.pi * r1**2, math.pi * r2**2
    g = gap + phase * V0 * eng.dt_value
    x = np.array([[-r1 - g, 0.0], [r2, 0.0]])
    if wall:
        v = np.array([[V0, 0.0], [0.0, 0.0]])
        meff = m1
    else:
        v = np.array([[V0 * m2 / (m1 + m2), 0.0], [-V0 * m1 / (m1 + m2), 0.0]])
        meff = m1 * m2 / (m1 + m2)
    eng.set_state(x, np.array([r1, r2]), np.array([0, 1 if wall else 0]), v=v)
    return meff, g


def restitution(eng: Engine, pair: str, phase: float = 0.0) -> float:
    meff, g = start_collision(eng, pair, phase)
    tc = contact_time(eng.material.e, eng.material.kn, meff)
    eng.run(int((g / V0 + 1.5 * tc) / eng.dt_value) + 10)
    v = eng.s.v.to_numpy()
    assert eng.n_contacts() == 0
    return -(v[0, 0] - v[1, 0]) / V0


@pytest.fixture(scope="module", params=[0.1, 0.5, 0.9], ids=lambda e: f"e{e}")
def coll(request):
    return collision_engine(request.param)


def test_restitution_within_1_percent_for_every_pair(coll):
    """The damping convention (g_n ~ sqrt(m_eff k_n)) promises e for every pair, wall contacts
    included; at dt ~ 0.002 tau_c the O(dt) end-of-contact error is well below 1%."""
    e = coll.material.e
    coll.set_dt(0.0019 * coll.material.tau_c())  # (not a divisor of the wall contact time)
    errs = {}
    for pair in PAIRS:
        for phase in (0.0, 0.37, 0.71):
            errs[(pair, phase)] = restitution(coll, pair, phase) / e - 1
    worst = max(errs, key=lambda k: abs(errs[k]))
    assert abs(errs[worst]) < 0.01, f"restitution off by {errs[worst]:+.3%} for {worst}"


def test_contact_duration_is_damped_oscillator_half_period(coll):
    """Contact time = pi / sqrt(k/m_eff - (g/2m_eff)^2), i.e. sqrt(2) tau_c for the mean pair
    (tau_c as printed is the time for m_eff = m, the grain-on-wall value)."""
    mat = coll.material
    dt = 0.01 * mat.tau_c()
    coll.set_dt(dt)
    for pair in ("equal", "unequal", "wall"):
        meff, g = start_collision(coll, pair)
        coll.run(int(g / V0 / dt) - 2)
        steps, started = 0, False
        for _ in range(1000):
            coll.run(1)
            if coll.n_contacts():
                started = True
                steps += 1
            elif started:
                break
        tc = contact_time(mat.e, mat.kn, meff)
        assert abs(steps * dt - tc) <= 1.5 * dt, (pair, steps * dt / mat.tau_c(), tc / mat.tau_c())
        if pair == "equal":
            assert steps * dt / mat.tau_c() == pytest.approx(math.sqrt(2), abs=0.02)
        if pair == "wall":
            assert steps * dt / mat.tau_c() == pytest.approx(2.0, abs=0.02)


def test_restitution_error_shrinks_linearly_with_dt():
    """The contact ends between steps, so the restitution error is O(dt): the worst error over
    contact phases halves when dt halves, and stays within one step's dashpot impulse
    g_n v dt / (m_eff v) = c(e) sqrt(k_n / m_eff) dt."""
    e = 0.1
    eng = collision_engine(e)
    tau = eng.material.tau_c()
    cs = (0.02, 0.01, 0.005, 0.0025)
    worst = []
    for c in cs:
        eng.set_dt(c * tau)
        errs = [restitution(eng, "equal", ph) / e - 1
                for ph in np.linspace(0, 1, 6, endpoint=False)]
        worst.append(max(abs(x) for x in errs))
        bound = damping_c(e) * math.sqrt(eng.material.kn / (math.pi / 8)) * c * tau
        assert worst[-1] < bound, (c, worst[-1], bound)
    slope = np.polyfit(np.log(cs), np.log(worst), 1)[0]
    assert 0.7 < slope < 1.5, (slope, worst)
    assert worst[-1] < worst[0] / 4


# ----------------------------------------------------------------------- Coulomb friction
G = 10.0
MU = 0.4
R_BASE = 200.0  # a huge glued grain: a smooth, locally flat rough incline


def disk_on_base(e=0.1):
    """A disk (r = 0.5) resting on top of one huge glued grain (radius 200: the surface slope
    changes by 1/400 rad per grain radius travelled); gravity tilted to make the incline."""
    mat = Material(kn=1e4, e=e, mu_surf=MU)
    eng = Engine(Effects(friction=True, gravity=True, walls=(Wall("base"),)), mat, 2,
                 dt=0.02 * mat.tau_c(),
                 bounds=((-R_BASE - 10, R_BASE + 10), (-2 * R_BASE - 10, 10)), max_radius=R_BASE)
    return eng


def place_disk(eng, gvec, omega0=0.0):
    r, m = 0.5, math.pi / 4
    delta = m * np.hypot(*gvec) / eng.material.kn  # about the static overlap
    eng.set_state(np.array([[0.0, r - delta], [0.0, -R_BASE]]), np.array([r, R_BASE]),
                  np.array([0, 1]), omega=np.array([omega0, 0.0]))
    eng.set_gravity(gvec)


def sample(eng, n_samples, t_every):
    """(times since the disk was placed: set_state does not reset the engine's step count,
    and the engine is shared by the tests of this module)"""
    k = max(1, int(round(t_every / eng.dt_value)))
    ts, vs, ws = [], [], []
    step0 = eng.step
    for _ in range(n_samples):
        eng.run(k)
        ts.append((eng.step - step0) * eng.dt_value)
        vs.append(eng.s.v.to_numpy()[0, 0])
        ws.append(eng.s.om.to_numpy()[0])
    return np.array(ts), np.array(vs), np.array(ws)


@pytest.fixture(scope="module")
def base():
    return disk_on_base()


def test_spinning_disk_slides_at_coulomb_limit_then_rolls(base):
    """A disk set down spinning (omega0, v = 0) slides with friction force mu_surf m g exactly
    (a = -mu g, d omega/dt = -2 mu g / r) until v + r omega = 0 at t* = r omega0 / (3 mu g),
    v* = -r omega0 / 3; then it rolls (contact point stuck)."""
    r, w0 = 0.5, 10.0
    place_disk(base, (0.0, -G), omega0=w0)
    ts, vs, ws = sample(base, 60, 0.01)
    slip = vs + r * ws
    sliding = slip > 0.2 * r * w0
    a = np.polyfit(ts[sliding], vs[sliding], 1)[0]
    alpha = np.polyfit(ts[sliding], ws[sliding], 1)[0]
    assert a == pytest.approx(-MU * G, rel=0.01)
    assert alpha == pytest.approx(-2 * MU * G / r, rel=0.01)
    tstar = r * w0 / (3 * MU * G)
    k = np.argmax(slip < 0.02 * r * w0)  # first sample essentially stuck
    assert ts[k] == pytest.approx(tstar, abs=0.03)
    assert vs[k] == pytest.approx(-r * w0 / 3, rel=0.03)
    # afterwards: rolling, slip only the small oscillation of the (undamped, g_t = 0) spring
    assert np.all(np.abs(slip[ts > tstar + 0.05]) < 0.06 * r * w0)


@pytest.mark.parametrize("ratio", [0.9, 1.1])
def test_disk_on_incline_sticks_below_and_slides_above_threshold(base, ratio):
    """On an incline a disk rolls without slip (a = 2/3 g sin(theta), contact point stuck) as
    long as the friction it needs, m g sin(theta) / 3, is within mu_surf m g cos(theta):
    tan(theta) < 3 mu_surf.  Above, it slides: a = g (sin - mu cos), slip rate
    g (sin - 3 mu cos).  Checked 10% below and above the threshold."""
    th = math.atan(ratio * 3 * MU)
    place_disk(base, (G * math.sin(th), -G * math.cos(th)))
    ts, vs, ws = sample(base, 20, 0.02)
    r = 0.5
    slip = vs + r * ws
    a = np.polyfit(ts, vs, 1)[0]
    if ratio < 1:
        assert a == pytest.approx(2 / 3 * G * math.sin(th), rel=0.015)
        assert np.all(np.abs(slip[5:]) < 0.01 * np.abs(vs[5:]))
    else:
        assert a == pytest.approx(G * (math.sin(th) - MU * math.cos(th)), rel=0.01)
        rate = np.polyfit(ts[5:], slip[5:], 1)[0]
        assert rate == pytest.approx(G * (math.sin(th) - 3 * MU * math.cos(th)), rel=0.1)
        assert slip[-1] > 0.1 * vs[-1]


def test_sheared_packing_respects_coulomb_and_matches_numpy_contact_law():
    """A dense packing sheared by a rough lid: every step's forces, torques and histories equal
    an independent numpy evaluation of the contact law, and |F_t| <= mu_surf |F_n| holds for
    every contact (with many contacts at the cap: the limit is exercised)."""
    pk = channel_packing()
    eng = channel_engine(pk)  # lid: translating, servo frozen
    eng.set_wall_velocity(1, (2.0, 0.0))
    eng.run(3000)  # get sliding going
    prev = snapshot(eng)
    capped = 0
    straddling = 0
    for _ in range(150):
        eng.run(1)
        cur = snapshot(eng)
        out = replay_contacts(eng, prev, cur)
        assert out["f_err"] < 1e-9 and out["tq_err"] < 1e-9, out
        assert out["h_err"] < 1e-9, out["h_err"]
        assert not out["unlisted"], out["unlisted"]
        fn = out["fn"]
        eng_ft = -eng.material.kt * out["eng_h"]
        # (round-off: F_n of a contact at the cap can be a near-cancellation of spring and
        # dashpot, so the slack is relative to the largest contact force)
        assert np.all(np.abs(eng_ft) <= MU * np.abs(fn) + 1e-9 * np.abs(fn).max())
        capped += out["capped"]
        i, j = out["pairs"].T
        straddling += int(np.sum(np.abs(cur["x"][i, 0] - cur["x"][j, 0]) > pk["Lx"] / 2))
        prev = cur
    assert capped > 50, capped
    assert straddling > 100, straddling  # histories across the periodic seam were checked too


def test_no_contact_missed_at_neighbour_list_rebuilds():
    """A fast, frictional gas with a thin skin (rebuild every few steps): the forces of every
    step equal the numpy contact law over all touching pairs, histories carried across every
    rebuild.  (Before the fix, a pair that closed the skin in the step that triggered the
    rebuild was missing from that step's forces.)"""
    eng = gas_engine(friction=True, dt_frac=0.1)  # e = 0.5, skin 0.05, 36 grains, L = 9
    # (a) the worst case, made on purpose: a head-on pair just beyond the skin whose approach
    # crosses skin/2 per grain (the rebuild trigger) in the very step in which it touches
    L, n, V = 9.0, 36, 1.0
    g = np.arange(6) * 1.5 + 0.75
    x = np.stack(np.meshgrid(g, g), -1).reshape(-1, 2)
    r = np.full(n, 0.5)
    vdt = V * eng.dt_value
    k = math.ceil(0.025 / vdt)            # the step where each grain has moved > skin / 2
    assert k * vdt - 0.025 > 0.3 * vdt    # ... by more than the extra gap below
    x[1, 0] = x[0, 0] + 1.0 + 0.05 + 0.3 * vdt  # gap = skin + 0.3 V dt
    v = np.zeros((n, 2))
    v[0, 0], v[1, 0] = V, -V
    eng.set_state(x, r, np.zeros(n, int), v=v)
    prev = snapshot(eng)
    for s in range(k + 3):
        eng.run(1)
        cur = snapshot(eng)
        out = replay_contacts(eng, prev, cur)
        assert not out["unlisted"], (eng.step, out["unlisted"])
        assert out["f_err"] < 1e-9, (eng.step, out["f_err"])
        prev = cur
    assert len(out["fn"]) == 1  # they did touch
    # (b) a fast frictional gas, spinning
    rng = np.random.default_rng(7)
    x, r = random_gas(n, L, rng)
    eng.set_state(x, r, np.zeros(n, int), v=rng.normal(0, 3.0, (n, 2)),
                  omega=rng.normal(0, 3.0, n))
    prev = snapshot(eng)
    nb0 = eng.n_rebuilds
    contacts = 0
    for _ in range(800):
        eng.run(1)
        cur = snapshot(eng)
        out = replay_contacts(eng, prev, cur)
        assert out["f_err"] < 1e-9 and out["tq_err"] < 1e-9, (eng.step, out)
        assert out["h_err"] < 1e-9, (eng.step, out["h_err"])
        assert not out["unlisted"], (eng.step, out["unlisted"])
        contacts += len(out["fn"])
        prev = cur
    assert eng.n_rebuilds - nb0 > 100
    assert contacts > 500
