"""One run of a spec: the pipeline that ``granflow run`` and :func:`granflow.api.run` call.

The CLI parses its arguments and prints; the API loads specs and wraps results; both call
:func:`run_spec` (a whole run into a run folder) or :func:`run_point` (one point in memory),
and so do the accuracy studies (:mod:`granflow.runner.accuracy`).  Order of a run: the NGF
results of the spec (:func:`granflow.runner.ngf_job.run_ngf`), the DEM sweep
(:func:`granflow.runner.dem_job.run_dem`) under the run folder's lock, then results.json,
the tables, the figures, report.md and the end-of-run summary.
"""

from __future__ import annotations

import time
from pathlib import Path

from granflow import units
from granflow.dem.backend import BackendUnavailable, ensure
from granflow.plots.ngf import ngf_figures
from granflow.provenance import provenance
from granflow.runner.advice import memory_refusal, run_warnings, silence_engine_warnings
from granflow.runner import dem_job
from granflow.runner.dem_job import (attach_ngf, check_run_folder, figures, point_flags, report,
                                     take_lock)
from granflow.runner.dem_point import PointRun
from granflow.runner.executors import stop_on_signals
from granflow.runner.ngf_job import run_ngf
from granflow.runner.output import check_run_folder_free, overrides_tag, remove_run, write_run
from granflow.runner.runlog import append
from granflow.runner.summary import end_of_run
from granflow.runner.sweep import point_plan, sweep_values
from granflow.scenes import build_scene, configuration
from granflow.scenes.cache import check_cache_usable
from granflow.scenes.options import material_from_spec
from granflow.spec import SpecError, format_spec


def plain_row(row: dict) -> dict:
    """A CSV row of plain values: a nested dict's entries as ``key_subkey`` columns, a short
    list (a bracket) as ``key_0``, ``key_1``, ...; longer lists left out (results.json has
    them)."""
    out = {}
    for k, v in row.items():
        if isinstance(v, dict):
            out.update({f"{k}_{a}": b for a, b in v.items()
                        if not isinstance(b, (list, dict))})
        elif isinstance(v, (list, tuple)):
            if len(v) <= 4 and all(not isinstance(x, (list, dict)) for x in v):
                out.update({f"{k}_{i}": x for i, x in enumerate(v)})
        else:
            out[k] = v
    return out


#: what results.json's numbers are in (granflow/units.py)
RESULT_UNITS = {"length": "d", "stress": "P_wall", "energy": "P_wall d^2",
                "time": units.ENGINE_TIME_UNIT,
                "time_note": f"times (t, steady_start_t, ...) are in {units.ENGINE_TIME_UNIT} "
                             f"= {1 / units.spec_time(1.0):.4f} {units.SPEC_TIME_UNIT}; the "
                             f"spec's durations are in {units.SPEC_TIME_UNIT}",
                "v_tilde": "v_wall / size * sqrt(m / P_wall)"}


def run_point(spec, size: int = 0, value: float | None = None, *, progress=None) -> PointRun:
    """One point of ``spec`` (size index, sweep value; default: the first) run to its end in
    memory (no store): the finished :class:`~granflow.runner.dem_point.PointRun`."""
    if not 0 <= size < len(spec.geometry.sizes):
        raise ValueError(f"size index {size} out of range: geometry.sizes has "
                         f"{len(spec.geometry.sizes)} entries")
    value = sweep_values(spec)[0] if value is None else float(value)
    scene = build_scene(spec, size)
    pr = PointRun(scene, value, point_plan(scene, value, spec))
    while not pr.finished:
        pr.advance(max_chunks=10)
        if progress is not None:
            progress(pr.fraction)
    return pr


