"""A steady flag that means steady (granflow.analysis.steadiness.steadiness): the wall pressure
and the gap must be stationary over the averaging window as well as mu_wall, and a point whose
measured pressure is off its target says so."""

import numpy as np

from granflow.runner.dem_job import point_flags, with_pressure_column
from granflow.analysis.steadiness import PRESSURE_TOLERANCE, steadiness


def _series(n=120, seed=3, **drift):
    rng = np.random.default_rng(seed)
    t = np.arange(n, dtype=float)
    s = {"mu_wall": 0.35 + rng.normal(0, 0.01, n), "P_meas": 1.0 + rng.normal(0, 0.02, n),
         "gap": 20.0 + rng.normal(0, 0.002, n)}
    for name, f in drift.items():
        s[name] = s[name] + f(t)
    return s


def test_a_flat_mu_wall_is_not_enough():
    flat = steadiness(_series(), 60, 1.0, 1.0)
    assert flat["steady"] and all(flat["steady_checks"].values())
    # the lid still relaxing through the averaging window (mu_wall flat: the old check passed)
    r = steadiness(_series(P_meas=lambda t: 2.0 * np.exp(-t / 60.0)), 60, 1.0, 1.1)
    assert not r["steady"]
    assert r["steady_checks"] == {"mu_wall": True, "P_meas": False, "gap": True}
    # the packing still compacting: the gap drifts by 20 of its noise over the window
    r = steadiness(_series(gap=lambda t: -0.0007 * t), 60, 1.0, 1.0)
    assert not r["steady"] and r["steady_checks"]["gap"] is False
    # at rest (a static chute): constant series are steady, round-off included
    rest = {k: np.full(80, v) + 1e-15 * (np.arange(80) % 2) for k, v in
            (("mu_wall", 0.25), ("P_meas", 1.0), ("gap", 20.0))}
    assert steadiness(rest, 40, 1.0, 1.0)["steady"]


def test_pressure_off_its_target_beyond_the_tolerance():
    assert PRESSURE_TOLERANCE == 0.05
    s = _series()
    ok = steadiness(s, 60, 1.0, 1.04)
    assert not ok["pressure_off"] and abs(ok["P_meas_rel_dev"] - 0.04) < 1e-12
    off = steadiness(s, 60, 1.0, 0.54)              # docs/api.md's example before: 0.54
    assert off["pressure_off"] and abs(off["P_meas_rel_dev"] + 0.46) < 1e-12
    assert steadiness(s, 60, 2.0, 2.12)["pressure_off"]           # relative to P_wall
    assert steadiness(s, 60, 1.0, float("nan"))["pressure_off"]   # no pressure measured


def test_report_column_and_end_of_run_lines():
    pts = [{"id": "s0-0.1", "P_meas": 1.01, "P_meas_rel_dev": 0.01, "pressure_off": False,
            "steady": True, "steady_checks": {"mu_wall": True, "P_meas": True, "gap": True}},
           {"id": "s0-0.3", "P_meas": 1.54, "P_meas_rel_dev": 0.54, "pressure_off": True,
            "steady": False, "steady_checks": {"mu_wall": True, "P_meas": False, "gap": True}}]
    table = ["Points (first layer ...).", "", "| point | v_tilde | steady |", "|---|---|---|",
             "| s0-0.1 | 0.1 | True |", "| s0-0.3 | 0.3 | False |", ""]
    out = with_pressure_column(table, {"points": pts})
    assert out[2] == "| point | v_tilde | steady | P_meas (off P_wall by) |"
    assert out[3] == "|---|---|---|---|"
    assert out[4] == "| s0-0.1 | 0.1 | True | 1.010 (+1.0 %) |"
    assert out[5] == "| s0-0.3 | 0.3 | False | 1.540 (+54.0 %) **off** (not steady: P_meas) |"
    assert "more than 5% away" in out[0]
    lines = point_flags({"points": pts})
    assert lines == ["1 point(s) with P_meas more than 5% off P_wall: s0-0.3 (+54 %)",
                     "1 point(s) not steady over the averaging window: s0-0.3 (P_meas)"]
