"""``granflow run``: a spec in, a run folder out (the DEM sweep, the NGF overlays, figures).

Layout of a run folder (``runs/<name>[-<profile>]``)::
    store.zarr/          the run store: one group per point (series, profiles, snapshots,
                         checkpoints, result) -- survives interruption, ``--resume`` continues
    results.json         every number below, for scripts ("mu_I", "flow_curves",
                         "thresholds", "points", "ngf")
    report.md            a short human summary with the figures
    *.csv, *.png         tables and the paper's figures (from results only)

The DEM points run through :func:`granflow.runner.executors.run_tasks` (this process, local
worker processes, or a Dask cluster); each point checkpoints itself into the store, so a run
interrupted by Ctrl-C, SIGTERM or a dead worker continues where it stopped.
"""

from __future__ import annotations

import heapq
import os
import tomllib
from pathlib import Path

import numpy as np

from granflow.analysis.reduce import measured, reduce_results
from granflow.analysis.steadiness import PRESSURE_TOLERANCE
from granflow.analysis.thresholds import chute_bounds, deciding_targets, refine_targets
from granflow.plots import dem as P
from granflow.plots.stress import plot_stress_ramps
from granflow.provenance import provenance
from granflow.runner.dem_point import SECONDS_PER_GRAIN_STEP
from granflow.runner.executors import run_tasks
from granflow.runner.output import RunFolderTaken, taken_message
from granflow.runner.progress import Progress
from granflow.runner.ramp import plan_ramps
from granflow.runner.resume import check_resume, repair_store, stored_tasks
from granflow.runner.runlog import LOG_NAME, write_header
from granflow.runner.summary import point_table, report_table, size_name
from granflow.runner.sweep import (arrested, chain_tasks, confirm_task, cost_summary,
                                   duration_words, flatten_results, listed_points,
                                   packing_task, plan, point_id, run_task, supersede,
                                   warm_estimates)
from granflow.scenes import configuration
from granflow.spec import format_spec, load_spec
from granflow.store import RunStore
from granflow.store.lock import acquire, check_free


def store_path_of(out_dir) -> Path:
    """The run store of a run folder, absolute (Dask workers open it by this path)."""
    return Path(out_dir).resolve() / "store.zarr"


def plan_tasks(spec, spec_ref: dict, store_path) -> list[dict]:
    """Every task of a run: the points (warm-start chains with ``run.warm_start``) and the
    stress ramps."""

    point_tasks = plan(spec, spec_ref, str(store_path))
    bounds = configuration(spec.experiment.config).thresholds == "bounds"
    if spec.sweep.adaptive:
        tasks = chain_tasks(point_tasks, adaptive=float(spec.sweep.target_error))
    elif spec.run.warm_start:
        tasks = chain_tasks(warm_estimates(spec, point_tasks),
                            arrest=float(spec.run.ekin_arrest) if bounds else None)
    else:
        tasks = list(point_tasks)
    return tasks + plan_ramps(spec, spec_ref, str(store_path))


def run_cost(spec, tasks: list[dict]) -> str:
    """The cost line of a run's tasks (run.log, the terminal, ``granflow check --cost``)."""
    adaptive = bool(spec.run.adaptive or spec.sweep.adaptive)
    return (("at most (an adaptive protocol stops earlier): " if adaptive else "")
            + cost_summary(tasks, SECONDS_PER_GRAIN_STEP))


def check_run_folder(spec, spec_ref: dict, out_dir, *, resume: bool) -> None:
    """Before any work, reading only: the run folder's store is not in use by another
    ``granflow run`` (StoreLocked naming it), and a resume reuses only points computed from
    what the spec and engine give now (ResumeRefused naming the keys)."""

    store_path = store_path_of(out_dir)
    check_free(store_path)
    if resume and store_path.exists():
        check_resume(spec.to_dict(), plan_tasks(spec, spec_ref, store_path), store_path,
                     folder=Path(out_dir))


def take_lock(out_dir, say):
    """The store lock of a run folder (granflow.store.lock), saying so when a stale one of a
    process that no longer runs is taken over."""

    lock = acquire(store_path_of(out_dir))
    h = lock.taken_over
    if h:
        say(f"took over the store lock {lock.path}: its holder (pid {h.get('pid')} on host "
            f"{h.get('host')}, since {h.get('since')}) no longer runs")
    return lock


