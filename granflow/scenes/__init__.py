"""Scenes: one package per configuration (its packing and its scene), and the table of them.

* :mod:`~granflow.scenes.registry` -- the scene table: :func:`configuration`,
  :func:`register`, :func:`build_scene`
* :mod:`~granflow.scenes.protocol` -- what a configuration and its scenes answer;
  :mod:`~granflow.scenes.base` -- the defaults most share
* the configurations: :mod:`~granflow.scenes.planar_shear`,
  :mod:`~granflow.scenes.planar_gravity`, :mod:`~granflow.scenes.annular`,
  :mod:`~granflow.scenes.chute`, :mod:`~granflow.scenes.inclined`; the channel cell the planar
  ones and the chute share, :mod:`~granflow.scenes.channel`
* :mod:`~granflow.scenes.cache` -- prepared packings on disk; :mod:`~granflow.scenes.prepared`
  -- what every prepared packing and scene share; :mod:`~granflow.scenes.options` -- the
  material and engine options of a spec

Nothing here imports Taichi: the engine is built through :func:`granflow.dem.acquire_engine`,
which loads it on first use.
"""

from granflow.scenes.channel.packing import (Packing, PackingParams, bulk_packing_fraction,
                                             planar_packing, prepare_planar_packing)
from granflow.scenes.registry import (build_scene, by_ngf_config, configuration, names, of_spec,
                                      register, unregister)

__all__ = ["Packing", "PackingParams", "build_scene", "bulk_packing_fraction", "by_ngf_config",
           "configuration", "names", "of_spec", "planar_packing", "prepare_planar_packing",
           "register", "unregister"]
