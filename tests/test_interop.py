"""Exports (granflow/interop): LAMMPS dump and extended XYZ read back by minimal parsers of
their own, the LAMMPS data file and deck against closed forms (masses, restitution of the
damping), ``granflow export`` on a tiny run with its errors, and the exported deck run in
LAMMPS (the ``lmp`` fixture: skipped with the reason where LAMMPS is not installed; CI
installs it and requires it)."""

import io
import math
import re
import subprocess
from pathlib import Path

import numpy as np
import pytest

from granflow.interop.dump import write_dump_frame
from granflow.interop.lammps import deck_text, write_data
from granflow.interop.state import DemParams, GrainState, WallMotion
from granflow.interop.xyz import write_xyz_frame

ROOT = Path(__file__).resolve().parents[1]
SHEAR = ROOT / "experiments" / "planar_shear.toml"
M = math.pi / 4.0          # the paper's grain mass rho_s pi d^2 / 4

#: a tiny planar shear point: ~130 grains, 4 snapshots, a few seconds
TINY = {"geometry.sizes": [10.0], "geometry.length_over_d": 10.0, "sweep.v_tilde": [0.2],
        "run.dt_over_tau_c": 0.05, "run.steady_displacement_over_d": 10.0,
        "run.average_displacement_over_d": 10.0, "run.snapshots": 4,
        "output.snapshot_stresses": True}


def small_state(n_free=5, seed=1, spins=True, stress=False):
    rng = np.random.default_rng(seed)
    kind = np.r_[np.zeros(n_free, int), [1, 1, 2]]
    n = kind.size
    extra = {"stress": rng.normal(size=(n, 2, 2))} if stress else {}
    return GrainState(x=rng.uniform([0, -1], [10, 12], (n, 2)), v=rng.normal(size=(n, 2)),
                      radius=rng.uniform(0.4, 0.6, n), kind=kind, box=((0.0, 10.0), (-1.0, 12.5)),
                      periodic=(True, False), time=1.25, step=1448,
                      omega=rng.normal(size=n) if spins else None, extra=extra)


# ------------------------------------------------------------------ independent parsers
def parse_dump(text):
    """Frames of a LAMMPS text dump: {time, step, n, bounds, box, cols: {name: array}}."""
    lines = text.splitlines()
    frames, i = [], 0
    while i < len(lines):
        f = {}
        while not lines[i].startswith("ITEM: ATOMS"):
            item = lines[i][len("ITEM: "):]
            if item == "TIME":
                f["time"] = float(lines[i + 1])
                i += 2
            elif item == "TIMESTEP":
                f["step"] = int(lines[i + 1])
                i += 2
            elif item == "NUMBER OF ATOMS":
                f["n"] = int(lines[i + 1])
                i += 2
            elif item.startswith("BOX BOUNDS"):
                f["bounds"] = item.split()[2:]
                f["box"] = [tuple(map(float, lines[i + k].split())) for k in (1, 2, 3)]
                i += 4
            else:
                raise AssertionError(f"unexpected {lines[i]!r}")
        names = lines[i].split()[2:]
        rows = np.array([ln.split() for ln in lines[i + 1:i + 1 + f["n"]]], dtype=float)
        f["cols"] = dict(zip(names, rows.T))
        i += 1 + f["n"]
        frames.append(f)
    return frames


def parse_xyz(text):
    """Frames of extended XYZ: {n, info: {key: str}, cols: {name: list or array}}."""
    lines = text.splitlines()
    frames, i = [], 0
    while i < len(lines):
        n = int(lines[i])
        info = {k: v.strip('"') for k, v in re.findall(r'(\w+)=("[^"]*"|\S+)', lines[i + 1])}
        spec = info["Properties"].split(":")
        rows = [ln.split() for ln in lines[i + 2:i + 2 + n]]
        cols, c = {}, 0
        for name, typ, width in zip(spec[0::3], spec[1::3], map(int, spec[2::3])):
            vals = [r[c:c + width] for r in rows]
            cols[name] = ([v[0] for v in vals] if typ == "S" else
                          np.array(vals, dtype=int if typ == "I" else float).squeeze())
            c += width
        assert all(len(r) == c for r in rows), "rows wider than the Properties"
        frames.append({"n": n, "info": info, "cols": cols})
        i += 2 + n
    return frames


