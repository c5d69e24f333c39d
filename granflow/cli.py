"""granflow: the DEM and the nonlocal granular fluidity model of Liu & Henann, Soft Matter 2018.

Run an experiment (a TOML spec in experiments/) at reduced size on a laptop, or full size on
a cluster; every figure of the paper comes out of `granflow run`:

    granflow run experiments/annular.toml --profile quick      # the demo, ~1-2 min
    granflow run experiments/planar_gravity.toml --profile paper1 --workers 2
    granflow run SPEC --set run.dt_over_tau_c=0.05 --set 'geometry.sizes=[11, 26]'
    granflow check SPEC --profile quick                        # the resolved spec

Commands:

    granflow check SPEC [--profile NAME] [--set KEY=VALUE ...]
    granflow run SPEC [--profile NAME] [--set KEY=VALUE ...] [--out DIR] [--resume | --overwrite]
                 [--workers N] [--scheduler ADDR] [--quiet | --verbose] [--yes]
    granflow fit RUN_DIR [RUN_DIR ...] [--out DIR]
    granflow accuracy STUDY.toml [--out DIR]
    granflow info STORE [--arrays] [--verify]
    granflow render STORE [--point P] [--frame N] [--movie] [--out PATH]
    granflow export RUN_DIR --point ID --format lammps|dump|xyz [--frame K|--all] --out DIR
    granflow ngf threshold CONFIG --size S [S ...] [--mu-s X] [--A X] [--method M] [--json]
    granflow ngf flowcurve CONFIG --size S --mu-wall M [M ...] [--json]
    granflow ngf plot --out DIR
    granflow bench --grains N --steps K [--arch A] [--precision f64|f32] [--threads T]
                   [--loop auto|serial|parallel] [--json]
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import math
import os
import signal
import sys
import tempfile
import time
from pathlib import Path

# the NGF model's own table of configurations (granflow.ngf.fields), for the ngf commands
from granflow import cli_parser
from granflow.ngf.fields import CONFIGS as NGF_CONFIGS  # noqa: E402
from granflow.ngf.fields import STEADY_CONFIGS as FLOW_CONFIGS  # noqa: E402


class UsageError(Exception):
    """Bad input found after argument parsing: printed as one line, exit status 2."""


#: -1 quiet (warnings only), 0 normal, 1 verbose (``granflow run --quiet/--verbose``)
_VERBOSITY = 0


def _progress(msg: str) -> None:
    """A time-stamped line on stderr; a table (a message of several lines) starts on the
    line after its time stamp, so its columns line up."""
    if _VERBOSITY < 0 and not msg.startswith("warning:"):
        return
    stamp = f"[granflow {time.strftime('%H:%M:%S')}]"
    text = f"{stamp}\n{msg}" if "\n" in msg else f"{stamp} {msg}"
    print(text, file=sys.stderr, flush=True)


# ------------------------------------------------------------------------- --json output
#: where --json documents go: the process's real stdout while the command runs with its
#: stdout sent to stderr (see _json_stdout); None = print to sys.stdout
_JSON_OUT = None


@contextlib.contextmanager
def _json_stdout(enabled: bool):
    """For ``--json``: everything the command (or a library: Taichi prints "[Taichi] ..." on
    ``ti.init``, from Python and from C++) writes to stdout goes to stderr instead -- at the
    file-descriptor level -- and only the JSON document (:func:`_emit_json`) reaches stdout."""
    global _JSON_OUT
    if not enabled:
        yield
        return
    real = sys.stdout
    try:
        fd_level = real.fileno() == 1
    except (AttributeError, ValueError, io.UnsupportedOperation):
        fd_level = False
    if not fd_level:   # stdout is a Python object (in-process capture): swap that alone
        _JSON_OUT = real
        try:
            with contextlib.redirect_stdout(sys.stderr):
                yield
        finally:
            _JSON_OUT = None
        return
    real.flush()
    saved = os.dup(1)
    os.dup2(2, 1)
    _JSON_OUT = io.TextIOWrapper(io.FileIO(saved, "w", closefd=False), encoding="utf-8")
    try:
        yield
    finally:
        try:
            sys.stdout.flush()
        except (OSError, ValueError):
            pass
        os.dup2(saved, 1)
        os.close(saved)
        _JSON_OUT = None


def _emit_json(obj) -> None:
    """Print one JSON document on the real stdout (one line)."""
    text = json.dumps(obj)
    if _JSON_OUT is None:
        print(text)
        return
    _JSON_OUT.write(text + "\n")
    _JSON_OUT.flush()


# ------------------------------------------------------------------------- --out checks
def _check_out(path, flag: str = "--out", *, folder: bool = True) -> Path:
    """Fail before any work, in one line naming ``flag``, if the output ``path`` cannot be
    written: an existing file where a folder is wanted (or a folder where a file is), a
    file on the way to it, or a place this process cannot write (checked by creating and
    removing a probe file in the nearest existing folder, which also catches read-only file
    systems and holds for root)."""
    path = Path(path)
    if folder and path.exists() and not path.is_dir():
        raise UsageError(f"{flag} {path}: exists and is not a folder; give a folder (it is "
                         f"created if missing) or remove that file")
    if not folder and path.is_dir():
        raise UsageError(f"{flag} {path}: is a folder; give a file name")
    anc = path if (folder and path.is_dir()) else path.parent
    while not anc.exists():
        if anc.parent == anc:
            break
        anc = anc.parent
    if anc.exists() and not anc.is_dir():
        raise UsageError(f"{flag} {path}: {anc} is a file, so nothing can be created under it")
    try:
        fd, probe = tempfile.mkstemp(prefix=".granflow-write-test-", dir=anc)
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        raise UsageError(f"{flag} {path}: cannot write in {anc} "
                         f"({exc.strerror or type(exc).__name__}); choose another {flag}") from None
    return path


def parse_sets(items) -> dict:
    """``--set KEY=VALUE`` pairs as spec overrides, VALUE read as a TOML value (a bare word
    that is not one, e.g. ``layer``, is taken as a string)."""
    import tomllib

    out = {}
    for item in items or []:
        key, sep, text = item.partition("=")
        key, text = key.strip(), text.strip()
        if not sep or not key or not text:
            raise UsageError(f"--set {item!r}: write KEY=VALUE, e.g. --set run.dt_over_tau_c=0.05")
        try:
            value = tomllib.loads(f"v = {text}")["v"]
        except tomllib.TOMLDecodeError:
            if any(c in text for c in "[]{}\"',="):
                raise UsageError(f"--set {key}={text}: not a TOML value (numbers, true/false, "
                                 f"\"strings\", [lists])") from None
            value = text
        out[key] = value
    return out


def _load(args):
    from granflow.spec import load_spec

    return load_spec(args.spec, profile=args.profile, overrides=parse_sets(getattr(args, "set", None)))


def _cmd_check(args) -> int:
    from granflow.spec import format_spec

    spec = _load(args)
    if not args.cost:
        print(format_spec(spec), end="")
        return 0
    # the cost estimate alone, from the spec (nothing is prepared, run or written)
    from granflow.runner.dem_job import (long_run_notice, plan_tasks, resolved_workers,
                                         run_cost, wall_estimate)
    from granflow.runner.sweep import duration_words

    ref = {"path": str(Path(args.spec).resolve()), "profile": args.profile,
           "overrides": parse_sets(args.set)}
    tasks = plan_tasks(spec, ref, None)
    print(run_cost(spec, tasks))

    if tasks:
        k = resolved_workers(tasks, args.workers, None)
        print(f"about {duration_words(wall_estimate(tasks, k))} with {k} worker "
              f"process{'es' if k > 1 else ''}")
    for line in long_run_notice(spec, ref, args.workers):
        print(line)
    return 0


def _cmd_run(args) -> int:
    from granflow.runner import default_run_dir

    spec = _load(args)
    out = Path(args.out) if args.out else default_run_dir(spec, parse_sets(args.set))
    if args.workers < 0:
        raise UsageError(f"--workers must be >= 0 (0 = one per core), got {args.workers}")
    _check_out(out, "--out" if args.out else "the run folder (output.dir)")
    from granflow.runner.output import check_run_folder_free

    check_run_folder_free(out, resume=args.resume, overwrite=args.overwrite)
    if not args.ngf_only:
        from granflow.runner.advice import memory_refusal

        refusal = memory_refusal(spec)       # (before the long-run notice: it cannot start)
        if refusal:
            raise UsageError(refusal)
    ref = {"path": str(Path(args.spec).resolve()), "profile": args.profile,
           "overrides": parse_sets(args.set)}
    global _VERBOSITY
    _VERBOSITY = -1 if args.quiet else 1 if args.verbose else 0
    from granflow.runner.progress import QUIET_ENV

    # --quiet / --verbose reach the worker processes through the environment, for this run
    # only: a program (or a test) that calls main() again gets its own settings
    env = {QUIET_ENV: "1" if args.quiet else None,
           "GRANFLOW_PACKING_DEBUG": "1" if args.verbose else None}
    saved = {k: os.environ.get(k) for k in env}
    for k, v in env.items():
        if v is not None:
            os.environ[k] = v
    try:
        if not args.ngf_only and args.scheduler is None and not _confirm_long_run(spec, ref,
                                                                                   args):
            print("granflow: not started (nothing was prepared or written)", file=sys.stderr)
            return 1
        from granflow.runner.run import run_spec

        run_spec(spec, ref, out, resume=args.resume, workers=args.workers,
                 scheduler=args.scheduler, ngf_only=args.ngf_only, say=_progress,
                 print_end=True, overwrite=args.overwrite)
        return 0
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def _confirm_long_run(spec, ref: dict, args) -> bool:
    """A run longer than an hour with the workers at hand (dem_job.long_run_notice) says what
    it is and the faster ways first; on a terminal it asks (``--yes`` skips the question),
    without one it goes on (batch jobs).  Before anything is prepared or written."""
    from granflow.runner.dem_job import long_run_notice

    lines = long_run_notice(spec, ref, args.workers)
    if not lines:
        return True
    _progress("\n".join(lines))
    try:
        interactive = sys.stdin is not None and sys.stdin.isatty()
    except (AttributeError, ValueError):
        interactive = False
    if args.yes or not interactive:
        return True
    sys.stderr.write("Start it? [y/N] ")
    sys.stderr.flush()
    answer = sys.stdin.readline().strip().lower()
    return answer in ("y", "yes")


def _open_store(path):
    """A run store for reading, or one line saying why not (no traceback)."""
    from granflow.store import RunStore, StoreDamaged

    if not Path(path).exists():
        raise UsageError(f"no such run store: {path}")
    try:
        return RunStore.open(path)
    except FileNotFoundError as exc:
        raise UsageError(str(exc)) from None
    except ValueError:
        raise
    except Exception as exc:  # the store's own metadata cannot be read
        raise StoreDamaged(path, "zarr.json", f"unreadable ({type(exc).__name__}: {exc})") \
            from None


_DAMAGE_HINT = ("; `granflow run SPEC --out RUN --resume` computes the damaged points again "
                "(and keeps the others)")


def _damaged(exc) -> UsageError:
    return UsageError(f"{exc}{_DAMAGE_HINT}")


def _cmd_info(args) -> int:
    from granflow.store import StoreDamaged
    from granflow.store.info import describe

    if args.verify:
        return _verify(args.store)
    st = _open_store(args.store)
    probs = st.problems()          # reads every committed row back
    if probs:
        raise _damaged(StoreDamaged.from_problems(args.store, probs))
    print(describe(args.store, arrays=args.arrays))
    return 0


def _verify(path) -> int:
    """``granflow info --verify STORE|RUN_FOLDER``: every finished point's arrays and result,
    its kept checkpoint and the run's results.json against their digests; one line on stderr
    for each part that changed or is damaged (exit status 2), a summary on stdout."""
    from granflow.store.digests import results_path
    from granflow.store.verify import verify_run

    path = Path(path)
    if not path.exists():
        raise UsageError(f"no such run store or run folder: {path}")
    store = path / "store.zarr" if (path / "store.zarr").is_dir() else path
    # (a run folder's results.json; given its store.zarr, the one beside it)
    results = path / "results.json" if (path / "results.json").is_file() else \
        results_path(store) if store.name == "store.zarr" else None
    if not (store / "zarr.json").is_file():
        if results is None:
            raise UsageError(f"{path}: neither a run folder (store.zarr, results.json) nor a "
                             f"run store")
        store = None
    else:
        _open_store(store)          # (not a run store: one line)
    bad, notes = verify_run(store, results)
    for line in notes:
        print(line)
    for m in bad:
        print(f"granflow: {m.line()}", file=sys.stderr)
    return 2 if bad else 0


def _cmd_render(args) -> int:
    import numpy as np

    from granflow.plots.snapshot import render_movie, render_snapshot
    from granflow.store import StoreDamaged

    st = _open_store(args.store)
    if args.out:
        _check_out(args.out, folder=False)
    points = st.point_dirs()
    if not points:
        raise UsageError(f"{args.store} has no points yet")
    pid = args.point
    if pid is None:
        pid = _first_with_snapshots(st, points)
        if pid is None:
            raise UsageError(f"no point of {args.store} has snapshots yet (points: "
                             f"{', '.join(points)}); a point stores them in its averaging "
                             f"phase, a stress ramp never")
        print(f"granflow: rendering point {pid}, the first with snapshots (--point picks "
              f"another)", file=sys.stderr)
    if pid not in points:
        raise UsageError(f"no point {pid!r} in {args.store}; it has: {', '.join(points)}")
    pt = st.point(pid) if st.has_point(pid) else None
    probs = pt.problems(series=False, checkpoints=None) if pt is not None else \
        [(f"points/{pid}/zarr.json", "missing")]
    if probs:
        raise _damaged(StoreDamaged.from_problems(args.store, probs))
    _warn_changed(args.store, pt)
    n = pt.n_snapshots
    if n == 0:
        others = [p for p in points if p != pid and _has_snapshots(st, p)]
        where = (f"; points with snapshots: {', '.join(others)}" if others else
                 "; no point of this store has any yet")
        if _is_ramp(pt):
            raise UsageError(f"point {pid!r} is a stress ramp: it holds the series of its "
                             f"held steps (t, mu_applied, tau_wall, P_meas, travel, ekin) and "
                             f"their results (`granflow info`, results.json \"ramps\", "
                             f"stress_ramps.png), no snapshots{where}")
        raise UsageError(f"point {pid!r} has no snapshots yet (a point stores them in its "
                         f"averaging phase){where}")
    box = tuple(map(tuple, pt.read_field("box")))
    periodic = tuple(bool(p) for p in pt.read_field("periodic"))
    first = pt.read_snapshot(0)
    kw = dict(radius=first["radius"], kind=first["kind"], box=box, periodic=periodic)
    stem = Path(args.store).resolve().parent / f"{pid}"
    if args.movie:
        out = Path(args.out) if args.out else stem.with_name(stem.name + ".gif")
        frames = ({"x": f["x"], "v": f["v"], "t": float(f["time"]) if "time" in f
                   else float(f.get("t", 0.0))}
                  for f in (pt.read_snapshot(k) for k in range(n)))
        render_movie(frames, out, fps=args.fps, title=f"{pid}", **kw)
    else:
        k = args.frame if args.frame is not None else n - 1
        if not -n <= k < n:
            raise UsageError(f"--frame {k} out of range: point {pid!r} has {n} snapshots")
        f = pt.read_snapshot(k)
        t = float(np.asarray(f.get("t", f.get("time", 0.0))))
        out = Path(args.out) if args.out else stem.with_name(f"{stem.name}-frame{k % n}.png")
        from granflow.plots.snapshot import TIME_LABEL

        render_snapshot(f["x"], f["radius"], f["kind"], f["v"],
                        title=f"{pid}, ${TIME_LABEL} = {t:.1f}$",
                        path=out, **{k2: kw[k2] for k2 in ("box", "periodic")})
    print(out)
    return 0


def _warn_changed(store, pt) -> None:
    """render draws what it reads even when it no longer matches the digests written when
    the point was done (a figure to look at, not a result): one line on stderr says so."""
    from granflow.store.digests import check_point

    bad = check_point(pt, result=False, under=("snapshots", "fields"))
    if bad:
        more = f" (and {len(bad) - 1} more)" if len(bad) > 1 else ""
        print(f"granflow: warning: {store}: {bad[0].line()}{more}; rendering it as it is now "
              f"(`granflow info --verify` lists every change)", file=sys.stderr)


def _is_ramp(pt) -> bool:
    """A stress ramp's group (granflow.runner.ramp: id ramp-s<i>-<direction>)."""
    return "direction" in (pt.attrs or {}) or str(pt.id).startswith("ramp-")


