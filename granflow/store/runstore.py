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
import json
import os
import shutil
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import zarr

try:
    import fcntl
except ImportError:  # pragma: no cover (not POSIX: no lock, one writer at a time)
    fcntl = None

from granflow.store.base import StoreMismatchError, check_name, children, jsonable, open_group, why
from granflow.store.damage import array_problem
from granflow.store.point import PointStore
from granflow.store.snapshots import SNAPSHOT_CHUNK

# (StoreMismatchError and SNAPSHOT_CHUNK: the runner imports them from here)
__all__ = ["RunStore", "SNAPSHOT_CHUNK", "StoreMismatchError", "software_meta"]

FORMAT_KEY = "granflow_store"
FORMAT_VERSION = 2
#: the root's FORMAT_KEY attribute: the one layout written and read (every chunk written)
STORE_FORMAT = {"format": FORMAT_VERSION, "chunks": "all"}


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


def software_meta(**extra: Any) -> dict[str, Any]:
    """Software versions, git revision and host (:func:`granflow.provenance.provenance`),
    for ``meta``."""
    from granflow.provenance import provenance

    return jsonable(provenance(**extra))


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
        spec = jsonable(dict(spec))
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
        attrs = {FORMAT_KEY: dict(STORE_FORMAT), "spec": spec, "meta": jsonable(dict(meta or {})),
                 "created": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")}
        root = open_group(zarr.storage.LocalStore(path), mode="w-", zarr_format=3, attributes=attrs)
        root.create_group("points")
        store = cls(path, "a")
        store.consolidate()
        return store

    @classmethod
    def open(cls, path: str | os.PathLike, mode: str = "r") -> RunStore:
        """Open an existing run store, 'r' read-only or 'a' read/write."""
        return cls(path, mode)

    def _root(self) -> zarr.Group:
        return open_group(self._store, mode="r" if self.mode == "r" else "r+", zarr_format=3)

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
        new = jsonable({**(attrs or {}), **kw})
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
        return sorted(open_group(self._store, path="points", mode="r" if self.mode == "r" else "r+",
                                      zarr_format=3).group_keys())

    def has_point(self, point_id: str) -> bool:
        return (self.path / "points" / check_name(point_id, "point id") / "zarr.json").is_file()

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
        check_name(point_id, "point id")
        params = jsonable(dict(attrs)) if attrs is not None else None
        deps = jsonable(dict(depends)) if depends is not None else None
        if not self.has_point(point_id):
            if self.mode == "r":
                raise KeyError(f"no point {point_id!r} in {self.path}")
            new = {"params": params or {}, "status": "running", "result": None}
            if deps is not None:
                new["depends"] = deps
            open_group(self._store, path="points", mode="r+", zarr_format=3).create_group(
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
        shutil.rmtree(self.path / "points" / check_name(point_id, "point id"), ignore_errors=True)
        self.consolidate()

    def point_dirs(self) -> list[str]:
        """Ids of the points from the file system (a point whose metadata is damaged is
        listed too, unlike :meth:`points`)."""
        return children(self.path / "points")

    def problems(self) -> list[tuple[str, str]]:
        """Every damaged part of the store, as ``(path inside the store, what is wrong)``:
        group metadata that does not parse, and arrays whose committed rows cannot be read
        back or (in stores that write every chunk) miss a chunk file.  Reads everything."""
        out: list[tuple[str, str]] = []
        for sub in ("", "points"):
            try:
                open_group(self._store, path=sub, mode="r", zarr_format=3).attrs.asdict()
            except Exception as exc:
                out.append((f"{sub + '/' if sub else ''}zarr.json", f"unreadable ({why(exc)})"))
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
            return f"metadata unreadable ({why(exc)})"
        return array_problem(self.path, path, arr, None)

    def __repr__(self) -> str:
        return f"RunStore({str(self.path)!r}, mode={self.mode!r})"
