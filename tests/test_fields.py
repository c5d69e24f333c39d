"""The fields of the NGF model measured in the DEM (section 3): closed forms of the pure
functions, the sampler's moment bookkeeping, reduced-size planar shear physics, and the
per-snapshot contacts of the run store."""

import math

import numpy as np
import pytest

from granflow.measure import ProfileSampler
from granflow.measure.contacts import coordination, normal_tangential, sliding
from granflow.measure.fields import (bin_edges, bin_means, fit_F, fluctuation, g_local,
                                     local_fields, shear_rate)
from granflow.runner.sweep import plan, run_task
from granflow.spec import load_spec
from granflow.store import RunStore
from granflow.store.contacts import read_contacts

from test_runner_dem import SHEAR, TINY, _tiny_task, run_interrupted

M = math.pi / 4                                   # grain mass m = rho_s pi d^2 / 4


# ---------------------------------------------------------------------- closed forms
def test_linear_profile_has_constant_shear_rate():
    z = np.linspace(1.0, 19.0, 40)
    edges = bin_edges(0.5, 19.5, 2.0)
    zc = bin_means(z, z, edges)
    gd = shear_rate(zc, bin_means(z, 0.3 * z - 1.0, edges))
    np.testing.assert_allclose(gd, 0.3, rtol=1e-12)


def test_rigid_rotation_has_zero_shear_rate_and_couette_flow_its_closed_form():
    """Annulus: r d(v_t/r)/dr vanishes for v_t = Omega r; for v_t = C/r it is -2C/r^2."""
    r = np.linspace(10.0, 20.0, 41)
    np.testing.assert_allclose(shear_rate(r, 0.7 * r, polar=True), 0.0, atol=1e-14)
    gd = shear_rate(r, 5.0 / r, polar=True)
    np.testing.assert_allclose(gd[1:-1], -10.0 / r[1:-1] ** 2, rtol=2e-3)


def test_bins_are_whole_centred_and_ignore_nan_lines():
    e = bin_edges(0.5, 10.5, 3.0)
    assert np.allclose(np.diff(e), 3.0) and e[0] - 0.5 == pytest.approx(10.5 - e[-1])
    y = np.array([1.0, np.nan, 3.0, 5.0])
    np.testing.assert_allclose(bin_means([0.1, 0.2, 0.3, 1.5], y, [0.0, 1.0, 2.0]), [2.0, 5.0])


def test_local_fluidity_with_eq1_reproduces_the_inertial_number():
    """(1), (2), (4): with mu = mu_s + b I, g_loc mu = gamma_dot = I sqrt(P/m)."""
    mu_s, b = 0.272, 1.168
    I = np.array([0.01, 0.05, 0.2])
    P = np.array([0.5, 1.0, 3.0])
    mu = mu_s + b * I
    np.testing.assert_allclose(g_local(mu, P, mu_s, b) * mu, I * np.sqrt(P / M), rtol=1e-12)
    assert g_local(np.array([0.2]), np.array([1.0]), mu_s, b)[0] == 0.0


def test_F_fit_recovers_a_line():
    phi = np.linspace(0.75, 0.82, 30)
    F = 4.0 - 3.5 * phi
    fit = fit_F(phi, F)
    assert fit["F0"] == pytest.approx(4.0) and fit["F1"] == pytest.approx(-3.5)
    assert fit["phi_zero"] == pytest.approx(4.0 / 3.5) and fit["rel_rms"] < 1e-10


def test_contact_decomposition_sliding_and_coordination():
    """Two grains touching along x: F_n, F_t from the force vector; a third (wall) grain."""
    x = np.array([[0.0, 0.0], [0.99, 0.0], [0.0, 0.99]])
    pairs = np.array([[0, 1], [0, 2]])
    f = np.array([[-2.0, 0.8], [0.3, -1.0]])   # on 0 from 1: repulsive (-x), tangential +y
    fn, ft = normal_tangential(pairs, f, x)
    np.testing.assert_allclose(fn, [2.0, 1.0])
    np.testing.assert_allclose(ft, [0.8, -0.3])           # t = (-n_y, n_x)
    s = sliding(fn, ft, 0.4)
    assert s.tolist() == [True, False]                     # 0.8 = 0.4 * 2.0: at the limit
    z, zs = coordination(2, pairs, s)                      # grain 2 is a wall grain
    np.testing.assert_array_equal(z, [2, 1])
    np.testing.assert_array_equal(zs, [1, 1])


