"""Load, validate and resolve a TOML experiment spec; write it back as TOML.

The steps of :func:`load_spec` are: read the file (``tomllib``), check every section and key
against :data:`granflow.spec.schema.SECTIONS` (unknown names get a did-you-mean), apply the
selected ``[profiles.NAME]`` and then the caller's ``overrides``, type- and range-check every
value of the merged result, fill defaults (some depend on ``experiment.config``), run the
cross-field :data:`~granflow.spec.schema.RULES`, and build the frozen :class:`Spec`.

Every problem becomes a :class:`SpecError` whose text names the file, the key path, the bad
value (and the profile or override it came from) and what is allowed.
"""

from __future__ import annotations

import difflib
import math
import re
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable, Mapping

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - exercised on Python 3.10 only
    import tomli as tomllib

from granflow.spec.fields import CONFIGS, FILE_STEM, REQUIRED, Field, Section
from granflow.spec.model import SECTION_CLASSES, Spec
from granflow.spec.rules import RULES
from granflow.spec.schema import SECTION_BY_NAME, SECTIONS, all_paths
from granflow.spec.toml_writer import format_string, format_value

PROFILES_KEY = "profiles"


class SpecError(Exception):
    """Any problem with a spec file: I/O, TOML syntax, unknown keys, types, ranges, cross-field rules.

    ``str(exc)`` is the complete human message.  ``source`` is the file, ``problems`` the list of
    individual messages (without the file prefix), ``keys`` the key paths involved (None where a
    problem has no single key).
    """

    def __init__(self, message: str, *, source: str | None = None,
                 problems: Iterable[str] = (), keys: Iterable[str | None] = ()):
        super().__init__(message)
        self.source = source
        self.problems = tuple(problems)
        self.keys = tuple(keys)


@dataclass(frozen=True)
class _Problem:
    key: str | None
    message: str


# ---------------------------------------------------------------------------------------------
# helpers
# ---------------------------------------------------------------------------------------------


def _suggest(word: str, candidates: Iterable[str]) -> str | None:
    cands = list(candidates)
    for c in cands:
        if c.lower() == word.lower():
            return c
    m = difflib.get_close_matches(word, cands, n=1, cutoff=0.6)
    return m[0] if m else None


def _type_name(v: Any) -> str:
    if isinstance(v, bool):
        return "a boolean"
    if isinstance(v, int):
        return "an integer"
    if isinstance(v, float):
        return "a float"
    if isinstance(v, str):
        return "a string"
    if isinstance(v, (list, tuple)):
        return "an array"
    if isinstance(v, Mapping):
        return "a table"
    return f"a {type(v).__name__}"


def _show(v: Any) -> str:
    try:
        return format_value(v)
    except TypeError:
        return repr(v)


def _origin_text(origin: str) -> str:
    return "" if origin == "file" else f" (set by {origin})"


def _unknown_path_message(path: str, origin: str) -> str:
    """Message for an unknown ``section.key`` (or unknown section) with a did-you-mean."""
    parts = path.split(".")
    where = _origin_text(origin)
    if len(parts) == 1:
        sugg = _suggest(path, all_paths()) or _field_path_by_name(path)
        hint = f"; did you mean {sugg}?" if sugg else ""
        return f"{path}{where} does not name a key; write it as section.key{hint}"
    section, key = parts[0], ".".join(parts[1:])
    if section not in SECTION_BY_NAME:
        s = _suggest(section, SECTION_BY_NAME)
        guess = _suggest(path, all_paths())
        if guess:
            hint = f"; did you mean {guess}?"
        elif s:
            hint = f"; did you mean [{s}]?"
        else:
            hint = ""
        return (f"unknown section [{section}] in key {path}{where}{hint} "
                f"(sections: {', '.join(SECTION_BY_NAME)})")
    keys = SECTION_BY_NAME[section].keys()
    s = _suggest(key, keys)
    if s:
        return f"unknown key {path}{where}; did you mean {section}.{s}?"
    other = _field_path_by_name(key) or _suggest(path, all_paths())
    if other:
        return f"unknown key {path}{where}; did you mean {other}?"
    return f"unknown key {path}{where}; allowed keys of [{section}]: {', '.join(keys)}"


