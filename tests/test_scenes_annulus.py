"""The annular shear cell of section 4.2 (granflow.scenes.annular): a small cell
(R = 6 d, R_o / R = 2, ~350 free grains) prepared under the outer ring's radial servo, and a
short slow shear run.

Conventions (docs/walls.md, granflow/scenes/annular/packing.py): R is the radius of the inner ring's outermost
points, R_o that of the outer ring's innermost points; tau_wall = |T| / (2 pi R^2); the ring
pressure is the servo normal force over 2 pi R_o.  Units d = rho_s = P_wall = 1.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from granflow import units
from granflow.scenes.annular import packing as annulus
from granflow.scenes.annular.scene import annular_engine
from granflow.scenes.annular.packing import (AnnularPacking, AnnularParams,
                                     annular_packing, outer_radius, prepare_annular_packing,
                                     ring_pressure, torque_to_tau_wall)

R, RATIO, SEED = 6.0, 2.0, 1


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    d = tmp_path_factory.mktemp("granflow-cache")
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("GRANFLOW_CACHE", str(d))
        yield d


@pytest.fixture(scope="module")
def pk(cache):
    return annular_packing(R, RATIO, seed=SEED)


def pair_overlaps(pk: AnnularPacking) -> np.ndarray:
    """Overlap r_i + r_j - |x_i - x_j| of every pair that is not two wall grains."""
    i, j = np.triu_indices(pk.n_total, k=1)
    keep = (pk.kind[i] == 0) | (pk.kind[j] == 0)
    i, j = i[keep], j[keep]
    dist = np.linalg.norm(pk.x[i] - pk.x[j], axis=1)
    return pk.radius[i] + pk.radius[j] - dist


# ----------------------------------------------------------------------- the packing
def test_prepared_packing_is_at_wall_pressure_and_static(pk):
    """The preparation ended with the ring pressure within p_tol of P_wall and the mean
    kinetic energy per grain below ke_relax; loaded into a run engine (the runs' friction,
    the paper's g_p, no wall motion) it stays there."""
    p = pk.params
    assert pk.n_free == p.free_grain_count() == pk.info["n_grains"]
    assert abs(pk.info["wall_pressure"] / p.p_wall - 1.0) < p.p_tol
    assert pk.info["ke_per_grain"] < p.ke_relax
    eng = annular_engine(pk, 0.0, dt_over_tauc=0.1)
    eng.run(int(1.0 / eng.dt_value))
    eng.wall_sums(reset=True)
    eng.run(int(3.0 / eng.dt_value))
    s = eng.wall_sums()
    assert ring_pressure(s, outer_radius(eng, pk)) == pytest.approx(p.p_wall, rel=p.p_tol)
    assert eng.kinetic_energy().mean() < 10 * p.ke_relax
    assert abs(outer_radius(eng, pk) - pk.R_o) < 1e-3


def test_geometry_rings_and_free_grains_between_them(pk):
    """Inner ring: touching 2 d grains whose outermost points are at R; outer ring: 2 d grains
    whose innermost points are at R_o, neighbours no farther apart than a diameter; every free
    grain between the rings' centre circles; R_o close to the nominal outer_ratio R."""
    kinds = pk.kind
    assert np.all(np.diff(kinds) >= 0)  # free grains, inner ring, outer ring: engine order
    r = np.hypot(pk.x[:, 0], pk.x[:, 1])
    inner, outer, free = kinds == 1, kinds == 2, kinds == 0
    assert np.all(pk.radius[inner] == 1.0) and np.all(pk.radius[outer] == 1.0)
    np.testing.assert_allclose(r[inner] + pk.radius[inner], R, rtol=0, atol=1e-12)
    np.testing.assert_allclose(r[outer] - pk.radius[outer], pk.R_o, rtol=0, atol=1e-9)
    for sel in (inner, outer):
        ang = np.sort(np.arctan2(pk.x[sel, 1], pk.x[sel, 0]))
        chord = 2.0 * r[sel][0] * np.sin(0.5 * np.diff(np.append(ang, ang[0] + 2 * np.pi)))
        assert chord.max() <= 2.0 + 1e-9  # closed ring: no gap between neighbours
        assert chord.min() > 1.8           # but still rough (not a smooth overlapping band)
    assert np.all(r[free] > R - 1.0) and np.all(r[free] < pk.R_o + 1.0)
    assert pk.R_o / R == pytest.approx(RATIO, rel=0.05)
    d = 2.0 * pk.radius[free]
    assert d.min() >= 0.8 and d.max() <= 1.2 and d.max() - d.min() > 0.3
    assert 0.78 < pk.phi < 0.86


def test_no_overlap_above_a_small_fraction_of_d(pk):
    ov = pair_overlaps(pk)
    assert ov.max() < 0.005  # P / k_n = 1e-4: contact overlaps are ~1e-4 d
    assert np.sum(ov > 0) > pk.n_free  # it is a contact network, not a gas


def test_same_seed_same_packing_and_cache_returns_it(pk, cache, monkeypatch):
    files = list((cache / "packings").glob("annular-R6-Ro2-*.npz"))
    assert len(files) == 1
    # from the cache (preparing again is made impossible)
    def fail(*a, **k):
        raise AssertionError("the cached packing was not used")
    monkeypatch.setattr(annulus, "prepare_annular_packing", fail)
    again = annular_packing(R, RATIO, seed=SEED)
    monkeypatch.undo()
    for name in ("x", "radius", "kind", "v", "omega"):
        assert np.array_equal(getattr(again, name), getattr(pk, name)), name
    assert again.R_o == pk.R_o and again.params == pk.params and again.info == pk.info
    # a fresh preparation from the same seed is bitwise the same
    fresh = prepare_annular_packing(AnnularParams(R=R, outer_ratio=RATIO, seed=SEED))
    for name in ("x", "radius", "kind", "v", "omega"):
        assert np.array_equal(getattr(fresh, name), getattr(pk, name)), name
    assert fresh.R_o == pk.R_o
    # another seed is another cache entry
    assert AnnularParams(R=R, outer_ratio=RATIO, seed=SEED + 1).key() != pk.params.key()


# ----------------------------------------------------------------------- a shear run
def test_slow_shear_torque_opposes_rotation_and_ring_holds_pressure(pk):
    """v_tilde = 2e-3 over an inner-wall displacement of 2 d: the inner ring turns at
    v_wall / R (tip speed v_wall), the grains' torque on it opposes the rotation and is
    passed on to the outer ring: in every block the torques of the two rings on the grains
    equal the change of the grains' angular momentum (orbital and spin), so tau_wall at R is
    the outer ring's traction times (R_o / R)^2 up to that change; and the servo keeps the
    outer ring's pressure near P_wall."""
    v_wall = units.GRAIN_MASS**-0.5 * 2e-3 * R  # v_tilde = (v_wall / R) sqrt(m / P) = 2e-3
    eng = annular_engine(pk, v_wall, dt_over_tauc=0.1)
    n = int(2.0 / v_wall / eng.dt_value)
    free = pk.kind == 0
    m = np.pi * pk.radius[free] ** 2

    def spin_and_orbit():
        st = eng.state()
        x, v, om = st["x"][free], st["v"][free], st["om"][free]
        return float(np.sum(m * (x[:, 0] * v[:, 1] - x[:, 1] * v[:, 0])
                            + 0.5 * m * pk.radius[free] ** 2 * om))

    blocks = []
    for _ in range(6):
        L0 = spin_and_orbit()
        eng.wall_sums(reset=True)
        eng.run(n // 6)
        s = eng.wall_sums()
        time_ = s["steps"] * eng.dt_value
        blocks.append((s["torque"][0] / s["steps"], s["torque"][1] / s["steps"],
                       ring_pressure(s, outer_radius(eng, pk)),
                       (spin_and_orbit() - L0) / time_))
    T, T_out, P, dLdt = np.array(blocks).T
    assert np.all(T < 0)  # counter-clockwise wall, clockwise torque from the grains
    # angular momentum balance of the grains, block by block: -(T + T_out) = dL/dt (to the
    # velocity-Verlet end terms, ~1e-3 of the torque), and |dL/dt| << |T|
    np.testing.assert_allclose(-(T + T_out), dLdt, rtol=0, atol=2e-3 * np.abs(T).mean())
    assert np.all(np.abs(dLdt) < 0.02 * np.abs(T))
    # so tau_wall at R is the outer ring's traction scaled by (R_o / R)^2
    R_o = outer_radius(eng, pk)
    tau = torque_to_tau_wall(T[2:].mean(), pk.R)
    tau_out = torque_to_tau_wall(-T_out[2:].mean(), R_o)
    assert tau == pytest.approx(tau_out * (R_o / pk.R) ** 2, rel=0.01)
    assert P.mean() == pytest.approx(1.0, abs=0.1)
    assert np.all(np.abs(P - 1.0) < 0.3)
    # the inner ring: rigid rotation with tip speed v_wall
    inner = pk.kind == 1
    xs = eng.s.x.to_numpy()[inner]
    vs = eng.s.v.to_numpy()[inner]
    tip = np.hypot(*vs.T) * (np.hypot(*xs.T) + 1.0) / np.hypot(*xs.T)
    np.testing.assert_allclose(tip, v_wall, rtol=1e-9)
    ang = np.angle((xs[:, 0] + 1j * xs[:, 1]) / (pk.x[inner, 0] + 1j * pk.x[inner, 1]))
    np.testing.assert_allclose(ang, v_wall / R * eng.step * eng.dt_value, rtol=1e-9)
    # the free grains were dragged along: net angular momentum in the wall's sense
    free = pk.kind == 0
    x, v = eng.s.x.to_numpy()[free], eng.s.v.to_numpy()[free]
    assert np.sum(pk.radius[free] ** 2 * (x[:, 0] * v[:, 1] - x[:, 1] * v[:, 0])) > 0


def test_tau_wall_from_torque():
    assert torque_to_tau_wall(-2 * math.pi * 26.0**2 * 0.31, 26.0) == pytest.approx(0.31)
    assert torque_to_tau_wall(2 * math.pi * 4.0 * 0.5, 2.0) == pytest.approx(0.5)


# ----------------------------------------------------------------------- bad input
@pytest.mark.parametrize("kw, name", [
    (dict(R=2.0, outer_ratio=2.0), "R "),
    (dict(R=float("nan"), outer_ratio=2.0), "R "),
    (dict(R=11.0, outer_ratio=1.0), "outer_ratio"),
    (dict(R=11.0, outer_ratio=0.5), "outer_ratio"),
    (dict(R=11.0, outer_ratio=1.1), "outer_ratio"),   # a gap of 1.1 d
    (dict(R=11.0, outer_ratio=2.0, n_grains=3), "n_grains"),
    (dict(R=11.0, outer_ratio=2.0, phi_guess=1.2), "phi_guess"),
])
def test_bad_input_names_the_parameter(kw, name, cache):
    with pytest.raises(ValueError, match=name):
        AnnularParams(**kw)
    R_, ratio = kw.pop("R"), kw.pop("outer_ratio")
    with pytest.raises(ValueError, match=name):
        annular_packing(R_, ratio, cache=False, **kw)


def test_too_many_grains_for_the_ring_is_refused(cache):
    """So many grains that the outer ring would start with gaps a grain could slip through."""
    with pytest.raises(ValueError, match="n_grains"):
        prepare_annular_packing(AnnularParams(R=6.0, outer_ratio=2.0, n_grains=900))


def test_preparation_that_does_not_settle_is_an_error(cache):
    with pytest.raises(RuntimeError, match="did not settle"):
        prepare_annular_packing(AnnularParams(R=6.0, outer_ratio=2.0, max_time=5.0))
