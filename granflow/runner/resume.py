"""What a resume may reuse: the inputs each stored point depends on, checked before a resume.

A point of the run store is worth reusing only if it was computed from the inputs the spec
gives now.  Each point records, when it is created (:func:`dependency_record`, stored by
:meth:`granflow.store.RunStore.point` as the point's ``depends``):

* ``spec``: the resolved spec entries it depends on (:func:`point_dependencies`), as flat
  ``{"section.key": value}``.  Which keys count is the schema's ``resume`` scope of each key
  (:data:`granflow.spec.schema.RESUME_SCOPE`): every "point" key, the point's own entry of
  the "size" keys (``geometry.sizes[i]``), its own sweep value (and with ``run.warm_start``
  the values before it in its chain), and for stress ramps the "ramp" keys;
* ``spec_sha256``: a hash of those entries;
* ``engine_sha256``: a hash of the source a point's bits pass through (:data:`ENGINE_SOURCES`:
  the engine, units, scenes, measure, the point protocol; read as bytes).

:func:`check_resume` compares the record of every stored point the new plan would reuse with
what the spec gives now and raises :class:`ResumeRefused` -- one line naming each differing
key with its old and new value and the two ways on -- before anything is written; so does a
finished point whose result (or kept final checkpoint) no longer matches the digest written
when it was done (:func:`changed_finished`).
:func:`repair_store` then reads back what the resume keeps and restarts what is damaged
(:meth:`granflow.store.PointStore.latest_good_checkpoint`), saying so in one line each.
"""

from __future__ import annotations

import hashlib
import json
import math
from pathlib import Path
from typing import Any, Callable

import granflow
from granflow.scenes import configuration
from granflow.spec.schema import SECTIONS
from granflow.spec.toml_writer import format_value
from granflow.store import RunStore
from granflow.store.runstore import StoreMismatchError


__all__ = ["ResumeRefused", "check_resume", "dependency_record", "engine_source_hash",
           "point_dependencies", "repair_store", "ENGINE_SOURCES"]

#: the source a point's bits pass through, whose hash each point records (package-relative
#: globs): the engine, the units, the scenes (packings, drives), the sampler and the point
#: protocol with its stopping rules -- an edit of any of them can change a resumed point
#: (the engine alone let a changed adaptive stopping rule resume a point it had begun)
ENGINE_SOURCES = ("dem/*.py", "units.py", "scenes/**/*.py", "measure/*.py",
                  "runner/dem_point.py", "runner/ramp.py", "analysis/stopping.py",
                  "analysis/steadiness.py")
#: how a refusal names them
SOURCES_NAMED = "granflow/dem, units, scenes, measure, the point protocol"

_MISSING = object()

#: spec keys added after stores with per-point records existed, with the value that is the
#: behaviour of the code before them: a point recorded without the key was computed with it
#: (a new key whose default changes what a point computes must not be listed here)
ADDED_KEYS = {"run.adaptive": False, "run.target_error": 0.0, "run.adaptive_min_fraction": 0.1,
              "sweep.adaptive": False, "sweep.target_error": 0.01}


class ResumeRefused(StoreMismatchError):
    """``--resume`` of a store whose points were computed from other inputs."""


_engine_hash: str | None = None


def engine_source_hash() -> str:
    """SHA-256 of the point sources (:data:`ENGINE_SOURCES`: package-relative names and bytes),
    once per process."""
    global _engine_hash
    if _engine_hash is None:
        root = Path(granflow.__file__).resolve().parent
        h = hashlib.sha256()
        files = sorted({f for g in ENGINE_SOURCES for f in root.glob(g)})
        for f in files:
            h.update(f.relative_to(root).as_posix().encode() + b"\0")
            h.update(f.read_bytes())
            h.update(b"\0")
        _engine_hash = h.hexdigest()
    return _engine_hash


def _sweep_key(config: str) -> str:
    """The spec key of a configuration's sweep values (the scene table's)."""
    try:
        return "sweep." + configuration(config).spec.sweep
    except ValueError:
        return "sweep.v_tilde"


