"""The typed, frozen result of a loaded spec: one dataclass per ``[section]`` and :class:`Spec`.

The field lists are checked against :data:`granflow.spec.schema.SECTIONS` at import time, so
the schema stays the single source of truth.
"""

from __future__ import annotations

from dataclasses import dataclass
from dataclasses import field as dc_field
from dataclasses import fields as dc_fields
from typing import Any

from granflow.spec.schema import SECTIONS


@dataclass(frozen=True)
class Experiment:
    """``[experiment]``: configuration and bookkeeping."""

    name: str
    config: str
    description: str
    seed: int


@dataclass(frozen=True)
class Material:
    """``[material]``: grains and contact law (section 2.1)."""

    kn_over_P: float
    kt_over_kn: float
    e: float
    mu_surf: float
    polydispersity: float
    precision: str


@dataclass(frozen=True)
class Geometry:
    """``[geometry]``: DEM cell (sections 2.2, 4.1-4.3).  ``None`` = not used by this config."""

    sizes: tuple[float, ...]
    length_over_d: float | None
    height_over_d: float | None
    outer_radius_over_R: float | tuple[float, ...] | None
    wall_grain_diameter: float
    wall: str | None = None
    wall_layer_over_d: float | None = None

    def outer_radius_ratios(self) -> tuple[float, ...]:
        """R_o / R for each entry of ``sizes`` (annular only; section 4.2)."""
        if self.outer_radius_over_R is None:
            raise ValueError("outer_radius_over_R is only defined for the annular configuration")
        if isinstance(self.outer_radius_over_R, tuple):
            return self.outer_radius_over_R
        return (self.outer_radius_over_R,) * len(self.sizes)


@dataclass(frozen=True)
class Loading:
    """``[loading]``: wall pressure and servo (section 2.2)."""

    P_wall: float
    g_p_over_sqrt_mkn: float


@dataclass(frozen=True)
class Sweep:
    """``[sweep]``: wall speeds (sections 2.2, 4.1, 4.2), chute mu_wall targets (section 4.3) or
    inclined-plane tilts tan(theta) (section 3)."""

    mode: str
    v_tilde: tuple[float, ...] | None
    mu_wall: tuple[float, ...] | None
    tan_theta: tuple[float, ...] | None
    refine_bounds: bool | None
    bound_packings: int | None = None
    adaptive: bool | None = None
    target_error: float | None = None


@dataclass(frozen=True)
class Run:
    """``[run]``: time step and run lengths (sections 2.1, 2.2, 4.1-4.3)."""

    dt_over_tau_c: float
    steady_displacement_over_d: float | None
    average_displacement_over_d: float | None
    steady_time: float | None
    average_time: float | None
    snapshots: int
    ekin_flow: float | None
    ekin_arrest: float | None
    median_filter_width: int | None
    warm_start: bool
    warm_steady_fraction: float
    adaptive: bool
    target_error: float
    adaptive_min_fraction: float
    arrest_confirm_time: float | None
    adaptive_fresh_min_fraction: float
    threads: int
    neighbour_skin: float
    backend: str
    loop: str


@dataclass(frozen=True)
class Stress:
    """``[stress]``: stress-controlled ramps (beyond the paper)."""

    mu_applied: tuple[float, ...] | None
    ramps: str | None
    hold_time: float | None
    flow_displacement_over_d: float | None
    start_v_tilde: float | None
    wall_inertia_factor: float | None
    servo_factor: float | None


@dataclass(frozen=True)
class NGF:
    """``[ngf]``: NGF parameters and numerics (sections 3, 4)."""

    mu_s: float
    b: float
    A: float
    flowcurve_mu_wall: tuple[float, ...]
    grid_spacing: float
    locus_points: int
    locus_size_min: float
    locus_size_max: float


@dataclass(frozen=True)
class Output:
    """``[output]``: output location and contents."""

    dir: str
    figures: bool
    snapshot_stresses: bool
    snapshot_contacts: bool
    dump_every: int


SECTION_CLASSES: dict[str, type] = {
    "experiment": Experiment,
    "material": Material,
    "geometry": Geometry,
    "loading": Loading,
    "sweep": Sweep,
    "run": Run,
    "stress": Stress,
    "ngf": NGF,
    "output": Output,
}


def _check_classes() -> None:
    for sec in SECTIONS:
        names = [f.name for f in dc_fields(SECTION_CLASSES[sec.name])]
        if names != sec.keys():  # pragma: no cover - guards edits of this file
            raise AssertionError(f"dataclass for [{sec.name}] has fields {names}, schema has {sec.keys()}")
    if list(SECTION_CLASSES) != [s.name for s in SECTIONS]:  # pragma: no cover
        raise AssertionError("SECTION_CLASSES out of order with SECTIONS")


_check_classes()


@dataclass(frozen=True)
class Spec:
    """A validated experiment: one frozen dataclass per section, plus provenance.

    ``source`` (the spec file) and ``profile`` (the applied ``[profiles.NAME]``, or None) do
    not take part in equality, so a spec equals its :func:`~granflow.spec.format_spec` round trip.
    """

    experiment: Experiment
    material: Material
    geometry: Geometry
    loading: Loading
    sweep: Sweep
    run: Run
    ngf: NGF
    output: Output
    stress: Stress
    source: Any = dc_field(default=None, compare=False)
    profile: str | None = dc_field(default=None, compare=False)

    def to_dict(self) -> dict[str, dict[str, Any]]:
        """Plain nested dicts ``{section: {key: value}}`` (lists, not tuples; None = not used)."""
        out: dict[str, dict[str, Any]] = {}
        for sec in SECTIONS:
            obj = getattr(self, sec.name)
            out[sec.name] = {f.name: _plain(getattr(obj, f.name)) for f in sec.fields}
        return out


def _plain(x: Any) -> Any:
    if isinstance(x, tuple):
        return [_plain(y) for y in x]
    return x
