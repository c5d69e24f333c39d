"""In-situ measurement: continuum profiles from engine snapshots (Appendix A).

A :class:`ProfileSampler` is called at each snapshot of a running engine.  It reads the free
grains' positions, velocities and the pair forces, forms per-grain stresses (branch vectors to
the contact points, :func:`grain_stress`), and accumulates on evenly spaced lines z = const
(channel scenes) or circles r = const about the annulus centre:

* packing fraction  phi = sum_i L_i / L_line
* velocity          v = sum_i L_i v_i / sum_i L_i       (v_x, v_y), or (v_r, v_theta) on circles
* stress            sigma = sum_i L_i sigma_i / L_line  (xx, xy, yx, yy), or (rr, rt, tt)

and, for the fields of the NGF model (:mod:`granflow.measure.fields`), weighted means
<q> = sum_i L_i q_i / sum_i L_i of

* velocity second moments  vv_ab = <v_a v_b>  (xx, xy, yy, or rr, rt, tt)
* grain offsets from the line, zeta_i = z_i - z (or D_i - rho):  zeta = <zeta>,
  zeta2 = <zeta^2>, zeta_v_a = <zeta v_a>  -- what removing the mean-flow gradient across a
  grain needs (the velocity fluctuation delta_v, :func:`granflow.measure.fields.fluctuation`)
* contacts per grain  Z = <Z_i>  and sliding contacts per grain  Z_slide = <Z_slide,i>
  (:mod:`granflow.measure.contacts`; wall contacts included, rattlers counted)

Each snapshot's profile is kept (a few hundred lines by a few thousand snapshots), so the time
average comes with a block-averaged error bar per line (:func:`granflow.measure.stats`).
"""

from __future__ import annotations

import math

import numpy as np

from granflow.measure.averaging import grain_stress, polar_components, profile_sums
from granflow.measure.contacts import contact_table
from granflow.measure.stats import block_error

#: weighted-mean components after the stresses (fields of the NGF model); "{a}" is x, y / r, t
_MOMENTS = ("vv_{a}{a}", "vv_{a}{b}", "vv_{b}{b}", "zeta", "zeta2", "zeta_v_{a}", "zeta_v_{b}",
            "Z", "Z_slide")
CART_COMPONENTS = ("phi", "v_x", "v_y", "s_xx", "s_xy", "s_yx", "s_yy") + tuple(
    m.format(a="x", b="y") for m in _MOMENTS)
POLAR_COMPONENTS = ("phi", "v_r", "v_t", "s_rr", "s_rt", "s_tt") + tuple(
    m.format(a="r", b="t") for m in _MOMENTS)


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
        st = eng.snapshot(("x", "radius", "v"))
        nf = st["n_free"]
        x, r = st["x"], st["radius"]
        pf = eng.pair_forces()
        stress = grain_stress(x.shape[0], pf["pairs"], pf["force"], x, r, box=self.box)[:nf]
        v = st["v"][:nf]
        con = contact_table(nf, pf["pairs"], pf["force"], x, eng.material.mu_surf, box=self.box)
        return {"x": x[:nf], "r": r[:nf], "v": v, "stress": stress, "Z": con.pop("Z"),
                "Z_slide": con.pop("Z_slide"), "contacts": con}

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
        nv, ns = vel.shape[1], st.shape[1]
        # weighted means of the grains' coordinate c_i (for zeta = c_i - z) and moments
        extra = np.stack([vel[:, 0] ** 2, vel[:, 0] * vel[:, 1], vel[:, 1] ** 2, coord,
                          coord ** 2, coord * vel[:, 0], coord * vel[:, 1],
                          np.asarray(snap["Z"], float), np.asarray(snap["Z_slide"], float)],
                         axis=1)
        w, q = profile_sums(self.z0, self.dz, self.n, coord, r,
                            np.concatenate([vel, st, extra], axis=1), circles=self.circles)
        with np.errstate(invalid="ignore", divide="ignore"):
            mean = np.where(w[:, None] > 0, q / np.where(w > 0, w, 1.0)[:, None], np.nan)
        m = mean[:, nv + ns:]
        z = self.coords
        c1, c2 = m[:, 3], m[:, 4]
        zeta = np.stack([c1 - z, c2 - 2.0 * z * c1 + z * z, m[:, 5] - z * mean[:, 0],
                         m[:, 6] - z * mean[:, 1]], axis=1)   # <zeta>, <zeta^2>, <zeta v_a>
        out = np.concatenate([(w / self.line_length)[:, None], mean[:, :nv],
                              q[:, nv:nv + ns] / self.line_length[:, None], m[:, :3], zeta,
                              m[:, 7:]], axis=1)
        return out

    def sample(self, eng, t: float) -> dict:
        snap = self.snapshot(eng)
        self.frames.append(self.profile(snap))
        self.times.append(float(t))
        return snap

    def keep_last(self, n: int) -> None:
        """Keep only the last ``n`` frames (an adaptive point's steady phase: those after
        its series' MSER cut, granflow.runner.dem_point.PointRun._adapt)."""
        k = max(0, len(self.frames) - max(0, int(n)))
        self.frames, self.times = self.frames[k:], self.times[k:]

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
        frames = np.asarray(st["frames"])
        if frames.size and frames.shape[-1] != len(self.components):
            raise ValueError(f"checkpoint profiles have {frames.shape[-1]} components, this "
                             f"granflow samples {len(self.components)} ({', '.join(self.components)})"
                             f": the checkpoint is from another version; rerun the point "
                             f"without --resume")
        self.frames = [np.asarray(f) for f in frames]
        self.times = [float(t) for t in st["times"]]
