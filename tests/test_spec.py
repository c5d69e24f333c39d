"""Tests of granflow.spec: the TOML experiment specs of the paper's four configurations.

Paper values checked here: section 2.1 (contact model), 2.2 (planar shear), 4.1 (planar shear
with gravity), 4.2 (annular shear), 4.3 (vertical chute), and the NGF parameters of sections
2.2 and 4.
"""

from __future__ import annotations

import dataclasses
import subprocess
import sys
from pathlib import Path

import pytest

try:
    import tomllib
except ModuleNotFoundError:  # pragma: no cover
    import tomli as tomllib

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from granflow.spec import SECTIONS, SpecError, format_spec, load_spec, schema_reference_markdown
from granflow.spec.rules import RULES
from granflow.spec.schema import all_paths, lookup
from granflow.spec.toml_writer import format_value

ROOT = Path(__file__).resolve().parents[1]
EXP = ROOT / "experiments"
EXPERIMENTS = ["planar_shear", "planar_gravity", "annular", "chute"]
ANNULAR = EXP / "annular.toml"


def write(tmp_path: Path, text: str, name: str = "spec.toml") -> Path:
    p = tmp_path / name
    p.write_text(text, encoding="utf-8")
    return p


MINIMAL_CHUTE = """
[experiment]
config = "chute"
[geometry]
sizes = [10, 20]
[sweep]
mu_wall = [0.3, 0.4]
"""


def error_of(path, **kw) -> str:
    with pytest.raises(SpecError) as info:
        load_spec(path, **kw)
    return str(info.value)


# ------------------------------------------------------------------------------------------
# the four experiments
# ------------------------------------------------------------------------------------------


@pytest.mark.parametrize("profile", [None, "quick"])
@pytest.mark.parametrize("name", EXPERIMENTS)
def test_experiments_load_and_round_trip(name, profile, tmp_path):
    spec = load_spec(EXP / f"{name}.toml", profile=profile)
    assert spec.experiment.config == name
    assert spec.experiment.name == name
    assert spec.profile == profile
    text = format_spec(spec)
    tomllib.loads(text)  # valid TOML
    again = load_spec(write(tmp_path, text, "resolved.toml"))
    assert again == spec
    assert again.to_dict() == spec.to_dict()
    assert again.profile is None
    assert format_spec(again).split("\n", 3)[3] == text.split("\n", 3)[3]  # identical body


@pytest.mark.parametrize("name", EXPERIMENTS)
def test_experiments_paper_values(name):
    s = load_spec(EXP / f"{name}.toml")
    # section 2.1
    m = s.material
    assert (m.kn_over_P, m.kt_over_kn, m.e, m.mu_surf, m.polydispersity) == (1e4, 0.5, 0.1, 0.4, 0.2)
    # sections 2.2 and 4
    assert (s.ngf.mu_s, s.ngf.b, s.ngf.A) == (0.272, 1.168, 0.90)
    assert s.loading.g_p_over_sqrt_mkn == 100.0 and s.loading.P_wall == 1.0
    assert s.run.dt_over_tau_c == 0.01
    assert s.sweep.mode == ("gravity" if name == "chute" else "wall_speed")


