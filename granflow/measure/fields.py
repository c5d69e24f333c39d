"""The fields of the NGF model from time-averaged DEM profiles (sections 1 and 3).

Pure functions of the time-averaged line (or circle) profiles of
:class:`granflow.measure.ProfileSampler` (units d = rho_s = P_wall = 1, so m = pi/4):

* shear rate, on coarse bins of ``width`` d (line profiles of a dense packing are layered on
  the grain scale, so a derivative line by line is mostly noise):
  planar  gamma_dot = dv_x/dz;   annulus  gamma_dot = r d(v_theta/r)/dr = r d(omega)/dr,
  taken with the sign of the shear stress, so that gamma_dot > 0 where the flow dissipates
  (the paper's gamma_dot = -r d(omega)/dr > 0 for the driven inner wall, paper-notes);
* velocity fluctuation delta_v: the fluctuation of the grain velocities about the local
  mean flow.  Grain i crossing the line z at a snapshot has delta v_i = v_i - u(z_i), with u
  the steady (time-averaged) mean flow at the grain's *centre* z_i, linearised across the
  grain: u(z_i) = u_0 + u' (z_i - z).  Then, with <.> the time average of the L_i-weighted
  line means of Appendix A,

      K_ab = <(v_a - u_0a - u'_a zeta)(v_b - u_0b - u'_b zeta)>,   zeta = z_i - z,
      delta_v = sqrt(K_aa)   (both components: the rms of |delta v_i|),

  u_0 = <v> - u' <zeta> (so that the line mean of u(z_i) is the measured line mean) and
  u' the coarse-bin gradient of the mean velocity (polar: of v_r and v_theta along r).
  Without the gradient term the mean shear across a grain, (gamma_dot d)^2 / 16, would count
  as fluctuation.  K is the kinetic (streaming) stress -rho_s phi K, added to the contact
  stress of Appendix A: the wall traction that defines mu_wall is the total momentum flux;
* P = -sigma_zz (-sigma_rr), tau = sigma_xz (sigma_rtheta), both total (contact + kinetic);
  mu = |tau| / P;  local inertial number I = gamma_dot sqrt(m/P) (section 1);
* DEM fluidity g = gamma_dot / mu (eq. 2), its local value g_loc (eq. 4), and the kinematic
  ratio F = g d / delta_v: Zhang & Kamrin's g = (delta_v / d) F(phi) (section 3) holds if F
  depends on phi alone; :func:`fit_F` fits it linearly;
* coordination number Z = <Z_i> (contacts per free grain, wall contacts included, rattlers
  counted) and sliding fraction chi = <Z_slide> / <Z> (contacts at the Coulomb limit).
"""

from __future__ import annotations

import math

import numpy as np

from granflow import units

#: grain-material area density in granflow's units (d = rho_s = P_wall = 1, units.py)
RHO_S = 1.0


def bin_edges(lo: float, hi: float, width: float) -> np.ndarray:
    """Edges of whole bins of ``width`` covering [lo, hi], centred (the remainder is split
    between both ends)."""
    if not width > 0:
        raise ValueError(f"bin width must be > 0, got {width}")
    n = max(1, int(math.floor((hi - lo) / width + 1e-9)))
    start = lo + 0.5 * ((hi - lo) - n * width)
    return start + width * np.arange(n + 1)


def bin_means(coord, values, edges) -> np.ndarray:
    """Mean of ``values`` (lines first, any trailing shape) over the lines inside each bin;
    NaN lines are ignored, empty bins are NaN."""
    c = np.asarray(coord, float)
    y = np.asarray(values, float)
    k = np.digitize(c, edges) - 1
    out = np.full((len(edges) - 1,) + y.shape[1:], np.nan)
    for i in range(len(edges) - 1):
        sel = y[k == i]
        if sel.shape[0]:
            with np.errstate(invalid="ignore"):
                ok = np.isfinite(sel).sum(axis=0)
                s = np.where(np.isfinite(sel), sel, 0.0).sum(axis=0)
                out[i] = np.where(ok > 0, s / np.maximum(ok, 1), np.nan)
    return out