def run_dem(spec, spec_ref: dict, out_dir: Path, *, resume: bool = False, workers: int = 0,
            scheduler: str | None = None, say=print, checkpoint_seconds: float | None = None,
            lock=None):
    """Run every DEM point of ``spec`` into ``out_dir/store.zarr``; returns (reduced, results).

    ``lock``: the store lock the caller holds (:func:`take_lock`); without one, run_dem takes
    it (and checks the store as :func:`check_run_folder` does) and releases it at the end."""
    if lock is None:
        check_run_folder(spec, spec_ref, out_dir, resume=resume)
        lock = take_lock(out_dir, say)
        try:
            return run_dem(spec, spec_ref, out_dir, resume=resume, workers=workers,
                           scheduler=scheduler, say=say, checkpoint_seconds=checkpoint_seconds,
                           lock=lock)
        finally:
            lock.release()

    out_dir = Path(out_dir)
    store_path = store_path_of(out_dir)
    if not resume and (store_path.exists() or (out_dir / "dumps").exists()):
        # (run_spec refuses such a folder, or empties it for --overwrite, before this)
        raise RunFolderTaken(taken_message(out_dir, "a run store"))
    out_dir.mkdir(parents=True, exist_ok=True)

    tasks = plan_tasks(spec, spec_ref, store_path)
    point_tasks = [t for t in stored_tasks(tasks) if t.get("kind") != "ramp"]
    if store_path.exists():
        # (checked before the lock was taken; again now that no other driver can write)
        check_resume(spec.to_dict(), tasks, store_path, folder=out_dir)
        RunStore.open(str(store_path), mode="a")
        repair_store(store_path, tasks, say)
    else:
        RunStore.create(str(store_path), spec.to_dict(), provenance())
    log = out_dir / LOG_NAME
    for t in tasks + stored_tasks(tasks):
        t["lock"] = lock.token
        t["log"] = str(log.resolve())
        t["dump_every"] = int(spec.output.dump_every)
    workers = resolved_workers(tasks, workers, scheduler)
    if checkpoint_seconds is not None:
        for t in tasks:
            t["checkpoint_seconds"] = checkpoint_seconds
    adaptive = bool(spec.run.adaptive or spec.sweep.adaptive)
    cost = run_cost(spec, tasks)

    write_header(log, spec_text=format_spec(spec), provenance=provenance(), cost=cost,
                 tasks=stored_tasks(tasks), workers=workers, scheduler=scheduler,
                 resume=resume)
    say(f"cost{',' if adaptive else ':'} {cost}")
    say(f"log: {log} (tail -f to follow the points)")
    prog = Progress(tasks)
    raw = run_tasks(run_task, tasks, scheduler=scheduler, workers=workers, progress=prog)
    results, ramps = flatten_results(raw)
    if configuration(spec.experiment.config).thresholds == "bounds" and spec.sweep.refine_bounds:
        results = _refine_chute(spec, spec_ref, str(store_path), point_tasks, results, run_tasks,
                                scheduler, workers, say, refine_targets, checkpoint_seconds)
    if configuration(spec.experiment.config).thresholds == "bounds" and \
            int(spec.sweep.bound_packings or 1) > 1:
        results = _more_packings(spec, point_tasks, results, run_tasks, scheduler, workers, say,
                                 checkpoint_seconds)
    reduced = reduce_results(spec, results, listed_points(spec), ramps)
    say(prog.table([_row(spec, r) for r in results],
                   ["point", "size", "value", "mu_wall", "+-", "steps", "s"]))
    if ramps:
        say(prog.table([_ramp_row(r) for r in ramps],
                       ["ramp", "size", "steps held", "flowing at", "threshold", "s"]))
    return reduced, results


#: a run whose estimated wall time with the workers at hand exceeds this (seconds) says what
#: it is and the faster ways before it starts, and asks on a terminal (``granflow run``;
#: ``--yes`` skips the question); the environment variable GRANFLOW_LONG_RUN_SECONDS
#: overrides it
LONG_RUN_SECONDS = 3600.0

#: what the usual profiles of experiments/*.toml are, for the long-run notice
PROFILE_WORDS = {"quick": "the reduced profile (smaller cells or shorter windows; the "
                          "annulus's is the demo)",
                 "paper1": "the paper-size check: one paper-size cell, shorter windows "
                           "(docs/validation.md)",
                 "paper_sizes": "the size series in the paper's cells (docs/validation.md)"}