def test_experiment_specific_paper_values():
    ps = load_spec(EXP / "planar_shear.toml")
    assert ps.geometry.sizes == (60.0,) and ps.geometry.length_over_d == 60.0
    assert ps.run.steady_displacement_over_d == 400 * 60 and ps.run.average_displacement_over_d == 250 * 60
    assert ps.run.snapshots == 1000
    assert all(0.02 < v < 0.2 for v in ps.sweep.v_tilde)

    pg = load_spec(EXP / "planar_gravity.toml")
    assert pg.geometry.sizes == (11.75, 23.5, 47.0, 93.5)
    assert pg.geometry.height_over_d == 60.0 and pg.geometry.length_over_d == 60.0
    assert (pg.run.steady_displacement_over_d, pg.run.average_displacement_over_d, pg.run.snapshots) == (
        5500.0, 5500.0, 2000)
    assert min(pg.sweep.v_tilde) == pytest.approx(1e-4) and max(pg.sweep.v_tilde) == pytest.approx(1e-1)
    assert len(pg.sweep.v_tilde) >= 6

    an = load_spec(ANNULAR)
    assert an.geometry.sizes == (11.0, 26.0, 51.0, 101.0)
    assert an.geometry.outer_radius_ratios() == (4.0, 2.0, 2.0, 2.0)
    assert an.geometry.wall_grain_diameter == 2.0
    assert (an.run.steady_displacement_over_d, an.run.average_displacement_over_d, an.run.snapshots) == (
        48.0, 48.0, 1000)
    assert an.geometry.length_over_d is None and an.sweep.mu_wall is None

    ch = load_spec(EXP / "chute.toml")
    assert ch.geometry.sizes == (10.0, 20.0, 30.0, 40.0, 60.0) and ch.geometry.length_over_d == 60.0
    assert ch.run.steady_time == ch.run.average_time == 19470.0 and ch.run.snapshots == 5000
    assert (ch.run.ekin_flow, ch.run.ekin_arrest) == (1e-2, 1e-7)
    assert min(ch.sweep.mu_wall) <= 0.3 and max(ch.sweep.mu_wall) >= 0.6
    assert ch.sweep.v_tilde is None and ch.run.steady_displacement_over_d is None


@pytest.mark.parametrize("name", EXPERIMENTS)
def test_quick_profile_is_reduced(name):
    full = load_spec(EXP / f"{name}.toml")
    quick = load_spec(EXP / f"{name}.toml", profile="quick")
    assert len(quick.geometry.sizes) <= len(full.geometry.sizes)
    assert max(quick.geometry.sizes) <= max(full.geometry.sizes)
    assert quick.geometry.sizes != full.geometry.sizes or quick.geometry.length_over_d != full.geometry.length_over_d
    assert 0.05 <= quick.run.dt_over_tau_c <= 0.1
    sweep = "mu_wall" if name == "chute" else "v_tilde"
    assert len(getattr(quick.sweep, sweep)) < len(getattr(full.sweep, sweep))
    if name == "chute":
        assert quick.run.steady_time < full.run.steady_time
    elif name == "annular":
        # the demo's annulus is a warm chain past the start-up transient: its first point
        # shears longer than the paper's 48 d (100-150 d of transient), its others 15 d, and
        # every average is shorter
        assert quick.run.warm_start and quick.run.warm_steady_fraction * \
            quick.run.steady_displacement_over_d < full.run.steady_displacement_over_d
        assert quick.run.average_displacement_over_d < full.run.average_displacement_over_d
    else:
        assert quick.run.steady_displacement_over_d < full.run.steady_displacement_over_d
    text = (EXP / f"{name}.toml").read_text()
    assert "docs/accuracy.md" in text and "section" in text.splitlines()[0]


# ------------------------------------------------------------------------------------------
# errors: unknown keys, ranges, types
# ------------------------------------------------------------------------------------------


def test_unknown_key_did_you_mean(tmp_path):
    p = write(tmp_path, ANNULAR.read_text().replace("\nmu_surf = 0.4", "\nmu_surff = 0.4"))
    msg = error_of(p)
    assert str(p) in msg
    assert "material.mu_surff" in msg and "did you mean material.mu_surf?" in msg


def test_unknown_key_in_wrong_section_suggests_right_section(tmp_path):
    p = write(tmp_path, MINIMAL_CHUTE + "\n[material]\nsizes = [3]\n")
    msg = error_of(p)
    assert "material.sizes" in msg and "geometry.sizes" in msg


def test_unknown_section(tmp_path):
    p = write(tmp_path, MINIMAL_CHUTE + "\n[ngff]\nA = 0.9\n")
    msg = error_of(p)
    assert str(p) in msg and "[ngff]" in msg and "did you mean [ngf]?" in msg


