"""Digests of finished data: a point's arrays and result, a run's results.json (docs/store.md).

When a point is marked done (:meth:`granflow.store.PointStore.mark_done`) its group records,
in the same attribute write as ``status = "done"``, ::

    digests = {"algorithm": "sha256", "version": 1,
               "result": <SHA-256 of the result's canonical JSON>,
               "arrays": {"series/t": <SHA-256>, "fields/phi": ..., "snapshots/x": ..., ...}}

one SHA-256 per array of the point (every one but the checkpoints, which carry digests of
their own), over its *decoded* values: dtype and shape, then the C-order bytes.  Decoded,
not the chunk files: the values are what every reader (granflow, xarray) gets, they do not
depend on how blosc compressed them, and they are comparable with the checkpoints' digests,
which are of decoded values too.  The result's is of its JSON with sorted keys and compact
separators (what a reader of the attribute parses).

``results.json`` carries its own: the key ``"digest"`` = ``{"sha256": ..., "of": ...}``, the
SHA-256 of the file's object without that key, canonical JSON (:func:`results_digest`).
Inside the file rather than beside it: results.json is moved into place by one rename (the
commit of a run's outputs, granflow.runner.output.write_run), so the file and its digest can
never disagree after a kill, and a run of the NGF model alone, which has no store, gets one
too.  The digests catch changes nobody meant (an edited number, a flipped bit, a file of
another run copied in); they are not a signature -- whoever rewrites a file can rewrite its
digest.

Stores and run folders written before have no digests: they are read as before, and
``granflow info --verify`` says "no digests (written before ...)".
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
import zarr

__all__ = ["Mismatch", "NO_DIGESTS", "array_sha256", "check_checkpoint", "check_point",
           "check_results_json", "classify", "point_digests", "result_sha256", "results_digest",
           "results_path", "where_of"]

ALGORITHM = "sha256"
VERSION = 1
#: what --verify says of a finished point (or a results.json) that has none
NO_DIGESTS = "no digests (written before granflow recorded them)"
RESULTS_KEY = "digest"
RESULTS_OF = ('this file\'s JSON object without the "digest" key, as canonical JSON '
              '(keys sorted, separators "," and ":")')


class Mismatch(NamedTuple):
    """One part of finished data that is not as written: ``where`` names it (``point
    s0-0.1: snapshots/x``, ``point s0-0.1: result``, a results.json path), ``kind`` is
    "changed" (it reads back, with other content), "damaged" (it cannot be read), "missing"
    or "added" (an array that was not there when the point was done)."""

    where: str
    kind: str
    detail: str = ""

    def line(self) -> str:
        text = {"changed": "changed since it was written (its content no longer matches "
                           "the digest recorded then)",
                "damaged": f"damaged ({self.detail})" if self.detail else "damaged",
                "missing": "missing (it was there when the point was done)",
                "added": "added after the point was done (no digest recorded for it)"}[self.kind]
        return f"{self.where}: {text}"


# ---------------------------------------------------------------------------- hashing
def _one_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split()) or type(exc).__name__
    return f"{type(exc).__name__}: {text[:160]}"


def _canonical(obj: Any) -> bytes:
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), allow_nan=True).encode()


def result_sha256(result: Any) -> str:
    """SHA-256 of a point's result (JSON-able) as canonical JSON."""
    return hashlib.sha256(_canonical(result)).hexdigest()


