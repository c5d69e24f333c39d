"""Per-snapshot contact forces in a point's store (``output.snapshot_contacts``).

Contacts are ragged (their number changes from frame to frame), so they do not fit the
snapshot arrays (frame, grain, ...).  They are stored flat, frame after frame, in the point's
series ``contacts`` (dimension ``contact``)::

    i, j    (int32)    the grains in contact (indices of the snapshot's grain arrays, wall
                       grains included)
    f_n     (float32)  F_n = -f . n, the normal force on i from j (> 0 repulsive), n the unit
                       vector from i to j (minimum image)
    f_t     (float32)  F_t = f . t, t = (-n_y, n_x); |F_t| <= mu_surf |F_n| (section 2.1)

and every snapshot frame holds ``contacts_end``, the number of contact rows after it, so frame
k owns rows [contacts_end[k-1], contacts_end[k]).  The offsets live in the snapshots, so a
resumed point that truncates its snapshots (:meth:`PointStore.truncate`) truncates its
contacts with :func:`sync_contacts`; rows an interrupted append left behind are cut there too.
"""

from __future__ import annotations

import numpy as np

SERIES = "contacts"
DIM = "contact"


def append_contacts(point, contacts: dict) -> int:
    """Append one frame's contacts (``pairs`` (M, 2), ``f_n``, ``f_t``); returns the new end
    offset (what the frame's ``contacts_end`` must hold)."""
    pairs = np.asarray(contacts["pairs"]).reshape(-1, 2)
    row = {"i": pairs[:, 0].astype(np.int32), "j": pairs[:, 1].astype(np.int32),
           "f_n": np.asarray(contacts["f_n"], dtype=np.float32),
           "f_t": np.asarray(contacts["f_t"], dtype=np.float32)}
    if pairs.shape[0]:
        return point.append_series(SERIES, row, dim=DIM)
    if not point.n_samples(SERIES):
        point.write_series(SERIES, row, dim=DIM)      # (empty: the series exists from frame 0)
    return point.n_samples(SERIES)


def _ends(point) -> np.ndarray:
    if not point.n_snapshots:
        return np.zeros(0, np.int64)
    g = point.snapshots_group()
    if "contacts_end" not in g.array_keys():
        return np.zeros(0, np.int64)
    return np.asarray(g["contacts_end"][: point.n_snapshots], dtype=np.int64)


def sync_contacts(point) -> None:
    """Cut the contact rows back to the last committed snapshot's ``contacts_end``."""
    if not point.n_samples(SERIES):
        return
    ends = _ends(point)
    point.truncate({SERIES: int(ends[-1]) if ends.size else 0})


def read_contacts(point, k: int) -> dict:
    """Contacts of snapshot ``k`` (negative counts from the end): i, j, f_n, f_t arrays."""
    ends = _ends(point)
    n = ends.size
    if not n:
        raise KeyError(f"point {point.id!r} has no stored contacts (output.snapshot_contacts)")
    if not -n <= k < n:
        raise IndexError(f"snapshot {k} out of range ({n} snapshots)")
    k %= n
    lo = int(ends[k - 1]) if k else 0
    hi = int(ends[k])
    g = point.series_group(SERIES)
    return {name: g[name][lo:hi] for name in ("i", "j", "f_n", "f_t")}