# ---------------------------------------------------------------------- sampler moments
def _snap(x, r, v):
    n = len(x)
    return {"x": x, "r": r, "v": v, "stress": np.zeros((n, 2, 2)), "Z": np.full(n, 3.0),
            "Z_slide": np.ones(n)}


def test_fluctuation_removes_the_mean_shear_across_a_grain():
    """Grains moving with u(z) = a + b z exactly have no fluctuation, although the spread
    of their velocities on a line is ~ (b d)^2/16; independent noise of variance s^2 per
    component comes back as delta_v^2 = 2 s^2."""
    rng = np.random.default_rng(1)
    n = 40000
    x = np.stack([rng.uniform(0, 50, n), rng.uniform(0, 20, n)], 1)
    r = rng.uniform(0.4, 0.6, n)
    sam = ProfileSampler(2.0, 0.5, 33, length=50.0)
    a, b, s = 0.2, 0.5, 0.05
    v = np.stack([a + b * x[:, 1], np.zeros(n)], 1)
    prof = dict(zip(sam.components, sam.profile(_snap(x, r, v)).T), coord=sam.coords)
    grad = np.stack([np.full(33, b), np.zeros(33)], 1)
    K = fluctuation(prof, grad)
    assert np.max(np.abs(K)) < 1e-12
    raw = prof["vv_xx"] - prof["v_x"] ** 2                 # no gradient term: shear as noise
    assert np.mean(raw) > 0.5 * b * b / 16                 # b^2 <zeta^2>, <zeta^2> ~ r^2/4
    noisy = v + rng.normal(0, s, v.shape)
    prof = dict(zip(sam.components, sam.profile(_snap(x, r, noisy)).T), coord=sam.coords)
    dv2 = np.trace(fluctuation(prof, grad), axis1=1, axis2=2)
    assert np.mean(dv2) == pytest.approx(2 * s * s, rel=0.03)


def test_local_fields_of_a_synthetic_simple_shear():
    """Uniform shear with known stresses: gamma_dot, mu, I, g = gamma_dot / mu exactly."""
    z = np.linspace(1.0, 19.0, 37)
    one = np.ones_like(z)
    prof = {"coord": z, "phi": 0.8 * one, "v_x": 0.1 * z, "v_y": 0 * z,
            "s_xx": -one, "s_xy": 0.3 * one, "s_yx": 0.3 * one, "s_yy": -one,
            "vv_xx": (0.1 * z) ** 2, "vv_xy": 0 * z, "vv_yy": 0 * z, "zeta": 0 * z,
            "zeta2": 0 * z, "zeta_v_x": 0 * z, "zeta_v_y": 0 * z, "Z": 3 * one,
            "Z_slide": 0.6 * one}
    f = local_fields(prof, 0.5, 19.5, 2.0)
    np.testing.assert_allclose(f["gamma_dot"], 0.1)
    np.testing.assert_allclose(f["mu"], 0.3)
    np.testing.assert_allclose(f["I"], 0.1 * math.sqrt(M))
    np.testing.assert_allclose(f["g"], 0.1 / 0.3)
    np.testing.assert_allclose(f["chi"], 0.2)
    np.testing.assert_allclose(f["delta_v"], 0.0, atol=1e-9)
    prof["s_xy"] = prof["s_yx"] = -0.3 * one              # stress against the shear
    assert np.all(local_fields(prof, 0.5, 19.5, 2.0)["g"] < 0)


# ---------------------------------------------------------------------- DEM physics
#: planar shear, H = L = 20 d (experiments/planar_shear.toml profile quick), two speeds
QUICK = {"geometry.sizes": [20.0], "geometry.length_over_d": 20.0,
         "sweep.v_tilde": [0.1, 0.25], "run.dt_over_tau_c": 0.05,
         "run.steady_displacement_over_d": 400.0, "run.average_displacement_over_d": 400.0,
         "run.snapshots": 100}


@pytest.fixture(scope="module")
def shear_points():
    """Two steady planar shear points (about 2.7e8 grain-steps, ~15 s), slow first."""
    ref = {"path": str(SHEAR), "profile": None, "overrides": QUICK}
    spec = load_spec(SHEAR, overrides=QUICK)
    return [run_task(t) for t in plan(spec, ref, None)]


