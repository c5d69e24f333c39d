"""``granflow info --verify``: a run's finished data against the digests written with it.

:func:`verify_run` reads everything back once (:meth:`granflow.store.RunStore.problems`:
what cannot be read, a chunk file missing, a checkpoint not as its digest says), then checks
every finished point's arrays and result (granflow.store.digests) and the run's
results.json; it returns what is not as written, one :class:`~granflow.store.digests.Mismatch`
each, and the lines of a summary.
"""

from __future__ import annotations

import textwrap

from granflow.store.digests import (NO_DIGESTS, Mismatch, check_point, check_results_json,
                                    classify)
from granflow.store.runstore import RunStore

__all__ = ["verify_run"]


def _ids(what: str, ids: list[str]) -> list[str]:
    return textwrap.wrap(f"{what}: {len(ids)} point{'s' if len(ids) > 1 else ''} ("
                         + ", ".join(ids) + ")", 100, initial_indent="  ",
                         subsequent_indent="    ", break_on_hyphens=False)


def verify_run(store_path, results_path=None) -> tuple[list[Mismatch], list[str]]:
    """(what does not match, summary lines) of the run store at ``store_path`` (None: none)
    and the results.json at ``results_path`` (None: none)."""
    bad: list[Mismatch] = []
    notes: list[str] = []
    checked: list[str] = []
    r = None
    if store_path is not None:
        run = RunStore.open(store_path, "r")
        notes.append(f"verify {store_path}:")
        damaged = run.problems()          # reads every committed row and checkpoint back
        bad += [classify(run, path, reason) for path, reason in damaged]
        paths = {p for p, _ in damaged}
        arrays, old, running = 0, [], []
        for pid in run.point_dirs():
            if not run.has_point(pid):
                continue                  # (its metadata is damaged: named above)
            pt = run.point(pid)
            try:
                done = pt.is_done
            except Exception:
                continue
            if not done:
                running.append(pid)
                continue
            prefix = f"points/{pid}/"
            skip = {p[len(prefix):] for p in paths if p.startswith(prefix)}
            found = check_point(pt, skip=skip)
            if found is None:
                old.append(pid)
                continue
            checked.append(pid)
            arrays += len((pt.digests or {}).get("arrays") or {})
            bad += found
        if checked:
            notes.append(f"  {len(checked)} finished point{'s' if len(checked) > 1 else ''} "
                         f"checked: {arrays} arrays and {len(checked)} result"
                         f"{'s' if len(checked) > 1 else ''} against their SHA-256 digests")
        if old:
            notes += _ids(f"finished, {NO_DIGESTS}", old)
        if running:
            notes += _ids("not finished (no digests yet; read back for damage only)", running)
    if results_path is not None:
        r = check_results_json(results_path)
        if isinstance(r, Mismatch):
            bad.append(r)
        notes.append(f"{results_path}: " + (NO_DIGESTS if r == NO_DIGESTS else
                                            "checked against its digest"))
    if bad:
        notes.append(f"{len(bad)} part{'s' if len(bad) > 1 else ''} not as written (one line "
                     f"each on stderr)")
    elif checked or (results_path is not None and r != NO_DIGESTS):
        notes.append("everything matches")
    else:
        notes.append("nothing damaged; nothing had digests to check against")
    return bad, notes