def parse_data(text):
    """LAMMPS data file (atom_style sphere): counts, box, Atoms and Velocities by id."""
    out = {"atoms": int(re.search(r"^(\d+) atoms$", text, re.M).group(1)),
           "types": int(re.search(r"^(\d+) atom types$", text, re.M).group(1))}
    for ax in "xyz":
        m = re.search(rf"^(\S+) (\S+) {ax}lo {ax}hi$", text, re.M)
        out[ax] = (float(m.group(1)), float(m.group(2)))
    for sec in ("Atoms", "Velocities"):
        body = re.search(rf"^{sec}[^\n]*\n\n(.*?)(?:\n\n|\Z)", text, re.M | re.S).group(1)
        rows = np.array([ln.split() for ln in body.strip().splitlines()], dtype=float)
        out[sec] = rows[np.argsort(rows[:, 0])]
    return out


# ------------------------------------------------------------------ snapshot formats
def test_dump_round_trip_two_frames():
    a, b = small_state(seed=1, stress=True), small_state(seed=2, spins=False)
    b.extra, b.step, b.time = {}, None, 2.5
    fh = io.StringIO()
    write_dump_frame(fh, a)
    write_dump_frame(fh, b, step=7)
    f1, f2 = parse_dump(fh.getvalue())
    assert (f1["step"], f1["time"], f2["step"], f2["time"]) == (1448, 1.25, 7, 2.5)
    assert f1["bounds"] == ["pp", "ff", "pp"]
    assert f1["box"] == [(0.0, 10.0), (-1.0, 12.5), (-0.5, 0.5)]
    c = f1["cols"]
    assert f1["n"] == a.n and np.array_equal(c["id"], np.arange(1, a.n + 1))
    assert np.array_equal(c["type"], a.kind + 1)
    np.testing.assert_allclose(np.c_[c["x"], c["y"]], a.x, rtol=1e-15, atol=0)
    np.testing.assert_allclose(np.c_[c["vx"], c["vy"]], a.v, rtol=1e-15, atol=0)
    np.testing.assert_allclose(c["radius"], a.radius, rtol=1e-15)
    np.testing.assert_allclose(c["mass"], np.pi * a.radius**2, rtol=1e-15)
    np.testing.assert_allclose(c["omegaz"], a.omega, rtol=1e-15)
    assert np.all(c["z"] == 0) and np.all(c["vz"] == 0)
    np.testing.assert_allclose(c["c_sxy"], a.extra["stress"][:, 0, 1], rtol=1e-15)
    assert "omegaz" not in f2["cols"] and "c_sxx" not in f2["cols"]


def test_extended_xyz_round_trip():
    a = small_state(seed=3)
    fh = io.StringIO()
    write_xyz_frame(fh, a, wall_names=("bottom", "top"))
    write_xyz_frame(fh, small_state(seed=4, spins=False))
    f1, f2 = parse_xyz(fh.getvalue())
    assert f1["n"] == a.n
    lat = np.array(f1["info"]["Lattice"].split(), float).reshape(3, 3)
    np.testing.assert_array_equal(lat, np.diag([10.0, 13.5, 1.0]))
    assert f1["info"]["Origin"].split() == ["0", "-1", "-0.5"]
    assert f1["info"]["pbc"] == "T F T" and float(f1["info"]["Time"]) == 1.25
    c = f1["cols"]
    assert c["species"] == ["free"] * 5 + ["bottom", "bottom", "top"]
    np.testing.assert_allclose(c["pos"][:, :2], a.x, rtol=1e-15, atol=0)
    np.testing.assert_allclose(c["velo"][:, :2], a.v, rtol=1e-15, atol=0)
    assert np.all(c["pos"][:, 2] == 0)
    np.testing.assert_allclose(c["radius"], a.radius, rtol=1e-15)
    np.testing.assert_allclose(c["omegaz"], a.omega, rtol=1e-15)
    assert np.array_equal(c["id"], np.arange(1, a.n + 1))
    assert f2["cols"]["species"][-3:] == ["wall1", "wall1", "wall2"] and "omegaz" not in f2["cols"]


