"""The experiment runner's run store (zarr v3): see granflow.store.runstore for the layout.

Importing this package registers the ``granflow.rle`` zarr codec of format-1 stores
(granflow.store.rle); format-2 stores need no codec of granflow's (docs/store.md).
The store knows nothing physical: it stores named arrays, series, fields, snapshots and
checkpoints that the runner hands it.
"""

from granflow.store.info import describe
from granflow.store.rle import RLECodec, expand_runs, rle_decode, rle_encode
from granflow.store.runstore import PointStore, RunStore, StoreDamaged, StoreMismatchError, software_meta

__all__ = ["PointStore", "RLECodec", "RunStore", "StoreDamaged", "StoreMismatchError", "describe", "expand_runs",
           "rle_decode", "rle_encode", "software_meta"]
