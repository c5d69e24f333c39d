"""Coordination number of a sheared packing: granflow against LAMMPS from the same state.

    .venv/bin/python tools/lammps_coordination_check.py [--v-tilde 0.04] [--pair tsuji]

granflow's quick planar-shear point (H = L = 20 d, dt = 0.05 tau_c) runs its steady phase; the
state is exported (granflow.interop) and both codes run the averaging phase from it: granflow
in process, LAMMPS (``lmp``, one rank) with a dump every sampling interval.  Every frame of
both is analysed by the same numpy function -- contacts = pairs closer than the sum of their
radii, periodic along x, wall grains included as partners -- so the comparison is of the
dynamics, not of two counting rules.  Prints the mean contacts per free grain Z, the rattler
fraction (free grains with < 2 contacts) and mu_wall of both, with block error bars.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))


def contact_counts(x, r, L: float) -> np.ndarray:
    """Contacts of every grain (pairs with |x_i - x_j| < r_i + r_j, periodic in x)."""
    d = x[None, :, :] - x[:, None, :]
    d[..., 0] -= L * np.round(d[..., 0] / L)
    touch = np.hypot(d[..., 0], d[..., 1]) < r[None, :] + r[:, None]
    np.fill_diagonal(touch, False)
    return touch.sum(axis=1)


def frame_stats(x, r, free, L):
    c = contact_counts(x, r, L)[free]
    return float(c.mean()), float(np.mean(c < 2))


def read_dump(path):
    """Frames of a LAMMPS text dump: list of (ids, type, radius, x (n, 2))."""
    lines = Path(path).read_text().splitlines()
    frames, i = [], 0
    while i < len(lines):
        if lines[i].startswith("ITEM: NUMBER OF ATOMS"):
            n = int(lines[i + 1])
            while not lines[i].startswith("ITEM: ATOMS"):
                i += 1
            cols = lines[i].split()[2:]
            a = np.array([[float(v) for v in ln.split()] for ln in lines[i + 1:i + 1 + n]])
            a = a[np.argsort(a[:, cols.index("id")])]
            frames.append((a[:, cols.index("type")].astype(int), a[:, cols.index("radius")],
                           a[:, [cols.index("x"), cols.index("y")]]))
            i += n
        i += 1
    return frames


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--v-tilde", type=float, default=0.04)
    ap.add_argument("--pair", default="tsuji", choices=("hooke", "tsuji"))
    a = ap.parse_args(argv)

    import granflow.api as gf
    from granflow.interop.export import atomic_outputs, write_lammps_inputs
    from granflow.interop.lammps import block_sums, read_wall_blocks
    from granflow.interop.state import params_from_scene, state_from_engine
    from granflow.measure import block_error
    from granflow.runner.dem_point import PointRun
    from granflow.runner.sweep import point_plan
    from granflow.scenes import build_scene

    spec = gf.load(ROOT / "experiments" / "planar_shear.toml", profile="quick",
                   overrides={"sweep.v_tilde": [a.v_tilde], "run.threads": 1})
    scene = build_scene(spec, 0)
    plan = point_plan(scene, a.v_tilde, spec)
    pr = PointRun(scene, a.v_tilde, plan)
    while pr.done_steps < plan["n_steady"]:
        pr.advance(max_chunks=1)
    params = params_from_scene(scene, a.v_tilde, label="coordination check")
    state = state_from_engine(pr.eng, title="granflow planar shear (coordination check)")
    L = scene.L
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        with atomic_outputs() as files:
            paths = write_lammps_inputs(files, work, "shear", state, params, pair=a.pair,
                                        nsteps=plan["n_average"], every=plan["every"])
        t0 = time.perf_counter()
        cmd = ["lmp", "-in", paths["deck"].name, "-log", "shear.log", "-screen", "none",
               "-var", "dump_every", str(plan["every"])]
        r = subprocess.run(cmd, cwd=work, capture_output=True, text=True)
        if r.returncode != 0:
            print(r.stderr[-2000:], file=sys.stderr)
            return 1
        t_lmp = time.perf_counter() - t0
        frames = read_dump(work / "shear.lammpstrj")[1:]       # (the first is the start)
        blocks = read_wall_blocks(paths["walls"], params)
        obs = [scene.wall_observables(s) for s in block_sums(blocks, params, plan["every"])]
    kind = scene.packing.kind
    free = kind == 0
    gz, gr = [], []
    t0 = time.perf_counter()
    while not pr.finished:
        pr.advance(max_chunks=1)
        z, rat = frame_stats(pr.eng.s.x.to_numpy(), pr.eng.s.rad.to_numpy(), free, L)
        gz.append(z)
        gr.append(rat)
    t_gf = time.perf_counter() - t0
    lz, lr = [], []
    for typ, rad, x in frames:
        z, rat = frame_stats(x, rad, typ == 1, L)
        lz.append(z)
        lr.append(rat)
    res = pr.result()
    tau = np.array([o["tau_wall"] for o in obs])
    P = np.array([o["P_meas"] for o in obs])
    mu_l = float(tau.mean() / P.mean())
    print(f"planar shear H = L = {L:g} d, v_tilde = {a.v_tilde:g}, pair {a.pair}; "
          f"{len(gz)} granflow frames ({t_gf:.0f} s), {len(lz)} LAMMPS frames ({t_lmp:.0f} s)")
    for name, z, rat, mu, err in (
            ("granflow", gz, gr, res["mu_wall"], res["mu_wall_err"]),
            ("LAMMPS", lz, lr, mu_l, float(block_error((tau - mu_l * P) / P.mean())))):
        z, rat = np.array(z), np.array(rat)
        print(f"{name:9s} Z = {z.mean():.3f} +- {block_error(z):.3f} (frames {z.min():.2f} .. "
              f"{z.max():.2f}), rattlers (< 2 contacts) {rat.mean():.3f}, "
              f"mu_wall = {mu:.4f} +- {err:.4f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
