"""Run-length encoding for per-grain categorical integer arrays (docs/store.md).

Per-grain categorical arrays (grain kind, wall membership, flags) are long runs of equal
small integers, e.g. 4000 grains in 3 runs: the store keeps them as two plain arrays,
``<key>_run_values`` and ``<key>_run_lengths`` (:func:`rle_encode`), which any zarr reader
reads and one ``np.repeat`` expands (:func:`rle_decode`, :func:`expand_runs`).
"""

from __future__ import annotations

import numpy as np

__all__ = ["expand_runs", "rle_decode", "rle_encode"]


def _check_categorical(dtype: np.dtype) -> None:
    if dtype.kind not in "biu":
        raise TypeError(f"RLE is for integer/bool (categorical) arrays, got dtype {dtype}")


def rle_encode(a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Run-length encode ``a`` (flattened in C order) -> ``(values, lengths)``.

    ``values`` has ``a``'s dtype, ``lengths`` is int64; both have one entry per run.
    """
    flat = np.ascontiguousarray(a).reshape(-1)
    _check_categorical(flat.dtype)
    n = flat.size
    if n == 0:
        return flat[:0].copy(), np.zeros(0, dtype=np.int64)
    # A run starts at 0 and wherever an element differs from its predecessor.
    starts = np.concatenate(([0], np.flatnonzero(flat[1:] != flat[:-1]) + 1))
    lengths = np.diff(np.append(starts, n)).astype(np.int64)
    return flat[starts].copy(), lengths


def rle_decode(values: np.ndarray, lengths: np.ndarray, shape: tuple[int, ...] | None = None) -> np.ndarray:
    """Inverse of :func:`rle_encode`; reshaped to ``shape`` if given (else 1-D)."""
    values = np.asarray(values)
    lengths = np.asarray(lengths)
    if values.shape != lengths.shape or values.ndim != 1:
        raise ValueError("values and lengths must be 1-D arrays of equal length")
    if lengths.size and lengths.min() < 0:
        raise ValueError("negative run length")
    if shape is not None:
        # (an edited or damaged lengths array: say so, not numpy's reshape error)
        total, want = int(lengths.sum()), int(np.prod(shape, dtype=np.int64))
        if total != want:
            raise ValueError(f"damaged run-length pair: its runs add up to {total} elements, "
                             f"the array of shape {tuple(shape)} has {want}")
    out = np.repeat(values, lengths.astype(np.intp, copy=False))
    return out if shape is None else out.reshape(shape)


def expand_runs(group, key: str, frame: int | None = None) -> np.ndarray:
    """The categorical array ``key`` of a format-2 snapshot group, expanded from its plain
    pair ``<key>_run_values``/``<key>_run_lengths`` (docs/store.md).

    ``group``: the zarr group ``points/<id>/snapshots`` or the xarray Dataset opened on it.
    A per-grain constant (``kind``) comes back whole; a per-frame array needs ``frame``
    (negative counts from the end) and comes back as that frame's (grain, ...) array."""
    values, lengths = group[f"{key}_run_values"], group[f"{key}_run_lengths"]
    rle = dict(values.attrs)["rle"]
    shape = tuple(int(s) for s in rle["shape"])
    if not rle["per_frame"]:
        return rle_decode(np.asarray(values[...]), np.asarray(lengths[...]), shape)
    end = np.asarray(group[f"{key}_run_end"][...], dtype=np.int64)
    if frame is None:
        raise ValueError(f"{key!r} is stored per frame: say which frame")
    frame = range(end.size)[frame]
    lo = int(end[frame - 1]) if frame else 0
    hi = int(end[frame])
    return rle_decode(np.asarray(values[lo:hi]), np.asarray(lengths[lo:hi]), shape[1:])
