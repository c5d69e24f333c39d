"""The run store: one zarr v3 directory store per experiment run, one group per sweep point.

Layout, format 2 (``[attrs]``; arrays listed with their dimension names; docs/store.md)::

    <run>.zarr/                        [granflow_store={"format": 2, "chunks": "all"}, spec, meta, created,
                                        + keys the driver adds with update_attrs, e.g. results;
                                        consolidated_metadata]
      points/                          (plain group, written once by create())
        <point_id>/                    [params, depends, status="running"|"done", result,
                                        digests (when done: granflow.store.digests)]
          <series>/                    [dim, columns, n]    <col> (t,)   one time series ("series":
                                       the point's, "contacts": its contact forces, dim contact)
          fields/                      [coords]  <field> (z,) or (r,)  and the coordinate z or r
          snapshots/                   [n, chunk]
                                       t, step (frame,)              per-frame scalars (coordinates)
                                       <key> (frame, grain, i, j)    per-grain per-frame floats
                                       radius (grain,)               per-grain float constants
                                       <key>_run_values, <key>_run_lengths (<key>_run,)
                                                                     a categorical (int/bool) array,
                                                                     run-length encoded in plain arrays
                                       <key>_run_end (frame,)        (per-frame categoricals) runs so far
          checkpoints/                 [latest]
            c00000006/, c00000007/     [complete, entries, extra, lengths, step, digests]  <key> arrays

Every array has ``long_name`` and ``units`` attributes (granflow.store.names); a series over
time has the dimension ``t`` (its index coordinate) and ``step`` as a further coordinate.
Each series, ``fields`` and ``snapshots`` group is one xarray Dataset, and the root holds
the store's consolidated metadata, so a plain ::

    xarray.open_zarr(path, group="points/<id>/series")

opens it with zarr and xarray alone (no granflow codec: :func:`granflow.store.rle.expand_runs`
or ``numpy.repeat(values, lengths)`` expands a categorical array).  The consolidated copy is
rewritten, one process at a time, when the store is created, when the driver adds
attributes, at every checkpoint and when a point is done: a point that is running may have
rows newer than it (``consolidated=False`` reads the files themselves, as granflow always does).
The checkpoints are not in it.

A store of another format (``granflow_store`` other than the one above) is refused on
opening, naming the file and both formats.

A finished point keeps its last checkpoint only (:meth:`PointStore.mark_done`); a running
one keeps KEEP_CHECKPOINTS.

Crash safety. zarr's LocalStore writes every file to a temporary name and renames it
into place, so each file is always either its old or its new version. On top of that:

* appends write the new rows first and then bump a row counter (``n``) in the group
  attributes: a kill mid-append leaves arrays longer than ``n``, and the next append
  or truncate() cuts them back. Readers use ``n``.
* a checkpoint is written into a fresh ``checkpoints/c<seq>`` group; only after all of
  its arrays and its ``complete`` flag are written is the ``latest`` pointer (one
  attribute file, replaced atomically) switched to it, and only then are older
  checkpoints deleted. A kill at any moment leaves the old or the new one readable.
* a checkpoint records the committed lengths of all series and of the snapshots, and
  ``resume()`` truncates back to them, so rows written after the checkpoint are not
  duplicated when the run is repeated from it.
* the two newest complete checkpoints are kept while the point runs (KEEP_CHECKPOINTS), the
  newest one when it is done, each with a digest of
  every array; a checkpoint whose arrays no longer match their digests (a file cut short
  or deleted, a full disk) is skipped for the previous one (latest_good_checkpoint).

Damage.  Every chunk of every array is written, even one that holds only the fill value
(zarr's ``array.write_empty_chunks``, set on import; the store's format says so:
``granflow_store.chunks = "all"``), so a chunk file that is missing is damage, not
"never written".  :meth:`RunStore.problems` and :meth:`PointStore.problems` read every
committed row back and name each array (or group metadata) that cannot be read;
:class:`StoreDamaged` carries one of them.

Concurrency. Several processes (Dask workers) may write *different* points of one store
at once: a worker only ever writes files under ``points/<its id>/`` (creating a point
creates the root/``points`` metadata only if missing, with an exclusive create, never
rewriting it), and the store-level attributes are written only by the driver process
(RunStore.create / update_attrs) -- and the consolidated metadata, which every process
rewrites under an exclusive lock of the store's folder (RunStore.consolidate), the driver's
attribute writes taking the same lock. One point must have one writer at a time;
``granflow run`` makes sure of it with a lock beside the store (granflow.store.lock).
"""

from __future__ import annotations

import datetime as _dt
import hashlib
import itertools
import json
import math
import os
import re
import shutil
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import zarr

try:
    import fcntl
except ImportError:  # pragma: no cover (not POSIX: no lock, one writer at a time)
    fcntl = None
from zarr.codecs import BloscCodec

from granflow.store.digests import point_digests
from granflow.store.names import array_attrs
from granflow.store.rle import expand_runs, rle_encode

# Write every chunk, also one equal to the fill value: then a chunk file that is missing
# means damage (zarr would otherwise read it back silently as NaN / 0).
zarr.config.set({"array.write_empty_chunks": True})

__all__ = ["PointStore", "RunStore", "StoreDamaged", "StoreMismatchError", "software_meta"]

FORMAT_KEY = "granflow_store"
FORMAT_VERSION = 2
#: the root's FORMAT_KEY attribute: the one layout written and read (every chunk written)
STORE_FORMAT = {"format": FORMAT_VERSION, "chunks": "all"}
#: group names of a point that are not series (the series stand beside them)
RESERVED = ("fields", "snapshots", "checkpoints")
RLE_SUFFIXES = ("_run_values", "_run_lengths", "_run_end")  # the plain pair of a categorical
RUN_CHUNK = 4096  # runs per chunk of a categorical array's run arrays
SNAPSHOT_CHUNK = 16  # frames per chunk of the snapshot arrays
SERIES_CHUNK = 4096  # samples per chunk of a series column
KEEP_CHECKPOINTS = 2  # complete checkpoints kept per point (the newest and its predecessor)
#: what a complete checkpoint's attributes hold besides ``complete`` (the one layout read)
CHECKPOINT_KEYS = ("entries", "extra", "lengths", "step", "digests")
_GRAIN_DIMS = ("i", "j", "k", "l")  # names of trailing per-grain component dims

# Test hook: called with a stage name at the steps of write_checkpoint, so a test can
# raise inside it to simulate a crash between two steps.
_crash_hook: Callable[[str], None] | None = None


def _stage(name: str) -> None:
    if _crash_hook is not None:
        _crash_hook(name)


class StoreMismatchError(ValueError):
    """An existing store or point was created with different spec/attrs."""


class StoreDamaged(ValueError):
    """Part of a run store cannot be read back as it was written (a killed write, a full
    disk, a file cut short or deleted).  ``where`` names the array or group (a path inside
    the store), ``reason`` what is wrong with it."""

    def __init__(self, store, where: str, reason: str, more: int = 0):
        self.store, self.where, self.reason, self.more = str(store), where, reason, more
        extra = f" (and {more} more damaged part{'s' if more > 1 else ''})" if more else ""
        super().__init__(f"{self.store} is damaged: {where}: {reason}{extra}")

    @classmethod
    def from_problems(cls, store, problems: list[tuple[str, str]]) -> "StoreDamaged":
        where, reason = problems[0]
        return cls(store, where, reason, len(problems) - 1)


