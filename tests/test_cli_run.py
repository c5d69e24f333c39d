"""`granflow run` as a user sees it: --set, --quiet, --version, the end-of-run table."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _tiny(tmp_path):
    spec = tmp_path / "tiny.toml"
    spec.write_text((ROOT / "experiments" / "planar_gravity.toml").read_text() + """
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
""")
    return spec


def _granflow(*args, timeout=600):
    return subprocess.run([sys.executable, "-m", "granflow.cli", *map(str, args)],
                          capture_output=True, text=True, timeout=timeout)


@pytest.fixture(scope="module")
def quiet_run(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("cli_run")
    out = tmp / "run"
    p = _granflow("run", _tiny(tmp), "--profile", "tiny", "--out", out, "--quiet",
                  "--set", "run.snapshots=4", "--set", "geometry.wall=row")
    return p, out


def test_set_changes_the_resolved_spec_and_is_recorded(quiet_run):
    p, out = quiet_run
    assert p.returncode == 0, p.stderr[-2000:]
    res = json.loads((out / "results.json").read_text())
    assert res["spec"]["run"]["snapshots"] == 4 and res["spec"]["geometry"]["wall"] == "row"
    assert res["overrides"] == {"run.snapshots": 4, "geometry.wall": "row"}
    assert "`run.snapshots = 4`" in (out / "report.md").read_text()
    assert 'snapshots = 4' in (out / "spec.resolved.toml").read_text()
    assert all(pt["walls"]["wall"] == "row" for pt in res["points"])


def test_quiet_prints_only_the_end_table(quiet_run):
    p, out = quiet_run
    assert p.stderr.strip() == "", p.stderr[-2000:]     # no progress, no banner
    assert "flow thresholds (mu_wall; NGF" in p.stdout
    assert "DEM" in p.stdout and "NGF this cell" in p.stdout
    assert f"{out}/report.md" in p.stdout


def test_a_bad_set_names_the_key():
    p = _granflow("check", ROOT / "experiments" / "chute.toml", "--set", "run.dt_over_tau_c=0.5")
    assert p.returncode == 2
    assert "run.dt_over_tau_c = 0.5 (set by override) is out of range" in p.stderr
    p = _granflow("check", ROOT / "experiments" / "chute.toml", "--set", "run.dt_over_tau_c")
    assert p.returncode == 2 and "KEY=VALUE" in p.stderr


def test_version():
    from granflow import __version__

    p = _granflow("--version")
    assert p.returncode == 0 and p.stdout.strip() == f"granflow {__version__}"
