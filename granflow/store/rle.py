"""Run-length encoding for per-grain categorical integer arrays: the plain pair of format-2
stores (:func:`expand_runs`, docs/store.md) and the zarr v3 codec of format-1 stores.

Per-grain categorical arrays (grain kind, wall membership, flags) are long runs of
equal small integers, e.g. 4000 grains in 3 runs. Generic compressors shrink them a
lot but RLE shrinks them to a few dozen bytes and decodes with one ``np.repeat``.

Format-2 stores keep the runs in two plain arrays, ``<key>_run_values`` and
``<key>_run_lengths`` (:func:`rle_encode`), which any zarr reader reads; the codec below is
what format-1 stores used, kept so that they stay readable.

``RLECodec`` is an array -> bytes codec (it replaces zarr's ``bytes`` codec in an
array's codec chain) registered under the name ``granflow.rle``; it is registered
with zarr when this module is imported (``import granflow.store`` does it) and via
the ``zarr.codecs`` entry point declared in pyproject.toml, so ``zarr.open_array`` and
``xarray.open_zarr`` decode it in processes that never import granflow.

Encoded chunk layout (all little-endian)::

    u8   format version (1)
    u8   itemsize of the run lengths (1, 2, 4 or 8; the smallest that fits)
    u64  number of runs R
    R    run values, in the array's dtype
    R    run lengths, unsigned

The chunk is run-length encoded in C order (zarr hands the codec whole, padded
chunks, so the decoded length is always prod(chunk shape)).
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from zarr.abc.codec import ArrayBytesCodec
from zarr.core.buffer import Buffer, NDBuffer
from zarr.core.common import JSON, parse_named_configuration
from zarr.registry import register_codec

if TYPE_CHECKING:
    from typing import Self

    from zarr.core.array_spec import ArraySpec

__all__ = ["CODEC_NAME", "RLECodec", "expand_runs", "rle_decode", "rle_encode", "rle_decode_bytes", "rle_encode_bytes"]

CODEC_NAME = "granflow.rle"
_VERSION = 1
_HEADER = struct.Struct("<BBQ")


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


def rle_encode_bytes(a: np.ndarray) -> bytes:
    """Encode ``a`` into the self-describing byte layout of the module docstring."""
    values, lengths = rle_encode(a)
    top = int(lengths.max()) if lengths.size else 0
    lw = next(w for w in (1, 2, 4, 8) if top < 1 << (8 * w))
    le_values = values.astype(values.dtype.newbyteorder("<"), copy=False)
    le_lengths = lengths.astype(f"<u{lw}")
    return _HEADER.pack(_VERSION, lw, values.size) + le_values.tobytes() + le_lengths.tobytes()


def rle_decode_bytes(data: bytes | memoryview | np.ndarray, dtype: np.dtype, shape: tuple[int, ...]) -> np.ndarray:
    """Decode bytes written by :func:`rle_encode_bytes` into an array of ``dtype``/``shape``."""
    buf = np.frombuffer(data, dtype=np.uint8)
    version, lw, nruns = _HEADER.unpack_from(buf[: _HEADER.size].tobytes())
    if version != _VERSION or lw not in (1, 2, 4, 8):
        raise ValueError(f"not a granflow RLE chunk (version {version}, length width {lw})")
    dtype = np.dtype(dtype)
    off = _HEADER.size
    nv = nruns * dtype.itemsize
    values = buf[off : off + nv].view(dtype.newbyteorder("<"))
    lengths = buf[off + nv : off + nv + nruns * lw].view(f"<u{lw}")
    if values.size != nruns or lengths.size != nruns:
        raise ValueError("truncated RLE chunk")
    expected = int(np.prod(shape, dtype=np.int64))
    if int(lengths.sum(dtype=np.uint64)) != expected:
        raise ValueError(f"RLE chunk decodes to {int(lengths.sum())} elements, expected {expected}")
    return rle_decode(values.astype(dtype, copy=False), lengths, tuple(shape))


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


@dataclass(frozen=True)
class RLECodec(ArrayBytesCodec):
    """zarr v3 array -> bytes codec ``granflow.rle`` (no configuration).

    Use it in place of the ``bytes`` serializer::

        zarr.create_array(store, shape=..., dtype="int8", serializer=RLECodec(), compressors=None)
    """

    is_fixed_size = False

    @classmethod
    def from_dict(cls, data: dict[str, JSON]) -> Self:
        parse_named_configuration(data, CODEC_NAME, require_configuration=False)
        return cls()

    def to_dict(self) -> dict[str, JSON]:
        return {"name": CODEC_NAME}

    def validate(self, *, shape, dtype, chunk_grid) -> None:  # noqa: ANN001 (zarr's signature)
        _check_categorical(np.dtype(dtype.to_native_dtype()))

    def _decode_sync(self, chunk_bytes: Buffer, chunk_spec: ArraySpec) -> NDBuffer:
        dtype = np.dtype(chunk_spec.dtype.to_native_dtype())
        arr = rle_decode_bytes(chunk_bytes.as_numpy_array(), dtype, chunk_spec.shape)
        return chunk_spec.prototype.nd_buffer.from_ndarray_like(arr)

    def _encode_sync(self, chunk_array: NDBuffer, chunk_spec: ArraySpec) -> Buffer | None:
        raw = rle_encode_bytes(np.asarray(chunk_array.as_numpy_array()))
        return chunk_spec.prototype.buffer.from_bytes(raw)

    async def _decode_single(self, chunk_bytes: Buffer, chunk_spec: ArraySpec) -> NDBuffer:
        return self._decode_sync(chunk_bytes, chunk_spec)

    async def _encode_single(self, chunk_array: NDBuffer, chunk_spec: ArraySpec) -> Buffer | None:
        return self._encode_sync(chunk_array, chunk_spec)

    def compute_encoded_size(self, input_byte_length: int, chunk_spec: ArraySpec) -> int:
        # zarr's protocol for variable-size codecs (as its blosc and vlen codecs do): the
        # size depends on the data, callers such as sharding catch this
        raise NotImplementedError("RLE output size depends on the data")


# Same qualname as the entry point's target, so importing this module after the entry
# point was loaded (or vice versa) leaves one implementation, not two.
register_codec(CODEC_NAME, RLECodec)