def test_out_of_range_names_key_value_and_range(tmp_path):
    p = write(tmp_path, ANNULAR.read_text().replace("\ne = 0.1", "\ne = 1.5"))
    msg = error_of(p)
    assert str(p) in msg and "material.e" in msg and "1.5" in msg and "0 < e <= 1" in msg


@pytest.mark.parametrize(
    "path,value,ok",
    [
        ("material.e", 1.0, True),  # inclusive upper bound
        ("material.e", 0.0, False),  # exclusive lower bound
        ("material.polydispersity", 0.5, False),
        ("material.polydispersity", 0.0, True),
        ("run.dt_over_tau_c", 0.11, True),
        ("run.dt_over_tau_c", 0.1100001, False),
        ("material.kn_over_P", 99.0, False),
        ("ngf.mu_s", 2.0, False),
        ("run.threads", -1, False),
        ("run.snapshots", 0, False),
        ("geometry.outer_radius_over_R", 1.0, False),
        ("sweep.v_tilde", [1e-3, -1e-3], False),
    ],
)
def test_bounds(path, value, ok):
    if ok:
        load_spec(ANNULAR, overrides={path: value})
    else:
        msg = error_of(ANNULAR, overrides={path: value})
        assert path in msg and "allowed" in msg and "set by override" in msg


@pytest.mark.parametrize(
    "path,value,expect",
    [
        ("material.e", "0.1", "expected a number, got a string"),
        ("material.e", True, "expected a number, got a boolean"),
        ("run.snapshots", 100.0, "expected an integer, got a float"),
        ("run.snapshots", False, "expected an integer, got a boolean"),
        ("output.figures", 1, "expected true or false, got an integer"),
        ("experiment.description", 3, "expected a string, got an integer"),
        ("geometry.sizes", 11.0, "expected an array of numbers, got a float"),
        ("geometry.sizes", [11.0, "26"], "geometry.sizes[1]"),
        ("material.precision", "float16", 'one of "float64", "float32"'),
    ],
)
def test_wrong_type(path, value, expect):
    msg = error_of(ANNULAR, overrides={path: value})
    assert path in msg and expect in msg and str(ANNULAR) in msg


def test_ints_accepted_for_floats_and_stored_as_float():
    s = load_spec(ANNULAR, overrides={"geometry.sizes": [11, 26], "geometry.outer_radius_over_R": 3,
                                      "material.e": 1})
    assert s.geometry.sizes == (11.0, 26.0) and all(type(x) is float for x in s.geometry.sizes)
    assert type(s.material.e) is float and s.geometry.outer_radius_ratios() == (3.0, 3.0)


def test_unsorted_and_empty_lists():
    assert "strictly increasing" in error_of(ANNULAR, overrides={"sweep.v_tilde": [1e-2, 1e-3]})
    assert "length >= 1" in error_of(ANNULAR, overrides={"sweep.v_tilde": []})
    assert load_spec(ANNULAR, overrides={"ngf.flowcurve_mu_wall": []}).ngf.flowcurve_mu_wall == ()


def test_choice_did_you_mean():
    msg = error_of(ANNULAR, overrides={"run.backend": "cdua"})
    assert "run.backend" in msg and '"cdua"' in msg and 'did you mean "cuda"?' in msg
    msg = error_of(ANNULAR, overrides={"run.loop": "paralel"})
    assert "run.loop" in msg and 'did you mean "parallel"?' in msg


def test_run_loop_reaches_the_engine_options():
    from granflow.scenes.options import engine_options

    assert engine_options(load_spec(ANNULAR))["loop"] == "auto"
    spec = load_spec(ANNULAR, overrides={"run.loop": "parallel"})
    assert engine_options(spec)["loop"] == "parallel"


