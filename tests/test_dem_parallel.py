"""The parallel time loop (granflow/dem/parallel.py, the GPU design) against the physics and
against the serial loop.

The physics tests of the serial engine are collected here a second time (imported below) and
run with ``loop = "auto"`` meaning the parallel loop, so the parallel engine meets the same
closed forms: restitution and contact time, the Coulomb limit, momentum conservation, the
history across periodic seams, a servo reaching its pressure, rings and load-driven walls,
the errors that stop a run.  Then the tests of its own: the same trajectory as the serial loop
(to round-off, then chaos), bitwise identical with 1 and 2 threads on a system large enough to
be split between them, an exact restart, and no history allocated without friction.

``GRANFLOW_TEST_ARCH=cuda`` runs the module on a GPU (tools/device_run.sh): every engine
built here then defaults to that backend.
"""

from __future__ import annotations

import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import dem_helpers
from dem_helpers import MASS, channel_packing, rough_row
from granflow.dem import Effects, Engine, EngineError, Material, Wall, WallMode
from granflow.dem import engine as engine_module
from granflow.dem.parallel import ParallelLoop
from granflow.dem.serial import SerialLoop

# the serial engine's physics tests, collected again under the parallel loop
from test_dem_contacts import (base, coll, test_contact_duration_is_damped_oscillator_half_period,  # noqa: F401
                               test_disk_on_incline_sticks_below_and_slides_above_threshold,
                               test_restitution_within_1_percent_for_every_pair,
                               test_sheared_packing_respects_coulomb_and_matches_numpy_contact_law,
                               test_spinning_disk_slides_at_coulomb_limit_then_rolls)
from test_dem_engine import (test_history_continuous_across_periodic_wrap,  # noqa: F401
                             test_lost_grain_and_absurd_overlap_raise,
                             test_momentum_conserved_to_round_off_in_periodic_box,
                             test_neighbour_overflow_raises_naming_grain_and_step,
                             test_non_finite_input_raises, test_non_finite_mid_run_raises_not_nans)
from test_dem_load_walls import (packing, test_impulse_balance_of_a_sheared_lid,  # noqa: F401
                                 test_lid_sticks_below_and_slides_above_the_yield_stress,
                                 test_untouched_ring_spins_up_under_a_torque)
from test_dem_walls import (test_radial_servo_ring_moves_toward_target_pressure,  # noqa: F401
                            test_rotating_ring_grains_stay_on_circle_and_co_rotate,
                            test_servo_lid_reaches_target_pressure)

HERE = Path(__file__).resolve().parent


@pytest.fixture(scope="module", autouse=True)
def parallel_by_default():
    """Every Engine built in this module (``loop = "auto"``) runs the parallel loop; the
    shared test engines are built afresh and dropped after."""
    serial_resolve = engine_module.resolve_loop

    def resolve(loop, arch="cpu"):
        return "parallel" if loop == "auto" else serial_resolve(loop, arch)

    mp = pytest.MonkeyPatch()
    mp.setattr(engine_module, "resolve_loop", resolve)
    arch = os.environ.get("GRANFLOW_TEST_ARCH", "cpu")
    if arch != "cpu":
        init = Engine.__init__

        def init_on(self, *args, **kw):
            kw.setdefault("arch", arch)
            init(self, *args, **kw)

        mp.setattr(Engine, "__init__", init_on)
    saved = dict(dem_helpers._ENGINES)
    dem_helpers._ENGINES.clear()
    yield
    mp.undo()
    dem_helpers._ENGINES.clear()
    dem_helpers._ENGINES.update(saved)


def test_auto_loop_is_the_parallel_one_here():
    """(guards the module: the re-collected tests really run the parallel engine)"""
    eng = Engine(Effects(), Material(), 2, dt=1e-3, bounds=((0, 4), (0, 4)))
    assert isinstance(eng.time_loop, ParallelLoop) and eng.loop == "parallel"
    assert isinstance(Engine(Effects(), Material(), 2, dt=1e-3, bounds=((0, 4), (0, 4)),
                             loop="serial").time_loop, SerialLoop)
    with pytest.raises(ValueError, match="unknown time loop 'fast'; allowed: auto, serial"):
        Engine(Effects(), Material(), 2, dt=1e-3, bounds=((0, 4), (0, 4)), loop="fast")


