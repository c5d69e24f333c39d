"""The contact law of section 2.1: a pure Taichi function for the time loops and its NumPy
twin for read-outs (one file: a new contact law is written here, both forms side by side).

Hookean spring-dashpot in the normal direction, F_n = k_n delta_n + g_n d(delta_n)/dt, and a
tangential spring F_t = k_t delta_t (g_t = 0) capped by Coulomb friction |F_t| <= mu_surf |F_n|.

Conventions (chosen to match LAMMPS ``pair_style gran/hooke/history``, the paper's engine;
docs/dem.md):
* F_n is not clipped at zero (it can be slightly attractive while the dashpot separates the
  grains); the Coulomb cap uses |F_n| with the dashpot included, and on sliding the stored
  history is rescaled to the cap.
* Damping per pair: g_n = sqrt(2 m_eff k_n) (-2 ln e) / sqrt(2 (pi^2 + ln^2 e)), i.e. the
  paper's g_n with m -> 2 m_eff (m_eff the pair's reduced mass; a wall grain counts as
  infinitely heavy, so m_eff is the free grain's mass).  For the paper's mean pair
  (m_eff = m/2) this is exactly the printed g_n, and every pair, wall contacts included, then
  has restitution e (a linear spring-dashpot's e depends only on g / sqrt(m_eff k_n)).
  :func:`granflow.units.damping_ratio` is the factor (-2 ln e)/sqrt(2 (pi^2 + ln^2 e)) * sqrt(2).
* In 2D the tangent is t = rot90(n); the history is a scalar along t, so "rotating it into the
  current contact frame" (LAMMPS's projection that keeps its magnitude) is the identity.
* Rotational relative velocity uses the full radii (as LAMMPS does), torques r_i F_t.
* Velocities: the dashpot uses the predicted v(t + dt) (``vrel``); the tangential increment
  uses the half-step velocities (``vrel_t``, ``wsum``), i.e. exactly the relative displacement
  of the contact points over the step's drift.  (The predicted velocities would add a spurious
  tangential damping, g_t != 0 in effect: a rocking disk with e = 1 would lose half its energy
  in 50 tau_c; tests/test_dem_engine.py checks energy conservation with friction.)
"""

import numpy as np
import taichi as ti


@ti.func
def pair_damping(meff, kn, cdamp):
    """g_n = c sqrt(m_eff k_n) of a pair (constant while it stays listed: the engine stores it)."""
    return cdamp * ti.sqrt(meff * kn)


@ti.func
def hooke_history(n, vrel, vrel_t, wsum, overlap, gn, kn, kt, mu, hist, dt,
                  friction: ti.template()):
    """Force on grain i from grain j and the updated tangential history.

    n: unit vector from i to j; vrel = v_i - v_j (predicted, for the dashpot); vrel_t and
    wsum = r_i omega_i + r_j omega_j (half-step, for the tangential increment);
    overlap = r_i + r_j - |x_j - x_i| > 0; gn the pair's dashpot (:func:`pair_damping`).
    Returns (f_i, F_t, hist_new): the force on i (j gets -f_i), the signed tangential force
    along t (torque on both grains is r F_t), and the new history.
    """
    vn = vrel.dot(n)                       # d(delta_n)/dt (> 0 approaching)
    fn = kn * overlap + gn * vn
    f = -fn * n
    ft = 0.0 * fn
    hnew = hist
    if ti.static(friction):
        t = ti.Vector([-n[1], n[0]])
        vt = vrel_t.dot(t) + wsum
        hnew = hist + vt * dt
        ft = -kt * hnew
        cap = mu * ti.abs(fn)
        # sliding: the force at the cap and the history rescaled to it (selects, not a
        # branch: whether a contact slides is close to random from one contact to the next)
        slide = ti.abs(ft) > cap
        fcap = ti.math.sign(ft) * cap
        hnew = ti.select(slide, -fcap / kt, hnew)
        ft = ti.select(slide, fcap, ft)
        f += ft * t
    return f, ft, hnew


def stored_contact_force(n, vn, overlap, meff, kn, cdamp, kt=None, hist=None):
    """NumPy form of :func:`hooke_history` for contacts whose history is already updated:
    the force on grain i from grain j of each contact, (n_contacts, 2).

    n: unit vectors from i to j (n, 2); vn = (v_i - v_j).n with the dashpot's (predicted)
    velocities; overlap > 0; meff the reduced masses.  With friction, ``hist`` is the stored
    history after the step (already capped by Coulomb), so F_t = -k_t hist along
    t = rot90(n) -- the force the last step applied, to round-off.  Used by
    :meth:`granflow.dem.engine.Engine.pair_forces` (Appendix A stresses)."""
    fn = kn * overlap + cdamp * np.sqrt(meff * kn) * vn
    f = -fn[:, None] * n
    if hist is not None:
        t = np.stack([-n[:, 1], n[:, 0]], axis=1)
        f += (-kt * np.asarray(hist, dtype=float))[:, None] * t
    return f