def _why(exc: BaseException) -> str:
    """One line for an exception met while reading damaged data."""
    text = " ".join(str(exc).split()) or type(exc).__name__
    if len(text) > 160:
        text = text[:157] + "..."
    return f"{type(exc).__name__}: {text}" if type(exc).__name__ not in text else text


def _digest(a: np.ndarray) -> str:
    """Content digest of an array (dtype, shape and bytes), for checkpoints."""
    a = np.ascontiguousarray(a)
    h = hashlib.blake2b(digest_size=16)
    h.update(f"{a.dtype.str}{a.shape}".encode())
    h.update(a.tobytes())
    return h.hexdigest()


def _children(directory: Path) -> list[str]:
    """Names of the zarr nodes directly under ``directory`` (sub-folders with a zarr.json),
    from the file system, so that one damaged node does not hide its siblings."""
    try:
        return sorted(d.name for d in directory.iterdir() if (d / "zarr.json").is_file())
    except (FileNotFoundError, NotADirectoryError):
        return []


def _array_problem(base: Path, path: str, arr: zarr.Array, rows: int | None) -> str | None:
    """What is wrong with array ``arr`` (at ``path`` under the store folder ``base``) in its
    first ``rows`` rows (None: all of it), or None.  Every chunk was written, so a missing
    chunk file is damage."""
    shape = tuple(arr.shape)
    if rows is not None and shape:
        if rows > shape[0]:
            return f"{rows} rows are committed but the array holds {shape[0]}"
        shape = (int(rows),) + shape[1:]
    chunks = tuple(arr.chunks)
    grid = [range(-(-s // c)) for s, c in zip(shape, chunks)]
    for idx in itertools.product(*grid):
        key = arr.metadata.encode_chunk_key(idx)
        if not (base / path / key).is_file():
            return f"chunk {key} is missing"
    try:
        if not shape:
            arr[...]
        elif shape[0]:
            step = chunks[0] * max(1, 64 // max(1, chunks[0]))   # bounded memory
            for a in range(0, shape[0], step):
                arr[a:min(shape[0], a + step)]
    except Exception as exc:  # a codec's error on a cut-short chunk, a bad file
        return f"unreadable ({_why(exc)})"
    return None


# ----------------------------------------------------------------------------- helpers
def _jsonable(obj: Any) -> Any:
    """Normalise to plain JSON types (numpy scalars/arrays, tuples -> Python/lists)."""

    def default(o: Any) -> Any:
        if isinstance(o, np.generic):
            return o.item()
        if isinstance(o, np.ndarray):
            return o.tolist()
        if isinstance(o, Path):
            return str(o)
        raise TypeError(f"not JSON-serialisable: {type(o).__name__}")

    return json.loads(json.dumps(obj, default=default))


def _diff(a: Any, b: Any, prefix: str = "") -> list[str]:
    """Dotted keys where two JSON-like values differ."""
    if isinstance(a, dict) and isinstance(b, dict):
        out: list[str] = []
        for k in sorted(set(a) | set(b)):
            p = f"{prefix}.{k}" if prefix else str(k)
            if k not in a or k not in b:
                out.append(p)
            else:
                out += _diff(a[k], b[k], p)
        return out
    return [] if a == b else [prefix or "<root>"]


_BAD_NAME = re.compile(r"[/\\\x00-\x1f]")


def _check_name(name: str, what: str) -> str:
    if not isinstance(name, str) or not name or _BAD_NAME.search(name) or name.startswith((".", "__")):
        raise ValueError(f"invalid {what} {name!r}: must be non-empty, without '/', '\\' or control "
                         "characters, and not start with '.' or '__'")
    return name


def _open_group(store, **kw: Any) -> zarr.Group:
    """zarr.open_group, never from consolidated metadata: granflow reads and writes the
    files themselves (the consolidated copy in the root is for other readers, and lags
    behind a point that is running)."""
    return zarr.open_group(store, use_consolidated=False, **kw)


def _is_runs(g: zarr.Group, key: str, keys: set[str] | None = None) -> bool:
    """Is snapshot ``key`` stored as its run arrays (a categorical array)?"""
    keys = set(g.array_keys()) if keys is None else keys
    return f"{key}_run_values" in keys and key not in keys and "rle" in g[f"{key}_run_values"].attrs


def _float_codec() -> BloscCodec:
    return BloscCodec(cname="zstd", clevel=5, shuffle="shuffle")


def _codecs() -> dict[str, Any]:
    """create_array keyword arguments choosing the codec chain of every array but the run
    pairs of categorical arrays (zstd through blosc, also for ints)."""
    return {"compressors": [_float_codec()], "filters": None}


def _fill(dtype: np.dtype) -> Any:
    # NaN marks never-written float rows; ints/bools have no such value.
    return np.nan if dtype.kind in "fc" else 0


def _as_array(value: Any, what: str) -> np.ndarray:
    a = np.asarray(value)
    if a.dtype.kind not in "biufc":
        raise TypeError(f"{what}: unsupported dtype {a.dtype} (numbers and bools only)")
    return a


def software_meta(**extra: Any) -> dict[str, Any]:
    """Software versions, git revision and host (:func:`granflow.provenance.provenance`),
    for ``meta``."""
    from granflow.provenance import provenance

    return _jsonable(provenance(**extra))


# --------------------------------------------------------------------------- RunStore
class RunStore:
    """One run: a zarr v3 directory store (layout in the module docstring)."""

    def __init__(self, path: str | os.PathLike, mode: str = "r") -> None:
        if mode not in ("r", "a"):
            raise ValueError("mode must be 'r' (read-only) or 'a' (read/write)")
        self.path = Path(path)
        self.mode = mode
        if not (self.path / "zarr.json").is_file():
            raise FileNotFoundError(f"no run store at {self.path}")
        self._store = zarr.storage.LocalStore(self.path, read_only=(mode == "r"))
        attrs = self._root().attrs.asdict()
        fmt = attrs.get(FORMAT_KEY)
        if fmt != STORE_FORMAT:
            meta = self.path / "zarr.json"
            if not isinstance(fmt, dict):
                raise ValueError(f"{self.path} is a zarr store but not a granflow run store "
                                 f"({meta} has no {FORMAT_KEY} attribute)")
            raise ValueError(f"{meta}: {FORMAT_KEY} = {json.dumps(fmt)} is a run store format "
                             f"this granflow does not read; it reads {json.dumps(STORE_FORMAT)} only")
        #: the layout (docs/store.md)
        self.format = FORMAT_VERSION

    # -- creation / opening
    @classmethod
    def create(cls, path: str | os.PathLike, spec: Mapping[str, Any], meta: Mapping[str, Any] | None = None,
               *, exist_ok: bool = False, overwrite: bool = False) -> RunStore:
        """Create a run store at ``path`` holding the resolved ``spec`` and ``meta``.

        If ``path`` exists: ``overwrite=True`` deletes it first; ``exist_ok=True`` opens it
        (mode 'a', to resume) when it is a run store with an equal spec, and raises
        StoreMismatchError naming the differing keys otherwise; else FileExistsError.
        """
        path = Path(path)
        spec = _jsonable(dict(spec))
        if path.exists():
            if overwrite:
                shutil.rmtree(path)
            elif exist_ok:
                store = cls(path, "a")
                # zarr creates any node by also "creating" its parents exclusively (a temp
                # file linked into place, failing as they exist), so a worker killed at that
                # moment leaves <store>/zarr.<uuid>.partial; sweep those before workers start.
                for f in [*path.glob("*.partial"), *(path / "points").glob("*.partial")]:
                    f.unlink(missing_ok=True)
                diff = _diff(store.spec, spec)
                if diff:
                    raise StoreMismatchError(
                        f"{path} holds a run with a different spec (differs at: {', '.join(diff[:10])})")
                return store
            else:
                raise FileExistsError(f"{path} exists; pass exist_ok=True to resume it or overwrite=True to replace it")
        attrs = {FORMAT_KEY: dict(STORE_FORMAT), "spec": spec, "meta": _jsonable(dict(meta or {})),
                 "created": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")}
        root = _open_group(zarr.storage.LocalStore(path), mode="w-", zarr_format=3, attributes=attrs)
        root.create_group("points")
        store = cls(path, "a")
        store.consolidate()
        return store

    @classmethod
    def open(cls, path: str | os.PathLike, mode: str = "r") -> RunStore:
        """Open an existing run store, 'r' read-only or 'a' read/write."""
        return cls(path, mode)

    def _root(self) -> zarr.Group:
        return _open_group(self._store, mode="r" if self.mode == "r" else "r+", zarr_format=3)

    # -- store-level attributes (driver process only)
    @property
    def attrs(self) -> dict[str, Any]:
        """All store-level attributes, freshly read."""
        return self._root().attrs.asdict()

    @property
    def spec(self) -> dict[str, Any]:
        return self.attrs["spec"]

    @property
    def meta(self) -> dict[str, Any]:
        return self.attrs["meta"]

    def update_attrs(self, attrs: Mapping[str, Any] | None = None, **kw: Any) -> None:
        """Merge keys into the store-level attributes (e.g. ``results``).

        Call this from the driver process only: it rewrites the root ``zarr.json``, and
        workers writing points never touch that file.
        """
        new = _jsonable({**(attrs or {}), **kw})
        if FORMAT_KEY in new:
            raise ValueError(f"{FORMAT_KEY!r} is reserved")
        with self._root_lock():
            self._root().update_attributes(new)
        self.consolidate()

    def _root_lock(self):
        """An exclusive lock of the root metadata (flock of the store's folder): the driver's
        attribute writes and every process's consolidation rewrite that one file."""
        import contextlib

        @contextlib.contextmanager
        def held():
            fd = os.open(self.path, os.O_RDONLY)
            try:
                if fcntl is not None:
                    fcntl.flock(fd, fcntl.LOCK_EX)
                yield
            finally:
                os.close(fd)  # (releases the lock)

        return held()

    def consolidate(self) -> bool:
        """Write the consolidated metadata of the whole store into the root ``zarr.json``
        (what ``xarray.open_zarr`` and ``zarr.open_consolidated`` read).  Done when the store
        is created, by the driver's :meth:`update_attrs` and :meth:`delete_point`, and by a
        point's writer at each checkpoint and when it is done (:meth:`PointStore.mark_done`),
        one process at a time (:meth:`_root_lock`), so the last one sees every finished point.
        Returns False when it could not (a damaged node, a read-only store, a node removed
        while it read): the copy is then older, until the next one."""
        if self.mode == "r":
            return False
        try:
            with self._root_lock():
                root = self.path / "zarr.json"
                meta = json.loads(root.read_text())
                meta["consolidated_metadata"] = {"kind": "inline", "must_understand": False,
                                                 "metadata": self._node_metadata()}
                tmp = root.with_name(f"zarr.json.{os.getpid()}.partial")
                tmp.write_text(json.dumps(meta, separators=(",", ":")))
                os.replace(tmp, root)
        except (OSError, ValueError):
            return False
        return True

    def _node_metadata(self) -> dict[str, Any]:
        """Every node's metadata below the root as zarr's consolidated metadata holds it
        (path -> its zarr.json; groups with an empty consolidated part), from the files;
        not the checkpoints (granflow's own, and rewritten all the time)."""
        out: dict[str, Any] = {}
        for dirpath, dirnames, files in os.walk(self.path):
            rel = Path(dirpath).relative_to(self.path)
            dirnames.sort()
            if rel.parts:
                if "zarr.json" not in files:
                    dirnames[:] = []  # (no node: nothing of zarr's below it)
                    continue
                node = json.loads((Path(dirpath) / "zarr.json").read_text())
                if node.get("node_type") == "group":
                    node["consolidated_metadata"] = {"kind": "inline", "must_understand": False, "metadata": {}}
                else:
                    dirnames[:] = []  # (an array: its chunks)
                out[rel.as_posix()] = node
            if len(rel.parts) == 2 and rel.parts[0] == "points":
                dirnames[:] = [d for d in dirnames if d != "checkpoints"]
        return out

    # -- points
    def points(self) -> list[str]:
        """Ids of the points in the store, sorted."""
        return sorted(_open_group(self._store, path="points", mode="r" if self.mode == "r" else "r+",
                                      zarr_format=3).group_keys())

    def has_point(self, point_id: str) -> bool:
        return (self.path / "points" / _check_name(point_id, "point id") / "zarr.json").is_file()

    def point(self, point_id: str, attrs: Mapping[str, Any] | None = None,
              depends: Mapping[str, Any] | None = None,
              same: Callable[[dict, dict], bool] | None = None) -> PointStore:
        """The point ``points/<point_id>``, created (status 'running') if missing in mode 'a'.

        ``attrs`` (the point's parameters) are stored on creation; for an existing point
        they must equal the stored ones (StoreMismatchError otherwise), so that a resumed
        sweep cannot silently reuse a point id for different parameters.  ``depends`` (what
        the point's results depend on: spec entries and their hash, the engine source's
        hash; granflow.runner.resume) is stored on creation too; for an existing point that
        recorded one, the two must be equal (StoreMismatchError naming the keys).
        """
        _check_name(point_id, "point id")
        params = _jsonable(dict(attrs)) if attrs is not None else None
        deps = _jsonable(dict(depends)) if depends is not None else None
        if not self.has_point(point_id):
            if self.mode == "r":
                raise KeyError(f"no point {point_id!r} in {self.path}")
            new = {"params": params or {}, "status": "running", "result": None}
            if deps is not None:
                new["depends"] = deps
            _open_group(self._store, path="points", mode="r+", zarr_format=3).create_group(
                point_id, attributes=new)
        pt = PointStore(self, point_id)
        if params is not None:
            diff = _diff(pt.attrs, params)
            if diff:
                raise StoreMismatchError(
                    f"point {point_id!r} exists with different attrs (differs at: {', '.join(diff)})")
        if deps is not None:
            old = pt.depends
            diff = _diff(old, deps) if old is not None else []
            if diff and same is not None and same(old, deps):
                if self.mode != "r":
                    pt._group().update_attributes({"depends": deps})
                diff = []
            if diff:
                raise StoreMismatchError(
                    f"point {point_id!r} was computed with different inputs (differs at: "
                    f"{', '.join(diff[:10])}); rerun into a new folder, or undo the change")
        return pt

    def delete_point(self, point_id: str) -> None:
        """Remove the point ``points/<point_id>`` and everything under it (to compute it
        again from the start); the caller must be its only writer."""
        if self.mode == "r":
            raise PermissionError("store opened read-only")
        shutil.rmtree(self.path / "points" / _check_name(point_id, "point id"), ignore_errors=True)
        self.consolidate()

    def point_dirs(self) -> list[str]:
        """Ids of the points from the file system (a point whose metadata is damaged is
        listed too, unlike :meth:`points`)."""
        return _children(self.path / "points")

    def problems(self) -> list[tuple[str, str]]:
        """Every damaged part of the store, as ``(path inside the store, what is wrong)``:
        group metadata that does not parse, and arrays whose committed rows cannot be read
        back or (in stores that write every chunk) miss a chunk file.  Reads everything."""
        out: list[tuple[str, str]] = []
        for sub in ("", "points"):
            try:
                _open_group(self._store, path=sub, mode="r", zarr_format=3).attrs.asdict()
            except Exception as exc:
                out.append((f"{sub + '/' if sub else ''}zarr.json", f"unreadable ({_why(exc)})"))
                return out
        for pid in self.point_dirs():
            out += PointStore(self, pid).problems(checkpoints="all")
        return out

    def array_damage(self, path: str) -> str | None:
        """What is wrong with the array at ``path`` inside the store (a chunk file missing,
        a chunk that does not decode, metadata that does not parse), or None."""
        try:
            arr = zarr.open_array(store=self._store, path=path, mode="r", zarr_format=3)
        except Exception as exc:
            return f"metadata unreadable ({_why(exc)})"
        return _array_problem(self.path, path, arr, None)

    def __repr__(self) -> str:
        return f"RunStore({str(self.path)!r}, mode={self.mode!r})"


# ------------------------------------------------------------------------- PointStore
class PointStore:
    """One sweep point: the group ``points/<point_id>`` (see the module docstring)."""

    def __init__(self, run: RunStore, point_id: str) -> None:
        self.run = run
        self.id = point_id
        self.path = f"points/{point_id}"  # group path inside the store (for xarray's group=)
        self._store = run._store
        self._writable = run.mode != "r"

    def __repr__(self) -> str:
        return f"PointStore({str(self.run.path)!r}, {self.id!r})"

    # -- low-level access
    def _group(self, sub: str = "", create: bool = False, attributes: dict | None = None) -> zarr.Group:
        path = f"{self.path}/{sub}" if sub else self.path
        if create:
            if not self._writable:
                raise PermissionError("store opened read-only")
            if not (self.run.path / path / "zarr.json").is_file():
                return _open_group(self._store, path=path, mode="w", zarr_format=3, attributes=attributes or {})
        return _open_group(self._store, path=path, mode="r+" if self._writable else "r", zarr_format=3)

    def has_group(self, sub: str) -> bool:
        """Whether the point has the sub-group ``sub`` ("series", "snapshots", ...)."""
        return (self.run.path / self.path / sub / "zarr.json").is_file()

    # -- status
    @property
    def attrs(self) -> dict[str, Any]:
        """The point's parameters, as given to RunStore.point()."""
        return self._group().attrs.get("params", {})

    @property
    def depends(self) -> dict[str, Any] | None:
        """What the point's results depend on, as recorded when it was created (None for
        points of older stores): ``{"spec": {key: value}, "spec_sha256", "engine_sha256"}``."""
        return self._group().attrs.get("depends")

    @property
    def status(self) -> str:
        return self._group().attrs.get("status", "running")

    @property
    def is_done(self) -> bool:
        return self.status == "done"

    @property
    def result(self) -> dict[str, Any] | None:
        return self._group().attrs.get("result")

    @property
    def digests(self) -> dict[str, Any] | None:
        """The digests recorded when the point was marked done (granflow.store.digests), or
        None (running, or done before digests were recorded)."""
        return self._group().attrs.get("digests")

    def array_paths(self) -> list[str]:
        """Paths (relative to the point's group) of its arrays, checkpoints left out, from the
        file system: ``series/t``, ``fields/phi``, ``snapshots/x``, ``contacts/f_n``..."""
        base = self.run.path / self.path
        out = []
        for dirpath, dirnames, files in os.walk(base):
            rel = Path(dirpath).relative_to(base)
            dirnames.sort()
            if not rel.parts:
                dirnames[:] = [d for d in dirnames if d != "checkpoints"]
                continue
            if "zarr.json" not in files:
                dirnames[:] = []          # (no node: nothing of zarr's below it)
                continue
            try:
                kind = json.loads((Path(dirpath) / "zarr.json").read_text()).get("node_type")
            except (OSError, ValueError, AttributeError):
                kind = None               # unreadable metadata: problems() names it
            if kind == "array":
                out.append(rel.as_posix())
                dirnames[:] = []          # (its chunks)
        return out

    def array(self, rel: str) -> zarr.Array:
        """The array at ``rel`` under the point's group (``snapshots/x``), read-only."""
        return zarr.open_array(store=self._store, path=f"{self.path}/{rel}", mode="r",
                               zarr_format=3)

    def mark_done(self, result: Mapping[str, Any], *, drop_checkpoints: bool = False) -> None:
        """Record the point's result and mark it done (one atomic attribute write); then keep
        only its last checkpoint (``drop_checkpoints``: none) and consolidate the store's
        metadata (:meth:`RunStore.consolidate`).  A running point keeps KEEP_CHECKPOINTS.

        The same write records the ``digests`` of the result and of every array of the point
        but its checkpoints (granflow.store.digests: SHA-256 of the decoded values), so a
        done point always has them and ``granflow info --verify`` can tell what changed."""
        result = _jsonable(dict(result))
        self._group().update_attributes({"status": "done", "result": result,
                                         "digests": point_digests(self, result)})
        if self.has_group("checkpoints"):
            if drop_checkpoints:
                del self._group()["checkpoints"]
            else:
                keep = set(self.checkpoint_names()[:1])
                for o in self._checkpoint_names():
                    if o not in keep:
                        self._drop(o)
        self.run.consolidate()

    # -- time series
    def _series_sub(self, name: str) -> str:
        """The group of series ``name`` under the point: ``<name>``, beside the fields and
        snapshots."""
        _check_name(name, "series name")
        if name in RESERVED:
            raise ValueError(f"{name!r} is not a series name: the point's {name} group has it")
        return name

    def series_names(self) -> list[str]:
        return [k for k in _children(self.run.path / self.path) if k not in RESERVED]

    def series_group(self, name: str) -> zarr.Group:
        """The zarr group of the time series ``name``."""
        return self._group(self._series_sub(name))

    def write_series(self, name: str, data: Mapping[str, Any], dim: str | None = None) -> None:
        """(Re)write series ``name`` from equal-length 1-D columns along dimension ``dim``
        (default: ``t`` when a column is the time ``t``, so it is the series' index
        coordinate, else ``sample``).  The columns ``t`` and
        ``step`` are coordinates of the others (their ``coordinates`` attribute)."""
        cols = {_check_name(k, "column"): _as_array(v, f"series {name}.{k}") for k, v in data.items()}
        lengths = {v.shape for v in cols.values()}
        if not cols or len(lengths) != 1 or len(next(iter(lengths))) != 1:
            raise ValueError(f"series {name!r}: columns must be 1-D arrays of one length, got {lengths}")
        if dim is None:
            dim = "t" if "t" in cols else "sample"
        sub = self._series_sub(name)
        g = _open_group(self._store, path=f"{self.path}/{sub}", mode="w",
                        zarr_format=3, attributes={"dim": dim, "columns": list(cols), "n": 0})
        n = next(iter(lengths))[0]
        coords = " ".join(c for c in ("t", "step") if c in cols and c != dim)
        for k, v in cols.items():
            attrs = array_attrs(k)
            if coords and k not in ("t", "step"):
                attrs["coordinates"] = coords
            a = g.create_array(k, shape=(n,), dtype=v.dtype, chunks=(SERIES_CHUNK,), fill_value=_fill(v.dtype),
                               dimension_names=(dim,), attributes=attrs, **_codecs())
            a[:] = v
        g.update_attributes({"n": n})

    def append_series(self, name: str, row: Mapping[str, Any], dim: str | None = None) -> int:
        """Append one row (scalars) or a block (equal-length 1-D arrays); returns the new length.

        The first append creates the series with the row's columns and dtypes.
        """
        vals = {k: np.atleast_1d(_as_array(v, f"series {name}.{k}")) for k, v in row.items()}
        m = {v.shape for v in vals.values()}
        if not vals or len(m) != 1 or len(next(iter(m))) != 1:
            raise ValueError(f"series {name!r}: a row is scalars or equal-length 1-D arrays, got shapes {m}")
        m = next(iter(m))[0]
        if not self.has_group(self._series_sub(name)):
            self.write_series(name, {k: v[:0] for k, v in vals.items()}, dim=dim)
        g = self.series_group(name)
        if dim is not None and dim != g.attrs["dim"]:
            raise ValueError(f"series {name!r} has dim {g.attrs['dim']!r}, not {dim!r}")
        if set(vals) != set(g.attrs["columns"]):
            raise ValueError(f"series {name!r} has columns {g.attrs['columns']}, row has {sorted(vals)}")
        n = int(g.attrs["n"])
        for k in g.attrs["columns"]:
            a = g[k]
            a.resize((n + m,))  # also cuts rows left over by an interrupted append
            a[n:] = vals[k]
        g.update_attributes({"n": n + m})  # commit
        return n + m

    def n_samples(self, name: str) -> int:
        return int(self.series_group(name).attrs["n"]) if self.has_group(self._series_sub(name)) else 0

    def read_series(self, name: str) -> dict[str, np.ndarray]:
        g = self.series_group(name)
        n = int(g.attrs["n"])
        return {k: g[k][:n] for k in g.attrs["columns"]}

    # -- fields (time-averaged profiles)
    def field_names(self) -> list[str]:
        if not self.has_group("fields"):
            return []
        g = self._group("fields")
        coords = set(g.attrs.get("coords", []))
        return sorted(k for k in g.array_keys() if k not in coords)

    def write_field(self, name: str, array: Any, dims: tuple[str, ...],
                    coords: Mapping[str, Any] | None = None) -> None:
        """(Re)write field ``name`` with dimension names ``dims`` and coordinates ``coords``.

        All fields of a point form one Dataset, so a dim must have one length and one
        coordinate across fields (ValueError otherwise), as xarray requires.
        """
        _check_name(name, "field name")
        a = _as_array(array, f"field {name}")
        dims = tuple(dims)
        coords = {k: _as_array(v, f"coordinate {k}") for k, v in (coords or {}).items()}
        if a.ndim != len(dims) or len(set(dims)) != len(dims):
            raise ValueError(f"field {name!r}: shape {a.shape} does not match distinct dims {dims}")
        sizes = dict(zip(dims, a.shape))
        for k, c in coords.items():
            if k not in sizes or c.shape != (sizes[k],):
                raise ValueError(f"coordinate {k!r}: must be 1-D of the length of dim {k!r} of {name!r}")
        g = self._group("fields", create=True, attributes={"coords": []})
        known = set(g.attrs.get("coords", []))
        if name in known:
            raise ValueError(f"{name!r} is a coordinate of the fields group")
        others = {}  # dim -> size in the other fields
        for k in g.array_keys():
            if k != name and k not in known:
                arr = g[k]
                others.update(zip(arr.metadata.dimension_names, arr.shape))
        for d, s in sizes.items():
            if d in others and others[d] != s:
                raise ValueError(f"field {name!r}: dim {d!r} has length {s}, other fields have {others[d]}")
        for k, c in coords.items():
            if k in known and k in others:  # shared with other fields: must be identical
                if not np.array_equal(g[k][:], c):
                    raise ValueError(f"coordinate {k!r} differs from the one the other fields use")
                continue
            g.create_array(k, shape=c.shape, dtype=c.dtype, chunks=(max(1, c.size),), fill_value=_fill(c.dtype),
                           dimension_names=(k,), overwrite=True, attributes=array_attrs(k),
                           **_codecs())[:] = c
        g.update_attributes({"coords": sorted(known | set(coords))})
        chunks = tuple(max(1, s) for s in a.shape)
        z = g.create_array(name, shape=a.shape, dtype=a.dtype, chunks=chunks, fill_value=_fill(a.dtype),
                           dimension_names=dims, overwrite=True, attributes=array_attrs(name),
                           **_codecs())
        z[...] = a

    def profile_dim(self) -> str | None:
        """The fields' profile coordinate, ``z`` or ``r``, or None when there is none."""
        if not self.has_group("fields"):
            return None
        coords = self._group("fields").attrs.get("coords", [])
        return next((c for c in ("z", "r") if c in coords), None)

    def read_field(self, name: str) -> np.ndarray:
        """Field (or coordinate) ``name``; ``line`` names the profile coordinate (``z`` or
        ``r``, :meth:`profile_dim`)."""
        g = self._group("fields")
        _check_name(name, "field name")
        if name == "line" and name not in g.array_keys():
            name = self.profile_dim() or name
        return g[name][...]

    # -- snapshots
    def snapshots_group(self, create: bool = False) -> zarr.Group:
        """The zarr group of the snapshots (created empty with ``create``)."""
        return self._group("snapshots", create=create, attributes={"n": 0, "chunk": SNAPSHOT_CHUNK})

    @property
    def n_snapshots(self) -> int:
        return int(self.snapshots_group().attrs["n"]) if self.has_group("snapshots") else 0

    def _n_grains(self, g: zarr.Group) -> int | None:
        for k in g.array_keys():
            dn = g[k].metadata.dimension_names
            if dn and "grain" in dn:
                return g[k].shape[dn.index("grain")]
            rle = g[k].attrs.get("rle") if k.endswith("_run_values") else None
            if rle and "grain" in rle["dims"]:
                return rle["shape"][rle["dims"].index("grain")]
        return None

    def _snapshot_arrays(self, g: zarr.Group) -> dict[str, bool]:
        """The snapshot keys as written (a categorical array once, not as its run arrays)
        -> whether it is per frame."""
        out = {}
        keys = set(g.array_keys())
        for k in keys:
            base = k.rsplit("_run_", 1)[0] if k.endswith(RLE_SUFFIXES) else None
            if base is None or not _is_runs(g, base, keys):
                out[k] = g[k].metadata.dimension_names[0] == "frame"
            elif k.endswith("_run_values"):
                out[base] = bool(g[k].attrs["rle"]["per_frame"])
        return dict(sorted(out.items()))

    def _categorical(self, v: np.ndarray) -> bool:
        """Written as run values and lengths (an int or bool array)."""
        return v.ndim > 0 and v.dtype.kind in "biu"

    def _create_runs(self, g: zarr.Group, k: str, v: np.ndarray, dims: tuple[str, ...], per_frame: bool,
                     shape: tuple[int, ...]) -> None:
        """The plain pair ``<k>_run_values``/``<k>_run_lengths`` (dim ``<k>_run``) of a
        categorical array, and per frame ``<k>_run_end`` (docs/store.md)."""
        if per_frame:  # (filled frame by frame; lengths of at most one frame's elements)
            values, lengths = v.reshape(-1)[:0], np.zeros(0, np.uint32)
            chunk, codecs = (RUN_CHUNK,), _codecs()
        else:          # (a few runs: the smallest unsigned type, no compressor)
            values, lengths = rle_encode(v)
            top = int(lengths.max()) if lengths.size else 0
            lengths = lengths.astype(next(t for t in (np.uint8, np.uint16, np.uint32, np.uint64)
                                          if top <= np.iinfo(t).max))
            chunk, codecs = (max(1, values.size),), {"compressors": None, "filters": None}
        rle = {"of": k, "dims": list(dims), "shape": list(shape), "order": "C", "per_frame": per_frame}
        attrs = array_attrs(k)
        g.create_array(f"{k}_run_values", shape=values.shape, dtype=v.dtype, chunks=chunk,
                       fill_value=_fill(v.dtype), dimension_names=(f"{k}_run",), overwrite=True,
                       attributes={**attrs, "long_name": f"run values of {attrs['long_name']}", "rle": rle},
                       **codecs)[:] = values
        g.create_array(f"{k}_run_lengths", shape=lengths.shape, dtype=lengths.dtype, chunks=chunk, fill_value=0,
                       dimension_names=(f"{k}_run",), overwrite=True,
                       attributes={"long_name": f"run lengths of {k}", "units": "1"}, **codecs)[:] = lengths
        if per_frame:
            g.create_array(f"{k}_run_end", shape=(0,), dtype=np.int64, chunks=(SNAPSHOT_CHUNK,), fill_value=0,
                           dimension_names=("frame",), overwrite=True,
                           attributes={"long_name": f"number of runs of {k} up to this frame", "units": "1"},
                           **_codecs())

    def _append_runs(self, g: zarr.Group, k: str, n: int, v: np.ndarray) -> None:
        """Frame ``n`` of the categorical ``k``: its runs after those of the committed frames
        (cutting any an interrupted append left), then its end offset."""
        values, lengths = rle_encode(v)
        end = g[f"{k}_run_end"]
        lo = int(end[n - 1]) if n else 0
        for name, part in ((f"{k}_run_values", values), (f"{k}_run_lengths", lengths)):
            a = g[name]
            a.resize((lo + part.size,))
            a[lo:] = part
        end.resize((n + 1,))
        end[n] = lo + values.size

    def _read_categorical(self, g: zarr.Group, k: str, frame: int | None = None) -> np.ndarray:
        """The categorical ``k`` expanded (``frame``: that frame's array)."""
        return expand_runs(g, k, frame)

    def write_grains(self, radius: Any, kind: Any, **categorical: Any) -> None:
        """Per-grain constants, dims ("grain",): ``radius`` (float, compressed), ``kind``
        and further ``categorical`` int/bool arrays (run-length encoded)."""
        arrays = {"radius": _as_array(radius, "radius"), "kind": _as_array(kind, "kind")}
        arrays.update({_check_name(k, "grain array"): _as_array(v, k) for k, v in categorical.items()})
        n = arrays["radius"].shape
        for k, v in arrays.items():
            if v.ndim != 1 or v.shape != n:
                raise ValueError(f"grain array {k!r} must be 1-D of length {n[0] if n else '?'}, got {v.shape}")
            if k != "radius" and v.dtype.kind not in "biu":
                raise TypeError(f"grain array {k!r} is categorical and must be int/bool, got {v.dtype}")
        g = self.snapshots_group(create=True)
        ng = self._n_grains(g)
        if ng is not None and ng != n[0]:
            raise ValueError(f"{n[0]} grains given, the snapshots have {ng}")
        for k, v in arrays.items():
            if k != "radius" and self._categorical(v):
                self._create_runs(g, k, v, ("grain",), False, v.shape)
                continue
            g.create_array(k, shape=v.shape, dtype=v.dtype, chunks=(max(1, v.size),), fill_value=_fill(v.dtype),
                           dimension_names=("grain",), overwrite=True, attributes=array_attrs(k),
                           **_codecs())[:] = v

    def append_snapshot(self, frame: Mapping[str, Any]) -> int:
        """Append one frame; returns the new number of snapshots.

        0-d values (time, step) become (frame,) arrays (``t`` and ``step`` are coordinates
        of the others); array values are per grain, first axis N, stored (frame, grain,
        i, j...) in chunks of SNAPSHOT_CHUNK frames: floats blosc-compressed, ints/bools
        (flags) run-length encoded (docs/store.md). Every frame must have the keys and
        shapes of the first.
        """
        return self.append_snapshots([frame])

    def append_snapshots(self, frames: Sequence[Mapping[str, Any]]) -> int:
        """Append several frames at once (as :meth:`append_snapshot` does one: every frame
        checked before anything is written, one resize and one write per array, the frame
        count committed last); returns the new number of snapshots.  A run buffers its
        frames and writes them so: a frame at a time, zarr's metadata reads and writes cost
        more than the data (39 ms per frame of 1288 grains, measured)."""
        frames = [{_check_name(k, "snapshot key"): _as_array(v, f"snapshot {k}")
                   for k, v in f.items()} for f in frames]
        if not frames:
            return self.n_snapshots
        per_grain = [{v.shape[0] for v in f.values() if v.ndim} for f in frames]
        for grains in per_grain:
            if len(grains) > 1:
                raise ValueError(f"per-grain snapshot arrays disagree on the number of grains: {sorted(grains)}")
        vals, grains = frames[0], per_grain[0]
        g = self.snapshots_group(create=True)
        n = int(g.attrs["n"])
        per_frame = [k for k, f in self._snapshot_arrays(g).items() if f]
        if n == 0 and not per_frame:
            ng = self._n_grains(g)
            if grains and ng is not None and ng != next(iter(grains)):
                raise ValueError(f"frame has {next(iter(grains))} grains, write_grains gave {ng}")
            coords = " ".join(c for c in ("t", "step") if c in vals and vals[c].ndim == 0)
            for k, v in vals.items():
                dims = ("frame",) + (("grain",) + _GRAIN_DIMS[: v.ndim - 1] if v.ndim else ())
                if self._categorical(v):
                    self._create_runs(g, k, v, dims, True, (0,) + v.shape)
                    continue
                attrs = array_attrs(k)
                if coords and k not in ("t", "step"):
                    attrs["coordinates"] = coords
                g.create_array(k, shape=(0,) + v.shape, dtype=v.dtype, chunks=(SNAPSHOT_CHUNK,) + v.shape,
                               fill_value=_fill(v.dtype), dimension_names=dims, attributes=attrs,
                               **_codecs())
            per_frame = list(vals)
        for f in frames:
            if set(per_frame) != set(f):
                raise ValueError(f"snapshot keys {sorted(f)} differ from the stored {sorted(per_frame)}")
        keys = set(g.array_keys())
        runs = {k: _is_runs(g, k, keys) for k in vals}
        arrays = {k: g[k] for k in vals if not runs[k]}
        for k in vals:
            shape = (tuple(g[f"{k}_run_values"].attrs["rle"]["shape"][1:]) if runs[k]
                     else arrays[k].shape[1:])
            for f in frames:
                if f[k].shape != shape:
                    raise ValueError(f"snapshot {k!r}: shape {f[k].shape}, stored frames have {shape}")
        m = len(frames)
        for k in vals:
            if runs[k]:
                for j, f in enumerate(frames):
                    self._append_runs(g, k, n + j, f[k])
                continue
            a = arrays[k]
            a.resize((n + m,) + a.shape[1:])  # also cuts a frame left over by an interrupted append
            a[n:n + m] = np.stack([f[k] for f in frames])
        g.update_attributes({"n": n + m})  # commit
        return n + m

    def read_snapshot(self, k: int) -> dict[str, Any]:
        """Frame ``k`` (negative counts from the end) plus the per-grain constants
        (categorical arrays expanded)."""
        g = self.snapshots_group()
        n = int(g.attrs["n"])
        if not -n <= k < n:
            raise IndexError(f"snapshot {k} out of range ({n} snapshots)")
        k %= n
        out = {}
        for name, per_frame in self._snapshot_arrays(g).items():
            if _is_runs(g, name):
                out[name] = self._read_categorical(g, name, k if per_frame else None)
                continue
            a = g[name]
            out[name] = a[k] if per_frame else a[...]
        return out

    # -- truncation (resume)
    def truncate(self, n_samples: int | Mapping[str, int] | None = None, n_snapshots: int | None = None) -> None:
        """Cut series back to ``n_samples`` rows (one int for all series, or per name;
        series not named in a mapping are left alone) and snapshots to ``n_snapshots``.
        None leaves that part alone. Also removes rows of interrupted appends."""
        if n_samples is not None:
            want = n_samples if isinstance(n_samples, Mapping) else {s: n_samples for s in self.series_names()}
            for s, m in want.items():
                if not self.has_group(self._series_sub(s)):
                    continue
                g = self.series_group(s)
                m = min(int(m), int(g.attrs["n"]))
                g.update_attributes({"n": m})  # un-commit first: then a kill mid-way is harmless
                for k in g.attrs["columns"]:
                    g[k].resize((m,))
        if n_snapshots is not None and self.has_group("snapshots"):
            g = self.snapshots_group()
            m = min(int(n_snapshots), int(g.attrs["n"]))
            g.update_attributes({"n": m})  # un-commit first: then a kill mid-way is harmless
            for k, per_frame in self._snapshot_arrays(g).items():
                if _is_runs(g, k):
                    if per_frame:
                        end = g[f"{k}_run_end"]
                        runs = int(end[m - 1]) if m else 0
                        end.resize((m,))
                        g[f"{k}_run_values"].resize((runs,))
                        g[f"{k}_run_lengths"].resize((runs,))
                    continue
                a = g[k]
                if per_frame:
                    a.resize((m,) + a.shape[1:])

    def lengths(self) -> dict[str, Any]:
        """Committed lengths: {"series": {name: n}, "snapshots": n}."""
        return {"series": {s: self.n_samples(s) for s in self.series_names()}, "snapshots": self.n_snapshots}

    # -- checkpoints
    def _checkpoint_names(self) -> list[str]:
        """Checkpoint groups on disk (complete or not), oldest first, from the file system."""
        return [k for k in _children(self.run.path / self.path / "checkpoints") if re.fullmatch(r"c\d{8}", k)]

    def _latest_name(self) -> str | None:
        if not self.has_group("checkpoints"):
            return None
        return self._group("checkpoints").attrs.get("latest")

    def write_checkpoint(self, state: Mapping[str, Any], extra: Mapping[str, Any] | None = None) -> str:
        """Write a crash-safe checkpoint; returns its name (``c<seq>``).

        ``state``: name -> numpy array or scalar (numbers/bools), restored bitwise.
        ``extra``: JSON-able. The committed series/snapshot lengths are recorded too, and a
        digest of every array.  The previous complete checkpoint is kept (KEEP_CHECKPOINTS),
        older ones and leftovers of interrupted writes are deleted.
        """
        entries: dict[str, str] = {}
        arrays: dict[str, np.ndarray] = {}
        for k, v in state.items():
            _check_name(k, "state key")
            arrays[k] = _as_array(v, f"state {k}")
            entries[k] = ("ndarray" if isinstance(v, np.ndarray) else
                          "numpy" if isinstance(v, np.generic) else "python")
        extra = _jsonable(dict(extra or {}))
        step = extra.get("step", state.get("step"))
        step = int(step) if isinstance(step, (int, np.integer)) or (
            isinstance(step, (float, np.floating)) and math.isfinite(step)) else None
        ck = self._group("checkpoints", create=True, attributes={"latest": None})
        old = self._checkpoint_names()
        seq = int(old[-1][1:]) + 1 if old else 0  # past any leftover of a crashed write
        name = f"c{seq:08d}"
        g = ck.create_group(name, attributes={"complete": False}, overwrite=True)
        for k, a in arrays.items():
            z = g.create_array(k, shape=a.shape, dtype=a.dtype, chunks=tuple(max(1, s) for s in a.shape) or "auto",
                               fill_value=_fill(a.dtype), attributes=array_attrs(k, "checkpoint"),
                               **_codecs())
            z[...] = a
        _stage("arrays-written")
        g.update_attributes({"complete": True, "entries": entries, "extra": extra,
                             "lengths": self.lengths(), "step": step,
                             "digests": {k: _digest(a) for k, a in arrays.items()}})
        _stage("before-pointer")
        ck.update_attributes({"latest": name})  # the commit: one atomically replaced file
        _stage("after-pointer")
        keep = set(self.checkpoint_names()[:KEEP_CHECKPOINTS])
        for o in old:  # older checkpoints, and leftovers of crashed writes
            if o not in keep:
                self._drop(o)
        self.run.consolidate()  # (so that xarray sees the point as far as it has come)
        return name

    def _drop(self, name: str) -> None:
        try:
            del self._group("checkpoints")[name]
        except Exception:  # damaged metadata: remove the files
            shutil.rmtree(self.run.path / self.path / "checkpoints" / name, ignore_errors=True)

    def checkpoint_names(self) -> list[str]:
        """The committed, complete checkpoints, newest first: the ``latest`` one and the
        complete ones before it (a checkpoint written after ``latest`` was never committed)."""
        latest = None
        try:
            latest = self._latest_name()
        except Exception:  # damaged pointer: every complete checkpoint is a candidate
            pass
        out = []
        for k in reversed(self._checkpoint_names()):
            if latest is not None and k > latest:
                continue
            try:
                if self._group(f"checkpoints/{k}").attrs.get("complete"):
                    out.append(k)
            except Exception:
                out.append(k)  # unreadable metadata: listed, so that it is reported
        return out

    def checkpoint_info(self, name: str | None = None) -> dict[str, Any] | None:
        """Attributes of checkpoint ``name`` (default: the current one) -- name, step, extra,
        lengths -- or None if there is none."""
        if name is None:
            name = self._latest_name()
            if name is None:
                return None
        return {"name": name, **self._group(f"checkpoints/{name}").attrs.asdict()}

    def checkpoint_problem(self, name: str) -> tuple[str, str] | None:
        """``(path, what is wrong)`` if checkpoint ``name`` cannot be restored as written:
        metadata that does not parse or is not of the layout written (:data:`CHECKPOINT_KEYS`),
        an array missing or unreadable, or one whose content no longer matches the digest
        recorded when it was written; else None."""
        base = f"{self.path}/checkpoints/{name}"
        try:
            info = self.checkpoint_info(name)
        except Exception as exc:
            return f"{base}/zarr.json", f"unreadable ({_why(exc)})"
        if not info.get("complete"):
            return base, "incomplete (its write was interrupted)"
        missing = [k for k in CHECKPOINT_KEYS if k not in info]
        if missing:
            return (f"{base}/zarr.json", f"a checkpoint layout this granflow does not read (without "
                    f"{', '.join(missing)}); it reads checkpoints with {', '.join(CHECKPOINT_KEYS)}")
        g = self._group(f"checkpoints/{name}")
        digests = info["digests"]
        for k in info["entries"]:
            try:
                a = np.asarray(g[k][...])
            except Exception as exc:
                what = "missing" if isinstance(exc, (KeyError, FileNotFoundError)) or \
                    type(exc).__name__ in ("ArrayNotFoundError", "NodeNotFoundError",
                                           "PathNotFoundError") else f"unreadable ({_why(exc)})"
                return f"{base}/{k}", what
            if _digest(a) != digests.get(k):
                return f"{base}/{k}", "its content does not match the digest written with it"
        return None

    def read_checkpoint(self, name: str | None = None) -> tuple[dict[str, Any], dict[str, Any]] | None:
        """Checkpoint ``name`` (default: the current one) as ``(state, extra)``, or None if
        there is none; StoreDamaged if it cannot be restored as written."""
        if name is None:
            name = self._latest_name()
            if name is None:
                return None
        bad = self.checkpoint_problem(name)
        if bad is not None:
            raise StoreDamaged(self.run.path, *bad)
        info = self.checkpoint_info(name)
        g = self._group(f"checkpoints/{name}")
        state: dict[str, Any] = {}
        for k, how in info["entries"].items():
            a = np.asarray(g[k][...])  # zarr hands 0-d arrays back as numpy scalars
            state[k] = a if how == "ndarray" else a[()] if how == "numpy" else a.item()
        return state, info["extra"]

    def rows_problem(self, lengths: Mapping[str, Any]) -> tuple[str, str] | None:
        """The first damaged part among the rows a checkpoint with these ``lengths`` keeps
        (series rows and snapshot frames up to them), or None."""
        probs = self.problems(fields=False, checkpoints=None, lengths=lengths, grains=False)
        return probs[0] if probs else None

    def latest_good_checkpoint(self, on_skip: Callable[[str, str, str], None] | None = None):
        """The newest checkpoint that can be restored, and whose kept rows can be read, as
        ``(state, extra)`` (None if there is none).  Damaged newer ones are deleted and the
        ``latest`` pointer is moved to the one returned; ``on_skip(name, path, reason)`` is
        called for each one skipped.  Without a usable one, every checkpoint is deleted."""
        names = self.checkpoint_names()
        for name in names:
            bad = self.checkpoint_problem(name)
            if bad is None:
                bad = self.rows_problem(self.checkpoint_info(name)["lengths"])
            if bad is None:
                if name != names[0] or self._pointer() != name:
                    self._set_latest(name)
                    for o in self._checkpoint_names():
                        if o > name:
                            self._drop(o)
                return self.read_checkpoint(name)
            if on_skip is not None:
                on_skip(name, *bad)
        if names:
            shutil.rmtree(self.run.path / self.path / "checkpoints", ignore_errors=True)
        return None

    def _pointer(self) -> str | None:
        try:
            return self._latest_name()
        except Exception:
            return None

    def _set_latest(self, name: str | None) -> None:
        """Point ``latest`` at ``name`` (also when the group's metadata is damaged: it is
        then written anew, atomically, keeping the checkpoint groups under it)."""
        try:
            self._group("checkpoints").update_attributes({"latest": name})
        except Exception:
            meta = self.run.path / self.path / "checkpoints" / "zarr.json"
            tmp = meta.with_name(f"zarr.json.{os.getpid()}.partial")
            tmp.write_text(json.dumps({"zarr_format": 3, "node_type": "group",
                                       "attributes": {"latest": name}}))
            os.replace(tmp, meta)

    # -- damage
    def problems(self, *, series: bool = True, fields: bool = True, snapshots: bool = True,
                 checkpoints: str | None = "latest", lengths: Mapping[str, Any] | None = None,
                 grains: bool = True) -> list[tuple[str, str]]:
        """Damaged parts of the point, as ``(path inside the store, what is wrong)``.

        Reads back the committed rows of the series (``lengths["series"][name]`` rows when
        given) and snapshots (``lengths["snapshots"]`` frames; ``grains``: also the
        per-grain constants), the fields, and the checkpoints (``"latest"``, ``"all"`` the
        committed ones, None: none)."""
        out: list[tuple[str, str]] = []
        base = self.run.path

        def group(sub):
            path = f"{self.path}/{sub}" if sub else self.path
            try:
                g = self._group(sub)
                g.attrs.asdict()
                return g
            except Exception as exc:
                out.append((f"{path}/zarr.json", f"unreadable ({_why(exc)})"))
                return None

        def array(g, sub, k, rows):
            path = f"{self.path}/{sub}/{k}"
            try:
                arr = g[k]
            except Exception as exc:
                out.append((path, f"metadata unreadable ({_why(exc)})"))
                return
            bad = _array_problem(base, path, arr, rows)
            if bad is not None:
                out.append((path, bad))

        if group("") is None:
            return out
        lengths = lengths or {}
        if series:
            want = lengths.get("series")
            for name in self.series_names():
                if want is not None and name not in want:
                    continue
                sub = self._series_sub(name)
                g = group(sub)
                if g is None:
                    continue
                n = int(g.attrs.get("n", 0)) if want is None else int(want[name])
                if want is not None and n > int(g.attrs.get("n", 0)):
                    out.append((f"{self.path}/{sub}/zarr.json",
                                f"{n} rows expected, {g.attrs.get('n', 0)} committed"))
                    continue
                for k in g.attrs.get("columns", []):
                    array(g, sub, k, n)
        if fields and self.has_group("fields"):
            g = group("fields")
            if g is not None:
                for k in _children(base / self.path / "fields"):
                    array(g, "fields", k, None)
        if snapshots and self.has_group("snapshots"):
            g = group("snapshots")
            if g is not None:
                n = int(g.attrs.get("n", 0)) if lengths.get("snapshots") is None else int(lengths["snapshots"])
                for k in _children(base / self.path / "snapshots"):
                    try:
                        per_frame = g[k].metadata.dimension_names[0] == "frame"
                        rows = n if per_frame else None
                        rle = (g[f"{k.rsplit('_run_', 1)[0]}_run_values"].attrs.get("rle")
                               if k.endswith(("_run_values", "_run_lengths"))
                               else None)
                        if rle:   # a categorical's runs: as many rows as the committed frames have
                            per_frame = bool(rle["per_frame"])
                            rows = (int(g[f"{rle['of']}_run_end"][n - 1]) if n else 0) if per_frame else None
                    except Exception as exc:
                        out.append((f"{self.path}/snapshots/{k}", f"metadata unreadable ({_why(exc)})"))
                        continue
                    if per_frame or grains:
                        array(g, "snapshots", k, rows)
        if checkpoints and (base / self.path / "checkpoints").is_dir():
            names = self.checkpoint_names()
            for name in names[:1] if checkpoints == "latest" else names:
                bad = self.checkpoint_problem(name)
                if bad is not None:
                    out.append(bad)
        return out

    def check(self, **kw: Any) -> None:
        """Raise StoreDamaged naming the first damaged part (:meth:`problems`), if any."""
        probs = self.problems(**kw)
        if probs:
            raise StoreDamaged.from_problems(self.run.path, probs)

    def resume(self, on_skip: Callable[[str, str, str], None] | None = None
               ) -> tuple[dict[str, Any], dict[str, Any]] | None:
        """Prepare to continue an interrupted point: take the newest usable checkpoint
        (:meth:`latest_good_checkpoint`; ``on_skip`` hears of damaged ones), truncate series
        and snapshots to the lengths it recorded (to empty if there is none) and return it.
        Rows written after the checkpoint will be written again."""
        # Temporary files of writes a kill interrupted (LocalStore writes <key>.<uuid>.partial
        # and renames it); safe to remove because this process is the point's only writer.
        for f in (self.run.path / self.path).rglob("*.partial"):
            f.unlink(missing_ok=True)
        ck = self.latest_good_checkpoint(on_skip)
        info = self.checkpoint_info() if ck is not None else None
        lengths = info["lengths"] if info else {"series": {}, "snapshots": 0}
        self.truncate({s: lengths["series"].get(s, 0) for s in self.series_names()}, lengths["snapshots"])
        return ck
