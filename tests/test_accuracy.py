"""granflow accuracy: the study runner on a tiny case, the Pareto front, bad study files."""

import json
from pathlib import Path

import pytest

from granflow.runner.accuracy import StudyError, load_study, pareto, settings

ROOT = Path(__file__).resolve().parents[1]


def test_pareto_front():
    pts = [(1.0, 0.5), (2.0, 0.1), (3.0, 0.2), (0.5, 0.9), (2.0, 0.05)]
    assert pareto(pts) == {0, 3, 4}      # (2, 0.1) and (3, 0.2) are dominated by (2, 0.05)


def test_settings_change_one_key_at_a_time():
    st = load_study(ROOT / "experiments" / "accuracy_planar.toml")
    s = settings(st)
    assert s[0]["name"] == "reference"
    for row in s[1:]:
        diff = {k for k in row["overrides"] if row["overrides"][k] != s[0]["overrides"].get(k)}
        assert diff == {row["knob"]}


def test_bad_study_names_the_key(tmp_path):
    p = tmp_path / "s.toml"
    p.write_text('[study]\nspec = "x.toml"\n')
    with pytest.raises(StudyError, match=r"\[\[knob\]\]"):
        load_study(p)
    p.write_text('[study]\nspec = "x.toml"\n[[knob]]\nkey = "run.dt_over_tau_c"\n')
    with pytest.raises(StudyError, match="values"):
        load_study(p)


def test_tiny_study_runs_and_resumes(tmp_path, monkeypatch):
    import granflow.runner.accuracy as accuracy
    from granflow.cli import main

    study = tmp_path / "tiny.toml"
    study.write_text(f"""
[study]
spec = "{ROOT / 'experiments' / 'planar_shear.toml'}"
size = 0
value = 0.2
[reference]
"geometry.sizes" = [10.0]
"geometry.length_over_d" = 10.0
"run.dt_over_tau_c" = 0.02
"run.steady_displacement_over_d" = 20.0
"run.average_displacement_over_d" = 20.0
"run.snapshots" = 10
[[knob]]
key = "run.dt_over_tau_c"
values = [0.1]
""")
    out = tmp_path / "out"
    assert main(["accuracy", str(study), "--out", str(out)]) == 0
    res = json.loads((out / "accuracy.json").read_text())
    ref, coarse = res["rows"]
    assert coarse["knob_value"] == 0.1
    assert coarse["steps"] < ref["steps"] / 4          # 5x the step: 5x fewer steps
    assert coarse["error"] == pytest.approx(abs(coarse["value"] - ref["value"]))
    assert (out / "accuracy.png").stat().st_size > 5000
    # a second call reuses every stored setting: no point is run (one would fail here) and
    # the stored settings are not rewritten
    partial = out / "accuracy.partial.json"
    before = (partial.read_bytes(), partial.stat().st_mtime_ns)
    real_run_point = accuracy.run_point
    computed = []

    def no_run(spec, **kw):
        raise AssertionError("a stored setting was computed again")

    monkeypatch.setattr(accuracy, "run_point", no_run)
    assert main(["accuracy", str(study), "--out", str(out)]) == 0
    assert (partial.read_bytes(), partial.stat().st_mtime_ns) == before
    again = json.loads((out / "accuracy.json").read_text())
    assert again["rows"] == res["rows"]          # wall times included: the stored rows
    # interrupted after the reference (the coarse setting not stored): the resumed study runs
    # the coarse setting alone, and reuses the reference's row as stored
    stored = json.loads(partial.read_text())
    (coarse_key,) = [k for k, row in stored.items() if row["knob_value"] == 0.1]
    del stored[coarse_key]
    partial.write_text(json.dumps(stored))

    def counted(spec, **kw):
        computed.append(spec.run.dt_over_tau_c)
        return real_run_point(spec, **kw)

    monkeypatch.setattr(accuracy, "run_point", counted)
    assert main(["accuracy", str(study), "--out", str(out)]) == 0
    assert computed == [0.1]
    resumed = json.loads((out / "accuracy.json").read_text())["rows"]
    # (the Pareto flag is recomputed from both rows' wall times: left out)
    assert {k: v for k, v in resumed[0].items() if k != "pareto"} == \
        {k: v for k, v in res["rows"][0].items() if k != "pareto"}
    assert resumed[1]["value"] == res["rows"][1]["value"]       # (runs are deterministic)
