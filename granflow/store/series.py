"""A point's time series and its fields (time-averaged profiles), in the layout of
granflow.store.runstore: each series a group ``points/<id>/<name>`` of equal-length columns
with a committed row count ``n``, the fields one group ``fields`` of one xarray Dataset."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
import zarr

from granflow.store.base import as_array, blosc_codecs, check_name, children, fill_for, open_group
from granflow.store.names import array_attrs

__all__ = ["PointFields", "PointSeries", "RESERVED", "SERIES_CHUNK"]

#: group names of a point that are not series (the series stand beside them)
RESERVED = ("fields", "snapshots", "checkpoints")
SERIES_CHUNK = 4096  # samples per chunk of a series column


class PointSeries:
    """The time series of a :class:`~granflow.store.point.PointStore`."""

    def _series_sub(self, name: str) -> str:
        """The group of series ``name`` under the point: ``<name>``, beside the fields and
        snapshots."""
        check_name(name, "series name")
        if name in RESERVED:
            raise ValueError(f"{name!r} is not a series name: the point's {name} group has it")
        return name

    def series_names(self) -> list[str]:
        return [k for k in children(self.run.path / self.path) if k not in RESERVED]

    def series_group(self, name: str) -> zarr.Group:
        """The zarr group of the time series ``name``."""
        return self._group(self._series_sub(name))

    def write_series(self, name: str, data: Mapping[str, Any], dim: str | None = None) -> None:
        """(Re)write series ``name`` from equal-length 1-D columns along dimension ``dim``
        (default: ``t`` when a column is the time ``t``, so it is the series' index
        coordinate, else ``sample``).  The columns ``t`` and
        ``step`` are coordinates of the others (their ``coordinates`` attribute)."""
        cols = {check_name(k, "column"): as_array(v, f"series {name}.{k}") for k, v in data.items()}
        lengths = {v.shape for v in cols.values()}
        if not cols or len(lengths) != 1 or len(next(iter(lengths))) != 1:
            raise ValueError(f"series {name!r}: columns must be 1-D arrays of one length, got {lengths}")
        if dim is None:
            dim = "t" if "t" in cols else "sample"
        sub = self._series_sub(name)
        g = open_group(self._store, path=f"{self.path}/{sub}", mode="w",
                        zarr_format=3, attributes={"dim": dim, "columns": list(cols), "n": 0})
        n = next(iter(lengths))[0]
        coords = " ".join(c for c in ("t", "step") if c in cols and c != dim)
        for k, v in cols.items():
            attrs = array_attrs(k)
            if coords and k not in ("t", "step"):
                attrs["coordinates"] = coords
            a = g.create_array(k, shape=(n,), dtype=v.dtype, chunks=(SERIES_CHUNK,), fill_value=fill_for(v.dtype),
                               dimension_names=(dim,), attributes=attrs, **blosc_codecs())
            a[:] = v
        g.update_attributes({"n": n})

    def append_series(self, name: str, row: Mapping[str, Any], dim: str | None = None) -> int:
        """Append one row (scalars) or a block (equal-length 1-D arrays); returns the new length.

        The first append creates the series with the row's columns and dtypes.
        """
        vals = {k: np.atleast_1d(as_array(v, f"series {name}.{k}")) for k, v in row.items()}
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

    def _truncate_series(self, n_samples: int | Mapping[str, int]) -> None:
        """Series back to ``n_samples`` rows (:meth:`PointStore.truncate`)."""
        want = n_samples if isinstance(n_samples, Mapping) else {s: n_samples for s in self.series_names()}
        for s, m in want.items():
            if not self.has_group(self._series_sub(s)):
                continue
            g = self.series_group(s)
            m = min(int(m), int(g.attrs["n"]))
            g.update_attributes({"n": m})  # un-commit first: then a kill mid-way is harmless
            for k in g.attrs["columns"]:
                g[k].resize((m,))


class PointFields:
    """The fields of a :class:`~granflow.store.point.PointStore` (profiles over ``z`` or ``r``)."""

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
        check_name(name, "field name")
        a = as_array(array, f"field {name}")
        dims = tuple(dims)
        coords = {k: as_array(v, f"coordinate {k}") for k, v in (coords or {}).items()}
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
            g.create_array(k, shape=c.shape, dtype=c.dtype, chunks=(max(1, c.size),), fill_value=fill_for(c.dtype),
                           dimension_names=(k,), overwrite=True, attributes=array_attrs(k),
                           **blosc_codecs())[:] = c
        g.update_attributes({"coords": sorted(known | set(coords))})
        chunks = tuple(max(1, s) for s in a.shape)
        z = g.create_array(name, shape=a.shape, dtype=a.dtype, chunks=chunks, fill_value=fill_for(a.dtype),
                           dimension_names=dims, overwrite=True, attributes=array_attrs(name),
                           **blosc_codecs())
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
        check_name(name, "field name")
        if name == "line" and name not in g.array_keys():
            name = self.profile_dim() or name
        return g[name][...]