def gradient(x, y) -> np.ndarray:
    """dy/dx at the points x (second order inside, first order at the ends; NaN points are
    skipped and get NaN)."""
    x = np.asarray(x, float)
    y = np.asarray(y, float)
    ok = np.isfinite(x) & np.isfinite(y)
    out = np.full(y.shape, np.nan)
    if ok.sum() >= 2:
        out[ok] = np.gradient(y[ok], x[ok])
    return out


def shear_rate(x, v, polar: bool = False) -> np.ndarray:
    """Signed shear rate at bin centres x from the bin-mean tangential velocity v:
    planar dv/dz; polar r d(v/r)/dr (r d omega / dr)."""
    x = np.asarray(x, float)
    v = np.asarray(v, float)
    if polar:
        return x * gradient(x, v / x)
    return gradient(x, v)


def fluctuation(prof: dict, grad) -> np.ndarray:
    """Velocity fluctuation tensor K_ab (lines, 2, 2) about the linearised mean flow
    (module docstring).  ``grad`` (lines, 2): the mean-flow gradient u'_a at each line."""
    a, b = _axes(prof)
    m = np.stack([_arr(prof, "v_" + a), _arr(prof, "v_" + b)], axis=1)
    V = np.empty(m.shape + (2,))
    V[:, 0, 0] = _arr(prof, f"vv_{a}{a}")
    V[:, 0, 1] = V[:, 1, 0] = _arr(prof, f"vv_{a}{b}")
    V[:, 1, 1] = _arr(prof, f"vv_{b}{b}")
    C = np.stack([_arr(prof, "zeta_v_" + a), _arr(prof, "zeta_v_" + b)], axis=1)  # <zeta v>
    z1 = _arr(prof, "zeta")[:, None]
    z2 = _arr(prof, "zeta2")[:, None, None]
    g = np.asarray(grad, float)
    u0 = m - g * z1
    # <(v - u0 - g zeta)(v - u0 - g zeta)>, expanded in the stored moments
    K = (V - u0[:, :, None] * m[:, None, :] - m[:, :, None] * u0[:, None, :]
         - g[:, :, None] * C[:, None, :] - C[:, :, None] * g[:, None, :]
         + u0[:, :, None] * u0[:, None, :]
         + (u0[:, :, None] * g[:, None, :] + g[:, :, None] * u0[:, None, :]) * z1[:, :, None]
         + g[:, :, None] * g[:, None, :] * z2)
    return K


