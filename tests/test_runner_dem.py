"""The DEM runner end to end: mu(I) validation (Fig. 1b), the run store, resume after an
interruption (bitwise), the annulus through the runner."""

import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from granflow.runner.sweep import plan, run_task
from granflow.spec import load_spec
from granflow.store import RunStore

ROOT = Path(__file__).resolve().parents[1]
SHEAR = ROOT / "experiments" / "planar_shear.toml"

#: a tiny planar shear point (~5e6 grain-steps)
TINY = {"geometry.sizes": [10.0], "geometry.length_over_d": 10.0, "sweep.v_tilde": [0.1],
        "run.dt_over_tau_c": 0.05, "run.steady_displacement_over_d": 20.0,
        "run.average_displacement_over_d": 20.0, "run.snapshots": 20}


def _tiny_task(tmp_path, name, overrides=TINY):
    ref = {"path": str(SHEAR), "profile": None, "overrides": overrides}
    spec = load_spec(SHEAR, overrides=overrides)
    store = tmp_path / f"{name}.zarr"
    RunStore.create(str(store), spec.to_dict(), {})
    (task,) = plan(spec, ref, str(store))
    return task, store


def run_interrupted(task, monkeypatch, at_report: int = 0, at_fraction: float = 2.0) -> None:
    """Run ``task`` and Ctrl-C it at its ``at_report``-th progress report, or at the first
    past ``at_fraction`` of its steps (it checkpoints)."""
    import granflow.runner.progress as progress

    calls = {"n": 0}
    real = progress.report

    def interrupt(fraction, message=""):
        calls["n"] += 1
        if calls["n"] == at_report or fraction >= at_fraction:
            raise KeyboardInterrupt
        real(fraction, message)

    monkeypatch.setattr(progress, "report", interrupt)
    with pytest.raises(KeyboardInterrupt):
        run_task(task)
    monkeypatch.setattr(progress, "report", real)


@pytest.fixture(scope="module")
def quick_run(tmp_path_factory):
    """`granflow run experiments/planar_shear.toml --profile quick` (about a minute)."""
    from granflow.cli import main

    out = tmp_path_factory.mktemp("quick") / "run"
    assert main(["run", str(SHEAR), "--profile", "quick", "--out", str(out)]) == 0
    return out


def test_mu_I_validation(quick_run):
    """Fig. 1b at reduced size: mu(I) within +-0.02 of mu_s + b I = 0.272 + 1.168 I for a few
    inertial numbers in 0.02 < I < 0.2 (section 2.2)."""
    res = json.loads((quick_run / "results.json").read_text())
    pts = res["mu_I"]
    assert len(pts) == 3
    for p in pts:
        assert set(p) >= {"I", "mu", "mu_err", "v_wall"}
        assert 0.02 < p["I"] < 0.2
        assert abs(p["mu"] - (0.272 + 1.168 * p["I"])) < 0.02
        assert 0 < p["mu_err"] < 0.02
    I = [p["I"] for p in pts]
    assert I == sorted(I) and I[-1] > 3 * I[0]
    assert (quick_run / "fig1b_mu_I.png").stat().st_size > 10_000
    assert "mu_I" in (quick_run / "report.md").read_text() or "| I |" in \
        (quick_run / "report.md").read_text()


def test_quick_profiles_linear_and_uniform(quick_run):
    """Planar shear without gravity: velocity linear in the bulk, tau and P uniform."""
    st = RunStore.open(str(quick_run / "store.zarr"))
    assert len(st.points()) == 3
    for pid in st.points():
        pt = st.point(pid)
        assert pt.is_done
        z = pt.read_field("line")
        vx = pt.read_field("v_x")
        syy = -pt.read_field("s_yy")
        sxy = np.abs(pt.read_field("s_xy"))
        H = pt.result["gap"]
        mid = (z > 0.25 * H) & (z < 0.75 * H)
        coef = np.polyfit(z[mid], vx[mid], 1)
        resid = vx[mid] - np.polyval(coef, z[mid])
        r_squared = 1 - resid.var() / vx[mid].var()            # of the linear fit
        assert r_squared > 0.97
        bulk = (z > 2.5) & (z < H - 3.0)
        assert syy[bulk].std() / syy[bulk].mean() < 0.12
        assert sxy[bulk].std() / sxy[bulk].mean() < 0.15
        assert pt.n_snapshots == 100


