"""Writing a figure or a movie: every plot file of granflow goes through :func:`atomic_write`.

A file is written under a temporary name in its folder and renamed into place, so an
interrupted run never leaves a half-written PNG that looks like a result.  (No backend is
chosen here: the run figures' modules select Agg, the snapshot renderer needs none.)"""

from __future__ import annotations

import os
import uuid
from collections.abc import Callable
from pathlib import Path

import matplotlib.pyplot as plt

#: resolution of the run figures (report.md shows them at about 600 px)
DPI = 130


def atomic_write(path, write: Callable[[Path], None]) -> Path:
    """Call ``write(tmp)`` on a temporary name in the target folder (with ``path``'s suffix:
    writers go by it), then rename it to ``path``; the temporary file never outlives a
    failure."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.stem}.{os.getpid()}.{uuid.uuid4().hex[:8]}.tmp{path.suffix}")
    try:
        write(tmp)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return path


def save_figure(fig, path, *, dpi: int = DPI, bbox_tight: bool = False) -> Path:
    """Write the pyplot figure ``fig`` to ``path`` (format from the suffix) and close it.

    ``bbox_tight``: grow the picture to hold legends placed outside the axes (instead of
    ``tight_layout``, which would shrink the axes to make room)."""
    path = Path(path)
    if not bbox_tight:
        fig.tight_layout()
    fmt = path.suffix.lstrip(".").lower() or "png"
    try:
        return atomic_write(path, lambda tmp: fig.savefig(
            tmp, dpi=dpi, format=fmt, **({"bbox_inches": "tight"} if bbox_tight else {})))
    finally:
        plt.close(fig)
