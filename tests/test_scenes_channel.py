"""The channel scenes (planar shear, planar shear with gravity, vertical chute) and the
in-situ measurement of Appendix A, on reduced sizes (each test < ~1e8 grain-steps)."""

import math
from types import SimpleNamespace

import numpy as np
import pytest

from granflow.runner.dem_point import PointRun, plan_steps
from granflow.scenes.channel.scene import PAPER_DENSITY, channel_grains
from scene_helpers import channel_scene

MU_S, B = 0.272, 1.168                 # the paper's mu(I) fit, eq. (1)


def _run(scene, value, steady, average, snapshots=20, **kw):
    """A point with the given wall displacements (or times for the chute)."""
    run = SimpleNamespace(snapshots=snapshots, steady_displacement_over_d=steady,
                          average_displacement_over_d=average, steady_time=steady,
                          average_time=average)
    pr = PointRun(scene, value, plan_steps(scene, value, run), **kw)
    pr.advance()
    return pr


def test_paper_grain_counts():
    # section 4.3: 633, 1270, 1900, 2539, 3806 flowing grains for W/d = 10 ... 60, L = 60 d
    paper = {10: 633, 20: 1270, 30: 1900, 40: 2539, 60: 3806}
    for W, n in paper.items():
        assert abs(channel_grains(60, W) - n) <= 0.002 * n + 1
    assert PAPER_DENSITY == pytest.approx(3806 / 3600)


def test_bad_channel_config_names_the_value():
    with pytest.raises(ValueError, match="annulus"):
        channel_scene("annulus", 20.0)
    with pytest.raises(ValueError, match="too small"):
        channel_scene("planar_shear", 2.0, length=20)


@pytest.fixture(scope="module")
def shear_scene():
    return channel_scene("planar_shear", 12.0, length=12.0, dt_over_tauc=0.05)


def test_pair_forces_sum_to_engine_forces(shear_scene):
    pr = _run(shear_scene, 0.1, 5.0, 5.0, snapshots=5)
    eng = pr.eng
    pf = eng.pair_forces()
    f = np.zeros((eng.s.N, 2))
    np.add.at(f, pf["pairs"][:, 0], pf["force"])
    np.add.at(f, pf["pairs"][:, 1], -pf["force"])
    fe = eng.s.f.to_numpy()
    nf = int(eng.s.n_free[None])
    assert np.abs(f[:nf] - fe[:nf]).max() < 1e-9 * np.abs(fe).max()


def test_planar_shear_profiles_and_wall_traction(shear_scene):
    """Steady planar shear: tau and P uniform across the gap and equal to the wall tractions
    (force balance), sigma_xx ~ sigma_yy, velocity increasing from the fixed to the moving wall.

    The tolerances are the spread over packings, not one trajectory's luck (Taichi compiles
    for the host CPU, so a trajectory differs between CPUs).  Measured on this 12 d cell with
    packing seeds 0..5 (AMD EPYC host, 2026-12-24): the bulk contact stress over the wall
    pressure, sigma_yy / P_meas, 0.82 .. 1.10, and sigma_xy / tau_wall 0.85 .. 1.18 -- no
    bias (means 0.99 and 1.02), sampling noise: the 60 snapshots catch a stress field that
    breathes with the servo-held lid (the bulk stress's own block error is 20-25 % of it, the
    wall pressure's 15-25 %), and the kinetic part (~1 % at I ~ 0.05) is far below that.  The
    stress *ratio* cancels the breathing: sigma_xy / sigma_yy in the bulk is mu_wall within
    0.031 (differences -0.010 .. +0.031).  So: the ratios within 0.3 (a factor-2 error in the
    stress's normalisation fails), the bulk mu within 0.06 of mu_wall (3 standard deviations
    of the measured differences), the profile uniform within 10 % (measured 2.6-4.9 %); the
    3-sigma checks (the servo's mean pressure, the local rheology) are statistical as they
    stand (measured within 2.5 sigma on all six)."""
    pr = _run(shear_scene, 0.05, 60.0, 120.0, snapshots=60)
    r = pr.result()
    p = r["profiles"]
    z = np.asarray(p["coord"])
    lo, hi = shear_scene.surfaces
    mid = (z > lo + 2.0) & (z < hi - 2.0)
    syy = -np.asarray(p["s_yy"])[mid]
    sxy = np.abs(np.asarray(p["s_xy"])[mid])
    # contact stress in the bulk ~ wall traction
    assert abs(syy.mean() / r["P_meas"] - 1.0) < 0.3
    assert abs(sxy.mean() / r["tau_wall"] - 1.0) < 0.3
    assert abs(sxy.mean() / syy.mean() - r["mu_wall"]) < 0.06, (sxy.mean() / syy.mean(),
                                                                 r["mu_wall"])
    assert syy.std() / syy.mean() < 0.1
    assert 0.8 < r["s_xx_over_s_yy"] < 1.2
    vx = np.asarray(p["v_x"])
    assert vx[mid][-1] > vx[mid][0] + 0.3 * r["v_wall"]
    # the local rheology of section 2.2 at the measured bulk I: mu_wall = mu_s + b I within
    # three error bars (both measured: the wall traction's block error, the shear rate's)
    err = math.hypot(r["mu_wall_err"], B * r["I_err"])
    assert abs(r["mu_wall"] - (MU_S + B * r["I"])) < 3 * err, (r["mu_wall"], r["I"], err)
    assert 0 < err < 0.03
    # the servo holds the top wall at P_wall = 1 on average
    assert abs(r["P_meas"] - 1.0) < 3 * r["P_meas_err"], (r["P_meas"], r["P_meas_err"])
    # the stresses are stationary (all six packings); the gap is not asserted: in one of the
    # six (seed 0 on the EPYC host) the lid of this 12 d cell still compacts slowly through
    # the window, which moves neither the stress balance nor mu_wall
    assert r["steady_checks"]["mu_wall"] and r["steady_checks"]["P_meas"], r["steady_checks"]
    assert math.isfinite(r["mu_wall_err"]) and r["mu_wall_err"] > 0