def test_several_problems_are_all_reported(tmp_path):
    p = write(tmp_path, MINIMAL_CHUTE + "\n[material]\ne = 2\nmu_surf = -1\n")
    with pytest.raises(SpecError) as info:
        load_spec(p)
    assert len(info.value.problems) == 2 and "2 problems" in str(info.value)
    assert set(info.value.keys) == {"material.e", "material.mu_surf"}


# ------------------------------------------------------------------------------------------
# profiles and overrides
# ------------------------------------------------------------------------------------------


def test_bad_profile_name_lists_available():
    msg = error_of(ANNULAR, profile="quik")
    assert str(ANNULAR) in msg and "'quik'" in msg and "available profiles: paper1, paper_sizes, quick, ramps" in msg
    assert "did you mean 'quick'?" in msg


def test_profile_on_spec_without_profiles(tmp_path):
    msg = error_of(write(tmp_path, MINIMAL_CHUTE), profile="quick")
    assert "unknown profile 'quick'" in msg and "no [profiles.NAME]" in msg


def test_profile_override_to_unknown_key(tmp_path):
    p = write(tmp_path, MINIMAL_CHUTE + '\n[profiles.fast]\n"run.dt_over_tau" = 0.05\n')
    for profile in ("fast", None):  # profile keys are checked even when not selected
        msg = error_of(p, profile=profile)
        assert str(p) in msg and "run.dt_over_tau" in msg and "did you mean run.dt_over_tau_c?" in msg
        assert "[profiles.fast]" in msg


def test_profile_nested_form_and_precedence(tmp_path):
    p = write(tmp_path, MINIMAL_CHUTE + '\n[profiles.fast]\n"run.dt_over_tau_c" = 0.05\n'
                                        "[profiles.fast.geometry]\nsizes = [12]\n")
    s = load_spec(p, profile="fast")
    assert s.geometry.sizes == (12.0,) and s.run.dt_over_tau_c == 0.05 and s.profile == "fast"
    assert load_spec(p).geometry.sizes == (10.0, 20.0)
    s2 = load_spec(p, profile="fast", overrides={"geometry.sizes": [11]})
    assert s2.geometry.sizes == (11.0,)  # overrides win over the profile


def test_profile_nested_unknown_key(tmp_path):
    p = write(tmp_path, MINIMAL_CHUTE + "\n[profiles.fast.geometry]\nsize = [12]\n")
    msg = error_of(p, profile="fast")
    assert "geometry.size" in msg and "did you mean geometry.sizes?" in msg


def test_profile_bad_value_names_profile(tmp_path):
    p = write(tmp_path, MINIMAL_CHUTE + '\n[profiles.fast]\n"run.dt_over_tau_c" = 0.5\n')
    load_spec(p)  # values of unselected profiles are not used
    msg = error_of(p, profile="fast")
    assert "run.dt_over_tau_c = 0.5" in msg and "[profiles.fast]" in msg and "<= 0.11" in msg


def test_override_unknown_key():
    msg = error_of(ANNULAR, overrides={"geometry.sizez": [11]})
    assert "geometry.sizez" in msg and "did you mean geometry.sizes?" in msg


# ------------------------------------------------------------------------------------------
# file and syntax errors
# ------------------------------------------------------------------------------------------


def test_invalid_toml_syntax(tmp_path):
    p = write(tmp_path, '[experiment]\nconfig = "chute"\nseed = = 3\n')
    msg = error_of(p)
    assert str(p) in msg and "invalid TOML" in msg and "line 3" in msg


def test_missing_file(tmp_path):
    msg = error_of(tmp_path / "nope.toml")
    assert "nope.toml" in msg and "no such spec file" in msg


# ------------------------------------------------------------------------------------------
# defaults and cross-field rules
# ------------------------------------------------------------------------------------------


