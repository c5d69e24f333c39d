"""The inclined plane's layer: the channel packing without its top wall, settled on its base.

The planar packing of the channel of gap H (the same cached packing, n = round(3806 / 3600
L H) grains) loses its top wall and settles under the normal gravity (0, -G cos(theta)),
G cos(theta) = P_wall L / M (M the free grains' mass, so that the base carries P_wall), until
the mean kinetic energy per grain is below ``ke_stop``; the settled layer is cached too,
keyed by the packing's key (which hashes the packing's and the engine's sources), the
settling's arguments and the bytes of this module (:data:`LAYER_SOURCES`).
"""

from __future__ import annotations

import hashlib
import json

import numpy as np

from granflow.dem import Effects, Wall, WallMode, acquire_engine
from granflow.scenes.cache import cache_dir, cached_packing, source_hash
from granflow.scenes.channel.packing import Packing, bulk_packing_fraction
from granflow.scenes.channel.scene import channel_grains

#: bump when the layer preparation changes, so that cached layers are not reused
LAYER_VERSION = 1
#: the code that settles a layer: its cache key hashes this file's bytes (beside the packing's
#: key, which hashes the packing's and the engine's sources)
LAYER_SOURCES = ("scenes/inclined/packing.py",)

#: height of the engine's upper bound above the settled surface: max(this, H/2) d
SURFACE_MARGIN = 10.0


def layer_grains(L: float, H: float) -> int:
    """Free grains of a layer of nominal thickness H on a base of length L (paper's density)."""
    return channel_grains(L, H)


def surface_height(x: np.ndarray, radius: np.ndarray, L: float, width: float = 1.0) -> float:
    """Free-surface height: the mean over columns of ``width`` d of the highest grain top."""
    ncol = max(1, int(L // width))
    col = np.floor(np.mod(x[:, 0], L) / L * ncol).astype(int) % ncol
    top = np.full(ncol, -np.inf)
    np.maximum.at(top, col, x[:, 1] + radius)
    return float(np.mean(top[np.isfinite(top)]))


def layer_effects(friction: bool = True):
    """Periodic along x, gravity, one fixed wall (the base); no top wall."""
    return Effects(friction=friction, gravity=True, periodic=(True, False),
                   walls=(Wall("base", mode=WallMode.FIXED),))


def normal_gravity(L: float, free_mass: float, p_wall: float = 1.0) -> float:
    """G cos(theta) = P_wall L / M: the base pressure is P_wall (module docstring)."""
    return p_wall * L / free_mass


def layer_cache_name(pk: Packing, G_n: float, material, dt_over_tauc: float,
                     ke_stop: float) -> str:
    """The cache file name of a settled layer: keyed by the packing's key (which hashes the
    packing's and the engine's sources), the settling's arguments and :data:`LAYER_SOURCES`."""
    key = hashlib.sha256(json.dumps([LAYER_VERSION, pk.params.key(), float(G_n), dt_over_tauc,
                                     ke_stop, material.kn, material.e, material.mu_surf,
                                     material.kt_over_kn, source_hash(*LAYER_SOURCES)],
                                    sort_keys=True).encode()).hexdigest()
    return f"inclined-N{pk.n_free}-{key[:16]}.npz"


def settle_layer(pk: Packing, material, *, p_wall: float = 1.0, dt_over_tauc: float = 0.1,
                 ke_stop: float = 1e-7, max_time: float = 1000.0, cache: bool = True,
                 progress=None) -> Packing:
    """The channel packing ``pk`` without its top wall, settled under the normal gravity
    (0, -P_wall L / M) to a mean kinetic energy per grain below ``ke_stop`` (P_wall d^2).

    Cached next to the packings (prepared by one process at a time).  The result's ``y_top``
    is the free-surface height.
    """
    keep = pk.kind != 2
    radius = pk.radius[keep]
    M = float(np.sum(np.pi * radius[pk.kind[keep] == 0] ** 2))
    G_n = normal_gravity(pk.L, M, p_wall)
    path = cache_dir() / "packings" / layer_cache_name(pk, G_n, material, dt_over_tauc, ke_stop)
    return cached_packing(path, Packing.load,
                          lambda: _settle_layer(pk, material, G_n, dt_over_tauc=dt_over_tauc,
                                                ke_stop=ke_stop, max_time=max_time,
                                                progress=progress),
                          cache=cache, progress=progress)


def _settle_layer(pk: Packing, material, G_n: float, *, dt_over_tauc: float, ke_stop: float,
                  max_time: float, progress=None) -> Packing:
    """The settling of :func:`settle_layer` (no cache)."""
    keep = pk.kind != 2
    x, radius, kind = pk.x[keep], pk.radius[keep], pk.kind[keep]
    free = kind == 0
    say = progress or (lambda msg: None)
    dt = material.dt(dt_over_tauc)
    top = float(x[free, 1].max() + radius.max())
    eng = acquire_engine(layer_effects(material.mu_surf > 0), material, int(kind.size), dt=dt,
                         bounds=((0.0, float(pk.L)), (-1.0, top + SURFACE_MARGIN)),
                         max_radius=max(0.5, float(radius.max())))
    eng.set_state(x, radius, kind, v=np.where(free[:, None], pk.v[keep], 0.0),
                  omega=np.where(free, pk.omega[keep], 0.0))
    eng.set_gravity((0.0, -G_n))
    chunk = max(1, int(round(2.0 / dt)))
    t, n = 0.0, 0
    while True:
        eng.run(chunk)
        n += 1
        t += chunk * dt
        ke = float(eng.kinetic_energy().mean())
        if n >= 3 and ke < ke_stop:
            break
        if t > max_time:
            raise RuntimeError(f"layer N={pk.n_free}: did not settle under the normal gravity "
                               f"{G_n:.4g} in {max_time} time units (KE/grain {ke:.3g})")
    st = eng.state()
    xs = np.ascontiguousarray(st["x"])
    surf = surface_height(xs[free], radius[free], pk.L)
    out = Packing(x=xs, radius=radius, kind=kind, v=st["v"], omega=st["om"], L=pk.L,
                  y_top=surf, params=pk.params,
                  info={**pk.info, "layer_version": LAYER_VERSION, "gravity_normal": G_n,
                        "settle_time": t, "ke_per_grain": ke, "surface": surf})
    out.info["phi_bulk"] = bulk_packing_fraction(out)
    say(f"layer N={pk.n_free}: settled under G cos(theta) = {G_n:.4g} in {t:.0f} time units, "
        f"surface at {surf:.2f} d, phi = {out.info['phi_bulk']:.4f}")
    return out