def test_flowing_packing_is_hypostatic_and_loses_contacts_with_I(shear_points):
    """A steadily flowing frictional packing has fewer contacts than the isostatic number
    (Z_iso = 3 for frictional disks; 4 frictionless), and fewer the faster it flows."""
    slow, fast = shear_points
    for p in shear_points:
        Z = np.asarray(p["fields"]["Z"])
        assert np.all((Z > 0.3) & (Z < 3.0))
    assert slow["coordination"] > fast["coordination"] + 0.1


def test_prepared_packing_coordination_is_within_the_isostatic_bounds():
    """The jammed packing the points start from: Z of its non-rattlers (>= 2 contacts)
    lies between the frictional (3) and frictionless (4) isostatic values; nothing slides."""
    from granflow.measure.contacts import contact_table
    from granflow.scenes import build_scene

    spec = load_spec(SHEAR, overrides=QUICK)
    scene = build_scene(spec, 0)
    eng = scene.engine(0.1)
    nf = int(eng.s.n_free[None])
    pf = eng.pair_forces()
    c = contact_table(nf, pf["pairs"], pf["force"], eng.s.x.to_numpy(), eng.material.mu_surf,
                      box=(scene.L, None))
    z = c["Z"]
    assert 3.0 < z[z >= 2].mean() < 4.0
    assert 0.0 < np.mean(z < 2) < 0.25                        # some rattlers
    assert c["sliding"].sum() == 0


def test_sliding_fraction_and_fluctuations_grow_with_shear_rate(shear_points):
    slow, fast = shear_points
    for p in shear_points:
        chi = np.asarray(p["fields"]["chi"])
        assert np.all((chi >= 0) & (chi < 1))
        assert np.all(np.asarray(p["fields"]["delta_v"]) > 0)
    assert fast["gamma_dot"] > 2 * slow["gamma_dot"]
    assert fast["sliding_fraction"] > slow["sliding_fraction"]
    assert fast["delta_v"] > 1.5 * slow["delta_v"]


def test_local_rheology_agrees_with_the_point_values(shear_points):
    """Local I of the central half against the point's I (line fit, wall P); local total
    stress ratio against the wall's mu (uniform shear stress: momentum balance)."""
    for p in shear_points:
        assert p["I_local"] == pytest.approx(p["I"], rel=0.1)
        assert abs(p["mu_local"] - p["mu"]) < 0.03


def test_fluidity_agrees_with_the_ngf_solution_of_the_measured_mu_field(shear_points):
    """The measured fluidity g = gamma_dot / mu (eq. 2: the shear rate of the velocity
    profile over the stress ratio of the stress profile, 2 d bins) against the steady NGF
    solution, eqs. (2)-(3) with the paper's mu_s, b, A, of the same point's measured mu-field
    and pressure field (granflow.analysis.ngf_cell.measured_fields: the shape of mu(z) and
    P(z) on 2 d bins, Neumann at both wall surfaces) at the point's measured mu_wall; both in
    the solver's unit g~ = g sqrt(m / P_meas).  Nothing of the DEM's kinematics enters the NGF
    side, so this fails if the shear rate, the stress ratio, their bins or the units are off,
    or if the DEM does not follow the model's local rheology.

    Tolerance: the mean of g_DEM / g_NGF over the bulk bins (the two wall bins left out, as in
    results.json's fields) within 20 %, every bulk bin within 30 %.  In this homogeneous cell
    g_NGF is close to the local g_loc = sqrt(P/m) (mu - mu_s) / (b mu) (eq. 4), so a bin's
    mu off mu_s + b I by 0.01-0.02 (the scatter of Fig. 1b's points about the paper's line)
    moves it by 10-20 % at I ~ 0.1; measured: means 0.88 and 0.97, bins 0.77-1.16."""
    from granflow.ngf.fields import NEUMANN, Problem
    from granflow.ngf.steady import solve_steady
    from granflow.scenes.base import wall_surfaces
    from granflow.analysis.ngf_cell import measured_field_problem, measured_fields

    def ones(x):
        return np.ones_like(np.asarray(x, float))

    for p in shear_points:
        lo, hi = wall_surfaces(p)
        base = Problem("planar_gravity", hi - lo, lo, hi, "cartesian", NEUMANN, NEUMANN,
                       ones, ones)
        problem = measured_field_problem(base, measured_fields("planar_shear", p))
        sol = solve_steady(problem, p["mu_wall"], mu_s=0.272, b=1.168, A=0.90)
        assert sol.flowing
        f = {k: np.asarray(v, float) for k, v in p["fields"].items()}
        bulk = slice(1, -1)
        g_dem = f["g"][bulk] * math.sqrt(M / p["P_meas"])
        g_ngf = np.interp(f["coord"][bulk], sol.x, sol.g)
        ratio = g_dem / g_ngf
        assert ratio.size >= 5 and np.all(g_dem > 0)
        assert abs(ratio.mean() - 1.0) < 0.20, (p["v_tilde"], ratio)
        assert np.all(np.abs(ratio - 1.0) < 0.30), (p["v_tilde"], ratio)


