"""Spatial averaging of Appendix A (Koval et al.), for lines z = const and circles r = const.

For a snapshot, a horizontal line at height z gives every grain it crosses the weight
L_i = 2 sqrt(r_i^2 - (z - z_i)^2), the length of the line inside grain i; then

    v(z)     = sum_i L_i v_i / sum_i L_i,
    sigma(z) = sum_i L_i sigma_i / L,          (L the length of the line, i.e. the box)
    phi(z)   = sum_i L_i / L                    (packing fraction on the line).

Circles of radius rho about the annulus centre (Koval et al., Appendix B) use the arc length of
the circle inside each grain, L_i = 2 rho acos((rho^2 + D_i^2 - r_i^2) / (2 rho D_i)) with D_i
the grain's distance from the centre, and L = 2 pi rho.

Per-grain stress (Appendix A): sigma_i = sum_j b_ij (x) f_ij / A_i with f_ij the force on i
from j and b_ij the branch vector from the centre of i to the contact point.  The paper prints
r_ij from centre to centre, which counts every contact twice in sum_i A_i sigma_i (twice the
stress): granflow counts each contact once.  Sign convention: compression is negative (the
paper's P = -sigma_zz); with b pointing to the contact and f the repulsive force on i,
b (x) f is negative for compressive contacts.
"""

from __future__ import annotations

import numpy as np


def line_weights(z_lines, z, r) -> np.ndarray:
    """L[k, i]: length of the line z = z_lines[k] inside grain i (centre height z_i, radius r_i)."""
    dz = np.asarray(z_lines, dtype=float)[:, None] - np.asarray(z, dtype=float)[None, :]
    r = np.asarray(r, dtype=float)[None, :]
    return 2.0 * np.sqrt(np.maximum(r * r - dz * dz, 0.0))


def circle_weights(rho_lines, x, r, centre=(0.0, 0.0)) -> np.ndarray:
    """L[k, i]: arc length of the circle |x - centre| = rho_k inside grain i."""
    rho = np.asarray(rho_lines, dtype=float)[:, None]
    x = np.asarray(x, dtype=float)
    D = np.hypot(x[:, 0] - centre[0], x[:, 1] - centre[1])[None, :]
    r = np.asarray(r, dtype=float)[None, :]
    inside = D + rho <= r             # the circle lies wholly inside the grain
    cut = np.abs(D - rho) < r         # the circle crosses the grain's boundary
    with np.errstate(invalid="ignore", divide="ignore"):
        c = (rho * rho + D * D - r * r) / (2.0 * rho * D)
        arc = 2.0 * rho * np.arccos(np.clip(c, -1.0, 1.0))
    return np.where(inside, 2.0 * np.pi * rho, np.where(cut & ~inside, arc, 0.0))


def line_average(weights, values, length: float | None = None) -> np.ndarray:
    """Weighted line averages.

    With ``length`` None: sum_i L_i q_i / sum_i L_i (velocities; NaN where no grain is cut).
    With ``length`` L: sum_i L_i q_i / L (stresses, packing fraction).  ``values`` may carry
    trailing dimensions (vectors, tensors) after the grain axis.
    """
    w = np.asarray(weights, dtype=float)
    q = np.asarray(values, dtype=float)
    num = np.tensordot(w, q, axes=([1], [0]))
    if length is not None:
        return num / length
    den = w.sum(axis=1)
    den = den.reshape(den.shape + (1,) * (num.ndim - 1))
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(den > 0, num / np.where(den > 0, den, 1.0), np.nan)


def circle_average(weights, values, rho_lines, per_length: bool = False) -> np.ndarray:
    """Circle averages: velocity-like (weighted mean) or, with ``per_length``, / (2 pi rho)."""
    if not per_length:
        return line_average(weights, values)
    rho = np.asarray(rho_lines, dtype=float)
    out = np.tensordot(np.asarray(weights, float), np.asarray(values, float), axes=([1], [0]))
    return out / (2.0 * np.pi * rho).reshape((-1,) + (1,) * (out.ndim - 1))


