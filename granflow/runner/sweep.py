"""The DEM side of ``granflow run``: plan the sweep, run its points and chains.

Plan: every size of ``geometry.sizes`` times every sweep value (``sweep.v_tilde`` for the
boundary-driven configurations, ``sweep.mu_wall`` for the chute, ``sweep.tan_theta`` for the
inclined plane) is one task, with its cost
(grain-steps) estimated before anything runs.  A task is a small dict -- the spec's file,
profile and overrides, the size index and the value, the store path -- so it can run in this
process, in a worker process or on a Dask worker (:mod:`granflow.runner.executors`).

Each task (:func:`run_task`) builds its point's run (:func:`point_run`: the scene, the packing
from the cache) and runs it as a :class:`granflow.runner.simulation.Simulation` with its
writers attached: the store's group (:class:`granflow.runner.store_writer.PointStoreWriter`:
the last checkpoint restored, one every ``checkpoint_seconds`` of wall time, then the series,
time-averaged profiles and result, and the done mark) and run.log's rows
(:class:`granflow.runner.runlog.RowObserver`).  A task whose point is already done returns
the stored result (nothing is recomputed).

The points' results are reduced to the run's answers by
:func:`granflow.analysis.reduce.reduce_results` (:func:`granflow.runner.dem_job.run_dem`).
"""

from __future__ import annotations

import math

from granflow.analysis.stopping import plateau_found
from granflow.analysis.thresholds import packing_of
from granflow.runner.dem_point import PointRun, plan_steps, warm_floor
from granflow.runner.ramp import run_ramp_task
from granflow.runner.runlog import RowObserver
from granflow.runner.simulation import Simulation
from granflow.runner.store_writer import PointStoreWriter, open_point
from granflow.runner.task import (CHECKPOINT_SECONDS, Superseded,  # noqa: F401
                                  load_task_spec, unflatten_state)
from granflow.scenes import build_scene, configuration
from granflow.store import RunStore


def sweep_values(spec) -> list[float]:
    """The sweep values of a spec (the configuration's sweep key)."""
    return configuration(spec.experiment.config).sweep_values(spec)


def point_id(index: int, value: float) -> str:
    return f"s{index}-{value:.6g}"


def estimate_grains(spec, index: int) -> int:
    """Total grains (free + wall) of a size, from the geometry alone (for the cost estimate)."""
    return configuration(spec.experiment.config).estimate_grains(spec, index)


def estimate_steps(spec, index: int, value: float) -> int:
    """Steps of a point from the spec alone (same rules as plan_steps, nominal geometry)."""
    return configuration(spec.experiment.config).estimate_steps(spec, index, value)


def plan(spec, spec_ref: dict, store_path: str | None) -> list[dict]:
    """The tasks of a spec (sizes x values), each with its cost estimate."""
    tasks = []
    for i, _size in enumerate(spec.geometry.sizes):
        n = estimate_grains(spec, i)
        for v in sweep_values(spec):
            steps = estimate_steps(spec, i, v)
            tasks.append({"id": point_id(i, v), "index": i, "value": v, "spec_ref": spec_ref,
                          "store": store_path, "grains": n, "steps": steps,
                          "cost": float(n) * steps})
    return tasks


def cost_summary(tasks: list[dict], seconds_per_grain_step: float) -> str:
    gs = sum(t["cost"] for t in tasks)
    sec = gs * seconds_per_grain_step
    return (f"{len(tasks)} points, {gs:.3g} grain-steps, about {duration_words(sec)} on one core "
            f"of this machine at {1.0 / seconds_per_grain_step:.3g} grain-steps/s")


def duration_words(sec: float) -> str:
    """A duration as a person says it: 90 s, 25 min, 1.5 h, 3.0 days."""
    if sec < 120:
        return f"{sec:.0f} s"
    if sec < 7200:
        return f"{sec / 60:.0f} min"
    if sec < 2 * 86400:
        return f"{sec / 3600:.1f} h"
    return f"{sec / 86400:.1f} days"