def _has_snapshots(st, pid) -> bool:
    try:
        return st.has_point(pid) and st.point(pid).n_snapshots > 0
    except Exception:     # a damaged point: not the one to pick
        return False


def _first_with_snapshots(st, points):
    return next((p for p in points if _has_snapshots(st, p)), None)


def _cmd_export(args) -> int:
    from granflow.interop import ExportError, export_point

    if not Path(args.run_dir).exists():
        raise UsageError(f"no such run folder: {args.run_dir}")
    _check_out(args.out)
    try:
        paths = export_point(args.run_dir, args.point, args.format, frame=args.frame,
                             all_frames=args.all, out=args.out, pair=args.pair)
    except ExportError as exc:
        raise UsageError(str(exc)) from None
    for p in paths:
        print(p)
    return 0


def _cmd_accuracy(args) -> int:
    from granflow.runner.accuracy import load_study, run_study

    study = load_study(args.study)
    out = Path(args.out) if args.out else Path("runs") / f"accuracy-{Path(args.study).stem}"
    _check_out(out, "--out" if args.out else "the output folder")
    res = run_study(study, out, say=_progress)
    print((out / "accuracy.md").read_text(), end="")
    _progress(f"{len(res['rows'])} settings: {out}/accuracy.json, accuracy.png")
    return 0