def snapshot_stress_identity(pt) -> dict:
    """The two sides of the identity between a point's stored per-grain stresses and its
    stored stress profile (Appendix A).  The profile is the mean over its frames (one per
    snapshot) of s_yy(z_k) = sum_i L_i(z_k) sigma_yy,i / L, so summed over its lines,
    L dz sum_k s_yy(z_k) = mean over snapshots of sum_i Q_i sigma_yy,i with
    Q_i = dz sum_k L_i(z_k) -- the area of grain i that the lines see (pi r_i^2 for a grain
    well inside the lines, up to the lines' quadrature): the same sum in another order, so
    equal to round-off.  Q_i from granflow.measure.averaging.line_weights, the dense form
    of the sampler's sparse sums."""
    from granflow.measure.averaging import line_weights

    z = pt.read_field("line")
    dz = float(z[1] - z[0])
    box = pt.read_field("box")
    L = float(box[0, 1] - box[0, 0])                  # the periodic length (the lines')
    seen, scale = [], []
    for k in range(pt.n_snapshots):
        f = pt.read_snapshot(k)
        free = f["kind"] == 0
        s_yy, r, y = f["stress"][free, 1, 1], f["radius"][free], f["x"][free, 1]
        Q = line_weights(z, y, r).sum(axis=0) * dz
        seen.append(float(np.sum(Q * s_yy)))
        scale.append(float(np.sum(np.abs(Q * s_yy))))
    return {"profile": float(L * dz * np.sum(pt.read_field("s_yy"))),
            "snapshots": float(np.mean(seen)), "scale": float(np.mean(scale))}


def test_snapshot_stresses_are_stored_when_asked(tmp_path):
    """output.snapshot_stresses: each snapshot holds the per-grain stresses of that instant,
    the ones the point's stress profile was averaged from: summed with the weights of the
    profile's lines, over the free grains and the snapshots, they give the stored s_yy
    profile times L dz (snapshot_stress_identity), to round-off."""
    ov = dict(TINY, **{"output.snapshot_stresses": True})
    task, store = _tiny_task(tmp_path, "st", overrides=ov)
    task["spec_ref"]["overrides"] = ov
    res = run_task(task)
    pt = RunStore.open(str(store)).point(task["id"])
    f = pt.read_snapshot(-1)
    s = f["stress"]
    assert s.shape == (f["x"].shape[0], 2, 2)
    free = f["kind"] == 0
    assert np.all(s[~free] == 0)
    # every profile frame is a stored snapshot: the identity sums over the same frames
    assert res["profile_frames"] == pt.n_snapshots == 20
    ident = snapshot_stress_identity(pt)
    assert ident["profile"] < 0                    # compressive (P = -sigma_yy > 0)
    # round-off of float64 sums of ~1e4 terms of either sign: 1e-12 of their magnitude
    assert abs(ident["snapshots"] - ident["profile"]) <= 1e-12 * ident["scale"], ident


def _files(folder: Path) -> dict:
    """Every file under ``folder``: its bytes' digest and its mtime (a rewrite shows)."""
    import hashlib

    return {str(p.relative_to(folder)): (hashlib.sha256(p.read_bytes()).hexdigest(),
                                         p.stat().st_mtime_ns)
            for p in sorted(folder.rglob("*")) if p.is_file()}


def test_done_point_is_not_recomputed(tmp_path, monkeypatch):
    """A finished point asked again hands back its stored result: nothing is built or run
    (a scene built would fail here) and none of the store's files is rewritten."""
    import granflow.runner.sweep as sweep

    task, store = _tiny_task(tmp_path, "a")
    r1 = run_task(task)
    before = _files(store)

    def no_scene(*a, **k):
        raise AssertionError("the finished point was computed again")

    monkeypatch.setattr(sweep, "build_scene", no_scene)
    r2 = run_task(task)
    assert _files(store) == before
    assert r2 == RunStore.open(str(store)).point(task["id"]).result
    assert r2["mu_wall"] == r1["mu_wall"] and r2["steps"] == r1["steps"]


