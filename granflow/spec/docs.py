"""Render the schema (:mod:`granflow.spec.schema`) as the markdown reference docs/spec.md."""

from __future__ import annotations

from granflow.spec.fields import CONFIGS, FILE_STEM, REQUIRED, SIZE_MEANING, SWEEP_MODE, ByConfig, Field
from granflow.spec.rules import RULES
from granflow.spec.schema import RESUME_SCOPES, SECTIONS
from granflow.spec.toml_writer import format_value


def _cell(text: str) -> str:
    return text.replace("|", "\\|").replace("\n", " ")


def _default_text(f: Field) -> str:
    d = f.default
    if d is REQUIRED:
        return "**required**"
    if d is FILE_STEM:
        return "file stem"
    if isinstance(d, ByConfig):
        return "; ".join(f"{c}: `{format_value(v)}`" for c, v in d.values.items())
    return f"`{format_value(d)}`"


def _applies_text(f: Field) -> str:
    return "all" if f.applies_to is None else ", ".join(f.applies_to)


#: the resume column of the key tables (the scopes of schema.RESUME_SCOPES, in short)
_RESUME_SHORT = {"point": "blocks", "size": "blocks (its entry)", "value": "own value",
                 "ramp": "blocks ramps", "free": "free"}


def _resume_section(w) -> None:
    w("## What `granflow run --resume` checks")
    w("")
    w("A resume continues a run as if it had never been interrupted, bit for bit, so it")
    w("refuses what it cannot honour. Every point of the run store (`store.zarr`) records,")
    w("when it is created, the resolved spec entries it depends on (with a SHA-256 of them)")
    w("and a SHA-256 of the source its bits pass through (`granflow/dem`, `units.py`,")
    w("`scenes`, `measure`, the point protocol and its stopping rules: ENGINE_SOURCES of")
    w("`granflow/runner/resume.py`). `--resume` compares them with what the spec and the")
    w("installed code give now, before anything is written;")
    w("if any differ it stops with exit status 2 and one line naming each key with its old")
    w("and new value (or the engine hashes), and the two ways on: run again without")
    w("`--resume` into a new folder (`--out NEW`), or undo the edit. The run folder is left")
    w("byte for byte as it was. Points of stores written before these records existed are")
    w("compared with the spec the store was created with, and their engine is not checked.")
    w("")
    w("The *resume* column of the tables below says what a change of each key does:")
    w("")
    w("| resume | scope |")
    w("|---|---|")
    for scope, text in RESUME_SCOPES.items():
        w(f"| {_RESUME_SHORT[scope]} | {_cell(text)} |")
    w("")
    w("\"Physics\" includes the bits: `run.backend`, `material.precision`, `run.loop` and")
    w("`run.neighbour_skin` block, because they change the last bits of a trajectory and a")
    w("resumed point would mix two of them; `run.threads` does not (the serial loop runs on")
    w("one thread, the parallel loop is bitwise the same for every thread count), nor does")
    w("the executor (`--workers`, `--scheduler`). `output.snapshot_stresses` and")
    w("`output.snapshot_contacts` block: they decide what a point stores with each snapshot;")
    w("`run.warm_steady_fraction` counts only with `run.warm_start = true`.")
    w("")
    w("A resume also reads back what it keeps: a point whose checkpoint is damaged (a file")
    w("cut short or deleted, a full disk) continues from the previous checkpoint (the two")
    w("newest are kept) or starts again, and a finished point whose stored data is damaged")
    w("is computed again; each case is said in one line. Two `granflow run` processes never")
    w("write into one store: the driver holds `store.zarr.lock` (its pid and host) while it")
    w("runs, a second one stops with a message naming the holder, and the lock of a process")
    w("that no longer runs on this host is taken over (docs/cluster.md).")
    w("")