def wall_estimate(tasks: list, workers: int) -> float:
    """Seconds of wall time of ``tasks`` at the engine's bench speed, shared out over
    ``workers`` processes (longest first, each to the least loaded process; a task --
    a point, a warm-start chain, a ramp -- runs in one process)."""

    loads = [0.0] * max(1, int(workers))
    for c in sorted((float(t.get("cost", 0.0)) for t in tasks), reverse=True):
        heapq.heappush(loads, heapq.heappop(loads) + c * SECONDS_PER_GRAIN_STEP)
    return max(loads)


def long_run_threshold() -> float:
    env = os.environ.get("GRANFLOW_LONG_RUN_SECONDS")
    try:
        return float(env) if env else LONG_RUN_SECONDS
    except ValueError:
        return LONG_RUN_SECONDS


def _paper_spec(spec) -> bool:
    """Is the spec one of granflow's own experiments/*.toml (which follow the paper)?"""
    src = getattr(spec, "source", None)
    if not src:
        return False
    root = Path(__file__).resolve().parents[2] / "experiments"
    try:
        return Path(src).resolve().parent == root
    except OSError:
        return False


def _profiles_of(spec) -> list[str]:
    try:
        with open(spec.source, "rb") as fh:
            return list((tomllib.load(fh).get("profiles") or {}))
    except (OSError, TypeError, ValueError):
        return []


def long_run_notice(spec, spec_ref: dict, workers: int | None) -> list[str]:
    """What a run is, when it is long (its estimate with the local workers it will use is
    over :func:`long_run_threshold`), and the faster ways; [] for a shorter run.  Plans from
    the spec alone: nothing is prepared or written."""

    tasks = plan_tasks(spec, spec_ref, None)
    if not tasks:
        return []
    k = resolved_workers(tasks, workers, None)
    sec = wall_estimate(tasks, k)
    if sec <= long_run_threshold():
        return []

    cfg = spec.experiment.config
    units_ = stored_tasks(tasks)
    n_ramps = sum(1 for t in units_ if t.get("kind") == "ramp")
    sizes = ", ".join(f"{s:g}" for s in spec.geometry.sizes)
    grains = max(int(t.get("grains", 0)) for t in units_)
    name = spec_ref.get("path") or str(spec.source)
    try:
        shown = str(Path(name).resolve().relative_to(Path.cwd()))
    except ValueError:
        shown = str(name)
    if spec.profile:
        what = f"{shown} with --profile {spec.profile}"
    elif _paper_spec(spec):
        what = f"{shown} as written (no --profile): the paper's full protocol"
    else:
        what = f"{shown} as written (no --profile): the spec's full protocol"
    if spec_ref.get("overrides"):
        what += " with " + ", ".join(f"--set {k}={v}" for k, v in spec_ref["overrides"].items())
    one_core = sum(float(t["cost"]) for t in tasks) * SECONDS_PER_GRAIN_STEP
    lines = [f"warning: this run is long: about {duration_words(sec)} with {k} worker "
             f"process{'es' if k > 1 else ''} ({duration_words(one_core)} on one core).",
             f"  It is {what}:",
             f"  {spec.experiment.description}",
             f"  {len(units_) - n_ramps} DEM points"
             f"{f' and {n_ramps} stress ramps' if n_ramps else ''}"
             f" at {size_name(cfg)} = {sizes}, up to {grains} grains, "
             f"{sum(float(t['cost']) for t in tasks):.3g} grain-steps "
             f"(at the engine's {1.0 / SECONDS_PER_GRAIN_STEP:.3g} grain-steps/s per core, "
             f"docs/performance.md).",
             "  Faster ways:"]

    prog = "granflow run " + shown
    for p in _profiles_of(spec):
        if p == spec.profile:
            continue
        try:
            other = load_spec(spec.source, profile=p)
        except Exception:   # (a profile that does not load is the check's to report)
            continue
        ts = plan_tasks(other, {"path": str(spec.source), "profile": p}, None)
        if not ts:
            continue
        kp = resolved_workers(ts, workers, None)
        sp = wall_estimate(ts, kp)
        if sp >= sec:
            continue
        lines.append(f"    {prog} --profile {p}   about {duration_words(sp)} with {kp} worker"
                     f"{'s' if kp > 1 else ''}: {PROFILE_WORDS.get(p, f'its [profiles.{p}]')}")
    lines.append(f"    {prog} --scheduler tcp://HOST:8786   the same run on a Dask "
                 f"cluster, its points in parallel (docs/cluster.md)")
    return lines


