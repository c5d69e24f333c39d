"""granflow vs LAMMPS on the vertical chute (section 4.3), same initial state, same protocol.

    .venv/bin/python tools/lammps_crosscheck.py                 # W = 10, mu 0.30 0.35 0.45
    .venv/bin/python tools/lammps_crosscheck.py --mu 0.35 --time 500 --fixed-walls
    .venv/bin/python tools/lammps_crosscheck.py --pair tsuji    # per-pair damping as granflow
    .venv/bin/python tools/lammps_crosscheck.py --perturb 2     # an independent replica
    .venv/bin/python tools/lammps_crosscheck.py --walls frozen  # gap frozen after the start
    .venv/bin/python tools/lammps_crosscheck.py --servo-trace 400   # does the servo chatter?
    .venv/bin/python tools/lammps_crosscheck.py --collision     # binary restitution only

The scene is the runner's (``channel_scene("chute", W, length=L, dt_over_tauc=...,
g_p_factor=...)`` and ``scene.engine(0.7)``: the packing, the parabolic flowing start, gravity
(-G, 0) with G = 2 L P mu_wall / M).  Its initial state is exported to a LAMMPS data file
(tools/lammps/write_data.py ``write_state``) and run with tools/lammps/in.chute.  Protocol in
both codes: mu_wall = 0.7 for --start-time, then G lowered to the target mu_wall, then --time
more, printing every --every time units the mean kinetic energy per free grain (translational +
rotational; granflow ``Engine.kinetic_energy().mean()``) at that instant and the top-wall
pressure F_y / L averaged over the block.  The summary gives, per code and mu_wall, the median
KE over the blocks of the second half of --time.

LAMMPS pair styles (--pair):
  hooke  ``gran/hooke/history`` with one gamma_n per unit m_eff (tools/lammps/in.shear's
         convention: restitution e for the mean pair m_eff = m/2 only; a wall contact,
         m_eff = m_free, is damped sqrt(2 m_free / m) times more than in granflow: e < 0.01
         for d = 1 against a wall grain; see --collision).
  tsuji  ``pair granular`` hooke with ``damping tsuji``: damping alpha sqrt(m_eff k_n) per
         pair, alpha = granflow's damping_ratio(e) (the Tsuji polynomial is inverted for it),
         i.e. granflow's convention exactly (every pair, wall contacts included, has e).
--walls fixed (= --fixed-walls): both walls fixed in both codes from the start (no servo; at the
packing's gap the grains jam at once, even at mu_wall = 0.7); --walls frozen: the servo runs
during the flowing start, then the top wall stops where it is in both codes.
"""

from __future__ import annotations

import argparse
import math
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
DECK = ROOT / "tools" / "lammps" / "in.chute"
sys.path.insert(0, str(ROOT / "tools" / "lammps"))

from granflow.interop.lammps import pair_coefficients  # noqa: E402  (the deck's gamma_n)

START_MU = 0.7


def build_scene(a):
    from granflow.dem import Material
    from granflow.scenes import configuration

    mat = Material(e=a.e, mu_surf=a.mu_surf)
    return configuration("chute").make(a.width, length=a.length, dt_over_tauc=a.dt_over_tauc,
                         g_p_factor=a.gp_factor, material=mat,
                         progress=lambda s: print(s, file=sys.stderr))