def _field_path_by_name(key: str) -> str | None:
    for sec in SECTIONS:
        for f in sec.fields:
            if f.name.lower() == key.lower():
                return f"{sec.name}.{f.name}"
    return None


def _flatten(table: Mapping[str, Any], prefix: tuple[str, ...] = ()) -> list[tuple[str, Any]]:
    """Profile tables: ``{"geometry.sizes": v}`` and ``{"geometry": {"sizes": v}}`` both give geometry.sizes."""
    out: list[tuple[str, Any]] = []
    for k, v in table.items():
        parts = prefix + tuple(str(k).split("."))
        if isinstance(v, Mapping):
            out.extend(_flatten(v, parts))
        else:
            out.append((".".join(parts), v))
    return out


# ---------------------------------------------------------------------------------------------
# checking one value against its Field
# ---------------------------------------------------------------------------------------------


class _Bad(Exception):
    pass


def _check_number(f: Field, v: Any, path: str, shown_path: str, where: str, *, symbol: str) -> float | int:
    want_int = f.kind == "int"
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        kind = "an integer" if want_int else "a number"
        raise _Bad(f"{shown_path} = {_show(v)}{where} has the wrong type: expected {kind}, got {_type_name(v)}; "
                   f"allowed {f.allowed_text()}")
    if want_int and isinstance(v, float):
        raise _Bad(f"{shown_path} = {_show(v)}{where} has the wrong type: expected an integer, got a float; "
                   f"allowed {f.allowed_text()}")
    x = v if want_int else float(v)
    if isinstance(x, float) and not math.isfinite(x):
        raise _Bad(f"{shown_path} = {_show(v)}{where} is not a finite number: allowed {f.range_text(symbol)}")
    if not f.in_range(x):
        raise _Bad(f"{shown_path} = {_show(v)}{where} is out of range: allowed {f.range_text(symbol)}")
    if f.odd and x % 2 == 0:
        raise _Bad(f"{shown_path} = {_show(v)}{where} must be odd: allowed {f.allowed_text()}")
    return x


def _check_list(f: Field, v: Any, path: str, where: str, *, min_len: int, increasing: bool) -> tuple:
    if not isinstance(v, (list, tuple)):
        raise _Bad(f"{path} = {_show(v)}{where} has the wrong type: expected an array of numbers, got "
                   f"{_type_name(v)}; allowed {f.allowed_text()}")
    if len(v) < min_len:
        raise _Bad(f"{path} = {_show(v)}{where} has {len(v)} entries: allowed length >= {min_len} "
                   f"({f.allowed_text()})")
    xs = tuple(_check_number(f, x, path, f"{path}[{i}]", where, symbol="each entry") for i, x in enumerate(v))
    if increasing:
        for i in range(1, len(xs)):
            if not xs[i] > xs[i - 1]:
                raise _Bad(f"{path} = {_show(v)}{where} is not strictly increasing (entry {i} = {_show(v[i])} "
                           f"after {_show(v[i - 1])}): allowed {f.allowed_text()}")
    return xs