# ---------------------------------------------------------------------- stored contacts
def test_snapshot_contacts_round_trip_through_the_store(tmp_path):
    """output.snapshot_contacts: the stored pairs are exactly the overlapping pairs of the
    stored positions, and their forces rebuild the stored per-grain stresses."""
    from granflow.measure import grain_stress
    from granflow.measure.contacts import contact_frame

    ov = dict(TINY, **{"output.snapshot_contacts": True, "output.snapshot_stresses": True})
    task, store = _tiny_task(tmp_path, "c", overrides=ov)
    run_task(task)
    pt = RunStore.open(str(store)).point(task["id"])
    assert pt.n_snapshots == 20
    ends = [int(pt.read_snapshot(k)["contacts_end"]) for k in range(20)]
    assert ends == sorted(ends) and pt.n_samples("contacts") == ends[-1]
    for k in (0, 19):
        f = pt.read_snapshot(k)
        c = read_contacts(pt, k)
        x, r = f["x"], f["radius"]
        L = float(np.diff(pt.read_field("box")[0])[0])      # the periodic x extent
        d = x[:, None, :] - x[None, :, :]
        d[..., 0] -= L * np.round(d[..., 0] / L)
        gap = np.linalg.norm(d, axis=2) - (r[:, None] + r[None, :])
        free = f["kind"] == 0
        touch = (gap < 0) & (free[:, None] | free[None, :])
        np.fill_diagonal(touch, False)
        brute = {(i, j) for i, j in zip(*np.nonzero(np.triu(touch)))}
        stored = {(min(i, j), max(i, j)) for i, j in zip(c["i"], c["j"])}
        assert stored == brute and len(c["i"]) == len(brute)
        pairs = np.stack([c["i"], c["j"]], 1)
        n, t = contact_frame(pairs, x, box=(L, None))
        force = -c["f_n"][:, None] * n + c["f_t"][:, None] * t
        s = grain_stress(len(x), pairs, force, x, r, box=(L, None))
        np.testing.assert_allclose(s[free], f["stress"][free], rtol=1e-4,
                                   atol=1e-6 * np.abs(f["stress"]).max())
        assert np.all(np.abs(c["f_t"]) <= 0.4 * np.abs(c["f_n"]) * (1 + 1e-5) + 1e-9)


def test_annulus_fields_decay_from_the_inner_wall_and_balance_the_wall_torque():
    """A small annulus point (R = 11 d, ~1e8 grain-steps): the polar shear rate r d(omega)/dr and sigma_rtheta
    agree in sign (g > 0), g decays away from the driven inner wall, and the shear stress
    of the fields carries the torque the grains put on the inner ring (r^2 tau constant,
    eq. 13's mu(r) ~ (R/r)^2); the NGF solution matched to the same v_tilde is attached and
    also decays."""
    from granflow.analysis.fields import run_fields

    ann = SHEAR.parent / "annular.toml"
    ov = {"geometry.sizes": [11.0], "geometry.outer_radius_over_R": [2.0],
          "sweep.v_tilde": [0.01], "run.dt_over_tau_c": 0.1,
          "run.steady_displacement_over_d": 8.0, "run.average_displacement_over_d": 8.0,
          "run.snapshots": 100}
    spec = load_spec(ann, overrides=ov)
    (task,) = plan(spec, {"path": str(ann), "profile": None, "overrides": ov}, None)
    r = run_task(task)
    f = {k: np.asarray(v, float) for k, v in r["fields"].items()}
    assert np.all(f["g"][:-1] > 0) and f["g"][0] > 2 * f["g"][-1]
    # torque balance (no body force, steady): r^2 tau(r) = tau_wall R^2 at every radius,
    # tau_wall from the ring's torque -- the wall forces, not the grain stresses averaged here
    torque = np.abs(f["tau"]) * f["coord"] ** 2
    np.testing.assert_allclose(torque, r["tau_wall"] * r["R"] ** 2, rtol=0.1)
    (row,) = run_fields(spec, [r])["points"]
    ng = np.asarray(row["ngf_g_tilde"])
    assert ng[0] > ng[-1] > 0
    assert row["ngf_x"][0] == pytest.approx(r["R"], abs=0.1)


