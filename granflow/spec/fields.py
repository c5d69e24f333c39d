"""The row types of the spec schema (:mod:`granflow.spec.schema`): a key (:class:`Field`), a
``[section]`` (:class:`Section`), the default markers, and live views of the scene table
(:mod:`granflow.scenes.registry`) for the configuration-dependent keys."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Mapping, Sequence

from granflow.scenes.registry import TABLE


class _TableNames(Sequence):
    """The names of the registered configurations that satisfy ``keep(configuration)``, read
    live from the scene table (:mod:`granflow.scenes.registry`): a configuration registered
    later is included."""

    def __init__(self, keep=lambda c: True):
        self._keep = keep

    def _names(self) -> tuple[str, ...]:
        return tuple(n for n, c in _table().items() if self._keep(c))

    def __getitem__(self, i):
        return self._names()[i]

    def __len__(self) -> int:
        return len(self._names())

    def __contains__(self, name) -> bool:
        return name in self._names()

    def __repr__(self) -> str:
        return repr(self._names())


class TableTraits(Mapping):
    """One field of every registered configuration's :class:`SpecTraits`, by name (live);
    ``key``: one of their ``defaults`` instead (the configurations that have one)."""

    def __init__(self, field: str | None = None, key: str | None = None):
        self._field, self._key = field, key

    def _items(self) -> dict[str, Any]:
        if self._key is not None:
            return {n: c.spec.defaults[self._key] for n, c in _table().items()
                    if self._key in c.spec.defaults}
        return {n: getattr(c.spec, self._field) for n, c in _table().items()}

    def __getitem__(self, name):
        return self._items()[name]

    def __iter__(self):
        return iter(self._items())

    def __len__(self) -> int:
        return len(self._items())


def _table() -> dict:
    return TABLE


def configs_taking(key: str) -> _TableNames:
    """The configurations that take the configuration-dependent key ``key``."""
    return _TableNames(lambda c: key in c.spec.keys)


#: the DEM/NGF configurations (sections 2.2, 4.1, 4.2, 4.3; inclined plane: section 3, eq. 8),
#: in the order of the scene table
CONFIGS: Sequence[str] = _TableNames()

#: boundary-driven configurations, swept in the wall speed (sections 2.2, 4.1, 4.2)
WALL_SPEED_CONFIGS: Sequence[str] = _TableNames(lambda c: c.spec.mode == "wall_speed")
#: gravity-driven configurations, classified flowing / arrested by E_kin (section 4.3): the
#: chute (swept in the target mu_wall) and the inclined plane (swept in tan(theta))
GRAVITY_CONFIGS: Sequence[str] = _TableNames(lambda c: c.spec.mode == "gravity")

#: what ``geometry.sizes`` means in each configuration
SIZE_MEANING: Mapping[str, str] = TableTraits("size")

#: the sweep mode each configuration uses
SWEEP_MODE: Mapping[str, str] = TableTraits("mode")


class _Required:
    """Marker: the key has no default and must be given (where it applies)."""

    _instance = None

    def __new__(cls):
        if cls._instance is None:
            cls._instance = super().__new__(cls)
        return cls._instance

    def __repr__(self) -> str:
        return "REQUIRED"


REQUIRED: Any = _Required()


class _FileStem:
    """Marker: the default is the stem of the spec file's name."""

    def __repr__(self) -> str:
        return "FILE_STEM"


FILE_STEM: Any = _FileStem()


@dataclass(frozen=True)
class ByConfig:
    """A default that depends on ``experiment.config``."""

    values: Mapping[str, Any]

    def for_config(self, config: str) -> Any:
        return self.values[config]


