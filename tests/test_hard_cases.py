"""Hard cases for the DEM engine and the limits that guard them (granflow/dem/limits.py).

* a chute far below mu_s started from rest stays static (no creep, no blow-up);
* float32 with stiff grains really loses the overlaps (so check_precision guards a real
  failure), float64 does not;
* the largest stable time step: the bound of limits.stable_dt_bound against the step at which
  a dense packing stops coming to rest and the step at which sheared runs fail;
* servo walls: the explicit-update limit (chatter grows below it, not above), the paper's
  under-damped regime (the chute never arrests) and over-damped regime (the target pressure
  is not reached), against the paper's g_p;
* grains crossing periodic boundaries at high speed: Galilean invariance of the collisions,
  momentum to round-off, nothing lost;
* overlaps far beyond normal mid-run (a doctored checkpoint, an absurd velocity) raise
  EngineError naming the grain and the step, never NaNs.

Units d = rho_s = P = 1, m = pi/4, k_n = 1e4 unless stated.  Small systems (<= ~4e7
grain-steps per test).  Measurements that must run outside the limits (above the stable
step, below the servo bound, float32 with stiff grains) bypass the checks by patching
``granflow.dem.limits`` (the engine calls them through the module).  float32 needs its own
Taichi runtime, so that test runs this file as a script in a subprocess
(``python tests/test_hard_cases.py precision-worker``).
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest

from granflow import units
from granflow.dem import Effects, Engine, EngineError, Material, Wall
from granflow.dem import limits
# the real checks (no_checks() patches the module's attributes, which the engine calls)
from granflow.dem.limits import check_dt, check_precision, check_servo

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
SQ = math.sqrt(units.GRAIN_MASS * 1e4)   # sqrt(m k_n) at k_n = 1e4


def no_checks(monkeypatch):
    """Let the engine run outside the limits (to measure what the limits guard against)."""
    monkeypatch.setattr(limits, "check_dt", lambda *a, **k: [])
    monkeypatch.setattr(limits, "check_servo", lambda *a, **k: [])
    monkeypatch.setattr(limits, "check_precision", lambda *a, **k: [])


# ----------------------------------------------------------------------- shared scenes
@pytest.fixture(scope="module")
def planar():
    """The cached 106-grain planar packing (L = 10 d, H ~ 11.7 d, k_n/P = 1e4, settled at
    P = 1 under the paper's servo) and one engine for it."""
    from granflow.scenes import planar_packing

    pk = planar_packing(106, 0, length=10)
    mat = pk.material()
    eng = Engine.acquire(pk.effects(), mat, pk.n_total, dt=0.05 * mat.tau_c(),
                         bounds=pk.bounds(), max_radius=max(0.5, float(pk.radius.max())))
    return pk, eng


def load(planar, dt_frac, *, g_p=None, P=1.0, v_wall=0.0):
    """Reset the planar engine to the packing at dt = dt_frac tau_c, servo (g_p, P)."""
    pk, eng = planar
    mat = eng.material
    eng.set_dt(dt_frac * mat.tau_c())
    free = pk.kind == 0
    v = np.where(free[:, None], pk.v, 0.0)
    if v_wall:
        v[free, 0] += v_wall * np.clip(pk.x[free, 1] / pk.H, 0.0, 1.0)
    eng.set_state(pk.x, pk.radius, pk.kind, v=v, omega=np.where(free, pk.omega, 0.0))
    eng.set_servo(1, P, pk.L, units.g_p(mat.kn) if g_p is None else g_p)
    eng.set_wall_velocity(1, (v_wall, 0.0))
    eng.wall_sums(reset=True)
    return eng


@pytest.fixture(scope="module")
def chute():
    """The W = 10 d, L = 12 d chute (127 grains) at dt = 0.1 tau_c, paper's g_p."""
    from scene_helpers import channel_scene

    return channel_scene("chute", 10.0, length=12.0, dt_over_tauc=0.1, g_p_factor=100.0)


def chute_history(sc, eng, T, every=2.0, t_creep=50.0):
    """KE per grain every ``every`` time units, wall observables, creep after t_creep."""
    per = int(round(every / eng.dt_value))
    ke, x0, disp = [], None, []
    eng.wall_sums(reset=True)
    for b in range(int(round(T / every))):
        eng.run(per)
        ke.append(float(eng.kinetic_energy().mean()))
        disp.append(float(eng.s.w_disp.to_numpy()[1, 1]))
        if x0 is None and (b + 1) * every >= t_creep:
            x0 = eng.state()["x"][: sc.n_free].copy()
            eng.wall_sums(reset=True)
    obs = sc.wall_observables(eng.wall_sums(reset=True))
    d = eng.state()["x"][: sc.n_free] - x0
    d[:, 0] -= sc.L * np.round(d[:, 0] / sc.L)
    return np.array(ke), obs, float(np.abs(d).max()), np.array(disp)


# ----------------------------------------------------------------------- static chute
@pytest.mark.parametrize("mu_wall", [0.15, 0.22])
def test_chute_below_mu_s_started_from_rest_stays_static(chute, mu_wall):
    """mu_wall well below mu_s = 0.272, from the packing at rest (no flowing start): the
    elastic transient of switching gravity on decays, KE per grain falls below 1e-7 P d^2
    within 50 time units and stays there to t = 300 (no creep, no blow-up, no servo
    chatter: it decays to round-off), and the walls carry the weight (mu_wall measured =
    imposed, P_meas = P_wall)."""
    eng = chute.engine(mu_wall, linear_profile=False)
    ke, obs, creep, disp = chute_history(chute, eng, 300.0)
    assert ke[:5].max() > 1e-6          # there was a transient to decay
    assert ke[25:].max() < 1e-7, ke[25:].max()
    assert ke[-1] < 1e-15, ke[-1]        # static to round-off, not a slow creep
    assert creep < 1e-6, creep           # grains did not move after t = 50
    assert obs["mu_wall"] == pytest.approx(mu_wall, abs=0.002)
    assert obs["P_meas"] == pytest.approx(1.0, abs=0.005)
    assert np.ptp(disp[25:]) < 1e-6      # the servo wall is at rest too


# ----------------------------------------------------------------------- float32
def _pile(seed=3, L=10, nrows=5):
    """40 free grains (8 per row, +-20 %) above a bumpy floor row (wall 1), periodic x."""
    rng = np.random.default_rng(seed)
    xs = np.arange(L) + 0.5
    floor = np.stack([xs, np.zeros(L)], 1)
    rf = 0.5 * (1 + 0.1 * rng.uniform(-1, 1, L))
    gx, gy = np.meshgrid((np.arange(8) + 0.5) * L / 8, 1.3 + 1.25 * np.arange(nrows))
    xf = np.stack([gx.ravel() + 0.05 * rng.uniform(-1, 1, gx.size), gy.ravel()], 1)
    r = 0.5 * (1 + 0.2 * rng.uniform(-1, 1, len(xf)))
    return (float(L), np.vstack([xf, floor]), np.concatenate([r, rf]),
            np.concatenate([np.zeros(len(xf), int), np.ones(L, int)]))


def precision_worker(kn=1e5, T=5.0, seeds=(3,)):
    """(subprocess) The pile settled under gravity in float64 (floor pressure P = 1, i.e.
    bottom overlaps ~ P d / k_n = 1e-5 d), then continued for T time units in float64 and
    float32, at the origin (|x| < 11) and shifted by 55 d (|x| ~ 60, the paper's box)."""
    no_checks(pytest.MonkeyPatch())
    print(json.dumps([_precision_pile(seed, kn, T) for seed in seeds]))


def _precision_pile(seed, kn, T):
    L, X, R, K = _pile(seed)
    nf = int((K == 0).sum())
    M = np.pi * R[:nf] ** 2
    G = L / M.sum()                        # weight / L = P = 1
    W = M.sum() * G
    mat = Material(kn=kn, e=0.1, mu_surf=0.4)
    eff = Effects(friction=True, gravity=True, periodic=(True, False), walls=(Wall("floor"),))

    def engine(prec, off):
        return Engine.acquire(eff, mat, len(R), dt=0.05 * mat.tau_c(), precision=prec,
                              bounds=((off, off + L), (off - 1, off + 10)))

    eng = engine("float64", 0.0)
    eng.set_state(X, R, K)
    eng.set_gravity((0, -G))
    for k in range(60):
        eng.run(int(2.0 / eng.dt_value))
        if k > 5 and eng.kinetic_energy().mean() < 1e-12:
            break
    st = eng.state()
    x_eq, v_eq, om_eq = st["x"].copy(), st["v"].copy(), st["om"].copy()
    out = {}
    for prec, off in (("float64", 0.0), ("float64", 55.0), ("float32", 0.0), ("float32", 55.0)):
        eng = engine(prec, off)
        eng.set_state(x_eq + off, R, K, v=v_eq, omega=om_eq)
        eng.set_gravity((0, -G))
        n = int(T / eng.dt_value) // 200
        F, ke = [], []
        for _ in range(200):
            eng.run(n)
            F.append(-float(eng.wall_forces()[0][0][1]) / W)
            ke.append(float(eng.kinetic_energy().mean()))
        x1 = eng.state()["x"][:nf].astype(float) - off
        F = np.array(F)
        out[f"{prec}:{off:g}"] = dict(
            ke=float(np.mean(ke[100:])), F_maxdev=float(np.abs(F - 1).max()),
            creep=float(np.abs(x1 - x_eq[:nf]).max()),
            finite=bool(np.isfinite(x1).all()))
    return out


#: packings of the float32 test: its assertions hold for the median over these, with margins
#: measured over seeds 0..7 (the docstring)
PRECISION_SEEDS = (0, 1, 2, 3)


def test_float32_cannot_hold_stiff_overlaps_in_a_paper_size_box():
    """k_n/P = 1e5: overlaps ~1e-5 d.  At |x| ~ 60 d float32's coordinate spacing is 3.8e-6 d
    (2.6 spacings per overlap): the static pile keeps a kinetic-energy floor far above
    float64's and above the 1e-7 P d^2 arrest criterion, so a float32 run there can never be
    called arrested.  float64 is the same at the origin and shifted by 55 d; float32 at the
    origin (|x| < 11: 4x finer spacing) is much less wrong.  check_precision refuses the
    first case and warns for the second.

    Taichi compiles for the host CPU, so each pile's trajectory (and its floor) differs
    between CPUs; the assertions are on the median over four packings, with margins from
    piles 0..7 measured on an AMD EPYC host (2026-12-24): float32 at 55 d, KE floor 2.6e-7 ..
    4.6e-6 P d^2 (median 8e-7; on an Intel Xeon the pile of seed 3 gave > 1e-6 where the
    EPYC gives 2.6e-7); float32 at the origin 1.3e-8 .. 5.7e-8 (median 3e-8); float64
    1e-16 .. 6e-13.  Creep and the floor force's wander were also measured and are left out:
    they scatter between packings as much as between precisions (float32 at 55 d crept
    1.8e-6 .. 9.5e-6 d, float64 4e-6 .. 2.7e-5 d)."""
    p = subprocess.run([sys.executable, str(Path(__file__).resolve()), "precision-worker",
                        *map(str, PRECISION_SEEDS)],
                       capture_output=True, text=True, timeout=600, cwd=str(ROOT))
    assert p.returncode == 0, p.stderr[-3000:]
    piles = json.loads(p.stdout.strip().splitlines()[-1])
    assert len(piles) == len(PRECISION_SEEDS)
    for r in piles:
        assert all(v["finite"] for v in r.values())
        f64, f64s, f32s = r["float64:0"], r["float64:55"], r["float32:55"]
        # float64 does not care where the box is
        assert f64s["ke"] == pytest.approx(f64["ke"], rel=1e-3, abs=1e-16)
        assert f64s["creep"] == pytest.approx(f64["creep"], abs=1e-9)
        assert f64["ke"] < 1e-10
        # float32 at |x| ~ 60 keeps a floor orders of magnitude above float64's
        assert f32s["ke"] > 1e4 * f64s["ke"], (f32s, f64s)

    def median(key):
        return float(np.median([r[key]["ke"] for r in piles]))

    # ... above the arrest criterion (7x on the median measured), where float32 at the
    # origin stays below it (3x) ...
    assert median("float32:55") > 1e-7, piles
    assert median("float32:0") < 1e-7, piles
    # ... and it is the coordinate magnitude that matters, as the check assumes: 4x coarser
    # spacing, a floor more than 4x higher (23x measured; ~16x if it goes as the square)
    assert median("float32:55") > 4 * median("float32:0"), piles
    stiff = Material(kn=1e5)
    with pytest.raises(ValueError, match=r"float32 cannot resolve overlaps of 1e-05 d .* "
                                         r"\|x\| up to 65 d.*use float64"):
        check_precision("float32", stiff, ((55.0, 65.0), (54.0, 65.0)))
    assert len(check_precision("float32", stiff, ((0.0, 10.0), (-1.0, 10.0)))) == 1
    assert check_precision("float64", stiff, ((55.0, 65.0), (54.0, 65.0))) == []
    assert limits.overlap_resolution("float32", stiff, [60.0]) == pytest.approx(2.62, abs=0.01)
    # the paper's cell at k_n/P = 1e4 in float32: warned (26 spacings), not refused
    assert len(check_precision("float32", Material(kn=1e4), (60.0, 75.0))) == 1


# ----------------------------------------------------------------------- time step
def _amplification(w_dt, c_dt):
    """The engine's step (kick, drift with the predicted velocity for the dashpot, kick) on
    x'' = -w^2 x - c v_pred, as a matrix on (x, v, a) with dt = 1."""
    M = np.zeros((3, 3))
    for k in range(3):
        x, v, a = np.eye(3)[k]
        vh, vp = v + a / 2, v + a
        x1 = x + vh
        a1 = -w_dt**2 * x1 - c_dt * vp
        M[:, k] = [x1, vh + a1 / 2, a1]
    return np.abs(np.linalg.eigvals(M)).max()


def test_stable_dt_bound_is_the_schemes_own_limit():
    """The closed form of stable_dt_bound equals the stability edge of the engine's scheme
    for the lightest pair (found from the amplification matrix, independently); the normal
    dashpot, not the 1.22x faster tangential mode, binds at e = 0.1; and the numbers."""
    mat = Material()
    tc = mat.tau_c()
    rmin = 0.4
    meff = 0.5 * math.pi * rmin**2
    w = math.sqrt(mat.kn / meff)
    c = units.damping_ratio(mat.e) * w
    dt = limits.stable_dt_bound(mat, rmin)
    assert _amplification(w * dt * 0.999, c * dt * 0.999) <= 1 + 1e-9
    assert _amplification(w * dt * 1.01, c * dt * 1.01) > 1 + 1e-4
    tangential = 2.0 / math.sqrt(3 * mat.kt / meff)
    assert dt < 0.5 * tangential
    assert dt / tc == pytest.approx(0.2127, abs=5e-4)
    assert limits.stable_dt_bound(mat, rmin, network=limits.DENSE_NETWORK) / tc == \
        pytest.approx(0.1135, abs=5e-4)
    # e = 1: no dashpot, the tangential mode binds (omega_t dt = 2)
    el = Material(e=1.0)
    assert limits.stable_dt_bound(el, rmin) == pytest.approx(2.0 / math.sqrt(3 * el.kt / meff))


def _static_ke(planar, c, T=20.0):
    eng = load(planar, 0.05)
    eng.set_dt(c * eng.material.tau_c())
    per = int(T / eng.dt_value) // 20
    ke = []
    for _ in range(20):
        eng.run(per)
        ke.append(float(np.median(eng.kinetic_energy())))   # (immune to a free rattler)
    return np.array(ke)


def test_dense_packing_stops_coming_to_rest_above_the_stable_dt(planar, monkeypatch):
    """The settled packing (median KE per grain ~6e-9 P d^2 at the start) at dt = c tau_c
    with the servo on: at c = 0.1, 0.11 it comes to rest (median KE -> round-off, 1e-16); at
    0.13 and 0.16 it is linearly unstable and rattles instead (median KE held at ~1e-6).  The bound for this very packing
    (network_factor, 1.98) falls between; the dense default (0.1135) is below the measured
    onset; check_dt refuses the rattling steps and accepts the paper's 0.1 with warnings."""
    no_checks(monkeypatch)
    pk, eng = planar
    mat = eng.material
    tc = mat.tau_c()
    ke = {c: _static_ke(planar, c) for c in (0.1, 0.11, 0.13, 0.16)}
    for c in (0.1, 0.11):
        assert ke[c][-1] < 1e-10, (c, ke[c])     # 4 decades below the rattling ones
    for c in (0.13, 0.16):
        assert ke[c][-5:].min() > 1e-7, (c, ke[c])
    a = limits.network_factor(pk.x, pk.radius, pk.kind, mat, pk.bounds(), (True, False))
    rmin = float(pk.radius[pk.kind == 0].min())
    own = limits.stable_dt_bound(mat, rmin, network=a) / tc
    assert 0.11 < own < 0.13, (a, own)
    dense = limits.stable_dt_bound(mat, rmin, network=limits.DENSE_NETWORK) / tc
    assert 0.1 < dense <= 1.05 * own     # (this packing is about as dense as the default)
    for c in (0.13, 0.16):
        with pytest.raises(ValueError, match=rf"dt = {c:g} tau_c is above the stable step"):
            check_dt(c * tc, mat, rmin)
    assert check_dt(0.05 * tc, mat, rmin) == []
    msgs = check_dt(0.1 * tc, mat, rmin)            # paper-size packings rattle
    assert len(msgs) == 1 and "paper-size" in msgs[0]
    msgs = check_dt(0.11 * tc, mat, rmin)
    assert len(msgs) == 2 and "beyond the paper's largest step" in msgs[1]


def test_sheared_packing_blows_up_at_the_lightest_pairs_bound(planar, monkeypatch):
    """Sheared at v_wall = 0.5 (I ~ 0.04): dt = 0.2 tau_c still runs (5 time units, KE
    bounded), 0.25 and 0.3 tau_c fail with an overlap error (never NaN): the blow-up lies in
    (0.2, 0.25] tau_c, bracketing the lightest pair's bound 0.2127, and check_dt refuses
    all three."""
    no_checks(monkeypatch)
    pk, eng = planar
    mat = eng.material
    tc = mat.tau_c()
    outcome = {}
    for c in (0.2, 0.25, 0.3):
        eng = load(planar, 0.05, v_wall=0.5)
        eng.set_dt(c * tc)
        ke = 0.0
        try:
            for _ in range(10):
                eng.run(int(0.5 / eng.dt_value))
                ke = max(ke, float(eng.kinetic_energy().mean()))
            outcome[c] = "ran" if ke < 1.0 else f"KE {ke:.3g}"
        except EngineError as e:
            assert "overlap of grain" in str(e)
            outcome[c] = "failed"
        assert np.all(np.isfinite(eng.s.x.to_numpy())) and np.all(np.isfinite(eng.s.v.to_numpy()))
    # 0.2 tau_c is at the edge: it runs, bounded or heating (KE ~ 2 with the semi-implicit
    # servo), never failing; above the bound it fails with an overlap error
    assert outcome[0.2] != "failed" and outcome[0.25] == outcome[0.3] == "failed", outcome
    pair = limits.stable_dt_bound(mat, 0.4) / tc
    assert 0.2 < pair <= 0.25
    for c in outcome:
        with pytest.raises(ValueError):
            check_dt(c * tc, mat, 0.4)


# ----------------------------------------------------------------------- servo
def _chatter(eng, T, blocks=10):
    """Amplitude of the step-to-step alternation of the servo wall's velocity, per block."""
    per = max(1, int(T / eng.dt_value) // blocks)
    amp = []
    for _ in range(blocks):
        eng.run(per)
        s1 = float(eng.s.w_sv[1])
        eng.run(1)
        amp.append(abs(float(eng.s.w_sv[1]) - s1) / 2)
    return np.array(amp)


@pytest.mark.parametrize("dt_frac", [0.1, 0.02])
def test_servo_has_no_chatter_below_the_explicit_limit(planar, monkeypatch, dt_frac):
    """The packing at rest under the servo (P = 1, L = 10 d), 30 % below servo_g_min, the
    measured limit of the explicit law w = (F_n - P L) / g_p below which the wall's velocity
    flips sign every step and the alternation grows to > 1e-3 d per time unit within a few
    time units.  The engine's law is semi-implicit in the wall contacts' dashpots
    (engine._move_walls), so the alternation stays at round-off there too, and check_servo
    does not refuse the value."""
    no_checks(monkeypatch)
    pk, eng = planar
    mat = eng.material
    dt = dt_frac * mat.tau_c()
    gmin = limits.servo_g_min(dt, mat.kn, pk.L, e=mat.e)
    eng = load(planar, dt_frac, g_p=0.7 * gmin)
    amp = _chatter(eng, 3.0)
    assert np.all(np.isfinite(eng.s.x.to_numpy()))
    assert amp.max() < 1e-5, amp
    assert 2 * dt * mat.kn * pk.L < 0.7 * gmin       # the preparation's old rule
    assert check_servo(0.7 * gmin, dt, mat.kn, pk.L, e=mat.e) == []


def test_underdamped_servo_chute_still_arrests(chute, monkeypatch):
    """Section 4.3 warns that g_p ~ sqrt(m k_n) keeps the wall oscillating so that flow never
    ceases.  With the explicit servo law that was what happened here (the wall chattered,
    KE > 1e-7 P d^2 for 100 time units at mu_wall = 0.15); with the semi-implicit law the
    chute of the static test arrests as with the paper's g_p, holding P_wall.  check_servo
    still flags the regime as under-damped."""
    no_checks(monkeypatch)
    eng = chute.engine(0.15, linear_profile=False)
    g_p = 1.0 * SQ
    eng.set_servo(1, 1.0, chute.L, g_p)
    ke, obs, creep, disp = chute_history(chute, eng, 100.0)
    assert ke[-5:].max() < 1e-7, ke[-5:]
    assert np.abs(disp).max() < 0.1 and np.all(np.isfinite(ke))
    assert obs["P_meas"] == pytest.approx(1.0, abs=0.05)
    assert any("under-damped" in m for m in
               check_servo(g_p, eng.dt_value, eng.material.kn, chute.L, strict=False))


def test_overdamped_servo_does_not_reach_the_target_pressure(planar, monkeypatch):
    """A step of the target from 1 to 1.3: with the paper's g_p = 100 sqrt(m k_n) the wall
    pressure is within 2 % of it after 16-20 time units; with g_p = 3e4 sqrt(m k_n)
    (over-damped, section 4.3) it is still > 15 % short, the wall having barely moved.  Both
    stay bounded.  check_servo warns for the over-damped value only."""
    no_checks(monkeypatch)
    pk, eng = planar
    P1 = 1.3
    res = {}
    for f in (100.0, 3e4):
        eng = load(planar, 0.1, g_p=f * SQ, P=P1)
        n = int(4.0 / eng.dt_value)
        for _ in range(4):
            eng.run(n)
        eng.wall_sums(reset=True)
        eng.run(n)
        s = eng.wall_sums(reset=True)
        res[f] = (s["normal"][1] / s["steps"] / pk.L / P1 - 1.0,
                  float(eng.s.w_disp.to_numpy()[1, 1]), float(eng.kinetic_energy().mean()))
    assert abs(res[100.0][0]) < 0.02, res
    assert res[3e4][0] < -0.15, res
    assert abs(res[3e4][1]) < 0.1 * abs(res[100.0][1]), res
    assert max(r[2] for r in res.values()) < 1e-5
    dt = eng.dt_value
    assert check_servo(100 * SQ, dt, 1e4, pk.L) == []
    msgs = check_servo(3e4 * SQ, dt, 1e4, pk.L)
    assert len(msgs) == 1 and "over-damped" in msgs[0]


# ----------------------------------------------------------------------- periodic, fast
def test_periodic_crossings_at_high_speed_match_the_rest_frame():
    """A frictional (e = 0.5) gas of 40 grains in a periodic 10 d box, no walls, drifting at
    U with |U| dt = 0.19 d per step (just under the skin, 0.2 d: the list is rebuilt every
    step) for 2000 steps: 34 crossings of the box along x, ~8 collisions per grain, many
    across the seams.  Against the same gas without the drift: positions (minus U t),
    relative velocities, spins, touching pairs and tangential histories agree to round-off
    (every collision, across a seam or not, is the same); momentum is conserved to 1e-12 of
    sum m |v|; every grain stays inside [0, L) at every sample."""
    from dem_helpers import momentum, random_gas

    L, n = 10.0, 40
    rng = np.random.default_rng(7)
    x, r = random_gas(n, L, rng)
    kind = np.zeros(n, int)
    mat = Material(kn=1e4, e=0.5, mu_surf=0.4)
    dt = 0.05 * mat.tau_c()
    eng = Engine(Effects(friction=True, periodic=(True, True)), mat, n, dt=dt,
                 bounds=((0.0, L), (0.0, L)))
    v = rng.normal(0.0, 3.0, (n, 2))
    om = rng.normal(0.0, 3.0, n)
    U = np.array([0.17, -0.08]) / dt
    steps, every = 2000, 20

    def run(drift):
        eng.set_state(x, r, kind, v=v + drift, omega=om)
        P0 = momentum(eng)
        scale = float(np.sum(np.pi * r**2 * np.linalg.norm(v + drift, axis=1)))
        nb0 = eng.n_rebuilds
        out = []
        for k in range(steps // every):
            eng.run(every)
            st = eng.state()
            assert np.all(st["x"] >= 0.0) and np.all(st["x"] < L), k
            assert np.all(np.isfinite(st["x"])) and np.all(np.isfinite(st["v"]))
            assert np.abs(momentum(eng) - P0).max() < 1e-12 * scale, k
            c = eng.contacts()
            d = st["x"][c["pairs"][:, 1]] - st["x"][c["pairs"][:, 0]]
            dm = d - L * np.round(d / L)
            touch = np.linalg.norm(dm, axis=1) < r[c["pairs"][:, 0]] + r[c["pairs"][:, 1]]
            hist = {tuple(p): h for p, h, t in zip(c["pairs"], c["hist"], touch) if t}
            seam = int(np.sum(touch & np.any(np.abs(d) > L / 2, axis=1)))
            out.append((st["x"].copy(), st["v"].copy(), st["om"].copy(), hist, seam))
        return out, eng.n_rebuilds - nb0

    fast, nb_fast = run(U)
    rest, _ = run(np.zeros(2))
    assert nb_fast >= steps - 5        # a rebuild before every step's forces
    collided = seams = 0
    for k, (a, b) in enumerate(zip(fast, rest)):
        t = (k + 1) * every * dt
        dx = a[0] - U * t - b[0]
        dx -= L * np.round(dx / L)
        assert np.abs(dx).max() < 1e-7, (k, np.abs(dx).max())
        assert np.abs(a[1] - U - b[1]).max() < 1e-7, k
        assert np.abs(a[2] - b[2]).max() < 1e-7, k
        assert a[3].keys() == b[3].keys(), k
        for p, h in b[3].items():
            assert abs(a[3][p] - h) < 1e-9, (k, p)
        collided += len(b[3])
        seams += a[4]
    assert U[0] * steps * dt / L > 30
    assert collided > 100 and seams > 5, (collided, seams)


# ----------------------------------------------------------------------- absurd overlaps
def test_checkpoint_problem_finds_doctored_states(planar):
    pk, eng = planar
    eng = load(planar, 0.1, v_wall=0.3)
    eng.run(200)
    st = eng.state()
    rad, kind = eng.s.rad.to_numpy(), eng.s.kind.to_numpy()
    args = (rad, kind, st["pairs"], eng.bounds, eng.effects.periodic)
    assert limits.checkpoint_problem(st["x"], *args, step=int(st["step"])) is None
    x = st["x"].copy()
    x[50] = x[10] + [0.1, 0.0]
    msg = limits.checkpoint_problem(x, *args, step=int(st["step"]))
    assert msg is not None and f"step {int(st['step'])}: overlap of grain 10 with grain 50" in msg
    # a touching pair dropped from the list (its force would be silently absent)
    ov = rad[st["pairs"][:, 0]] + rad[st["pairs"][:, 1]] - np.linalg.norm(
        _min_image(st["x"][st["pairs"][:, 1]] - st["x"][st["pairs"][:, 0]], pk.L), axis=1)
    k = int(np.flatnonzero(ov > 0)[0])
    a, b = st["pairs"][k]
    msg = limits.checkpoint_problem(st["x"], rad, kind, np.delete(st["pairs"], k, axis=0),
                                    eng.bounds, eng.effects.periodic, step=7)
    assert msg is not None and f"step 7: grains {a} and {b} touch but are not in" in msg


def _min_image(d, L):
    d = np.array(d, dtype=float)
    d[:, 0] -= L * np.round(d[:, 0] / L)
    return d


def test_teleported_grain_in_restored_state_raises_at_once(planar):
    """A checkpoint doctored so that grain 50 sits 0.1 d from the centre of grain 10 (4 d
    from its old place, so the pair is not in the checkpoint's neighbour list): the engine
    refuses it at once, naming the grains and the step -- it used to run on for ~190 steps
    with the pair's force silently absent, until a list rebuild found the overlap."""
    pk, eng = planar
    eng = load(planar, 0.1, v_wall=0.3)
    eng.run(200)
    st = eng.state()
    step = int(st["step"])
    st["x"] = st["x"].copy()
    st["x"][50] = st["x"][10] + [0.1, 0.0]
    with pytest.raises(EngineError, match=rf"step {step}\b.*grain (10|50)\b"):
        eng.restore(st)
        eng.run(1)
    assert np.all(np.isfinite(eng.s.x.to_numpy()))


@pytest.mark.parametrize("speed,axis,expect", [
    (0.45, 0, r"overlap of grain \d+"),     # 0.45 d per step along the periodic axis
    (3.7, 0, r"overlap of grain \d+"),      # jumps 3.7 d into the packing
    (1e4, 1, r"grain 50 left the domain"),  # out through the walls' bounds
])
def test_absurd_velocity_mid_run_raises_naming_grain_and_step(planar, speed, axis, expect):
    pk, eng = planar
    eng = load(planar, 0.1, v_wall=0.3)
    eng.run(200)
    st = eng.state()
    st["v"] = st["v"].copy()
    st["v"][50] = 0.0
    st["v"][50, axis] = speed / eng.dt_value if speed < 100 else speed
    eng.restore(st)
    s0 = eng.step
    with pytest.raises(EngineError, match=rf"step (\d+): {expect}") as info:
        eng.run(500)
    failed_at = int(str(info.value).split(":")[0].split()[1])
    assert s0 <= failed_at <= s0 + 2, (s0, str(info.value))
    assert np.all(np.isfinite(eng.s.x.to_numpy())) and np.all(np.isfinite(eng.s.v.to_numpy()))


# ----------------------------------------------------------------------- wiring
def test_engine_applies_the_limits(planar):
    """The engine calls the checks: a time step above the dense bound is refused (set_dt /
    set_state), the paper's 0.1 tau_c warns, float32 with stiff grains in a 60 d box is
    refused before Taichi is touched, and a servo below the chatter limit is refused or
    warned about (under-damped)."""
    pk, eng = planar
    mat = eng.material
    tc = mat.tau_c()
    load(planar, 0.05)
    with pytest.raises(ValueError, match="above the stable step"):
        eng.set_dt(0.15 * tc)
    eng.set_dt(0.05 * tc)
    with pytest.warns(limits.GranflowWarning, match="paper-size"):
        eng.set_dt(0.1 * tc)
    eng.set_dt(0.05 * tc)
    import inspect

    import granflow.dem.engine as em

    # (an unwired engine would re-initialise Taichi for float32, killing every other engine)
    assert "check_precision" in inspect.getsource(em.Engine.__init__), "not wired"
    with pytest.raises(ValueError, match="float32 cannot resolve overlaps"):
        Engine(pk.effects(), Material(kn=1e5), pk.n_total, dt=0.01 * tc, precision="float32",
               bounds=((0.0, 60.0), (-1.0, 64.0)))
    with warnings.catch_warnings(record=True) as rec:
        warnings.simplefilter("always")
        eng.set_servo(1, 1.0, pk.L, 1.0 * SQ)
    assert any(issubclass(w.category, limits.GranflowWarning)
               and "under-damped" in str(w.message) for w in rec)
    eng.set_servo(1, 1.0, pk.L, 100 * SQ)


if __name__ == "__main__":
    if sys.argv[1:2] == ["precision-worker"]:
        precision_worker(seeds=tuple(int(a) for a in sys.argv[2:]) or (3,))
    else:
        sys.exit(f"usage: {sys.argv[0]} precision-worker")
