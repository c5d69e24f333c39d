"""The declarative schema of a granflow experiment spec.

Every key of every section is one :class:`Field` row below; the loader
(:mod:`granflow.spec.loader`) takes type checks, ranges, defaults and did-you-mean
candidates from these rows, and :mod:`granflow.spec.docs` renders them to ``docs/spec.md``.
Keys that depend on more than one value are checked by the rules of :mod:`granflow.spec.rules`.

Units are the paper's (Liu & Henann, Soft Matter 2018): lengths in the mean grain diameter
d, densities in the grain-material area density rho_s, stresses in the wall pressure
P_wall, hence times in sqrt(m / P_wall) with m = rho_s pi d^2 / 4 (section 2.1), energies in
P_wall d^2 (section 4.3) and the DEM time step in the paper's binary collision time tau_c
(section 2.1).

The parameter values used as defaults are the paper's: contact model and ``mu_surf`` from
section 2.1, wall servo from section 2.2, run lengths from sections 2.2 and 4.1-4.3, NGF
parameters mu_s = 0.272, b = 1.168 (fit of eq. 1, section 2.2) and A = 0.90 (section 4).
"""

from __future__ import annotations

from dataclasses import replace

from granflow.spec.fields import (
    CONFIGS,
    FILE_STEM,
    REQUIRED,
    SIZE_MEANING,
    SWEEP_MODE,
    ByConfig,
    Field,
    Section,
    TableTraits,
    configs_taking,
)


