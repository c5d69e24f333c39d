"""Writing a run folder's results atomically.

Everything is first written into a temporary sibling folder; only when all of it (tables,
figures, results.json) is written are the files moved into the run folder, each by one
rename, results.json last.  An interrupted or failing write therefore leaves the previous
results (or none), never a half-written file.  Other contents of the run folder -- the run
store ``store.zarr`` -- are left alone.
"""

from __future__ import annotations

import csv
import hashlib
import json
import os
import shutil
import tempfile
from pathlib import Path

from granflow.store.digests import RESULTS_KEY, results_digest


def overrides_tag(overrides) -> str | None:
    """A short name for a set of ``--set`` overrides (the first 8 hex digits of the SHA-256 of
    their canonical JSON), or None without any: runs of one spec and profile with different
    overrides get folders of their own, so that one never lands in another's."""
    if not overrides:
        return None
    text = json.dumps(jsonable(dict(overrides)), sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()[:8]


def default_run_dir(spec, overrides=None) -> Path:
    """``output.dir`` if set, else ``runs/<experiment name>[-<profile>][-<overrides tag>]``
    (:func:`overrides_tag`)."""
    if spec.output.dir:
        return Path(spec.output.dir)
    name = spec.experiment.name + (f"-{spec.profile}" if spec.profile else "")
    tag = overrides_tag(overrides)
    return Path("runs") / (name + (f"-{tag}" if tag else ""))


#: what a run writes into its folder besides the files results.json lists ("files")
RUN_ENTRIES = ("store.zarr", "dumps", "results.json", "report.md", "run.log",
               "spec.resolved.toml")


class RunFolderTaken(ValueError):
    """A run without ``--resume`` into a folder that holds a run (one line, exit status 2)."""


def run_entries(out_dir) -> list[Path]:
    """The entries of ``out_dir`` that a run wrote: :data:`RUN_ENTRIES` and the tables and
    figures its results.json lists (a results.json that cannot be read lists none)."""
    out_dir = Path(out_dir)
    names = set(RUN_ENTRIES)
    try:
        listed = json.loads((out_dir / "results.json").read_text()).get("files") or []
        names |= {str(n) for n in listed if isinstance(n, str) and "/" not in n
                  and n not in ("", ".", "..")}
    except (OSError, ValueError, AttributeError):
        pass
    return sorted(p for p in (out_dir / n for n in names) if p.exists() or p.is_symlink())


def check_run_folder_free(out_dir, *, resume: bool, overwrite: bool,
                          locked: bool = False) -> None:
    """Refuse (RunFolderTaken, naming the folder and the two ways on) to start a run without
    ``--resume`` or ``--overwrite`` in a folder that holds one, finished or not; a folder
    whose store another live run holds is refused first (StoreLocked, naming it).  Reads
    only.  ``locked``: the caller holds the folder's store lock (the check again once it is
    taken), so the lock is not looked at."""
    from granflow.store.lock import check_free

    out_dir = Path(out_dir)
    if resume or overwrite:
        return
    held = run_entries(out_dir)
    if not held:
        return
    if not locked:
        check_free(out_dir.resolve() / "store.zarr")    # another run holds it: say who, first
    finished = (out_dir / "results.json").exists()
    what = "a finished run" if finished and (out_dir / "store.zarr").exists() else \
        "results of a run" if finished else "an unfinished run"
    raise RunFolderTaken(taken_message(
        out_dir, f"{what} ({', '.join(p.name for p in held[:4])}"
                 f"{', ...' if len(held) > 4 else ''})"))


def taken_message(out_dir, what: str) -> str:
    """The one line of a refused run folder: what it holds and the two ways on."""
    return (f"the run folder {out_dir} holds {what}; nothing was changed. Continue it with "
            f"--resume, or replace it with --overwrite (or give another --out)")


def remove_run(out_dir, say=None) -> list[str]:
    """``--overwrite``: remove what a run wrote in ``out_dir`` (:func:`run_entries`, nothing
    else there), saying what; returns the names removed."""
    held = run_entries(out_dir)
    for p in held:
        if p.is_dir() and not p.is_symlink():
            shutil.rmtree(p)
        else:
            p.unlink()
    names = [p.name for p in held]
    if names and say is not None:
        say(f"--overwrite: removed the previous run in {out_dir}: {', '.join(names)}")
    return names


def jsonable(obj):
    """``obj`` with numpy values as lists and numbers, NaN as null (JSON-writable)."""
    if isinstance(obj, dict):
        return {str(k): jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [jsonable(v) for v in obj]
    if hasattr(obj, "tolist"):
        return obj.tolist()
    if isinstance(obj, float) and obj != obj:  # NaN is not JSON
        return None
    return obj


def write_run(out_dir: Path, results: dict, tables: dict[str, list[dict]], figures) -> Path:
    """Write results.json, one CSV per table and the figures (callables taking a folder).
    results.json gets its own SHA-256 under ``"digest"`` (granflow.store.digests).

    ``figures`` is a list of ``(filename, draw(path))``; they are drawn into the temporary
    folder, so a plotting failure also leaves nothing half-written.
    """
    out_dir = Path(out_dir)
    out_dir.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out_dir.name}.", dir=out_dir.parent))
    try:
        for name, rows in tables.items():
            if not rows:
                continue
            keys = list(rows[0].keys())
            with open(tmp / f"{name}.csv", "w", newline="") as fh:
                w = csv.DictWriter(fh, fieldnames=keys)
                w.writeheader()
                for r in rows:
                    w.writerow({k: ("" if r.get(k) is None else r.get(k)) for k in keys})
        written = []
        for filename, draw in figures:
            draw(tmp / filename)
            written.append(filename)
        results = dict(results)
        results["files"] = sorted([f"{n}.csv" for n, r in tables.items() if r] + written
                                  + ["results.json"])
        # (its digest inside it: file and digest land in one rename; granflow.store.digests)
        results = json.loads(json.dumps(jsonable(results)))
        results[RESULTS_KEY] = results_digest(results)
        with open(tmp / "results.json", "w") as fh:
            json.dump(results, fh, indent=1)
            fh.write("\n")
        out_dir.mkdir(parents=True, exist_ok=True)
        names = sorted(p.name for p in tmp.iterdir() if p.name != "results.json")
        for name in names + ["results.json"]:
            os.replace(tmp / name, out_dir / name)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return out_dir
