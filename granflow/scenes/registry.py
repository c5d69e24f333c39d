"""The scene table: every configuration granflow runs, by name.

A configuration is one package under ``granflow/scenes/`` (its packing and its scene class,
:mod:`granflow.scenes.protocol`) and one entry of :data:`TABLE`.  The runner, the plots, the
CLI and the spec look a configuration up here (:func:`configuration`) instead of knowing it by
name; a configuration defined elsewhere joins with :func:`register` (a test's toy cell, a
user's own), and from then on ``experiment.config = "<its name>"`` runs it.
"""

from __future__ import annotations

from granflow.scenes.annular import Annular
from granflow.scenes.chute import Chute
from granflow.scenes.inclined import Inclined
from granflow.scenes.planar_gravity import PlanarGravity
from granflow.scenes.planar_shear import PlanarShear

#: the configurations by name, in the order the paper presents them
TABLE: dict[str, type] = {c.name: c for c in (PlanarShear, PlanarGravity, Annular, Chute,
                                             Inclined)}


def register(configuration: type, *, replace: bool = False) -> type:
    """Add a configuration (a class implementing :class:`~granflow.scenes.protocol.
    Configuration`, usually a subclass of :class:`~granflow.scenes.base.SceneBase`) to the
    table under its ``name``; returns it (so it can decorate the class)."""
    name = configuration.name
    # the one method the base class cannot default: what drives the cell at a sweep value
    if not callable(getattr(configuration, "drive", None)):
        raise TypeError(f"configuration {name!r} ({configuration.__name__}) defines no "
                        f"drive(value): the wall speeds and body forces at a sweep value")
    if not replace and name in TABLE and TABLE[name] is not configuration:
        raise ValueError(f"a configuration {name!r} is registered already")
    TABLE[name] = configuration
    return configuration


def unregister(name: str) -> None:
    """Remove a configuration from the table (a test's toy, when it is done)."""
    TABLE.pop(name, None)


def names() -> tuple[str, ...]:
    """The registered configurations' names."""
    return tuple(TABLE)


def configuration(name: str) -> type:
    """The configuration registered as ``name`` (ValueError naming the registered ones)."""
    try:
        return TABLE[name]
    except KeyError:
        raise ValueError(f"unknown configuration {name!r}; registered: "
                         f"{', '.join(TABLE)}") from None


def of_spec(spec) -> type:
    """The configuration of a spec (``experiment.config``)."""
    return configuration(spec.experiment.config)


def by_ngf_config(ngf_config: str) -> type:
    """The configuration whose NGF model is ``ngf_config`` (:mod:`granflow.ngf.fields`)."""
    for c in TABLE.values():
        if c.ngf_config == ngf_config:
            return c
    raise ValueError(f"no configuration has the NGF model {ngf_config!r}")


def build_scene(spec, index: int, *, progress=None, cache: bool = True):
    """The scene of size ``spec.geometry.sizes[index]`` (packing prepared or from the cache)."""
    return of_spec(spec).build(spec, index, progress=progress, cache=cache)
