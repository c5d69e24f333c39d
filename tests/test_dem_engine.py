"""The DEM engine as an integrator: energy and momentum conservation, periodic boundaries,
determinism (thread count, checkpoint/restart), stability, compile-time specialisation and
the errors that stop a run.

Small systems (tens to ~130 grains), units d = rho_s = 1, P = 1.
"""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from dem_helpers import (MASS, channel_engine, channel_packing, elastic_energy, gas_engine,
                         momentum, random_gas, shared_engine, state_hash, total_energy)
from granflow.dem import Effects, Engine, EngineError, Material, Wall, WallMode

HERE = Path(__file__).resolve().parent


# ----------------------------------------------------------------------- energy
def test_energy_conserved_over_many_collisions_at_second_order():
    """e = 1, no friction, a periodic gas of 36 disks (~300 collisions in 20 time units):
    kinetic + elastic energy stays within 1% at dt = 0.05 tau_c, and its deviation shrinks as
    dt^2 (velocity Verlet; the slope over dt = 0.1 ... 0.0125 tau_c, averaged over seeds,
    because each collision's error depends on where in a step it starts and ends)."""
    L, n, T = 9.0, 36, 20.0
    eng = gas_engine()  # e = 1, frictionless
    tau = eng.material.tau_c()
    cs = np.array([0.1, 0.05, 0.025, 0.0125])
    rms_all = []
    for seed in (1, 2, 3):
        rng = np.random.default_rng(seed)
        x, r = random_gas(n, L, rng)
        v = rng.normal(0, 1.0, (n, 2))
        v -= v.mean(axis=0)
        rms = []
        for c in cs:
            eng.set_dt(c * tau)
            eng.set_state(x, r, np.zeros(n, int), v=v)
            E0 = total_energy(eng)
            k = int(T / eng.dt_value) // 400
            dE = []
            collided = 0
            for _ in range(400):
                eng.run(k)
                dE.append(total_energy(eng) / E0 - 1)
                collided += eng.n_contacts() > 0
            dE = np.array(dE)
            if c == 0.05:
                assert np.abs(dE).max() < 0.01, (seed, np.abs(dE).max())
            assert collided > 100  # contacts at a quarter of the samples at least: collisions
            rms.append(np.sqrt(np.mean(dE**2)))
        rms_all.append(rms)
    slope = np.polyfit(np.log(cs), np.mean(np.log(rms_all), axis=0), 1)[0]
    assert slope > 1.6 and slope < 2.6, (slope, rms_all)


def groove_engine(dt_frac):
    """A disk resting in the groove between two glued grains under gravity (e = 1, large mu:
    no dissipation), set rocking by an initial spin: a tangential-rotational oscillation
    held by the tangential springs (g_t = 0)."""
    mat = Material(kn=1e4, e=1.0, mu_surf=10.0)
    eng = shared_engine("groove", lambda: Engine(
        Effects(friction=True, gravity=True, walls=(Wall("base"),)), mat, 3,
        dt=dt_frac * mat.tau_c(), bounds=((-5, 5), (-5, 5))))
    eng.set_dt(dt_frac * mat.tau_c())
    r, g = 0.5, 1.0
    # static equilibrium: 2 k_n (2r - D) h / D = m g, D the centre distance, h the height
    lo, hi = 0.61, 2 * r
    for _ in range(200):
        D = 0.5 * (lo + hi)
        if 2 * mat.kn * (2 * r - D) * math.sqrt(D * D - 0.36) / D > MASS * g:
            lo = D
        else:
            hi = D
    x = np.array([[0.0, math.sqrt(D * D - 0.36)], [-0.6, 0.0], [0.6, 0.0]])
    eng.set_state(x, np.full(3, r), np.array([0, 1, 1]), omega=np.array([1e-2, 0, 0]))
    eng.set_gravity((0.0, -g))
    return eng


