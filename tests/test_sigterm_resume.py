"""SIGTERM to `granflow run --workers 2`, then `--resume`: both points continue from the
checkpoints the stop wrote (their results say from which step), and the run ends bitwise as
an uninterrupted run of the same spec.  (Runs are deterministic, so equal results alone would
not show that anything was resumed: the points' ``resumed_from`` does.)"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from granflow.store import RunStore

ROOT = Path(__file__).resolve().parents[1]
SHEAR = ROOT / "experiments" / "planar_shear.toml"
POINTS = ("s0-0.1", "s0-0.2")

pytestmark = pytest.mark.skipif(not Path("/proc/self/stat").exists(),
                                reason="the driver's processes are read from /proc (Linux)")

#: two 10 d x 10 d points of some 10 s each here
TWO_POINTS = """
[profiles.two]
"geometry.sizes" = [10.0]
"geometry.length_over_d" = 10.0
"sweep.v_tilde" = [0.1, 0.2]
"run.dt_over_tau_c" = 0.05
"run.steady_displacement_over_d" = 60.0
"run.average_displacement_over_d" = 60.0
"run.snapshots" = 20
"output.figures" = false
"""

#: what differs between two runs of one spec: wall times, where a point started, and the
#: software record (a commit made between the two runs changes its git revision)
RUN_DEPENDENT = {"seconds", "wall_s", "software", "resumed_from", "resumed_fraction", "resumed_by",
                 "resumed_checkpoint_by",
                 # results.json's own digest covers the entries above (granflow.store.digests)
                 "digest"}


def _numbers(obj):
    """results.json without the run-dependent entries (compared exactly)."""
    if isinstance(obj, dict):
        return {k: _numbers(v) for k, v in obj.items() if k not in RUN_DEPENDENT}
    if isinstance(obj, list):
        return [_numbers(v) for v in obj]
    return obj


def _cmd(spec: Path, out: Path, *more: str) -> list[str]:
    return [sys.executable, "-m", "granflow.cli", "run", str(spec), "--profile", "two",
            "--out", str(out), "--workers", "2", *more]


def _steps(out: Path) -> dict:
    """Each point's checkpoint step (None without one); {} while the store is not there."""
    try:
        st = RunStore.open(out / "store.zarr")
        return {p: (st.point(p).checkpoint_info() or {}).get("step") if st.has_point(p)
                else None for p in POINTS}
    except Exception:             # (the store being created)
        return {}


def test_sigterm_with_two_workers_then_resume(tmp_path):
    from test_stop import kill_session, session, wait_for

    spec = tmp_path / "two.toml"
    spec.write_text(SHEAR.read_text() + TWO_POINTS)
    # frequent checkpoints, so that both points have one past step 0 soon
    env = dict(os.environ, GRANFLOW_CHECKPOINT_SECONDS="0.5")
    env.pop("GRANFLOW_QUIET", None)
    cut = tmp_path / "cut"
    err = tmp_path / "cut.err"
    t0 = time.monotonic()
    with open(err, "w") as fh:
        a = subprocess.Popen(_cmd(spec, cut), cwd=ROOT, env=env, stdout=subprocess.DEVNULL,
                             stderr=fh, start_new_session=True)
    try:
        deadline = time.monotonic() + 300
        while time.monotonic() < deadline and a.poll() is None:
            s = _steps(cut)
            if s and all(v is not None and v > 0 for v in s.values()):
                break
            time.sleep(0.2)
        assert a.poll() is None, err.read_text()[-3000:]
        assert s and all(v is not None and v > 0 for v in s.values()), s
        workers = [p for p in session(a.pid) if p != a.pid]
        os.kill(a.pid, signal.SIGTERM)                 # the driver alone, as `kill` does
        a.wait(120)
        # every process of the run ends (the progress manager may take a moment after it)
        wait_for(lambda: not session(a.pid), 20, "the stopped run's processes to end")
    finally:
        kill_session(a)
    text = err.read_text()
    # the CLI's documented stop: 128 + the signal, one line saying how to go on
    assert a.returncode == 128 + signal.SIGTERM, text[-3000:]
    assert text.strip().splitlines()[-1] == ("granflow: stopped by SIGTERM (the running points "
                                             "were checkpointed: continue with --resume)")
    assert len(workers) >= 2
    st = RunStore.open(cut / "store.zarr")
    info = {p: st.point(p).checkpoint_info() for p in POINTS}
    for p in POINTS:
        assert not st.point(p).is_done, p
        # the stop's checkpoint: at or past the one seen, written by a worker of that run
        assert info[p]["step"] >= s[p] > 0, (p, info[p]["step"], s[p])
        assert int(info[p]["extra"]["by"].rsplit(":", 1)[1]) in workers
    assert not (cut / "results.json").exists()
    r = subprocess.run(_cmd(spec, cut, "--resume"), cwd=ROOT, env=env, capture_output=True,
                       text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    st = RunStore.open(cut / "store.zarr")
    for p in POINTS:
        res = st.point(p).result
        assert res["resumed_from"] == info[p]["step"], (p, res["resumed_from"], info[p])
        assert res["resumed_checkpoint_by"] == info[p]["extra"]["by"]
        assert 0 < res["resumed_fraction"] < 1
    cut_s = time.monotonic() - t0
    # the uninterrupted run of the same spec (no checkpoints on the way)
    ref = tmp_path / "ref"
    env.pop("GRANFLOW_CHECKPOINT_SECONDS")
    r = subprocess.run(_cmd(spec, ref), cwd=ROOT, env=env, capture_output=True, text=True,
                       timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    a_res = json.loads((ref / "results.json").read_text())
    b_res = json.loads((cut / "results.json").read_text())
    assert [p["resumed_from"] for p in a_res["points"]] == [0, 0]
    assert _numbers(a_res) == _numbers(b_res)
    sa, sb = RunStore.open(ref / "store.zarr"), RunStore.open(cut / "store.zarr")
    for p in POINTS:
        pa, pb = sa.point(p), sb.point(p)
        xa, xb = pa.read_series("series"), pb.read_series("series")
        assert sorted(xa) == sorted(xb)
        for k in xa:
            np.testing.assert_array_equal(xa[k], xb[k], err_msg=f"{p} series {k}")
        for k in pa.field_names():
            np.testing.assert_array_equal(pa.read_field(k), pb.read_field(k),
                                          err_msg=f"{p} field {k}")
        assert pa.n_snapshots == pb.n_snapshots == 20
        for k in (0, 19):
            np.testing.assert_array_equal(pa.read_snapshot(k)["x"], pb.read_snapshot(k)["x"])
    print(f"stopped and resumed in {cut_s:.0f} s, reference {time.monotonic() - t0 - cut_s:.0f} s")
