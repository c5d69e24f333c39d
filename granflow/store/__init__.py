"""The experiment runner's run store (zarr v3): see granflow.store.runstore for the layout.

The store needs no codec of granflow's (docs/store.md) and knows nothing physical: it
stores named arrays, series, fields, snapshots and checkpoints that the runner hands it.
"""

from granflow.store.base import StoreDamaged, StoreMismatchError
from granflow.store.info import describe
from granflow.store.point import PointStore
from granflow.store.rle import expand_runs, rle_decode, rle_encode
from granflow.store.runstore import RunStore, software_meta

__all__ = ["PointStore", "RunStore", "StoreDamaged", "StoreMismatchError", "describe", "expand_runs",
           "rle_decode", "rle_encode", "software_meta"]
