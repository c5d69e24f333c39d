"""``describe(path)``: a human-readable account of a run store (for ``granflow info STORE``).

Lists the store attributes, every point with its status, series, fields, snapshot count
and checkpoint, every array with shape, dtype, dimension names and codecs, and the
compression ratio (uncompressed bytes / stored chunk bytes) per array, per kind of
array (series, fields, snapshots, categorical, checkpoints) and overall.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np
import zarr

from granflow.store.rle import CODEC_NAME
from granflow.store.runstore import RunStore

__all__ = ["describe", "array_stats"]


def _human(n: float) -> str:
    for unit in ("B", "KiB", "MiB", "GiB"):
        if abs(n) < 1024 or unit == "GiB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1024
    return f"{n} B"  # unreachable


def _ratio(raw: int, stored: int) -> str:
    return f"{raw / stored:.1f}x" if stored else ("-" if raw == 0 else "inf (unwritten)")


def _codecs(arr: zarr.Array) -> str:
    parts = []
    for c in arr.metadata.codecs:
        d = c.to_dict()
        cfg = d.get("configuration") or {}
        if d["name"] == "blosc":
            parts.append(f"blosc({cfg.get('cname')},{cfg.get('clevel')},{cfg.get('shuffle')})")
        elif d["name"] == "bytes":
            parts.append("bytes")
        else:
            parts.append(d["name"] + (f"({','.join(f'{k}={v}' for k, v in cfg.items())})" if cfg else ""))
    return "|".join(parts)


def _stored_bytes(directory: Path) -> int:
    """Bytes of chunk files under an array's directory (not its zarr.json)."""
    total = 0
    for dirpath, _, files in os.walk(directory):
        for f in files:
            if f != "zarr.json" and not f.endswith(".partial"):
                total += os.path.getsize(os.path.join(dirpath, f))
    return total


def _kind(path: str, arr: zarr.Array) -> str:
    parts = path.split("/")
    if any(c.to_dict()["name"] == CODEC_NAME for c in arr.metadata.codecs):
        return "categorical (rle)"
    if len(parts) >= 3 and parts[0] == "points":
        return parts[2]
    return "other"


def array_stats(path: str | os.PathLike) -> list[dict[str, Any]]:
    """One dict per array: path, kind, shape, dtype, dims, codecs, raw and stored bytes."""
    path = Path(path)
    root = zarr.open_group(zarr.storage.LocalStore(path, read_only=True), mode="r", zarr_format=3)
    out = []
    for p, node in sorted(root.members(max_depth=None), key=lambda m: m[0]):
        if not isinstance(node, zarr.Array):
            continue
        dtype = np.dtype(node.dtype)
        out.append({"path": p, "kind": _kind(p, node), "shape": node.shape, "dtype": str(dtype),
                    "dims": tuple(node.metadata.dimension_names or ()), "codecs": _codecs(node),
                    "raw": int(np.prod(node.shape, dtype=np.int64)) * dtype.itemsize,
                    "stored": _stored_bytes(path / p)})
    return out


def describe(path: str | os.PathLike) -> str:
    """What is inside the run store at ``path``, as text (see the module docstring)."""
    path = Path(path)
    run = RunStore.open(path, "r")
    attrs = run.attrs
    meta = attrs.get("meta", {})
    lines = [f"run store {path}", f"  created: {attrs.get('created')}"]
    if meta.get("git_revision"):
        lines.append(f"  git revision: {meta['git_revision']}")
    if meta.get("versions"):
        lines.append("  versions: " + ", ".join(f"{k} {v}" for k, v in meta["versions"].items()))
    spec = attrs.get("spec", {})
    lines.append(f"  spec keys: {', '.join(map(str, spec)) if isinstance(spec, dict) else type(spec).__name__}")
    other = [k for k in attrs if k not in ("granflow_store", "spec", "meta", "created")]
    if other:
        lines.append(f"  other attributes: {', '.join(other)}")

    pids = run.points()
    n_done = 0
    lines.append(f"points: {len(pids)}")
    for pid in pids:
        pt = run.point(pid)
        n_done += pt.is_done
        lines.append(f"  {pid}: {pt.status}" + (f"  params {pt.attrs}" if pt.attrs else ""))
        if pt.is_done and pt.result:
            lines.append(f"    result: {', '.join(map(str, pt.result))}")
        for s in pt.series_names():
            lines.append(f"    series {s}: {pt.n_samples(s)} samples")
        if pt.field_names():
            lines.append(f"    fields: {', '.join(pt.field_names())}")
        if pt.n_snapshots or os.path.isdir(path / pt.path / "snapshots"):
            lines.append(f"    snapshots: {pt.n_snapshots}")
        ck = pt.checkpoint_info()
        if ck:
            lines.append(f"    checkpoint: {ck['name']} at step {ck.get('step')}")
    lines.append(f"  done: {n_done}/{len(pids)}")

    stats = array_stats(path)
    lines.append(f"arrays: {len(stats)}")
    for a in stats:
        lines.append(f"  {a['path']}  shape {a['shape']} {a['dtype']} dims {a['dims']}  codecs {a['codecs']}  "
                     f"{_human(a['raw'])} -> {_human(a['stored'])} ({_ratio(a['raw'], a['stored'])})")
    lines.append("compression ratio (uncompressed / stored):")
    kinds: dict[str, list[int]] = {}
    for a in stats:
        k = kinds.setdefault(a["kind"], [0, 0])
        k[0] += a["raw"]
        k[1] += a["stored"]
    for k, (raw, stored) in sorted(kinds.items()):
        lines.append(f"  {k}: {_human(raw)} -> {_human(stored)} = {_ratio(raw, stored)}")
    raw = sum(a["raw"] for a in stats)
    stored = sum(a["stored"] for a in stats)
    meta_bytes = sum(os.path.getsize(os.path.join(d, f)) for d, _, fs in os.walk(path) for f in fs if f == "zarr.json")
    lines.append(f"  overall: {_human(raw)} -> {_human(stored)} = {_ratio(raw, stored)}"
                 f" (plus {_human(meta_bytes)} of metadata)")
    return "\n".join(lines)
