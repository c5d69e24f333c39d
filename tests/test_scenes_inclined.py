"""The inclined plane (section 3, eq. 8): spec validation, the settled layer at rest
(lithostatic pressure), steady flow well above the threshold (stress ratio tan(theta),
Bagnold-like profile), arrest well below mu_s after a flowing start, and the runner's bounds,
NGF locus and report.  Reduced size: H = 10 d on L = 20 d (211 grains), each test < 1e8
grain-steps."""

import math
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from granflow.measure.profiles import coarse
from granflow.units import spec_time
from granflow.runner.dem_point import PointRun, plan_steps
from granflow.scenes.channel.scene import channel_grains
from granflow.scenes.inclined import START_TAN, START_TIME
from scene_helpers import inclined_scene
from granflow.spec import SpecError, format_spec, load_spec

ROOT = Path(__file__).resolve().parents[1]
INCLINED = ROOT / "experiments" / "inclined.toml"

#: the reduced layer of these tests, and the paper's material (section 2.1)
H, L = 10.0, 20.0
MU_S, A = 0.272, 0.90
EKIN_FLOW, EKIN_ARREST = 1e-2, 1e-7

MINIMAL = """
[experiment]
config = "inclined"
[geometry]
sizes = [10, 20]
[sweep]
tan_theta = [0.25, 0.3]
"""


def _eq8(h):
    """Eq. (8) solved for tan(theta), written out here independently of granflow.ngf."""
    return MU_S + (math.pi * A / (2.0 * h)) ** 2


def _error(path, **kw) -> str:
    with pytest.raises(SpecError) as info:
        load_spec(path, **kw)
    return str(info.value)


# ------------------------------------------------------------------------------------------
# spec
# ------------------------------------------------------------------------------------------


def test_inclined_spec_full_and_quick(tmp_path):
    full = load_spec(INCLINED)
    quick = load_spec(INCLINED, profile="quick")
    assert full.experiment.config == "inclined" and full.sweep.mode == "gravity"
    assert full.sweep.mu_wall is None and full.sweep.v_tilde is None
    m = full.material
    assert (m.kn_over_P, m.kt_over_kn, m.e, m.mu_surf, m.polydispersity) == (1e4, 0.5, 0.1, 0.4, 0.2)
    assert full.run.dt_over_tau_c == 0.01 and full.run.steady_time == full.run.average_time == 19470.0
    assert (full.run.ekin_flow, full.run.ekin_arrest) == (EKIN_FLOW, EKIN_ARREST)
    assert quick.geometry.sizes == (10.0, 20.0) and 20.0 <= quick.geometry.length_over_d <= 40.0
    assert len(quick.sweep.tan_theta) == 3 and quick.run.dt_over_tau_c == 0.09
    assert quick.run.steady_time < full.run.steady_time
    # the quick tilts bracket the NGF threshold of both thicknesses
    for h in quick.geometry.sizes:
        assert min(quick.sweep.tan_theta) < _eq8(h) < max(quick.sweep.tan_theta)
    again = load_spec(_write(tmp_path, format_spec(quick)))
    assert again == quick


def _write(tmp_path, text, name="spec.toml"):
    p = tmp_path / name
    p.write_text(text, encoding="utf-8")
    return p


@pytest.mark.parametrize("overrides, words", [
    ({"sweep.tan_theta": [0.0, 0.3]}, ["sweep.tan_theta[0] = 0.0", "0 < each entry < 1"]),
    ({"sweep.tan_theta": [0.3, 1.0]}, ["sweep.tan_theta[1] = 1.0", "out of range"]),
    ({"sweep.tan_theta": [0.3, 0.2]}, ["sweep.tan_theta", "not strictly increasing"]),
    ({"sweep.tan_theta": "steep"}, ["sweep.tan_theta", "wrong type"]),
    ({"sweep.mu_wall": [0.3]}, ["sweep.mu_wall", "only for chute"]),
    ({"sweep.v_tilde": [0.1]}, ["sweep.v_tilde", 'not used by experiment.config = "inclined"']),
    ({"sweep.mode": "wall_speed"}, ["sweep.mode", 'allowed "gravity"']),
    ({"geometry.sizes": [2.0, 10.0]}, ["H/d = 2", "allowed H/d >= 4"]),
    ({"geometry.length_over_d": 5.0}, ["geometry.length_over_d = 5", "allowed L/d >= 6"]),
    ({"geometry.height_over_d": 30.0}, ["geometry.height_over_d", "not used"]),
    ({"run.ekin_arrest": 0.1}, ["run.ekin_arrest", "ekin_flow"]),
])
def test_inclined_spec_errors_name_key_value_and_allowed(tmp_path, overrides, words):
    msg = _error(_write(tmp_path, MINIMAL), overrides=overrides)
    for w in words:
        assert w in msg


