"""Typed, validated experiment specs (TOML) for granflow.

``load_spec(path, profile=None, overrides=None)`` reads a TOML experiment file into a frozen
:class:`Spec` (sections ``experiment, material, geometry, loading, sweep, run, ngf, output``),
with the paper's values as defaults (Liu & Henann, Soft Matter 2018, sections 2.1, 2.2 and
4.1-4.3).  ``format_spec`` writes the resolved spec back as TOML, ``schema_reference_markdown``
renders the schema for docs/spec.md, and every problem is a :class:`SpecError`.
"""

from granflow.spec.docs import schema_reference_markdown
from granflow.spec.fields import CONFIGS, Field, Section
from granflow.spec.loader import SpecError, format_spec, load_spec
from granflow.spec.model import NGF, Experiment, Geometry, Loading, Material, Output, Run, Spec, Sweep
from granflow.spec.rules import RULES
from granflow.spec.schema import SECTIONS

__all__ = [
    "CONFIGS",
    "NGF",
    "RULES",
    "SECTIONS",
    "Experiment",
    "Field",
    "Geometry",
    "Loading",
    "Material",
    "Output",
    "Run",
    "Section",
    "Spec",
    "SpecError",
    "Sweep",
    "format_spec",
    "load_spec",
    "schema_reference_markdown",
]