def point_dependencies(spec: dict, task: dict) -> dict[str, Any]:
    """The resolved spec entries the point (or ramp) ``task`` depends on, flat
    ``{"section.key": value}`` (see the module docstring).  ``spec``: ``Spec.to_dict()``, or
    the spec a store holds."""

    kind = task.get("kind") or "point"
    i = int(task["index"])
    cfg = spec.get("experiment", {}).get("config")
    out: dict[str, Any] = {}
    for sec in SECTIONS:
        table = spec.get(sec.name, {})
        for f in sec.fields:
            key = f"{sec.name}.{f.name}"
            v = table.get(f.name, _MISSING)
            if f.resume == "point" or (f.resume == "ramp" and kind == "ramp"):
                if key == "stress.start_v_tilde":
                    continue          # resolved below (down ramps only)
                if key == "run.warm_steady_fraction" and not spec.get("run", {}).get("warm_start"):
                    continue          # used by warm-started points only
                out[key] = None if v is _MISSING else v
            elif f.resume == "size":
                if v is _MISSING or v is None:
                    continue
                out[f"{key}[{i}]"] = (v[i] if i < len(v) else None) if isinstance(v, list) else v
            elif f.resume == "value" and kind != "ramp" and key == _sweep_key(cfg):
                value = float(task["value"])
                out[f"{key} (this point)"] = value
                if spec.get("run", {}).get("warm_start"):
                    out[f"{key} (the warm-start chain before it)"] = sorted(
                        (float(x) for x in (v if isinstance(v, list) else []) if float(x) > value),
                        reverse=True)
    if task.get("warm_from"):
        # a bisection target continuing from another point's final state
        out["(warm-started from point)"] = str(task["warm_from"])
    if kind == "ramp" and task.get("direction") == "down":
        st = spec.get("stress", {})
        vt = spec.get("sweep", {}).get("v_tilde") or []
        start = float(st.get("start_v_tilde") or 0.0) or (max(map(float, vt)) if vt else 0.0)
        out["stress.start_v_tilde (as resolved: 0 = the largest sweep.v_tilde)"] = start
    return out


def _canonical(d: dict) -> str:
    return json.dumps(d, sort_keys=True, separators=(",", ":"), allow_nan=True)


def dependency_record(spec: dict, task: dict) -> dict[str, Any]:
    """What a point stores as its ``depends`` when it is created.  Keys of
    :data:`ADDED_KEYS` at their old-behaviour value are left out, so that the record of a
    point computed before they existed and of one computed since are the same."""
    deps = {k: v for k, v in point_dependencies(spec, task).items()
            if not (k in ADDED_KEYS and v == ADDED_KEYS[k])}
    deps = json.loads(_canonical(deps))
    return {"spec": deps, "spec_sha256": hashlib.sha256(_canonical(deps).encode()).hexdigest(),
            "engine_sha256": engine_source_hash()}


def same_record(old: dict, new: dict) -> bool:
    """Whether two ``depends`` records describe the same computation: equal but for keys of
    :data:`ADDED_KEYS` at their old-behaviour value, present in one and absent from the other
    (a point recorded by a version that listed them, resumed by one that leaves them out, or
    the reverse)."""
    if not (isinstance(old, dict) and isinstance(new, dict)):
        return False
    if old.get("engine_sha256") != new.get("engine_sha256"):
        return False

    def strip(rec: dict) -> dict:
        return {k: v for k, v in (rec.get("spec") or {}).items()
                if not (k in ADDED_KEYS and v in (ADDED_KEYS[k], None))}

    return strip(old) == strip(new)


def stored_tasks(tasks: list[dict]) -> list[dict]:
    """The tasks that own a group of the store: points (chains unpacked) and ramps."""
    out = []
    for t in tasks:
        if t.get("kind") == "chain":
            out.extend(t["chain"])
        else:
            out.append(t)
    return out


def _fmt(v: Any) -> str:
    if v is _MISSING or v is None:
        return "(not set)"
    if isinstance(v, float) and math.isfinite(v) and v == int(v) and abs(v) < 1e15:
        return f"{v:g}"

    try:
        return format_value(tuple(v) if isinstance(v, list) else v)
    except Exception:
        return json.dumps(v)