@dataclass(frozen=True)
class Field:
    """One key of a section: its type, default, unit, allowed values and meaning.

    ``kind`` is one of ``float``, ``int``, ``bool``, ``str``, ``float_list`` and
    ``float_or_list`` (a float, or a list with one float per ``geometry.sizes`` entry).
    Ints are accepted where floats are expected; bools are never numbers.  ``min``/``max``
    bound every number (for lists: every element), ``min_inclusive``/``max_inclusive``
    say whether the bound itself is allowed.  ``applies_to`` restricts the key to some
    configurations: elsewhere it must not be given and it resolves to ``None``.  ``resume``
    says what a change of the key does to ``granflow run --resume`` (:data:`RESUME_SCOPES`;
    set in :data:`RESUME_SCOPE`).
    """

    name: str
    kind: str
    default: Any = REQUIRED
    unit: str = "-"
    doc: str = ""
    min: float | None = None
    max: float | None = None
    min_inclusive: bool = True
    max_inclusive: bool = True
    choices: tuple[str, ...] | None = None
    min_len: int = 1
    increasing: bool = False
    odd: bool = False
    pattern: str | None = None
    applies_to: tuple[str, ...] | None = None
    resume: str = "point"

    def applies(self, config: str | None) -> bool:
        return self.applies_to is None or config is None or config in self.applies_to

    def default_for(self, config: str | None) -> Any:
        if isinstance(self.default, ByConfig):
            return None if config is None else self.default.for_config(config)
        return self.default

    def range_text(self, symbol: str | None = None) -> str:
        """Human text of the allowed numeric range, e.g. ``0 < e <= 1``."""
        s = symbol or self.name
        lo = hi = ""
        if self.min is not None:
            lo = f"{_num(self.min)} {'<=' if self.min_inclusive else '<'} "
        if self.max is not None:
            hi = f" {'<=' if self.max_inclusive else '<'} {_num(self.max)}"
        if not lo and not hi:
            return f"any finite {s}"
        return f"{lo}{s}{hi}"

    def in_range(self, x: float) -> bool:
        if isinstance(x, float) and not math.isfinite(x):
            return False
        if self.min is not None and (x < self.min or (x == self.min and not self.min_inclusive)):
            return False
        if self.max is not None and (x > self.max or (x == self.max and not self.max_inclusive)):
            return False
        return True

    def allowed_text(self) -> str:
        """Everything a value of this key must satisfy, in words (used in docs and errors)."""
        parts: list[str] = []
        if self.kind == "bool":
            parts.append("true or false")
        elif self.kind == "str":
            if self.choices:
                parts.append("one of " + ", ".join(f'"{c}"' for c in self.choices))
            elif self.pattern:
                parts.append(f"text matching {self.pattern}")
            else:
                parts.append("any text")
        elif self.kind in ("float", "int"):
            word = "an integer" if self.kind == "int" else "a number"
            parts.append(f"{word}, {self.range_text()}")
            if self.odd:
                parts.append("odd")
        elif self.kind == "float_list":
            parts.append(f"a list of numbers, each {self.range_text('x')}")
            parts.append(f"length >= {self.min_len}" if self.min_len else "may be empty")
            if self.increasing:
                parts.append("strictly increasing")
        elif self.kind == "float_or_list":
            parts.append(
                f"a number or a list with one number per geometry.sizes entry, each {self.range_text('x')}"
            )
        return "; ".join(parts)

    def type_text(self) -> str:
        return {
            "float": "float",
            "int": "int",
            "bool": "bool",
            "str": "string",
            "float_list": "list of float",
            "float_or_list": "float or list of float",
        }[self.kind]


def _num(x: float) -> str:
    """Compact number text for messages and docs: 100, 0.2, 1e8, 1e-4."""
    if isinstance(x, int):
        return str(x)
    if x != 0 and (abs(x) >= 1e5 or abs(x) < 1e-3):
        mant, exp = f"{x:.10e}".split("e")
        mant = mant.rstrip("0").rstrip(".")
        return f"{mant}e{int(exp)}"
    return f"{x:.10g}"


@dataclass(frozen=True)
class Section:
    """A ``[section]`` of the spec: its rows and the paper section it implements."""

    name: str
    doc: str
    fields: tuple[Field, ...]

    def field(self, key: str) -> Field:
        for f in self.fields:
            if f.name == key:
                return f
        raise KeyError(key)

    def keys(self) -> list[str]:
        return [f.name for f in self.fields]

