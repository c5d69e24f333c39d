"""The argument parser of the ``granflow`` command line (:mod:`granflow.cli`): one function
per command, each binding its arguments to the command's function (``commands[name]``)."""

from __future__ import annotations

import argparse

from granflow.ngf.fields import CONFIGS as NGF_CONFIGS

SET_HELP = ("override one spec entry, after the profile: KEY=VALUE with VALUE a TOML value, "
            "e.g. --set run.dt_over_tau_c=0.05 --set 'geometry.sizes=[11, 26]' (validated "
            "like the file; recorded in the run's spec and report); repeatable")


def build_parser(description: str, commands) -> argparse.ArgumentParser:
    """The parser of every command; ``commands``: command name -> its function (``args.func``)."""
    from granflow import __version__

    p = argparse.ArgumentParser(prog="granflow", description=description,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="command", required=True)
    p.add_argument("--version", action="version", version=f"granflow {__version__}")
    for add in (_add_check, _add_run, _add_store_commands, _add_analysis, _add_ngf, _add_bench):
        add(sub, commands)
    return p


def _add_check(sub, commands) -> None:
    """granflow check."""
    c = sub.add_parser("check", help="validate a TOML experiment spec and print it resolved")
    c.add_argument("spec")
    c.add_argument("--profile", default=None, help="apply [profiles.NAME] overrides")
    c.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help=SET_HELP)
    c.add_argument("--cost", action="store_true",
                   help="print the run's cost estimate (grain-steps, time on this machine) "
                        "instead of the resolved spec; runs nothing")
    c.add_argument("--workers", type=int, default=0,
                   help="with --cost: the worker processes to estimate for (0: one per core)")
    c.set_defaults(func=commands["check"])


def _add_run(sub, commands) -> None:
    """granflow run."""
    r = sub.add_parser("run", help="run an experiment spec: DEM sweep, thresholds, NGF, figures")
    r.add_argument("spec")
    r.add_argument("--profile", default=None, help="apply [profiles.NAME] overrides")
    r.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help=SET_HELP)
    v = r.add_mutually_exclusive_group()
    v.add_argument("--quiet", action="store_true",
                   help="print only warnings, errors and the final table")
    v.add_argument("--verbose", action="store_true",
                   help="also print the packing preparation and each point's result line")
    r.add_argument("--out", default=None,
                   help="run folder (default: runs/<name>[-<profile>][-<hash of the --set "
                        "overrides>])")
    ro = r.add_mutually_exclusive_group()
    ro.add_argument("--resume", action="store_true",
                    help="continue an interrupted run from its store's checkpoints")
    ro.add_argument("--overwrite", action="store_true",
                    help="replace the run the folder holds (without it, a folder holding a "
                         "run is refused); says what it removes")
    r.add_argument("--workers", type=int, default=0,
                   help="local worker processes running points in parallel (default 0: one "
                        "per CPU core, at most one per point; 1: in this process)")
    r.add_argument("--scheduler", default=None,
                   help="Dask scheduler address tcp://HOST:PORT (docs/cluster.md)")
    r.add_argument("--ngf-only", action="store_true", help="skip the DEM sweep")
    r.add_argument("--yes", "-y", action="store_true",
                   help="start a long run (over an hour with the workers at hand) without "
                        "asking; without a terminal granflow never asks")
    r.set_defaults(func=commands["run"])


def _add_store_commands(sub, commands) -> None:
    """granflow info, render and export: what a run store holds."""
    i = sub.add_parser("info", help="what a run store holds, and its compression ratio")
    i.add_argument("store")
    i.add_argument("--arrays", action="store_true",
                   help="also list every array (shape, dtype, dimensions, units, codecs, sizes)")
    i.add_argument("--verify", action="store_true",
                   help="check every finished point (arrays, result, kept checkpoint) and "
                        "results.json against the digests written with them; STORE may be "
                        "the run folder; exit status 2 names each change")
    i.set_defaults(func=commands["info"])

    rd = sub.add_parser("render", help="draw a stored snapshot as the paper's panels (a) do")
    rd.add_argument("store")
    rd.add_argument("--point", default=None,
                    help="point id (default: the first point that has snapshots)")
    rd.add_argument("--frame", type=int, default=None, help="snapshot index (default: last)")
    rd.add_argument("--movie", action="store_true", help="an animation of all snapshots")
    rd.add_argument("--fps", type=float, default=10.0)
    rd.add_argument("--out", default=None, help="PNG, or GIF/MP4 with --movie")
    rd.set_defaults(func=commands["render"])

    ex = sub.add_parser("export", help="a point's state as LAMMPS input, LAMMPS dump or "
                                       "extended XYZ (OVITO); docs/interop.md")
    ex.add_argument("run_dir", metavar="RUN_DIR", help="run folder (or its store.zarr)")
    ex.add_argument("--point", required=True, help="point id, e.g. s0-0.1")
    ex.add_argument("--format", required=True, choices=("lammps", "dump", "xyz"),
                    help="lammps: data file + input deck; dump, xyz: snapshots for OVITO")
    exf = ex.add_mutually_exclusive_group()
    exf.add_argument("--frame", type=int, default=None, help="snapshot index (default: last)")
    exf.add_argument("--all", action="store_true", help="every snapshot, one file (dump, xyz)")
    ex.add_argument("--out", required=True, help="folder for the files")
    ex.add_argument("--pair", choices=("hooke", "tsuji"), default="hooke",
                    help="lammps: gran/hooke/history (default) or pair granular with Tsuji "
                         "damping (granflow's per-pair damping exactly)")
    ex.set_defaults(func=commands["export"])