# ------------------------------------------------------------------ LAMMPS data + deck
def test_data_file_masses_diameters_types():
    """LAMMPS read_data makes mass = 4/3 pi r^3 * density even in 2D: the densities must give
    granflow's rho_s pi r^2 (walls: 1e12 times, so a wall contact's m_eff is the grain's)."""
    st = small_state(seed=5)
    fh = io.StringIO()
    write_data(fh, st)
    d = parse_data(fh.getvalue())
    assert d["atoms"] == st.n and d["types"] == 3
    assert d["x"] == (0.0, 10.0) and d["y"] == (-1.0, 12.5) and d["z"] == (-0.5, 0.5)
    at, ve = d["Atoms"], d["Velocities"]
    assert np.array_equal(at[:, 0], np.arange(1, st.n + 1))
    assert np.array_equal(at[:, 1], st.kind + 1)
    r = at[:, 2] / 2.0
    np.testing.assert_allclose(r, st.radius, rtol=1e-15)
    mass = 4.0 / 3.0 * np.pi * r**3 * at[:, 3]
    free = st.kind == 0
    np.testing.assert_allclose(mass[free], np.pi * st.radius[free] ** 2, rtol=1e-14)
    np.testing.assert_allclose(mass[~free], 1e12 * np.pi * st.radius[~free] ** 2, rtol=1e-14)
    np.testing.assert_allclose(at[:, 4:6], st.x, rtol=1e-15)
    np.testing.assert_allclose(ve[:, 1:3], st.v, rtol=1e-15)
    np.testing.assert_allclose(ve[:, 6], st.omega, rtol=1e-15)
    assert np.all(at[:, 6] == 0) and np.all(ve[:, [3, 4, 5]] == 0)


def oscillator_restitution(gamma, k, m_eff):
    """Restitution of m x'' + m gamma x' + k x = 0 released at x = 0 with speed v0: the
    contact lasts pi / omega_d, and the speed decays as exp(-gamma t / 2)."""
    wd = math.sqrt(k / m_eff - gamma * gamma / 4.0)
    return math.exp(-gamma / 2.0 * math.pi / wd)


def channel_params(e=0.1, kn=1e4, v_wall=2.0, gravity=(0.0, 0.0)):
    walls = (WallMotion("bottom", 1),
             WallMotion("top", 2, mode="translate", velocity=(v_wall, 0.0), servo="translate",
                        servo_dir=(0.0, 1.0), P=1.0, L=20.0, g_p=100.0 * math.sqrt(M * kn)))
    return DemParams(kn=kn, kt=0.5 * kn, e=e, mu_surf=0.4, dt=0.00086, gravity=gravity,
                     walls=walls, periodic=(True, False))


def deck_var(deck, name):
    return float(re.search(rf"^variable\s+{name} equal (\S+)", deck, re.M).group(1))


@pytest.mark.parametrize("e", [0.1, 0.5, 0.9])
def test_deck_coefficients_reproduce_granflow_restitution(e):
    """gran/hooke/history's gamma_n (per unit m_eff) gives the paper's mean pair m_eff = m/2
    restitution e, as granflow's g_n = c sqrt(m_eff k_n) does; Tsuji's alpha gives every pair
    (the wall contact m_eff = m too) e; dampflag 0 and gamma_t = 0 (g_t = 0)."""
    from granflow.interop.lammps import tsuji_alpha

    kn = 1e4
    deck = deck_text(channel_params(e=e, kn=kn), "x.data")
    line = re.search(r"^pair_style\s+gran/hooke/history (.*)$", deck, re.M).group(1).split()
    assert line == ["${kn}", "${kt}", "${gamman}", "0.0", "${mu}", "0"]
    assert deck_var(deck, "kn") == kn and deck_var(deck, "kt") == 0.5 * kn
    assert deck_var(deck, "mu") == 0.4 and deck_var(deck, "e") == e
    gamma = deck_var(deck, "gamman")
    assert oscillator_restitution(gamma, kn, M / 2.0) == pytest.approx(e, rel=1e-12)
    # (a wall contact, m_eff = m, is damped more by LAMMPS's single gamma_n)
    assert oscillator_restitution(gamma, kn, M) < e
    # Tsuji: damping alpha sqrt(m_eff k_n), i.e. gamma = alpha sqrt(k_n / m_eff) for any m_eff
    alpha = tsuji_alpha(deck_var(deck, "tsuji_e"))
    for m_eff in (M / 2.0, M, 0.3 * M):
        g = alpha * math.sqrt(kn / m_eff)
        assert oscillator_restitution(g, kn, m_eff) == pytest.approx(e, rel=1e-9)
    tsuji = deck_text(channel_params(e=e, kn=kn), "x.data", pair="tsuji")
    assert re.search(r"^pair_coeff\s+\* \* hooke \$\{kn\} \$\{tsuji_e\} tangential "
                     r"linear_history \$\{kt\} 0.0 \$\{mu\} damping tsuji$", tsuji, re.M)