def test_interrupted_point_resumes_bitwise(tmp_path, monkeypatch):
    """Ctrl-C mid-run writes a checkpoint; the resumed point ends bitwise like an
    uninterrupted one (contact history included), with no duplicated snapshots."""
    ref_task, ref_store = _tiny_task(tmp_path, "ref")
    ref = run_task(ref_task)

    task, store = _tiny_task(tmp_path, "cut")
    task["slice_seconds"] = 0.05
    run_interrupted(task, monkeypatch, at_report=3)
    pt = RunStore.open(str(store)).point(task["id"])
    assert not pt.is_done
    ck = pt.read_checkpoint()
    assert ck is not None and 0 < ck[1]["step"] < ref["steps"]
    res = run_task(task)
    assert res["resumed_from"] == ck[1]["step"]         # continued from that checkpoint
    assert ref["resumed_from"] == 0
    assert res["steps"] == ref["steps"]
    a = RunStore.open(str(ref_store)).point(task["id"])
    b = RunStore.open(str(store)).point(task["id"])
    sa, sb = a.read_series("series"), b.read_series("series")
    for k in sa:
        np.testing.assert_array_equal(sa[k], sb[k])
    assert res["mu_wall"] == ref["mu_wall"]
    assert b.n_snapshots == a.n_snapshots == 20
    np.testing.assert_array_equal(a.read_snapshot(19)["x"], b.read_snapshot(19)["x"])


def _same_store_points(a_store: Path, b_store: Path, pids) -> None:
    """The stored points of two runs are bitwise equal: series, profiles, snapshots."""
    a, b = RunStore.open(str(a_store)), RunStore.open(str(b_store))
    for pid in pids:
        pa, pb = a.point(pid), b.point(pid)
        assert pa.is_done and pb.is_done
        sa, sb = pa.read_series("series"), pb.read_series("series")
        assert sorted(sa) == sorted(sb)
        for k in sa:
            np.testing.assert_array_equal(sa[k], sb[k], err_msg=f"{pid} series {k}")
        for k in ("v_x", "s_xy", "s_yy", "phi"):
            np.testing.assert_array_equal(pa.read_field(k), pb.read_field(k),
                                          err_msg=f"{pid} profile {k}")
        assert pa.n_snapshots == pb.n_snapshots > 0
        for k in (0, pa.n_snapshots - 1):
            np.testing.assert_array_equal(pa.read_snapshot(k)["x"], pb.read_snapshot(k)["x"])
        for k in ("mu_wall", "tau_wall", "P_meas", "steps", "gamma_dot"):
            assert pa.result[k] == pb.result[k], (pid, k)


def _writer_pid(info: dict | None) -> int | None:
    """The pid of the process that wrote a checkpoint (its extra's ``by``, ``host:pid``)."""
    by = ((info or {}).get("extra") or {}).get("by")
    return int(by.rsplit(":", 1)[1]) if by else None