def local_fields(prof: dict, lo: float, hi: float, width: float = 2.0) -> dict:
    """The fields of the module docstring on coarse bins of ``width`` d inside [lo, hi].

    ``prof``: time-averaged profiles (:meth:`ProfileSampler.averages`: ``coord`` and the
    components).  Returns arrays per bin: coord (mean line coordinate), phi, v (tangential
    velocity), gamma_dot, P, tau (signed), mu, I, g, delta_v, F (= g d / delta_v), Z, chi
    (sliding fraction), P_kinetic (kinetic part of P).  Bins that hold no line are left out.
    """
    a, b = _axes(prof)
    polar = a == "r"
    c = np.asarray(prof["coord"], float)
    edges = bin_edges(lo, hi, width)
    xc = bin_means(c, c, edges)
    m = np.stack([_arr(prof, "v_" + a), _arr(prof, "v_" + b)], axis=1)
    mb = bin_means(c, m, edges)
    ok = np.isfinite(xc)
    grad = np.zeros_like(m)
    for k in range(2):
        gk = gradient(xc, mb[:, k])
        good = ok & np.isfinite(gk)
        if good.sum() >= 2:
            grad[:, k] = np.interp(c, xc[good], gk[good])
    K = bin_means(c, fluctuation(prof, grad), edges)
    phi = bin_means(c, _arr(prof, "phi"), edges)
    if polar:
        v = mb[:, 1]
        s_n = bin_means(c, _arr(prof, "s_rr"), edges)
        s_t = bin_means(c, _arr(prof, "s_rt"), edges)
        k_n, k_t = K[:, 0, 0], K[:, 0, 1]           # normal direction r, shear r-theta
    else:
        v = mb[:, 0]
        s_n = bin_means(c, _arr(prof, "s_yy"), edges)
        s_t = bin_means(c, 0.5 * (_arr(prof, "s_xy") + _arr(prof, "s_yx")), edges)
        k_n, k_t = K[:, 1, 1], K[:, 0, 1]           # normal direction z, shear x-z
    P_kin = RHO_S * phi * k_n
    P = -s_n + P_kin
    tau = s_t - RHO_S * phi * k_t
    gd = shear_rate(xc, v, polar=polar) * np.sign(tau)
    with np.errstate(invalid="ignore", divide="ignore"):
        mu = np.abs(tau) / P
        I = gd * np.sqrt(units.GRAIN_MASS / P)
        g = gd / mu
        dv = np.sqrt(np.maximum(K[:, 0, 0] + K[:, 1, 1], 0.0))
        F = g / dv
        Z = bin_means(c, _arr(prof, "Z"), edges)
        chi = bin_means(c, _arr(prof, "Z_slide"), edges) / Z
    out = {"coord": xc, "phi": phi, "v": v, "gamma_dot": gd, "P": P, "tau": tau, "mu": mu,
           "I": I, "g": g, "delta_v": dv, "F": F, "Z": Z, "chi": chi, "P_kinetic": P_kin}
    # bins without lines (a wall the servo moved past the prepared packing's lines) are dropped
    return {k: val[ok] for k, val in out.items()}


def g_local(mu, P, mu_s: float, b: float, m: float = units.GRAIN_MASS) -> np.ndarray:
    """Local fluidity, eq. (4): sqrt(P/m) (mu - mu_s) / (b mu) for mu > mu_s, else 0."""
    mu = np.asarray(mu, float)
    P = np.asarray(P, float)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(mu > mu_s, np.sqrt(P / m) * (mu - mu_s) / (b * mu), 0.0)


def fit_F(phi, F) -> dict:
    """Least-squares line F(phi) = F0 + F1 phi through the finite, positive F; also the phi
    where it reaches zero and the rms relative scatter about it."""
    phi = np.asarray(phi, float).ravel()
    F = np.asarray(F, float).ravel()
    ok = np.isfinite(phi) & np.isfinite(F) & (F > 0)
    n = int(ok.sum())
    if n < 3 or np.ptp(phi[ok]) <= 0:
        return {"F0": math.nan, "F1": math.nan, "phi_zero": math.nan, "rel_rms": math.nan,
                "n": n}
    F1, F0 = np.polyfit(phi[ok], F[ok], 1)
    pred = F0 + F1 * phi[ok]
    return {"F0": float(F0), "F1": float(F1),
            "phi_zero": float(-F0 / F1) if F1 != 0 else math.nan,
            "rel_rms": float(np.sqrt(np.mean((F[ok] / pred - 1.0) ** 2))), "n": n,
            "phi_range": [float(phi[ok].min()), float(phi[ok].max())]}


def F_of_phi(fit: dict, phi) -> np.ndarray:
    """The fitted F(phi) of :func:`fit_F`."""
    return fit["F0"] + fit["F1"] * np.asarray(phi, float)


def _axes(prof: dict) -> tuple[str, str]:
    return ("r", "t") if "v_t" in prof else ("x", "y")


def _arr(prof: dict, name: str) -> np.ndarray:
    if name not in prof:
        raise KeyError(f"profile component {name!r} missing (profiles from a granflow "
                       f"older than the NGF fields?)")
    return np.asarray(prof[name], float)
