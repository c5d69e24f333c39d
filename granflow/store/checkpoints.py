"""A point's checkpoints, written so that a kill at any moment leaves one to resume from.

Each is a fresh group ``checkpoints/c<seq>``; only when its arrays, its digests and its
``complete`` flag are written does the ``latest`` pointer (one attribute file, replaced
atomically) switch to it, and only then are older ones deleted.  It records the committed
series and snapshot lengths (a resume truncates back to them) and a digest of every array;
one that does not match them is skipped for the one before (:meth:`latest_good_checkpoint`).
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import re
import shutil
from collections.abc import Callable, Mapping
from typing import Any

import numpy as np

from granflow.store.base import StoreDamaged, as_array, blosc_codecs, check_name, children, fill_for, jsonable, why
from granflow.store.names import array_attrs

__all__ = ["CHECKPOINT_KEYS", "KEEP_CHECKPOINTS", "PointCheckpoints"]

KEEP_CHECKPOINTS = 2  # complete checkpoints kept per point (the newest and its predecessor)
#: what a complete checkpoint's attributes hold besides ``complete`` (the one layout read)
CHECKPOINT_KEYS = ("entries", "extra", "lengths", "step", "digests")

# Test hook: called with a stage name at the steps of write_checkpoint, so a test can
# raise inside it to simulate a crash between two steps.
_crash_hook: Callable[[str], None] | None = None


def _stage(name: str) -> None:
    if _crash_hook is not None:
        _crash_hook(name)


def _digest(a: np.ndarray) -> str:
    """Content digest of an array (dtype, shape and bytes), for checkpoints."""
    a = np.ascontiguousarray(a)
    h = hashlib.blake2b(digest_size=16)
    h.update(f"{a.dtype.str}{a.shape}".encode())
    h.update(a.tobytes())
    return h.hexdigest()


class PointCheckpoints:
    """The checkpoints of a :class:`~granflow.store.point.PointStore`."""

    def _checkpoint_names(self) -> list[str]:
        """Checkpoint groups on disk (complete or not), oldest first, from the file system."""
        return [k for k in children(self.run.path / self.path / "checkpoints") if re.fullmatch(r"c\d{8}", k)]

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
            check_name(k, "state key")
            arrays[k] = as_array(v, f"state {k}")
            entries[k] = ("ndarray" if isinstance(v, np.ndarray) else
                          "numpy" if isinstance(v, np.generic) else "python")
        extra = jsonable(dict(extra or {}))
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
                               fill_value=fill_for(a.dtype), attributes=array_attrs(k, "checkpoint"),
                               **blosc_codecs())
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
            return f"{base}/zarr.json", f"unreadable ({why(exc)})"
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
                                           "PathNotFoundError") else f"unreadable ({why(exc)})"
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
