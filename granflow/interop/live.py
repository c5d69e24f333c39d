"""A LAMMPS text dump written while a point runs (``output.dump_every``), for OVITO.

``granflow run`` with ``[output] dump_every = N`` appends the state of each running point's
engine -- every grain, wall grains included, with spins -- to ``<run folder>/dumps/<id>.lammpstrj``
every N sampling intervals (rows of the point's series: the steady phase too, not only the
averaging phase's snapshots), in the format of :mod:`granflow.interop.dump`.  Each frame is
written in one piece and flushed, so OVITO (File > Load File, then "Reload" or "auto-refresh")
sees whole frames of a point still running.

A resumed point continues its dump: frames after the checkpoint it restarts from are cut off
first (they are computed again), so the file holds each step once; a point that starts afresh
starts a new file.
"""

from __future__ import annotations

import io
import mmap
import os
from pathlib import Path

FRAME_START = b"ITEM: TIME\n"


def frame_offsets(path) -> list[tuple[int, int]]:
    """(byte offset, TIMESTEP) of every frame of a dump written by granflow."""
    path = Path(path)
    if not path.exists() or path.stat().st_size == 0:
        return []
    out = []
    with open(path, "rb") as fh, mmap.mmap(fh.fileno(), 0, access=mmap.ACCESS_READ) as mm:
        pos = mm.find(FRAME_START)
        while pos >= 0:
            # ITEM: TIME / t / ITEM: TIMESTEP / step
            lines = mm[pos:pos + 200].split(b"\n")
            try:
                step = int(lines[3])
            except (IndexError, ValueError):   # a frame cut short: cut it off too
                out.append((pos, 1 << 62))
                break
            out.append((pos, step))
            pos = mm.find(FRAME_START, pos + len(FRAME_START))
    return out


def truncate_after(path, step: int | None) -> int:
    """Cut the dump at ``path`` after the last frame of TIMESTEP <= ``step`` (None or 0:
    remove every frame); returns the frames kept."""
    path = Path(path)
    if not path.exists():
        return 0
    if not step:
        path.unlink()
        return 0
    frames = frame_offsets(path)
    keep = [f for f in frames if f[1] <= step]
    cut = next((off for off, s in frames if s > step), None)
    if cut is not None:
        os.truncate(path, cut)
    return len(keep)


class LiveDump:
    """Append a frame of an engine to ``path`` every ``every`` rows of its point."""

    def __init__(self, path, every: int, *, resume_step: int | None = None):
        self.path = Path(path)
        self.every = int(every)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.frames = truncate_after(self.path, resume_step)

    def row(self, eng, n_rows: int) -> bool:
        """After row ``n_rows`` (1-based) of the point: write a frame if it is due."""
        if n_rows % self.every:
            return False
        self.write(eng)
        return True

    def write(self, eng) -> None:
        from granflow.interop.dump import write_dump_frame
        from granflow.interop.state import state_from_engine

        buf = io.StringIO()
        write_dump_frame(buf, state_from_engine(eng, title=f"granflow {self.path.stem}"))
        with open(self.path, "a") as fh:
            fh.write(buf.getvalue())
            fh.flush()
        self.frames += 1