def test_energy_conserved_with_tangential_springs():
    """With friction but no sliding and e = 1 nothing dissipates (g_t = 0): the rocking disk's
    energy (kinetic + normal and tangential springs + gravity) is conserved to O(dt^2).
    (Before the fix the tangential increment used the predicted end-of-step velocity, a hidden
    tangential damping: half the rocking energy was gone in 50 tau_c at dt = 0.01 tau_c.)"""
    dev = {}
    for c in (0.02, 0.01):
        eng = groove_engine(c)
        g = (0.0, -1.0)
        E0 = total_energy(eng, g)
        Erock = 0.25 * MASS * 0.25 * 1e-4  # initial rotational energy
        steps = int(50 * eng.material.tau_c() / eng.dt_value)
        dE = []
        for _ in range(50):
            eng.run(steps // 50)
            dE.append(total_energy(eng, g) - E0)
        dev[c] = np.abs(dE).max() / Erock
        assert eng.n_contacts() == 2
    assert dev[0.01] < 2e-3, dev
    assert 3.0 < dev[0.02] / dev[0.01] < 5.5, dev


# ----------------------------------------------------------------------- periodic box
def test_momentum_conserved_to_round_off_in_periodic_box():
    """No walls, no gravity: frictional, dissipative contacts conserve total momentum exactly
    (pair forces are applied as +f / -f), to ~1e-12 of sum m|v| over thousands of steps."""
    rng = np.random.default_rng(4)
    L, n = 9.0, 36
    x, r = random_gas(n, L, rng)
    eng = gas_engine(friction=True)  # e = 0.5, mu_surf = 0.4
    v = rng.normal(0, 2.0, (n, 2)) + np.array([0.7, -0.3])
    eng.set_state(x, r, np.zeros(n, int), v=v, omega=rng.normal(0, 2.0, n))
    P0 = momentum(eng)
    nb0 = eng.n_rebuilds
    scale = np.sum(np.pi * r**2 * np.linalg.norm(v, axis=1))
    touching = 0
    for _ in range(50):
        eng.run(100)
        touching += eng.n_contacts()
        assert np.abs(momentum(eng) - P0).max() < 1e-12 * scale
    assert touching > 20 and eng.n_rebuilds - nb0 > 10
    ke = eng.kinetic_energy().sum()
    assert ke < 0.5 * 0.5 * np.sum(np.pi * r**2 * np.sum(v * v, axis=1))  # it did dissipate


def oblique_pair(eng, centre, drift):
    """Two grains in a long (soft) oblique frictional contact, spinning, drifting together."""
    c = np.asarray(centre, float)
    x = np.array([c - [0.45, 0.05], c + [0.45, 0.05]])
    vrel = np.array([0.08, 0.5])  # approach + shear
    v = np.array([drift + vrel / 2, drift - vrel / 2])
    eng.set_state(x, np.array([0.5, 0.45]), np.zeros(2, int), v=v, omega=np.array([3.0, -1.0]))


def test_history_continuous_across_periodic_wrap():
    """A pair in sustained sliding/sticking contact that drifts across both periodic seams
    (and through many list rebuilds) has the same tangential history, step by step, as the
    same pair in the middle of the box at rest on average (Galilean invariance; only
    round-off differs)."""
    L = 5.0
    mat = Material(kn=10.0, e=0.3, mu_surf=0.3)  # soft: the contact lasts ~0.5 time units
    make = lambda: Engine(Effects(friction=True, periodic=(True, True)), mat, 2,
                          dt=0.002 * mat.tau_c(), bounds=((0, L), (0, L)), skin=0.05)
    a, b = make(), make()
    oblique_pair(a, (L - 0.2, L - 0.3), np.array([4.0, 3.0]))  # starts at the corner seam
    oblique_pair(b, (L / 2, L / 2), np.zeros(2))
    ha, hb, straddle = [], [], 0
    for _ in range(400):
        a.run(2)
        b.run(2)
        for eng, hs in ((a, ha), (b, hb)):
            c = eng.contacts()
            hs.append(c["hist"][0] if len(c["pairs"]) else 0.0)
        xa = a.s.x.to_numpy()
        if a.n_contacts() and np.any(np.abs(xa[1] - xa[0]) > L / 2):
            straddle += 1
    ha, hb = np.array(ha), np.array(hb)
    assert np.count_nonzero(hb) > 100  # a long contact with a history
    assert straddle > 5 and a.n_rebuilds > 20  # it crossed the seams, through rebuilds
    np.testing.assert_allclose(ha, hb, rtol=0, atol=1e-9 * np.abs(hb).max())
    va, vb = a.s.v.to_numpy(), b.s.v.to_numpy()
    np.testing.assert_allclose(va - va.mean(0), vb - vb.mean(0), atol=1e-9)
    np.testing.assert_allclose(a.s.om.to_numpy(), b.s.om.to_numpy(), atol=1e-9)


# ----------------------------------------------------------------------- determinism
def test_bitwise_identical_with_one_and_two_threads():
    """Same scene, 1 vs 2 CPU threads (separate processes: Taichi fixes the thread count
    once per process): bitwise identical states (hash of x, v, omega, f, pairs, histories,
    wall displacement and servo force)."""
    outs = []
    for threads in (1, 2):
        p = subprocess.run([sys.executable, str(HERE / "dem_determinism_run.py"), str(threads)],
                           capture_output=True, text=True, timeout=300)
        assert p.returncode == 0, p.stderr[-3000:]
        outs.append(p.stdout.strip().splitlines()[-1])
    assert outs[0] == outs[1]
    assert len(outs[0].split()) == 3


def test_checkpoint_restore_continues_bitwise():
    """Checkpoint mid-run (sheared packing, servo lid, friction): restoring into a fresh
    engine, or rewinding the same engine, continues bitwise identically to the uninterrupted
    run, histories and neighbour-list rebuilds included."""
    pk = channel_packing()
    g_p = 100 * math.sqrt(MASS * 1e4)

    def make(copy):
        eng = channel_engine(pk, copy=copy)
        eng.set_wall_velocity(1, (1.0, 0.0))
        eng.set_servo(1, 1.0, pk["Lx"], g_p)
        return eng

    a = make(0)
    a.run(700)
    ck = a.state()
    nb = a.n_rebuilds
    a.run(900)
    assert a.n_rebuilds > nb  # the continuation rebuilt its list
    h_ref = state_hash(a)
    b = make(1)  # another engine of the same scene
    b.restore(ck)
    b.run(400)
    b.run(500)  # in two pieces on purpose
    assert state_hash(b) == h_ref
    a.restore(ck)
    a.run(900)
    assert state_hash(a) == h_ref
    assert np.count_nonzero(ck["hist"]) > 50


# ----------------------------------------------------------------------- stability
def shake(eng, rng, v):
    nf = int(eng.s.n_free[None])
    st = eng.state()
    st["v"] = st["v"].copy()
    st["v"][:nf] += rng.normal(0, v, (nf, 2))
    eng.restore(st)


@pytest.mark.parametrize("kn,dt_frac", [(1e5, 0.01), (1e4, 0.1)], ids=["stiff", "coarse"])
def test_stable_dense_vibrated_and_sheared(kn, dt_frac):
    """Stiff (k_n/P = 1e5 at dt = 0.01 tau_c) and coarse (k_n/P = 1e4 at dt = 0.1 tau_c):
    a dense packing between rough walls, (a) shaken (closed system: its energy may only
    decrease) and (b) sheared by the lid under its servo (kinetic energy stays bounded)."""
    pk = channel_packing()
    rng = np.random.default_rng(1)
    # (a) shaken, lid fixed: kinetic + elastic (normal + tangential) energy never grows
    eng = channel_engine(pk, kn=kn, dt_frac=dt_frac)  # lid at rest, servo frozen
    shake(eng, rng, 0.05)
    E0 = eng.kinetic_energy().sum() + elastic_energy(eng)
    steps = int(2.0 / eng.dt_value)
    E = []
    for _ in range(40):
        eng.run(steps // 40)
        E.append(eng.kinetic_energy().sum() + elastic_energy(eng))
    E = np.array(E)
    assert np.all(np.isfinite(E))
    assert E.max() <= E0 * 1.01, (E.max() / E0)
    assert E[-1] < 0.9 * E0  # (it dissipates: e = 0.1, sliding)
    # (b) sheared at P = 1 (servo lid): no growth of the kinetic energy
    eng = channel_engine(pk, kn=kn, dt_frac=dt_frac)
    eng.set_servo(1, 1.0, pk["Lx"], 100 * math.sqrt(MASS * kn))
    eng.set_wall_velocity(1, (0.5, 0.0))
    steps = int(2.0 / eng.dt_value)
    ke = []
    for _ in range(40):
        eng.run(steps // 40)
        ke.append(eng.kinetic_energy().mean())
    ke = np.array(ke)
    assert np.all(np.isfinite(ke))
    assert ke[20:].max() < 5 * ke[10:20].mean() + 1e-6, ke
    # bounded by the kinetic energy of a grain moving with the lid, m v_lid^2 / 2 ~ 0.1:
    # the lid drags the packing, nothing explodes
    assert ke[20:].mean() < 0.5 * MASS * 0.5**2


# ----------------------------------------------------------------------- specialisation
WALL_STATE = {"w_force", "w_torque", "w_fn", "w_fsum", "w_tsum", "w_fnsum", "w_disp", "w_vel",
              "w_phi", "w_omega", "w_dR", "w_sv", "w_P", "w_L", "w_gp", "w_dir", "w_centre"}
SPEC_SCENES = {
    "bare": Effects(friction=False),
    "friction": Effects(friction=True),
    "gravity_periodic": Effects(friction=False, gravity=True, periodic=(True, False)),
    "wall_fixed": Effects(friction=False, walls=(Wall("w"),)),
    "wall_translate_servo": Effects(friction=False, walls=(
        Wall("w", mode=WallMode.TRANSLATE, servo="translate"),)),
    "wall_rotate": Effects(friction=False, walls=(Wall("w", mode=WallMode.ROTATE),)),
}


@pytest.fixture(scope="module")
def spec():
    """One small engine per scene, compiled while recording which Taichi fields the code of
    each kernel indexes (the AST of every kernel is transformed in Python at each
    compilation, whether the binary then comes from the offline cache or not)."""
    import taichi.lang.impl as impl
    from taichi.lang.field import Field

    seen = {}
    real = impl.subscript

    def spy(ast_builder, value, *indices, **kw):
        if isinstance(value, Field):
            k = impl.get_runtime().current_kernel
            seen.setdefault(k.func.__name__ if k is not None else "?", set()).add(id(value))
        return real(ast_builder, value, *indices, **kw)

    mat = Material()
    out = {}
    mp = pytest.MonkeyPatch()
    mp.setattr(impl, "subscript", spy)
    try:
        for name, eff in SPEC_SCENES.items():
            eng = Engine(eff, mat, 2, dt=0.05 * mat.tau_c(), bounds=((0, 6), (0, 6)))
            kinds = (0, 1) if eff.n_walls else (0, 0)
            eng.set_state(np.array([[2.0, 2.0], [3.0, 2.0]]), np.full(2, 0.5), np.array(kinds))
            if eff.any_servo:
                eng.set_servo(0, 1.0, 1.0, 1.0)
            eng.run(1)
            names = {id(v): k for part in (eng.s, eng.time_loop) for k, v in vars(part).items()
                     if hasattr(v, "snode")}
            out[name] = (eng, {names.get(i, "?") for i in seen.get("_advance", ())})
            seen.clear()
    finally:
        mp.undo()
    return out


@pytest.mark.parametrize("loop", ["serial", "parallel"])
def test_engine_and_time_loop_share_one_state(loop):
    """The engine's fields live in its State, which its time loop holds by reference: neither
    the engine nor the loop keeps a field of the state (or a copy of one) of its own."""
    eff = Effects(walls=(Wall("w", mode=WallMode.TRANSLATE, servo="translate"),))
    eng = Engine(eff, Material(), 2, dt=1e-3, bounds=((0, 6), (0, 6)), loop=loop)
    assert eng.time_loop.s is eng.s and eng.effects is eng.s.effects
    state = {id(v) for v in vars(eng.s).values() if hasattr(v, "snode")}
    assert {"x", "w_force", "n_free"} <= {k for k, v in vars(eng.s).items()
                                          if hasattr(v, "snode")}
    assert not [k for k, v in vars(eng).items() if hasattr(v, "snode")]
    assert not {id(v) for v in vars(eng.time_loop).values()} & state
    assert not set(vars(eng.time_loop)) & {"x", "v", "f", "w_force", "N", "effects", "real"}


def test_kernels_contain_only_the_effects_called_for(spec):
    """Absent effects are not in the compiled time loop: no history without friction (and
    none allocated), no gravity field without gravity, no box (minimum image / wrap) without
    periodic axes, no wall state without walls, and only the state each wall mode needs."""
    bare, f0 = spec["bare"]
    assert bare.time_loop.hist is None and bare.time_loop.ohist is None
    assert {"x", "v", "f", "pi", "pj"} <= f0
    assert not f0 & ({"hist", "gravity", "box"} | WALL_STATE), f0
    fr, f1 = spec["friction"]
    assert fr.time_loop.hist is not None and fr.time_loop.hist.shape == (fr.time_loop.cap,)
    assert "hist" in f1 and not f1 & ({"gravity", "box"} | WALL_STATE), f1
    _, f2 = spec["gravity_periodic"]
    assert {"gravity", "box"} <= f2 and not f2 & ({"hist"} | WALL_STATE), f2
    _, f3 = spec["wall_fixed"]
    assert {"w_force", "w_torque"} <= f3
    assert not f3 & {"w_vel", "w_disp", "w_phi", "w_omega", "w_dR", "w_sv", "w_P", "w_gp"}, f3
    _, f4 = spec["wall_translate_servo"]
    assert {"w_vel", "w_disp", "w_sv", "w_P", "w_gp", "w_fn"} <= f4
    assert not f4 & {"w_phi", "w_omega", "w_dR"}, f4
    _, f5 = spec["wall_rotate"]
    assert {"w_phi", "w_omega"} <= f5 and not f5 & {"w_vel", "w_sv", "w_P", "w_dR"}, f5


def test_absent_effects_change_the_dynamics(spec):
    """The same, by behaviour: without gravity nothing falls, with it a grain falls at g
    (exactly: Verlet is exact for constant forces); without a periodic axis a grain leaving
    the box is an error, with one it wraps; a frictionless oblique collision leaves the spins
    at zero, a frictional one spins the grains."""
    bare, _ = spec["bare"]
    x = np.array([[3.0, 3.0], [1.0, 1.0]])
    r = np.full(2, 0.5)
    k = np.zeros(2, int)
    bare.set_state(x, r, k)
    with pytest.raises(ValueError, match="without gravity"):
        bare.set_gravity((0, -1))
    bare.run(1000)
    assert np.array_equal(bare.s.x.to_numpy(), x)
    bare.set_state(x, r, k, v=np.array([[5.0, 0.0], [0.0, 0.0]]))
    with pytest.raises(EngineError, match=r"step \d+: grain 0 left"):
        bare.run(2000)
    gp, _ = spec["gravity_periodic"]
    gp.set_state(x, r, k, v=np.array([[5.0, 0.0], [0.0, 0.0]]))
    gp.set_gravity((0.0, -1.0))
    n = 1000
    gp.run(n)
    t = n * gp.dt_value
    xs = gp.s.x.to_numpy()
    assert xs[0, 1] == pytest.approx(3.0 - 0.5 * t * t, rel=1e-12)
    assert xs[1, 1] == pytest.approx(1.0 - 0.5 * t * t, rel=1e-12)
    assert 0 <= xs[0, 0] < 6 and xs[0, 0] == pytest.approx((3.0 + 5.0 * t) % 6, abs=1e-9)
    assert 5.0 * t > 3.0  # it did wrap
    x2 = np.array([[2.0, 2.0], [3.05, 2.3]])
    v2 = np.array([[1.0, 0.0], [-1.0, 0.0]])
    bare.set_state(x2, r, k, v=v2)
    bare.run(2000)
    assert np.all(bare.s.om.to_numpy() == 0)
    fr, _ = spec["friction"]
    fr.set_state(x2, r, k, v=v2)
    fr.run(2000)
    assert np.all(np.abs(fr.s.om.to_numpy()) > 0.01)


# ----------------------------------------------------------------------- errors
X4 = np.array([[2.0, 2.0], [3.0, 2.0], [2.0, 3.0], [3.0, 3.0]])
R4 = np.full(4, 0.5)
K4 = np.zeros(4, int)


def four_grains(**kw):
    mat = Material(kn=1e4, e=0.5)
    make = lambda: Engine(Effects(friction=True), mat, 4, dt=0.05 * mat.tau_c(),
                          bounds=((0, 10), (0, 10)), **kw)
    return shared_engine(("four", tuple(sorted(kw.items()))), make)


def test_neighbour_overflow_raises_naming_grain_and_step():
    eng = four_grains(max_pairs_per_grain=0.5)  # room for 2 pairs; 4 grains in a square have 6
    with pytest.raises(EngineError, match=r"step 0: neighbour list overflow at grain \d+"):
        eng.set_state(X4, R4, K4)
    ok = four_grains()
    ok.set_state(X4, R4, K4)
    ok.run(10)


@pytest.mark.parametrize("what", ["x", "v", "omega"])
def test_non_finite_input_raises(what):
    eng = four_grains()
    x, v, om = X4.copy(), np.zeros((4, 2)), np.zeros(4)
    {"x": x[2], "v": v[2], "omega": om[2:3]}[what][0] = np.nan if what != "v" else np.inf
    with pytest.raises(EngineError, match=rf"step {eng.step}: non-finite .* grain 2"):
        eng.set_state(x, R4, K4, v=v, omega=om)


def test_non_finite_mid_run_raises_not_nans():
    """A grain that turns non-finite mid-run stops the run at the next step (it used to run
    on with NaNs: the rebuild trigger ignored NaN displacements); a non-finite checkpoint is
    refused."""
    eng = four_grains()
    eng.set_state(X4, R4, K4)
    eng.run(100)
    step = eng.step
    eng.s.v[1] = [math.nan, 0.0]
    with pytest.raises(EngineError, match=f"step {step}: non-finite .* grain 1"):
        eng.run(1000)
    assert eng.step <= step + 1
    eng.set_state(X4, R4, K4)
    st = eng.state()
    st["om"] = st["om"].copy()
    st["om"][3] = math.inf
    with pytest.raises(EngineError, match="non-finite om for grain 3"):
        eng.restore(st)


def test_lost_grain_and_absurd_overlap_raise():
    eng = four_grains()
    v = np.zeros((4, 2))
    v[3] = [0.0, 8.0]
    eng.set_state(X4, R4, K4, v=v)
    step0 = eng.step
    with pytest.raises(EngineError, match=r"step \d+: grain 3 left the domain"):
        eng.run(100000)
    assert 0 < eng.step - step0 < 2000 and np.all(np.isfinite(eng.s.x.to_numpy()))
    x = X4.copy()
    x[1, 0] = 2.3  # centres 0.3 apart: overlap 0.7 > r/2
    with pytest.raises(EngineError, match=r"\(initial state\): overlap of grain 0"):
        eng.set_state(x, R4, K4)
    # a head-on collision far too fast for dt: the overlap check stops it mid-run
    v = np.zeros((4, 2))
    v[0] = [-200.0, 0.0]
    v[1] = [-400.0, 0.0]
    eng.set_state(X4 + [[4.0, 0], [6.0, 0], [0, 0], [0, 0]], R4, K4, v=v)
    with pytest.raises(EngineError, match=r"step \d+: overlap of grain 0"):
        eng.run(100)
    assert np.all(np.isfinite(eng.s.x.to_numpy()))


def test_taichi_init_leaves_the_process_floats_alone():
    """ti.init turns on flush-to-zero for its thread; the backend restores the caller's
    floating-point environment, so subnormals survive in numpy / plain Python afterwards."""
    four_grains().set_state(X4, R4, K4)
    tiny = float("2.225073858507e-311")
    assert tiny > 0 and tiny * 1.0 == tiny and np.float64(5e-324) / 1.0 > 0


def test_acquire_reuses_the_compiled_engine_and_stays_bitwise_exact():
    """Engine.acquire pools compiled engines by shape; a reused engine (after a different
    material, dt and state) reproduces a fresh engine's trajectory bit for bit."""
    from granflow.dem import Effects, Engine, Material

    from dem_helpers import random_gas, state_hash

    L = 9.0
    eff = Effects(friction=True, periodic=(True, True))
    rng = np.random.default_rng(11)
    x, r = random_gas(30, L, rng)
    v = rng.normal(size=(len(x), 2))
    mat = Material(kn=1e4, e=0.5, mu_surf=0.3)
    dt = 0.05 * mat.tau_c()
    kw = dict(dt=dt, bounds=((0, L), (0, L)), max_radius=0.6)
    a = Engine.acquire(eff, Material(kn=3e4, e=0.9), len(x), **{**kw, "dt": 2 * dt})
    a.set_state(*random_gas(30, L, np.random.default_rng(5)), np.zeros(len(x), int))
    a.run(300)
    b = Engine.acquire(eff, mat, len(x), **kw)
    assert b is a and b.step == 0
    b.set_state(x, r, np.zeros(len(x), int), v=v)
    b.run(500)
    fresh = Engine(eff, mat, len(x), **kw)
    fresh.set_state(x, r, np.zeros(len(x), int), v=v)
    fresh.run(500)
    assert state_hash(b) == state_hash(fresh)
    assert Engine.acquire(eff, mat, len(x) + 1, **kw) is not a     # another shape compiles