def _check_value(f: Field, v: Any, path: str, origin: str) -> Any:
    """Type- and range-check ``v`` for ``f``; return the stored value (floats, tuples) or raise _Bad."""
    where = _origin_text(origin)
    if f.kind in ("float", "int"):
        return _check_number(f, v, path, path, where, symbol=f.name)
    if f.kind == "bool":
        if not isinstance(v, bool):
            raise _Bad(f"{path} = {_show(v)}{where} has the wrong type: expected true or false, got {_type_name(v)}")
        return v
    if f.kind == "str":
        if not isinstance(v, str):
            raise _Bad(f"{path} = {_show(v)}{where} has the wrong type: expected a string, got {_type_name(v)}; "
                       f"allowed {f.allowed_text()}")
        if f.choices is not None and v not in f.choices:
            s = _suggest(v, f.choices)
            hint = f'; did you mean "{s}"?' if s else ""
            raise _Bad(f"{path} = {_show(v)}{where} is not allowed: allowed {f.allowed_text()}{hint}")
        if f.pattern is not None and not re.match(f.pattern, v):
            raise _Bad(f"{path} = {_show(v)}{where} is not allowed: allowed {f.allowed_text()} "
                       f"(letters, digits, '_', '.', '-'; starting with a letter or digit)")
        return v
    if f.kind == "float_list":
        return _check_list(f, v, path, where, min_len=f.min_len, increasing=f.increasing)
    if f.kind == "float_or_list":
        if isinstance(v, (list, tuple)):
            return _check_list(f, v, path, where, min_len=1, increasing=False)
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise _Bad(f"{path} = {_show(v)}{where} has the wrong type: expected a number or an array of numbers, "
                       f"got {_type_name(v)}; allowed {f.allowed_text()}")
        return _check_number(f, v, path, path, where, symbol=f.name)
    raise AssertionError(f"unknown field kind {f.kind!r}")  # pragma: no cover


def _freeze(v: Any) -> Any:
    if isinstance(v, list):
        return tuple(_freeze(x) for x in v)
    return v


# ---------------------------------------------------------------------------------------------
# public API
# ---------------------------------------------------------------------------------------------


def _read(path: Path) -> dict[str, Any]:
    src = str(path)
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise SpecError(f"{src}: no such spec file", source=src) from None
    except IsADirectoryError:
        raise SpecError(f"{src}: is a directory, not a spec file", source=src) from None
    except OSError as exc:
        raise SpecError(f"{src}: cannot read spec file: {exc.strerror or exc}", source=src) from None
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise SpecError(f"{src}: not valid UTF-8 text (byte {exc.start}): TOML files must be UTF-8",
                        source=src) from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise SpecError(f"{src}: invalid TOML: {exc}", source=src) from None


def load_spec(path: str | Path, profile: str | None = None,
              overrides: Mapping[str, Any] | None = None) -> Spec:
    """Read, validate and resolve a TOML experiment spec.

    ``profile`` selects a ``[profiles.NAME]`` table of dotted-key overrides; ``overrides`` (a
    dict ``{"section.key": value}``) is applied after it.  Raises :class:`SpecError` for every
    problem (missing file, TOML syntax, unknown keys, wrong types, out-of-range values,
    inconsistent keys), naming file, key path, bad value and what is allowed.
    """
    path = Path(path)
    raw = _read(path)
    return _resolve(raw, source=path, profile=profile, overrides=overrides)


def _resolve(raw: Mapping[str, Any], *, source: Path, profile: str | None,
             overrides: Mapping[str, Any] | None) -> Spec:
    src = str(source)
    problems: list[_Problem] = []
    # value of each given key path, with where it came from: the file, then the selected
    # profile, then the caller's overrides (e.g. from the command line)
    values = _file_values(raw, problems)
    profiles = _profile_tables(raw.get(PROFILES_KEY, {}), problems)
    if profile is not None:
        values.update(_selected_profile(profiles, profile, src))
    if overrides:
        values.update(_override_values(overrides, src, problems))
    config = _config(values, problems)        # first: defaults and applicability depend on it
    resolved = {sec.name: _section_values(sec, values, config, source, problems) for sec in SECTIONS}
    if not problems:                          # cross-field rules, once every value is valid
        for rule in RULES:
            for key, msg in rule.check(resolved):
                origin = values.get(key, (None, "file"))[1]
                problems.append(_Problem(key, msg + _origin_text(origin)))
    if problems:
        raise _error(src, problems)
    sections = {name: SECTION_CLASSES[name](**resolved[name]) for name in resolved}
    return Spec(**sections, source=source, profile=profile)