def test_planar_gravity_pressure_profile():
    """P(z) = P_wall + phi rho_s G z, z measured down from the moving top wall (section 4.1),
    in the quick profile's cell (L = H = 20 d, ell/d = 11.75, v_tilde = 0.03).  (In a 12 d
    cell the paper's servo, whose speed scales as L / g_p, lets the lid lose contact for tens
    of time units after each dilation burst, and snapshots then miss the impulsive wall
    forces.)"""
    sc = channel_scene("planar_gravity", 11.75, length=20.0, height=20.0, dt_over_tauc=0.1)
    pr = _run(sc, 0.03, 100.0, 100.0, snapshots=100)
    r = pr.result()
    assert r["G"] == pytest.approx(1.0 / (sc.packing.info["phi_unloaded"] * 11.75))
    # the servo holds the top wall at P_wall = 1 on average: within three block errors
    # (a lid that lost contact, as before the packing was settled under gravity, read 0.16)
    assert abs(r["P_meas"] - 1.0) < 3 * r["P_meas_err"], (r["P_meas"], r["P_meas_err"])
    assert 0 < r["P_meas_err"] < 0.3
    assert r["P_profile_mean_rel_dev"] < 0.05
    # the bottom wall carries the top wall's load plus the weight of the grains
    weight = sc.free_mass * r["G"] / sc.L
    assert r["P_bottom"] == pytest.approx(r["P_meas"] + weight, rel=0.03)


def test_chute_momentum_balance():
    """Vertical chute: the walls' friction plus the change of momentum equals the weight
    (momentum conservation, exact up to the Verlet end terms)."""
    sc = channel_scene("chute", 10.0, length=12.0, dt_over_tauc=0.1)
    run = SimpleNamespace(snapshots=10, steady_time=5.0, average_time=5.0)
    pl = plan_steps(sc, 0.6, run)
    pr = PointRun(sc, 0.6, pl)
    eng = pr.eng
    m = np.pi * eng.s.rad.to_numpy()[: sc.n_free] ** 2
    P0 = float(np.sum(m * eng.s.v.to_numpy()[: sc.n_free, 0]))
    eng.wall_sums(reset=True)
    n = 4000
    eng.run(n)
    sums = eng.wall_sums(reset=True)
    P1 = float(np.sum(m * eng.s.v.to_numpy()[: sc.n_free, 0]))
    G = -sc.drive(0.6).gravity_vector[0]
    weight = sc.free_mass * G
    walls_on_grains = -float(np.sum(sums["force"][:, 0])) * eng.dt_value
    impulse = -weight * n * eng.dt_value + walls_on_grains
    assert (P1 - P0) == pytest.approx(impulse, rel=1e-2, abs=1e-3 * weight * n * eng.dt_value)
    # the drive: G = 2 L P mu_wall / M
    assert weight == pytest.approx(2 * sc.L * 1.0 * 0.6)


def test_chute_flows_above_and_arrests_below_threshold():
    """From the flowing start (a parabolic profile), W = 10 d flows on at mu_wall = 0.7 and
    arrests to a truly static state at 0.25 (NGF (19) says 0.45): section 4.3's two
    kinetic-energy criteria.  The paper's length L = 60 d: in a cell of L = 12-20 d the rough
    walls (docs/walls.md) jam the flowing start even at 0.7, a row of grains does not."""
    sc = channel_scene("chute", 10.0, length=60.0, dt_over_tauc=0.09)
    flowing = _run(sc, 0.7, 40.0, 40.0, snapshots=20).result()
    assert flowing["ekin"] > 1e-2
    # stresses of the flowing chute: mu(x) close to the anticipated field (17), s_xx ~ s_yy
    assert flowing["mu_field_mean_abs_dev"] < 0.1
    assert 0.7 < flowing["s_xx_over_s_yy"] < 1.3
    arrested = _run(sc, 0.25, 100.0, 40.0, snapshots=20).result()
    assert arrested["ekin_filtered"] < 1e-7
    # static: the walls carry the whole weight, 2 mu_wall P_wall L by construction of G, and
    # the servo's wall is at rest at P_wall, so mu_wall is the target exactly (to round-off;
    # the error bars are ~1e-13)
    assert abs(arrested["mu_wall"] - 0.25) < max(3 * arrested["mu_wall_err"], 1e-9)
    assert abs(arrested["P_meas"] - 1.0) < max(3 * arrested["P_meas_err"], 1e-9)
