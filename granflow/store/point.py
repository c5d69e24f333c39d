"""One sweep point of a run store: the group ``points/<id>`` (layout in granflow.store.runstore).

:class:`PointStore` is its status and result, and through its parts its series and fields
(granflow.store.series), snapshots (granflow.store.snapshots), checkpoints
(granflow.store.checkpoints) and what of it is damaged (granflow.store.damage).
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import zarr

from granflow.store.base import jsonable, open_group
from granflow.store.checkpoints import PointCheckpoints
from granflow.store.damage import PointDamage
from granflow.store.digests import point_digests
from granflow.store.series import PointFields, PointSeries
from granflow.store.snapshots import PointSnapshots

__all__ = ["PointStore"]


class PointStore(PointSeries, PointFields, PointSnapshots, PointCheckpoints, PointDamage):
    """One sweep point: the group ``points/<point_id>`` (see granflow.store.runstore)."""

    def __init__(self, run, point_id: str) -> None:
        # (run: the granflow.store.runstore.RunStore, which imports this module)
        self.run = run
        self.id = point_id
        self.path = f"points/{point_id}"  # group path inside the store (for xarray's group=)
        self._store = run._store
        self._writable = run.mode != "r"

    def __repr__(self) -> str:
        return f"PointStore({str(self.run.path)!r}, {self.id!r})"

    def _group(self, sub: str = "", create: bool = False, attributes: dict | None = None) -> zarr.Group:
        path = f"{self.path}/{sub}" if sub else self.path
        if create:
            if not self._writable:
                raise PermissionError("store opened read-only")
            if not (self.run.path / path / "zarr.json").is_file():
                return open_group(self._store, path=path, mode="w", zarr_format=3, attributes=attributes or {})
        return open_group(self._store, path=path, mode="r+" if self._writable else "r", zarr_format=3)

    def has_group(self, sub: str) -> bool:
        """Whether the point has the sub-group ``sub`` ("series", "snapshots", ...)."""
        return (self.run.path / self.path / sub / "zarr.json").is_file()

    @property
    def attrs(self) -> dict[str, Any]:
        """The point's parameters, as given to RunStore.point()."""
        return self._group().attrs.get("params", {})

    @property
    def depends(self) -> dict[str, Any] | None:
        """What the point's results depend on, as recorded when it was created (None when it
        was created without): ``{"spec": {key: value}, "spec_sha256", "engine_sha256"}``."""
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
        None while it runs."""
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
        result = jsonable(dict(result))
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

    def truncate(self, n_samples: int | Mapping[str, int] | None = None, n_snapshots: int | None = None) -> None:
        """Cut series back to ``n_samples`` rows (one int for all series, or per name;
        series not named in a mapping are left alone) and snapshots to ``n_snapshots``.
        None leaves that part alone. Also removes rows of interrupted appends."""
        if n_samples is not None:
            self._truncate_series(n_samples)
        if n_snapshots is not None and self.has_group("snapshots"):
            self._truncate_snapshots(n_snapshots)

    def lengths(self) -> dict[str, Any]:
        """Committed lengths: {"series": {name: n}, "snapshots": n}."""
        return {"series": {s: self.n_samples(s) for s in self.series_names()}, "snapshots": self.n_snapshots}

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