def _file_values(raw: Mapping[str, Any], problems: list[_Problem]) -> dict[str, tuple[Any, str]]:
    """The keys of the file's own sections (``[profiles]`` aside), each checked to exist."""
    known = set(all_paths())
    values: dict[str, tuple[Any, str]] = {}
    for name, table in raw.items():
        if name == PROFILES_KEY:
            continue
        if name not in SECTION_BY_NAME:
            if isinstance(table, Mapping):
                s = _suggest(name, list(SECTION_BY_NAME) + [PROFILES_KEY])
                hint = f"; did you mean [{s}]?" if s else ""
                problems.append(_Problem(name, f"unknown section [{name}]{hint} "
                                               f"(sections: {', '.join(SECTION_BY_NAME)}, {PROFILES_KEY})"))
            else:
                s = _field_path_by_name(name) or _suggest(name, all_paths())
                hint = f"; did you mean {s} (under [{s.split('.')[0]}])?" if s else ""
                problems.append(_Problem(name, f"top-level key {name} = {_show(table)} is outside any "
                                               f"section{hint}"))
            continue
        if not isinstance(table, Mapping):
            problems.append(_Problem(name, f"{name} = {_show(table)} must be a table [{name}], "
                                           f"got {_type_name(table)}"))
            continue
        for key, v in table.items():
            p = f"{name}.{key}"
            if p not in known:
                problems.append(_Problem(p, _unknown_path_message(p, "file")))
            else:
                values[p] = (v, "file")
    return values


def _profile_tables(profiles_raw: Any, problems: list[_Problem]) -> dict[str, dict[str, Any]]:
    """Every profile's overrides, flattened to key paths; all profiles are checked, selected or
    not (one that is not a table is a problem, and overrides nothing)."""
    known = set(all_paths())
    if not isinstance(profiles_raw, Mapping):
        problems.append(_Problem(PROFILES_KEY, f"{PROFILES_KEY} = {_show(profiles_raw)} must be a table of "
                                               f"[{PROFILES_KEY}.NAME] tables, got {_type_name(profiles_raw)}"))
        return {}
    profiles: dict[str, dict[str, Any]] = {}
    for pname, ptable in profiles_raw.items():
        origin = f"[{PROFILES_KEY}.{pname}]"
        profiles[pname] = flat = {}
        if not isinstance(ptable, Mapping):
            problems.append(_Problem(f"{PROFILES_KEY}.{pname}", f"{PROFILES_KEY}.{pname} = {_show(ptable)} must "
                                     f'be a table of "section.key" = value overrides, got {_type_name(ptable)}'))
            continue
        for p, v in _flatten(ptable):
            if p not in known:
                problems.append(_Problem(p, _unknown_path_message(p, origin)))
            elif p in flat:
                problems.append(_Problem(p, f"{p} is set twice in {origin}"))
            else:
                flat[p] = v
    return profiles


def _selected_profile(profiles: dict[str, dict[str, Any]], profile: str, src: str) -> dict[str, tuple[Any, str]]:
    """The selected profile's values; an unknown profile stops the load at once."""
    if profile not in profiles:
        avail = sorted(profiles)
        s = _suggest(profile, avail)
        hint = f"; did you mean '{s}'?" if s else ""
        listing = (f"available profiles: {', '.join(avail)}" if avail
                   else f"this spec defines no [{PROFILES_KEY}.NAME] tables")
        msg = f"{src}: unknown profile '{profile}'{hint} ({listing})"
        raise SpecError(msg, source=src, problems=[msg], keys=[None])
    return {p: (v, f"[{PROFILES_KEY}.{profile}]") for p, v in profiles[profile].items()}


def _override_values(overrides: Any, src: str, problems: list[_Problem]) -> dict[str, tuple[Any, str]]:
    if not isinstance(overrides, Mapping):
        raise SpecError(f"{src}: overrides must be a mapping of 'section.key' to value, got "
                        f"{type(overrides).__name__}", source=src)
    known = set(all_paths())
    values: dict[str, tuple[Any, str]] = {}
    for p, v in overrides.items():
        p = str(p)
        if p not in known:
            problems.append(_Problem(p, _unknown_path_message(p, "override")))
        else:
            values[p] = (v, "override")
    return values