def resolved_workers(tasks: list, workers: int | None, scheduler) -> int | None:
    """The local worker processes a run uses: ``--workers``, or one process per core (the
    engine's time loop is serial), at most one per task; None on a Dask cluster."""
    if scheduler is not None:
        return None
    if not workers:
        return max(1, min(os.cpu_count() or 1, len(tasks)))
    return int(workers)


def _ramp_row(r):
    held = r["steps_held"]
    flows = ", ".join(f"{h['mu_applied']:g}" for h in held if h["flowing"]) or "-"
    thr = "n/a" if r["mu_threshold"] is None else \
        f"{r['mu_threshold']:.3f} +- {r['mu_threshold_err']:.3f}"
    return [r["id"], f"{r['size']:g}", str(len(held)), flows, thr, f"{r['seconds']:.0f}"]


def _row(spec, r):
    return [r["id"], f"{r['size']:g}", f"{r['value']:.4g}", f"{r['mu_wall']:.4f}",
            f"{r['mu_wall_err']:.4f}", f"{r['steps']:.3g}", f"{r['seconds']:.0f}"]


def _nearest_flowing(results: list[dict], index: int, mu: float, flow: float) -> str | None:
    """The id of the flowing point (mean E_kin >= ``flow``) of size ``index`` with the
    smallest value above ``mu``, or None."""
    above = [r for r in results if r["index"] == index and r["value"] > mu
             and r.get("ekin", 0.0) >= flow]
    return min(above, key=lambda r: r["value"])["id"] if above else None


def _refine_chute(spec, spec_ref, store_path, tasks, results, run_tasks, scheduler, workers,
                  say, refine_targets, checkpoint_seconds, rounds: int = 3):
    """Bisect the bounds of the gravity-driven configurations (``sweep.refine_bounds``).
    With ``run.warm_start`` each new target continues from the final state of the nearest
    flowing target above it (no flowing start, run.warm_steady_fraction of the steady phase)
    instead of starting over from the prepared packing; one that arrests is run again from
    the flowing start (:func:`granflow.runner.sweep.confirm_task`), and that run is the one
    the bounds and the next round use."""

    # (targets at or above the flowing start's value would not start below it)
    start = configuration(spec.experiment.config).prelude_value
    arrest = float(spec.run.ekin_arrest)
    for _ in range(rounds):
        bounds = chute_bounds(spec, measured(results))
        new = []
        for i, b in enumerate(bounds):
            for mu in refine_targets(b, spec.run.ekin_flow, spec.run.ekin_arrest):
                pid = point_id(i, mu)
                if any(t["id"] == pid for t in tasks) or mu >= start:
                    continue
                base = next(t for t in tasks if t["index"] == i)
                t = dict(base, id=pid, value=mu)
                if spec.run.warm_start:
                    src = _nearest_flowing(measured(results), i, mu,
                                           float(spec.run.ekin_flow))
                    if src is not None:
                        t.update(warm_from=src, keep_final=True)
                if checkpoint_seconds is not None:
                    t["checkpoint_seconds"] = checkpoint_seconds
                new.append(t)
        if not new:
            break
        say(f"{spec.experiment.config}: refining the bounds with {len(new)} more points")
        tasks = tasks + new
        got = run_tasks(run_task, new, scheduler=scheduler, workers=workers,
                        progress=Progress(new))
        # a warm target that arrested is run again from the flowing start (confirm_task)
        redo = [(t, r) for t, r in zip(new, got)
                if r.get("warm_from") and arrested(r, arrest)]
        if redo:
            again = [confirm_task(t) for t, _ in redo]
            say(f"{spec.experiment.config}: {len(again)} warm-started target(s) arrested; "
                "running them again from the flowing start")
            tasks = tasks + again
            confirmed = run_tasks(run_task, again, scheduler=scheduler, workers=workers,
                                  progress=Progress(again))
            for (_, r), c in zip(redo, confirmed):
                supersede(r, c)
            got = got + confirmed
        results = results + got
    return results


