"""Planar shear with gravity: the channel packing re-settled under its gravity (section 4.1).

A packing prepared without gravity compacts when gravity is switched on, and the paper's servo
(g_p = 100 sqrt(m k_n)) follows at only P_wall L / g_p ~ 1e-3 d per time unit, so a run that
switched gravity on at its start would begin with a top wall that has lost contact (measured:
P_wall 0.16 instead of 1 after 450 time units at ell/d = 11.75).  :func:`settle_under_gravity`
re-equilibrates the prepared channel packing under G with the top wall at P_wall first, and
caches the result beside the packing (keyed by the packing's key and the bytes of this
module, :data:`GRAVITY_SOURCES`).
"""

from __future__ import annotations

import hashlib
import json

import numpy as np

from granflow import units
from granflow.dem import acquire_engine, wall_sum
from granflow.scenes.cache import cache_dir, cached_packing, source_hash
from granflow.scenes.channel.packing import Packing
from granflow.scenes.preparation import light_servo_damping

#: the code that settles a packing under gravity (in the cache key, beside the packing's key)
GRAVITY_SOURCES = ("scenes/planar_gravity/packing.py", "scenes/preparation.py")


def settle_under_gravity(pk: Packing, G: float, material, *, dt_over_tauc: float = 0.1,
                         p_wall: float = 1.0, g_p_factor: float = 100.0, cache: bool = True,
                         ke_stop: float = 1e-6, p_tol: float = 0.02, max_time: float = 600.0,
                         progress=None) -> Packing:
    """The packing re-equilibrated under gravity (0, -G) with the top wall at P_wall.

    A packing prepared without gravity compacts when gravity is switched on, and the paper's
    servo (g_p = 100 sqrt(m k_n)) follows at only P_wall L / g_p ~ 1e-3 d per time unit, so a
    planar-with-gravity run would start with a top wall that has lost contact.  As in the
    packing preparation, a lighter servo first (above the explicit stability bound 2 dt k_n L),
    then the paper's, until static at P_wall within ``p_tol``.  Cached next to the packing
    (:func:`gravity_cache_path`), prepared by one process at a time.
    """
    kw = dict(dt_over_tauc=dt_over_tauc, p_wall=p_wall, g_p_factor=g_p_factor,
              ke_stop=ke_stop, p_tol=p_tol)
    return cached_packing(gravity_cache_path(pk, G, material, **kw), Packing.load,
                          lambda: _settle_under_gravity(pk, G, material, max_time=max_time,
                                                        progress=progress, **kw),
                          cache=cache, progress=progress)


def gravity_cache_path(pk: Packing, G: float, material, *, dt_over_tauc: float = 0.1,
                       p_wall: float = 1.0, g_p_factor: float = 100.0, ke_stop: float = 1e-6,
                       p_tol: float = 0.02):
    """Where :func:`settle_under_gravity` caches its packing: keyed by the packing's key (which
    hashes the packing's and the engine's sources), the arguments, and the source of the
    settling (:data:`GRAVITY_SOURCES`)."""
    key = hashlib.sha256(json.dumps([pk.params.key(), float(G), dt_over_tauc, p_wall,
                                      g_p_factor, ke_stop, p_tol, material.kn, material.e,
                                      material.mu_surf, material.kt_over_kn,
                                      source_hash(*GRAVITY_SOURCES)],
                                     sort_keys=True).encode()).hexdigest()[:16]
    return cache_dir() / "packings" / f"gravity-N{pk.n_free}-{key}.npz"


def _settle_under_gravity(pk: Packing, G: float, material, *, dt_over_tauc: float,
                          p_wall: float, g_p_factor: float, ke_stop: float, p_tol: float,
                          max_time: float, progress=None) -> Packing:
    """The settling of :func:`settle_under_gravity` (no cache)."""
    say = progress or (lambda msg: None)
    dt = material.dt(dt_over_tauc)
    eff = pk.effects(friction=material.mu_surf > 0, gravity=True)
    eng = acquire_engine(eff, material, pk.n_total, dt=dt, bounds=pk.bounds(),
                         max_radius=max(0.5, float(pk.radius.max())))
    v = np.where((pk.kind == 0)[:, None], pk.v, 0.0)
    eng.set_state(pk.x, pk.radius, pk.kind, v=v, omega=np.where(pk.kind == 0, pk.omega, 0.0))
    eng.set_wall_velocity("top", (0.0, 0.0))
    eng.set_gravity((0.0, -float(G)))
    gp_paper = units.g_p(material.kn, factor=g_p_factor)
    gp_fast = light_servo_damping(gp_paper, dt, material.kn, pk.L)
    chunk = max(1, int(round(2.0 / dt)))
    t = 0.0
    for gp, stop in ((gp_fast, 10.0 * ke_stop), (gp_paper, ke_stop)):
        eng.set_servo("top", p_wall, pk.L, gp)
        n = 0
        while True:
            eng.wall_sums(reset=True)
            eng.run(chunk)
            n += 1
            t += chunk * dt
            sums = eng.wall_sums(reset=True)
            P = float(wall_sum(sums, "normal", "top")) / sums["steps"] / pk.L
            ke = float(eng.kinetic_energy().mean())
            if n >= 3 and ke < stop and abs(P / p_wall - 1.0) < p_tol:
                break
            if t > max_time:
                raise RuntimeError(f"packing N={pk.n_free}: did not settle under gravity "
                                   f"G = {G:.4g} in {max_time} time units (KE/grain {ke:.3g}, "
                                   f"wall pressure {P:.4g})")
    st = eng.state()
    y_top = float(pk.y_top + eng.wall_displacement("top")[1])
    out = Packing(x=np.ascontiguousarray(st["x"]), radius=pk.radius, kind=pk.kind, v=st["v"],
                  omega=st["om"], L=pk.L, y_top=y_top, params=pk.params,
                  info={**pk.info, "gravity_settled": float(G), "settle_time": t,
                        "wall_pressure": P, "ke_per_grain": ke})
    say(f"packing N={pk.n_free}: settled under gravity G = {G:.4g} in {t:.0f} time units, "
        f"wall pressure {P:.4f}")
    return out
