"""``granflow bench``: throughput of the DEM engine on a sheared dense packing.

The scene is the paper's planar shear cell (section 2.2) at a moderate inertial number: the
prepared packing of :func:`granflow.scenes.planar_packing` (polydisperse +-20 %, phi ~ 0.82,
periodic along x, L ~ H, rough walls of glued grains), bottom wall fixed, top wall moving at
v_wall = I H / sqrt(m / P_wall) and servo-controlled to P_wall = 1 with the paper's
g_p = 100 sqrt(m k_n); k_n / P = 1e4, k_t / k_n = 1/2, e = 0.1, mu_surf = 0.4; free grains
start with the linear velocity profile.  The packing is prepared (or read from the cache)
first and not timed; then the engine is built and its kernels compiled (timed separately as
``compile_seconds``), a warm-up run follows, then ``repeats`` timed runs of ``steps`` steps
each (consecutive segments of the same trajectory).  ``seconds`` is the median of the timed
runs and every rate is computed from it; rates count free grains only (``grains``).
"""

from __future__ import annotations

import os
import platform
import statistics
import time

from granflow import units
from granflow.provenance import provenance
from granflow.dem import wall_sum
from granflow.scenes import configuration, planar_packing

PRECISION_ALIASES = {"f64": "float64", "float64": "float64", "f32": "float32",
                     "float32": "float32"}


def cpu_model() -> str:
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def engine_source_hash() -> str:
    """Short hash of the engine's sources (granflow/dem/*.py): which code a figure is for."""
    import hashlib
    from pathlib import Path

    h = hashlib.sha256()
    for f in sorted((Path(__file__).parent / "dem").glob("*.py")):
        h.update(f.name.encode() + b"\0" + f.read_bytes())
    return h.hexdigest()[:12]


def shear_engine(pk, v_wall: float, *, dt_over_tauc: float = 0.05, friction: bool = True,
                 **engine_kw):
    """The engine of planar shear on the prepared packing ``pk``, top wall at ``v_wall``, as a
    run builds it: the planar-shear scene of the scene table (its pooled engine, margin, servo
    at the paper's g_p and starting profile).  ``engine_kw``: precision, arch, threads, loop."""
    mat = pk.material(None if friction else 0.0)
    scene = configuration("planar_shear")(
        float(pk.flow_gap), pk, mat, mat.dt(dt_over_tauc), float(pk.params.p_wall),
        units.g_p(mat.kn), dict(engine_kw))
    return scene.engine(scene.v_tilde(v_wall))


def _timed_runs(eng, steps: int, repeats: int, n: int, wall_grains: int, say) -> dict:
    """``repeats`` timed runs of ``steps`` steps of ``eng`` (``n`` free grains): the rates of
    the median run, and each run's time, rebuilds and contacts."""
    secs, rebuilds, contacts = [], [], []
    for k in range(repeats):
        r0 = eng.n_rebuilds
        t0 = time.perf_counter()
        eng.run(steps)
        secs.append(time.perf_counter() - t0)
        rebuilds.append(eng.n_rebuilds - r0)
        contacts.append(eng.n_contacts())
        say(f"run {k + 1}/{repeats}: {steps} steps in {secs[-1]:.3f} s "
            f"({n * steps / secs[-1]:.3g} grain-steps/s), {rebuilds[-1]} rebuilds")
    sec = statistics.median(secs)
    return {
        "grains": n,
        "steps": int(steps),
        "seconds": sec,
        "grain_steps_per_s": n * steps / sec,
        "steps_per_s": steps / sec,
        "repeats": int(repeats),
        "seconds_all": secs,
        "grain_steps_per_s_all": [n * steps / s for s in secs],
        "wall_grains": wall_grains,
        "contacts_per_grain": statistics.median(contacts) / n,
        "rebuilds": statistics.median(rebuilds),
        "rebuilds_all": rebuilds,
        "steps_per_rebuild": steps / max(1.0, statistics.median(rebuilds)),
    }