SECTIONS: tuple[Section, ...] = (
    Section(
        "experiment",
        "What is run: the configuration and its bookkeeping.",
        (
            Field("name", "str", FILE_STEM, doc="Run name; outputs go to runs/<name> unless output.dir is set. "
                  "Default: the spec file's stem.", pattern=r"^[A-Za-z0-9][A-Za-z0-9_.-]*$"),
            Field("config", "str", REQUIRED, doc="Flow configuration: planar shear (section 2.2), planar shear "
                  "with gravity (4.1), annular shear (4.2), vertical chute (4.3) or inclined plane "
                  "(section 3, eq. 8; docs/inclined.md).", choices=CONFIGS),
            Field("description", "str", "", doc="Free text (expected grain counts, provenance)."),
            Field("seed", "int", 0, doc="Seed of the random packing and polydispersity.", min=0, max=2**63 - 1),
        ),
    ),
    Section(
        "material",
        "Grains and contact law, section 2.1: linear spring-dashpot normal force "
        "F_n = k_n delta_n + g_n d(delta_n)/dt with g_n from e, tangential spring k_t (g_t = 0) "
        "capped by Coulomb friction mu_surf |F_n|.",
        (
            Field("kn_over_P", "float", 1e4, "P_wall", "Normal contact stiffness k_n / P_wall (both force per length in 2D); the paper "
                  "requires k_n / P > 1e4 for quasi-rigid grains and uses 1e4 (section 2.1, footnote ††).",
                  min=1e2, max=1e8),
            Field("kt_over_kn", "float", 0.5, doc="Tangential to normal stiffness k_t / k_n (section 2.1: 1/2).",
                  min=0.0, max=10.0, min_inclusive=False),
            Field("e", "float", 0.1, doc="Binary coefficient of restitution; sets g_n (section 2.1: 0.1).",
                  min=0.0, max=1.0, min_inclusive=False),
            Field("mu_surf", "float", 0.4, doc="Inter-particle sliding friction coefficient (section 2.1: 0.4).",
                  min=0.0, max=10.0),
            Field("polydispersity", "float", 0.2, doc="Half-width of the uniform diameter distribution, "
                  "d_i in d (1 +- polydispersity) (section 2.1: +-20%).", min=0.0, max=0.5, max_inclusive=False),
            Field("precision", "str", "float64", doc="Floating-point precision of the DEM engine.",
                  choices=("float64", "float32")),
        ),
    ),
    Section(
        "geometry",
        "DEM cell (sections 2.2, 4.1, 4.2, 4.3). One DEM cell (and one NGF domain) per entry of sizes.",
        (
            Field("sizes", "float_list", REQUIRED, "d", "System sizes, one run series each: "
                  + "; ".join(f"{c}: {m}" for c, m in SIZE_MEANING.items()) + ".",
                  min=0.0, max=1e5, min_inclusive=False, increasing=True),
            Field("length_over_d", "float", 60.0, "d", "Periodic length L/d along the flow (planar cells: x, "
                  "chute: z, inclined plane: along the slope); the paper uses 60 (sections 2.2, 4.1, 4.3).",
                  min=4.0, max=1e5, applies_to=configs_taking("geometry.length_over_d")),
            Field("height_over_d", "float", 60.0, "d", "Initial wall gap H/d of planar shear with gravity "
                  "(section 4.1: 60). For planar_shear the gap is geometry.sizes.", min=4.0, max=1e5,
                  applies_to=configs_taking("geometry.height_over_d")),
            Field("outer_radius_over_R", "float_or_list", 2.0, "R", "Outer radius R_o / R of the annulus "
                  "(servo-controlled, section 4.2): one number for all sizes or one per size; "
                  "the paper uses 4 for R/d = 11 and 2 otherwise.", min=1.0, max=100.0, min_inclusive=False,
                  applies_to=configs_taking("geometry.outer_radius_over_R")),
            Field("wall_grain_diameter", "float", 1.0, "d", "Diameter of the glued wall grains; 1 for the planar "
                  "and chute walls (section 2.2), 2 for the annulus (section 4.2, footnote ¶).",
                  min=0.1, max=10.0),
            Field("wall", "str", ByConfig(TableTraits(key="geometry.wall")),
                  doc="Construction of the walls that drive or hold the flow (docs/walls.md). Planar "
                  "cells and chute (section 2.2: \"a thin layer of touching glued grains\"): layer = a row of "
                  "touching grains plus the packing's own grains within geometry.wall_layer_over_d of "
                  "it, frozen into the wall (a rough, disordered surface; the default), row = the row "
                  "alone. Annulus (the inner, driving wall): ring = the paper's ring of touching "
                  "grains of geometry.wall_grain_diameter (section 4.2, footnote; the default), layer = "
                  "that ring set back by geometry.wall_layer_over_d with the grains between it and R "
                  "frozen into it.", choices=("layer", "row", "ring"),
                  applies_to=configs_taking("geometry.wall")),
            Field("wall_layer_over_d", "float", 1.5, "d", "Thickness of the frozen layer of geometry.wall = "
                  "\"layer\" (grains counted at the packing's density; the flowing grains keep their "
                  "number).", min=0.25, max=5.0,
                  applies_to=configs_taking("geometry.wall_layer_over_d")),
        ),
    ),
    Section(
        "loading",
        "Wall pressure and its servo control (section 2.2): dH/dt = (F_grains_on_wall / L - P_wall) L / g_p.",
        (
            Field("P_wall", "float", 1.0, "P_wall", "Target wall pressure; the stress unit, so normally 1 "
                  "(sections 2.2, 4).", min=0.0, max=1e6, min_inclusive=False),
            Field("g_p_over_sqrt_mkn", "float", 100.0, "sqrt(m k_n)", "Wall servo damping g_p / sqrt(m k_n) "
                  "(section 2.2: 100; section 4.3 discusses < 1 and > 1e4).", min=1e-3, max=1e8),
        ),
    ),
    Section(
        "sweep",
        "What is varied at each size: the wall speed (boundary-driven flows, sections 2.2, 4.1, 4.2), "
        "the gravity that sets mu_wall (vertical chute, section 4.3) or the tilt of gravity "
        "(inclined plane, section 3).",
        (
            Field("mode", "str", ByConfig(SWEEP_MODE), doc="wall_speed for planar_shear, planar_gravity and "
                  "annular; gravity for chute and inclined (must match experiment.config).", choices=("wall_speed", "gravity")),
            Field("v_tilde", "float_list", REQUIRED, "-", "Dimensionless wall speeds "
                  "v_tilde = (v_wall / ell) sqrt(m / P_wall) (section 4.1) with ell -> R for annular "
                  "(section 4.2) and ell -> H for planar_shear, where v_tilde is then the nominal inertial "
                  "number I of a slip-free linear profile.", min=0.0, max=1.0, min_inclusive=False,
                  increasing=True, applies_to=configs_taking("sweep.v_tilde")),
            Field("mu_wall", "float_list", REQUIRED, "-", "Target wall stress ratios "
                  "mu_wall = phi rho_s G W / (2 P_wall) of the chute; G is set from these and the measured "
                  "phi (section 4.3).", min=0.0, max=2.0, min_inclusive=False, increasing=True,
                  applies_to=configs_taking("sweep.mu_wall")),
            Field("tan_theta", "float_list", REQUIRED, "-", "Inclined plane: the tilts tan(theta) (the "
                  "stress ratio of the whole layer, section 3); gravity is G cos(theta) (tan(theta), -1) with "
                  "phi rho_s G cos(theta) H = P_wall at the base (docs/inclined.md). Below 1 (45 degrees): "
                  "dense steady flows exist only up to tan(theta) ~ 0.5.", min=0.0, max=1.0,
                  min_inclusive=False, max_inclusive=False, increasing=True, applies_to=configs_taking("sweep.tan_theta")),
            Field("refine_bounds", "bool", True, doc="Bisect between flowing and arrested targets (mu_wall, "
                  "tan_theta) to refine the upper and lower flow-threshold bounds (section 4.3).",
                  applies_to=configs_taking("sweep.refine_bounds")),
            Field("bound_packings", "int", 1, doc="Packings per deciding target: after the bisection, "
                  "the targets that decide each bound (the largest arrested target and the next one "
                  "up; the two around the flow crossing) run again from this many - 1 further "
                  "prepared packings (experiment.seed + 1, + 2, ...), and each bound is the mean over "
                  "the packings with the spread between them in its error bar (near a bound arrest is "
                  "a waiting-time process: one run is one draw; granflow.analysis.thresholds.chute_bounds).",
                  min=1, max=16, applies_to=configs_taking("sweep.bound_packings")),
            Field("adaptive", "bool", False, doc="Find the plateau instead of running every listed speed: "
                  "per size, walk down sweep.v_tilde from the fastest value, each point warm-started from "
                  "the previous one's end state (run.warm_steady_fraction of its steady phase), and stop "
                  "once the slowest points are on a plateau resolved to sweep.target_error "
                  "(granflow.analysis.stopping.plateau_found); if the slowest listed speed is reached first, "
                  "the threshold is flagged as not reached. Use with run.adaptive.", applies_to=configs_taking("sweep.adaptive")),
            Field("target_error", "float", 0.01, doc="With sweep.adaptive: the threshold's target error "
                  "(the plateau's error bar, and how far the slowest points may still differ).",
                  min=0.0, max=1.0, min_inclusive=False, applies_to=configs_taking("sweep.target_error")),
        ),
    ),
    Section(
        "run",
        "Time integration and run lengths (sections 2.1, 2.2, 4.1, 4.2, 4.3).",
        (
            Field("dt_over_tau_c", "float", 0.01, "tau_c", "Time step over the paper's binary collision time "
                  "tau_c = sqrt(m (pi^2 + ln^2 e) / (4 k_n)); section 2.1 uses 0.01 and at most 0.1 "
                  "(footnote ‡); above ~0.11 the explicit scheme is unstable for dense packings "
                  "(granflow.dem.limits, docs/accuracy.md).", min=0.0, max=0.11,
                  min_inclusive=False),
            Field("steady_displacement_over_d", "float",
                  ByConfig(TableTraits(key="run.steady_displacement_over_d")), "d",
                  "Wall displacement before averaging starts: 400 H (section 2.2), 5500 d (4.1), 48 d (4.2).",
                  min=0.0, max=1e9, applies_to=configs_taking("run.steady_displacement_over_d")),
            Field("average_displacement_over_d", "float",
                  ByConfig(TableTraits(key="run.average_displacement_over_d")), "d",
                  "Wall displacement over which snapshots are averaged: 250 H (section 2.2), 5500 d (4.1), "
                  "48 d (4.2).", min=0.0, max=1e9, min_inclusive=False, applies_to=configs_taking("run.average_displacement_over_d")),
            Field("steady_time", "float", 19470.0, "sqrt(m/P_wall)", "Chute, inclined plane: time to reach "
                  "steady state after G (the tilt) is lowered to its target (section 4.3: 19470).", min=0.0, max=1e9, applies_to=configs_taking("run.steady_time")),
            Field("average_time", "float", 19470.0, "sqrt(m/P_wall)", "Chute, inclined plane: time over which "
                  "E_kin(t) is sampled (section 4.3: 19470).", min=0.0, max=1e9, min_inclusive=False, applies_to=configs_taking("run.average_time")),
            Field("snapshots", "int", ByConfig(TableTraits(key="run.snapshots")), doc="Snapshots, evenly spaced over the averaging window: "
                  "1000 (sections 2.2, 4.2), 2000 (4.1), 5000 (4.3 and the inclined plane).", min=1, max=10**7),
            Field("ekin_flow", "float", 1e-2, "P_wall d^2", "Chute, inclined plane upper bound: flow is continuous while the mean "
                  "kinetic energy per grain exceeds this (section 4.3: 1e-2).", min=0.0, max=1e3,
                  min_inclusive=False, applies_to=configs_taking("run.ekin_flow")),
            Field("ekin_arrest", "float", 1e-7, "P_wall d^2", "Chute, inclined plane lower bound: flow has ceased when the "
                  "median-filtered mean kinetic energy per grain falls below this (section 4.3: 1e-7; tied to "
                  "k_n / P = 1e4, footnote ††).", min=0.0, max=1e3, min_inclusive=False, applies_to=configs_taking("run.ekin_arrest")),
            Field("median_filter_width", "int", 51, "snapshots", "Width of the median filter applied to E_kin(t) "
                  "before averaging (section 4.3; the paper does not give the width, 51 is granflow's choice).",
                  min=1, max=10**6, odd=True, applies_to=configs_taking("run.median_filter_width")),
            Field("warm_start", "bool", False, doc="Warm-start continuation: at each size the sweep points run "
                  "in one chain from the most to the least fluid value (fastest wall speed, largest chute "
                  "mu_wall), each starting from its neighbour's final state instead of the prepared "
                  "packing (as section 4.3 lowers the chute's G from a flowing state); the chain runs "
                  "serially, sizes in parallel (docs/stress.md). For the chute and the inclined plane "
                  "the chain stops at its first arrested target (a static packing stays static under "
                  "less gravity) and each bisection target of sweep.refine_bounds continues from the "
                  "final state of the nearest flowing target above it instead of a new flowing start; "
                  "a warm-started target that arrests is run again from the flowing start, and only "
                  "that run enters the bounds (a flow that starts slower stops sooner near the "
                  "threshold). Measured on the quick chute with run.adaptive, those confirmations cost "
                  "more than the warm starts save (docs/dem.md)."),
            Field("warm_steady_fraction", "float", 0.5, doc="Warm-started points run this fraction of the "
                  "steady phase (steady_displacement_over_d or steady_time) before averaging; the first "
                  "point of a chain runs all of it.", min=0.0, max=1.0, min_inclusive=False),
            Field("adaptive", "bool", False, doc="End each point when its answer is known instead of after "
                  "the fixed windows (which reproduce the paper and stay the default): the steady phase "
                  "ends when mu_wall(t) and E_kin(t) are stationary (the chute's: log E_kin, or the packing "
                  "at rest), the averaging when run.target_error is met (the chute's, inclined plane's: "
                  "also when <E_kin> is below run.ekin_flow by more than 2 block errors, a target that does "
                  "not flow; a target whose <E_kin> is within a factor 3 of run.ekin_flow, where the flow "
                  "is intermittent and arrests after a waiting time, runs as long at the target as the "
                  "fixed protocol does); the spec's windows are the caps, run.adaptive_min_fraction of "
                  "them the floors (granflow/analysis/stopping.py). A boundary-driven point that became "
                  "stationary also averages the rows of its steady phase after their MSER cut (results: "
                  "average_rows_steady of average_rows). Each point records why it stopped "
                  "(steady, target, arrested, below_flow, window, cap)."),
            Field("target_error", "float", 0.0, doc="With run.adaptive: average until the block error of "
                  "mu_wall (boundary-driven flows) or the relative block error of <E_kin> (chute, inclined "
                  "plane) is at most this; 0 = average the whole window.", min=0.0, max=1.0),
            Field("adaptive_min_fraction", "float", 0.1, doc="With run.adaptive: the floors of the steady "
                  "and averaging phases, as fractions of the spec's windows (the averaging floor is also "
                  "at least 32 sampling intervals).", min=0.01, max=1.0),
            Field("arrest_confirm_time", "float", 100.0, "sqrt(m/P_wall)", "With run.adaptive, chute and "
                  "inclined plane: a target is arrested (and stops) once its E_kin has stayed below "
                  "run.ekin_arrest for this long, in its steady phase and again at the start of its "
                  "averaging window, with no floor. Measured: no quiet stretch that later moved again "
                  "lasted over 14 sqrt(m/P_wall) (docs/measurements/2026-12-25-arrest.md).", min=0.0,
                  max=1e9, min_inclusive=False, applies_to=configs_taking("run.arrest_confirm_time")),
            Field("adaptive_fresh_min_fraction", "float", 1.0, doc="With run.adaptive: the floor of the "
                  "steady phase of a boundary-driven point that starts from the prepared packing (not "
                  "warm-started), as a fraction of its steady window; 1 = the whole window, as in the fixed "
                  "protocol. A prepared packing relaxes over more wall travel than a stationarity test over "
                  "part of the window can see (the paper-size annulus: mu_wall rises for 100-150 d; ended "
                  "stationary after 15 d, its first point read 0.36 where the fixed protocol's reads 0.43). "
                  "Warm-started points, which start from a neighbouring steady flow, use "
                  "run.adaptive_min_fraction.", min=0.01, max=1.0),
            Field("threads", "int", 0, doc="CPU threads for the engine; 0 = automatic.", min=0, max=4096),
            Field("neighbour_skin", "float", 0.2, "d", "Verlet-list skin: the lists are rebuilt when a grain "
                  "has moved skin/2; changes the cost, not the physics (docs/accuracy.md).", min=0.02, max=2.0),
            Field("backend", "str", "cpu", doc="Compute backend of the DEM engine.",
                  choices=("cpu", "cuda", "vulkan")),
            Field("loop", "str", "auto", doc="Time loop of the DEM engine: serial (one kernel "
                  "launch for many steps on one thread, the fastest on a CPU core; sweeps use the "
                  "cores by running points side by side), parallel (every loop over grains "
                  "parallel, a few launches per step: a GPU, or one large system on many CPU "
                  "cores), auto = serial on cpu, parallel on cuda / vulkan (docs/performance.md).",
                  choices=("auto", "serial", "parallel")),
        ),
    ),
    Section(
        "stress",
        "Stress-controlled driving (beyond the paper, docs/stress.md): the moving wall (planar top "
        "wall, annulus inner ring) is pushed by an applied shear stress mu_applied P_wall (torque "
        "mu_applied P_wall 2 pi R^2 on the ring) instead of moving at a prescribed speed, held in "
        "steps along a ramp. Ramp down from a flowing start gives the cessation threshold, ramp up "
        "from rest the start-up threshold; both are compared with the rate-controlled plateau of "
        "the same spec's [sweep]. Empty mu_applied = no stress-controlled runs.",
        (
            Field("mu_applied", "float_list", [], "-", "Applied wall stress ratios tau_applied / P_wall of "
                  "the ramp steps (the down ramp visits them from the largest, the up ramp from the "
                  "smallest).", min=0.0, max=2.0, min_inclusive=False, min_len=0, increasing=True,
                  applies_to=configs_taking("stress.mu_applied")),
            Field("ramps", "str", "both", doc="Which ramps to run at each size.", choices=("both", "down", "up"),
                  applies_to=configs_taking("stress.ramps")),
            Field("hold_time", "float", 1000.0, "sqrt(m/P_wall)", "Time each ramp step is held; the second "
                  "half is the measurement window.", min=0.0, max=1e9, min_inclusive=False, applies_to=configs_taking("stress.hold_time")),
            Field("flow_displacement_over_d", "float", 1.0, "d", "A step counts as flowing when the wall "
                  "still moves at this distance per half hold (along the drive; arc length at R for the "
                  "ring) in the last quarter of its hold, i.e. travels more than half of it there.", min=0.0, max=1e6, min_inclusive=False, applies_to=configs_taking("stress.flow_displacement_over_d")),
            Field("start_v_tilde", "float", 0.0, "-", "Wall speed v_tilde of the flowing start of the down "
                  "ramp (grains and wall set moving, then the load takes over); 0 = the largest "
                  "sweep.v_tilde (a start too slow to fluidize the packing stops at once: "
                  "docs/stress.md).", min=0.0, max=1.0, applies_to=configs_taking("stress.start_v_tilde")),
            Field("wall_inertia_factor", "float", 1.0, doc="Mass (moment of inertia) of the load-driven "
                  "wall over that of its glued grains.", min=1e-3, max=1e6, applies_to=configs_taking("stress.wall_inertia_factor")),
            Field("servo_factor", "float", 0.1, doc="Servo damping in the measurement half of each hold, "
                  "times loading.g_p_over_sqrt_mkn (the first half always uses 0.1): the paper's g_p lets "
                  "the packing dilate or compact only ~1e-3 d per time unit, too slow for a ramp "
                  "(docs/stress.md).", min=1e-3, max=10.0, applies_to=configs_taking("stress.servo_factor")),
        ),
    ),
    Section(
        "ngf",
        "Nonlocal granular fluidity model (sections 3 and 4): material parameters {mu_s, b, A} "
        "(mu_s, b from the fit of eq. 1, section 2.2; A = 0.90, section 4) and the numerics of "
        "the steady solutions of eqs. (2)-(3) and of the flow-threshold loci (12), (16), (19).",
        (
            Field("mu_s", "float", 0.272, doc="Static yield stress ratio of eq. (1) (section 2.2: 0.272).",
                  min=0.0, max=2.0, min_inclusive=False, max_inclusive=False),
            Field("b", "float", 1.168, doc="Rate sensitivity of eq. (1) (section 2.2: 1.168).",
                  min=0.0, max=100.0, min_inclusive=False, max_inclusive=False),
            Field("A", "float", 0.90, doc="Nonlocal amplitude of eq. (3) (section 4: 0.90).",
                  min=0.0, max=10.0, min_inclusive=False, max_inclusive=False),
            Field("flowcurve_mu_wall", "float_list", [], doc="mu_wall values at which the steady NGF model is "
                  "solved for the flow curves mu_wall(v_tilde) (sections 4.1, 4.2); empty = chosen "
                  "automatically.", min=0.0, max=2.0, min_inclusive=False, min_len=0, increasing=True),
            Field("grid_spacing", "float", 0.02, "d", "Grid spacing dz/d of the finite-difference solver of the "
                  "steady NGF equations (section 4.1: dz << d).", min=1e-4, max=0.5),
            Field("locus_points", "int", 100, doc="Number of sizes at which the analytic flow-threshold locus "
                  "is evaluated.", min=2, max=10**6),
            Field("locus_size_min", "float", 5.0, "d", "Smallest size (ell/d, R/d or W/d) of the drawn locus.",
                  min=0.0, max=1e5, min_inclusive=False),
            Field("locus_size_max", "float", 200.0, "d", "Largest size of the drawn locus.",
                  min=0.0, max=1e5, min_inclusive=False),
        ),
    ),
    Section(
        "output",
        "Where results go and what is written.",
        (
            Field("dir", "str", "", doc="Output directory; empty = runs/<experiment.name>."),
            Field("figures", "bool", True, doc="Draw the paper's figures after the run."),
            Field("snapshot_stresses", "bool", False, doc="Also store per-snapshot stress fields "
                  "(large); the averaged fields are always stored (Appendix A)."),
            Field("snapshot_contacts", "bool", False, doc="Also store per-snapshot contact forces: "
                  "the pairs (i, j) in contact and the normal and tangential components F_n, F_t "
                  "of the force on i from j (section 2.1), in the point's series \"contacts\" "
                  "(docs/fields.md)."),
            Field("dump_every", "int", 0, doc="While a point runs, append its state (every grain, "
                  "wall grains included) to the LAMMPS text dump <run folder>/dumps/<point>.lammpstrj "
                  "every this many sampling intervals (rows of its series, the steady phase "
                  "included), so that a long point can be watched in OVITO; 0 = off "
                  "(docs/interop.md).", min=0, max=10**9),
        ),
    ),
)