def _intro_sections(w) -> None:
    """Units, configurations, values and profiles: what holds for every key."""
    w("## Units")
    w("")
    w("Everything is dimensionless in the paper's units: lengths in the mean grain diameter d,")
    w("densities in rho_s, stresses in P_wall (d = rho_s = P_wall = 1) and energies in P_wall d^2")
    w("(section 4.3). A spec's durations are the paper's, in sqrt(m/P_wall) with")
    w("m = rho_s pi d^2 / 4 (section 2.1), converted once at load into the engine's time unit")
    w("d sqrt(rho_s/P_wall) = 1.128 sqrt(m/P_wall), in which run.log, the store and results.json")
    w("give their times.")
    w("The DEM time step is given in the paper's collision time")
    w("tau_c = sqrt(m (pi^2 + ln^2 e) / (4 k_n)) (section 2.1).")
    w("")
    w("## Configurations")
    w("")
    w("| `experiment.config` | `geometry.sizes` is | `sweep.mode` |")
    w("|---|---|---|")
    for c in CONFIGS:
        w(f"| `{c}` | {_cell(SIZE_MEANING[c])} | `{SWEEP_MODE[c]}` |")
    w("")
    w("Keys whose *applies to* column does not list the configuration must not be given;")
    w("they resolve to nothing and `granflow check` prints them as comments.")
    w("")
    w("## Values")
    w("")
    w("Ints are accepted where floats are expected; booleans are never numbers; NaN and")
    w("infinities are rejected. Lists must have at least one entry unless the table says")
    w("otherwise, and every entry is range-checked. Unknown sections and keys are errors")
    w("(with a did-you-mean suggestion).")
    w("")
    w("## Profiles")
    w("")
    w("A spec may carry `[profiles.NAME]` tables of overrides, selected with `--profile NAME`")
    w("(or `load_spec(path, profile=NAME)`). Keys are dotted paths to any key of the schema,")
    w("either quoted or as nested tables:")
    w("")
    w("```toml")
    w("[profiles.quick]")
    w('"geometry.sizes" = [11, 26]')
    w('"run.dt_over_tau_c" = 0.05')
    w("")
    w("[profiles.quick.sweep]   # the same as \"sweep.v_tilde\" = [...]")
    w("v_tilde = [1e-3, 1e-2]")
    w("```")
    w("")
    w("The keys of every profile are checked whether or not it is selected; values are checked")
    w("after merging (file, then profile, then `overrides`), and an error caused by a profile")
    w("value names the profile.")
    w("")


def schema_reference_markdown() -> str:
    """The markdown reference of every section and key: meaning, unit, default, allowed values.

    Generated from :data:`~granflow.spec.schema.SECTIONS` and :data:`~granflow.spec.schema.RULES`;
    ``tools/gen_spec_docs.py`` writes it to docs/spec.md.
    """
    out: list[str] = []
    w = out.append
    w("# Experiment spec reference")
    w("")
    w("<!-- Generated by tools/gen_spec_docs.py from granflow/spec/schema.py; do not edit by hand. -->")
    w("")
    w("An experiment is a TOML file read by `granflow.spec.load_spec` and checked with")
    w("`granflow check FILE [--profile NAME]`, which prints the fully resolved spec.")
    w("The parameter values are those of Liu & Henann, Soft Matter 2018 (sections 2.1, 2.2, 4.1-4.3).")
    w("")
    _intro_sections(w)
    _resume_section(w)
    for sec in SECTIONS:
        w(f"## [{sec.name}]")
        w("")
        w(sec.doc)
        w("")
        w("| key | type | unit | default | allowed | applies to | resume | meaning |")
        w("|---|---|---|---|---|---|---|---|")
        for f in sec.fields:
            w(f"| `{f.name}` | {f.type_text()} | {_cell(f.unit)} | {_cell(_default_text(f))} | "
              f"{_cell(f.allowed_text())} | {_cell(_applies_text(f))} | "
              f"{_RESUME_SHORT[f.resume]} | {_cell(f.doc)} |")
        w("")
    w("## Cross-field rules")
    w("")
    for r in RULES:
        w(f"- {r.doc}")
    w("")
    return "\n".join(out)