def _cmd_fit(args) -> int:
    from granflow.analysis.fit import fit_runs, format_fit, write_fit

    if args.out:
        _check_out(args.out)
    res = fit_runs(args.runs, fit_mu_s_with_A=args.fit_mu_s_with_A, mu_s=args.mu_s,
                   profile=not args.no_profile)
    print(format_fit(res), end="" if format_fit(res).endswith("\n") else "\n")
    if args.out:
        path = write_fit(res, Path(args.out))
        _progress(f"fit written: {path}")
    return 0


def _check_sizes(sizes):
    for s in sizes:
        if not (math.isfinite(s) and s > 0):
            raise UsageError(f"--size must be finite and > 0 (got {s})")


def _check_params(args):
    for name in ("mu_s", "A", "b"):
        v = getattr(args, name, None)
        if v is not None and not (math.isfinite(v) and v > 0):
            raise UsageError(f"--{name.replace('_', '-')} must be finite and > 0 (got {v})")


def _cmd_threshold(args) -> int:
    from granflow.ngf.thresholds import threshold_locus

    _check_sizes(args.size)
    _check_params(args)
    res = threshold_locus(args.config, args.size, mu_s=args.mu_s, A=args.A, method=args.method)
    if args.json:
        _emit_json({"config": args.config, "mu_s": args.mu_s, "A": args.A,
                    "method": args.method,
                    "thresholds": [{"size": t.size, "mu_wall": t.mu_wall} for t in res]})
        return 0
    from granflow.scenes import by_ngf_config

    head = by_ngf_config(args.config).labels.mu_name
    print(f"# {args.config}: flow threshold, mu_s = {args.mu_s}, A = {args.A}, "
          f"method = {args.method}")
    print(f"{'size':>12} {head:>18}  route")
    for t in res:
        print(f"{t.size:>12g} {t.mu_wall:>18.12f}  {t.route}")
    return 0