# ---------------------------------------------------------------------------------------------
# What a change of each key does to a resume (granflow run --resume, granflow.runner.resume).
# Each point of the store records the keys of its scope with their values (and a hash of the
# source its bits pass through, granflow.runner.resume.ENGINE_SOURCES); a resume with a spec
# whose recorded entries differ is refused before anything is written.  A resume promises the results of an uninterrupted run,
# bit for bit, so "physics" here is everything that can change a bit of a stored point:
# backend, precision, time loop and neighbour skin (the serial loop sums forces in neighbour-
# list order) included.
# ---------------------------------------------------------------------------------------------

#: the scopes, with their meaning (rendered into docs/spec.md)
RESUME_SCOPES: dict[str, str] = {
    "point": "a change stops the resume: the key is part of every DEM point and stress ramp "
             "(its physics, the bits of its results, or what it stores)",
    "size": "a change of an entry stops the resume for the points of that entry: a point is "
            "one entry of geometry.sizes (point ids s<index>-<value>), so appending a size "
            "adds points, changing or inserting one changes the points of that index",
    "value": "a point's own sweep value; a changed list only adds or drops points (with "
             "run.warm_start a point also depends on the values before it in its chain)",
    "ramp": "blocks the stress-controlled ramps (not the rate-controlled points)",
    "free": "never blocks: recomputed from the stored points at every run (NGF model, "
            "thresholds, figures, names) or without effect on a point's bits",
}