def _ids(ids: list[str]) -> str:
    ids = sorted(set(ids))
    head = ", ".join(ids[:4])
    return f"point{'s' if len(ids) > 1 else ''} {head}" + (f" and {len(ids) - 4} more" if len(ids) > 4 else "")


def check_resume(spec: dict, tasks: list[dict], store_path, *, folder=None) -> int:
    """Check that every stored point the ``tasks`` would reuse was computed from the inputs
    ``spec`` (``Spec.to_dict()``) and the installed engine give; raise ResumeRefused (one
    line) otherwise.  Reads only; returns the number of stored points that will be reused."""

    store_path = Path(store_path)
    folder = folder if folder is not None else store_path.parent
    ways = ("nothing was written. Either run again without --resume into a new folder "
            "(--out NEW_FOLDER), or undo the edit and resume")
    try:
        store = RunStore.open(store_path, "r")
        root_spec = store.spec
    except Exception as exc:
        raise ResumeRefused(f"--resume: the run store {store_path} cannot be read ({exc}); "
                            f"run again without --resume into a new folder "
                            f"(--out NEW_FOLDER)") from None
    changed = changed_finished(store)
    if changed is not None:
        raise ResumeRefused(
            f"--resume refused: {folder}: {changed.line()}; nothing was written. "
            f"`granflow info --verify {folder}` lists every change; run again without --resume "
            f"into a new folder (--out NEW_FOLDER), or put the original data back")
    diffs: dict[str, tuple[Any, Any, list[str]]] = {}
    engine_ids: list[str] = []
    engine_old = None
    reused = 0
    engine = engine_source_hash()
    for t in stored_tasks(tasks):
        if not store.has_point(t["id"]):
            continue
        try:
            pt = store.point(t["id"])
            rec = pt.depends
            params = pt.attrs
        except Exception:
            continue   # damaged metadata: repair_store starts the point again
        reused += 1
        new = point_dependencies(spec, t)
        old = rec["spec"] if isinstance(rec, dict) and "spec" in rec else \
            point_dependencies(root_spec, t)
        if (t.get("kind") or "point") != "ramp" and "value" in params and \
                float(params["value"]) != float(t["value"]):
            k = f"{_sweep_key(spec['experiment']['config'])} (this point)"
            old = dict(old, **{k: float(params["value"])})
        for k in sorted(set(old) | set(new)):
            a, b = old.get(k, _MISSING), new.get(k, _MISSING)
            if k in ADDED_KEYS and all(x is _MISSING or x is None or x == ADDED_KEYS[k] for x in (a, b)):
                continue      # a key added later, at the default that is the old behaviour
            if a != b:
                d = diffs.setdefault(k, (a, b, []))
                d[2].append(t["id"])
        if isinstance(rec, dict) and rec.get("engine_sha256") not in (None, engine):
            engine_ids.append(t["id"])
            engine_old = rec["engine_sha256"]
    if not diffs and not engine_ids:
        return reused
    parts = []
    for k, (a, b, ids) in diffs.items():
        parts.append(f"{k} {_fmt(a)} -> {_fmt(b)}")
    ids_all = sorted({i for _, _, ids in diffs.values() for i in ids} | set(engine_ids))
    what = []
    if parts:
        what.append("with a different spec: " + ", ".join(parts))
    if engine_ids:
        rev = (store.meta or {}).get("git") or (store.meta or {}).get("git_revision")
        what.append(f"with a different engine source ({SOURCES_NAMED}: sha256 "
                    f"{engine_old[:12]} -> {engine[:12]}"
                    + (f"; the run started at git revision {rev}" if rev else "") + ")")
    raise ResumeRefused(f"--resume refused: {folder} holds {_ids(ids_all)} computed "
                        + " and ".join(what) + f"; {ways}.")