def array_sha256(arr: zarr.Array) -> str:
    """SHA-256 of an array's decoded values: ``<dtype.str><shape>``, then the C-order bytes,
    read a few chunks at a time (bounded memory; the same digest as of the whole array)."""
    dtype = np.dtype(arr.dtype)
    shape = tuple(arr.shape)
    h = hashlib.sha256(f"{dtype.str}{shape}".encode())
    if not shape:
        h.update(np.ascontiguousarray(np.asarray(arr[...], dtype=dtype)).tobytes())
        return h.hexdigest()
    c = int(arr.chunks[0]) or 1
    step = c * max(1, 64 // c)
    for a in range(0, shape[0], step):
        h.update(np.ascontiguousarray(np.asarray(arr[a:min(shape[0], a + step)],
                                                 dtype=dtype)).tobytes())
    return h.hexdigest()


def point_digests(point, result: Any) -> dict[str, Any]:
    """The ``digests`` attribute of a point being marked done (``result`` as it is stored)."""
    return {"algorithm": ALGORITHM, "version": VERSION, "result": result_sha256(result),
            "arrays": {rel: array_sha256(point.array(rel)) for rel in point.array_paths()}}


# ---------------------------------------------------------------------------- checking
def check_point(point, *, result: bool = True, arrays: bool = True,
                under: tuple[str, ...] | None = None, checkpoint: bool = False,
                skip: frozenset[str] | set[str] = frozenset()) -> list[Mismatch] | None:
    """What of finished ``point`` no longer matches its digests, or None when it has none
    (running, or done before digests were recorded).  ``result``: its stored result;
    ``arrays``: its arrays (``under``: only those under these sub-groups, e.g.
    ``("snapshots", "fields")``); ``checkpoint``: its kept checkpoint too (whose digests it
    holds itself); ``skip``: array paths not to check (already named as damaged).  Reads
    what it checks in full."""
    dig = point.digests
    if not isinstance(dig, dict) or not point.is_done:
        return None
    out: list[Mismatch] = []
    who = f"point {point.id}"
    if result and result_sha256(point.result) != dig.get("result"):
        out.append(Mismatch(f"{who}: result", "changed"))
    if arrays:
        want = dict(dig.get("arrays") or {})
        have = point.array_paths()

        def wanted(rel):
            return under is None or rel.split("/", 1)[0] in under

        for rel in have:
            if not wanted(rel) or rel in skip:
                continue
            if rel not in want:
                out.append(Mismatch(f"{who}: {rel}", "added"))
                continue
            try:
                got = array_sha256(point.array(rel))
            except Exception as exc:  # a chunk that no longer decodes, bad metadata
                out.append(Mismatch(f"{who}: {rel}", "damaged", f"unreadable ({_one_line(exc)})"))
                continue
            if got != want[rel]:
                out.append(Mismatch(f"{who}: {rel}", "changed"))
        for rel in sorted(set(want) - set(have)):
            if wanted(rel) and rel not in skip:
                out.append(Mismatch(f"{who}: {rel}", "missing"))
    if checkpoint:
        out += check_checkpoint(point)
    return out


def check_checkpoint(point, name: str | None = None) -> list[Mismatch]:
    """The kept checkpoint ``name`` (default: the latest) against the digests written with
    it: an array that reads back but differs is "changed", one that cannot be read or misses
    a chunk file is "damaged" (a killed write); [] when it matches or there is none."""
    try:
        info = point.checkpoint_info(name)
    except Exception:
        return []                     # unreadable metadata: problems() names it as damage
    if not info or not info.get("complete"):
        return []
    bad = point.checkpoint_problem(info["name"])
    return [] if bad is None else [classify(point.run, *bad)]


def where_of(path: str) -> str:
    """``points/<id>/<rest>`` (a path inside the store) as ``point <id>: <rest>``."""
    parts = path.split("/", 2)
    if len(parts) == 3 and parts[0] == "points":
        return f"point {parts[1]}: {parts[2]}"
    return path


def classify(run, path: str, reason: str) -> Mismatch:
    """A damaged part as :meth:`granflow.store.PointStore.problems` names it, as a
    Mismatch: a checkpoint array that reads back whole but not as its digest says is
    "changed"; everything else (unreadable, a chunk file missing, which reads as the fill
    value and so also misses the digest) is "damaged"."""
    if "does not match the digest" not in reason:
        return Mismatch(where_of(path), "damaged", reason)
    damage = run.array_damage(path)
    return Mismatch(where_of(path), "damaged", damage) if damage else \
        Mismatch(where_of(path), "changed")


# ---------------------------------------------------------------------------- results.json
def results_digest(obj: dict) -> dict[str, str]:
    """The ``"digest"`` entry of a results.json holding ``obj`` (plain JSON types; any
    ``"digest"`` key of it left out)."""
    body = {k: v for k, v in obj.items() if k != RESULTS_KEY}
    return {"sha256": hashlib.sha256(_canonical(body)).hexdigest(), "of": RESULTS_OF}


def check_results_json(path) -> Mismatch | str | None:
    """results.json at ``path`` against the digest it holds: None when they match,
    :data:`NO_DIGESTS` when it holds none (written before), else a :class:`Mismatch`."""
    path = Path(path)
    try:
        obj = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        return Mismatch(f"{path}", "damaged", f"unreadable ({type(exc).__name__}: {exc})")
    if not isinstance(obj, dict) or not isinstance(obj.get(RESULTS_KEY), dict):
        return NO_DIGESTS
    if results_digest(obj)["sha256"] != obj[RESULTS_KEY].get("sha256"):
        return Mismatch(f"{path}", "changed")
    return None


def results_path(store_path) -> Path | None:
    """The results.json beside a run folder's ``store.zarr``, if there is one."""
    p = Path(store_path).parent / "results.json"
    return p if p.is_file() else None
