"""`granflow run --resume` refuses what it cannot honour, and survives a damaged store.

* A resume with a spec whose entries differ from those a stored point was computed with --
  or with another engine source -- stops before anything is written: exit status 2, one
  line naming each key with its old and new value and the two ways on; every file of the
  run folder is byte-for-byte unchanged.  Entries that cannot change a point (the NGF model,
  figures, threads, names) do not block.
* A damaged store (a checkpoint chunk cut short, a checkpoint array deleted, a snapshot
  chunk of a finished point cut short): the resume falls back to the previous checkpoint or
  computes the point again, says so, and ends bitwise like an uninterrupted run; `info`,
  `render` and `export` name the broken array in one line, no traceback, exit status 2.

One tiny planar-shear point (10 d x 10 d, ~4e4 steps) runs in this process for the fixture
and for each resume.
"""

from __future__ import annotations

import hashlib
import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from granflow.cli import main
from granflow.store import RunStore

ROOT = Path(__file__).resolve().parents[1]
SHEAR = ROOT / "experiments" / "planar_shear.toml"
POINT = "s0-0.1"

TINY = {"geometry.sizes": [10.0], "geometry.length_over_d": 10.0, "sweep.v_tilde": [0.1],
        "run.dt_over_tau_c": 0.05, "run.steady_displacement_over_d": 20.0,
        "run.average_displacement_over_d": 20.0, "run.snapshots": 20, "output.figures": False}


def spec_file(folder: Path, name: str = "tiny.toml", **profile) -> Path:
    """experiments/planar_shear.toml with the profile "tiny": TINY, changed or extended by
    ``profile`` (``material__mu_surf=0.5`` -> "material.mu_surf" = 0.5)."""
    from granflow.spec.toml_writer import format_value

    entries = dict(TINY, **{k.replace("__", "."): v for k, v in profile.items()})
    text = "\n[profiles.tiny]\n" + "".join(
        f'"{k}" = {format_value(tuple(v) if isinstance(v, list) else v)}\n'
        for k, v in entries.items())
    path = folder / name
    path.write_text(SHEAR.read_text() + text)
    return path


def run(spec: Path, out: Path, *more: str) -> int:
    return main(["run", str(spec), "--profile", "tiny", "--out", str(out), "--workers", "1",
                 *more])


def tree_hashes(folder: Path) -> dict[str, str]:
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}


def gf(*args):
    return subprocess.run([sys.executable, "-m", "granflow.cli", *map(str, args)],
                          capture_output=True, text=True, cwd=ROOT, timeout=300)


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """A finished tiny run (the uninterrupted reference)."""
    d = tmp_path_factory.mktemp("ref")
    spec = spec_file(d)
    out = d / "run"
    assert run(spec, out) == 0
    return spec, out


def copy_run(reference, tmp_path) -> Path:
    out = tmp_path / "run"
    shutil.copytree(reference[1], out)
    return out


def last_line(err: str) -> str:
    lines = [ln for ln in err.strip().splitlines() if ln.strip()]
    return lines[-1] if lines else ""


def series(out: Path) -> dict:
    return RunStore.open(out / "store.zarr").point(POINT).read_series("series")


def same_as_reference(out: Path, reference) -> None:
    a = json.loads((reference[1] / "results.json").read_text())["points"]
    b = json.loads((out / "results.json").read_text())["points"]
    assert [p["mu_wall"] for p in a] == [p["mu_wall"] for p in b]
    assert [p["steps"] for p in a] == [p["steps"] for p in b]
    ra, rb = series(reference[1]), series(out)
    for k in ra:
        np.testing.assert_array_equal(ra[k], rb[k])


# ------------------------------------------------------------------ 1. refused resumes
def test_resume_with_an_edited_spec_is_refused_and_writes_nothing(reference, tmp_path, capsys):
    out = copy_run(reference, tmp_path)
    before = tree_hashes(out)
    edited = spec_file(tmp_path, material__mu_surf=0.5)
    assert run(edited, out, "--resume") == 2
    err = capsys.readouterr().err
    line = last_line(err)
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err
    assert line.startswith("granflow: error: --resume refused")
    assert "material.mu_surf 0.4 -> 0.5" in line and POINT in line
    assert "without --resume into a new folder" in line and "undo the edit" in line
    assert tree_hashes(out) == before             # every file, byte for byte
    assert not (out / "store.zarr.lock").exists()