def test_killed_run_resumes_from_checkpoint(tmp_path):
    """kill -9 of `granflow run` mid-point, then `--resume`: the killed process had
    checkpointed the point part-way, the resumed run continued from that checkpoint (not from
    the start), and its results are bitwise those of an uninterrupted run."""
    spec = tmp_path / "tiny.toml"
    text = SHEAR.read_text()
    text += """
[profiles.tiny]
"geometry.sizes" = [10.0]
"geometry.length_over_d" = 10.0
"sweep.v_tilde" = [0.1]
"run.dt_over_tau_c" = 0.05
"run.steady_displacement_over_d" = 150.0
"run.average_displacement_over_d" = 150.0
"run.snapshots" = 30
"""
    spec.write_text(text)
    env = dict(os.environ, GRANFLOW_CHECKPOINT_SECONDS="0.5")
    # (--workers 1: the point runs in the `granflow run` process that is killed)
    cmd = [sys.executable, "-m", "granflow.cli", "run", str(spec), "--profile", "tiny",
           "--workers", "1"]
    ref = tmp_path / "ref"
    subprocess.run(cmd + ["--out", str(ref)], env=env, check=True, capture_output=True)
    total = RunStore.open(str(ref / "store.zarr")).point("s0-0.1").result["steps"]
    assert RunStore.open(str(ref / "store.zarr")).point("s0-0.1").result["resumed_from"] == 0
    cut = tmp_path / "cut"
    proc = subprocess.Popen(cmd + ["--out", str(cut)], env=env, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    seen = None
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and proc.poll() is None:
            time.sleep(0.2)
            try:
                pt = RunStore.open(str(cut / "store.zarr")).point("s0-0.1")
                info = pt.checkpoint_info()
            except Exception:
                continue
            if info is not None and info.get("step", 0) > 0:
                seen = info
                break
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert seen is not None, "the run wrote no checkpoint before it was killed"
    assert proc.returncode == -signal.SIGKILL          # killed, not finished
    assert not (cut / "results.json").exists()
    # what the killed process left: the point part-way, its checkpoint written by that process
    left = RunStore.open(str(cut / "store.zarr")).point("s0-0.1")
    assert not left.is_done
    info = left.checkpoint_info()
    assert _writer_pid(info) == proc.pid
    assert 0 < seen["step"] <= info["step"] < total
    subprocess.run(cmd + ["--out", str(cut), "--resume"], env=env, check=True,
                   capture_output=True)
    res = RunStore.open(str(cut / "store.zarr")).point("s0-0.1").result
    assert res["resumed_from"] == info["step"]          # continued from that checkpoint
    assert 0 < res["resumed_fraction"] < 1
    assert int(res["resumed_checkpoint_by"].rsplit(":", 1)[1]) == proc.pid
    assert int(res["resumed_by"].rsplit(":", 1)[1]) != proc.pid
    assert res["steps"] == total
    a = json.loads((ref / "results.json").read_text())["mu_I"]
    b = json.loads((cut / "results.json").read_text())["mu_I"]
    assert a == b
    _same_store_points(ref / "store.zarr", cut / "store.zarr", ["s0-0.1"])


def test_annulus_through_the_runner(tmp_path):
    """A tiny annulus point: torque-based mu_wall, circle-averaged fields, mu(r) ~ (R/r)^2."""
    ann = ROOT / "experiments" / "annular.toml"
    ov = {"geometry.sizes": [6.0], "geometry.outer_radius_over_R": [2.0],
          "sweep.v_tilde": [0.01], "run.dt_over_tau_c": 0.1,
          "run.steady_displacement_over_d": 4.0, "run.average_displacement_over_d": 4.0,
          "run.snapshots": 20}
    spec = load_spec(ann, overrides=ov)
    store = tmp_path / "ann.zarr"
    RunStore.create(str(store), spec.to_dict(), {})
    (task,) = plan(spec, {"path": str(ann), "profile": None, "overrides": ov}, str(store))
    r = run_task(task)
    # the outer ring's servo holds P_wall = 1 on average (within three block errors)
    assert abs(r["P_meas"] - 1.0) < 3 * r["P_meas_err"], (r["P_meas"], r["P_meas_err"])
    # angular momentum balance: the ring's torque, tau_wall 2 pi R^2, is carried across every
    # circle, |sigma_rtheta(r)| r^2 = tau_wall R^2; compared with the measured stress field
    # of the circles clear of the rings, within three errors (the field's error taken as the
    # mean of its circles' errors: they are correlated)
    p = r["profiles"]
    rr, srt = np.asarray(p["coord"]), np.abs(np.asarray(p["s_rt"]))
    inner = (rr > r["R"] + 1.5) & (rr < r["R_o"] - 1.5)
    scale = (rr[inner] / r["R"]) ** 2
    tau_field = float(np.mean(srt[inner] * scale))
    field_err = float(np.mean(np.asarray(p["s_rt_err"])[inner] * scale))
    err = math.hypot(r["tau_wall_err"], field_err)
    assert abs(r["tau_wall"] - tau_field) < 3 * err, (r["tau_wall"], tau_field, err)
    assert err < 0.25 * r["tau_wall"]
    assert r["v_tilde"] == pytest.approx(0.01)
    assert r["mu_field_mean_abs_dev"] < 0.1
    pt = RunStore.open(str(store)).point(task["id"])
    rr = pt.read_field("line")
    assert rr.min() > r["R"] and rr.max() < r["R_o"]
    vt = pt.read_field("v_t")
    assert vt[0] > vt[-1]               # the flow decays away from the rotating inner wall


def test_info_and_render_from_the_store(quick_run, tmp_path, capsys):
    """`granflow info` and `granflow render` read the store of a finished run."""
    from granflow.cli import main

    store = str(quick_run / "store.zarr")
    assert main(["info", store]) == 0
    text = capsys.readouterr().out
    assert "s0-0.04" in text and "x" in text and "(" in text and "x)" in text
    png = tmp_path / "frame.png"
    assert main(["render", store, "--point", "s0-0.1", "--frame", "3", "--out", str(png)]) == 0
    assert png.read_bytes()[:4] == b"\x89PNG"
    gif = tmp_path / "movie.gif"
    assert main(["render", store, "--point", "s0-0.25", "--movie", "--out", str(gif)]) == 0
    from PIL import Image

    assert Image.open(gif).n_frames == 100
    assert main(["render", store, "--point", "nope"]) == 2
    assert "s0-0.04" in capsys.readouterr().err


def test_dask_sweep_with_a_killed_worker(tmp_path, monkeypatch):
    """A reduced sweep through a real Dask scheduler and two workers on localhost; the worker
    that holds a point which has checkpointed part-way is killed (SIGKILL, nanny and worker
    process): the point is retried on the other worker, continues from the killed worker's
    checkpoint (not from the start), and the results are bitwise those of an uninterrupted
    serial run."""
    from test_executors import _DaskCluster

    from granflow.runner.dem_job import run_dem

    spec_path = tmp_path / "tiny.toml"
    spec_path.write_text(SHEAR.read_text() + """
[profiles.tiny]
"geometry.sizes" = [10.0]
"geometry.length_over_d" = 10.0
"sweep.v_tilde" = [0.1, 0.15]
"run.dt_over_tau_c" = 0.05
"run.steady_displacement_over_d" = 400.0
"run.average_displacement_over_d" = 400.0
"run.snapshots" = 20
""")
    spec = load_spec(spec_path, profile="tiny")
    ref = {"path": str(spec_path), "profile": "tiny"}
    serial, _ = run_dem(spec, ref, tmp_path / "serial", say=lambda m: None)
    monkeypatch.setenv("GRANFLOW_CHECKPOINT_SECONDS", "0.5")
    cluster = _DaskCluster(tmp_path)
    store = tmp_path / "dask" / "store.zarr"
    import threading

    killed = {}
    workers = {p.pid: k for k, p in enumerate(cluster.procs) if k > 0}   # pgid -> worker

    def killer():
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and not killed:
            time.sleep(0.2)
            try:
                st = RunStore.open(str(store))
                infos = {p: st.point(p).checkpoint_info() for p in st.points()}
            except Exception:
                continue
            for pid, info in infos.items():
                writer = _writer_pid(info)
                if not info or not info.get("step") or writer is None:
                    continue
                try:
                    group = os.getpgid(writer)
                except ProcessLookupError:
                    continue
                if group in workers:                    # a worker holds it, part-way
                    os.killpg(group, signal.SIGKILL)
                    killed.update(point=pid, step=info["step"], writer=writer,
                                  worker=workers[group])
                    return

    th = threading.Thread(target=killer, daemon=True)
    th.start()
    try:
        dask_res, _ = run_dem(spec, ref, tmp_path / "dask", scheduler=cluster.address,
                              say=lambda m: None)
    finally:
        th.join(timeout=5)
        cluster.close()
    assert killed, "no point checkpointed part-way: no worker was killed"
    assert cluster.procs[killed["worker"]].returncode == -signal.SIGKILL
    a = {p["id"]: p for p in serial["points"]}
    b = {p["id"]: p for p in dask_res["points"]}
    assert sorted(a) == sorted(b) == ["s0-0.1", "s0-0.15"]
    assert all(p["resumed_from"] == 0 for p in a.values())
    hit = b[killed["point"]]
    assert hit["resumed_from"] >= killed["step"] > 0          # continued, not restarted
    assert 0 < hit["resumed_fraction"] < 1
    assert int(hit["resumed_checkpoint_by"].rsplit(":", 1)[1]) == killed["writer"]
    assert int(hit["resumed_by"].rsplit(":", 1)[1]) != killed["writer"]
    for pid in a:
        assert a[pid]["mu_wall"] == b[pid]["mu_wall"] and a[pid]["steps"] == b[pid]["steps"]
    _same_store_points(tmp_path / "serial" / "store.zarr", store, sorted(a))