def _more_packings(spec, tasks, results, run_tasks, scheduler, workers, say,
                   checkpoint_seconds):
    """``sweep.bound_packings``: run each size's deciding targets
    (:func:`granflow.analysis.thresholds.deciding_targets`) again from packings 1 .. n-1
    (:func:`granflow.runner.sweep.packing_task`), all in parallel; the bounds then pool the
    packings (:func:`granflow.analysis.thresholds.chute_bounds`)."""
    n = int(spec.sweep.bound_packings)
    new = []
    for i, b in enumerate(chute_bounds(spec, measured(results))):
        base = next(t for t in tasks if t["index"] == i)
        for mu in deciding_targets(b):
            t = dict(base, id=point_id(i, mu), value=mu)
            for k in range(1, n):
                p = packing_task(t, k)
                if checkpoint_seconds is not None:
                    p["checkpoint_seconds"] = checkpoint_seconds
                new.append(p)
    if not new:
        return results
    say(f"{spec.experiment.config}: {len(new)} more runs of the targets that decide the bounds, "
        f"from {n - 1} further packing(s) (sweep.bound_packings = {n})")
    got = run_tasks(run_task, new, scheduler=scheduler, workers=workers, progress=Progress(new))
    return results + got


def figures(spec, dem: dict, ngf: dict | None) -> list:
    """(filename, draw(path)) pairs for the DEM results."""

    cfg = spec.experiment.config
    conf = configuration(cfg)
    figs = []
    if conf.mu_I:
        figs.append(("fig1b_mu_I.png",
                     lambda p: P.plot_fig1b(dem["mu_I"], p, spec.ngf.mu_s, spec.ngf.b)))
    if conf.thresholds == "plateau":
        figs.append(("dem_flowcurves.png",
                     lambda p: P.plot_dem_flowcurves(cfg, dem["flow_curves"], ngf, p,
                                                     dem.get("ngf_cell"))))
    if conf.thresholds is not None:
        figs.append(("dem_locus.png",
                     lambda p: P.plot_dem_locus(cfg, dem["thresholds"], ngf, p)))
    if dem.get("profiles"):
        prof = [dict(p) for p in dem["profiles"]]
        # the NGF profile of the cell as simulated, at the DEM point's own speed
        by_size = {float(c["size"]): c.get("profile") for c in dem.get("ngf_cell", [])}
        slip = {p["id"]: p.get("walls", {}) for p in dem["points"] if "id" in p}
        ngf_first = {p["id"]: p.get("ngf_cell_v_first_over_v_wall")
                     for p in dem["points"] if "id" in p}
        for p in prof:
            n = by_size.get(float(p["size"]))
            if n is not None:
                p["ngf_x"], p["ngf_v"] = n["x"], n["v"]
            w = slip.get(p.get("point"), {})
            p["v_first"] = w.get("v_first_top_over_v_wall", w.get("v_first_over_v_wall"))
            p["ngf_v_first"] = ngf_first.get(p.get("point"))
        figs.append(("dem_profiles.png", lambda p, prof=prof: P.plot_dem_profiles(cfg, prof, p)))

    figs += fields_figures(spec, dem)
    if dem.get("stress"):
        figs.append(("stress_ramps.png",
                     lambda p: plot_stress_ramps(cfg, dem["ramps"], dem["stress"],
                                                 dem.get("flow_curves"), p)))
    if conf.gravity_driven:
        figs.append((f"{cfg}_ekin.png",
                     lambda p: P.plot_chute_energy(dem["points"], p, spec.run.ekin_flow,
                                                   spec.run.ekin_arrest, config=cfg)))
    figs += conf.figures(spec, dem)
    return figs


def fields_figures(spec, dem: dict) -> list:
    """(filename, draw(path)) pairs of the fields figures (granflow.plots.fields)."""
    fl = dem.get("fields")
    if not fl or not fl.get("points"):
        return []
    from granflow.plots import fields as F

    cfg = spec.experiment.config
    return [("fields_g.png", lambda p: F.plot_fluidity(cfg, fl, p)),
            ("fields_F_phi.png", lambda p: F.plot_F_phi(fl, p, config=cfg)),
            ("fields_mu_I.png", lambda p: F.plot_local_mu_I(fl, p, spec.ngf.mu_s, spec.ngf.b,
                                                            config=cfg))]


