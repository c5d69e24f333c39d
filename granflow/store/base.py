"""The pieces every part of the run store uses (granflow.store.runstore has the layout): its
errors, names, zarr access, codecs and the values normalised to JSON."""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Any

import numpy as np
import zarr
from zarr.codecs import BloscCodec

# Write every chunk, also one equal to the fill value: then a chunk file that is missing
# means damage (zarr would otherwise read it back silently as NaN / 0).
zarr.config.set({"array.write_empty_chunks": True})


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


def why(exc: BaseException) -> str:
    """One line for an exception met while reading damaged data."""
    text = " ".join(str(exc).split()) or type(exc).__name__
    if len(text) > 160:
        text = text[:157] + "..."
    return f"{type(exc).__name__}: {text}" if type(exc).__name__ not in text else text


def children(directory: Path) -> list[str]:
    """Names of the zarr nodes directly under ``directory`` (sub-folders with a zarr.json),
    from the file system, so that one damaged node does not hide its siblings."""
    try:
        return sorted(d.name for d in directory.iterdir() if (d / "zarr.json").is_file())
    except (FileNotFoundError, NotADirectoryError):
        return []


def jsonable(obj: Any) -> Any:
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



_BAD_NAME = re.compile(r"[/\\\x00-\x1f]")


def check_name(name: str, what: str) -> str:
    if not isinstance(name, str) or not name or _BAD_NAME.search(name) or name.startswith((".", "__")):
        raise ValueError(f"invalid {what} {name!r}: must be non-empty, without '/', '\\' or control "
                         "characters, and not start with '.' or '__'")
    return name


def open_group(store, **kw: Any) -> zarr.Group:
    """zarr.open_group, never from consolidated metadata: granflow reads and writes the
    files themselves (the consolidated copy in the root is for other readers, and lags
    behind a point that is running)."""
    return zarr.open_group(store, use_consolidated=False, **kw)


def _float_codec() -> BloscCodec:
    return BloscCodec(cname="zstd", clevel=5, shuffle="shuffle")


def blosc_codecs() -> dict[str, Any]:
    """create_array keyword arguments choosing the codec chain of every array but the run
    pairs of categorical arrays (zstd through blosc, also for ints)."""
    return {"compressors": [_float_codec()], "filters": None}


def fill_for(dtype: np.dtype) -> Any:
    # NaN marks never-written float rows; ints/bools have no such value.
    return np.nan if dtype.kind in "fc" else 0


def as_array(value: Any, what: str) -> np.ndarray:
    a = np.asarray(value)
    if a.dtype.kind not in "biufc":
        raise TypeError(f"{what}: unsupported dtype {a.dtype} (numbers and bools only)")
    return a