def test_deck_walls_servo_gravity_timestep():
    p = channel_params(v_wall=2.5, gravity=(0.0, -0.02))
    deck = deck_text(p, "s.data", nsteps=500, every=50)
    assert re.search(r"^timestep\s+\$\{dt\}$", deck, re.M) and deck_var(deck, "dt") == 0.00086
    assert re.search(r"^boundary\s+p m p$", deck, re.M)
    assert re.search(r"^group\s+bottom type 2$", deck, re.M)
    assert re.search(r"^group\s+top type 3$", deck, re.M)
    assert "exclude type 2 2 exclude type 2 3 exclude type 3 3" in deck
    assert re.search(r"^fix\s+grav flow gravity 0.02 vector 0 -1 0.0$", deck, re.M)
    # servo of section 2.2: dH/dt = (F_n - P L) / g_p, plus the prescribed v_wall along x
    assert deck_var(deck, "top_P") == 1.0 and deck_var(deck, "top_L") == 20.0
    assert deck_var(deck, "top_gp") == pytest.approx(100.0 * math.sqrt(M * 1e4), rel=1e-15)
    assert re.search(r"^variable\s+top_sv equal \(v_top_fn-v_top_P\*v_top_L\)/v_top_gp$",
                     deck, re.M)
    assert re.search(r"^variable\s+top_vx equal 2.5$", deck, re.M)
    assert re.search(r"^variable\s+top_vy equal v_top_sv$", deck, re.M)
    assert re.search(r"^fix\s+top_move top move variable NULL NULL NULL v_top_vx v_top_vy "
                     r"NULL$", deck, re.M)
    assert not re.search(r"^fix\s+bottom_move", deck, re.M)       # fixed: not integrated
    assert re.search(r"^fix\s+integ flow nve/sphere disc$", deck, re.M)
    assert re.search(r"^variable\s+nsteps index 500 ", deck, re.M)


# ------------------------------------------------------------------ a tiny stored run
@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    """One tiny planar-shear point run into a store (no spec.resolved.toml: the export reads
    the spec the store holds)."""
    from granflow.runner.sweep import plan, run_task
    from granflow.spec import load_spec
    from granflow.store import RunStore

    folder = tmp_path_factory.mktemp("interop") / "run"
    folder.mkdir()
    ref = {"path": str(SHEAR), "profile": None, "overrides": TINY}
    spec = load_spec(SHEAR, overrides=TINY)
    RunStore.create(str(folder / "store.zarr"), spec.to_dict(), {})
    (task,) = plan(spec, ref, str(folder / "store.zarr"))
    run_task(task)
    return folder, task["id"], spec


def test_cli_export_dump_all_and_xyz_frame(tiny_run, tmp_path):
    from granflow.cli import main
    from granflow.store import RunStore

    folder, pid, _ = tiny_run
    pt = RunStore.open(folder / "store.zarr").point(pid)
    assert main(["export", str(folder), "--point", pid, "--format", "dump", "--all",
                 "--out", str(tmp_path)]) == 0
    frames = parse_dump((tmp_path / f"{pid}.lammpstrj").read_text())
    assert len(frames) == pt.n_snapshots == 4
    for k, f in enumerate(frames):
        snap = pt.read_snapshot(k)
        np.testing.assert_allclose(np.c_[f["cols"]["x"], f["cols"]["y"]], snap["x"], rtol=1e-15)
        np.testing.assert_allclose(np.c_[f["cols"]["vx"], f["cols"]["vy"]], snap["v"],
                                   rtol=1e-15, atol=0)
        np.testing.assert_allclose(f["cols"]["c_syy"], snap["stress"][:, 1, 1], rtol=1e-15)
        assert f["time"] == float(snap["t"])
    assert frames[0]["box"][:2] == [tuple(b) for b in pt.read_field("box")]
    assert main(["export", str(folder / "store.zarr"), "--point", pid, "--format", "xyz",
                 "--frame", "-4", "--out", str(tmp_path)]) == 0
    (x0,) = parse_xyz((tmp_path / f"{pid}-frame0.xyz").read_text())
    np.testing.assert_allclose(x0["cols"]["pos"][:, :2], pt.read_snapshot(0)["x"], rtol=1e-15)
    assert x0["cols"]["species"].count("free") == int(np.sum(pt.read_snapshot(0)["kind"] == 0))
    assert not list(tmp_path.glob(".*part"))


