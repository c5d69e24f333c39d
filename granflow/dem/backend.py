"""One Taichi runtime per process: architecture, floating-point precision, CPU threads.

``ti.init`` fixes these for the whole process and ``ti.reset`` destroys every field, so the
engine asks :func:`ensure` for the settings it needs; a change of settings re-initialises
Taichi (invalidating older engines, which then refuse to run).
"""

from __future__ import annotations

import contextlib
import io
import os

_current: tuple | None = None
_generation = 0

ARCHS = ("cpu", "cuda", "vulkan")


class BackendUnavailable(RuntimeError):
    """The Taichi backend asked for does not run on this machine (no device or driver)."""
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
    # Only Taichi's errors are shown (GRANFLOW_TAICHI_LOG=warn or info for more).  Its warnings
    # on granflow's path say nothing to act on: in float32 every f64 kernel argument (k_n,
    # dt, ...) narrowed into an f32 field gives a "may lose precision" line per kernel and
    # site (the point of float32; granflow.dem.limits checks what it can resolve), and two
    # processes compiling at once give "Lock .../ticache.lock failed" (the kernel is then
    # compiled again, not read from the offline cache: slower, not wrong)
    level = os.environ.get("GRANFLOW_TAICHI_LOG", "error").lower()
    kw = dict(arch=archs[arch], default_fp=fp, default_ip=ti.i32, offline_cache=True,
              log_level={"warn": ti.WARN, "info": ti.INFO, "trace": ti.TRACE}.get(level, ti.ERROR))
    if arch == "cpu":
        kw["cpu_max_num_threads"] = threads
    env = _save_fp_env()
    # ti.init prints "[Taichi] Starting on arch=..." with print() and has no switch for it: a
    # line on every worker's stdout that says nothing the run does not already say
    with contextlib.redirect_stdout(io.StringIO()):
        ti.init(**kw)
    # ti.init switches the calling thread to flush-to-zero / denormals-are-zero, which would
    # make the rest of the process (numpy, scipy, float("2e-311")) flush subnormals to 0.
    # Restore the caller's floating-point environment; Taichi's kernels keep their own.
    _restore_fp_env(env)
    if arch != "cpu" and ti.lang.impl.current_cfg().arch == ti.cpu:
        raise BackendUnavailable(f"Taichi backend {arch!r} is not available on this machine "
                                 f"(no device or driver found); cpu is")
    _current = key
    _generation += 1
    return _generation


def _libm():
    import ctypes
    import ctypes.util

    name = ctypes.util.find_library("m")
    return ctypes.CDLL(name) if name else None


def _save_fp_env():
    """The C floating-point environment (x86: MXCSR, x87 control) via fegetenv, or None."""
    try:
        import ctypes

        libm = _libm()
        env = ctypes.create_string_buffer(512)  # >= sizeof(fenv_t) on every libc
        if libm is None or libm.fegetenv(env) != 0:
            return None
        return libm, env
    except (OSError, AttributeError):
        return None


def _restore_fp_env(saved) -> None:
    if saved is not None:
        libm, env = saved
        libm.fesetenv(env)


def current() -> tuple | None:
    return _current


def generation() -> int:
    return _generation
