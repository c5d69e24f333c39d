"""Contact statistics of a snapshot: normal/tangential forces, coordination, sliding.

From the engine's pair list (:meth:`granflow.dem.Engine.pair_forces`: pairs (i, j) in contact
and f_ij, the force on i from j) and the positions, every contact is split along its unit
normal n (centre of i to centre of j, minimum image) and tangent t = (-n_y, n_x):

    F_n = -f . n   (> 0 repulsive; the dashpot can make it slightly negative while the
                    grains separate, as in LAMMPS's gran/hooke/history, paper-notes)
    F_t =  f . t

A contact *slides* when its tangential force is at the Coulomb limit of section 2.1,
|F_t| = mu_surf |F_n| (the engine caps |F_t| there and rescales the history, so a sliding
contact sits on the limit to round-off; SLIDING_RTOL absorbs that).

Per free grain: Z_i, its number of contacts (with free grains and with wall grains; a rattler
has Z_i = 0 and is counted), and Z_slide,i, how many of them slide.  Line averages of Z_i and
Z_slide,i (:class:`granflow.measure.ProfileSampler`) give the coordination number Z(z) and the
sliding fraction chi(z) = <Z_slide> / <Z>.
"""

from __future__ import annotations

import numpy as np

#: relative tolerance on |F_t| >= mu_surf |F_n| (the engine's cap is exact to round-off;
#: float32 engines round at ~1e-7)
SLIDING_RTOL = 1e-5


def contact_frame(pairs, x, box=None) -> tuple[np.ndarray, np.ndarray]:
    """Unit normals n (i -> j, minimum image) and tangents t = (-n_y, n_x) of each pair.

    ``box`` = (Lx or None, Ly or None): the periods of periodic axes.
    """
    pairs = np.asarray(pairs, dtype=np.int64).reshape(-1, 2)
    x = np.asarray(x, dtype=float)
    d = x[pairs[:, 1]] - x[pairs[:, 0]]
    if box is not None:
        for a, L in enumerate(box):
            if L:
                d[:, a] -= L * np.round(d[:, a] / L)
    n = d / np.linalg.norm(d, axis=1)[:, None]
    return n, np.stack([-n[:, 1], n[:, 0]], axis=1)


def normal_tangential(pairs, forces, x, box=None) -> tuple[np.ndarray, np.ndarray]:
    """(F_n, F_t) of each contact: F_n = -f . n (repulsive > 0), F_t = f . t."""
    f = np.asarray(forces, dtype=float).reshape(-1, 2)
    n, t = contact_frame(pairs, x, box)
    return -np.sum(f * n, axis=1), np.sum(f * t, axis=1)


def sliding(f_n, f_t, mu_surf: float, rtol: float = SLIDING_RTOL) -> np.ndarray:
    """Contacts at the Coulomb limit |F_t| = mu_surf |F_n| (bool per contact).

    A contact with F_n = 0 exactly carries no friction and is not counted as sliding.
    """
    fn = np.abs(np.asarray(f_n, dtype=float))
    return (fn > 0) & (np.abs(np.asarray(f_t, dtype=float)) >= (1.0 - rtol) * mu_surf * fn)


def coordination(n_free: int, pairs, slide=None) -> tuple[np.ndarray, np.ndarray]:
    """(Z_i, Z_slide,i) of the free grains 0..n_free-1: contacts (any partner, wall grains
    included) and sliding contacts per grain.  Wall grains (index >= n_free) are skipped."""
    pairs = np.asarray(pairs, dtype=np.int64).reshape(-1, 2)
    s = np.zeros(pairs.shape[0], bool) if slide is None else np.asarray(slide, bool)
    ends = pairs.ravel()
    free = ends < n_free
    z = np.bincount(ends[free], minlength=n_free)[:n_free]
    zs = np.bincount(ends[free], weights=np.repeat(s, 2)[free].astype(float),
                     minlength=n_free)[:n_free]
    return z.astype(float), zs


def contact_table(n_free: int, pairs, forces, x, mu_surf: float, box=None) -> dict:
    """Everything about a snapshot's contacts: pairs, F_n, F_t, sliding flags, Z_i, Z_slide,i."""
    pairs = np.asarray(pairs, dtype=np.int64).reshape(-1, 2)
    fn, ft = normal_tangential(pairs, forces, x, box)
    s = sliding(fn, ft, mu_surf)
    z, zs = coordination(n_free, pairs, s)
    return {"pairs": pairs, "f_n": fn, "f_t": ft, "sliding": s, "Z": z, "Z_slide": zs}