def changed_finished(store: RunStore):
    """The first finished point of ``store`` whose reused data no longer match the digests
    written when it was done, as a :class:`granflow.store.digests.Mismatch`, or None.

    What a resume reuses of a finished point: its result (the summary the sweep reads back
    instead of running it) and, a warm-start chain's or a bisection's, the final checkpoint
    the next point continues from.  Its series, fields and snapshots are not read by a
    resume: ``granflow info --verify`` checks them.  Every finished point of the store is
    checked, not only the planned ones: the chute's and the inclined plane's refinements
    plan theirs as they go.  Stores written before digests have none: nothing to check.
    A checkpoint that cannot be read at all is damage, left to :func:`repair_store` (the
    point is computed again); so are points whose metadata cannot be read."""
    from granflow.store.digests import check_point

    for pid in store.point_dirs():
        try:
            pt = store.point(pid)
            final = False
            if pt.is_done:
                ck = pt.checkpoint_info()
                final = bool(ck and (ck.get("extra") or {}).get("final"))
            found = check_point(pt, arrays=False, checkpoint=final)
        except Exception:
            continue           # damaged metadata: repair_store starts the point again
        for m in found or ():
            if m.kind == "changed":
                return m
    return None


def repair_store(store_path, tasks: list[dict], say: Callable[[str], None]) -> None:
    """Before a resume runs: read back what each stored point of ``tasks`` will keep, and
    where it is damaged, fall back to the previous good checkpoint or delete the point so it
    is computed again; one line through ``say`` for each.  The caller holds the store."""

    store = RunStore.open(store_path, "a")
    # temporary files of writes a kill interrupted (zarr writes <key>.<uuid>.partial, then
    # renames it): nobody else writes now (the caller holds the lock), so they can go
    root = Path(store_path)
    for f in [*root.glob("*.partial"), *(root / "points").glob("*.partial")]:
        f.unlink(missing_ok=True)
    for t in stored_tasks(tasks):
        pid = t["id"]
        if pid not in store.point_dirs():
            continue
        for f in (root / "points" / pid).rglob("*.partial"):
            f.unlink(missing_ok=True)
        pt = store.point(pid) if store.has_point(pid) else None
        try:
            done = pt.is_done if pt is not None else None
        except Exception:
            done = None
        if done is None:                       # the point's own metadata is unreadable
            probs = pt.problems() if pt is not None else [(f"points/{pid}/zarr.json", "missing")]
            store.delete_point(pid)
            say(f"{pid}: {probs[0][0]} is damaged ({probs[0][1]}); the point is computed "
                f"again from the start")
            continue
        if done:
            # what a finished point is reused for: its result, series, fields, snapshots, and
            # (a warm-start chain's) final checkpoint
            final = False
            try:
                info = pt.checkpoint_info()
                final = bool(info and info.get("extra", {}).get("final"))
            except Exception:
                final = True                   # damaged: let problems() name it
            probs = pt.problems(checkpoints="latest" if final else None)
            if probs:
                store.delete_point(pid)
                say(f"{pid}: {probs[0][0]} is damaged ({probs[0][1]}); the finished point is "
                    f"computed again from the start")
            continue
        skipped: list[tuple[str, str, str]] = []
        try:
            names = pt.checkpoint_names()
            ck = pt.latest_good_checkpoint(lambda n, w, r: skipped.append((n, w, r)))
            meta = pt.problems(series=False, fields=False, snapshots=True, checkpoints=None,
                               lengths={"snapshots": 0}, grains=False)
        except Exception as exc:               # beyond repair in place
            store.delete_point(pid)
            say(f"{pid}: its stored state cannot be read ({exc}); the point is computed again "
                f"from the start")
            continue
        if meta:
            store.delete_point(pid)
            say(f"{pid}: {meta[0][0]} is damaged ({meta[0][1]}); the point is computed again "
                f"from the start")
            continue
        if not skipped:
            continue
        first = skipped[0]
        if ck is not None:
            info = pt.checkpoint_info()
            say(f"{pid}: checkpoint {first[0]} is damaged ({first[1]}: {first[2]}); resuming "
                f"from the previous one, {info['name']} (step {info.get('step')})")
        else:
            store.delete_point(pid)
            say(f"{pid}: no usable checkpoint ({'; '.join(f'{n}: {w}: {r}' for n, w, r in skipped)}"
                f"); the point is computed again from the start"
                if len(names) > 1 else
                f"{pid}: checkpoint {first[0]} is damaged ({first[1]}: {first[2]}) and there is "
                f"no earlier one; the point is computed again from the start")