def test_inclined_spec_missing_tilts_and_cli_error(tmp_path, capsys):
    from granflow.cli import main

    p = _write(tmp_path, MINIMAL.replace("tan_theta = [0.25, 0.3]", ""))
    assert "missing required key sweep.tan_theta" in _error(p)
    bad = _write(tmp_path, MINIMAL.replace("[0.25, 0.3]", "[0.25, 1.5]"), "bad.toml")
    assert main(["check", str(bad)]) == 2
    err = capsys.readouterr().err
    assert "sweep.tan_theta[1] = 1.5" in err and "Traceback" not in err


# ------------------------------------------------------------------------------------------
# the scene
# ------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def scene():
    return inclined_scene(H, length=L, dt_over_tauc=0.09)


def _point(scene, value, steady, average, snapshots):
    run = SimpleNamespace(snapshots=snapshots, steady_time=steady, average_time=average)
    pr = PointRun(scene, value, plan_steps(scene, value, run))
    pr.advance()
    return pr


def test_settled_layer_at_rest_is_lithostatic(scene):
    """Normal gravity only: the layer is static, the base carries P_wall (the unit choice
    phi rho_s G cos(theta) H = P_wall) and P(y) = phi rho_s G cos(theta) (h - y)."""
    pk = scene.packing
    free = pk.kind == 0
    assert int(free.sum()) == channel_grains(L, H) and not np.any(pk.kind == 2)
    assert np.allclose(pk.x[pk.kind == 1, 1], 0.0)                 # the glued base row
    M = float(np.sum(np.pi * pk.radius[free] ** 2))
    G_n = 1.0 * L / M
    pr = _point(scene, 0.0, 10.0, 20.0, 10)
    r = pr.result()
    assert r["gravity"] == pytest.approx([0.0, -G_n])
    assert r["ekin"] < EKIN_ARREST
    assert r["P_meas"] == pytest.approx(1.0, abs=1e-4)
    assert abs(r["tau_wall"]) < 1e-4
    p = r["profiles"]
    z = np.asarray(p["coord"])
    phi = np.asarray(p["phi"])
    bulk = (z > 3.5) & (z < r["gap"] - 3.0)
    phi_b = float(phi[bulk].mean())
    assert 0.78 < phi_b < 0.85
    h = 0.5 + M / (L * phi_b)                  # surface of a uniform layer of the same mass
    sel = (z > 1.5) & (z < r["gap"] - 2.0)
    zc, P = coarse(z[sel], -np.asarray(p["s_yy"])[sel])
    P_lith = phi_b * G_n * (h - zc)
    # (a uniform phi is itself a few-% approximation: 2 d bins of a layered packing differ by
    # ~3% in phi; the exact balance, with the measured phi(y), is P_weight below)
    assert np.max(np.abs(P / P_lith - 1.0)) < 0.07
    _, tau = coarse(z[sel], np.asarray(p["s_xy"])[sel])
    assert np.all(np.abs(tau) < 0.02 * P)     # (the per-grain averaging leaves ~1% locally)
    assert r["P_weight_max_rel_dev"] < 0.05


def test_layer_flows_well_above_threshold(scene):
    """tan(theta) = 0.36, above eq. (8)'s 0.292 for H = 10 d: a steady flow (E_kin >
    ekin_flow, not decaying), base traction ratio and bulk stress ratio tan(theta), and a
    Bagnold-like profile: v_x increasing towards the surface, the shear rate largest at depth."""
    tan = 0.36
    pr = _point(scene, tan, 100.0, 300.0, 300)
    r = pr.result()
    assert r["ekin"] > EKIN_FLOW
    ek = pr.series()["ekin"][-300:]
    assert 0.5 < ek[-75:].mean() / ek[:75].mean() < 2.0       # steady, not arresting
    assert abs(r["mu_wall"] - tan) < max(3.0 * r["mu_wall_err"], 0.01)
    assert r["mu_bulk_err"] < 0.03
    assert abs(r["mu_bulk"] - tan) < 3.0 * r["mu_bulk_err"] + 0.01
    # the weight balance, -s_yy(y) = G cos(theta) int_y phi, bin by bin (2 d bins, 3 d clear of
    # the base and the surface) within three error bars (a bin's: the mean of its lines' block
    # errors, which are correlated); the snapshots of a flowing layer scatter, so the top bin
    # of a fresh packing sits ~12 % (2 error bars) off
    p = r["profiles"]
    z = np.asarray(p["coord"])
    dz = float(z[1] - z[0])
    phi = np.nan_to_num(np.asarray(p["phi"]))
    G_n = -r["gravity"][1]
    above = scene.p_wall / G_n - (np.cumsum(phi) * dz - 0.5 * phi * dz)
    bulk = (z > 3.5) & (z < r["gap"] - 3.0)
    _, P = coarse(z[bulk], -np.asarray(p["s_yy"])[bulk])
    _, P_w = coarse(z[bulk], G_n * above[bulk])
    _, P_err = coarse(z[bulk], np.asarray(p["s_yy_err"])[bulk])
    assert P.size >= 2 and np.all(np.abs(P - P_w) < 3.0 * P_err), (P, P_w, P_err)
    assert r["P_weight_max_rel_dev"] == pytest.approx(np.max(np.abs(P / P_w - 1.0)))
    assert np.all(P_err < 0.1 * P)
    sel = (z > 1.0) & (z < r["gap"] - 1.0)
    zc, vx = coarse(z[sel], np.asarray(p["v_x"])[sel], 1.0)
    assert np.all(np.diff(vx) > 0)
    assert vx[0] < 0.3 * vx[-1]                                  # little slip on the rough base
    gd = np.diff(vx) / np.diff(zc)
    half = gd.size // 2
    assert gd[:half].mean() > gd[half:].mean()                   # Bagnold: gamma_dot ~ depth^1/2
    assert r["v_monotone"]


