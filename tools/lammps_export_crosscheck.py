"""granflow vs LAMMPS from an exported state: mu_wall of one planar-shear point in both codes.

    .venv/bin/python tools/lammps_export_crosscheck.py                  # H = L = 20 d, v~ 0.1
    .venv/bin/python tools/lammps_export_crosscheck.py --v-tilde 0.04 --pair hooke
    .venv/bin/python tools/lammps_export_crosscheck.py --run-dir runs/planar_shear-quick \\
        --point s0-0.1                                                  # a stored point

In-process (default): the runner's point (``PointRun`` of a small planar-shear spec: size,
L, v_tilde, dt and the wall travel of the steady and averaging phases from the options) runs
its steady phase; its state is exported with ``granflow.interop`` (data file + deck, the
scene's parameters at that v_tilde); then granflow runs the averaging phase and LAMMPS
(``mpirun -np --ranks lmp``) runs the deck for the same number of steps, in blocks of the
same length.  Both codes' per-block wall tractions go through the scene's own
``wall_observables``, and mu_wall = <tau_wall> / <P_meas> with a block error bar (as the
runner's result; the script checks that it reproduces granflow's stored number).

With --run-dir / --point: the stored point's last snapshot is exported (``granflow export``)
and LAMMPS runs the deck (the point's averaging length); granflow's number is the point's
stored result, over the window *before* that snapshot -- the same steady state, not the same
window.

--pair: ``hooke`` (``gran/hooke/history``, gamma_n of the mean pair; a wall contact is damped
sqrt(2) more than granflow does) and/or ``tsuji`` (``pair granular``, per-pair damping
exactly as granflow).  Prints each code's mu_wall +- error, the grain counts, and the
difference in units of the combined error.
"""

from __future__ import annotations

import argparse
import math
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))


def mu_wall_estimate(tau, P) -> tuple[float, float]:
    """mu_wall = <tau> / <P> and its block error by the delta method (the runner's rule,
    granflow/runner/dem_point.py PointRun.result)."""
    from granflow.measure import block_error

    tau, P = np.asarray(tau, float), np.asarray(P, float)
    mu = float(np.mean(tau) / np.mean(P))
    return mu, float(block_error((tau - mu * P) / np.mean(P)))


def mean_error(x) -> tuple[float, float]:
    """Mean of a block series and its block error (the runner's block_error)."""
    from granflow.measure import block_error

    return float(np.mean(x)), float(block_error(np.asarray(x, float)))


def run_lammps(deck: Path, ranks: int, nsteps: int | None = None, every: int | None = None,
               exe: str = "lmp"):
    """Run ``deck`` in its folder; returns (seconds, command)."""
    lmp = [exe, "-in", deck.name, "-log", deck.with_suffix(".log").name, "-screen", "none"]
    if nsteps is not None:
        lmp += ["-var", "nsteps", str(nsteps), "-var", "every", str(every)]
    cmd = (["mpirun", "-np", str(ranks), "--allow-run-as-root", "--oversubscribe", *lmp]
           if ranks > 1 else lmp)
    t0 = time.perf_counter()
    r = subprocess.run(cmd, cwd=deck.parent, capture_output=True, text=True,
                       env=dict(os.environ, OMP_NUM_THREADS="1"))
    log = deck.with_suffix(".log")
    text = log.read_text() if log.exists() else ""
    if r.returncode != 0 or "ERROR" in text:
        raise RuntimeError(f"LAMMPS failed ({' '.join(cmd)}):\n{r.stderr[-2000:]}\n{text[-2000:]}")
    return time.perf_counter() - t0, " ".join(cmd)


def lammps_mu(scene, params, walls_file: Path, every: int):
    """(mu_wall, error, blocks, free grains at the end, atoms at the end, P_meas, its error)
    from the deck's per-block output."""
    from granflow.interop.lammps import block_sums, read_wall_blocks

    blocks = read_wall_blocks(walls_file, params)
    obs = [scene.wall_observables(s) for s in block_sums(blocks, params, every)]
    P = [o["P_meas"] for o in obs]
    mu, err = mu_wall_estimate([o["tau_wall"] for o in obs], P)
    return (mu, err, len(obs), int(blocks["nflow"][-1]), int(blocks["natoms"][-1])
            ) + mean_error(P)