def _cmd_flowcurve(args) -> int:
    from granflow.ngf.fields import cell_problem
    from granflow.ngf.steady import flow_curve

    if args.config not in FLOW_CONFIGS:
        raise UsageError(f"flowcurve: CONFIG must be one of {', '.join(FLOW_CONFIGS)} "
                         f"(got {args.config!r}; the inclined plane has no steady solver here)")
    _check_sizes([args.size])
    _check_params(args)
    for m in args.mu_wall:
        if not (math.isfinite(m) and m >= 0):
            raise UsageError(f"--mu-wall must be finite and >= 0 (got {m})")
    if not (1e-4 <= args.grid_spacing <= 0.5):
        raise UsageError(f"--grid-spacing must be in [1e-4, 0.5] (got {args.grid_spacing})")
    # (a cell takes the dimensions it has: height for the planar cell, outer_ratio for the
    # annulus; cell_problem ignores the other)
    problem = cell_problem(args.config, args.size, height=args.height,
                           outer_ratio=args.outer_ratio)
    res = flow_curve(problem, args.mu_wall, mu_s=args.mu_s, b=args.b, A=args.A,
                     grid_spacing=args.grid_spacing)
    if args.json:
        import numpy as np

        n = res[0].x.size if res else 0
        # thin long profiles, always keeping both walls
        idx = np.unique(np.r_[np.arange(0, n, max(1, n // max(2, args.max_points))), n - 1])
        pts = [{"mu_wall": r.mu_wall, "v_tilde": r.v_tilde, "x": r.x[idx].tolist(),
                "v": r.v[idx].tolist()} for r in res]
        _emit_json({"config": args.config, "size": args.size, "points": pts})
        return 0
    print(f"# {args.config} cell [{problem.x0:g}, {problem.x1:g}], size {args.size:g}")
    print(f"{'mu_wall':>12} {'v_tilde':>14}")
    for r in res:
        vt = "no flow" if r.v_tilde is None else f"{r.v_tilde:.6e}"
        print(f"{r.mu_wall:>12.6f} {vt:>14}")
    return 0


def _cmd_plot(args) -> int:
    import numpy as np

    from granflow.ngf.thresholds import threshold_locus
    from granflow.plots.ngf import plot_fig5

    _check_params(args)
    out = _check_out(args.out)
    out.mkdir(parents=True, exist_ok=True)
    sizes = np.geomspace(1.0, 100.0, args.points)
    loci = {c: [{"size": t.size, "mu_wall": t.mu_wall}
                for t in threshold_locus(c, sizes, mu_s=args.mu_s, A=args.A)]
            for c in NGF_CONFIGS}
    path = out / "fig5_ngf_loci.png"
    plot_fig5(loci, path)
    (out / "fig5_ngf_loci.json").write_text(json.dumps(loci))
    print(path)
    return 0


def _cmd_bench(args) -> int:
    from granflow.bench import format_bench, run_bench

    if args.grains < 10:
        raise UsageError(f"--grains must be >= 10 (got {args.grains})")
    if args.steps < 1 or args.repeats < 1:
        raise UsageError("--steps and --repeats must be >= 1")
    if args.threads < 1:
        raise UsageError(f"--threads must be >= 1 (got {args.threads})")
    if not (0.0 < args.dt <= 0.2):
        raise UsageError(f"--dt (in tau_c) must be in (0, 0.2] (got {args.dt})")
    from granflow.dem.backend import BackendUnavailable

    try:
        res = run_bench(args.grains, args.steps, arch=args.arch, precision=args.precision,
                        threads=args.threads, repeats=args.repeats, warmup=args.warmup,
                        inertial=args.inertial, dt_over_tauc=args.dt, seed=args.seed,
                        tile=args.tile, friction=not args.no_friction, loop=args.loop,
                        progress=None if args.json else _progress)
    except BackendUnavailable as exc:
        raise UsageError(f"--arch {args.arch}: {exc}") from None
    if args.json:
        _emit_json(res)
    else:
        print(format_bench(res))
    return 0


COMMANDS = {"check": _cmd_check, "run": _cmd_run, "info": _cmd_info, "render": _cmd_render,
            "export": _cmd_export, "accuracy": _cmd_accuracy, "fit": _cmd_fit,
            "threshold": _cmd_threshold, "flowcurve": _cmd_flowcurve, "plot": _cmd_plot,
            "bench": _cmd_bench}


def build_parser() -> argparse.ArgumentParser:
    """The parser of every command (:mod:`granflow.cli_parser`), bound to the functions here."""
    return cli_parser.build_parser(__doc__, COMMANDS)


def main(argv=None) -> int:
    import logging

    # zarr reads chunks in asyncio tasks; when one chunk is damaged the read fails, the error
    # is reported in one line, and the sibling tasks left pending are logged at exit by
    # asyncio ("Task was destroyed but it is pending!") -- noise after the real message
    logging.getLogger("asyncio").setLevel(logging.CRITICAL)
    parser = build_parser()
    args = parser.parse_args(argv)
    with _json_stdout(bool(getattr(args, "json", False))):
        return _main(args)


def _main(args) -> int:
    from granflow.spec import SpecError

    try:
        return int(args.func(args) or 0)
    except BrokenPipeError:
        # the reader of our output went away (`granflow run 2>&1 | head`): the run has
        # stopped as on SIGTERM (points checkpointed, workers ended); exit quietly
        try:
            devnull = os.open(os.devnull, os.O_WRONLY)
            os.dup2(devnull, 1)
            os.dup2(devnull, 2)
        except OSError:
            pass
        return 128 + int(getattr(signal, "SIGPIPE", 13))
    except (SpecError, UsageError, ValueError, FileNotFoundError, ConnectionError) as exc:
        # (ConnectionError: a Dask scheduler that does not answer, SchedulerUnreachable)
        print(f"granflow: error: {exc}", file=sys.stderr)
        return 2
    except RuntimeError as exc:
        # (imported here, on the error path only: granflow.dem imports Taichi, which prints
        # its banner on stdout, and the runner package is slow to import)
        from granflow.dem.backend import BackendUnavailable
        from granflow.runner.executors import TaskError

        if isinstance(exc, BackendUnavailable):
            print(f"granflow: error: {exc}", file=sys.stderr)
            return 2
        # a sweep point failed (an EngineError naming the grain and step, say): one line,
        # and how to go on; GRANFLOW_DEBUG=1 shows the traceback
        if not isinstance(exc, TaskError) or os.environ.get("GRANFLOW_DEBUG"):
            raise
        hint = " (the other points are checkpointed: fix the cause, then --resume)" \
            if getattr(args, "func", None) is _cmd_run else ""
        print(f"granflow: error: {exc}{hint}", file=sys.stderr)
        return 1
    except KeyboardInterrupt as exc:
        signum = getattr(exc, "signum", None)      # executors.Stopped: SIGTERM, SIGHUP
        run = getattr(args, "func", None) is _cmd_run
        hint = " (the running points were checkpointed: continue with --resume)" if run else ""
        try:
            if signum:
                print(f"granflow: stopped by {signal.Signals(signum).name}{hint}",
                      file=sys.stderr)
            else:
                print(f"granflow: interrupted{hint}", file=sys.stderr)
        except OSError:
            pass
        return 128 + int(signum or signal.SIGINT)


if __name__ == "__main__":
    sys.exit(main())
