"""Tests of the run store (granflow.store): RLE, layout, checkpoints, resume, concurrency."""

from __future__ import annotations

import multiprocessing as mp
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest
import zarr
from hypothesis import given, settings
from hypothesis import strategies as st

from granflow.store import RunStore, StoreMismatchError, describe, rle_decode, rle_encode
from granflow.store import checkpoints
from granflow.store.rle import expand_runs

INT_DTYPES = ["bool", "int8", "uint8", "int16", "uint16", "int32", "uint32", "int64", "uint64", ">i4", ">u8"]
REPO = Path(__file__).resolve().parents[1]


def _new(tmp_path, name="run.zarr", spec=None):
    return RunStore.create(tmp_path / name, spec or {"scene": "test", "n": 1}, {"versions": {"x": "1"}})


# ------------------------------------------------------------------------------ RLE
def _from_runs(runs, dtype):
    dtype = np.dtype(dtype)
    lo, hi = (0, 1) if dtype.kind == "b" else (int(np.iinfo(dtype).min), int(np.iinfo(dtype).max))
    values = np.array([min(max(v, lo), hi) for v, _ in runs], dtype=dtype)
    return np.repeat(values, np.array([n for _, n in runs], dtype=np.int64))


@settings(max_examples=150, deadline=None)
@given(
    runs=st.lists(st.tuples(st.integers(-(2**63), 2**64 - 1), st.integers(0, 50)), max_size=30),
    dtype=st.sampled_from(INT_DTYPES),
    ncols=st.sampled_from([1, 2, 3]),
)
def test_rle_roundtrip_property(runs, dtype, ncols):
    a = _from_runs(runs, dtype)
    a = a[: a.size - a.size % ncols].reshape(-1, ncols) if ncols > 1 else a
    values, lengths = rle_encode(a)
    assert values.dtype == a.dtype and lengths.sum() == a.size
    assert np.all(values[1:] != values[:-1])  # maximal runs
    back = rle_decode(values, lengths, a.shape)
    assert back.dtype == a.dtype and np.array_equal(back, a)


def test_rle_rejects_floats(tmp_path):
    with pytest.raises(TypeError):
        rle_encode(np.zeros(3))


def test_rle_shrinks_kind_array(tmp_path):
    kind = np.repeat(np.array([0, 1, 2], dtype=np.int8), [300, 3500, 200])  # 4000 grains, 3 runs
    assert len(rle_encode(kind)[0]) == 3
    run = _new(tmp_path)
    run.point("p").write_grains(np.full(4000, 0.5), kind, wall=kind != 1)
    snaps = tmp_path / "run.zarr/points/p/snapshots"
    pair = [snaps / "kind_run_values", snaps / "kind_run_lengths"]  # run-length encoded, plain zarr
    stored = sum(f.stat().st_size for d in pair for f in (d / "c").rglob("*") if f.is_file())
    assert kind.nbytes / stored > 100
    values, lengths = (zarr.open_array(d)[:] for d in pair)
    assert np.array_equal(np.repeat(values, lengths), kind)


