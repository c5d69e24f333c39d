"""Warnings are said once, before the run, where they matter (granflow.runner.advice)."""

import os
import subprocess
import sys
from pathlib import Path

import granflow.api as gf
from granflow.runner.advice import run_warnings
from granflow.scenes.options import material_from_spec

ROOT = Path(__file__).resolve().parents[1]


def _warnings(name, profile="quick", **over):
    spec = gf.load(ROOT / "experiments" / name, profile=profile, overrides=over)
    return run_warnings(spec, material_from_spec(spec))


def test_the_time_step_matters_only_where_arrest_is_measured():
    (msg,) = _warnings("chute.toml", **{"run.dt_over_tau_c": 0.1})
    assert msg.startswith("run.dt_over_tau_c = 0.1 ") and "<= 0.09" in msg
    assert _warnings("chute.toml") == []                     # the quick chute's 0.09
    # a flow curve at 0.1 tau_c (the paper's own step for these cells): nothing to say
    assert _warnings("planar_gravity.toml", **{"run.dt_over_tau_c": 0.1}) == []
    assert _warnings("annular.toml") == []                  # the demo: 0.1 tau_c
    assert _warnings("annular.toml", profile="ramps") == []  # the ramps, 0.1 tau_c


def test_servo_and_precision_warnings_name_the_key():
    # (the servo matters where a stress is applied: the ramps)
    (msg,) = _warnings("annular.toml", profile="ramps", **{"loading.g_p_over_sqrt_mkn": 1.0})
    assert msg.startswith("loading.g_p_over_sqrt_mkn = 1 ") and "under-damped" in msg
    (msg,) = _warnings("planar_gravity.toml", **{"material.precision": "float32"})
    assert msg.startswith('material.precision = "float32"')


def test_a_run_prints_no_engine_warning(tmp_path):
    """The engine warns on every state it is given (dt = 0.1 tau_c > 0.0976): a run says
    nothing of it, once per point or otherwise, and echoes no source line."""
    spec = tmp_path / "tiny.toml"
    spec.write_text((ROOT / "experiments" / "planar_shear.toml").read_text() + """
[profiles.tiny]
"geometry.sizes" = [10.0]
"geometry.length_over_d" = 10.0
"sweep.v_tilde" = [0.1, 0.2]
"run.dt_over_tau_c" = 0.1
"run.steady_displacement_over_d" = 5.0
"run.average_displacement_over_d" = 5.0
"run.snapshots" = 5
"output.figures" = false
""")
    env = dict(os.environ, PYTHONWARNINGS="default")
    p = subprocess.run([sys.executable, "-m", "granflow.cli", "run", str(spec), "--profile",
                        "tiny", "--out", str(tmp_path / "run"), "--workers", "2"],
                       capture_output=True, text=True, env=env, timeout=600)
    assert p.returncode == 0, p.stderr[-2000:]
    both = p.stdout + p.stderr
    assert "GranflowWarning" not in both and "warnings.warn" not in both
    assert "set_state" not in both and "[Taichi]" not in both   # banner, "Starting on arch"
