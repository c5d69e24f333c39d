"""LAMMPS, the community reference DEM code, checks granflow's physics (the trust issue, item 5).

* Binary collisions of every pair kind granflow's contact law has (granflow/dem/contacts.py:
  free grain on free grain, equal and unequal sizes; free grain on a wall grain, which counts
  as infinitely heavy): restitution and contact duration of head-on impacts against LAMMPS
  ``pair_style granular`` + ``damping tsuji`` (the pair style whose damping alpha
  sqrt(m_eff k_n) per pair is granflow's law exactly, docs/interop.md; ``gran/hooke/history``
  damps a wall contact sqrt(2) times more and is not a reference for it) and against the
  closed form of a linear spring-dashpot; oblique impacts (friction) against LAMMPS.
* One exported planar-shear point (tools/lammps_export_crosscheck.py): the same state and
  protocol in both codes give the same wall pressure and mu_wall within block error bars.

They take the ``lmp`` fixture: without LAMMPS they skip, under GRANFLOW_REQUIRE_LAMMPS=1 (CI)
they fail.  The helpers live in the tools/ scripts (not a package: imported by path, as
tests/test_size_series_data.py does).
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tools"))
sys.path.insert(0, str(ROOT / "tools" / "lammps"))
import lammps_crosscheck as xc  # noqa: E402
import lammps_export_crosscheck as xxc  # noqa: E402

from granflow.dem import Material  # noqa: E402
from granflow.units import damping_ratio  # noqa: E402

#: the paper's time step (section 2.1, the spec default) and one 5 times finer, where the
#: tolerances below (proportional to dt) are tight enough to see a 1 % error in the damping
DT_OVER_TAUC = (0.01, 0.002)
#: pair kinds: (target, radius of the moving free grain); the target has d = 1
PAIRS = (("free", 0.5), ("free", 0.4), ("wall", 0.5), ("wall", 0.6))


def closed_form(mat: Material, target: str, r1: float) -> dict:
    """The linear spring-dashpot of a pair, solved exactly (the test's own reference).

    Masses rho_s pi r^2 (rho_s = 1), a wall grain infinitely heavy: m_eff.  granflow damps
    the pair with g_n = c sqrt(m_eff k_n), c = damping_ratio(e), i.e. the damping ratio
    zeta = g_n / (2 sqrt(m_eff k_n)) = c / 2 for every pair.  With F_n = k_n delta + g_n
    d(delta)/dt never clipped (granflow and LAMMPS alike), delta(t) = v0/omega_d
    exp(-zeta omega_n t) sin(omega_d t) exactly, so the contact lasts t_c = pi / omega_d and
    the grains leave with e = exp(-pi zeta / sqrt(1 - zeta^2)) of the approach speed."""
    m1 = math.pi * r1 * r1
    m2 = math.inf if target == "wall" else math.pi * 0.25
    meff = m1 if m2 == math.inf else m1 * m2 / (m1 + m2)
    zeta = damping_ratio(mat.e) / 2.0
    wn = math.sqrt(mat.kn / meff)
    wd = wn * math.sqrt(1.0 - zeta * zeta)
    t = np.linspace(0.0, math.pi / wd, 4001)
    # d2(delta)/dt2 per unit approach speed: its largest magnitude, the largest contact
    # force per unit m_eff (at the first touch, where the dashpot alone acts: 2 zeta omega_n)
    acc = np.exp(-zeta * wn * t) * (-2 * zeta * wn * np.cos(wd * t)
                                   + (zeta**2 * wn**2 - wd**2) / wd * np.sin(wd * t))
    return {"m1": m1, "meff": meff, "zeta": zeta, "wn": wn, "t_c": math.pi / wd,
            "e": math.exp(-math.pi * zeta / math.sqrt(1.0 - zeta * zeta)),
            "a_max": float(np.abs(acc).max())}


def run_both(lmp, tmp_path, mat, target, r1, dtf, angle=0.0, mat_lammps=None):
    """(granflow, LAMMPS) results of one collision: ([[vx, vy, om] x 2 grains], contact
    steps), and dt.  ``mat_lammps``: LAMMPS's material, if not granflow's (the failing
    demonstration of the docstrings)."""
    from write_data import write_state

    dt = dtf * mat.tau_c()
    th = math.radians(angle)
    v0 = (math.cos(th), -math.sin(th))
    x, rad, kind, v = xc.collision_setup(target, r1, v0)
    nsteps = int(round(0.08 / dt))          # approach (0.01) + contact (< 0.04) + margin
    gf = xc.granflow_collision(mat, dt, nsteps, x, rad, kind, v)
    work = tmp_path / f"{target}-{r1}-{dtf}-{angle}"
    work.mkdir()
    write_state(work / "c.data", x, rad, kind, v, np.zeros(2), xc.COLLISION_BOUNDS, "collision")
    lm = xc.lammps_collision(work, work / "c.data", dt, nsteps, mat_lammps or mat, "tsuji",
                             lmp=lmp)
    return gf, lm, dt


@pytest.mark.parametrize("target,r1", PAIRS)
def test_head_on_restitution_and_duration_match_lammps_and_closed_form(lmp, tmp_path,
                                                                        target, r1):
    """Head-on impact (|v0| = 1, e = 0.1, mu_surf = 0.4) of a free grain of radius r1 on a
    free grain or a wall grain of d = 1, at dt = 0.01 and 0.002 tau_c: the restitution e_n of
    the relative velocity and the contact duration (steps with the centres closer than
    r1 + r2, times dt) in granflow, in LAMMPS and in the closed form.

    Tolerances, from the step: eps = zeta omega_n dt (the dashpot's relative velocity change
    per step).  Both codes are velocity Verlet with one force evaluation per step:
    * the contact's end falls between two steps, and the force there (the dashpot pulling
      the separating grains, 2 zeta omega_n e v0 per unit m_eff) acts up to one step too long
      or too short: e_n off by up to 2 eps e; the start's like error (2 zeta omega_n v0 for
      up to a step) is passed on to the rebound times e: 2 eps e (1 + e) in all;
    * LAMMPS's dashpot uses the half-step velocity, dt/2 late: k_n and g_n act as if times
      (1 + eps), zeta times sqrt(1 + eps), ln e lower by c_lag eps, c_lag = pi zeta /
      (2 (1 - zeta^2)^1.5) (1.77 at e = 0.1); granflow's dashpot takes the predicted
      v(t + dt), second order: no such term.
    So |e_gf - e| <= 2 (1 + e) eps e, |e_lmp - e exp(-c_lag eps)| <= 2 (1 + e) eps e and
    |e_gf - e_lmp exp(c_lag eps)| <= 4 (1 + e) eps e.  Contact steps: a count is within one step
    of the code's own contact time, which LAMMPS's lag shortens by (1 - 2 zeta^2) /
    (1 - zeta^2) eps / 2 of t_c (0.53 dt at e = 0.1), and both codes touch at the same step
    (the free flight is exact): within 2 dt of t_c, and within 2 steps of each other.
    A one-degree-of-freedom model of both schemes (the overlap under k_n delta + g_n v,
    swept over 41 steps omega_n dt = 0.002-0.03 and 101 phases of the first touch) stays
    inside these bounds: e_gf - e within [-2.01, 1.92] eps e, e_lmp - e within [-3.72, 0.22]
    eps e (mean -1.77 = -c_lag), steps - t_c/dt within [-0.94, 1.03] and [-1.53, 0.45].
    Measured here (LAMMPS 29 Sep 2021): e_gf within 0.51, e_lmp within 0.55 of their
    tolerances, counts within 1 step of each other.  A 0.5 % error in LAMMPS's damping moves
    e_lmp by 1.8 % (d ln e / d ln zeta = -pi zeta / (1 - zeta^2)^1.5 = -3.5), 2.3 times its
    tolerance at dt = 0.002 tau_c (shown failing: LAMMPS given e = 0.102, zeta 0.5 % low)."""
    mat = Material(e=0.1, mu_surf=0.4)
    cf = closed_form(mat, target, r1)
    # the formula granflow uses is the paper's: every pair rebounds with the material's e
    assert cf["e"] == pytest.approx(mat.e, rel=1e-12)
    zeta, e = cf["zeta"], cf["e"]
    c_lag = math.pi * zeta / (2.0 * (1.0 - zeta**2) ** 1.5)
    phase = 2.0 * (1.0 + e)
    for dtf in DT_OVER_TAUC:
        (g, ng), (lm, nl), dt = run_both(lmp, tmp_path, mat, target, r1, dtf)
        eps = zeta * cf["wn"] * dt
        e_gf = -(g[0, 0] - g[1, 0])
        e_lmp = -(lm[0, 0] - lm[1, 0])
        where = (f"{target} r1={r1} dt={dtf} tau_c: e_gf {e_gf:.6f} e_lmp {e_lmp:.6f} "
                 f"closed {e:.6f}, eps e {eps * e:.6f}; contact steps gf {ng} lmp {nl} "
                 f"closed {cf['t_c'] / dt:.2f}")
        lag = math.exp(-c_lag * eps)            # LAMMPS's first-order shift of e
        print(where, f"{abs(e_gf - e) / (phase * eps * e):.2f} "
              f"{abs(e_lmp - e * lag) / (phase * eps * e):.2f}")
        assert abs(e_gf - e) <= phase * eps * e, where
        assert abs(e_lmp - e * lag) <= phase * eps * e, where
        assert abs(e_gf - e_lmp / lag) <= 2 * phase * eps * e, where
        assert abs(ng * dt - cf["t_c"]) <= 2 * dt, where
        assert abs(nl * dt - cf["t_c"]) <= 2 * dt, where
        assert abs(ng - nl) <= 2, where
        # head-on, no torque: the spins stay zero and nothing moves sideways
        assert np.abs(g[:, 1:]).max() < 1e-12 and np.abs(lm[:, 1:]).max() < 1e-12, where


@pytest.mark.parametrize("target", ["free", "wall"])
def test_oblique_impact_matches_lammps(lmp, tmp_path, target):
    """Oblique impacts (30 and 60 degrees off the line of centres, |v0| = 1, e = 0.1,
    mu_surf = 0.4, k_t = k_n / 2; the tangential spring sticks, then slides) of a free d = 1
    grain on a free or a wall d = 1 grain at dt = 0.002 tau_c: grain 1's final normal and
    tangential velocity and r omega agree with LAMMPS's (no closed form with stick-slip).

    Tolerance: each code's error is first order, at most the velocity change that one step
    of the largest contact force gives (the contact's start and end fall between steps):
    F_max = m_eff a_max v_n0 (a_max = 2 zeta omega_n, the dashpot's at the first touch;
    closed form), the friction force at most mu_surf F_n, r F_t / I = 2 F_t / m for a disk:
    |dv_n| <= F_max dt / m_1, |dv_t| <= mu F_max dt / m_1, |d(r omega)| <= 2 mu F_max dt / m_1,
    twice that between the two codes.  Measured: at most 0.4 of it (r omega, 30 degrees
    on a wall grain).  A 10 % error in LAMMPS's mu_surf fails it (shown: docs/interop.md)."""
    mat = Material(e=0.1, mu_surf=0.4)
    cf = closed_form(mat, target, 0.5)
    for angle in (30.0, 60.0):
        (g, _), (lm, _), dt = run_both(lmp, tmp_path, mat, target, 0.5, 0.002, angle)
        vn0 = math.cos(math.radians(angle))
        step = cf["meff"] * cf["a_max"] * vn0 * dt / cf["m1"]   # one step of F_max, on grain 1
        d = np.abs(g[0] - lm[0]) * np.array([1.0, 1.0, 0.5])   # (vx, vy, r omega)
        tol = 2 * step * np.array([1.0, mat.mu_surf, 2 * mat.mu_surf])
        where = (f"{target} {angle} deg: granflow {g[0]} LAMMPS {lm[0]} |diff| (v_n, v_t, "
                 f"r om) {d} tolerance {tol}")
        print(where, d / tol)
        # the grain has moved: the check compares an impact, not two grains at rest
        assert abs(g[0, 2]) > 10 * tol[2], where
        assert abs(g[0, 1] + math.sin(math.radians(angle))) > 10 * tol[1], where
        assert np.all(d <= tol), where


def test_exported_planar_point_matches_lammps(lmp, tmp_path):
    """One planar-shear point in both codes from the same exported state
    (tools/lammps_export_crosscheck.py, its default protocol: H = L = 20 d, 423 free + 102
    wall grains, v_tilde = 0.1, dt = 0.05 tau_c; granflow's steady phase of 400 d of wall
    travel, then the state exported and the averaging window, 400 d = 205400 steps in 100
    blocks, run in granflow and in LAMMPS, ``pair granular`` + ``damping tsuji``, one rank).

    mu_wall = <tau_wall> / <P_meas> agrees within 3 combined block error bars (the runner's
    block_error; the flow is chaotic, so the two trajectories part and are independent
    samples of one steady state: a 3-sigma test fails by chance 0.3 % of the time), each bar
    <= 0.01, so that a shift of ~0.035 (10 %) fails it.  Measured: granflow 0.3861 +- 0.0081,
    LAMMPS 0.3868 +- 0.0080 (+0.06 sigma).
    The top wall's pressure P_meas also agrees within 3 combined bars, but its bar is 0.045
    here (block means of the servo-held wall's traction scatter by ~0.45), so that part only
    sees a > 0.2 shift; a bar of 0.01 would need a window at least 4.5 times longer (the
    servo's <F_n> = P L + g_p dH / T: the error falls like 1/T at best), minutes more of both
    codes.  Measured: granflow 1.007 +- 0.045, LAMMPS 1.089 +- 0.044 (+1.3 sigma: LAMMPS
    starts the contact histories at zero, and the gap's settling after that enters <P_meas>
    through g_p dH / T).  No grain is lost in LAMMPS (the deck's own count at the end).
    Shown failing: LAMMPS's mu_wall + 0.04 (a 10 % error) -> 3.5 sigma."""
    a = xxc.parser().parse_args(["--pair", "tsuji", "--ranks", "1", "--lmp", lmp])
    head, rows, _ = xxc.crosscheck(a, tmp_path, log=print)
    g, lm = rows
    where = f"{head}\ngranflow {g}\nLAMMPS {lm}"
    print(where)
    assert lm[4] == g[4] and lm[5] == g[5], where         # free grains, atoms: none lost
    for k, name, bar in ((1, "mu_wall", 0.01), (6, "P_meas", 0.06)):
        sig = math.hypot(g[k + 1], lm[k + 1])
        # the bound on the bar: the comparison has the power the docstring says
        assert g[k + 1] <= bar and lm[k + 1] <= bar, f"{name} error bar > {bar}: {where}"
        assert abs(lm[k] - g[k]) <= 3 * sig, f"{name}: {(lm[k] - g[k]) / sig:.2f} sigma: {where}"