def initial_engine(scene, fixed_walls: bool, perturb: int = 0):
    """The runner's chute start (scene.engine(0.7)); with fixed_walls the same state in an
    engine whose top wall is fixed (no servo).  perturb > 0: a replica, the free grains'
    velocities changed by 1e-6 sqrt(P/rho_s) Gaussian noise (seed perturb); the flow is
    chaotic, so this gives statistically independent runs of the same protocol."""
    eng = scene.engine(START_MU)
    st = eng.state()
    if perturb:
        v = np.array(st["v"], dtype=float)
        nf = scene.n_free
        v[:nf] += 1e-6 * np.random.default_rng(perturb).standard_normal((nf, 2))
        st["v"] = v
        pk = scene.packing
        eng.set_state(pk.x, pk.radius, pk.kind, v=v, omega=st["om"])
        eng.set_gravity(scene.drive(START_MU).gravity_vector)
    if not fixed_walls:
        return eng
    from granflow.dem import Effects, Engine, Wall, WallMode

    pk = scene.packing
    eff0 = scene.effects()
    eff = Effects(friction=eff0.friction, gravity=eff0.gravity, periodic=eff0.periodic,
                  walls=(Wall("bottom", mode=WallMode.FIXED), Wall("top", mode=WallMode.FIXED)))
    margin = max(4.0, 0.25 * pk.H)
    e2 = Engine.acquire(eff, scene.material, pk.n_total, dt=scene.dt, bounds=pk.bounds(margin),
                        max_radius=max(0.5, float(pk.radius.max())))
    e2.set_state(pk.x, pk.radius, pk.kind, v=st["v"], omega=st["om"])
    e2.set_gravity(scene.drive(START_MU).gravity_vector)
    return e2


