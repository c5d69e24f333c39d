"""What a configuration is: the interface of the scene table (:mod:`granflow.scenes.registry`).

A configuration (planar shear, the annulus, a rotating drum...) is one class, registered under
its name.  The class answers everything that is known from a spec alone -- the spec keys it
takes, its sweep variable, the cost of a point, the NGF problem of its cell, where its results
sit in the paper's coordinates, its labels and figures -- and its instances are its scenes: one
size of the configuration, with a prepared packing, that builds and drives an engine and reads
the measurements of a point.  The runner, the plots, the CLI and the spec look all of this up
in the table; none of them knows a configuration by name.

:class:`Configuration` (the class) and :class:`Scene` (an instance) are the two protocols;
:class:`granflow.scenes.base.SceneBase` implements the parts most configurations share.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Callable, ClassVar, Mapping, Protocol, runtime_checkable


@dataclass(frozen=True)
class SpecTraits:
    """What a configuration takes from a spec (read by :mod:`granflow.spec`).

    ``size``: what ``geometry.sizes`` means; ``sweep``: the key of ``[sweep]`` holding its
    sweep values (``"v_tilde"``, ``"mu_wall"``, ``"tan_theta"``), ``mode`` the matching
    ``sweep.mode``; ``keys``: the configuration-dependent keys it takes (``"geometry.wall"``,
    ...; the schema marks them); ``defaults``: its defaults of keys whose default depends on
    the configuration; ``walls``: the allowed ``geometry.wall`` values; ``rules``:
    ``(doc, check)`` pairs, ``check(values, fmt)`` returning ``[(key, message)]`` problems of
    the resolved values (``fmt`` writes a value as the spec does)."""

    size: str
    sweep: str
    mode: str
    keys: frozenset[str] = frozenset()
    defaults: Mapping[str, Any] = field(default_factory=dict)
    walls: tuple[str, ...] = ()
    rules: tuple[tuple[str, Callable], ...] = ()


@dataclass(frozen=True)
class Labels:
    """How a configuration's results are named in figures and tables.

    ``name`` the configuration, ``title`` it in words; ``size`` / ``size_name``: the size in
    mathtext / plain text (``r"$R/d$"``, ``"R/d"``); ``mu`` / ``mu_name``: the stress ratio
    that is swept or measured; ``eq``: the paper's threshold equation; ``x``: the coordinate of
    its steady profiles (mathtext); ``x_ngf``: that of the NGF solution's profiles;
    ``x_fields``: the paper's coordinate of the fields (:meth:`paper_coordinate`);
    ``symbol``: the size's symbol (mathtext without $, "R"); ``color``: its colour in figures
    that show several configurations (the fit's)."""

    name: str
    title: str
    size: str
    size_name: str
    mu: str = r"$\mu_{\rm wall}$"
    mu_name: str = "mu_wall"
    eq: str = ""
    x: str = ""
    x_ngf: str = ""
    x_fields: str = ""
    symbol: str = "s"
    color: str = "C5"


@runtime_checkable
class Scene(Protocol):
    """One size of a configuration, its packing prepared: what a point or a ramp drives.

    The engine it builds (:meth:`engine`) has the scene's effects compiled in and its drive
    applied; every later change goes through a :class:`granflow.dem.Drive` record (:meth:`drive`
    for a sweep value, :meth:`servo` for the servo's damping, :meth:`load` for a stress-
    controlled wall) or the scene's read-out of the engine (:meth:`gap`, :meth:`wall_travel`)."""

    config: str
    size: float
    packing: Any
    material: Any
    dt: float
    p_wall: float
    g_p: float

    def engine(self, value: float, *, load: dict | None = None) -> Any: ...
    def drive(self, value: float) -> Any: ...
    def servo(self, g_p: float) -> Any: ...
    def load(self, mu_applied: float, inertia_factor: float = 1.0) -> Any: ...
    def set_value(self, eng, value: float) -> None: ...
    def set_servo_damping(self, eng, g_p: float) -> None: ...
    def set_load(self, eng, mu_applied: float, inertia_factor: float = 1.0) -> None: ...
    def wall_speed(self, value: float) -> float: ...
    def v_tilde(self, v_wall: float) -> float | None: ...
    def windows(self, run, value: float) -> tuple[float, float]: ...
    def prelude(self, value: float) -> tuple[float, float] | None: ...
    def lines(self, spacing: float = 0.5) -> tuple[float, float, int]: ...
    def gap(self, eng) -> float: ...
    def wall_travel(self, eng) -> float | None: ...
    def wall_observables(self, sums: dict) -> dict: ...
    def slip(self, prof: dict, out: dict, layer: float = 1.0) -> dict | None: ...
    def summary(self, prof: dict, out: dict, frames) -> dict: ...
    def fields_region(self, out: dict) -> tuple[float, float]: ...
    def central_bins(self, coord, lo: float, hi: float): ...


class Configuration(Protocol):
    """A configuration: the class registered in the scene table; its instances are scenes.

    Class attributes: ``name``; ``spec`` (:class:`SpecTraits`); ``labels`` (:class:`Labels`);
    ``thresholds``: how its size threshold is found -- ``"plateau"`` (the flow curve's plateau
    at vanishing wall speed), ``"bounds"`` (flowing and arrested sweep values, by E_kin) or
    None (no size threshold); ``gravity_driven``: its points flow or arrest under gravity at a
    sweep value (classified by E_kin) instead of being sheared at a wall speed; ``mu_I``: its
    points measure the local rheology mu(I) (Fig. 1b); ``polar``: profiles on circles r (else
    lines z); ``ngf_config``: the NGF model's configuration (:mod:`granflow.ngf.fields`), None
    for a homogeneous cell; ``ngf_match``: how the NGF steady solution is matched to a point,
    ``"v_tilde"`` (the same wall speed), ``"mu_wall"`` (the measured mu_wall),
    ``"homogeneous"`` (g = g_loc at I = v_tilde) or None (no steady overlay);
    ``ngf_profile_v_tilde``: the wall speed of the paper's NGF profiles; ``prelude_value``:
    the sweep value of a flowing start (None: none)."""

    name: ClassVar[str]
    spec: ClassVar[SpecTraits]
    labels: ClassVar[Labels]
    thresholds: ClassVar[str | None]
    gravity_driven: ClassVar[bool]
    mu_I: ClassVar[bool]
    polar: ClassVar[bool]
    ngf_config: ClassVar[str | None]
    ngf_match: ClassVar[str | None]
    ngf_profile_v_tilde: ClassVar[float | None]
    prelude_value: ClassVar[float | None]

    @classmethod
    def build(cls, spec, index: int, *, progress=None, cache: bool = True) -> Scene: ...
    @classmethod
    def sweep_values(cls, spec) -> list[float]: ...
    @classmethod
    def estimate_grains(cls, spec, index: int) -> int: ...
    @classmethod
    def estimate_steps(cls, spec, index: int, value: float) -> int: ...
    @classmethod
    def domain_lengths(cls, spec) -> tuple[float, float]: ...
    @classmethod
    def ngf_cell(cls, spec, index: int) -> Any: ...
    @classmethod
    def cell_dimensions(cls, size: float, points: list[dict]) -> dict: ...
    @classmethod
    def ngf_cell_as_simulated(cls, size: float, dims: dict) -> Any: ...
    @classmethod
    def paper_coordinate(cls, coord, result: dict): ...
    @classmethod
    def steady_profile(cls, result: dict, size: float) -> dict | None: ...
    @classmethod
    def ngf_profile(cls, x, v, v_wall: float) -> tuple: ...
    @classmethod
    def figures(cls, spec, dem: dict) -> list: ...
    @classmethod
    def report_lines(cls, spec, dem: dict) -> list[str]: ...