def test_defaults_filled_from_schema(tmp_path):
    s = load_spec(write(tmp_path, MINIMAL_CHUTE, "my-run.toml"))
    assert s.experiment.name == "my-run" and s.experiment.seed == 0
    assert s.sweep.mode == "gravity" and s.sweep.refine_bounds is True
    assert s.run.snapshots == 5000 and s.run.steady_time == 19470.0  # section 4.3
    assert s.material.e == 0.1 and s.ngf.A == 0.9
    assert s.run.steady_displacement_over_d is None  # not used by the chute
    pg = load_spec(write(tmp_path, '[experiment]\nconfig = "planar_gravity"\n[geometry]\nsizes = [47]\n'
                                   "[sweep]\nv_tilde = [1e-3]\n"))
    assert pg.run.snapshots == 2000 and pg.run.steady_displacement_over_d == 5500.0  # section 4.1


def test_missing_required(tmp_path):
    p = write(tmp_path, '[experiment]\nconfig = "annular"\n[geometry]\nsizes = [11]\n')
    msg = error_of(p)
    assert "missing required key sweep.v_tilde" in msg
    msg = error_of(write(tmp_path, "[geometry]\nsizes = [11]\n"))
    assert "missing required key experiment.config" in msg and '"annular"' in msg


def test_sweep_mode_must_fit_config():
    msg = error_of(ANNULAR, overrides={"sweep.mode": "gravity"})
    assert "sweep.mode" in msg and '"gravity"' in msg and 'allowed "wall_speed"' in msg


def test_outer_radius_list_length_must_match_sizes():
    msg = error_of(ANNULAR, overrides={"geometry.outer_radius_over_R": [4.0, 2.0]})
    assert "geometry.outer_radius_over_R" in msg and "one entry per size" in msg


def test_key_not_used_by_config_is_an_error():
    msg = error_of(ANNULAR, overrides={"run.steady_time": 100.0})
    assert "run.steady_time" in msg and "only for chute" in msg


def test_other_cross_rules(tmp_path):
    p = write(tmp_path, MINIMAL_CHUTE)
    assert "locus_size_max" in error_of(p, overrides={"ngf.locus_size_min": 300.0})
    assert "ekin_flow" in error_of(p, overrides={"run.ekin_arrest": 0.1})
    assert "median_filter_width" in error_of(p, overrides={"run.snapshots": 5, "run.median_filter_width": 7})
    assert "odd" in error_of(p, overrides={"run.median_filter_width": 8})
    assert "wall grain" in error_of(ANNULAR, overrides={"geometry.sizes": [1.5, 26, 51, 101]})


# ------------------------------------------------------------------------------------------
# Spec object, writer
# ------------------------------------------------------------------------------------------


def test_spec_is_frozen_and_to_dict_is_plain():
    s = load_spec(ANNULAR)
    with pytest.raises(dataclasses.FrozenInstanceError):
        s.material.e = 0.5
    d = s.to_dict()
    assert list(d) == [sec.name for sec in SECTIONS]
    assert d["geometry"]["sizes"] == [11.0, 26.0, 51.0, 101.0] and isinstance(d["geometry"]["sizes"], list)
    assert d["run"]["steady_time"] is None


def test_schema_table_is_complete():
    for sec in SECTIONS:
        for f in sec.fields:
            assert f.doc, f"{sec.name}.{f.name} has no doc"
            assert lookup(f"{sec.name}.{f.name}") is f
    assert len(all_paths()) == len(set(all_paths()))
    assert all(r.doc for r in RULES)


@settings(max_examples=60, deadline=None)
@given(st.text(max_size=40))
def test_writer_string_round_trip(s):
    assert tomllib.loads(f"x = {format_value(s)}")["x"] == s


@settings(max_examples=60, deadline=None)
@given(st.floats(allow_nan=False, allow_infinity=False))
def test_writer_float_round_trip(x):
    y = tomllib.loads(f"x = {format_value(x)}")["x"]
    assert y == x and type(y) is float


_CROSS_FIELDS = {"locus_size_min", "locus_size_max", "wall_grain_diameter", "outer_radius_over_R"}
_FLOAT_PATHS = [
    f"{sec.name}.{f.name}" for sec in SECTIONS for f in sec.fields
    if f.kind == "float" and f.applies(("annular")) and f.name not in _CROSS_FIELDS
]