#: keys whose scope is not "point", and why
RESUME_SCOPE: dict[str, str] = {
    "experiment.name": "free",            # bookkeeping
    "experiment.description": "free",
    "geometry.sizes": "size",
    "geometry.outer_radius_over_R": "size",
    "sweep.mode": "free",                 # follows experiment.config, which blocks
    "sweep.v_tilde": "value",
    "sweep.mu_wall": "value",
    "sweep.tan_theta": "value",
    "sweep.refine_bounds": "free",        # which further points run, not what one computes
    "sweep.bound_packings": "free",       # which further points run (each records its seed)
    "run.ekin_flow": "free",              # flowing / arrested classification, thresholds
    "run.ekin_arrest": "free",
    "run.threads": "free",                # serial loop: one thread; parallel loop: bitwise
                                          # the same for every thread count (no atomics)
    "stress.mu_applied": "ramp",
    "stress.ramps": "free",               # which ramps run (a ramp's direction is its id)
    "stress.hold_time": "ramp",
    "stress.flow_displacement_over_d": "ramp",
    "stress.start_v_tilde": "ramp",       # as resolved (0 = the largest sweep.v_tilde)
    "stress.wall_inertia_factor": "ramp",
    "stress.servo_factor": "ramp",
    "ngf.mu_s": "free",                   # the NGF model is recomputed at every run
    "ngf.b": "free",
    "ngf.A": "free",
    "ngf.flowcurve_mu_wall": "free",
    "ngf.grid_spacing": "free",
    "ngf.locus_points": "free",
    "ngf.locus_size_min": "free",
    "ngf.locus_size_max": "free",
    "output.dir": "free",
    "output.figures": "free",
    "output.dump_every": "free",          # a copy of the state for viewing; the point's bits
                                          # and its store do not depend on it
    # output.snapshot_stresses / snapshot_contacts stay "point": they decide what a point
    # stores with each snapshot, and a point cannot be half with and half without them.
    # run.warm_steady_fraction is "point" but counts only with run.warm_start = true.
}


def _apply_resume_scopes(sections: tuple[Section, ...]) -> tuple[Section, ...]:
    known = {f"{s.name}.{f.name}" for s in sections for f in s.fields}
    unknown = set(RESUME_SCOPE) - known
    bad = {v for v in RESUME_SCOPE.values() if v not in RESUME_SCOPES}
    if unknown or bad:  # pragma: no cover - guards edits of this file
        raise AssertionError(f"RESUME_SCOPE: unknown keys {sorted(unknown)}, scopes {sorted(bad)}")
    return tuple(Section(s.name, s.doc, tuple(replace(f, resume=RESUME_SCOPE.get(f"{s.name}.{f.name}", "point"))
                                              for f in s.fields)) for s in sections)


SECTIONS = _apply_resume_scopes(SECTIONS)

SECTION_BY_NAME: dict[str, Section] = {s.name: s for s in SECTIONS}


def all_paths() -> list[str]:
    """Every ``section.key`` of the schema, in schema order."""
    return [f"{s.name}.{f.name}" for s in SECTIONS for f in s.fields]


def lookup(path: str) -> Field:
    section, key = path.split(".", 1)
    return SECTION_BY_NAME[section].field(key)
