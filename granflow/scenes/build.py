"""Scenes from a resolved spec: one per entry of ``geometry.sizes``.

This is the one place where the spec's groups (k_n/P, dt/tau_c, sizes, L/d, H/d, R_o/R) become
a scene object; the runner only calls :func:`build_scene` and the scene's methods
(``engine``, ``drive``, ``lines``, ``wall_observables``, ``gap``).
"""

from __future__ import annotations

import os


def material_from_spec(spec):
    from granflow.dem import Material

    m = spec.material
    return Material(kn=float(m.kn_over_P) * float(spec.loading.P_wall),
                    kt_over_kn=float(m.kt_over_kn), e=float(m.e), mu_surf=float(m.mu_surf))


def engine_options(spec) -> dict:
    """Engine keywords from [material] and [run]: precision, backend, threads, skin, loop.

    ``run.threads = 0`` means automatic: ``$GRANFLOW_THREADS`` (set by the runner's worker
    processes so that parallel points do not oversubscribe the cores), else 1 -- the serial
    time loop uses one thread whatever the count; the parallel loop (``run.loop``) uses them.
    """
    threads = int(spec.run.threads) or int(os.environ.get("GRANFLOW_THREADS", "1") or 1)
    return {"precision": spec.material.precision, "arch": spec.run.backend,
            "threads": max(1, threads), "skin": float(spec.run.neighbour_skin),
            "loop": spec.run.loop}


def build_scene(spec, index: int, *, progress=None, cache: bool = True):
    """The scene of size ``spec.geometry.sizes[index]`` (packing prepared or from the cache)."""
    cfg = spec.experiment.config
    size = float(spec.geometry.sizes[index])
    mat = material_from_spec(spec)
    common = dict(seed=int(spec.experiment.seed), material=mat,
                  dt_over_tauc=float(spec.run.dt_over_tau_c), p_wall=float(spec.loading.P_wall),
                  g_p_factor=float(spec.loading.g_p_over_sqrt_mkn),
                  polydispersity=float(spec.material.polydispersity), progress=progress,
                  cache=cache, engine_kw=engine_options(spec))
    if cfg == "annular":
        from granflow.scenes.annular_scene import annular_scene

        ratio = spec.geometry.outer_radius_ratios()[index]
        return annular_scene(size, ratio, wall_grain_diameter=spec.geometry.wall_grain_diameter,
                             inner_wall=spec.geometry.wall or "ring",
                             wall_layer=float(spec.geometry.wall_layer_over_d or 1.5), **common)
    if cfg == "inclined":
        from granflow.scenes.inclined import inclined_scene

        common.pop("g_p_factor")      # no servo: a free surface
        return inclined_scene(size, length=float(spec.geometry.length_over_d), **common)
    from granflow.scenes.channel import channel_scene

    return channel_scene(cfg, size, length=float(spec.geometry.length_over_d),
                         height=float(spec.geometry.height_over_d or 60.0),
                         wall=spec.geometry.wall or "row",
                         wall_layer=float(spec.geometry.wall_layer_over_d or 1.5), **common)