def point_plan(scene, value: float, spec) -> dict:
    """Step counts of a point (:func:`plan_steps`), plus the chute's flowing start."""

    pl = plan_steps(scene, value, spec.run)
    prelude = scene.prelude(value)
    if prelude is not None:
        # the flowing start (section 4.3's protocol): a faster drive, then lowered
        pl["prelude_value"] = prelude[0]
        pl["n_prelude"] = int(round(prelude[1] / scene.dt))
        pl["median_filter"] = int(spec.run.median_filter_width)
    return pl


def warm_plan(pl: dict, fraction: float) -> dict:
    """The plan of a warm-started point: ``fraction`` of the steady phase (whole sampling
    intervals, at least one), the adaptive protocol's warm floors (:func:`warm_floor`), no
    chute prelude (its neighbour's state is the flowing start)."""
    out = warm_floor(pl)
    every = out["every"]
    out["n_steady"] = every * max(1, int(round(fraction * out["n_steady"] / every)))
    out.pop("n_prelude", None)
    out.pop("prelude_value", None)
    return out


def packing_task(task: dict, k: int) -> dict:
    """``task`` (a chute or inclined-plane target) from the prepared packing of seed
    ``experiment.seed + k`` (``sweep.bound_packings``), from the flowing start."""
    out = {key: v for key, v in task.items() if key not in ("warm_from", "keep_final")}
    out.update(id=f"{task['id']}-p{k}", packing=int(k))
    return out


def task_spec(task: dict):
    """The spec a task runs: its spec reference's, with ``experiment.seed`` moved on by the
    task's ``packing`` (:func:`packing_task`)."""
    ref = task["spec_ref"]
    k = packing_of(task)
    if not k:
        return load_task_spec(ref)
    seed = int(load_task_spec(ref).experiment.seed) + k
    return load_task_spec(dict(ref, overrides={**(ref.get("overrides") or {}),
                                               "experiment.seed": seed}))


def run_task(task: dict, warm: dict | None = None, keep_final: bool = False) -> dict:
    """Run (or resume, or just read back) one point; returns its result dict.

    ``warm``: the engine state to start from (a warm-start chain's previous point) instead of
    the prepared packing; ``keep_final`` (or ``task["keep_final"]``): leave the final state as
    the point's checkpoint (a chain's next point starts from it, :func:`final_engine_state`).
    ``task["warm_from"]``: the id of a finished point of the same store whose kept final state
    this point starts from (a bisection target of the chute or the inclined plane continuing
    from the nearest flowing target, :func:`granflow.runner.dem_job.refine_bounds`); if that
    state was not kept, the point starts as a listed one does and its ``warm_start`` says so."""

    kind = task.get("kind", "point")
    if kind == "chain":
        return run_chain(task)
    if kind == "ramp":
        return run_ramp_task(task)
    spec = task_spec(task)
    point = open_point(task, spec, {"index": task["index"], "value": task["value"]})
    if point is not None and point.is_done:
        return point.result
    keep_final = keep_final or bool(task.get("keep_final"))
    warm_from = None
    if warm is None and task.get("warm_from"):
        warm = final_engine_state({"store": task.get("store"), "id": task["warm_from"]}, {})
        warm_from = task["warm_from"] if warm is not None else None
    pr = point_run(spec, task, warm)
    writers = [RowObserver(task)]
    if point is not None:
        writers.append(PointStoreWriter(point, task, spec.output, keep_final=keep_final))
    res = Simulation(pr, task, writers,
                     identity=point_identity(task, spec, warm, warm_from)).run_to_end()
    if point is None and keep_final:
        res["_final_engine"] = pr.eng.state()
    return res


def point_run(spec, task: dict, warm: dict | None) -> PointRun:
    """The run of a point task: its scene (the packing from the cache) at its value, from
    ``warm`` (an engine state) if given, with the warm-started plan (:func:`warm_plan`)."""
    scene = build_scene(spec, task["index"])
    pl = point_plan(scene, task["value"], spec)
    if warm is not None:
        pl = warm_plan(pl, float(spec.run.warm_steady_fraction))
    pr = PointRun(scene, task["value"], pl)
    if warm is not None:
        pr.eng.restore(warm)
        scene.set_value(pr.eng, task["value"])
        pr.eng.wall_sums(reset=True)
    return pr