def test_the_refusal_names_every_differing_key(reference, tmp_path, capsys):
    out = copy_run(reference, tmp_path)
    before = tree_hashes(out)
    edited = spec_file(tmp_path, geometry__sizes=[12.0], material__precision="float32",
                       run__loop="parallel", output__snapshot_stresses=True)
    assert run(edited, out, "--resume") == 2
    line = last_line(capsys.readouterr().err)
    for key in ('geometry.sizes[0] 10 -> 12', 'material.precision "float64" -> "float32"',
                'run.loop "auto" -> "parallel"', "output.snapshot_stresses false -> true"):
        assert key in line, line
    assert tree_hashes(out) == before


def test_a_different_engine_source_is_refused(reference, tmp_path, capsys):
    """The point recorded another engine-source hash (as after an edit of granflow/dem or of
    the point protocol):
    the resume says so, with both hashes."""
    out = copy_run(reference, tmp_path)
    pt = RunStore.open(out / "store.zarr", "a").point(POINT)
    dep = pt.depends
    assert len(dep["engine_sha256"]) == 64 and len(dep["spec_sha256"]) == 64
    old = "0" * 64
    pt._group().update_attributes({"depends": dict(dep, engine_sha256=old)})
    before = tree_hashes(out)
    assert run(reference[0], out, "--resume") == 2
    line = last_line(capsys.readouterr().err)
    assert "different engine source (granflow/dem, units, scenes, measure, the point " \
        "protocol: sha256 000000000000 -> " \
        f"{dep['engine_sha256'][:12]}" in line and "undo the edit" in line
    assert tree_hashes(out) == before


def test_a_point_without_a_record_is_checked_against_the_stores_spec(reference, tmp_path,
                                                                     capsys):
    """Stores written before points recorded their inputs: the spec the store was created
    with stands in."""
    out = copy_run(reference, tmp_path)
    pt = RunStore.open(out / "store.zarr", "a").point(POINT)
    attrs = pt._group().attrs.asdict()
    attrs.pop("depends")
    pt._group().attrs.clear()
    pt._group().update_attributes(attrs)
    assert pt.depends is None
    before = tree_hashes(out)
    assert run(spec_file(tmp_path, run__dt_over_tau_c=0.04), out, "--resume") == 2
    assert "run.dt_over_tau_c 0.05 -> 0.04" in last_line(capsys.readouterr().err)
    assert tree_hashes(out) == before


def test_entries_that_cannot_change_a_point_do_not_block(reference, tmp_path, capsys):
    """NGF parameters, names, figures, threads, the thresholds' energies: resumed, the
    stored point reused as it is (its files untouched); an added sweep value only adds a
    point."""
    out = copy_run(reference, tmp_path)
    pdir = out / "store.zarr" / "points" / POINT
    before = tree_hashes(pdir)
    free = spec_file(tmp_path, ngf__A=0.5, ngf__mu_s=0.3, run__threads=1,
                     experiment__description="renamed", sweep__v_tilde=[0.1, 0.2])
    assert run(free, out, "--resume") == 0
    assert tree_hashes(pdir) == before
    res = json.loads((out / "results.json").read_text())
    assert [p["id"] for p in res["points"]] == [POINT, "s0-0.2"]
    ref = json.loads((reference[1] / "results.json").read_text())["points"][0]
    assert res["points"][0]["mu_wall"] == ref["mu_wall"]
    assert res["spec"]["ngf"]["A"] == 0.5
    new = RunStore.open(out / "store.zarr").point("s0-0.2").depends["spec"]
    assert new["sweep.v_tilde (this point)"] == 0.2 and "ngf.A" not in new


def _rewrite_record(pt, **spec_entries) -> None:
    attrs = pt._group().attrs.asdict()
    attrs["depends"]["spec"].update(spec_entries)
    pt._group().attrs.clear()
    pt._group().update_attributes(attrs)


