"""One Taichi runtime per process: architecture, floating-point precision, CPU threads.

``ti.init`` fixes these for the whole process and ``ti.reset`` destroys every field, so the
engine asks :func:`ensure` for the settings it needs; a change of settings re-initialises
Taichi (invalidating older engines, which then refuse to run).
"""

from __future__ import annotations

import os

_current: tuple | None = None
_generation = 0

ARCHS = ("cpu", "cuda", "vulkan")
PRECISIONS = ("float64", "float32")


def ensure(arch: str = "cpu", precision: str = "float64", threads: int = 0) -> int:
    """Initialise Taichi with these settings if it is not already; returns a generation id."""
    global _current, _generation
    import taichi as ti

    if arch not in ARCHS:
        raise ValueError(f"unknown backend {arch!r}; allowed: {', '.join(ARCHS)}")
    if precision not in PRECISIONS:
        raise ValueError(f"unknown precision {precision!r}; allowed: {', '.join(PRECISIONS)}")
    threads = int(threads) if threads else (os.cpu_count() or 1)
    key = (arch, precision, threads)
    if _current == key:
        return _generation
    if _current is not None:
        ti.reset()
    fp = ti.f64 if precision == "float64" else ti.f32
    archs = {"cpu": ti.cpu, "cuda": ti.cuda, "vulkan": ti.vulkan}
    kw = dict(arch=archs[arch], default_fp=fp, default_ip=ti.i32, offline_cache=True,
              log_level=ti.WARN)
    if arch == "cpu":
        kw["cpu_max_num_threads"] = threads
    ti.init(**kw)
    if arch != "cpu" and ti.lang.impl.current_cfg().arch == ti.cpu:
        raise RuntimeError(f"Taichi backend {arch!r} is not available on this machine")
    _current = key
    _generation += 1
    return _generation


def current() -> tuple | None:
    return _current


def generation() -> int:
    return _generation