def point_identity(task: dict, spec, warm, warm_from: str | None) -> dict:
    """What a point's result says of its task: id, size index, the packing it ran from (a
    rerun from another seed), whether it was warm-started and from which point."""
    out = {"id": task["id"], "index": task["index"]}
    if task.get("packing"):
        out["packing"] = int(task["packing"])
        out["seed"] = int(spec.experiment.seed)
    out["warm_start"] = warm is not None
    if warm_from is not None:
        out["warm_from"] = warm_from
    return out


# ---------------------------------------------------------------------- warm-start chains
def warm_estimates(spec, tasks: list[dict]) -> list[dict]:
    """The plan's tasks with the estimates of a warm-start chain: every point but the first
    of its size (the most fluid value) runs ``run.warm_steady_fraction`` of its steady
    window (:func:`warm_plan`), so its estimate is scaled by its steady window's share."""
    conf = configuration(spec.experiment.config)
    r = spec.run
    if conf.gravity_driven:
        steady, average = float(r.steady_time), float(r.average_time)
    else:
        steady = float(r.steady_displacement_over_d)
        average = float(r.average_displacement_over_d)
    share = steady / (steady + average) if steady + average > 0 else 0.0
    keep = 1.0 - share * (1.0 - float(r.warm_steady_fraction))
    out = []
    for i in sorted({t["index"] for t in tasks}):
        pts = sorted((t for t in tasks if t["index"] == i), key=lambda t: -t["value"])
        out.append(pts[0])
        for t in pts[1:]:
            steps = int(t["steps"] * keep)
            out.append(dict(t, steps=steps, cost=float(t["grains"]) * steps))
    return out


def listed_points(spec) -> list[dict]:
    """The points the plan lists, with the estimates their cost is counted at (a warm-start
    chain's: :func:`warm_estimates`); what :func:`granflow.analysis.reduce.run_costs`
    compares the points run with."""
    listed = plan(spec, {}, None)
    return warm_estimates(spec, listed) if spec.run.warm_start else listed


def chain_tasks(tasks: list[dict], adaptive: float | None = None,
                arrest: float | None = None) -> list[dict]:
    """Warm-start continuation (``run.warm_start``): one chain task per size, its points from
    the most fluid value down (largest v_tilde or chute mu_wall), each starting from the
    previous one's final state.  Chains of different sizes run in parallel.

    ``adaptive`` (``sweep.adaptive``: the target error): the chain stops as soon as its
    points resolve the plateau (:func:`granflow.analysis.stopping.plateau_found`); its cost is
    then at most the listed one.  ``arrest`` (the gravity-driven configurations:
    ``run.ekin_arrest``): the chain stops at its first arrested point -- a static packing
    under less gravity stays static, so the lower targets would only repeat the answer; a
    warm-started arrest is first confirmed from the flowing start (:func:`run_chain`)."""
    chains = []
    for i in sorted({t["index"] for t in tasks}):
        pts = sorted((t for t in tasks if t["index"] == i), key=lambda t: -t["value"])
        ch = {"id": f"chain-s{i}", "kind": "chain", "index": i, "chain": pts,
              "value": math.nan, "grains": pts[0]["grains"],
              "steps": sum(t["steps"] for t in pts), "cost": sum(t["cost"] for t in pts)}
        if adaptive is not None:
            ch["adaptive"] = float(adaptive)
        if arrest is not None:
            ch["arrest"] = float(arrest)
            # (each warm target may run again from the flowing start: the estimate is the
            # most it can cost)
            ch["steps"] += sum(t["steps"] for t in pts[1:])
            ch["cost"] += sum(t["cost"] for t in pts[1:])
        chains.append(ch)
    return chains


def final_engine_state(task: dict, result: dict) -> dict | None:
    """The final engine state of a finished point (its kept checkpoint, or the result's)."""
    if "_final_engine" in result:
        return result.pop("_final_engine")
    if not task.get("store"):
        return None

    ck = RunStore.open(task["store"], mode="r").point(task["id"]).read_checkpoint()
    if ck is None or not ck[1].get("final"):
        return None
    return unflatten_state(ck[0])["engine"]