def test_cli_export_errors_are_clear_and_write_nothing(tiny_run, tmp_path, capsys):
    from granflow.cli import main

    folder, pid, _ = tiny_run
    out = tmp_path / "out"
    assert main(["export", str(folder), "--point", "s9-1", "--format", "dump",
                 "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "no point 's9-1'" in err and pid in err and "Traceback" not in err
    assert main(["export", str(folder), "--point", pid, "--format", "xyz", "--frame", "4",
                 "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "--frame 4 out of range" in err and "4 snapshots (0..3" in err
    assert main(["export", str(folder), "--point", pid, "--format", "lammps", "--all",
                 "--out", str(out)]) == 2
    assert "--all is for the snapshot formats" in capsys.readouterr().err
    assert not out.exists() or not any(out.iterdir())


def test_export_lammps_of_stored_point_matches_scene(tiny_run, tmp_path):
    """The stored point's last frame and its scene's parameters: the data file holds the
    snapshot, the deck the scene's drive (v_wall, servo) and the averaging phase's length."""
    from granflow.interop import export_point, params_from_engine, params_from_scene
    from granflow.interop.export import run_spec
    from granflow.runner.sweep import point_plan
    from granflow.scenes import build_scene
    from granflow.store import RunStore

    folder, pid, spec = tiny_run
    paths = export_point(folder, pid, "lammps", out=tmp_path)
    assert sorted(p.name for p in paths) == [f"{pid}-frame3.data", f"{pid}-frame3.in"]
    pt = RunStore.open(folder / "store.zarr").point(pid)
    snap = pt.read_snapshot(-1)
    d = parse_data((tmp_path / f"{pid}-frame3.data").read_text())
    np.testing.assert_allclose(d["Atoms"][:, 4:6], snap["x"], rtol=1e-15)
    np.testing.assert_allclose(d["Atoms"][:, 2], 2.0 * snap["radius"], rtol=1e-15)
    deck = (tmp_path / f"{pid}-frame3.in").read_text()
    scene = build_scene(spec, 0)
    value = TINY["sweep.v_tilde"][0]
    pl = point_plan(scene, value, spec)
    assert re.search(rf"^variable\s+nsteps index {pl['n_average']} ", deck, re.M)
    assert re.search(rf"^variable\s+every index {pl['every']} ", deck, re.M)
    v_wall = value * 10.0 * math.sqrt(1.0 / M)          # v_tilde H sqrt(P / m)
    assert deck_var(deck, "top_vx") == pytest.approx(v_wall, rel=1e-14)
    assert deck_var(deck, "top_L") == scene.L and deck_var(deck, "dt") == scene.dt
    # the spec the store holds is the spec of the run
    assert run_spec(folder, RunStore.open(folder / "store.zarr")).to_dict() == spec.to_dict()
    # the scene's steady-state parameters are those its engine runs with after the start-up
    eng = scene.engine(value)
    scene.set_servo_damping(eng, scene.g_p)
    assert params_from_engine(eng) == params_from_scene(scene, value)


# ------------------------------------------------------------------ LAMMPS itself
def test_exported_deck_runs_in_lammps_and_keeps_every_grain(lmp, tiny_run, tmp_path):
    from granflow.interop import export_point
    from granflow.interop.lammps import read_wall_blocks
    from granflow.interop.state import params_from_scene
    from granflow.scenes import build_scene

    folder, pid, spec = tiny_run
    export_point(folder, pid, "lammps", out=tmp_path)
    deck = tmp_path / f"{pid}-frame3.in"
    r = subprocess.run([lmp, "-in", deck.name, "-log", "log.lammps", "-screen", "none",
                        "-var", "nsteps", "300", "-var", "every", "100"], cwd=tmp_path,
                       capture_output=True, text=True, timeout=120)
    log = (tmp_path / "log.lammps").read_text()
    assert r.returncode == 0 and "ERROR" not in log, log[-2000:]
    d = parse_data((tmp_path / f"{pid}-frame3.data").read_text())
    scene = build_scene(spec, 0)
    blocks = read_wall_blocks(tmp_path / f"{pid}-frame3.walls.txt",
                              params_from_scene(scene, TINY["sweep.v_tilde"][0]))
    assert list(blocks["step"]) == [100.0, 200.0, 300.0]
    assert np.all(blocks["natoms"] == d["atoms"])
    assert np.all(blocks["nflow"] == scene.n_free)
    # the grains press on the servo wall (P_wall = 1 over L = 10 in this cell)
    assert np.all(blocks["top_fy"] > 0)