def test_a_point_recorded_with_the_added_keys_at_their_defaults_is_reused(reference, tmp_path,
                                                                          capsys):
    """A version of granflow listed keys added later (run.adaptive, ...) in the record at
    their old-behaviour value, today's leaves them out: the same computation, reused as it
    is, by the resume check and by the point itself (a store from 2026-12-17 hit this)."""
    from granflow.runner.resume import ADDED_KEYS

    out = copy_run(reference, tmp_path)
    pt = RunStore.open(out / "store.zarr", "a").point(POINT)
    _rewrite_record(pt, **{k: v for k, v in ADDED_KEYS.items() if k.startswith("run.")},
                    **{"sweep.adaptive": None, "sweep.target_error": None})
    before = tree_hashes(out / "store.zarr" / "points" / POINT / "series")
    assert run(reference[0], out, "--resume") == 0, capsys.readouterr().err
    assert tree_hashes(out / "store.zarr" / "points" / POINT / "series") == before
    same_as_reference(out, reference)


def test_a_point_recorded_with_an_added_key_off_its_default_is_refused(reference, tmp_path,
                                                                       capsys):
    out = copy_run(reference, tmp_path)
    _rewrite_record(RunStore.open(out / "store.zarr", "a").point(POINT), **{"run.adaptive": True})
    before = tree_hashes(out)
    assert run(reference[0], out, "--resume") == 2
    assert "run.adaptive" in last_line(capsys.readouterr().err)
    assert tree_hashes(out) == before


def test_point_dependencies_follow_the_schema_scopes():
    from granflow.runner.resume import point_dependencies
    from granflow.spec import load_spec

    ann = load_spec(ROOT / "experiments" / "annular.toml", profile="quick").to_dict()
    deps = point_dependencies(ann, {"id": "s1-0.01", "index": 1, "value": 0.01})
    size = ann["geometry"]["sizes"][1]
    assert deps["geometry.sizes[1]"] == size and "geometry.sizes" not in deps
    assert deps["sweep.v_tilde (this point)"] == 0.01 and "sweep.v_tilde" not in deps
    assert "material.mu_surf" in deps and "run.backend" in deps and "run.loop" in deps
    for free in ("ngf.A", "run.threads", "output.figures", "experiment.name", "stress.hold_time"):
        assert free not in deps
    ramp = point_dependencies(ann, {"id": "ramp-s0-down", "kind": "ramp", "index": 0,
                                    "direction": "down", "value": float("nan")})
    assert "stress.hold_time" in ramp and not any(k.startswith("sweep.v_tilde (") for k in ramp)
    assert ramp["stress.start_v_tilde (as resolved: 0 = the largest sweep.v_tilde)"] == \
        (ann["stress"]["start_v_tilde"] or max(ann["sweep"]["v_tilde"]))
    ann["run"]["warm_start"] = True
    chain = point_dependencies(ann, {"id": "s0-x", "index": 0, "value": min(ann["sweep"]["v_tilde"])})
    assert chain["sweep.v_tilde (the warm-start chain before it)"] == \
        sorted(ann["sweep"]["v_tilde"], reverse=True)[:-1]


# ------------------------------------------------------------------ 2. damaged stores
def _interrupted(tmp_path, monkeypatch, at_report=8) -> Path:
    """The tiny run, Ctrl-C'd at its ``at_report``-th progress report, with a checkpoint
    after every slice of the time loop (so that two are kept)."""
    import granflow.runner.progress as progress

    monkeypatch.setenv("GRANFLOW_CHECKPOINT_SECONDS", "0.001")
    calls = {"n": 0}
    real = progress.report

    def interrupt(fraction, message=""):
        calls["n"] += 1
        if calls["n"] == at_report:
            raise KeyboardInterrupt
        real(fraction, message)

    monkeypatch.setattr(progress, "report", interrupt)
    out = tmp_path / "run"
    assert run(spec_file(tmp_path), out) == 130
    monkeypatch.setattr(progress, "report", real)
    monkeypatch.delenv("GRANFLOW_CHECKPOINT_SECONDS")
    pt = RunStore.open(out / "store.zarr").point(POINT)
    assert not pt.is_done and len(pt.checkpoint_names()) == 2
    return out


def _chunks(d: Path) -> list[Path]:
    return sorted(f for f in d.rglob("*") if f.is_file() and f.name != "zarr.json")