def run_bench(grains: int, steps: int, *, arch: str = "cpu", precision: str = "float64",
              threads: int = 1, repeats: int = 3, warmup: int | None = None,
              inertial: float = 0.02, dt_over_tauc: float = 0.05, seed: int = 0,
              kn: float = 1e4, tile: int = 1, friction: bool = True, loop: str = "auto",
              progress=None) -> dict:
    """Run the benchmark and return its figures as a dict (see the module docstring).

    ``tile`` > 1 prepares a packing of ``grains / tile`` grains and lays ``tile`` periodic
    copies side by side along x (a wide cell, cheap to prepare at large N).
    ``loop`` picks the engine's time loop (``auto``: serial on cpu, parallel on a GPU; see
    :func:`granflow.dem.engine.resolve_loop`).
    ``friction=False`` builds the frictionless scene (no tangential history compiled or
    allocated): what the specialisation saves.
    """
    if grains < 10 or steps < 1 or repeats < 1:
        raise ValueError("need grains >= 10, steps >= 1 and repeats >= 1")
    if precision not in PRECISION_ALIASES:
        raise ValueError(f"precision must be f64 or f32 (got {precision!r})")
    precision = PRECISION_ALIASES[precision]
    say = progress or (lambda msg: None)
    warmup = max(200, steps // 2) if warmup is None else int(warmup)

    tile = int(tile)
    if tile < 1 or grains % tile:
        raise ValueError(f"--tile must divide --grains (got {grains} / {tile})")
    t0 = time.perf_counter()
    pk = planar_packing(grains // tile, seed, kn=kn, progress=say).tiled_x(tile)
    t_pack = time.perf_counter() - t0
    v_wall = pk.shear_velocity(inertial)
    say(f"packing: N = {pk.n_free} free + {pk.n_total - pk.n_free} wall grains, "
        f"L = {pk.L:g}, H = {pk.H:.2f}, phi = {pk.phi:.4f} ({t_pack:.1f} s); "
        f"v_wall = {v_wall:.4g} (I = {inertial:g})")

    t0 = time.perf_counter()
    eng = shear_engine(pk, v_wall, dt_over_tauc=dt_over_tauc, friction=friction,
                       precision=precision, arch=arch, threads=int(threads), loop=loop)
    eng.run(1)  # compiles the time loop
    t_compile = time.perf_counter() - t0
    t0 = time.perf_counter()
    if warmup:
        eng.run(warmup)
    t_warm = time.perf_counter() - t0
    say(f"compiled in {t_compile:.1f} s; warm-up {warmup} steps in {t_warm:.2f} s")

    eng.wall_sums(reset=True)
    timing = _timed_runs(eng, steps, repeats, pk.n_free, pk.n_total - pk.n_free, say)
    sums = eng.wall_sums(reset=True)
    ke = float(eng.kinetic_energy().mean())
    return {
        **timing,
        "warmup_steps": warmup,
        "warmup_seconds": t_warm,
        "compile_seconds": t_compile,
        "packing_seconds": t_pack,
        "arch": arch,
        "precision": precision,
        "threads": int(threads),
        "loop": eng.loop,
        "dt_over_tauc": dt_over_tauc,
        "inertial": inertial,
        "v_wall": v_wall,
        "kn": kn,
        "L": pk.L,
        "H": pk.H,
        "phi": pk.phi,
        "wall_pressure": float(wall_sum(sums, "normal", "top")) / max(1, sums["steps"]) / pk.L,
        "kinetic_energy_per_grain": ke,
        "seed": seed,
        "tile": tile,
        "friction": bool(friction),
        "engine_sources": engine_source_hash(),
        "machine": {"cpu": cpu_model(), "nproc": os.cpu_count()},
        "software": provenance(),
    }


def format_bench(res: dict) -> str:
    rows = [
        f"granflow bench: {res['grains']} grains (+{res['wall_grains']} wall), "
        f"{res['steps']} steps x {res['repeats']}, {res['arch']} {res['precision']}, "
        f"{res['threads']} thread(s), {res['loop']} loop",
        f"  grain-steps/s  {res['grain_steps_per_s']:.4g}   (median; runs: "
        + ", ".join(f"{x:.3g}" for x in res["grain_steps_per_s_all"]) + ")",
        f"  steps/s        {res['steps_per_s']:.4g}",
        f"  seconds        {res['seconds']:.4f} per run of {res['steps']} steps",
        f"  contacts/grain {res['contacts_per_grain']:.3f}   rebuilds/run "
        f"{res['rebuilds']:g} (every {res['steps_per_rebuild']:.0f} steps)",
        f"  scene          L = {res['L']:g}, H = {res['H']:.2f}, phi = {res['phi']:.4f}, "
        f"I = {res['inertial']:g}, dt = {res['dt_over_tauc']:g} tau_c, "
        f"wall pressure {res['wall_pressure']:.3f}",
        f"  compile        {res['compile_seconds']:.2f} s (excluded), warm-up "
        f"{res['warmup_steps']} steps",
    ]
    return "\n".join(rows)


def _main_check():  # pragma: no cover - convenience for `python -m granflow.bench`
    import json
    import sys

    n = int(sys.argv[1]) if len(sys.argv) > 1 else 4000
    print(json.dumps(run_bench(n, 2000), indent=1))


if __name__ == "__main__":  # pragma: no cover
    _main_check()