# ----------------------------------------------------------------------- layout/xarray
def test_xarray_sees_dimension_names(tmp_path):
    xr = pytest.importorskip("xarray")
    run = _new(tmp_path)
    pt = run.point("mu=0.4", {"mu": 0.4})
    for i in range(5):
        pt.append_series("flow", {"t": 0.1 * i, "E": float(i)})
    n = 50
    pt.write_grains(np.full(n, 0.5), np.repeat([0, 1], [10, 40]).astype(np.int8))
    for f in range(3):
        pt.append_snapshot({"time": float(f), "step": 10 * f, "x": np.zeros((n, 2)), "omega": np.zeros(n),
                            "stress": np.zeros((n, 2, 2)), "flags": np.zeros(n, np.uint8)})
    z = np.linspace(0, 1, 8)
    pt.write_field("v", np.zeros(8), ("z",), {"z": z})
    pt.write_field("sigma", np.zeros((8, 3)), ("z", "comp"), {"z": z})

    ds = xr.open_zarr(run.path, group=f"{pt.path}/flow", consolidated=False)
    assert ds["E"].dims == ("t",) and ds.sizes["t"] == 5 and "t" in ds.coords
    ds = xr.open_zarr(run.path, group=f"{pt.path}/snapshots", consolidated=False)
    assert ds["x"].dims == ("frame", "grain", "i")
    assert ds["stress"].dims == ("frame", "grain", "i", "j")
    assert ds["kind_run_values"].dims == ("kind_run",) and ds["time"].dims == ("frame",)
    assert "step" in ds.coords
    kind = np.repeat(ds["kind_run_values"].values, ds["kind_run_lengths"].values)
    assert np.array_equal(kind, np.repeat([0, 1], [10, 40]))  # RLE decoded, not masked
    assert np.array_equal(expand_runs(ds, "kind"), kind)
    assert np.array_equal(expand_runs(ds, "flags", frame=-1), np.zeros(n, np.uint8))
    ds = xr.open_zarr(run.path, group=f"{pt.path}/fields", consolidated=False)
    assert ds["sigma"].dims == ("z", "comp") and np.array_equal(ds["z"].values, z)
    with pytest.raises(ValueError):
        pt.write_field("bad", np.zeros(5), ("z",))  # dim z has length 8 in this Dataset


def test_snapshot_roundtrip_and_shape_checks(tmp_path):
    pt = _new(tmp_path).point("p")
    rng = np.random.default_rng(0)
    frames = [{"time": 0.5 * k, "step": 100 * k, "x": rng.random((30, 2)), "v": rng.random((30, 2)),
               "omega": rng.random(30)} for k in range(20)]  # > one chunk of 16 frames
    for f in frames:
        pt.append_snapshot(f)
    assert pt.n_snapshots == 20
    for k in (0, 15, 16, -1):
        got = pt.read_snapshot(k)
        for key, val in frames[k].items():
            assert np.array_equal(got[key], val)
    with pytest.raises(ValueError):
        pt.append_snapshot({**frames[0], "extra": np.zeros(30)})
    with pytest.raises(ValueError):
        pt.append_snapshot({**frames[0], "x": np.zeros((31, 2))})


def test_frames_appended_in_batches_read_back_as_one_at_a_time(tmp_path):
    """append_snapshots (how a run writes its buffered frames) stores what frame-by-frame
    appends store, across chunk boundaries and with categorical (RLE) arrays; a batch with
    one bad frame writes nothing."""
    store = _new(tmp_path)
    one, many = store.point("one"), store.point("many")
    rng = np.random.default_rng(3)
    frames = [{"t": 0.5 * k, "x": rng.random((30, 2)),
               "flags": (rng.random(30) < 0.2).astype(np.uint8)} for k in range(37)]
    for f in frames:
        one.append_snapshot(f)
    assert many.append_snapshots(frames[:5]) == 5
    assert many.append_snapshots(frames[5:21]) == 21       # crosses the 16-frame chunk
    assert many.append_snapshots(frames[21:]) == 37
    for k in range(37):
        a, b = one.read_snapshot(k), many.read_snapshot(k)
        assert a.keys() == b.keys()
        for key in a:
            assert np.array_equal(a[key], b[key]) and np.array_equal(b[key], frames[k][key])
    with pytest.raises(ValueError):
        many.append_snapshots([frames[0], {**frames[1], "x": np.zeros((31, 2))}])
    with pytest.raises(ValueError):
        many.append_snapshots([frames[0], {"t": 1.0, "x": frames[1]["x"]}])   # a key missing
    assert many.n_snapshots == 37 and np.array_equal(many.read_snapshot(-1)["x"], frames[-1]["x"])


# ------------------------------------------------------------------------ checkpoints
def _state():
    rng = np.random.default_rng(7)
    x = rng.standard_normal((100, 2))
    x[0] = [np.nan, -0.0]
    x[1] = [np.inf, 5e-324]
    return {"x": x, "ids": np.array([np.iinfo(np.int64).min, -1, np.iinfo(np.int64).max]),
            "u": np.array([2**64 - 1], np.uint64), "mask": np.array([True, False]),
            "empty": np.zeros((0, 2)), "t0d": np.array(0.1 + 0.2), "step": np.int64(123456789),
            "dt": np.float64(1e-5) / 3, "t": 1 / 3, "k": 2**62 + 1, "flag": True}


