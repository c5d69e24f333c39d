"""A point's snapshots: per-frame scalars and per-grain arrays over ``frame``, per-grain
constants, and categorical (int/bool) arrays as plain run-length pairs (docs/store.md)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import zarr

from granflow.store.base import as_array, blosc_codecs, check_name, fill_for
from granflow.store.names import array_attrs
from granflow.store.rle import expand_runs, rle_encode

__all__ = ["PointSnapshots", "RLE_SUFFIXES", "RUN_CHUNK", "SNAPSHOT_CHUNK"]

RLE_SUFFIXES = ("_run_values", "_run_lengths", "_run_end")  # the plain pair of a categorical
RUN_CHUNK = 4096  # runs per chunk of a categorical array's run arrays
SNAPSHOT_CHUNK = 16  # frames per chunk of the snapshot arrays
_GRAIN_DIMS = ("i", "j", "k", "l")  # names of trailing per-grain component dims


def _is_runs(g: zarr.Group, key: str, keys: set[str] | None = None) -> bool:
    """Is snapshot ``key`` stored as its run arrays (a categorical array)?"""
    keys = set(g.array_keys()) if keys is None else keys
    return f"{key}_run_values" in keys and key not in keys and "rle" in g[f"{key}_run_values"].attrs


class PointSnapshots:
    """The snapshots of a :class:`~granflow.store.point.PointStore`."""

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
            chunk, codecs = (RUN_CHUNK,), blosc_codecs()
        else:          # (a few runs: the smallest unsigned type, no compressor)
            values, lengths = rle_encode(v)
            top = int(lengths.max()) if lengths.size else 0
            lengths = lengths.astype(next(t for t in (np.uint8, np.uint16, np.uint32, np.uint64)
                                          if top <= np.iinfo(t).max))
            chunk, codecs = (max(1, values.size),), {"compressors": None, "filters": None}
        rle = {"of": k, "dims": list(dims), "shape": list(shape), "order": "C", "per_frame": per_frame}
        attrs = array_attrs(k)
        g.create_array(f"{k}_run_values", shape=values.shape, dtype=v.dtype, chunks=chunk,
                       fill_value=fill_for(v.dtype), dimension_names=(f"{k}_run",), overwrite=True,
                       attributes={**attrs, "long_name": f"run values of {attrs['long_name']}", "rle": rle},
                       **codecs)[:] = values
        g.create_array(f"{k}_run_lengths", shape=lengths.shape, dtype=lengths.dtype, chunks=chunk, fill_value=0,
                       dimension_names=(f"{k}_run",), overwrite=True,
                       attributes={"long_name": f"run lengths of {k}", "units": "1"}, **codecs)[:] = lengths
        if per_frame:
            g.create_array(f"{k}_run_end", shape=(0,), dtype=np.int64, chunks=(SNAPSHOT_CHUNK,), fill_value=0,
                           dimension_names=("frame",), overwrite=True,
                           attributes={"long_name": f"number of runs of {k} up to this frame", "units": "1"},
                           **blosc_codecs())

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
        arrays = {"radius": as_array(radius, "radius"), "kind": as_array(kind, "kind")}
        arrays.update({check_name(k, "grain array"): as_array(v, k) for k, v in categorical.items()})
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
            g.create_array(k, shape=v.shape, dtype=v.dtype, chunks=(max(1, v.size),), fill_value=fill_for(v.dtype),
                           dimension_names=("grain",), overwrite=True, attributes=array_attrs(k),
                           **blosc_codecs())[:] = v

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
        more than the data."""
        frames = [{check_name(k, "snapshot key"): as_array(v, f"snapshot {k}")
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
                               fill_value=fill_for(v.dtype), dimension_names=dims, attributes=attrs,
                               **blosc_codecs())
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

    def _truncate_snapshots(self, n_snapshots: int) -> None:
        """Snapshots back to ``n_snapshots`` frames (:meth:`PointStore.truncate`)."""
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

