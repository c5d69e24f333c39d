"""Writing a figure: one function for every plot of granflow.

A figure is written to a temporary file in its folder and renamed into place, so an
interrupted run never leaves a half-written PNG that looks like a result."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

#: resolution of the run figures (report.md shows them at about 600 px)
DPI = 130


def save_figure(fig, path, *, dpi: int = DPI, bbox_tight: bool = False) -> Path:
    """Write ``fig`` to ``path`` (format from the suffix) and close it.

    ``bbox_tight``: grow the picture to hold legends placed outside the axes (instead of
    ``tight_layout``, which would shrink the axes to make room)."""
    path = Path(path)
    if not bbox_tight:
        fig.tight_layout()
    fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=path.suffix, dir=path.parent)
    os.close(fd)
    try:
        fig.savefig(tmp, dpi=dpi, format=path.suffix.lstrip(".").lower() or "png",
                    **({"bbox_inches": "tight"} if bbox_tight else {}))
        os.replace(tmp, path)
    finally:
        plt.close(fig)
        if os.path.exists(tmp):
            os.unlink(tmp)
    return path