def test_checkpoint_roundtrip_bitwise(tmp_path):
    pt = _new(tmp_path).point("p")
    assert pt.read_checkpoint() is None
    st0 = _state()
    pt.write_checkpoint(st0, {"step": 123456789, "rng": [1, 2, 3]})
    state, extra = RunStore.open(tmp_path / "run.zarr").point("p").read_checkpoint()
    assert extra == {"step": 123456789, "rng": [1, 2, 3]}
    assert set(state) == set(st0)
    for k, v in st0.items():
        assert type(state[k]) is type(v), k
        a, b = np.asarray(state[k]), np.asarray(v)
        assert a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes(), k
    assert pt.checkpoint_info()["step"] == 123456789


@pytest.mark.parametrize("drop", ["digests", "lengths"])
def test_a_checkpoint_of_another_layout_is_refused(tmp_path, drop):
    """A checkpoint without a key every checkpoint is written with is not restored: it is
    named with what it lacks and the layout read, and the one before it is taken."""
    import json

    from granflow.store import StoreDamaged

    pt = _new(tmp_path).point("p")
    pt.write_checkpoint({"x": np.arange(3.0)}, {"step": 1})
    newest = pt.write_checkpoint({"x": np.arange(4.0)}, {"step": 2})
    meta = tmp_path / f"run.zarr/points/p/checkpoints/{newest}/zarr.json"
    doc = json.loads(meta.read_text())
    del doc["attributes"][drop]
    meta.write_text(json.dumps(doc))
    with pytest.raises(StoreDamaged) as exc:
        pt.read_checkpoint(newest)
    text = str(exc.value)
    assert f"points/p/checkpoints/{newest}/zarr.json" in text and f"without {drop})" in text
    assert "it reads checkpoints with entries, extra, lengths, step, digests" in text
    skipped = []
    state, extra = pt.latest_good_checkpoint(lambda *a: skipped.append(a))
    assert extra == {"step": 1} and np.array_equal(state["x"], np.arange(3.0))
    assert [name for name, _, _ in skipped] == [newest]


@pytest.mark.parametrize("stage", ["arrays-written", "before-pointer", "after-pointer"])
def test_checkpoint_crash_keeps_a_complete_one(tmp_path, monkeypatch, stage):
    pt = _new(tmp_path).point("p")
    pt.write_checkpoint({"a": np.zeros(10), "seq": 0}, {"seq": 0})

    def crash(s):
        if s == stage:
            raise KeyboardInterrupt(f"simulated kill at {s}")

    monkeypatch.setattr(checkpoints, "_crash_hook", crash)
    with pytest.raises(KeyboardInterrupt):
        pt.write_checkpoint({"a": np.ones(10), "seq": 1}, {"seq": 1})
    monkeypatch.setattr(checkpoints, "_crash_hook", None)
    state, extra = RunStore.open(tmp_path / "run.zarr").point("p").read_checkpoint()
    expect = 1 if stage == "after-pointer" else 0  # the pointer switch is the commit
    assert extra["seq"] == state["seq"] == expect and np.all(state["a"] == expect)
    # the next checkpoint succeeds and clears every leftover; it and the previous complete
    # one are kept (the fallback if the newest is damaged later)
    pt.write_checkpoint({"a": np.full(10, 2.0), "seq": 2}, {"seq": 2})
    assert pt.read_checkpoint()[1]["seq"] == 2
    names = pt._checkpoint_names()
    assert len(names) == checkpoints.KEEP_CHECKPOINTS == 2
    assert names[-1] == pt.checkpoint_info()["name"]
    assert all(pt.checkpoint_info(n)["complete"] for n in names)


_WRITER = textwrap.dedent("""
    import sys, numpy as np
    from granflow.store import RunStore
    pt = RunStore.open(sys.argv[1], "a").point("p")
    seq = (pt.resume() or ({}, {"seq": -1}))[1]["seq"]
    while True:
        seq += 1
        pt.append_series("s", {"seq": seq})
        pt.write_checkpoint({"a": np.full(20000, float(seq)), "seq": seq}, {"seq": seq})
        print(seq, flush=True)
""")