def granflow_warmup(scene, n_warm, n_every, fixed_walls, perturb=0):
    """Run the flowing start once; return the engine, its checkpoint and the start's rows.

    Every target restarts from this checkpoint (a fresh ``scene.engine(0.7)`` per target is
    not bitwise the same start: a pooled engine's set_state evaluates the forces with the
    previous run's gravity and set_gravity then adds the difference, which rounds
    differently, and the flow is chaotic)."""
    eng = initial_engine(scene, fixed_walls, perturb)
    L = scene.L
    rows = []
    eng.wall_sums(reset=True)
    for _ in range(n_warm // n_every):
        eng.run(n_every)
        s = eng.wall_sums(reset=True)
        P = float(np.asarray(s["force"])[1, 1]) / s["steps"] / L
        rows.append((eng.step * eng.dt_value, float(eng.kinetic_energy().mean()), P, False))
    return eng, eng.state(), rows


def run_granflow(scene, eng, st_warm, warm_rows, mu, n_every, n_blocks, frozen=False,
                 trace=0):
    L = scene.L
    # gravity field back to the start's (restore() does not set it; set_gravity adjusts the
    # stored forces, which restore() then overwrites with the checkpoint's, G0 included)
    eng.set_gravity(scene.drive(START_MU).gravity_vector)
    eng.restore(st_warm)
    if eng.effects.any_servo:
        scene.set_value(eng, mu)
        if frozen:   # the gap stays where the start left it: the servo's speed ~ 1e-300
            import warnings

            with warnings.catch_warnings():   # (granflow may warn of an over-damped servo)
                warnings.simplefilter("ignore")
                eng.set_servo(1, scene.p_wall, scene.L, 1e300)
        else:
            eng.set_servo(1, scene.p_wall, scene.L, scene.g_p)
    else:   # fixed walls: set_value would set the (absent) top-wall velocity
        eng.set_gravity(scene.drive(mu).gravity_vector)
    eng.wall_sums(reset=True)
    rows = list(warm_rows)
    t0 = time.perf_counter()
    for _ in range(n_blocks):
        eng.run(n_every)
        s = eng.wall_sums(reset=True)
        P = float(np.asarray(s["force"])[1, 1]) / s["steps"] / L
        rows.append((eng.step * eng.dt_value, float(eng.kinetic_energy().mean()), P, True))
    wall = time.perf_counter() - t0
    servo = []
    for _ in range(trace):   # the top wall's servo speed and F_y / L at every step
        eng.run(1)
        servo.append((float(eng.s.w_sv.to_numpy()[1]), float(eng.wall_forces()[0][1, 1]) / L))
    return rows, wall, np.array(servo).reshape(-1, 2)


def run_lammps(scene, mu, n_warm, n_every, n_blocks, a, workdir, data):
    mat = scene.material
    G0 = -scene.drive(START_MU).gravity_vector[0]
    G1 = -scene.drive(mu).gravity_vector[0]
    co = pair_coefficients(mat.kn, mat.kt, mat.e, mat.mu_surf)
    var = {"data": str(data), "kn": mat.kn, "kt": mat.kt, "mu": mat.mu_surf,
           "pairflag": 0 if a.pair == "hooke" else 1,
           "gamman": co["gamma_n"], "tsuji_e": co["tsuji_e"],
           "dt": scene.dt, "skin": 0.2, "P": scene.p_wall, "L": scene.L, "gp": scene.g_p,
           "servo": {"servo": 1, "fixed": 0, "frozen": 2}[a.walls], "G0": G0, "G1": G1,
           "warmup": n_warm,
           "every": n_every, "nblocks": n_blocks, "trace": a.servo_trace}
    out = Path(workdir) / f"chute_mu{mu:.3f}.txt"
    var["out"] = str(out)
    cmd = ["lmp", "-in", str(DECK), "-log", str(Path(workdir) / f"log.mu{mu:.3f}"),
           "-screen", "none"]
    for k, v in var.items():
        cmd += ["-var", k, f"{v:.17g}" if isinstance(v, float) else str(v)]
    t0 = time.perf_counter()
    r = subprocess.run(cmd, capture_output=True, text=True,
                       env=dict(os.environ, OMP_NUM_THREADS="1"))
    wall = time.perf_counter() - t0
    log = (Path(workdir) / f"log.mu{mu:.3f}")
    text = log.read_text() if log.exists() else ""
    if r.returncode != 0 or "ERROR" in text:
        raise RuntimeError(f"LAMMPS failed:\n{' '.join(cmd)}\n{r.stderr[-2000:]}\n{text[-3000:]}")
    rows = []
    for f, stage in ((Path(str(out) + ".warm"), False), (out, True)):
        # (fix print also prints at each run's set-up step: skip that first line)
        lines = [ln for ln in f.read_text().splitlines() if ln.strip() and ln[0] != "#"]
        for line in lines[1:]:
            p = line.split()
            if len(p) >= 5 and p[-1].startswith("stage"):
                rows.append((float(p[0]), float(p[1]), float(p[2]), stage))
    servo = np.zeros((0, 2))
    if a.servo_trace:
        servo = np.loadtxt(str(out) + ".servo", comments="#", ndmin=2)[1:, 1:3]
    return rows, wall, " ".join(cmd), servo


def second_half_median(rows, n_blocks):
    ke = [r[1] for r in rows if r[3]]
    return statistics.median(ke[len(ke) - max(1, n_blocks // 2):]) if ke else math.nan


# ---------------------------------------------------------------------- binary collision
#: box of the two-grain collisions (no periodic axis; the grains stay near the origin)
COLLISION_BOUNDS = ((-5.0, 5.0), (-5.0, 5.0))


def collision_setup(target: str, r1: float, v0, gap: float = 0.01):
    """Grain 1 (free, radius r1, velocity v0) at ``gap`` to the left of grain 2 (d = 1 at the
    origin; ``target`` "wall": a fixed wall grain, "free": a free grain at rest).  Returns
    (x, radius, kind, v)."""
    x = np.array([[-(r1 + 0.5) - gap, 0.0], [0.0, 0.0]])
    rad = np.array([r1, 0.5])
    kind = np.array([0, 1 if target == "wall" else 0])
    v = np.array([np.asarray(v0, float), [0.0, 0.0]])
    return x, rad, kind, v


def granflow_collision(mat, dt, nsteps, x, rad, kind, v):
    """The collision of :func:`collision_setup` in granflow for ``nsteps`` steps of ``dt``:
    (final [[vx, vy, omega] of grain 1], [same of grain 2]], steps in contact), a step in
    contact when the centres are closer than r1 + r2 after it (as :func:`lammps_collision`)."""
    from granflow.dem import Effects, Engine, Wall, WallMode

    walls = (Wall("w", mode=WallMode.FIXED),) if kind[1] else ()
    eff = Effects(friction=True, gravity=False, periodic=(False, False), walls=walls)
    eng = Engine.acquire(eff, mat, 2, dt=dt, bounds=COLLISION_BOUNDS,
                         max_radius=float(rad.max()) + 0.1)
    eng.set_state(x, rad, kind, v=v, omega=np.zeros(2))
    # free flight up to just before the contact in one launch, then step by step
    v1 = float(np.hypot(*v[0]))
    gap = float(np.hypot(*(x[1] - x[0])) - rad.sum())
    n_free = max(0, min(nsteps, int(gap / (v1 * dt)) - 2))
    eng.run(n_free)
    in_contact, seen = 0, False
    for _ in range(nsteps - n_free):
        eng.run(1)
        p = eng.s.x.to_numpy()
        touch = float(np.hypot(*(p[1] - p[0]))) < rad.sum()
        in_contact += touch
        if seen and not touch:
            break                               # separated: no force any more
        seen = seen or touch
    st = eng.state()
    return np.column_stack([st["v"], st["om"]]), in_contact


def lammps_collision(work, data, dt, nsteps, mat, pair, lmp="lmp"):
    """The collision in the data file ``data`` in LAMMPS (pair ``hooke`` or ``tsuji``, module
    docstring) for ``nsteps`` steps of ``dt``: as :func:`granflow_collision`."""
    co = pair_coefficients(mat.kn, mat.kt, mat.e, mat.mu_surf)
    if pair == "hooke":
        pline = (f"pair_style gran/hooke/history {mat.kn} {mat.kt} "
                 f"{co['gamma_n']:.17g} 0.0 {mat.mu_surf} 1\npair_coeff * *")
    else:
        pline = ("pair_style granular\npair_coeff * * hooke "
                 f"{mat.kn} {co['tsuji_e']:.17g} tangential linear_history {mat.kt} "
                 f"0.0 {mat.mu_surf} damping tsuji")
    work = Path(work)
    deck = work / "in.coll"
    deck.write_text(f"""dimension 2
units lj
atom_style sphere
atom_modify map array
boundary f f p
newton off
comm_modify vel yes
read_data {data}
group flow type 1
set type 1 density/disc 1.0
set type 2 density/disc 1.0e12
neighbor 0.2 bin
{pline}
timestep {dt:.17g}
fix integ flow nve/sphere disc
fix plane all enforce2d
compute pom all property/atom omegaz radius
variable vx1 equal vx[1]
variable vy1 equal vy[1]
variable om1 equal c_pom[1][1]
variable vx2 equal vx[2]
variable vy2 equal vy[2]
variable om2 equal c_pom[2][1]
# steps in contact: centres closer than r1 + r2 after the step, summed over the run
variable touch equal sqrt((x[2]-x[1])^2+(y[2]-y[1])^2)<(c_pom[1][2]+c_pom[2][2])
fix ntouch all ave/time 1 {nsteps} {nsteps} v_touch ave one
variable nc equal round(f_ntouch*{nsteps})
thermo_style custom step v_vx1 v_vy1 v_om1 v_vx2 v_vy2 v_om2
thermo {nsteps}
run {nsteps}
print "RESULT $(v_vx1:%.17g) $(v_vy1:%.17g) $(v_om1:%.17g) $(v_vx2:%.17g) $(v_vy2:%.17g) $(v_om2:%.17g) ${{nc}}"
""")
    r = subprocess.run([lmp, "-in", deck.name, "-log", "log.c", "-screen", "none"],
                       capture_output=True, text=True, cwd=work)
    log = work / "log.c"
    txt = log.read_text() if log.exists() else ""
    res = [ln for ln in txt.splitlines() if ln.startswith("RESULT")]
    if r.returncode != 0 or "ERROR" in txt or not res:
        raise RuntimeError(f"LAMMPS collision failed ({work}):\n{r.stderr[-2000:]}\n"
                           f"{txt[-2000:]}")
    q = [float(t) for t in res[-1].split()[1:]]
    return np.array(q[:6]).reshape(2, 3), int(q[6])


def collision(a):
    """A free grain hitting a fixed wall grain (d = 1) or a free grain of d = 1, head-on and at
    30 degrees, in granflow and in LAMMPS (both pair styles): normal restitution of the
    relative velocity, final tangential velocity and spin of the first grain."""
    from granflow.dem import Material
    from write_data import write_state

    mat = Material(e=a.e, mu_surf=a.mu_surf)
    dt = a.dt_over_tauc * mat.tau_c()
    work = Path(tempfile.mkdtemp(prefix="gf_coll_"))
    print(f"binary collision, grain 1 (radius r, |v0| = 1) on grain 2 (d = 1), dt = "
          f"{a.dt_over_tauc} tau_c, e = {a.e}, mu_surf = {a.mu_surf}; e_n of the relative "
          f"normal velocity, vy1 and om1 of grain 1 after the contact")
    print(f"{'target':>6} {'r':>4} {'ang':>3} | {'e_n gf':>8} {'hooke':>8} {'tsuji':>8} |"
          f" {'vy1 gf':>8} {'hooke':>8} {'tsuji':>8} | {'om1 gf':>8} {'hooke':>8} {'tsuji':>8}")
    for target in ("wall", "free"):
        for rfree in (0.5, 0.4, 0.6):
            for ang in (0.0, 30.0):
                th = math.radians(ang)
                v0 = np.array([math.cos(th), -math.sin(th)])
                x, rad, kind, v = collision_setup(target, rfree, v0)
                nsteps = int(round(0.2 / dt))
                g, _ = granflow_collision(mat, dt, nsteps, x, rad, kind, v)
                data = work / "c.data"
                write_state(data, x, rad, kind, v, np.zeros(2), COLLISION_BOUNDS, "collision")
                res = {"gf": g}
                for pair in ("hooke", "tsuji"):
                    res[pair], _ = lammps_collision(work, data, dt, nsteps, mat, pair)
                en = {k: -(r[0, 0] - r[1, 0]) / v0[0] for k, r in res.items()}
                print(f"{target:>6} {rfree:4.2f} {ang:3.0f} | {en['gf']:8.5f} {en['hooke']:8.5f} "
                      f"{en['tsuji']:8.5f} | {res['gf'][0, 1]:8.5f} {res['hooke'][0, 1]:8.5f} "
                      f"{res['tsuji'][0, 1]:8.5f} | {res['gf'][0, 2]:8.4f} "
                      f"{res['hooke'][0, 2]:8.4f} {res['tsuji'][0, 2]:8.4f}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--width", type=float, default=10.0, help="W/d")
    ap.add_argument("--length", type=float, default=60.0, help="L/d")
    ap.add_argument("--mu", type=float, nargs="+", default=[0.30, 0.35, 0.45],
                    help="target mu_wall values")
    ap.add_argument("--time", type=float, default=1000.0, help="run time after the start")
    ap.add_argument("--start-time", type=float, default=200.0, help="time at mu_wall = 0.7")
    ap.add_argument("--every", type=float, default=100.0, help="output interval")
    ap.add_argument("--dt-over-tauc", type=float, default=0.1)
    ap.add_argument("--gp-factor", type=float, default=10.0, help="g_p / sqrt(m k_n)")
    ap.add_argument("--e", type=float, default=0.1, help="restitution (both codes)")
    ap.add_argument("--mu-surf", type=float, default=0.4, help="mu_surf (both codes)")
    ap.add_argument("--pair", choices=("hooke", "tsuji"), default="hooke",
                    help="LAMMPS pair style (see the module docstring)")
    ap.add_argument("--walls", choices=("servo", "fixed", "frozen"), default="servo",
                    help="top wall: servo (the runner's); fixed: both walls fixed from the "
                         "start (no servo at all); frozen: servo during the flowing start, "
                         "then the gap is frozen")
    ap.add_argument("--fixed-walls", action="store_true", help="= --walls fixed")
    ap.add_argument("--perturb", type=int, default=0,
                    help="replica seed: perturb the initial velocities by 1e-6 (0: none)")
    ap.add_argument("--servo-trace", type=int, default=0, metavar="N",
                    help="after the run, N more steps recording the servo speed every step")
    ap.add_argument("--codes", default="granflow,lammps")
    ap.add_argument("--workdir", default="", help="keep LAMMPS files here (default: temp)")
    ap.add_argument("--collision", action="store_true", help="binary-collision check only")
    a = ap.parse_args(argv)
    if a.fixed_walls:
        a.walls = "fixed"
    a.fixed_walls = a.walls == "fixed"
    if a.collision:
        collision(a)
        return 0
    codes = a.codes.split(",")
    if "lammps" in codes and shutil.which("lmp") is None:
        sys.exit("lammps_crosscheck: `lmp` not on PATH")
    from write_data import write_state

    scene = build_scene(a)
    dt = scene.dt
    n_every = int(round(a.every / dt))
    n_warm = n_every * int(round(a.start_time / a.every))
    n_blocks = int(round(a.time / a.every))
    work = Path(a.workdir or tempfile.mkdtemp(prefix="gf_chute_"))
    work.mkdir(parents=True, exist_ok=True)
    eng0 = initial_engine(scene, a.fixed_walls, a.perturb)
    st0 = eng0.state()
    pk = scene.packing
    data = work / "chute.data"
    write_state(data, st0["x"], pk.radius, pk.kind, st0["v"], st0["om"],
                pk.bounds(max(4.0, 0.25 * pk.H)),
                f"granflow chute W={a.width} L={a.length} N_free={scene.n_free}")
    print(f"# chute W/d = {a.width}, L/d = {scene.L}, {scene.n_free} free + "
          f"{pk.n_total - scene.n_free} wall grains, phi = {scene.phi:.4f}, dt = "
          f"{a.dt_over_tauc} tau_c = {dt:.6g}, g_p = {a.gp_factor} sqrt(m k_n), e = {a.e}, "
          f"mu_surf = {a.mu_surf}, walls {a.walls}, LAMMPS pair "
          f"{a.pair}, replica {a.perturb}; start {n_warm * dt:.0f} at mu 0.7, then "
          f"{n_blocks * n_every * dt:.0f}; files in {work}", flush=True)
    summary = []
    gf_warm = None
    traces = []
    for mu in a.mu:
        gf = lm = None
        if "granflow" in codes:
            if gf_warm is None:
                gf_warm = granflow_warmup(scene, n_warm, n_every, a.fixed_walls, a.perturb)
            gf, wg, sv = run_granflow(scene, *gf_warm, mu, n_every, n_blocks,
                                      a.walls == "frozen", a.servo_trace)
            traces.append(("granflow", mu, sv))
            print(f"# mu {mu}: granflow {wg:.0f} s", flush=True)
        if "lammps" in codes:
            lm, wl, cmd, sv = run_lammps(scene, mu, n_warm, n_every, n_blocks, a, work, data)
            traces.append(("LAMMPS", mu, sv))
            print(f"# mu {mu}: LAMMPS {wl:.0f} s: {cmd}", flush=True)
        ref = gf or lm
        print(f"mu_wall {mu:g}\n{'time':>8} {'KE granflow':>12} {'KE LAMMPS':>12} "
              f"{'P_top gf':>9} {'P_top lmp':>9}")
        for k, r in enumerate(ref):
            g = gf[k] if gf else (r[0], math.nan, math.nan, r[3])
            lv = lm[k] if lm and k < len(lm) else (r[0], math.nan, math.nan, r[3])
            tag = "" if r[3] else "  (mu 0.7)"
            print(f"{r[0]:8.0f} {g[1]:12.4e} {lv[1]:12.4e} {g[2]:9.4f} {lv[2]:9.4f}{tag}")
        summary.append((mu, second_half_median(gf, n_blocks) if gf else math.nan,
                        second_half_median(lm, n_blocks) if lm else math.nan))
        sys.stdout.flush()
    print("\nmedian KE per free grain over the last half of the run (P d^2)")
    print(f"{'mu_wall':>7} {'granflow':>12} {'LAMMPS':>12}")
    for mu, g, lv in summary:
        print(f"{mu:7g} {g:12.4e} {lv:12.4e}")
    if a.servo_trace:
        print(f"\ntop-wall servo speed over {a.servo_trace} steps after the run (d per time "
              f"unit): mean, rms, fraction of steps where it flips sign; F_y/L mean, rms")
        for code, mu, sv in traces:
            if len(sv) > 1:
                v, p = sv[:, 0], sv[:, 1]
                flips = float(np.mean(np.sign(v[1:]) != np.sign(v[:-1])))
                print(f"{code:>8} mu {mu:.2f}: v {v.mean():10.3e} {v.std():10.3e} flips "
                      f"{flips:4.2f}   P {p.mean():7.3f} {p.std():7.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
