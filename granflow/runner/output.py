"""Writing a run folder's results atomically.

Everything is first written into a temporary sibling folder; only when all of it (tables,
figures, results.json) is written are the files moved into the run folder, each by one
rename, results.json last.  An interrupted or failing write therefore leaves the previous
results (or none), never a half-written file.  Other contents of the run folder -- the run
store ``store.zarr`` -- are left alone.
"""

from __future__ import annotations

import csv
import json
import os
import shutil
import tempfile
from pathlib import Path


def default_run_dir(spec) -> Path:
    """``output.dir`` if set, else ``runs/<experiment name>[-<profile>]``."""
    if spec.output.dir:
        return Path(spec.output.dir)
    name = spec.experiment.name + (f"-{spec.profile}" if spec.profile else "")
    return Path("runs") / name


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
        with open(tmp / "results.json", "w") as fh:
            json.dump(jsonable(results), fh, indent=1)
            fh.write("\n")
        out_dir.mkdir(parents=True, exist_ok=True)
        names = sorted(p.name for p in tmp.iterdir() if p.name != "results.json")
        for name in names + ["results.json"]:
            os.replace(tmp / name, out_dir / name)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return out_dir