def test_checkpoint_and_resume_survive_kill9(tmp_path):
    _new(tmp_path).point("p")
    script = tmp_path / "writer.py"
    script.write_text(_WRITER)
    rng = np.random.default_rng(3)
    last = -1
    for _ in range(3):
        proc = subprocess.Popen([sys.executable, str(script), str(tmp_path / "run.zarr")], stdout=subprocess.PIPE,
                                text=True, cwd=REPO)
        proc.stdout.readline()  # at least one checkpoint written by this process
        time.sleep(rng.uniform(0.0, 0.3))
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
        proc.stdout.close()
        state, extra = RunStore.open(tmp_path / "run.zarr").point("p").read_checkpoint()
        assert state["seq"] == extra["seq"] > last and np.all(state["a"] == extra["seq"])
        last = extra["seq"]
    pt = RunStore.open(tmp_path / "run.zarr", "a").point("p")
    pt.resume()  # what the next run would do: rows match the checkpoint, none repeated
    assert np.array_equal(pt.read_series("s")["seq"], np.arange(last + 1))
    assert not list((tmp_path / "run.zarr/points/p").rglob("*.partial"))  # temp files of killed writes
    RunStore.create(tmp_path / "run.zarr", {"scene": "test", "n": 1}, {}, exist_ok=True)  # the driver resumes
    assert not list((tmp_path / "run.zarr").rglob("*.partial"))


# ------------------------------------------------------------------- resume/truncate
def test_resume_truncates_to_checkpoint_without_duplicates(tmp_path):
    run = _new(tmp_path)
    pt = run.point("p")
    frame = lambda k: {"time": float(k), "x": np.full((4, 2), float(k))}  # noqa: E731
    for i in range(10):
        pt.append_series("flow", {"i": i, "t": 0.5 * i})
    for k in range(3):
        pt.append_snapshot(frame(k))
    pt.write_checkpoint({"i": 10}, {"next_sample": 10})
    for i in range(10, 14):  # written after the checkpoint, then the run is killed
        pt.append_series("flow", {"i": i, "t": 0.5 * i})
    pt.append_snapshot(frame(3))
    pt.append_series("late", {"y": 1.0})
    # and an append interrupted half-way: one column grown, the counter not bumped
    zarr.open_array(run.path / "points/p/flow/i", mode="r+").resize((20,))

    pt = RunStore.open(run.path, "a").point("p")
    state, extra = pt.resume()
    assert state["i"] == 10 and pt.n_samples("flow") == 10 and pt.n_snapshots == 3 and pt.n_samples("late") == 0
    for i in range(state["i"], 20):
        pt.append_series("flow", {"i": i, "t": 0.5 * i})
    for k in range(3, 6):
        pt.append_snapshot(frame(k))
    s = pt.read_series("flow")
    assert np.array_equal(s["i"], np.arange(20)) and np.array_equal(s["t"], 0.5 * np.arange(20))
    assert zarr.open_array(run.path / "points/p/flow/i").shape == (20,)
    assert [pt.read_snapshot(k)["time"] for k in range(pt.n_snapshots)] == [0, 1, 2, 3, 4, 5]
    pt.truncate(n_samples={"flow": 5}, n_snapshots=2)
    assert pt.n_samples("flow") == 5 and pt.n_snapshots == 2