def grain_stress(n_grains: int, pairs, forces, x, radius, box=None) -> np.ndarray:
    """sigma_i = sum_j b_ij (x) f_ij / A_i for every grain (Appendix A, corrected).

    ``pairs`` (M, 2) of grains (i, j) in contact, ``forces`` (M, 2) the force on i from j
    (j receives -f).  The contact point is on the line of centres at distance
    r_i - overlap/2 from i.  ``box`` = (Lx or None, Ly or None) for minimum images.
    Returns (N, 2, 2) with sigma[i, a, b] = sum b_a f_b / A_i.
    """
    pairs = np.asarray(pairs, dtype=int).reshape(-1, 2)
    f = np.asarray(forces, dtype=float).reshape(-1, 2)
    x = np.asarray(x, dtype=float)
    r = np.asarray(radius, dtype=float)
    i, j = pairs[:, 0], pairs[:, 1]
    d = x[j] - x[i]
    if box is not None:
        for a, L in enumerate(box):
            if L:
                d[:, a] -= L * np.round(d[:, a] / L)
    dist = np.linalg.norm(d, axis=1)
    n = d / dist[:, None]
    overlap = r[i] + r[j] - dist
    bi = n * (r[i] - 0.5 * overlap)[:, None]
    bj = -n * (r[j] - 0.5 * overlap)[:, None]
    s = np.zeros((n_grains, 2, 2))
    np.add.at(s, i, bi[:, :, None] * f[:, None, :])
    np.add.at(s, j, bj[:, :, None] * (-f)[:, None, :])
    area = np.pi * r * r
    return s / area[:, None, None]


def polar_components(x, vectors=None, tensors=None, centre=(0.0, 0.0)):
    """(v_r, v_theta) and (sigma_rr, sigma_rtheta, sigma_thetatheta) at each grain's position."""
    x = np.asarray(x, dtype=float)
    rel = x - np.asarray(centre, dtype=float)
    D = np.linalg.norm(rel, axis=1)
    er = rel / D[:, None]
    et = np.stack([-er[:, 1], er[:, 0]], axis=1)
    out = []
    if vectors is not None:
        v = np.asarray(vectors, dtype=float)
        out.append(np.stack([np.sum(v * er, 1), np.sum(v * et, 1)], axis=1))
    if tensors is not None:
        s = np.asarray(tensors, dtype=float)
        srr = np.einsum("ia,iab,ib->i", er, s, er)
        srt = np.einsum("ia,iab,ib->i", er, s, et)
        stt = np.einsum("ia,iab,ib->i", et, s, et)
        out.append(np.stack([srr, srt, stt], axis=1))
    return out[0] if len(out) == 1 else tuple(out)


def profile_sums(z0: float, dz: float, n_lines: int, coord, r, values, *,
                 circles: bool = False):
    """Sparse Appendix A sums on evenly spaced lines z_k = z0 + k dz (or circles rho_k).

    The dense weights of :func:`line_weights` / :func:`circle_weights` are (lines x grains),
    too big for 1e5 grains on hundreds of circles; a grain of radius r only meets the lines
    within r of its centre, so the sums are accumulated over those (grain, line) pairs.
    ``coord`` is each grain's height z_i (lines) or its distance D_i from the centre
    (circles).  Returns (sum_i L_ki, sum_i L_ki q_i)
    with q = ``values`` (grain axis first, any trailing shape); divide the second by the first
    for velocity-like fields and by the line length for stresses and the packing fraction.
    """
    c = np.asarray(coord, dtype=float)
    r = np.asarray(r, dtype=float)
    q = np.asarray(values, dtype=float)
    trail = q.shape[1:]
    qf = q.reshape(q.shape[0], -1)
    wsum = np.zeros(n_lines)
    qsum = np.zeros((n_lines, qf.shape[1]))
    k_lo = np.ceil((c - r - z0) / dz).astype(np.int64)
    span = int(np.ceil(2.0 * r.max() / dz)) + 1 if r.size else 0
    for off in range(span + 1):
        k = k_lo + off
        ok = (k >= 0) & (k < n_lines)
        if not ok.any():
            continue
        kk = k[ok]
        zl = z0 + kk * dz
        if circles:
            w = circle_weights_at(zl, c[ok], r[ok])
        else:
            dzl = zl - c[ok]
            w = 2.0 * np.sqrt(np.maximum(r[ok] ** 2 - dzl * dzl, 0.0))
        np.add.at(wsum, kk, w)
        np.add.at(qsum, kk, w[:, None] * qf[ok])
    return wsum, qsum.reshape((n_lines,) + trail)


def circle_weights_at(rho, D, r):
    """Arc length of the circle of radius rho (one per grain) inside the grain at distance D."""
    rho = np.asarray(rho, float)
    inside = D + rho <= r
    cut = np.abs(D - rho) < r
    with np.errstate(invalid="ignore", divide="ignore"):
        cc = (rho * rho + D * D - r * r) / (2.0 * rho * D)
        arc = 2.0 * rho * np.arccos(np.clip(cc, -1.0, 1.0))
    return np.where(inside, 2.0 * np.pi * rho, np.where(cut & ~inside, arc, 0.0))
