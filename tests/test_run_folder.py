"""A run folder that holds a run is never deleted or written by a run without ``--resume``:
the refusal names the folder and the two ways on; ``--overwrite`` replaces it and says what
it removed; default folders of runs with ``--set`` overrides have names of their own.

Real ``granflow run`` processes on a tiny planar-gravity spec (two 12 d points, a few
seconds of DEM each)."""

from __future__ import annotations

import hashlib
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from granflow.runner.output import default_run_dir, overrides_tag
from granflow.spec import load_spec

ROOT = Path(__file__).resolve().parents[1]
TINY = """
[profiles.tiny]
"geometry.sizes" = [11.75]
"geometry.length_over_d" = 12.0
"geometry.height_over_d" = 12.0
"sweep.v_tilde" = [0.03, 0.1]
"run.dt_over_tau_c" = 0.1
"run.steady_displacement_over_d" = 5.0
"run.average_displacement_over_d" = 5.0
"run.snapshots" = 5
"output.figures" = false

[profiles.long]
"geometry.sizes" = [11.75]
"geometry.length_over_d" = 12.0
"geometry.height_over_d" = 12.0
"sweep.v_tilde" = [0.03]
"run.dt_over_tau_c" = 0.1
"run.steady_displacement_over_d" = 400.0
"run.average_displacement_over_d" = 400.0
"run.snapshots" = 5
"output.figures" = false
"""


def _granflow(*args, cwd=None, timeout=600):
    return subprocess.run([sys.executable, "-m", "granflow.cli", *map(str, args)], cwd=cwd,
                          capture_output=True, text=True, timeout=timeout)


def _digest(folder: Path) -> dict[str, str]:
    """Every file under ``folder`` (the store's chunks included) and its SHA-256."""
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def spec_file(tmp_path_factory):
    d = tmp_path_factory.mktemp("run_folder")
    f = d / "tiny.toml"
    f.write_text((ROOT / "experiments" / "planar_gravity.toml").read_text() + TINY)
    return f


@pytest.fixture(scope="module")
def finished(spec_file):
    out = spec_file.parent / "finished"
    p = _granflow("run", spec_file, "--profile", "tiny", "--out", out, "--quiet")
    assert p.returncode == 0, p.stderr[-2000:]
    return out


def test_a_rerun_without_resume_is_refused_and_changes_nothing(spec_file, finished):
    before = _digest(finished)
    assert "results.json" in before and any(k.startswith("store.zarr/") for k in before)
    p = _granflow("run", spec_file, "--profile", "tiny", "--out", finished)
    assert p.returncode == 2, p.stderr[-2000:]
    err = p.stderr.strip().splitlines()
    assert len(err) == 1 and "Traceback" not in p.stderr, p.stderr
    assert str(finished) in err[0] and "a finished run" in err[0]
    assert "--resume" in err[0] and "--overwrite" in err[0]
    assert _digest(finished) == before
    # the same with --ngf-only, which would otherwise rewrite results.json
    p = _granflow("run", spec_file, "--profile", "tiny", "--out", finished, "--ngf-only")
    assert p.returncode == 2 and "--overwrite" in p.stderr
    assert _digest(finished) == before


def test_resume_and_overwrite_together_are_refused(spec_file, finished):
    before = _digest(finished)
    p = _granflow("run", spec_file, "--profile", "tiny", "--out", finished, "--resume",
                  "--overwrite")
    assert p.returncode == 2 and "not allowed with" in p.stderr
    assert _digest(finished) == before


def test_overwrite_stopped_part_way_leaves_no_old_results_beside_the_new_store(spec_file,
                                                                            finished):
    """``--overwrite`` says what it removes and removes it before the new run writes, so a
    replacement stopped part-way leaves the new, unfinished run alone (no old results.json
    beside it); that folder is then refused as an unfinished run, and --resume ends it."""
    out = finished.parent / "replaced"
    p = _granflow("run", spec_file, "--profile", "tiny", "--out", out, "--quiet")
    assert p.returncode == 0, p.stderr[-2000:]
    old = json.loads((out / "results.json").read_text())
    proc = subprocess.Popen([sys.executable, "-m", "granflow.cli", "run", str(spec_file),
                             "--profile", "long", "--out", str(out), "--overwrite",
                             "--workers", "1"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    try:
        deadline = time.monotonic() + 300
        # wait until the old run is gone (results.json removed) and the new run's point is
        # running (its group is in the new store)
        while time.monotonic() < deadline:
            log = out / "run.log"
            if log.exists() and '# profile: "long"' in log.read_text() and \
                    list((out / "store.zarr").glob("points/*/zarr.json")):
                time.sleep(1.0)
                break
            if proc.poll() is not None:
                break
            time.sleep(0.2)
        assert proc.poll() is None, proc.communicate()[1][-2000:]
        os.killpg(proc.pid, signal.SIGTERM)
        _, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(10)
    assert proc.returncode == 128 + signal.SIGTERM, err[-2000:]
    assert f"--overwrite: removed the previous run in {out}" in err
    assert "results.json" in err and "store.zarr" in err
    assert not (out / "results.json").exists()        # the old results are gone
    assert not (out / "report.md").exists()
    assert (out / "store.zarr").is_dir() and old["profile"] == "tiny"
    before = _digest(out)
    p = _granflow("run", spec_file, "--profile", "long", "--out", out)
    assert p.returncode == 2 and "an unfinished run" in p.stderr, p.stderr[-2000:]
    assert _digest(out) == before


def test_set_overrides_get_a_default_folder_of_their_own(spec_file):
    cwd = spec_file.parent / "cwd"
    cwd.mkdir()
    plain = _granflow("run", spec_file, "--profile", "tiny", "--ngf-only", cwd=cwd)
    assert plain.returncode == 0, plain.stderr[-2000:]
    sets = {"run.dt_over_tau_c": 0.05}
    p = _granflow("run", spec_file, "--profile", "tiny", "--ngf-only",
                  "--set", "run.dt_over_tau_c=0.05", cwd=cwd)
    assert p.returncode == 0, p.stderr[-2000:]
    tag = overrides_tag(sets)
    assert len(tag) == 8 and int(tag, 16) >= 0
    name = load_spec(spec_file, profile="tiny").experiment.name
    base = cwd / "runs" / f"{name}-tiny"
    mine = cwd / "runs" / f"{name}-tiny-{tag}"
    assert json.loads((base / "results.json").read_text())["overrides_tag"] is None
    res = json.loads((mine / "results.json").read_text())
    assert res["overrides"] == sets and res["overrides_tag"] == tag
    # the tag depends on the overrides, not on their order
    two = {"run.snapshots": 4, "run.dt_over_tau_c": 0.05}
    assert overrides_tag(two) == overrides_tag(dict(reversed(list(two.items()))))
    assert overrides_tag(two) != tag
    spec = load_spec(spec_file, profile="tiny", overrides=sets)
    assert default_run_dir(spec, sets) == Path("runs") / f"{name}-tiny-{tag}"
    assert default_run_dir(spec) == Path("runs") / f"{name}-tiny"


def test_the_api_refuses_a_folder_that_holds_a_run(spec_file, finished):
    import granflow.api as gf
    from granflow.runner.output import RunFolderTaken

    before = _digest(finished)
    spec = gf.load(spec_file, profile="tiny")
    with pytest.raises(RunFolderTaken, match="--overwrite"):
        gf.run(spec, finished)
    assert _digest(finished) == before