def test_per_frame_categorical_resume_and_damage(tmp_path):
    """Per-frame int/bool arrays (flags): run-length encoded (the plain pair and the
    per-frame run ends), truncated with the frames on resume, damage named."""
    run = _new(tmp_path)
    pt = run.point("p")
    rng = np.random.default_rng(3)
    flags = [np.repeat(rng.integers(0, 3, 5).astype(np.int16), rng.integers(4, 9, 5))[:20].reshape(10, 2)
             if k % 2 else np.full((10, 2), k, np.int16) for k in range(8)]
    frame = lambda k: {"t": float(k), "flag": flags[k], "hit": flags[k][:, 0] > 0}  # noqa: E731
    pt.write_grains(np.ones(10), np.zeros(10, np.int8))
    for k in range(5):
        pt.append_snapshot(frame(k))
    pt.write_checkpoint({"i": 5}, {"snapshots": 5})
    for k in range(5, 7):             # after the checkpoint, then killed ...
        pt.append_snapshot(frame(k))
    snaps = run.path / "points/p/snapshots"   # ... and one append cut after its runs were written
    zarr.open_array(snaps / "flag_run_values", mode="r+").resize((500,))
    assert {"flag_run_values", "flag_run_lengths", "flag_run_end"} <= {d.name for d in snaps.iterdir()}
    pt = RunStore.open(run.path, "a").point("p")
    pt.resume()
    assert pt.n_snapshots == 5
    for k in range(5, 8):
        pt.append_snapshot(frame(k))
    for k in range(8):
        got = pt.read_snapshot(k)
        assert np.array_equal(got["flag"], flags[k]) and got["flag"].dtype == np.int16
        assert np.array_equal(got["hit"], flags[k][:, 0] > 0) and np.array_equal(got["kind"], np.zeros(10))
    assert run.problems() == []
    ends = zarr.open_array(snaps / "flag_run_end")[:]
    values = zarr.open_array(snaps / "flag_run_values")[: ends[-1]]
    lengths = zarr.open_array(snaps / "flag_run_lengths")[: ends[-1]]
    assert np.array_equal(np.repeat(values[ends[2]:ends[3]], lengths[ends[2]:ends[3]]), flags[3].ravel())
    for f in (snaps / "flag_run_lengths" / "c").rglob("*"):
        if f.is_file():
            f.unlink()
    assert [w for w, _ in run.problems()] == ["points/p/snapshots/flag_run_lengths"]


def test_resume_without_checkpoint_starts_empty(tmp_path):
    pt = _new(tmp_path).point("p")
    pt.append_series("flow", {"i": 0})
    pt.append_snapshot({"time": 0.0})
    assert pt.resume() is None
    assert pt.n_samples("flow") == 0 and pt.n_snapshots == 0


# -------------------------------------------------------------------- points/status
def test_mark_done_and_points(tmp_path):
    run = _new(tmp_path)
    a = run.point("a", {"mu": 0.4, "H": [10, 20]})
    run.point("b", {"mu": 0.5})
    assert run.points() == ["a", "b"] and not a.is_done and a.status == "running" and a.result is None
    a.write_checkpoint({"x": np.zeros(3)})
    a.mark_done({"flow": True, "mu_eff": np.float64(0.41)}, drop_checkpoints=True)
    again = RunStore.open(run.path).point("a", {"mu": 0.4, "H": (10, 20)})  # same params after JSON
    assert again.is_done and again.result == {"flow": True, "mu_eff": 0.41} and again.read_checkpoint() is None
    assert not RunStore.open(run.path).point("b").is_done
    with pytest.raises(StoreMismatchError):
        run.point("a", {"mu": 0.3})
    with pytest.raises(KeyError):
        RunStore.open(run.path, "r").point("c")
    with pytest.raises(ValueError):
        run.point("../x")


def test_create_existing_store(tmp_path):
    spec = {"scene": "planar", "mu": 0.4}
    run = RunStore.create(tmp_path / "r.zarr", spec, {"git_revision": "abc"})
    run.point("p").mark_done({"ok": 1})
    with pytest.raises(FileExistsError):
        RunStore.create(tmp_path / "r.zarr", spec, {})
    again = RunStore.create(tmp_path / "r.zarr", spec, {}, exist_ok=True)
    assert again.point("p").is_done and again.meta == {"git_revision": "abc"}
    with pytest.raises(StoreMismatchError, match="mu"):
        RunStore.create(tmp_path / "r.zarr", {**spec, "mu": 0.5}, {}, exist_ok=True)
    fresh = RunStore.create(tmp_path / "r.zarr", {**spec, "mu": 0.5}, {}, overwrite=True)
    assert fresh.points() == [] and fresh.spec["mu"] == 0.5
    (tmp_path / "other").mkdir()
    zarr.open_group(tmp_path / "other/z.zarr", mode="w")
    with pytest.raises(ValueError, match="not a granflow run store"):
        RunStore.open(tmp_path / "other/z.zarr")
    ro = RunStore.open(tmp_path / "r.zarr", "r")
    # zarr's read-only LocalStore refuses the root metadata write (granflow passes it on)
    with pytest.raises(ValueError, match="opened in read-only mode"):
        ro.update_attrs(results={})
    assert "results" not in ro.attrs
    fresh.update_attrs(results={"threshold": 0.3})
    assert ro.attrs["results"] == {"threshold": 0.3} and ro.spec["mu"] == 0.5