def in_process(a, work: Path):
    import granflow.api as gf
    from granflow.interop.export import atomic_outputs, write_lammps_inputs
    from granflow.interop.state import params_from_scene, state_from_engine
    from granflow.runner.dem_point import PointRun
    from granflow.runner.sweep import point_plan
    from granflow.scenes import build_scene

    spec = gf.load(ROOT / "experiments" / "planar_shear.toml", overrides={
        "geometry.sizes": [a.size], "geometry.length_over_d": a.length,
        "sweep.v_tilde": [a.v_tilde], "run.dt_over_tau_c": a.dt,
        "run.steady_displacement_over_d": a.steady, "run.average_displacement_over_d": a.average,
        "run.snapshots": a.blocks, "run.threads": 1})
    scene = build_scene(spec, 0, progress=lambda s: print(s, file=sys.stderr))
    plan = point_plan(scene, a.v_tilde, spec)
    pr = PointRun(scene, a.v_tilde, plan)
    t0 = time.perf_counter()
    while pr.done_steps < pr.n_prelude + plan["n_steady"]:
        pr.advance(max_chunks=1)
    params = params_from_scene(scene, a.v_tilde, label=f"planar shear H = {a.size:g} d, "
                               f"L = {a.length:g} d, v_tilde = {a.v_tilde:g}, steady state "
                               f"at step {pr.eng.step}")
    state = state_from_engine(pr.eng, title="granflow planar shear (crosscheck)")
    decks = {}
    with atomic_outputs() as files:
        for pair in a.pair:
            decks[pair] = write_lammps_inputs(files, work, f"shear-{pair}", state, params,
                                              pair=pair, nsteps=plan["n_average"],
                                              every=plan["every"])
    while not pr.finished:
        pr.advance()
    gf_s = time.perf_counter() - t0
    res = pr.result()
    s = pr.series()
    avg = slice(len(s["t"]) - plan["snapshots"], None)
    mu_g, err_g = mu_wall_estimate(s["tau_wall"][avg], s["P_meas"][avg])
    assert mu_g == res["mu_wall"] and err_g == res["mu_wall_err"], "not the runner's estimate"
    head = (f"planar shear H = {a.size:g} d, L = {a.length:g} d ({scene.n_free} free + "
            f"{state.n - scene.n_free} wall grains), v_tilde = {a.v_tilde:g} (v_wall = "
            f"{res['v_wall']:.4g}), dt = {a.dt:g} tau_c; steady {plan['n_steady']} steps, then "
            f"both codes {plan['n_average']} steps = {plan['snapshots']} blocks of "
            f"{plan['every']}; granflow {gf_s:.0f} s")
    gf_row = ("granflow", mu_g, err_g, plan["snapshots"], scene.n_free, state.n,
              *mean_error(s["P_meas"][avg]))
    return scene, params, decks, plan, head, gf_row, None


def from_store(a, work: Path):
    from granflow.interop.export import export_point, open_point, point_scene, run_spec
    from granflow.interop.state import params_from_scene

    folder, store, point = open_point(a.run_dir, a.point)
    spec = run_spec(folder, store)
    scene, value, plan = point_scene(spec, point)
    params = params_from_scene(scene, value)
    decks = {}
    for pair in a.pair:
        sub = work / pair
        paths = export_point(a.run_dir, a.point, "lammps", out=sub, pair=pair)
        deck = next(p for p in paths if p.suffix == ".in")
        decks[pair] = {"deck": deck, "walls": deck.with_name(deck.stem + ".walls.txt")}
    res = point.result or {}
    head = (f"stored point {a.point} of {a.run_dir} ({scene.config}, value {value:g}); "
            f"LAMMPS from its last snapshot for {plan['n_average']} steps = "
            f"{plan['snapshots']} blocks of {plan['every']}")
    gf_row = ("granflow", res.get("mu_wall", math.nan), res.get("mu_wall_err", math.nan),
              plan["snapshots"], res.get("n_grains", scene.n_free), res.get("n_total", 0),
              res.get("P_meas", math.nan), res.get("P_meas_err", math.nan))
    return scene, params, decks, plan, head, gf_row, " (granflow: the stored window)"


def parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--size", type=float, default=20.0, help="H/d (default 20)")
    ap.add_argument("--length", type=float, default=20.0, help="L/d (default 20)")
    ap.add_argument("--v-tilde", type=float, default=0.1)
    ap.add_argument("--dt", type=float, default=0.05, help="time step in tau_c (default 0.05)")
    ap.add_argument("--steady", type=float, default=400.0, help="steady phase: wall travel / d")
    ap.add_argument("--average", type=float, default=400.0,
                    help="averaging window: wall travel / d")
    ap.add_argument("--blocks", type=int, default=100, help="blocks of the averaging window")
    ap.add_argument("--pair", nargs="+", choices=("hooke", "tsuji"), default=["hooke", "tsuji"])
    ap.add_argument("--ranks", type=int, default=2, help="LAMMPS MPI ranks (default 2)")
    ap.add_argument("--run-dir", default=None, help="take a stored point instead (with --point)")
    ap.add_argument("--point", default=None)
    ap.add_argument("--workdir", default="", help="keep the LAMMPS files here (default: temp)")
    ap.add_argument("--lmp", default="lmp", help="LAMMPS executable (default: lmp)")
    return ap


def crosscheck(a, work: Path, log=print):
    """Run the comparison of the options ``a`` (:func:`parser`) in ``work``: (head, rows),
    rows (code, mu_wall, error, blocks, free grains, atoms, P_meas, error), granflow's first."""
    scene, params, decks, plan, head, gf_row, note = (from_store if a.run_dir else in_process)(
        a, work)
    log(f"# {head}\n# files in {work}")
    rows = [gf_row]
    for pair, paths in decks.items():
        sec, cmd = run_lammps(paths["deck"], a.ranks, exe=a.lmp)
        log(f"# LAMMPS {pair}: {sec:.0f} s: (cd {paths['deck'].parent} && {cmd})")
        rows.append((f"LAMMPS {pair}", *lammps_mu(scene, params, paths["walls"],
                                                  plan["every"])))
    return head, rows, note


def main(argv=None) -> int:
    a = parser().parse_args(argv)
    if shutil.which(a.lmp) is None:
        sys.exit("lammps_export_crosscheck: `lmp` (LAMMPS) not on PATH")
    if a.ranks > 1 and shutil.which("mpirun") is None:
        sys.exit("lammps_export_crosscheck: `mpirun` not on PATH (or use --ranks 1)")
    if (a.run_dir is None) != (a.point is None):
        sys.exit("lammps_export_crosscheck: --run-dir and --point go together")
    work = Path(a.workdir or tempfile.mkdtemp(prefix="gf_export_xc_"))
    work.mkdir(parents=True, exist_ok=True)
    head, rows, note = crosscheck(a, work, log=lambda t: print(t, flush=True))
    print(f"\n{'code':>14} {'mu_wall':>9} {'+-':>7} {'blocks':>6} {'free':>6} {'atoms':>6} "
          f"{'diff/sigma':>10} {'P_meas':>8} {'+-':>7} {'diff/sigma':>10}")
    g = rows[0]
    for r in rows:
        d = ("" if r is g else
             f"{(r[1] - g[1]) / math.hypot(r[2], g[2]):10.2f}")
        dp = ("" if r is g else
              f"{(r[6] - g[6]) / math.hypot(r[7], g[7]):10.2f}")
        print(f"{r[0]:>14} {r[1]:9.4f} {r[2]:7.4f} {r[3]:6d} {r[4]:6d} {r[5]:6d} {d:>10} "
              f"{r[6]:8.4f} {r[7]:7.4f} {dp:>10}")
    if note:
        print(note)
    return 0


if __name__ == "__main__":
    sys.exit(main())