def report(spec, dem: dict, seconds: float, figures: list[str] | None = None) -> str:
    """report.md: what ran, the headline numbers, the figures (``figures``: the files the run
    drew; every one is embedded, the flow curves and profiles first)."""
    cfg = spec.experiment.config
    sizes = ", ".join(f"{s:g}" for s in spec.geometry.sizes)
    n_ramps = len(dem.get("ramps") or [])
    lines = [f"# {spec.experiment.name} ({cfg}{', profile ' + spec.profile if spec.profile else ''})",
             "", f"As run: {size_name(cfg)} = {sizes}; {len(dem['points'])} DEM "
             f"points{f' and {n_ramps} stress ramps' if n_ramps else ''}, "
             f"{sum(p.get('seconds', 0.0) for p in dem['points']):.0f} s of point wall time "
             f"(this call: {seconds:.0f} s). The spec's description: "
             f"{spec.experiment.description}.", ""]
    if dem.get("overrides"):
        lines += ["Entries set on the command line (`--set`, after the profile): "
                  + ", ".join(f"`{k} = {v!r}`" for k, v in dem["overrides"].items()) + ".", ""]
    if "mu_I" in dem:
        lines += ["| I | mu | +- | fit 0.272 + 1.168 I |", "|---|---|---|---|"]
        for p in dem["mu_I"]:
            lines.append(f"| {p['I']:.4f} | {p['mu']:.4f} | {p['mu_err']:.4f} | "
                         f"{spec.ngf.mu_s + spec.ngf.b * p['I']:.4f} |")
        lines += ["", "![Fig. 1b](fig1b_mu_I.png)", ""]
    if "thresholds" in dem:
        lines += report_table(dem)
        # the main comparison first: the flow curves against NGF's, the profiles, the locus
        main = [(n, f) for n, f in (("flow curves", "dem_flowcurves.png"),
                                    ("profiles", "dem_profiles.png"),
                                    ("locus", "dem_locus.png"))
                if figures is None or f in figures]
        lines += [" ".join(f"![{n}]({f})" for n, f in main), ""]
    lines += with_pressure_column(point_table(dem), dem)
    if dem.get("stress"):
        lines += ["Stress-controlled ramps (docs/stress.md): thresholds bracketed by the held "
                  "steps; the rate-controlled plateau of the same size for comparison.", "",
                  "| size | cessation (down) | start-up (up) | hysteresis | rate plateau |",
                  "|---|---|---|---|---|"]
        for s in dem["stress"]:
            hy, rp = s.get("hysteresis"), s.get("rate_plateau")
            hys = "n/a" if hy is None else f"{hy:+.3f} +- {s['hysteresis_err']:.3f}"
            lines.append(f"| {s['size']:g} | {_bracket(s.get('cessation'))} | "
                         f"{_bracket(s.get('startup'))} | {hys} | "
                         f"{'n/a' if rp is None else f'{rp:.3f}'} |")
        lines += ["", "![ramps](stress_ramps.png)", ""]
    lines += configuration(cfg).report_lines(spec, dem)
    if dem.get("fields", {}).get("points"):
        lines += _fields_report(dem)
    text = "\n".join(lines)
    rest = [f for f in (figures or []) if f.endswith(".png") and f"({f})" not in text]
    if rest:
        lines += ["## The other figures", "", " ".join(f"![{f[:-4]}]({f})" for f in rest), ""]
    return "\n".join(lines) + "\n"


def pressure_cell(p: dict) -> str:
    """P_meas against P_wall and the steady checks of one point, for report.md."""
    dev = p.get("P_meas_rel_dev")
    if dev is None or not np.isfinite(dev):
        text = "n/a"
    else:
        text = f"{p.get('P_meas', float('nan')):.3f} ({100 * dev:+.1f} %)"
        if p.get("pressure_off"):
            text += " **off**"
    bad = [k for k, ok in (p.get("steady_checks") or {}).items() if not ok]
    if bad:
        text += " (not steady: " + ", ".join(bad) + ")"
    return text