# ----------------------------------------------------------------------- against the serial loop
def sheared_scene(loop, n_cols=12, n_rows=6, gravity=True, load=False):
    """Grains between a rough floor and a rough lid: the lid translates (or is pushed by a
    load) under a servo along y, gravity, friction, periodic x."""
    rng = np.random.default_rng(11)
    mat = Material(kn=1e4, e=0.1, mu_surf=0.4)
    Lx = float(n_cols)
    top = 1.3 + 1.2 * n_rows
    floor, rf = rough_row(0, Lx, 0.0)
    lid, rl = rough_row(0, Lx, top)
    gx, gy = np.meshgrid(np.arange(n_cols) + 0.5, 1.3 + 1.2 * np.arange(n_rows))
    xf = np.stack([gx.ravel(), gy.ravel()], 1)
    rfree = 0.5 * (1 + 0.2 * rng.uniform(-1, 1, len(xf)))
    x = np.vstack([xf, floor, lid])
    r = np.concatenate([rfree, rf, rl])
    kind = np.concatenate([np.zeros(len(xf), int), np.ones(len(floor), int),
                           np.full(len(lid), 2)])
    lid_wall = Wall("lid", mode=WallMode.TRANSLATE, servo="translate", servo_dir=(0.0, 1.0),
                    drive="load" if load else "kinematic", drive_dir=(1.0, 0.0))
    eff = Effects(friction=True, gravity=gravity, periodic=(True, False),
                  walls=(Wall("floor"), lid_wall))
    eng = Engine(eff, mat, len(x), dt=0.05 * mat.tau_c(), bounds=((0, Lx), (-1, top + 3)),
                 loop=loop)
    eng.set_state(x, r, kind)
    if gravity:
        eng.set_gravity((0.0, -0.2))
    eng.set_servo(1, 1.0, Lx, 100 * math.sqrt(MASS * mat.kn))
    if load:
        eng.set_wall_load(1, 0.3 * Lx, float(np.sum(np.pi * rl**2)))
    else:
        eng.set_wall_velocity(1, (0.5, 0.0))
    return eng


@pytest.mark.parametrize("load", [False, True], ids=["kinematic", "load"])
def test_parallel_loop_follows_the_serial_trajectory(load):
    """Same scene, serial and parallel loops: the sums run in another order (each grain
    gathers its own row), so the trajectories agree to round-off and drift apart only as
    chaos amplifies it -- within 1e-8 d over 2000 steps, with the same contacts, list
    rebuilds, wall force sums and lid motion."""
    a = sheared_scene("serial", load=load)
    b = sheared_scene("parallel", load=load)
    assert isinstance(a.time_loop, SerialLoop) and isinstance(b.time_loop, ParallelLoop)
    for n in (1, 199, 800, 1000):
        a.run(n)
        b.run(n)
        assert a.step == b.step
        np.testing.assert_allclose(b.s.x.to_numpy(), a.s.x.to_numpy(), rtol=0, atol=1e-8)
        np.testing.assert_allclose(b.s.v.to_numpy(), a.s.v.to_numpy(), rtol=0, atol=1e-7)
        assert a.n_contacts() == b.n_contacts() > 10
        ca, cb = a.contacts(), b.contacts()
        touching = ca["hist"] != 0
        pa = {tuple(p): h for p, h in zip(ca["pairs"][touching], ca["hist"][touching])}
        pb = {tuple(p): h for p, h in zip(cb["pairs"], cb["hist"]) if h != 0}
        assert pa.keys() == pb.keys()
        np.testing.assert_allclose([pb[k] for k in pa], list(pa.values()), rtol=1e-6,
                                   atol=1e-12)
    assert a.n_rebuilds == b.n_rebuilds > 3
    sa, sb = a.wall_sums(), b.wall_sums()
    assert sa["steps"] == sb["steps"] == 2000
    for k in ("force", "torque", "normal"):
        np.testing.assert_allclose(sb[k], sa[k], rtol=1e-9, atol=1e-9)
    ma, mb = a.wall_motion(), b.wall_motion()
    np.testing.assert_allclose(mb["displacement"], ma["displacement"], rtol=0, atol=1e-9)
    if load:
        assert ma["velocity"][1][0] > 0.01   # the load moved the lid


def test_bitwise_identical_with_one_and_two_threads():
    """Parallel loop, 1 vs 2 CPU threads (separate processes), including a system of ~2000
    grains whose loops are split between the threads: bitwise identical states."""
    outs = []
    for threads in (1, 2):
        p = subprocess.run([sys.executable, str(HERE / "dem_determinism_run.py"), str(threads),
                            "parallel"], capture_output=True, text=True, timeout=600)
        assert p.returncode == 0, p.stderr[-3000:]
        outs.append(p.stdout.strip().splitlines()[-1])
    assert outs[0] == outs[1]
    assert len(outs[0].split()) == 4


