"""What a scene takes from a spec beyond its geometry: the material and the engine's options."""

from __future__ import annotations

import os

from granflow.dem.material import Material


def material_from_spec(spec) -> Material:
    """The contact parameters of [material], k_n in units of P_wall (section 2.1)."""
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


def scene_options(spec) -> dict:
    """The keywords every scene builder takes from a spec (seed, material, time step, wall
    pressure and servo, polydispersity, engine options)."""
    return dict(seed=int(spec.experiment.seed), material=material_from_spec(spec),
                dt_over_tauc=float(spec.run.dt_over_tau_c), p_wall=float(spec.loading.P_wall),
                g_p_factor=float(spec.loading.g_p_over_sqrt_mkn),
                polydispersity=float(spec.material.polydispersity),
                engine_kw=engine_options(spec))