def _add_analysis(sub, commands) -> None:
    """granflow accuracy and fit."""
    ac = sub.add_parser("accuracy", help="DEM accuracy against time for a grid of settings")
    ac.add_argument("study", help="study TOML (e.g. experiments/accuracy_planar.toml)")
    ac.add_argument("--out", default=None, help="folder (default: runs/accuracy-<name>)")
    ac.set_defaults(func=commands["accuracy"])

    ft = sub.add_parser("fit", help="fit mu_s, b (mu(I)) and A (thresholds) to DEM runs")
    ft.add_argument("runs", nargs="+", help="run folders (results.json) of granflow run")
    ft.add_argument("--mu-s", type=float, default=None, help="fix mu_s for the A fit")
    ft.add_argument("--fit-mu-s-with-A", action="store_true",
                    help="fit mu_s jointly with A to the thresholds")
    ft.add_argument("--no-profile", action="store_true", help="skip the profile-likelihood CI")
    ft.add_argument("--out", default=None, help="folder for fit.json and fit.png")
    ft.set_defaults(func=commands["fit"])


def _add_ngf(sub, commands) -> None:
    """granflow ngf threshold, flowcurve and plot."""
    n = sub.add_parser("ngf", help="nonlocal granular fluidity model (sections 3-4)")
    nsub = n.add_subparsers(dest="ngf_command", required=True)
    t = nsub.add_parser("threshold", help="flow threshold mu_wall (tan(theta) for inclined)")
    t.add_argument("config", choices=NGF_CONFIGS)
    t.add_argument("--size", type=float, nargs="+", required=True,
                   help="H/d, ell/d, R/d or W/d")
    _add_params(t)
    t.add_argument("--method", choices=("analytic", "numerical"), default="analytic")
    t.add_argument("--json", action="store_true")
    t.set_defaults(func=commands["threshold"])

    f = nsub.add_parser("flowcurve", help="steady NGF solution on the paper's DEM cell")
    f.add_argument("config", choices=NGF_CONFIGS)
    f.add_argument("--size", type=float, required=True)
    f.add_argument("--mu-wall", dest="mu_wall", type=float, nargs="+", required=True)
    _add_params(f, b=True)
    f.add_argument("--grid-spacing", type=float, default=0.02, help="dz/d (default 0.02)")
    f.add_argument("--height", type=float, default=None, help="planar cell H/d (default 60)")
    f.add_argument("--outer-ratio", type=float, default=None,
                   help="annular R_o/R (default 2; 4 for R/d = 11)")
    f.add_argument("--max-points", type=int, default=400,
                   help="at most this many profile points per solution in --json")
    f.add_argument("--json", action="store_true")
    f.set_defaults(func=commands["flowcurve"])

    pl = nsub.add_parser("plot", help="draw the paper's Fig. 5 (the four analytic loci)")
    pl.add_argument("--out", required=True)
    pl.add_argument("--points", type=int, default=100)
    _add_params(pl)
    pl.set_defaults(func=commands["plot"])


def _add_bench(sub, commands) -> None:
    """granflow bench."""
    bn = sub.add_parser("bench", help="DEM engine throughput on a sheared dense packing")
    bn.add_argument("--grains", type=int, default=4000, help="free grains N (default 4000)")
    bn.add_argument("--steps", type=int, default=2000, help="steps per timed run")
    bn.add_argument("--arch", choices=("cpu", "cuda", "vulkan"), default="cpu")
    bn.add_argument("--precision", choices=("f64", "f32"), default="f64")
    bn.add_argument("--threads", type=int, default=1, help="CPU threads (default 1)")
    bn.add_argument("--loop", choices=("auto", "serial", "parallel"), default="auto",
                    help="time loop (default auto: serial on cpu, parallel on a GPU)")
    bn.add_argument("--repeats", type=int, default=3, help="timed runs; the median is reported")
    bn.add_argument("--warmup", type=int, default=None,
                    help="warm-up steps after compilation (default max(200, steps/2))")
    bn.add_argument("--inertial", type=float, default=0.02,
                    help="nominal inertial number of the shear (default 0.02)")
    bn.add_argument("--dt", type=float, default=0.05, help="time step in tau_c (default 0.05)")
    bn.add_argument("--seed", type=int, default=0, help="packing seed")
    bn.add_argument("--tile", type=int, default=1,
                    help="prepare N/TILE grains and lay TILE copies side by side along x")
    bn.add_argument("--no-friction", action="store_true",
                    help="frictionless scene (no tangential history compiled or allocated)")
    bn.add_argument("--json", action="store_true", help="print one JSON object")
    bn.set_defaults(func=commands["bench"])


def _add_params(p, b=False):
    p.add_argument("--mu-s", dest="mu_s", type=float, default=0.272, help="mu_s (default 0.272)")
    p.add_argument("--A", type=float, default=0.90, help="nonlocal amplitude A (default 0.90)")
    if b:
        p.add_argument("--b", type=float, default=1.168, help="b of eq. (1) (default 1.168)")
