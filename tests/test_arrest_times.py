"""tools/arrest_times.py: the chute's arrest and waiting times read from a run.log, on a
synthetic log whose answers are known by construction (rows every 10 time units)."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tools"))

import arrest_times as at  # noqa: E402


def test_waiting_times_of_a_flow_that_pauses_restarts_and_arrests():
    t = np.arange(1, 21) * 10.0                      # rows at 10, 20, ..., 200
    quiet = np.zeros(20, bool)
    quiet[3:6] = True                                # 30 time units quiet, then it moves again
    quiet[8:9] = True                                # 10 quiet, moves again
    quiet[12:] = True                                # at rest from the row at t = 130
    w = at.waiting_times(t, quiet, 10.0)
    assert w == {"t_arrest": 120.0, "restarts": 2, "longest_quiet_before_restart": 30.0}
    assert at.waiting_times(t, np.zeros(20, bool), 10.0)["t_arrest"] is None
    assert at.waiting_times(t, np.ones(20, bool), 10.0) == {
        "t_arrest": 0.0, "restarts": 0, "longest_quiet_before_restart": 0.0}


def _log(path: Path, ekin: list[float], rebuilds: list[int]) -> None:
    dt, every = 0.5, 20                              # a row every 10 time units (d sqrt(rho/P))
    n = len(ekin)
    lines = ["# units: lengths d, stresses P_wall, energies P_wall d^2, times t in d "
             "sqrt(rho_s/P_wall) (= 1.0000 sqrt(m/P_wall); the spec's durations are in "
             "sqrt(m/P_wall))", "ekin_flow = 0.01", "ekin_arrest = 1e-07",
             "median_filter_width = 3",
             f"# s0-0.4: start: chute, size 10, value 0.4, {n * every} steps planned (0 prelude, "
             f"{n * every // 2} steady, {n * every // 2} averaging); 9 grains (9 free), dt {dt}, "
             f"a row every {every} steps",
             "point   step  t  v_wall  mu_wall  P_meas  E_kin  gap  rebuilds  grain-steps/s"]
    for k, (e, r) in enumerate(zip(ekin, rebuilds), start=1):
        lines.append(f"s0-0.4  {k * every}  {k * every * dt:.3f}  0  0.4  1.0  {e:.3e}  15.0  "
                     f"{r}  1e7")
    path.write_text("\n".join(lines) + "\n")


def test_a_run_log_read_back(tmp_path):
    ekin = [1e-1] * 6 + [1e-9] * 2 + [1e-1] + [1e-12] * 11      # a pause, a burst, at rest
    rebuilds = [3] * 9 + [0] * 11
    _log(tmp_path / "run.log", ekin, rebuilds)
    (rec,) = at.analyse(tmp_path)
    assert (rec["size"], rec["G"], rec["outcome"]) == (10.0, 0.4, "arrested")
    assert rec["raw"] == {"t_arrest": 90.0, "restarts": 1, "longest_quiet_before_restart": 20.0}
    # the median filter (3 rows) removes the one-row burst but not the two-row pause
    assert rec["filtered"]["t_arrest"] == 60.0 and rec["filtered"]["restarts"] == 0
    assert rec["no_rebuild"] == {"t_arrest": 90.0, "restarts": 0,
                                 "longest_quiet_before_restart": 0.0}
