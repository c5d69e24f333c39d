"""Scenes: initial states and set-ups shared by the benchmark and the experiments.

* :mod:`~granflow.scenes.packing` -- dense polydisperse packings between rough walls (planar
  shear cell, section 2.2), prepared by sedimentation and a servo-controlled top wall, cached.
"""

from granflow.scenes.packing import (Packing, PackingParams, bulk_packing_fraction, cache_dir,
                                     planar_packing, prepare_planar_packing)

__all__ = ["Packing", "PackingParams", "bulk_packing_fraction", "cache_dir", "planar_packing",
           "prepare_planar_packing"]