def _config(values: Mapping[str, tuple[Any, str]], problems: list[_Problem]) -> str | None:
    """``experiment.config`` checked (None when missing or bad: a problem then)."""
    cfg_path = "experiment.config"
    cfg_field = SECTION_BY_NAME["experiment"].field("config")
    if cfg_path not in values:
        problems.append(_Problem(cfg_path, f"missing required key {cfg_path}: allowed {cfg_field.allowed_text()}"))
        return None
    try:
        v, origin = values[cfg_path]
        return _check_value(cfg_field, v, cfg_path, origin)
    except _Bad as exc:
        problems.append(_Problem(cfg_path, str(exc)))
        return None


def _section_values(sec: Section, values: Mapping[str, tuple[Any, str]], config: str | None, source: Path,
                    problems: list[_Problem]) -> dict[str, Any]:
    """Every key of section ``sec``: the given value checked, or its default (None where the
    key does not apply to ``config``, or where it is bad: a problem then)."""
    out: dict[str, Any] = {}
    for f in sec.fields:
        p = f"{sec.name}.{f.name}"
        if p == "experiment.config":
            out[f.name] = config
            continue
        applies = f.applies(config)
        if p in values:
            v, origin = values[p]
            out[f.name] = None
            if not applies:
                problems.append(_Problem(p, f"{p} = {_show(v)}{_origin_text(origin)} is not used by "
                                            f'experiment.config = "{config}": allowed only for '
                                            f"{', '.join(f.applies_to or CONFIGS)}; remove it"))
                continue
            try:
                out[f.name] = _check_value(f, v, p, origin)
            except _Bad as exc:
                problems.append(_Problem(p, str(exc)))
            continue
        default = f.default_for(config) if applies else None
        if default is REQUIRED:
            if config is not None:
                problems.append(_Problem(p, f"missing required key {p}: {f.doc} Allowed {f.allowed_text()}"))
            out[f.name] = None
        elif default is FILE_STEM:
            out[f.name] = _default_name(source)
        else:
            out[f.name] = _freeze(default)
    return out


def _default_name(source: Path) -> str:
    stem = source.stem or "experiment"
    stem = re.sub(r"[^A-Za-z0-9_.-]", "_", stem)
    return stem if re.match(r"^[A-Za-z0-9]", stem) else "x" + stem


def _error(src: str, problems: list[_Problem]) -> SpecError:
    msgs = [p.message for p in problems]
    if len(msgs) == 1:
        text = f"{src}: {msgs[0]}"
    else:
        text = f"{src}: {len(msgs)} problems:\n" + "\n".join(f"  - {m}" for m in msgs)
    return SpecError(text, source=src, problems=msgs, keys=[p.key for p in problems])


def format_spec(spec: Spec) -> str:
    """The fully resolved spec (defaults filled, profile applied) as TOML that :func:`load_spec` reads back.

    Keys not used by the spec's configuration are written as comments.  Profiles are not
    written: the output is already the merged result.
    """
    config = spec.experiment.config
    lines = [
        "# granflow experiment spec, fully resolved (defaults filled, profile applied)",
        f"# source: {format_string(str(spec.source)) if spec.source is not None else '(none)'}",
        f"# profile: {format_string(spec.profile) if spec.profile is not None else '(none)'}",
        "",
    ]
    for sec in SECTIONS:
        obj = getattr(spec, sec.name)
        lines.append(f"[{sec.name}]")
        for f in sec.fields:
            v = getattr(obj, f.name)
            if v is None:
                lines.append(f'# {f.name}: not used by config "{config}"')
            else:
                lines.append(f"{f.name} = {format_value(v)}")
        lines.append("")
    return "\n".join(lines)