#: the id suffix of a target run again from the flowing start (:func:`confirm_task`)
CONFIRM_SUFFIX = "-flowing-start"


def arrested(res: dict, arrest: float) -> bool:
    """Whether a chute (inclined-plane) target arrested: its filtered <E_kin> below
    ``arrest`` (``run.ekin_arrest``, the lower bound's criterion of section 4.3)."""
    return res.get("ekin_filtered", res.get("ekin", math.inf)) < arrest


def confirm_task(task: dict) -> dict:
    """The same target as ``task`` (a warm-started one that arrested), from the paper's
    flowing start instead (section 4.3: a faster drive, then lowered to the target).

    Why: a warm target starts from its neighbour's final state, a slower flow than the
    flowing start's, and arrest near the threshold is a waiting-time process -- a flow that
    starts slower stops sooner.  An arrest decides a bound (and ends a chain), so it is
    measured as the paper measures it; its final state is kept (a chain goes on from it)."""
    out = {k: v for k, v in task.items() if k != "warm_from"}
    out.update(id=task["id"] + CONFIRM_SUFFIX, keep_final=True)
    return out


def supersede(warm: dict, confirmed: dict) -> None:
    """Mark a warm target's result as replaced by its flowing-start run (both stay in the
    results, for their cost; only the confirmation enters the bounds)."""
    warm["superseded_by"] = confirmed["id"]
    confirmed["confirms"] = warm["id"]


def measured(results: list[dict]) -> list[dict]:
    """The results that enter thresholds, profiles and fits (the superseded ones left out)."""
    return [r for r in results if not r.get("superseded_by")]


def run_chain(task: dict) -> dict:
    """Run a warm-start chain; returns {"kind": "chain", "results": [...]}, in chain order.

    With ``arrest``, a warm-started target that arrests is run again from the flowing start
    (:func:`confirm_task`); the chain stops only if that run arrests too, and otherwise
    goes on from its final state."""

    pts = task["chain"]
    results = []
    warm = None
    stop = "exhausted"
    for k, sub in enumerate(pts):
        sub = dict(sub, progress_span=(k / len(pts), 1.0 / len(pts)))
        for key in ("checkpoint_seconds", "slice_seconds", "lock", "log", "dump_every"):
            if key in task:
                sub[key] = task[key]
        res = run_task(sub, warm=warm, keep_final=True)
        results.append(res)
        if "arrest" in task and warm is not None and arrested(res, task["arrest"]):
            conf = confirm_task(sub)
            first, res = res, run_task(conf, keep_final=True)
            first.pop("_final_engine", None)        # (no store: the chain goes on from res)
            supersede(first, res)
            results.append(res)
            sub = conf
        warm = final_engine_state(sub, res)
        if "arrest" in task and arrested(res, task["arrest"]):
            if k + 1 < len(pts):
                res["chain_stopped"] = ("arrested: the lower targets "
                                        + ", ".join(f"{p['value']:g}" for p in pts[k + 1:])
                                        + " were not run (a static packing stays static "
                                          "under less gravity)")
            break
        if "adaptive" in task:
            done, _ = plateau_found([r["v_tilde"] for r in results],
                                    [r["mu_wall"] for r in results],
                                    [r["mu_wall_err"] for r in results], task["adaptive"])
            if done:
                stop = "plateau"
                break
    for r in results:
        if "adaptive" in task:
            r["sweep_stopped"] = stop     # "plateau": resolved; "exhausted": the list ran out
    return {"kind": "chain", "id": task["id"], "results": results}


def flatten_results(results: list) -> tuple[list[dict], list[dict]]:
    """(point results, ramp results) from run_tasks output (chains unpacked)."""
    points, ramps = [], []
    for r in results:
        if r.get("kind") == "chain":
            points.extend(r["results"])
        elif r.get("kind") == "ramp":
            ramps.append(r)
        else:
            points.append(r)
    return points, ramps
