"""In-situ measurement: continuum profiles from engine snapshots (Appendix A).

A :class:`ProfileSampler` is called at each snapshot of a running engine.  It reads the free
grains' positions, velocities and the pair forces, forms per-grain stresses (branch vectors to
the contact points, :func:`grain_stress`), and accumulates on evenly spaced lines z = const
(channel scenes) or circles r = const about the annulus centre:

* packing fraction  phi = sum_i L_i / L_line
* velocity          v = sum_i L_i v_i / sum_i L_i       (v_x, v_y), or (v_r, v_theta) on circles
* stress            sigma = sum_i L_i sigma_i / L_line  (xx, xy, yx, yy), or (rr, rt, tt)

Each snapshot's profile is kept (a few hundred lines by a few thousand snapshots), so the time
average comes with a block-averaged error bar per line (:func:`granflow.measure.stats`).
"""

from __future__ import annotations

import math

import numpy as np

from granflow.measure.averaging import grain_stress, polar_components, profile_sums
from granflow.measure.stats import block_error

CART_COMPONENTS = ("phi", "v_x", "v_y", "s_xx", "s_xy", "s_yx", "s_yy")
POLAR_COMPONENTS = ("phi", "v_r", "v_t", "s_rr", "s_rt", "s_tt")


class ProfileSampler:
    """Line (``circles=False``) or circle averages at z_k = z0 + k dz, k < n."""

    def __init__(self, z0: float, dz: float, n: int, *, circles: bool = False,
                 centre=(0.0, 0.0), length: float | None = None, periodic_x: float | None = None):
        self.z0, self.dz, self.n = float(z0), float(dz), int(n)
        self.circles = bool(circles)
        self.centre = np.asarray(centre, dtype=float)
        self.coords = self.z0 + self.dz * np.arange(self.n)
        if self.circles:
            self.line_length = 2.0 * np.pi * self.coords
        else:
            if length is None:
                raise ValueError("line averages need the line length L")
            self.line_length = np.full(self.n, float(length))
        self.box = (periodic_x, None) if periodic_x else None
        self.components = POLAR_COMPONENTS if self.circles else CART_COMPONENTS
        self.frames: list[np.ndarray] = []
        self.times: list[float] = []

    def snapshot(self, eng) -> dict:
        """Instantaneous per-grain quantities of the free grains (for profiles and stores)."""
        nf = int(eng.n_free[None])
        x = eng.x.to_numpy().astype(float)
        r = eng.rad.to_numpy().astype(float)
        pf = eng.pair_forces()
        stress = grain_stress(eng.N, pf["pairs"], pf["force"], x, r, box=self.box)[:nf]
        v = eng.v.to_numpy().astype(float)[:nf]
        return {"x": x[:nf], "r": r[:nf], "v": v, "stress": stress}

    def profile(self, snap: dict) -> np.ndarray:
        """(n_lines, n_components) profile of one snapshot."""
        x, r, v, s = snap["x"], snap["r"], snap["v"], snap["stress"]
        if self.circles:
            rel = x - self.centre
            coord = np.hypot(rel[:, 0], rel[:, 1])
            vp, sp = polar_components(x, vectors=v, tensors=s, centre=self.centre)
            vel, st = vp, sp
        else:
            coord = x[:, 1]
            vel, st = v, s.reshape(-1, 4)
        w, q = profile_sums(self.z0, self.dz, self.n, coord, r,
                            np.concatenate([vel, st], axis=1), circles=self.circles)
        nv = vel.shape[1]
        with np.errstate(invalid="ignore", divide="ignore"):
            vavg = np.where(w[:, None] > 0, q[:, :nv] / np.where(w > 0, w, 1.0)[:, None], np.nan)
        out = np.concatenate([(w / self.line_length)[:, None], vavg,
                              q[:, nv:] / self.line_length[:, None]], axis=1)
        return out

    def sample(self, eng, t: float) -> dict:
        snap = self.snapshot(eng)
        self.frames.append(self.profile(snap))
        self.times.append(float(t))
        return snap

    # ----------------------------------------------------------------- results
    def arrays(self) -> np.ndarray:
        return np.asarray(self.frames) if self.frames else np.zeros((0, self.n,
                                                                       len(self.components)))

    def averages(self) -> dict:
        """Time-averaged profiles with block error bars: {component: (mean, err)} + coords."""
        a = self.arrays()
        out = {"coord": self.coords.copy(), "frames": int(a.shape[0])}
        for c, name in enumerate(self.components):
            col = a[:, :, c]
            mean = np.nanmean(col, axis=0) if a.shape[0] else np.full(self.n, np.nan)
            err = np.array([block_error(col[:, k]) for k in range(self.n)]) \
                if a.shape[0] > 1 else np.full(self.n, math.inf)
            out[name] = mean
            out[name + "_err"] = err
        return out

    def state(self) -> dict:
        return {"frames": self.arrays(), "times": np.asarray(self.times, dtype=float)}

    def restore(self, st: dict) -> None:
        self.frames = [np.asarray(f) for f in st["frames"]]
        self.times = [float(t) for t in st["times"]]