def with_pressure_column(table: list[str], dem: dict) -> list[str]:
    """report.md's point table (granflow.runner.summary.point_table) with a column for the
    measured wall pressure P_meas against its target P_wall (the relative deviation, **off**
    beyond analysis.steadiness.PRESSURE_TOLERANCE) and which steady checks failed (mu_wall, P_meas,
    gap)."""

    by_id = {p.get("id"): p for p in dem.get("points") or []}
    out = []
    for line in table:
        if line.startswith("| point |"):
            line += " P_meas (off P_wall by) |"
        elif line.startswith("|---"):
            line += "---|"
        elif line.startswith("| "):
            pid = line.split("|")[1].strip()
            line += f" {pressure_cell(by_id.get(pid, {}))} |"
        elif line.startswith("Points (") and by_id:
            line += (f" P_meas: the measured pressure on the servo wall, against its target "
                     f"P_wall; **off** when more than {PRESSURE_TOLERANCE:.0%} away. steady: "
                     f"mu_wall, P_meas and the gap all stationary over the averaging window.")
        out.append(line)
    return out


def point_flags(results: dict) -> list[str]:
    """End-of-run lines naming the points whose pressure is off its target or that are not
    steady (granflow run prints them after the table)."""

    pts = results.get("points") or []
    off = [p for p in pts if p.get("pressure_off")]
    unsteady = [p for p in pts if p.get("steady") is False]
    lines = []
    if off:
        lines.append(f"{len(off)} point(s) with P_meas more than {PRESSURE_TOLERANCE:.0%} off "
                     "P_wall: " + ", ".join(f"{p.get('id')} ({100 * p['P_meas_rel_dev']:+.0f} %)"
                                            for p in off))
    redone = [p for p in pts if p.get("superseded_by")]
    if redone:
        by_id = {p.get("id"): p for p in pts}
        lines.append(f"{len(redone)} warm-started target(s) arrested and were run again from "
                     "the flowing start (only that run enters the bounds): "
                     + ", ".join(f"{p['value']:g} (<E_kin> then "
                                 f"{by_id.get(p['superseded_by'], {}).get('ekin', float('nan')):.2g})"
                                 for p in redone))
    if unsteady:
        def which(p):
            bad = [k for k, ok in (p.get("steady_checks") or {}).items() if not ok]
            return ", ".join(bad) or "mu_wall"

        lines.append(f"{len(unsteady)} point(s) not steady over the averaging window: "
                     + ", ".join(f"{p.get('id')} ({which(p)})" for p in unsteady))
    return lines


def _fields_report(dem: dict) -> list[str]:
    """Per point: coordination, sliding fraction, delta_v and local I, mu (docs/fields.md)."""
    def f(x, spec=".3g"):
        return "n/a" if x is None or (isinstance(x, float) and not np.isfinite(x)) \
            else format(x, spec)

    lines = ["Fields of the NGF model (docs/fields.md): coordination Z (contacts per free "
             "grain, rattlers counted), fraction of contacts at the Coulomb limit, velocity "
             "fluctuation delta_v (sqrt(P/rho_s)), local I and mu of the central bins.", "",
             "| point | Z | sliding | delta_v | I_local | mu_local |", "|---|---|---|---|---|---|"]
    for p in sorted(dem["points"], key=lambda p: (p["size"], p["value"])):
        lines.append(f"| {p.get('id', '')} | {f(p.get('coordination'))} | "
                     f"{f(p.get('sliding_fraction'))} | {f(p.get('delta_v'))} | "
                     f"{f(p.get('I_local'))} | {f(p.get('mu_local'))} |")
    F = dem["fields"].get("F_phi") or {}
    if F.get("F0") is not None and np.isfinite(F.get("F0", np.nan)):
        lines += ["", f"Kinematic fluidity ratio F(phi) = g d / delta_v ~ {F['F0']:.3g} "
                  f"{F['F1']:+.3g} phi (rms scatter {F.get('rel_rms', np.nan):.0%})."]
    return lines + ["", "![g](fields_g.png) ![F](fields_F_phi.png) ![mu(I)](fields_mu_I.png)", ""]


def _bracket(b) -> str:
    """[lo, hi] of a ramp threshold; an open side (no such step seen) as < or >."""
    if b is None:
        return "n/a"
    lo = "<" if b[0] is None else f"{b[0]:.3f}"
    hi = ">" if b[1] is None else f"{b[1]:.3f}"
    return f"[{lo}, {hi}]"


def attach_ngf(dem: dict, ngf: dict | None) -> None:
    """Add the NGF analytic threshold of each size to the DEM thresholds."""
    if not ngf or "thresholds" not in dem:
        return
    by_size = {float(t["size"]): t["mu_wall"] for t in ngf.get("thresholds", [])}
    for t in dem["thresholds"]:
        t["ngf_mu_wall"] = by_size.get(float(t["size"]))