@pytest.fixture(scope="module")
def arrest_spec(tmp_path_factory):
    """The quick spec at one thickness, tilts 0.2 (below mu_s) and 0.36, shorter waits."""
    ov = {"geometry.sizes": [H], "sweep.tan_theta": [0.2, 0.36], "run.steady_time": 300.0,
          "run.average_time": 100.0, "run.snapshots": 50}
    return load_spec(INCLINED, profile="quick", overrides=ov), \
        {"path": str(INCLINED), "profile": "quick", "overrides": ov}


@pytest.fixture(scope="module")
def arrested(arrest_spec, tmp_path_factory):
    """The 0.2 point through the runner (task, run store): flowing start, lowered, arrested."""
    from granflow.runner.sweep import plan, run_task
    from granflow.store import RunStore

    spec, ref = arrest_spec
    store = tmp_path_factory.mktemp("inclined") / "store.zarr"
    RunStore.create(str(store), spec.to_dict(), {})
    tasks = plan(spec, ref, str(store))
    return run_task(next(t for t in tasks if t["value"] == 0.2)), str(store)


def test_layer_arrests_well_below_mu_s(arrested):
    """Started flowing at START_TAN, lowered to tan(theta) = 0.2 < mu_s: the median-filtered
    kinetic energy falls below ekin_arrest and the base carries tan(theta) statically."""
    from granflow.store import RunStore

    r, store = arrested
    assert r["ekin_filtered"] < EKIN_ARREST and r["ekin"] < EKIN_ARREST
    assert abs(r["mu_wall"] - 0.2) < 1e-3
    assert abs(r["mu_bulk"] - 0.2) < 0.02
    series = RunStore.open(store).point(r["id"]).read_series("series")
    assert series["ekin"][0] > 1e-3            # it was flowing when the tilt was lowered


def test_runner_plan_bounds_ngf_and_report(scene, arrest_spec, arrested, tmp_path):
    """Cost estimate, flowing start, bounds from one flowing and one arrested tilt, eq. (8),
    results.json-style dict, report and figures."""
    from granflow.runner.dem_job import attach_ngf, figures, report
    from granflow.runner.ngf_job import run_ngf
    from granflow.analysis.reduce import reduce_results
    from granflow.runner.sweep import estimate_grains, estimate_steps, listed_points, point_plan

    spec, ref = arrest_spec
    assert estimate_grains(spec, 0) == scene.packing.n_total
    # (spec times and the flowing start are in sqrt(m/P_wall), granflow.units.spec_time)
    assert estimate_steps(spec, 0, 0.2) == int(spec_time(START_TIME + 300.0 + 100.0) / scene.dt)
    pl = point_plan(scene, 0.2, spec)
    assert pl["prelude_value"] == START_TAN
    assert pl["n_prelude"] == round(spec_time(START_TIME) / scene.dt)
    # the flowing point of the reduced sweep: 0.36 from its Bagnold start (as in the test above)
    fl = _point(scene, 0.36, 100.0, 100.0, 50).result()
    results = [dict(fl, id="s0-0.36", index=0), arrested[0]]
    dem = reduce_results(spec, results, listed_points(spec))
    (t,) = dem["thresholds"]
    assert t["mu_wall_lower"] == 0.2
    assert 0.2 < t["mu_wall_upper"] <= 0.36
    ngf, _ = run_ngf(spec)
    assert ngf["thresholds"][0]["mu_wall"] == pytest.approx(_eq8(H), rel=1e-12)
    assert all(p["mu_wall"] == pytest.approx(_eq8(p["size"]), rel=1e-12) for p in ngf["locus"])
    attach_ngf(dem, ngf)
    assert t["ngf_mu_wall"] == pytest.approx(_eq8(H), rel=1e-12)
    assert t["mu_wall_lower"] < t["ngf_mu_wall"] < t["mu_wall_upper"]
    assert dem["profiles"][0]["value"] == 0.36
    text = report(spec, dem, 1.0)
    assert "| 10 | 0.2000 |" in text and f"{_eq8(H):.4f}" in text
    names = []
    for name, draw in figures(spec, dem, ngf):
        draw(tmp_path / name)
        names.append(name)
        assert (tmp_path / name).stat().st_size > 1000
    assert {"dem_locus.png", "inclined_ekin.png", "dem_profiles.png"} <= set(names)