def run_spec(spec, ref: dict, out: Path, *, resume: bool = False, workers: int = 1,
             scheduler=None, ngf_only: bool = False, say=None, print_end: bool = False,
             overwrite: bool = False) -> Path:
    """A whole run of ``spec`` into the run folder ``out``: ``granflow run`` and
    :func:`granflow.api.run`.  ``ref``: the spec's file, profile and overrides (what the
    workers reload); ``say``: progress lines; ``print_end``: print the end-of-run summary on
    stdout (the CLI).  A folder that holds a run is refused unless ``resume`` (continue it)
    or ``overwrite`` (remove it first, saying what, once the folder's lock is held)."""
    say = say or (lambda msg: None)
    if resume and overwrite:
        raise ValueError("--resume continues the run in the folder and --overwrite replaces "
                         "it: give one of them")
    check_run_folder_free(out, resume=resume, overwrite=overwrite)
    if not ngf_only:
        refusal = memory_refusal(spec)
        if refusal:
            raise ValueError(refusal)
        check_cache_usable()
    if not ngf_only and spec.run.backend != "cpu":
        check_backend(spec)
    # before any work, reading only: the store is not in use, a resume reuses only points
    # computed from what the spec and engine give now (else one line, nothing written)
    check_run_folder(spec, ref, out, resume=resume and not ngf_only)
    lock = take_lock(out, say)
    try:
        if overwrite:
            remove_run(out, say)
        else:
            # again, now that no other driver can write: one that took the lock, ran and
            # ended between the check above and this lock left its run here (an --ngf-only
            # run, which has no store for run_dem to find, used to be written over)
            check_run_folder_free(out, resume=resume, overwrite=False, locked=True)
        # SIGTERM / SIGHUP stop the run as Ctrl-C does: points checkpoint, workers end
        with stop_on_signals():
            return _run_locked(spec, ref, out, resume=resume, workers=workers,
                               scheduler=scheduler, ngf_only=ngf_only, say=say, lock=lock,
                               print_end=print_end)
    finally:
        lock.release()


def _run_locked(spec, ref, out, *, resume, workers, scheduler, ngf_only, say, lock,
                print_end) -> Path:
    t0 = time.perf_counter()
    say(f"run {spec.experiment.name} ({spec.experiment.config}"
        f"{', profile ' + spec.profile if spec.profile else ''}) -> {out}")
    if not ngf_only:
        for msg in run_warnings(spec, material_from_spec(spec)):
            say(f"warning: {msg}")
        silence_engine_warnings()
    ngf, tables = run_ngf(spec, progress=say)
    results = {"experiment": spec.experiment.name, "config": spec.experiment.config,
               "profile": spec.profile, "overrides": dict(ref.get("overrides") or {}),
               "overrides_tag": overrides_tag(ref.get("overrides")),
               "units": RESULT_UNITS, "spec": spec.to_dict(), "ngf": ngf,
               "software": provenance()}
    figs = ngf_figures(ngf) if spec.output.figures else []
    if not ngf_only:
        dem, _ = dem_job.run_dem(spec, ref, out, resume=resume, workers=workers,
                                 scheduler=scheduler, say=say, lock=lock)
        attach_ngf(dem, ngf)
        results.update(dem)
        tables["points"] = [{k: v for k, v in p.items() if not isinstance(v, (list, dict))}
                            for p in dem["points"]]
        if "mu_I" in dem:
            tables["mu_I"] = dem["mu_I"]
        if "thresholds" in dem:
            tables["thresholds"] = [plain_row(t) for t in dem["thresholds"]]
        if "stress" in dem:
            tables["stress"] = [plain_row(row) for row in dem["stress"]]
        if spec.output.figures:
            figs += figures(spec, dem, ngf if configuration(spec.experiment.config).ngf_config
                                   is not None else None)
    write_run(out, results, tables, figs)
    if not ngf_only:
        (out / "report.md").write_text(report(spec, results, time.perf_counter() - t0,
                                              figures=[name for name, _ in figs]))
    (out / "spec.resolved.toml").write_text(format_spec(spec))
    say(f"done in {time.perf_counter() - t0:.1f} s")
    # the end of the run: on the terminal (granflow run itself) and at the end of run.log
    printed = print_end
    logged = not ngf_only and (out / "run.log").exists()
    if printed or logged:
        lines = end_of_run(results, out, [name for name, _ in figs])
        at = next((i for i, ln in enumerate(lines) if ln.startswith("results:")), len(lines))
        lines[at:at] = point_flags(results)
        if logged:
            append(out / "run.log", "\n# ---- end of run ----\n" + "\n".join(lines))
            lines.append(f"log:     {out}/run.log")
        if printed:
            print("\n".join(lines), flush=True)
    return out


def check_backend(spec) -> None:
    """A backend the machine lacks is a spec error found before anything runs or is written
    (it used to surface as a failed first point, with a traceback)."""
    b = spec.run.backend
    try:
        ensure(b, spec.material.precision, int(spec.run.threads))
    except BackendUnavailable as exc:
        raise SpecError(f'run.backend = "{b}": {exc}', keys=("run.backend",)) from None