@settings(max_examples=80, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.data())
def test_property_in_range_accepted_out_of_range_rejected(data):
    path = data.draw(st.sampled_from(_FLOAT_PATHS))
    f = lookup(path)
    x = data.draw(st.floats(min_value=f.min, max_value=f.max, exclude_min=not f.min_inclusive,
                            exclude_max=not f.max_inclusive, allow_nan=False, allow_infinity=False))
    s = load_spec(ANNULAR, overrides={path: x})
    assert getattr(getattr(s, path.split(".")[0]), f.name) == x
    outside = []
    if f.min is not None:
        outside.append(st.floats(max_value=f.min, exclude_max=f.min_inclusive, allow_nan=False))
    if f.max is not None:
        outside.append(st.floats(min_value=f.max, exclude_min=f.max_inclusive, allow_nan=False))
    bad = data.draw(st.one_of(*outside))
    msg = error_of(ANNULAR, overrides={path: bad})
    assert path in msg and "allowed" in msg


# ------------------------------------------------------------------------------------------
# CLI and generated docs
# ------------------------------------------------------------------------------------------


def _cli(*args: str, cwd: Path = ROOT) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "granflow.cli", "check", *args], cwd=cwd,
                          capture_output=True, text=True, timeout=60)


def test_cli_check_prints_resolved_toml():
    r = _cli("experiments/annular.toml")
    assert r.returncode == 0, r.stderr
    data = tomllib.loads(r.stdout)
    assert data["geometry"]["outer_radius_over_R"] == [4.0, 2.0, 2.0, 2.0]
    assert data["ngf"]["A"] == 0.9 and "profiles" not in data
    r = _cli("experiments/annular.toml", "--profile", "quick")
    quick = tomllib.loads(r.stdout)
    assert r.returncode == 0 and quick["geometry"]["sizes"] == [26.0, 51.0]
    assert quick["run"]["dt_over_tau_c"] == 0.1


@pytest.mark.parametrize(
    "text,extra",
    [
        (MINIMAL_CHUTE + "\n[material]\nee = 0.1\n", ()),
        ('[experiment]\nconfig = "chute\n', ()),
        (MINIMAL_CHUTE, ("--profile", "nope")),
    ],
)
def test_cli_bad_spec_exits_2_without_traceback(tmp_path, text, extra):
    p = write(tmp_path, text)
    r = _cli(str(p), *extra)
    assert r.returncode == 2
    assert r.stderr.startswith("granflow: ") and str(p) in r.stderr
    assert "Traceback" not in r.stderr and r.stdout == ""


def test_docs_spec_md_is_up_to_date():
    doc = ROOT / "docs" / "spec.md"
    assert doc.read_text(encoding="utf-8") == schema_reference_markdown(), (
        "docs/spec.md is stale; run: python tools/gen_spec_docs.py")
    text = schema_reference_markdown()
    for path in all_paths():
        section, key = path.split(".")
        assert f"## [{section}]" in text and f"| `{key}` |" in text


def test_gen_spec_docs_check(tmp_path):
    tool = ROOT / "tools" / "gen_spec_docs.py"
    ok = subprocess.run([sys.executable, str(tool), "--check"], capture_output=True, text=True, timeout=60)
    assert ok.returncode == 0, ok.stdout + ok.stderr
    stale = write(tmp_path, "old\n", "spec.md")
    r = subprocess.run([sys.executable, str(tool), "--check", "--output", str(stale)], capture_output=True,
                       text=True, timeout=60)
    assert r.returncode == 1 and "stale" in r.stderr
    r = subprocess.run([sys.executable, str(tool), "--output", str(stale)], capture_output=True, text=True,
                       timeout=60)
    assert r.returncode == 0 and stale.read_text(encoding="utf-8") == schema_reference_markdown()
