"""Warnings about a run, said once before it starts, in words: what, why it matters for this
run, what to do.

The engine checks its own limits whenever a state is set (:mod:`granflow.dem.limits`), which
in a sweep is once per point and per worker process, each time with a Python source line.  A
``granflow run`` says instead, once, what those checks would find for its spec, and only where
it matters for what the run measures (a time step that lets a few grains of a static packing
rattle at ~1e-4 P d^2 spoils an arrest criterion of 1e-7, not a flow curve); the engine's own
warnings are then switched off in its processes (:func:`silence_engine_warnings`).
"""

from __future__ import annotations

import math
import os
import warnings

from granflow.scenes import configuration
from granflow.dem.limits import (LARGE_NETWORK, OVER_DAMPED, PAPER_MAX_DT_OVER_TAUC,
                                 UNDER_DAMPED, GranflowWarning, check_precision,
                                 stable_dt_bound)

#: the environment variable that tells worker processes the driver has said the warnings
ENV = "GRANFLOW_ENGINE_WARNINGS"

def _arrest_decides(cfg: str) -> bool:
    """Does this configuration's threshold come from a kinetic-energy arrest criterion (the
    gravity-driven ones of the scene table: chute, inclined plane)?"""
    return bool(configuration(cfg).gravity_driven)


def run_warnings(spec, material) -> list[str]:
    """The warnings of this spec, one line each."""
    cfg = spec.experiment.config
    out = []
    tc = material.tau_c()
    c = float(spec.run.dt_over_tau_c)
    rmin = 0.5 * (1.0 - float(spec.material.polydispersity))
    large = stable_dt_bound(material, rmin, network=LARGE_NETWORK) / tc
    if _arrest_decides(cfg) and c > large:
        out.append(f"run.dt_over_tau_c = {c:g} is above {large:.4f}, where a few grains of a "
                   f"dense packing of thousands keep rattling (kinetic energy up to ~1e-4 P d^2) "
                   f"instead of coming to rest; this run decides arrest from E_kin < "
                   f"{spec.run.ekin_arrest:g} P d^2, so set run.dt_over_tau_c <= "
                   f"{math.floor(large * 100) / 100:g}")
    if c > PAPER_MAX_DT_OVER_TAUC * (1 + 1e-9):
        out.append(f"run.dt_over_tau_c = {c:g} is beyond the paper's largest step "
                   f"({PAPER_MAX_DT_OVER_TAUC:g}, section 2.1): the rheology changes by more "
                   "than its error bars there (docs/accuracy.md)")
    g = float(spec.loading.g_p_over_sqrt_mkn)
    if g <= UNDER_DAMPED and (_arrest_decides(cfg) or list(spec.stress.mu_applied or [])):
        out.append(f"loading.g_p_over_sqrt_mkn = {g:g} is at or below {UNDER_DAMPED:g}: the "
                   "servo wall is under-damped and its oscillations keep the grains moving "
                   "(section 4.3), so this run's arrests would not happen; use the paper's 100")
    if g > OVER_DAMPED:
        out.append(f"loading.g_p_over_sqrt_mkn = {g:g} is above {OVER_DAMPED:g}: the servo wall "
                   "is over-damped and the wall pressure lags P_wall for hundreds of time units "
                   "(section 4.3; check P_meas in the results); use the paper's 100")
    if spec.material.precision == "float32":
        for msg in check_precision("float32", material, _box_lengths(spec), 1.0):
            out.append(f"material.precision = \"float32\": {msg}")
    return out


#: engine memory per grain (bytes): the state and force fields in float64 (~140 B), the
#: neighbour pairs with their tangential history (12 per grain, ~30 B each) and the packing's
#: and snapshots' copies in the driver, rounded up (an estimate: it refuses what cannot fit,
#: it does not plan memory)
BYTES_PER_GRAIN = 1024
#: ... per cell of the neighbour grid (cells of 2 max radius + skin): the serial loop's counts
#: and starts (8 B), the parallel loop's 32 grain slots (128 B)
BYTES_PER_CELL = {"serial": 8, "parallel": 132}


def physical_memory() -> int | None:
    """Bytes of memory of this machine (None where the OS does not say)."""
    try:
        return int(os.sysconf("SC_PAGE_SIZE")) * int(os.sysconf("SC_PHYS_PAGES"))
    except (ValueError, OSError, AttributeError):
        return None


def memory_refusal(spec, available: int | None = None) -> str | None:
    """Why a run of ``spec`` cannot fit in this machine's memory, or None: each size's engine
    from the geometry alone (the configuration's estimated grains and domain, nothing
    prepared), against the physical memory.  A 2e4 d annulus otherwise prepares for a minute
    and then fails allocating ~29 GiB of neighbour cells."""
    conf = configuration(spec.experiment.config)
    mem = physical_memory() if available is None else int(available)
    if not mem:
        return None
    loop = spec.run.loop if spec.run.loop in BYTES_PER_CELL else (
        "serial" if spec.run.backend == "cpu" else "parallel")
    cell = 2.0 * 0.5 * (1.0 + float(spec.material.polydispersity)) + float(spec.run.neighbour_skin)
    lx, ly = conf.domain_lengths(spec)
    cells = (math.floor(lx / cell) + 2) * (math.floor(ly / cell) + 2)
    for i, size in enumerate(spec.geometry.sizes):
        grains = conf.estimate_grains(spec, i)
        need = grains * BYTES_PER_GRAIN + cells * BYTES_PER_CELL[loop]
        if need > mem:
            return (f"geometry.sizes = {size:g}: about {grains:.3g} grains in a "
                    f"{lx:.3g} d x {ly:.3g} d domain need about {need / 2**30:.3g} GiB, more "
                    f"than this machine's {mem / 2**30:.3g} GiB; allowed are sizes whose "
                    f"engine fits (a GPU or cluster node with more memory, or a smaller size)")
    return None


def _box_lengths(spec):
    """The domain of the spec's largest cell (the configuration's estimate)."""
    return configuration(spec.experiment.config).domain_lengths(spec)


def silence_engine_warnings() -> None:
    """The driver has said the warnings: its engines and its worker processes stay quiet."""
    os.environ[ENV] = "off"
    warnings.filterwarnings("ignore", category=GranflowWarning)


def apply_in_worker() -> None:
    """In a worker process: stay quiet if the driver said so (executors' initializer)."""
    if os.environ.get(ENV) == "off":
        warnings.filterwarnings("ignore", category=GranflowWarning)
