"""``describe(path)``: a human-readable account of a run store (for ``granflow info STORE``).

By default a screenful: the store attributes, one line per point (status, series with their
lengths, fields, snapshots, checkpoint; beyond MAX_POINT_LINES points, their ids by status)
and the compression ratio (uncompressed bytes / stored chunk bytes) per kind of array
(series, fields, snapshots, categorical, checkpoints) and overall.  ``arrays=True``
(``granflow info --arrays``) has a line per point and adds every array with its shape,
dtype, dimension names, units and codecs.  A categorical array stored as its plain pair of
run arrays (docs/store.md) counts its expanded size as its uncompressed size."""

from __future__ import annotations

import os
import textwrap
from pathlib import Path
from typing import Any

import numpy as np
import zarr

from granflow.store.runstore import RunStore
from granflow.store.snapshots import RLE_SUFFIXES

__all__ = ["describe", "array_stats"]

#: up to this many points, one line each; more: their ids by status, and what they hold
MAX_POINT_LINES = 20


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
    if len(parts) >= 4 and parts[2] == "snapshots" and parts[3].endswith(RLE_SUFFIXES):
        return "categorical (rle)"
    if len(parts) >= 3 and parts[0] == "points":
        return parts[2] if parts[2] in ("fields", "snapshots", "checkpoints") else "series"
    return "other"


def _raw(node: zarr.Array, root: zarr.Group, p: str) -> int:
    """Uncompressed bytes: a categorical's run values count as the array they expand to,
    its run lengths and ends as nothing."""
    dtype = np.dtype(node.dtype)
    if _kind(p, node) == "categorical (rle)" and p.endswith(("_run_lengths", "_run_end")):
        return 0
    rle = node.attrs.get("rle") if p.endswith("_run_values") else None
    if rle:
        shape = list(rle["shape"])
        if rle["per_frame"]:
            shape[0] = root[p[: -len("_run_values")] + "_run_end"].shape[0]
        return int(np.prod(shape, dtype=np.int64)) * dtype.itemsize
    return int(np.prod(node.shape, dtype=np.int64)) * dtype.itemsize


def array_stats(path: str | os.PathLike) -> list[dict[str, Any]]:
    """One dict per array: path, kind, shape, dtype, dims, units, codecs, raw and stored bytes."""
    path = Path(path)
    root = zarr.open_group(zarr.storage.LocalStore(path, read_only=True), mode="r", zarr_format=3,
                           use_consolidated=False)
    out = []
    for p, node in sorted(root.members(max_depth=None), key=lambda m: m[0]):
        if not isinstance(node, zarr.Array):
            continue
        out.append({"path": p, "kind": _kind(p, node), "shape": node.shape, "dtype": str(np.dtype(node.dtype)),
                    "dims": tuple(node.metadata.dimension_names or ()), "codecs": _codecs(node),
                    "units": node.attrs.get("units"), "raw": _raw(node, root, p),
                    "stored": _stored_bytes(path / p)})
    return out


def _point_line(pt) -> str:
    bits = [pt.status]
    series = [f"{s} ({pt.n_samples(s)})" for s in pt.series_names()]
    if series:
        bits.append("series " + ", ".join(series))
    names = pt.field_names()
    if names:
        dim = pt.profile_dim()
        bits.append(f"{len(names)} fields" + (f" over {dim}" if dim else ""))
    if pt.n_snapshots or pt.has_group("snapshots"):
        bits.append(f"{pt.n_snapshots} snapshots")
    ck = pt.checkpoint_info()
    if ck:
        bits.append(f"checkpoint {ck['name']} at step {ck.get('step')}")
    params = f"  {pt.attrs}" if pt.attrs else ""
    return f"  {pt.id}: " + "; ".join(bits) + params


def describe(path: str | os.PathLike, arrays: bool = False) -> str:
    """What is inside the run store at ``path``, as text (see the module docstring)."""
    path = Path(path)
    run = RunStore.open(path, "r")
    attrs = run.attrs
    meta = attrs.get("meta", {})
    lines = [f"run store {path} (format {run.format})", f"  created: {attrs.get('created')}"]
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
    points = [run.point(pid) for pid in pids]
    lines.append(f"points: {len(pids)}")
    if arrays or len(points) <= MAX_POINT_LINES:
        lines += [_point_line(pt) for pt in points]
    else:   # (a screenful: the ids by status; --arrays has a line per point)
        by: dict[str, list[str]] = {}
        for pt in points:
            by.setdefault(pt.status, []).append(pt.id)
        for status, ids in by.items():
            lines += textwrap.wrap(f"{status} ({len(ids)}): " + ", ".join(ids), 100,
                                   initial_indent="  ", subsequent_indent="    ", break_on_hyphens=False)
    lines.append(f"  done: {sum(pt.is_done for pt in points)}/{len(pids)}")

    stats = array_stats(path)
    if arrays:
        lines.append(f"arrays: {len(stats)}")
        for a in stats:
            units = f"  [{a['units']}]" if a["units"] is not None else ""
            lines.append(f"  {a['path']}  shape {a['shape']} {a['dtype']} dims {a['dims']}{units}  codecs "
                         f"{a['codecs']}  {_human(a['raw'])} -> {_human(a['stored'])} "
                         f"({_ratio(a['raw'], a['stored'])})")
    else:
        lines.append(f"arrays: {len(stats)} (granflow info --arrays lists them)")
    lines.append("compression ratio (uncompressed / stored):")
    kinds: dict[str, list[int]] = {}
    for a in stats:
        k = kinds.setdefault(a["kind"], [0, 0])
        k[0] += a["raw"]
        k[1] += a["stored"]
    for k, (raw, stored) in sorted(kinds.items()):
        lines.append(f"  {k}: {_human(raw)} -> {_human(stored)} ({_ratio(raw, stored)})")
    raw = sum(a["raw"] for a in stats)
    stored = sum(a["stored"] for a in stats)
    meta_bytes = sum(os.path.getsize(os.path.join(d, f)) for d, _, fs in os.walk(path) for f in fs if f == "zarr.json")
    lines.append(f"  overall: {_human(raw)} -> {_human(stored)} ({_ratio(raw, stored)}),"
                 f" plus {_human(meta_bytes)} of metadata")
    return "\n".join(lines)
