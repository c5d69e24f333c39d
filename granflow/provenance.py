"""What produced a result: the one record of software versions, git revision and host.

``results.json`` ("software"), the run store's metadata, run.log's header and
``granflow bench`` all record :func:`provenance`, so a result, its store and its log say the
same.  Versions are read from the installed distributions (``importlib.metadata``), so
recording them imports nothing (Taichi in particular: its import takes a second and starts
its runtime).
"""

from __future__ import annotations

import os
import platform
import subprocess
from importlib import metadata
from pathlib import Path

#: the distributions whose versions a result records (absent ones are left out)
PACKAGES = ("numpy", "scipy", "mpmath", "taichi", "zarr", "numcodecs", "xarray", "dask",
            "matplotlib")

_PACKAGE_DIR = Path(__file__).resolve().parent


def software_versions() -> dict[str, str]:
    """``{"granflow": ..., "python": ..., "numpy": ..., ...}`` of this installation."""
    from granflow import __version__

    out = {"granflow": __version__, "python": platform.python_version()}
    for name in PACKAGES:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            continue
    return out


def git_revision(path: Path = _PACKAGE_DIR) -> str | None:
    """The granflow checkout's commit (``-dirty`` with uncommitted changes to tracked
    files), or None outside a git checkout (an installed wheel)."""
    try:
        rev = subprocess.run(["git", "rev-parse", "HEAD"], cwd=path, capture_output=True,
                             text=True, timeout=10)
        if rev.returncode != 0:
            return None
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"],
                               cwd=path, capture_output=True, text=True, timeout=10)
        return rev.stdout.strip() + ("-dirty" if dirty.stdout.strip() else "")
    except (OSError, subprocess.SubprocessError):
        return None


def provenance(**extra) -> dict:
    """``{"versions": software_versions(), "git_revision": ..., "host": ...}`` plus
    ``extra``."""
    out = {"versions": software_versions(), "git_revision": git_revision(),
           "host": platform.node() or os.environ.get("HOSTNAME")}
    out.update(extra)
    return out