def test_restart_continues_bitwise_and_needs_no_list():
    """A checkpoint restored into a fresh parallel engine continues bitwise (positions,
    velocities, spins, forces, wall state): the rows are rebuilt from the positions at the
    restore, and because a row is sorted and only touching pairs add, when a list was built
    does not change the forces."""
    a = sheared_scene("parallel")
    a.run(700)
    ck = a.state()
    a.run(900)
    b = sheared_scene("parallel")
    b.restore(ck)
    b.run(400)
    b.run(500)
    for k in ("x", "v", "om", "f", "tq", "w_disp", "w_fn", "w_sv"):
        assert np.array_equal(getattr(a.s, k).to_numpy(), getattr(b.s, k).to_numpy()), k
    assert np.count_nonzero(ck["hist"]) > 10
    # a serial engine continues the parallel checkpoint (the same half-list format)
    c = sheared_scene("serial")
    c.restore(ck)
    c.run(900)
    np.testing.assert_allclose(c.s.x.to_numpy(), a.s.x.to_numpy(), rtol=0, atol=1e-8)


def test_frictionless_parallel_engine_allocates_no_history():
    eff = Effects(friction=False, periodic=(True, True))
    eng = Engine(eff, Material(), 2, dt=1e-3, bounds=((0, 6), (0, 6)))
    assert eng.time_loop.hist is None and eng.time_loop.ohist is None
    fr = Engine(Effects(friction=True, periodic=(True, True)), Material(), 2, dt=1e-3,
                bounds=((0, 6), (0, 6)))
    assert fr.time_loop.hist.shape == (2 * fr.time_loop.M,) and fr.time_loop.M == 24  # 2 x 12
    assert not hasattr(eng.time_loop, "wg_f") and hasattr(Engine(
        Effects(walls=(Wall("w"),)), Material(), 2, dt=1e-3, bounds=((0, 6), (0, 6))).time_loop,
        "wg_f")


def test_row_overflow_names_the_grain():
    """A grain with more partners than its row holds stops the run, naming it."""
    x = np.array([[3.0, 3.0], [4.0, 3.0], [2.0, 3.0], [3.0, 4.0], [3.0, 2.0]])
    eng = Engine(Effects(), Material(), 5, dt=1e-3, bounds=((0, 6), (0, 6)),
                 max_pairs_per_grain=1.5)        # rows of 3: grain 0 has 4 partners
    with pytest.raises(EngineError, match=r"overflow at grain 0 \(more than 3 pairs\)"):
        eng.set_state(x, np.full(5, 0.5), np.zeros(5, int))


def test_overfull_cell_stops_with_a_clear_error():
    """Cells hold a fixed number of grains (no prefix sum on a GPU); glued wall grains
    stacked closer than any packing allows overfill one, which stops the run, naming a
    grain, instead of silently dropping neighbours."""
    from granflow.dem.parallel import CELL_CAPACITY

    n_wall = CELL_CAPACITY + 8
    x = np.vstack([[[8.0, 8.0]], np.stack([1.0 + 0.01 * np.arange(n_wall),
                                            np.full(n_wall, 1.0)], axis=1)])
    kind = np.concatenate([[0], np.ones(n_wall, int)])
    eng = Engine(Effects(walls=(Wall("w"),)), Material(), len(x), dt=1e-3,
                 bounds=((0, 10), (0, 10)))
    with pytest.raises(EngineError, match=r"cell of grain \d+ holds more grains than "
                                          r"granflow.dem.parallel.CELL_CAPACITY"):
        eng.set_state(x, np.full(len(x), 0.5), kind)


@pytest.fixture
def gpu_form(monkeypatch):
    """Parallel engines built with the GPU's compile-time choices on this CPU: rows laid out
    entry by entry (``_by_entry``) and the one-pass force loop with its branch (no
    ``_compact``), so the code a GPU runs is tested here too."""
    alloc = ParallelLoop._alloc_contacts

    def alloc_gpu_form(self):
        alloc(self)
        self._by_entry = True
        self._compact = False

    monkeypatch.setattr(ParallelLoop, "_alloc_contacts", alloc_gpu_form)


def test_gpu_form_follows_the_serial_trajectory_and_restarts_bitwise(gpu_form):
    a = sheared_scene("serial")
    b = sheared_scene("parallel")
    assert b.time_loop._by_entry and not b.time_loop._compact
    a.run(800)
    b.run(800)
    np.testing.assert_allclose(b.s.x.to_numpy(), a.s.x.to_numpy(), rtol=0, atol=1e-8)
    assert a.n_contacts() == b.n_contacts()
    sa, sb = a.wall_sums(), b.wall_sums()
    np.testing.assert_allclose(sb["normal"], sa["normal"], rtol=1e-9, atol=1e-9)
    ck = b.state()
    b.run(600)
    c = sheared_scene("parallel")
    c.restore(ck)
    c.run(600)
    for k in ("x", "v", "om", "f", "tq", "w_disp", "w_fn"):
        assert np.array_equal(getattr(b.s, k).to_numpy(), getattr(c.s, k).to_numpy()), k
