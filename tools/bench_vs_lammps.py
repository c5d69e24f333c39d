"""granflow vs LAMMPS on the same sheared packing, side by side on this machine.

    .venv/bin/python tools/bench_vs_lammps.py                      # N = 4000 and 16000
    .venv/bin/python tools/bench_vs_lammps.py --grains 4000 --rounds 3 --json out.json
    .venv/bin/python tools/bench_vs_lammps.py --scaling 1000 4000 16000 64000   # granflow only

Installs nothing: it needs ``lmp`` (and ``mpirun`` for more than one rank) on PATH; on Debian
or Ubuntu ``apt-get update && apt-get install -y lammps`` provides both.

For each N the scene is written once (``tools/lammps/write_data.py``: the packing, velocities,
parameters of ``granflow bench``), then each configuration -- granflow (``granflow bench
--json`` in a fresh process, per thread count) and LAMMPS (``tools/lammps/in.shear``, per rank
count) -- runs ``--rounds`` times, interleaved, so that load from other processes hits all of
them alike.  Each run does a warm-up then ``--repeats`` timed segments of ``--steps`` steps;
the figure reported is the median over all timed segments of all rounds (LAMMPS: its "Loop
time"; granflow: the wall time of ``Engine.run``; both exclude set-up and, for granflow,
kernel compilation).  Rates count free grains only, for both codes.  The load average is
recorded before every run, and the CPU that other processes used during it ("others", in
cores, from /proc/stat less this script's children): on a 2-core machine a figure taken while
others used a core or more means little, LAMMPS with 2 ranks least of all.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DECK = ROOT / "tools" / "lammps" / "in.shear"
sys.path.insert(0, str(ROOT / "tools" / "lammps"))

LOOP_RE = re.compile(r"Loop time of ([0-9.eE+-]+) on (\d+) procs for (\d+) steps with (\d+) atoms")
BUILDS_RE = re.compile(r"Neighbor list builds = (\d+)")
NEIGHS_RE = re.compile(r"Ave neighs/atom = ([0-9.eE+-]+)")


def _busy_seconds() -> float:
    """CPU seconds spent busy by the whole machine so far (all cores, from /proc/stat)."""
    try:
        with open("/proc/stat") as fh:
            f = [int(x) for x in fh.readline().split()[1:]]
        return (sum(f) - f[3] - f[4]) / os.sysconf("SC_CLK_TCK")
    except (OSError, ValueError, IndexError):
        return float("nan")


def _children_seconds() -> float:
    import resource

    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def timed_subprocess(cmd, **kw):
    """Run cmd; return (result, wall seconds, cores used by *other* processes meanwhile)."""
    b0, c0, t0 = _busy_seconds(), _children_seconds(), time.perf_counter()
    r = subprocess.run(cmd, capture_output=True, text=True, **kw)
    wall = time.perf_counter() - t0
    other = (_busy_seconds() - b0 - (_children_seconds() - c0)) / wall
    return r, wall, max(0.0, other)


def loadavg() -> float:
    try:
        return os.getloadavg()[0]
    except OSError:
        return float("nan")


def run_granflow(n, steps, warmup, repeats, threads, inertial, dt, tile=1, precision="f64"):
    cmd = [sys.executable, "-m", "granflow.cli", "bench", "--grains", str(n), "--steps",
           str(steps), "--warmup", str(warmup), "--repeats", str(repeats), "--threads",
           str(threads), "--inertial", str(inertial), "--dt", str(dt), "--precision",
           precision, "--tile", str(tile), "--json"]
    la = loadavg()
    r, _, other = timed_subprocess(cmd, cwd=ROOT)
    if r.returncode != 0:
        raise RuntimeError(f"granflow bench failed:\n{r.stderr[-3000:]}")
    res = json.loads(r.stdout.strip().splitlines()[-1])
    return {"code": "granflow", "config": f"{threads} thread" + ("s" if threads > 1 else ""),
            "grains": res["grains"], "seconds": res["seconds_all"],
            "rebuilds": res["rebuilds_all"], "contacts_per_grain": res["contacts_per_grain"],
            "wall_pressure": res["wall_pressure"], "loadavg": la, "other_cores": other,
            "command": "granflow " + " ".join(cmd[3:]), "raw": res}


def run_lammps(n, data_vars, steps, warmup, repeats, ranks, workdir):
    log = Path(workdir) / f"log.N{n}.np{ranks}.{time.time_ns()}"
    lmp = ["lmp", "-in", str(DECK), "-log", str(log), "-screen", "none", *data_vars,
           "-var", "warmup", str(warmup), "-var", "steps", str(steps), "-var", "repeats",
           str(repeats)]
    if ranks > 1:
        cmd = ["mpirun", "-np", str(ranks), "--allow-run-as-root", "--oversubscribe", *lmp]
    else:
        cmd = lmp
    la = loadavg()
    env = dict(os.environ, OMP_NUM_THREADS="1")
    r, _, other = timed_subprocess(cmd, env=env, cwd=workdir)
    text = log.read_text() if log.exists() else ""
    if r.returncode != 0 or "ERROR" in text:
        raise RuntimeError(f"LAMMPS failed ({' '.join(cmd)}):\n{r.stderr[-2000:]}\n"
                           f"{text[-2000:]}")
    loops = [(float(t), int(p), int(s), int(a)) for t, p, s, a in LOOP_RE.findall(text)]
    builds = [int(b) for b in BUILDS_RE.findall(text)]
    neighs = [float(x) for x in NEIGHS_RE.findall(text)]
    timed = loops[1:] if warmup else loops  # the first "run" is the warm-up
    pt = [float(line.split()[3]) for line in text.splitlines()
          if re.match(r"^\s+\d+\s+\d+\s+\S+\s+\S+\s*$", line)]
    return {"code": "LAMMPS", "config": f"{ranks} rank" + ("s" if ranks > 1 else ""),
            "grains": n, "seconds": [t for t, *_ in timed],
            "rebuilds": builds[1:] if warmup else builds,
            "neighbours_per_atom": neighs[-1] if neighs else None,
            "wall_pressure": pt[-1] if pt else None, "loadavg": la, "other_cores": other,
            "command": " ".join(cmd), "atoms": loops[0][3] if loops else None}


QUIET = 0.15  # a run is "quiet" when other processes used less than this many cores


def summarise(runs, n, steps):
    secs = [s for r in runs for s in r["seconds"]]
    med = statistics.median(secs)
    rates = sorted(n * steps / s for s in secs)
    quiet = [s for r in runs if r["other_cores"] < QUIET for s in r["seconds"]]
    return {"grain_steps_per_s": n * steps / med, "min": rates[0], "max": rates[-1],
            "quiet_grain_steps_per_s": n * steps / statistics.median(quiet) if quiet else None,
            "quiet_segments": len(quiet), "runs": [{k: r[k] for k in (
                "seconds", "rebuilds", "other_cores", "loadavg")} for r in runs],
            "segments": len(secs), "loadavg": [r["loadavg"] for r in runs],
            "other_cores": [r["other_cores"] for r in runs],
            "rebuilds": statistics.median([b for r in runs for b in r["rebuilds"]] or [0]),
            "wall_pressure": runs[-1].get("wall_pressure"), "command": runs[0]["command"]}


def compare(args):
    if shutil.which("lmp") is None:
        sys.exit("bench_vs_lammps: `lmp` not found on PATH (apt-get update && "
                 "apt-get install -y lammps)")
    if max(args.ranks) > 1 and shutil.which("mpirun") is None:
        sys.exit("bench_vs_lammps: `mpirun` not found on PATH (comes with the lammps package)")
    from write_data import lammps_vars, write_data

    from granflow.scenes import planar_packing

    out = {"machine": machine(), "steps": args.steps, "warmup": args.warmup,
           "repeats": args.repeats, "rounds": args.rounds, "results": []}
    with tempfile.TemporaryDirectory(prefix="gf-lammps-") as tmp:
        for n in args.grains:
            pk = planar_packing(n, args.seed, progress=lambda s: print(s, file=sys.stderr))
            var = lammps_vars(pk, args.inertial, args.dt)
            data = Path(tmp) / f"shear{n}.data"
            write_data(pk, data, var["vwall"])
            dvars = [x for k, v in var.items() for x in ("-var", k, f"{v:.17g}")]
            dvars += ["-var", "data", str(data)]
            runs: dict[str, list] = {}
            for rnd in range(args.rounds):
                for t in args.threads:
                    r = run_granflow(n, args.steps, args.warmup, args.repeats, t,
                                     args.inertial, args.dt)
                    runs.setdefault(("granflow", r["config"]), []).append(r)
                    _say(n, rnd, r, args.steps)
                for p in args.ranks:
                    r = run_lammps(n, dvars, args.steps, args.warmup, args.repeats, p, tmp)
                    runs.setdefault(("LAMMPS", r["config"]), []).append(r)
                    _say(n, rnd, r, args.steps)
            summ = {f"{c} {cfg}": summarise(rs, n, args.steps) for (c, cfg), rs in runs.items()}
            out["results"].append({"grains": n, "wall_grains": pk.n_total - pk.n_free,
                                   "summary": summ})
            print(table(n, summ), flush=True)
    return out


def _say(n, rnd, r, steps):
    rates = ", ".join(f"{n * steps / s:.3g}" for s in r["seconds"])
    print(f"  N={n} round {rnd + 1}: {r['code']} {r['config']}: {rates} grain-steps/s "
          f"(load {r['loadavg']:.2f}, other processes {r['other_cores']:.2f} cores)",
          file=sys.stderr, flush=True)


def table(n, summ):
    lines = [f"N = {n}: grain-steps/s, median of all timed segments (and of the segments of "
             f"runs during which other processes used < {QUIET} cores)"]
    gf = {k: v for k, v in summ.items() if k.startswith("granflow")}
    lm = {k: v for k, v in summ.items() if k.startswith("LAMMPS")}
    for k, v in summ.items():
        q = v["quiet_grain_steps_per_s"]
        lines.append(f"  {k:<20} {v['grain_steps_per_s']:>10.4g}   quiet runs only: "
                     + (f"{q:.4g} ({v['quiet_segments']} segments)" if q else "none"))
        lines.append(f"  {'':<20} {'':>10}   "
                     f"({v['min']:.3g}-{v['max']:.3g}, "
                     f"{v['segments']} segments, rebuilds/segment {v['rebuilds']:g}, "
                     f"others {min(v['other_cores']):.2f}-{max(v['other_cores']):.2f} cores)")
    for kg, g in gf.items():
        for kl, lv in lm.items():
            ratio = g["grain_steps_per_s"] / lv["grain_steps_per_s"]
            qg, ql = g["quiet_grain_steps_per_s"], lv["quiet_grain_steps_per_s"]
            qr = f"{qg / ql:.3f}" if qg and ql else "n/a"
            lines.append(f"  ratio {kg} / {kl}: {ratio:.3f} (quiet runs: {qr})")
    return "\n".join(lines)


def scaling(args):
    out = {"machine": machine(), "steps": args.steps, "scaling": []}
    print("granflow cost vs N (1 thread, float64)")
    print(f"{'N':>8} {'tile':>5} {'grain-steps/s':>14} {'ns/grain-step':>14} {'steps/s':>9}")
    for n in args.scaling:
        tile = 1
        if n > args.max_prepared:
            tile = -(-n // args.max_prepared)
            while n % tile:
                tile += 1
        rs = [run_granflow(n, args.steps, args.warmup, args.repeats, 1, args.inertial,
                           args.dt, tile=tile) for _ in range(args.rounds)]
        secs = [s for r in rs for s in r["seconds"]]
        med = statistics.median(secs)
        gs = n * args.steps / med
        out["scaling"].append({"grains": n, "tile": tile, "grain_steps_per_s": gs,
                               "ns_per_grain_step": 1e9 / gs, "steps_per_s": args.steps / med,
                               "seconds": secs, "loadavg": [r["loadavg"] for r in rs],
                               "other_cores": [r["other_cores"] for r in rs],
                               "contacts_per_grain": rs[0]["contacts_per_grain"],
                               "command": rs[0]["command"]})
        print(f"{n:>8} {tile:>5} {gs:>14.4g} {1e9 / gs:>14.1f} {args.steps / med:>9.1f}   "
              f"(other processes {max(r['other_cores'] for r in rs):.2f} cores)", flush=True)
    return out


def machine():
    import platform

    from granflow.bench import cpu_model

    lmp = ""
    if shutil.which("lmp"):
        r = subprocess.run(["lmp", "-h"], capture_output=True, text=True)
        m = re.search(r"Large-scale Atomic/Molecular Massively Parallel Simulator - (.+)",
                      r.stdout)
        lmp = m.group(1).strip() if m else ""
    return {"cpu": cpu_model(), "nproc": os.cpu_count(), "python": platform.python_version(),
            "lammps": lmp}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--grains", type=int, nargs="+", default=[4000, 16000])
    ap.add_argument("--steps", type=int, default=2000)
    ap.add_argument("--warmup", type=int, default=1000)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--rounds", type=int, default=2, help="interleaved rounds per config")
    ap.add_argument("--threads", type=int, nargs="+", default=[1],
                    help="granflow CPU thread counts (default 1)")
    ap.add_argument("--ranks", type=int, nargs="+", default=[1, 2],
                    help="LAMMPS MPI rank counts (default 1 2)")
    ap.add_argument("--inertial", type=float, default=0.02)
    ap.add_argument("--dt", type=float, default=0.05, help="time step in tau_c")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--scaling", type=int, nargs="+", default=None,
                    help="granflow only: measure these N instead of the comparison")
    ap.add_argument("--max-prepared", type=int, default=16000,
                    help="--scaling: above this N, tile a prepared packing along x")
    ap.add_argument("--json", default=None, help="also write all figures to this file")
    args = ap.parse_args(argv)
    out = scaling(args) if args.scaling else compare(args)
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