def _cut(f: Path) -> None:
    f.write_bytes(f.read_bytes()[: f.stat().st_size // 2])


def test_resume_falls_back_to_the_previous_checkpoint(reference, tmp_path, monkeypatch,
                                                      capsys):
    out = _interrupted(tmp_path, monkeypatch)
    pt = RunStore.open(out / "store.zarr").point(POINT)
    newest, previous = pt.checkpoint_names()
    step = pt.checkpoint_info(previous)["step"]
    ck = out / "store.zarr" / "points" / POINT / "checkpoints" / newest
    _cut(_chunks(ck / "engine--x")[0])          # a chunk file cut short (a killed write)
    capsys.readouterr()
    assert run(reference[0], out, "--resume") == 0
    err = capsys.readouterr().err
    said = [ln for ln in err.splitlines() if " is damaged (" in ln]
    assert len(said) == 1, err
    # (how a chunk cut in half shows depends on where the cut falls in the compressed
    # stream: the codec refuses it, or it decodes to other numbers that the checkpoint's
    # digest catches; either way the array is named)
    assert f"{POINT}: checkpoint {newest} is damaged (points/{POINT}/checkpoints/{newest}/" \
        f"engine--x: " in said[0]
    assert "unreadable" in said[0] or "does not match the digest" in said[0], said[0]
    assert f"resuming from the previous one, {previous} (step {step})" in said[0]
    # and it did: the point continued from the previous checkpoint's step (not from 0)
    assert 0 < step < json.loads((reference[1] / "results.json").read_text())["points"][0]["steps"]
    assert RunStore.open(out / "store.zarr").point(POINT).result["resumed_from"] == step
    same_as_reference(out, reference)


def test_resume_restarts_a_point_without_a_usable_checkpoint(reference, tmp_path, monkeypatch,
                                                             capsys):
    out = _interrupted(tmp_path, monkeypatch)
    base = out / "store.zarr" / "points" / POINT / "checkpoints"
    for name in RunStore.open(out / "store.zarr").point(POINT).checkpoint_names():
        shutil.rmtree(base / name / "engine--v")        # a checkpoint array deleted
    capsys.readouterr()
    assert run(reference[0], out, "--resume") == 0
    said = [ln for ln in capsys.readouterr().err.splitlines() if " is damaged (" in ln or
            "usable" in ln]
    assert len(said) == 1 and said[0].endswith("the point is computed again from the start")
    assert f"points/{POINT}/checkpoints/" in said[0] and "engine--v: missing" in said[0]
    assert RunStore.open(out / "store.zarr").point(POINT).result["resumed_from"] == 0
    same_as_reference(out, reference)


def test_a_damaged_finished_point_is_named_by_info_render_export(reference, tmp_path):
    """A snapshot chunk of a finished point cut short: `info`, `render` and `export` name the
    array in one line (exit 2, no traceback); `--resume` computes the point again, says so,
    and the store is whole again."""
    out = copy_run(reference, tmp_path)
    store = out / "store.zarr"
    _cut(_chunks(store / "points" / POINT / "snapshots" / "x")[0])
    where = f"points/{POINT}/snapshots/x"
    for args in (("info", store), ("render", store, "--point", POINT, "--out", tmp_path / "f.png"),
                 ("export", out, "--point", POINT, "--format", "xyz", "--out", tmp_path / "x")):
        r = gf(*args)
        assert r.returncode == 2 and "Traceback" not in r.stderr, (args, r.stderr[-2000:])
        lines = r.stderr.strip().splitlines()
        assert len(lines) == 1 and where in lines[0] and "damaged" in lines[0], (args, lines)
    assert not (tmp_path / "f.png").exists() and not list((tmp_path / "x").glob("*.xyz"))
    r = gf("run", reference[0], "--profile", "tiny", "--out", out, "--resume", "--workers", 1)
    assert r.returncode == 0, r.stderr[-2000:]
    said = [ln for ln in r.stderr.splitlines() if " is damaged (" in ln]
    assert len(said) == 1 and where in said[0] and "computed again" in said[0]
    assert RunStore.open(store).problems() == []
    same_as_reference(out, reference)
    assert gf("info", store).returncode == 0
