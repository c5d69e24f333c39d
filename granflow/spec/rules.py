"""The cross-field rules of the spec schema: checks that involve several keys.

Each gets the resolved values ({section: {key: value}}) and returns a list of (key path,
message) problems; the loader adds the file name and where the value came from.  Rules run
only when every single key is valid.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable, Sequence

from granflow.scenes.registry import TABLE
from granflow.spec.fields import GRAVITY_CONFIGS, SWEEP_MODE, WALL_SPEED_CONFIGS
from granflow.spec.toml_writer import format_value


@dataclass(frozen=True)
class Rule:
    """A check that involves several keys; ``doc`` is rendered into docs/spec.md."""

    doc: str
    check: Callable[[dict[str, dict[str, Any]]], list[tuple[str, str]]]


def _fmt(x: Any) -> str:
    return format_value(x)


def _rule_mode(v):
    config, mode = v["experiment"]["config"], v["sweep"]["mode"]
    if mode != SWEEP_MODE[config]:
        return [("sweep.mode", f'sweep.mode = "{mode}" does not fit experiment.config = "{config}": '
                 f'allowed "{SWEEP_MODE[config]}" ("wall_speed" for {", ".join(WALL_SPEED_CONFIGS)}; '
                 f'"gravity" for {", ".join(GRAVITY_CONFIGS)})')]
    return []


def _rule_outer_radius(v):
    ratio, sizes = v["geometry"]["outer_radius_over_R"], v["geometry"]["sizes"]
    if isinstance(ratio, tuple) and len(ratio) != len(sizes):
        return [("geometry.outer_radius_over_R",
                 f"geometry.outer_radius_over_R = {_fmt(ratio)} has {len(ratio)} entries but geometry.sizes "
                 f"= {_fmt(sizes)} has {len(sizes)}: allowed one number, or one entry per size")]
    return []


def _rule_locus(v):
    n = v["ngf"]
    if n["locus_size_min"] >= n["locus_size_max"]:
        return [("ngf.locus_size_min", f"ngf.locus_size_min = {_fmt(n['locus_size_min'])} is not below "
                 f"ngf.locus_size_max = {_fmt(n['locus_size_max'])}: allowed locus_size_min < locus_size_max")]
    return []


def _rule_ekin(v):
    r = v["run"]
    if r["ekin_arrest"] is not None and r["ekin_arrest"] >= r["ekin_flow"]:
        return [("run.ekin_arrest", f"run.ekin_arrest = {_fmt(r['ekin_arrest'])} is not below run.ekin_flow = "
                 f"{_fmt(r['ekin_flow'])}: allowed ekin_arrest < ekin_flow")]
    return []


def _rule_wall(v):
    g = v["geometry"]
    cfg = v["experiment"]["config"]
    w = g.get("wall")
    if w is None:
        return []
    allowed = TABLE[cfg].spec.walls
    if w not in allowed:
        return [("geometry.wall", f"geometry.wall = \"{w}\" is not a wall of {cfg}: allowed "
                 + " or ".join(f'"{a}"' for a in allowed))]
    return []


def _rule_median(v):
    r = v["run"]
    w = r["median_filter_width"]
    if w is not None and w > r["snapshots"]:
        return [("run.median_filter_width", f"run.median_filter_width = {w} exceeds run.snapshots = "
                 f"{r['snapshots']}: allowed median_filter_width <= snapshots")]
    return []


class _Rules(Sequence):
    """The cross-field rules: the general ones and, live from the scene table, each registered
    configuration's own (:attr:`SpecTraits.rules`), which run for the configurations that
    declare them."""

    GENERAL_FIRST = (
        Rule('sweep.mode must be "wall_speed" for the configurations swept in the wall speed '
             '(planar_shear, planar_gravity, annular) and "gravity" for the gravity-driven ones '
             "(chute, inclined).", _rule_mode),
        Rule("geometry.outer_radius_over_R, when a list, has exactly one entry per geometry.sizes "
             "entry.", _rule_outer_radius),
    )
    GENERAL_LAST = (
        Rule("ngf.locus_size_min < ngf.locus_size_max.", _rule_locus),
        Rule("chute, inclined: run.ekin_arrest < run.ekin_flow.", _rule_ekin),
        Rule("chute, inclined: run.median_filter_width <= run.snapshots.", _rule_median),
        Rule("geometry.wall: one of the configuration's wall constructions (\"layer\" or \"row\" for "
             "the planar cells and the chute, \"ring\" or \"layer\" for the annulus).", _rule_wall),
    )

    def _rules(self) -> tuple[Rule, ...]:
        own: dict = {}
        for c in TABLE.values():
            for doc, check in c.spec.rules:
                own.setdefault((doc, check), None)
        return (self.GENERAL_FIRST + tuple(Rule(doc, _configuration_rule(doc, check))
                                           for doc, check in own) + self.GENERAL_LAST)

    def __getitem__(self, i):
        return self._rules()[i]

    def __len__(self) -> int:
        return len(self._rules())


def _configuration_rule(doc: str, check):
    """A configuration's rule ``(doc, check)`` as a :class:`Rule`: checked for the
    configurations that declare it."""
    def run(v):
        c = TABLE.get(v["experiment"]["config"])
        if c is None or (doc, check) not in c.spec.rules:
            return []
        return check(v, _fmt)
    return run


RULES: Sequence[Rule] = _Rules()