def test_snapshot_contacts_of_a_resumed_point_equal_an_uninterrupted_one(tmp_path, monkeypatch):
    """Interrupted mid-run, then resumed: contact rows written after the checkpoint are cut back
    (sync_contacts), so the resumed store holds exactly the uninterrupted run's contacts."""
    ov = dict(TINY, **{"output.snapshot_contacts": True})
    ref_task, ref_store = _tiny_task(tmp_path, "ref", overrides=ov)
    run_task(ref_task)
    task, store = _tiny_task(tmp_path, "cut", overrides=ov)
    task["slice_seconds"] = 0.05
    run_interrupted(task, monkeypatch, at_fraction=0.75)   # in the averaging phase
    cut = RunStore.open(str(store), mode="a").point(task["id"])
    assert 0 < cut.read_checkpoint()[1]["snapshots"] < 20    # stopped inside the averaging
    # a process killed after the checkpoint had written rows of a later frame
    from granflow.store.contacts import append_contacts

    append_contacts(cut, {"pairs": np.ones((7, 2), int), "f_n": np.ones(7), "f_t": np.ones(7)})
    run_task(task)
    a = RunStore.open(str(ref_store)).point(task["id"]).read_series("contacts")
    b = RunStore.open(str(store)).point(task["id"]).read_series("contacts")
    assert len(a["i"]) > 0
    for k in ("i", "j", "f_n", "f_t"):
        np.testing.assert_array_equal(a[k], b[k])


def test_ngf_fluidity_is_matched_to_the_dem_wall_speed():
    """Planar shear with gravity: the NGF solution attached to a DEM point has the point's
    v_tilde: integral of g mu(z) (eqs. 2, 9) over the cell, over ell, is v_tilde."""
    from granflow.analysis.fields import ngf_fluidity

    path = SHEAR.parent / "planar_gravity.toml"
    spec = load_spec(path, overrides={"geometry.sizes": [11.75], "geometry.height_over_d": 20.0})
    point = {"index": 0, "size": 11.75, "v_tilde": 0.01}
    x, g, mw = ngf_fluidity(spec, point, np.linspace(0, 20, 5))
    assert x[0] == 0 and x[-1] == pytest.approx(20.0)
    assert spec.ngf.mu_s < mw < 0.6
    v_wall = np.trapezoid(g * mw / (1 + x / 11.75), x)
    assert v_wall / 11.75 == pytest.approx(0.01, rel=1e-3)
    assert np.all(np.diff(g) < 0)                    # the flow decays away from the moving wall


def test_bins_beyond_the_measured_lines_are_left_out():
    z = np.linspace(1.0, 15.0, 29)                         # lines end at 15, the wall at 19.5
    one = np.ones_like(z)
    prof = {k: 0 * z for k in ("v_y", "vv_xy", "vv_yy", "zeta", "zeta2", "zeta_v_x",
                                "zeta_v_y")}
    prof.update(coord=z, phi=0.8 * one, v_x=0.1 * z, s_xx=-one, s_xy=0.3 * one,
                s_yx=0.3 * one, s_yy=-one, vv_xx=(0.1 * z) ** 2, Z=3 * one, Z_slide=one)
    f = local_fields(prof, 0.5, 19.5, 2.0)
    assert np.all(np.isfinite(f["coord"])) and f["coord"].max() <= 15.0 and f["coord"].size == 8
    np.testing.assert_allclose(f["gamma_dot"], 0.1)
