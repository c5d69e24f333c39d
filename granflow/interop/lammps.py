"""A granflow state as a LAMMPS data file, and the input deck that continues it in LAMMPS.

The deck runs ``pair_style gran/hooke/history`` (the paper's engine, section 2.1) with
granflow's parameters; every granflow quantity is written as a named ``variable`` at the top,
with the correspondence (docs/interop.md has the table):

* 2D disks: ``dimension 2``, ``atom_style sphere``, ``fix enforce2d``, ``fix nve/sphere disc``
  (moment of inertia m r^2 / 2); types = granflow kind + 1 (1 free, 2.. the walls).
* masses rho_s pi r^2 per unit thickness.  ``read_data`` turns the density column into a
  mass with the *sphere* volume, m = 4/3 pi r^3 rho, in 2D as well (LAMMPS's
  AtomVecSphere::data_atom_post), so the column holds rho = 3 rho_s / (4 r).  Wall grains get
  ``WALL_MASS_FACTOR`` times that: a wall contact's m_eff is then the free grain's mass, as
  granflow's infinitely heavy walls give.
* normal force k_n delta + m_eff gamma_n d(delta)/dt.  granflow damps every pair with
  g_n = c sqrt(m_eff k_n) (c = ``damping_ratio(e)``, granflow/units.py), so that every
  pair has restitution e; LAMMPS has one gamma_n per unit m_eff, equal to granflow's for one
  m_eff only.  ``pair="hooke"`` takes the paper's mean pair m_eff = m/2 (m = rho_s pi d^2/4):
  gamma_n = c sqrt(k_n / (m/2)) = 2 g_n / m with the printed g_n of section 2.1.  Pairs with
  another m_eff are damped sqrt(m_eff / (m/2)) times as strongly as in granflow (a contact
  with a wall grain, m_eff = the free grain's mass ~ m: sqrt(2) times, restitution far
  below e).  ``pair="tsuji"`` uses ``pair_style granular`` with
  ``damping tsuji`` instead: alpha sqrt(m_eff k_n) per pair with alpha = c, which is
  granflow's law exactly.
* tangential spring k_t with history, g_t = 0 (``dampflag 0``), Coulomb cap mu_surf |F_n|
  (F_n with its dashpot, as granflow; the history is rescaled to the cap on sliding).
* walls: not integrated; ``fix move`` with the wall's prescribed velocity / rotation, and the
  servo of section 2.2 as a velocity variable: v = (F_n - P L) / g_p from the force of the
  grains at the previous step (explicit; granflow's servo is semi-implicit in the wall
  contacts' dashpots, which has the same fixed points and differs only when it would chatter).
  Wall-wall pairs are excluded from the neighbour lists, as granflow skips them.
* the contact histories are not in a data file: LAMMPS starts them at zero.
* output: per block of ``every`` steps, each wall's mean force (x, y), torque about its
  centre and servo normal force, the grain counts and the kinetic energy per free grain,
  in the file ``${walls}`` (:func:`read_wall_blocks`); optionally a dump for OVITO.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from granflow import units
from granflow.interop.state import DemParams, GrainState

#: wall grains are this many times heavier than a free grain of their size (not integrated)
WALL_MASS_FACTOR = 1.0e12

PAIR_STYLES = ("hooke", "tsuji")


# ------------------------------------------------------------------------ coefficients
def tsuji_alpha(e: float) -> float:
    """LAMMPS ``pair granular`` ``damping tsuji``: its polynomial alpha(e)."""
    return (1.2728 - 4.2783 * e + 11.087 * e**2 - 22.348 * e**3 + 27.467 * e**4
            - 18.022 * e**5 + 4.8218 * e**6)


def tsuji_e_for(alpha: float) -> float:
    """The e whose Tsuji alpha is ``alpha`` (bisection on [0, 1]; alpha decreases with e)."""
    lo, hi = 0.0, 1.0
    if not tsuji_alpha(hi) <= alpha <= tsuji_alpha(lo):
        raise ValueError(f"alpha {alpha} outside the Tsuji range "
                         f"[{tsuji_alpha(1.0):.4f}, {tsuji_alpha(0.0):.4f}]")
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if tsuji_alpha(mid) > alpha:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


def pair_coefficients(kn: float, kt: float, e: float, mu_surf: float,
                      m_eff: float = units.GRAIN_MASS / 2.0) -> dict:
    """``gran/hooke/history`` arguments Kn Kt gamma_n gamma_t xmu dampflag for granflow's
    contact law (section 2.1): gamma_n = damping_ratio(e) sqrt(k_n / m_eff), which gives the
    pair of reduced mass ``m_eff`` (default: the paper's mean pair, m/2) restitution e;
    gamma_t = 0 and dampflag 0 (g_t = 0).  ``tsuji_e``: the e of ``damping tsuji`` whose
    alpha is damping_ratio(e) (every pair restitution e)."""
    c = units.damping_ratio(e)
    return {"kn": float(kn), "kt": float(kt), "gamma_n": c * math.sqrt(kn / m_eff),
            "gamma_t": 0.0, "mu": float(mu_surf), "dampflag": 0, "alpha": c,
            "tsuji_e": tsuji_e_for(c)}


# ------------------------------------------------------------------------ data file
def _f(x: float) -> str:
    return f"{float(x):.17g}"


def write_data(fh, state: GrainState, *, wall_mass_factor: float = WALL_MASS_FACTOR,
               rho_s: float = 1.0) -> None:
    """Write ``state`` as an ``atom_style sphere`` data file to the text stream ``fh``.

    Atom ids 1..N in granflow's order, type = kind + 1, diameter 2 r, density
    3 rho_s / (4 r) (LAMMPS's sphere volume then gives m = rho_s pi r^2), times
    ``wall_mass_factor`` for wall grains; Velocities section with the spins (0 where the
    state has none)."""
    (xlo, xhi), (ylo, yhi) = state.box
    om = state.omega if state.omega is not None else np.zeros(state.n)
    dens = 3.0 * rho_s / (4.0 * state.radius) * np.where(state.kind == 0, 1.0, wall_mass_factor)
    spins = "spins" if state.omega is not None else "spins not recorded: 0"
    fh.write(f"{state.title}, t = {state.time:.10g} ({spins}; granflow.interop.lammps)\n\n"
             f"{state.n} atoms\n{max(2, state.n_kinds)} atom types\n\n"
             f"{_f(xlo)} {_f(xhi)} xlo xhi\n{_f(ylo)} {_f(yhi)} ylo yhi\n-0.5 0.5 zlo zhi\n\n"
             "Atoms # sphere\n\n")
    for i in range(state.n):
        fh.write(f"{i + 1} {state.kind[i] + 1} {_f(2.0 * state.radius[i])} {_f(dens[i])} "
                 f"{_f(state.x[i, 0])} {_f(state.x[i, 1])} 0\n")
    fh.write("\nVelocities\n\n")
    for i in range(state.n):
        fh.write(f"{i + 1} {_f(state.v[i, 0])} {_f(state.v[i, 1])} 0 0 0 {_f(om[i])}\n")


# ------------------------------------------------------------------------ input deck
def _lin(const: float, terms) -> str:
    """``const + sum(c * name)`` as a LAMMPS formula, without the zero terms."""
    parts = [_f(const)] if const else []
    for c, name in terms:
        if c == 1.0:
            parts.append(name)
        elif c:
            parts.append(f"({_f(c)})*{name}")
    return "+".join(parts) or "0.0"


def _wall_lines(w) -> tuple[list[str], dict]:
    """Deck lines moving wall ``w`` (group ``w.name``) and the names of its output values."""
    g = w.name
    cx, cy = (_f(c) for c in w.centre)
    lines = [f"# wall {g!r} (type {w.kind + 1}): {w.mode}"
             + (f", servo {w.servo} to P = {w.P:g} over L = {w.L:.10g}, g_p = {w.g_p:.10g}"
                if w.servo != "none" else "")]
    lines.append(f"variable        {g}_fx equal fcm({g},x)")
    lines.append(f"variable        {g}_fy equal fcm({g},y)")
    ring = w.mode == "rotate" or w.servo == "radial"
    if ring:
        lines.append(f"variable        {g}_r atom sqrt((x-{cx})^2+(y-{cy})^2)")
        lines.append(f"variable        {g}_tqa atom (x-{cx})*fy-(y-{cy})*fx")
        lines.append(f"compute         {g}_tq {g} reduce sum v_{g}_tqa")
    tq = f"c_{g}_tq" if ring else "v_zero"
    fn = "v_zero"
    if w.servo != "none":
        lines.append(f"variable        {g}_P equal {_f(w.P)}")
        lines.append(f"variable        {g}_L equal {_f(w.L)}")
        lines.append(f"variable        {g}_gp equal {_f(w.g_p)}")
    if w.servo == "translate":
        dx, dy = w.servo_dir
        lines.append(f"variable        {g}_fn equal "
                     + _lin(0.0, [(dx, f"v_{g}_fx"), (dy, f"v_{g}_fy")]))
        lines.append(f"variable        {g}_sv equal (v_{g}_fn-v_{g}_P*v_{g}_L)/v_{g}_gp")
        vx, vy = w.velocity
        lines.append(f"variable        {g}_vx equal " + _lin(vx, [(dx, f"v_{g}_sv")]))
        lines.append(f"variable        {g}_vy equal " + _lin(vy, [(dy, f"v_{g}_sv")]))
        lines.append(f"fix             {g}_move {g} move variable NULL NULL NULL "
                     f"v_{g}_vx v_{g}_vy NULL")
        fn = f"v_{g}_fn"
    elif w.servo == "radial":
        if w.mode != "fixed":
            raise ValueError(f"wall {g!r}: a radial servo ring that also {w.mode}s has no "
                             f"single fix move in LAMMPS")
        lines.append(f"variable        {g}_fra atom ((x-{cx})*fx+(y-{cy})*fy)/v_{g}_r")
        lines.append(f"compute         {g}_fr {g} reduce sum v_{g}_fra")
        lines.append(f"variable        {g}_fn equal c_{g}_fr")
        lines.append(f"variable        {g}_sv equal (v_{g}_fn-v_{g}_P*v_{g}_L)/v_{g}_gp")
        lines.append(f"variable        {g}_vx atom v_{g}_sv*(x-{cx})/v_{g}_r")
        lines.append(f"variable        {g}_vy atom v_{g}_sv*(y-{cy})/v_{g}_r")
        lines.append(f"fix             {g}_move {g} move variable NULL NULL NULL "
                     f"v_{g}_vx v_{g}_vy NULL")
        fn = f"v_{g}_fn"
    elif w.mode == "translate" and any(w.velocity):
        vx, vy = (_f(c) for c in w.velocity)
        lines.append(f"fix             {g}_move {g} move linear {vx} {vy} NULL")
    elif w.mode == "rotate" and w.omega:
        period = 2.0 * math.pi / abs(w.omega)
        lines.append(f"fix             {g}_move {g} move rotate {cx} {cy} 0.0 0.0 0.0 "
                     f"{1.0 if w.omega > 0 else -1.0:g} {_f(period)}")
    return lines, {"fx": f"v_{g}_fx", "fy": f"v_{g}_fy", "torque": tq, "normal": fn}


def _deck_head(params: DemParams, data_file: str, *, nsteps: int, every: int, walls_file: str,
               dump_file: str, dump_every: int) -> list[str]:
    """The deck's header: its variables (section 2.1's contact law among them), the box and
    the data file."""
    co = pair_coefficients(params.kn, params.kt, params.e, params.mu_surf)
    mu = co["mu"] if params.friction else 0.0
    bnd = " ".join("p" if p else "m" for p in params.periodic) + " p"
    return [f"# granflow -> LAMMPS: {params.label or 'a granflow state'}",
            "# written by granflow.interop.lammps; mapping of every parameter: docs/interop.md",
            f"#   lmp -in THIS_FILE   (or mpirun -np 2 lmp -in THIS_FILE), in the folder of "
            f"{data_file}",
            "# run lengths and files can be changed with -var NAME VALUE", "",
            f"variable        data index {data_file}",
            f"variable        nsteps index {int(nsteps)}      # steps to run",
            f"variable        every index {int(every)}       # steps per averaging block",
            f"variable        walls index {walls_file}   # per-block wall forces (output)",
            f"variable        dump_every index {int(dump_every)}   # > 0: dump for OVITO",
            f"variable        dump index {dump_file}", "",
            "# section 2.1 (units d = rho_s = P_wall = 1)",
            f"variable        kn equal {_f(co['kn'])}",
            f"variable        kt equal {_f(co['kt'])}",
            f"variable        e equal {_f(params.e)}",
            f"variable        mu equal {_f(mu)}",
            f"variable        gamman equal {_f(co['gamma_n'])}   "
            "# damping_ratio(e) sqrt(k_n / (m/2)) = 2 g_n / m",
            f"variable        tsuji_e equal {_f(co['tsuji_e'])}   "
            "# damping tsuji's alpha(tsuji_e) = damping_ratio(e)",
            f"variable        dt equal {_f(params.dt)}",
            f"variable        skin equal {_f(params.skin)}", "",
            "dimension       2", "units           lj", "atom_style      sphere",
            f"boundary        {bnd}", "newton          off", "comm_modify     vel yes", "",
            "read_data       ${data}", "",
            "group           flow type 1"]


def _output_lines(cols: list[str]) -> list[str]:
    """The deck's per-block output (the wall columns ``cols``, grain counts, kinetic energy)
    and its run."""
    return ["", "# per block: wall forces, grain counts, kinetic energy per free grain "
            "(translational + rotational, disk inertia)",
            "compute         prad flow property/atom radius omegaz",
            "variable        eka atom 0.5*mass*(vx*vx+vy*vy)+0.25*mass*c_prad[1]^2*c_prad[2]^2",
            "compute         eksum flow reduce sum v_eka",
            "variable        nflow equal count(flow)",
            "variable        natoms equal count(all)",
            "variable        ekin equal c_eksum/count(flow)",
            "fix             wallavg all ave/time 1 ${every} ${every} "
            + " ".join(cols + ["v_nflow", "v_natoms", "v_ekin"])
            + ' file ${walls} format " %.12g"',
            'if "${dump_every} > 0" then "dump gfdump all custom ${dump_every} ${dump} '
            'id type radius x y z vx vy vz omegaz"',
            "",
            "thermo_style    custom step atoms v_ekin",
            "thermo_modify   lost error norm no",
            "thermo          ${every}",
            "run             ${nsteps}"]


def deck_text(params: DemParams, data_file: str, *, pair: str = "hooke", nsteps: int = 10000,
              every: int = 1000, walls_file: str = "walls.txt", dump_file: str = "dump.lammpstrj",
              dump_every: int = 0) -> str:
    """The LAMMPS input deck continuing a state of ``params``'s scene (module docstring)."""
    if pair not in PAIR_STYLES:
        raise ValueError(f"pair must be one of {', '.join(PAIR_STYLES)}, got {pair!r}")
    names = [w.name for w in params.walls]
    if len(set(names)) != len(names) or not all(n.isidentifier() for n in names):
        raise ValueError(f"wall names must be distinct identifiers, got {names}")
    L = _deck_head(params, data_file, nsteps=nsteps, every=every, walls_file=walls_file,
                   dump_file=dump_file, dump_every=dump_every)
    ntypes = 1 + len(params.walls)
    L += [f"group           {w.name} type {w.kind + 1}" for w in params.walls]
    excl = " ".join(f"exclude type {a} {b}" for a in range(2, ntypes + 1)
                    for b in range(a, ntypes + 1))
    L += ["", "neighbor        ${skin} bin",
          f"neigh_modify    delay 0 every 1 check yes {excl}".rstrip(), ""]
    if pair == "hooke":
        L += ["# Hookean spring-dashpot, tangential history, gamma_t = 0 (dampflag 0)",
              "pair_style      gran/hooke/history ${kn} ${kt} ${gamman} 0.0 ${mu} 0",
              "pair_coeff      * *"]
    else:
        L += ["# Hookean spring-dashpot with per-pair damping alpha sqrt(m_eff k_n) (Tsuji)",
              "pair_style      granular",
              "pair_coeff      * * hooke ${kn} ${tsuji_e} tangential linear_history ${kt} "
              "0.0 ${mu} damping tsuji"]
    L += ["", "timestep        ${dt}", "fix             integ flow nve/sphere disc",
          "fix             plane all enforce2d"]
    gx, gy = params.gravity
    G = math.hypot(gx, gy)
    if G > 0:
        L += [f"fix             grav flow gravity {_f(G)} vector {_f(gx / G)} {_f(gy / G)} 0.0"]
    L += ["", "variable        zero equal 0.0"]
    cols = []
    for w in params.walls:
        lines, out = _wall_lines(w)
        L += [""] + lines
        cols += [out["fx"], out["fy"], out["torque"], out["normal"]]
    L += _output_lines(cols)
    return "\n".join(L) + "\n"


def wall_columns(params: DemParams) -> list[str]:
    """Names of the value columns of the deck's ``${walls}`` file, in order."""
    cols = [f"{w.name}_{q}" for w in params.walls for q in ("fx", "fy", "torque", "normal")]
    return cols + ["nflow", "natoms", "ekin"]


def read_wall_blocks(path, params: DemParams) -> dict:
    """The deck's per-block output: {"step": (B,), column: (B,)}; see :func:`wall_columns`."""
    rows = [ln.split() for ln in Path(path).read_text().splitlines()
            if ln.strip() and not ln.startswith("#")]
    cols = wall_columns(params)
    a = np.array([[float(v) for v in r] for r in rows]).reshape(-1, 1 + len(cols))
    out = {"step": a[:, 0]}
    out.update({c: a[:, 1 + i] for i, c in enumerate(cols)})
    return out


def block_sums(blocks: dict, params: DemParams, every: int) -> list[dict]:
    """Per block, the :meth:`granflow.dem.Engine.wall_sums` dict it corresponds to (sums over
    the block's steps, the walls' names), for a scene's ``wall_observables``."""
    out = []
    for b in range(len(blocks["step"])):
        force = np.array([[blocks[f"{w.name}_fx"][b], blocks[f"{w.name}_fy"][b]]
                          for w in params.walls]) * every
        torque = np.array([blocks[f"{w.name}_torque"][b] for w in params.walls]) * every
        normal = np.array([blocks[f"{w.name}_normal"][b] for w in params.walls]) * every
        out.append({"force": force, "torque": torque, "normal": normal, "steps": every,
                    "names": tuple(w.name for w in params.walls)})
    return out