def test_describe(tmp_path):
    run = _new(tmp_path)
    pt = run.point("p0", {"mu": 0.4})
    pt.write_grains(np.full(4000, 0.5), np.repeat(np.array([0, 1, 2], np.int8), [100, 3800, 100]))
    pt.append_snapshot({"time": 0.0, "x": np.zeros((4000, 2))})
    pt.append_series("flow", {"t": 0.0, "E": 1.0})
    pt.write_field("v", np.zeros(8), ("z",), {"z": np.arange(8.0)})
    pt.write_checkpoint({"x": np.zeros((4000, 2))}, {"step": 77})
    run.point("p1").mark_done({"mu_eff": 0.3})
    short = describe(run.path)
    text = describe(run.path, arrays=True)
    for needle in ("compression ratio", "overall", "categorical (rle)", "p0: running", "p1: done",
                   "1 snapshots", "at step 77", "done: 1/2", "flow (1)", "--arrays"):
        assert needle in short, needle
    assert "snapshots/x" not in short and len(short.splitlines()) < 25
    for needle in ("compression ratio", "overall", "categorical (rle)", "blosc(zstd",
                   "snapshots/kind_run_values", "snapshots/x", "p0/flow/E", "fields/v", "p0: running",
                   "p1: done", "1 snapshots", "at step 77", "done: 1/2", "('frame', 'grain', 'i')",
                   "[d]"):
        assert needle in text, needle
    assert float(text.split("categorical (rle):")[1].split("(")[1].split("x")[0]) > 100
    for k in range(2, 40):                               # many points: still a screenful
        run.point(f"s0-0.{k:03d}").mark_done({})
    short = describe(run.path)
    assert len(short.splitlines()) < 25 and "s0-0.017" in short and "done (39): p1, s0-0.002" in short
    assert "s0-0.017: done" in describe(run.path, arrays=True)


# --------------------------------------------------------------------- concurrency
def _worker(path: str, pid: str, n: int) -> None:
    pt = RunStore.open(path, "a").point(pid, {"who": pid})
    pt.write_grains(np.ones(64), np.zeros(64, np.int8))
    for i in range(n):
        pt.append_series("flow", {"i": i, "who": float(len(pid))})
        pt.append_snapshot({"time": float(i), "x": np.full((64, 2), float(i))})
        if i % 10 == 0:
            pt.write_checkpoint({"i": i, "x": np.full(64, float(i))}, {"i": i})
    pt.mark_done({"n": n})


def test_concurrent_writers_to_different_points(tmp_path):
    run = _new(tmp_path)
    ctx = mp.get_context("spawn")  # zarr's I/O thread does not survive fork
    procs = [ctx.Process(target=_worker, args=(str(run.path), pid, 40)) for pid in ("a", "bb")]
    for p in procs:
        p.start()
    k = 0
    while any(p.is_alive() for p in procs):  # the driver updates store attrs meanwhile
        run.update_attrs(results={"k": k})
        k += 1
        time.sleep(0.01)
    assert all(p.exitcode == 0 for p in procs)
    run = RunStore.open(run.path)
    assert run.points() == ["a", "bb"] and run.spec == {"scene": "test", "n": 1}
    assert run.attrs["results"] == {"k": k - 1}
    for pid in ("a", "bb"):
        pt = run.point(pid, {"who": pid})
        assert pt.is_done and pt.result == {"n": 40}
        s = pt.read_series("flow")
        assert np.array_equal(s["i"], np.arange(40)) and np.all(s["who"] == len(pid))
        assert pt.n_snapshots == 40 and np.all(pt.read_snapshot(39)["x"] == 39)
        assert pt.read_checkpoint()[1] == {"i": 30}
