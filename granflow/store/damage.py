"""What of a run store cannot be read back as it was written (a killed write, a full disk, a
file cut short or deleted): every committed row read back, every chunk file looked for."""

from __future__ import annotations

import itertools
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import zarr

from granflow.store.base import StoreDamaged, children, why

__all__ = ["PointDamage", "array_problem"]


def array_problem(base: Path, path: str, arr: zarr.Array, rows: int | None) -> str | None:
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
        return f"unreadable ({why(exc)})"
    return None


class PointDamage:
    """The damaged parts of a :class:`~granflow.store.point.PointStore`."""

    def rows_problem(self, lengths: Mapping[str, Any]) -> tuple[str, str] | None:
        """The first damaged part among the rows a checkpoint with these ``lengths`` keeps
        (series rows and snapshot frames up to them), or None."""
        probs = self.problems(fields=False, checkpoints=None, lengths=lengths, grains=False)
        return probs[0] if probs else None

    def problems(self, *, series: bool = True, fields: bool = True, snapshots: bool = True,
                 checkpoints: str | None = "latest", lengths: Mapping[str, Any] | None = None,
                 grains: bool = True) -> list[tuple[str, str]]:
        """Damaged parts of the point, as ``(path inside the store, what is wrong)``.

        Reads back the committed rows of the series (``lengths["series"][name]`` rows when
        given) and snapshots (``lengths["snapshots"]`` frames; ``grains``: also the
        per-grain constants), the fields, and the checkpoints (``"latest"``, ``"all"`` the
        committed ones, None: none)."""
        out: list[tuple[str, str]] = []
        if self._readable_group("", out) is None:
            return out
        lengths = lengths or {}
        if series:
            self._series_problems(lengths.get("series"), out)
        if fields and self.has_group("fields"):
            g = self._readable_group("fields", out)
            if g is not None:
                for k in children(self.run.path / self.path / "fields"):
                    self._array_problems(g, "fields", k, None, out)
        if snapshots and self.has_group("snapshots"):
            self._snapshot_problems(lengths.get("snapshots"), grains, out)
        if checkpoints and (self.run.path / self.path / "checkpoints").is_dir():
            names = self.checkpoint_names()
            for name in names[:1] if checkpoints == "latest" else names:
                bad = self.checkpoint_problem(name)
                if bad is not None:
                    out.append(bad)
        return out

    def _readable_group(self, sub: str, out: list[tuple[str, str]]) -> zarr.Group | None:
        """The group ``sub`` of the point, or None with its metadata named in ``out``."""
        path = f"{self.path}/{sub}" if sub else self.path
        try:
            g = self._group(sub)
            g.attrs.asdict()
            return g
        except Exception as exc:
            out.append((f"{path}/zarr.json", f"unreadable ({why(exc)})"))
            return None

    def _array_problems(self, g: zarr.Group, sub: str, k: str, rows: int | None,
                        out: list[tuple[str, str]]) -> None:
        """Array ``k`` of group ``sub`` (its first ``rows`` rows), named in ``out`` if damaged."""
        path = f"{self.path}/{sub}/{k}"
        try:
            arr = g[k]
        except Exception as exc:
            out.append((path, f"metadata unreadable ({why(exc)})"))
            return
        bad = array_problem(self.run.path, path, arr, rows)
        if bad is not None:
            out.append((path, bad))

    def _series_problems(self, want: Mapping[str, int] | None, out: list[tuple[str, str]]) -> None:
        """Every series (``want``: those named, up to their rows) read back."""
        for name in self.series_names():
            if want is not None and name not in want:
                continue
            sub = self._series_sub(name)
            g = self._readable_group(sub, out)
            if g is None:
                continue
            n = int(g.attrs.get("n", 0)) if want is None else int(want[name])
            if want is not None and n > int(g.attrs.get("n", 0)):
                out.append((f"{self.path}/{sub}/zarr.json",
                            f"{n} rows expected, {g.attrs.get('n', 0)} committed"))
                continue
            for k in g.attrs.get("columns", []):
                self._array_problems(g, sub, k, n, out)

    def _snapshot_problems(self, frames: int | None, grains: bool, out: list[tuple[str, str]]) -> None:
        """The snapshots' first ``frames`` frames (None: the committed ones) read back, and
        (``grains``) the per-grain constants; a categorical's runs as far as those frames go."""
        g = self._readable_group("snapshots", out)
        if g is None:
            return
        n = int(g.attrs.get("n", 0)) if frames is None else int(frames)
        for k in children(self.run.path / self.path / "snapshots"):
            try:
                per_frame = g[k].metadata.dimension_names[0] == "frame"
                rows = n if per_frame else None
                rle = (g[f"{k.rsplit('_run_', 1)[0]}_run_values"].attrs.get("rle")
                       if k.endswith(("_run_values", "_run_lengths")) else None)
                if rle:   # a categorical's runs: as many rows as the committed frames have
                    per_frame = bool(rle["per_frame"])
                    rows = (int(g[f"{rle['of']}_run_end"][n - 1]) if n else 0) if per_frame else None
            except Exception as exc:
                out.append((f"{self.path}/snapshots/{k}", f"metadata unreadable ({why(exc)})"))
                continue
            if per_frame or grains:
                self._array_problems(g, "snapshots", k, rows, out)

    def check(self, **kw: Any) -> None:
        """Raise StoreDamaged naming the first damaged part (:meth:`problems`), if any."""
        probs = self.problems(**kw)
        if probs:
            raise StoreDamaged.from_problems(self.run.path, probs)
